"""Plate calibration: phase shift -> thickness.

The paper (section 2.2) calibrates with a 1 cm thick plate laid on the plane:
the phase shift it causes gives the factor between phase and thickness.

The plate's edge is a step: its phase jump can exceed pi (10 mm and a
typical set-up: 5-6 rad), so unwrapping across the edge would silently lose
whole cycles. Here nothing is unwrapped across it:

1. the plate is found as the largest connected region of uniform wrapped
   phase, clearly off the plane's zero - or, when its step is too close to
   whole cycles to show in the wrapped phase, as the largest region of
   changed brightness - (or taken from ``roi``), shrunk by two fringe
   periods away from its edges (the band-pass rings there);
2. its phase relative to the surrounding plane is the circular mean of
   ``exp(i (w - w_plane))`` over the plate: a number in (-pi, pi], exact up
   to a whole number of cycles;
3. the whole number of cycles comes from the plate's edges, by comparing
   models of the plate image: the side wall away from the projector casts a
   shadow exactly as wide as the lateral shift ``s = step * period / 2 pi``
   of the fringes on the plate's top (the grazing ray), on the side the light
   travels to (``sign(step)`` along the carrier). Each candidate ``step =
   wrapped + 2 pi n`` (up to ``MAX_PLATE_CYCLES`` cycles, and beyond while the
   best one's neighbour lies beyond) predicts, along every ray of the projector across the
   plate, the reference's pattern on the plane, the shifted pattern on the
   plate and a dark band ``|s|`` wide past one edge; the candidate that
   explains the image best wins if its lead is clear and its fit good
   (``_cycle_scores``). Measuring the dark region alone fails: a step near pi
   joins a dark line of the plane to a shifted dark line of the plate along
   the whole near edge, a false shadow, and blurs a true one narrower than a
   period. Where the image cannot decide, the calibration refuses (one-line
   InputError naming the candidates) rather than guess: the user states the
   projector's side (``projector_side``) or the step's whole cycles
   (``plate_cycles``); ``cycles_from`` says which decided.

Phase-to-thickness relation (the calibration protocol shared with
``moire.geometry``: ``thickness(dphi, carrier) -> h`` and ``to_dict()``)::

    h = dphi / (k + c dphi)

where dphi is normalised to the carrier's frequency by the reference's
local fringe frequency (``dphi * f_carrier / f_local``; crossed optical axes
project a grid whose frequency drifts across the field, and the phase of a
given thickness drifts with it - exactly, to first order in the shift).
With one plate ``c = 0``: the paper's linear factor ``h = dphi / k``. With
plates of two or more thicknesses ``(k, c)`` are fitted by least squares to
``dphi_i = k h_i + c h_i dphi_i``: this is Takeda & Mutoh's (1983) crossed-
optical-axes relation ``h = L dphi / (dphi - 2 pi f0 d)`` (camera and
projector pupils at height L, distance d apart; the sign of dphi depends on
the side of the projector) with ``k = -2 pi f0 d / L`` and ``c = 1 / L``,
so the linear factor's error ``~ h (h - h_plate) / (L - h)`` disappears.
Plates that contradict each other are refused: steps of both signs, a fit with
``|c| h_max > MAX_CURVATURE`` (pupils fewer than 10 plate thicknesses up, or
below the plane: a step off by a whole cycle bends the fit so), or a plate
more than ``MAX_PLATE_MISFIT`` off the fitted relation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from scipy import ndimage, special

from moire.fringe import Carrier, analytic_signal, detect_carrier, local_frequency, modulation, phase_difference
from moire.geometry import projector_along, side_name
from moire.movie import InputError

__all__ = ["PlateCalibration", "PlateMeasurement", "SignPendingCalibration", "AmbiguousPlateStep", "calibrate_plate",
           "measure_plate", "find_plate", "pending_sign_calibration", "correlation_area_px"]

TWO_PI = 2 * np.pi

#: Band-pass taper for plates: a full Hann window (taper 1). A plate is flat, so it needs none of the
#: bandwidth a flowing mass does, while the ringing of its edge's phase step through a flat-top
#: window reaches ~0.5 % of the step tens of pixels inside the plate; a Hann window cuts it ~10x.
PLATE_TAPER = 1.0


@dataclass(frozen=True)
class PlateMeasurement:
    """The phase shift measured on one plate.

    Attributes
    ----------
    thickness_m : float
    phase_rad : float
        Phase shift of the plate's top against the plane, rad (whole cycles included).
    phase_std_rad : float
        Standard uncertainty of ``phase_rad`` (noise of the mean, plus the
        plane level's, plus half the difference between the plate's centre
        and its rim as a systematic part), rad.
    box : (x0, y0, x1, y1)
        Bounding box of the pixels used, pixels.
    n_pixels : int
    cycles_from : str
        ``"shadow"`` (whole cycles decided by the plate image's edges and shadow), ``"given"``
        (by the projector side and plate cycles the user stated) or ``"plates"`` (by the factor
        of the other plates of the calibration).
    shadow_width_px : float
        Width of the cast shadow the chosen step implies (as fitted to the image), px.
    frequency_cycles_per_px : float
        Mean local fringe frequency of the reference under the plate.
    image_phase_rad : float
        With ``cycles_from == "given"``: the step the plate image decides by itself where that is
        another one (rad; the given step is used), else NaN.
    image_checked : bool
        With ``cycles_from == "given"``: False where the plate image cannot decide the step by
        itself (its edges out of view), so that the stated count stands unchecked.
    """

    thickness_m: float
    phase_rad: float
    phase_std_rad: float
    box: tuple[int, int, int, int]
    n_pixels: int
    cycles_from: str
    shadow_width_px: float
    frequency_cycles_per_px: float = float("nan")
    image_phase_rad: float = float("nan")
    image_checked: bool = True


@dataclass(frozen=True)
class PlateCalibration:
    """Phase-to-thickness relation ``h = dphi / (k + c dphi)`` (see module doc).

    Attributes
    ----------
    phase_per_m : float
        k, rad per m (the linear factor when ``c == 0``).
    phase_per_m_std : float
        Standard uncertainty of k, rad per m.
    curvature_per_m : float
        c = 1 / L, per m (0 for the linear relation of a single plate).
    plates : tuple of PlateMeasurement
    carrier : Carrier
    frequency_normalised : bool
        The relation applies to phases normalised to the carrier's frequency,
        ``dphi * f_carrier / f_local`` (``f_local`` the reference's local fringe
        frequency, :func:`moire.fringe.local_frequency`); the pipeline
        normalises before calling :meth:`thickness`. On a uniform grid this
        changes nothing; with crossed optical axes the grid's frequency drifts
        across the field and so does the phase a given thickness causes.
    """

    phase_per_m: float
    phase_per_m_std: float
    curvature_per_m: float
    plates: tuple[PlateMeasurement, ...]
    carrier: Carrier
    kind: str = "plate"
    frequency_normalised: bool = False

    def thickness(self, dphi: np.ndarray, carrier: Carrier | None = None) -> np.ndarray:
        """Thickness (m) from the unwrapped phase shift ``dphi`` (rad); same shape, float32."""
        d = np.asarray(dphi, dtype=np.float64)
        if self.curvature_per_m == 0.0:
            h = d / self.phase_per_m
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                h = d / (self.phase_per_m + self.curvature_per_m * d)
        return h.astype(np.float32)

    @property
    def relative_uncertainty(self) -> float:
        return abs(self.phase_per_m_std / self.phase_per_m)

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "relation": "h = dphi / (k + c dphi)",
            "phase_per_m": self.phase_per_m,
            "phase_per_m_std": self.phase_per_m_std,
            "curvature_per_m": self.curvature_per_m,
            "carrier": self.carrier.to_dict(),
            "frequency_normalised": self.frequency_normalised,
            "plates": [
                {
                    "thickness_m": p.thickness_m,
                    "phase_rad": p.phase_rad,
                    "phase_std_rad": p.phase_std_rad,
                    "box_px": list(p.box),
                    "n_pixels": p.n_pixels,
                    "cycles_from": p.cycles_from,
                    "shadow_width_px": p.shadow_width_px,
                    "frequency_cycles_per_px": p.frequency_cycles_per_px,
                    **({"image_phase_rad": p.image_phase_rad} if np.isfinite(p.image_phase_rad) else {}),
                    **({} if p.image_checked else {"image_checked": False}),
                }
                for p in self.plates
            ],
        }


def _box_of(mask: np.ndarray) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def find_plate(wrapped: np.ndarray, trusted: np.ndarray, period_px: float, *, tolerance_rad: float = 0.35,
               min_area_px: int | None = None) -> np.ndarray:
    """The plate: the largest uniform-phase region clearly off the plane's zero.

    Parameters
    ----------
    wrapped : ndarray
        Wrapped phase difference plate vs reference, rad.
    trusted : ndarray bool
        Pixels with good modulation.
    period_px : float
        Fringe period (sets the edge margin and the smallest plate).
    tolerance_rad : float
        Largest deviation from the plate's phase inside the plate.
    min_area_px : int, optional
        Fewest pixels off the plane's zero for a plate to be there at all (default
        ``(2 period)^2``).

    Returns
    -------
    ndarray bool
        The plate's pixels, two periods away from its edges (at least one period squared).

    Raises
    ------
    InputError
        No region of uniform phase off zero large enough.
    """
    min_area = min_area_px if min_area_px is not None else int(max(16, (2 * period_px) ** 2))
    cand = trusted & (np.abs(wrapped) > 2 * tolerance_rad)
    if cand.sum() < min_area:
        raise InputError("no plate found in the plate image (its phase does not differ from the reference; a step of whole cycles needs --plate-roi)")
    hist, edges = np.histogram(wrapped[cand], bins=72, range=(-np.pi, np.pi))
    # circular smoothing of the histogram, then the strongest phase
    hs = hist + np.roll(hist, 1) + np.roll(hist, -1)
    wp = 0.5 * (edges[np.argmax(hs)] + edges[np.argmax(hs) + 1])
    near = trusted & (np.abs(np.angle(np.exp(1j * (wrapped - wp)))) < tolerance_rad)
    labels, n = ndimage.label(near)
    if n == 0:
        raise InputError("no plate found in the plate image")
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    plate = labels == int(np.argmax(sizes))
    return _plate_core(ndimage.binary_fill_holes(plate), period_px)


def _core_of(region: np.ndarray, period_px: float, trusted: np.ndarray | None = None) -> np.ndarray:
    """The region's (``trusted``) pixels 2 periods away from its edges."""
    core = ndimage.binary_erosion(region, iterations=max(1, int(np.ceil(2 * period_px))))
    return core if trusted is None else core & trusted


