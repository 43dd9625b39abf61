"""Compare an experiment and a model thickness movie: scores.json, figures, index.html.

:func:`compare_movies` returns the contract's scores (DESIGN.md, ``compare``)::

    {"alignment": {"shift_x_m", "shift_y_m", "time_offset_s", ...},  # applied to the model
     "deposit": {"experiment": {...}, "model": {...}, "relative_error": {...}},
     "deposit_difference_m": {...},  # positions and extents, model - experiment (m)
     "contours": [{"level_m", "jaccard", "mean_distance_m", "hausdorff_m"}, ...],  # deposit
     "profile": {"rmse_m", "max_error_m"},                           # release axis, deposit
     "times": [{"time_s", "jaccard", "profile_rmse_m", "front_x_m": {...}, ...}, ...]}

Values that cannot be computed (an empty region, a missing line) are ``None``
(JSON null), so the dict is exactly what ``scores.json`` holds.

:func:`write_report` writes ``scores.json``, ``figures/`` (PNG and PDF) and a
self-contained ``index.html`` (PNG figures embedded, PDFs linked relatively),
into a temporary folder renamed to the requested one only when complete.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import fields as dc_fields
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from moire.movie import DEFAULT_CONTOUR_M, InputError, ThicknessMovie, deposit_figures, json_ready, read_movie

from compare.align import AlignedPair, AlignOptions, align_movies, check_kind
from compare.metrics import (
    DEFAULT_LEVEL_STEP_M,
    MOVING_FIGURES,
    _deposit_region,
    centreline_profile,
    contour_levels,
    deposit_comparison,
    deposit_edges,
    frame_scores,
    front_stop,
    relative_errors,
    level_scores,
    profile_errors,
    subcell_front,
    truncated_figures,
)

__all__ = ["compare_movies", "compare_aligned", "write_report", "summary", "json_ready", "N_SNAPSHOTS"]

#: Columns of the fig. 5 layout.
N_SNAPSHOTS = 5

_ALIGN_KEYS = {f.name for f in dc_fields(AlignOptions)}


def _split_options(opts: dict) -> tuple[AlignOptions, dict]:
    unknown = set(opts) - _ALIGN_KEYS - {"contour_m", "level_step_m"}
    if unknown:
        raise InputError(f"unknown compare option(s): {', '.join(sorted(unknown))}")
    align = AlignOptions(**{k: v for k, v in opts.items() if k in _ALIGN_KEYS})
    return align, {"contour_m": float(opts.get("contour_m", DEFAULT_CONTOUR_M)),
                   "level_step_m": float(opts.get("level_step_m", DEFAULT_LEVEL_STEP_M))}


def _rest_time(m: ThicknessMovie) -> float | None:
    v = m.attrs.get("time_to_rest_s")
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def caveats(exp: ThicknessMovie, model: ThicknessMovie, pair: AlignedPair) -> list[str]:
    """What a reader of the deposit scores should know: a model that had not come to rest by its
    last frame (or whose file does not say), a side whose last frame shows no mass, or an
    experiment whose last frame (its "deposit") comes before the model came to rest (a single
    frame at the release, a movie cut short)."""
    notes = []
    rest = _rest_time(model)
    if model.kind == "simulation" and rest is None:
        if "time_to_rest_s" not in model.attrs:  # another simulator, an older file: unknown, not false
            notes.append(f"the model had not come to rest by its last frame (t = {float(model.time[-1]):g} s), or its "
                         "file does not say (no time_to_rest_s): its deposit is the state then")
        else:
            notes.append(f"the model had not come to rest by its last frame (t = {float(model.time[-1]):g} s): "
                         "its deposit is the state then")
    for side, m, h in (("experiment", exp, pair.exp_deposit), ("model", model, pair.model_deposit)):
        known = np.isfinite(h)
        if not (known & (np.where(known, h, 0.0) > DEFAULT_CONTOUR_M)).any():
            notes.append(f"the {side}'s last frame (t = {float(m.time[-1]):g} s) shows no mass above "
                         f"{DEFAULT_CONTOUR_M * 1e3:g} mm on the compared grid: its deposit figures are empty and "
                         "the deposit is not scored (the wrong file, or a movie of the bare plane?)")
    if rest is not None:
        te = float(exp.time[-1])
        steps = [float(np.median(np.diff(m.time))) for m in (exp, model) if m.time.size > 1]
        rest += pair.alignment.time_offset_s  # on the experiment's clock
        if te + 2.0 * max(steps, default=0.0) < rest:
            notes.append(f"the experiment's last frame (t = {te:g} s), scored as its deposit, comes before the "
                         f"model came to rest (t = {rest:g} s)")
    return notes


#: Deposit figures that are times (s): each movie's on its own clock; compared after adding the
#: time offset to the model's.
_TIME_FIGURES = ("time_to_rest_s", "front_stop_s")

_EDGE_WORDS = {"x_max": "downslope", "x_min": "upslope", "y_min": "y_min", "y_max": "y_max", "peak": "thickest cell"}


#: Deposit figures that are positions or extents (m): equal within a fraction of a cell.
_POSITION_FIGURES = ("runout_m", "rear_m", "deposit_length_m", "deposit_width_m")

#: Figures compared with the model's own (unresampled) ones when nothing cuts its deposit.
_OWN_FIGURES = ("max_thickness_m", "volume_m3")

#: Other figures (volume, thickness, times) are equal within this relative tolerance: the same cells
#: summed over a larger grid differ by round-off (volume 1.2149998624382518e-4 and ...521e-4).
_SAME_RTOL = 1e-6


def _same_figures(a: dict, b: dict, cell_m: float) -> bool:
    """Whether two sets of deposit figures are the same up to round-off: positions within a tenth of a
    cell (``cell_m``), other numbers within :data:`_SAME_RTOL`, None and NaN equal only to themselves."""
    def same(k, u, v):
        if not (isinstance(u, (int, float)) and isinstance(v, (int, float))) or isinstance(u, bool):
            return u == v
        if math.isnan(u) or math.isnan(v):
            return math.isnan(u) and math.isnan(v)
        atol = 0.1 * cell_m if k in _POSITION_FIGURES else 0.0
        return math.isclose(u, v, rel_tol=_SAME_RTOL, abs_tol=atol)

    return a.keys() == b.keys() and all(same(k, a[k], b[k]) for k in a)


#: Thinner than this fraction of the outline (0.5 um of 0.5 mm) is round-off, not mass (m / m).
_FILM_M = 1e-3


def _like_mass(h: np.ndarray, valid: np.ndarray, own_valid: np.ndarray, field: tuple[slice, slice],
               contour_m: float) -> np.ndarray:
    """The cells of the model's last frame ``h`` (on the extended common grid) that a like-for-like
    volume counts: its known cells inside the experiment's field (``valid``: without the pixels the
    experiment lacks), and beyond the field its deposit (:func:`moire.movie.deposit_region`) with
    the rim around it (the cells above round-off connected to it beyond the field), but not a layer
    or film there: mass beyond the field that is not connected to the deposit, or that reaches the
    border of the model's known cells (``own_valid``; a layer over the whole plane, whose cells
    under the deposit alone count)."""
    from scipy import ndimage

    from moire.movie import deposit_region

    inside = np.zeros(h.shape, dtype=bool)
    inside[field] = True
    beyond = valid & ~inside
    if not beyond.any():
        return valid.copy()
    hv = np.where(valid, h, np.nan)
    region = deposit_region(hv, contour_m)
    region = np.zeros(h.shape, dtype=bool) if region is None else region
    wet = beyond & (np.nan_to_num(hv, nan=0.0) > _FILM_M * contour_m)
    eight = np.ones((3, 3), dtype=bool)
    labels, n = ndimage.label(wet, structure=eight)
    if n:
        near = ndimage.binary_dilation(region, structure=eight)
        touching = np.unique(labels[near & wet])
        border = own_valid & ~ndimage.binary_erosion(own_valid, structure=eight, border_value=0)
        spread = np.unique(labels[border & wet])
        rim = np.isin(labels, np.setdiff1d(touching[touching > 0], spread))
    else:
        rim = np.zeros(h.shape, dtype=bool)
    return (valid & inside) | (beyond & region) | rim


def _fronts(frames, x: np.ndarray, y: np.ndarray, contour_m: float, field=None) -> np.ndarray:
    """Front of every frame of a movie, to a fraction of a cell (:func:`compare.metrics.subcell_front`), m."""
    out = []
    for h in frames:
        if field is not None:
            h = h[field]
        out.append(subcell_front(h, x, y, contour_m))
    return np.array(out, dtype=np.float64)


def _without_unmeasured(pair: AlignedPair) -> Iterator[np.ndarray]:
    """Every model frame on the extended grid (``pair.model_all``) with NaN, inside the field, where
    the experiment's frame nearest in time (after the time offset; its first or last beyond its
    span) has no value."""
    te = pair.exp_time_all_s
    for k, t in enumerate(pair.model_time_all_s):
        tau = float(t) + pair.alignment.time_offset_s
        i = int(np.clip(np.searchsorted(te, tau), 1, max(te.size - 1, 1))) if te.size > 1 else 0
        if te.size > 1 and abs(te[i - 1] - tau) <= abs(te[i] - tau):
            i -= 1
        h = np.array(pair.model_all[k], dtype=np.float64)
        h[pair.field] = np.where(np.isfinite(pair.exp_all[i]), h[pair.field], np.nan)
        yield h


def _frames_text(times_s: np.ndarray, ks: list[int]) -> str:
    """The matched frames ``ks`` (indices into ``times_s``, s, increasing) in words: "from t = a s on"
    when they run to the last frame, else their runs ("at t = a to b s, c s"), not "from" the first of
    them (QA qa10 F6: a release frame flagged alone read "from t = -0.06 s on", the next 27 not)."""
    runs, start = [], ks[0]
    for prev, k in zip(ks, ks[1:] + [None]):
        if k != prev + 1:
            runs.append((start, prev))
            start = k
    if len(runs) == 1 and runs[0][1] == len(times_s) - 1:
        return f"from t = {float(times_s[runs[0][0]]):g} s on"
    parts = [f"{float(times_s[a]):g} s" if a == b else f"{float(times_s[a]):g} to {float(times_s[b]):g} s"
             for a, b in runs]
    if runs[-1][1] == len(times_s) - 1:
        parts[-1] = f"from {float(times_s[runs[-1][0]]):g} s on"
    return "at t = " + ", ".join(parts)


def _add_moving(bounds: dict) -> None:
    """Add to a side's ``bounds`` the figures a flow still moving in its last frame has not reached
    (:data:`compare.metrics.MOVING_FIGURES`), the edges' own kept where both flag a figure."""
    for k, b in MOVING_FIGURES.items():
        bounds.setdefault(k, b)


