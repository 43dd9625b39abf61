"""Bring an experiment and a model thickness movie onto one grid, in space and time.

Both producers give plane coordinates with the origin at the release's
reference point (DESIGN.md, "Units and axes"), so before any alignment the two
movies already sit on top of each other up to the error of locating the
release point in the camera image. The alignment here corrects that error:

* space: the model is resampled onto the measurement grid (by default) and
  translated, optionally also rotated by a small angle about the release
  point, so that the overlap of the two thickness fields,
  ``sum h_exp(X) h_model(T^-1 X)``, is largest. The translation comes from
  scikit-image's cross-correlation (``normalization=None``, so that its peak
  *is* the overlap integral) with sub-pixel upsampling; the search is seeded
  at the release point, i.e. both fields are windowed around the origin and
  the shift is measured from zero. Where the measurement has holes under the
  model's mass (shadows of a steep cap), the overlap is biased towards moving
  model mass out of the holes, so the estimate is finished by minimising the
  misfit over trusted pixels from that seed (the same criterion without holes).
  A small rotation, when asked for, is read on the deposits when the release
  is used for the translation: a round cap shows no rotation, while the
  camera's rotation is the same in every frame.
* time: both movies count time from the release, so frames are matched at
  equal times (experiment frames before the model's first, the plane before
  the release, are not matched); an optional search over a time offset picks
  the offset that minimises the thickness misfit over the matched frames,
  each offset scored with the release translation read at it.

By default the spatial transform is measured on the first matched frame (the
release), not on the deposit: aligning deposits would absorb a runout error of
the model into the "registration" and hide exactly what the comparison is
meant to show. ``align_on="deposit"`` is there for movies that do not show the
release. A release frame that does not determine the translation is passed over
for the first matched frame that does (or else the deposits): one in which the
experiment measured less than half of the model's footprint, or whose measured
pixels hold less than a tenth of the model's translation signal (its squared
thickness gradient, :func:`translation_information`; a flat-topped box whose
steep walls are masked fits every shift within the masked band alike).

The transform is applied to the model and reported (:class:`Alignment`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage, optimize

from moire.movie import InputError, ThicknessMovie

__all__ = [
    "Alignment",
    "AlignOptions",
    "AlignedPair",
    "FrameSeq",
    "ascending",
    "check_compatible",
    "check_kind",
    "check_angles",
    "resample_field",
    "transform_field",
    "estimate_translation",
    "estimate_transform",
    "translation_information",
    "match_times",
    "search_time_offset",
    "align_movies",
]

#: Largest difference of plane angles accepted between the two movies, degrees.
ANGLE_TOLERANCE_DEG = 0.05


@dataclass(frozen=True)
class Alignment:
    """The transform applied to the model, experiment = R(rotation) model + shift.

    Attributes
    ----------
    shift_x_m, shift_y_m : float
        Translation of the model in m (plane coordinates).
    rotation_rad : float
        Rotation of the model about the release point (the origin), rad,
        counter-clockwise from x towards y.
    time_offset_s : float
        Added to the model's times: model time t is compared with experiment
        time t + time_offset_s.
    frame_time_s : float
        Experiment time of the frame the spatial transform was measured on, s.
    """

    shift_x_m: float = 0.0
    shift_y_m: float = 0.0
    rotation_rad: float = 0.0
    time_offset_s: float = 0.0
    frame_time_s: float = float("nan")

    def to_dict(self) -> dict:
        return {k: float(v) for k, v in asdict(self).items()}


#: Largest bound of the rotation search, degrees (``AlignOptions.max_rotation_deg``): a camera is
#: rotated by a few degrees; beyond this the search may settle on another elongation of the deposit.
MAX_ROTATION_DEG = 45.0

#: A rotation within this fraction of the search bound is noted as at the bound.
_AT_ROTATION_BOUND = 0.005


@dataclass(frozen=True)
class AlignOptions:
    """Options of :func:`align_movies`.

    Attributes
    ----------
    grid : {"experiment", "model"}
        The common grid (the model is resampled onto the measurement grid by
        default).
    align_on : {"release", "deposit", "none"}
        Frame the spatial transform is measured on: the first matched frame,
        the last frames of both movies, or no spatial alignment.
    rotation : bool
        Also search a small rotation about the release point.
    max_rotation_deg : float
        Bound of the rotation search, degrees (default 3; at most :data:`MAX_ROTATION_DEG`). A
        rotation found at the bound (within half a percent of it) is noted (``offset_note``): the
        true one may lie beyond it.
    upsample : int
        Sub-pixel upsampling factor of the cross-correlation (1/upsample cell).
    window_margin_m : float
        Margin around the union of both masses kept in the correlation window, m.
    time_offset_search_s : float or None
        Search a time offset within +- this many s (None: no search, offset 0).
    time_tolerance_s : float or None
        Largest time difference for two frames to be matched, s (None: half
        the larger of the two frame intervals).
    min_release_measured : float
        With ``align_on="release"``: the least fraction of the model's
        footprint (h > 0.5 mm, unmoved) that the experiment must have measured
        in the frame the translation is read on. A release whose steep walls
        are all masked out (a box) shows nothing to align on: the first
        matched frame that holds enough is used instead, or the deposits when
        none does (``AlignedPair.align_note`` says so).
    min_release_gradient : float
        With ``align_on="release"``: the least fraction of the model's translation signal (its
        squared thickness gradient, in the direction where the experiment holds least of it; see
        :func:`translation_information`) that must fall on pixels the experiment measured, in the
        frame the translation is read on. A flat-topped box whose steep walls are unmeasured
        carries its position in those walls only: every shift within the masked band fits the
        trusted pixels as well, and the translation read there was off by up to 6.8 mm (QA qa10
        F2). The first matched frame that holds enough is used instead, or the deposits.
    """

    grid: str = "experiment"
    align_on: str = "release"
    rotation: bool = False
    max_rotation_deg: float = 3.0
    upsample: int = 20
    window_margin_m: float = 0.02
    time_offset_search_s: float | None = None
    time_tolerance_s: float | None = None
    min_release_measured: float = 0.5
    min_release_gradient: float = 0.1


@dataclass
class AlignedPair:
    """Both movies on the common grid, the model transformed.

    Attributes
    ----------
    x, y : ndarray
        Common grid, cell centres in m.
    exp, model : FrameSeq (n, ny, nx)
        Thickness of matched frames, m; NaN where not known. ``exp`` has its
        invalid pixels set to NaN. Indexed like arrays, made frame by frame.
    valid : FrameSeq of bool (n, ny, nx)
        Pixels known on both sides.
    time_s : ndarray (n,)
        Experiment times of the matched frames, s.
    model_time_s : ndarray (n,)
        Model times (before the offset) of the matched frames, s.
    exp_deposit, model_deposit, deposit_valid : ndarray (ny, nx)
        Last frame of each movie on the common grid (model transformed); the experiment's last
        frame holding a trusted pixel.
    alignment : Alignment
    exp_time_all_s, exp_all : ndarray (nt_e,), FrameSeq (nt_e, ny, nx)
        Every experiment frame on the common grid, on the experiment's clock (s), up to its deposit
        (last frames holding no trusted pixel left out).
    model_time_all_s : ndarray (nt_m,)
        Every model frame's time on the model's own clock, s.
    x_full, y_full : ndarray
        The common grid extended by whole cells to hold the moved model's
        whole grid (the same as ``x``, ``y`` when the model lies inside it).
    model_all : FrameSeq (nt_m, ny_full, nx_full)
        Every model frame, moved, on the extended grid.
    field : (slice, slice)
        Rows and columns of the common grid inside the extended grid.
    align_frame : {"release", "first measured", "deposit", "none"}
        The frame the spatial transform was read on: the first matched one, the first matched one
        holding enough measured mass (``AlignOptions.min_release_measured``), or the deposits.
    release_measured_fraction : float
        Measured fraction of the model's footprint in the first matched frame (NaN if not checked).
    release_gradient_fraction : float
        :func:`translation_information` of the first matched frame at the translation read on it
        (NaN if not checked: its measured footprint was already too small, or not the release mode).
    aligned_gradient_fraction : float
        :func:`translation_information` of the frame (or the deposits) the translation was read on
        (NaN with ``align_on="none"``).
    align_note : str or None
        Why the release was not used, when it was not (and when the frame used does not
        determine the translation either); and when the experiment's last frames hold no trusted
        pixel (its deposit is then its last frame that does).
    offset_note : str or None
        When the time offset (or, with ``rotation``, the rotation) found lies at the bound of the range
        searched.
    model_own : FrameSeq (nt_m, ny_m, nx_m) or None
        Every model frame on the model's own grid, unresampled (m, NaN where unknown).
    x_model, y_model : ndarray or None
        The model's own cell centres moved by the translation (m), so that positions on its own
        grid compare with the experiment's; None when the alignment rotates the model (its own
        grid's axes are then not the experiment's).
    """

    x: np.ndarray
    y: np.ndarray
    exp: "FrameSeq"
    model: "FrameSeq"
    valid: "FrameSeq"
    time_s: np.ndarray
    model_time_s: np.ndarray
    exp_deposit: np.ndarray
    model_deposit: np.ndarray
    deposit_valid: np.ndarray
    alignment: Alignment
    exp_time_all_s: np.ndarray | None = None
    exp_all: "FrameSeq | None" = None
    model_time_all_s: np.ndarray | None = None
    x_full: np.ndarray | None = None
    y_full: np.ndarray | None = None
    model_all: "FrameSeq | None" = None
    field: tuple[slice, slice] = (slice(None), slice(None))
    align_frame: str = "release"
    release_measured_fraction: float = float("nan")
    align_note: str | None = None
    release_gradient_fraction: float = float("nan")
    aligned_gradient_fraction: float = float("nan")
    offset_note: str | None = None
    model_own: "FrameSeq | None" = None
    x_model: np.ndarray | None = None
    y_model: np.ndarray | None = None


# --- checks -----------------------------------------------------------------------
def _extent(v: np.ndarray) -> tuple[float, float]:
    d = abs(float(v[1] - v[0])) / 2 if v.size > 1 else 0.0
    return float(v.min()) - d, float(v.max()) + d


#: Unit round-off of float32, in which a lab's tool may have computed or stored the coordinates.
_F32_EPS = float(np.finfo(np.float32).eps)


def _check_regular(name: str, v: np.ndarray) -> None:
    """Refuse coordinates that do not increase or are not evenly spaced (InputError).

    Even spacing is judged against the round-off the values may carry: a millionth of a cell, or
    what float32 leaves (each value within half a unit of its last place, of its own magnitude and
    of the product that made it: spacings spread by up to 2 eps32 (max |v| + span); 4 eps32 here),
    whichever is larger, but never more than 5 % of a cell (QA qa9 F5: x computed in float32 at
    0.8 mm, regular to 3.7e-5 of a cell, was refused against rtol 1e-6).
    """
    if v.size < 2:
        raise InputError(f"{name} needs at least 2 cells along each axis, got {v.size}")
    d = np.diff(v)
    back = np.flatnonzero(~(d > 0))
    if back.size:
        k = int(back[0])
        raise InputError(f"{name} does not increase: {v[k + 1]:.6g} m after {v[k]:.6g} m (cells {k} and {k + 1})")
    step = float(v[-1] - v[0]) / (v.size - 1)
    tol = min(max(1e-6 * step, 4 * _F32_EPS * (float(np.max(np.abs(v))) + float(v[-1] - v[0]))), 0.05 * step)
    spread = float(np.max(np.abs(d - step)))
    if spread > tol:
        raise InputError(f"{name} is not on a regular grid: spacings from {d.min():.6g} to {d.max():.6g} m, "
                         f"{spread / step:.2g} of a cell from even (float32 round-off allows {tol / step:.2g})")


def ascending(m: ThicknessMovie) -> ThicknessMovie:
    """The same movie with x and y increasing (image rows often run against y).

    Returns ``m`` itself when both already increase; otherwise a movie whose
    arrays are reversed views along the decreasing axes.
    """
    flip_x = m.x.size > 1 and m.x[1] < m.x[0]
    flip_y = m.y.size > 1 and m.y[1] < m.y[0]
    if not (flip_x or flip_y):
        return m
    sl = (slice(None), slice(None, None, -1) if flip_y else slice(None), slice(None, None, -1) if flip_x else slice(None))
    return ThicknessMovie(
        thickness=m.thickness[sl], time=m.time, x=m.x[::-1] if flip_x else m.x, y=m.y[::-1] if flip_y else m.y,
        kind=m.kind, angle_deg=m.angle_deg, parameters=m.parameters,
        fields={k: np.asarray(v)[sl] for k, v in m.fields.items()}, attrs=m.attrs, field_specs=m.field_specs,
    )


def check_kind(kind: object, expected: str, what: str) -> None:
    """Refuse a movie of the wrong ``kind`` (InputError naming ``what``, e.g. the side and file).

    The one check of a movie's role, used by ``moire compare`` (experiment
    first, simulation second) and by ``moire sweep`` (its experiment movies).

    Parameters
    ----------
    kind : object
        The movie's root attribute ``kind``.
    expected : {"experiment", "simulation"}
    what : str
        How the message names the movie.
    """
    if kind != expected:
        def an(word):
            return "an" if str(word)[:1].lower() in "aeiou" else "a"

        raise InputError(f"{what} is {an(kind)} {kind!r} movie, not {an(expected)} {expected}")


def check_angles(exp_angle_deg: object, model_angle_deg: object, where: str = "") -> None:
    """Refuse plane angles that are not finite or differ by more than :data:`ANGLE_TOLERANCE_DEG`.

    The one angle check of a comparison, used by :func:`check_compatible` and by ``moire sweep``
    before any case runs.

    Parameters
    ----------
    exp_angle_deg, model_angle_deg : object
        The movies' (or the scene's) ``angle_deg``, degrees.
    where : str
        Prefix of the message (e.g. the sweep case), empty for none.

    Raises
    ------
    InputError
    """
    pre = f"{where}: " if where else ""
    angles = []
    for name, a in (("experiment", exp_angle_deg), ("model", model_angle_deg)):
        try:
            v = float(a)
        except (TypeError, ValueError):
            v = math.nan
        # a NaN angle would pass the tolerance test below: every comparison with NaN is False
        if not math.isfinite(v):
            raise InputError(f"{pre}{name} movie's plane angle is not a finite number: angle_deg = {a!r}")
        angles.append(v)
    if abs(angles[0] - angles[1]) > ANGLE_TOLERANCE_DEG:
        raise InputError(f"{pre}plane angles differ: experiment {angles[0]:g} deg, model {angles[1]:g} deg")


def check_compatible(exp: ThicknessMovie, model: ThicknessMovie) -> None:
    """Refuse movies that cannot be compared (InputError with a one-line reason).

    Raises
    ------
    InputError
        An empty movie, a movie with no known thickness, irregular grids, times that
        do not increase, plane angles that differ by more than :data:`ANGLE_TOLERANCE_DEG`,
        grids that do not overlap, or time ranges that do not overlap.
    """
    for name, m in (("experiment", exp), ("model", model)):
        if m.thickness.shape[0] == 0:
            raise InputError(f"{name} movie is empty (no frames)")
        if not np.isfinite(m.thickness).any() or not m.valid.any():
            raise InputError(f"{name} movie has no valid thickness values")
        _check_regular(f"{name} x", m.x)
        _check_regular(f"{name} y", m.y)
        back = np.flatnonzero(~(np.diff(m.time) > 0))
        if back.size:
            k = int(back[0]) + 1
            raise InputError(f"{name} movie's time does not increase: frame {k} at {m.time[k]:g} s after "
                             f"{m.time[k - 1]:g} s")
    check_angles(exp.angle_deg, model.angle_deg)
    ex0, ex1 = _extent(exp.x)
    mx0, mx1 = _extent(model.x)
    ey0, ey1 = _extent(exp.y)
    my0, my1 = _extent(model.y)
    if min(ex1, mx1) <= max(ex0, mx0) or min(ey1, my1) <= max(ey0, my0):
        raise InputError(
            "movies do not overlap in space: experiment x [{:.3g}, {:.3g}] y [{:.3g}, {:.3g}] m, "
            "model x [{:.3g}, {:.3g}] y [{:.3g}, {:.3g}] m".format(ex0, ex1, ey0, ey1, mx0, mx1, my0, my1)
        )


# --- resampling -------------------------------------------------------------------
def resample_field(
    h: np.ndarray,
    x_src: np.ndarray,
    y_src: np.ndarray,
    X: np.ndarray,
    Y: np.ndarray,
) -> np.ndarray:
    """Bilinear interpolation of a field on a regular grid at arbitrary points.

    Parameters
    ----------
    h : ndarray (ny, nx)
        Field on the grid ``y_src`` x ``x_src`` (m); NaN where unknown.
    x_src, y_src : ndarray
        Regular increasing cell-centre coordinates, m.
    X, Y : ndarray
        Points to sample, m (any shape, the same for both).

    Returns
    -------
    ndarray
        Interpolated values, float64, shape of ``X``; NaN outside the source
        grid's cell centres and wherever an unknown value takes part.
    """
    h = np.asarray(h, dtype=np.float64)
    # the mean spacing: coordinates regular to float32's round-off only do not drift over the grid
    dx = float(x_src[-1] - x_src[0]) / (x_src.size - 1)
    dy = float(y_src[-1] - y_src[0]) / (y_src.size - 1)
    cols = (np.asarray(X, dtype=np.float64) - x_src[0]) / dx
    rows = (np.asarray(Y, dtype=np.float64) - y_src[0]) / dy
    finite = np.isfinite(h)
    coords = np.array([rows.ravel(), cols.ravel()])
    vals = ndimage.map_coordinates(np.where(finite, h, 0.0), coords, order=1, mode="constant", cval=np.nan)
    if not finite.all():
        # a sample is unknown if any of its four neighbours is unknown
        bad = ndimage.map_coordinates((~finite).astype(np.float64), coords, order=1, mode="constant", cval=1.0)
        # round-off of map_coordinates at exact cell centres: tolerate 1e-9
        vals[bad > 1e-9] = np.nan
    return vals.reshape(np.shape(X))


def transform_field(
    h: np.ndarray,
    x_src: np.ndarray,
    y_src: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    shift_x_m: float = 0.0,
    shift_y_m: float = 0.0,
    rotation_rad: float = 0.0,
) -> np.ndarray:
    """Move a field by ``X = R(rotation) p + shift`` and sample it on grid (x, y).

    Parameters
    ----------
    h : ndarray (ny_src, nx_src)
        Source field (m), on ``y_src`` x ``x_src`` (m).
    x, y : ndarray
        Target grid cell centres, m.
    shift_x_m, shift_y_m : float
        Translation, m.
    rotation_rad : float
        Rotation about the origin (the release point), rad.

    Returns
    -------
    ndarray (ny, nx)
        ``h(R(-rotation) (X - shift))`` on the target grid; NaN outside the source.
    """
    X, Y = np.meshgrid(np.asarray(x, dtype=np.float64) - shift_x_m, np.asarray(y, dtype=np.float64) - shift_y_m)
    c, s = np.cos(rotation_rad), np.sin(rotation_rad)
    # inverse rotation of the target points into the source frame
    Xs = c * X + s * Y
    Ys = -s * X + c * Y
    return resample_field(h, x_src, y_src, Xs, Ys)


# --- spatial alignment ------------------------------------------------------------
def _window(a: np.ndarray, b: np.ndarray, x: np.ndarray, y: np.ndarray, margin_m: float) -> tuple[slice, slice]:
    """Rows/cols of a window around the release point holding both masses.

    Mass: the model's h > 0, and the experiment's h above 0.5 mm or a tenth of
    its maximum (so that measurement noise on the bare plane does not count).
    """
    a_top = float(np.max(a)) if a.size else 0.0
    mass = (a > max(0.5e-3, 0.1 * a_top)) | (b > 0)
    if not mass.any():
        return slice(None), slice(None)
    dx = abs(float(x[1] - x[0]))
    dy = abs(float(y[1] - y[0]))
    rows = np.flatnonzero(mass.any(axis=1))
    cols = np.flatnonzero(mass.any(axis=0))
    # include the release point (origin) so the window is seeded there
    i0 = int(np.clip(np.searchsorted(y, 0.0), 0, y.size - 1))
    j0 = int(np.clip(np.searchsorted(x, 0.0), 0, x.size - 1))
    mr = int(np.ceil(margin_m / dy))
    mc = int(np.ceil(margin_m / dx))
    r0 = max(0, min(rows[0], i0) - mr)
    r1 = min(y.size, max(rows[-1], i0) + mr + 1)
    c0 = max(0, min(cols[0], j0) - mc)
    c1 = min(x.size, max(cols[-1], j0) + mc + 1)
    return slice(r0, r1), slice(c0, c1)


def estimate_translation(
    reference: np.ndarray,
    moving: np.ndarray,
    dx: float,
    dy: float,
    *,
    upsample: int = 20,
) -> tuple[float, float]:
    """Translation (m) that moves ``moving`` onto ``reference`` (largest overlap).

    Both fields are on the same grid; unknown values (NaN) count as zero. The
    fields are zero-padded to twice their size so the circular correlation
    does not wrap.

    Parameters
    ----------
    reference, moving : ndarray (ny, nx)
        Thickness fields, m.
    dx, dy : float
        Grid spacing, m.
    upsample : int
        Sub-pixel upsampling factor.

    Returns
    -------
    (shift_x_m, shift_y_m) : tuple of float
        ``moving(X - shift)`` overlaps ``reference(X)`` best.
    """
    from skimage.registration import phase_cross_correlation

    a = np.nan_to_num(np.asarray(reference, dtype=np.float64), nan=0.0)
    b = np.nan_to_num(np.asarray(moving, dtype=np.float64), nan=0.0)
    if not (a.any() and b.any()):
        return 0.0, 0.0
    ny, nx = a.shape
    pad = ((0, ny), (0, nx))
    a = np.pad(a, pad)
    b = np.pad(b, pad)
    # normalization=None: the correlation peak is the overlap integral itself
    shift, _, _ = phase_cross_correlation(a, b, upsample_factor=int(upsample), normalization=None)
    return float(shift[1]) * dx, float(shift[0]) * dy


def _overlap_score(a: np.ndarray, b: np.ndarray) -> float:
    """Normalised overlap sum(a b) / sqrt(sum a^2 sum b^2) of two fields (NaN -> 0)."""
    a = np.nan_to_num(a, nan=0.0)
    b = np.nan_to_num(b, nan=0.0)
    den = np.sqrt(np.sum(a * a) * np.sum(b * b))
    return float(np.sum(a * b) / den) if den > 0 else 0.0


def _correlation_window(h_exp: np.ndarray, valid_exp: np.ndarray, x: np.ndarray, y: np.ndarray,
                        h_model: np.ndarray, x_model: np.ndarray, y_model: np.ndarray, window_margin_m: float,
                        rotation_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The window the translation is read in: the experiment's trusted thickness (0 elsewhere, m), its
    trusted pixels and the window's cell centres (m), around both masses and the release point,
    reaching past the experiment's field to hold the model's mass beyond it (moved by up to
    ``window_margin_m`` and rotated by up to ``rotation_deg``)."""
    dx = float(x[1] - x[0])
    dy = float(y[1] - y[0])
    mask = np.asarray(valid_exp, bool) & np.isfinite(h_exp)
    a = np.where(mask, h_exp, 0.0)
    b0 = transform_field(h_model, x_model, y_model, x, y)
    rs, cs = _window(a, np.nan_to_num(b0, nan=0.0), x, y, window_margin_m)
    a_w = a[rs, cs]
    m_w = mask[rs, cs]
    xw, yw = x[cs], y[rs]
    # The model's mass beyond the experiment's field takes part too (the experiment 0 there, and
    # untrusted for the misfit below): sampled on the field only, the unmoved model lost its part
    # outside it and the correlation leaned into the field (QA qa9 F11: a release 8 mm past the
    # camera's upslope edge, 12 mm read as 10.76 mm).
    hm = np.nan_to_num(np.asarray(h_model, dtype=np.float64), nan=0.0)
    if (hm > 0).any():
        cols = np.flatnonzero((hm > 0).any(axis=0))
        rows = np.flatnonzero((hm > 0).any(axis=1))
        reach = window_margin_m + float(np.hypot(np.ptp(x_model), np.ptp(y_model))) * math.sin(
            math.radians(rotation_deg))
        ext = [max(0, math.ceil((x[0] - (x_model[cols[0]] - reach)) / dx)) if cs.start in (0, None) else 0,
               max(0, math.ceil((x_model[cols[-1]] + reach - x[-1]) / dx)) if cs.stop in (None, x.size) else 0,
               max(0, math.ceil((y[0] - (y_model[rows[0]] - reach)) / dy)) if rs.start in (0, None) else 0,
               max(0, math.ceil((y_model[rows[-1]] + reach - y[-1]) / dy)) if rs.stop in (None, y.size) else 0]
        if any(ext):
            xw = np.concatenate([x[0] - dx * np.arange(ext[0], 0, -1), xw, x[-1] + dx * np.arange(1, ext[1] + 1)])
            yw = np.concatenate([y[0] - dy * np.arange(ext[2], 0, -1), yw, y[-1] + dy * np.arange(1, ext[3] + 1)])
            pad = ((ext[2], ext[3]), (ext[0], ext[1]))
            a_w = np.pad(a_w, pad)
            m_w = np.pad(m_w, pad, constant_values=False)
    return a_w, m_w, xw, yw


