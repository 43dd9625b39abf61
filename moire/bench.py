"""Benchmark suites behind ``moire bench``: error against cost, and what the active region buys.

Each suite runs a grid of settings and returns rows (plain dicts: one row per
setting, settings and measured figures side by side), so that the command line
only writes them out. Imported only by :mod:`moire.cli`; it may import the
whole project (``sim``, ``compare``), unlike the library modules.

Suites
------
* :func:`measurement_suite` - the fringe pipeline (:func:`moire.pipeline.process`)
  on synthetic movies with known truth (:mod:`moire.synth`): RMS thickness
  error over the trusted pixels against milliseconds per frame, one factor at
  a time around the defaults (fringe period, band-pass radius and taper,
  unwrapping strategy, sensor noise, image size). The calibration is the
  renderer's exact phase factor, so only the fringe analysis is measured.
* :func:`simulation_suite` - the simulator against the analytic dam break of
  Mangeney, Heinrich & Roche (2000) (Coulomb friction, 30 deg) and against a
  fine-grid Godunov reference of the paper's medium cap (0.5 mm, finer than
  every setting measured): relative L1 error of the thickness and the deposit
  figures (L, W, maximum thickness) against wall time, over dx (elements for
  the Lagrangian scheme), the order of the finite-volume scheme and the CFL
  number (for the Lagrangian scheme the step as a fraction of its stability
  bound, and the paper's fixed 5e-4 s).
* :func:`cost_suite` - the paper's scenes run with the active region on and
  off, with each scheme, and with and without ``stop_at_rest``.

Timings are medians over repeats (the count is a column), taken after a
warm-up run so that Numba compilation is not in them; the thread counts
(``numba.get_num_threads()``, scipy.fft workers) are columns beside every
timing; :func:`numba_compile_times` measures compilation apart, in a fresh
interpreter with an empty Numba cache.

:func:`pareto_front` marks the settings no other setting beats on both cost
and error; ``is_default`` marks the settings a user gets without asking.
"""

from __future__ import annotations

import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from sim.analytic import mangeney_dam_break

from moire.movie import InputError

__all__ = [
    "ROOT",
    "thread_info",
    "pareto_front",
    "mark_front",
    "mangeney_dam_break",
    "measurement_case",
    "measure_settings",
    "measurement_suite",
    "worst_case_rows",
    "dam_break_godunov",
    "dam_break_lagrange",
    "cap_reference",
    "simulation_suite",
    "cost_suite",
    "numba_compile_times",
    "first_call_times",
    "defaults_on_front",
    "write_tables",
    "plot_front",
    "MEASUREMENT_DEFAULTS",
    "MEASUREMENT_COLUMNS",
    "SIMULATION_COLUMNS",
    "COST_COLUMNS",
]

ROOT = Path(__file__).resolve().parents[1]
# the paper's scenes: scenes/ in a source tree, moire/scenes/ once installed (package data)
SCENES = ROOT / "scenes" if (ROOT / "scenes").is_dir() else Path(__file__).resolve().parent / "scenes"

#: What ``moire process`` does without options (ProcessOptions defaults) on the
#: renderer's default set-up (10 px fringes, 8-bit camera with its default noise).
MEASUREMENT_DEFAULTS = {"scene": "late", "period_px": 10.0, "radius_fraction": "auto", "taper": 0.5, "unwrap": "temporal",
                        "read_noise": 0.006, "size_px": 512}

MEASUREMENT_COLUMNS = ["scene", "varied", "period_px", "radius_fraction", "taper", "unwrap", "read_noise", "size_px",
                       "n_frames", "ms_per_frame", "setup_ms", "rms_error_mm", "max_error_mm", "kept_fraction",
                       "mass_kept_fraction", "eligible", "fallback_frames", "repeats", "fft_workers", "prefetch", "is_default",
                       "pareto"]
SIMULATION_COLUMNS = ["case", "scheme", "dx_mm", "cfl", "n_elements", "dt_s", "wall_s", "repeats", "n_steps",
                      "cell_updates", "l1_rel", "L_rel_err", "W_rel_err", "hmax_rel_err", "threads", "is_default",
                      "pareto", "pareto_scheme", "note"]
COST_COLUMNS = ["scene", "dx_mm", "scheme", "active_region", "stop_at_rest", "wall_s", "repeats", "n_steps",
                "cell_updates", "t_simulated_s", "time_to_rest_s", "frames", "threads", "vs_plain"]


# ----------------------------------------------------------------------------- helpers
def thread_info() -> dict:
    """Thread counts and machine load, to print beside every timing.

    Returns
    -------
    dict
        ``numba_threads`` (``numba.get_num_threads()``), ``NUMBA_NUM_THREADS``
        (the environment variable, or None), ``cpu_count``, ``load_average``
        (1 minute), ``fft_workers`` (scipy.fft threads of the pipeline's default options).
    """
    import numba

    try:
        load = os.getloadavg()[0]
    except OSError:  # pragma: no cover - not on every platform
        load = float("nan")
    return {"numba_threads": int(numba.get_num_threads()), "NUMBA_NUM_THREADS": os.environ.get("NUMBA_NUM_THREADS"),
            "cpu_count": os.cpu_count() or 1, "load_average": float(load), "fft_workers": _fft_workers()}


def _fft_workers() -> int:
    from moire.pipeline import ProcessOptions

    w = ProcessOptions(pixel_size_m=1.0).workers
    return int(w) if w > 0 else (os.cpu_count() or 1)


def _median_run(fn: Callable[[], dict], repeats: int) -> tuple[float, dict]:
    """Median wall time (s) of ``fn()`` over ``repeats`` calls, and the first call's result."""
    walls, first = [], None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t0)
        if first is None:
            first = out
    return statistics.median(walls), first