def _plate_core(plate: np.ndarray, period_px: float, trusted: np.ndarray | None = None) -> np.ndarray:
    """The plate's (``trusted``) pixels 2 periods away from its edges, over which the band-pass
    spreads the step.

    Raises :class:`InputError` when fewer than one period squared (at least 16 px) are left: the
    plate is then too small for this grid (it should be about 6 periods across or more).
    """
    core = _core_of(plate, period_px, trusted)
    if core.sum() < max(16, int(np.ceil(period_px)) ** 2):
        raise InputError(f"no plate found in the plate image (no uniform region large enough: a plate should be "
                         f"about 6 fringe periods, {6 * period_px:.0f} px, across or more; or the plate is as bright "
                         "as the plane and steps by nearly whole fringes, which leaves it invisible); give --plate-roi")
    return core


def _changed_regions(plate_img: np.ndarray, ref_img: np.ndarray, trusted: np.ndarray, carrier: Carrier,
                     change: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Labels of the regions whose local mean intensity differs from the reference's (not the shadows),
    and their sizes (px; label 0, the rest, counted as 0)."""
    s = max(1.0, carrier.period_px / 3)
    ratio = ndimage.gaussian_filter(plate_img.astype(np.float64), s) / np.maximum(
        ndimage.gaussian_filter(ref_img.astype(np.float64), s), 1e-9)
    labels, _ = ndimage.label(trusted & (np.abs(ratio - 1.0) > change) & (ratio > 0.5))
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels, sizes


def _plate_from_intensity(plate_img: np.ndarray, ref_img: np.ndarray, trusted: np.ndarray, carrier: Carrier,
                          change: float = 0.1) -> np.ndarray:
    """The plate as the largest region whose local mean intensity differs from the reference's."""
    labels, sizes = _changed_regions(plate_img, ref_img, trusted, carrier, change)
    if sizes.max(initial=0) == 0:
        raise InputError("no plate found in the plate image (neither its phase nor its brightness differs "
                         "from the reference); give --plate-roi")
    return _plate_core(ndimage.binary_fill_holes(labels == int(np.argmax(sizes))), carrier.period_px, trusted)


def _refuse_a_second_plate(plate_img: np.ndarray, ref_img: np.ndarray, trusted: np.ndarray, carrier: Carrier,
                           plate: np.ndarray, wrapped: np.ndarray, tolerance_rad: float = 0.35) -> None:
    """Refuse an image with another plate-sized region away from the plate found: of changed
    brightness, or of uniform phase clearly off the plane's zero (:func:`find_plate`'s rule).

    Which plate a thickness label means is not for the larger region to decide (QA: a 10 mm plate,
    its step near whole cycles, beside a 5 mm one: the 5 mm one was taken for 10, thicknesses 2x;
    a 5 mm and a 14 mm plate as bright as the plane: the 5 mm one taken for 14, thicknesses x2.8).
    """
    least = 0.5 * plate.sum()
    refusal = InputError("the plate image shows two plates (or a plate and something else of plate size): give "
                         "--plate-roi for the one --plate-thickness-mm means")
    by_brightness, _ = _changed_regions(plate_img, ref_img, trusted, carrier)
    rim_and_shadow = ndimage.binary_dilation(plate, iterations=int(np.ceil(4 * carrier.period_px)))
    for _ in _other_plate_cores(by_brightness, rim_and_shadow, least, carrier.period_px, trusted):
        raise refusal
    # the phase smoothed over half a period (its noise down), off zero by more than the tolerance: a
    # plate whose step is near whole cycles (-0.7 rad) still shows whole
    s = max(1.0, carrier.period_px / 2)
    smooth = np.angle(ndimage.gaussian_filter(np.cos(wrapped), s) + 1j * ndimage.gaussian_filter(np.sin(wrapped), s))
    by_phase, _ = ndimage.label(trusted & (np.abs(smooth) > tolerance_rad))
    for core in _other_plate_cores(by_phase, plate, least, carrier.period_px, trusted):
        z = np.exp(1j * wrapped[core])
        if np.abs(np.angle(z * np.conj(z.mean()))).mean() <= tolerance_rad:  # of one phase: not a defect
            raise refusal


def _other_plate_cores(labels: np.ndarray, own: np.ndarray, least: float, period_px: float,
                       trusted: np.ndarray):
    """Cores (:func:`_core_of`) of the labelled regions of at least ``least`` pixels, and cores as
    large, that do not touch ``own`` (the plate's region)."""
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    touching = set(np.unique(labels[own]).tolist())
    for lab in np.flatnonzero(sizes >= least):
        if int(lab) not in touching:
            core = _core_of(labels == lab, period_px, trusted)
            if core.sum() >= least:
                yield core


#: Plate steps first considered for the whole number of cycles: up to this many cycles (a shadow up to
#: as many fringe periods wide); a 10 mm plate under a typical projector steps 3-10 rad, but 21 rad on
#: a 2.6 px grid at tan 0.7. Larger steps are scored where the best one's neighbour lies beyond
#: (``_image_cycles``).
MAX_PLATE_CYCLES = 3

#: Smallest evidence (relative SSE increase of the runner-up over the best explanation of the
#: plate's edges) for the cycle count to be decided from the image alone.
CYCLES_MIN_EVIDENCE = 0.35

#: Shadows on either side of the plate that are both narrower than this are not told apart (px).
CYCLES_MIN_SHADOW_PX = 3.5

#: How to know a plate's whole cycles without the image (the refusals say it).
COUNT_HINT = "N = round(plate thickness x tan(projection angle) / fringe period on the plane)"

#: Slack (cycles) of a stated --plate-cycles count at the rounding boundary: steps within it (0.06 rad,
#: the wrapped step's bias with sharp lines) of a half cycle past whole cycles admit both counts, and
#: the image decides between the two.
COUNT_SLACK = 0.01

#: Largest |c| h_max of a crossed-axes fit (c = 1 / L): pupils at least 10 plate thicknesses up.
MAX_CURVATURE = 0.1

#: Largest relative misfit of one plate's thickness against the relation fitted to all of them.
MAX_PLATE_MISFIT = 0.1

class AmbiguousPlateStep(InputError):
    """The plate image does not decide the whole number of cycles of the plate's step.

    Attributes
    ----------
    candidates : list of (phase_rad, relative_sse)
        The steps that explain the plate's edges, best first (relative_sse 1 for the best).
    measurement : PlateMeasurement or None
        Set by :func:`measure_plate`: everything but the whole cycles (``phase_rad`` wrapped).
    """

    def __init__(self, message: str, candidates: list[tuple[float, float]]):
        super().__init__(message)
        self.candidates = candidates
        self.measurement: PlateMeasurement | None = None  # the plate's measurement but for the whole cycles


def _pixel_step(offset_px: np.ndarray, sigma_px: float) -> np.ndarray:
    """Fraction of a pixel centred ``offset_px`` inside a region whose straight edge is blurred by a Gaussian.

    The pixel integrates the blurred step over its width (1 px): the integral of the normal
    cumulative distribution over ``[d - 1/2, d + 1/2]``; ``sigma_px = 0``: the pixel's covered area.
    """
    d = np.asarray(offset_px, dtype=np.float64)
    if sigma_px <= 0:
        return np.clip(d + 0.5, 0.0, 1.0)

    def F(x):  # antiderivative of Phi(x / sigma)
        z = x / sigma_px
        return x * 0.5 * (1.0 + special.erf(z / np.sqrt(2.0))) + sigma_px * np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)

    return F(d + 0.5) - F(d - 0.5)


