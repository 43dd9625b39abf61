"""Fourier-transform fringe analysis: carrier, band-pass, analytic images.

The paper's method (section 2.2, after Takeda's Fourier-transform
profilometry): the image of a projected grid is ``I = a + b cos(2 pi k.x +
phi)``; keeping one side of the spectrum around the +1 order gives the
complex analytic image ``A ~ (b/2) exp(i (2 pi k.x + phi))``, and the phase
shift a layer causes is ``angle(A conj(A_ref))``.

Two ways to get ``A``:

* :func:`analytic_signal` - the full-size analytic image (the textbook way,
  but from a real FFT): the +1 order, band-passed, inverse-transformed on the
  whole pixel grid.
* :class:`Demodulator` - the fast way used on movies. The band-passed +1
  order occupies a small box of the spectrum (about ``(period/2)^-2`` of its
  area). Cropping that box, centred on the carrier bin, and inverse
  transforming only the box gives the *demodulated* analytic image
  ``A exp(-2 pi i k_bin.x)`` sampled on a coarse grid (a few pixels apart).
  The demodulation cancels in ``A conj(A_ref)``, and nothing is lost: the
  band-pass already limited the resolution to about one fringe period. Cost:
  one real FFT of the frame plus a small complex inverse FFT.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np
import scipy.fft as sfft

from moire.movie import InputError

__all__ = [
    "Carrier",
    "detect_carrier",
    "band_window",
    "default_radius_fraction",
    "analytic_signal",
    "phase_difference",
    "modulation",
    "Demodulator",
    "local_frequency",
    "aliased_harmonics",
]


@dataclass(frozen=True)
class Carrier:
    """The fringes' carrier wave vector.

    Parameters
    ----------
    kx, ky : float
        Components in cycles per pixel (x = columns, y = rows). Normalised so
        that the larger component is positive: ``A`` is then taken from that
        side of the spectrum.
    period_px : float
        ``1 / hypot(kx, ky)``, pixels.
    direction_rad : float
        ``atan2(ky, kx)``, rad.
    """

    kx: float
    ky: float
    period_px: float
    direction_rad: float

    @classmethod
    def from_k(cls, kx: float, ky: float) -> "Carrier":
        """Carrier from (kx, ky) in cycles/px, sign-normalised."""
        kx, ky = float(kx), float(ky)
        if abs(ky) > abs(kx):
            if ky < 0:
                kx, ky = -kx, -ky
        elif kx < 0:
            kx, ky = -kx, -ky
        f = math.hypot(kx, ky)
        if not f > 0:
            raise InputError("carrier frequency must be positive")
        return cls(kx=kx, ky=ky, period_px=1.0 / f, direction_rad=math.atan2(ky, kx))

    @classmethod
    def from_period(cls, period_px: float, direction_rad: float = 0.0) -> "Carrier":
        """Carrier from a period (px) and direction (rad); e.g. the ``--carrier`` override."""
        if not period_px > 2.0:
            raise InputError(f"fringe period must exceed 2 pixels (sampling limit), got {period_px}")
        return cls.from_k(math.cos(direction_rad) / period_px, math.sin(direction_rad) / period_px)

    @property
    def frequency(self) -> float:
        """|k| in cycles per pixel."""
        return 1.0 / self.period_px

    @property
    def real_axis(self) -> int:
        """Image axis along which the real FFT is taken (1: x, 0: y)."""
        return 1 if abs(self.kx) >= abs(self.ky) else 0

    def to_dict(self) -> dict:
        return {"kx_cycles_per_px": self.kx, "ky_cycles_per_px": self.ky,
                "period_px": self.period_px, "direction_rad": self.direction_rad}


def _as_float(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim != 2:
        raise InputError(f"expected a 2-D grayscale image, got shape {a.shape}")
    return a.astype(np.float32, copy=False)


def _power_spectrum(image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Power spectrum of the Hann-windowed image (mean removed), with its frequencies fx, fy (cycles/px)."""
    img = _as_float(image).astype(np.float64)
    ny, nx = img.shape
    if min(ny, nx) < 16:
        raise InputError(f"reference image too small to find fringes: {img.shape}")
    img = img - img.mean()
    win = np.outer(np.hanning(ny), np.hanning(nx))
    return np.abs(np.fft.fft2(img * win)) ** 2, np.fft.fftfreq(nx)[None, :], np.fft.fftfreq(ny)[:, None]


