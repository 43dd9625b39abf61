"""Run a scene: scheme choice, the finite-volume time loop, active region, outputs.

``simulate(scene, writer=None, progress=None)`` runs the scene with the scheme
:func:`choose_scheme` picks (or the scene names) and returns a
:class:`SimulationResult`. Frames (every ``output_every_s``) go to ``writer``
(``writer.append(t, h, velocity_x=u, velocity_y=v)``) or, without one, into an
in-memory :class:`moire.movie.ThicknessMovie`. ``run_to_file`` streams them
through a :class:`moire.movie.MovieWriter`, stores the resolved scene and the
deposit figures, and on a numerical blow-up keeps the frames written so far
in a file marked incomplete.

The finite-volume loop (:mod:`sim.godunov`) updates only an active box: the
bounding box of the cells that changed in the previous step (moved, or
changed thickness) grown by ``ACTIVE_MARGIN`` cells. A cell farther away is at
rest, its neighbours are unchanged, so it would stay exactly as it is; a small
mass on a large plane then costs what the mass needs, and a static layer
costs nothing until the avalanche reaches it. When no cell changes, the
whole field is at rest for good: the run stops (``stop_at_rest``) or the
frames left are the same state.

Rarely the first-order update lands on a fixed point short of rest: a few cells
creep at a few um/s (the drive equals mu(h, Fr) on the law's low-Froude branch,
Fr ~ 1e-5) while HLL's diffusion cancels their mass flux to round-off (their
thickness changes by 1e-19 m, one unit in the last place, back and forth), so
the deposit is frozen but the cells never stop (the large cap at 24 deg, dx
1.5 mm). Two outputs in a row whose thickness differs by at most
``H_FROZEN_REL`` of the deepest cell and whose momentum by at most
``Q_FROZEN_REL`` of the largest, with every cell slower than ``U_CREEP``, count
as rest from the first of them: a steady flow of the law runs on the branch
Fr >= beta (eq. 3.5), at 4 mm/s or more even 0.1 mm deep; a mass flux of even
1e-7 m/s would change a thickness by 1e-8 of itself per output interval; and a
mass that is speeding up (a uniform periodic layer just past its friction
threshold keeps its thickness exactly) changes its momentum. The creeping cells
keep their velocity in the output.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field

import numba
import numpy as np

from moire.movie import InputError, MovieWriter, ThicknessMovie, deposit_figures
from sim import godunov as gd
from sim.friction import G, friction_params
from sim.scene import DT_MIN_S, Scene, grid, initial_thickness, layer_thickness, release_bbox

__all__ = ["FrameList", "SimulationResult", "SimulationBlowUp", "choose_scheme", "simulate", "run_to_file",
           "ACTIVE_MARGIN", "DT_MIN_S"]

#: Cells added around the changed cells to form the next active box (3 suffices: see module doc).
ACTIVE_MARGIN = 3
#: Speed (m/s) below which a frozen thickness counts as rest (module doc: fixed points).
U_CREEP = 1e-3
#: Largest change of thickness over an output interval, relative to the deepest cell, of a frozen
#: deposit (module doc: fixed points): some 500 units in the last place.
H_FROZEN_REL = 1e-13
#: The same for the momentum, relative to the largest (a creeping fixed point's varies by ~1e-12).
Q_FROZEN_REL = 1e-9


class SimulationBlowUp(RuntimeError):
    """Numerical failure (non-finite values, negative thickness, dt collapse), with time and place.

    ``one_line = True``: the CLI prints the message alone and exits with status 1.
    """

    one_line = True

    def __init__(self, message: str, time_s: float = float("nan"), cell: tuple | None = None):
        super().__init__(message)
        self.time_s = time_s
        self.cell = cell


@dataclass
class SimulationResult:
    """What a run returns (both schemes).

    Attributes
    ----------
    movie : ThicknessMovie or None
        The frames, when no writer was given.
    figures : dict
        :func:`moire.movie.deposit_figures` of the final field, with ``time_to_rest_s``
        (NaN if the mass did not come to rest), plus ``t_end_s`` and ``n_steps``.
    scheme, scheme_reason : str
    final_h, final_u, final_v : ndarray [ny, nx]
        Final thickness (m) and velocities (m/s).
    x, y : ndarray
        Cell centres (m).
    notes : list of str
        What the figures cannot show (:func:`boundary_notes`): mass through open edges.
    """

    movie: ThicknessMovie | None
    figures: dict
    scheme: str
    scheme_reason: str
    final_h: np.ndarray
    final_u: np.ndarray
    final_v: np.ndarray
    x: np.ndarray
    y: np.ndarray
    stats: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


def _lagrange_available() -> bool:
    try:
        import sim.lagrange as lg
    except ImportError:
        return False
    return hasattr(lg, "simulate_lagrange")


def _finite_volume_option(num) -> str | None:
    """The set option of the finite-volume scheme only (the element scheme would ignore it), named."""
    if num.order == 2:
        return "numerics.order = 2"
    if num.dt_s is not None:
        return f"numerics.dt_s = {num.dt_s:g} s"
    return None


def choose_scheme(scene: Scene) -> tuple[str, str]:
    """The scheme for a scene and why.

    ``numerics.scheme = "godunov" | "lagrange"`` is obeyed (what the Lagrangian scheme
    cannot run is refused). ``"auto"``: Godunov where there is a layer, a box
    release with periodic boundaries, a file release covering the domain (it
    reaches both edges along an axis), no release, or a finite-volume option set
    (``order = 2``, a fixed ``dt_s``), a box or file release; the Lagrangian scheme of the
    paper's appendix A for a cap on an empty plane.

    Returns
    -------
    (scheme, reason)
    """
    req = scene.numerics.scheme
    lay = layer_thickness(scene)
    if req == "godunov":
        return "godunov", "numerics.scheme = 'godunov' in the scene"
    if req == "lagrange":
        if lay > 0:
            raise InputError("numerics.scheme = 'lagrange' cannot carry a static layer: use 'godunov' or 'auto'")
        if scene.release.shape == "none":
            raise InputError("numerics.scheme = 'lagrange' needs a release to mesh")
        what = _finite_volume_option(scene.numerics)
        if what:
            key = what.split(" = ")[0]
            raise InputError(f"{what} is a finite-volume option, which the Lagrangian scheme would ignore: use "
                             f"numerics.scheme = 'godunov', or drop it (--set {key}=none; lagrange_dt_s for a "
                             "fixed element step)")
        if _lagrange_available():
            # what the element scheme refuses, refused now (before any output), not at its start
            from sim.lagrange import check_lagrange_scene, initial_time_step

            check_lagrange_scene(scene)
            initial_time_step(scene)
        return "lagrange", "numerics.scheme = 'lagrange' in the scene"
    if lay > 0:
        return "godunov", (f"auto: a layer of {lay * 1e3:.3g} mm covers the plane; the shock-capturing "
                           "finite-volume scheme carries static material (the paper's appendix B)")
    rel = scene.release
    num = scene.numerics
    if rel.shape == "none":
        return "godunov", "auto: no release to mesh"
    what = _finite_volume_option(num)
    if what:
        return "godunov", f"auto: {what} is a finite-volume option"
    if rel.shape == "box" and (num.boundary_x == "periodic" or num.boundary_y == "periodic"):
        return "godunov", "auto: a box release with periodic boundaries"
    if rel.shape == "file":
        p = scene.plane
        x0, x1, y0, y1 = release_bbox(scene)
        tol = 0.5 * num.dx_m
        if (x0 <= p.x_min_m + tol and x1 >= p.x_max_m - tol) or (y0 <= p.y_min_m + tol and y1 >= p.y_max_m - tol):
            return "godunov", "auto: the file release covers the domain from edge to edge"
    if rel.shape in ("box", "file"):
        # the element mesh follows a cap's smooth rim; a box's vertical faces and corners (and the
        # rim of a measured deposit) twisted it within 0.1-0.8 s in every case tried, and each run
        # was then started again with this scheme
        return "godunov", f"auto: a {rel.shape} release (the element mesh of appendix A is for caps)"
    if _lagrange_available():
        # whatever else the element scheme refuses (alpha != 1, periodic boundaries the mass
        # would wrap through, a file release touching an edge) goes to the finite-volume scheme
        from sim.lagrange import check_lagrange_scene, initial_time_step

        try:
            check_lagrange_scene(scene)
        except InputError as exc:
            return "godunov", f"auto: not for the Lagrangian scheme: {exc}"
        if scene.numerics.lagrange_dt_s is not None:
            initial_time_step(scene)  # a fixed element step above the bound: bad input
    return "lagrange", "auto: a cap on an empty plane; the Lagrangian element scheme (the paper's appendix A)"


def _call_progress(progress, t: float, t_end: float) -> None:
    if progress is None:
        return
    if hasattr(progress, "update") and hasattr(progress, "n"):
        progress.update(max(0.0, min(t, t_end) - progress.n))  # a tqdm bar of simulated seconds
    else:
        progress(t)


def _velocities(h, hu, hv):
    wet = h > gd.H_DRY
    safe = np.where(wet, h, 1.0)
    return np.where(wet, hu / safe, 0.0), np.where(wet, hv / safe, 0.0)


class FrameList:
    """A writer that keeps every frame in memory (copies: the schemes reuse their buffers).

    Parameters
    ----------
    dtype : numpy dtype
        Storage of the fields: float32 as in a thickness movie (the default,
        used when ``simulate`` gets no writer), float64 to keep the schemes'
        numbers bit for bit (tests of exact rest and conservation).
    """

    def __init__(self, dtype=np.float32):
        self.dtype = dtype
        self.t, self.h, self.u, self.v = [], [], [], []

    def append(self, t, h, velocity_x, velocity_y):
        self.t.append(float(t))
        self.h.append(np.array(h, dtype=self.dtype))
        self.u.append(np.array(velocity_x, dtype=self.dtype))
        self.v.append(np.array(velocity_y, dtype=self.dtype))


def _grow(lo, hi, n, margin, periodic):
    if periodic:
        return 0, n
    return max(lo - margin, 0), min(hi + margin, n)


def _fastest_cell(h, hu, hv, box, alpha, k) -> tuple[int, int]:
    """(row, column) of the largest wave speed s_x + s_y in the box, with the stepper's own speeds."""
    j0, j1, i0, i1 = (int(b) for b in box)
    rows = [gd.max_speed(h, hu, hv, j, j + 1, i0, i1, alpha, k) for j in range(j0, j1)]
    j = j0 + int(np.argmax(rows))
    cols = [gd.max_speed(h, hu, hv, j, j + 1, i, i + 1, alpha, k) for i in range(i0, i1)]
    return j, i0 + int(np.argmax(cols))


