"""First-order Godunov / HLL finite-volume kernel for the depth-averaged equations.

Appendix B of the paper. Conservative variables ``U = (h, h u, h v)`` on square
cells of side ``dx``; fluxes

    G^x = (h u,  alpha h u^2 + K g cos(theta) h^2 / 2,  alpha h u v)
    G^y = (h v,  alpha h u v,  alpha h v^2 + K g cos(theta) h^2 / 2)

(the pressure is counted once, in the flux; the appendix's extra ``-K dh/dx``
source would count it twice). HLL fluxes with the Davis (1988) wave speeds
``S_L = min(0, alpha u_L - c_L, alpha u_R - c_R)``,
``S_R = max(0, alpha u_L + c_L, alpha u_R + c_R)``,
``c = sqrt((alpha^2 - alpha) u^2 + K g cos(theta) h)`` (the eigenvalues of the
flux Jacobian).

Sources: gravity ``g h sin(theta)`` along x (explicit) and the basal friction
``-mu g cos(theta) h u/|u|`` (sec. 3.2) applied as an impulse that can stop a
cell within the step but never reverse it. The regime is decided from the
state at the START of the step:

* a cell at rest (``hu == hv == 0``) stays exactly at rest while the impulse of
  the other forces over the step (gravity + the momentum flux through its
  faces, i.e. the pressure gradient) is at most ``dt mu_start(h) g cos h``
  (eq. 3.7); otherwise it starts with friction ``mu_start(h)``;
* a moving cell feels ``mu(h, Fr)`` of eqs 3.5-3.6 with the paper's
  ``Fr = |u| / sqrt(g h)`` taken at the start of the step.

No mass crosses a face whose two cells are each dry or at rest-and-staying-
at-rest: HLL's numerical diffusion ``-(c/2)(h_R - h_L)`` would otherwise move
mass between motionless cells, and a deposit held by friction would keep
spreading (DESIGN.md, "Known traps"). The momentum flux (the pressure) through
such faces stays.

Open boundaries are a window onto a longer plane; they let mass out, never in. The ghost
beyond an open edge has the edge cell's velocity and its thickness extrapolated linearly
from the cell inside it, ``h_g = min(h_e, max(h_layer, 2 h_e - h_i))``, momentum scaled alike
(``h_layer``, the kernels' ``hg_min``: the static layer of the scene, which the plane beyond
the edge holds too, 0 if none; without it a layer next to a cap spreading towards a lateral
edge drained out sideways below h_stop, QA qa11 F1):
where the thickness falls towards the edge (a front, the tail of a deposit) the ghost is
thinner, so that the pressure drives mass out as the thinner flow beyond the edge would; it
is never thicker than the edge cell, so that no pressure pushes mass in. A plain copy of the
edge cell (zero gradient) has no such pressure: a deposit arriving slowly stopped at the
edge cell and the face between it and its copy, both at rest, carried no mass, so the edge
held the deposit back like a wall (QA: a plane cut 6.6 cm short of the runout let 0.23 % of
the 5.4 % beyond the cut out; the edge cell ended 3.3 mm thick instead of 1.9). A normal
velocity pointing into the domain is mirrored, so that the face carries no mass and acts as
a wall for flow away from it (a plain copy supplies ``h u`` through the face: a box release
touching the upslope edge gained 3.5 times its volume).

Positivity: with the Davis bounds each HLL fan has a non-negative intermediate
depth, so under ``dt (s_x + s_y) / dx <= 1/2`` the update keeps ``h >= 0``;
round-off below ``-NEG_TOL`` is reported as a blow-up, above it clipped to 0.
Cells thinner than ``H_DRY`` carry no momentum; below ``H_THIN`` (1 um; 0.1 mm,
``H_THIN_ALPHA``, when alpha > 1) the velocity is desingularised,
``u = 2 h q / (h^2 + H_THIN^2)`` (Kurganov & Petrova 2007), so that no velocity
blows up in the films numerical diffusion spreads ahead of a front; dry cells
stay exactly 0.0.

alpha > 1 on a dry front: the equations themselves are singular there (in
non-conservative form the momentum equation carries ``(alpha - 1) u^2 d(ln h)/dx``),
and a film running ahead of the front speeds up cell after cell, by up to
alpha each: with the 1 um threshold a film ran at 4 m/s ahead of the medium
cap and the run crawled (the CFL step follows it); with 10 um it still carried
0.7 % of the volume out of the domain; with 0.1 mm the medium cap's deposit
is within 1.5 % of alpha = 1 and the volume stays in the paper's domain, though
a film of about 0.1 mm (under the 0.5 mm deposit contour) still runs ~12 cm
ahead of a small cap's deposit. The paper varied alpha
on the static-layer case (its fig. 8), where there is no dry front.

:func:`advance` runs the steps between two outputs inside Numba (no Python
per step): ``update`` (the static rule and the update, one parallel region) in place on the
active box, next box.

The kernels work on an active box ``[j0, j1) x [i0, i1)`` of rows and columns
and know nothing of files. :func:`step_numpy` is a plain NumPy-vectorised
version of the same scheme on the whole grid (benchmark baseline and a check
of the Numba kernel).
"""

from __future__ import annotations

import contextlib
import math

# how idle OpenMP threads wait between the steps' parallel launches: moire.openmp_wait_defaults
# (the package sim imports moire first, before the OpenMP runtime starts)
import numpy as np
import numba
from numba import njit, prange

from sim.friction import G, mu_dynamic_nb, mu_start_nb

__all__ = [
    "H_DRY",
    "H_THIN",
    "H_THIN_ALPHA",
    "NEG_TOL",
    "STATUS_OK",
    "STATUS_NONFINITE",
    "STATUS_NEGATIVE",
    "max_speed",
    "static_pass",
    "update",
    "copy_box",
    "advance",
    "PARALLEL_MIN_CELLS",
    "threads_for",
    "step_numba",
    "step_numpy",
]

#: Cells thinner than this (m) are dry: no momentum, no mass through faces to resting neighbours.
H_DRY = 1e-9
#: Below this thickness (m) a cell's velocity is desingularised (damped towards 0): thin films.
H_THIN = 1e-6
#: The same for alpha > 1, where the equations are singular at a dry front (module doc):
#: 0.1 mm, a fifth of a bead, below which a depth average means little anyway.
H_THIN_ALPHA = 1e-4
#: Negative thickness beyond this (m) is a blow-up; above it, round-off clipped to 0.
NEG_TOL = 1e-12

STATUS_OK, STATUS_NONFINITE, STATUS_NEGATIVE = 0, 1, 2


@njit(cache=True, inline="always", error_model="numpy")
def _nb(i, n, periodic):
    """Neighbour index: wrap when periodic, else the cell itself (an open edge's ghost is made from
    it: :func:`_neighbour`, :func:`_ghost_column`)."""
    if i < 0:
        return n - 1 if periodic else 0
    if i >= n:
        return 0 if periodic else n - 1
    return i


@njit(cache=True, inline="always", error_model="numpy")
def _ghost_cell(he, hi, hg_min):
    """The ghost beyond an open edge (module doc) as ``(h_g, g)``: the edge cell's ``he``
    extrapolated linearly from its inner neighbour's ``hi``, within [hg_min, he] (``hg_min``:
    the layer the plane beyond holds, 0 if none; he itself where he < hg_min), and
    ``g = h_g / h_e`` (0 when the ghost is dry), which scales the edge cell's momentum to the
    ghost's (the edge cell's velocity)."""
    hg = min(he, max(hg_min, max(0.0, 2.0 * he - hi)))
    return hg, (hg / he if hg > H_DRY else 0.0)


# _neighbour and _ghost_column are not inlined: inlined at their six call sites they doubled the
# compile time of update (16 s -> 34 s); they run for resting cells and edge columns only
@njit(cache=True, error_model="numpy")
def _neighbour(h, hu, hv, j, i, dj, di, ny, nx, px, py, hg_min):
    """State (h, q_x, q_y) beside cell (j, i) in the direction (dj, di): the neighbouring cell,
    the wrapped one (periodic), or the ghost beyond an open edge (module doc)."""
    jn, i_n = j + dj, i + di
    jj, ii = _nb(jn, ny, py), _nb(i_n, nx, px)
    if jj == jn and ii == i_n or (px and di != 0) or (py and dj != 0):
        return h[jj, ii], hu[jj, ii], hv[jj, ii]
    he, hi = h[j, i], h[_nb(j - dj, ny, py), _nb(i - di, nx, px)]
    hg, g = _ghost_cell(he, hi, hg_min)
    return hg, hu[j, i] * g, hv[j, i] * g


