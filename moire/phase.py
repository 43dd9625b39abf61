"""Phase unwrapping (spatial and temporal) and the quality mask.

* :func:`unwrap_spatial` - masked, quality-guided spatial unwrapping of one
  wrapped phase map (scikit-image's reliability-sorted unwrapper, Herraez et
  al. 2002, fed a *masked array*: it hangs on NaN input). Each connected
  region is unwrapped on its own; its 2 pi offset is fixed so that its
  lowest part sits at the plane's level, and regions that do not reach the
  image border with pixels at the plane's level (where the bare plane is) are
  reported as unreliable (their offset is a guess). With the direction of
  positive thickness given and no bare plane anywhere in view (a layer over
  the whole field), a region that reaches the border takes the whole cycles
  that put its lowest part in [0, 2 pi) that way: right for a layer thinner
  than one fringe's worth of thickness.
* :func:`unwrap_first` - the first frame of a movie, from the reference
  (phase 0): as :func:`unwrap_temporal` from a zero phase when the bare plane
  is in view; with none in view (the paper's layer experiments), the layer's
  whole cycles as above.
* :func:`unwrap_temporal` - for movies: accumulate the wrapped frame-to-frame
  differences, ``phi_t = phi_{t-1} + wrap(w_t - w_{t-1})``, exact while the
  phase changes by less than pi between frames. Where that fails - tears
  (neighbours more than pi apart), steps close to pi, pixels with no history
  (new in the mask) - it falls back to spatial unwrapping of the frame,
  aligned to the temporal result on the pixels that agree, and reports the
  frame and the number of pixels that needed it.
* :func:`quality_mask` - trusted pixels: the fringe modulation ratio
  ``|A| / |A_ref|`` above a threshold (shadows, glints, blur) and the local
  fringe frequency inside the band-pass (steep slopes shift the local
  frequency out of the band; then even the neighbouring phase is corrupt),
  with a margin.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
from scipy import ndimage

__all__ = [
    "wrap",
    "unwrap_spatial",
    "unwrap_temporal",
    "unwrap_first",
    "TemporalReport",
    "quality_mask",
    "tears",
    "seam_mask",
]

TWO_PI = 2.0 * np.pi


def wrap(phase: np.ndarray) -> np.ndarray:
    """Wrap a phase (rad) into [-pi, pi) (keeps float32 input float32)."""
    p = np.asarray(phase)
    if p.dtype == np.float32:
        return (p + np.float32(np.pi)) % np.float32(TWO_PI) - np.float32(np.pi)
    return (p + np.pi) % TWO_PI - np.pi


def tears(phase: np.ndarray, mask: np.ndarray, limit: float = np.pi) -> np.ndarray:
    """Pixels with a 4-neighbour (both in ``mask``) more than ``limit`` rad away.

    A correctly unwrapped, adequately sampled phase has none.
    """
    bad = np.zeros(phase.shape, dtype=bool)
    with np.errstate(invalid="ignore"):
        for axis in (0, 1):
            d = np.abs(np.diff(phase, axis=axis)) > limit
            both = np.logical_and(np.take(mask, range(0, mask.shape[axis] - 1), axis=axis),
                                  np.take(mask, range(1, mask.shape[axis]), axis=axis))
            d &= both
            if axis == 0:
                bad[:-1] |= d
                bad[1:] |= d
            else:
                bad[:, :-1] |= d
                bad[:, 1:] |= d
    return bad


def unwrap_spatial(wrapped: np.ndarray, mask: np.ndarray | None = None, *, plane_level_rad: float = 0.5,
                   min_region: int = 4, positive_sign: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Masked, quality-guided spatial unwrapping of one wrapped phase map.

    Parameters
    ----------
    wrapped : ndarray (ny, nx)
        Wrapped phase, rad.
    mask : ndarray bool (ny, nx), optional
        Pixels to unwrap (default: all finite ones).
    plane_level_rad : float
        A region counts as anchored when it reaches the image border and at
        least 1 % of its pixels lie within this many rad of 0 (the flat
        plane) after its offset is fixed.
    min_region : int
        Regions smaller than this (pixels) are left out (NaN).
    positive_sign : {0, +1, -1}
        Sign of the phase of a positive thickness, if known (0: not known,
        the behaviour above). Known, a region anchors only if the plane's
        level is its lowest part that way (its 2 % lowest samples no more than
        ``plane_level_rad`` below 0: a thickness is >= 0), unless a fifth of
        it lies at the plane's level; and when no region of the map anchors
        (no bare plane in view), every region that reaches the border takes
        the whole cycles that put its lowest part in [0, 2 pi) that way and
        counts as reliable: right for a layer thinner than one fringe's worth.

    Returns
    -------
    unwrapped : ndarray float32 (ny, nx)
        NaN outside the mask.
    reliable : ndarray bool (ny, nx)
        Pixels of anchored regions (their absolute phase is known), and of
        regions placed by the layer's rule (``positive_sign``).
    """
    out, anchored, placed = _unwrap_regions(wrapped, mask, plane_level_rad=plane_level_rad, min_region=min_region,
                                            positive_sign=positive_sign)
    return out, anchored | placed


