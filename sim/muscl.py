"""Optional second order for the finite-volume scheme: MUSCL-Hancock with HLL fluxes.

The equations, fluxes and wave speeds are those of :mod:`sim.godunov` (appendix B of the
paper; the pressure ``K g cos(theta) h^2 / 2`` counted once, in the flux). One step of
``dt`` (van Leer 1979; as in Toro's book on Riemann solvers, for conservation laws with sources):

1. **Reconstruction.** In each cell the primitive variables ``(h, u, v)`` get a slope
   along x and along y, limited by the generalised minmod ``minmod(th a, (a + b)/2, th b)``
   of the backward and forward differences ``a, b``. ``th = 2`` is the MC limiter
   (monotonised central), ``th = 1`` minmod. **MC is the default** (``LIMITER_THETA``): it
   keeps the central slope wherever the profile is smooth, so it is the one that actually
   gives second order on the smooth parts of a cap or a rarefaction, and it is still TVD;
   minmod halves the slope near every change of curvature and measured a larger dam-break
   error for the same cost (benchmarks/muscl_work_precision.py). For either, ``th <= 2``
   keeps each face value of ``h`` between the cell's neighbours, hence ``h >= 0`` at faces.
   Slopes are zero along an axis where the cell or a neighbour on that axis is thinner than
   the thin-film threshold (``H_THIN``, 1 um; ``H_THIN_ALPHA`` when alpha > 1), so that the
   scheme is first order at wet/dry fronts and in films, and at open boundaries (an edge
   cell's slope across its edge is zero; the face beyond it sees the edge cell's face state
   as first order's ghost does, thinned by first order's ratio ``h_g / h_e`` at the edge
   velocity, with an inward normal momentum mirrored, so that a deposit drains out as on a
   longer plane and mass never enters: ``sim.godunov``); and in cells held at rest (below).
2. **Hancock predictor.** The face values of each cell advance half a step with the
   physical fluxes of its own face values and half the sources (gravity ``g sin(theta) h``,
   friction with the stop-but-never-reverse rule, regime from the start of the step):
   ``dU = -(dt/2dx)(G^x(U_E) - G^x(U_W) + G^y(U_N) - G^y(U_S)) + (dt/2) S``; the cell's
   mid-step state ``U^{n+1/2} = U^n + dU`` is kept for the sources, and each face advances by
   the same ``dU``: ``U_f += dU``. Near a front that is not enough: a face predicted much
   thinner than its cell got a velocity ``dq / h_f``, and next to a film a 158 um cell's face
   predicted at 6.7e-9 m carried 118 m/s into it (QA qa10 F1). So in a cell one of whose faces
   is predicted below half the mean, ``h_f + dh < h^{n+1/2} / 2``, each face's thickness
   advances by ``dh`` and its velocity by the change of the mean's, ``du = q^{n+1/2} /
   h^{n+1/2} - u^n`` (face momentum ``(h_f + dh)(u_f + du)``, the same to second order). With
   every face at least half the mean, ``q_f + dq`` gives a face velocity within about one
   ``du`` of that, and is kept (the smooth wave is bit for bit as before, the dam break within 2.3 %). A
   predicted face thickness below 0 sets that cell's slopes to zero (then the fluxes cancel
   and the predictor keeps ``h``).
3. **Corrector.** HLL fluxes (``sim.godunov._hll``, Davis speeds) between the predicted face
   values; the conservative update of appendix B with the gravity source at mid-step,
   ``dt g sin(theta) h^{n+1/2}``, and the friction impulse ``dt mu g cos(theta) h^{n+1/2}``
   with ``mu`` from the mid-step state (``mu_start`` for a cell at rest at the start of the
   step that starts, eqs 3.5-3.6 at the mid-step ``Fr = |u| / sqrt(g h)``, the paper's
   Froude number), against the provisional momentum: friction stops a cell within the
   step but never reverses it. Its size is second order where the flow is smooth; its
   direction is that of the provisional momentum (the only direction that cannot
   reverse the velocity), first order in how fast the flow turns.

The static rule of the paper (eq. 3.7) is first order's, decided from the start-of-step
state by :func:`sim.godunov.static_pass`: a cell at rest stays at velocity 0.0 exactly
while gravity plus the pressure force is below ``mu_start(h)``; such cells are rigid during
the step (no slopes, no predictor: first order, like fronts), and no mass crosses a face
whose two cells are dry or staying (DESIGN.md, "Known traps"), so a resting pile stays
exactly as it is:
nothing then depends on how the pressure is reconstructed (the plane is flat; the
hydrostatic-reconstruction problem of a bed slope in the flux does not arise, the slope
being the source ``g sin(theta) h``). static_pass weighs the force with first-order
fluxes; a cell it lets start but whose friction impulse ``dt mu_start g cos h`` then holds
against the second-order force did not start either: the step is redone with it staying
(else HLL's diffusion would move mass between two cells at rest, every step, for ever).

**Fronts next to cells at rest.** A face whose two cells stay carries no mass, but HLL still
puts momentum through it: between a dry cell and a wet one at rest, half the wet cell's
pressure, ``k h^2 / 4`` (the flux of the dam break that the static rule prevents). The cell at
rest takes it (its force balance stays first order's); the dry cell has nothing for it to
push, and when the same step brings it a film through another face it went to that film: at
the small cap's rim (dx 3 mm, 23 deg) a 0.94 um film got -13.7 m/s, 30 times the flow's speed,
and the adaptive step fell 15-fold for a few steps while a fixed one failed the CFL check (QA
qa10 F1: 2-26 m/s in films of 0.2-30 um within the first steps on 21 of 36 caps, cells and
angles). So a cell dry at the start of the step takes momentum only through the faces that
bring it mass (with first order's fluxes, the same cell got its mass and momentum through one
face from a rim cell that started; here that rim cell was held by the second-order friction,
and the step redone with it staying turned the face into one that carried pressure alone).
Only cells that were dry see a difference, and mass is untouched.

Near rest: a cell still moving where ``tan(theta) + K |grad h|`` lies between
``mu_stop(h)`` and ``mu_start(h)`` keeps moving under the law (with gamma = 1e-3,
``mu(h, Fr) ~ mu_stop(h)`` unless Fr < 1e-10 or so), and what stops it sooner is the drag
of its neighbours at rest through the faces' numerical diffusion, which first order has
more of. So on fine grids the second-order deposit drains on slowly for a while after it
has formed (medium cap at 1 mm: L1 change ~1e-3 after 5 s, rest at 16 s; first order
4 s): its time to rest is a property of the scheme more than of the flow (README).

**Positivity, a posteriori.** A cell whose corrected thickness is below ``-NEG_TOL`` is
computed again at first order: it and its four neighbours get zero slopes and no
predictor, so its update is exactly first order's (the fallback of "MOOD", Clain, Diot &
Loubere 2011); repeated until no such cell is left. Round-off above ``-NEG_TOL`` is clipped
to 0 as in first order; a first-order cell still below it is a blow-up. Dry cells stay 0.0.

**CFL condition.** ``dt (max(s_x + s_y) + g sin(theta) dt / 2) = cfl dx``: first order's
measure (s the largest Davis wave speed of a cell per direction) with the speed that gravity
adds by mid-step, whose states give the corrector's fluxes (on a thin film at rest-like
speeds ``cfl dx / max(s_x + s_y)`` alone allowed 0.1 s steps at 28 deg that crossed five
cells), and the scene's ``cfl`` (default 0.45, at most 1). The sum of the two directions' Courant numbers is then at most ``cfl``: each
direction stays within the 1-D MUSCL-Hancock limit (Courant 1), and a flow that is equally
fast along both stays within the 1/2 per direction usually quoted for the unsplit 2-D
scheme (no corner-transport terms). First order's positivity bound
``dt (s_x + s_y) / dx <= 1/2`` holds for the cells of the first-order fallback, so
``cfl <= 0.5`` guarantees ``h >= 0``; above it the fallback and the blow-up check stand
guard (the smooth wave converges at second order at cfl 0.9, the dam break stays
positive: tests/test_muscl.py).

The active region is first order's: a box of the cells that changed in the last step
grown by ``margin`` (3) cells; a cell's update reads two cells either side (its
neighbours' slopes), so a cell farther than 2 from a changed cell cannot change.

Kernels take arrays and numbers and know nothing of files. :func:`advance` has the
signature of :func:`sim.godunov.advance` (``sim.run.simulate_godunov`` calls it for
``numerics.order = 2``); :func:`step` is one step on whole arrays (tests, checks).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from sim.friction import G, mu_dynamic_nb, mu_start_nb
from sim.godunov import (ADV_CFL, ADV_DONE, ADV_DT_COLLAPSE, ADV_NEGATIVE, ADV_NONFINITE, ADV_REST, H_DRY,
                         H_THIN, H_THIN_ALPHA, NEG_TOL, _ghost_cell, _hll, _nb, _row, copy_box, max_speed,
                         static_pass, threads_for)

__all__ = ["LIMITER_THETA", "MINMOD", "MC", "advance", "step"]

#: Generalised-minmod parameter of the limiter: 1 is minmod, 2 is MC (the default; module doc).
MINMOD = 1.0
MC = 2.0
LIMITER_THETA = MC

# fields of the predicted-state array P[field, j, i] (box grown by one): face values (h, q_x, q_y) at the faces
# x-, x+, y-, y+ of each cell, then the cell's mid-step state
_XM, _XP, _YM, _YP, _MID = 0, 3, 6, 9, 12
_NP = 15
# row_info columns of a corrector pass
_RCMIN, _RCMAX, _RSTAT, _RBAD, _RNEG, _RHELD = 0, 1, 2, 3, 4, 5
_NI = 6


@njit(cache=True, inline="always", error_model="numpy")
def _limited(a, b, th):
    """Generalised minmod of the backward and forward differences ``a``, ``b`` (0 at extrema)."""
    if a * b <= 0.0:
        return 0.0
    c = 0.5 * (a + b)
    if a > 0.0:
        return min(min(th * a, c), th * b)
    return max(max(th * a, c), th * b)


@njit(cache=True, parallel=True, error_model="numpy")
def _velocities(h, hu, hv, U, V, ja, jb, ia, ib):
    """u, v (0 in dry cells) of rows ja..jb-1, columns ia..ib-1: one division per cell, read by
    the reconstruction of the cell and of its four neighbours (branch-free, vectorised)."""
    m = ib - ia
    for j in prange(ja, jb):
        # row views indexed from 0 (sim.godunov._row: plain vector loads and stores)
        hr, ur, vr = _row(h, j, ia, m), _row(hu, j, ia, m), _row(hv, j, ia, m)
        Ur, Vr = _row(U, j, ia, m), _row(V, j, ia, m)
        for q in range(m):
            hc = hr[q]
            wet = hc > H_DRY
            r = 1.0 / (hc if wet else 1.0)
            Ur[q] = ur[q] * r if wet else 0.0
            Vr[q] = vr[q] * r if wet else 0.0


@njit(cache=True, inline="always", error_model="numpy")
def _mu(h, q, rest0, fp):
    """Friction coefficient of a cell of thickness h, momentum magnitude q (sec. 3.2).

    ``rest0``: at rest at the start of the step (and not staying: it starts) -> mu_start(h);
    else eqs 3.5-3.6 at the paper's Fr = |u| / sqrt(g h).
    """
    if rest0:
        return mu_start_nb(h, fp)
    return mu_dynamic_nb(h, (q / h) / math.sqrt(G * h), fp)


@njit(cache=True, parallel=True, error_model="numpy")
def _predict(h, hu, hv, U, V, stay, fo, P, ja, jb, ia, ib, px, py, dt, dx, alpha, k, gsin, gcos, fp, hthin,
             th):
    """Steps 1-2 (reconstruction, Hancock predictor) for rows ja..jb-1, columns ia..ib-1 into P.

    ``U, V``: :func:`_velocities` of these cells and their neighbours. ``P[:, j - ja, i - ia]``
    holds cell (j, i): P covers only the box grown by one.
    """
    ny, nx = h.shape
    lh = 0.5 * dt / dx
    for j in prange(ja, jb):
        jm = _nb(j - 1, ny, py)
        jp = _nb(j + 1, ny, py)
        for i in range(ia, ib):
            hc, uc, vc = h[j, i], U[j, i], V[j, i]
            qxc = hu[j, i]
            qyc = hv[j, i]
            if hc <= H_DRY:
                # dry: no momentum, nothing to reconstruct
                for f in range(5):
                    P[3 * f, j - ja, i - ia] = hc
                    P[3 * f + 1, j - ja, i - ia] = 0.0
                    P[3 * f + 2, j - ja, i - ia] = 0.0
                continue
            rigid = stay[j, i] == 1  # at rest and staying at rest during this step (static_pass)
            first = fo[j, i] == 1    # a posteriori first order (module doc)
            im = _nb(i - 1, nx, px)
            ip = _nb(i + 1, nx, px)
            hw, uw, vw = h[j, im], U[j, im], V[j, im]
            he, ue, ve = h[j, ip], U[j, ip], V[j, ip]
            hs, us, vs = h[jm, i], U[jm, i], V[jm, i]
            hn, un, vn = h[jp, i], U[jp, i], V[jp, i]
            # limited slopes (cell differences); zero at fronts, in films, for first-order cells and
            # in cells held at rest: these are not part of the flow this step, and a flowing cell
            # next to them sees their mean thickness (with their h reconstructed, a few cells next
            # to a deposit kept creeping at ~1e-4 m/s for ever, the face jump too small to stop them)
            dhx = dux = dvx = dhy = duy = dvy = 0.0
            if not first and not rigid and min(min(hw, he), hc) > hthin:
                dhx = _limited(hc - hw, he - hc, th)
                dux = _limited(uc - uw, ue - uc, th)
                dvx = _limited(vc - vw, ve - vc, th)
            if not first and not rigid and min(min(hs, hn), hc) > hthin:
                dhy = _limited(hc - hs, hn - hc, th)
                duy = _limited(uc - us, un - uc, th)
                dvy = _limited(vc - vs, vn - vc, th)
            for attempt in range(2):
                # face values of the primitives, and their momenta
                h0 = hc - 0.5 * dhx
                u0 = uc - 0.5 * dux
                v0 = vc - 0.5 * dvx
                h1 = hc + 0.5 * dhx
                u1 = uc + 0.5 * dux
                v1 = vc + 0.5 * dvx
                h2 = hc - 0.5 * dhy
                u2 = uc - 0.5 * duy
                v2 = vc - 0.5 * dvy
                h3 = hc + 0.5 * dhy
                u3 = uc + 0.5 * duy
                v3 = vc + 0.5 * dvy
                dh = 0.0
                dqx = 0.0
                dqy = 0.0
                if not rigid and not first:
                    # half a step of the conservative equations with the cell's own face values
                    ax0 = h0 * u0
                    ax1 = h1 * u1
                    ay2 = h2 * v2
                    ay3 = h3 * v3
                    dh = -lh * ((ax1 - ax0) + (ay3 - ay2))
                    dqx = -lh * (((alpha * ax1 * u1 + 0.5 * k * h1 * h1) - (alpha * ax0 * u0 + 0.5 * k * h0 * h0))
                                 + (alpha * ay3 * u3 - alpha * ay2 * u2))
                    # each face's flux summed before the difference: the mirror cell (y -> -y) then
                    # computes the exact negation (with the terms in sequence, round-off broke the
                    # symmetry of a centred release by up to 1e-6 of h max in films, at CFL 0.9)
                    dqy = -lh * ((alpha * ax1 * v1 - alpha * ax0 * v0)
                                 + ((alpha * ay3 * v3 + 0.5 * k * h3 * h3) - (alpha * ay2 * v2 + 0.5 * k * h2 * h2)))
                    # half the sources: gravity, then friction (stops, never reverses; start-of-step regime)
                    qx = qxc + dqx + 0.5 * dt * gsin * hc
                    qy = qyc + dqy
                    q0 = math.sqrt(qxc * qxc + qyc * qyc)
                    a = 0.5 * dt * _mu(hc, q0, q0 == 0.0, fp) * gcos * hc
                    qq = math.sqrt(qx * qx + qy * qy)
                    if qq <= a:
                        qx = 0.0
                        qy = 0.0
                    else:
                        f = 1.0 - a / qq
                        qx *= f
                        qy *= f
                    dqx = qx - qxc
                    dqy = qy - qyc
                if min(min(h0, h1), min(h2, h3)) + dh >= 0.0 or attempt == 1:
                    break
                # a face would run dry within the half step: this cell goes first order
                dhx = dux = dvx = dhy = duy = dvy = 0.0
            hm = hc + dh
            if hm > H_DRY and min(min(h0, h1), min(h2, h3)) + dh < 0.5 * hm:
                # a face predicted thinner than half the mean: its velocity advances by the change
                # of the cell's mean velocity, its thickness by the mean's dh (module doc, "Hancock
                # predictor": the mean's dq added to a face much thinner than the mean gave it
                # dq / h_face, 118 m/s). A cell without slopes has every face at the mean: never here
                du = (qxc + dqx) / hm - uc
                dv = (qyc + dqy) / hm - vc
                P[_XM, j - ja, i - ia] = h0 + dh
                P[_XM + 1, j - ja, i - ia] = (h0 + dh) * (u0 + du)
                P[_XM + 2, j - ja, i - ia] = (h0 + dh) * (v0 + dv)
                P[_XP, j - ja, i - ia] = h1 + dh
                P[_XP + 1, j - ja, i - ia] = (h1 + dh) * (u1 + du)
                P[_XP + 2, j - ja, i - ia] = (h1 + dh) * (v1 + dv)
                P[_YM, j - ja, i - ia] = h2 + dh
                P[_YM + 1, j - ja, i - ia] = (h2 + dh) * (u2 + du)
                P[_YM + 2, j - ja, i - ia] = (h2 + dh) * (v2 + dv)
                P[_YP, j - ja, i - ia] = h3 + dh
                P[_YP + 1, j - ja, i - ia] = (h3 + dh) * (u3 + du)
                P[_YP + 2, j - ja, i - ia] = (h3 + dh) * (v3 + dv)
            else:
                P[_XM, j - ja, i - ia] = h0 + dh
                P[_XM + 1, j - ja, i - ia] = h0 * u0 + dqx
                P[_XM + 2, j - ja, i - ia] = h0 * v0 + dqy
                P[_XP, j - ja, i - ia] = h1 + dh
                P[_XP + 1, j - ja, i - ia] = h1 * u1 + dqx
                P[_XP + 2, j - ja, i - ia] = h1 * v1 + dqy
                P[_YM, j - ja, i - ia] = h2 + dh
                P[_YM + 1, j - ja, i - ia] = h2 * u2 + dqx
                P[_YM + 2, j - ja, i - ia] = h2 * v2 + dqy
                P[_YP, j - ja, i - ia] = h3 + dh
                P[_YP + 1, j - ja, i - ia] = h3 * u3 + dqx
                P[_YP + 2, j - ja, i - ia] = h3 * v3 + dqy
            P[_MID, j - ja, i - ia] = hc + dh
            P[_MID + 1, j - ja, i - ia] = qxc + dqx
            P[_MID + 2, j - ja, i - ia] = qyc + dqy


@njit(cache=True, parallel=True, error_model="numpy")
def _fluxes(h, stay, P, oj, oi, FX, GY, j0, j1, i0, i1, px, py, alpha, k, hg_min):
    """HLL fluxes between predicted face values: x-faces of rows j0..j1-1, y-face rows j0..j1.

    ``FX[:, j - j0, q]`` is the face west of column i0 + q (q = 0..m); ``GY[:, r, q]`` the face
    between rows j0 + r - 1 and j0 + r; cell (j, i) of P is ``P[:, j - oj, i - oi]``. No mass
    through a face whose two cells stay (or are dry). Beyond an open edge the ghost is the
    edge cell's face state times ``g`` of :func:`sim.godunov._ghost_cell`, from the start-of-step
    thickness ``h``.
    """
    ny, nx = stay.shape
    m = i1 - i0
    for r in prange(j1 - j0 + 1):
        j = j0 + r
        jr = _nb(j, ny, py)
        jl = _nb(j - 1, ny, py)
        for q in range(m):
            i = i0 + q
            # y-face: normal momentum q_y, tangential q_x -> (mass, y-momentum, x-momentum)
            a = jl - oj
            b = jr - oj
            c = i - oi
            hl, qnl, qtl = P[_YP, a, c], P[_YP + 2, a, c], P[_YP + 1, a, c]
            hr, qnr, qtr = P[_YM, b, c], P[_YM + 2, b, c], P[_YM + 1, b, c]
            if not py and j == 0:  # open edge: the ghost, outflow only (sim.godunov module doc)
                _, g = _ghost_cell(h[0, i], h[min(1, ny - 1), i], hg_min)
                hl, qnl, qtl = hl * g, -abs(qnl) * g, qtl * g
            if not py and j == ny:
                _, g = _ghost_cell(h[ny - 1, i], h[max(ny - 2, 0), i], hg_min)
                hr, qnr, qtr = hr * g, abs(qnr) * g, qtr * g
            f0, f1, f2 = _hll(hl, qnl, qtl, hr, qnr, qtr, alpha, k, stay[jl, i] == 1 and stay[jr, i] == 1)
            GY[0, r, q] = f0
            GY[1, r, q] = f1
            GY[2, r, q] = f2
        if j < j1:
            for q in range(m + 1):
                il = _nb(i0 + q - 1, nx, px)
                ir = _nb(i0 + q, nx, px)
                a = j - oj
                b = il - oi
                c = ir - oi
                hl, qnl, qtl = P[_XP, a, b], P[_XP + 1, a, b], P[_XP + 2, a, b]
                hr, qnr, qtr = P[_XM, a, c], P[_XM + 1, a, c], P[_XM + 2, a, c]
                if not px and i0 + q == 0:
                    _, g = _ghost_cell(h[j, 0], h[j, min(1, nx - 1)], hg_min)
                    hl, qnl, qtl = hl * g, -abs(qnl) * g, qtl * g
                if not px and i0 + q == nx:
                    _, g = _ghost_cell(h[j, nx - 1], h[j, max(nx - 2, 0)], hg_min)
                    hr, qnr, qtr = hr * g, abs(qnr) * g, qtr * g
                f0, f1, f2 = _hll(hl, qnl, qtl, hr, qnr, qtr, alpha, k, stay[j, il] == 1 and stay[j, ir] == 1)
                FX[0, r, q] = f0
                FX[1, r, q] = f1
                FX[2, r, q] = f2


@njit(cache=True, parallel=True, error_model="numpy")
def _correct(h, hu, hv, stay, P, oj, oi, FX, GY, hn, hun, hvn, info, j0, j1, i0, i1, px, py, dt, dx, gsin, gcos,
             fp, hthin):
    """Step 3: conservative update with mid-step sources, friction, thin films, dry cells.

    ``info[j - j0]``: first and last changed column (nx, -1 if none), status (1 non-finite),
    column of the bad cell, 1 if a cell came out with h < 0, 1 if a cell was held (below).
    A cell at rest at the start that static_pass let start (first order's force above
    mu_start) but whose friction impulse here holds it at rest (the second-order force is
    below mu_start) is marked ``stay = 2``: it did not start, and :func:`_step` redoes the
    step with it staying, else HLL's diffusion would move mass between cells at rest.
    A cell dry at the start takes no momentum through a face that carries no mass (to a
    neighbour that stays too: module doc, "Fronts next to cells at rest").
    """
    ny, nx = h.shape
    lam = dt / dx
    ht2 = hthin * hthin
    for j in prange(j0, j1):
        r = j - j0
        cmin = nx
        cmax = -1
        status = 0
        bad = -1
        neg = 0
        held = 0
        for q in range(i1 - i0):
            i = i0 + q
            hc = h[j, i]
            qxc = hu[j, i]
            qyc = hv[j, i]
            wet0 = hc > H_DRY
            hnew = hc - lam * (FX[0, r, q + 1] - FX[0, r, q]) - lam * (GY[0, r + 1, q] - GY[0, r, q])
            # faces' weights in the momentum update: 1, except for a cell dry at the start (it
            # stays), whose faces to a neighbour that stays (dry, or wet and held at rest) carry no
            # mass; the momentum HLL puts through such a face (half the resting neighbour's
            # pressure, k h^2 / 4) has no mass to push, and with a film brought in through another
            # face it gave that film 2-26 m/s (module doc)
            ww = we = wn = ws = 1.0
            if not wet0:
                if stay[j, _nb(i - 1, nx, px)] == 1:
                    ww = 0.0
                if stay[j, _nb(i + 1, nx, px)] == 1:
                    we = 0.0
                if stay[_nb(j - 1, ny, py), i] == 1:
                    wn = 0.0
                if stay[_nb(j + 1, ny, py), i] == 1:
                    ws = 0.0
            qx = qxc - lam * (we * FX[1, r, q + 1] - ww * FX[1, r, q]) - lam * (ws * GY[2, r + 1, q]
                                                                          - wn * GY[2, r, q])
            qy = qyc - lam * (we * FX[2, r, q + 1] - ww * FX[2, r, q]) - lam * (ws * GY[1, r + 1, q]
                                                                          - wn * GY[1, r, q])
            if wet0:
                hm = P[_MID, j - oj, i - oi]
                qm = math.sqrt(P[_MID + 1, j - oj, i - oi] ** 2 + P[_MID + 2, j - oj, i - oi] ** 2)
                rest0 = qxc == 0.0 and qyc == 0.0
                if not hm > H_DRY:  # (cannot happen with h >= 0 faces; start-of-step state then)
                    hm = hc
                    qm = math.sqrt(qxc * qxc + qyc * qyc)
                # gravity at mid-step, then the friction impulse: stops, never reverses
                qx += dt * gsin * hm
                a = dt * _mu(hm, qm, rest0 or qm == 0.0, fp) * gcos * hm
                qq = math.sqrt(qx * qx + qy * qy)
                if qq <= a:
                    qx = 0.0
                    qy = 0.0
                    if rest0 and stay[j, i] == 0:
                        stay[j, i] = 2
                        held = 1
                elif qq > 0.0:
                    f = 1.0 - a / qq
                    qx *= f
                    qy *= f
            if hnew < hthin and hnew > H_DRY:
                # thin film: desingularised velocity u = 2 h q / (h^2 + hthin^2) (as first order)
                f = 2.0 * hnew * hnew / (hnew * hnew + ht2)
                qx *= f
                qy *= f
            # moves unless (nearly) dry now or held at rest by the static rule; NaN h counts as moving
            moving = not (hnew <= H_DRY) and not (stay[j, i] == 1 and wet0)
            if not moving:
                qx = 0.0
                qy = 0.0
            if not abs(hnew) < math.inf or (moving and not (abs(qx) < math.inf and abs(qy) < math.inf)):
                status = 1
                bad = i
            if hnew < 0.0:
                neg = 1
            hn[j, i] = hnew
            hun[j, i] = qx
            hvn[j, i] = qy
            if qx != 0.0 or qy != 0.0 or hnew != hc:
                cmin = min(cmin, i)
                cmax = max(cmax, i)
        info[r, _RCMIN] = cmin
        info[r, _RCMAX] = cmax
        info[r, _RSTAT] = status
        info[r, _RBAD] = bad
        info[r, _RNEG] = neg
        info[r, _RHELD] = held


@njit(cache=True, error_model="numpy")
def _step(h, hu, hv, stay, hn, hun, hvn, U, V, fo, info, j0, j1, i0, i1, px, py, dt, dx, alpha, k,
          gsin, gcos, fp, th, hg_min):
    """One MUSCL-Hancock step on the box into (hn, hun, hvn); ``stay`` from static_pass.

    Returns (status: 0 ok, 1 non-finite, 2 negative; bad row; bad column; cells redone at
    first order).
    """
    ny, nx = h.shape
    hthin = H_THIN if alpha == 1.0 else H_THIN_ALPHA
    ja = max(j0 - 1, 0) if not py else 0
    jb = min(j1 + 1, ny) if not py else ny
    ia = max(i0 - 1, 0) if not px else 0
    ib = min(i1 + 1, nx) if not px else nx
    for j in range(ja, jb):
        for i in range(ia, ib):
            fo[j, i] = 0
            # the ring just outside the box is not updated: its cells are at rest and unchanged
            # (all within 3 of no change), so they stay, whatever first order's static_pass says
            # of one that this scheme's friction held (see _correct); a face to them carries no
            # mass from a staying cell, and none is lost out of the box
            if (j < j0 or j >= j1 or i < i0 or i >= i1) and hu[j, i] == 0.0 and hv[j, i] == 0.0:
                stay[j, i] = 1
    nfo = 0
    # scratch for the active box only (a small mass on a large grid costs what the mass needs)
    P = np.empty((_NP, jb - ja, ib - ia))
    FX = np.empty((3, j1 - j0, i1 - i0 + 1))
    GY = np.empty((3, j1 - j0 + 1, i1 - i0))
    # velocities of the box grown by two (the reconstruction of the ring reads one cell further)
    _velocities(h, hu, hv, U, V, max(ja - 1, 0), min(jb + 1, ny), max(ia - 1, 0), min(ib + 1, nx))
    while True:
        _predict(h, hu, hv, U, V, stay, fo, P, ja, jb, ia, ib, px, py, dt, dx, alpha, k, gsin, gcos, fp, hthin,
                 th)
        _fluxes(h, stay, P, ja, ia, FX, GY, j0, j1, i0, i1, px, py, alpha, k, hg_min)
        _correct(h, hu, hv, stay, P, ja, ia, FX, GY, hn, hun, hvn, info, j0, j1, i0, i1, px, py, dt, dx, gsin, gcos,
                 fp, hthin)
        for r in range(j1 - j0):
            if info[r, _RSTAT] != 0:
                return 1, j0 + r, int(info[r, _RBAD]), nfo
        redo = False
        for r in range(j1 - j0):
            if info[r, _RHELD] != 0:
                j = j0 + r
                for i in range(i0, i1):
                    if stay[j, i] == 2:
                        stay[j, i] = 1
                redo = True
            if info[r, _RNEG] == 0:
                continue
            j = j0 + r
            jm = _nb(j - 1, ny, py)
            jp = _nb(j + 1, ny, py)
            for i in range(i0, i1):
                if hn[j, i] >= -NEG_TOL:
                    if hn[j, i] < 0.0:
                        hn[j, i] = 0.0  # round-off, as first order
                    continue
                im = _nb(i - 1, nx, px)
                ip = _nb(i + 1, nx, px)
                # a blow-up only if this value was computed at first order: by the flags of the
                # pass that computed it (1), not by those this check sets (2) for the next pass. At
                # an edge a cell is its own neighbour, and the flags its neighbours' checks had
                # just set made a second-order value look first order (a false blow-up)
                if fo[j, i] == 1 and fo[j, im] == 1 and fo[j, ip] == 1 and fo[jm, i] == 1 and fo[jp, i] == 1:
                    return 2, j, i, nfo  # negative at first order: a blow-up
                for jj, ii in ((j, i), (j, im), (j, ip), (jm, i), (jp, i)):
                    if fo[jj, ii] == 0:
                        fo[jj, ii] = 2
                        nfo += 1
                redo = True
        if not redo:
            return 0, -1, -1, nfo
        for j in range(ja, jb):
            for i in range(ia, ib):
                if fo[j, i] == 2:
                    fo[j, i] = 1


@njit(cache=True, error_model="numpy")
def _cfl_step(smax, gsin, cfl, dx, dt_max):
    """The time step (s) whose Courant number, with the wave speeds of the mid-step states, is cfl.

    The corrector's fluxes are those of the predicted mid-step states, and gravity adds up to
    ``g sin(theta) dt / 2`` to their speed (friction only slows them): ``(smax + gsin dt / 2) dt
    = cfl dx``. The start-of-step speeds alone allowed steps of 0.1 s on a thin, slow film
    at 28 deg, whose predicted speeds then crossed five cells a step (module doc, "CFL
    condition"). ``dt_max`` when every cell of the box is dry.
    """
    if smax <= 0.0:
        return dt_max  # every cell of the box dry: nothing moves
    c = cfl * dx
    return 2.0 * c / (smax + math.sqrt(smax * smax + 2.0 * gsin * c))


@njit(cache=True)
def _advance(h, hu, hv, hn, hun, hvn, stay, box, t, t_stop, dt_fixed, cfl, smax, dx, alpha, k, gsin, gcos,
             fp, px, py, active, margin, dt_min, hg_min, th):
    """:func:`advance` with the limiter parameter ``th``."""
    ny, nx = h.shape
    fo = np.zeros((ny, nx), dtype=np.uint8)
    U = np.empty((ny, nx))
    V = np.empty((ny, nx))
    info = np.zeros((ny, _NI))
    n_steps = 0
    cu = 0
    eps = 1e-12 * max(t_stop, 1.0)
    dt = 0.0
    while t < t_stop - eps:
        j0, j1, i0, i1 = box[0], box[1], box[2], box[3]
        if dt_fixed > 0.0:
            dt = dt_fixed
            if dt * smax / dx > 1.0:
                return t, ADV_CFL, smax, n_steps, cu, -1, -1, dt
        else:
            dt = _cfl_step(smax, gsin, cfl, dx, t_stop - t)
            if dt < dt_min:
                return t, ADV_DT_COLLAPSE, smax, n_steps, cu, -1, -1, dt
        if dt > t_stop - t:
            dt = t_stop - t
        static_pass(h, hu, hv, stay, j0, j1, i0, i1, px, py, dt, dx, alpha, k, gsin, gcos, fp, hg_min)
        code, bj, bi, _ = _step(h, hu, hv, stay, hn, hun, hvn, U, V, fo, info, j0, j1, i0, i1, px, py,
                                dt, dx, alpha, k, gsin, gcos, fp, th, hg_min)
        n_steps += 1
        cu += (j1 - j0) * (i1 - i0)
        if code != 0:
            return t, ADV_NONFINITE if code == 1 else ADV_NEGATIVE, smax, n_steps, cu, bj, bi, dt
        rmin = -1
        rmax = -1
        cmin = nx
        cmax = -1
        for r in range(j1 - j0):
            if info[r, _RCMAX] >= 0.0:
                if rmin < 0:
                    rmin = r
                rmax = r
                cmin = min(cmin, int(info[r, _RCMIN]))
                cmax = max(cmax, int(info[r, _RCMAX]))
        if rmax < 0:
            return t, ADV_REST, smax, n_steps, cu, -1, -1, dt
        copy_box(hn, hun, hvn, h, hu, hv, j0, j1, i0, i1)
        t += dt
        if active:
            nj0, nj1 = (0, ny) if py else (max(j0 + rmin - margin, 0), min(j0 + rmax + 1 + margin, ny))
            ni0, ni1 = (0, nx) if px else (max(cmin - margin, 0), min(cmax + 1 + margin, nx))
        else:
            nj0, nj1, ni0, ni1 = 0, ny, 0, nx
        smax = max_speed(h, hu, hv, nj0, nj1, ni0, ni1, alpha, k)
        box[0] = nj0
        box[1] = nj1
        box[2] = ni0
        box[3] = ni1
    return t, ADV_DONE, smax, n_steps, cu, -1, -1, dt


def advance(h, hu, hv, hb, hub, hvb, stay, info, box, t, t_stop, dt_fixed, cfl, smax, dx, alpha, k, gsin,
            gcos, fp, px, py, active, margin, dt_min, hg_min):
    """Second-order steps from t to t_stop (or rest, or failure), (h, hu, hv) updated in place.

    The arguments and the returned tuple are those of :func:`sim.godunov.advance`;
    ``hb, hub, hvb`` (arrays like ``h``) receive each step's new state before it is copied
    back over the active box; ``info`` is not used (kept for the common signature). On a
    failure (h, hu, hv) hold the state at the start of the failed step.

    Returns
    -------
    (t, code, smax, n_steps, cell_updates, bad_row, bad_col, dt)
        As :func:`sim.godunov.advance` (codes ``sim.godunov.ADV_*``).
    """
    return _advance(h, hu, hv, hb, hub, hvb, stay, box, t, t_stop, dt_fixed, cfl, smax, dx, alpha, k, gsin,
                    gcos, fp, px, py, active, margin, dt_min, hg_min, LIMITER_THETA)


def step(h, hu, hv, dt, dx, theta_rad, alpha, K, fp, periodic=(False, False), limiter=LIMITER_THETA,
         ghost_min_m=0.0):
    """One second-order step on whole arrays (tests and checks); new arrays returned.

    Parameters
    ----------
    h, hu, hv : ndarray [ny, nx]
        Thickness (m) and momentum (m^2/s).
    dt, dx : float
        Time step (s) and cell size (m).
    theta_rad : float
        Inclination, rad.
    alpha, K : float
        Model coefficients of eq. 3.2.
    fp : ndarray
        :func:`sim.friction.friction_params`.
    periodic : (bool, bool)
        Periodic along x, along y.
    limiter : float
        Generalised-minmod parameter (``MINMOD`` = 1 or ``MC`` = 2).
    ghost_min_m : float
        The thinnest an open edge's ghost may be (m; :func:`sim.godunov.advance`'s ``hg_min``).

    Returns
    -------
    (h, hu, hv, status, n_first_order)
        ``status`` 0 (ok), 1 (non-finite), 2 (negative thickness); ``n_first_order`` cells
        redone at first order by the positivity fallback.
    """
    h = np.ascontiguousarray(h, dtype=np.float64)
    hu = np.ascontiguousarray(hu, dtype=np.float64)
    hv = np.ascontiguousarray(hv, dtype=np.float64)
    ny, nx = h.shape
    k = K * G * math.cos(theta_rad)
    gsin, gcos = G * math.sin(theta_rad), G * math.cos(theta_rad)
    px, py = bool(periodic[0]), bool(periodic[1])
    stay = np.ones((ny, nx), dtype=np.uint8)
    hn, hun, hvn = h.copy(), hu.copy(), hv.copy()
    with threads_for(ny * nx):
        static_pass(h, hu, hv, stay, 0, ny, 0, nx, px, py, dt, dx, alpha, k, gsin, gcos, fp, ghost_min_m)
        code, _, _, nfo = _step(h, hu, hv, stay, hn, hun, hvn, np.empty((ny, nx)), np.empty((ny, nx)),
                                np.zeros((ny, nx), np.uint8), np.zeros((ny, _NI)),
                                0, ny, 0, nx,
                                px, py, dt, dx, alpha, k, gsin, gcos, fp, float(limiter), ghost_min_m)
    return hn, hun, hvn, code, nfo