#: The figures of :data:`compare.metrics.MOVING_FIGURES` in words, for the note.
_MOVING_WORDS = (" and its last frame, at another time than the other movie's, is no deposit: its "
                 + ", ".join(k for k, b in MOVING_FIGURES.items() if b == "lower" and k != "front_stop_s")
                 + " are lower bounds and its " + ", ".join(k for k, b in MOVING_FIGURES.items() if b == "upper")
                 + " an upper bound")


def _edge_note(side: str, edges: list[str], fig: dict, bounds: dict, region: str = "the compared region") -> str:
    where = ", ".join(_EDGE_WORDS[e] for e in edges)
    at = f", front at x = {fig['runout_m']:.4g} m" if "x_max" in edges and fig.get("runout_m") is not None else ""
    kinds = sorted(set(bounds.values()))
    what = " / ".join(f"{b} bounds" for b in kinds)
    return (f"the {side}'s deposit reaches the edge of {region} ({where}{at}): its "
            f"{', '.join(sorted(bounds))} are {what}, not scored (relative_error null; deposit.bounds)")


def compare_aligned(pair: AlignedPair, *, contour_m: float = DEFAULT_CONTOUR_M,
                    level_step_m: float = DEFAULT_LEVEL_STEP_M,
                    time_to_rest_s: tuple[float | None, float | None] = (None, None),
                    options: AlignOptions | None = None) -> dict:
    """Scores of an already aligned pair (see :func:`compare_movies`).

    Where a deposit reaches the edge of the region compared (the common grid, or pixels unknown on
    either side, at the deposit's extremes) the figures that edge may cut are flagged in
    ``deposit.bounds`` (``{side: {figure: "lower" | "upper"}}``; the edges in ``deposit.edges``),
    their relative errors are null and a note says so. ``deposit.model`` holds the model's own
    figures on its own grid, unresampled, all its cells, positions moved by the alignment's
    translation (its ``front_stop_s`` from its own frames, within one of its own cells): a model
    that runs out of the experiment's field of view keeps its own runout, length and volume, and
    only its own grid's border (mass leaving the simulated domain) flags them. With a rotation
    (``--rotation``) the model's own grid is not aligned with the experiment's axes, and its
    figures along them are taken on the common grid extended to hold the moved model (resampled;
    all its cells). When the model's figures on the common grid differ from those within the
    compared region (mass beyond the field, or under pixels the experiment lacks),
    ``deposit.model_in_field`` holds the latter, flagged by the region's edges
    (``edges.model_in_field``, ``bounds.model_in_field``). Relative errors compare like for like:
    with the model within the region when the experiment's deposit is cut; with the model on the
    extended common grid without the pixels the experiment lacks when some lie under its deposit;
    otherwise with the model on the extended common grid for positions and extents (its contour
    located on the experiment's cells) and its own figures for ``max_thickness_m`` and
    ``volume_m3`` (resampling cuts a peak). ``front_stop_s`` is always compared with the model's
    fronts on the common grid without the pixels the experiment lacks in each frame. Times in the
    deposit figures are on each movie's own clock; relative errors of times add
    ``alignment.time_offset_s`` to the model's.
    """
    x, y = pair.x, pair.y
    dep = deposit_comparison(pair.exp_deposit, pair.model_deposit, x, y, pair.deposit_valid,
                             contour_m=contour_m, time_to_rest_s=time_to_rest_s)
    he = np.where(pair.deposit_valid, pair.exp_deposit, np.nan)
    hm = np.where(pair.deposit_valid, pair.model_deposit, np.nan)
    contours = level_scores(he, hm, x, y, contour_levels(he, hm, level_step_m), contour_m=contour_m)
    # the centre line is the flow's axis, the model's y = 0, moved by the translation onto the
    # experiment: its y = 0 only when its origin is the release point (QA qa11 F7: an experiment whose
    # origin lay 30 mm off the release had its profile read 30 mm off the flow's axis, RMSE 0.390 mm for
    # 0.473 on it; with an image-corner origin on bare plane, null)
    axis = float(pair.alignment.shift_y_m)
    prof = profile_errors(centreline_profile(he, y, axis), centreline_profile(hm, y, axis), contour_m)
    times = []
    at_edge_k = {"experiment": [], "model": []}
    for k, t in enumerate(pair.time_s):
        ek, mk, vk = pair.exp[k], pair.model[k], pair.valid[k]
        s = frame_scores(ek, mk, x, y, vk, contour_m=contour_m, level_step_m=level_step_m, profile_y_m=axis)
        # a front at the edge of the compared region is where the region ends, not where the mass does
        at_edge = {side: "x_max" in deposit_edges(h, vk, contour_m=contour_m)
                   for side, h in (("experiment", ek), ("model", mk))}
        for side, v in at_edge.items():
            if v:
                at_edge_k[side].append(k)
        times.append({"time_s": float(t), "model_time_s": float(pair.model_time_s[k]), **s,
                      "front_at_edge": at_edge})

    # the model on its whole grid, all its own cells: its own figures, cut only by its own domain
    x_full = x if pair.x_full is None else pair.x_full
    y_full = y if pair.y_full is None else pair.y_full
    in_field = dep["model"]
    model_last = pair.model_all[len(pair.model_all) - 1] if pair.model_all is not None else pair.model_deposit
    own_valid = np.isfinite(model_last)
    # on the extended common grid (resampled, moved): to tell what the field cuts, and the model's own
    # figures only when a rotation leaves its own grid's axes other than the experiment's
    common = deposit_figures(model_last, x_full, y_full, contour_m=contour_m, time_to_rest_s=time_to_rest_s[1])
    on_own_grid = pair.model_own is not None and pair.x_model is not None
    if on_own_grid:
        # its own grid, unresampled, positions moved by the translation (QA qa9 F8: the demo's
        # model resampled onto the camera's 1 mm pixels read 2.760 mm for its own 2.789)
        own_last = pair.model_own[len(pair.model_own) - 1]
        own = deposit_figures(own_last, pair.x_model, pair.y_model, contour_m=contour_m,
                              time_to_rest_s=time_to_rest_s[1])
    else:
        own = dict(common)
    # like for like on the whole grid: inside the field the pixels the experiment lacks are left out
    like_valid = own_valid.copy()
    like_valid[pair.field] &= pair.deposit_valid
    like = deposit_figures(np.where(like_valid, model_last, np.nan), x_full, y_full, contour_m=contour_m,
                           time_to_rest_s=time_to_rest_s[1])
    # The experiment's volume is the volume within its field: the model's mass beyond it that is no
    # part of its deposit (a layer or film under the contour on a simulated plane larger than the
    # camera's view) is left out of the like-for-like volume and maximum; its deposit beyond the field
    # (a longer runout) and that deposit's rim stay (QA qa10 F3: an identical flow on a 0.3 mm film
    # scored volume +46 %, its 0.02 mm film +5.4 %)
    counted = _like_mass(model_last, like_valid, own_valid, pair.field, contour_m)
    cell_area = abs(float(x_full[1] - x_full[0]) * float(y_full[1] - y_full[0]))
    film_m3 = float(np.sum(model_last[like_valid & ~counted])) * cell_area
    if film_m3 > 0.0:
        like["volume_m3"] = float(np.sum(model_last[counted])) * cell_area
        like["max_thickness_m"] = float(np.max(model_last[counted])) if counted.any() else float("nan")
    edges = {"experiment": deposit_edges(pair.exp_deposit, pair.deposit_valid, contour_m=contour_m),
             "model": (deposit_edges(own_last, np.isfinite(own_last), contour_m=contour_m) if on_own_grid
                       else deposit_edges(model_last, own_valid, contour_m=contour_m))}
    edges_like = deposit_edges(model_last, like_valid, contour_m=contour_m)
    edges_in_field = deposit_edges(pair.model_deposit, pair.deposit_valid, contour_m=contour_m)

    # the front's arrest on each movie's own clock, from all its frames (not the paired ones)
    cell = max(abs(float(x[1] - x[0])), abs(float(y[1] - y[0])))
    # a front still moving over a movie's last frames has not arrested in it: its front_stop_s is a lower
    # bound (the last frame's time), unless the movie says it is at rest then (a simulation's
    # time_to_rest_s); {which: (front's advance over its last frames m, from s, to s)} (QA qa10 F8)
    moving: dict[str, tuple[float, float, float]] = {}

    def stop(name, times_s, fronts, tol, rest):
        t_all = np.asarray(times_s, dtype=np.float64)
        value, bound = front_stop(t_all, fronts, tol, at_rest=rest is not None and rest <= t_all[-1] + 1e-9)
        if bound is not None:
            k = np.flatnonzero(np.isfinite(fronts))
            moving[name] = (float(fronts[k[-1]] - fronts[k[-2]]) if k.size > 1 else float("nan"),
                            float(t_all[k[-2]]) if k.size > 1 else float("nan"), value)
        return value

    if pair.exp_all is not None:
        dep["experiment"]["front_stop_s"] = stop("experiment", pair.exp_time_all_s,
                                                 _fronts(pair.exp_all, x, y, contour_m), cell, time_to_rest_s[0])
        common["front_stop_s"] = stop("common", pair.model_time_all_s,
                                      _fronts(pair.model_all, x_full, y_full, contour_m), cell, time_to_rest_s[1])
        if on_own_grid:  # its own frames, within one of its own cells
            own_cell = max(abs(float(pair.x_model[1] - pair.x_model[0])), abs(float(pair.y_model[1] - pair.y_model[0])))
            own["front_stop_s"] = stop("model", pair.model_time_all_s,
                                       _fronts(pair.model_own, pair.x_model, pair.y_model, contour_m), own_cell,
                                       time_to_rest_s[1])
        else:
            own["front_stop_s"] = common["front_stop_s"]
            if "common" in moving:
                moving["model"] = moving["common"]
        # like for like: each model frame without the pixels the experiment lacks at that time (its
        # nearest frame), as the deposit figures leave out those of its last frame (QA qa9 F3: a
        # shadow past an identical model's front: the experiment's front stopped at 0.900 s, the
        # model's unmasked at 0.991 s, +10.1 %)
        fl, ff = [], []
        for h in _without_unmeasured(pair):
            fl.append(subcell_front(h, x_full, y_full, contour_m))
            ff.append(subcell_front(h[pair.field], x, y, contour_m))
        like["front_stop_s"] = stop("like", pair.model_time_all_s, np.array(fl, dtype=np.float64), cell,
                                    time_to_rest_s[1])
        in_field["front_stop_s"] = stop("model_in_field", pair.model_time_all_s, np.array(ff, dtype=np.float64),
                                        cell, time_to_rest_s[1])
    # mass of the model's deposit outside the field (not merely under pixels the experiment lacks)
    region = _deposit_region(model_last, own_valid, contour_m)
    outside = region is not None and bool(region.sum() > region[pair.field].sum())
    # whether the field cuts the model's deposit (mass outside it, holes under it); the front's arrest
    # through time is told apart below
    static = lambda d: {k: v for k, v in d.items() if k != "front_stop_s"}  # noqa: E731
    differs = not _same_figures(static(common), static(in_field), cell)
    dep["model"] = own
    if differs:
        dep["model_in_field"] = in_field
    # A side still moving in its last frame has no deposit there. When the other side's last frame is
    # at the same time (after the offset) the two last frames are the same moment of the flow and are
    # compared as such (the front's arrest alone a bound); at different times its runout, length,
    # width and maximum are bounds of its deposit's (compare.metrics.MOVING_FIGURES), and the deposits'
    # contours and centre line compare two moments, not two deposits (QA qa11 F2: a camera stopped at
    # 0.8 s scored a perfect model at rest from 1 s runout +3.0 %, length +2.0 %, h max -3.4 %,
    # deposit Jaccard 0.966)
    off = pair.alignment.time_offset_s
    t_last = (float(pair.exp_time_all_s[-1]) if pair.exp_time_all_s is not None and pair.exp_time_all_s.size
              else float(pair.time_s[-1]),
              float(pair.model_time_all_s[-1]) + off if pair.model_time_all_s is not None
              and pair.model_time_all_s.size else float(pair.model_time_s[-1]) + off)
    steps = [float(np.median(np.diff(t))) for t in (pair.exp_time_all_s, pair.model_time_all_s)
             if t is not None and t.size > 1]
    apart = abs(t_last[0] - t_last[1]) > 0.5 * max(steps, default=0.0) + 1e-9

    def add_moving(b: dict) -> None:
        if apart:
            _add_moving(b)
        else:
            b["front_stop_s"] = "lower"

    bounds = {side: truncated_figures(e) for side, e in edges.items()}
    edge_bounds = {side: dict(b) for side, b in bounds.items()}  # for the edge notes
    for side in bounds:
        if side in moving:
            add_moving(bounds[side])
    # like for like: an experiment cut by an edge is compared with the model cut by the same region
    use_like = not (edges["experiment"] and differs)
    if use_like and _same_figures(static(like), static(common), cell):
        # nothing the experiment lacks touches the model's deposit: positions and extents on the
        # common grid (the model's contour placed between its cells, on the experiment's cells, so
        # its own coarser cells do not quantise them), its maximum and volume its own (resampling
        # cuts a peak: 2.760 mm for the demo model's 2.789), the front's arrest like for like
        other = {**like, **{k: own[k] for k in _OWN_FIGURES if k in own}}
        other_bounds = truncated_figures(edges_like)
    elif use_like and film_m3 > 0.0 and _same_figures(static({**like, "volume_m3": common["volume_m3"]}),
                                                      static(common), cell):
        # only mass beyond the field outside the deposit is left out: the volume within, the rest
        # as above (the maximum its own: the film beyond does not hold it)
        other = {**like, **{k: own[k] for k in _OWN_FIGURES if k in own and k != "volume_m3"}}
        other_bounds = truncated_figures(edges_like)
    elif use_like:
        other, other_bounds = like, truncated_figures(edges_like)
    else:
        other, other_bounds = in_field, truncated_figures(edges_in_field)
    other_moving = moving.get("model_in_field" if other is in_field else "like")
    if other_moving is not None:
        add_moving(other_bounds)
    other = {k: (v + off if k in _TIME_FIGURES and isinstance(v, float) else v) for k, v in other.items()}
    rel = relative_errors(dep["experiment"], other)
    # positions and extents also as differences (model - experiment, m): the rear lies within a few
    # mm of the release point, where a relative error means nothing (QA qa9 F10: 1.6 mm read -78 %,
    # 3 mm +557 %), so its relative error is null and the difference says it
    diff = {k: (float(other[k]) - float(dep["experiment"][k])
                if isinstance(other.get(k), (int, float)) and isinstance(dep["experiment"].get(k), (int, float))
                else float("nan")) for k in _POSITION_FIGURES if k in dep["experiment"]}
    if "rear_m" in rel:
        rel["rear_m"] = float("nan")
    for k in set(bounds["experiment"]) | set(other_bounds):
        if k in rel:
            rel[k] = float("nan")
        if k in diff:
            diff[k] = float("nan")
    dep["relative_error"] = rel
    if differs:
        edges["model_in_field"] = edges_in_field
        bounds["model_in_field"] = truncated_figures(edges_in_field)
        if "model_in_field" in moving:
            add_moving(bounds["model_in_field"])
    dep["edges"] = edges
    dep["bounds"] = bounds
    notes = []
    if not min(y[0], y[-1]) <= axis <= max(y[0], y[-1]):
        notes.append(f"the release axis (the model's y = 0, at y = {axis:.4g} m in the experiment's coordinates) lies "
                     "outside the experiment's field: no centre-line profile (null)")
    unsettled = [side for side, mv in (("experiment", moving.get("experiment")),
                                       ("model", moving.get("model") or other_moving)) if mv is not None]
    if unsettled and apart:
        for c in contours:
            c.update(jaccard=float("nan"), mean_distance_m=float("nan"), hausdorff_m=float("nan"))
        prof = {k: float("nan") for k in prof}
        notes.append(f"the deposits' contours and centre line are not scored (null): the {' and the '.join(unsettled)}"
                     f"'s last frame is no deposit and the two last frames are at different times (t = {t_last[0]:g} "
                     f"and {t_last[1]:g} s, experiment clock); times[] scores the matched frames")
    if edges["experiment"]:
        notes.append(_edge_note("experiment", edges["experiment"], dep["experiment"], edge_bounds["experiment"]))
    if edges["model"]:
        notes.append(_edge_note("model", edges["model"], own, edge_bounds["model"], "its own grid"))
    for what, mv in (("the experiment's front", moving.get("experiment")), ("the model's front", moving.get("model")),
                     ("the model's front as compared (without the pixels the experiment lacks)",
                      other_moving if "model" not in moving else None)):
        if mv is not None:
            notes.append(f"{what} was still moving over its last frames ({mv[0] * 1e3:.3g} mm from t = {mv[1]:g} to "
                         f"{mv[2]:g} s, its own clock): it had not come to rest, so its front_stop_s is a lower bound "
                         f"(>= {mv[2]:g} s){_MOVING_WORDS if apart else ''}, not scored (relative_error null; "
                         "deposit.bounds)")
    if outside:
        notes.append(f"the model's mass extends beyond the compared region (its front at x = {own['runout_m']:.4g} m, "
                     f"{in_field['runout_m']:.4g} m within it): deposit.model holds its figures on its whole grid, "
                     "deposit.model_in_field within the region")
    # the pixels the experiment lacks where the model has mass, inside the field
    lacking = ~pair.deposit_valid & np.isfinite(pair.model_deposit)
    hm_lack = np.where(lacking, pair.model_deposit, 0.0)
    if not outside and (hm_lack > contour_m).any():
        notes.append("the experiment lacks pixels under the model's deposit: deposit.model holds the model's figures "
                     "on all its cells, deposit.model_in_field without those pixels (like for like)")
    elif not outside and differs and (hm_lack > _FILM_M * contour_m).any():
        notes.append(f"the experiment lacks pixels where the model has mass under its "
                     f"{contour_m * 1e3:g} mm outline: deposit.model holds the model's figures on all its cells, "
                     "deposit.model_in_field without those pixels (like for like)")
    if film_m3 > 1e-3 * abs(common["volume_m3"]):  # left out silently below a thousandth of the volume
        notes.append(f"the model has {film_m3:.3g} m3 ({100 * film_m3 / common['volume_m3']:.3g} % of its volume) "
                     f"beyond the compared region outside its deposit (a layer or film under the "
                     f"{contour_m * 1e3:g} mm outline, where the experiment has no pixels): that mass is left out "
                     "of the volume compared (like for like); deposit.model holds the figures of its whole grid")
    if use_like and not _same_figures({"front_stop_s": like.get("front_stop_s")},
                                      {"front_stop_s": common.get("front_stop_s")}, cell):
        notes.append(f"the experiment lacks pixels on the model's front's path: the model's front_stop_s without them, "
                     f"as compared, is {like['front_stop_s']:.4g} s on its own clock ({common['front_stop_s']:.4g} s "
                     "with them)")
    for side, ks in at_edge_k.items():
        if ks:
            notes.append(f"the {side}'s front within the compared region is at its downslope edge "
                         f"{_frames_text(pair.time_s, ks)} (experiment clock): those fronts are lower bounds "
                         "(times[].front_at_edge)")

    alignment = pair.alignment.to_dict()
    # frames are paired with the nearest model frame: say how far apart they may be
    mismatch = np.abs(pair.time_s - (pair.model_time_s + pair.alignment.time_offset_s))
    alignment["max_time_mismatch_s"] = float(mismatch.max()) if mismatch.size else float("nan")
    if options is not None:
        alignment.update(grid=options.grid, align_on=options.align_on)
    alignment.update(aligned_on_frame=pair.align_frame, release_measured_fraction=pair.release_measured_fraction,
                     release_gradient_fraction=pair.release_gradient_fraction,
                     aligned_gradient_fraction=pair.aligned_gradient_fraction)
    if pair.offset_note is not None:
        notes.insert(0, pair.offset_note)
    if pair.align_note is not None:
        notes.insert(0, pair.align_note)
    return json_ready({
        "alignment": alignment,
        "deposit": dep,
        "deposit_difference_m": diff,
        "contours": contours,
        "profile": prof,
        "times": times,
        "settings": {"contour_m": contour_m, "level_step_m": level_step_m},
        "notes": notes,
    })