def estimate_transform(
    h_exp: np.ndarray,
    valid_exp: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    h_model: np.ndarray,
    x_model: np.ndarray,
    y_model: np.ndarray,
    *,
    rotation: bool = False,
    max_rotation_deg: float = 3.0,
    upsample: int = 20,
    window_margin_m: float = 0.02,
    fixed_rotation_rad: float = 0.0,
) -> tuple[float, float, float]:
    """Translation (and optional rotation) of the model that maximises the overlap.

    Parameters
    ----------
    h_exp : ndarray (ny, nx)
        Experiment thickness on grid (x, y), m.
    valid_exp : ndarray bool (ny, nx)
        Trusted experiment pixels; others take no part.
    h_model : ndarray
        Model thickness on its own grid (x_model, y_model), m.
    rotation : bool
        Also search a rotation in +- ``max_rotation_deg`` about the origin.
    fixed_rotation_rad : float
        Without ``rotation``: the model is rotated by this (rad) and only the
        translation is searched.

    Returns
    -------
    (shift_x_m, shift_y_m, rotation_rad) : tuple of float
    """
    dx = float(x[1] - x[0])
    dy = float(y[1] - y[0])
    a_w, m_w, xw, yw = _correlation_window(h_exp, valid_exp, x, y, h_model, x_model, y_model, window_margin_m,
                                           max_rotation_deg if rotation else math.degrees(abs(fixed_rotation_rad)))

    # Seed: the overlap sum_X h_exp(X) h_model(X - s) over trusted pixels, i.e. the
    # plain cross-correlation of the masked experiment with the whole model.
    def model_on_window(sx: float, sy: float, rot: float) -> np.ndarray:
        return np.nan_to_num(transform_field(h_model, x_model, y_model, xw, yw, sx, sy, rot), nan=0.0)

    def best_shift(rot: float) -> tuple[float, float, float]:
        b = model_on_window(0.0, 0.0, rot)
        sx, sy = estimate_translation(a_w, b, dx, dy, upsample=upsample)
        return sx, sy, _overlap_score(a_w, model_on_window(sx, sy, rot))

    if rotation:
        lim = np.deg2rad(max_rotation_deg)
        res = optimize.minimize_scalar(
            lambda r: -best_shift(r)[2], bounds=(-lim, lim), method="bounded", options={"xatol": 1e-6},
        )
        rot = float(res.x)
    else:
        rot = float(fixed_rotation_rad)
    sx, sy, _ = best_shift(rot)
    if m_w.all() or not np.any(~m_w & (model_on_window(sx, sy, rot) > 0)):
        return sx, sy, rot
    # Holes in the measurement (shadows) under the model's mass bias the overlap:
    # moving model mass out of a hole onto trusted pixels raises it. Where the
    # model meets holes, finish on the misfit over trusted pixels only,
    # sum (h_exp - h_model(X - s))^2, which the holes do not bias (it equals the
    # overlap criterion when there are no holes), from the seed.
    rot_unit = 0.01  # rad, so that all three unknowns move by about a cell per unit

    def misfit(p: np.ndarray) -> float:
        b = model_on_window(p[0] * dx, p[1] * dy, p[2] * rot_unit)
        d = (a_w - b)[m_w]
        return float(np.dot(d, d))

    p0 = np.array([sx / dx, sy / dy, rot / rot_unit])
    n = 3 if rotation else 2
    simplex = np.vstack([p0[:n]] + [p0[:n] + 0.5 * np.eye(n)[k] for k in range(n)])
    res = optimize.minimize(lambda q: misfit(np.r_[q, p0[n:]] if n == 2 else q), p0[:n], method="Nelder-Mead",
                            options={"initial_simplex": simplex, "xatol": 5e-3, "fatol": 1e-9 * misfit(p0),
                                     "maxiter": 300})
    q = res.x
    return float(q[0] * dx), float(q[1] * dy), float(q[2] * rot_unit) if rotation else rot