def carrier_power_fraction(reference: np.ndarray, carrier: "Carrier", *, radius_fraction: float = 0.1,
                           min_periods: float = 4.0) -> float:
    """How much of a reference's fringe power lies at a stated carrier.

    The largest power of the spectrum (as :func:`detect_carrier` computes it) within
    ``radius_fraction`` of the carrier's frequency around ``+k`` or ``-k``, over the largest
    power of the spectrum away from the zero order. About 1 when the image's fringes are at the
    carrier; the Hann window's side lobes (below 1e-3) when they are a few bins away.

    Parameters
    ----------
    reference : ndarray (ny, nx)
        Image of the flat plane with the projected grid.
    carrier : Carrier
        The stated carrier (e.g. ``--carrier``).
    radius_fraction : float
        Search radius around the carrier, as a fraction of its frequency (at least 1.5 bins).

    Returns
    -------
    float
        The power fraction, in [0, 1].
    """
    p, fx, fy = _power_spectrum(reference)
    ny, nx = p.shape
    away = np.hypot(fx, fy) >= min_periods / min(ny, nx)
    peak = float(np.max(np.where(away, p, 0.0)))
    if not peak > 0:
        return 0.0
    r = max(radius_fraction * carrier.frequency, 1.5 / min(ny, nx))
    near = (np.hypot(fx - carrier.kx, fy - carrier.ky) <= r) | (np.hypot(fx + carrier.kx, fy + carrier.ky) <= r)
    return float(np.max(np.where(near & away, p, 0.0))) / peak


def detect_carrier(reference: np.ndarray, *, min_ratio: float = 300.0, min_periods: float = 4.0) -> Carrier:
    """Period and direction of the fringes of a reference image.

    The peak of the power spectrum (Hann-windowed image, mean removed) away
    from the zero order, located to a fraction of a bin by fitting a parabola
    to the log power of the peak and its two neighbours along each axis (exact
    for the Gaussian-like main lobe of the Hann window).

    Parameters
    ----------
    reference : ndarray (ny, nx)
        Image of the flat plane with the projected grid.
    min_ratio : float
        The peak's power must exceed this many times the median power of the
        spectrum, or the image is said to have no fringes.
    min_periods : float
        At least this many fringe periods must fit across the image.

    Returns
    -------
    Carrier

    Raises
    ------
    InputError
        No fringes found (flat, noisy or blank image), or a period at or
        below the 2-pixel sampling limit.
    """
    p, fx, fy = _power_spectrum(reference)
    ny, nx = p.shape
    fr = np.hypot(fx, fy)
    kmin = min_periods / min(ny, nx)
    search = np.where(fr >= kmin, p, 0.0)
    iy, ix = np.unravel_index(int(np.argmax(search)), p.shape)
    peak = search[iy, ix]
    med = float(np.median(p[fr >= kmin]))
    if not peak > 0 or peak < min_ratio * max(med, 1e-300):
        small = (f"; {nx}x{ny} px holds few fringe periods: a larger --roi, or --carrier"
                 if min(ny, nx) < 64 else "")
        raise InputError(f"no fringes found in the reference image (no spectral peak above the noise{small})")

    def sub(lm: float, l0: float, lp: float) -> float:
        d = lm - 2 * l0 + lp
        return 0.0 if d >= 0 else 0.5 * (lm - lp) / d

    lg = np.log(p + 1e-300)
    dy = sub(lg[(iy - 1) % ny, ix], lg[iy, ix], lg[(iy + 1) % ny, ix])
    dx = sub(lg[iy, (ix - 1) % nx], lg[iy, ix], lg[iy, (ix + 1) % nx])
    kx = (np.fft.fftfreq(nx)[ix] * nx + dx) / nx
    ky = (np.fft.fftfreq(ny)[iy] * ny + dy) / ny
    car = Carrier.from_k(kx, ky)
    if car.period_px <= 2.05:
        raise InputError(f"fringe period {car.period_px:.2f} px is at the sampling limit (2 px)")
    return car