def _ray_samples(image: np.ndarray, rows: np.ndarray, t: np.ndarray, frame: tuple[float, float, float, float], *,
                 shift: float = 0.0, smooth: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Image samples along rays of the projector: row ``r`` (px across the carrier), position ``t + shift`` along it.

    ``smooth`` > 0 averages the rows ``r - smooth .. r + smooth``: along the fringe lines, which removes
    the surface's texture and keeps the fringes. Returns the values (rows x len(t)) and whether each
    (unshifted) sample lies inside the image.
    """
    ux, uy, vx, vy = frame
    acc = np.zeros(t.shape)
    for o in range(-smooth, smooth + 1):
        R = rows[:, None] + float(o)
        T = t + shift
        acc += ndimage.map_coordinates(image, [T * uy + R * vy, T * ux + R * vx], order=1, mode="nearest")
    return acc / (2 * smooth + 1), _in_view(t, rows, frame, image.shape)


def _in_view(t: np.ndarray, rows: np.ndarray, frame: tuple[float, float, float, float], shape) -> np.ndarray:
    """Whether position ``t`` along the rays ``rows`` (as in :func:`_ray_samples`) lies inside an image."""
    ux, uy, vx, vy = frame
    x = t * ux + rows[:, None] * vx
    y = t * uy + rows[:, None] * vy
    return (x >= 0) & (x <= shape[1] - 1) & (y >= 0) & (y <= shape[0] - 1)


def _cycle_scores(img: np.ndarray, ref: np.ndarray, core: np.ndarray, ring: np.ndarray, carrier: Carrier,
                  shifts: dict[int, float], period_px: float, *, max_rows: int = 24,
                  sigmas: tuple[float, ...] = (0.5, 1.1),
                  width_slack: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5), step_px: float = 0.5,
                  drop_rows: frozenset = frozenset(), a_ref: np.ndarray | None = None) -> tuple[dict, float, tuple]:
    """How well each candidate step explains the plate image along the projector's rays.

    Along a ray (a line along the carrier, the direction the light travels in the image), a plate
    whose fringes are shifted by ``s`` px (``s = step * period / 2 pi``, signed along the carrier)
    shows, with the projector on the ``-sign(s)`` side: the plane's pattern ``Q(t)`` (the reference),
    the plate's top - the pattern ``Q(t + s)`` times the plate's reflectance, the same for every
    candidate: its fringes turned by the step's phase in place, not read at ``t + s`` - and, just past the
    plate's edge on the ``sign(s)`` side, a dark shadow ``|s|`` px wide (the grazing ray: module doc).
    Candidate steps differ by whole cycles, so they agree on the plate's top and differ only at its
    edges: shadow on one side or the other, ``|s|`` or ``|s| +- period`` wide. For each candidate, each
    sampled ray and each of the two edges, the edge's position is fitted (on a ``step_px`` grid, up to
    5 periods outside the plate's core and 2 inside it), with a Gaussian blur of the edges (one of
    ``sigmas``, px, for all rays) and the shadow's width free within ``width_slack`` px (real shadows
    have penumbrae; rendered ones end on pixel centres), and the shadow's level by least squares (0 to
    the darkest fringe: a shadow is never brighter than unlit lines). Every candidate is scored on the
    same samples: the rays' windows around both edges, wide enough for the widest candidate shadow.
    Only rays with both plate edges in view are scored, but for those in ``drop_rows``.
    The sums of squares are expanded into products of (rays x samples) data by (edges x samples)
    masks, with einsum rather than BLAS (whose threads crawl on a shared machine).

    Returns
    -------
    scores : dict n -> (sse, sse_per_ray, width_px, near_edge, far_edge)
        Empty when fewer than 3 rays cross the plate's core with room for both edges' windows. The
        edges: the fitted positions along each ray (px along the carrier).
    noise_floor : float
        The SSE pure noise would leave on those samples (the plane's and the plate top's residual
        variance, px values squared, times the number of samples).
    rays : (rows, frame)
        The scored rays' rows (px across the carrier) and the frame that maps (along, across) to
        image (x, y): ``x = t ux + r fx``, ``y = t uy + r fy`` with ``frame = (ux, uy, fx, fy)``.
    """
    P = float(period_px)
    smax = max(abs(s) for s in shifts.values())
    th = carrier.direction_rad
    ux, uy = np.cos(th), np.sin(th)
    frame = (ux, uy, -uy, ux)
    ys, xs = np.nonzero(core)
    tc = xs * ux + ys * uy
    rc = np.rint(-xs * uy + ys * ux).astype(int)
    r0 = int(rc.min())
    ca = np.full(int(rc.max()) - r0 + 1, np.inf)
    cb = np.full(ca.size, -np.inf)
    np.minimum.at(ca, rc - r0, tc)
    np.maximum.at(cb, rc - r0, tc)
    length = np.where(np.isfinite(ca), cb - ca, -1.0)
    pad = P / 2 + 3
    ok = length > 0
    if not ok.any():
        return {}, 0, ()
    # the core lies ~2 periods inside the plate, but may reach the edge (a plate found by its brightness)
    inside = float(np.clip(0.5 * np.median(length[ok]) - pad - 1, 0.0, 2 * P))
    ok &= length >= 2 * (inside + pad)
    # both edges in view: the plate's edge lies ~2 periods past the core's end; a ray whose edge falls
    # outside the image has no edge to score (a strip across the whole image along the carrier was
    # decided 'from the shadow' at -1.28 instead of +5.0 rad)
    rr = (np.arange(ca.size) + r0).astype(np.float64)
    ends = np.column_stack([np.where(ok, ca, 0.0) - (2 * P + 2), np.where(ok, cb, 0.0) + (2 * P + 2)])
    ok &= _in_view(ends, rr, frame, img.shape).all(axis=1)
    if drop_rows:
        ok[np.array(sorted(drop_rows), dtype=int) - r0] = False
    idx = np.nonzero(ok)[0]
    if idx.size < 3:
        return {}, 0, ()
    if idx.size > max_rows:
        idx = idx[np.linspace(0, idx.size - 1, max_rows).round().astype(int)]
    rows = (idx + r0).astype(np.float64)
    ca, cb = ca[idx], cb[idx]
    reach = 5 * P
    lw = int(np.ceil(reach + smax + pad))
    li = int(np.ceil(inside + pad))
    tau = {"near": np.arange(-lw, li + 1, dtype=np.float64), "far": np.arange(-li, lw + 1, dtype=np.float64)}
    edges = {"near": np.arange(-reach, inside + 1e-9, step_px), "far": np.arange(-inside, reach + 1e-9, step_px)}
    origin = {"near": ca, "far": cb}
    alpha = float(np.sum(img[ring] * ref[ring]) / max(np.sum(ref[ring] ** 2), 1e-12))
    data = {}
    for side in ("near", "far"):
        t = origin[side][:, None] + tau[side][None, :]
        I, ins = _ray_samples(img, rows, t, frame)
        Q = _ray_samples(ref, rows, t, frame)[0]
        qs = _ray_samples(ref, rows, t, frame, smooth=2)[0]
        lo = np.percentile(qs, 2, axis=1)
        hi = np.percentile(qs, 98, axis=1)
        data[side] = (t, I, alpha * Q, ins.astype(np.float64), alpha * (lo + 0.1 * (hi - lo)))
    # The plate top's pattern: the plane's shifted by s. The candidates differ by whole cycles, so one
    # pattern serves them all (they differ only at the plate's edges): the fringes (the band-passed +1
    # order 2 Re(A), A ~ (b/2) exp(i phi)) turned in place by the step's phase, the rest (the surface's
    # brightness, the line grid's harmonics) shifted by the smallest equivalent shift s_top (|s_top| <=
    # P / 2). Reading the reference at t + s for each candidate favoured, on fine grids, the steps whose
    # s lies near whole pixels: linear interpolation half a pixel off a 2.6 px grid keeps ~35 % of the
    # fringes' contrast (at 2.8 px the 5.95 px shift fitted the plate's top better than the true 8.75
    # px; QA qa9). Nor is a pattern read past the image border for a wide candidate: clamped to the
    # border's values, a wide shift lost against the narrow ones (QA: a plate cut by the border on its
    # shadow side, 0.31 rad taken for 6.6).
    s_any = next(iter(shifts.values()))
    s_top = s_any - P * round(s_any / P)
    if a_ref is None:
        a_ref = analytic_signal(ref.astype(np.float32), carrier, taper=PLATE_TAPER)
    a64 = np.asarray(a_ref, dtype=np.complex128)
    rest = ref - 2.0 * a64.real
    turned = 2.0 * (a64 * np.exp(1j * TWO_PI * s_any / P)).real

    def top_samples(t):
        """The plate top's pattern along the rays at ``t``, smoothed along the fringe lines."""
        return (_ray_samples(rest, rows, t, frame, shift=s_top, smooth=2)[0]
                + _ray_samples(turned, rows, t, frame, smooth=2)[0])

    # the plate's level on each ray: its middle against the plate top's pattern
    span = int(np.max(cb - ca)) + 1
    tm = ca[:, None] + np.arange(span)[None, :]
    mid = (tm >= ca[:, None] + 0.2 * (cb - ca)[:, None]) & (tm <= ca[:, None] + 0.8 * (cb - ca)[:, None])
    Im, insm = _ray_samples(img, rows, tm, frame)
    Qm = top_samples(tm)
    mid &= insm
    beta = np.sum(Im * mid, 1) / np.maximum(np.sum(Qm * mid, 1), 1e-12)

    def fit(side, B, sg, dark_from, dark_to, plate_is_right):
        """Best SSE per ray over the edge positions; dark band [e + dark_from, e + dark_to]."""
        t, I, A, w, gmax = data[side]
        d = tau[side][None, :] - edges[side][:, None]  # C x W: sample's offset from the edge
        H = _pixel_step(d, sg)
        g_pl = H if plate_is_right else 1.0 - H
        if dark_to > dark_from:
            g_dk = _pixel_step(d - dark_from, sg) - _pixel_step(d - dark_to, sg)
        else:
            g_dk = np.zeros_like(H)
        g_pn = 1.0 - g_pl - g_dk
        # SSE of r = I - A g_pn - B g_pl - gam g_dk for every ray (rows) and edge (C), as matrix products
        def mm(x, g):  # (rays x W) by (C x W): without BLAS threads, which crawl on a shared machine
            return np.einsum("rw,cw->rc", x, g, optimize=False)

        sse0 = (np.sum(w * I * I, 1)[:, None] - 2 * mm(w * I * A, g_pn) - 2 * mm(w * I * B, g_pl)
                + mm(w * A * A, g_pn * g_pn) + mm(w * B * B, g_pl * g_pl) + 2 * mm(w * A * B, g_pn * g_pl))
        num = mm(w * I, g_dk) - mm(w * A, g_pn * g_dk) - mm(w * B, g_pl * g_dk)
        den = mm(w, g_dk * g_dk)
        gam = np.clip(num / np.maximum(den, 1e-12), 0.0, gmax[:, None])
        sse = sse0 - 2 * gam * num + gam * gam * den
        best = sse.argmin(axis=1)
        return sse[np.arange(sse.shape[0]), best], origin[side] + edges[side][best]

    scores = {}
    B = {side: beta[:, None] * top_samples(data[side][0]) for side in data}
    plain_fits = {}  # the edge without a shadow fits alike for every candidate of a sign
    for n, s in shifts.items():
        best = None
        for sg in sigmas:
            # the edge without a shadow: the plate meets the plane
            plain = "near" if s > 0 else "far"
            if (plain, sg) not in plain_fits:
                plain_fits[plain, sg] = fit(plain, B[plain], sg, 0.0, 0.0, plain == "near")
            e_plain, t_plain = plain_fits[plain, sg]
            for ds in width_slack:
                wd = abs(s) + ds
                if wd < 0:
                    continue
                if s > 0:   # shadow past the far edge, [b, b + wd]
                    e_sh, t_sh = fit("far", B["far"], sg, 0.0, wd, False)
                else:       # shadow before the near edge, [a - wd, a]
                    e_sh, t_sh = fit("near", B["near"], sg, -wd, 0.0, True)
                per_ray = e_plain + e_sh
                tot = float(per_ray.sum())
                if best is None or tot < best[0]:
                    best = (tot, per_ray, wd) + ((t_plain, t_sh) if s > 0 else (t_sh, t_plain))
        scores[n] = best
    n_samples = int(sum(data[k][3].sum() for k in data))
    var_plane = float(np.var(img[ring] - alpha * ref[ring]))
    var_plate = float(np.sum(mid * (Im - beta[:, None] * Qm) ** 2) / max(mid.sum(), 1))
    return scores, n_samples * 0.5 * (var_plane + var_plate), (rows, frame)