def translation_information(
    h_exp: np.ndarray,
    valid_exp: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    h_model: np.ndarray,
    x_model: np.ndarray,
    y_model: np.ndarray,
    shift_x_m: float = 0.0,
    shift_y_m: float = 0.0,
    rotation_rad: float = 0.0,
    *,
    window_margin_m: float = 0.02,
) -> float:
    """How much of the model's translation signal the experiment measured, 0 to 1.

    Moving the model by a small ``d`` changes the misfit over a set P of pixels by
    ``d^T I_P d``, with ``I_P = sum_P grad h grad h^T`` (h the model moved by the given
    transform): a translation is read only where the model's thickness changes (its walls,
    flanks and front), and only on the pixels the experiment trusts. The fraction returned is
    the least, over directions, of ``I_trusted / I_all`` (the smallest generalised eigenvalue of
    the pair), the pixels beyond the experiment's field counted as not trusted. 1: every pixel
    where the model's thickness changes was measured; near 0: in some direction the trusted
    pixels see the same thing whatever the shift (a flat top with its walls masked), so the
    overlap is flat there and the translation is not determined by this frame.

    Parameters
    ----------
    h_exp, valid_exp : ndarray (ny, nx)
        Experiment thickness (m) and trusted pixels on grid (x, y) (m).
    h_model : ndarray
        Model thickness on its own grid (x_model, y_model), m, NaN where unknown.
    shift_x_m, shift_y_m, rotation_rad : float
        The transform of the model (as :func:`estimate_transform` returns it).
    window_margin_m : float
        Margin of the window (as :func:`estimate_transform`), m.

    Returns
    -------
    float
        The fraction; NaN when the model's thickness changes nowhere (no mass).
    """
    _, m_w, xw, yw = _correlation_window(h_exp, valid_exp, x, y, h_model, x_model, y_model, window_margin_m,
                                         math.degrees(abs(rotation_rad)))
    if xw.size < 2 or yw.size < 2:
        return float("nan")
    # NaN beyond the model's grid and where it is unknown: the step at its border is no signal
    b = transform_field(h_model, x_model, y_model, xw, yw, shift_x_m, shift_y_m, rotation_rad)
    gy, gx = np.gradient(b, float(yw[1] - yw[0]), float(xw[1] - xw[0]))
    known = np.isfinite(gx) & np.isfinite(gy)

    def info(sel):
        return np.array([[np.sum(gx[sel] ** 2), np.sum(gx[sel] * gy[sel])],
                         [np.sum(gx[sel] * gy[sel]), np.sum(gy[sel] ** 2)]])

    whole, seen = info(known), info(known & m_w)
    lam, vec = np.linalg.eigh(whole)
    if not lam[-1] > 0:
        return float("nan")
    # directions in which the model itself carries no signal (a strip across the whole window) say
    # nothing about the measurement: left out
    keep = lam > 1e-9 * lam[-1]
    w = vec[:, keep] / np.sqrt(lam[keep])
    return float(np.clip(np.min(np.linalg.eigvalsh(w.T @ seen @ w)), 0.0, 1.0))