def pareto_front(cost: Sequence[float], error: Sequence[float]) -> np.ndarray:
    """Points that no other point beats on both cost and error (both minimised).

    Point i is on the front when it is finite and no point j has
    ``cost_j <= cost_i`` and ``error_j <= error_i`` with one of them strict.
    Equal points are all on the front.

    Parameters
    ----------
    cost, error : sequences of float
        E.g. wall time (s) and error; NaN or inf never lies on the front.

    Returns
    -------
    ndarray of bool
    """
    c = np.asarray(cost, dtype=np.float64)
    e = np.asarray(error, dtype=np.float64)
    if c.shape != e.shape:
        raise ValueError("cost and error must have the same length")
    ok = np.isfinite(c) & np.isfinite(e)
    front = np.zeros(c.shape, dtype=bool)
    for i in np.flatnonzero(ok):
        dominated = ok & (c <= c[i]) & (e <= e[i]) & ((c < c[i]) | (e < e[i]))
        front[i] = not dominated.any()
    return front


def mark_front(rows: list[dict], cost: str, error: str, group: Sequence[str] = (), eligible: str | None = None,
               key: str = "pareto") -> list[dict]:
    """Set ``row[key]`` to whether each row lies on the Pareto front of its group (in place).

    Parameters
    ----------
    rows : list of dict
    cost, error : str
        Column names of the two minimised figures.
    group : column names
        Rows compete only with rows that share these values.
    eligible : str, optional
        Column holding a bool: ineligible rows (e.g. that trust too few
        pixels) are never on the front.
    """
    groups: dict[tuple, list[int]] = {}
    for i, r in enumerate(rows):
        groups.setdefault(tuple(r.get(g) for g in group), []).append(i)
    for idx in groups.values():
        c = [float(rows[i].get(cost, np.nan)) if rows[i].get(cost) is not None else np.nan for i in idx]
        e = [float(rows[i].get(error, np.nan)) if rows[i].get(error) is not None else np.nan for i in idx]
        if eligible is not None:
            e = [v if rows[i].get(eligible, True) else np.nan for v, i in zip(e, idx)]
        f = pareto_front(c, e)
        for i, on in zip(idx, f):
            rows[i][key] = bool(on)
    return rows


# ----------------------------------------------------------------------------- measurement
class _ErrorSink:
    """Writer stand-in for :func:`moire.pipeline.process`: keeps the frames and their hand-over times.

    The errors are computed after the run (:meth:`stats`), so that the timed interval between
    two frames holds only the pipeline's work and a copy, as a file writer's queue would.
    """

    def __init__(self):
        self.frames: list[tuple[np.ndarray, np.ndarray]] = []
        self.stamps: list[float] = []

    def append(self, t, h, valid, outline):
        self.frames.append((np.array(h), np.array(valid)))
        self.stamps.append(time.perf_counter())

    def set_attrs(self, **kw):
        pass

    def stats(self, truth: Sequence[np.ndarray], contour_m: float = 0.5e-3) -> dict:
        se, n, emax, kept, total, mkept, mtotal = 0.0, 0, 0.0, 0, 0, 0, 0
        for (h, valid), tr in zip(self.frames, truth):
            v = valid.astype(bool)
            e = (h.astype(np.float64) - tr)[v]
            se += float(np.sum(e * e))
            n += e.size
            if e.size:
                emax = max(emax, float(np.max(np.abs(e))))
            kept += int(v.sum())
            total += v.size
            mass = tr > contour_m
            mkept += int((v & mass).sum())
            mtotal += int(mass.sum())
        return {"rms_error_mm": 1e3 * math.sqrt(se / n) if n else float("nan"),
                "max_error_mm": 1e3 * emax if n else float("nan"), "kept_fraction": kept / max(total, 1),
                "mass_kept_fraction": mkept / max(mtotal, 1)}


def measurement_case(size_px: int, period_px: float, read_noise: float, n_frames: int, seed: int = 1,
                     bits: int = 8, scene: str = "late") -> dict:
    """A synthetic movie of the paper-like spreading release, with its truth.

    The field of view is the same at every size (205 mm across): the pixel
    shrinks as the image grows, the period stays ``period_px`` pixels. Shot
    noise equals read noise (relative to full scale). The frames are a late
    stretch of the spreading (tau from 0.75 to 1), the steps a 25 fps movie sees.

    Returns
    -------
    dict
        ``reference`` (image), ``frames`` (list of images), ``truth`` (list of
        h, m), ``geometry`` (:class:`moire.synth.FringeGeometry`), ``calibration``
        (exact :class:`moire.calibrate.PlateCalibration`), ``carrier``.
    """
    from moire import synth
    from moire.calibrate import PlateCalibration
    from moire.fringe import detect_carrier

    n = int(size_px)
    pix = 0.8e-3 * 256 / n
    g = synth.FringeGeometry(period_px=float(period_px), pixel_size_m=pix)
    cam = synth.CameraModel(read_noise=float(read_noise), shot_noise=float(read_noise), bits=bits,
                            blur_px=min(0.7, 0.15 * float(period_px)))
    x = (np.arange(n) - 80 * n / 256) * pix
    y = (np.arange(n) - n / 2) * pix
    ref = synth.render(None, g, cam, shape=(n, n), seed=seed)
    # "late": the slow end of the spreading (6-9 mm, gentle slopes); "early" (and "early-16px", the
    # same movie measured with 16 px fringes): just after release (11-16 mm, flanks steep enough to
    # push the local fringe frequency towards the band's edge)
    taus = np.linspace(0.75, 1.0, n_frames) if scene == "late" else np.linspace(0.15, 0.4, n_frames)
    frames = [synth.render(synth.spreading_release(x, y, t), g, cam, seed=seed, frame_seed=10 + i, shadows=False)
              for i, t in enumerate(taus)]
    car = detect_carrier(ref.image)
    cal = PlateCalibration(phase_per_m=g.phase_per_m, phase_per_m_std=0.0, curvature_per_m=0.0, plates=(),
                           carrier=car)
    return {"reference": ref.image, "frames": [f.image for f in frames], "truth": [f.thickness for f in frames],
            "geometry": g, "calibration": cal, "carrier": car}


def _process_options(case: dict, radius_fraction: float, taper: float, unwrap: str):
    from moire.pipeline import ProcessOptions

    # FFT threads and read-ahead as ``moire process`` runs them (the pipeline's defaults)
    return ProcessOptions(pixel_size_m=case["geometry"].pixel_size_m, fps=25.0, origin_px=(0.0, 0.0), release_frame=0,
                          radius_fraction=None if radius_fraction == "auto" else radius_fraction, taper=taper,
                          unwrap=unwrap)