#: A cell thinner than this share of the deepest is a film (:func:`_film_outlier`).
FILM_SHARE = 0.01


def _film_outlier(h, hu, hv, box, bj, bi, dt, dx, alpha, k) -> str:
    """What to add to a fixed step's CFL failure when the violating speed is a film's outlier.

    When the fastest cell (bj, bi) is thinner than FILM_SHARE of the deepest cell of the box
    and the cells at least that thick all meet the CFL condition at ``dt``, the step suits the
    flow and the film's speed is a numerical outlier at a front (QA qa10 F1: second order gave
    micrometre films at a cap's rim 5-14 m/s, and the message blamed the user's step): the text
    says so. Else ``""``: the step is too large for the flow itself.
    """
    j0, j1, i0, i1 = (int(b) for b in box)
    hb = h[j0:j1, i0:i1]
    wet = hb > gd.H_DRY
    hs = np.where(wet, hb, 1.0)
    u = np.where(wet, hu[j0:j1, i0:i1] / hs, 0.0)
    v = np.where(wet, hv[j0:j1, i0:i1] / hs, 0.0)
    a2 = alpha * alpha - alpha
    s = np.where(wet, alpha * np.abs(u) + np.sqrt(a2 * u * u + k * hb) + alpha * np.abs(v)
                 + np.sqrt(a2 * v * v + k * hb), 0.0)
    thick = hb >= FILM_SHARE * hb.max()
    hc = float(h[bj, bi])
    sb = float(s[thick].max())
    if hc >= FILM_SHARE * hb.max() or dt * sb / dx > 1.0:
        return ""
    sp = float(np.hypot(u[bj - j0, bi - i0], v[bj - j0, bi - i0]))
    return (f"; that speed is a film's ({hc * 1e6:.3g} um thick at {sp:.3g} m/s), while the cells thicker than "
            f"{FILM_SHARE:.0%} of the deepest have wave speeds up to {sb:.3g} m/s, which this step meets (dt <= "
            f"{dx / sb:.3g} s): a numerical outlier of the scheme at a front rather than a step too large for the "
            f"flow (without numerics.dt_s the adaptive step shrinks for it)")