def compare_movies(exp: ThicknessMovie, model: ThicknessMovie, **opts: Any) -> dict:
    """Align the model onto the experiment and score it.

    Parameters
    ----------
    exp, model : ThicknessMovie
        Measured and simulated movies (times from the release, plane
        coordinates from the release point).
    **opts
        ``contour_m`` (outline of the deposit, m, default 0.5 mm),
        ``level_step_m`` (contour spacing, m, default 0.5 mm), and any field of
        :class:`compare.align.AlignOptions` (``grid``, ``align_on``,
        ``rotation``, ``max_rotation_deg``, ``upsample``,
        ``time_offset_search_s``, ...).

    Returns
    -------
    dict
        The contract's scores (JSON-ready; None where undefined).

    Raises
    ------
    InputError
        Movies that cannot be compared (an experiment that is not of kind "experiment" or a model
        not of kind "simulation", different or non-finite angles, no overlap, empty).
    """
    return _aligned_scores(exp, model, opts)[1]


def _aligned_scores(exp: ThicknessMovie, model: ThicknessMovie, opts: dict,
                    names: tuple[str, str] = ("the experiment", "the model")) -> tuple[AlignedPair, dict, dict]:
    """:func:`compare_movies`'s work: the aligned pair, the scores (with their notes) and the
    scoring options. ``names``: how a refusal names the two movies."""
    align, score_opts = _split_options(opts)
    for m, expected, what in ((exp, "experiment", names[0]), (model, "simulation", names[1])):
        check_kind(m.kind, expected, what)
    pair = align_movies(exp, model, align)
    scores = compare_aligned(pair, time_to_rest_s=(_rest_time(exp), _rest_time(model)), options=align, **score_opts)
    scores["notes"] = caveats(exp, model, pair) + scores.get("notes", [])
    return pair, scores, score_opts


