"""Scores of a model thickness field against a measured one, on a common grid.

All functions take two fields on the same grid (experiment first) and a mask
of the pixels known on both sides; pixels the experiment marks invalid are
left out of every score. Lengths in m.

* :func:`jaccard` -- the Jaccard index |A & B| / |A | B| of the regions above a
  thickness level (the paper draws contours every 0.5 mm, figs. 5, 6).
* :func:`contour_distances` -- mean and maximum (Hausdorff) distance between
  the contour lines at a level, from ``skimage.measure.find_contours`` (sub-cell
  lines) and nearest-neighbour queries of a k-d tree on the densified lines.
* :func:`centreline_profile` / :func:`profile_errors` -- the thickness along
  y = 0 (the paper's third row of fig. 5) and its RMSE and largest error.
* :func:`deposit_comparison` -- the contract's deposit figures
  (:func:`moire.movie.deposit_figures`) of both sides and relative errors.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from moire.movie import DEFAULT_CONTOUR_M, deposit_figures

__all__ = [
    "DEFAULT_LEVEL_STEP_M",
    "contour_levels",
    "jaccard",
    "contour_lines",
    "contour_distances",
    "level_scores",
    "outline_jaccard",
    "MIN_REGION_CELLS",
    "MIN_LEVEL_FRACTION",
    "centreline_profile",
    "profile_errors",
    "relative_errors",
    "deposit_comparison",
    "frame_scores",
    "front_stop",
    "front_stop_time",
    "subcell_front",
    "deposit_edges",
    "truncated_figures",
    "EDGE_FIGURES",
    "MOVING_FIGURES",
]

#: Figures that a deposit reaching an edge of the region it is measured in may truncate, by
#: edge ("lower": the true value may be larger, "upper": smaller). Along the other axis the
#: figures are taken as measured. ``peak``: every thickest cell (ties included) lies on the edge.
EDGE_FIGURES = {
    "x_max": {"runout_m": "lower", "deposit_length_m": "lower", "volume_m3": "lower", "front_stop_s": "lower"},
    "x_min": {"rear_m": "upper", "deposit_length_m": "lower", "volume_m3": "lower"},
    "y_min": {"deposit_width_m": "lower", "volume_m3": "lower"},
    "y_max": {"deposit_width_m": "lower", "volume_m3": "lower"},
    "peak": {"max_thickness_m": "lower"},
}

#: Figures of a movie whose flow is still moving in its last frame (its front advanced more than the
#: tolerance over its last frames and the file does not say it is at rest then; :func:`front_stop`'s
#: bound): that frame is no deposit. A mass flowing downslope goes on lengthening (its front ahead of
#: its rear), spreading across and thinning, so its runout, length and width then are lower bounds of
#: its deposit's and its maximum thickness an upper bound (QA qa11 F2: a camera stopped at 0.8 s, the
#: front 3 mm a frame, scored a perfect model's runout +3.0 %, length +2.0 %, h max -3.4 %). The
#: volume is conserved, and the rear, which stops first, is taken as measured.
MOVING_FIGURES = {"front_stop_s": "lower", "runout_m": "lower", "deposit_length_m": "lower",
                  "deposit_width_m": "lower", "max_thickness_m": "upper"}

#: Spacing of contour levels, m (the paper's figures: every 0.5 mm).
DEFAULT_LEVEL_STEP_M = 0.5e-3

#: Largest spacing of points along a densified contour line, in cells. A distance
#: between lines is then exact to within half of this (much better away from
#: crossings: the error falls as spacing^2 / (8 distance)).
_DENSIFY_CELLS = 0.25


def contour_levels(h_a: np.ndarray, h_b: np.ndarray, step_m: float = DEFAULT_LEVEL_STEP_M) -> np.ndarray:
    """Levels step, 2 step, ... below the larger maximum of the two fields, m."""
    top = max(np.nanmax(h_a) if np.isfinite(h_a).any() else 0.0,
              np.nanmax(h_b) if np.isfinite(h_b).any() else 0.0)
    n = int(np.floor(top / step_m - 1e-9)) if step_m > 0 else 0
    return step_m * np.arange(1, max(n, 0) + 1)


def _mask(valid, shape) -> np.ndarray:
    return np.ones(shape, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)


def jaccard(h_a: np.ndarray, h_b: np.ndarray, level_m: float, valid: np.ndarray | None = None, *,
            min_cells: int = 0) -> float:
    """Jaccard index of the regions where each field exceeds ``level_m``.

    Parameters
    ----------
    h_a, h_b : ndarray (ny, nx)
        Thickness fields, m.
    level_m : float
        Thickness level, m.
    valid : ndarray bool, optional
        Pixels taking part (default: where both are finite).
    min_cells : int
        A region of fewer cells counts as empty.

    Returns
    -------
    float
        |A & B| / |A | B| in [0, 1]; NaN when both regions are empty.
    """
    ok = _mask(valid, h_a.shape) & np.isfinite(h_a) & np.isfinite(h_b)
    a = ok & (np.nan_to_num(h_a, nan=0.0) > level_m)
    b = ok & (np.nan_to_num(h_b, nan=0.0) > level_m)
    for r in (a, b):
        if np.count_nonzero(r) < min_cells:
            r[:] = False
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else float("nan")


def contour_lines(h: np.ndarray, x: np.ndarray, y: np.ndarray, level_m: float,
                  valid: np.ndarray | None = None) -> list[np.ndarray]:
    """Contour lines of ``h`` at ``level_m`` in plane coordinates.

    Returns
    -------
    list of ndarray (n, 2)
        Each line as (x, y) points in m (sub-cell, linear interpolation).
    """
    from skimage.measure import find_contours

    ok = _mask(valid, h.shape) & np.isfinite(h)
    above = ok & (np.where(ok, h, 0.0) > level_m)
    if not above.any():
        return []
    # only the box around the region above the level can hold its lines
    rows = np.flatnonzero(above.any(axis=1))
    cols = np.flatnonzero(above.any(axis=0))
    r0, r1 = max(rows[0] - 2, 0), min(rows[-1] + 3, h.shape[0])
    c0, c1 = max(cols[0] - 2, 0), min(cols[-1] + 3, h.shape[1])
    ok = ok[r0:r1, c0:c1]
    h = h[r0:r1, c0:c1]
    x = x[c0:c1]
    y = y[r0:r1]
    field = np.where(ok, h, 0.0).astype(np.float64)
    # pad with zeros so regions touching the border still give closed lines
    field = np.pad(field, 1)
    mask = np.pad(ok, 1, constant_values=True)
    dx = float(x[1] - x[0])
    dy = float(y[1] - y[0])
    lines = []
    for c in find_contours(field, level_m, mask=mask):
        c = c[np.all(np.isfinite(c), axis=1)]
        if c.shape[0] == 0:
            continue
        rows, cols = c[:, 0] - 1, c[:, 1] - 1
        lines.append(np.column_stack([x[0] + cols * dx, y[0] + rows * dy]))
    return lines


def _densify(lines: list[np.ndarray], spacing: float) -> np.ndarray:
    """Points along the polylines, no two consecutive ones farther apart than ``spacing``."""
    pts = []
    for ln in lines:
        if ln.shape[0] > 1:
            seg = np.diff(ln, axis=0)
            n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / spacing).astype(int))
            which = np.repeat(np.arange(seg.shape[0]), n)
            # fraction along each segment: 0, 1/n, ..., (n-1)/n
            start = np.repeat(np.cumsum(n) - n, n)
            frac = (np.arange(which.size) - start) / n[which]
            pts.append(ln[:-1][which] + frac[:, None] * seg[which])
        pts.append(ln[-1:])
    return np.concatenate(pts) if pts else np.zeros((0, 2))


def contour_distances(h_a: np.ndarray, h_b: np.ndarray, x: np.ndarray, y: np.ndarray, level_m: float,
                      valid: np.ndarray | None = None) -> tuple[float, float]:
    """Mean and Hausdorff distance between the contour lines of two fields at a level.

    The mean is over points spread evenly along both lines of the distance to
    the other line (symmetric); the Hausdorff distance is the larger of the
    two directed maxima.

    Returns
    -------
    (mean_distance_m, hausdorff_m) : tuple of float
        NaN when either field has no line at this level.
    """
    la = contour_lines(h_a, x, y, level_m, valid)
    lb = contour_lines(h_b, x, y, level_m, valid)
    spacing = _DENSIFY_CELLS * min(abs(float(x[1] - x[0])), abs(float(y[1] - y[0])))
    pa = _densify(la, spacing)
    pb = _densify(lb, spacing)
    if pa.shape[0] == 0 or pb.shape[0] == 0:
        return float("nan"), float("nan")
    d_ab, _ = cKDTree(pb).query(pa)
    d_ba, _ = cKDTree(pa).query(pb)
    mean = float((d_ab.sum() + d_ba.sum()) / (d_ab.size + d_ba.size))
    return mean, float(max(d_ab.max(), d_ba.max()))


#: Least number of cells of a region above a level for it to be scored (a 3 x 3 patch: the least whose
#: outline and area are resolved; a pixel or two above the outline is noise, not a deposit).
MIN_REGION_CELLS = 9

#: Least area of a side's region above a contour level, as a fraction of that side's outline
#: (h > contour_m), for the level to be scored: a level that one side reaches only on a few cells
#: (its maximum above the level by round-off: 1.0008 mm against 1 mm) has no contour to compare.
MIN_LEVEL_FRACTION = 0.01


def _cells_above(h: np.ndarray, valid: np.ndarray | None, level_m: float) -> int:
    ok = _mask(valid, h.shape) & np.isfinite(h)
    return int(np.count_nonzero(ok & (np.where(ok, h, 0.0) > level_m)))


def level_scores(h_a: np.ndarray, h_b: np.ndarray, x: np.ndarray, y: np.ndarray,
                 levels: np.ndarray, valid: np.ndarray | None = None, *,
                 contour_m: float = DEFAULT_CONTOUR_M) -> list[dict]:
    """Jaccard index and contour distances at each level (the contract's ``contours``).

    A level is scored only where both fields have a meaningful region above it: at least
    :data:`MIN_REGION_CELLS` cells and :data:`MIN_LEVEL_FRACTION` of that field's own outline
    (h > ``contour_m``). Elsewhere its ``jaccard``, ``mean_distance_m`` and ``hausdorff_m`` are NaN
    (null): one field's thicker summit is what ``max_thickness_m`` compares, not a contour.
    ``cells`` gives both regions' sizes.
    """
    out = []
    outline = [max(_cells_above(h, valid, contour_m), 1) for h in (h_a, h_b)]
    for lev in levels:
        n = [_cells_above(h, valid, float(lev)) for h in (h_a, h_b)]
        scored = all(k >= MIN_REGION_CELLS and k >= MIN_LEVEL_FRACTION * o for k, o in zip(n, outline))
        mean, haus = contour_distances(h_a, h_b, x, y, float(lev), valid) if scored else (float("nan"),) * 2
        out.append({"level_m": float(lev), "jaccard": jaccard(h_a, h_b, float(lev), valid) if scored else float("nan"),
                    "mean_distance_m": mean, "hausdorff_m": haus, "cells": {"experiment": n[0], "model": n[1]}})
    return out


def outline_jaccard(h_a: np.ndarray, h_b: np.ndarray, level_m: float, valid: np.ndarray | None = None) -> float:
    """:func:`jaccard` with a region of fewer than :data:`MIN_REGION_CELLS` cells taken as empty.

    NaN when both are then empty: a pixel or two above the outline on one side and nothing on the
    other is no deposit to score (it gave 0.0); a small region against a real one still scores 0.
    """
    return jaccard(h_a, h_b, level_m, valid, min_cells=MIN_REGION_CELLS)


def centreline_profile(h: np.ndarray, y: np.ndarray, y0_m: float = 0.0) -> np.ndarray:
    """Thickness along the line y = y0 (m), linear between the two nearest rows.

    Returns
    -------
    ndarray (nx,)
        NaN where either row is unknown, or everywhere if y0 is off the grid.
    """
    y = np.asarray(y, dtype=np.float64)
    if not (y[0] <= y0_m <= y[-1]):
        return np.full(h.shape[1], np.nan)
    j = int(np.clip(np.searchsorted(y, y0_m) - 1, 0, y.size - 2))
    w = (y0_m - y[j]) / (y[j + 1] - y[j])
    if w <= 1e-12:
        return np.asarray(h[j], dtype=np.float64)
    if w >= 1 - 1e-12:
        return np.asarray(h[j + 1], dtype=np.float64)
    return (1 - w) * np.asarray(h[j], dtype=np.float64) + w * np.asarray(h[j + 1], dtype=np.float64)


def profile_errors(p_a: np.ndarray, p_b: np.ndarray, floor_m: float = DEFAULT_CONTOUR_M) -> dict:
    """RMSE and largest error between two centre-line profiles.

    Taken over the span of x where either profile exceeds ``floor_m`` (the
    mass), so that the bare plane around it does not dilute the RMSE; points
    unknown on either side are left out.

    Returns
    -------
    dict
        ``rmse_m``, ``max_error_m`` (NaN when nothing to compare).
    """
    ok = np.isfinite(p_a) & np.isfinite(p_b)
    mass = ok & ((np.nan_to_num(p_a) > floor_m) | (np.nan_to_num(p_b) > floor_m))
    if not mass.any():
        return {"rmse_m": float("nan"), "max_error_m": float("nan")}
    idx = np.flatnonzero(mass)
    span = np.zeros_like(ok)
    span[idx[0]: idx[-1] + 1] = True
    d = (p_b - p_a)[span & ok]
    return {"rmse_m": float(np.sqrt(np.mean(d ** 2))), "max_error_m": float(np.max(np.abs(d)))}


def relative_errors(fig_exp: dict, fig_model: dict) -> dict:
    """(model - experiment) / |experiment| for every numeric figure both have."""
    out = {}
    for k, ve in fig_exp.items():
        vm = fig_model.get(k)
        try:
            ve_f, vm_f = float(ve), float(vm)
        except (TypeError, ValueError):
            continue
        out[k] = (vm_f - ve_f) / abs(ve_f) if np.isfinite(ve_f) and np.isfinite(vm_f) and ve_f != 0 else float("nan")
    return out


def _masked(h: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    return np.where(_mask(valid, h.shape) & np.isfinite(h), h, np.nan)


def deposit_comparison(h_exp: np.ndarray, h_model: np.ndarray, x: np.ndarray, y: np.ndarray,
                       valid: np.ndarray | None = None, *, contour_m: float = DEFAULT_CONTOUR_M,
                       time_to_rest_s: tuple[float | None, float | None] = (None, None)) -> dict:
    """The contract's ``deposit`` entry: figures of both deposits and relative errors.

    Both fields are masked alike (pixels unknown on either side left out), so
    a shadow in the measurement removes the same area from the model.
    """
    fe = deposit_figures(_masked(h_exp, valid), x, y, contour_m=contour_m, time_to_rest_s=time_to_rest_s[0])
    fm = deposit_figures(_masked(h_model, valid), x, y, contour_m=contour_m, time_to_rest_s=time_to_rest_s[1])
    return {"experiment": fe, "model": fm, "relative_error": relative_errors(fe, fm)}


def frame_scores(h_exp: np.ndarray, h_model: np.ndarray, x: np.ndarray, y: np.ndarray,
                 valid: np.ndarray | None = None, *, contour_m: float = DEFAULT_CONTOUR_M,
                 level_step_m: float = DEFAULT_LEVEL_STEP_M, profile_y_m: float = 0.0) -> dict:
    """Scores of one matched frame (an entry of the contract's ``times``, without time_s).

    The profile is read along y = ``profile_y_m`` (m; the release axis: the model's y = 0 moved by the
    alignment's translation).

    Returns
    -------
    dict
        ``jaccard`` (at ``contour_m``, :func:`outline_jaccard`), ``profile_rmse_m``, ``profile_max_error_m``,
        ``front_x_m``, ``max_thickness_m``, ``length_m``, ``width_m`` (each a dict
        ``experiment``/``model``), and ``contours`` (scores at every level).
    """
    he = _masked(h_exp, valid)
    hm = _masked(h_model, valid)
    fe = deposit_figures(he, x, y, contour_m=contour_m)
    fm = deposit_figures(hm, x, y, contour_m=contour_m)
    prof = profile_errors(centreline_profile(he, y, profile_y_m), centreline_profile(hm, y, profile_y_m), contour_m)
    return {
        "jaccard": outline_jaccard(he, hm, contour_m),
        "profile_rmse_m": prof["rmse_m"],
        "profile_max_error_m": prof["max_error_m"],
        "front_x_m": {"experiment": fe["runout_m"], "model": fm["runout_m"]},
        "max_thickness_m": {"experiment": fe["max_thickness_m"], "model": fm["max_thickness_m"]},
        "length_m": {"experiment": fe["deposit_length_m"], "model": fm["deposit_length_m"]},
        "width_m": {"experiment": fe["deposit_width_m"], "model": fm["deposit_width_m"]},
        "contours": level_scores(he, hm, x, y, contour_levels(he, hm, level_step_m), contour_m=contour_m),
    }


def subcell_front(h: np.ndarray, x: np.ndarray, y: np.ndarray, contour_m: float = DEFAULT_CONTOUR_M) -> float:
    """The deposit's front to a fraction of a cell, m: where the outline (h = ``contour_m``) crosses each
    row downslope of the deposit's cells (:func:`moire.movie.deposit_region`), interpolated linearly
    between the last cell above it and the known cell after it, the furthest of those; a cell whose
    downslope neighbour is unknown or off the grid counts with its outer edge (the runout's rule).

    The runout (:func:`moire.movie.deposit_figures`) is a cell edge: it steps by whole cells, so the
    time a front comes within a cell of its last position depended on where the cells fall (QA qa11
    F1: a perfect model's front_stop_s -5.3 % to +2.8 % with the camera's sub-pixel position).
    ``x`` increasing; NaN when there is no deposit.
    """
    from moire.movie import deposit_region

    h = np.asarray(h, dtype=np.float64)
    region = deposit_region(h, contour_m)
    if region is None:
        return float("nan")
    x = np.asarray(x, dtype=np.float64)
    dx = float(x[1] - x[0]) if x.size > 1 else (abs(float(y[1] - y[0])) if np.size(y) > 1 else 0.0)
    known = np.isfinite(h)
    # cells of the deposit whose downslope neighbour is not: where its outline crosses the row
    end = region & ~np.pad(region[:, 1:], ((0, 0), (0, 1)), constant_values=False)
    nxt = np.pad(h[:, 1:], ((0, 0), (0, 1)), constant_values=np.nan)
    bare = end & np.pad(known[:, 1:], ((0, 0), (0, 1)), constant_values=False) & (np.nan_to_num(nxt) <= contour_m)
    xc = np.broadcast_to(x[None, :], h.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(bare, (h - contour_m) / (h - nxt), 0.5)
    pos = np.where(end, xc + np.clip(frac, 0.0, 1.0) * dx, -np.inf)
    return float(pos.max())


#: A front whose mean speed over an interval is under (1 - this) times that over the interval before is
#: slowing down (:func:`front_stop`).
_SLOWING = 0.1

#: Relative slack of :func:`front_stop_time`'s tolerance (round-off of grid coordinates).
_TOLERANCE_SLACK = 1e-6


def front_stop(times_s: np.ndarray, front_m: np.ndarray, tolerance_m: float, *,
               at_rest: bool = False) -> tuple[float, str | None]:
    """Time from which the front stays within ``tolerance_m`` of its last position, s, and whether
    the frames show that it stays there.

    One definition for both sides (the simulator's own time to rest counts
    velocities, which a measurement does not have), applied to each movie's
    own frames on its own clock. Between the last frame where the front is
    farther than the tolerance and the next, the front is taken to approach its
    rest position at the larger of its mean speeds over that interval and over
    the one before (it does not speed up while it stops), so that the result
    does not depend on the sampling (a front that arrives at 0.995 s gives
    0.995 s from frames every 0.04 s or every 0.1 s, not 1.00 and 1.0 or the
    time of whichever frame was paired, also when it comes to rest between two
    frames). A front that was already slowing down over the two intervals before
    (by more than :data:`_SLOWING`) is followed through the interval by the
    monotone cubic (PCHIP) of the distances, never earlier than that: a smoothly
    decelerating front's arrest from frames every 0.02, 0.04 or 0.1 s within
    0.2 % (the speed rule alone: 2.1 % early at 0.1 s). Pass fronts to a fraction
    of a cell (:func:`subcell_front`): whole-cell fronts make the crossing depend
    on where the cells fall.

    Frames without a front (NaN: nothing measured there, a dropped camera frame)
    say nothing of where it is: they are skipped, not counted as motion.

    A front still moving over the last frames has not arrested within the movie:
    when the first frame within the tolerance is the last one (it moved more
    than the tolerance over the last interval), or when the frames after the
    crossing span less than the time the front takes to cover twice the
    tolerance at its speed there (a front moving on at that speed is within the
    tolerance of its last position for exactly one tolerance's worth of time),
    the result is the last frame's time as a lower bound. ``at_rest`` (the movie
    says it is at rest in its last frame: a simulation's ``time_to_rest_s``)
    keeps the crossing as the arrest.

    Parameters
    ----------
    times_s, front_m : ndarray
        Frame times (s) and front positions (m, NaN where there is no front).
    tolerance_m : float
        e.g. one cell, m; a distance equal to it (up to a relative 1e-6, round-off) is within it.
    at_rest : bool
        The last frame is known to be at rest.

    Returns
    -------
    (time_s, bound) : (float, str or None)
        ``bound`` None for an arrest the frames show, ``"lower"`` for a front
        still moving (``time_s`` the last frame with a front). ``time_s`` NaN when
        there is no front in the last frame; the first time with a front when it
        never moved.
    """
    t = np.asarray(times_s, dtype=np.float64)
    f = np.asarray(front_m, dtype=np.float64)
    if t.size == 0 or not np.isfinite(f[-1]):
        return float("nan"), None
    # a frame without a front is no evidence of motion (QA qa10 F14: one dropped frame at 1.5 s put
    # the arrest of a front at rest from 0.98 s at 1.6 s, the frame after it, on both sides alike)
    known = np.isfinite(f)
    t, f = t[known], f[known]
    dist = np.abs(f - f[-1])
    # fronts step by whole cells: a step of exactly the tolerance (one cell) must count as within it
    # whatever the round-off of the grid's coordinates (0.0012 against a cell of 0.00119999999999999)
    tol = tolerance_m * (1.0 + _TOLERANCE_SLACK)
    off = dist > tol
    if not off.any():
        return float(t[0]), None
    k = int(np.flatnonzero(off)[-1])
    # dist falls from dist[k] > tol to dist[k+1] <= tol: where it crosses the tolerance. The front
    # approaches at least at the interval's mean speed, and at its speed over the interval before
    # when that is larger: a front that stops inside the interval (a stop between frames) does not
    # speed up while stopping, so the mean over the whole interval, which counts its time at rest,
    # placed the arrest up to most of a frame late (QA qa9 F14: the same flow 0.910 s from frames
    # every 0.04 s, 0.950 s every 0.1 s)
    speed = (dist[k] - dist[k + 1]) / (t[k + 1] - t[k])
    if k >= 1:
        speed = max(speed, (dist[k - 1] - dist[k]) / (t[k] - t[k - 1]))
    stop = float(t[k] + (dist[k] - tolerance_m) / speed)
    # That is the earliest crossing of a front that does not speed up, and the right one for a front that
    # comes at a steady speed and stops between two frames. A front already slowing down over the two
    # intervals before (by more than a tenth: the paper's fronts decelerate smoothly) keeps slowing: the
    # monotone cubic (PCHIP) through every frame's distance follows that, and crosses later (QA qa11 F1:
    # an easing front from frames every 0.1 s came 2.1 % early; 0.17 % with the cubic)
    if k >= 2:
        v1 = (dist[k - 1] - dist[k]) / (t[k] - t[k - 1])
        v2 = (dist[k - 2] - dist[k - 1]) / (t[k - 1] - t[k - 2])
        if 0.0 < v1 < (1.0 - _SLOWING) * v2:
            stop = max(stop, _smooth_crossing(t, dist, k, tolerance_m))
    # a front moving on at `speed` is within the tolerance of its last position for tolerance/speed
    # before the last frame, and the crossing puts it there: frames that do not outlast that (with a
    # factor 2 for fronts stepping by whole cells) cannot tell an arrest from motion (QA qa10 F8: a
    # movie cut at 0.6 s while its front moved 2.9 mm a frame gave an "arrest" at 0.58 s, +69 %)
    if not at_rest and (k + 2 == t.size or t[-1] - stop < 2.0 * tolerance_m / speed):
        return float(t[-1]), "lower"
    return stop, None


def _smooth_crossing(t: np.ndarray, dist: np.ndarray, k: int, tolerance_m: float) -> float:
    """Where the monotone cubic interpolant (PCHIP) of ``dist`` (m) over the frame times ``t`` (s) falls to
    ``tolerance_m`` between frames k and k + 1 (s); -inf where it cannot be taken (times not strictly
    increasing)."""
    from scipy.interpolate import PchipInterpolator
    from scipy.optimize import brentq

    if t.size < 3 or not np.all(np.diff(t) > 0):
        return -math.inf
    p = PchipInterpolator(t, dist)
    if float(p(t[k + 1])) >= tolerance_m:  # within the tolerance's round-off slack only at the frame
        return float(t[k + 1])
    return float(brentq(lambda s: float(p(s)) - tolerance_m, float(t[k]), float(t[k + 1]), xtol=1e-9))


def front_stop_time(times_s: np.ndarray, front_m: np.ndarray, tolerance_m: float, *,
                    at_rest: bool = False) -> float:
    """The time of :func:`front_stop` (s), without saying whether it is a bound."""
    return front_stop(times_s, front_m, tolerance_m, at_rest=at_rest)[0]


def _deposit_region(h: np.ndarray, valid: np.ndarray, contour_m: float) -> np.ndarray | None:
    """The deposit for the edge tests, as :func:`moire.movie.deposit_figures` measures it
    (:func:`moire.movie.deposit_region` of the known cells: its 8-connected regions above ``contour_m``
    holding 1 % of that area, None when there is none), so that the extremes tested are those of the
    figures. The largest region alone was taken before: an unmeasured band across the deposit made
    the upslope part's end, next to the band with mass past it, the "front", and runout, length,
    volume and front_stop_s lower bounds although the measured front beyond the band ended on bare
    plane (QA qa11 F3). Mass seen again past a band that holds too little to count (a sliver of the
    front) still marks the edge: the body's extreme then lies at the band, with mass past it."""
    from moire.movie import deposit_region

    return deposit_region(np.where(valid, h, np.nan), contour_m)


def _cutting_unknown(h: np.ndarray, known: np.ndarray, contour_m: float):
    """For :func:`deposit_edges`: ``cut(rows, cols, step)``, whether each cell (rows, cols), the
    neighbour of a deposit's extreme in direction ``step`` (drow, dcol), may hide more of it: off the
    grid, unknown and connected through unknown cells to the grid's border, or unknown with the first
    known cell beyond it along ``step`` above ``contour_m``."""
    from scipy import ndimage

    ny, nx = h.shape
    labels, _ = ndimage.label(~known, structure=np.ones((3, 3), dtype=bool))
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    to_border = np.isin(labels, border[border > 0])

    def cut(rows, cols, step):
        out = np.zeros(np.size(rows), dtype=bool)
        for i, (r, c) in enumerate(zip(np.atleast_1d(rows), np.atleast_1d(cols))):
            if not (0 <= r < ny and 0 <= c < nx):
                out[i] = True
                continue
            if known[r, c]:
                continue
            if to_border[r, c]:
                out[i] = True
                continue
            while 0 <= r < ny and 0 <= c < nx and not known[r, c]:
                r, c = r + step[0], c + step[1]
            out[i] = 0 <= r < ny and 0 <= c < nx and h[r, c] > contour_m
        return out

    return cut


#: Relative round-off within which cells tie with a deposit's maximum for :func:`deposit_edges`'s
#: ``peak`` (float32 storage and resampling of one plateau value).
_PEAK_RTOL = 1e-6


def deposit_edges(h: np.ndarray, valid: np.ndarray | None = None, *,
                  contour_m: float = DEFAULT_CONTOUR_M) -> list[str]:
    """Edges of the region it is measured in that a deposit reaches (and may be cut by).

    The region is the grid's known cells (``valid`` and finite); its edge is the
    grid's border or unknown cells that may hide more of the deposit. The deposit
    reaches the downslope edge (``x_max``) when one of its cells in its furthest
    downslope column has its downslope neighbour off the grid or unknown (it may
    go on there), and likewise ``x_min``, ``y_min``, ``y_max``; ``peak`` when every
    cell reaching its maximum (ties within a relative 1e-6) has a neighbour off the grid, or unknown and
    reaching the grid's border or in an enclosed hole of more than :data:`MIN_REGION_CELLS` cells (a
    speck or a dead pixel beside the summit hides no thicker cell). A hole inside the
    deposit, away from its extremes, is no edge. Unknown cells next to an
    extreme count only where they belong to unknown cells reaching the grid's
    border (the field ends there), or where the first known cell beyond them,
    in that direction, is above ``contour_m`` (the mass goes on past them): an
    enclosed hole that ends on bare plane -- the masked steep flank of a fresh
    release, a shadow just beyond a front -- holds the front within its width,
    it does not cut it.

    Parameters
    ----------
    h : ndarray (ny, nx)
        Thickness, m, on a grid with x and y increasing.
    valid : ndarray bool, optional
        Known cells (default: where h is finite).
    contour_m : float
        Outline of the deposit, m.

    Returns
    -------
    list of str
        Among ``x_min``, ``x_max``, ``y_min``, ``y_max``, ``peak``.
    """
    h = np.asarray(h, dtype=np.float64)
    known = _mask(valid, h.shape) & np.isfinite(h)
    region = _deposit_region(h, known, contour_m)
    if region is None:
        return []
    cut = _cutting_unknown(h, known, contour_m)
    rows = np.flatnonzero(region.any(axis=1))
    cols = np.flatnonzero(region.any(axis=0))
    out = []
    for name, c, step in (("x_min", cols[0], -1), ("x_max", cols[-1], 1)):
        r = np.flatnonzero(region[:, c])
        if cut(r, np.full(r.size, c + step), (0, step)).any():
            out.append(name)
    for name, r0, step in (("y_min", rows[0], -1), ("y_max", rows[-1], 1)):
        c = np.flatnonzero(region[r0])
        if cut(np.full(c.size, r0 + step), c, (step, 0)).any():
            out.append(name)
    # the maximum is cut only when every cell that reaches it (up to round-off) has an off-grid or
    # unknown neighbour: a flat top that fills the field's width (a flume) also reaches it inside
    # (QA qa10 F11: np.argmax took the first of the tied cells, on row 0, and h max went unscored)
    hr = np.where(region, h, -np.inf)
    top = hr >= hr.max() - _PEAK_RTOL * abs(hr.max())
    # unknown cells that may hide a thicker one: off the grid, reaching its border, or an enclosed hole
    # larger than a 3 x 3 patch (a glare on the summit); a speck or a dead pixel enclosed by measured
    # mass hides no more than its neighbours show (QA qa11 F6: one untrusted pixel beside the thickest
    # made h max a lower bound, unscored, the note "reaches the edge of the compared region")
    from scipy import ndimage

    labels, _ = ndimage.label(~known, structure=np.ones((3, 3), dtype=bool))
    size = np.bincount(labels.ravel())
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    hiding = np.zeros(size.size, dtype=bool)
    hiding[border] = True
    hiding[size > MIN_REGION_CELLS] = True
    hiding[0] = False  # label 0: the known cells
    hp = np.pad(hiding[labels], 1, constant_values=True)
    inner = np.ones_like(known)
    for a, b in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        inner &= ~hp[1 + a: 1 + a + h.shape[0], 1 + b: 1 + b + h.shape[1]]
    if not (top & inner).any():
        out.append("peak")
    return out


def truncated_figures(edges: list[str]) -> dict:
    """Figures that the edges a deposit reaches may truncate: ``{figure: "lower" | "upper"}``
    (see :data:`EDGE_FIGURES`)."""
    out: dict[str, str] = {}
    for e in edges:
        out.update(EDGE_FIGURES.get(e, {}))
    return out