#: Largest misfit of the best explanation (its SSE over the noise floor of the plane and the plate's
#: top) for the image to decide the cycle count: beyond it the edges hold something the model lacks.
CYCLES_MAX_MISFIT = 20.0


def _choose_cycles(img: np.ndarray, ref: np.ndarray, plate: np.ndarray, ring: np.ndarray, carrier: Carrier,
                   wrapped: float, period_px: float, *, projector_side: str | None = None,
                   plate_cycles: int | None = None) -> tuple[float, str, float, float, bool]:
    """The plate's full step from its wrapped value (module doc, item 3).

    Returns
    -------
    step_rad : float
    cycles_from : str
        ``"shadow"`` (decided by the image), ``"given"`` (by ``projector_side`` and ``plate_cycles``).
    shadow_width_px : float
        Width of the shadow the chosen step casts (as fitted), px.
    image_step_rad : float
        With a step given: the step the image decides by itself where that is another one
        (the given step is still used; the pipeline notes the disagreement), else NaN.
    image_checked : bool
        False where a step was given and the image cannot decide one by itself.

    Raises
    ------
    AmbiguousPlateStep
        The image does not single out one step; the message names the candidates and what to give.
    InputError
        ``projector_side`` across the carrier, or no step fits what was given.
    """
    if plate_cycles is not None and (int(plate_cycles) != plate_cycles or plate_cycles < 0):
        raise InputError(f"plate cycles must be a whole number >= 0, got {plate_cycles}")
    # the steps first considered; a stated count beyond them is among them (a stated 3 for a 21.15 rad
    # step, 3.37 cycles, was refused: 'no plate step fits')
    cap = MAX_PLATE_CYCLES if plate_cycles is None else max(MAX_PLATE_CYCLES, int(plate_cycles) + 1)
    every = [n for n in range(-cap - 1, cap + 2) if 0.15 < abs(wrapped + TWO_PI * n) <= TWO_PI * cap]
    along = None if projector_side is None else projector_along(projector_side, carrier.direction_rad)

    def on_side(n):  # the light travels away from the projector: the shadow, and a positive step, lie beyond
        return along is None or np.sign(wrapped + TWO_PI * n) == -np.sign(along)
    cands = [n for n in every if on_side(n)]
    if plate_cycles is not None:
        # round(|step| / 2 pi) == count, with slack: a step near pi (2m + 1) rounds either way within the
        # wrapped step's bias, and a true 3.145 rad measured 3.140 took the stated 1 for 9.42 rad
        cands = [n for n in cands if abs(abs(wrapped + TWO_PI * n) / TWO_PI - plate_cycles) <= 0.5 + COUNT_SLACK]
    # steps beyond those the image may still single out: any (a stated count fixes the size)
    beyond = None if plate_cycles is not None else on_side
    if not cands:
        raise InputError(f"no plate step fits the given projector side / plate cycles (wrapped step {wrapped:+.2f} rad)")
    stated = projector_side is not None or plate_cycles is not None

    def image_says(n):
        """What the image decides among all steps, beside a stated one: (image step or NaN, checked)."""
        try:
            m, _ = _image_cycles(img, ref, plate, ring, carrier, wrapped, period_px, every, beyond=lambda n: True)
        except AmbiguousPlateStep:
            return float("nan"), False
        return (float("nan") if m == n else wrapped + TWO_PI * m), True

    if len(cands) == 1 and stated:
        # what the user states is obeyed; the image is still asked, so that a count or side off by
        # one (a factor 2.3x off, QA) does not pass unremarked
        n = cands[0]
        return (wrapped + TWO_PI * n, "given", abs((wrapped + TWO_PI * n) * period_px / TWO_PI)) + image_says(n)
    try:
        n, width = _image_cycles(img, ref, plate, ring, carrier, wrapped, period_px, cands, beyond=beyond)
    except AmbiguousPlateStep as exc:
        if plate_cycles is None or len({np.sign(wrapped + TWO_PI * n) for n in cands}) > 1:
            raise  # its hint (--projector-side, --plate-cycles) is what is missing
        steps = " and ".join(f"{wrapped + TWO_PI * n:+.2f}" for n in cands)
        raise AmbiguousPlateStep(
            f"plate step ambiguous: the stated --plate-cycles {plate_cycles} fits both {steps} rad (the step lies "
            "within 0.06 rad of half a cycle past whole cycles, where the count rounds either way) and the plate "
            "image does not tell them apart; calibrate with a plate of another thickness", exc.candidates) from None
    if stated:
        # the stated side or count left several steps and the image chose among them: the image is
        # asked among all as well (QA: --plate-cycles 2 for a 6.11 rad plate in full view was taken as
        # 12.39 rad, recorded as decided "from the shadow", no note)
        return (wrapped + TWO_PI * n, "given", width) + image_says(n)
    return wrapped + TWO_PI * n, "shadow", width, float("nan"), True