@njit(cache=True, inline="always", error_model="numpy")
def _outflow(P, fq, fu, sign, lo, hi):
    """Open-boundary ghost (module doc): normal momentum (field fq) and velocity (fu) of columns
    lo..hi-1 of P set to ``sign * |value|``: -1 beyond a west or north edge, +1 beyond an east
    or south edge (an inward value is mirrored, an outward one kept)."""
    for c in range(lo, hi):
        P[fq, c] = sign * abs(P[fq, c])
        P[fu, c] = sign * abs(P[fu, c])


@njit(cache=True, inline="always", error_model="numpy")
def _hll(hL, qnL, qtL, hR, qnR, qtR, alpha, k, no_mass):
    """HLL flux through a face with normal n (q_n normal, q_t tangential momentum).

    k = K g cos(theta). Returns (mass, normal momentum, tangential momentum) fluxes.
    """
    if hL > H_DRY:
        unL = qnL / hL
        utL = qtL / hL
    else:
        unL = 0.0
        utL = 0.0
    if hR > H_DRY:
        unR = qnR / hR
        utR = qtR / hR
    else:
        unR = 0.0
        utR = 0.0
    a2 = alpha * alpha - alpha
    cL = math.sqrt(a2 * unL * unL + k * hL)
    cR = math.sqrt(a2 * unR * unR + k * hR)
    sl = min(0.0, min(alpha * unL - cL, alpha * unR - cR))
    sr = max(0.0, max(alpha * unL + cL, alpha * unR + cR))
    den = sr - sl
    if den <= 0.0:
        return 0.0, 0.0, 0.0
    inv = 1.0 / den
    pL = 0.5 * k * hL * hL
    pR = 0.5 * k * hR * hR
    fL1 = alpha * qnL * unL + pL
    fR1 = alpha * qnR * unR + pR
    fL2 = alpha * qnL * utL
    fR2 = alpha * qnR * utR
    ss = sl * sr
    f1 = (sr * fL1 - sl * fR1 + ss * (qnR - qnL)) * inv
    f2 = (sr * fL2 - sl * fR2 + ss * (qtR - qtL)) * inv
    if no_mass:
        f0 = 0.0
    else:
        f0 = (sr * qnL - sl * qnR + ss * (hR - hL)) * inv
    return f0, f1, f2


@njit(cache=True, inline="always", error_model="numpy")
def _row(a, j, i0, m):
    """Columns i0 .. i0+m-1 of row j as a contiguous view, to be indexed from 0.

    The vectorised loops index these views by their loop counter: an index such as i0 + q,
    whose sign LLVM cannot prove, keeps Numba's wrap-around of negative indices in the
    loop, and each load or store then becomes a gather or scatter (4 scatters and 12
    gathers per row step: one thread did 80 instead of 92 million cell updates per second).
    """
    return a[j, i0:i0 + m]


@njit(cache=True, inline="always", error_model="numpy")
def _row_max(v, m):
    """Largest of v[0:m] (all >= +0.0 or NaN), as int64 bits: the order of non-negative doubles
    is that of their bits, and an integer max vectorises where a float one does not."""
    b = 0
    for q in range(m):
        b = max(b, v[q])
    return b


@njit(cache=True, error_model="numpy")
def _speed_rect(h, hu, hv, j0, j1, i0, i1, alpha, k, buf):
    """Largest s_x + s_y (m/s) over rows j0..j1-1, columns i0..i1-1, one thread.

    ``buf``: float64 scratch of at least i1 - i0 values. Branch-free rows (vectorised); the
    row maximum is the integer maximum of the bits of the (non-negative) speeds.
    """
    a2 = alpha * alpha - alpha
    m = i1 - i0
    bi = buf.view(np.int64)
    best = 0
    for j in range(j0, j1):
        hr, ur, vr = _row(h, j, i0, m), _row(hu, j, i0, m), _row(hv, j, i0, m)
        for q in range(m):
            hc = hr[q]
            wet = hc > H_DRY
            r = 1.0 / (hc if wet else 1.0)
            u = ur[q] * r
            v = vr[q] * r
            s = (alpha * abs(u) + math.sqrt(a2 * u * u + k * hc)) + (alpha * abs(v) + math.sqrt(a2 * v * v + k * hc))
            buf[q] = s if wet else 0.0
        best = max(best, _row_max(bi, m))
    out = np.empty(1, dtype=np.int64)
    out[0] = best
    return out.view(np.float64)[0]