def simulate_godunov(scene: Scene, writer=None, progress=None, h0: np.ndarray | None = None,
                     active: bool = True) -> dict:
    """The finite-volume time loop (module doc). Returns a dict of the final state and statistics.

    Parameters
    ----------
    scene : Scene
    writer : object with ``append(t, h, velocity_x=, velocity_y=)``, optional
    progress : tqdm bar or callable(t), optional
    h0 : ndarray [ny, nx], optional
        Initial thickness instead of :func:`sim.scene.initial_thickness`.
    active : bool
        Update only the active box (default); False updates the whole grid
        every step (same result, for checks and benchmarks).

    Raises
    ------
    SimulationBlowUp
        Non-finite values, negative thickness, a CFL step below ``DT_MIN_S``, or
        a fixed ``dt_s`` that breaks the CFL condition during the run.
    """
    num = scene.numerics
    x, y = grid(scene)
    theta = scene.plane.angle_rad
    alpha, K = scene.model.alpha, scene.model.K
    dx = num.dx_m
    gsin, gcos = G * math.sin(theta), G * math.cos(theta)
    k = K * gcos
    fp = friction_params(scene.material)
    px = num.boundary_x == "periodic"
    py = num.boundary_y == "periodic"

    h = np.ascontiguousarray(initial_thickness(scene) if h0 is None else h0, dtype=np.float64)
    ny, nx = h.shape
    hu = np.zeros_like(h)
    hv = np.zeros_like(h)
    hb, hub, hvb = h.copy(), hu.copy(), hv.copy()
    stay = np.ones((ny, nx), dtype=np.uint8)

    wet_rows = np.flatnonzero((h > 0).any(axis=1))
    wet_cols = np.flatnonzero((h > 0).any(axis=0))
    t_end = num.t_end_s
    out_every = num.output_every_s
    t = 0.0
    n_steps = 0
    cell_updates = 0
    time_to_rest = float("nan")
    frames = 0

    def emit(tt):
        nonlocal frames
        u, v = _velocities(h, hu, hv)
        writer.append(tt, h, velocity_x=u, velocity_y=v)
        frames += 1
        return max(float(np.abs(u).max(initial=0.0)), float(np.abs(v).max(initial=0.0)))

    creep = None  # (t, h, hu, hv) of the last output slower than U_CREEP (module doc: fixed points)

    def frozen():
        dq = max(np.max(np.abs(hu - creep[2])), np.max(np.abs(hv - creep[3])))
        return (np.max(np.abs(h - creep[1])) <= H_FROZEN_REL * np.max(h)
                and dq <= Q_FROZEN_REL * max(np.max(np.abs(hu)), np.max(np.abs(hv))))

    emit(0.0)
    n_out = 1
    if not active:
        box = (0, ny, 0, nx)
    elif wet_rows.size == 0:
        box = None
    else:
        j0, j1 = _grow(wet_rows[0], wet_rows[-1] + 1, ny, ACTIVE_MARGIN, py)
        i0, i1 = _grow(wet_cols[0], wet_cols[-1] + 1, nx, ACTIVE_MARGIN, px)
        box = (j0, j1, i0, i1)
    smax = gd.max_speed(h, hu, hv, *box, alpha, k) if box is not None else 0.0
    info = np.zeros((ny, 5))
    boxa = np.array(box if box is not None else (0, 0, 0, 0), dtype=np.int64)
    nthreads = numba.get_num_threads()
    dt_fixed = num.dt_s if num.dt_s is not None else 0.0
    if num.order == 2:
        from sim import muscl  # MUSCL-Hancock (optional second order): the same arguments and codes

        stepper = muscl.advance
    else:
        stepper = gd.advance
    # the layer that the plane beyond the open edges holds too: the thinnest their ghosts may be
    ghost_min = layer_thickness(scene)
    wall0 = _time.perf_counter()
    at_rest = box is None
    eps_t = 1e-12 * max(t_end, 1.0)
    try:
        while t < t_end - eps_t and not at_rest:
            t_out = min(n_out * out_every, t_end)
            # threads per output interval from the box size (small boxes: one thread)
            cells = int((boxa[1] - boxa[0]) * (boxa[3] - boxa[2]))
            numba.set_num_threads(nthreads if cells >= gd.PARALLEL_MIN_CELLS else 1)
            t, code, smax, steps, cu, bj, bi, dt = stepper(
                h, hu, hv, hb, hub, hvb, stay, info, boxa, t, t_out, dt_fixed, num.cfl, smax, dx, alpha, k,
                gsin, gcos, fp, px, py, active, ACTIVE_MARGIN, DT_MIN_S, ghost_min)
            n_steps += steps
            cell_updates += cu
            if code in (gd.ADV_CFL, gd.ADV_DT_COLLAPSE):
                bj, bi = _fastest_cell(h, hu, hv, boxa, alpha, k)
                where = f"in cell (row {bj}, column {bi}) at x = {x[bi]:.4f} m, y = {y[bj]:.4f} m"
                if code == gd.ADV_CFL:
                    raise SimulationBlowUp(
                        f"fixed numerics.dt_s = {dt:g} s breaks the CFL condition at t = {t:.4f} s {where} "
                        f"(wave speed {smax:.3g} m/s at dx = {dx:g} m needs dt <= {dx / smax:.6g} s)"
                        + _film_outlier(h, hu, hv, boxa, bj, bi, dt, dx, alpha, k), t, (bj, bi))
                raise SimulationBlowUp(
                    f"time step collapsed to {dt:.3g} s at t = {t:.5f} s {where} (wave speed {smax:.3g} m/s)",
                    t, (bj, bi))
            if code in (gd.ADV_NONFINITE, gd.ADV_NEGATIVE):
                what = "non-finite thickness or velocity" if code == gd.ADV_NONFINITE else "negative thickness"
                raise SimulationBlowUp(
                    f"numerical blow-up: {what} at t = {t + dt:.5f} s in cell (row {bj}, column {bi}) at "
                    f"x = {x[bi]:.4f} m, y = {y[bj]:.4f} m", t + dt, (bj, bi))
            if code == gd.ADV_REST:
                at_rest = True
                time_to_rest = t
                break
            speed = emit(t)
            n_out += 1
            _call_progress(progress, t, t_end)
            if speed >= U_CREEP:
                creep = None  # two slow outputs in a row, not any two
            elif creep is not None and frozen():
                at_rest = True
                time_to_rest = creep[0]
                break
            else:
                creep = (t, h.copy(), hu.copy(), hv.copy())
    finally:
        numba.set_num_threads(nthreads)
    wall = _time.perf_counter() - wall0
    if at_rest:
        if box is None:
            time_to_rest = 0.0
        # the state no longer changes: the frames left are this state
        if not num.stop_at_rest:
            while n_out * out_every < t_end - eps_t:
                emit(n_out * out_every)
                n_out += 1
            if (n_out - 1) * out_every < t_end - eps_t:
                emit(t_end)  # the last state at t_end, also when output_every_s does not divide it
            t = t_end
        elif frames == 0 or (n_out - 1) * out_every < t - eps_t:
            emit(t)
    elif (n_out - 1) * out_every < t - eps_t:
        emit(t)  # the last, partial interval
    _call_progress(progress, t_end if at_rest else t, t_end)
    u, v = _velocities(h, hu, hv)
    return dict(h=h, u=u, v=v, x=x, y=y, time_to_rest_s=time_to_rest, t_s=t, n_steps=n_steps,
                cell_updates=cell_updates, wall_s=wall, frames=frames)