def summary(scores: dict) -> dict:
    """The few headline figures of a comparison (what ``moire compare`` prints)."""
    dep = scores["deposit"]
    first = next((c for c in scores["contours"]), None)
    return {
        "shift_x_m": scores["alignment"]["shift_x_m"],
        "shift_y_m": scores["alignment"]["shift_y_m"],
        "time_offset_s": scores["alignment"]["time_offset_s"],
        "deposit_jaccard": None if first is None else first["jaccard"],
        "profile_rmse_m": scores["profile"]["rmse_m"],
        "relative_error": {k: dep["relative_error"].get(k) for k in
                           ("deposit_length_m", "deposit_width_m", "max_thickness_m", "runout_m")},
        "matched_times": len(scores["times"]),
    }


# --- report --------------------------------------------------------------------------
def _release_radius(params: dict) -> float | None:
    """Footprint radius of a cap release from the resolved scene (m), if it says so."""
    rel = params.get("release") if isinstance(params, dict) else None
    if not isinstance(rel, dict) or rel.get("shape") != "cap":
        return None
    try:
        hc = float(rel["height_m"])
        R = float(rel["sphere_radius_m"])
    except (KeyError, TypeError, ValueError):
        return None
    r2 = 2 * R * hc - hc * hc
    return math.sqrt(r2) if r2 > 0 else None


