"""Experiment-versus-model figures in the layouts of the paper (figs. 3-7).

Every ``draw_*`` function draws on a given matplotlib ``Axes`` and returns
what it drew; every ``figure_*`` function builds a whole
``matplotlib.figure.Figure`` (no pyplot, so no global state) that
:func:`save_figure` writes as PNG and PDF. Lengths are shown in cm and
thicknesses in mm, as in the paper; data stay in SI.

Colours: contour levels use ``viridis`` (perceptually uniform, readable with
the common colour-vision deficiencies and in greyscale); experiment and model
lines use the Okabe-Ito palette *and* different line styles (solid
experiment, dotted model, as in the paper's fig. 5), so nothing depends on
telling colours apart.

The layouts:

* (a) :func:`figure_time_evolution` -- fig. 5: a row of experiment contours,
  a row of model contours, a row of centre-line profiles, at five times;
* (b) :func:`figure_deposits` -- fig. 6: deposits of experiment (top) and model
  (bottom) side by side for several angles;
* (c) :func:`figure_length_width` -- fig. 7: L and W against the angle for
  several caps, markers for experiments and lines for the model;
* (d) :func:`figure_friction_law` -- figs. 3 and 4: theta_start(h),
  theta_stop(h), and mu(h, Fr) for several h;
* (e) :func:`figure_speed_error` -- wall time against error from the
  benchmarks' tables.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from moire.movie import InputError

__all__ = [
    "LEVEL_CMAP",
    "EXPERIMENT_STYLE",
    "MODEL_STYLE",
    "draw_contours",
    "level_norm",
    "draw_profiles",
    "draw_release",
    "figure_time_evolution",
    "figure_deposits",
    "draw_length_width",
    "figure_length_width",
    "runs_from_csv",
    "draw_friction_angles",
    "draw_friction_coefficient",
    "figure_friction_law",
    "friction_law_from_material",
    "read_table",
    "draw_speed_error",
    "figure_speed_error",
    "draw_scores_vs_time",
    "figure_scores_vs_time",
    "save_figure",
]

LEVEL_CMAP = "viridis"
#: Okabe-Ito black and vermillion; solid vs dotted so colour is never needed.
EXPERIMENT_STYLE = {"color": "#000000", "linestyle": "-", "linewidth": 1.4}
MODEL_STYLE = {"color": "#D55E00", "linestyle": ":", "linewidth": 1.8}
_OKABE_ITO = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442", "#000000")
CM, MM = 100.0, 1000.0


# --- (a), (b): contours and profiles ------------------------------------------------
def draw_contours(
    ax: Axes,
    h: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    *,
    step_m: float = 0.5e-3,
    levels: Sequence[float] | None = None,
    vmax_m: float | None = None,
    linestyles: str = "solid",
    title: str | None = None,
    max_levels: int | None = 24,
):
    """Contour lines of constant thickness, axes in cm (x downslope, y across).

    Parameters
    ----------
    ax : Axes
    h : ndarray (ny, nx)
        Thickness, m (NaN where unknown: no line drawn there).
    x, y : ndarray
        Cell centres, m.
    step_m : float
        Spacing of the levels when ``levels`` is not given, m (paper: 0.5 mm).
    levels : sequence of float, optional
        Contour levels, m.
    vmax_m : float, optional
        Thickness of the top of the colour scale, m (share it between panels).
    max_levels : int, optional
        With more levels than this (a tall released cap: 60 lines at 0.5 mm),
        only every k-th is drawn and the title says the spacing; None draws all.

    Returns
    -------
    QuadContourSet or None
        None when the field has no level to draw.
    """
    h = np.asarray(h, dtype=np.float64)
    top = float(np.nanmax(h)) if np.isfinite(h).any() else 0.0
    if levels is None:
        n = int(np.floor(top / step_m - 1e-9)) if step_m > 0 else 0
        levels = step_m * np.arange(1, max(n, 0) + 1)
    levels = np.asarray([lv for lv in levels if lv < top])
    if max_levels and levels.size > max_levels:
        k = int(np.ceil(levels.size / max_levels))
        levels = levels[k - 1::k]
        if step_m > 0:
            title = f"{title}, every {k * step_m * MM:g} mm" if title else f"every {k * step_m * MM:g} mm"
    ax.set_aspect("equal")
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")
    if title:
        ax.set_title(title, fontsize=9)
    if levels.size == 0:
        return None
    vmax = vmax_m if vmax_m is not None else float(levels.max())
    import matplotlib

    # colours given per level (not a norm): a log norm would make contour() mask the zeros around the mass
    norm = level_norm(vmax, step_m if step_m > 0 else float(levels.min()))
    colors = matplotlib.colormaps[LEVEL_CMAP](norm(levels * MM))
    return ax.contour(x * CM, y * CM, np.ma.masked_invalid(h) * MM, levels=levels * MM, colors=colors,
                      linestyles=linestyles, linewidths=0.8)


def level_norm(vmax_m: float, step_m: float = 0.5e-3):
    """Colour scale of contour levels, in mm: logarithmic from the first level to ``vmax_m``.

    Logarithmic so that the few millimetres of a deposit keep distinct colours
    when a panel of the same figure holds a 3 cm released cap.
    """
    from matplotlib.colors import LogNorm, Normalize

    lo = max(float(step_m), 1e-9) * MM
    hi = max(float(vmax_m) * MM * 1.05, lo * 1.5)
    return LogNorm(lo, hi) if hi / lo > 4 else Normalize(0.0, hi)


def _level_colorbar(fig: Figure, axes, vmax_m: float, step_m: float = 0.5e-3):
    """Colour scale of the contour levels (a continuous bar: robust to a single level)."""
    from matplotlib.cm import ScalarMappable

    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    norm = level_norm(vmax_m, step_m)
    sm = ScalarMappable(norm=norm, cmap=LEVEL_CMAP)
    cb = fig.colorbar(sm, ax=axes, label="h (mm)", shrink=0.8)
    nice = [v for v in (0.5, 1, 2, 3, 5, 10, 20, 30, 50, 100) if norm.vmin <= v <= norm.vmax]
    if len(nice) >= 2:
        cb.ax.yaxis.set_major_locator(FixedLocator(nice))
        cb.ax.yaxis.set_minor_locator(NullLocator())
    cb.ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    return cb


def draw_release(ax: Axes, radius_m: float, centre_m: tuple[float, float] = (0.0, 0.0)):
    """Bold circle of the cap's footprint (the paper's fig. 5, first model panel)."""
    from matplotlib.patches import Circle

    c = Circle((centre_m[0] * CM, centre_m[1] * CM), radius_m * CM, fill=False, linewidth=2.0, color="black")
    ax.add_patch(c)
    return c


def draw_profiles(ax: Axes, x: np.ndarray, p_exp: np.ndarray | None, p_model: np.ndarray | None,
                  *, title: str | None = None, legend: bool = False) -> list:
    """Thickness along y = 0: experiment solid, model dotted; x in cm, h in mm."""
    lines = []
    if p_exp is not None:
        lines += ax.plot(x * CM, np.asarray(p_exp) * MM, label="experiment", **EXPERIMENT_STYLE)
    if p_model is not None:
        lines += ax.plot(x * CM, np.asarray(p_model) * MM, label="model", **MODEL_STYLE)
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("h (mm)")
    if title:
        ax.set_title(title, fontsize=9)
    if legend:
        ax.legend(fontsize=7, frameon=False)
    return lines


def _crop(h: np.ndarray, x: np.ndarray, y: np.ndarray, xl, yl):
    """The part of a field inside the view (plus a cell), so contours cost what is shown."""
    cols = np.flatnonzero((x >= xl[0] - abs(x[1] - x[0])) & (x <= xl[1] + abs(x[1] - x[0])))
    rows = np.flatnonzero((y >= yl[0] - abs(y[1] - y[0])) & (y <= yl[1] + abs(y[1] - y[0])))
    if cols.size < 2 or rows.size < 2:
        return h, x, y
    return np.asarray(h)[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1], x[cols[0]:cols[-1] + 1], y[rows[0]:rows[-1] + 1]


def _view(fields: Iterable[np.ndarray], x: np.ndarray, y: np.ndarray, level_m: float, margin_m: float = 0.01):
    """x, y limits (m) holding every field's region above ``level_m``, symmetric in y."""
    x0, x1, ymax = np.inf, -np.inf, 0.0
    for h in fields:
        above = np.nan_to_num(np.asarray(h, dtype=np.float64)) > level_m
        if not above.any():
            continue
        cols = np.flatnonzero(above.any(axis=0))
        rows = np.flatnonzero(above.any(axis=1))
        x0, x1 = min(x0, x[cols[0]]), max(x1, x[cols[-1]])
        ymax = max(ymax, abs(y[rows[0]]), abs(y[rows[-1]]))
    if not np.isfinite(x0):
        return (float(x[0]), float(x[-1])), (float(y[0]), float(y[-1]))
    return (x0 - margin_m, x1 + margin_m), (-ymax - margin_m, ymax + margin_m)