def _timed_process(case: dict, opts) -> tuple[float, float, _ErrorSink, dict]:
    """One run of the pipeline over a case's movie: (s per frame, setup s, sink, report)."""
    from moire.pipeline import process

    sink = _ErrorSink()
    t0 = time.perf_counter()
    res = process(case["frames"], case["reference"], case["calibration"], opts, carrier=case["carrier"],
                  progress=False, writer=sink)
    st = np.array(sink.stamps)
    per = float(np.median(np.diff(st))) if st.size > 1 else float(st[0] - t0)
    return per, float(st[0] - t0), sink, res.report


def measure_settings(case: dict, *, radius_fraction: float | str = "auto", taper: float = 0.5, unwrap: str = "temporal",
                     repeats: int = 3) -> dict:
    """Process a :func:`measurement_case` movie; error and time per frame.

    The time per frame is the median interval between consecutive frames
    handed to the writer (the planning of the demodulator and the reference's
    spectrum, done once per movie, is ``setup_ms`` apart), then the median
    over repeats, after one untimed run (FFT plans, caches, lazy imports).

    Returns
    -------
    dict
        ``ms_per_frame``, ``setup_ms``, ``rms_error_mm``, ``max_error_mm``
        (over trusted pixels), ``kept_fraction`` (trusted / all pixels),
        ``mass_kept_fraction`` (trusted among pixels with h > 0.5 mm),
        ``fallback_frames`` (frames that needed spatial unwrapping), ``repeats``.
    """
    opts = _process_options(case, radius_fraction, taper, unwrap)
    _, _, sink, rep = _timed_process(case, opts)
    timed = [_timed_process(case, opts)[:2] for _ in range(max(1, repeats))]
    return _measurement_row(case, sink, rep, timed)


def _measurement_row(case, sink, rep, timed) -> dict:
    return {"ms_per_frame": 1e3 * statistics.median(t[0] for t in timed),
            "setup_ms": 1e3 * statistics.median(t[1] for t in timed), **sink.stats(case["truth"]),
            "fallback_frames": len(rep["temporal_fallback_frames"]), "repeats": len(timed)}


def _measurement_grid(quick: bool) -> tuple[dict, list[tuple[str, dict]]]:
    base = dict(MEASUREMENT_DEFAULTS)
    if quick:
        base["size_px"] = 128
        grid = [("default", {}), ("period_px", {"period_px": 6.0}), ("radius_fraction", {"radius_fraction": 0.3}),
                ("taper", {"taper": 1.0}), ("unwrap", {"unwrap": "spatial"}), ("read_noise", {"read_noise": 0.02})]
        return base, grid
    grid = [("default", {})]
    grid += [("period_px", {"period_px": p}) for p in (4.0, 6.0, 8.0, 16.0)]
    # "auto" (moire.fringe.default_radius_fraction) is one value at the 10 and 16 px of these movies;
    # the filter grid leaves out its explicit twin
    from moire.fringe import Carrier, default_radius_fraction

    dflt = (default_radius_fraction(Carrier.from_period(base["period_px"])), base["taper"])
    grid += [("filter", {"radius_fraction": r, "taper": t}) for r in (0.3, 0.4, 0.5, 0.6, 0.7)
             for t in (0.0, 0.25, 0.5, 1.0) if (r, t) != dflt]
    grid += [("unwrap", {"unwrap": "spatial"})]
    grid += [("read_noise", {"read_noise": s}) for s in (0.003, 0.012, 0.024)]
    grid += [("size_px", {"size_px": n}) for n in (256, 1024)]
    # the steep early movie, at 10 px and at 16 px (where the band is narrowest in pixels): what a
    # narrower band costs in accuracy and trusted pixels there
    for scene, p in (("early", 10.0), ("early-16px", 16.0)):
        grid += [("default", {"scene": scene, "period_px": p})]
        grid += [("filter", {"scene": scene, "period_px": p, "radius_fraction": r, "taper": t})
                 for r in (0.3, 0.4, 0.5, 0.6, 0.7) for t in (0.25, 0.5) if (r, t) != dflt]
    return base, grid


def measurement_suite(quick: bool = False, repeats: int | None = None, n_frames: int | None = None,
                      log: Callable[[str], None] | None = None) -> list[dict]:
    """Error against ms per frame of the fringe pipeline, one factor at a time around the defaults.

    Rows compete on the Pareto front (ms per frame, RMS error) with the rows
    of the same movie and noise level (noise is the camera's, not a setting),
    and only when no trusted pixel is off by more than 0.3 mm and they trust at
    least 90 % of the best coverage of the mass among them (an error over a
    few trusted pixels is no accuracy).

    Parameters
    ----------
    quick : bool
        128 px images, 3 frames, one repeat, six settings.
    repeats, n_frames : int, optional
        Override the repeats (default 5) and frames per movie (default 6).
    log : callable(str), optional
        Progress messages.

    Returns
    -------
    list of dict (columns :data:`MEASUREMENT_COLUMNS`)
    """
    base, grid = _measurement_grid(quick)
    reps = repeats or (1 if quick else 5)
    nf = n_frames or (3 if quick else 6)
    info = thread_info()
    # every movie is kept (about 150 MB for the full grid), so that the repeats can go round all the
    # settings in turn: a change of the machine's load then spreads over all of them alike
    cases: dict[tuple, dict] = {}
    plan = []
    for varied, change in grid:
        s = {**base, **change}
        key = (s["size_px"], s["period_px"], s["read_noise"], s["scene"])
        if key not in cases:
            cases[key] = measurement_case(s["size_px"], s["period_px"], s["read_noise"], nf, scene=s["scene"])
        opts = _process_options(cases[key], s["radius_fraction"], s["taper"], s["unwrap"])
        _, _, sink, rep = _timed_process(cases[key], opts)  # untimed: errors, and warm-up
        plan.append((varied, s, key, opts, sink, rep, []))
    for k in range(reps):
        for varied, s, key, opts, sink, rep, timed in plan:
            timed.append(_timed_process(cases[key], opts)[:2])
        if log:
            log(f"measurement: repeat {k + 1} of {reps} done")
    rows = []
    for varied, s, key, opts, sink, rep, timed in plan:
        r = _measurement_row(cases[key], sink, rep, timed)
        dflt = {**base, "scene": s["scene"], "period_px": s["period_px"] if varied in ("default", "filter") else base["period_px"]}
        w = opts.workers if opts.workers > 0 else info["cpu_count"]
        row = {"varied": varied, **s, "n_frames": nf, **r, "fft_workers": w, "prefetch": opts.prefetch,
               "is_default": s == dflt}
        rows.append(row)
        if log:
            log(f"measurement {varied}: {row['ms_per_frame']:.1f} ms/frame, RMS {row['rms_error_mm']:.4f} mm, "
                f"mass kept {row['mass_kept_fraction']:.3f}")
    # eligible: no trusted pixel off by more than the paper's 0.3 mm (never silently wrong), and at
    # least 90 % of the best coverage of the mass among the rows it competes with
    best: dict[tuple, float] = {}
    for row in rows:
        k = (row["scene"], row["read_noise"])
        best[k] = max(best.get(k, 0.0), row["mass_kept_fraction"])
    for row in rows:
        row["eligible"] = bool(row["max_error_mm"] < 0.3 and
                               row["mass_kept_fraction"] >= 0.9 * best[(row["scene"], row["read_noise"])])
    mark_front(rows, "ms_per_frame", "rms_error_mm", group=("scene", "read_noise"), eligible="eligible")
    return rows + worst_case_rows(rows)