# --- time -------------------------------------------------------------------------
def _default_tolerance(t_exp: np.ndarray, t_model: np.ndarray) -> float:
    steps = [float(np.median(np.diff(t))) for t in (t_exp, t_model) if t.size > 1]
    return 0.5 * max(steps) * (1 + 1e-9) if steps else 1e-9


def _release_slack(t_exp: np.ndarray, t_model: np.ndarray, tol: float) -> float:
    """How far (s) an experiment frame may lie before the model's first frame and still be paired:
    a quarter of the finer frame interval (no more than the pairing tolerance ``tol``), room for the
    round-off of a refined time offset and a camera's jitter, not for a frame of its own."""
    steps = [float(np.median(np.diff(t))) for t in (t_exp, t_model) if np.size(t) > 1]
    return min(float(tol), 0.25 * min(steps)) if steps else float(tol)


def match_times(
    t_exp: np.ndarray,
    t_model: np.ndarray,
    offset_s: float = 0.0,
    tolerance_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Pair each experiment frame with the nearest model frame in time.

    Parameters
    ----------
    t_exp, t_model : ndarray
        Frame times, s (0 at release).
    offset_s : float
        Added to the model's times.
    tolerance_s : float, optional
        Largest accepted time difference, s (default: half the larger frame
        interval).

    Returns
    -------
    (i_exp, i_model) : ndarray of int
        Indices of matched frames (each experiment frame at most once). Experiment frames
        before the model's first frame (by more than a quarter of the finer frame interval) are
        not matched: the model starts at its release, and those frames show the plane before it.
    """
    t_exp = np.asarray(t_exp, dtype=np.float64)
    tm = np.asarray(t_model, dtype=np.float64) + offset_s
    tol = _default_tolerance(t_exp, tm) if tolerance_s is None else float(tolerance_s)
    order = np.argsort(tm)
    tms = tm[order]
    j = np.clip(np.searchsorted(tms, t_exp), 1, max(tms.size - 1, 1))
    if tms.size == 1:
        near = np.zeros(t_exp.size, dtype=int)
    else:
        left = tms[j - 1]
        right = tms[j]
        near = np.where(np.abs(t_exp - left) <= np.abs(right - t_exp), j - 1, j)
    ok = np.abs(tms[near] - t_exp) <= tol
    # the model starts at its release: an experiment frame before its first frame shows the plane
    # before the release (moire process keeps those frames, at negative times) and is paired with
    # nothing (QA qa9 F2: a flat frame at -0.04 s paired with the model's t = 0 cap)
    ok &= t_exp >= tms[0] - _release_slack(t_exp, tms, tol)
    return np.flatnonzero(ok), order[near[ok]]


def search_time_offset(
    exp: np.ndarray,
    exp_valid: np.ndarray,
    t_exp: np.ndarray,
    model: np.ndarray,
    t_model: np.ndarray,
    max_offset_s: float,
    tolerance_s: float | None = None,
) -> float:
    """Time offset (s, added to the model) minimising the mean squared misfit.

    Parameters
    ----------
    exp : ndarray (nt_e, ny, nx)
        Experiment thickness, m.
    exp_valid : ndarray bool, same shape
    model : ndarray (nt_m, ny, nx)
        Model thickness on the same grid, already moved in space, m.
    max_offset_s : float
        Offsets in [-max, +max] are searched. The misfit of an offset compares
        each experiment frame with the model interpolated linearly in time
        between its two frames around it (so that it varies continuously with
        the offset, not by whole frames); it is evaluated on a grid of step the
        finer frame interval, and the best grid value is refined by a bounded
        scalar minimisation within one step either side of it.
    tolerance_s : float, optional
        Experiment frames up to this far outside the model's span (after the
        offset) are compared with the model's first or last frame (default:
        half the larger frame interval).

    Returns
    -------
    float
        The best offset, s (0 wins ties, so a search never moves a movie for
        nothing, and a grid value wins over a refined one that is not better).
    """
    e = np.where(np.asarray(exp_valid, bool), exp, np.nan)
    return _offset_search(e, np.asarray(t_exp, float), model, np.asarray(t_model, float), max_offset_s, tolerance_s)


# --- the whole alignment -----------------------------------------------------------
def _frame_valid(m: ThicknessMovie, i: int) -> np.ndarray:
    """``m.valid[i]`` without building the mask of the whole movie."""
    ok = np.isfinite(m.thickness[i])
    if "valid" in m.fields:
        ok &= np.asarray(m.fields["valid"][i]).astype(bool)
    return ok


class _FrameCache:
    """Frames of a movie on the common grid, moved, computed when asked for.

    The most recently used ``size`` frames are kept (None: all, for the time
    offset search, which visits every frame once per offset); memory then
    stays at a few frames whatever the length of the movies.
    """

    def __init__(self, m: ThicknessMovie, x: np.ndarray, y: np.ndarray, sx=0.0, sy=0.0, rot=0.0, same_grid=False,
                 size: int | None = 4):
        from collections import OrderedDict

        self.m, self.x, self.y = m, x, y
        self.args = (sx, sy, rot)
        self.same_grid = same_grid and sx == 0.0 and sy == 0.0 and rot == 0.0
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self.size = size

    def resize(self, size: int | None) -> None:
        self.size = size
        while size is not None and len(self._cache) > size:
            self._cache.popitem(last=False)

    def __getitem__(self, i: int) -> np.ndarray:
        i = int(i)
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        m = self.m
        h = np.where(_frame_valid(m, i), m.thickness[i], np.nan)
        if not self.same_grid:
            h = transform_field(h, m.x, m.y, self.x, self.y, *self.args)
        h = np.asarray(h, dtype=np.float32)
        self._cache[i] = h
        self.resize(self.size)
        return h


class FrameSeq:
    """Matched frames on the common grid, read one at a time (no stacked copy).

    ``seq[k]`` is frame k (float32 [ny, nx], m, NaN where unknown); ``len``,
    ``shape`` and ``np.asarray(seq)`` behave like the stacked array.
    """

    def __init__(self, frame, n: int, shape2d: tuple[int, int]):
        self._frame = frame
        self._n = int(n)
        self._shape2d = tuple(shape2d)

    def __len__(self) -> int:
        return self._n

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self._n, *self._shape2d)

    def __getitem__(self, k: int) -> np.ndarray:
        k = int(k)
        if k < 0:
            k += self._n
        if not 0 <= k < self._n:
            raise IndexError(k)
        return self._frame(k)

    def __iter__(self):
        return (self[k] for k in range(self._n))

    def __array__(self, dtype=None, copy=None):
        a = np.stack(list(self)) if self._n else np.zeros(self.shape, dtype=np.float32)
        return a if dtype is None else a.astype(dtype)


def _offset_cost(exp_f, t_exp, model_f, t_model, offset_s: float, tol: float) -> float:
    """Mean squared misfit (m^2) of the experiment frames against the model interpolated in time at
    ``t - offset_s``; inf when no experiment frame lies within ``tol`` of the model's span. Frames
    before the model's first one count as :func:`match_times` counts them (not at all)."""
    tm = np.asarray(t_model, dtype=np.float64) + offset_s
    sq, cnt = 0.0, 0
    pre = _release_slack(t_exp, tm, tol)
    for i in np.flatnonzero((t_exp >= tm[0] - pre) & (t_exp <= tm[-1] + tol)):
        if tm.size == 1:
            k, w = 0, 0.0
        else:
            k = int(np.clip(np.searchsorted(tm, t_exp[i]) - 1, 0, tm.size - 2))
            w = float(np.clip((t_exp[i] - tm[k]) / (tm[k + 1] - tm[k]), 0.0, 1.0))
        if w <= 1e-9:
            b = np.asarray(model_f[k], dtype=np.float64)
        elif w >= 1 - 1e-9:
            b = np.asarray(model_f[k + 1], dtype=np.float64)
        else:  # linear in time between the model's frames (eq. of nothing: the model's own sampling)
            b = (1 - w) * np.asarray(model_f[k], dtype=np.float64) + w * np.asarray(model_f[k + 1], dtype=np.float64)
        d = np.asarray(exp_f[i], dtype=np.float64) - b
        ok = np.isfinite(d)
        sq += float(np.sum(d[ok] ** 2))
        cnt += int(ok.sum())
    return sq / cnt if cnt else math.inf


