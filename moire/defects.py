"""Saturated and dead pixels: specular glints, hot or stuck pixels, detected per frame.

A glint (light reflected straight into the lens by a grain or a wet patch)
clips the sensor: the fringes are lost there, and the band-pass filter of the
fringe analysis spreads the step around it over about one fringe period. A
stuck or hot pixel does the same on a smaller scale. Rather than let them
pollute the phase around them, these pixels are found in every frame and
marked invalid together with a margin of about one fringe period; the
pipeline removes them from ``valid``. :class:`DefectDetector` bundles it for
a recording (the reference's own defects included).

Detection:

* saturated: code value at or near the sensor's full scale
  (``FrameSource.full_scale``: 255, 4095, 65535, ...). Where the reference's
  own crests come near the full scale, only regions at least half a fringe
  period wide count (narrower ones are crests clipped by a slightly
  overexposed camera, harmless to the phase);
* isolated outliers: specks up to 3 x 3 px brighter (or darker) than every
  pixel of the ring around them by a sizeable fraction of the full scale.

A recording overexposed so much that the crests are clipped over half a
period or more would be masked almost entirely, rightly (its phase is
damaged): the cure is the exposure, or ``saturation_level=None`` to switch
saturation detection off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["DefectParams", "DefectDetector", "saturated_pixels", "outlier_pixels", "grow_mask", "defect_mask",
           "crest_zone", "defect_summary"]


@dataclass(frozen=True)
class DefectParams:
    """Thresholds of defect detection.

    Parameters
    ----------
    saturation_level : float or None
        A pixel is saturated at or above this fraction of the full-scale code
        (default 0.995: the top code of 8-bit data, the top 0.5 % of 12/16-bit
        data). None: no saturation detection.
    outlier_fraction : float or None
        A speck up to 3 x 3 px brighter or darker than every pixel around it
        by this fraction of the full scale is an outlier
        (:func:`outlier_pixels`). None: no outlier detection.
    margin_periods : float
        Margin around each defect, in fringe periods (about one: the reach
        of the band-pass filter).
    min_glint_periods : float
        Saturated regions narrower than this many fringe periods are taken
        for clipped fringe crests and left alone (see
        :func:`saturated_pixels`); smaller glints are still caught as
        outliers when they stand out from their neighbourhood.
    """

    saturation_level: float | None = 0.995
    outlier_fraction: float | None = 0.15
    margin_periods: float = 1.0
    min_glint_periods: float = 0.5


def saturated_pixels(frame: np.ndarray, full_scale: float, level: float = 0.995,
                     min_width_px: float | None = None) -> np.ndarray:
    """Pixels at or near the top code value.

    Parameters
    ----------
    frame : ndarray [y, x]
        Raw code values.
    full_scale : float
        The sensor's largest code.
    level : float
        Fraction of ``full_scale`` from which a pixel counts as saturated.
    min_width_px : float, optional
        Keep only saturated regions at least this wide in every direction (a
        morphological opening by a disc of this diameter). With half a fringe
        period, the thin stripes of fringe crests clipped by a slightly
        overexposed camera are dropped - clipping a crest symmetrically
        leaves the phase of the fundamental nearly unchanged - while glints,
        and crests clipped over half a period or more, stay. (An opening by a
        segment across the lines was tried: at oblique lines its digital
        footprint fits inside clipped crests.)

    Returns
    -------
    ndarray of bool [y, x]
    """
    m = np.asarray(frame) >= level * float(full_scale)
    if min_width_px is not None and min_width_px > 1 and m.any():
        import cv2

        d = max(int(round(min_width_px)), 2)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))
        m = cv2.morphologyEx(m.view(np.uint8), cv2.MORPH_OPEN, kernel).astype(bool)
    return m


def outlier_pixels(frame: np.ndarray, full_scale: float, fraction: float = 0.15, reach_px: int = 2
                   ) -> np.ndarray:
    """Isolated bright or dark specks: stuck, hot or dead pixels, dust specks, tiny glints.

    A speck (up to ``2 reach_px - 1`` pixels wide) is an outlier when it is
    brighter than *every* pixel of the square ring at distance ``reach_px``
    around it by more than ``fraction`` of the full scale, or darker than
    every one of them by as much. Requiring every ring pixel is what makes
    the test safe on fringe images whatever the lines' direction and however
    strongly a thick mass bends them: the ring always crosses the fringe
    line through the pixel, where the image has about the pixel's own value.
    (A speck of a few pixels lying across a bright and a dark line escapes
    this test, and the saturation test too if it is narrower than half a
    period: a known limit.)

    Parameters
    ----------
    frame : ndarray [y, x]
        Raw code values.
    full_scale : float
        The sensor's largest code.
    fraction : float
        Threshold as a fraction of ``full_scale``. Texture and sensor noise
        stay well below 0.15; a dead pixel on a bright line, or a hot one on
        a dark line, exceeds it.
    reach_px : int
        Distance of the ring (2: specks up to 3 x 3 pixels). Keep it below
        half a fringe period: farther rings reach the neighbouring bright
        line.

    Returns
    -------
    ndarray of bool [y, x]
    """
    import cv2

    f = np.ascontiguousarray(frame, dtype=np.float32)
    k = 2 * reach_px + 1
    ring = np.ones((k, k), np.uint8)
    ring[1:-1, 1:-1] = 0
    # ring maximum / minimum: grey dilation / erosion with the ring as footprint
    hi = cv2.dilate(f, ring, borderType=cv2.BORDER_REFLECT)
    lo = cv2.erode(f, ring, borderType=cv2.BORDER_REFLECT)
    thr = fraction * float(full_scale)
    return (f - hi > thr) | (lo - f > thr)


def grow_mask(mask: np.ndarray, radius_px: float) -> np.ndarray:
    """Dilate a boolean mask by a disc of the given radius (pixels), OpenCV morphology."""
    import cv2

    m = np.asarray(mask, dtype=bool)
    r = int(math.ceil(radius_px))
    if r <= 0 or not m.any():
        return m.copy()
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.dilate(m.view(np.uint8), kernel).astype(bool)


def defect_mask(frame: np.ndarray, full_scale: float, period_px: float | None = None,
                params: DefectParams = DefectParams(), crest_zone: np.ndarray | None = None) -> np.ndarray:
    """Pixels to mark invalid in one frame: defects grown by a margin of about a fringe period.

    Parameters
    ----------
    frame : ndarray [y, x]
        Raw code values (as from :class:`moire.frames.FrameSource`).
    full_scale : float
        The sensor's largest code (``FrameSource.full_scale``).
    period_px : float, optional
        Fringe period (pixels, ``Carrier.period_px``); the margin is
        ``params.margin_periods`` of it. None: no margin.
    params : DefectParams
    crest_zone : ndarray of bool [y, x], optional
        Where the reference's own crests come near the full scale
        (:func:`crest_zone`): only there are thin saturated regions taken
        for clipped crests; elsewhere every saturated pixel is a defect.
        None: everywhere.

    Returns
    -------
    ndarray of bool [y, x]
        True where the phase must not be trusted; the pipeline sets
        ``valid = 0`` there.
    """
    f = np.asarray(frame)
    m = np.zeros(f.shape, dtype=bool)
    if params.saturation_level is not None:
        width = params.min_glint_periods * float(period_px) if period_px is not None else None
        sat = saturated_pixels(f, full_scale, params.saturation_level, width)
        if crest_zone is not None and width is not None:
            # outside the zone where crests clip anyway, any saturation is a glint
            sat |= saturated_pixels(f, full_scale, params.saturation_level) & ~crest_zone
        m |= sat
    if params.outlier_fraction is not None:
        m |= outlier_pixels(f, full_scale, params.outlier_fraction)
    if period_px is not None and params.margin_periods > 0:
        m = grow_mask(m, params.margin_periods * float(period_px))
    return m


def crest_zone(reference: np.ndarray, full_scale: float, period_px: float, params: DefectParams = DefectParams(),
               crest_fraction: float = 0.9) -> np.ndarray:
    """Where the fringes' crests of the flat reference come near the full scale.

    There a frame's crests may clip without any glint (the mass's grains can
    reflect a little more than the plane); elsewhere a saturated pixel can
    only be a glint.

    Parameters
    ----------
    reference : ndarray [y, x]
        The reference image (code values).
    full_scale : float
    period_px : float
        Fringe period (the zone is grown by one period).
    params : DefectParams
    crest_fraction : float
        Crests above this fraction of the saturation level count.

    Returns
    -------
    ndarray of bool [y, x]
    """
    level = params.saturation_level if params.saturation_level is not None else 1.0
    bright = np.asarray(reference) >= crest_fraction * level * float(full_scale)
    return grow_mask(bright, float(period_px))


@dataclass(frozen=True)
class DefectDetector:
    """Per-frame defect masks of one recording: ``detector(frame) -> bool mask``.

    Built once from the reference (:meth:`from_reference`): the reference's
    own defects are added to every frame's (a glint or a dead pixel in the
    reference spoils the phase difference as much), and the reference's
    bright crests tell clipped crests from glints (:func:`crest_zone`).
    """

    full_scale: float
    period_px: float
    params: DefectParams
    reference_mask: np.ndarray
    zone: np.ndarray

    @classmethod
    def from_reference(cls, reference: np.ndarray, full_scale: float, period_px: float,
                       params: DefectParams = DefectParams()) -> "DefectDetector":
        """Detector for frames of the shape of ``reference`` (code values, same sensor)."""
        zone = crest_zone(reference, full_scale, period_px, params)
        ref_mask = defect_mask(reference, full_scale, period_px, params, zone)
        return cls(float(full_scale), float(period_px), params, ref_mask, zone)

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        """True where the phase of ``frame`` must not be trusted."""
        if np.shape(frame) != self.zone.shape:
            raise ValueError(f"frame of shape {np.shape(frame)} does not match the reference {self.zone.shape}")
        return defect_mask(frame, self.full_scale, self.period_px, self.params, self.zone) | self.reference_mask


def defect_summary(mask: np.ndarray) -> dict[str, float]:
    """Number of defect regions and the masked fraction of a frame (for logs and attributes)."""
    from scipy import ndimage

    m = np.asarray(mask, dtype=bool)
    _, n = ndimage.label(m)
    return {"regions": int(n), "masked_fraction": float(m.mean()) if m.size else 0.0}