def worst_case_rows(rows: Sequence[Mapping]) -> list[dict]:
    """Band-pass settings measured on every movie: worst RMS error and mean ms per frame.

    A default has to serve every movie, so the band-pass settings also compete
    on the worst of their errors over the movies that were measured with the
    whole filter grid (a movie is a scene at a fringe period: the late and
    early spreading at 10 px, the early one at 16 px; ``scene = "all
    (worst)"``); a setting ineligible on one movie is ineligible here.
    """
    keys = ("radius_fraction", "taper", "unwrap", "read_noise", "size_px")
    cand = [r for r in rows if r["varied"] in ("default", "filter")]
    movies = {(r["scene"], r["period_px"]) for r in cand}
    by: dict[tuple, list[Mapping]] = {}
    for r in cand:
        by.setdefault(tuple(r[k] for k in keys), []).append(r)
    periods = "/".join(f"{p:g}" for p in sorted({p for _, p in movies}))
    out = []
    for k, rs in by.items():
        if {(r["scene"], r["period_px"]) for r in rs} != movies or len(movies) < 2:
            continue
        out.append({"scene": "all (worst)", "varied": rs[0]["varied"], **dict(zip(keys, k)), "period_px": periods,
                    "n_frames": rs[0]["n_frames"], "ms_per_frame": float(np.mean([r["ms_per_frame"] for r in rs])),
                    "rms_error_mm": max(r["rms_error_mm"] for r in rs),
                    "max_error_mm": max(r["max_error_mm"] for r in rs),
                    "mass_kept_fraction": min(r["mass_kept_fraction"] for r in rs),
                    "eligible": all(r["eligible"] for r in rs), "repeats": rs[0]["repeats"],
                    "fft_workers": rs[0]["fft_workers"], "prefetch": rs[0].get("prefetch"),
                    "is_default": all(r["is_default"] for r in rs)})
    mark_front(out, "ms_per_frame", "rms_error_mm", eligible="eligible")
    return out


# ----------------------------------------------------------------------------- simulation
class _Null:
    """Writer that drops frames (the run's own cost of making them is still paid)."""

    frames = 0

    def append(self, *a, **k):
        self.frames += 1


def _strip_scene(dx: float, cfl: float, h0: float = 0.02, length: float = 0.5, t_end: float = 0.3, order: int = 1):
    from sim.scene import scene_from_dict

    # one row across: the open (zero-gradient) side boundaries make it exactly 1-D
    return scene_from_dict({
        "plane": {"angle_deg": 30.0, "x_min_m": -0.6, "x_max_m": 0.6, "y_min_m": -dx / 2, "y_max_m": dx / 2},
        "material": {"friction": "coulomb", "coulomb_deg": 21.0},
        "release": {"shape": "box", "length_m": length, "thickness_m": h0},
        "numerics": {"scheme": "godunov", "dx_m": dx, "cfl": cfl, "t_end_s": t_end, "output_every_s": t_end,
                     "stop_at_rest": False, "order": order}})


_DAM = {"h0": 0.02, "theta": math.radians(30.0), "delta": math.radians(21.0), "t": 0.3, "window_m": -0.25}


def _dam_error(x: np.ndarray, h: np.ndarray) -> float:
    ha = mangeney_dam_break(x, _DAM["t"], _DAM["h0"], _DAM["theta"], _DAM["delta"])
    # the rear of the 0.5 m reservoir has not reached x > -0.25 m at t = 0.3 s
    w = x > _DAM["window_m"]
    return float(np.abs(h - ha)[w].sum() / ha[w].sum())


def dam_break_godunov(dx: float, cfl: float, repeats: int = 3, order: int = 1) -> dict:
    """Godunov on the 1-D Mangeney dam break: relative L1 error at t = 0.3 s and wall time."""
    from sim.run import simulate_godunov

    scene = _strip_scene(dx, cfl, order=order)
    wall, out = _median_run(lambda: simulate_godunov(scene, writer=_Null()), repeats)
    return {"wall_s": wall, "repeats": repeats, "n_steps": out["n_steps"], "cell_updates": out["cell_updates"],
            "l1_rel": _dam_error(out["x"], out["h"][0])}


