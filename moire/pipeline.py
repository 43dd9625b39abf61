"""Camera frames -> thickness movie (the paper's section 2.2, for every frame).

Per frame (:func:`process`):

1. the frame's forward transform: real FFTs along every row (or column), complex
   ones across only the ~30 % of the half spectrum that the band-pass and the
   low-pass use (:meth:`moire.fringe.Demodulator.spectrum`, ~0.6 of a full
   ``rfft2``); the band-passed +1 order is cropped around the carrier and
   inverse-transformed on a coarse grid (:class:`moire.fringe.Demodulator`);
   the zero order, cropped the same way, gives the local mean intensity;
2. wrapped phase shift ``angle(A conj(A_ref))`` and the fringes' visibility
   against the reference's, ``(|A| / mean) / (|A_ref| / mean_ref)`` (the
   light taken as at least 0.1 of the reference's);
3. temporal unwrapping from the previous frame (the reference is the frame
   before the first: phase 0), with spatial fallback where the step is too
   large, reported per frame (:func:`moire.phase.unwrap_temporal`); a first
   frame with no bare plane in view (a layer over the whole field) takes the
   layer's whole cycles from the calibration (:func:`moire.phase.unwrap_first`);
4. quality mask (modulation, local frequency inside the band, a margin, and
   the bands along the image borders where the FFT's wrap-around joins
   unequal phases - :func:`moire.phase.seam_mask`): thickness NaN and
   ``valid`` 0 elsewhere;
5. thickness from the calibration (``calibration.thickness(dphi, carrier)``);
6. the mass outline: measured thickness above the contour where trusted,
   and, where not (shadows, steep parts), a change of the local mean
   intensity against the reference (reflectance of the grains, missing
   light) - stored apart as ``outline``;
7. resampling to the output grid (the camera's pixels, or every
   ``decimate``-th): the thickness - never a wrapped phase - bilinearly, in one
   Numba pass that also sets ``valid``, the outline and the stored precision
   (:meth:`_Resampler.pixels`); orientation (``downslope``); written through
   :class:`moire.movie.MovieWriter` in a background thread.

Steps 2-4 run on the coarse grid (about 1/24 of the pixels at a 10-px period),
the per-sample ones in serial Numba kernels (:mod:`moire.phase`): with the
read-ahead thread busy with the next frame's transform, a second thread gang
would only wait for a core.

Release time ``t = 0`` is the first frame whose thickness differs from the
first frame's (each pixel's first trusted value) by more than
``release_threshold_m`` over ``release_min_px`` pixels, counting pixels whose
outline appears where the phase is not trusted, and regions of bare plane that turn untrusted
(:class:`_PlaneWatch`: a fresh mass too steep to unwrap, as bright as the plane), or
``release_frame``; the origin of plane coordinates is the
centroid of the mass's outline (footprint; with those regions where no outline covers them) in
the first frame with mass (or ``origin_px``). Frames before the release are held (at most
``max_pre_release_in_memory`` of them in memory, the rest spilled to a
temporary folder on disk) until ``t = 0`` and the origin are known, so memory
does not grow with the movie.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numba
import numpy as np
from scipy import ndimage

from moire.calibrate import PlateCalibration, SignPendingCalibration
from moire.fringe import Carrier, Demodulator, default_radius_fraction, detect_carrier, local_frequency
from moire.geometry import mass_phase_sign, side_name
from moire.harmonics import FoldBound, FoldCorrector, fold_note
from moire.movie import InputError, MovieWriter, ThicknessMovie, deposit_figures
from moire.phase import TemporalReport, quality_mask, seam_mask, unwrap_first, unwrap_spatial, unwrap_temporal

__all__ = ["ProcessOptions", "ProcessResult", "process", "DOWNSLOPE_CHOICES"]

DOWNSLOPE_CHOICES = ("+x", "-x", "+y", "-y")


@dataclass(frozen=True)
class ProcessOptions:
    """Parameters of :func:`process`.

    Parameters
    ----------
    pixel_size_m : float
        Size of one camera pixel on the plane, m.
    fps : float, optional
        Frame rate (s^-1); required for more than one frame unless the source has one.
    angle_deg : float
        Plane inclination, degrees (stored).
    downslope : {"+x", "-x", "+y", "-y"}
        Image direction that points downslope ("+x": columns increase downslope).
    origin_px : (x, y), optional
        Release point in image pixels; default: detected.
    release_frame : int, optional
        Index of the frame at t = 0; default: detected.
    decimate : int
        Output grid: every ``decimate``-th pixel (1: the camera's grid).
    min_modulation : float
        Visibility ratio ``(|A| / mean) / (|A_ref| / mean_ref)`` below this:
        not measured (shadow, steep flank, unusable). A visibility, not
        ``|A| / |A_ref|``: a frame exposed at a third of the reference's, or
        dark grains, keep their fringes' visibility (QA qa11 F11).
    max_frequency_shift : float
        Largest trusted local fringe-frequency shift, fraction of the carrier's.
    release_threshold_m, release_min_px : float, int
        A "significant thickness change" for the release detection.
    contour_m : float
        Thickness that outlines the mass.
    outline_change : float
        Relative change of the local mean intensity that marks mass where the
        phase is not trusted.
    step_limit_rad : float
        Largest trusted frame-to-frame phase step of temporal unwrapping.
    oversample : float
        Coarse-grid oversampling of the demodulator.
    workers : int
        scipy.fft threads for the frame's FFT (-1: all). Default 1: with
        ``prefetch`` the read-ahead thread already keeps a second core busy,
        which pays more than a second FFT thread (benchmarks/moire_speed.py).
    max_pre_release_in_memory : int
        Frames held in memory before the release and origin are known; older
        ones wait in a temporary folder on disk.
    background_write : bool
        Compress and write frames in a background thread.
    offset_px : (x0, y0)
        Full-frame pixel of the frames' corner (an ROI's), for a geometric
        calibration's lateral correction.
    store_mantissa_bits : int or None
        Thickness is stored with this many float32 mantissa bits (the low
        ones cleared; 12 bits: relative error < 2.5e-4, i.e. < 6 um at 25 mm,
        well below the measurement's noise). Zero low bits let shuffle+gzip
        compress a noisy frame about 2x smaller and faster. None: all 23 bits.
    prefetch : int
        Frames read, decoded and Fourier-transformed ahead in a background
        thread (overlapping the rest of the analysis; frames from files are
        read and decoded in a second one); 0: all in the calling thread.
    radius_fraction, taper : float
        Band-pass window (:func:`moire.fringe.band_window`): radius as a
        fraction of the carrier frequency, and cosine-tapered fraction of it.
        Radius None (default): :func:`moire.fringe.default_radius_fraction`
        of the carrier (0.6 from 6 px periods up, else 0.5); taper 0.5.
    unwrap : {"temporal", "spatial"}
        Per-frame unwrapping: from the previous frame with spatial fallback
        (default), or spatial unwrapping of every frame on its own (slower;
        for benchmarks and for movies with large steps between frames).
    """

    pixel_size_m: float
    fps: float | None = None
    angle_deg: float = 0.0
    downslope: str = "+x"
    origin_px: tuple[float, float] | None = None
    release_frame: int | None = None
    decimate: int = 1
    min_modulation: float = 0.5
    max_frequency_shift: float = 0.25
    release_threshold_m: float = 0.5e-3
    release_min_px: int = 50
    contour_m: float = 0.5e-3
    outline_change: float = 0.12
    step_limit_rad: float = 0.6 * np.pi
    oversample: float = 2.0
    workers: int = 1
    max_pre_release_in_memory: int = 8
    background_write: bool = True
    offset_px: tuple[int, int] = (0, 0)
    store_mantissa_bits: int | None = 12
    prefetch: int = 2
    radius_fraction: float | None = None
    taper: float = 0.5
    unwrap: str = "temporal"

    def check(self, n_frames: int | None = None, shape: tuple[int, ...] | None = None) -> None:
        """Raise :class:`InputError` for an impossible option.

        ``n_frames``: the movie's, if known; ``shape``: the camera's whole frame (rows, columns),
        if known, whose longer side on the plane must lie within FIELD_SIDE_RANGE_M.
        """
        if self.pixel_size_m is None or not 0 < self.pixel_size_m < math.inf:
            raise InputError(f"pixel size must be finite and > 0, got {self.pixel_size_m} m")
        if shape is not None:
            side = self.pixel_size_m * max(shape[-2:])
            lo, hi = FIELD_SIDE_RANGE_M
            if not lo <= side <= hi:
                raise InputError(
                    f"a pixel size of {self.pixel_size_m * 1e3:g} mm makes the {shape[-1]} x {shape[-2]} px frame "
                    f"{side:.3g} m across, and no granular-flow field is under {lo * 100:g} cm or over {hi:g} m: "
                    f"--pixel-size-mm is the size of a pixel on the plane, in mm")
        if not 0.0 <= self.angle_deg < 90.0:
            raise InputError(f"--angle-deg must be in [0, 90), got {self.angle_deg}")
        if self.release_frame is not None:
            if self.release_frame < 0 or (n_frames is not None and self.release_frame >= n_frames):
                raise InputError(f"--release-frame {self.release_frame} is not a frame of the movie"
                                 + (f" (0..{n_frames - 1})" if n_frames else ""))
        if self.origin_px is not None and not all(math.isfinite(v) for v in self.origin_px):
            raise InputError(f"--origin-px must be finite, got {self.origin_px}")
        if self.downslope not in DOWNSLOPE_CHOICES:
            raise InputError(f"--downslope must be one of {', '.join(DOWNSLOPE_CHOICES)}, got {self.downslope!r}")
        if self.unwrap not in ("temporal", "spatial"):
            raise InputError(f"unwrap must be 'temporal' or 'spatial', got {self.unwrap!r}")
        if not ((self.radius_fraction is None or 0.0 < self.radius_fraction <= 1.0) and 0.0 <= self.taper <= 1.0):
            raise InputError(f"band-pass radius_fraction must be in (0, 1] and taper in [0, 1], got "
                             f"{self.radius_fraction}, {self.taper}")
        if int(self.decimate) < 1:
            raise InputError(f"--decimate must be >= 1, got {self.decimate}")
        if self.fps is not None and not 0 < self.fps < math.inf:
            raise InputError(f"--fps must be finite and > 0, got {self.fps}")
        if not 0 < self.max_frequency_shift <= 0.5:
            raise InputError(f"--max-frequency-shift must be in (0, 0.5] (the band-pass radius), got "
                             f"{self.max_frequency_shift}")
        if not 0 < self.release_threshold_m < math.inf:
            raise InputError(f"--release-threshold-mm must be finite and > 0, got {self.release_threshold_m * 1e3} mm")


#: The longer side of a camera's field on the plane, m: from a 1 cm close-up to a 10 m chute.
#: A pixel size in m or in um given as mm (x 1/1000, x 1000) falls outside.
FIELD_SIDE_RANGE_M = (0.01, 10.0)


@dataclass
class ProcessResult:
    """What :func:`process` made.

    Attributes
    ----------
    movie : ThicknessMovie or None
        In-memory movie when no output path was given.
    path : Path or None
    report : dict
        Carrier, release frame and origin, temporal-unwrapping fallbacks,
        kept fractions (also stored as root attributes of the file).
    """

    movie: ThicknessMovie | None
    path: Path | None
    report: dict


class _Collector:
    """In-memory stand-in for MovieWriter (process without an output file)."""

    def __init__(self, x, y, **kw):
        self.x, self.y, self.kw = x, y, kw
        self.t, self.h, self.f = [], [], {}
        self.attrs = dict(kw.get("attrs") or {})

    def append(self, t, h, **fields):
        self.t.append(t)
        self.h.append(np.asarray(h, dtype=np.float32))
        for k, v in fields.items():
            self.f.setdefault(k, []).append(np.asarray(v))

    def set_attrs(self, **a):
        self.attrs.update(a)

    def movie(self) -> ThicknessMovie:
        nt = len(self.t)
        shape = (nt, self.y.size, self.x.size)
        return ThicknessMovie(
            thickness=np.stack(self.h) if nt else np.zeros(shape, np.float32),
            time=np.asarray(self.t), x=self.x, y=self.y, kind="experiment",
            angle_deg=self.kw["angle_deg"], parameters=self.kw["parameters"],
            fields={k: np.stack(v) for k, v in self.f.items()}, attrs=self.attrs,
        )


def _orient(a: np.ndarray, downslope: str) -> np.ndarray:
    """Rotate an image-grid array so that axis 1 points downslope (a proper rotation, no mirror)."""
    k = {"+x": 0, "+y": 1, "-x": 2, "-y": 3}[downslope]
    return np.rot90(a, k) if k else a


def _axes(downslope: str, rows_px: np.ndarray, cols_px: np.ndarray, origin: tuple[float, float], pix: float):
    """Plane coordinates (x, y) in m of the oriented output grid."""
    ox, oy = origin
    if downslope == "+x":
        return (cols_px - ox) * pix, (rows_px - oy) * pix
    if downslope == "-x":
        return (ox - cols_px[::-1]) * pix, (oy - rows_px[::-1]) * pix
    if downslope == "+y":  # rot90 k=1: new rows = reversed columns, new cols = rows
        return (rows_px - oy) * pix, (ox - cols_px[::-1]) * pix
    return (oy - rows_px[::-1]) * pix, (cols_px - ox) * pix  # "-y"


#: A crossed-axes fit with c h_max below minus this gets a note (the pupils below the plane).
NEGATIVE_CURVATURE_NOTE = 0.015

#: A first frame whose trusted pixels' median thickness is beyond this (m) gets a note: a layer or a
#: misregistered reference (20x the noise floor of a bare frame, 0.005 mm; 0.06 rad at 0.55 rad/mm);
#: taken when at least PLANE_LEVEL_MIN_FRACTION of the frame is trusted.
PLANE_LEVEL_NOTE_M = 1e-4
PLANE_LEVEL_MIN_FRACTION = 0.2


#: Reference fringe amplitude, as a fraction of the lit field's (90th percentile), below which the
#: reference shows no fringes to measure against (a dark surround): not measured, not outlined.
DARK_REFERENCE_FRACTION = 0.1

#: Smallest |A| / |A_ref| trusted, whatever the visibility: on a surface much darker than the plane
#: (a sleeve at 0.15 of its reflectance) the noise and the step of the light at its edges, which
#: leaks into the +1 order, weigh too much (with no floor QA qa11 F9's sleeve at a border was read
#: as relief through the FFT's wrap-around: origin 83 px off). 0.2 keeps frames at 0.3-0.45 of the
#: reference's exposure and grains of 0.4 of the plane's reflectance (QA qa11 F11).
MIN_ABSOLUTE_MODULATION = 0.2

#: A first frame reading below -PIT_NOTE_M over release_min_px samples or more is noted as relief of
#: the reference (0.2 mm: 10x the noise floor of a trusted sample at 0.55 rad/mm).
PIT_NOTE_M = 0.2e-3

#: Largest |log| of the ratio between the light's change (frame over reference) at opposite borders
#: with which the border bands stay trusted: QA qa11 F4's drift read +0.26 mm at a ratio of 1.17
#: (log 0.16) and +3 % of volume at 1.06; 0.03 leaves them out from about 0.05 mm.
JOINT_LIGHT_JUMP = 0.03

#: Fraction of the last frame's mass outline left unmeasured above which the notes say so.
UNMEASURED_OUTLINE_NOTE = 0.2


def _bare_plane_level(h: np.ndarray, valid: np.ndarray, outline: np.ndarray, period_px: float) -> float | None:
    """Median thickness (m) of the bare plane in a frame: the trusted pixels more than two fringe
    periods from the mass's outline, every 4th row and column; None when they cover less than
    PLANE_LEVEL_MIN_FRACTION of the frame (a mass or a layer fills the view)."""
    import cv2

    # on every 4th pixel (the outline sampled so loses at most 3 px of its rim: one more in reach)
    reach = max(1, int(np.ceil(2 * period_px / 4)) + 1)
    near = cv2.dilate(np.ascontiguousarray(outline[::4, ::4]).view(np.uint8),
                      cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * reach + 1, 2 * reach + 1)),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0).view(bool)
    bare = valid[::4, ::4] & ~near
    if np.count_nonzero(bare) < PLANE_LEVEL_MIN_FRACTION * bare.size:
        return None
    return float(np.median(h[::4, ::4][bare]))


def _mass_outline(outline: np.ndarray, h: np.ndarray, valid: np.ndarray, contour_m: float, *,
                  fallback: bool = True) -> np.ndarray:
    """The outline's connected regions (8-connectivity) that hold a trusted thickness above the
    contour: the mass, without intensity changes that hold no relief (a burned-in timestamp, light
    changing in a corner). With none such, the whole outline (``fallback``) or nothing."""
    measured = valid & (np.where(valid, h, 0.0) > contour_m)
    regions = _regions_touching(outline, measured, none=False)
    return outline if fallback and not regions.any() else regions


def _regions_touching(outline: np.ndarray, mass: np.ndarray, *, none: bool = True) -> np.ndarray:
    """The connected regions of ``outline`` that share a pixel with ``mass``. When none does:
    ``mass`` itself (``none``: a mass that appeared elsewhere, entering the field), or nothing."""
    labels, _ = ndimage.label(outline, structure=np.ones((3, 3), dtype=bool))
    hit = np.unique(labels[mass & outline])
    hit = hit[hit > 0]
    if hit.size:
        return np.isin(labels, hit)
    return mass if none else np.zeros_like(outline)


#: A sample counts as bare plane lost to a fresh mass only if its modulation stayed at least this
#: multiple of ``min_modulation`` in every earlier frame (a dim area near the threshold flickers).
LOST_CLEAR_MODULATION = 1.5


class _PlaneWatch:
    """Samples of the bare plane that a fresh mass makes untrusted (coarse grid).

    A fresh mass whose grains are as bright as the plane and whose flanks are too steep to unwrap
    is all NaN and has no intensity outline: QA (qa10 F1) found t = 0 and the origin moved to the
    first frame that measured it, 0.1-0.2 s and 4-9.5 px off, silently. The evidence is in the
    trust mask: a region trusted bare plane in every earlier frame turns untrusted. Counted only
    samples that every earlier frame trusted with a clear modulation and read below the contour,
    more than a margin (about a fringe period) plus one sample from any sample untrusted in an
    earlier frame (a resting mass's flickering flanks), and not marked this frame by the defect
    or folded-harmonic masks (a glint, or a harmonic estimate that settles, is no mass). The
    region must hold a core that survives an erosion by the margin (an isolated sample's failure
    spreads over the margin's diamond, whose core is that sample alone) of at least
    ``min_core_px`` output pixels.
    """

    def __init__(self, margin: int, min_modulation: float, contour_m: float, min_core_samples: int):
        self.margin = int(margin)
        self.min_modulation = float(min_modulation)
        self.contour_m = float(contour_m)
        self.min_core_samples = max(1, int(min_core_samples))
        self.trusted = None  # trusted in every earlier frame
        self.mod = None  # the smallest modulation ratio of the earlier frames
        self.hmax = None  # the largest |thickness| of the earlier frames

    def add(self, q: np.ndarray, mod: np.ndarray, hc: np.ndarray) -> None:
        """Take a frame (trust mask, modulation ratio, thickness NaN where untrusted) as an earlier one."""
        a = np.where(q, np.abs(hc), np.float32(np.inf)).astype(np.float32)
        if self.trusted is None:
            self.trusted, self.mod, self.hmax = q.copy(), mod.astype(np.float32), a
        else:
            self.trusted &= q
            np.minimum(self.mod, mod, out=self.mod)
            np.maximum(self.hmax, a, out=self.hmax)

    def lost(self, q: np.ndarray, excused: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """The lost region (coarse bool: its connected parts that hold a core) and its core, or None."""
        if self.trusted is None:
            return None
        import cv2

        cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
        m = self.margin
        pre = cv2.erode(self.trusted.view(np.uint8), cross, iterations=m + 1, borderType=cv2.BORDER_CONSTANT,
                        borderValue=1).view(bool)
        lost = pre & ~q & (self.mod >= LOST_CLEAR_MODULATION * self.min_modulation) & (self.hmax < self.contour_m)
        if excused is not None:
            lost &= ~cv2.dilate(excused.view(np.uint8), cross, iterations=m + 1, borderType=cv2.BORDER_CONSTANT,
                                borderValue=0).view(bool)
        if np.count_nonzero(lost) < self.min_core_samples:
            return None
        # outside the image counts as lost: a mass entering through the border keeps its core
        core = cv2.erode(lost.view(np.uint8), cross, iterations=m, borderType=cv2.BORDER_CONSTANT,
                         borderValue=1).view(bool)
        if np.count_nonzero(core) < self.min_core_samples:
            return None
        return _regions_touching(lost, core, none=False), core


def _lost_alone(lost: np.ndarray, core: np.ndarray, outline: np.ndarray) -> np.ndarray | None:
    """The lost regions (output grid) whose core the outline covers less than half of: there the lost
    samples stand for the mass (QA qa10 F1: grains of the plane's colour, no outline, or only a 64 px
    patch on the lee side of an 8 mm mound, whose centre moved the origin 16 px). Where the outline
    covers the core (a shadow, a darker mass) the outline decides: the lost region reaches a margin
    beyond it. None if no region is left."""
    labels, n = ndimage.label(lost, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return None
    idx = np.arange(1, n + 1)
    n_core = ndimage.sum_labels(core, labels, idx)
    n_covered = ndimage.sum_labels(core & outline, labels, idx)
    keep = idx[(n_core > 0) & (n_covered < 0.5 * n_core)]
    return np.isin(labels, keep) if keep.size else None


def _footprint_centre(footprint: np.ndarray, resample) -> tuple[float, float]:
    """Centroid of a footprint on the output grid, in image pixels (x, y)."""
    rr, cc = np.nonzero(footprint)
    return float(resample.cols[cc].mean()), float(resample.rows[rr].mean())


#: A footprint that fills at least this fraction of its bounding box is a box release's (a cap's
#: disc fills pi/4 = 0.785, 0.81-0.84 after _gate's opening; a rectangle whose corners the
#: band-pass rounds 0.95-0.99).
BOX_FILL = 0.93


def _gate(footprint: np.ndarray, h: np.ndarray, valid: np.ndarray, resample, downslope: str,
          side: int) -> tuple[float, float] | None:
    """The gate of a box release (DESIGN: its downslope edge is the origin), in image pixels (x, y),
    or None when the footprint is not a rectangle along the image axes (a cap: its centre).

    The footprint is first opened by a square of ``side`` output pixels (about a fringe period),
    which keeps a rectangle whole and cuts the necks that join it to other parts (an intensity
    outline along the FFT's border band, where the low-pass of a darker box near the border wraps
    around); its largest part is then judged, if it is 3 ``side`` across or more both ways (a
    disc opened so fills 0.81-0.84 of its box while its radius is 1.5 ``side`` or more). Along each row of its middle half (across the slope) the gate is
    where the measured thickness falls to half the box's (its median), interpolated: the band-pass
    blurs a wall symmetrically about it, while the contour and the intensity outline lie several
    pixels out. Where the wall is not measured, the footprint's last pixel (plus half a pixel).
    The median over the rows; across the slope, the footprint's centre. QA (qa10 F7): a box
    released from x 20-80 px got its centroid, 32.5 px (26 mm) upslope of the gate.
    """
    body = ndimage.binary_opening(footprint, structure=np.ones((side, side), dtype=bool))
    labels, n = ndimage.label(body)
    if n == 0:
        return None
    body = labels == 1 + int(np.argmax(ndimage.sum_labels(body, labels, np.arange(1, n + 1))))
    rr, cc = np.nonzero(body)
    r0, r1, c0, c1 = rr.min(), rr.max(), cc.min(), cc.max()
    if min(r1 - r0, c1 - c0) + 1 < 3 * side or rr.size < BOX_FILL * (r1 - r0 + 1) * (c1 - c0 + 1):
        return None
    along_rows = downslope in ("+x", "-x")  # downslope runs along the image's rows
    t = (lambda a: a) if along_rows else (lambda a: a.T)
    fb, hv, vv = t(body), t(np.where(valid, h, np.float32(np.nan))), t(valid)
    inside = hv[fb & vv]
    half = 0.5 * float(np.median(inside)) if inside.size else np.nan
    gate = _half_edge(fb, hv, vv, half, downslope in ("+x", "+y"))
    # across the slope: the middle of both sides' edges (the outline lies out by the low-pass's
    # spread and a shadow's width on one side)
    across = 0.5 * (_half_edge(fb.T, hv.T, vv.T, half, True) + _half_edge(fb.T, hv.T, vv.T, half, False))
    step = float(resample.d)
    # output index -> image pixel: index * d + (d - 1) / 2 (as _Resampler's rows and cols)
    g, c = (v * step + (step - 1) / 2.0 for v in (gate, across))
    return (g, c) if along_rows else (c, g)


def _half_edge(fb: np.ndarray, hv: np.ndarray, vv: np.ndarray, half: float, forward: bool) -> float:
    """Median over the middle half of the rows of ``fb`` of the position (fractional column index)
    where the thickness ``hv`` falls to ``half`` at the far end of the row's footprint (``forward``:
    towards larger indices), interpolated; where the fall is not measured (``vv`` false), the
    footprint's last column plus half a column."""
    rows = np.nonzero(fb.any(axis=1))[0]
    rows = rows[len(rows) // 4: max(len(rows) // 4 + 1, 3 * len(rows) // 4)]
    n = fb.shape[1]
    edges = []
    for r in rows:
        idx = np.nonzero(fb[r])[0]
        line, ok = (hv[r], vv[r]) if forward else (hv[r][::-1], vv[r][::-1])
        last = idx.max() if forward else n - 1 - idx.min()
        above = np.nonzero(ok[:last + 1] & (line[:last + 1] >= half))[0] if np.isfinite(half) else []
        k = int(above.max()) if len(above) else -1
        if 0 <= k < n - 1 and ok[k:min(last + 2, n)].all() and line[k + 1] < half:
            e = k + (line[k] - half) / (line[k] - line[k + 1])  # the half-height crossing
        else:
            e = last + 0.5  # the wall is not measured: the footprint's edge
        edges.append(e if forward else n - 1 - e)
    return float(np.median(edges))


def _touches_unmeasured_border(mass: np.ndarray, valid: np.ndarray, band_px: int) -> bool:
    """Whether ``mass`` borders on untrusted samples that reach the image border within a band of
    ``band_px`` along it (the FFT's border band, where the joint with the opposite border spoils
    the phase): there the mass may go on to the border unseen (QA qa10 F4: a mass leaving the
    field, of the plane's colour, measured to column 239 of 256, the band beyond it NaN and no
    intensity outline: its deposit figures were lower bounds without the note)."""
    b = int(band_px)
    if b < 1 or not mass.any():
        return False
    strip = np.zeros(valid.shape, dtype=bool)
    strip[:b], strip[-b:], strip[:, :b], strip[:, -b:] = True, True, True, True
    bad = strip & ~valid
    edge = np.zeros(valid.shape, dtype=bool)
    edge[0], edge[-1], edge[:, 0], edge[:, -1] = True, True, True, True
    from_border = _regions_touching(bad, bad & edge, none=False)
    return bool((ndimage.binary_dilation(mass, structure=np.ones((3, 3), dtype=bool)) & from_border).any())


def _deposit_notes(valid: np.ndarray, outline: np.ndarray, h: np.ndarray, options: ProcessOptions, *,
                   border_band_px: int = 0, near_defects: np.ndarray | None = None) -> list[str]:
    """Notes on the last frame's mass: much of it unmeasured, or reaching the image border.

    Both make the deposit figures (from the measured thickness) describe part of the mass only; QA
    found them silent: an 8 mm cap's steep flanks masked (length 37 of 73 mm), and a mass leaving
    the field measured 27 % short. Only the outline's regions that hold measured mass count (a
    timestamp box in a corner is no mass at the border). The mass also reaches the border where it
    borders on untrusted samples connected to the border within ``border_band_px`` of it (px; 0:
    the outline alone decides). ``near_defects`` (output grid): samples within the quality mask's
    margin of pixels the defect detector masked; the note gives their share of the mass and names
    --no-defects (QA qa11 F1, F7: a grain texture and clipped crests taken for specks and glints
    blanked whole deposits while the note blamed steep flanks).
    """
    notes = []
    outline = _mass_outline(outline, h, valid, options.contour_m)
    n = int(outline.sum())
    if n < options.release_min_px:
        return notes
    lost = float((outline & ~valid).sum()) / n
    at_border = bool(outline[:2].any() or outline[-2:].any() or outline[:, :2].any() or outline[:, -2:].any())
    via_band = not at_border and _touches_unmeasured_border(outline, valid, border_band_px)
    if lost > UNMEASURED_OUTLINE_NOTE:
        # at the border a band about a fringe period deep is not measured (the FFT joins opposite borders)
        why = "the band along the image border, steep flanks, shadows, glints or light too dim" if at_border else \
            "steep flanks, shadows, glints or light too dim: fringes under half the reference's contrast"
        notes.append(f"{100 * lost:.0f} % of the last frame's mass outline is not measured ({why}): the deposit "
                     "figures cover the measured part; the 'outline' field shows the whole mass (steep flanks: "
                     f"--max-frequency-shift above {options.max_frequency_shift:g} trusts them, with larger errors)")
        by_defects = 0.0 if near_defects is None else float((outline & ~valid & near_defects).sum()) / n
        if by_defects > 0.5 * UNMEASURED_OUTLINE_NOTE:
            notes.append(f"{100 * by_defects:.0f} % of the last frame's mass outline lies within a fringe period of "
                         "pixels masked as saturated or as specks (glints, dead or hot pixels, dust; moire.defects): "
                         "if the grains are textured or brighter than the plane, --no-defects measures them (where the "
                         "crests clip over half a period or more, less exposure is the cure)")
    if at_border:
        notes.append("the mass reaches the image border in the last frame: it may go on beyond the field of view "
                     "(its length, width and runout are then lower bounds)")
    elif via_band:
        notes.append("the mass reaches the image border in the last frame, or the unmeasured band along it (where "
                     "the FFT joins the opposite borders; no intensity outline shows how far it goes): it may go on "
                     "beyond the field of view (its length, width, runout and volume are then lower bounds)")
    return notes


def _shows_mass(trusted: np.ndarray, dphi: np.ndarray, lim_rad: float) -> bool:
    """A frame shows a mass to orient or check a calibration by: 16 trusted samples beyond lim_rad."""
    return int(np.count_nonzero(trusted & (np.abs(dphi) > lim_rad))) >= 16


def _mass_sign(trusted: np.ndarray, dphi: np.ndarray, lim_rad: float) -> int:
    """Sign of the mass's phase (moire.geometry.mass_phase_sign) from 16 trusted samples standing
    lim_rad out of the frame's median, or 0: a layer filling the view stands out of nothing (QA:
    a uniform layer in the first frame was given the sign of its noise, and a right plate step
    was refused as 'thinner than the plane')."""
    return mass_phase_sign(np.where(trusted, dphi, np.nan), "calibration", min_rad=lim_rad, min_samples=16)


def _layer_direction(calibration: Any, carrier: Carrier) -> tuple[int, float | None]:
    """The sign of a positive thickness's phase and the thickness of one fringe (a 2 pi step, m) of
    a calibration, or (0, None) where it does not know them: a plate calibration knows both; a
    geometric one once its projector's side is stated (not learned later from a mass); a plate
    whose sign waits for the movie, neither. A layer over the whole field needs both
    (:func:`moire.phase.unwrap_first`)."""
    if isinstance(calibration, PlateCalibration):
        sign = int(np.sign(calibration.phase_per_m))
    elif hasattr(calibration, "side") and getattr(calibration, "side_from", "") == "given":
        sign = -int(calibration.side)  # a positive height's phase has the sign of -side (moire.geometry)
    else:
        return 0, None
    if sign == 0:
        return 0, None
    with np.errstate(all="ignore"):
        fringe = float(np.ravel(calibration.thickness(np.array([sign * 2 * np.pi], dtype=np.float32), carrier))[0])
    return (sign, fringe) if np.isfinite(fringe) and fringe > 0 else (sign, None)


def _layer_joint(coarse_shape: tuple[int, int], carrier: Carrier, image_shape: tuple[int, int],
                 band: int) -> np.ndarray:
    """Coarse samples within ``band`` of the borders across whose joint the grid does not tile.

    The FFT joins opposite borders; where the grid's phase does not run a whole number of cycles
    across the image, the joint is a jump whose band-passed ripple differs between a frame shifted
    by a uniform phase and the reference: the error grows with the shift, sin(dphi), and
    :func:`moire.phase.seam_mask` cannot see it (the phase is the same at both borders). A bare
    plane has no shift there; a layer over the whole field has (QA qa10 F5: a 4 mm layer read 4.5
    mm along the first period of the left border, vertical lines, 19.2 periods across).
    """
    bad = np.zeros(coarse_shape, dtype=bool)
    b = max(1, int(band))
    for k, n, axis in ((carrier.kx, image_shape[1], 1), (carrier.ky, image_shape[0], 0)):
        cycles = abs(k) * n
        if abs(cycles - round(cycles)) > 0.02:
            if axis == 1:
                bad[:, :b] = True
                bad[:, -b:] = True
            else:
                bad[:b] = True
                bad[-b:] = True
    return bad


def _on_the_joint(b_ref: np.ndarray, drop: float = 0.25) -> np.ndarray:
    """Coarse samples of the first row and column that the FFT's periodic joint spoils.

    Coarse sample 0 lies on pixel 0, half a pixel from the joint between the image's last and
    first pixels (the other borders' samples lie a coarse step in). Where the grid does not
    continue across the joint (a whole number of fringes does not fit the image) the analytic
    signal is a blend of both sides there: its reference modulation drops, and where it nearly
    vanishes its phase is noise (a 12 px, 10 deg grid on 384 px: modulation 0.01-0.35 of the
    sample two in, and a first column that read up to 0.33 rad, 0.64 mm, on a bare plane; rows
    above 0.35 erred by 0.013 rad at most, as did the 0.4 of a 10 px, 0 deg grid on 256 px).
    Marked where it falls below ``drop`` of the sample two in.
    """
    a = np.abs(b_ref)
    out = np.zeros(a.shape, dtype=bool)
    if min(a.shape) > 2:
        out[:, 0] = a[:, 0] < drop * a[:, 2]
        out[0, :] |= a[0, :] < drop * a[2, :]
    return out


class _Resampler:
    """Coarse demodulator grid -> output pixel grid (bilinear, cv2.warpAffine).

    Bilinear interpolation propagates NaN from any of the four coarse
    neighbours, so a pixel is finite only where its whole stencil was trusted.
    """

    def __init__(self, demod: Demodulator, decimate: int):
        import cv2

        self.cv2 = cv2
        ny, nx = demod.shape
        ny_c, nx_c = demod.coarse_shape
        d = int(decimate)
        self.rows = np.arange(ny // d) * d + (d - 1) / 2.0
        self.cols = np.arange(nx // d) * d + (d - 1) / 2.0
        sy, sx = demod.step
        # output pixel (i, j) at image pixel (j d + (d-1)/2, i d + (d-1)/2) = coarse index / step
        self.M = np.array([[d / sx, 0.0, (d - 1) / (2 * sx)], [0.0, d / sy, (d - 1) / (2 * sy)]])
        self.size = (self.cols.size, self.rows.size)
        self.d, self.step, self.coarse = d, (sy, sx), (ny_c, nx_c)
        self._st = None  # stencils of pixels(), made on first use

    def __call__(self, a: np.ndarray) -> np.ndarray:
        cv2 = self.cv2
        return cv2.warpAffine(np.ascontiguousarray(a, dtype=np.float32), self.M, self.size,
                              flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)

    def nearest(self, a: np.ndarray) -> np.ndarray:
        cv2 = self.cv2
        return cv2.warpAffine(np.ascontiguousarray(a, dtype=np.uint8), self.M, self.size,
                              flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)

    def pixels(self, hc: np.ndarray, outline_c: np.ndarray, mantissa_bits: int | None):
        """Thickness, ``valid`` and outline on the output pixel grid, in one pass (Numba).

        Parameters
        ----------
        hc : ndarray float32 (coarse)
            Thickness on the coarse grid, m, NaN where untrusted.
        outline_c : ndarray bool (coarse)
        mantissa_bits : int or None
            Float32 mantissa bits kept (see ``ProcessOptions.store_mantissa_bits``); None: all.

        Returns
        -------
        h : float32, valid : bool, outline : bool (output grid), n_valid : int
        """
        if self._st is None:
            self._st = (*_stencil(self.rows.size, self.d, self.step[0], self.coarse[0]),
                        *_stencil(self.cols.size, self.d, self.step[1], self.coarse[1]))
        y0, y1, fy, yn, x0, x1, fx, xn = self._st
        bits = 23 if mantissa_bits is None else max(0, min(23, int(mantissa_bits)))
        keep = np.uint32((0xFFFFFFFF << (23 - bits)) & 0xFFFFFFFF)
        shape = (self.rows.size, self.cols.size)
        hu = np.empty(shape, np.uint32)
        valid = np.empty(shape, np.uint8)
        outline = np.empty(shape, np.uint8)
        n = _pixels_kernel(np.ascontiguousarray(hc, dtype=np.float32), np.ascontiguousarray(outline_c, dtype=np.uint8),
                            y0, y1, fy, x0, x1, fx, yn, xn, keep, hu, valid, outline)
        return hu.view(np.float32), valid.view(bool), outline.view(bool), int(n)


def _stencil(n_out: int, d: int, step: float, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bilinear and nearest-neighbour stencils of output pixels on one axis of the coarse grid.

    Output pixel ``i`` lies at image pixel ``i d + (d - 1) / 2``, i.e. at coarse index
    ``(i d + (d - 1) / 2) / step``; beyond the last sample the edge sample is repeated (as
    cv2's BORDER_REPLICATE). Returns the lower and upper neighbours, the weight of the upper
    one, and the nearest sample.
    """
    c = (np.arange(n_out) * d + (d - 1) / 2.0) / step
    lo = np.floor(c)
    frac = (c - lo).astype(np.float32)
    lo = lo.astype(np.int64)
    near = np.clip(np.floor(c + 0.5).astype(np.int64), 0, m - 1)
    return np.clip(lo, 0, m - 1), np.clip(lo + 1, 0, m - 1), frac, near


@numba.njit(cache=True, nogil=True)
def _pixels_kernel(hc, oc, y0, y1, fy, x0, x1, fx, yn, xn, keep, hu, valid, outline):
    """The pass of :meth:`_Resampler.pixels` over the output pixels; returns the number of valid ones.

    Bilinear thickness (NaN if any of the 4 coarse neighbours is NaN, i.e. untrusted), separably:
    each coarse row interpolated along x once, then every output row is a blend of two of those
    (contiguous, vectorised). The low mantissa bits are cleared for compression (NaN stays NaN:
    its top mantissa bit is kept), valid = finite, the outline is the nearest coarse sample's.
    Serial on purpose: it runs beside the read-ahead thread's FFT, and a thread gang on a busy
    2-core machine waits for its slowest member. No fastmath: NaN must propagate.
    """
    my = hc.shape[0]
    ny, nx = hu.shape
    rows = np.empty((my, nx), np.float32)
    orows = np.empty((my, nx), np.uint8)
    for a in range(my):
        for j in range(nx):
            left = hc[a, x0[j]]
            rows[a, j] = left + fx[j] * (hc[a, x1[j]] - left)
            orows[a, j] = oc[a, xn[j]]
    row = np.empty(nx, np.float32)
    urow = row.view(np.uint32)
    n = 0
    for i in range(ny):
        r0, r1, wy = rows[y0[i]], rows[y1[i]], fy[i]
        for j in range(nx):
            row[j] = r0[j] + wy * (r1[j] - r0[j])
        for j in range(nx):
            hu[i, j] = urow[j] & keep
            ok = np.isfinite(row[j])
            valid[i, j] = ok
            n += ok
        orow = orows[yn[i]]
        for j in range(nx):
            outline[i, j] = orow[j]
    return n


#: Radius of the zero order's low-pass (local mean intensity), fraction of the carrier frequency.
_LOWPASS_FRACTION = 0.8


def _lowpass_plan(demod: Demodulator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, cols and window of the zero order in the half spectrum, for an inverse real FFT
    onto the same coarse grid as the +1 order."""
    ny, nx = demod.shape
    my, mx = demod.coarse_shape
    # Hann window out to 0.8 |k0|: reaches neither the +-1 orders (at |k0|) nor, after cropping, the
    # box's edge, and is 1.6x sharper than the +1 order's band (the outline's edges blur less)
    r = min(_LOWPASS_FRACTION * demod.carrier.frequency, 0.5 * min(my / ny, mx / nx))
    # bins past the (pruned) spectrum's end carry zero weight (r <= keep_frequency of the plan)
    last = (demod.n_spectrum or (ny if demod.carrier.real_axis == 0 else nx) // 2 + 1) - 1
    if demod.carrier.real_axis == 1:
        qy = np.fft.fftfreq(my, 1.0 / my).astype(int)
        qx = np.arange(mx // 2 + 1)
        rows, cols = np.mod(qy, ny), np.minimum(qx, last)
    else:
        qy = np.arange(my // 2 + 1)
        qx = np.fft.fftfreq(mx, 1.0 / mx).astype(int)
        rows, cols = np.minimum(qy, last), np.mod(qx, nx)
    rho = np.hypot(qx[None, :] / nx, qy[:, None] / ny) / r
    w = np.where(rho < 1.0, 0.5 * (1 + np.cos(np.pi * np.clip(rho, 0, 1))), 0.0) * (my * mx) / (ny * nx)
    return rows, cols, w.astype(np.float32)


def _lowpass(spec: np.ndarray, demod: Demodulator, plan) -> np.ndarray:
    """Local mean intensity (the zero order, low-passed) on the coarse grid, float32."""
    import scipy.fft as sfft

    rows, cols, w = plan
    box = spec[np.ix_(rows, cols)]
    box *= w
    axes = (0, 1) if demod.carrier.real_axis == 1 else (1, 0)
    return sfft.irfft2(box, s=tuple(demod.coarse_shape[a] for a in axes), axes=axes, workers=1).astype(
        np.float32, copy=False)


def _unspill(item):
    if not isinstance(item, str):
        return item
    with np.load(item) as z:
        return int(z["i"]), z["h"], z["valid"], z["outline"]


def _prefetched(frames: Iterable[np.ndarray], depth: int, work=None):
    """Iterate ``work(frame)`` for ``frames``, up to ``depth`` frames ahead in a background thread.

    Decoding a video frame or a PNG, and the frame's FFT and band-pass (``work``), run in the
    thread while the previous frame is unwrapped, masked, resampled and written: FFTs, OpenCV and
    NumPy's array loops release the GIL, so the two cores share the work. Exceptions (a corrupt
    file, a frame of the wrong size) are raised here, in order.
    """
    work = work or (lambda f: f)
    if depth <= 0:
        for f in frames:
            yield work(f)
        return
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    end = object()

    def read():
        try:
            for f in frames:
                f = work(f)
                while not stop.is_set():
                    try:
                        q.put((f, None), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put((end, None))
        except BaseException as exc:  # handed to the consumer
            q.put((end, exc))

    t = threading.Thread(target=read, name="moire-frames", daemon=True)
    t.start()
    try:
        while True:
            f, exc = q.get()
            if f is end:
                if exc is not None:
                    raise exc
                return
            yield f
    finally:
        stop.set()
        while t.is_alive():
            try:
                q.get_nowait()
            except queue.Empty:
                t.join(0.05)


def process(
    frames: Iterable[np.ndarray],
    reference: np.ndarray,
    calibration: Any,
    options: ProcessOptions,
    *,
    output: str | Path | None = None,
    carrier: Carrier | None = None,
    progress: bool = True,
    n_frames: int | None = None,
    defects: Any = None,
    parameters: dict | None = None,
    writer: Any = None,
    input_notes: Iterable[str] = (),
    frame_places: Sequence[float] | None = None,
) -> ProcessResult:
    """Turn camera frames into a thickness movie.

    Parameters
    ----------
    frames : iterable of ndarray (ny, nx)
        The movie, streamed (e.g. a ``moire.frames.FrameSource``); read once.
    reference : ndarray (ny, nx)
        The flat plane with the projected grid.
    calibration : object
        ``thickness(dphi, carrier) -> h`` (m) and ``to_dict()``; e.g.
        :class:`moire.calibrate.PlateCalibration`. If it has ``to_plane``
        (geometric calibration) the lateral displacement is corrected.
    options : ProcessOptions
    output : path, optional
        Thickness-movie file to write; None returns the movie in memory.
    carrier : Carrier, optional
        Override of the detected carrier.
    progress : bool
        tqdm progress bar on stderr.
    n_frames : int, optional
        Total for the progress bar.
    defects : callable frame -> bool mask, optional
        Pixels to mark invalid per frame (saturated, dead), e.g. from moire.defects.
    parameters : dict, optional
        Extra entries for the stored ``parameters``.
    writer : object, optional
        A sink with ``append(t, thickness, valid=..., outline=...)`` and
        ``set_attrs(**attrs)`` used instead of a file or an in-memory movie.
    input_notes : iterable of str
        Notes on how the input was read (e.g. reference images left out of the
        frames' folder), put first among the report's and the file's notes.
    frame_places : sequence of float, optional
        Each frame's place in the recording in frame intervals
        (:func:`moire.frames.frame_numbering`: a numbered folder with a frame
        missing); times are ``(place - place at release) / fps``. None: the
        frames' indices.

    Returns
    -------
    ProcessResult
    """
    from tqdm import tqdm

    options.check(n_frames)
    ref = np.asarray(reference, dtype=np.float32)
    if ref.ndim != 2:
        raise InputError(f"reference must be a 2-D grayscale image, got shape {ref.shape}")
    from moire.frames import fill_unmeasured

    # NaN pixels (dead pixels of a flat-field-corrected float image) spread over the whole transform
    # (QA qa11 F2): isolated ones are filled from their neighbours, patches masked in every frame
    ref, ref_unmeasured, ref_filled = fill_unmeasured(ref)
    carrier = carrier or detect_carrier(ref)
    radius_fraction = options.radius_fraction or default_radius_fraction(carrier)
    dec = int(options.decimate)
    if min(ref.shape) // dec < 16:
        # a release, an origin and a deposit need some samples to be told apart
        raise InputError(f"--decimate {dec} leaves {ref.shape[1] // dec} x {ref.shape[0] // dec} output samples of the "
                         f"{ref.shape[1]} x {ref.shape[0]} px frames: at most {max(1, min(ref.shape) // 16)}")
    demod = Demodulator.plan(ref.shape, carrier, radius_fraction=radius_fraction, taper=options.taper,
                             oversample=options.oversample, workers=options.workers,
                             keep_frequency=_LOWPASS_FRACTION * carrier.frequency)
    lp_plan = _lowpass_plan(demod)
    spec_ref = demod.spectrum(ref)
    b_ref = demod.from_spectrum(spec_ref)
    mean_ref = _lowpass(spec_ref, demod, lp_plan)
    amp_ref = np.abs(b_ref)
    if not np.median(amp_ref) > 0:
        raise InputError("no fringes found in the reference image")
    inv_amp_ref = (1.0 / np.maximum(amp_ref, 1e-12)).astype(np.float32)
    inv_mean_ref = (1.0 / np.maximum(mean_ref, 1e-12 + 1e-6 * float(np.max(np.abs(mean_ref))))).astype(np.float32)
    # where the reference itself shows (almost) no fringes - a dark surround beyond the plane, in the
    # frames alike - the relative modulation test passes noise (QA qa10 F8: a black band trusted at
    # -1.2..+1.0 mm, the origin put in it): an absolute floor against the lit field's fringes, over
    # regions two fringe periods across or more (the FFT's joint between a bright and a dim border
    # dips a single column to 0.07 of the lit amplitude: measured, it keeps its phase)
    sy, sx = demod.step
    step_px = float(np.sqrt(sy * sx))
    margin = max(1, int(np.ceil(carrier.period_px / step_px)))  # a fringe period, in samples
    dark = amp_ref < DARK_REFERENCE_FRACTION * np.percentile(amp_ref, 90)
    if dark.any():
        side = 2 * margin + 1
        dark = ndimage.binary_opening(dark, structure=np.ones((side, side), dtype=bool))
    # grid harmonics that the sampling folds onto the carrier (e.g. at 4 px): estimated per frame, removed
    fold = FoldCorrector.for_demodulator(demod, b_ref, min_modulation=options.min_modulation)
    if fold is None:  # an order not corrected (6, 8, 10 px): its error bounded, samples beyond it marked
        fold = FoldBound.for_demodulator(demod, b_ref, min_modulation=options.min_modulation, reference=ref)
    fold_est = None
    resample = _Resampler(demod, options.decimate)
    # the calibration's phase is normalised to the carrier's frequency (crossed axes: the grid drifts)
    freq_norm = None
    if getattr(calibration, "frequency_normalised", False):
        cy, cx = demod.centre_bin
        f_loc = local_frequency(b_ref, carrier, step=(sy, sx), demodulation=(cy / ref.shape[0], cx / ref.shape[1]))
        freq_norm = (carrier.frequency / np.clip(f_loc, 0.5 * carrier.frequency, 2.0 * carrier.frequency)).astype(
            np.float32)
    rad_per_sample = 2 * np.pi * carrier.frequency * step_px
    joint = _on_the_joint(b_ref)
    # the bands a fringe period deep along the left and right (x) and top and bottom (y) borders
    light_band_x = np.zeros(demod.coarse_shape, dtype=bool)
    light_band_x[:, :margin] = light_band_x[:, -margin:] = True
    light_band_y = np.zeros(demod.coarse_shape, dtype=bool)
    light_band_y[:margin] = light_band_y[-margin:] = True
    joint_light_frames: set[int] = set()  # frames whose border bands were left out for it
    # lateral correction of a geometric calibration works on the camera's pixel grid
    to_plane = getattr(calibration, "to_plane", None) if int(options.decimate) == 1 else None
    # a geometric calibration learns the projector's side from the first frame with mass, unless given
    oriented = not hasattr(calibration, "oriented") or getattr(calibration, "side_from", "") == "given"
    oriented_at = None  # the frame it was learned from
    # a plate calibration's sign (decided by the plate image, or by --projector-side / --plate-cycles)
    # is checked on the first frame with a mass, which is thicker than the plane: a wrongly stated
    # side read -31 mm, with exit 0
    check_sign = isinstance(calibration, PlateCalibration) or getattr(calibration, "side_from", "") == "given"
    # a layer over the whole field (no bare plane in the first frame, the paper's second set of
    # experiments): the calibration's direction and fringe place its whole cycles (QA qa10 F5)
    layer_sign, layer_fringe_m = _layer_direction(calibration, carrier)
    layer_m = None  # the layer's thickness, read in the first frame (m); None: the bare plane is in view
    later_sign = 0  # the sign the later frames' spatial unwrapping places regions by (a layer movie)
    layer_joint = None  # then: the borders' bands that the FFT's joint spoils (_layer_joint)

    prev_u = np.zeros(demod.coarse_shape, dtype=np.float32)
    prev_w = np.zeros(demod.coarse_shape, dtype=np.float32)
    fallbacks: list[dict] = []
    pending: deque = deque()
    dropped = 0  # frames spilled to disk while waiting for the release
    spill_dir = None
    first_h = None
    first_level = None  # median thickness of the first frame's trusted pixels (the plane, mostly)
    first_outline = None  # the outline of the first frame with one (the origin's candidate)
    # bare plane newly untrusted against the earlier frames: a fresh mass all NaN, without outline
    watch = None
    if options.release_frame is None or options.origin_px is None:
        watch = _PlaneWatch(margin, options.min_modulation, options.contour_m,
                            int(np.ceil(max(options.release_min_px, carrier.period_px ** 2) / (sy * sx))))
    release_lost = None  # the release frame, when only lost samples made it one
    release_change = None  # the measured change that marked the release (output grid)
    first_pit = None  # (samples, deepest m, x px, y px) of the first frame's reading below -PIT_NOTE_M
    measured_at = None  # then: the first frame with a measured change
    first_lost = None  # the part of first_outline that is lost samples only
    origin_lost = None  # (frame lost, frame with relief, fraction of the origin's footprint lost samples only)
    lost_frame = None  # the first frame whose lost samples joined first_outline
    mass0 = None  # (samples above the contour, largest thickness m) of the first frame
    origin_box = None  # (centroid, gate) when the origin is a box release's gate
    dark_frames: list[int] = []  # frames with no fringes (lights off)
    hidden = None  # (frame, fraction): the release's change lay where that frame, before it, measured nothing
    valid_prev = valid_before = None  # the previous frame's valid; valid in every frame before that
    plane_levels: dict[int, float] = {}  # frame -> the bare plane's median thickness, where off 0
    plane_seen = set()  # frames whose bare plane could be read
    release = options.release_frame
    origin = options.origin_px
    sink = writer
    writer = None
    x = y = None
    n_written = 0
    last_written = None  # (valid, outline) of the last frame written, for the notes
    last_badc = None  # the last frame's defect samples (coarse grid), for the notes
    last_lit = None  # (index, (valid, outline, h)) of the last frame written that shows fringes
    unmeasured_frames: list[tuple[int, int]] = []  # (frame, NaN pixels in holes) of frames holding such
    filled_frames: list[tuple[int, int]] = []  # (frame, isolated NaN pixels filled from their neighbours)
    kept_num = kept_den = 0
    fps = options.fps or getattr(frames, "fps", None)
    cal_dict = calibration.to_dict() if hasattr(calibration, "to_dict") else {}
    params = {
        "calibration": cal_dict,
        "carrier": carrier.to_dict(),
        "pixel_size_m": options.pixel_size_m,
        "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(options).items()},
        **(parameters or {}),
    }

    def start_writer():
        nonlocal writer, x, y
        oy, ox = resample.rows, resample.cols
        x, y = _axes(options.downslope, oy, ox, origin, options.pixel_size_m)
        kw = dict(kind="experiment", angle_deg=options.angle_deg, parameters=params, fields=("valid", "outline"))
        if sink is not None:
            writer = sink
        elif output is None:
            writer = _Collector(x, y, **kw)
        else:
            writer = MovieWriter(output, x, y, background=options.background_write, **kw)

    def emit(i, h, valid, outline):
        nonlocal n_written, last_written, last_lit
        last_written = (valid, outline, h)
        if i not in dark_frames:
            last_lit = (i, (valid, outline, h))
        if fps is None:
            t = 0.0
        elif frame_places is not None and i < len(frame_places):
            t = (frame_places[i] - frame_places[release or 0]) / fps
        else:
            t = (i - (release or 0)) / fps
        if to_plane is not None and options.store_mantissa_bits is not None and options.store_mantissa_bits < 23:
            # (without lateral correction resample.pixels cleared them already)
            # clear the low mantissa bits in place (NaN stays NaN: its high mantissa bit is kept)
            keep = np.uint32((0xFFFFFFFF << (23 - int(options.store_mantissa_bits))) & 0xFFFFFFFF)
            hv = h.view(np.uint32)
            np.bitwise_and(hv, keep, out=hv)
        writer.append(t, _orient(h, options.downslope), valid=_orient(valid, options.downslope).view(np.uint8),
                      outline=_orient(outline, options.downslope).view(np.uint8))
        n_written += 1

    bar = tqdm(total=n_frames, desc="moire process", unit="frame", file=sys.stderr, disable=not progress,
               leave=False, dynamic_ncols=True)
    try:
        i = -1
        def decode(frame):
            frame, unmeasured, n_filled = fill_unmeasured(frame)
            spec = demod.spectrum(frame)
            # from_spectrum crops a copy: spec stays intact for the zero order
            return frame, demod.from_spectrum(spec), _lowpass(spec, demod, lp_plan), (unmeasured, n_filled)

        source = frames
        if options.prefetch > 0 and not isinstance(frames, (list, tuple, np.ndarray)):
            # reading and decoding (a video, image files) in a thread of its own, ahead of the
            # transform's: decoding a 2048^2 PNG costs about two transforms, and both release the GIL
            source = _prefetched(frames, options.prefetch)
        for i, (frame, b, mean, (unmeasured, n_filled)) in enumerate(_prefetched(source, options.prefetch, decode)):
            if i == 1 and fps is None:
                raise InputError("no frame rate: give --fps (the source has none)")
            if fold is not None:
                b, fold_ok, fold_est = fold(b, prior=fold_est, frame=frame)
            w = np.angle(b * np.conj(b_ref)).astype(np.float32)
            mod = np.abs(b) * inv_amp_ref
            # a frame with no fringes (lights or projector off, a shutter frame): all of it differs from
            # the reference's intensity, and its centroid was taken as the first mass's (QA qa10 F14:
            # origin at the image centre, 46 mm off); it is no evidence of mass, nor a baseline
            frame_dark = bool(np.median(mod[~dark] if not dark.all() else mod) < DARK_REFERENCE_FRACTION)
            if frame_dark:
                dark_frames.append(i)
            # the fringes' visibility against the reference's (|A| over the local mean light, QA qa11
            # F11): a frame exposed at a third of the reference's, or grains darker than half the
            # plane, kept the phase whole but |A| / |A_ref| failed its 0.5 everywhere (0 % trusted,
            # volume -99 %); a shadow or a steep flank loses visibility, not just light. Under a tenth
            # of the reference's light (the dark-frame bound) the light is taken as that tenth
            light = mean * inv_mean_ref
            vis = (mod / np.maximum(light, np.float32(DARK_REFERENCE_FRACTION))).astype(np.float32)
            # and fringes of at least MIN_ABSOLUTE_MODULATION of the reference's: on a surface much
            # darker than the plane (a sleeve at 0.15 of its reflectance) the noise and the light's
            # edges weigh too much (QA qa11 F9: its border's wrap-around read as relief)
            lit = (vis >= options.min_modulation) & (mod >= MIN_ABSOLUTE_MODULATION) & ~dark
            lit_unfolded = lit  # (before the folded-harmonic mask: for the sign of a mass, below)
            if fold is not None:
                lit = lit & fold_ok
            badc = None
            last_badc = None  # (the last frame's: for the deposit notes)
            bad = bad_defects = None if defects is None else defects(frame)
            if n_filled:
                filled_frames.append((i, n_filled))
            if unmeasured is not None or ref_unmeasured is not None:
                nan_px = int(np.count_nonzero(unmeasured)) if unmeasured is not None else 0
                if nan_px:
                    unmeasured_frames.append((i, nan_px))
                for extra in (unmeasured, ref_unmeasured):
                    if extra is not None:
                        bad = extra if bad is None else (np.asarray(bad, dtype=bool) | extra)
            if bad is not None:
                if np.any(bad):
                    import cv2

                    badc = cv2.resize(bad.astype(np.float32), demod.coarse_shape[::-1], interpolation=cv2.INTER_AREA) > 0
                    lit = lit & ~badc
                    lit_unfolded = lit_unfolded & ~badc
                    last_badc = badc if bad is bad_defects else None if bad_defects is None or not np.any(
                        bad_defects) else cv2.resize(np.asarray(bad_defects, dtype=np.float32),
                                                     demod.coarse_shape[::-1], interpolation=cv2.INTER_AREA) > 0
            if i == 0:
                # its history is the reference (phase 0); with no bare plane in view a layer covers the
                # field: from 1.88 rad it was all NaN, beyond pi negative (QA qa10 F5)
                u, ok, rep = unwrap_first(w, lit, positive_sign=layer_sign if layer_fringe_m else 0,
                                          step_limit_rad=options.step_limit_rad, spatial=options.unwrap == "spatial")
                if rep.no_plane and rep.n_placed:
                    later_sign = layer_sign
                elif rep.no_plane and not (layer_sign and layer_fringe_m):
                    # (a layer under 1.88 rad was read from 0, with a sign of its own and the whole
                    # field's centroid for the origin)
                    what = "the thickness of one fringe" if layer_sign else "the direction of positive thickness"
                    raise InputError(f"the first frame shows no bare plane (a layer over the whole field?) and the "
                                     f"calibration does not give {what}, which a layer's whole cycles need: give "
                                     "--projector-side (or --plate-cycles), or --reference-frame 0 (thickness "
                                     "above the first frame)")
            elif options.unwrap == "spatial":
                u, ok = unwrap_spatial(w, lit, positive_sign=later_sign)
                rep = TemporalReport()
            else:
                u, ok, rep = unwrap_temporal(prev_u, prev_w, w, lit, step_limit_rad=options.step_limit_rad,
                                             positive_sign=later_sign)
            if rep.fallback:
                entry = {"frame": i, "n_fallback_px": rep.n_fallback * int(round(sy * sx)),
                         "n_unreliable_px": rep.n_unreliable * int(round(sy * sx)), "reason": rep.reason}
                if rep.where is not None and rep.where.any():
                    # the region, as a box in image pixels (X0, Y0, X1, Y1)
                    rr, cc = np.nonzero(rep.where)
                    entry["region_px"] = [int(cc.min() * sx), int(rr.min() * sy),
                                          int(min(np.ceil((cc.max() + 1) * sx), ref.shape[1])),
                                          int(min(np.ceil((rr.max() + 1) * sy), ref.shape[0]))]
                fallbacks.append(entry)
                if progress:
                    tqdm.write(f"moire: frame {i}: temporal unwrapping fell back to spatial ({rep.reason}; "
                               f"region {entry.get('region_px')})", file=sys.stderr)
            prev_u, prev_w = u, w
            q = quality_mask(vis, np.where(ok, u, np.nan), carrier_rad_per_sample=rad_per_sample,
                             min_modulation=options.min_modulation, max_frequency_shift=options.max_frequency_shift,
                             margin=margin) & ok
            # the FFT joins opposite borders: a mass near one of them spoils both (about a period deep)
            q &= ~seam_mask(u, q, margin)
            q &= ~joint
            if later_sign:
                # a layer over the whole field: its uniform shift spoils the joint's band (_layer_joint)
                if layer_joint is None:
                    layer_joint = _layer_joint(q.shape, carrier, ref.shape, margin + 1)
                q &= ~layer_joint
            # 0.3 rad: 30x the phase noise, reached by a 2 mm layer already (moire-io: at 1 rad, frames
            # of a thinner first layer were measured with the wrong sign before the orientation)
            qo, uo, lim = q, u, 0.3
            if not oriented and fold is not None and not _shows_mass(q, u, lim):
                # the mass may be marked for its folded harmonics (moire.harmonics), whose phase error
                # (at most 2 asin(|r+| + |r-|), below 1 rad) cannot turn the sign of more than 1.3 rad:
                # the sign is then taken from the phase without that mask, unwrapped on its own
                uo, qo = unwrap_spatial(w, lit_unfolded)
                lim = 1.3
            if not oriented and _shows_mass(qo, uo, lim) and _mass_sign(qo, uo, lim) != 0:
                # a geometric calibration learns the projector's side from the first frame with mass
                calibration = calibration.oriented(np.where(qo, uo, np.nan), carrier)
                oriented = True
                oriented_at = i
                params["calibration"] = calibration.to_dict()
            uc = u
            if later_sign and check_sign and q.any():
                # over a layer the mass stands out of the layer, not of 0 (which mass_phase_sign weighs
                # a layer's phase against, so that a layer alone tells no sign): a stated side or a
                # plate sign that makes the mound a hole in the layer was taken, exit 0
                uc = u - np.float32(np.median(u[q]))
            sign = _mass_sign(q, uc, 0.3) if check_sign and _shows_mass(q, uc, 0.3) else 0
            if sign != 0:
                # the sign a mass's phase has: the plate step's, or -side of a geometry (moire.geometry)
                expected = np.sign(calibration.phase_per_m) if isinstance(calibration, PlateCalibration) \
                    else -calibration.side
                if sign * expected < 0:
                    if not isinstance(calibration, PlateCalibration):
                        # QA: a wrong side stated with --geometry-mm gave a negative movie, exit 0
                        raise InputError(f"the stated --projector-side makes the mass of frame {i} thinner than "
                                         "the plane: the projector shines from the other side")
                    raise InputError(
                        f"the plate calibration makes the mass of frame {i} thinner than the plane: its step has the "
                        "wrong sign (if --projector-side or --plate-cycles was given, the projector shines from the "
                        "other side or the cycles are wrong), or the mass's edges step by more than half a fringe "
                        "(walls too steep to unwrap: a box release's; a longer fringe period or a smaller projection "
                        "angle measures them)" + (", or the reference holds relief the movie lacks (grains left on "
                                                   "the plane when it was taken: a pile there reads as a pit in "
                                                   "every frame); --reference-frame 0 avoids it" if i == 0 else ""))
                check_sign = False
            # the FFT joins opposite borders: where the light's ratio to the reference's differs between
            # them (a lamp warming on one side, daylight), the joint's step differs from the reference's
            # and its leakage into the +1 order is not cancelled (QA qa11 F4: 20 % more light across the
            # field by the last frame read up to +0.26 mm along the border, trusted, volume +10 %); after
            # the sign and orientation checks, which the bare plane there helps
            for ax, band in ((1, light_band_x), (0, light_band_y)) if not frame_dark else ():
                # (measured a period in from the border: the joint's own leakage, which a layer's
                # uniform shift changes, stays out of it)
                # over the bare plane only (trusted, under 0.3 rad): a mass near a border changes the
                # light there without any lamp
                m2 = 2 * margin
                plane = q & (np.abs(u) < np.float32(0.3))
                sl = [(np.s_[:, margin:m2], np.s_[:, -m2:-margin]), (np.s_[margin:m2], np.s_[-m2:-margin])][1 - ax]
                lo_, hi_ = (light[k][plane[k]] for k in sl)
                if min(lo_.size, hi_.size) < 0.25 * light[sl[0]].size:
                    continue
                jump = abs(float(np.log(max(float(np.median(lo_)), 1e-6) / max(float(np.median(hi_)), 1e-6))))
                if jump > JOINT_LIGHT_JUMP:
                    q &= ~band
                    joint_light_frames.add(i)
            uq = np.where(q, u, np.float32(0.0)).astype(np.float32, copy=False)
            if freq_norm is not None:
                uq = uq * freq_norm
            hc = calibration.thickness(uq, carrier)
            ratio = mean / np.maximum(mean_ref, 1e-12)
            outline_c = np.where(q, hc >= options.contour_m, (np.abs(ratio - 1.0) > options.outline_change) & ~dark)
            if frame_dark:
                outline_c = np.zeros_like(outline_c)
            if not q.all():
                # where the fringes stretch to near zero frequency (a steep lee side) they leak into
                # the mean intensity: holes in the outline there, not holes in the mass
                outline_c = ndimage.binary_fill_holes(outline_c)
            hc = np.where(q, hc, np.float32(np.nan)).astype(np.float32, copy=False)
            # one pass to the output grid; it clears the low mantissa bits too, unless the lateral
            # correction below resamples again (then emit() clears them)
            h, valid, outline, n_valid = resample.pixels(
                hc, outline_c, options.store_mantissa_bits if to_plane is None else None)
            if to_plane is not None:
                h, valid, outline = to_plane(h, valid, outline, offset_px=tuple(options.offset_px))
                valid = np.asarray(valid, bool) & np.isfinite(h)
                h = np.where(valid, h, np.nan).astype(np.float32)
                outline = np.asarray(outline, bool)
                n_valid = int(np.count_nonzero(valid))
            kept_num += n_valid
            kept_den += int(valid.size)
            if i == 0 and n_valid >= PLANE_LEVEL_MIN_FRACTION * valid.size:
                first_level = float(np.median(h[valid]))
                if later_sign:
                    layer_m = first_level
            if origin is None and layer_m is not None:
                # a layer covers the field: the mass is what stands above it (a cap resting on it) or
                # the untrusted hole it makes in the layer (a fresh cap's steep flanks), not the whole
                # field's outline, whose centroid is the image's (QA qa10 F5: 53 mm off)
                at_layer = valid & (h - np.float32(layer_m) < options.contour_m)
                above = (ndimage.binary_fill_holes(at_layer) & ~at_layer) | (valid & ~at_layer)
                lab, n_lab = ndimage.label(above, structure=np.ones((3, 3), dtype=bool))
                if n_lab:
                    sizes = np.bincount(lab.ravel())
                    above = (sizes >= options.release_min_px)[lab] & (lab > 0)
                    if np.count_nonzero(above) >= options.release_min_px:
                        origin = _footprint_centre(above, resample)
            level = _bare_plane_level(h, valid, outline, carrier.period_px / int(options.decimate))
            if level is not None:
                plane_seen.add(i)
                if abs(level) > PLANE_LEVEL_NOTE_M:
                    plane_levels[i] = level
            # release and origin
            if i == 0:
                # the first frame's measured mass (a recording that starts after the release, below)
                m0 = valid & (np.where(valid, h, np.float32(0.0)) > options.contour_m)
                mass0 = (int(np.count_nonzero(m0)), float(h[m0].max()) if m0.any() else 0.0)
                # a pit in the first frame: relief of the reference (grains left on the plane), which
                # every frame reads as a hole (QA qa11 F13: -0.73 mm, trusted, no note)
                pit = valid & (np.where(valid, h, np.float32(0.0)) < -PIT_NOTE_M)
                if int(np.count_nonzero(pit)) >= options.release_min_px:
                    rr, cc = np.nonzero(pit)
                    first_pit = (int(np.count_nonzero(pit)), float(h[pit].min()),
                                 float(resample.cols[cc].mean()), float(resample.rows[rr].mean()))
            lost = None  # bare plane newly untrusted (output grid): a fresh mass with no measurement
            if watch is not None and (release is None or origin is None):
                excused = None if fold is None else ~fold_ok
                if badc is not None:
                    # with the quality mask's margin around them: a speck's margin is no lost bare
                    # plane (QA qa11 F5: one speck's 512 px became a thin flow's origin, 18 mm off)
                    import cv2

                    near = cv2.dilate(np.ascontiguousarray(badc).view(np.uint8),
                                      cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)),
                                      iterations=margin + 1).view(bool)
                    excused = near if excused is None else excused | near
                found = watch.lost(q, None if excused is None else np.ascontiguousarray(excused, dtype=bool))
                if found is not None:
                    lost, lost_core = (resample.nearest(a.view(np.uint8)).astype(bool) for a in found)
            if first_h is None and release is None:  # only the release detection needs them
                first_h = np.where(valid, h, np.float32(0.0))
                first_valid = valid
                # a diamond of radius one period (cross iterated, as ndimage's default), outside = 0
                import cv2

                first_outline_band = cv2.dilate(
                    np.ascontiguousarray(outline).view(np.uint8), cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)),
                    iterations=max(1, int(np.ceil(carrier.period_px / int(options.decimate)))),
                    borderType=cv2.BORDER_CONSTANT, borderValue=0).view(bool)
            if release is None or (release_lost is not None and measured_at is None):
                # measured change where both frames are trusted (a pixel trusted now but not in the
                # first frame, e.g. on a steep flank whose modulation flickers, is no evidence of
                # motion), or a change of intensity where the phase is not trusted (a thick cap)
                both = valid & first_valid
                changed = both & (np.abs(np.where(both, h, np.float32(0.0)) - first_h) > options.release_threshold_m)
                # the outline grown where the phase cannot tell (untrusted in either frame) and
                # beyond a band of one fringe period around the first outline: the intensity test
                # flickers with the sensor noise along edges of low contrast (a thin rim, a shadow)
                changed |= outline & ~first_outline_band & ~both
                measured = int(changed.sum()) >= options.release_min_px
                if release is not None:  # the release rests on lost samples: when is a change measured?
                    if measured:
                        measured_at = i
                elif measured or lost is not None:
                    # or the bare plane newly lost (_PlaneWatch: a region a fringe period across or more)
                    release = i
                    if measured:
                        release_change = changed.copy()
                    if not measured:
                        release_lost = i
                    elif valid_before is not None:
                        # QA (qa10 F13): at 5 px the fresh mound was masked whole in its first frame (the
                        # harmonic correction cannot resolve it, which the lost test leaves aside) and
                        # t = 0 came a frame late, silently
                        n_hid = int(np.count_nonzero(changed & ~valid_prev & valid_before))
                        if n_hid >= 0.5 * int(np.count_nonzero(changed)):
                            hidden = (i - 1, n_hid / max(int(np.count_nonzero(changed)), 1))
                if release is None or (release_lost is not None and measured_at is None):
                    # each pixel's baseline is its first trusted value: a resting mass untrusted in
                    # the first frame (QA: at 4-5 px, the whole cap while the harmonic estimate
                    # settles) is compared with the frame that first measured it, not left to the
                    # intensity test, which noise moves a frame either way
                    newly = valid & ~first_valid
                    if newly.any():
                        first_h = np.where(newly, h, first_h)
                        first_valid = first_valid | newly
            if watch is not None and (release is None or i < release) and not frame_dark:
                watch.add(q, vis, hc)  # an earlier frame for the next ones' lost samples
            if release is None and not frame_dark:
                valid_before = None if valid_prev is None else (
                    valid_prev.copy() if valid_before is None else valid_before & valid_prev)
                valid_prev = valid
            # the lost regions that the outline does not cover (grains of the plane's colour, no
            # shadow) stand for the mass in the origin's footprint; where it covers them it decides
            lost_alone = None if origin is not None or lost is None else _lost_alone(lost, lost_core, outline)
            seen = outline if lost_alone is None else outline | lost_alone
            if origin is None and layer_m is None and seen.sum() >= options.release_min_px:
                # centre of the mass's footprint in the first frame with mass (a cap's centre): that
                # frame's outline regions that the first frame with measured relief shows to be mass
                # (QA: a camera's burned-in timestamp, an intensity change with no relief, pulled the
                # origin 17-41 px; a fresh thick cap is all outline and no trusted relief)
                if first_outline is None:
                    first_outline = seen.copy()
                    first_lost = np.zeros_like(seen) if lost_alone is None else lost_alone.copy()
                    lost_frame = None if lost_alone is None else i
                else:  # regions that appear later join as they first appear (a cap after a timestamp)
                    new = seen & ~_regions_touching(seen, first_outline, none=False)
                    first_outline |= new
                    if lost_alone is not None and (new & lost_alone).any():
                        first_lost |= new & lost_alone
                        lost_frame = i if lost_frame is None else lost_frame
                relief = _mass_outline(seen, h, valid, options.contour_m, fallback=False)
                if lost_alone is not None:
                    relief = relief | lost_alone  # lost bare plane is mass (_PlaneWatch)
                if relief.sum() >= options.release_min_px:
                    footprint = _regions_touching(first_outline, relief)
                    origin = _footprint_centre(footprint, resample)
                    gate = _gate(footprint, h, valid, resample, options.downslope,
                                 2 * int(np.ceil(carrier.period_px / int(options.decimate) / 2)) + 1)
                    if gate is not None:
                        origin_box = (origin, gate)
                        origin = gate
                    n_lost = int(np.count_nonzero(footprint & first_lost))
                    if n_lost:
                        origin_lost = (lost_frame, i, n_lost / max(int(np.count_nonzero(footprint)), 1))
            if writer is None and release is not None and origin is not None:
                start_writer()
                while pending:
                    emit(*_unspill(pending.popleft()))
            if writer is None:
                pending.append((i, h, valid, outline))
                if len(pending) > options.max_pre_release_in_memory:
                    # spill the oldest held frame that is still in memory
                    for k, item in enumerate(pending):
                        if not isinstance(item, str):
                            break
                    if spill_dir is None:
                        spill_dir = tempfile.TemporaryDirectory(prefix="moire-pending-")
                    fn = os.path.join(spill_dir.name, f"{item[0]}.npz")
                    np.savez(fn, i=item[0], h=item[1], valid=item[2], outline=item[3])
                    pending[k] = fn
                    dropped += 1
            else:
                emit(i, h, valid, outline)
            bar.update(1)
        if i < 0:
            raise InputError("no frames to process")
        notes = list(input_notes)
        folded = fold_note(carrier, fold_est, radius_fraction=radius_fraction, bounded=isinstance(fold, FoldBound))
        if folded:
            notes.append(folded)
        if options.release_frame is not None and options.release_frame > i:
            # a source that does not know its length (a video) is checked once read
            raise InputError(f"--release-frame {options.release_frame} is not a frame of the movie (0..{i})")
        if isinstance(calibration, SignPendingCalibration):
            # a plate calibration waiting for the movie to tell its sign, and no frame showed a mass
            raise InputError(f"{calibration.reason}; and no frame of the movie shows a mass to tell the sign by")
        final = calibration.to_dict() if hasattr(calibration, "to_dict") else {}
        for pm in final.get("plates", []):
            if pm.get("cycles_from") == "plates":  # the image could not decide; the other plates did
                notes.append(f"plate of {pm.get('thickness_m', float('nan')) * 1e3:g} mm: its whole cycles were taken "
                             "from the other plates' factor (its own image could not tell them)")
            elif pm.get("cycles_from") == "given" and "image_phase_rad" in pm:
                # obeyed, but the image's edges decide another step: a count or side off by one?
                notes.append(f"plate of {pm['thickness_m'] * 1e3:g} mm: the step given by --plate-cycles / "
                             f"--projector-side, {pm['phase_rad']:+.2f} rad, was used, but the plate image's edges "
                             f"show {pm['image_phase_rad']:+.2f} rad (thicknesses {pm['image_phase_rad'] / pm['phase_rad']:.2f} times "
                             "what the image implies)")
            elif pm.get("cycles_from") == "given" and pm.get("image_checked") is False:
                # the image cannot confirm it (its edges out of view): a count off by one is a factor 2-3x
                notes.append(f"plate of {pm['thickness_m'] * 1e3:g} mm: its step, {pm['phase_rad']:+.2f} rad, rests "
                             "on the stated --plate-cycles / --projector-side alone (the plate image's edges cannot "
                             "confirm it); a count off by one scales every thickness by 2-3x")
            elif pm.get("cycles_from") == "movie":
                notes.append(f"plate of {pm.get('thickness_m', float('nan')) * 1e3:g} mm: the sign of its step "
                             f"({pm.get('phase_rad', float('nan')):+.2f} rad) was taken from the first frame with a mass")
        c = final.get("curvature_per_m", 0.0)
        h_max = max((pm.get("thickness_m", 0.0) for pm in final.get("plates", [])), default=0.0)
        if c < 0 and -c * h_max > NEGATIVE_CURVATURE_NOTE:
            # c = 1 / L: a fit with the pupils below the plane is not a set-up; within the refusal's
            # bound it still fits, but a plate's thickness label or harmonics bias its steps (QA:
            # labels 10 % off gave 1/c of -0.25 to -0.35 m and thickness errors of 3-7 %)
            notes.append(f"the plates' crossed-axes fit puts the pupils {-1 / c:.2f} m below the plane (1/c): a "
                         "plate's thickness may be a few per cent off, or harmonics of the grid bias its steps")
        if getattr(calibration, "side_from", "") == "image":
            side = side_name((np.cos(carrier.direction_rad) * calibration.side,
                              np.sin(carrier.direction_rad) * calibration.side))
            if oriented_at is None:
                # QA: a 0.8 mm mass never reached 0.3 rad and was measured -0.56 mm throughout
                notes.append(f"the projector's side was not learned (no frame's phase change reached 0.3 rad): the "
                             f"thicknesses assume --projector-side {side}; give the right one if the mass reads negative")
            elif calibration.side != 1 and oriented_at > (release or 0):
                notes.append(f"frames {release or 0}-{oriented_at - 1} were converted before frame "
                             f"{oriented_at} showed the projector's side: their thicknesses have the wrong sign; "
                             f"rerun with --projector-side {side}")
        if plane_levels:
            # QA: the camera jolted by 0.3 px at the release: the plane read -0.34 mm from there on,
            # the deposit's volume came out negative; a reference 0.3 px off: +0.34 mm throughout
            ks = sorted(plane_levels)
            lv = [plane_levels[k] * 1e3 for k in ks]
            notes.append(f"the bare plane around the mass reads {min(lv):+.2f} to {max(lv):+.2f} mm in {len(ks)} of "
                         f"the {len(plane_seen)} frames where it is in view (median; first frame {ks[0]}): the reference "
                         "is not registered with those frames (the camera or the projector moved, the grid drifted), "
                         "or a layer thinner than the contour covers the plane; their thicknesses are offset by as much")
        if layer_m is not None:
            # no bare plane in the first frame: its whole cycles are an assumption (QA qa10 F5)
            notes.append(f"the first frame reads {layer_m * 1e3:+.2f} mm over most of its trusted area (median) with no "
                         "bare plane in view: a layer on the plane (or a reference not registered with the movie, "
                         "which offsets every thickness); its whole cycles were taken to make it between 0 and one "
                         f"fringe's thickness, {layer_fringe_m * 1e3:.2f} mm: a layer thicker by a whole fringe "
                         f"({(layer_m + layer_fringe_m) * 1e3:.2f} mm) would read the same; the origin is the centre "
                         "of the first relief above it")
        elif 0 not in plane_seen and first_level is not None and abs(first_level) > PLANE_LEVEL_NOTE_M:
            # the first frame is mostly bare plane (h = 0) unless a layer covers it: a reference shifted
            # by a fraction of a fringe against the movie (the camera or the grid moved; QA: 0.3 px at a
            # 10 px period read +0.34 mm everywhere, with every sample trusted) offsets every thickness
            notes.append(f"the first frame reads {first_level * 1e3:+.2f} mm over most of its trusted area (median): a "
                         "layer on the plane, or a reference not registered with the movie (camera or projector "
                         "moved, the grid drifted), which offsets every thickness; --reference-frame 0 takes the "
                         "reference from the movie itself")
        if getattr(calibration, "to_plane", None) is not None and to_plane is None:
            notes.append("lateral correction of the geometric calibration skipped (decimated grid)")
        if release is None:
            release = 0
            notes.append(f"no release detected (no change of {options.release_threshold_m * 1e3:g} mm over "
                         f"{options.release_min_px} px): t = 0 at the first frame; --release-frame states it, "
                         "--release-threshold-mm lowers the threshold for thin flows")
        if options.release_frame is None and release == 1 and mass0 is not None and \
                options.release_min_px <= mass0[0] < 0.5 * resample.rows.size * resample.cols.size:
            # QA (qa10 F10): frames 3-11 of a movie, the mound flowing from the first one, got t = 0 at
            # frame 1 and the origin at the frame-0 mass (times 0.2 s early, origin 4 px off), silently
            notes.append(f"the first frame already shows a mass ({mass0[0]} px above the {options.contour_m * 1e3:g} mm "
                         f"contour, up to {mass0[1] * 1e3:.1f} mm) that changes from the next frame on: if the "
                         "recording started after the release, every time is early by at least a frame interval "
                         "and the origin (the centre of the first frame's mass) is not the release point; "
                         "--release-frame and --origin-px state them (a mass resting in the first frame and "
                         "released just after it gives the same picture)")
        dark_fraction = float(np.count_nonzero(dark)) / dark.size
        if dark_fraction > 0.01:
            notes.append(f"{100 * dark_fraction:.0f} % of the field shows (almost) no fringes in the reference (under "
                         f"{DARK_REFERENCE_FRACTION:g} of the lit field's fringe amplitude: a dark surround, the "
                         "plane's edge, a wall): not measured; --roi leaves it out")
        if hidden is not None and options.release_frame is None:
            k, frac = hidden
            notes.append(f"t = 0 is frame {k + 1}, but {100 * frac:.0f} % of the change it measures lay in samples that "
                         f"frame {k} did not measure while the frames before it measured the bare plane there (masked "
                         "as unresolved harmonics, defects, or too steep): the release may be frame "
                         f"{k}; --release-frame states it")
        def where_(ref_n, per_frame):
            ks = [k for k, _ in per_frame]
            shown = ", ".join(str(k) for k in ks[:8]) + (", ..." if len(ks) > 8 else "")
            parts = ([f"the reference ({ref_n} px)"] if ref_n else []) + (
                [f"{len(ks)} frame(s) ({shown}; up to {max(n for _, n in per_frame)} px)"] if ks else [])
            return " and ".join(parts)

        if ref_filled or filled_frames:
            notes.append(f"isolated pixels with no value (NaN or infinite: dead pixels of a corrected float image) "
                         f"in {where_(ref_filled, filled_frames)} were filled from their neighbours along the "
                         "fringes (a phase error under 0.01 rad) and measured")
        if unmeasured_frames or ref_unmeasured is not None:
            n_ref = 0 if ref_unmeasured is None else int(np.count_nonzero(ref_unmeasured))
            notes.append(f"patches of pixels with no value (NaN or infinite) in {where_(n_ref, unmeasured_frames)}: "
                         "not measured, with one to two fringe periods around them")
        if first_pit is not None:
            n_pit, deep, px_, py_ = first_pit
            notes.append(f"the first frame reads below the plane, down to {deep * 1e3:.2f} mm over {n_pit} px around "
                         f"image pixel ({px_:.0f}, {py_:.0f}): the reference likely holds relief the movie lacks "
                         "(grains left on the plane when it was taken), read as a pit in every frame; take the "
                         "reference again, or --reference-frame 0")
        if joint_light_frames:
            ks = sorted(joint_light_frames)
            shown = ", ".join(str(k) for k in ks[:8]) + (", ..." if len(ks) > 8 else "")
            notes.append(f"in {len(ks)} frame(s) ({shown}) the light changed from the reference's differently at "
                         f"opposite image borders (by more than {100 * JOINT_LIGHT_JUMP:.0f} %: a lamp warming on one "
                         "side, daylight): the band a fringe period deep along those borders, which the FFT joins, "
                         "is not measured there")
        if dark_frames:
            shown = ", ".join(str(k) for k in dark_frames[:8]) + (", ..." if len(dark_frames) > 8 else "")
            notes.append(f"{len(dark_frames)} frame(s) show no fringes (under {DARK_REFERENCE_FRACTION:g} of the "
                         f"reference's fringe amplitude: lights or projector off, a shutter frame, a stray image): "
                         f"{shown}; not measured, and no evidence of mass for the release or the origin")
        if origin_box is not None and options.origin_px is None:
            (cx_, cy_), (gx_, gy_) = origin_box
            d_m = float(np.hypot(gx_ - cx_, gy_ - cy_)) * options.pixel_size_m
            notes.append(f"the first mass's footprint is a rectangle (a box release): the origin is its gate, the "
                         f"downslope edge, at image pixel ({gx_:.1f}, {gy_:.1f}), {d_m * 1e3:.1f} mm from the "
                         f"footprint's centre ({cx_:.1f}, {cy_:.1f}), where its wall falls to half the box's thickness "
                         "(where the wall is not measured, the outline's edge, a few pixels out); --origin-px "
                         "states it")
        if release_lost is not None and options.release_frame is None:
            # QA (qa10 F1): a fresh mass as bright as the plane, wholly untrusted in its first frames,
            # moved t = 0 to the frame that measured it (0.1-0.2 s late), silently
            later = (f"frame {measured_at} is the first to measure one" if measured_at is not None
                     else "no frame measures one")
            notes.append(f"t = 0 (frame {release_lost}) rests on untrusted samples only: there the bare plane of the "
                         "earlier frames turned untrusted (a fresh mass too steep to unwrap, of the plane's colour, "
                         f"casting no shadow), with no measured change of {options.release_threshold_m * 1e3:g} mm "
                         f"over {options.release_min_px} px ({later}); --release-frame states it")
        if origin_lost is not None and options.origin_px is None:
            fl, _, frac = origin_lost
            notes.append(f"the origin rests {'wholly' if frac > 0.99 else f'{100 * frac:.0f} %'} on untrusted samples: "
                         f"the region of bare plane that turned untrusted in frame {fl}, with no thickness or "
                         "intensity outline of the mass there (its centre is the mass's to within about a fringe "
                         "period); --origin-px states it")
        if origin is None and first_outline is not None:
            origin = _footprint_centre(first_outline, resample)  # no frame showed relief: the outline alone
        if origin is None and release_change is not None and options.release_frame is None:
            # a thin flow, under the contour in every frame, whose release the lowered threshold found:
            # the change that marked it is the first mass (QA qa11 F5: the image centre, or a speck)
            lab, n_lab = ndimage.label(release_change, structure=np.ones((3, 3), dtype=bool))
            if n_lab:
                big = np.bincount(lab.ravel())[1:]
                region = lab == (1 + int(np.argmax(big)))
                origin = _footprint_centre(region, resample)
                notes.append(f"no mass above the {options.contour_m * 1e3:g} mm contour: the origin is the centre of "
                             f"the change that marked the release (frame {release}, above "
                             f"{options.release_threshold_m * 1e3:g} mm over {int(region.sum())} px); --origin-px "
                             "states it")
        if origin is None:
            origin = ((demod.shape[1] - 1) / 2.0, (demod.shape[0] - 1) / 2.0)
            notes.append(f"no mass detected (nothing above the {options.contour_m * 1e3:g} mm contour): origin at "
                         "the image centre; --origin-px states it")
        if writer is None:
            start_writer()
        while pending:
            emit(*_unspill(pending.popleft()))
        # the FFT's border band: the seam's margin and the quality mask's erosion, about 2 periods deep
        near_defects = None
        if last_badc is not None and last_written is not None:
            import cv2

            # the quality mask's margin around the defect samples (a diamond of `margin` samples)
            grown = cv2.dilate(np.ascontiguousarray(last_badc).view(np.uint8),
                               cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)), iterations=margin)
            near_defects = resample.nearest(grown).astype(bool)
            if to_plane is not None:
                near_defects = None  # (the geometric correction moves samples: not mapped, no note)
        # the deposit is the last frame with fringes: lights or projector switched off before the
        # camera stopped gave NaN figures and a volume of 0 (QA qa11 F8)
        deposit = last_written
        if last_lit is not None and last_lit[0] != i:
            deposit = last_lit[1]
            near_defects = None  # (the defect samples are the last frame's)
            notes.append(f"the deposit figures (the file's attributes) are those of frame {last_lit[0]}, the last "
                         f"that shows fringes (frames {last_lit[0] + 1}-{i} show none)")
        notes += _deposit_notes(*deposit, options, border_band_px=int(np.ceil(
            3 * carrier.period_px / int(options.decimate))), near_defects=near_defects) \
            if deposit is not None else []
        report = {
            "carrier": carrier.to_dict(),
            "n_frames_read": i + 1,
            "n_frames_written": n_written,
            "release_frame": int(release),
            "origin_px": [float(origin[0]), float(origin[1])],
            "downslope": options.downslope,
            "temporal_fallback_frames": fallbacks,
            "kept_fraction": kept_num / max(kept_den, 1),
            "pre_release_frames_spilled": dropped,
            "notes": notes,
            "fps": fps,
        }
        # the deposit figures of the last frame (the thickness movie's root attributes, as a
        # simulation's; an experiment has no time to rest of its own: NaN)
        figures = {} if deposit is None else deposit_figures(
            _orient(deposit[2], options.downslope), x, y, contour_m=options.contour_m)
        report["deposit"] = figures
        writer.set_attrs(release_frame=int(release), origin_px=[float(origin[0]), float(origin[1])],
                         temporal_fallback_frames=fallbacks, kept_fraction=report["kept_fraction"],
                         pre_release_frames_spilled=dropped, notes="; ".join(notes), downslope=options.downslope,
                         **figures)
        if sink is not None:
            return ProcessResult(movie=None, path=None, report=report)
        if output is None:
            return ProcessResult(movie=writer.movie(), path=None, report=report)
        path = writer.close()
        return ProcessResult(movie=None, path=Path(path), report=report)
    except BaseException as exc:
        if isinstance(writer, MovieWriter):
            writer.abort(f"{type(exc).__name__}: {exc}", keep=False)
        raise
    finally:
        bar.close()
        if spill_dir is not None:
            spill_dir.cleanup()