def figure_time_evolution(
    times_s: Sequence[float],
    exp_frames: Sequence[np.ndarray],
    model_frames: Sequence[np.ndarray],
    x: np.ndarray,
    y: np.ndarray,
    *,
    step_m: float = 0.5e-3,
    release_radius_m: float | None = None,
    profile: Callable[[np.ndarray], np.ndarray] | None = None,
    model_times_s: Sequence[float] | None = None,
    release_centre_m: tuple[float, float] = (0.0, 0.0),
) -> Figure:
    """The paper's fig. 5: experiment contours, model contours, y = 0 profiles.

    Parameters
    ----------
    times_s : sequence of float
        Experiment times of the columns, s (five in the paper).
    exp_frames, model_frames : sequence of ndarray (ny, nx)
        Thickness on the common grid, m.
    x, y : ndarray
        Cell centres, m.
    step_m : float
        Contour spacing, m.
    release_radius_m : float, optional
        Draw the cap's footprint on the first model panel.
    profile : callable, optional
        Field -> thickness along y = 0 (default: the row nearest y = 0).
    model_times_s : sequence of float, optional
        The model frames' own times, s (default: ``times_s``). Model panels are
        titled with them: a model frame paired with the nearest experiment
        frame, or moved by a time offset, is at another time of its own clock.
    release_centre_m : (float, float)
        Centre of the cap's footprint, m: the release point moved like the model frames drawn
        (the alignment's translation; the origin when they are not moved).

    Returns
    -------
    Figure
    """
    n = len(times_s)
    model_times_s = list(times_s) if model_times_s is None else list(model_times_s)
    if n == 0 or len(exp_frames) != n or len(model_frames) != n or len(model_times_s) != n:
        raise InputError("figure_time_evolution needs as many experiment and model frames as times")
    if profile is None:
        j = int(np.argmin(np.abs(np.asarray(y))))
        profile = lambda h: np.asarray(h)[j]  # noqa: E731
    vmax = max(float(np.nanmax(f)) if np.isfinite(f).any() else 0.0 for f in list(exp_frames) + list(model_frames))
    xl, yl = _view(list(exp_frames) + list(model_frames), x, y, step_m)
    # contour panels at equal aspect: size the rows to the view so no space is wasted
    w = 2.6
    hc = float(np.clip(w * (yl[1] - yl[0]) / max(xl[1] - xl[0], 1e-9), 0.8, 2 * w))
    fig = Figure(figsize=(w * n + 0.8, 2 * hc + 2.2 + 1.2), layout="constrained")
    axes = fig.subplots(3, n, squeeze=False, sharex=True, gridspec_kw={"height_ratios": [hc, hc, 2.0]})
    for k, (t, tm) in enumerate(zip(times_s, model_times_s)):
        cs = draw_contours(axes[0, k], *_crop(exp_frames[k], x, y, xl, yl), step_m=step_m, vmax_m=vmax,
                           title=f"experiment, t = {t:.2f} s")
        draw_contours(axes[1, k], *_crop(model_frames[k], x, y, xl, yl), step_m=step_m, vmax_m=vmax,
                      title=f"model, t = {tm:.2f} s")
        pe, pm = profile(exp_frames[k]), profile(model_frames[k])
        both = f"t = {t:.2f} s" if f"{t:.2f}" == f"{tm:.2f}" else f"t = {t:.2f} s (model {tm:.2f} s)"
        draw_profiles(axes[2, k], x, pe, pm, title=f"y = 0, {both}", legend=(k == 0))
        # each column its own thickness scale: a 3 cm cap would flatten a 3 mm deposit
        hmax_mm = float(np.nanmax(np.r_[pe, pm, 0.0])) * MM
        axes[2, k].set_ylim(0, hmax_mm * 1.15 + 1e-3)
        for r in range(2):
            axes[r, k].set_xlim(xl[0] * CM, xl[1] * CM)
            axes[r, k].set_ylim(yl[0] * CM, yl[1] * CM)
    if release_radius_m:
        draw_release(axes[1, 0], release_radius_m, centre_m=release_centre_m)
    if cs is not None:
        _level_colorbar(fig, axes[:2, -1], vmax, step_m)
    return fig