def dam_break_lagrange(n_elements: int, dt: float | None = None, repeats: int = 3, out_dx: float = 1e-3,
                       fraction: float = 0.9) -> dict:
    """The Lagrangian scheme on the same dam break (n elements along x, 2 across, sides symmetric).

    ``dt = None``: each step ``fraction`` of the mesh's stability bound (the scene default's rule,
    ``numerics.lagrange_cfl``). The error is measured on the thickness rasterised onto a ``out_dx``
    grid (what a run writes).
    """
    from sim import lagrange as lg
    from sim.friction import Material, friction_params

    fric = friction_params(Material(friction="coulomb", coulomb_deg=21.0))
    x = np.arange(-0.6 + out_dx / 2, 0.6, out_dx)
    y = np.array([-out_dx / 2, out_dx / 2])  # two square cells across a 2 mm wide strip
    xn0, yn0 = lg.mesh_rectangle(-0.5, 0.0, -out_dx, out_dx, n_elements, 2)
    mesh = lg.LagrangeMesh(xn0, yn0, _DAM["h0"] * lg.element_areas(xn0, yn0), (False, False, True, True))
    bound, _ = lg.stability_dt(xn0, yn0, mesh.volume, _DAM["theta"], 1.0, symmetric=mesh.symmetric, fric=fric)

    def run():
        r = lg.run_mesh(mesh, angle_rad=_DAM["theta"], K=1.0, fric=fric, dt=fraction * bound if dt is None else dt,
                        t_end=_DAM["t"], stop_at_rest=False, fraction=fraction if dt is None else 0.0)
        h, _, _ = lg.rasterise(r["xn"], r["yn"], r["un"], r["vn"], r["volume"], x, y, mesh.symmetric)
        return {"h": h, "steps": r["steps"], "t": r["t"]}

    wall, out = _median_run(run, repeats)
    return {"wall_s": wall, "repeats": repeats, "n_steps": out["steps"], "cell_updates": None,
            "dt_s": dt if dt is not None else out["t"] / max(out["steps"], 1),
            "l1_rel": _dam_error(x, out["h"].mean(axis=0))}


def _cap_scene(quick: bool, overrides: Sequence[str] = ()):
    from sim.scene import load_scene

    if quick:
        # the small cap on a smaller plane, compared 0.5 s after release (still moving)
        base = ["release.preset=small", "plane.x_min_m=-0.06", "plane.x_max_m=0.3", "plane.y_min_m=-0.09",
                "plane.y_max_m=0.09", "numerics.t_end_s=0.5"]
    else:
        base = []
    return load_scene(SCENES / "medium_cap_23deg.toml", [*base, "numerics.output_every_s=0.5", *overrides])


def _run_scene(scene, active: bool = True) -> dict:
    """Run a scene with the scheme it names; final state and counters."""
    from sim.run import simulate, simulate_godunov

    if scene.numerics.scheme == "godunov":
        w = _Null()
        out = simulate_godunov(scene, writer=w, active=active)
        return {"h": out["h"], "x": out["x"], "y": out["y"], "n_steps": out["n_steps"],
                "cell_updates": out["cell_updates"], "time_to_rest_s": out["time_to_rest_s"], "t_s": out["t_s"],
                "frames": w.frames}
    w = _Null()
    res = simulate(scene, writer=w)
    return {"h": res.final_h, "x": res.x, "y": res.y, "n_steps": res.figures.get("n_steps"), "cell_updates": None,
            "time_to_rest_s": res.figures.get("time_to_rest_s"), "t_s": res.figures.get("t_end_s"),
            "frames": w.frames, "dt_s": (res.stats or {}).get("dt_s")}


def cap_reference(quick: bool = False, cache_dir: str | os.PathLike | None = None,
                  log: Callable[[str], None] | None = None) -> dict:
    """Fine-grid finite-volume reference of the medium cap (quick: the small cap at 3 mm, 0.5 s).

    Second order at 0.75 mm (CFL 0.45) where ``sim.muscl`` is present, else first order at
    0.5 mm: finer, or of higher order, than every setting the suite measures. A 1 mm first-order
    reference (used until this version) shares the coarser first-order runs' numerical diffusion
    and ranked them above the element scheme, whose deposit the refined grids move towards:
    first order L = 44.1, 44.4, 44.65 cm at 1, 0.75, 0.5 mm, second order 45.3, 45.15, 45.2 cm at
    3, 1.5, 1 mm, 35 x 35 elements 45.0 cm. The suite's finest rows of each order tell how far
    the reference itself is from converged.
    Cached as ``cache_dir/cap_reference_*.npz`` (keyed by the settings) since it is the dearest run
    (one and a half to two minutes on one thread).

    Returns
    -------
    dict
        ``h``, ``x``, ``y``, ``figures`` (deposit figures), ``dx_m``, ``wall_s``, ``threads``.
    """
    import json

    from moire.movie import deposit_figures

    order = 2 if _order2_available() and not quick else 1
    dx = 3e-3 if quick else REFERENCE_DX_M[order]
    key = f"cap_reference_{'quick' if quick else 'medium'}_godunov{order}_dx{dx * 1e3:g}mm_cfl0.45.npz"
    path = Path(cache_dir) / key if cache_dir is not None else None
    if path is not None and path.exists():
        z = np.load(path)
        return {"h": z["h"], "x": z["x"], "y": z["y"], "figures": json.loads(str(z["figures"])), "dx_m": dx,
                "order": order, "wall_s": float(z["wall_s"]), "threads": int(z["threads"]), "cached": True}
    scene = _cap_scene(quick, ["numerics.scheme=godunov", f"numerics.dx_m={dx}", "numerics.cfl=0.45",
                               f"numerics.order={order}"])
    if log:
        log(f"simulation: computing the cap reference (Godunov order {order}, dx = {dx * 1e3:g} mm); "
            f"cached in {cache_dir}")
    t0 = time.perf_counter()
    out = _run_scene(scene)
    wall = time.perf_counter() - t0
    fig = deposit_figures(out["h"], out["x"], out["y"], time_to_rest_s=out["time_to_rest_s"])
    import numba

    ref = {"h": out["h"], "x": out["x"], "y": out["y"], "figures": fig, "dx_m": dx, "order": order, "wall_s": wall,
           "threads": numba.get_num_threads(), "cached": False}
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, h=ref["h"], x=ref["x"], y=ref["y"], figures=json.dumps(fig, default=float), wall_s=wall,
                 threads=ref["threads"])
        os.replace(tmp, path)
    return ref


def _cap_errors(out: dict, ref: dict) -> dict:
    from scipy.interpolate import RegularGridInterpolator

    from moire.movie import deposit_figures

    fig = deposit_figures(out["h"], out["x"], out["y"])
    interp = RegularGridInterpolator((out["y"], out["x"]), out["h"], bounds_error=False, fill_value=0.0)
    Y, X = np.meshgrid(ref["y"], ref["x"], indexing="ij")
    h = interp(np.stack([Y, X], axis=-1))
    l1 = float(np.abs(h - ref["h"]).sum() / ref["h"].sum())
    rf = ref["figures"]

    def rel(k):
        return abs(fig[k] - rf[k]) / rf[k] if rf.get(k) else float("nan")

    return {"l1_rel": l1, "L_rel_err": rel("deposit_length_m"), "W_rel_err": rel("deposit_width_m"),
            "hmax_rel_err": rel("max_thickness_m")}