#: Share of the released volume (relative) that must leave through open edges to be noted.
OUTFLOW_NOTE_SHARE = 1e-6


def boundary_notes(scene: Scene, h0: np.ndarray, h: np.ndarray, scheme: str = "godunov") -> list[str]:
    """Notes on a run's open edges: the final deposit touching one, volume that left through them.

    Parameters
    ----------
    scene : Scene
    h0, h : ndarray [ny, nx]
        Initial and final thickness, m.
    scheme : {"godunov", "lagrange"}
        The scheme that ran: the element scheme has no edges (its domain is the output window
        only, and mass beyond it is kept).

    Returns
    -------
    list of str
        One line each: the open edges the final deposit (:func:`moire.movie.deposit_region`)
        reaches -- its length, width and runout are then bounds; with the finite-volume scheme
        a front that reaches an open edge as it stops may also be held back there (the ghost,
        sim.godunov's module doc, continues the edge's thickness but nothing beyond the edge
        pulls the front on: at first order, within about 5 cm of the runout, anything from none to
        nearly all of what should leave left, and the maximum thickness and the time to rest
        are then off too); not for a layer scene, whose deposit is the layer up to every edge --
        and the share of the volume that left the domain or the window (above
        OUTFLOW_NOTE_SHARE).
    """
    from moire.movie import deposit_region

    num, p = scene.numerics, scene.plane
    notes = []
    edges = []
    region = deposit_region(h) if layer_thickness(scene) <= 0 else None  # None: no deposit
    if region is not None:
        sides = ((num.boundary_x, f"x = {p.x_min_m:g} m", region[:, 0]),
                 (num.boundary_x, f"x = {p.x_max_m:g} m", region[:, -1]),
                 (num.boundary_y, f"y = {p.y_min_m:g} m", region[0, :]),
                 (num.boundary_y, f"y = {p.y_max_m:g} m", region[-1, :]))
        edges = [name for kind, name, cells in sides if kind == "open" and cells.any()]
    window = scheme == "lagrange"
    if edges and window:
        notes.append(f"the final deposit reaches the output window's edge {' and '.join(edges)}: its length, width "
                     f"and runout are bounds: extend the plane")
    elif edges:
        notes.append(f"the final deposit reaches the domain's open edge {' and '.join(edges)}: its length, width "
                     f"and runout are bounds, and a front that reaches an open edge as it stops may be held back "
                     f"there, thicker and slower to rest: extend the plane")
    v0, v1 = float(np.sum(h0)), float(np.sum(h))
    if v0 > 0 and (v0 - v1) > OUTFLOW_NOTE_SHARE * v0:
        where = ("lies outside the output window at the end (the element scheme keeps it; the figures are of the "
                 "window)" if window else
                 "left the domain through its open edges (the figures are of what stayed)")
        notes.append(f"{100 * (v0 - v1) / v0:.3g} % of the released volume {where}")
    return notes