def band_window(fx: np.ndarray, fy: np.ndarray, carrier: Carrier, *, radius_fraction: float = 0.5, taper: float = 0.5) -> np.ndarray:
    """The band-pass window around the +1 order (float32).

    A radially symmetric Tukey (cosine-tapered flat-top) window centred on the
    carrier, of radius ``r = radius_fraction * |k0|`` (cycles/px), flat out to
    ``(1 - taper) r`` and falling to 0 at ``r`` by half a cosine period.

    Why this window: the nearest unwanted peaks of a line-grid image are the
    zero order (illumination, reflectance) at distance ``|k0|`` and the grid's
    2nd harmonic at ``2 k0``, also at distance ``|k0|``; a radius of half
    that distance reaches neither, and it is the widest band - hence the
    steepest thickness gradients - that does. The flat top passes the phase
    modulation undistorted; the cosine taper instead of a sharp cut keeps the
    ringing (Gibbs) at sharp features - the edge of the mass, of a plate, of a
    shadow - small and short. A Gaussian would bias the phase near such
    features more because it weights the band unevenly. Near the sampling
    limit the radius is cut so that the band stays below the Nyquist
    frequency, where the real FFT ends.

    Parameters
    ----------
    fx, fy : ndarray
        Frequencies (cycles/px), broadcastable.
    carrier : Carrier
    radius_fraction, taper : float

    Returns
    -------
    ndarray float32
    """
    r = band_radius(carrier, radius_fraction)
    rho = np.hypot(fx - carrier.kx, fy - carrier.ky) / r
    flat = 1.0 - taper
    w = np.where(rho <= flat, 1.0, 0.5 * (1.0 + np.cos(np.pi * np.clip((rho - flat) / max(taper, 1e-9), 0.0, 1.0))))
    w = np.where(rho >= 1.0, 0.0, w)
    return w.astype(np.float32)


def default_radius_fraction(carrier: Carrier) -> float:
    """The band-pass radius (fraction of the carrier frequency) ``moire process`` uses by default.

    0.6 from 6 px periods up: there the grid's 2nd and 3rd harmonics lie
    unaliased at ``2 k0`` and ``3 k0``, at least ``|k0|`` from the carrier like
    the zero order, and a band a little wider than half that distance
    (tapered: half power at 0.45 ``|k0|``) follows a fast release's slopes
    that 0.5 smooths (``moire bench``: RMS 0.024 against 0.033 mm on a
    spreading cap at 16 px, 0.014 against 0.015 mm at 10 px). Below 6 px
    aliased harmonics come closer to the carrier than ``|k0|``: 0.5.
    """
    return 0.6 if carrier.period_px >= 6.0 else 0.5


def band_radius(carrier: Carrier, radius_fraction: float = 0.5) -> float:
    """Radius of the band-pass window, cycles/px (see :func:`band_window`)."""
    f0 = carrier.frequency
    along = abs(carrier.kx) if carrier.real_axis == 1 else abs(carrier.ky)
    # keep the band inside the half spectrum: below Nyquist and away from the other half
    return float(max(min(radius_fraction * f0, 0.5 - along, along), 1e-3))


def _rfft_axes(carrier: Carrier) -> tuple[int, int]:
    # scipy.fft.rfft2 takes the real transform along the last axis given
    return (0, 1) if carrier.real_axis == 1 else (1, 0)