REFERENCE_DX_M = {1: 0.5e-3, 2: 0.75e-3}  # the medium cap's reference grid by order (see cap_reference)


def _order2_available() -> bool:
    """Whether the second-order finite-volume scheme (``numerics.order = 2``) is in this tree."""
    try:
        import sim.muscl  # noqa: F401
    except ImportError:
        return False
    return True


def _simulation_grid(quick: bool):
    """Settings of the simulation suite.

    Godunov rows are ``(dx, cfl, order)``; Lagrangian rows ``(n_elements, dt, fraction)`` with
    ``dt = None`` for the default rule (``fraction`` of the stability bound) or the paper's fixed
    5e-4 s (``fraction`` None).
    """
    o2 = _order2_available()
    if quick:
        dam_g = [(dx, c, 1) for dx in (6e-3, 3e-3) for c in (0.45, 0.9)] + ([(6e-3, 0.45, 2)] if o2 else [])
        dam_l = [(n, None, 0.9) for n in (25, 50)]
        cap_g = [(6e-3, c, 1) for c in (0.45, 0.9)] + ([(6e-3, 0.45, 2)] if o2 else [])
        cap_l = [(n, None, 0.9) for n in (10, 16)]
    else:
        dam_g = [(dx, c, 1) for dx in (6e-3, 3e-3, 1.5e-3, 0.75e-3) for c in (0.2, 0.45, 0.9)]
        if o2:
            dam_g += [(dx, c, 2) for dx in (6e-3, 3e-3, 1.5e-3, 0.75e-3) for c in (0.45, 0.9)]
        dam_l = [(n, dt, f) for n in (25, 50, 100, 200) for dt, f in ((None, 0.9), (None, 0.5), (5e-4, None))]
        cap_g = [(3e-3, c, 1) for c in (0.2, 0.45, 0.9)] + [(2e-3, c, 1) for c in (0.45, 0.9)] + \
                [(1.5e-3, c, 1) for c in (0.45, 0.9)] + [(1e-3, 0.9, 1), (0.75e-3, 0.45, 1)]
        if o2:
            cap_g += [(dx, c, 2) for dx in (3e-3, 2e-3, 1.5e-3) for c in (0.45, 0.9)]
        cap_l = [(n, None, f) for n in (15, 25, 35, 50) for f in (0.9, 0.5)] + [(35, 5e-4, None)]
    return dam_g, dam_l, cap_g, cap_l


def simulation_suite(quick: bool = False, repeats: int | None = None, cache_dir: str | os.PathLike | None = None,
                     log: Callable[[str], None] | None = None) -> list[dict]:
    """Error against wall time of both schemes: the analytic dam break and the medium cap.

    The Pareto front (wall time, ``l1_rel``) is marked per case. Defaults
    (``sim.scene.Numerics``): Godunov dx = 1.5 mm with CFL 0.45, first order, and the
    Lagrangian scheme with 35 elements per side and its step at 0.9 of the stability bound
    (what ``scheme = "auto"`` runs for a release on an empty plane).

    Parameters
    ----------
    quick : bool
        Coarse grids, the small cap 1 s after release against a 3 mm reference.
    repeats : int, optional
        Repeats of each timed run (default 3 for the dam break, 1 for the cap; quick 1).
    cache_dir : path, optional
        Where the cap reference is cached.

    Returns
    -------
    list of dict (columns :data:`SIMULATION_COLUMNS`)
    """
    from sim.scene import Numerics

    import numba

    d = Numerics()
    th = numba.get_num_threads()
    dam_g, dam_l, cap_g, cap_l = _simulation_grid(quick)
    rep_dam = repeats or (1 if quick else 3)
    rep_cap = repeats or (1 if quick else 2)
    rows = []
    # warm-up (compilation and cache loading stay out of the timings)
    for order in sorted({o for _, _, o in dam_g + cap_g}):
        dam_break_godunov(6e-3, 0.45, repeats=1, order=order)
    dam_break_lagrange(10, repeats=1)

    def lag_note(dt, f):
        return f"step {f:g} of the stability bound" if dt is None else "the paper's fixed step"

    for dx, c, order in dam_g:
        r = dam_break_godunov(dx, c, rep_dam, order)
        rows.append({"case": "dam break (Mangeney, 30 deg, 0.3 s)", "scheme": f"godunov-{order}", "dx_mm": dx * 1e3,
                     "cfl": c, **r, "threads": th, "is_default": dx == d.dx_m and c == d.cfl and order == d.order})
        if log:
            log(f"dam break godunov-{order} dx {dx * 1e3:g} mm cfl {c}: {r['wall_s']:.3f} s, L1 {r['l1_rel']:.4f}")
    for n, dt, f in dam_l:
        r = dam_break_lagrange(n, dt, rep_dam, fraction=f or 0.9)
        rows.append({"case": "dam break (Mangeney, 30 deg, 0.3 s)", "scheme": "lagrange", "n_elements": n,
                     "cfl": f, **r, "threads": th, "is_default": False,
                     "note": f"{lag_note(dt, f)}; n elements along x, 2 across (the 2-D default is 35 x 35)"})
        if log:
            log(f"dam break lagrange n {n} dt {r['dt_s']:.3g}: {r['wall_s']:.3f} s, L1 {r['l1_rel']:.4f}")
    ref = cap_reference(quick, cache_dir, log)
    case = ("small cap, 23 deg, state at 0.5 s" if quick else "medium cap, 23 deg, deposit") + \
        f" vs Godunov-{ref['order']} {ref['dx_m'] * 1e3:g} mm"
    for dx, c, order in cap_g:
        sc = _cap_scene(quick, ["numerics.scheme=godunov", f"numerics.dx_m={dx}", f"numerics.cfl={c}",
                                f"numerics.order={order}"])
        # the finest rows are single runs: they cost tens of seconds, far above the timer's noise
        wall, out = _median_run(lambda: _run_scene(sc), 1 if dx < 1e-3 else rep_cap)
        rows.append({"case": case, "scheme": f"godunov-{order}", "dx_mm": dx * 1e3, "cfl": c, "wall_s": wall,
                     "repeats": 1 if dx < 1e-3 else rep_cap, "n_steps": out["n_steps"],
                     "cell_updates": out["cell_updates"], **_cap_errors(out, ref), "threads": th,
                     "is_default": dx == d.dx_m and c == d.cfl and order == d.order})
        if log:
            log(f"cap godunov-{order} dx {dx * 1e3:g} mm cfl {c}: {wall:.2f} s, L1 {rows[-1]['l1_rel']:.4f}")
    out_dx = 3e-3 if quick else 1.5e-3
    for n, dt, f in cap_l:
        step = [f"numerics.lagrange_dt_s={dt}"] if dt is not None else [f"numerics.lagrange_cfl={f}"]
        sc = _cap_scene(quick, ["numerics.scheme=lagrange", f"numerics.n_elements={n}", *step,
                                f"numerics.dx_m={out_dx}"])
        row = {"case": case, "scheme": "lagrange", "n_elements": n, "cfl": f, "dx_mm": out_dx * 1e3,
               "threads": th, "is_default": n == d.n_elements and dt == d.lagrange_dt_s and f == d.lagrange_cfl}
        try:
            wall, out = _median_run(lambda: _run_scene(sc), rep_cap)
        except InputError as exc:  # a step above the mesh's stability bound: not a setting one can run
            rows.append({**row, "note": f"refused: {exc}"})
            continue
        rows.append({**row, "wall_s": wall, "repeats": rep_cap, "n_steps": out["n_steps"], "dt_s": out["dt_s"],
                     **_cap_errors(out, ref), "note": f"{lag_note(dt, f)}; output grid {out_dx * 1e3:g} mm"})
        if log:
            log(f"cap lagrange n {n} dt {out['dt_s']:.3g}: {wall:.2f} s, L1 {rows[-1]['l1_rel']:.4f}")
    mark_front(rows, "wall_s", "l1_rel", group=("case",))
    mark_front(rows, "wall_s", "l1_rel", group=("case", "scheme"), key="pareto_scheme")
    return rows