def _offset_search(exp_f, t_exp, model_f, t_model, max_offset_s, tol) -> float:
    """See :func:`search_time_offset`; frames come one at a time from arrays or caches."""
    t_exp = np.asarray(t_exp, dtype=np.float64)
    t_model = np.asarray(t_model, dtype=np.float64)
    tol = _default_tolerance(t_exp, t_model) if tol is None else float(tol)
    return _search_offsets(lambda off: _offset_cost(exp_f, t_exp, model_f, t_model, float(off), tol),
                           t_exp, t_model, max_offset_s)


def _search_offsets(cost, t_exp: np.ndarray, t_model: np.ndarray, max_offset_s: float) -> float:
    """The offset in [-max_offset_s, max_offset_s] (s) of least ``cost(offset)``: on a grid of step the
    finer frame interval (0 wins ties), then refined by a bounded scalar minimisation within a step
    either side of the best grid value (kept only when better)."""
    steps = [float(np.median(np.diff(t))) for t in (t_exp, t_model) if np.size(t) > 1]
    step = min(steps) if steps else max_offset_s
    n = int(np.floor(max_offset_s / step + 1e-9)) if step > 0 else 0
    offsets = np.arange(-n, n + 1) * step
    offsets = offsets[np.argsort(np.abs(offsets), kind="stable")]
    best, best_cost = 0.0, math.inf
    for off in offsets:
        c = cost(float(off))
        if c < best_cost * (1 - 1e-12):
            best, best_cost = float(off), c
    if not math.isfinite(best_cost) or max_offset_s <= 0:
        return best
    # between grid values the misfit varies continuously: refine within a step of the best one
    lo, hi = max(best - step, -max_offset_s), min(best + step, max_offset_s)
    if hi > lo:
        res = optimize.minimize_scalar(cost, bounds=(lo, hi), method="bounded",
                                       options={"xatol": 1e-4 * step})
        if res.fun < best_cost * (1 - 1e-9):
            best = float(res.x)
    return best


def _bracket(t: np.ndarray, lo: int, tau: float, slack: float, tol: float) -> list[tuple[float, int]] | None:
    """Frames of a movie with times ``t`` around time ``tau``, from frame ``lo`` on, with their
    weights linear in time: ``[(1 - w, i), (w, i + 1)]``, or ``[(1.0, i)]`` when ``tau`` is a frame's
    time (within 1e-6 of an interval) or lies up to ``slack`` before ``t[lo]`` or ``tol`` after
    ``t[-1]`` (that end frame). None outside."""
    if tau < t[lo] - slack or tau > t[-1] + tol:
        return None
    if tau <= t[lo]:
        return [(1.0, lo)]
    if tau >= t[-1]:
        return [(1.0, t.size - 1)]
    i = int(np.clip(np.searchsorted(t, tau, side="right") - 1, lo, t.size - 2))
    w = float((tau - t[i]) / (t[i + 1] - t[i]))
    if w <= 1e-6:
        return [(1.0, i)]
    if w >= 1 - 1e-6:
        return [(1.0, i + 1)]
    return [(1.0 - w, i), (w, i + 1)]