def figure_deposits(columns: Sequence[tuple[str, tuple, tuple]], *, step_m: float = 0.5e-3) -> Figure:
    """The paper's fig. 6: deposits of experiment (top row) and model (bottom row).

    Parameters
    ----------
    columns : sequence of (title, (h_exp, x, y), (h_model, x, y))
        One column per case (e.g. per angle: ``"23 deg"``); fields in m on
        their own grids (m), either may be None.
    step_m : float
        Contour spacing, m.
    """
    n = len(columns)
    if n == 0:
        raise InputError("figure_deposits needs at least one case")
    fields = [c[i][0] for c in columns for i in (1, 2) if c[i] is not None]
    views = [_view([c[i][0]], c[i][1], c[i][2], step_m) for c in columns for i in (1, 2) if c[i] is not None]
    ratio = max((v[1][1] - v[1][0]) / max(v[0][1] - v[0][0], 1e-9) for v in views)
    w = 2.4
    hc = float(np.clip(w * ratio, 0.8, 2 * w))
    fig = Figure(figsize=(w * n + 0.8, 2 * hc + 1.4), layout="constrained")
    axes = fig.subplots(2, n, squeeze=False)
    vmax = max(float(np.nanmax(f)) if np.isfinite(f).any() else 0.0 for f in fields)
    cs = None
    for k, (title, e, m) in enumerate(columns):
        for r, (side, data) in enumerate((("experiment", e), ("model", m))):
            ax = axes[r, k]
            if data is None:
                ax.set_axis_off()
                continue
            h, xx, yy = data
            xl, yl = _view([h], xx, yy, step_m)
            got = draw_contours(ax, *_crop(h, xx, yy, xl, yl), step_m=step_m, vmax_m=vmax, title=f"{side}, {title}")
            cs = got if got is not None else cs
            ax.set_xlim(xl[0] * CM, xl[1] * CM)
            ax.set_ylim(yl[0] * CM, yl[1] * CM)
    if cs is not None:
        _level_colorbar(fig, axes[:, -1], vmax, step_m)
    return fig