def _snapshot_indices(n: int, k: int = N_SNAPSHOTS) -> list[int]:
    """Frames of the fig. 5 layout: k evenly spread after the release, the last included.

    The release itself is left out when there are enough frames (as in the
    paper, whose first model panel draws the cap's footprint as a circle).
    """
    if n <= k:
        return list(range(n))
    return sorted({int(round(v)) for v in np.linspace(1, n - 1, k)})


def _figures(pair: AlignedPair, scores: dict, exp: ThicknessMovie, model: ThicknessMovie, folder: Path,
             level_step_m: float) -> list[tuple[str, str, list[Path]]]:
    from compare import figures as F

    out = []
    idx = _snapshot_indices(pair.time_s.size)
    prof = lambda h: centreline_profile(h, pair.y, pair.alignment.shift_y_m)  # noqa: E731  (the release axis)
    fig = F.figure_time_evolution([float(pair.time_s[i]) for i in idx], [pair.exp[i] for i in idx],
                                  [pair.model[i] for i in idx], pair.x, pair.y,
                                  step_m=level_step_m, release_radius_m=_release_radius(model.parameters),
                                  profile=prof, model_times_s=[float(pair.model_time_s[i]) for i in idx],
                                  # the release moved like the model frames drawn (QA qa10 F5: the circle sat
                                  # at the origin, off a model moved by 6.4 / 4.1 mm)
                                  release_centre_m=(pair.alignment.shift_x_m, pair.alignment.shift_y_m))
    out.append(("time_evolution", "Time evolution: experiment contours (top), model contours (middle, "
                "titled with the model's own time), "
                "thickness along the release axis, the model's y = 0 (bottom; solid experiment, dotted model), "
                "contours every "
                f"{level_step_m * 1e3:g} mm (paper fig. 5 layout).", F.save_figure(fig, folder, "time_evolution")))
    # figures show the whole model; only the scores leave out what the experiment did not see
    he, hm = pair.exp_deposit, pair.model_deposit
    fig = F.figure_deposits([(f"{exp.angle_deg:g} deg", (he, pair.x, pair.y), (hm, pair.x, pair.y))],
                            step_m=level_step_m)
    out.append(("deposit", "Deposits, experiment (top) and model (bottom), contours every "
                f"{level_step_m * 1e3:g} mm (paper fig. 6 layout).", F.save_figure(fig, folder, "deposit")))
    if scores["times"]:
        fig = F.figure_scores_vs_time(scores["times"])
        out.append(("scores_vs_time", "Front position of both sides (open circles: at the downslope edge of "
                    "the compared region, a lower bound) and Jaccard index of the outline "
                    f"(h > {scores['settings']['contour_m'] * 1e3:g} mm) through time.",
                    F.save_figure(fig, folder, "scores_vs_time")))
    mat = model.parameters.get("material") if isinstance(model.parameters, dict) else None
    if isinstance(mat, dict) and mat.get("friction", "pouliquen") == "pouliquen":
        try:
            law = F.friction_law_from_material(mat)
        except ImportError:
            law = None
        if law is not None:
            fig = F.figure_friction_law(*law)
            out.append(("friction_law", "The model's friction law: starting and stopping angles against h "
                        "(paper fig. 3) and mu(h, Fr) for several h, stars at Fr = 0 (fig. 4).",
                        F.save_figure(fig, folder, "friction_law")))
    return out