# ----------------------------------------------------------------------------- cost
def _cost_scenes(quick: bool, dx_m: float | None):
    from sim.scene import load_scene

    if quick:
        return [("mangeney_dam_break", load_scene(SCENES / "mangeney_dam_break.toml", ["numerics.dx_m=5e-3"])),
                ("medium_cap_23deg", load_scene(SCENES / "medium_cap_23deg.toml",
                                                ["numerics.dx_m=6e-3", "numerics.t_end_s=4.0",
                                                 "numerics.n_elements=12"]))]
    over = [f"numerics.dx_m={dx_m}"] if dx_m else []
    return [(name, load_scene(SCENES / f"{name}.toml", over if name != "mangeney_dam_break" else []))
            for name in ("mangeney_dam_break", "medium_cap_23deg", "small_cap_on_layer_23deg")]


def cost_suite(quick: bool = False, repeats: int | None = None, dx_m: float | None = None,
               log: Callable[[str], None] | None = None) -> list[dict]:
    """Wall time of the paper's scenes: active region on/off, each scheme, stop_at_rest on/off.

    ``vs_plain`` is the row's wall time divided into that of the plain run
    of the same scene and scheme (Godunov: whole grid and no stop at rest;
    Lagrangian: no stop at rest): how much faster modelling only what the
    scene needs makes it. The Lagrangian scheme has no active region: its
    elements cover only the mass by construction (``n/a``).

    Parameters
    ----------
    quick : bool
        Coarse grids and short runs.
    dx_m : float, optional
        Cell size for the cap scenes instead of their own (1.5 mm).
    """
    from sim.lagrange import check_lagrange_scene

    import numba

    th = numba.get_num_threads()
    reps = repeats or (1 if quick else 2)
    rows = []
    first_call_times()  # warm-up: compilation and cache loading stay out of the timings
    for name, scene in _cost_scenes(quick, dx_m):
        schemes = ["godunov"]
        try:
            check_lagrange_scene(replace(scene, numerics=replace(scene.numerics, scheme="lagrange")))
            schemes.append("lagrange")
        except InputError:
            pass
        group = []
        for scheme in schemes:
            if scheme == "lagrange":
                # untimed: the first run of a scene's mesh loads its kernels from Numba's cache
                # (about 0.4 s for a cap), which would land on the first timed row alone
                _run_scene(replace(scene, numerics=replace(scene.numerics, scheme=scheme)))
            for active in ((True, False) if scheme == "godunov" else (None,)):
                for stop in (True, False):
                    sc = replace(scene, numerics=replace(scene.numerics, scheme=scheme, stop_at_rest=stop))
                    wall, out = _median_run(lambda: _run_scene(sc, active=True if active is None else active), reps)
                    row = {"scene": name, "dx_mm": scene.numerics.dx_m * 1e3, "scheme": scheme,
                           "active_region": "n/a" if active is None else ("on" if active else "off"),
                           "stop_at_rest": stop, "wall_s": wall, "repeats": reps, "n_steps": out["n_steps"],
                           "cell_updates": out["cell_updates"], "t_simulated_s": out["t_s"],
                           "time_to_rest_s": out["time_to_rest_s"], "frames": out["frames"],
                           "threads": th}
                    group.append(row)
                    rows.append(row)
                    if log:
                        log(f"cost {name} {scheme} active {row['active_region']} stop {stop}: {wall:.2f} s")
        for scheme in schemes:
            mine = [r for r in group if r["scheme"] == scheme]
            plain = [r for r in mine if r["active_region"] in ("off", "n/a") and not r["stop_at_rest"]][0]
            for r in mine:
                r["vs_plain"] = plain["wall_s"] / r["wall_s"] if r["wall_s"] > 0 else float("nan")
    return rows