#: With the direction of positive thickness known, a region a fifth of which lies at the plane's
#: level is anchored whatever its lowest part does (a mass read below the plane there is the
#: calibration's sign being wrong, which the pipeline refuses, not a layer).
PLANE_FRACTION_ANCHORS = 0.2


def _unwrap_regions(wrapped, mask, *, plane_level_rad: float = 0.5, min_region: int = 4,
                    positive_sign: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`unwrap_spatial`'s work: (unwrapped, anchored, placed by the layer's rule)."""
    from skimage.restoration import unwrap_phase

    s = int(np.sign(positive_sign))
    w = np.asarray(wrapped, dtype=np.float64)
    m = np.isfinite(w) if mask is None else (np.asarray(mask, dtype=bool) & np.isfinite(w))
    out = np.full(w.shape, np.nan, dtype=np.float32)
    reliable = np.zeros(w.shape, dtype=bool)
    placed = np.zeros(w.shape, dtype=bool)
    if m.sum() < min_region:
        return out, reliable, placed
    labels, n = ndimage.label(m)
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    keep = m & (sizes[labels] >= min_region)
    if not keep.any():
        return out, reliable, placed
    # scikit-image hangs on NaN: give it a masked array with finite data everywhere
    data = np.where(keep, w, 0.0)
    u = np.asarray(unwrap_phase(np.ma.masked_array(data, mask=~keep)).filled(np.nan), dtype=np.float64)
    objs = ndimage.find_objects(labels)
    border_regions = []
    for lab, sl in enumerate(objs, start=1):
        if sl is None or sizes[lab] < min_region:
            continue
        reg = labels[sl] == lab
        vals = u[sl][reg]
        # the lowest part of a region is taken at the plane's level (thickness >= 0); with the
        # direction of positive thickness known, lowest that way
        low = np.percentile(vals, 2.0) if s >= 0 else -np.percentile(-vals, 2.0)
        n2pi = np.round(low / TWO_PI)
        vals = vals - n2pi * TWO_PI
        sub = out[sl]
        sub[reg] = vals
        # anchored: it reaches the image border (where the bare plane is) with pixels at the
        # plane's level; an island inside the frame (cut off by a shadow) keeps a guessed offset
        on_border = (sl[0].start == 0 or sl[1].start == 0 or sl[0].stop == w.shape[0] or sl[1].stop == w.shape[1])
        at_plane = float(np.mean(np.abs(vals) < plane_level_rad))
        anchors = on_border and at_plane >= 0.01
        if anchors and s != 0 and at_plane < PLANE_FRACTION_ANCHORS:
            # the plane's level must be the region's bottom: a layer half a fringe or more thick
            # wraps below 0 and a mass on it crosses 0 (QA qa10 F5: a 2.7 mm layer at 3.37 rad
            # wrapped to -2.91 rad, the mound's flank at 0 anchored it, read -2.34 mm)
            anchors = float(np.percentile(s * vals, 2.0)) >= -plane_level_rad
        if anchors:
            reliable[sl][reg] = True
        elif on_border:
            border_regions.append((sl, reg))
    if s != 0 and not reliable.any():
        # no bare plane in view (a layer over the whole field): the region's lowest part is the
        # layer, >= 0 and, as assumed here, thinner than one fringe's worth: in [0, 2 pi) that way
        for sl, reg in border_regions:
            sub = out[sl]
            vals = sub[reg].astype(np.float64)
            low = float(np.percentile(s * vals, 2.0))
            sub[reg] = (vals - s * np.floor(low / TWO_PI) * TWO_PI).astype(np.float32)
            placed[sl][reg] = True
    return out, reliable, placed


@dataclass
class TemporalReport:
    """What temporal unwrapping of one frame needed.

    Attributes
    ----------
    fallback : bool
        Spatial unwrapping was used for part of the frame.
    n_fallback : int
        Pixels whose value comes from the spatial fallback (disagreed with
        the temporal estimate, or had no history).
    n_unreliable : int
        Pixels left untrusted (in regions with neither history nor plane).
    reason : str
    max_step_rad : float
        Largest frame-to-frame step met (rad).
    where : ndarray bool or None
        Samples that needed the fallback or were left untrusted (None when
        temporal unwrapping sufficed).
    no_plane : bool
        (:func:`unwrap_first`) No bare plane in view: a layer covers the field.
    n_placed : int
        Samples whose whole cycles come from the layer's rule (lowest part of
        their region in [0, 2 pi) in the direction of positive thickness).
    """

    fallback: bool = False
    n_fallback: int = 0
    n_unreliable: int = 0
    reason: str = ""
    max_step_rad: float = 0.0
    where: np.ndarray | None = field(default=None, repr=False)
    no_plane: bool = False
    n_placed: int = 0


def unwrap_temporal(prev_unwrapped: np.ndarray, prev_wrapped: np.ndarray, wrapped: np.ndarray, mask: np.ndarray,
                    *, step_limit_rad: float = 0.6 * np.pi, plane_level_rad: float = 0.5,
                    positive_sign: int = 0) -> tuple[np.ndarray, np.ndarray, TemporalReport]:
    """Unwrap a frame from the previous one, falling back to spatial unwrapping.

    Parameters
    ----------
    prev_unwrapped : ndarray (ny, nx)
        Unwrapped phase of the previous frame, rad (NaN where unknown).
    prev_wrapped : ndarray (ny, nx)
        Wrapped phase of the previous frame, rad.
    wrapped : ndarray (ny, nx)
        Wrapped phase of this frame, rad.
    mask : ndarray bool
        Pixels measured in this frame.
    step_limit_rad : float
        Frame-to-frame steps larger than this are not trusted (a true step
        beyond pi aliases to a smaller one; near pi the two cannot be told).
    plane_level_rad : float
        Pixels within this of 0 are at the plane's level (anchor a region).
    positive_sign : {0, +1, -1}
        For the spatial fallback (:func:`unwrap_spatial`): the sign of a
        positive thickness's phase when no bare plane is in view (a layer
        movie), 0 otherwise.

    Returns
    -------
    unwrapped : ndarray float32
        NaN outside ``mask`` and where no reliable value exists.
    ok : ndarray bool
        Pixels with a trusted unwrapped value.
    report : TemporalReport
    """
    mask = np.ascontiguousarray(mask, dtype=bool)
    # float32 is enough: the rounding of one step (~1e-6 rad) stays far below the noise over any movie
    prev = np.ascontiguousarray(prev_unwrapped, dtype=np.float32)
    # one pass: increments, candidates, steps too large, tears, pixels without history, lost ones
    cand, hist, big, torn, new, lost, max_step, n_flag = _temporal_pass(
        prev, np.ascontiguousarray(prev_wrapped, dtype=np.float32), np.ascontiguousarray(wrapped, dtype=np.float32),
        mask, np.float32(step_limit_rad))
    rep = TemporalReport(max_step_rad=float(max_step))
    if n_flag == 0:
        return cand, hist, rep
    good = hist & ~big & ~torn
    # Pixels that just lost their phase (shadow, steep slope) cut the frame into pieces whose
    # frame-to-frame steps can no longer be checked against their neighbours: a piece cut off
    # that way from the image border (where the bare plane is) may have jumped by whole cycles
    # unseen - a thick mass appearing between two frames wraps to a small step. Not trusted.
    isolated = np.zeros(mask.shape, dtype=bool)
    if lost.any():
        near_lost = ndimage.binary_dilation(lost, iterations=2)
        labels, n = ndimage.label(mask)
        if n:
            idx = np.arange(1, n + 1)
            touches = ndimage.maximum(near_lost, labels, idx) > 0
            border = np.zeros(n + 1, dtype=bool)
            border[np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])] = True
            cut = np.concatenate([[False], touches & ~border[1:]])
            isolated = cut[labels]
    if not (big.any() or torn.any() or new.any() or isolated.any()):
        return cand.astype(np.float32), hist, rep
    good &= ~isolated
    # fallback: unwrap the frame spatially, align each region to the temporal estimate where it is good
    spatial, reliable, placed = _unwrap_regions(wrapped, mask, plane_level_rad=plane_level_rad,
                                                positive_sign=positive_sign)
    reliable = reliable | placed
    labels, n = ndimage.label(mask & np.isfinite(spatial))
    out = np.full(mask.shape, np.nan)
    ok = np.zeros(mask.shape, dtype=bool)
    where = np.zeros(mask.shape, dtype=bool)
    for lab, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        reg = labels[sl] == lab
        s = spatial[sl]
        g = good[sl] & reg
        c = cand[sl]
        if g.sum() >= max(4, 0.2 * reg.sum()):
            k = np.round((c[g] - s[g]) / TWO_PI)
            shift = float(np.median(k)) * TWO_PI
            aligned = s + shift
            agree = g & (np.abs(c - aligned) < 0.5)
            # a temporal value that disagrees with the aligned spatial one is an aliased step
            val = np.where(agree, c, aligned)
            out[sl][reg] = val[reg]
            ok[sl][reg] = True
            rep.n_fallback += int((reg & ~agree).sum())
            where[sl] |= reg & ~agree
        elif reliable[sl][reg].any():
            out[sl][reg] = s[reg]
            ok[sl][reg] = True
            rep.n_fallback += int(reg.sum())
            rep.n_placed += int((placed[sl] & reg).sum())
            where[sl] |= reg
        else:
            rep.n_unreliable += int(reg.sum())
            where[sl] |= reg
    if isolated.any():
        why_isolated = int(isolated.sum())
    else:
        why_isolated = 0
    rep.fallback = rep.n_fallback > 0 or rep.n_unreliable > 0
    rep.where = where if rep.fallback else None
    why = []
    if big.any():
        why.append(f"{int(big.sum())} px stepped > {step_limit_rad:.2f} rad")
    if torn.any():
        why.append(f"{int(torn.sum())} px torn")
    if new.any():
        why.append(f"{int(new.sum())} px without history")
    if why_isolated:
        why.append(f"{why_isolated} px cut off by lost pixels")
    rep.reason = ", ".join(why)
    return out.astype(np.float32), ok, rep


def unwrap_first(wrapped: np.ndarray, mask: np.ndarray, *, positive_sign: int = 0,
                 step_limit_rad: float = 0.6 * np.pi, plane_level_rad: float = 0.5,
                 spatial: bool = False, min_fraction: float = 0.2) -> tuple[np.ndarray, np.ndarray, TemporalReport]:
    """Unwrap a movie's first frame, whose history is the reference (phase 0 everywhere).

    With the bare plane in view this is :func:`unwrap_temporal` from a zero phase (or
    :func:`unwrap_spatial`, ``spatial``), unchanged. With none in view - no region of the frame
    anchored at the plane's level (:func:`unwrap_spatial` with ``positive_sign``), as when a layer
    covers the whole field (the paper's second set of experiments, a cap released on a static
    layer) - the phase from 0 means nothing: a layer of more than ``step_limit_rad`` was left
    untrusted and one of more than pi read negative. Then, with the direction of positive
    thickness known, each region that reaches the border is unwrapped spatially and takes the
    whole cycles that put its lowest part (the layer) in [0, 2 pi) that way; the report says so
    (``no_plane``, ``n_placed``). Without the direction, the result is the one above, with
    ``no_plane`` set (the caller refuses).

    Parameters
    ----------
    wrapped : ndarray (ny, nx)
        Wrapped phase of the first frame against the reference, rad.
    mask : ndarray bool
        Samples measured in it.
    positive_sign : {0, +1, -1}
        Sign of the phase of a positive thickness (0: not known).
    step_limit_rad, plane_level_rad : float
        As :func:`unwrap_temporal`'s.
    spatial : bool
        The movie is unwrapped spatially frame by frame (no temporal step).
    min_fraction : float
        A frame measured over less than this fraction of its samples says nothing of a layer (a
        dark first frame): as with the plane in view.

    Returns
    -------
    unwrapped : ndarray float32
    ok : ndarray bool
    report : TemporalReport
    """
    mask = np.asarray(mask, dtype=bool)
    if spatial:
        u, ok = unwrap_spatial(wrapped, mask, plane_level_rad=plane_level_rad)
        rep = TemporalReport()
    else:
        zero = np.zeros(mask.shape, dtype=np.float32)
        u, ok, rep = unwrap_temporal(zero, zero, wrapped, mask, step_limit_rad=step_limit_rad,
                                     plane_level_rad=plane_level_rad)
    su, anchored, placed = _unwrap_regions(wrapped, mask, plane_level_rad=plane_level_rad,
                                           positive_sign=positive_sign)
    if anchored.any() or np.count_nonzero(np.isfinite(su)) < min_fraction * su.size:
        return u, ok, rep  # the bare plane is in view (or too little is measured to tell)
    rep.no_plane = True
    if positive_sign == 0 or not placed.any():
        return u, ok, rep
    n = int(placed.sum())
    rep.fallback = True
    rep.n_fallback = n
    rep.n_placed = n
    rep.n_unreliable = int((mask & np.isfinite(su) & ~placed).sum())
    rep.where = placed | (mask & np.isfinite(su) & ~placed)
    why = "no bare plane in view: the layer's whole cycles put it between 0 and one fringe thick"
    rep.reason = why if not rep.reason else f"{rep.reason}; {why}"
    return np.where(placed, su, np.float32(np.nan)).astype(np.float32), placed, rep


@numba.njit(cache=True, nogil=True)
def _temporal_pass(prev, prev_w, w, mask, limit):
    """The per-pixel part of :func:`unwrap_temporal` in two passes over the samples.

    ``inc = wrap(w - prev_w)`` in [-pi, pi); history where ``mask`` and both ``prev`` and ``inc``
    are finite; candidate ``prev + inc`` there (NaN elsewhere); ``big``: ``|inc| > limit``; ``torn``
    (:func:`tears` of the candidate, limit pi); ``new``: in the mask without history; ``lost``:
    known before, not in the mask now. Returns those, the largest step and the number of flagged
    samples (big, torn, new or lost).
    """
    ny, nx = w.shape
    two_pi = np.float32(2.0 * np.pi)
    pi = np.float32(np.pi)
    cand = np.empty((ny, nx), np.float32)
    hist = np.empty((ny, nx), np.bool_)
    big = np.zeros((ny, nx), np.bool_)
    torn = np.zeros((ny, nx), np.bool_)
    new = np.zeros((ny, nx), np.bool_)
    lost = np.zeros((ny, nx), np.bool_)
    max_step = np.float32(0.0)
    n_flag = 0
    for i in range(ny):
        for j in range(nx):
            d = w[i, j] - prev_w[i, j]
            inc = d - two_pi * np.floor((d + pi) / two_pi)
            p = prev[i, j]
            h = mask[i, j] and np.isfinite(p) and np.isfinite(inc)
            hist[i, j] = h
            if h:
                cand[i, j] = p + inc
                a = abs(inc)
                if a > max_step:
                    max_step = a
                if a > limit:
                    big[i, j] = True
                    n_flag += 1
            else:
                cand[i, j] = np.nan
                if mask[i, j]:
                    new[i, j] = True
                    n_flag += 1
                elif np.isfinite(p):
                    lost[i, j] = True
                    n_flag += 1
    for i in range(ny):
        for j in range(nx):
            if not hist[i, j]:
                continue
            c = cand[i, j]
            if i + 1 < ny and hist[i + 1, j] and abs(cand[i + 1, j] - c) > pi:
                torn[i, j] = True
                torn[i + 1, j] = True
            if j + 1 < nx and hist[i, j + 1] and abs(cand[i, j + 1] - c) > pi:
                torn[i, j] = True
                torn[i, j + 1] = True
    for i in range(ny):
        for j in range(nx):
            if torn[i, j]:
                n_flag += 1
    return cand, hist, big, torn, new, lost, max_step, n_flag


def quality_mask(mod_ratio: np.ndarray, unwrapped: np.ndarray | None, *, carrier_rad_per_sample: float,
                 min_modulation: float = 0.5, max_frequency_shift: float = 0.3, margin: int = 1) -> np.ndarray:
    """Trusted samples: enough modulation and the local frequency inside the band.

    Parameters
    ----------
    mod_ratio : ndarray
        ``|A| / |A_ref|``.
    unwrapped : ndarray or None
        Unwrapped phase difference, rad (its gradient is the local shift of the
        fringe frequency); None to test modulation only.
    carrier_rad_per_sample : float
        ``2 pi |k0|`` times the sample spacing (rad per sample).
    min_modulation : float
        Below this ratio a pixel is a shadow or unusable.
    max_frequency_shift : float
        Largest trusted ``|grad dphi| / (2 pi |k0|)``; the band-pass radius
        is 0.5, its flat top 0.25.
    margin : int
        Samples removed around untrusted ones (the band-pass spreads a bad
        sample's error over about one fringe period).

    Returns
    -------
    ndarray bool
    """
    if unwrapped is None:
        ok = np.asarray(mod_ratio) >= min_modulation
    else:
        ok = _frequency_test(np.ascontiguousarray(mod_ratio, dtype=np.float32),
                             np.ascontiguousarray(unwrapped, dtype=np.float32), np.float32(min_modulation),
                             np.float32(max_frequency_shift * carrier_rad_per_sample))
    if margin > 0:
        import cv2

        # erosion by a diamond of radius `margin` (cross kernel iterated); outside the image counts as trusted
        cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
        ok = cv2.erode(ok.astype(np.uint8), cross, iterations=int(margin), borderType=cv2.BORDER_CONSTANT,
                       borderValue=1).astype(bool)
    return ok


@numba.njit(cache=True, nogil=True)
def _frequency_test(mod, u, min_mod, max_grad):
    """``mod >= min_mod``, ``u`` finite there and ``|grad u| <= max_grad`` (rad/sample).

    The gradient is numpy.gradient's (central differences inside, one-sided at the borders) of
    ``u`` with NaN where the modulation fails, so a sample next to an untrusted one fails too.
    """
    ny, nx = u.shape
    v = np.empty((ny, nx), np.float32)
    for i in range(ny):
        for j in range(nx):
            v[i, j] = u[i, j] if mod[i, j] >= min_mod else np.nan
    ok = np.zeros((ny, nx), np.bool_)
    for i in range(ny):
        i0, i1 = max(i - 1, 0), min(i + 1, ny - 1)
        sy = np.float32(1.0) / np.float32(i1 - i0)
        for j in range(nx):
            c = v[i, j]
            if not np.isfinite(c):
                continue
            j0, j1 = max(j - 1, 0), min(j + 1, nx - 1)
            gy = (v[i1, j] - v[i0, j]) * sy
            gx = (v[i, j1] - v[i, j0]) / np.float32(j1 - j0)
            g = np.sqrt(gx * gx + gy * gy)
            ok[i, j] = g <= max_grad  # False for NaN
    return ok


@numba.njit(cache=True, nogil=True)
def _strip_medians(u, ok, lo, hi):
    """Median over columns ``lo:hi`` of ``u`` where ``ok``, per row (NaN for none)."""
    ny = u.shape[0]
    out = np.empty(ny, np.float64)
    buf = np.empty(hi - lo, np.float64)
    for i in range(ny):
        k = 0
        for j in range(lo, hi):
            x = u[i, j]
            if ok[i, j] and np.isfinite(x):
                buf[k] = x
                k += 1
        # the band is a few samples wide: insertion sort (np.median would triple the compile time)
        for a in range(1, k):
            x = buf[a]
            b = a - 1
            while b >= 0 and buf[b] > x:
                buf[b + 1] = buf[b]
                b -= 1
            buf[b + 1] = x
        if k == 0:
            out[i] = np.nan
        elif k % 2:
            out[i] = buf[k // 2]
        else:
            out[i] = 0.5 * (buf[k // 2 - 1] + buf[k // 2])
    return out


def _joint(u, ok, m, threshold_rad):
    """Rows of ``u`` whose phase differs across the x joint by more than the threshold: compared
    in the bands m..2m in from both borders, and in the outermost m samples (a mass that has only
    just reached a border shows there alone)."""
    nx = u.shape[1]
    a_in, b_in = _strip_medians(u, ok, m, 2 * m), _strip_medians(u, ok, nx - 2 * m, nx - m)
    a_out, b_out = _strip_medians(u, ok, 0, m), _strip_medians(u, ok, nx - m, nx)
    # a side with no trusted sample near its border (a thick fresh mass there) hides its joint:
    # assumed to be one
    seen_a = np.isfinite(a_in) | np.isfinite(a_out)
    seen_b = np.isfinite(b_in) | np.isfinite(b_out)
    return (np.abs(a_in - b_in) > threshold_rad) | (np.abs(a_out - b_out) > threshold_rad) | (seen_a != seen_b)


def seam_mask(unwrapped: np.ndarray, ok: np.ndarray, margin: int, *, threshold_rad: float = 0.1) -> np.ndarray:
    """Samples near the image borders spoiled by the FFT's periodic wrap-around.

    A Fourier transform joins the image's opposite borders. Where the phase shift near one
    border differs from the one near the opposite border (a mass close to an edge), the joint is a
    step that the band-pass spreads over about ``margin`` samples on both sides - the bare plane
    at the border then shows a thickness that is not there. For every row (and column), the phase
    shift just inside the band of ``margin`` samples along each border is compared across the
    joint; where it differs by more than ``threshold_rad``, the bands on both sides (and
    ``margin`` rows around) are marked.

    Parameters
    ----------
    unwrapped : ndarray (ny, nx)
        Unwrapped phase shift, rad.
    ok : ndarray bool
        Trusted samples.
    margin : int
        Width of the spoiled band, samples (about two fringe periods).
    threshold_rad : float

    Returns
    -------
    ndarray bool
        True where the wrap-around spoils the phase.
    """
    ny, nx = unwrapped.shape
    bad = np.zeros((ny, nx), dtype=bool)
    m = int(margin)
    if m < 1 or 4 * m >= min(ny, nx):
        return bad
    u = np.ascontiguousarray(unwrapped)
    okc = np.ascontiguousarray(ok, dtype=bool)
    ut, okt = np.ascontiguousarray(u.T), np.ascontiguousarray(okc.T)
    with np.errstate(invalid="ignore"):
        # x joint: per row (median of the trusted samples of the band, NaN if none: no joint seen)
        jx = _joint(u, okc, m, threshold_rad)
        jy = _joint(ut, okt, m, threshold_rad)
    if jx.any():
        rows = ndimage.binary_dilation(jx, iterations=m)
        bad[rows, :m] = True
        bad[rows, nx - m:] = True
    if jy.any():
        cols = ndimage.binary_dilation(jy, iterations=m)
        bad[:m, cols] = True
        bad[ny - m:, cols] = True
    return bad