def _shows_mass(h_exp: np.ndarray, h_model: np.ndarray, model: ThicknessMovie, x, y) -> bool:
    """Whether the experiment holds at least a quarter of the model's mass on the measured part of
    the model's footprint (h > 0.5 mm, unmoved): not the bare plane before a release."""
    from moire.movie import DEFAULT_CONTOUR_M

    hm = np.nan_to_num(transform_field(h_model, model.x, model.y, x, y))
    on = (hm > DEFAULT_CONTOUR_M) & np.isfinite(h_exp)
    return bool(on.any()) and float(np.sum(h_exp[on])) >= 0.25 * float(np.sum(hm[on]))


def _release_candidates(exp_f, exp: ThicknessMovie, model: ThicknessMovie, offset: float, ie, tol: float | None,
                        x=None, y=None):
    """The moments the release translation may be read at, in time order, each at equal times on
    both sides (the model's time + ``offset`` = the experiment's): yields ``(t_exp, terms)``, terms a
    list of ``(weight, h_exp, h_model)`` (h_exp on the common grid, h_model on the model's own grid,
    m, NaN where unknown) whose translations, weighted, give the translation at that moment.

    The finer-sampled side is taken at the other's frame times, linearly in time between its two
    frames around each: the translation is read against each of the two recorded frames and the
    two are weighted (positions interpolate linearly in time; a blend of the two fields would not
    move like the mass, and its overlap peak leans to the taller frame). So a time offset off the
    frame grid leaves no time between the fields to be read as a translation (QA qa9 F1: a model
    0.27 s late, frames every 0.1 s, paired 0.03 s apart, moved by the cap's 1.8 mm in that time).
    The experiment is taken only among its paired frames (from ``ie[0]`` on: earlier ones precede
    the release); with the offset on the frame grid each moment is one pair of recorded frames.
    When the offset puts the model's release before the experiment's first paired frame, the first
    moment is the two releases instead: the model's t = 0 frame with the experiment's frame at its
    own t = 0, if that frame holds the mass (:func:`_shows_mass`; a bare plane does not).
    """
    te = np.asarray(exp.time, dtype=np.float64)
    tm = np.asarray(model.time, dtype=np.float64) + offset
    tol = _default_tolerance(te, tm) if tol is None else float(tol)
    slack = _release_slack(te, tm, tol)
    step = lambda t: float(np.median(np.diff(t))) if t.size > 1 else math.inf  # noqa: E731
    model_frame = lambda j: np.where(_frame_valid(model, j), model.thickness[j], np.nan)  # noqa: E731
    if tm[0] < te[int(ie[0])] - slack:
        # At this offset the model's release comes before the experiment's first paired frame, so
        # equal times would compare the flow only. Both clocks start at a release (the contract):
        # the model's release frame with the experiment's (its frame at t = 0), when that holds the
        # mass. Reading the translation on the flow at an offset that only compromises between two
        # speeds moved an equal deposit (QA qa9 F13: a slower model, offset -0.179 s, shift 8 mm).
        i0 = int(np.searchsorted(te, -slack))
        if i0 < te.size and x is not None:
            h0 = model_frame(0)
            if _shows_mass(exp_f[i0], h0, model, x, y):
                yield float(te[i0]), [(1.0, exp_f[i0], h0)], "releases"
    if step(te) <= step(tm):
        # the experiment is the finer: at each model frame's time
        for j in range(tm.size):
            br = _bracket(te, int(ie[0]), float(tm[j]), slack, tol)
            if br is not None:
                hm = model_frame(j)
                yield float(tm[j]), [(w, exp_f[i], hm) for w, i in br], "equal times"
            elif tm[j] > te[-1]:
                return
    else:
        # the model is the finer: at each paired experiment frame's time
        for i in np.unique(ie):
            br = _bracket(tm, 0, float(te[i]), slack, tol)
            if br is not None:
                he = exp_f[int(i)]
                yield float(te[i]), [(w, he, model_frame(j)) for w, j in br], "equal times"


def _measured_fraction(h_exp: np.ndarray, h_model: np.ndarray, model: ThicknessMovie, x, y) -> float:
    """Fraction of the model's footprint (h > 0.5 mm, unmoved; ``h_model`` on the model's grid) that
    the experiment measured in ``h_exp`` (NaN when the model has no footprint on the grid)."""
    from moire.movie import DEFAULT_CONTOUR_M

    foot = np.nan_to_num(transform_field(h_model, model.x, model.y, x, y)) > DEFAULT_CONTOUR_M
    n = int(foot.sum())
    return float(np.isfinite(h_exp)[foot].sum() / n) if n else float("nan")


def _terms_information(terms, T, model: ThicknessMovie, x, y, margin_m: float) -> float:
    """:func:`translation_information` of a release moment's frames at translation ``T``: the least
    of its frames' (NaN when none has a signal)."""
    vals = [translation_information(he, np.isfinite(he), x, y, hm, model.x, model.y, *T, window_margin_m=margin_m)
            for _, he, hm in terms]
    vals = [v for v in vals if math.isfinite(v)]
    return min(vals) if vals else float("nan")


def _release_pair(exp_f, exp: ThicknessMovie, model: ThicknessMovie, x, y, offset, ie, tol, least: float,
                  shift_of=None, least_gradient: float = 0.0, margin_m: float = 0.02):
    """The first release moment (:func:`_release_candidates`) at which every experiment frame taking
    part measured at least ``least`` of the model's footprint and, with ``shift_of`` (terms ->
    translation), at least ``least_gradient`` of its translation signal at the translation read
    there (:func:`translation_information`). Returns ``(k, first, t_first, found, info_first)``:
    k its rank (None: none did), the fraction measured at the first moment (the least of its
    frames'), that moment's time, ``(t_exp, terms, alternative, T, info)`` (None when none did;
    T the translation read, None without ``shift_of``, and info its gradient fraction): when the
    moment is the two releases' pair, ``alternative`` is the first acceptable moment at equal
    times (``(t_exp, terms, T, info)``, or None), for :func:`align_movies` to choose between; and
    the gradient fraction of the first moment (NaN when not checked)."""
    first, t_first, info_first = float("nan"), float("nan"), float("nan")
    found, found_T = None, (None, float("nan"))
    for k, (t, terms, how) in enumerate(_release_candidates(exp_f, exp, model, offset, ie, tol, x, y)):
        f = min(_measured_fraction(he, hm, model, x, y) for _, he, hm in terms)
        if found is None and k == 0:
            first, t_first = f, t
        if not f >= least:  # NaN (no footprint) is not enough either
            continue
        T, info = None, float("nan")
        if shift_of is not None:
            # a frame whose measured pixels do not see the model's thickness change (a box's walls
            # masked) fits every shift within the masked band alike: it does not fix the translation
            T = shift_of(terms)
            info = _terms_information(terms, T, model, x, y, margin_m)
            if found is None and k == 0:
                info_first = info
            if not info >= least_gradient:
                continue
        if found is not None:  # the equal-times alternative to the releases' pair
            return found[0], first, t_first, (*found[1], (t, terms, T, info), *found_T), info_first
        if how != "releases":
            return k, first, t_first, (t, terms, None, T, info), info_first
        found = (k, (t, terms))
        found_T = (T, info)
    if found is not None:
        return found[0], first, t_first, (*found[1], None, *found_T), info_first
    return None, first, t_first, None, info_first