# --- (c): L and W against the angle ---------------------------------------------------
#: The paper's fig. 7: dotted lines and black circles (large cap), broken lines
#: and white circles (medium), solid lines and crosses (small).
_CAP_STYLES = {
    "large": ({"linestyle": ":"}, {"marker": "o", "markerfacecolor": "black", "markeredgecolor": "black", "linestyle": "none"}),
    "medium": ({"linestyle": "--"}, {"marker": "o", "markerfacecolor": "white", "markeredgecolor": "black", "linestyle": "none"}),
    "small": ({"linestyle": "-"}, {"marker": "x", "color": "black", "linestyle": "none"}),
}


def _cap_style(cap: str, k: int):
    if cap in _CAP_STYLES:
        line, mark = _CAP_STYLES[cap]
    else:
        line = {"linestyle": ("-", "--", ":", "-.")[k % 4]}
        mark = {"marker": "osD^v<>"[k % 7], "linestyle": "none"}
    return dict(line, color=_OKABE_ITO[k % len(_OKABE_ITO)]), dict(mark)


def draw_length_width(ax_l: Axes, ax_w: Axes, runs: Iterable[Mapping]) -> None:
    """L (cm) and W (cm) against the angle (deg): model lines, experiment markers.

    Parameters
    ----------
    ax_l, ax_w : Axes
        Panels for the length and the width.
    runs : iterable of mapping
        Each with ``angle_deg``, ``cap`` (a label), ``kind`` (``experiment``
        or ``simulation``/``model``), ``length_m``, ``width_m``. Rows with a
        non-finite length or width are skipped.
    """
    groups: dict[tuple[str, bool], list[tuple[float, float, float]]] = {}
    for r in runs:
        try:
            a, L, W = float(r["angle_deg"]), float(r["length_m"]), float(r["width_m"])
        except (KeyError, TypeError, ValueError):
            continue
        if not (np.isfinite(a) and np.isfinite(L) and np.isfinite(W)):
            continue
        is_exp = str(r.get("kind", "model")) == "experiment"
        groups.setdefault((str(r.get("cap", "")), is_exp), []).append((a, L, W))
    caps = sorted({c for c, _ in groups}, key=lambda c: (list(_CAP_STYLES).index(c) if c in _CAP_STYLES else 9, c))
    for k, cap in enumerate(caps):
        line, mark = _cap_style(cap, k)
        for is_exp in (False, True):
            pts = sorted(groups.get((cap, is_exp), []))
            if not pts:
                continue
            a, L, W = (np.array(v) for v in zip(*pts))
            style = mark if is_exp else line
            label = f"{cap} cap, {'experiment' if is_exp else 'model'}"
            ax_l.plot(a, L * CM, label=label, **style)
            ax_w.plot(a, W * CM, label=label, **style)
    for ax, name in ((ax_l, "L (cm)"), (ax_w, "W (cm)")):
        ax.set_xlabel(r"$\theta$ (deg)")
        ax.set_ylabel(name)
    if groups:
        ax_l.legend(fontsize=7, frameon=False)