def _image_cycles(img: np.ndarray, ref: np.ndarray, plate: np.ndarray, ring: np.ndarray, carrier: Carrier,
                  wrapped: float, period_px: float, cands: list[int], *,
                  beyond=None) -> tuple[int, float]:
    """The whole cycles ``n`` (of ``cands``, step ``wrapped + 2 pi n``) that the plate image's edges
    single out, and the width of the shadow it casts (px); AmbiguousPlateStep if they do not.

    ``beyond(n)`` (optional) admits steps outside ``cands``: where the best step's neighbour (a cycle
    more or less) is not among those scored, it is added and all are scored again, so that the best
    is always weighed against both its neighbours. A fine grid under a steep projector steps a plate
    by more than ``MAX_PLATE_CYCLES`` (2.6 px, tan 0.7, 10 mm: 21.15 rad, 3.4 cycles); offered at most
    3 cycles, the image chose the nearest one, 14.86 rad, every thickness 1.42x (QA).
    """
    ux, uy = np.cos(carrier.direction_rad), np.sin(carrier.direction_rad)
    cands = sorted(cands)
    shifts = {n: (wrapped + TWO_PI * n) * period_px / TWO_PI for n in cands}

    def describe(n, width):
        d = wrapped + TWO_PI * n
        sgn = np.sign(d)
        return f"{d:+.2f} rad (shadow {width:.1f} px on the {side_name((sgn * ux, sgn * uy))} side)"

    def hint(a, b):
        if np.sign(wrapped + TWO_PI * a) != np.sign(wrapped + TWO_PI * b):
            return "give --projector-side=SIDE (the image side the projector shines from, opposite the plate's shadow)"
        return f"give --plate-cycles N (the step's whole fringe periods, rounded: {COUNT_HINT})"

    def view_needed(a, b):
        """px in view past the (near, far) edge where the shadows of steps a and b differ: the narrower
        one's width (0 where one casts none there) and half a period more (at most the wider's)."""
        need = [0.0, 0.0]
        for side, sgn in ((0, -1.0), (1, 1.0)):
            lo, hi = sorted(abs(shifts[n]) if np.sign(shifts[n]) == sgn else 0.0 for n in (a, b))
            need[side] = lo + min(hi - lo, 0.5 * period_px)
        return need

    # Scored on the rays that show where the two best steps differ, past the edges the best one
    # fits: a shadow beyond the image border costs no candidate anything (a plate cut there on its
    # shadow side took 0.31 rad for 6.6, QA). Rays are only dropped, so the loop ends.
    img64, ref64 = np.asarray(img, dtype=np.float64), np.asarray(ref, dtype=np.float64)
    a_ref = analytic_signal(np.asarray(ref, dtype=np.float32), carrier, taper=PLATE_TAPER)
    drop = frozenset()
    while True:
        scores, floor, rays = _cycle_scores(img64, ref64, plate, ring, carrier, shifts, period_px, drop_rows=drop,
                                            a_ref=a_ref)
        if len(scores) < 2:
            # every step the wrapped one allows, not the two that led: the true one may be neither (QA:
            # -18.66 or -12.38 rad offered for a true -6.10, and the count given as asked was obeyed)
            every_step = sorted((wrapped + TWO_PI * n for n in cands), key=abs)
            side = "" if len({np.sign(v) for v in every_step}) == 1 else \
                "--projector-side=SIDE (the image side the projector shines from) and "
            raise AmbiguousPlateStep(
                "plate step ambiguous: its edges and shadow are not in view (the plate is too small, or too close "
                "to the image border on its shadow side) to decide its whole cycles among "
                + ", ".join(f"{v:+.2f}" for v in every_step) + f" rad; give {side}--plate-cycles N ({COUNT_HINT})",
                [(v, float("nan")) for v in every_step])
        ranked = sorted(scores, key=lambda n: scores[n][0])
        need = view_needed(ranked[0], ranked[1])
        rows, frame = rays
        ends = np.column_stack([scores[ranked[0]][3] - 2 - need[0], scores[ranked[0]][4] + 2 + need[1]])
        seen = _in_view(ends, rows, frame, img64.shape).all(axis=1)
        if not seen.all():
            drop = drop | {int(r) for r in np.rint(rows[~seen])}
            continue
        more = [] if beyond is None else [m for m in (ranked[0] - 1, ranked[0] + 1) if m not in shifts
                                          and abs(wrapped + TWO_PI * m) > 0.15 and beyond(m)]
        if not more:
            break
        widest = max(abs(wrapped + TWO_PI * m) for m in more) * period_px / TWO_PI
        if widest > max(img64.shape):  # a shadow wider than the image: nothing left to see it by
            raise AmbiguousPlateStep(
                f"plate step ambiguous: the widest step considered, {describe(ranked[0], abs(shifts[ranked[0]]))}, "
                "explains the plate image best; " + hint(ranked[0], ranked[1]),
                [(wrapped + TWO_PI * n, scores[n][0] / max(scores[ranked[0]][0], 1e-12)) for n in ranked])
        # the best step's neighbour was not scored: all again, with it (rays dropped afresh)
        cands = sorted(cands + more)
        shifts = {n: (wrapped + TWO_PI * n) * period_px / TWO_PI for n in cands}
        drop = frozenset()
    a, b = ranked[0], ranked[1]
    s1, s2 = scores[a][0], scores[b][0]
    lead = (s2 - s1) / max(s1, 1e-12)
    misfit = s1 / max(floor, 1e-12)
    cand_list = [(wrapped + TWO_PI * n, scores[n][0] / max(s1, 1e-12)) for n in ranked]
    wa, wb = abs(shifts[a]), abs(shifts[b])
    if (np.sign(shifts[a]) != np.sign(shifts[b]) and max(wa, wb) < CYCLES_MIN_SHADOW_PX
            and max(abs(wa - period_px / 2), abs(wb - period_px / 2)) < 0.25 * period_px):
        # a step near pi and a fine grid: two shadows of a few pixels, each about as wide as a dark line,
        # on either side; which one is real rests on how the edges blur, which the model only approximates
        raise AmbiguousPlateStep(
            f"plate step ambiguous: {describe(a, wa)} or {describe(b, wb)}, shadows too narrow to tell apart "
            "at this fringe period; " + hint(a, b), cand_list)
    if lead < CYCLES_MIN_EVIDENCE:
        raise AmbiguousPlateStep(
            f"plate step ambiguous: {describe(a, scores[a][2])} and {describe(b, scores[b][2])} explain the plate "
            f"image about equally (lead {100 * lead:.0f} %); " + hint(a, b), cand_list)
    if misfit > CYCLES_MAX_MISFIT:
        raise AmbiguousPlateStep(
            f"plate step ambiguous: no step explains the plate's edges well (best {describe(a, scores[a][2])}, misfit "
            f"{misfit:.0f}x the noise; blurred or bevelled edge?); " + hint(a, b), cand_list)
    return a, float(scores[a][2])