@njit(cache=True, parallel=True, error_model="numpy")
def max_speed(h, hu, hv, j0, j1, i0, i1, alpha, k):
    """Largest s_x + s_y over the box, m/s (the CFL condition reads dt * this / dx <= cfl)."""
    n = j1 - j0
    nblk = max(min(n, 16), 1)
    best = np.zeros(nblk)
    for b in prange(nblk):
        buf = np.empty(max(i1 - i0, 1))
        best[b] = _speed_rect(h, hu, hv, j0 + (n * b) // nblk, j0 + (n * (b + 1)) // nblk, i0, i1, alpha, k, buf)
    return best.max()


@njit(cache=True, inline="always", error_model="numpy")
def _provisional(h, hu, hv, j, i, ny, nx, px, py, dt, dx, alpha, k, gsin, hg_min):
    """Momentum (q_x*, q_y*) after fluxes and gravity, before friction (mass fluxes not needed).

    Called for cells at rest, whose ghosts (open edges) are at rest too: no outflow mirror needed.
    """
    hc, uc, vc = h[j, i], hu[j, i], hv[j, i]
    hw, uw, vw = _neighbour(h, hu, hv, j, i, 0, -1, ny, nx, px, py, hg_min)
    he, ue, ve = _neighbour(h, hu, hv, j, i, 0, 1, ny, nx, px, py, hg_min)
    hn, un, vn = _neighbour(h, hu, hv, j, i, -1, 0, ny, nx, px, py, hg_min)
    hs, us, vs = _neighbour(h, hu, hv, j, i, 1, 0, ny, nx, px, py, hg_min)
    _, fw1, fw2 = _hll(hw, uw, vw, hc, uc, vc, alpha, k, True)
    _, fe1, fe2 = _hll(hc, uc, vc, he, ue, ve, alpha, k, True)
    _, gs1, gs2 = _hll(hn, vn, un, hc, vc, uc, alpha, k, True)
    _, gn1, gn2 = _hll(hc, vc, uc, hs, vs, us, alpha, k, True)
    lam = dt / dx
    qx = uc - lam * (fe1 - fw1) - lam * (gn2 - gs2) + dt * gsin * hc
    qy = vc - lam * (fe2 - fw2) - lam * (gn1 - gs1)
    return qx, qy


@njit(cache=True, parallel=True, error_model="numpy")
def static_pass(h, hu, hv, stay, j0, j1, i0, i1, px, py, dt, dx, alpha, k, gsin, gcos, fp, hg_min):
    """Mark the cells that count as motionless for the faces during this step.

    ``stay[j, i] = 1`` for dry cells and for cells at rest at the start of the
    step that stay at rest (eq. 3.7: the impulse of the other forces over dt is
    at most ``dt mu_start(h) g cos(theta) h``); 0 otherwise. Works on the box
    grown by one cell so that the faces on its edges see their outer cell.
    :func:`update` applies the same rule itself (row by row, in its parallel loop); this
    pass gives the flags to a caller that needs them.
    """
    ny, nx = h.shape
    ja = max(j0 - 1, 0)
    jb = min(j1 + 1, ny)
    ia = max(i0 - 1, 0)
    ib = min(i1 + 1, nx)
    for j in prange(ja, jb):
        # branch-free first sweep (vectorised): dry cells stay, moving cells do not; a second,
        # scalar sweep only in rows that hold a wet cell at rest (a flowing layer has none)
        rest = 0
        w = ib - ia
        hr, ur, vr, sr = _row(h, j, ia, w), _row(hu, j, ia, w), _row(hv, j, ia, w), _row(stay, j, ia, w)
        for q in range(w):
            dry = hr[q] <= H_DRY
            still = (ur[q] == 0.0) & (vr[q] == 0.0)
            sr[q] = 1 if dry else 0
            rest |= 1 if (still and not dry) else 0
        if rest != 0:
            for i in range(ia, ib):
                hc = h[j, i]
                if hc > H_DRY and hu[j, i] == 0.0 and hv[j, i] == 0.0:
                    qx, qy = _provisional(h, hu, hv, j, i, ny, nx, px, py, dt, dx, alpha, k, gsin, hg_min)
                    lim = dt * mu_start_nb(hc, fp) * gcos * hc
                    stay[j, i] = 1 if qx * qx + qy * qy <= lim * lim else 0


# Row buffers are structure-of-arrays P[field, column] so that each of the loops below runs
# over contiguous columns with no branch but selects and LLVM can vectorise it (AVX2/AVX-512:
# the divisions and square roots, which dominate, then run 4-8 at a time). Fields:
# h, q_x, q_y, u, v, c_x, c_y, stay flag, sqrt(K g cos(theta) h) (alpha = 1: also c_x and c_y,
# which _prim_row then does not store)
_H, _QX, _QY, _U, _V, _CX, _CY, _ST, _CK = 0, 1, 2, 3, 4, 5, 6, 7, 8
_NF = 9
# fields of the cell-update work row: new h, provisional q_x, q_y, mu = MN / MD as (MN, MD),
# status code, s_x + s_y
_WH, _WX, _WY, _WM, _WD, _WC, _WS = 0, 1, 2, 3, 4, 5, 6
_NW = 7


@njit(cache=True, inline="always", error_model="numpy")
def _hll_v(hL, qnL, qtL, unL, utL, cL, sL, hR, qnR, qtR, unR, utR, cR, sR, alpha, k):
    """:func:`_hll` on precomputed primitives (u_n, u_t, c, stay flag) of both sides.

    The same arithmetic as :func:`_hll` but branch-free (selects), so that a loop over a
    row of faces vectorises. ``den <= 0`` (both sides dry) gives zero fluxes as in
    :func:`_hll`; a NaN ``den`` still propagates (blow-up detection). The mass flux is 0
    when both stay flags are 1 (DESIGN.md "Known traps").
    """
    sl = min(0.0, min(alpha * unL - cL, alpha * unR - cR))
    sr = max(0.0, max(alpha * unL + cL, alpha * unR + cR))
    den = sr - sl
    none = den <= 0.0
    inv = 1.0 / (1.0 if none else den)
    fL1 = alpha * qnL * unL + 0.5 * k * hL * hL
    fR1 = alpha * qnR * unR + 0.5 * k * hR * hR
    ss = sl * sr
    f1 = (sr * fL1 - sl * fR1 + ss * (qnR - qnL)) * inv
    f2 = (sr * alpha * qnL * utL - sl * alpha * qnR * utR + ss * (qtR - qtL)) * inv
    f0 = (sr * qnL - sl * qnR + ss * (hR - hL)) * inv
    f0 = 0.0 if (none | ((sL == 1.0) & (sR == 1.0))) else f0
    f1 = 0.0 if none else f1
    f2 = 0.0 if none else f2
    return f0, f1, f2


@njit(cache=True, inline="always", error_model="numpy")
def _put(P, q, hc, a, b, c, a2, k):
    """Column q of a row buffer from the state (h, q_x, q_y) = (hc, a, b) and c = sqrt(k h):
    the primitives and wave speeds the faces use (see _prim_row). Returns whether it is wet."""
    wet = hc > H_DRY
    r = 1.0 / (hc if wet else 1.0)
    u = a * r if wet else 0.0
    v = b * r if wet else 0.0
    P[_H, q] = hc
    P[_QX, q] = a
    P[_QY, q] = b
    P[_U, q] = u
    P[_V, q] = v
    P[_CX, q] = math.sqrt(a2 * u * u + k * hc)
    P[_CY, q] = math.sqrt(a2 * v * v + k * hc)
    P[_CK, q] = c
    return wet


@njit(cache=True, inline="always", error_model="numpy")
def _prim_one(h, hu, hv, ck, j, i, a2, k, P, q):
    """Primitive values of cell (j, i) into column q of P (ghost cells; see _prim_row).

    Returns 1 if the cell is wet and at rest (its stay flag is then the static rule's).
    """
    a = hu[j, i]
    b = hv[j, i]
    wet = _put(P, q, h[j, i], a, b, ck[j, i], a2, k)
    P[_ST, q] = 0.0 if wet else 1.0
    return 1 if (wet & (a == 0.0) & (b == 0.0)) else 0


@njit(cache=True, error_model="numpy")
def _static_row(h, hu, hv, j, i0, m, ny, nx, px, py, dt, dx, alpha, k, gsin, gcos, fp, P, hg_min):
    """Stay flags of the wet cells at rest of row j (columns i0-1 .. i0+m) into P[_ST].

    The static rule of :func:`static_pass` (eq. 3.7, the same arithmetic): a cell at rest
    stays while the impulse of the other forces over dt is at most dt mu_start(h) g cos h.
    Scalar; only called for rows that hold a wet cell at rest (a flowing layer has none).
    """
    for q in range(m + 2):
        i = _nb(i0 - 1 + q, nx, px)
        hc = h[j, i]
        if hc > H_DRY and hu[j, i] == 0.0 and hv[j, i] == 0.0:
            qx, qy = _provisional(h, hu, hv, j, i, ny, nx, px, py, dt, dx, alpha, k, gsin, hg_min)
            lim = dt * mu_start_nb(hc, fp) * gcos * hc
            P[_ST, q] = 1.0 if qx * qx + qy * qy <= lim * lim else 0.0


@njit(cache=True, error_model="numpy")
def _ghost_column(P, q, he, hi, a2, k, hg_min):
    """Column q of a row buffer, which holds an open edge's cell (of thickness he; its inner
    neighbour has hi), made the ghost beyond that edge (module doc; its stay flag is the cell's)."""
    hg, g = _ghost_cell(he, hi, hg_min)
    _put(P, q, hg, P[_QX, q] * g, P[_QY, q] * g, math.sqrt(k * hg), a2, k)


@njit(cache=True, error_model="numpy")
def _ghost_row(P, h, je, ji, i0, m, alpha, k, hg_min):
    """Columns 1..m of a row buffer that holds row je, an open edge, made the ghost row beyond
    it (:func:`_ghost_column`; ji: the row inside)."""
    a2 = alpha * alpha - alpha
    for q in range(1, m + 1):
        _ghost_column(P, q, h[je, i0 + q - 1], h[ji, i0 + q - 1], a2, k, hg_min)


# not inlined: it has three call sites, and inlining each copy (two vectorised loops) doubled
# the compile time of the kernels (26 s -> 50 s, benchmarks/sim_speed.py); a call per row costs nothing measurable
@njit(cache=True, error_model="numpy")
def _prim_row(h, hu, hv, ck, j, i0, m, ny, nx, px, py, dt, dx, alpha, k, gsin, gcos, fp, P, hg_min):
    """Primitive values of row j, columns i0-1 .. i0+m (ghosts mapped), into P[:, 0:m+2].

    u = q / h (0 in dry cells), c = sqrt((alpha^2 - alpha) u^2 + K g cos h): computed once
    per cell and row, used by its four faces. ``ck`` holds sqrt(K g cos(theta) h) of each cell
    (the previous step's pass 3 computed it for the new wave speed: one root per cell saved).
    The stay flag (what :func:`static_pass` decides) is 1 for dry cells and for cells at rest
    that stay at rest, computed here from rows j-1, j, j+1 of (h, hu, hv), which must still
    hold the state at the start of the step (:func:`update` sees to that).
    """
    a2 = alpha * alpha - alpha
    rest = _prim_one(h, hu, hv, ck, j, _nb(i0 - 1, nx, px), a2, k, P, 0)
    rest |= _prim_one(h, hu, hv, ck, j, _nb(i0 + m, nx, px), a2, k, P, m + 1)
    if not px and i0 == 0:
        _ghost_column(P, 0, h[j, 0], h[j, min(1, nx - 1)], a2, k, hg_min)
        _outflow(P, _QX, _U, -1.0, 0, 1)
    if not px and i0 + m == nx:
        _ghost_column(P, m + 1, h[j, nx - 1], h[j, max(nx - 2, 0)], a2, k, hg_min)
        _outflow(P, _QX, _U, 1.0, m + 1, m + 2)
    hr, ur, vr, cr = _row(h, j, i0, m), _row(hu, j, i0, m), _row(hv, j, i0, m), _row(ck, j, i0, m)
    if a2 == 0.0:
        # alpha = 1 (the paper's main case): c_x = c_y = sqrt(k h), no root at all (ck holds it),
        # and stored once (field _CK; fewer stores per cell)
        for q in range(m):
            hc = hr[q]
            a = ur[q]
            b = vr[q]
            wet = hc > H_DRY
            r = 1.0 / (hc if wet else 1.0)
            c = cr[q]
            P[_H, q + 1] = hc
            P[_QX, q + 1] = a
            P[_QY, q + 1] = b
            P[_U, q + 1] = a * r if wet else 0.0
            P[_V, q + 1] = b * r if wet else 0.0
            P[_ST, q + 1] = 0.0 if wet else 1.0
            P[_CK, q + 1] = c  # also c_x and c_y (the flux loops read it for both)
            rest |= 1 if (wet & (a == 0.0) & (b == 0.0)) else 0
    else:
        for q in range(m):
            hc = hr[q]
            a = ur[q]
            b = vr[q]
            wet = hc > H_DRY
            r = 1.0 / (hc if wet else 1.0)
            u = a * r if wet else 0.0
            v = b * r if wet else 0.0
            P[_H, q + 1] = hc
            P[_QX, q + 1] = a
            P[_QY, q + 1] = b
            P[_U, q + 1] = u
            P[_V, q + 1] = v
            P[_CX, q + 1] = math.sqrt(a2 * u * u + k * hc)
            P[_CY, q + 1] = math.sqrt(a2 * v * v + k * hc)
            P[_ST, q + 1] = 0.0 if wet else 1.0
            P[_CK, q + 1] = cr[q]
            rest |= 1 if (wet & (a == 0.0) & (b == 0.0)) else 0
    if rest != 0:
        _static_row(h, hu, hv, j, i0, m, ny, nx, px, py, dt, dx, alpha, k, gsin, gcos, fp, P, hg_min)


@njit(cache=True, inline="always", error_model="numpy")
def _xfluxes(P, m, alpha, k, F, cf):
    """Fluxes through the m+1 x-faces of a row: F[:, f] between columns f and f+1 of P.

    ``cf``: the field of P that holds c_x (_CX; _CK when alpha = 1, where c_x = sqrt(k h)).
    """
    for f in range(m + 1):
        g = f + 1
        f0, f1, f2 = _hll_v(P[_H, f], P[_QX, f], P[_QY, f], P[_U, f], P[_V, f], P[cf, f], P[_ST, f],
                            P[_H, g], P[_QX, g], P[_QY, g], P[_U, g], P[_V, g], P[cf, g], P[_ST, g],
                            alpha, k)
        F[0, f] = f0
        F[1, f] = f1
        F[2, f] = f2


@njit(cache=True, error_model="numpy")
def _yfluxes(PL, PR, m, alpha, k, F, cf):
    """Fluxes through the y-faces between row PL (north, smaller j) and row PR: F[:, q], cell q.

    Normal momentum is q_y, tangential q_x: F = (mass, y-momentum, x-momentum). ``cf``: the
    field that holds c_y (_CY; _CK when alpha = 1).
    """
    for q in range(m):
        c = q + 1
        f0, f1, f2 = _hll_v(PL[_H, c], PL[_QY, c], PL[_QX, c], PL[_V, c], PL[_U, c], PL[cf, c], PL[_ST, c],
                            PR[_H, c], PR[_QY, c], PR[_QX, c], PR[_V, c], PR[_U, c], PR[cf, c], PR[_ST, c],
                            alpha, k)
        F[0, q] = f0
        F[1, q] = f1
        F[2, q] = f2


@njit(cache=True, inline="always", error_model="numpy")
def _cell_pass1(Pc, FX, GS, GN, W, m, lam, dt, gsin, s0, coulomb, ft1, fd21, ft3, fL, fbeta, fcoul):
    """Pass 1 of the cell update (branch-free): new h, provisional momentum, mu as a fraction.

    Returns 1 if a cell of the row is in the low-Froude branch (eq. 3.6, done by pass 2).
    """
    npow = 0
    for q in range(m):
        c = q + 1
        hc = Pc[_H, c]
        uc = Pc[_QX, c]
        vc = Pc[_QY, c]
        W[_WH, q] = hc - lam * (FX[0, c] - FX[0, q]) - lam * (GN[0, q] - GS[0, q])
        # a cell dry at the start takes momentum only through faces that bring it mass: a face to a
        # neighbour that stays carries its pressure (k h^2 / 4) but no mass, and that impulse on a
        # film brought in through another face gave it metres per second (QA: 4.65 m/s in 66 um)
        wet0 = hc > H_DRY
        e, w_, n, s = (wet0 | (FX[0, c] != 0.0)), (wet0 | (FX[0, q] != 0.0)), (wet0 | (GN[0, q] != 0.0)), \
            (wet0 | (GS[0, q] != 0.0))
        W[_WX, q] = uc - lam * ((FX[1, c] if e else 0.0) - (FX[1, q] if w_ else 0.0)) \
            - lam * ((GN[2, q] if n else 0.0) - (GS[2, q] if s else 0.0)) + dt * gsin * hc
        W[_WY, q] = vc - lam * ((FX[2, c] if e else 0.0) - (FX[2, q] if w_ else 0.0)) \
            - lam * ((GN[1, q] if n else 0.0) - (GS[1, q] if s else 0.0))
        # the paper's Froude number |u| / sqrt(g h), from the start of the step, kept as the pair
        # (|u|, sqrt(g h)) so that no division is needed to pick the branch
        u0 = Pc[_U, c]
        v0 = Pc[_V, c]
        au = math.sqrt(u0 * u0 + v0 * v0)
        sg = Pc[_CK, c] * s0
        # mu = t + d21 n / d as the fraction MN / MD = (t d + d21 n) / d, whose division pass 3
        # shares with the friction impulse: mu_start (eq. 3.9) for a cell at rest or Fr = 0,
        # d21 L / (h + L); eq. 3.5 for Fr >= beta, mu_stop(h beta / Fr) = t1 + d21 |u| L / (h beta
        # sqrt(g h) + |u| L); Fr in (0, beta) (eq. 3.6, a power) is left to pass 2
        low0 = ((uc == 0.0) & (vc == 0.0)) | (au <= 0.0)
        d = (hc + fL) if low0 else (hc * fbeta * sg + au * fL)
        n = fd21 * fL if low0 else fd21 * (au * fL)
        t = ft3 if low0 else ft1
        W[_WM, q] = fcoul if coulomb else t * d + n
        W[_WD, q] = 1.0 if coulomb else d
        npow |= 1 if (not coulomb and not low0 and au < fbeta * sg) else 0
    return npow


@njit(cache=True, error_model="numpy")
def _cell_pass2(Pc, W, m, s0, fbeta, fp):
    """Pass 2 (scalar, only for rows that need it): mu of the cells with 0 < Fr < beta (eq. 3.6)."""
    for q in range(m):
        c = q + 1
        uc = Pc[_QX, c]
        vc = Pc[_QY, c]
        u0 = Pc[_U, c]
        v0 = Pc[_V, c]
        au = math.sqrt(u0 * u0 + v0 * v0)
        sg = Pc[_CK, c] * s0
        low0 = ((uc == 0.0) & (vc == 0.0)) | (au <= 0.0)
        if not low0 and au < fbeta * sg:
            W[_WM, q] = mu_dynamic_nb(Pc[_H, c], au / sg, fp)
            W[_WD, q] = 1.0


@njit(cache=True, inline="always", error_model="numpy")
def _cell_pass3(Pc, W, oh, ohu, ohv, ock, i0, m, nx, dt, gcos, hthin, alpha, a2, k, general):
    """Pass 3 of the cell update of :func:`update` (friction, thin films, output, status, speed).

    Branch-free. ``general`` (a constant: :func:`_cell_pass3_a1`, :func:`_cell_pass3_any`) is
    False when alpha = 1 (a2 = 0): one root per cell for the new wave speed instead of two
    (a run-time flag is if-converted by LLVM: the vectorised loop then computes both forms).
    The new (h, q_x, q_y, sqrt(k h)) of column i0 + q go to oh[q], ohu[q], ohv[q], ock[q]
    (views of a row of the output arrays, or a row of :func:`update`'s buffer of deferred rows).
    Returns (first changed column, last changed column, OR of the status codes); the status
    code and the new s_x + s_y of each cell go to W.
    """
    ht2 = hthin * hthin
    cmin = nx
    cmax = -1
    cor = 0
    for q in range(m):
        c = q + 1
        i = i0 + q
        hc = Pc[_H, c]
        wet0 = hc > H_DRY
        hnew = W[_WH, q]
        qx = W[_WX, q]
        qy = W[_WY, q]
        # friction (sec. 3.2): stops the cell within the step, never reverses it: the impulse
        # dt mu g cos h against |q|, with mu = MN / MD (pass 1), as a = dt g cos h MN against
        # b = |q| MD. Thin films: the desingularised velocity u = 2 h q / (h^2 + hthin^2)
        # (Kurganov & Petrova 2007), else with alpha > 1 the momentum flux alpha h u^2 would
        # speed up every thinner cell of a front. One division x = 1 / (b h (h^2 + hthin^2))
        # gives a / b, the factor 2 h^2 / (h^2 + hthin^2) and 1 / h (the new wave speed).
        # b <= 1e-200 is replaced by 1: the cell then stops (a > 0) or keeps q (a = 0) whatever
        # x is, and the product cannot underflow
        qq = math.sqrt(qx * qx + qy * qy)
        a = dt * gcos * hc * W[_WM, q]
        b = qq * W[_WD, q]
        stop = b <= a
        bs = b if b > 1e-200 else 1.0
        wet = hnew > H_DRY
        hs = hnew if wet else 1.0
        h2 = hs * hs + ht2
        hh = hs * h2
        x = 1.0 / (bs * hh)
        f = 1.0 - a * (hh * x)
        qx = qx if not wet0 else (0.0 if stop else qx * f)
        qy = qy if not wet0 else (0.0 if stop else qy * f)
        dd = bs * x  # 1 / (h (h^2 + hthin^2))
        f = 2.0 * (hs * hs * hs) * dd
        thin = hnew < hthin
        qx = qx * f if thin else qx
        qy = qy * f if thin else qy
        # a cell moves unless it is (nearly) dry now or stays at rest (the static rule,
        # decided by _prim_row, as static_pass does); a NaN thickness counts as moving
        dry = hnew <= H_DRY
        moving = not dry and not (Pc[_ST, c] == 1.0 and wet0)
        qx = qx if moving else 0.0
        qy = qy if moving else 0.0
        # status: non-finite (1) or negative beyond round-off (2) thickness, non-finite momentum
        fin = abs(hnew) < math.inf
        code = 1 if not fin else (2 if hnew < -NEG_TOL else 0)
        code = 1 if (moving and not (abs(qx) < math.inf and abs(qy) < math.inf)) else code
        W[_WC, q] = code
        cor |= code
        hnew = 0.0 if hnew < 0.0 else hnew  # round-off below 0 (h >= 0 by the CFL condition)
        oh[q] = hnew
        ohu[q] = qx
        ohv[q] = qy
        # the cell changed (it moves now or its thickness changed): the next active box
        ch = (qx != 0.0) | (qy != 0.0) | (hnew != hc)
        cmin = min(cmin, i if ch else nx)
        cmax = max(cmax, i if ch else -1)
        # s_x + s_y of the new state, for the next CFL step
        r = h2 * dd
        un = qx * r
        vn = qy * r
        c = math.sqrt(k * hnew)
        ock[q] = c
        if not general:
            s = alpha * (abs(un) + abs(vn)) + 2.0 * c
        else:
            s = (alpha * abs(un) + math.sqrt(a2 * un * un + k * hnew)) + \
                (alpha * abs(vn) + math.sqrt(a2 * vn * vn + k * hnew))
        W[_WS, q] = s if wet else 0.0
    return cmin, cmax, cor


# Pass 3 not inlined into update: inlined, with its output rows chosen at run time, the loop no
# longer vectorised (too many run-time alias checks for LLVM)
@njit(cache=True, error_model="numpy")
def _cell_pass3_a1(Pc, W, oh, ohu, ohv, ock, i0, m, nx, dt, gcos, hthin, alpha, k):
    """:func:`_cell_pass3` for alpha = 1."""
    return _cell_pass3(Pc, W, oh, ohu, ohv, ock, i0, m, nx, dt, gcos, hthin, alpha, 0.0, k, False)


@njit(cache=True, error_model="numpy")
def _cell_pass3_any(Pc, W, oh, ohu, ohv, ock, i0, m, nx, dt, gcos, hthin, alpha, a2, k):
    """:func:`_cell_pass3` for any alpha."""
    return _cell_pass3(Pc, W, oh, ohu, ohv, ock, i0, m, nx, dt, gcos, hthin, alpha, a2, k, True)


#: Boxes smaller than this (cells) are stepped on one thread: below it a parallel launch costs
#: more than it saves (and far more on a loaded machine, where a second core is not free).
#: :func:`update` steps them as one block (sim.run and step_numba give them one thread).
PARALLEL_MIN_CELLS = 65536


@njit(cache=True, inline="always", error_model="numpy")
def _deferred(j, ja, jb):
    """Slot (0-3) in update's buffer of row j of the block [ja, jb), or -1 if written directly.

    The two first and two last rows of each block are deferred: the blocks next to it read
    them (its halo rows and their neighbours, for the static rule) while it runs.
    """
    if j - ja < 2:
        return j - ja
    if jb - j <= 2:
        return 4 - (jb - j)
    return -1


@njit(cache=True, parallel=True, error_model="numpy")
def update(h, hu, hv, hn, hun, hvn, ck, j0, j1, i0, i1, px, py, dt, dx, alpha, k, gsin, gcos, fp,
           row_info, hg_min):
    """One first-order step on the box, from (h, hu, hv) into (hn, hun, hvn): the static rule
    (what :func:`static_pass` decides) and the update, in one parallel region.

    ``ck[j, i]`` must hold ``sqrt(k h[j, i])`` (k = K g cos(theta)) for the cells the step
    reads (box grown by one); it receives the same of (hn) over the box, so that a caller
    stepping on keeps it (:func:`advance` fills it once per call).

    Rows are cut into blocks (a prange over them); within a block each face
    flux is computed once (the flux through the face between rows j and j+1
    is kept for row j+1) from primitive values computed once per cell, with
    the cell's stay flag (:func:`_prim_row`).
    (hn, hun, hvn) may be (h, hu, hv) themselves (in-place step, as :func:`advance`
    does): a block writes a row only after it has read the rows next to it, and it
    keeps its two first and two last rows in a buffer (copied out after the parallel
    loop), so that the rows it reads from its neighbours -- their halo rows and the
    rows next to those, for the static rule -- still hold the start of the step.
    One parallel launch per step: on a 256^2 grid a launch and join cost as much as
    a few rows. Per row: primitives and stay flags of the next row, the x-face and the
    y-face fluxes, the cell update in three passes (branch-free, vectorised loops but
    for pass 2).
    ``row_info[j - j0]`` receives per row: [max s_x + s_y of the new state,
    first changed column, last changed column (-1 if none), status, column of
    a bad cell]. A cell "changed" when it moves at the end of the step or its
    thickness changed.
    """
    ny, nx = h.shape
    lam = dt / dx
    a2 = alpha * alpha - alpha
    hthin = H_THIN if alpha == 1.0 else H_THIN_ALPHA
    s0 = math.sqrt(G / k)  # sqrt(g h) = s0 sqrt(k h)
    m = i1 - i0
    nrows = j1 - j0
    # blocks of >= 128 rows (at least 4 blocks, so that up to 4 threads share a small grid):
    # a prange's iterations are split statically between the threads, and each block costs
    # its two halo rows of primitives and one row of y-faces again, and four deferred rows to
    # copy out. The count does not depend on the threads (a jitted get_num_threads keeps a
    # kernel out of the cache)
    nblk = min(nrows, max(4, min(nrows // 128, 64)))
    if nrows * m < PARALLEL_MIN_CELLS:
        nblk = 1  # stepped on one thread (PARALLEL_MIN_CELLS): no block edges to pay for
    # friction parameters (friction_params layout) as scalars, for the vectorised pass
    coulomb = fp[0] != 0.0
    ft1 = fp[1]
    fd21 = fp[2] - fp[1]
    ft3 = fp[3]
    fL = fp[4]
    fbeta = fp[5]
    fcoul = fp[7]
    # the fields of the row buffers that hold c_x, c_y (_prim_row)
    cfx = _CK if a2 == 0.0 else _CX
    cfy = _CK if a2 == 0.0 else _CY
    # the deferred rows of each block: (h, q_x, q_y, sqrt(k h)) of its rows ja, ja+1, jb-2, jb-1
    dfr = np.empty((nblk, 4, 4, max(m, 1)))
    for b in prange(nblk):
        ja = j0 + (nrows * b) // nblk
        jb = j0 + (nrows * (b + 1)) // nblk
        Pc = np.empty((_NF, m + 2))  # row j
        Ps = np.empty((_NF, m + 2))  # row j+1 (row ja-1 at the start)
        FX = np.empty((3, m + 1))  # x-faces of row j
        GS = np.empty((3, m))  # y-faces j-1/2 (between rows j-1 and j)
        GN = np.empty((3, m))  # y-faces j+1/2
        W = np.empty((_NW, m))  # per-cell work row of the cell update (fields _W*)
        WSi = W[_WS].view(np.int64)
        bits = np.empty(1, dtype=np.int64)
        fbits = bits.view(np.float64)
        _prim_row(h, hu, hv, ck, _nb(ja - 1, ny, py), i0, m, ny, nx, px, py, dt, dx, alpha, k, gsin, gcos, fp,
                  Ps, hg_min)
        if not py and ja == 0:
            _ghost_row(Ps, h, 0, min(1, ny - 1), i0, m, alpha, k, hg_min)
            _outflow(Ps, _QY, _V, -1.0, 1, m + 1)
        _prim_row(h, hu, hv, ck, ja, i0, m, ny, nx, px, py, dt, dx, alpha, k, gsin, gcos, fp, Pc, hg_min)
        _yfluxes(Ps, Pc, m, alpha, k, GS, cfy)
        for j in range(ja, jb):
            # row j+1 (row jb: the next block's first row, or the box's south ghost), read
            # before row j is written
            _prim_row(h, hu, hv, ck, _nb(j + 1, ny, py), i0, m, ny, nx, px, py, dt, dx, alpha, k, gsin, gcos,
                      fp, Ps, hg_min)
            if not py and j + 1 == ny:
                _ghost_row(Ps, h, ny - 1, max(ny - 2, 0), i0, m, alpha, k, hg_min)
                _outflow(Ps, _QY, _V, 1.0, 1, m + 1)
            _xfluxes(Pc, m, alpha, k, FX, cfx)
            _yfluxes(Pc, Ps, m, alpha, k, GN, cfy)
            # The cell update in three passes over the row, so that the two heavy ones vectorise:
            # (1) branch-free: new h, provisional momentum (fluxes + gravity), mu where it needs
            #     no power; (2) scalar, only in rows that have such cells: mu in the low-Froude
            #     branch (eq. 3.6, a pow, which LLVM cannot vectorise without SVML);
            #     (3) branch-free: friction, thin films, the output, the status code and the new
            #     wave speed of each cell. step_numpy does the same arithmetic.
            npow = _cell_pass1(Pc, FX, GS, GN, W, m, lam, dt, gsin, s0, coulomb, ft1, fd21, ft3, fL,
                               fbeta, fcoul)
            if npow != 0:
                _cell_pass2(Pc, W, m, s0, fbeta, fp)
            sl = _deferred(j, ja, jb)
            if sl >= 0:
                E = dfr[b, sl]
                oh, ohu, ohv, ock = E[0, :m], E[1, :m], E[2, :m], E[3, :m]
            else:
                oh, ohu, ohv, ock = _row(hn, j, i0, m), _row(hun, j, i0, m), _row(hvn, j, i0, m), _row(ck, j, i0, m)
            if a2 == 0.0:
                cmin, cmax, cor = _cell_pass3_a1(Pc, W, oh, ohu, ohv, ock, i0, m, nx, dt, gcos, hthin, alpha, k)
            else:
                cmin, cmax, cor = _cell_pass3_any(Pc, W, oh, ohu, ohv, ock, i0, m, nx, dt, gcos, hthin,
                                                  alpha, a2, k)
            # row reductions: max speed (integer max of the bits, vectorised), last bad cell
            bits[0] = _row_max(WSi, m)
            status = 0
            bad = -1
            if cor != 0:
                for q in range(m):
                    if W[_WC, q] != 0.0:
                        status = int(W[_WC, q])
                        bad = i0 + q
            r = j - j0
            row_info[r, 0] = fbits[0]
            row_info[r, 1] = cmin
            row_info[r, 2] = cmax
            row_info[r, 3] = status
            row_info[r, 4] = bad
            # roll the buffers: row j+1 becomes row j; its south faces are its north faces
            Pc, Ps = Ps, Pc
            GS, GN = GN, GS
    # the deferred rows, now that no block reads the state any more (a few rows: one thread)
    for b in range(nblk):
        ja = j0 + (nrows * b) // nblk
        jb = j0 + (nrows * (b + 1)) // nblk
        for j in range(ja, jb):
            sl = _deferred(j, ja, jb)
            if sl >= 0:
                # an explicit loop: outside the prange, a slice assignment would be a parallel
                # launch of its own (Numba turns array expressions of a parallel function into
                # parfors), four per deferred row
                hr, ur, vr, cr = _row(hn, j, i0, m), _row(hun, j, i0, m), _row(hvn, j, i0, m), _row(ck, j, i0, m)
                for q in range(m):
                    hr[q] = dfr[b, sl, 0, q]
                    ur[q] = dfr[b, sl, 1, q]
                    vr[q] = dfr[b, sl, 2, q]
                    cr[q] = dfr[b, sl, 3, q]


@njit(cache=True, parallel=True, error_model="numpy")
def copy_box(src_h, src_hu, src_hv, dst_h, dst_hu, dst_hv, j0, j1, i0, i1):
    """Copy the box of the new state into the other buffer (both then agree everywhere)."""
    m = i1 - i0
    for j in prange(j0, j1):
        _row(dst_h, j, i0, m)[:] = _row(src_h, j, i0, m)
        _row(dst_hu, j, i0, m)[:] = _row(src_hu, j, i0, m)
        _row(dst_hv, j, i0, m)[:] = _row(src_hv, j, i0, m)


ADV_DONE, ADV_REST, ADV_NONFINITE, ADV_NEGATIVE, ADV_CFL, ADV_DT_COLLAPSE = 0, 1, 2, 3, 4, 5


@njit(cache=True)
def advance(h, hu, hv, hb, hub, hvb, stay, info, box, t, t_stop, dt_fixed, cfl, smax, dx, alpha, k,
            gsin, gcos, fp, px, py, active, margin, dt_min, hg_min):
    """Step from t to t_stop (or rest, or failure) inside Numba, updating (h, hu, hv) in place.

    Each step: :func:`update` (the static rule and the update) on the active box, in place in
    (h, hu, hv) (on a failure they hold the failed step); the next box is the bounding box of the changed cells grown by
    ``margin`` cells (whole axis when periodic; the whole grid when not ``active``). dt is
    ``cfl dx / smax`` (clipped to reach t_stop exactly) or ``dt_fixed`` (> 0).

    Parameters
    ----------
    hb, hub, hvb : ndarray
        Scratch: ``hb`` receives sqrt(K g cos(theta) h) of each cell (filled at the start of
        the call, kept by every step: see :func:`update`); ``hub``, ``hvb`` are not used (the
        step is in place): kept so that callers need not change.
    stay : uint8 ndarray
        Not used (update decides the stay flags itself): kept so that callers need not change.
    box : int64 array (4,)
        (j0, j1, i0, i1), updated in place.
    smax : float
        Largest s_x + s_y (m/s) of the current state over the box.
    hg_min : float
        The thinnest an open edge's ghost may be (m): the layer the plane beyond the edges
        holds, 0 if none (module doc; :func:`update`, :func:`static_pass` take it too).

    The caller picks the thread count (``numba.set_num_threads``) per call from the box size:
    a jitted ``set_num_threads`` would keep this function out of Numba's cache.

    Returns
    -------
    (t, code, smax, n_steps, cell_updates, bad_row, bad_col, dt)
        code: ADV_DONE (t reached t_stop), ADV_REST (a step changed nothing: the field is at
        rest for good; t is its start), ADV_NONFINITE / ADV_NEGATIVE (at t + dt in cell
        (bad_row, bad_col)), ADV_CFL (fixed dt breaks the CFL condition), ADV_DT_COLLAPSE.
    """
    ny, nx = h.shape
    n_steps = 0
    cu = 0
    sbuf = np.empty(max(nx, 1))
    for j in range(ny):
        for i in range(nx):
            hb[j, i] = math.sqrt(k * h[j, i])
    eps = 1e-12 * max(t_stop, 1.0)
    dt = 0.0
    while t < t_stop - eps:
        j0 = box[0]
        j1 = box[1]
        i0 = box[2]
        i1 = box[3]
        if dt_fixed > 0.0:
            dt = dt_fixed
            if dt * smax / dx > 1.0:
                return t, ADV_CFL, smax, n_steps, cu, -1, -1, dt
        else:
            if smax > 0.0:
                dt = cfl * dx / smax
            else:
                dt = t_stop - t
            if dt < dt_min:
                return t, ADV_DT_COLLAPSE, smax, n_steps, cu, -1, -1, dt
        if dt > t_stop - t:
            dt = t_stop - t
        cells = (j1 - j0) * (i1 - i0)
        ri = info[: j1 - j0]
        # in place (update's deferred rows make that safe): no copy of the box back per step
        update(h, hu, hv, h, hu, hv, hb, j0, j1, i0, i1, px, py, dt, dx, alpha, k, gsin, gcos, fp, ri, hg_min)
        n_steps += 1
        cu += cells
        smx = 0.0
        rmin = -1
        rmax = -1
        cmin = nx
        cmax = -1
        for r in range(j1 - j0):
            if ri[r, 3] != 0.0:
                code = ADV_NONFINITE if ri[r, 3] == STATUS_NONFINITE else ADV_NEGATIVE
                return t, code, smax, n_steps, cu, j0 + r, int(ri[r, 4]), dt
            if ri[r, 0] > smx:
                smx = ri[r, 0]
            if ri[r, 2] >= 0.0:
                if rmin < 0:
                    rmin = r
                rmax = r
                if ri[r, 1] < cmin:
                    cmin = int(ri[r, 1])
                if ri[r, 2] > cmax:
                    cmax = int(ri[r, 2])
        if rmax < 0:
            return t, ADV_REST, smax, n_steps, cu, -1, -1, dt
        t += dt
        if active:
            if py:
                nj0, nj1 = 0, ny
            else:
                nj0 = max(j0 + rmin - margin, 0)
                nj1 = min(j0 + rmax + 1 + margin, ny)
            if px:
                ni0, ni1 = 0, nx
            else:
                ni0 = max(cmin - margin, 0)
                ni1 = min(cmax + 1 + margin, nx)
        else:
            nj0, nj1, ni0, ni1 = 0, ny, 0, nx
        # cells the box grew by: their speed was not in update's row maxima (which cover
        # the old box), the strips of the new box outside the old one, one thread (they are thin)
        if nj0 < j0:
            smx = max(smx, _speed_rect(h, hu, hv, nj0, j0, ni0, ni1, alpha, k, sbuf))
        if nj1 > j1:
            smx = max(smx, _speed_rect(h, hu, hv, j1, nj1, ni0, ni1, alpha, k, sbuf))
        ra = max(nj0, j0)
        rb = min(nj1, j1)
        if ni0 < i0 and rb > ra:
            smx = max(smx, _speed_rect(h, hu, hv, ra, rb, ni0, i0, alpha, k, sbuf))
        if ni1 > i1 and rb > ra:
            smx = max(smx, _speed_rect(h, hu, hv, ra, rb, i1, ni1, alpha, k, sbuf))
        smax = smx
        box[0] = nj0
        box[1] = nj1
        box[2] = ni0
        box[3] = ni1
    return t, ADV_DONE, smax, n_steps, cu, -1, -1, dt


def step_numba(h, hu, hv, dt, dx, theta_rad, alpha, K, fp, periodic=(False, False), box=None,
               stay=None, ghost_min_m=0.0):
    """One step of the Numba scheme on whole arrays (convenience for tests), new arrays returned.

    Parameters
    ----------
    h, hu, hv : ndarray [ny, nx]
        Thickness (m) and momentum (m^2/s).
    dt, dx : float
        Time step (s) and cell size (m).
    theta_rad : float
        Inclination.
    alpha, K : float
        Model coefficients of eq. 3.2.
    fp : ndarray
        :func:`sim.friction.friction_params`.
    periodic : (bool, bool)
        Periodic along x, along y.
    box : (j0, j1, i0, i1), optional
        Active box (default: everything).
    stay : uint8 ndarray [ny, nx], optional
        Receives the stay flags of the step (:func:`static_pass`) if given.
    ghost_min_m : float
        The thinnest an open edge's ghost may be (m): the layer the plane beyond the edges
        holds (module doc; 0: none).

    Returns
    -------
    (h, hu, hv, row_info)
    """
    ny, nx = h.shape
    j0, j1, i0, i1 = box if box is not None else (0, ny, 0, nx)
    with threads_for((j1 - j0) * (i1 - i0)):
        return _step_numba(h, hu, hv, dt, dx, theta_rad, alpha, K, fp, periodic, (j0, j1, i0, i1), stay,
                           ghost_min_m)


@contextlib.contextmanager
def threads_for(cells):
    """Numba's threads while a box of ``cells`` cells is stepped: one below
    :data:`PARALLEL_MIN_CELLS` (a parallel launch costs more than a small grid's step), the
    caller's count otherwise; restored afterwards."""
    threads = numba.get_num_threads()
    if cells < PARALLEL_MIN_CELLS:
        numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(threads)


def _step_numba(h, hu, hv, dt, dx, theta_rad, alpha, K, fp, periodic, box, stay, hg_min):
    ny, nx = h.shape
    j0, j1, i0, i1 = box
    k = K * G * math.cos(theta_rad)
    gsin, gcos = G * math.sin(theta_rad), G * math.cos(theta_rad)
    if stay is not None:  # the caller's copy of the flags (update decides them itself)
        static_pass(h, hu, hv, stay, j0, j1, i0, i1, periodic[0], periodic[1], dt, dx, alpha, k, gsin, gcos,
                    fp, hg_min)
    hn, hun, hvn = h.copy(), hu.copy(), hv.copy()
    info = np.zeros((max(j1 - j0, 1), 5))
    ck = np.sqrt(k * h)
    update(h, hu, hv, hn, hun, hvn, ck, j0, j1, i0, i1, periodic[0], periodic[1], dt, dx, alpha, k,
           gsin, gcos, fp, info, hg_min)
    return hn, hun, hvn, info


# ----------------------------------------------------------------------------------
# plain NumPy version of the same scheme (whole grid), for the benchmark baseline and checks
def _ghost(a, axis, periodic, normal=False):
    """``a`` with a ghost layer on both sides of ``axis``: wrapped, or the edge values (open);
    ``normal``: ``a`` is the momentum normal to those edges, an inward one mirrored (module doc)."""
    if periodic:
        return np.concatenate([np.take(a, [-1], axis=axis), a, np.take(a, [0], axis=axis)], axis=axis)
    lo, hi = np.take(a, [0], axis=axis), np.take(a, [-1], axis=axis)
    if normal:
        lo, hi = -np.abs(lo), np.abs(hi)
    return np.concatenate([lo, a, hi], axis=axis)


def _ghost_state(h, hu, hv, axis, periodic, hg_min):
    """(h, hu, hv) with a ghost layer on both sides of ``axis`` (:func:`_ghost`): wrapped, or the
    ghosts beyond open edges (module doc: thickness extrapolated within [0, h_e], the edge
    cell's velocity, an inward normal momentum mirrored)."""
    H = _ghost(h, axis, periodic)
    Qx = _ghost(hu, axis, periodic, normal=axis == 1)
    Qy = _ghost(hv, axis, periodic, normal=axis == 0)
    if periodic:
        return H, Qx, Qy
    n = h.shape[axis]
    for g, e, i in ((0, 0, min(1, n - 1)), (n + 1, n - 1, max(n - 2, 0))):
        he, hi = np.take(h, e, axis=axis), np.take(h, i, axis=axis)
        hg = np.minimum(he, np.maximum(hg_min, np.maximum(0.0, 2.0 * he - hi)))  # _ghost_cell's h_g
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(hg > H_DRY, hg / he, 0.0)  # _ghost_cell's g
        index = (slice(None), g) if axis == 1 else (g, slice(None))
        H[index] = hg
        Qx[index] *= r
        Qy[index] *= r
    return H, Qx, Qy


def _hll_np(hL, qnL, qtL, hR, qnR, qtR, alpha, k):
    """HLL fluxes (mass, normal, tangential momentum) of :func:`_hll_v` on arrays of faces."""
    with np.errstate(divide="ignore", invalid="ignore"):
        wl = hL > H_DRY
        wr = hR > H_DRY
        rl = 1.0 / np.where(wl, hL, 1.0)
        rr = 1.0 / np.where(wr, hR, 1.0)
        unL = np.where(wl, qnL * rl, 0.0)
        utL = np.where(wl, qtL * rl, 0.0)
        unR = np.where(wr, qnR * rr, 0.0)
        utR = np.where(wr, qtR * rr, 0.0)
        a2 = alpha * alpha - alpha
        cL = np.sqrt(a2 * unL * unL + k * hL)
        cR = np.sqrt(a2 * unR * unR + k * hR)
        sl = np.minimum(0.0, np.minimum(alpha * unL - cL, alpha * unR - cR))
        sr = np.maximum(0.0, np.maximum(alpha * unL + cL, alpha * unR + cR))
        den = sr - sl
        ok = den > 0
        inv = np.where(ok, 1.0 / np.where(ok, den, 1.0), 0.0)
        ss = sl * sr
        fL1 = alpha * qnL * unL + 0.5 * k * hL * hL
        fR1 = alpha * qnR * unR + 0.5 * k * hR * hR
        f0 = (sr * qnL - sl * qnR + ss * (hR - hL)) * inv
        f1 = (sr * fL1 - sl * fR1 + ss * (qnR - qnL)) * inv
        f2 = (sr * alpha * qnL * utL - sl * alpha * qnR * utR + ss * (qtR - qtL)) * inv
    return f0, f1, f2


def _mu_np(h, u, v, hu, hv, k, fp):
    """mu of the moving regime and at rest as the fraction (MN, MD) of :func:`_cell_pass1`."""
    t1, t2, t3, L, beta, gamma = fp[1], fp[2], fp[3], fp[4], fp[5], fp[6]
    if fp[0] != 0.0:
        return np.full(h.shape, fp[7]), np.ones(h.shape)
    d21 = t2 - t1
    au = np.sqrt(u * u + v * v)
    sg = np.sqrt(k * h) * math.sqrt(G / k)
    low0 = ((hu == 0.0) & (hv == 0.0)) | (au <= 0.0)
    d = np.where(low0, h + L, h * beta * sg + au * L)
    n = np.where(low0, d21 * L, d21 * (au * L))
    mn = np.where(low0, t3, t1) * d + n
    # eq. 3.6 for 0 < Fr < beta, with mu_stopstart = mu_stop(h) (sim.friction.mu_dynamic_nb)
    low = ~low0 & (au < beta * sg)
    if np.any(low):
        hl = h[low]
        fr = au[low] / sg[low]
        ms = t1 + d21 / (hl / L + 1.0)
        mst = t3 + d21 / (hl / L + 1.0)
        mn[low] = np.where(fr >= beta, t1 + d21 / (hl * beta / (fr * L) + 1.0),
                           (fr / beta) ** gamma * (ms - mst) + mst)
        d[low] = 1.0
    return mn, d


def step_numpy(h, hu, hv, dt, dx, theta_rad, alpha, K, fp, periodic=(False, False), ghost_min_m=0.0):
    """The scheme of :func:`update` written with whole-array NumPy operations.

    Same arguments and arithmetic as :func:`step_numba` on the whole grid (each face's
    HLL flux computed once, as the kernel does); returns new ``(h, hu, hv)``.
    """
    k = K * G * math.cos(theta_rad)
    gsin, gcos = G * math.sin(theta_rad), G * math.cos(theta_rad)
    lam = dt / dx
    px, py = periodic
    Hx, Ux, Vx = _ghost_state(h, hu, hv, 1, px, ghost_min_m)
    Hy, Uy, Vy = _ghost_state(h, hu, hv, 0, py, ghost_min_m)
    fx0, fx1, fx2 = _hll_np(Hx[:, :-1], Ux[:, :-1], Vx[:, :-1], Hx[:, 1:], Ux[:, 1:], Vx[:, 1:], alpha, k)
    gy0, gy1, gy2 = _hll_np(Hy[:-1], Vy[:-1], Uy[:-1], Hy[1:], Vy[1:], Uy[1:], alpha, k)
    qx = hu - lam * np.diff(fx1, axis=1) - lam * np.diff(gy2, axis=0) + dt * gsin * h
    qy = hv - lam * np.diff(fx2, axis=1) - lam * np.diff(gy1, axis=0)
    wet = h > H_DRY
    rest = (hu == 0.0) & (hv == 0.0)
    # the static rule (static_pass): at rest and the impulse within dt mu_start(h) g cos h
    mst = fp[7] if fp[0] != 0.0 else fp[3] + (fp[2] - fp[1]) / (h / fp[4] + 1.0)
    lim = dt * mst * gcos * h
    stay = ~wet | (rest & (qx * qx + qy * qy <= lim * lim))
    # no mass through a face whose two cells stay (DESIGN.md "Known traps")
    Sx = _ghost(stay, 1, px)
    Sy = _ghost(stay, 0, py)
    fx0 = np.where(Sx[:, :-1] & Sx[:, 1:], 0.0, fx0)
    gy0 = np.where(Sy[:-1] & Sy[1:], 0.0, gy0)
    hnew = h - lam * np.diff(fx0, axis=1) - lam * np.diff(gy0, axis=0)
    # a cell dry at the start takes momentum only through faces that bring it mass (_cell_pass1)
    fx1, fx2 = np.where(fx0 != 0.0, fx1, 0.0), np.where(fx0 != 0.0, fx2, 0.0)
    gy1, gy2 = np.where(gy0 != 0.0, gy1, 0.0), np.where(gy0 != 0.0, gy2, 0.0)
    qx = np.where(wet, qx, hu - lam * np.diff(fx1, axis=1) - lam * np.diff(gy2, axis=0) + dt * gsin * h)
    qy = np.where(wet, qy, hv - lam * np.diff(fx2, axis=1) - lam * np.diff(gy1, axis=0))
    r = 1.0 / np.where(wet, h, 1.0)
    mn, md = _mu_np(h, np.where(wet, hu * r, 0.0), np.where(wet, hv * r, 0.0), hu, hv, k, fp)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # friction: a = dt mu g cos h MD against b = |q| MD; with the thin-film factor
        # 2 h^2 / (h^2 + ht^2) from one division x = 1 / (b h (h^2 + ht^2)) (_cell_pass3)
        a = dt * gcos * h * mn
        b = np.sqrt(qx * qx + qy * qy) * md
        bs = np.where(b > 1e-200, b, 1.0)
        ht = H_THIN if alpha == 1.0 else H_THIN_ALPHA
        hs = np.where(hnew > H_DRY, hnew, 1.0)
        hh = hs * (hs * hs + ht * ht)
        x = 1.0 / (bs * hh)
        f = np.where(b <= a, 0.0, 1.0 - a * (hh * x))
        f = np.where(wet, f, 1.0)
        thin = np.where(hnew < ht, 2.0 * (hs * hs * hs) * (bs * x), 1.0)
    moving = (hnew > H_DRY) & ~(stay & wet)
    qx = np.where(moving, qx * f * thin, 0.0)
    qy = np.where(moving, qy * f * thin, 0.0)
    hnew = np.where(hnew < 0.0, 0.0, hnew)
    return hnew, qx, qy