def _figures(h, x, y, time_to_rest_s, extra):
    fig = deposit_figures(h, x, y, time_to_rest_s=time_to_rest_s)
    fig.update(extra)
    return fig


def _auto_fallback_reason(exc) -> str:
    """scheme_reason of a run that ``scheme = "auto"`` moved to the finite-volume scheme."""
    what = {"twisted": "twisted", "inverted": "inverted", "collapsed": "collapsed"}.get(
        getattr(exc, "reason", ""), "failed (" + str(getattr(exc, "reason", "blow-up")) + ")")
    return (f"auto: a release on an empty plane, but the element mesh {what} at t = "
            f"{getattr(exc, 'time_s', float('nan')):.4g} s; rerun with the finite-volume scheme")


def _note(progress, message: str) -> None:
    """One line on stderr, above a tqdm bar when there is one (no warnings machinery)."""
    import sys

    if progress is not None and hasattr(progress, "write") and hasattr(progress, "n"):
        progress.write(message, file=sys.stderr)
    else:
        print(message, file=sys.stderr, flush=True)


def _restart_progress(progress) -> None:
    # a tqdm bar of simulated seconds starts again from 0 for the rerun
    if progress is not None and hasattr(progress, "reset") and hasattr(progress, "n"):
        progress.reset()