def correlation_area_px(carrier: Carrier, *, radius_fraction: float = 0.5, taper: float = PLATE_TAPER) -> float:
    """Area (px^2) per independent sample of a band-passed image's noise.

    The mean of band-passed white noise over an area ``A`` much larger than the point-spread
    function has the variance of ``A / a`` independent pixels, with ``a = W(k0)^2 / integral
    W(f)^2 d^2f`` the window's equivalent noise area (the inverse of its noise bandwidth): pixels
    closer than the band-pass's point-spread function share their noise. For the Hann window of
    radius ``r`` (cycles/px) ``a = 1 / (0.542 r^2)``: 738 px^2 at a 10 px period, where counting
    one sample per (2 periods)^2 made the plate's phase look 1.4x more certain than it is.

    Parameters
    ----------
    carrier : Carrier
    radius_fraction, taper : float
        The window (:func:`moire.fringe.band_window`).
    """
    from moire.fringe import band_radius, band_window

    r = band_radius(carrier, radius_fraction)
    n = 257
    f = np.linspace(-r, r, n)
    df = f[1] - f[0]
    w = band_window(carrier.kx + f[None, :], carrier.ky + f[:, None], carrier, radius_fraction=radius_fraction,
                    taper=taper).astype(np.float64)
    return float(1.0 / (np.sum(w * w) * df * df))