def defaults_on_front(rows: Sequence[Mapping], settings: Sequence[str], group: str | Sequence[str]) -> list[dict]:
    """The default rows of a suite and whether each lies on its group's Pareto front.

    Returns
    -------
    list of dict
        ``group``, ``settings`` (the default's values of ``settings``), ``on_front``,
        and ``beaten_by``: the front rows that are both faster and more accurate
        (empty when on the front).
    """
    keys = (group,) if isinstance(group, str) else tuple(group)
    out = []
    for r in rows:
        if not r.get("is_default"):
            continue
        g = tuple(r.get(k) for k in keys)
        same = [q for q in rows if tuple(q.get(k) for k in keys) == g and (q.get("pareto") or q.get("pareto_scheme"))]
        g = g[0] if len(g) == 1 else list(g)
        cost = "ms_per_frame" if "ms_per_frame" in r else "wall_s"
        err = "rms_error_mm" if "rms_error_mm" in r else "l1_rel"
        beaten = [{k: q.get(k) for k in (*settings, cost, err)} for q in same
                  if q is not r and q.get(cost) is not None and r.get(cost) is not None
                  and q[cost] <= r[cost] and q[err] <= r[err]]
        d = {"group": g, "settings": {k: r.get(k) for k in settings}, cost: r.get(cost), err: r.get(err),
             "on_front": bool(r.get("pareto")), "beaten_by": beaten}
        if "pareto_scheme" in r:
            d["on_scheme_front"] = bool(r["pareto_scheme"])
        out.append(d)
    return out


# ----------------------------------------------------------------------------- compile time
_COMPILE_SNIPPET = r"""
import sys, time, json
sys.path.insert(0, {root!r})
from sim.scene import load_scene
from sim.run import simulate
class Null:
    def append(self, *a, **k): pass
out = {{}}
for scheme in ("godunov", "lagrange"):
    s = load_scene({scene!r}, ["numerics.dx_m=6e-3", "numerics.t_end_s=0.05", "numerics.n_elements=8",
                               "numerics.scheme=" + scheme])
    t = []
    for _ in range(2):
        t0 = time.perf_counter(); simulate(s, writer=Null()); t.append(time.perf_counter() - t0)
    out[scheme] = t[0] - t[1]
print(json.dumps(out))
"""


def numba_compile_times(timeout_s: float = 900.0) -> dict:
    """Numba compile time of each scheme: first minus second call of a tiny run, empty cache, fresh interpreter.

    Returns
    -------
    dict
        ``{"godunov": s, "lagrange": s}`` (the first call of a process with a
        warm on-disk cache only loads the cached machine code).
    """
    import json

    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp)
        code = _COMPILE_SNIPPET.format(root=str(ROOT), scene=str(SCENES / "medium_cap_23deg.toml"))
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                           timeout=timeout_s)
        if r.returncode != 0:
            raise RuntimeError(f"compile-time measurement failed: {r.stderr.strip().splitlines()[-1:]}")
        return json.loads(r.stdout.strip().splitlines()[-1])


def first_call_times() -> dict:
    """First-call overhead of each scheme in this process (cache loading or compiling), s."""
    from sim.run import simulate
    from sim.scene import load_scene

    out = {}
    for scheme in ("godunov", "lagrange"):
        s = load_scene(SCENES / "medium_cap_23deg.toml", ["numerics.dx_m=6e-3", "numerics.t_end_s=0.05",
                                                          "numerics.n_elements=8", f"numerics.scheme={scheme}"])
        t = []
        for _ in range(2):
            t0 = time.perf_counter()
            simulate(s, writer=_Null())
            t.append(time.perf_counter() - t0)
        out[scheme] = t[0] - t[1]
    return out


# ----------------------------------------------------------------------------- tables
def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else ""
    if isinstance(v, float):
        if not math.isfinite(v):
            return ""
        if v == 0:
            return "0"
        a = abs(v)
        return f"{v:.4g}" if 1e-3 <= a < 1e5 else f"{v:.3e}"
    return str(v)


def write_tables(rows: Sequence[Mapping], columns: Sequence[str], folder: str | os.PathLike, name: str,
                 title: str = "", notes: Iterable[str] = ()) -> tuple[Path, Path]:
    """Write ``folder/name.csv`` (all columns, full precision) and ``folder/name.md`` (a Markdown table).

    Returns
    -------
    (csv_path, md_path)
    """
    import csv

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = folder / f"{name}.csv", folder / f"{name}.md"
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow(["" if r.get(c) is None else r.get(c) for c in columns])
    lines = [f"## {title}", ""] if title else []
    lines += [f"- {n}" for n in notes]
    if notes:
        lines.append("")
    lines.append("| " + " | ".join(columns) + " |")
    lines.append("|" + "---|" * len(columns))
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(c)) for c in columns) + " |")
    md_path.write_text("\n".join(lines) + "\n")
    return csv_path, md_path


def plot_front(rows: Sequence[Mapping], folder: str | os.PathLike, name: str, *, x: str, y: str, label: str,
               title: str = "", xlabel: str | None = None, ylabel: str | None = None) -> Path:
    """PNG of error against cost, one line per ``label``, Pareto points ringed, defaults starred."""
    from matplotlib.figure import Figure

    from compare.figures import draw_speed_error

    fig = Figure(figsize=(6.0, 4.2), layout="constrained")
    ax = fig.subplots()
    draw_speed_error(ax, rows, x=x, y=y, label=label)
    pts = [(float(r[x]), float(r[y])) for r in rows if r.get("pareto") and r.get(x) and r.get(y)]
    if pts:
        pts.sort()
        px, py = zip(*pts)
        ax.step(px, py, where="post", color="k", linewidth=0.8, alpha=0.6, zorder=1)
        ax.scatter(px, py, s=130, facecolors="none", edgecolors="k", linewidths=1.2, zorder=3,
                   label="Pareto front")
    dft = [(float(r[x]), float(r[y])) for r in rows if r.get("is_default") and r.get(x) and r.get(y)]
    if dft:
        dx_, dy_ = zip(*dft)
        ax.scatter(dx_, dy_, marker="*", s=220, color="#D55E00", edgecolors="k", zorder=4, label="default")
    ax.set_xlabel(xlabel or x)
    ax.set_ylabel(ylabel or y)
    if title:
        ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, frameon=False)
    path = Path(folder) / f"{name}.png"
    fig.savefig(path, dpi=120)
    return path