class _Counting:
    """Passes frames on to a caller's writer and counts them."""

    def __init__(self, writer):
        self.writer = writer
        self.n = 0

    def append(self, t, h, velocity_x, velocity_y):
        self.n += 1
        self.writer.append(t, h, velocity_x=velocity_x, velocity_y=velocity_y)


def _run_scheme(scene: Scene, scheme: str, reason: str, writer, progress) -> SimulationResult:
    """Run ``scene`` with the named scheme (no choice, no fallback), with its :func:`boundary_notes`."""
    res = _run_scheme_alone(scene, scheme, reason, writer, progress)
    res.notes = boundary_notes(scene, initial_thickness(scene), res.final_h, res.scheme)
    if res.movie is not None:
        res.movie.attrs["notes"] = "; ".join(res.notes)
    return res


def _run_scheme_alone(scene: Scene, scheme: str, reason: str, writer, progress) -> SimulationResult:
    if scheme == "lagrange":
        import sim.lagrange as lg

        return lg.simulate_lagrange(scene, writer=writer, progress=progress)
    sink = writer if writer is not None else FrameList()
    out = simulate_godunov(scene, writer=sink, progress=progress)
    extra = {"t_end_s": out["t_s"], "n_steps": out["n_steps"]}
    figures = _figures(out["h"], out["x"], out["y"], out["time_to_rest_s"], extra)
    movie = None
    if writer is None:
        movie = ThicknessMovie(
            thickness=np.stack(sink.h), time=np.array(sink.t), x=out["x"], y=out["y"], kind="simulation",
            angle_deg=scene.plane.angle_deg, parameters=scene.to_dict(),
            fields={"velocity_x": np.stack(sink.u), "velocity_y": np.stack(sink.v)},
            attrs={**figures, "scheme": scheme, "scheme_reason": reason})
    stats = {k: out[k] for k in ("n_steps", "cell_updates", "wall_s", "frames")}
    return SimulationResult(movie=movie, figures=figures, scheme=scheme, scheme_reason=reason,
                            final_h=out["h"], final_u=out["u"], final_v=out["v"], x=out["x"], y=out["y"],
                            stats=stats)


