"""Calibration from the set-up's geometry: the parallel-axes fringe-projection layout.

Layout (Takeda & Mutoh 1983, their parallel-optical-axes geometry; Cobelli et
al. 2009, Exp. Fluids 46; Maurel et al. 2009): the camera and projector pupils
lie in one plane parallel to the reference plane, at distance L from it, their
optical axes both normal to the plane and separated by D. The projected
grating has the same frequency f0 (cycles per metre) on every plane parallel to
the reference, and a point of the surface at height h seen by a camera pixel
carries the phase of the grating shifted by

    dphi = -w0 D h / (L - h),       w0 = 2 pi f0,                       (1)

whatever the pixel's position. Inverting (1) gives the exact relation

    h = L dphi / (dphi - w0 D).                                          (2)

Only the component of the pupils' separation along the fringes' wave vector
(the carrier direction, normal to the lines) moves the phase, so D is measured
along the carrier direction: lines may run in any direction. f0 comes from the
reference's carrier (cycles per pixel, :class:`moire.fringe.Carrier`) divided by
the pixel size on the plane.

Lateral displacement: the camera is a central projection, so the pixel whose
line of sight meets the reference plane at distance r from the camera's
optical axis sees the surface point at distance r (1 - h/L): it is shifted by
r h / L towards the axis. :meth:`GeometryCalibration.to_plane` resamples the
heights measured per pixel onto the regular grid of the reference plane.

Sign: which way the phase moves depends on which side of the camera the
projector sits along the carrier direction, and the carrier's sign (which of
the +-k peaks is the "+1 order") is a convention of the carrier detector.
``side = +1`` means the projector is displaced by +D along the carrier's
direction (then a positive height gives a negative dphi, eq. 1), ``side = -1``
the other way; :meth:`GeometryCalibration.oriented` picks it from a frame with
mass on the plane (heights of a granular layer are positive).

The plate's linear factor: a plate of thickness h_p gives dphi_p by (1); the
linear calibration h_lin = dphi h_p / dphi_p then differs from (2) by

    h_lin - h = h (h - h_p) / (L - h),                                   (3)

exact for this layout (:func:`linear_factor_error`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any, Protocol

import numpy as np

from moire.movie import InputError

__all__ = [
    "CarrierLike",
    "GeometryCalibration",
    "geometry_from_mm",
    "carrier_w0",
    "linear_factor_error",
    "max_linear_factor_error",
    "linear_plate_heights",
    "mass_phase_sign",
]


class CarrierLike(Protocol):
    """What this module needs of :class:`moire.fringe.Carrier` (cycles per pixel)."""

    kx: float
    ky: float


def carrier_w0(carrier: CarrierLike, pixel_size_m: float) -> float:
    """Angular fringe frequency on the reference plane, w0 = 2 pi f0 (rad/m).

    Parameters
    ----------
    carrier : Carrier
        Carrier wave vector (kx, ky) in cycles per pixel.
    pixel_size_m : float
        Size of one camera pixel on the reference plane (m).

    Returns
    -------
    float
        w0 in rad/m; f0 = |k| / pixel size, in any direction of the lines.
    """
    k = math.hypot(float(carrier.kx), float(carrier.ky))
    if not (k > 0.0 and math.isfinite(k)):
        raise InputError(f"carrier frequency must be positive, got kx={carrier.kx}, ky={carrier.ky} cycles/px")
    return 2.0 * math.pi * k / pixel_size_m


def linear_factor_error(h: np.ndarray | float, h_plate_m: float, L_m: float) -> np.ndarray | float:
    """Error of the plate's linear factor in the parallel-axes layout, eq. (3).

    Parameters
    ----------
    h : array_like
        True heights (m).
    h_plate_m : float
        Thickness of the calibration plate (m).
    L_m : float
        Pupils-to-plane distance (m).

    Returns
    -------
    array_like
        h_lin - h (m): zero at h = 0 and h = h_p, negative in between (at most
        about h_p**2 / (4 L) in size), growing like h**2 / L beyond the plate.
    """
    h = np.asarray(h, dtype=np.float64)
    out = h * (h - h_plate_m) / (L_m - h)
    return out if out.ndim else float(out)


def max_linear_factor_error(h_max_m: float, h_plate_m: float, L_m: float) -> float:
    """Largest |eq. (3)| over heights 0..h_max (m): is the plate's linear factor good enough?

    Compare it with the accuracy needed: for L = 0.8 m and a 10 mm plate it is
    0.031 mm for heights up to 5 mm, but 0.78 mm for a 30 mm thick cap.
    """
    hs = np.linspace(0.0, h_max_m, 2001)
    return float(np.max(np.abs(linear_factor_error(hs, h_plate_m, L_m))))


def linear_plate_heights(dphi: np.ndarray, dphi_plate: float, h_plate_m: float) -> np.ndarray:
    """Heights from the plate's linear factor, h = dphi h_p / dphi_p (m); what eq. (3) compares."""
    return np.asarray(dphi, dtype=np.float64) * (h_plate_m / dphi_plate)