def _fmt(v: Any, scale: float = 1.0, unit: str = "", digits: int = 4) -> str:
    if v is None:
        return "&ndash;"
    if isinstance(v, (int, float)):
        return f"{v * scale:.{digits}g}{(' ' + unit) if unit else ''}"
    return html.escape(str(v))


def _table(headers: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _html(scores: dict, figs, exp_path: str, model_path: str, exp: ThicknessMovie, model: ThicknessMovie,
          folder: Path) -> str:
    a = scores["alignment"]
    dep = scores["deposit"]
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<title>moire compare report</title><style>",
        "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#111}",
        "table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #bbb;padding:2px 8px;"
        "text-align:right}th{background:#eee}figure{margin:1.5em 0}img{max-width:100%}",
        "pre{background:#f6f6f6;padding:0.5em;overflow:auto;max-height:24em;font-size:85%}",
        "</style></head><body>",
        "<h1>Experiment versus model</h1>",
        f"<p>Experiment: <code>{html.escape(str(exp_path))}</code> ({exp.kind}, {exp.shape[0]} frames, "
        f"{exp.shape[2]}&times;{exp.shape[1]} cells)<br>Model: <code>{html.escape(str(model_path))}</code> "
        f"({model.kind}, {model.shape[0]} frames, {model.shape[2]}&times;{model.shape[1]} cells)<br>"
        f"Plane angle {exp.angle_deg:g} deg. Scores: <a href='scores.json'>scores.json</a>.</p>",
        *(f"<p><b>Note:</b> {html.escape(n)}.</p>" for n in scores.get("notes", [])),
        *(f"<p><b>The {side}'s own notes</b> (from the file): {html.escape(v['notes'])}.</p>"
          for side, v in scores.get("inputs", {}).items() if v.get("notes")),
        "<h2>Alignment (applied to the model)</h2>",
        _table(["shift x", "shift y", "rotation", "time offset", "measured on t", "grid",
                "largest time between paired frames"],
               [[_fmt(a["shift_x_m"], 1e3, "mm"), _fmt(a["shift_y_m"], 1e3, "mm"),
                 _fmt(None if a["rotation_rad"] is None else math.degrees(a["rotation_rad"]), 1, "deg"),
                 _fmt(a["time_offset_s"], 1, "s"), _fmt(a["frame_time_s"], 1, "s"), _fmt(a.get("grid")),
                 _fmt(a.get("max_time_mismatch_s"), 1, "s", 3)]]),
        "<h2>Deposit</h2>",
    ]
    units = {"deposit_length_m": (1e2, "cm"), "deposit_width_m": (1e2, "cm"), "runout_m": (1e2, "cm"),
             "rear_m": (1e2, "cm"), "max_thickness_m": (1e3, "mm"), "volume_m3": (1e6, "cm3"),
             "time_to_rest_s": (1, "s"), "front_stop_s": (1, "s")}
    rows = []
    bounds = dep.get("bounds", {})
    in_field = dep.get("model_in_field")
    sign = {"lower": "&ge; ", "upper": "&le; "}

    def cell(side: str, fig: dict, k: str, sc: float, un: str) -> str:
        v = _fmt(fig.get(k), sc, un)
        b = bounds.get(side, {}).get(k)
        return sign[b] + v if b and fig.get(k) is not None else v

    for k in dep["experiment"]:
        sc, un = units.get(k, (1, ""))
        re = dep["relative_error"].get(k)
        name = html.escape(k) + (" (own clock)" if k in _TIME_FIGURES else "")
        row = [name, cell("experiment", dep["experiment"], k, sc, un), cell("model", dep["model"], k, sc, un)]
        if in_field is not None:
            row.append(cell("model_in_field", in_field, k, sc, un))
        d = scores.get("deposit_difference_m", {}).get(k)
        rows.append(row + [_fmt(None if re is None else 100 * re, 1, "%", 3), _fmt(d, 1e3, "mm", 3)])
    parts.append(_table(["figure", "experiment", "model"] + (["model within the compared region"] if in_field else [])
                        + ["relative error", "difference (model - exp.)"], rows))
    if bounds.get("experiment") or bounds.get("model"):
        parts.append("<p>&ge; / &le;: the deposit reaches the edge of the compared region there (or the "
                     "front was still moving over the movie's last frames: its last frame is no deposit), so the "
                     "figure is a "
                     "lower / upper bound and its relative error is not given.</p>")
    p = scores["profile"]
    parts.append(f"<p>Centre line (the release axis, the model's y = 0: y = {_fmt(a['shift_y_m'], 1e3, 'mm', 3)} in "
                 f"the experiment's coordinates): RMSE {_fmt(p['rmse_m'], 1e3, 'mm')}, largest error "
                 f"{_fmt(p['max_error_m'], 1e3, 'mm')}.</p>")
    parts.append("<h3>Contours of the deposit</h3>")
    parts.append(_table(["level", "Jaccard", "mean distance", "Hausdorff"],
                        [[_fmt(c["level_m"], 1e3, "mm"), _fmt(c["jaccard"], 1, "", 3),
                          _fmt(c["mean_distance_m"], 1e3, "mm", 3), _fmt(c["hausdorff_m"], 1e3, "mm", 3)]
                         for c in scores["contours"]]))
    parts.append("<h2>Through time</h2>")
    parts.append(_table(["t", "t model", "Jaccard (outline)", "profile RMSE", "front x exp.", "front x model",
                         "h max exp.", "h max model"],
                        [[_fmt(t["time_s"], 1, "s"), _fmt(t["model_time_s"], 1, "s"), _fmt(t["jaccard"], 1, "", 3),
                          _fmt(t["profile_rmse_m"], 1e3, "mm", 3),
                          _fmt(t["front_x_m"]["experiment"], 1e2, "cm"), _fmt(t["front_x_m"]["model"], 1e2, "cm"),
                          _fmt(t["max_thickness_m"]["experiment"], 1e3, "mm"), _fmt(t["max_thickness_m"]["model"], 1e3, "mm")]
                         for t in scores["times"]]))
    parts.append("<h2>Figures</h2>")
    for name, caption, paths in figs:
        png = next((q for q in paths if q.suffix == ".png"), None)
        links = " ".join(f"<a href='figures/{html.escape(q.name)}'>{html.escape(q.name)}</a>" for q in paths)
        img = ""
        if png is not None:
            data = base64.b64encode(png.read_bytes()).decode("ascii")
            img = f"<img alt='{html.escape(name)}' src='data:image/png;base64,{data}'>"
        parts.append(f"<figure id='{html.escape(name)}'>{img}<figcaption><b>{html.escape(name)}</b>: "
                     f"{html.escape(caption)} Files: {links}</figcaption></figure>")
    parts.append("<h2>Parameters</h2><h3>Experiment</h3><pre>"
                 + html.escape(json.dumps(exp.parameters, indent=1, sort_keys=True, default=str)) + "</pre>")
    parts.append("<h3>Model</h3><pre>"
                 + html.escape(json.dumps(model.parameters, indent=1, sort_keys=True, default=str)) + "</pre>")
    parts.append("</body></html>\n")
    return "\n".join(parts)