def figure_length_width(runs: Iterable[Mapping]) -> Figure:
    """The paper's fig. 7: deposit length and width against the angle, for several caps."""
    fig = Figure(figsize=(8.0, 3.4), layout="constrained")
    ax_l, ax_w = fig.subplots(1, 2)
    draw_length_width(ax_l, ax_w, list(runs))
    return fig


def read_table(path: str | os.PathLike) -> list[dict]:
    """Rows of a CSV file as dicts (numbers converted where they parse)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no such table: {p}")
    rows = []
    with p.open(newline="") as f:
        for row in csv.DictReader(f):
            out = {}
            for k, v in row.items():
                try:
                    out[k] = float(v)
                except (TypeError, ValueError):
                    out[k] = v
            rows.append(out)
    return rows


def runs_from_csv(path: str | os.PathLike, *, kind: str = "simulation", angle_col: str = "plane.angle_deg",
                  cap_col: str = "release.preset") -> list[dict]:
    """Runs for :func:`draw_length_width` from a ``moire sweep`` results.csv (or alike).

    Rows whose ``status`` is present and not ``ok``/``done`` are skipped.
    """
    runs = []
    for r in read_table(path):
        if str(r.get("status", "ok")).lower() not in ("ok", "done", "0", "0.0", ""):
            continue
        runs.append({"angle_deg": r.get(angle_col, r.get("angle_deg")), "cap": str(r.get(cap_col, r.get("cap", ""))),
                     "kind": str(r.get("kind", kind)), "length_m": r.get("deposit_length_m"),
                     "width_m": r.get("deposit_width_m")})
    return runs


# --- (d): the friction law ------------------------------------------------------------
def draw_friction_angles(ax: Axes, mu_stop: Callable, mu_start: Callable,
                         h_m: np.ndarray | None = None) -> list:
    """The paper's fig. 3: theta_stop(h) and theta_start(h) (deg) against h (mm).

    Parameters
    ----------
    mu_stop, mu_start : callable
        h (m, array) -> friction coefficient.
    h_m : ndarray, optional
        Thicknesses, m (default 0.1 to 10 mm).
    """
    h = np.linspace(0.1e-3, 10e-3, 200) if h_m is None else np.asarray(h_m, dtype=np.float64)
    lines = ax.plot(h * MM, np.degrees(np.arctan(mu_start(h))), color=_OKABE_ITO[0], linestyle="-",
                    label=r"$\theta_{start}(h)$")
    lines += ax.plot(h * MM, np.degrees(np.arctan(mu_stop(h))), color=_OKABE_ITO[1], linestyle="--",
                     label=r"$\theta_{stop}(h)$")
    ax.set_xlabel("h (mm)")
    ax.set_ylabel(r"$\theta$ (deg)")
    ax.legend(fontsize=8, frameon=False)
    return lines


def draw_friction_coefficient(ax: Axes, mu: Callable, mu_start: Callable, beta: float,
                              h_values_m: Sequence[float] = (1e-3, 2e-3, 4e-3, 8e-3),
                              fr_max: float = 1.0) -> list:
    """The paper's fig. 4: mu(h, Fr) against Fr for several h; stars at Fr = 0.

    Parameters
    ----------
    mu : callable
        (h m, Fr) -> friction coefficient (Fr = |u| / sqrt(g h)).
    mu_start : callable
        h -> the static threshold (the value at Fr = 0).
    beta : float
        Froude number where the two branches meet (dotted vertical line).
    """
    fr = np.linspace(0.0, fr_max, 400)[1:]
    lines = []
    for k, h in enumerate(h_values_m):
        c = _OKABE_ITO[k % len(_OKABE_ITO)]
        lines += ax.plot(fr, mu(np.full_like(fr, h), fr), color=c, linestyle=("-", "--", "-.", ":")[k % 4],
                         label=f"h = {h * MM:g} mm")
        ax.plot([0.0], [float(np.asarray(mu_start(np.array([h])))[0])], marker="*", color=c, markersize=9,
                linestyle="none")
    ax.axvline(beta, color="0.5", linestyle=":", linewidth=0.8)
    ax.set_xlabel(r"Fr $= |u| / \sqrt{g h}$")
    ax.set_ylabel(r"$\mu(h, Fr)$")
    ax.legend(fontsize=8, frameon=False)
    return lines


def friction_law_from_material(material: Mapping | None = None):
    """The paper's law as callables, from sim.friction (plotting the law, not reading a run).

    Parameters
    ----------
    material : mapping, optional
        The scene's ``[material]`` section (unknown keys ignored; defaults:
        the paper's glass beads).

    Returns
    -------
    (mu_stop, mu_start, mu, beta)
        Callables of h (m) and (h, Fr), and beta.
    """
    from dataclasses import fields

    from sim.friction import Material, mu_dynamic, mu_start, mu_stop

    names = {f.name for f in fields(Material)}
    mat = Material(**{k: v for k, v in dict(material or {}).items() if k in names})
    return (lambda h: mu_stop(h, mat), lambda h: mu_start(h, mat), lambda h, fr: mu_dynamic(h, fr, mat),
            float(mat.beta))


def figure_friction_law(mu_stop: Callable, mu_start: Callable, mu: Callable, beta: float,
                        h_values_m: Sequence[float] = (1e-3, 2e-3, 4e-3, 8e-3)) -> Figure:
    """Figs. 3 and 4 side by side: thresholds against h, and mu against Fr."""
    fig = Figure(figsize=(8.0, 3.4), layout="constrained")
    a, b = fig.subplots(1, 2)
    draw_friction_angles(a, mu_stop, mu_start)
    draw_friction_coefficient(b, mu, mu_start, beta, h_values_m)
    return fig


# --- (e): speed against error -------------------------------------------------------------
def draw_speed_error(ax: Axes, rows: Iterable[Mapping], *, x: str = "wall_s", y: str = "error",
                     label: str = "label") -> list:
    """Error against wall time, log-log, one line per label (rows of a benchmark table)."""
    groups: dict[str, list[tuple[float, float]]] = {}
    for r in rows:
        try:
            xv, yv = float(r[x]), float(r[y])
        except (KeyError, TypeError, ValueError):
            continue
        if np.isfinite(xv) and np.isfinite(yv) and xv > 0 and yv > 0:
            groups.setdefault(str(r.get(label, "")), []).append((xv, yv))
    lines = []
    for k, (name, pts) in enumerate(sorted(groups.items())):
        pts.sort()
        xs, ys = zip(*pts)
        lines += ax.plot(xs, ys, marker="osD^v<>"[k % 7], color=_OKABE_ITO[k % len(_OKABE_ITO)],
                         linestyle=("-", "--", "-.", ":")[k % 4], label=name or None)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time (s)" if x == "wall_s" else x)
    ax.set_ylabel(y)
    if groups:
        ax.legend(fontsize=8, frameon=False)
    return lines


def figure_speed_error(rows: Iterable[Mapping], **kw) -> Figure:
    """Speed against error from a benchmark table (see :func:`read_table`)."""
    fig = Figure(figsize=(5.0, 3.6), layout="constrained")
    draw_speed_error(fig.subplots(), list(rows), **kw)
    return fig


# --- scores through time (report) -----------------------------------------------------------
def draw_scores_vs_time(ax_front: Axes, ax_j: Axes, times: Sequence[Mapping]) -> None:
    """Front position (cm) of both sides and Jaccard index against time, from scores' ``times``."""
    def val(v):
        return np.nan if v is None else float(v)

    t = np.array([val(r["time_s"]) for r in times])
    fe = np.array([val(r["front_x_m"]["experiment"]) for r in times])
    fm = np.array([val(r["front_x_m"]["model"]) for r in times])
    jac = np.array([val(r["jaccard"]) for r in times])
    ax_front.plot(t, fe * CM, label="experiment", marker="o", markersize=3, **EXPERIMENT_STYLE)
    ax_front.plot(t, fm * CM, label="model", **MODEL_STYLE)
    # fronts at the edge of the compared region are lower bounds: open markers
    for side, f, style in (("experiment", fe, EXPERIMENT_STYLE), ("model", fm, MODEL_STYLE)):
        cut = np.array([bool((r.get("front_at_edge") or {}).get(side)) for r in times], dtype=bool)
        if cut.any():
            ax_front.plot(t[cut], f[cut] * CM, linestyle="none", marker="o", markersize=6, markerfacecolor="none",
                          color=style.get("color", "k"), label=f"{side} at the edge (lower bound)")
    ax_front.set_xlabel("t (s)")
    ax_front.set_ylabel("front x (cm)")
    ax_front.legend(fontsize=8, frameon=False)
    ax_j.plot(t, jac, color=_OKABE_ITO[0], marker="o", markersize=3)
    ax_j.set_ylim(0, 1.02)
    ax_j.set_xlabel("t (s)")
    ax_j.set_ylabel("Jaccard index")


def figure_scores_vs_time(times: Sequence[Mapping]) -> Figure:
    """Front position and Jaccard index (outline contour) through time."""
    fig = Figure(figsize=(8.0, 3.2), layout="constrained")
    a, b = fig.subplots(1, 2)
    draw_scores_vs_time(a, b, times)
    return fig


def save_figure(fig: Figure, folder: str | os.PathLike, name: str, formats: Sequence[str] = ("png", "pdf"),
                dpi: int = 130) -> list[Path]:
    """Write ``folder/name.png`` and ``folder/name.pdf``; returns the paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, ext in enumerate(formats):
        p = folder / f"{name}.{ext}"
        fig.savefig(p, dpi=dpi)
        if k == 0:
            # the layout is solved once: later formats reuse it (it is most of the cost)
            fig.set_layout_engine("none")
        paths.append(p)
    return paths