def align_movies(exp: ThicknessMovie, model: ThicknessMovie, options: AlignOptions | None = None) -> AlignedPair:
    """Bring both movies onto one grid, move the model onto the experiment, match times.

    Parameters
    ----------
    exp, model : ThicknessMovie
        The measurement and the simulation.
    options : AlignOptions, optional

    Returns
    -------
    AlignedPair

    Raises
    ------
    InputError
        Incompatible movies (see :func:`check_compatible`), or no frames
        matched in time.
    """
    opt = options or AlignOptions()
    if opt.grid not in ("experiment", "model"):
        raise InputError(f"grid must be 'experiment' or 'model', got {opt.grid!r}")
    if opt.align_on not in ("release", "deposit", "none"):
        raise InputError(f"align_on must be 'release', 'deposit' or 'none', got {opt.align_on!r}")
    search = opt.time_offset_search_s
    if search is not None and not 0.0 <= search < math.inf:
        raise InputError(f"the time offset search must be finite and >= 0 s, got {search}")
    if opt.rotation and not 0.0 < opt.max_rotation_deg <= MAX_ROTATION_DEG:
        raise InputError(f"the rotation search bound must be > 0 and at most {MAX_ROTATION_DEG:g} deg, "
                         f"got {opt.max_rotation_deg}")
    exp, model = ascending(exp), ascending(model)
    check_compatible(exp, model)
    if search is not None:
        # offsets beyond those that put the model's span on the experiment's overlap nothing (QA
        # qa9 F9: the bound was the two spans' sum, 1.2 s, for a deposit-only experiment at 10 s
        # against a model of 0..1.2 s, which needs -8.8 s)
        reach = max(abs(float(exp.time[0] - model.time[-1])), abs(float(exp.time[-1] - model.time[0])))
        asked = float(search)
        search = min(float(search), reach + _default_tolerance(exp.time, model.time))
    ie, im = match_times(exp.time, model.time, 0.0, opt.time_tolerance_s)
    if ie.size == 0 and search is None:
        raise InputError(
            f"movies do not overlap in time: experiment {exp.time.min():g}..{exp.time.max():g} s, "
            f"model {model.time.min():g}..{model.time.max():g} s"
        )
    on_exp = opt.grid == "experiment"
    x, y = (exp.x, exp.y) if on_exp else (model.x, model.y)
    exp_f = _FrameCache(exp, x, y, same_grid=on_exp)
    align_frame, align_note, measured = opt.align_on, None, float("nan")
    info_first = info_used = float("nan")
    # The experiment's deposit: its last frame holding a trusted pixel. A dropped or blacked-out last
    # camera frame (every pixel valid = 0) refused the pair as not overlapping in space (QA qa10 F13);
    # the frames after it say nothing and are left out of its frames through time too.
    last_e = exp.time.size - 1
    while last_e > 0 and not _frame_valid(exp, last_e).any():
        last_e -= 1
    deposit_note = None
    if last_e < exp.time.size - 1:
        n_blank = exp.time.size - 1 - last_e
        deposit_note = (f"the experiment's last {'frame' if n_blank == 1 else f'{n_blank} frames'} (from "
                        f"t = {float(exp.time[last_e + 1]):g} s) {'holds' if n_blank == 1 else 'hold'} no trusted "
                        f"pixel: its deposit is its frame at t = {float(exp.time[last_e]):g} s")
    # spatial transform, measured on the release (first matched frame) or the deposits
    if opt.align_on == "none":
        sx = sy = rot = 0.0
        ref_time = float(exp.time[0 if ie.size == 0 else int(ie[0])])
    else:
        last_m = model.time.size - 1
        # the deposits, unless the release is used
        read_dep = (float(exp.time[last_e]),
                    [(1.0, exp_f[last_e], np.where(_frame_valid(model, last_m), model.thickness[last_m], np.nan))])
        read = read_dep
        common = dict(max_rotation_deg=opt.max_rotation_deg, upsample=opt.upsample,
                      window_margin_m=opt.window_margin_m)
        rot = 0.0
        if opt.rotation and opt.align_on == "release":
            # A released cap is round: its rotation cannot be seen. The camera's
            # rotation is the same in every frame, so it is read on the elongated
            # deposits (a rotation does not move the runout along the axis), and
            # the translation then on the release.
            dep = exp_f[last_e]
            h_dep = np.where(_frame_valid(model, last_m), model.thickness[last_m], np.nan)
            _, _, rot = estimate_transform(dep, np.isfinite(dep), x, y, h_dep, model.x, model.y,
                                           rotation=True, **common)

        def shift_at(terms, rot):
            # the translation at a moment between two recorded frames: weighted like the positions
            out = np.zeros(3)
            for w, ref, h_model in terms:
                out += w * np.array(estimate_transform(
                    ref, np.isfinite(ref), x, y, h_model, model.x, model.y,
                    rotation=opt.rotation and opt.align_on != "release", fixed_rotation_rad=rot, **common))
            return float(out[0]), float(out[1]), float(out[2])

        def release_pair(off, ie_):
            return _release_pair(exp_f, exp, model, x, y, off, ie_, opt.time_tolerance_s, opt.min_release_measured,
                                 shift_of=lambda terms: shift_at(terms, rot), least_gradient=opt.min_release_gradient,
                                 margin_m=opt.window_margin_m)

        def settle(read, rot):
            """The translation of a read, the experiment time it was read at and its gradient fraction
            (:func:`translation_information`). The two releases' pair gives way to the first pair at
            equal times when that overlaps better: an experiment whose clock starts after its
            release (its t = 0 frame shows the flow) has no release frame to match the model's."""
            t0, terms = read[0], read[1]
            if len(read) > 3 and read[3] is not None:
                best, info = read[3], read[4]
            else:
                best = shift_at(terms, rot)
                info = _terms_information(terms, best, model, x, y, opt.window_margin_m)
            alt = read[2] if len(read) > 2 else None
            if alt is None:
                return best, t0, info

            def overlap(T, terms):
                return sum(w * _overlap_score(np.where(np.isfinite(he), he, 0.0),
                                              transform_field(hm, model.x, model.y, x, y, *T))
                           for w, he, hm in terms)

            other = alt[2] if alt[2] is not None else shift_at(alt[1], rot)
            if overlap(other, alt[1]) > overlap(best, terms):
                return other, alt[0], alt[3]
            return best, t0, info

        if opt.align_on == "release" and ie.size:
            k, measured, t_first, found, info_first = release_pair(0.0, ie)
            if found is not None:
                read = found
        (sx, sy, rot), ref_time, info_used = settle(read, rot)
        if opt.align_on == "release" and ie.size:
            align_frame, align_note = _release_choice(k, measured, t_first, ref_time, opt.min_release_measured,
                                                      info_first, info_used, opt.min_release_gradient)
        elif opt.align_on == "deposit" and not info_used >= opt.min_release_gradient:
            align_note = (f"the deposits do not determine the translation well: the experiment measured "
                          f"{_percent(info_used)} of the model's translation signal (its thickness gradient) there, "
                          f"in the direction it holds least of it (at least {100 * opt.min_release_gradient:.0f} % "
                          "wanted): the translation is uncertain")
    model_f = _FrameCache(model, x, y, sx, sy, rot, same_grid=not on_exp)
    offset = 0.0
    if search is not None and opt.align_on != "release":
        # a translation that does not depend on the offset: one search with the model moved by it
        exp_f.resize(None)
        model_f.resize(None)
        offset = _offset_search(exp_f, exp.time, model_f, model.time, search, opt.time_tolerance_s)
        exp_f.resize(4)
        model_f.resize(4)
    elif search is not None:
        # The release translation depends on the offset (it is read where both movies are at equal
        # times) and a moving flow trades one for the other: each offset is scored with the
        # translation read at it, so offset and translation are chosen together. Alternating the
        # two (search with one translation, read again, repeat) stopped at wrong fixed points (QA
        # qa9 F12: a model 0.2 s ahead got +0.016 s and a 6 mm shift; F13: a slower model with the
        # same deposit got -0.179 s and its deposit moved by 8 mm, runout -7.1 %).
        tol = _default_tolerance(exp.time, model.time) if opt.time_tolerance_s is None else float(opt.time_tolerance_s)
        reads: dict[float, tuple | None] = {}
        if ie.size:  # offset 0, read above
            reads[0.0] = ((sx, sy, rot), align_frame, align_note, measured, ref_time, info_first, info_used)

        def read_at(off: float):
            if off not in reads:
                ie_, _ = match_times(exp.time, model.time, off, opt.time_tolerance_s)
                if ie_.size == 0:
                    reads[off] = None
                else:
                    k_, meas_, t_first_, found_, info_first_ = release_pair(off, ie_)
                    used = found_ if found_ is not None else read_dep
                    T, t_used, info_used_ = settle(used, rot)
                    frame_, note_ = _release_choice(k_, meas_, t_first_, t_used, opt.min_release_measured,
                                                    info_first_, info_used_, opt.min_release_gradient)
                    reads[off] = (T, frame_, note_, meas_, t_used, info_first_, info_used_)
            return reads[off]

        exp_f.resize(None)

        caches: dict[tuple, _FrameCache] = {}
        cell_x, cell_y = abs(float(x[1] - x[0])), abs(float(y[1] - y[0]))

        def cost(off: float) -> float:
            r = read_at(off)
            if r is None:
                return math.inf
            # the model moved by that translation, its frames kept while the translation stays within
            # a hundredth of a cell (the misfit does not see less; the last two kept)
            key = (round(r[0][0] / cell_x * 100), round(r[0][1] / cell_y * 100), round(r[0][2] * 1e5))
            if key not in caches:
                if len(caches) >= 2:
                    caches.pop(next(iter(caches)))
                caches[key] = _FrameCache(model, x, y, *r[0], same_grid=not on_exp, size=None)
            return _offset_cost(exp_f, exp.time, caches[key], model.time, off, tol)

        offset = _search_offsets(cost, exp.time, model.time, search)
        exp_f.resize(4)
        caches.clear()
        r = read_at(offset)
        if r is not None:
            (sx, sy, rot), align_frame, align_note, measured, ref_time, info_first, info_used = r
            model_f = _FrameCache(model, x, y, sx, sy, rot, same_grid=not on_exp)
    offset_note = None
    if search is not None:
        ie, im = match_times(exp.time, model.time, offset, opt.time_tolerance_s)
        if ie.size == 0:
            raise InputError("movies do not overlap in time for any offset searched")
        steps = [float(np.median(np.diff(t))) for t in (exp.time, model.time) if t.size > 1]
        if search == asked and search > 0 and abs(offset) >= search - 1e-3 * min(steps, default=search):
            # the least misfit at the end of the range searched: the true offset may lie beyond it (QA
            # qa10 F12: -0.35 s searched within 0.3 s gave -0.300 s and a 2 mm shift, no note)
            offset_note = (f"the time offset found, {offset:+.4g} s, is at the bound of the range searched "
                           f"(+-{search:g} s): the best offset may lie beyond it (widen --time-offset-search-s)")
    if opt.rotation and opt.align_on != "none" and abs(rot) >= (1.0 - _AT_ROTATION_BOUND) * math.radians(
            opt.max_rotation_deg):
        # the best rotation at the end of the range searched: the camera's may lie beyond it (QA qa11
        # F4: 6 and 10 deg both gave 3.000 deg, deposit Jaccard 0.933 / 0.852, silently)
        rotation_note = (f"the rotation found, {math.degrees(rot):+.4g} deg, is at the bound of the range searched "
                         f"(+-{opt.max_rotation_deg:g} deg): the camera's rotation may lie beyond it "
                         f"(widen --max-rotation-deg)")
        offset_note = rotation_note if offset_note is None else f"{offset_note}; {rotation_note}"
    if deposit_note is not None:
        align_note = deposit_note if align_note is None else f"{align_note}; {deposit_note}"
    exp_dep = exp_f[last_e]
    model_dep = model_f[model.time.size - 1]
    dep_valid = np.isfinite(exp_dep) & np.isfinite(model_dep)
    if not dep_valid.any():
        raise InputError("movies do not overlap in space (no pixel known on both sides)")
    shape2d = (y.size, x.size)
    x_full, y_full, field = _extended_grid(x, y, model, sx, sy, rot)
    if x_full.size == x.size and y_full.size == y.size:
        model_full_f = model_f
    else:
        model_full_f = _FrameCache(model, x_full, y_full, sx, sy, rot)
    e = FrameSeq(lambda k: exp_f[ie[k]], ie.size, shape2d)
    m = FrameSeq(lambda k: model_f[im[k]], im.size, shape2d)
    valid = FrameSeq(lambda k: np.isfinite(exp_f[ie[k]]) & np.isfinite(model_f[im[k]]), ie.size, shape2d)
    alignment = Alignment(float(sx), float(sy), float(rot), float(offset), float(ref_time))
    return AlignedPair(
        x=np.asarray(x, dtype=np.float64), y=np.asarray(y, dtype=np.float64),
        exp=e, model=m, valid=valid,
        time_s=exp.time[ie].copy(), model_time_s=model.time[im].copy(),
        exp_deposit=exp_dep, model_deposit=model_dep, deposit_valid=dep_valid,
        alignment=alignment,
        exp_time_all_s=np.asarray(exp.time[:last_e + 1], dtype=np.float64).copy(),
        exp_all=FrameSeq(lambda k: exp_f[k], last_e + 1, shape2d),
        model_time_all_s=np.asarray(model.time, dtype=np.float64).copy(),
        x_full=x_full, y_full=y_full, field=field,
        model_all=FrameSeq(lambda k: model_full_f[k], model.time.size, (y_full.size, x_full.size)),
        align_frame=align_frame, release_measured_fraction=float(measured), align_note=align_note,
        release_gradient_fraction=float(info_first), aligned_gradient_fraction=float(info_used),
        offset_note=offset_note,
        model_own=FrameSeq(lambda k: np.where(_frame_valid(model, k), model.thickness[k], np.nan).astype(np.float32),
                           model.time.size, (model.y.size, model.x.size)),
        x_model=None if rot != 0.0 else np.asarray(model.x, dtype=np.float64) + float(sx),
        y_model=None if rot != 0.0 else np.asarray(model.y, dtype=np.float64) + float(sy),
    )