@contextmanager
def staged_folder(out_dir: str | os.PathLike, *, marker: str, what: str = "report") -> Iterator[Path]:
    """Build a folder under a temporary name; it replaces ``out_dir`` only when complete.

    Yields the temporary sibling folder. On leaving the block normally it
    replaces ``out_dir``; on any error it is removed and ``out_dir`` is left as
    it was. An existing ``out_dir`` must be empty or hold ``marker`` (the sign
    of a previous output of the same kind), so that no foreign folder is ever
    replaced. What the new folder does not itself hold is kept: every entry of
    the old ``out_dir`` whose name the new one lacks (the movies ``moire demo``
    leaves beside its report, which ``moire compare ... -o`` that folder reads,
    a user's notes) is carried into it before the swap, as hard links (copies
    where the file system has none), so the swap stays one rename and the old
    folder is removed only when the new one, with those entries, is in place.
    Entries the new folder holds (``scores.json``, ``index.html``,
    ``figures/``) are replaced whole.

    Raises
    ------
    InputError
        ``out_dir`` is a file or a foreign folder, or its parent is missing or
        not writable.
    """
    out_dir = Path(out_dir)
    if out_dir.exists():
        if not out_dir.is_dir():
            raise InputError(f"{what} folder is a file: {out_dir}")
        if any(out_dir.iterdir()) and not (out_dir / marker).is_file():
            raise InputError(f"{what} folder exists and is not a previous {what} (no {marker}): {out_dir}")
    parent = out_dir.parent if str(out_dir.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"parent folder of the {what} does not exist: {parent}")
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-", dir=parent))
    except OSError as exc:
        raise InputError(f"cannot write the {what} next to {out_dir}: {exc.strerror}") from exc
    try:
        os.chmod(tmp, 0o755)  # mkdtemp makes it private; a report is meant to be shared
        yield tmp
        old = None
        if out_dir.exists():
            # keep what the new folder does not replace (QA qa9 F7: re-comparing the demo's movies into
            # the demo's folder deleted them, exit 0)
            for entry in sorted(out_dir.iterdir()):
                if not os.path.lexists(tmp / entry.name):
                    _carry(entry, tmp / entry.name)
            old = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.old-", dir=parent))
            os.rmdir(old)
            os.replace(out_dir, old)
        os.replace(tmp, out_dir)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _carry(src: Path, dst: Path) -> None:
    """Recreate ``src`` (file, folder or symbolic link) at ``dst`` without moving it: files as hard
    links (a copy, metadata kept, where the file system refuses links), folders entry by entry."""
    if src.is_symlink():
        os.symlink(os.readlink(src), dst)
    elif src.is_dir():
        os.mkdir(dst)
        for entry in sorted(src.iterdir()):
            _carry(entry, dst / entry.name)
        shutil.copystat(src, dst)
    else:
        try:
            os.link(src, dst)
        except OSError:
            if not src.is_file():
                raise InputError(f"cannot keep {src} in the new folder (not a regular file)") from None
            shutil.copy2(src, dst)