def mass_phase_sign(dphi: np.ndarray, what: str = "calibration", *, min_rad: float = 0.0,
                    min_samples: int = 1) -> int:
    """Sign (+1 or -1) of the phase of the granular mass in a frame's phase difference.

    A mass is thicker than the bare plane, so this sign is the sign of the phase-to-thickness
    factor. The mass is where ``dphi`` stands out of the frame's median (6 robust standard
    deviations, and ``min_rad``); summing the signed excess weighs it by its phase, so a few
    outliers of either sign do not decide. The median is the bare plane's phase where the plane
    fills most of the view (robust to a reference a little off the movie); where a layer fills
    the view it is the layer's, and what stands out of it (the bands along the image's borders)
    has no sign to tell until a mass arrives. With ``min_samples`` above 1, 0 is returned (ask a
    later frame) when fewer than ``min_samples`` samples stand out, or when their excess is
    under a quarter of the phase against the reference's plane (0) summed the same way (a layer:
    0.55 rad on 4000 samples against -0.35 rad on 40).

    Parameters
    ----------
    dphi : ndarray
        Phase difference of a frame with a mass on the plane, rad (NaN where not measured).
    what : str
        Named in the error message.
    min_rad : float
        Smallest excess over the median that counts as mass, rad.
    min_samples : int
        Fewest samples of mass for a sign; below it 0 (with the default 1: an InputError).

    Raises
    ------
    InputError
        No measured phase, or (``min_samples`` = 1) no phase change to tell the sign by.
    """
    d = np.asarray(dphi, dtype=np.float64)
    d = d[np.isfinite(d)]
    if d.size == 0:
        raise InputError(f"{what}: no measured phase to orient the calibration by")
    med = float(np.median(d))
    noise = 1.4826 * float(np.median(np.abs(d - med)))
    ex = d - med
    lim = max(6.0 * noise, min_rad, 1e-6)
    big = np.abs(ex) > lim
    total = float(np.sum(ex[big]))
    if np.count_nonzero(big) < max(min_samples, 1) or total == 0.0:
        if min_samples > 1:
            return 0
        raise InputError(f"{what}: the frame shows no phase change to orient the calibration by")
    if min_samples > 1:
        if abs(total) < 0.25 * abs(float(np.sum(d[np.abs(d) > lim]))):
            return 0
    return 1 if total > 0 else -1