def analytic_signal(image: np.ndarray, carrier: Carrier, *, radius_fraction: float = 0.5, taper: float = 0.5,
                    workers: int | None = None) -> np.ndarray:
    """Full-size analytic image: the band-passed +1 order, complex64 (ny, nx).

    ``A ~ (b/2) exp(i(2 pi k0.x + phi))`` where the image is ``a + b cos(...)``.
    Computed from a real FFT (the half spectrum that holds the +1 order) and a
    full-size complex inverse FFT. See :func:`band_window` for the window.

    Parameters
    ----------
    image : ndarray (ny, nx)
    carrier : Carrier
    radius_fraction, taper : float
        Window parameters.
    workers : int, optional
        Threads for scipy.fft (default: all).
    """
    img = _as_float(image)
    ny, nx = img.shape
    workers = workers or -1
    axes = _rfft_axes(carrier)
    spec = sfft.rfft2(img, axes=axes, workers=workers)
    if carrier.real_axis == 1:
        fy = sfft.fftfreq(ny)[:, None]
        fx = sfft.rfftfreq(nx)[None, :]
    else:
        fy = sfft.rfftfreq(ny)[:, None]
        fx = sfft.fftfreq(nx)[None, :]
    spec *= band_window(fx, fy, carrier, radius_fraction=radius_fraction, taper=taper)
    full = np.zeros((ny, nx), dtype=np.complex64)
    if carrier.real_axis == 1:
        full[:, : spec.shape[1]] = spec
    else:
        full[: spec.shape[0], :] = spec
    return sfft.ifft2(full, workers=workers).astype(np.complex64, copy=False)


def phase_difference(a: np.ndarray, a_ref: np.ndarray) -> np.ndarray:
    """Wrapped phase difference ``angle(a conj(a_ref))`` in (-pi, pi], rad, float32."""
    return np.angle(a * np.conj(a_ref)).astype(np.float32, copy=False)


def modulation(a: np.ndarray) -> np.ndarray:
    """Fringe modulation ``|a|`` (same units as the image), float32."""
    return np.abs(a).astype(np.float32, copy=False)