def _pick(scene: Scene) -> tuple[str, str]:
    scheme, reason = choose_scheme(scene)
    if scheme == "lagrange" and not _lagrange_available():
        if scene.numerics.scheme == "lagrange":
            raise InputError("numerics.scheme = 'lagrange': the Lagrangian scheme (sim/lagrange.py) is not "
                             "available yet; use 'godunov'")
        scheme, reason = "godunov", reason + " -- not available yet, so the finite-volume scheme runs instead"
    return scheme, reason


def simulate(scene: Scene, writer=None, progress=None) -> SimulationResult:
    """Run a scene.

    When ``numerics.scheme = "auto"`` chose the Lagrangian scheme and its mesh fails
    (:class:`sim.lagrange.LagrangeBlowUp`: an element twisted, inverted or collapsed, as on
    long runouts), the scene is run again from the start with the finite-volume scheme: a
    line on stderr says so and ``scheme_reason`` gives the time of the failure. That rerun
    needs a fresh output: without a writer it is automatic (the Lagrangian frames are
    dropped); a caller's writer that already holds Lagrangian frames cannot be rewound, so
    the error is raised, telling the user to set ``numerics.scheme = "godunov"``
    (:func:`run_to_file` starts a fresh file instead). A scene that asks for
    ``"lagrange"`` explicitly gets the error as it is.

    Parameters
    ----------
    scene : Scene
    writer : object with ``append(t, h, velocity_x=u, velocity_y=v)``, optional
        Receives every frame; without one the frames are returned as ``result.movie``.
    progress : tqdm bar (counting simulated seconds) or callable(t), optional

    Returns
    -------
    SimulationResult

    Raises
    ------
    InputError
        A scheme that cannot run the scene.
    SimulationBlowUp
        Numerical failure, with time and cell (``one_line = True``).
    sim.lagrange.LagrangeBlowUp
        The element mesh failed and the scheme was asked for explicitly, or ``auto`` chose it
        and the caller's writer already received its frames (``one_line = True``).
    """
    scheme, reason = _pick(scene)
    if scheme != "lagrange" or scene.numerics.scheme != "auto":
        return _run_scheme(scene, scheme, reason, writer, progress)
    import sim.lagrange as lg

    sink = _Counting(writer) if writer is not None else None
    try:
        return _run_scheme(scene, scheme, reason, sink, progress)
    except lg.LagrangeBlowUp as exc:
        if sink is not None and sink.n > 0:
            raise lg.LagrangeBlowUp(
                f"{exc} -- numerics.scheme = 'auto' chose the Lagrangian scheme; its {sink.n} frames are already "
                f"in the writer, so set numerics.scheme = 'godunov' and run again", exc.time_s, exc.element,
                exc.reason) from exc
        why = _auto_fallback_reason(exc)
    _note(progress, f"sim.run: {why}")
    _restart_progress(progress)
    return _run_scheme(scene, "godunov", why, writer, progress)


