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
  (``FrameSource.full_scale``: 255, 4095, 65535, ...). Regions at least half a
  fringe period wide count, and narrower ones that stand alone (no pixel near
  the full scale around them: a small glint); narrower ones that continue
  along a bright line are crests clipped by a slightly overexposed camera or
  by grains brighter than the plane, harmless to the phase (QA qa11 F7: a
  mass 15-25 % brighter than the plane had its clipped crests taken for
  glints, all of it masked);
* isolated outliers: specks up to 3 x 3 px brighter (or darker) than every
  pixel of the ring around them by a sizeable fraction of the full scale, and
  by several times the local texture's spread (:func:`texture_spread`):
  grains resolved at the pixel scale (albedo spread 10-15 %) or a noisy
  sensor put single pixels that far above their neighbours, and the
  band-pass averages them as it averages the rest of the texture (QA qa11
  F1: a dozen such pixels, each masked with its fringe-period margin, blanked
  a whole deposit).

A recording overexposed so much that the crests are clipped over half a
period or more would be masked almost entirely, rightly (its phase is
damaged): the cure is the exposure, or ``saturation_level=None`` to switch
saturation detection off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["DefectParams", "DefectDetector", "saturated_pixels", "isolated_saturation", "outlier_pixels",
           "texture_spread", "grow_mask", "defect_mask", "crest_zone", "defect_summary"]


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
        :func:`saturated_pixels`) unless they stand alone
        (:func:`isolated_saturation`); smaller glints are also caught as
        outliers when they stand out from their neighbourhood.
    outlier_texture_sigmas : float
        An outlier must also stand out from the ring by this many times the
        local texture's spread (:func:`texture_spread`, noise included).
        Measured (QA qa11's renderer, 10 px, 14 frames each): grains of 15 %
        albedo spread put texture pixels up to 6.9 spreads above the ring,
        5 % up to 5.6, sensor noise of 4.5 % of the full scale 4.4; a hot
        pixel on a dark line of 15 % grains stands out by about 9, a dead
        pixel on a bright line only by about 5 (the ring reaches down the
        line's flanks) and is kept. The band-pass weighs a speck of e codes
        against the texture's own phase noise as (e / spread) sqrt(band
        area): 0.85 at 8 spreads and a 10 px period, so a speck kept is lost
        in the texture's own error (that dead pixel: about 0.03 rad). On a
        uniform surface at 1 % noise (spread about 2.6 codes of 255) the
        fraction of the full scale decides, as before.
    texture_window_periods : float
        Side of the window the texture's spread is averaged over, in fringe
        periods.
    """

    saturation_level: float | None = 0.995
    outlier_fraction: float | None = 0.15
    margin_periods: float = 1.0
    min_glint_periods: float = 0.5
    outlier_texture_sigmas: float = 8.0
    texture_window_periods: float = 2.0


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


def isolated_saturation(frame: np.ndarray, full_scale: float, level: float = 0.995, near_fraction: float = 0.9,
                        exclude: np.ndarray | None = None, min_roundness: float = 0.35, small_px: int = 3
                        ) -> np.ndarray:
    """Saturated regions that stand alone: no pixel near the full scale around them.

    A glint too small for the half-period opening of :func:`saturated_pixels`
    (4-5 px at a 10 px period) is a blob in a field that does not come near
    the full scale; a crest clipped over a thin stripe continues along its
    bright line at or near the full scale. A saturated region counts here
    when no pixel of the band 2 px beyond it (saturated ones included)
    reaches ``near_fraction * level`` of the full scale, it is more than
    ``small_px`` wide in some direction, and it is about
    round (a short stripe whose bright line fades at both ends, where a
    patch of bright grains clips a crest, is not).

    Parameters
    ----------
    frame : ndarray [y, x]
        Raw code values.
    full_scale : float
        The sensor's largest code.
    level : float
        Fraction of ``full_scale`` from which a pixel counts as saturated.
    near_fraction : float
        A pixel around the region at or above this fraction of the saturation
        level makes it part of a clipped crest (0.9, as :func:`crest_zone`).
    exclude : ndarray of bool [y, x], optional
        Saturated pixels already taken (e.g. the wide regions): not tested.
    min_roundness : float
        Smallest ratio of the region's principal second moments (1: round).
    small_px : int
        Regions that fit in a square of this side are left out: they are
        specks for :func:`outlier_pixels` (its ``2 reach_px - 1``).

    Returns
    -------
    ndarray of bool [y, x]
    """
    import cv2
    from scipy import ndimage

    f = np.asarray(frame)
    sat = f >= level * float(full_scale)
    cand = sat if exclude is None else sat & ~np.asarray(exclude, dtype=bool)
    if not cand.any():
        return np.zeros(f.shape, dtype=bool)
    lab, n = ndimage.label(cand, structure=np.ones((3, 3), dtype=bool))
    # each region's band: its 5 x 5 dilation less its own 3 x 3 one (the largest label wins where
    # two regions meet); other saturated pixels in it (the clipped crest going on) count
    labf = lab.astype(np.float32)
    lab5 = cv2.dilate(labf, np.ones((5, 5), np.uint8))
    lab3 = cv2.dilate(labf, np.ones((3, 3), np.uint8))
    band = np.where((lab5 > 0) & (lab3 != lab5), lab5, 0).astype(np.int64)
    idx = np.arange(1, n + 1)
    top = ndimage.maximum(np.asarray(f, dtype=np.float64), labels=band, index=idx)
    alone = np.asarray(top, dtype=np.float64) < near_fraction * level * float(full_scale)
    # and a blob, not a stripe: a short clipped crest whose bright line fades on both sides (a
    # patch of bright grains) is elongated along the line; a glint is about round (the smaller
    # principal second moment at least min_roundness of the larger; 2 x 4 px: 0.2, 3 x 4: 0.53)
    yy, xx = np.indices(f.shape, dtype=np.float64)
    cnt = np.bincount(lab.ravel(), minlength=n + 1)[1:].astype(np.float64)
    my, mx = (np.bincount(lab.ravel(), a.ravel(), n + 1)[1:] / cnt for a in (yy, xx))
    syy, sxx, sxy = (np.bincount(lab.ravel(), a.ravel(), n + 1)[1:] / cnt for a in (yy * yy, xx * xx, xx * yy))
    vy, vx, cxy = syy - my * my, sxx - mx * mx, sxy - mx * my
    half_tr, det = 0.5 * (vx + vy), vx * vy - cxy * cxy
    root = np.sqrt(np.maximum(half_tr * half_tr - det, 0.0))
    lmax, lmin = half_tr + root, half_tr - root
    round_ = (lmax <= 1e-9) | (lmin >= min_roundness * lmax)
    # regions that fit in 3 x 3 px are left to outlier_pixels, which weighs them against the local
    # texture (a bright grain on a bright line reaches the top code now and then: QA qa11 F1)
    big = np.array([max(sl[0].stop - sl[0].start, sl[1].stop - sl[1].start) > small_px
                    for sl in ndimage.find_objects(lab)], dtype=bool)
    return np.concatenate(([False], alone & round_ & big))[lab]


#: Integer shifts (dy, dx) of the second differences :func:`texture_spread` takes: the axes, the
#: diagonals and the four directions between them, at about 2 px (largest gap 18.4 deg).
_TEXTURE_SHIFTS = ((0, 2), (2, 0), (2, 2), (2, -2), (1, 2), (2, 1), (2, -1), (1, -2))


def texture_spread(frame: np.ndarray, window_px: int = 21, clip: float | None = None) -> np.ndarray:
    """Local spread of the image's pixel-scale texture and noise, with the fringes left out.

    The second difference ``f(p) - (f(p + s) + f(p - s)) / 2`` along a fringe
    line cancels the grid and keeps what varies from pixel to pixel (grains'
    albedo, sensor noise). It is taken along eight directions at about 2 px
    (beyond the correlation of a texture resolved at the pixel scale, as the
    ring of :func:`outlier_pixels` is), its absolute value averaged over a
    window, and the direction with the smallest mean kept: the one closest to
    the lines, which a mass bends locally. Scaled so that independent
    Gaussian pixels of standard deviation sigma give sigma.

    Parameters
    ----------
    frame : ndarray [y, x]
        Raw code values.
    window_px : int
        Side of the averaging window (pixels; about two fringe periods).
    clip : float, optional
        Absolute second differences are clipped at this (code values) before
        averaging, so that a speck does not raise its own neighbourhood's
        spread much; None: no clipping.

    Returns
    -------
    ndarray of float32 [y, x]
        Standard-deviation equivalent, in code values. Lines more than 18 deg
        from every direction of the set leave some of the grid in it (at a
        10 px period about 0.1 of the fringe amplitude, more at finer ones):
        a higher spread, i.e. a more cautious outlier test.
    """
    import cv2

    f = np.ascontiguousarray(frame, dtype=np.float32)
    w = max(3, int(window_px) | 1)
    best = None
    for dy, dx in _TEXTURE_SHIFTS:
        k = np.zeros((5, 5), np.float32)
        k[2, 2] = 1.0
        k[2 + dy, 2 + dx] = k[2 - dy, 2 - dx] = -0.5
        r = np.abs(cv2.filter2D(f, -1, k, borderType=cv2.BORDER_REFLECT))
        if clip is not None:
            np.minimum(r, np.float32(clip), out=r)
        m = cv2.blur(r, (w, w), borderType=cv2.BORDER_REFLECT)
        best = m if best is None else np.minimum(best, m, out=best)
    # mean |N(0, 1.5 sigma^2)| = sqrt(1.5) sigma sqrt(2 / pi)
    return best * np.float32(np.sqrt(np.pi / 2) / np.sqrt(1.5))


def outlier_pixels(frame: np.ndarray, full_scale: float, fraction: float = 0.15, reach_px: int = 2,
                   texture_sigmas: float | None = 8.0, window_px: int = 21) -> np.ndarray:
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
    period: a known limit.) The excess must also exceed ``texture_sigmas``
    times the local :func:`texture_spread`: on grains resolved at the pixel
    scale, or with a noisy sensor, some pixels of every frame stand that far
    above the ring by chance, and the band-pass averages them with the rest
    of the texture.

    Parameters
    ----------
    frame : ndarray [y, x]
        Raw code values.
    full_scale : float
        The sensor's largest code.
    fraction : float
        Threshold as a fraction of ``full_scale``. Sensor noise of a few
        codes stays well below 0.15; a dead pixel on a bright line, or a hot
        one on a dark line, exceeds it.
    reach_px : int
        Distance of the ring (2: specks up to 3 x 3 pixels). Keep it below
        half a fringe period: farther rings reach the neighbouring bright
        line.
    texture_sigmas : float or None
        Threshold in local texture spreads; None: the fraction alone (the
        test before QA qa11 F1).
    window_px : int
        Window of the texture's spread (pixels, about two fringe periods).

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
    thr = np.float32(fraction * float(full_scale))
    out = (f - hi > thr) | (lo - f > thr)
    if texture_sigmas is not None and out.any():
        spread = texture_spread(f, window_px, clip=float(thr))
        # the largest spread within the ring's reach: a speck at the rim of a textured mass is
        # judged against the mass's texture, not the bare plane's the window also takes in
        spread = cv2.dilate(spread, np.ones((k, k), np.uint8), borderType=cv2.BORDER_REFLECT)
        t = np.maximum(thr, np.float32(texture_sigmas) * spread)
        out &= (f - hi > t) | (lo - f > t)
    return out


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
        (:func:`crest_zone`). Kept for callers; no longer used: thin
        saturated regions are told from glints by their surroundings
        (:func:`isolated_saturation`) everywhere, since a mass brighter than
        the plane clips its crests outside the reference's zone.

    Returns
    -------
    ndarray of bool [y, x]
        True where the phase must not be trusted; the pipeline sets
        ``valid = 0`` there.
    """
    from moire.frames import fill_unmeasured

    # holes with no value (NaN: dead pixels of a corrected float image) are defects, isolated
    # ones filled from their neighbours (moire.frames.fill_unmeasured); the rest is judged with
    # them filled (a NaN would spread through the filters)
    f, unmeasured, _ = fill_unmeasured(frame)
    m = np.zeros(f.shape, dtype=bool) if unmeasured is None else unmeasured.copy()
    if params.saturation_level is not None:
        width = params.min_glint_periods * float(period_px) if period_px is not None else None
        sat = saturated_pixels(f, full_scale, params.saturation_level, width)
        if width is not None:
            # the opening trims a glint's rim: give the wide regions back their saturated pixels
            # within the opening's radius
            if sat.any():
                sat = grow_mask(sat, 0.5 * max(int(round(width)), 2)) & saturated_pixels(
                    f, full_scale, params.saturation_level)
            # narrower regions count where they stand alone (a small glint), whether or not the
            # reference's crests come near the full scale there: a mass brighter than the plane clips
            # its crests where the reference's do not (QA qa11 F7: taken for glints, all of it masked)
            sat |= isolated_saturation(f, full_scale, params.saturation_level, exclude=sat)
        m |= sat
    if params.outlier_fraction is not None:
        window = 21 if period_px is None else int(round(params.texture_window_periods * float(period_px)))
        m |= outlier_pixels(f, full_scale, params.outlier_fraction, texture_sigmas=params.outlier_texture_sigmas,
                            window_px=window)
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