#: Entries of a report folder that the report writes (replaced whole when a report is rewritten).
REPORT_ENTRIES = ("scores.json", "index.html", "figures")


def _read(path: Path, side: str) -> ThicknessMovie:
    """:func:`moire.movie.read_movie`, its refusals naming the file (some, such as coordinates
    that do not match the thickness, name only the arrays)."""
    try:
        return read_movie(path)
    except InputError as exc:
        if str(path) in str(exc):
            raise
        raise InputError(f"{side} {path}: {exc}") from None


def write_report(exp_path: str | os.PathLike, model_path: str | os.PathLike, out_dir: str | os.PathLike,
                 *, labels: tuple[str, str] | None = None, **opts: Any) -> dict:
    """Compare two movie files and write the report folder.

    Writes ``out_dir/scores.json`` (the scores), ``out_dir/figures/`` (PNG
    and PDF) and ``out_dir/index.html``. Everything is written into a
    temporary sibling folder that replaces ``out_dir`` only when complete; on
    any error nothing is left behind. An existing ``out_dir`` is replaced only
    if it is empty or a previous report (holds ``scores.json``); its entries
    other than the report's own (:data:`REPORT_ENTRIES`), such as the movies
    compared, are kept (see :func:`staged_folder`).

    Parameters
    ----------
    exp_path, model_path : path-like
        Thickness movies: the measurement and the simulation.
    out_dir : path-like
        Report folder.
    labels : (str, str), optional
        How the report names the two inputs (default: their paths).
    **opts
        As :func:`compare_movies`.

    Returns
    -------
    dict
        The scores.

    Raises
    ------
    InputError
        Not a thickness movie, empty movie, movies that cannot be compared,
        or an unusable report folder.
    """
    exp_path, model_path = Path(exp_path), Path(model_path)
    own = [Path(out_dir).resolve() / e for e in REPORT_ENTRIES]
    for side, p in (("experiment", exp_path), ("model", model_path)):
        rp = p.resolve()
        if any(rp == q or q in rp.parents for q in own):
            raise InputError(f"the {side} {p} is part of the report it would be replaced by: give another -o")
    with staged_folder(out_dir, marker="scores.json") as tmp:
        exp = _read(exp_path, "experiment")
        model = _read(model_path, "model")
        pair, scores, score_opts = _aligned_scores(exp, model, opts,
                                                   names=(f"the experiment {exp_path}", f"the model {model_path}"))
        names = (str(exp_path), str(model_path)) if labels is None else (str(labels[0]), str(labels[1]))
        # each input's own notes (moire process's: a misregistered reference, folded harmonics, an
        # unmeasured outline) travel with the scores they qualify
        scores["inputs"] = json_ready({
            side: {"path": name, "kind": m.kind, "angle_deg": m.angle_deg, "frames": m.shape[0],
                   "ny": m.shape[1], "nx": m.shape[2], "notes": str(m.attrs.get("notes") or "")}
            for side, name, m in (("experiment", names[0], exp), ("model", names[1], model))
        })
        figs = _figures(pair, scores, exp, model, tmp / "figures", score_opts["level_step_m"])
        # figure paths as they will be after the rename
        scores["figures"] = [f"figures/{q.name}" for _, _, paths in figs for q in paths]
        with open(tmp / "scores.json", "w") as f:
            json.dump(scores, f, indent=1, allow_nan=False)
        (tmp / "index.html").write_text(_html(scores, figs, names[0], names[1], exp, model, tmp))
    return scores