def run_to_file(scene: Scene, path, progress=None) -> SimulationResult:
    """Run a scene and stream its frames into a thickness movie at ``path``.

    The resolved scene is stored as ``parameters``, the figures (and the
    scheme and its reason) as root attributes. On a blow-up the frames
    written so far are kept at ``path``, marked ``complete = 0`` with an
    ``error`` attribute, and the exception propagates. Bad input raises
    before any file is created. When ``scheme = "auto"`` chose the
    Lagrangian scheme and its mesh fails, the partial file is dropped and
    the scene runs again from the start with the finite-volume scheme into
    a fresh file (a line on stderr; ``scheme_reason`` says why).
    """
    scheme, reason = _pick(scene)  # bad input before any file exists
    x, y = grid(scene)

    def new_writer():
        return MovieWriter(path, x, y, kind="simulation", angle_deg=scene.plane.angle_deg,
                           parameters=scene.to_dict(), fields=("velocity_x", "velocity_y"),
                           background=True, keep_on_error=True)

    fallback = scheme == "lagrange" and scene.numerics.scheme == "auto"
    writer = new_writer()
    try:
        if fallback:
            import sim.lagrange as lg

            try:
                res = _run_scheme(scene, scheme, reason, writer, progress)
            except lg.LagrangeBlowUp as exc:
                # auto chose the element scheme and its mesh failed: drop the partial file and
                # run the finite-volume scheme from the start into a fresh one
                why = _auto_fallback_reason(exc)
                writer.abort(f"{type(exc).__name__}: {exc}", keep=False)
                _note(progress, f"sim.run: {why}")
                _restart_progress(progress)
                writer = new_writer()
                res = _run_scheme(scene, "godunov", why, writer, progress)
        else:
            res = _run_scheme(scene, scheme, reason, writer, progress)
    except InputError as exc:
        writer.abort(str(exc), keep=False)
        raise
    except BaseException as exc:
        writer.abort(f"{type(exc).__name__}: {exc}", keep=True)
        raise
    writer.set_attrs(**res.figures, scheme=res.scheme, scheme_reason=res.scheme_reason, notes="; ".join(res.notes))
    writer.close()
    return res