@dataclass(frozen=True)
class Demodulator:
    """Fast demodulation of frames of one shape and carrier (see module doc).

    Build with :meth:`Demodulator.plan`; :meth:`__call__` maps an image to
    its demodulated analytic image on the coarse grid (complex64
    ``coarse_shape``). Coarse sample ``(j, i)`` lies at pixel
    ``(j * step_y, i * step_x)``.

    Parameters
    ----------
    shape : (ny, nx)
    carrier : Carrier
    radius_fraction, taper : float
        Window parameters (:func:`band_window`).
    oversample : float
        Coarse-grid sampling rate relative to the band's Nyquist rate; 2 keeps
        linear/cubic interpolation back to pixels accurate.
    workers : int
        Threads for scipy.fft (-1: all).
    n_spectrum : int
        Leading bins along the real-FFT axis that :meth:`spectrum` computes
        (``n // 2 + 1``: the whole half spectrum, a full ``rfft2``).
    """

    shape: tuple[int, int]
    carrier: Carrier
    radius_fraction: float
    taper: float
    oversample: float
    workers: int
    coarse_shape: tuple[int, int]
    centre_bin: tuple[int, int]
    window: np.ndarray = field(repr=False, compare=False)
    rows: np.ndarray = field(repr=False, compare=False)
    cols: np.ndarray = field(repr=False, compare=False)
    n_spectrum: int = 0

    @classmethod
    def plan(cls, shape: tuple[int, int], carrier: Carrier, *, radius_fraction: float = 0.5, taper: float = 0.5,
             oversample: float = 2.0, workers: int = -1, keep_frequency: float | None = None) -> "Demodulator":
        """Plan the demodulation of frames of ``shape``.

        ``keep_frequency`` (cycles/px along the real-FFT axis): :meth:`spectrum` then holds only the
        bins below the band's upper edge and below this frequency (e.g. a low-pass of the zero order
        taken from the same spectrum), and computes only those: the transform along the other axis
        runs on about 30 % of the half spectrum (period 10 px), which makes the forward transform
        ~0.7 of a full ``rfft2``. None: the whole half spectrum.
        """
        ny, nx = int(shape[0]), int(shape[1])
        r = band_radius(carrier, radius_fraction)
        # box of the spectrum kept: +-r around the carrier, times the oversampling
        my = min(ny, sfft.next_fast_len(int(math.ceil(2 * r * ny * oversample)) + 2))
        mx = min(nx, sfft.next_fast_len(int(math.ceil(2 * r * nx * oversample)) + 2))
        cy, cx = int(round(carrier.ky * ny)), int(round(carrier.kx * nx))
        # signed bin offsets q of the box, stored at index q mod m (carrier bin at index 0)
        qy = np.fft.fftfreq(my, 1.0 / my).astype(int)
        qx = np.fft.fftfreq(mx, 1.0 / mx).astype(int)
        ky_bins, kx_bins = cy + qy, cx + qx
        fy = ky_bins / ny
        fx = kx_bins / nx
        w = band_window(fx[None, :], fy[:, None], carrier, radius_fraction=radius_fraction, taper=taper)
        # map bins to rows/cols of the rfft2 output; bins outside it carry zero weight
        if carrier.real_axis == 1:
            rows = np.mod(ky_bins, ny)
            ok = (kx_bins >= 0) & (kx_bins <= nx // 2)
            cols = np.clip(kx_bins, 0, nx // 2)
            w = w * ok[None, :]
        else:
            cols = np.mod(kx_bins, nx)
            ok = (ky_bins >= 0) & (ky_bins <= ny // 2)
            rows = np.clip(ky_bins, 0, ny // 2)
            w = w * ok[:, None]
        # scale so that |A| matches the full-size analytic image
        w = (w * (my * mx) / (ny * nx)).astype(np.float32)
        n_along = nx if carrier.real_axis == 1 else ny
        n_half = n_along // 2 + 1
        if keep_frequency is None:
            n_keep = n_half
        else:
            # the band's last bin of nonzero weight, and the bins below keep_frequency
            along = cols if carrier.real_axis == 1 else rows
            used = np.any(w != 0, axis=0) if carrier.real_axis == 1 else np.any(w != 0, axis=1)
            n_band = int(along[used].max()) + 1 if used.any() else 1
            n_keep = min(n_half, max(n_band, int(math.ceil(max(keep_frequency, 0.0) * n_along)) + 1))
            # bins at or past n_keep carry zero weight: any index below n_keep will do
            if carrier.real_axis == 1:
                cols = np.minimum(cols, n_keep - 1)
            else:
                rows = np.minimum(rows, n_keep - 1)
        return cls(shape=(ny, nx), carrier=carrier, radius_fraction=radius_fraction, taper=taper,
                   oversample=oversample, workers=workers, coarse_shape=(my, mx), centre_bin=(cy, cx),
                   window=w, rows=rows, cols=cols, n_spectrum=n_keep)

    @property
    def step(self) -> tuple[float, float]:
        """Pixel spacing (y, x) of the coarse grid."""
        return self.shape[0] / self.coarse_shape[0], self.shape[1] / self.coarse_shape[1]

    def spectrum(self, image: np.ndarray) -> np.ndarray:
        """The real FFT of ``image`` (the one full-size transform per frame), complex64.

        Its leading ``n_spectrum`` bins along the real-FFT axis: equal to those of ``rfft2``
        (``spectrum[:, :n_spectrum]`` for a carrier along x). The real transform runs along every
        row (or column); the complex one across them only where the band-pass or a low-pass
        will look, the rest of the half spectrum is never computed.
        """
        img = _as_float(image)
        if img.shape != self.shape:
            raise InputError(f"frame of shape {img.shape} does not match the reference {self.shape}")
        ax_r, ax_c = (1, 0) if self.carrier.real_axis == 1 else (0, 1)
        n_half = self.shape[ax_r] // 2 + 1
        if not 0 < self.n_spectrum < n_half:
            return sfft.rfft2(img, axes=_rfft_axes(self.carrier), workers=self.workers)
        half = sfft.rfft(img, axis=ax_r, workers=self.workers)
        part = half[:, : self.n_spectrum] if ax_r == 1 else half[: self.n_spectrum]
        # the slice is a view of a temporary: the transform may work in its memory
        return sfft.fft(part, axis=ax_c, workers=self.workers, overwrite_x=True)

    def from_spectrum(self, spec: np.ndarray) -> np.ndarray:
        box = spec[np.ix_(self.rows, self.cols)]
        box *= self.window
        # the box is small: threads would cost more than they save
        return sfft.ifft2(box, workers=1, overwrite_x=True).astype(np.complex64, copy=False)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """Demodulated analytic image on the coarse grid, complex64 ``coarse_shape``."""
        return self.from_spectrum(self.spectrum(image))

    def coarse_coordinates(self) -> tuple[np.ndarray, np.ndarray]:
        """Pixel positions (y, x) of the coarse samples."""
        sy, sx = self.step
        return np.arange(self.coarse_shape[0]) * sy, np.arange(self.coarse_shape[1]) * sx


def local_frequency(a: np.ndarray, carrier: Carrier, *, step: tuple[float, float] = (1.0, 1.0),
                    demodulation: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Local fringe frequency along the carrier's direction (cycles/px), from an analytic image.

    The phase advance between neighbours, ``angle(a[i+1] conj(a[i-1]))`` (central, no unwrapping:
    the advance is below pi for any period above 2 px and for a demodulated image), divided by the
    distance, plus the frequency removed by demodulation, projected on the carrier's direction.
    A uniform grid (parallel optical axes) gives ``carrier.frequency`` everywhere; crossed axes
    give a frequency that drifts across the field.

    Parameters
    ----------
    a : ndarray complex (ny, nx)
        Analytic image (full size) or demodulated one (:class:`Demodulator`).
    carrier : Carrier
    step : (sy, sx)
        Pixel spacing of ``a``'s samples.
    demodulation : (ky, kx)
        Frequency (cycles/px) removed by demodulation (``Demodulator.centre_bin / shape``).

    Returns
    -------
    ndarray float32
    """
    a = np.asarray(a)
    gy = np.zeros(a.shape, dtype=np.float64)
    gx = np.zeros(a.shape, dtype=np.float64)
    gy[1:-1] = np.angle(a[2:] * np.conj(a[:-2])) / (2 * step[0])
    gx[:, 1:-1] = np.angle(a[:, 2:] * np.conj(a[:, :-2])) / (2 * step[1])
    gy[0], gy[-1] = gy[1], gy[-2]
    gx[:, 0], gx[:, -1] = gx[:, 1], gx[:, -2]
    fy = gy / (2 * np.pi) + demodulation[0]
    fx = gx / (2 * np.pi) + demodulation[1]
    ux, uy = math.cos(carrier.direction_rad), math.sin(carrier.direction_rad)
    return (fx * ux + fy * uy).astype(np.float32)


def aliased_harmonics(carrier: Carrier, *, radius_fraction: float = 0.5, n_max: int = 7) -> list[int]:
    """Harmonics of the line grid that the sampling folds into the +1 order's band.

    A line grid is not a sinusoid: its n-th harmonic, at ``n k0``, is folded by the pixel grid to
    ``n k0`` modulo 1 cycle/px (per axis), and a real image also holds its mirror ``-n k0``. When
    either lands within the band-pass radius of ``+k0`` (e.g. a period of exactly 4 px: ``-3 k0``
    folds onto ``+k0``), the measured phase mixes ``phi`` with ``-3 phi`` (or ``5 phi``...), an
    error that depends on the height and that no test on the reference can size: the reference
    alone samples the grid's profile at too few phases. :mod:`moire.harmonics` estimates the folded
    harmonics from the frames (their relief samples the profile at many phases) and removes them.

    Returns
    -------
    list of int
        The harmonic orders n (2..n_max) that fold into the band.
    """
    k = np.array([carrier.kx, carrier.ky])
    r = band_radius(carrier, radius_fraction)
    out = []
    for n in range(2, n_max + 1):
        for sign in (1, -1):
            f = sign * n * k
            f = f - np.round(f)  # folded into [-0.5, 0.5) per axis
            if np.hypot(*(f - k)) < r:
                out.append(n)
                break
    return out