def measure_plate(reference: np.ndarray, plate_image: np.ndarray, thickness_m: float, carrier: Carrier, *,
                  roi: tuple[int, int, int, int] | None = None, min_modulation: float = 0.5,
                  a_ref: np.ndarray | None = None, projector_side: str | None = None,
                  plate_cycles: int | None = None) -> PlateMeasurement:
    """Phase shift of one plate of known thickness (see module doc).

    Parameters
    ----------
    reference, plate_image : ndarray (ny, nx)
    thickness_m : float
    carrier : Carrier
    roi : (x0, y0, x1, y1), optional
        The plate's pixels (x1, y1 excluded); else found automatically.
    min_modulation : float
        Trusted pixels have ``|A| / |A_ref|`` above this.
    projector_side : {"+x", "-x", "+y", "-y"}, optional
        Image side the projector shines from (the plate's shadow lies on the other side): fixes
        the sign of the step when the image cannot.
    plate_cycles : int, optional
        The step's whole number of cycles, ``round(|step| / 2 pi)``: fixes its size.

    Raises
    ------
    AmbiguousPlateStep
        (an InputError) The image does not decide the step's whole cycles; the message says what to give.
    """
    if not 0 < thickness_m < math.inf:
        raise InputError(f"plate thickness must be finite and positive, got {thickness_m} m")
    ref = np.asarray(reference, dtype=np.float32)
    img = np.asarray(plate_image, dtype=np.float32)
    if img.shape != ref.shape:
        raise InputError(f"plate image {img.shape} and reference {ref.shape} differ in size")
    if a_ref is None:
        a_ref = analytic_signal(ref, carrier, taper=PLATE_TAPER)
    a = analytic_signal(img, carrier, taper=PLATE_TAPER)
    w = phase_difference(a, a_ref).astype(np.float64)
    trusted = modulation(a) >= min_modulation * np.maximum(modulation(a_ref), 1e-12)
    # the band-pass spreads the edge's step over ~2 periods (1 / window radius)
    margin = max(1, int(np.ceil(2 * carrier.period_px)))
    ny, nx = w.shape
    if roi is not None:
        x0, y0, x1, y1 = (int(v) for v in roi)
        if not (0 <= x0 < x1 <= nx and 0 <= y0 < y1 <= ny):
            raise InputError(f"plate ROI {roi} lies outside the {nx}x{ny} image")
        box = np.zeros(w.shape, dtype=bool)
        box[y0:y1, x0:x1] = True
        plate = ndimage.binary_erosion(box, iterations=margin) & trusted
        if plate.sum() < 16:
            raise InputError(f"plate ROI {roi} holds too few usable pixels after a {margin}-px edge margin")
    else:
        try:
            plate = find_plate(w, trusted, carrier.period_px)
        except InputError:
            # a step within a fraction of a radian of whole cycles is invisible in the wrapped phase;
            # the plate still shows in the image's intensity (its own reflectance)
            plate = _plate_from_intensity(img, ref, trusted, carrier)
        _refuse_a_second_plate(img, ref, trusted, carrier, plate, w)
    # the plane's level: all the bare plane, away from the plate's edge (its step rings out to a few
    # periods) - a narrow ring next to the plate would take in that ringing
    near = ndimage.binary_dilation(plate, iterations=int(np.ceil(2.5 * margin)))
    ring = trusted & ~near & (np.abs(w) < 0.5)
    if ring.sum() < 16:
        raise InputError("no flat plane found around the plate")
    zp = np.exp(1j * w[plate]).mean()
    zr = np.exp(1j * w[ring]).mean()
    wrapped_step = float(np.angle(zp * np.conj(zr)))
    # noise of the mean: the band-pass makes neighbouring pixels share their noise; one independent
    # sample per equivalent noise area of the window (not per pixel)
    area = correlation_area_px(carrier, taper=PLATE_TAPER)
    n_eff_p = max(1.0, plate.sum() / area)
    n_eff_r = max(1.0, ring.sum() / area)
    dev_p = np.angle(np.exp(1j * w[plate]) * np.conj(zp))
    dev_r = np.angle(np.exp(1j * w[ring]) * np.conj(zr))
    _check_flat(plate, dev_p, ring, dev_r, wrapped_step, carrier.period_px)
    # plus a systematic part: the edge's ringing shows as a difference between the plate's centre
    # and its rim; half of it (beyond its noise), in quadrature
    centre = ndimage.binary_erosion(plate, iterations=max(1, margin // 2))
    rim = plate & ~centre
    sys_part = 0.0
    if centre.sum() >= 16 and rim.sum() >= 16:
        diff = float(np.angle(np.exp(1j * w[centre]).mean() * np.conj(np.exp(1j * w[rim]).mean())))
        # the difference of two noisy means is not zero without any ringing: its noise (the same
        # correlation area) taken out in quadrature, or the noise would be counted twice
        var_diff = dev_p.var() * area * (1.0 / centre.sum() + 1.0 / rim.sum())
        sys_part = 0.5 * float(np.sqrt(max(diff * diff - var_diff, 0.0)))
    std = float(np.sqrt(dev_p.var() / n_eff_p + dev_r.var() / n_eff_r + sys_part**2))
    freq = float(np.median(local_frequency(a_ref, carrier)[plate]))
    # the shadow's width is the rays' lateral shift: a phase of 2 pi is one local period
    period_local = 1.0 / freq if freq > 0 else carrier.period_px
    try:
        step, cycles_from, width, image_step, checked = _choose_cycles(
            img, ref, plate, ring, carrier, wrapped_step, period_local, projector_side=projector_side,
            plate_cycles=plate_cycles)
    except AmbiguousPlateStep as exc:
        # all but the whole cycles, for calibrate_plate to settle them from other plates
        exc.measurement = PlateMeasurement(thickness_m=float(thickness_m), phase_rad=float(wrapped_step),
                                           phase_std_rad=std, box=_box_of(plate), n_pixels=int(plate.sum()),
                                           cycles_from="undecided", shadow_width_px=float("nan"),
                                           frequency_cycles_per_px=freq)
        raise
    return PlateMeasurement(thickness_m=float(thickness_m), phase_rad=float(step), phase_std_rad=std,
                            box=_box_of(plate), n_pixels=int(plate.sum()), cycles_from=cycles_from,
                            shadow_width_px=float(width), frequency_cycles_per_px=freq,
                            image_phase_rad=float(image_step), image_checked=bool(checked))


#: Largest phase spread over a plate's top (rad RMS, a plane fit removed) ...
PLATE_MAX_SPREAD_RAD = 0.03
#: ... unless it is within this factor of the bare plane's around it (as noisy as the recording);
#: above 5/3 of that spread, within 3x the plane's
PLATE_SPREAD_OVER_PLANE = 5.0
#: Largest change of the phase across a plate's top, rad (0.05 in QA's recordings; a wedge: 4.1)
PLATE_MAX_TILT_RAD = 1.0


def _check_flat(plate: np.ndarray, dev_p: np.ndarray, ring: np.ndarray, dev_r: np.ndarray, step: float,
                period_px: float) -> None:
    """Refuse a 'plate' whose top is not flat: a plate parallel to the plane shifts the phase evenly
    (a tilt or the crossed axes' frequency drift only linearly), so its spread, a plane fit removed,
    is the noise's: 0.001-0.019 rad in QA's and the tests' recordings, away from the plate's rim
    (a plate found by its brightness may reach into its edge's ringing: 0.03 there), and the tilt
    at most 0.05 rad across it. A frame showing a cap given as the plate spread 0.04-0.27 rad and
    gave thicknesses 2.4x too large, a dome 0.066 rad (2x), a wedge tilted by 4.1 rad (0.53x) (QA);
    a dome as flat as the noise (3 mm over 200 px: 0.031 rad against the plane's 0.031) is not
    caught.
    """
    def spread(mask, dev, inner=None):
        """RMS about a plane fit (over ``inner`` if given), and the fit's range over the mask."""
        ys, xs = np.nonzero(mask)
        A = np.column_stack([np.ones(xs.size), xs, ys]).astype(np.float64)
        fit = A @ np.linalg.lstsq(A, dev, rcond=None)[0]
        r = dev - fit
        return float(np.std(r if inner is None else r[inner[mask]])), float(np.ptp(fit))

    centre = ndimage.binary_erosion(plate, iterations=max(1, int(np.ceil(period_px))))
    sp, tilt = spread(plate, dev_p, centre if centre.sum() >= max(50, period_px**2) else None)
    sr, _ = spread(ring, dev_r)
    if tilt > PLATE_MAX_TILT_RAD:
        raise InputError(f"the plate image's plate is tilted: its phase changes by {tilt:.1f} rad across its top "
                         f"(a plate lying flat on the plane: under {PLATE_MAX_TILT_RAD:g}); is it an image of a plate?")
    if sp > min(max(PLATE_MAX_SPREAD_RAD, PLATE_SPREAD_OVER_PLANE * sr), max(5 / 3 * PLATE_MAX_SPREAD_RAD, 3 * sr)):
        raise InputError(f"the plate image's plate is not flat: its phase varies by {sp:.2f} rad RMS over its top "
                         f"(step {step:+.2f} rad) against {sr:.3f} on the plane around it; is it an image of a plate "
                         "(and does --plate-roi hold the plate alone)?")


def _settle_by_other_plates(meas: list, carrier: Carrier) -> list[PlateMeasurement]:
    """Decide plates whose image left the step's whole cycles open from the factor of those it did not.

    The factors of plates of different thickness agree within the crossed-axes curvature (a few %,
    module doc), while candidate steps of one plate differ by 2 pi, i.e. by ``2 pi / step`` (> 60 %
    for steps below 10 rad) of the factor: the one candidate within 15 % of the others' mean factor,
    with all others beyond 40 %, is taken; else the plate's own refusal stands.
    """
    done = [m for m in meas if isinstance(m, PlateMeasurement)]
    out = []
    for m in meas:
        if isinstance(m, PlateMeasurement):
            out.append(m)
            continue
        if not done or m.measurement is None:
            raise m

        def factor(phase, p):  # rad per m, normalised to the carrier's frequency as calibrate_plate does
            f = p.frequency_cycles_per_px
            return phase * (carrier.frequency / f if f > 0 else 1.0) / p.thickness_m

        k_ref = float(np.mean([factor(d.phase_rad, d) for d in done]))
        fits = [(ph, abs(factor(ph, m.measurement) / k_ref - 1)) for ph, _ in m.candidates]
        close = [ph for ph, e in fits if e < 0.15]
        far = [ph for ph, e in fits if e >= 0.4]
        if len(close) != 1 or len(close) + len(far) != len(fits):
            raise m
        out.append(replace(m.measurement, phase_rad=float(close[0]), cycles_from="plates"))
    return out


def calibrate_plate(reference: np.ndarray, plates: Sequence[tuple[np.ndarray, float]], *,
                    carrier: Carrier | None = None, rois: Sequence[tuple[int, int, int, int] | None] | None = None,
                    min_modulation: float = 0.5, projector_side: str | None = None,
                    plate_cycles: Sequence[int | None] | None = None) -> PlateCalibration:
    """Calibrate the phase-to-thickness relation from plates of known thickness.

    Parameters
    ----------
    reference : ndarray (ny, nx)
        The flat plane.
    plates : sequence of (image, thickness_m)
        One plate: linear factor. Two or more thicknesses: the crossed-axes
        relation (module doc).
    carrier : Carrier, optional
        Detected from the reference if not given.
    rois : sequence of (x0, y0, x1, y1) or None, optional
        The plate's pixels in each image (None: found automatically).
    projector_side : {"+x", "-x", "+y", "-y"}, optional
        Image side the projector shines from (all plates); see :func:`measure_plate`.
    plate_cycles : sequence of int or None, optional
        Each plate's whole cycles, ``round(|step| / 2 pi)`` (None: from the image).
        A plate whose image cannot decide them takes the count that agrees with the factor
        of the plates that could, if exactly one does.

    Returns
    -------
    PlateCalibration
    """
    if len(plates) == 0:
        raise InputError("no plate image given")
    carrier = carrier or detect_carrier(reference)
    a_ref = analytic_signal(np.asarray(reference, dtype=np.float32), carrier, taper=PLATE_TAPER)
    rois = list(rois) if rois is not None else [None] * len(plates)
    if len(rois) != len(plates):
        raise InputError("give one plate ROI per plate image")
    cycles = list(plate_cycles) if plate_cycles is not None else [None] * len(plates)
    if len(cycles) != len(plates):
        raise InputError("give one plate cycle count per plate image")
    meas_list: list = []
    for (img, th), roi, nc in zip(plates, rois, cycles):
        try:
            meas_list.append(measure_plate(reference, img, th, carrier, roi=roi, min_modulation=min_modulation,
                                           a_ref=a_ref, projector_side=projector_side, plate_cycles=nc))
        except AmbiguousPlateStep as exc:
            meas_list.append(exc)
    return _calibration_from(tuple(_settle_by_other_plates(meas_list, carrier)), carrier)


def _calibration_from(meas: tuple[PlateMeasurement, ...], carrier: Carrier) -> PlateCalibration:
    """The relation fitted to plate measurements whose whole cycles are decided."""
    h = np.array([m.thickness_m for m in meas])
    # phases normalised to the carrier's frequency: a plate under a denser part of a non-uniform
    # (crossed-axes) grid shows a proportionally larger phase for the same thickness
    norm = np.array([carrier.frequency / m.frequency_cycles_per_px if m.frequency_cycles_per_px > 0 else 1.0
                     for m in meas])
    d = np.array([m.phase_rad for m in meas]) * norm
    s = np.array([max(m.phase_std_rad, 1e-9) for m in meas]) * norm
    if np.any(np.abs(d) < 1e-6):
        raise InputError("no plate found: the plate causes no phase shift")
    steps = ", ".join(f"{m.phase_rad:+.2f} rad at {m.thickness_m * 1e3:g} mm" for m in meas)
    wrong = "a plate's thickness, --plate-cycles or --projector-side is wrong"
    if len(meas) > 1 and np.unique(np.sign(d)).size > 1:
        # a thicker plane shifts the fringes one way, whatever the thickness
        raise InputError(f"plate calibration inconsistent: the plates' steps have opposite signs ({steps}): {wrong}")
    if np.unique(np.round(h, 9)).size >= 2:
        # dphi_i = k h_i + c h_i dphi_i, weighted least squares
        A = np.stack([h, h * d], axis=1) / s[:, None]
        coef, *_ = np.linalg.lstsq(A, d / s, rcond=None)
        k, c = float(coef[0]), float(coef[1])
        cov = np.linalg.pinv(A.T @ A)
        k_std = float(np.sqrt(max(cov[0, 0], 0.0)))
        if abs(c) * h.max() > MAX_CURVATURE:
            # c = 1 / L, L the pupils' height (module doc): a step off by a whole cycle bends the fit
            # into pupils a few plate thicknesses above the plane, or below it
            where = f"{100 / c:.3g} cm above" if c > 0 else f"{-100 / c:.3g} cm below"
            raise InputError(f"plate calibration inconsistent: the plates' steps ({steps}) fit only with the "
                             f"camera and projector {where} the plane (1/c of the crossed-axes relation; a "
                             f"set-up has them {1 / MAX_CURVATURE:g}+ plate thicknesses up): {wrong}")
    else:
        # one thickness (possibly repeated): k = mean(dphi / h)
        ratios = d / h
        w = (h / s) ** 2
        k = float(np.sum(w * ratios) / np.sum(w))
        k_std = float(1.0 / np.sqrt(np.sum(w)))
        c = 0.0
    cal = PlateCalibration(phase_per_m=k, phase_per_m_std=k_std, curvature_per_m=c, plates=meas, carrier=carrier,
                           frequency_normalised=True)
    # every plate within MAX_PLATE_MISFIT of the relation fitted to all (a whole cycle off is 2 pi /
    # step: 60 % and more for steps below 10 rad; the grid's curvature is what c takes up)
    misfit = np.abs(cal.thickness(d).astype(np.float64) / h - 1.0)
    if len(meas) > 1 and not np.all(misfit <= MAX_PLATE_MISFIT):
        i = int(np.argmax(np.where(np.isfinite(misfit), misfit, np.inf)))
        raise InputError(f"plate calibration inconsistent: the plate of {h[i] * 1e3:g} mm is "
                         f"{100 * misfit[i]:.0f} % off the relation fitted to all the plates ({steps}): {wrong}")
    return cal


@dataclass(frozen=True)
class SignPendingCalibration:
    """A plate calibration whose plate image left only the sign of its step open: the movie decides.

    The two candidates are the plate's step taken positive and negative (each with its most
    likely whole cycles). A granular mass is thicker than the bare plane, so the sign of its
    phase in the first frame that shows one is the sign of the factor: the pipeline calls
    :meth:`oriented` with that frame (as it does for a geometric calibration) and goes on with
    the chosen :class:`PlateCalibration`, whose plates say ``cycles_from = "movie"``. Frames
    before that carry no mass (their phase stays within 0.3 rad) and are converted with the
    positive candidate.

    Attributes
    ----------
    positive, negative : PlateCalibration
    reason : str
        Why the plate image could not decide (the refusal's one line).
    """

    positive: PlateCalibration
    negative: PlateCalibration
    reason: str
    kind: str = "plate"

    def thickness(self, dphi: np.ndarray, carrier: Carrier | None = None) -> np.ndarray:
        return self.positive.thickness(dphi, carrier)

    def oriented(self, dphi: np.ndarray, carrier: Carrier | None = None) -> PlateCalibration:
        """The candidate whose factor has the sign of the mass's phase in ``dphi`` (rad)."""
        from moire.geometry import mass_phase_sign

        return self.positive if mass_phase_sign(dphi, "plate calibration") > 0 else self.negative

    def to_dict(self) -> dict:
        return {"kind": self.kind, "sign": "pending: from the first frame with a mass", "reason": self.reason,
                "candidates": [self.positive.to_dict(), self.negative.to_dict()]}


def pending_sign_calibration(refusal: AmbiguousPlateStep, carrier: Carrier) -> SignPendingCalibration:
    """Turn a single plate's refusal between steps of opposite signs into a :class:`SignPendingCalibration`.

    Raises
    ------
    AmbiguousPlateStep
        ``refusal`` itself when its candidates do not differ in sign (whole cycles of one sign:
        only ``plate_cycles`` can tell them), were not scored against the image (its edges not in
        view) or it holds no measurement.
    """
    m = refusal.measurement
    top = [phase for phase, _ in refusal.candidates[:2]]  # best first
    scored = all(np.isfinite(sse) for _, sse in refusal.candidates[:2])
    if m is None or len(top) < 2 or top[0] * top[1] >= 0 or not scored:
        # unscored candidates (the plate's edges not in view) are the smallest steps, not contenders:
        # the true step may have more whole cycles than either (a 60 px plate at 10 px periods,
        # 11.0 rad, was offered as +4.72 or -1.56 rad, and the movie's sign took 4.72)
        raise refusal
    pos, neg = (_calibration_from((replace(m, phase_rad=float(ph), cycles_from="movie"),), carrier)
                for ph in sorted(top, reverse=True))
    return SignPendingCalibration(positive=pos, negative=neg, reason=str(refusal))