def _percent(f: float) -> str:
    """A fraction as a percentage for a note: whole percents, or "under 1 %" (not "0 %" for 0.3 %)."""
    if not math.isfinite(f):
        return "none"
    return f"{100 * f:.0f} %" if f >= 0.01 or f == 0.0 else "under 1 %"


def _release_choice(k: int | None, measured: float, t_first: float, t_used: float, least: float,
                    info_first: float = float("nan"), info_used: float = float("nan"),
                    least_gradient: float = 0.0) -> tuple[str, str | None]:
    """``align_frame`` and the note of :func:`align_movies` for the release frame found (``k``: index
    of the matched pair used, None: none measured enough). ``info_first``, ``info_used``: the
    gradient fractions (:func:`translation_information`) of the first matched frame (NaN when its
    footprint already was not measured enough) and of the frame used."""
    if k == 0:
        return "release", None
    if not math.isfinite(measured):  # no footprint to measure (QA qa9 F9: "measured nan %")
        what = (f"the model has no mass above 0.5 mm on the compared grid in its first matched frame "
                f"(t = {float(t_first):g} s on the experiment's clock)")
    elif measured >= least and not info_first >= least_gradient:
        # the footprint was measured, not the walls that place it (QA qa10 F2)
        what = (f"the experiment's first matched frame (t = {float(t_first):g} s) does not determine the "
                f"translation: it measured {100 * measured:.0f} % of the model's release footprint but "
                f"{_percent(info_first)} of its translation signal (its thickness gradient, in the direction it "
                f"holds least of it; at least {100 * least_gradient:.0f} % needed), as when a box's steep walls "
                "are unmeasured")
    else:
        what = (f"the experiment measured {100 * measured:.0f} % of the model's release footprint in its "
                f"first matched frame (t = {float(t_first):g} s; at least {100 * least:.0f} % needed)")
    if k is None:
        note = what + ": no matched frame did, so the deposits were aligned instead"
        if not info_used >= least_gradient:
            note += (f", which do not determine it well either ({_percent(info_used)} of the model's translation "
                     "signal measured there): the translation is uncertain")
        return "deposit", note
    return "first measured", what + (f": aligned on the first matched frame that measured enough of both the "
                                     f"model's footprint and its translation signal ({_percent(info_used)}), "
                                     f"t = {float(t_used):g} s")


def _extended_grid(x: np.ndarray, y: np.ndarray, model: ThicknessMovie, sx: float, sy: float,
                   rot: float) -> tuple[np.ndarray, np.ndarray, tuple[slice, slice]]:
    """The common grid (x, y) extended by whole cells to hold the model's grid moved by the
    alignment, and the rows/columns of (x, y) inside it.

    The model's figures are taken on it, so that what the model puts beyond the experiment's field
    of view still counts in its own runout and length (the cells inside the field are those of the
    common grid, so there nothing changes).
    """
    dx, dy = float(x[1] - x[0]), float(y[1] - y[0])
    mx0, mx1 = _extent(model.x)
    my0, my1 = _extent(model.y)
    c, s = math.cos(rot), math.sin(rot)
    corners = np.array([[mx0, my0], [mx0, my1], [mx1, my0], [mx1, my1]])
    X = c * corners[:, 0] - s * corners[:, 1] + sx
    Y = s * corners[:, 0] + c * corners[:, 1] + sy
    # cell centres x[0] + k dx whose cells overlap the moved model grid
    k0 = min(0, int(math.floor((X.min() - x[0]) / dx + 0.5 + 1e-9)))
    k1 = max(x.size - 1, int(math.ceil((X.max() - x[0]) / dx - 0.5 - 1e-9)))
    j0 = min(0, int(math.floor((Y.min() - y[0]) / dy + 0.5 + 1e-9)))
    j1 = max(y.size - 1, int(math.ceil((Y.max() - y[0]) / dy - 0.5 - 1e-9)))
    # the cells of the common grid keep their exact coordinates (same samples of the model there)
    x_full = np.concatenate([x[0] + np.arange(k0, 0) * dx, np.asarray(x, dtype=np.float64),
                             x[-1] + np.arange(1, k1 - x.size + 2) * dx])
    y_full = np.concatenate([y[0] + np.arange(j0, 0) * dy, np.asarray(y, dtype=np.float64),
                             y[-1] + np.arange(1, j1 - y.size + 2) * dy])
    return x_full, y_full, (slice(-j0, -j0 + y.size), slice(-k0, -k0 + x.size))