@dataclass(frozen=True)
class GeometryCalibration:
    """Phase-to-height calibration from the parallel-axes geometry, eqs. (1)-(2).

    Parameters
    ----------
    L_m : float
        Distance from the camera and projector pupils to the reference plane (m).
    D_m : float
        Separation of the pupils along the carrier direction (m), > 0.
    pixel_size_m : float
        Size of one camera pixel on the reference plane (m).
    axis_x_px, axis_y_px : float
        Where the camera's optical axis meets the reference plane, in
        full-frame pixel coordinates (column, row); usually the image centre.
    side : {+1, -1}
        +1 if the projector is displaced by +D along the carrier's direction,
        -1 if by -D (see :meth:`oriented`).
    side_from : {"image", "given"}
        "image": ``side`` is learned from the first frame with mass (:meth:`oriented`);
        "given": stated (:meth:`with_projector_side`), and kept.

    Notes
    -----
    Shares with moire-core's ``PlateCalibration`` the protocol
    ``thickness(dphi, carrier) -> h`` and ``to_dict()``; in addition
    ``to_plane(h, ...)`` corrects the lateral displacement and
    ``phase_of_height`` / ``phase_map`` are the forward model for renderers.
    """

    L_m: float
    D_m: float
    pixel_size_m: float
    axis_x_px: float
    axis_y_px: float
    side: int = 1
    side_from: str = "image"

    kind = "geometry"

    def __post_init__(self) -> None:
        for name in ("L_m", "D_m", "pixel_size_m", "axis_x_px", "axis_y_px"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(float(v)):
                raise InputError(f"geometry: {name} must be a finite number, got {v!r}")
        if self.L_m <= 0:
            raise InputError(f"geometry: L (pupils to plane) must be > 0, got {self.L_m * 1e3:g} mm")
        if self.D_m <= 0:
            raise InputError(f"geometry: D (pupil separation) must be > 0, got {self.D_m * 1e3:g} mm")
        if self.pixel_size_m <= 0:
            raise InputError(f"geometry: pixel size must be > 0, got {self.pixel_size_m * 1e3:g} mm")
        if self.side not in (1, -1):
            raise InputError(f"geometry: side must be +1 or -1, got {self.side!r}")
        if self.side_from not in ("image", "given"):
            raise InputError(f"geometry: side_from must be 'image' or 'given', got {self.side_from!r}")

    # -- phase <-> height ----------------------------------------------------------
    def w0(self, carrier: CarrierLike) -> float:
        """Angular fringe frequency on the plane (rad/m) from the carrier."""
        return carrier_w0(carrier, self.pixel_size_m)

    def phase_of_height(self, h: np.ndarray | float, carrier: CarrierLike) -> np.ndarray:
        """Forward model, eq. (1): dphi = -w0 D h / (L - h) (rad) for heights h (m) seen by a pixel.

        Raises InputError for heights at or above L.
        """
        h = np.asarray(h, dtype=np.float64)
        if np.any(h[np.isfinite(h)] >= self.L_m):
            raise InputError(f"geometry: heights reach L = {self.L_m * 1e3:g} mm (pupils to plane)")
        return -self.side * self.w0(carrier) * self.D_m * h / (self.L_m - h)

    def thickness(self, dphi: np.ndarray, carrier: CarrierLike) -> np.ndarray:
        """Exact heights from phase differences, eq. (2): h = L dphi / (dphi - w0 D) (m).

        Parameters
        ----------
        dphi : ndarray
            Unwrapped phase difference angle(A conj(A_ref)) (rad), NaN where
            not measured.
        carrier : Carrier
            The reference's carrier (cycles per pixel).

        Returns
        -------
        ndarray of float32
            Heights at each pixel (m), not yet moved laterally (see
            :meth:`to_plane`).

        Raises
        ------
        InputError
            Phases at or beyond the pole dphi = w0 D of eq. (2): they would
            mean heights at or above the pupils, so L (or D, or the pixel
            size) is wrong for this recording.
        """
        d = np.asarray(dphi, dtype=np.float64)
        wd = self.side * self.w0(carrier) * self.D_m
        # Physical heights 0 <= h < L map onto dphi/wd in (-inf, 0]; small positive
        # values are noise around h = 0 and give small negative heights. Reaching
        # dphi/wd >= 1 means h >= L or infinite.
        # ratio <= -1 means h >= L/2 and ratio >= 1/2 means h <= -L: no layer
        # on a plane is that thick, so the geometry given must be wrong.
        ratio = d / wd
        fin = np.isfinite(ratio)
        bad = fin & ((ratio >= 0.5) | (ratio <= -1.0))
        if np.any(bad):
            worst = float(np.max(np.abs(d[bad])))
            raise InputError(
                f"geometry: phase differences up to {worst:.3g} rad imply heights of L/2 or more with "
                f"L = {self.L_m * 1e3:g} mm, D = {self.D_m * 1e3:g} mm: L is below the measured heights "
                f"or D or the pixel size is wrong"
            )
        h = self.L_m * d / (d - wd)
        return h.astype(np.float32)

    def oriented(self, dphi: np.ndarray, carrier: CarrierLike | None = None) -> "GeometryCalibration":
        """Copy with ``side`` chosen so that the phase of a frame with mass means positive heights.

        Parameters
        ----------
        dphi : ndarray
            Phase difference of a frame with a granular mass on the plane (rad).
        carrier : Carrier, optional
            Unused (kept for symmetry with the other methods).

        Returns
        -------
        GeometryCalibration

        Raises
        ------
        InputError
            No phase change to orient by (an empty frame).
        """
        # the mass's phase has the sign of -side (eq. 1)
        return replace(self, side=-mass_phase_sign(dphi, "geometry"))

    def with_projector_side(self, projector_side: str, carrier: CarrierLike) -> "GeometryCalibration":
        """Copy with ``side`` stated: the image side (``"+x"``, ``"-x"``, ``"+y"``, ``"-y"``) the
        projector shines from, which must lie along the carrier (the fringes shift along it).

        A thin mass never reaches the phase that :meth:`oriented` needs (0.3 rad); before it does,
        frames are converted with the default side (QA: a 0.8 mm mass measured -0.56 mm throughout).
        """
        along = projector_along(projector_side, carrier.direction_rad)
        return replace(self, side=1 if along > 0 else -1, side_from="given")

    # -- lateral displacement ------------------------------------------------------------
    def _rel(self, shape: tuple[int, int], offset_px: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        ny, nx = shape
        rows = np.arange(ny, dtype=np.float64)[:, None] + (offset_px[1] - self.axis_y_px)
        cols = np.arange(nx, dtype=np.float64)[None, :] + (offset_px[0] - self.axis_x_px)
        return rows, cols

    def source_coordinates(self, h_pix: np.ndarray, offset_px: tuple[int, int] = (0, 0),
                           iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates that see each node of the regular plane grid.

        The pixel p (relative to the optical axis) sees the plane point
        p (1 - h(p)/L); the grid node q is therefore seen by the pixel
        p = q / (1 - h(p)/L), solved by fixed-point iteration (a contraction:
        its factor is |q| |grad h| / L, tiny on any real set-up).

        Parameters
        ----------
        h_pix : ndarray [y, x]
            Heights measured per pixel (m), NaN where not measured.
        offset_px : (int, int)
            Full-frame (column, row) of element [0, 0] (the ROI's corner).
        iterations : int
            Fixed-point iterations (4 reach 1e-6 px for heights of mm at L ~ 1 m).

        Returns
        -------
        rows, cols : ndarray [y, x] of float64
            Source coordinates in the array's own pixels.
        """
        from scipy import ndimage

        h = np.asarray(h_pix, dtype=np.float64)
        filled = np.where(np.isfinite(h), h, 0.0)
        qr, qc = self._rel(h.shape, offset_px)
        qr = np.broadcast_to(qr, h.shape)
        qc = np.broadcast_to(qc, h.shape)
        r0 = self.axis_y_px - offset_px[1]
        c0 = self.axis_x_px - offset_px[0]
        rows = qr + r0
        cols = qc + c0
        for _ in range(iterations):
            hh = ndimage.map_coordinates(filled, [rows, cols], order=1, mode="nearest")
            scale = 1.0 / (1.0 - hh / self.L_m)
            rows = r0 + qr * scale
            cols = c0 + qc * scale
        return rows, cols

    def to_plane(self, h_pix: np.ndarray, *fields: np.ndarray, offset_px: tuple[int, int] = (0, 0)
                 ) -> tuple[np.ndarray, ...]:
        """Resample per-pixel heights (and other per-pixel fields) onto the regular plane grid.

        Parameters
        ----------
        h_pix : ndarray [y, x]
            Heights per camera pixel (m) from :meth:`thickness`, NaN where not measured.
        *fields : ndarray [y, x]
            Other per-pixel fields to move the same way (``valid``, an
            outline, ...): boolean fields are resampled by nearest pixel and
            stay boolean, others linearly.
        offset_px : (int, int)
            Full-frame (column, row) of element [0, 0] (the ROI's corner).

        Returns
        -------
        tuple of ndarray
            ``(h_plane, *fields_plane)``: heights (float32, m) on the grid of
            the reference plane, NaN where a grid node's source pixel was not
            measured or lies outside the image; then the fields.
        """
        from scipy import ndimage

        h = np.asarray(h_pix, dtype=np.float64)
        rows, cols = self.source_coordinates(h, offset_px)
        ny, nx = h.shape
        inside = (rows >= 0) & (rows <= ny - 1) & (cols >= 0) & (cols <= nx - 1)
        # Values: cubic splines (the shifts are sub-pixel to a few pixels, and
        # linear interpolation alone would smooth the band-limited heights by
        # ~h'' dx^2 / 8). Splines need finite input: unmeasured pixels take
        # their nearest measured value, so that no step rings into the
        # measured ones, and are put back as NaN by a linear pass, which
        # spreads NaN to every node whose four source pixels include one.
        bad = ~np.isfinite(h)
        filled = h
        if bad.any():
            if bad.all():
                return (np.full(h.shape, np.nan, np.float32),) + tuple(
                    np.zeros(h.shape, bool) if np.asarray(f).dtype in (bool, np.uint8) else np.full(h.shape, np.nan)
                    for f in fields)
            idx = ndimage.distance_transform_edt(bad, return_distances=False, return_indices=True)
            filled = h[tuple(idx)]
        hp = ndimage.map_coordinates(filled, [rows, cols], order=3, mode="nearest")
        if bad.any():
            hp[~np.isfinite(ndimage.map_coordinates(h, [rows, cols], order=1, mode="nearest"))] = np.nan
        hp[~inside] = np.nan
        out: list[np.ndarray] = [hp.astype(np.float32)]
        ri = np.clip(np.rint(rows), 0, ny - 1).astype(np.intp)
        ci = np.clip(np.rint(cols), 0, nx - 1).astype(np.intp)
        for f in fields:
            f = np.asarray(f)
            if f.shape != h.shape:
                raise ValueError(f"field of shape {f.shape} does not match heights {h.shape}")
            if f.dtype == bool or f.dtype == np.uint8:
                g = f[ri, ci].copy()
                g[~inside] = 0
                out.append(g)
            else:
                g = ndimage.map_coordinates(f.astype(np.float64), [rows, cols], order=1, mode="nearest")
                g[~inside] = np.nan
                out.append(g.astype(f.dtype if np.issubdtype(f.dtype, np.floating) else np.float32))
        return tuple(out)

    def seen_by_pixels(self, h_plane: np.ndarray, offset_px: tuple[int, int] = (0, 0),
                       iterations: int = 6) -> np.ndarray:
        """Forward lateral model: heights each camera pixel sees, from heights on the plane grid.

        Solves h_s(p) = h_plane(p (1 - h_s(p)/L)) (positions relative to the
        optical axis) by fixed-point iteration, with cubic-spline
        interpolation of ``h_plane``; the inverse of :meth:`to_plane`.

        Parameters
        ----------
        h_plane : ndarray [y, x]
            Surface heights sampled on the reference plane's pixel grid (m).
        offset_px : (int, int)
            Full-frame (column, row) of element [0, 0].
        iterations : int
            Fixed-point iterations.

        Returns
        -------
        ndarray [y, x] of float64
            Heights seen by each pixel (m).
        """
        from scipy import ndimage

        hpl = np.asarray(h_plane, dtype=np.float64)
        pr, pc = self._rel(hpl.shape, offset_px)
        r0 = self.axis_y_px - offset_px[1]
        c0 = self.axis_x_px - offset_px[0]
        hpl = np.where(np.isfinite(hpl), hpl, 0.0)
        coeffs = ndimage.spline_filter(hpl, order=3, mode="nearest")  # once, reused by every iteration
        hs = hpl.copy()
        for _ in range(iterations):
            f = 1.0 - hs / self.L_m
            hs = ndimage.map_coordinates(coeffs, [r0 + pr * f, c0 + pc * f], order=3, mode="nearest",
                                         prefilter=False)
        return hs

    def phase_map(self, h_plane: np.ndarray, carrier: CarrierLike, offset_px: tuple[int, int] = (0, 0)
                  ) -> np.ndarray:
        """Exact phase difference at every camera pixel for a surface given on the plane grid (rad).

        Eq. (1) applied to the heights the pixels see (:meth:`seen_by_pixels`):
        what a renderer of exact-geometry images adds to the reference phase.
        """
        return self.phase_of_height(self.seen_by_pixels(h_plane, offset_px), carrier)

    def lateral_shift(self, h: np.ndarray, xpix: np.ndarray, ypix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel (x, y) sees the surface point (x + dx, y + dy): dx = -(x - x_axis) h / L (pixels).

        The signature of ``moire.synth.render(lateral_shift=...)``; ``xpix``,
        ``ypix`` are full-frame pixel coordinates, ``h`` the seen heights (m).
        """
        f = np.asarray(h, dtype=np.float64) / self.L_m
        return -(np.asarray(xpix) - self.axis_x_px) * f, -(np.asarray(ypix) - self.axis_y_px) * f

    def phase_model(self, carrier: CarrierLike):
        """Eq. (1) as a callable h -> dphi for ``moire.synth.render(phase_of_height=...)``."""
        return lambda h: self.phase_of_height(h, carrier)

    def linear_factor_error(self, h: np.ndarray | float, h_plate_m: float) -> np.ndarray | float:
        """Eq. (3) for this set-up's L: h_lin - h (m) of a plate of thickness h_plate_m."""
        return linear_factor_error(h, h_plate_m, self.L_m)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description (SI units), for the movie's ``parameters``."""
        d = {k: (v if k == "side_from" else int(v) if k == "side" else float(v)) for k, v in asdict(self).items()}
        d["kind"] = self.kind
        d["relation"] = "parallel axes, h = L dphi / (dphi - w0 D) (Takeda & Mutoh 1983)"
        return d


#: The image sides a projector can shine from (``--projector-side``), as unit vectors (x, y).
PROJECTOR_SIDES = {"+x": (1.0, 0.0), "-x": (-1.0, 0.0), "+y": (0.0, 1.0), "-y": (0.0, -1.0)}


def projector_along(projector_side: str, direction_rad: float) -> float:
    """Component along the carrier (at ``direction_rad``) of the image side the projector shines from.

    Raises
    ------
    InputError
        An unknown side, or one along the fringe lines (component under 0.3), which the fringes
        do not shift towards.
    """
    if projector_side not in PROJECTOR_SIDES:
        raise InputError(f"projector side must be one of {', '.join(PROJECTOR_SIDES)}, got {projector_side!r}")
    qx, qy = PROJECTOR_SIDES[projector_side]
    along = qx * math.cos(direction_rad) + qy * math.sin(direction_rad)
    if abs(along) < 0.3:
        raise InputError(f"projector side {projector_side} lies along the fringe lines (carrier at "
                         f"{math.degrees(direction_rad):.0f} deg): give the side the lines shift towards")
    return along


def side_name(vec: tuple[float, float]) -> str:
    """The image side (``"+x"``, ``"-x"``, ``"+y"``, ``"-y"``) a vector (x, y) points to most."""
    x, y = vec
    return ("+x" if x > 0 else "-x") if abs(x) >= abs(y) else ("+y" if y > 0 else "-y")


#: Largest diagonal of the frame on the plane, in units of L, that --geometry-mm accepts (a 127 deg lens).
MAX_FIELD_OVER_L = 4.0


def geometry_from_mm(text: str, pixel_size_mm: float, frame_shape: tuple[int, int],
                     axis_px: tuple[float, float] | None = None) -> GeometryCalibration:
    """Build a :class:`GeometryCalibration` from the CLI's ``--geometry-mm L,D``.

    Parameters
    ----------
    text : str
        ``"L,D"`` in millimetres.
    pixel_size_mm : float
        Pixel size on the plane (mm).
    frame_shape : (int, int)
        (ny, nx) of the full camera frame; the optical axis defaults to its centre.
    axis_px : (float, float), optional
        (column, row) of the optical axis, if not the centre.

    Raises
    ------
    InputError
        Malformed text, D <= 0, L <= 0, pixel size <= 0, or a field of view more than
        ``MAX_FIELD_OVER_L`` times L across (L and D not in millimetres).
    """
    try:
        parts = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise InputError(f"--geometry-mm expects L,D in mm, got {text!r}") from None
    if len(parts) != 2:
        raise InputError(f"--geometry-mm expects L,D in mm, got {text!r}")
    if pixel_size_mm is None:
        raise InputError("--geometry-mm needs --pixel-size-mm")
    ny, nx = frame_shape
    # the frame's diagonal on the plane against L: a camera L above a field more than 4 L across would
    # need a lens of over 127 deg; L and D given in metres or centimetres land there
    field_mm = math.hypot(nx, ny) * float(pixel_size_mm)
    if parts[0] > 0 and field_mm > MAX_FIELD_OVER_L * parts[0]:
        raise InputError(f"--geometry-mm L = {parts[0]:g} mm puts the pupils {parts[0]:g} mm above a field "
                         f"{field_mm:.0f} mm across (a lens of {2 * math.degrees(math.atan(field_mm / 2 / parts[0])):.0f}"
                         " deg): L and D are in millimetres")
    ax = axis_px if axis_px is not None else ((nx - 1) / 2.0, (ny - 1) / 2.0)
    return GeometryCalibration(L_m=parts[0] * 1e-3, D_m=parts[1] * 1e-3, pixel_size_m=float(pixel_size_mm) * 1e-3,
                               axis_x_px=float(ax[0]), axis_y_px=float(ax[1]))
