"""Grid harmonics folded onto the carrier by the sampling: estimated from the data and removed.

A projected line grid is not a sinusoid: its profile holds harmonics ``n k0``. The pixel grid
samples them at integer positions, where ``exp(2 pi i m.x) = 1`` for any integer vector ``m``; a
harmonic ``n`` whose frequency ``n k0`` lies within the band-pass radius of ``k0 + m`` therefore
lands in the +1 order's band and cannot be filtered away. That happens when ``N k0`` is close to
an integer vector ``m`` (``N = 4`` at a period of 4 px: the conjugate of the 3rd harmonic,
``-3 k0 + 1``, falls on ``+k0``, and so does the 5th; ``N = 8`` at 8 px: the 7th and 9th).

Model. With ``Psi`` the total fringe phase (carrier + shift), the analytic image is, at integer
pixels,

    A = c1 exp(i Psi) G(chi),   G(chi) = 1 + r_+ exp(i chi) + r_- exp(-i chi),
    chi = N Psi - 2 pi m.x,

``r_- = c_{1-N}^* / c1`` (e.g. the 3rd harmonic's conjugate over the fundamental) and
``r_+ = c_{1+N} / c1``. Both depend only on the grid's profile and the optics (defocus, camera
blur, gamma), not on the place: two complex numbers for the whole movie. The measured phase is
``Psi + arg G(chi)``: an error periodic in ``chi``, of period ``2 pi / N`` in ``Psi``, that depends
on the height. In the reference at exactly 4 px ``chi`` is constant (the error is one offset);
elsewhere it makes the phase and the modulation ripple together with ``chi``.

Estimate (:func:`estimate_fold`). The ripple ``log G`` shows in ``log |A|`` (real part) and in
the phase (imaginary part); both are high-passed the same way, ``z = log(A / S(A))`` with ``S`` a
smoothing over about a fringe period that keeps quadratics (``2 S_sigma - S_sqrt2 sigma`` of
Gaussians: a plain Gaussian shifts a curved phase by ``sigma^2 laplacian / 2`` and dims a steep
one, biases that were measured to pass for a ripple). ``z`` is fitted by Gauss-Newton with the
model's ``HP(log G(chi; r))`` through the same operator (so a slowly varying ``chi`` carries no
weight instead of a biased one), a complex offset per image, ``r_+`` and ``r_-`` unknown: phase
and modulation together separate ``r_+`` from ``r_-``, which neither alone could. ``chi`` comes
from the phase corrected with the current ``r`` and smoothed, and only samples where it runs within
the high-pass's reach take part (where it stands still - the bare plane at exactly 4 px - the fit
would take the noise ``chi`` shares with ``z`` for a ripple). The information is the inverse of a
cluster-robust (sandwich) covariance over blocks of samples larger than the band-pass's point-
spread function: neighbouring samples share noise and are not counted as independent. The
ratios are a constant of the set-up: each frame's estimate starts from the previous one's as a
Gaussian prior (discounted per frame, so a slow drift is followed); once settled they are reused.
The reference does not take part: at a coincident period its ``chi`` is constant, and near one
(3.9, 4.2 px) it beats too slowly across the image for the high-pass (a biased, over-confident
estimate was measured); the frames' relief samples the profile at many phases.

The band-pass also acts on the folded term: its local frequency moves ``1 + j N`` times as fast
as the fringes' (``j = +-1``), so on slopes it leaves the window's flat top earlier. The model's
``r_j`` is multiplied, per sample, by ``W(f_j) / W(f_1)`` (``W`` the window of
:func:`moire.fringe.band_window` at the local frequencies of the folded and the main term; checked
against the band-passed harmonic alone to 2 % out to a frequency shift of 0.15 of the carrier's).

Correction (:func:`correct_phase`). Per sample, ``theta = psi + arg G(N psi + alpha)`` is solved
for ``psi`` by Newton's method from the first-order inverse; ``A / G`` is the fundamental's
analytic image. A sample is untrusted where the map is not monotonic over a cycle of ``chi`` (the
measured phase then has several true phases: a sharp square wave at 4 px), where Newton did not
converge, where ``d theta / d psi < min_slope``, or where the ratios' uncertainty predicts a
phase error (2 sigma, against the reference) above ``max_error_rad``: measured within its stated
error, or invalid, never silently wrong.

Orders above ``FoldParams.max_order`` (5) are not corrected: at 8 px the 7th and 9th harmonics
fold, but their folded terms move 7 and 9 times as fast as the fringes and the band-pass removes
them wherever the layer has a slope; what is left beats too slowly for the high-pass, and on a pure
sinusoid the estimator was measured to find ``r_+ = 0.05 +- 0.006`` that is not there (the high-
pass keeps quadratics only; its reach, a period, grows with the period, and the relief's 4th-order
residual, ~0.03 rad at 8 px, is the size of the ripple looked for). Uncorrected, a square wave at
8 px was trusted and wrong by up to 0.6 mm (6 px: 0.86 mm).

Bound (:class:`FoldBound`, orders 6 to ``BoundParams.max_order`` = 10). The folded harmonics are
measured where the band-pass did remove them: on slopes the demodulated phase ``Psi`` is the
fundamental's, and the pixels there sample the line profile at many phases, so the intensity,
flattened by its local mean, less its mean and over the fundamental's amplitude, regressed on
``cos n Psi, sin n Psi`` (n = 1, N - 1, N + 1) gives ``|c_{N-1} / c_1|`` and ``|c_{N+1} / c_1|``
(:func:`measure_harmonics`; the pixel grid folds these harmonics, but their phase ``n Psi`` still
tells them apart; measured 0.144 and 0.111 for 1/7 and 1/9). At the pixels a folded harmonic is
the fundamental modulated by the beat ``chi``, so anything else that modulates the fundamental
as the relief does is read as one: the edge of a mass darker or brighter than the plane (a step
in the reflectance, which multiplies the fringes, along a contour of the thickness) did, through
the band-pass's amplitude and phase, which spread such a step over two to three periods and ring
at the window's edge, where the beat lies at the fit's samples, and through a mean over a period
(a pure sinusoid with grains of 0.6 of the plane's read |c9/c1| = 0.01-0.02 at 10 px, QA). The
frame is therefore divided by a fine local mean (the reflectance out) and the fundamental's
amplitude and phase at the pixels come from a local Gaussian demodulation (0.8 periods, no
ringing) about the band-passed phase smoothed over a period: 0.002-0.005 on the same frames, as
with grains of the plane's colour. The fit assumes that the pixels show the line profile at the
band-passed phase and that this phase runs through many values over its samples; a layer's front
breaks both (QA: a 4 mm layer entering through the image's edge on a pure cosine at 10 px read
|c9/c1| = 0.67 and marked every sample of the movie). Its phase steps by 2.2 rad within a pixel or
two, which the band-pass spreads over two periods into a ramp that passes for a slope; a straight
front gives a strip that takes one phase per column, where the orders fold onto each other as at
the plane's pixels. A fit therefore needs a well-conditioned design (``BoundParams.min_design``),
and, given the reference image, each block of its samples must leave no more than twice its own
noise (from second differences along the fringe lines) and the plane's leftover profile
(:func:`profile_rest`: what the fundamental leaves of the reference's pixels, the harmonics other
than the folded ones), plus ``misfit_floor ** 2``; other blocks are left out and the rest refitted.
Per sample, :func:`fold_error_bound` gives the worst-case phase
error those ratios (upper bounds: measured + allowance + 2 sigma) can cause against the reference
(:func:`fold_error_bound`, the worst case over the beat; :func:`predicted_fold_error`, the error
the measured complex ratios predict, with its uncertainty; the smaller holds); samples beyond
``BoundParams.max_error_rad`` (0.05 rad) are marked invalid. Until the ratios are known to
``BoundParams.decide_std`` (0.002; or are clearly too large even at their lower ends), a sample is
marked only where the ratios' lower bounds (2 sigma below) already give an error beyond the
budget, and the frames where the upper bounds alone would have marked samples are counted in the
note: at 10 px the bound's share from the uncertainty of ``chi`` grows as ``N^2``, and a
sinusoid measured to +- 0.004 lost a ring about its toe, which cuts the mass off from the plane
(the pipeline then drops the mass). A sinusoid or the renderer's default
grid keeps its mass (their 7th/9th measured at 0.000-0.007 of the fundamental); a sharp grid
loses it, and its bare plane too where ``N (|r+| + |r-|)`` makes the measured phase go back and
forth as the true one advances (a measured 0 may then hide a layer); the note says why. Where
no frame has a slope steep enough (a gentle mass; and no estimator can help there: where the
ripple beats as slowly as the relief varies, an exactly coincident period makes a ripple and
relief look alike in the pixels too), nothing is marked and the note says, for how many frames
with relief, that the folded error is not bounded. Over
random folded ratios (0.002-0.16) on a mound at 6 and 8 px the largest error of a trusted sample
was measured at 0.050 rad (the band-pass's own error included).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import math

import numpy as np

from numba import njit, prange

from moire.fringe import Carrier, band_radius, band_window

__all__ = ["FoldParams", "FoldPlan", "FoldEstimate", "plan_folding", "fold_order", "estimate_fold",
           "correct_phase", "FoldCorrector", "BoundParams", "HarmonicContent", "measure_harmonics",
           "fold_error_bound", "predicted_fold_error", "Unmeasured", "FoldBound", "fold_note", "profile_rest"]


@dataclass(frozen=True)
class FoldParams:
    """Parameters of the folded-harmonic correction (defaults as measured in tests/test_harmonics.py).

    Parameters
    ----------
    n_max : int
        Highest harmonic order looked for (orders ``1 +- N``).
    max_order : int
        Largest N corrected (module doc: 8 px is not).
    smooth_periods : float
        Gaussian sigma of the high-pass's smoothing, fringe periods.
    gain_smooth_periods, chi_smooth_periods : float
        Smoothing (sigma, periods) of the phase before its local frequency (window gains) and before
        the beat ``chi`` of the model's terms and of the error prediction.
    border_periods : float
        Band along the image borders left out of the fit (the FFT joins them; an uneven
        illumination's jump leaks into the band there), periods.
    iterations : int
        Gauss-Newton passes of the estimate without an informative prior (one with it).
    newton_steps : int
        Newton steps of the per-sample phase solve.
    min_beat_rad : float
        Samples take part in the fit where ``chi`` varies by at least this over the high-pass's
        sigma (rad).
    min_gain : float
        ... and where the band-pass passes a folded term by at least this fraction.
    max_step : float
        Trust region of a Gauss-Newton step in ``r``.
    prior_std : float
        Standard deviation of each component of ``r`` before any frame (a ridge at 0).
    memory : float
        Factor on the previous frame's information when it becomes the next frame's prior.
    informative_std, settled_std : float
        Prior uncertainty of ``r`` below which one Gauss-Newton pass is made, and below which the
        estimate is reused without a fit.
    max_error_rad : float
        Largest predicted phase error (2 sigma, from ``r``'s uncertainty, against the reference)
        of a trusted sample, rad.
    min_slope : float
        Samples where ``d theta / d psi`` falls below this are untrusted.
    block_periods : float
        Side of the blocks of the cluster-robust covariance, periods.
    """

    n_max: int = 9
    max_order: int = 5
    smooth_periods: float = 1.0
    gain_smooth_periods: float = 1.0
    chi_smooth_periods: float = 1.0
    border_periods: float = 3.0
    iterations: int = 3
    newton_steps: int = 4
    min_beat_rad: float = 0.5
    min_gain: float = 0.5
    max_step: float = 0.1
    prior_std: float = 0.15
    memory: float = 0.9
    informative_std: float = 0.01
    settled_std: float = 0.002
    max_error_rad: float = 0.02
    min_slope: float = 0.1
    block_periods: float = 4.0


@dataclass(frozen=True)
class FoldPlan:
    """Where a folded harmonic lands, for one carrier and one (coarse) sampling grid.

    Attributes
    ----------
    order : int
        N: harmonics ``1 - N`` and ``1 + N`` fold onto the carrier.
    m : (my, mx)
        The integer frequency vector (cycles/px) nearest to ``N k0``.
    detune : (dy, dx)
        ``N k0 - m``, cycles/px (0 at exactly 4 px).
    alpha : ndarray float32 (ny, nx)
        ``chi - N theta`` on the sampling grid, rad: the beat of the folded term against the
        demodulated phase ``theta``.
    carrier : Carrier
    radius, taper : float
        The band-pass window (radius in cycles/px).
    step : (sy, sx)
        Pixel spacing of the sampling grid.
    demodulation : (ky, kx)
        Frequency removed from the analytic image (cycles/px).
    params : FoldParams
    """

    order: int
    m: tuple[int, int]
    detune: tuple[float, float]
    alpha: np.ndarray = field(repr=False, compare=False)
    carrier: Carrier = None
    radius: float = 0.0
    radius_fraction: float = 0.5
    taper: float = 0.5
    step: tuple[float, float] = (1.0, 1.0)
    demodulation: tuple[float, float] = (0.0, 0.0)
    params: FoldParams = FoldParams()

    @property
    def harmonics(self) -> tuple[int, int]:
        """The two folded orders (negative: the conjugate of that harmonic)."""
        return 1 - self.order, 1 + self.order

    @property
    def gain_sigma_samples(self) -> tuple[float, float]:
        """Gaussian sigma (samples) of the smoothing before local frequencies and curvatures."""
        s = self.params.gain_smooth_periods * self.carrier.period_px
        return s / self.step[0], s / self.step[1]

    @property
    def sigma_samples(self) -> tuple[float, float]:
        """Gaussian sigma of the high-pass, in samples (y, x)."""
        s = self.params.smooth_periods * self.carrier.period_px
        return s / self.step[0], s / self.step[1]


@dataclass(frozen=True)
class FoldEstimate:
    """Contamination ratios of the folded harmonics and their uncertainty.

    Attributes
    ----------
    r : dict {1: r_+, -1: r_-}
        ``c_{1+N} / c1`` and ``c_{1-N}^* / c1`` (complex).
    cov : ndarray (4, 4)
        Covariance of (Re r_+, Im r_+, Re r_-, Im r_-) (cluster-robust).
    n_samples : int
    noise_rad : float
        RMS of the high-passed phase about the fit (weighted), rad.
    reference : tuple or None
        The reference corrected with these ratios (:class:`FoldCorrector` keeps it here so a
        reused estimate does not redo it).
    """

    r: dict
    cov: np.ndarray = field(repr=False, compare=False)
    n_samples: int = 0
    noise_rad: float = float("nan")
    reference: tuple | None = field(default=None, repr=False, compare=False)

    def std(self, j: int) -> float:
        """Standard uncertainty of ``|r_j|`` (root of half the trace of its 2x2 block)."""
        k = 0 if j == 1 else 2
        return float(math.sqrt(max(self.cov[k, k] + self.cov[k + 1, k + 1], 0.0) / 2))

    def to_dict(self) -> dict:
        return {"r_plus": [self.r[1].real, self.r[1].imag], "r_minus": [self.r[-1].real, self.r[-1].imag],
                "r_plus_std": self.std(1), "r_minus_std": self.std(-1), "n_samples": self.n_samples,
                "noise_rad": self.noise_rad}


def fold_order(carrier: Carrier, *, radius_fraction: float = 0.5, n_max: int = 9) -> tuple[int, tuple[int, int]] | None:
    """Smallest N with harmonic ``1 - N`` or ``1 + N`` (order <= n_max) folded into the band.

    Returns
    -------
    (N, (my, mx)) or None
        ``m`` the integer vector (cycles/px, per axis y, x) nearest to ``N k0``.
    """
    r = band_radius(carrier, radius_fraction)
    for n in range(2, n_max + 2):
        if n - 1 > n_max:  # neither 1 - N nor 1 + N within the orders considered
            break
        fx, fy = n * carrier.kx, n * carrier.ky
        mx, my = round(fx), round(fy)
        if (mx, my) != (0, 0) and math.hypot(fx - mx, fy - my) < r:
            return n, (int(my), int(mx))
    return None


def plan_folding(shape: tuple[int, int], carrier: Carrier, *, step: tuple[float, float] = (1.0, 1.0),
                 demodulation: tuple[float, float] = (0.0, 0.0), radius_fraction: float = 0.5, taper: float = 0.5,
                 params: FoldParams = FoldParams()) -> FoldPlan | None:
    """The folding of ``carrier``'s harmonics on a sampling grid, or None if none folds.

    Parameters
    ----------
    shape : (ny, nx)
        Shape of the (coarse) analytic image.
    carrier : Carrier
    step : (sy, sx)
        Pixel spacing of its samples (:attr:`moire.fringe.Demodulator.step`).
    demodulation : (ky, kx)
        Frequency removed from it, cycles/px (``Demodulator.centre_bin / Demodulator.shape``).
    radius_fraction, taper : float
        The band-pass window.
    params : FoldParams
    """
    found = fold_order(carrier, radius_fraction=radius_fraction, n_max=params.n_max)
    if found is None or found[0] > params.max_order:
        return None
    n, (my, mx) = found
    ny, nx = int(shape[0]), int(shape[1])
    yy = (np.arange(ny) * step[0])[:, None]
    xx = (np.arange(nx) * step[1])[None, :]
    # chi = N Psi - 2 pi m.x with Psi = theta + 2 pi kb.x (theta the demodulated phase)
    qy, qx = n * demodulation[0] - my, n * demodulation[1] - mx
    alpha = np.mod(2 * np.pi * (qy * yy + qx * xx), 2 * np.pi).astype(np.float32)
    return FoldPlan(order=n, m=(my, mx), detune=(n * carrier.ky - my, n * carrier.kx - mx), alpha=alpha,
                    carrier=carrier, radius=band_radius(carrier, radius_fraction), radius_fraction=radius_fraction,
                    taper=taper, step=(float(step[0]), float(step[1])),
                    demodulation=(float(demodulation[0]), float(demodulation[1])), params=params)


# ----------------------------------------------------------------------------- helpers
def _smooth(a: np.ndarray, sigma: tuple[float, float]) -> np.ndarray:
    """Gaussian smoothing of a complex array (cv2, reflected borders), complex64."""
    import cv2

    two = np.empty(a.shape + (2,), np.float32)
    two[..., 0] = a.real
    two[..., 1] = a.imag
    sy, sx = float(sigma[0]), float(sigma[1])
    ky, kx = 2 * int(math.ceil(3 * sy)) + 1, 2 * int(math.ceil(3 * sx)) + 1
    out = cv2.GaussianBlur(two, (kx, ky), sigmaX=sx, sigmaY=sy, borderType=cv2.BORDER_REFLECT)
    return (out[..., 0] + 1j * out[..., 1]).astype(np.complex64)


def _smooth2(a: np.ndarray, sigma: tuple[float, float]) -> np.ndarray:
    """A smoothing that keeps quadratics: ``2 S_sigma - S_(sqrt 2 sigma)`` (Richardson).

    A Gaussian moves a smooth field by ``sigma^2 laplacian / 2``; the combination cancels that
    term, so a curved phase and the magnitude loss of a steep one (``exp(-sigma^2 g^2 / 2)``)
    pass, to fourth order, while a ripple faster than ``1 / sigma`` is removed.
    """
    s2 = (sigma[0] * math.sqrt(2.0), sigma[1] * math.sqrt(2.0))
    return (2 * _smooth(a, sigma) - _smooth(a, s2)).astype(np.complex64)


def _erode(mask: np.ndarray, ry: int, rx: int) -> np.ndarray:
    import cv2

    return cv2.erode(mask.astype(np.uint8), np.ones((2 * ry + 1, 2 * rx + 1), np.uint8),
                     borderType=cv2.BORDER_CONSTANT, borderValue=1).astype(bool)


def _dilate(a: np.ndarray, plan: FoldPlan, reach: tuple[float, float] | None = None) -> np.ndarray:
    """Local maximum of ``a`` (float32) over ``reach`` samples (y, x) each side, by default about half
    a fringe period (the band-pass's reach)."""
    import cv2

    if reach is None:
        reach = (0.5 * plan.carrier.period_px / plan.step[0], 0.5 * plan.carrier.period_px / plan.step[1])
    ry = max(1, int(round(reach[0])))
    rx = max(1, int(round(reach[1])))
    return cv2.dilate(np.ascontiguousarray(a, np.float32), np.ones((2 * ry + 1, 2 * rx + 1), np.uint8),
                      borderType=cv2.BORDER_REPLICATE)


def _local_offset(plan: FoldPlan, es: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offset (gy, gx) of the local fringe frequency from the carrier, cycles/px, from a smoothed
    unit phasor ``es`` of the demodulated phase (central differences, no unwrapping)."""
    c = plan.carrier
    sy, sx = plan.step
    gy = np.zeros(es.shape, np.float32)
    gx = np.zeros(es.shape, np.float32)
    gy[1:-1] = np.angle(es[2:] * np.conj(es[:-2])) / (4 * np.pi * sy)
    gx[:, 1:-1] = np.angle(es[:, 2:] * np.conj(es[:, :-2])) / (4 * np.pi * sx)
    gy[0], gy[-1] = gy[1], gy[-2]
    gx[:, 0], gx[:, -1] = gx[:, 1], gx[:, -2]
    return gy + np.float32(plan.demodulation[0] - c.ky), gx + np.float32(plan.demodulation[1] - c.kx)


def window_gains(plan: FoldPlan, gy: np.ndarray, gx: np.ndarray) -> dict[int, np.ndarray]:
    """Per-sample gains ``W(f_j) / W(f_1)`` of the folded terms ``j = +-1`` through the band-pass.

    ``f_1 = k0 + g`` is the local frequency of the fringes, ``f_j = k0 + (1 + j N) g + j (N k0 -
    m)`` that of harmonic ``1 + j N`` after folding: it moves ``1 + j N`` times as fast.
    """
    c = plan.carrier
    kw = dict(radius_fraction=plan.radius_fraction, taper=plan.taper)
    w1 = np.maximum(band_window(c.kx + gx, c.ky + gy, c, **kw), 1e-3)
    n = plan.order
    dy, dx = plan.detune
    out = {}
    for j in (1, -1):
        wj = band_window(c.kx + (1 + j * n) * gx + j * dx, c.ky + (1 + j * n) * gy + j * dy, c, **kw)
        out[j] = (wj / w1).astype(np.float32)
    return out


@njit(cache=True, inline="always")
def _tukey_nb(fx, fy, kx, ky, radius, taper):  # pragma: no cover - compiled
    """:func:`moire.fringe.band_window` at one frequency."""
    rho = math.hypot(fx - kx, fy - ky) / radius
    flat = 1.0 - taper
    if rho <= flat:
        return 1.0
    if rho >= 1.0:
        return 0.0
    return 0.5 * (1.0 + math.cos(math.pi * min(max((rho - flat) / max(taper, 1e-9), 0.0), 1.0)))


@njit(cache=True, inline="always")
def _gains_nb(ox, oy, n, kx, ky, dx, dy, radius, taper):  # pragma: no cover - compiled
    """:func:`window_gains` at one sample: ``(g_+, g_-)`` at the local offset ``(ox, oy)``."""
    w1 = max(_tukey_nb(kx + ox, ky + oy, kx, ky, radius, taper), 1e-3)
    gp = _tukey_nb(kx + (1 + n) * ox + dx, ky + (1 + n) * oy + dy, kx, ky, radius, taper) / w1
    gm = _tukey_nb(kx + (1 - n) * ox - dx, ky + (1 - n) * oy - dy, kx, ky, radius, taper) / w1
    return gp, gm


@njit(cache=True, parallel=True)
def _solve_nb(theta, alpha, gy, gx, geo, rp, rm, steps, check, mono_tab, tab_step, psi, G, tp_out, tm_out, slope,
              gp_out, gm_out, monotone, resid):  # pragma: no cover
    """Per sample: window gains from the local frequency offset (gy, gx), ``steps`` Newton
    steps of ``theta = psi + arg G(n psi + alpha)`` (psi in place), then ``G``, the terms,
    ``d theta / d psi``, its minimum over ``check`` values of chi in a cycle (``monotone``: below 0
    the measured phase is ambiguous; 1 when ``check`` is 0) and the last residual.
    ``geo = (n, kx, ky, detune_x, detune_y, radius, taper)``."""
    n, kx, ky, dx, dy, radius, taper = geo[0], geo[1], geo[2], geo[3], geo[4], geo[5], geo[6]
    ny, nx = theta.shape
    for i in prange(ny):
        for j in range(nx):
            gp, gm = _gains_nb(gx[i, j], gy[i, j], n, kx, ky, dx, dy, radius, taper)
            # the map psi -> theta must be monotonic at this sample's gains, or a measured theta
            # has several true phases: the smallest d theta / d psi over a cycle of chi
            smin = 1.0
            if check > 0:
                # from the table over the gains (upper corner: the slope's minimum falls as the
                # gains grow), or directly beyond it
                ia = int(math.ceil(gp / tab_step))
                ib = int(math.ceil(gm / tab_step))
                if ia < mono_tab.shape[0] and ib < mono_tab.shape[1]:
                    smin = mono_tab[ia, ib]
                else:
                    smin = 1e9
                    for m in range(check):
                        chi = 2.0 * math.pi * m / check
                        e = complex(math.cos(chi), math.sin(chi))
                        g = 1.0 + rp * gp * e + rm * gm * e.conjugate()
                        dg = 1j * (rp * gp * e - rm * gm * e.conjugate())
                        smin = min(smin, 1.0 + n * (dg / g).imag)
            monotone[i, j] = smin
            p = psi[i, j]
            if steps > 0:
                # start from the first-order inverse psi = theta - eps(chi(theta)): Newton then
                # converges in a few steps even where d theta / d psi is small
                chi = n * theta[i, j] + alpha[i, j]
                e = complex(math.cos(chi), math.sin(chi))
                g = 1.0 + rp * gp * e + rm * gm * e.conjugate()
                p0 = theta[i, j] - math.atan2(g.imag, g.real)
                if abs(p - theta[i, j]) < 1e-12:
                    p = p0
            for k in range(steps + 1):
                chi = n * p + alpha[i, j]
                e = complex(math.cos(chi), math.sin(chi))
                tp = gp * e
                tm = gm * e.conjugate()
                g = 1.0 + rp * tp + rm * tm
                dg = 1j * (rp * tp - rm * tm)
                sl = 1.0 + n * (dg / g).imag
                res = p + math.atan2(g.imag, g.real) - theta[i, j]
                res = (res + math.pi) % (2.0 * math.pi) - math.pi
                if k == steps:
                    G[i, j] = g
                    tp_out[i, j] = tp
                    tm_out[i, j] = tm
                    slope[i, j] = sl
                    resid[i, j] = res
                    break
                p = p - res / max(sl, 0.2)
            psi[i, j] = p
            gp_out[i, j] = gp
            gm_out[i, j] = gm


@njit(cache=True)
def _max_fold_gain_nb(gy, gx, ok, geo, up_p, up_m):  # pragma: no cover - compiled
    """Largest ``up_p g_+ + up_m g_-`` over the samples where ``ok`` (the window gains of
    :func:`window_gains`, from the local offsets ``gy, gx``; ``geo`` as in :func:`_solve_nb`)."""
    n, kx, ky, dx, dy, radius, taper = geo[0], geo[1], geo[2], geo[3], geo[4], geo[5], geo[6]
    best = 0.0
    # within the flat top the fundamental passes whole (W(f_1) = 1) and the gains are at most 1:
    # most samples need no window at all
    flat2 = ((1.0 - taper) * radius) ** 2
    ny, nx = gy.shape
    for i in range(ny):
        for j in range(nx):
            if not ok[i, j]:
                continue
            ox, oy = gx[i, j], gy[i, j]
            if ox * ox + oy * oy <= flat2:
                best = max(best, up_p + up_m)
                continue
            gp, gm = _gains_nb(ox, oy, n, kx, ky, dx, dy, radius, taper)
            best = max(best, up_p * gp + up_m * gm)
    return best


def _geo(plan: FoldPlan) -> np.ndarray:
    c = plan.carrier
    return np.array([plan.order, c.kx, c.ky, plan.detune[1], plan.detune[0], plan.radius, plan.taper], np.float64)


def _monotone_table(n: int, rp: complex, rm: complex, check: int, gmax: float = 2.0, step: float = 0.05):
    """min over ``check`` values of chi of ``d theta / d psi``, on a grid of the gains (gp, gm)."""
    g = np.arange(0.0, gmax + step / 2, step)
    chi = 2 * np.pi * np.arange(check) / check
    e = np.exp(1j * chi)[None, None, :]
    gp, gm = g[:, None, None], g[None, :, None]
    G = 1 + rp * gp * e + rm * gm * np.conj(e)
    dG = 1j * (rp * gp * e - rm * gm * np.conj(e))
    return (1 + n * (dG / G).imag).min(axis=2).astype(np.float64), step


def _run(theta, plan, r, gy, gx, steps, psi, check=0):
    sh = theta.shape
    G = np.empty(sh, np.complex64)
    tp = np.empty(sh, np.complex64)
    tm = np.empty(sh, np.complex64)
    slope = np.empty(sh, np.float32)
    gp = np.empty(sh, np.float32)
    gm = np.empty(sh, np.float32)
    mono = np.empty(sh, np.float32)
    resid = np.empty(sh, np.float32)
    tab, tab_step = _monotone_table(plan.order, complex(r[1]), complex(r[-1]), max(int(check), 1))
    _solve_nb(theta, plan.alpha, gy, gx, _geo(plan), complex(r[1]), complex(r[-1]), int(steps), int(check), tab,
              tab_step, psi, G, tp, tm, slope, gp, gm, mono, resid)
    # the solve's trust, folded into the slope: ambiguous (not monotonic) or not converged -> -1
    slope = np.where((mono > 0) & (np.abs(resid) < 1e-3), slope, np.float32(-1.0))
    return G, {1: tp, -1: tm}, slope, {1: gp, -1: gm}


def _model(r: dict[int, complex], psi: np.ndarray, plan: FoldPlan, gy: np.ndarray, gx: np.ndarray):
    """``G = 1 + sum_j r_j gain_j e^{i j chi}``, the terms ``gain_j e^{i j chi}`` and ``d theta/d psi``
    at the phase ``psi`` (gains from the local frequency offset gy, gx)."""
    psi = np.ascontiguousarray(psi, np.float32).copy()
    G, t, slope, _ = _run(psi, plan, r, gy, gx, 0, psi)
    return G, t, slope


def _solve(theta: np.ndarray, plan: FoldPlan, r: dict[int, complex], steps: int, check: int = 0):
    """The true phase psi from the measured theta: ``theta = psi + arg G(N psi + alpha)``.

    Newton steps; the window gains follow the corrected phase's local frequency (taken from
    the raw phase, then once more after the first step). Returns (psi, G, terms, slope, gains,
    (gy, gx)) with ``slope = d theta / d psi``.
    """
    sig = plan.gain_sigma_samples
    theta = np.ascontiguousarray(theta, np.float32)
    psi = theta.copy()
    gy, gx = _local_offset(plan, _smooth(np.exp(1j * psi).astype(np.complex64), sig))
    if r[1] != 0 or r[-1] != 0:
        _run(theta, plan, r, gy, gx, 1, psi)
        gy, gx = _local_offset(plan, _smooth(np.exp(1j * psi).astype(np.complex64), sig))
        steps = max(1, steps - 1)
    else:
        steps = 0
    G, t, slope, gains = _run(theta, plan, r, gy, gx, steps, psi, check)
    return psi, G, t, slope, gains, (gy, gx)


# ----------------------------------------------------------------------------- estimate
def estimate_fold(images: list[np.ndarray], masks: list[np.ndarray], plan: FoldPlan, *,
                  prior: FoldEstimate | None = None, iterations: int | None = None) -> FoldEstimate:
    """Contamination ratios ``r_+-`` of the folded harmonics from analytic images (module doc).

    Gauss-Newton on the high-passed log-modulation and phase of all ``images`` together (the
    ratios belong to the grid, not to one image), ``z = log(b / S(b)) = HP(log G(chi; r)) + z0``
    with a complex offset ``z0`` per image and ``chi`` from the phase corrected with the current
    ``r``; combined with a Gaussian ``prior`` (what earlier frames said) by the information of
    both. The information of the images is the inverse of their cluster-robust (sandwich)
    covariance: neighbouring samples share noise through the band-pass.

    Parameters
    ----------
    images : list of ndarray complex (ny, nx)
        Demodulated analytic images on the plan's grid.
    masks : list of ndarray bool
        Usable samples of each (good modulation).
    plan : FoldPlan
    prior : FoldEstimate, optional
        Default: ``r = 0`` with a standard deviation ``params.prior_std`` per component.
    iterations : int, optional
        Gauss-Newton passes (default ``params.iterations``).

    Returns
    -------
    FoldEstimate
    """
    p = plan.params
    sig = plan.sigma_samples
    smooth = _smooth2
    ry, rx = int(math.ceil(2 * sig[0])), int(math.ceil(2 * sig[1]))
    bs = max(2, int(round(p.block_periods * plan.carrier.period_px / math.sqrt(plan.step[0] * plan.step[1]))))
    if prior is None:
        prior = FoldEstimate({1: 0j, -1: 0j}, np.eye(4) * p.prior_std**2, 0)
    r0 = np.array([prior.r[1].real, prior.r[1].imag, prior.r[-1].real, prior.r[-1].imag])
    info_p = np.linalg.inv(prior.cov + np.eye(4) * 1e-12)
    prep = []
    for b, mk in zip(images, masks):
        b = np.asarray(b, np.complex64)
        mag = np.abs(b)
        sb = smooth(b, sig)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.log(b / sb).astype(np.complex64)  # log-modulation and phase, high-passed
        use = np.asarray(mk, bool) & (mag > 0) & np.isfinite(z)
        use = _erode(use, ry, rx)  # S mixes unusable samples in within its reach
        # and not along the image borders: the FFT joins them, and the jump of an uneven
        # illumination leaks into the band there (as any edge does)
        by = int(math.ceil(p.border_periods * plan.carrier.period_px / plan.step[0])) + ry
        bx = int(math.ceil(p.border_periods * plan.carrier.period_px / plan.step[1])) + rx
        use[:by] = use[-by:] = False
        use[:, :bx] = use[:, -bx:] = False
        if use.sum() < 16:
            continue
        wgt = ((mag / max(float(np.median(mag[use])), 1e-12)) ** 2).astype(np.float32)  # phase noise ~ 1/|A|
        prep.append((b, sb, z, use, wgt, np.angle(b).astype(np.float32)))
    rvec = r0.copy()
    cov, n_used, noise = prior.cov, 0, float("nan")
    for it in range(max(1, iterations or p.iterations) if prep else 0):
        r = {1: complex(rvec[0], rvec[1]), -1: complex(rvec[2], rvec[3])}
        rows = []  # (block key, design, response, weight, kind: 0 log-modulation, 1 phase)
        n_used = 0
        for b, sb, zc, use, wgt, theta in prep:
            psi, G, t, slope, gains, goff = _solve(theta, plan, r, p.newton_steps)
            sel = use & (slope > p.min_slope) & (np.maximum(gains[1], gains[-1]) >= p.min_gain)
            # only where the beat chi runs within the high-pass's reach: where it stands still (the
            # bare plane at exactly 4 px) the ripple cannot be seen, and the regression would fit
            # the noise that chi, taken from the same phase, shares with z (errors in the variables)
            gy, gx = goff
            beat = 2 * np.pi * np.hypot(plan.order * gy + plan.detune[0], plan.order * gx + plan.detune[1]) \
                * p.smooth_periods * plan.carrier.period_px
            sel &= beat >= p.min_beat_rad
            if sel.sum() < 16:
                continue
            # the model's terms from the *smoothed* corrected phase: built from the noisy phase
            # itself they would correlate with the noise in z (errors in the variables), and
            # where chi hardly varies (a flat reference at exactly 4 px) that noise alone would
            # pass for a ripple
            cs = p.chi_smooth_periods * plan.carrier.period_px
            psi_s = np.angle(_smooth2(np.exp(1j * psi).astype(np.complex64), (cs / plan.step[0], cs / plan.step[1])))
            G, t, _ = _model(r, psi_s, plan, *goff)

            def hp(f):
                # the high-pass that z went through, applied to a (complex) model term
                with np.errstate(divide="ignore", invalid="ignore"):
                    return f - smooth(b * f, sig) / sb

            with np.errstate(divide="ignore", invalid="ignore"):
                lg = np.log(G).astype(np.complex64)
            resid = (zc - hp(lg))[sel]
            cols = []
            for j in (1, -1):
                q = hp((t[j] / G).astype(np.complex64))[sel]  # d log G / d r_j, high-passed
                cols += [q, 1j * q]  # d r = u + i v
            C = np.stack(cols, axis=1)
            iy, ix = np.nonzero(sel)
            nbx = (sel.shape[1] + bs - 1) // bs
            blk = (iy // bs) * nbx + ix // bs  # the block of each sample, dense index
            nblk = ((sel.shape[0] + bs - 1) // bs) * nbx
            w = wgt[sel]
            kinds = []
            for part in (np.real, np.imag):  # kind 0: log-modulation rows, 1: phase rows
                Ck = part(C).astype(np.float64)
                Zk = part(resid).astype(np.float64)
                bad = ~(np.all(np.isfinite(Ck), axis=1) & np.isfinite(Zk))
                wk = np.where(bad, 0.0, w).astype(np.float64)
                Ck[bad] = 0.0
                Zk[bad] = 0.0
                # the image's offset, projected out (weighted centring)
                ws = max(float(wk.sum()), 1e-12)
                Ck -= (wk @ Ck) / ws
                Zk -= float(wk @ Zk) / ws
                CW = Ck * wk[:, None]
                kinds.append((Ck, Zk, wk, CW.T @ Ck, CW.T @ Zk, float(wk @ (Zk * Zk)), ws))
            rows.append((blk, nblk, kinds))
            n_used += int(sel.sum())
        if n_used < 64:
            break

        def normal(scale):
            H = sum(kd[3] / scale[k] for _, _, kinds in rows for k, kd in enumerate(kinds))
            g = sum(kd[4] / scale[k] for _, _, kinds in rows for k, kd in enumerate(kinds))
            return H, g

        scale = [1.0, 1.0]
        for _ in range(2):  # feasible weighted least squares: each kind of row by its own noise
            H, g = normal(scale)
            d = np.linalg.lstsq(H, g, rcond=None)[0]
            for k in (0, 1):
                rss = sum(kinds[k][5] - 2 * d @ kinds[k][4] + d @ kinds[k][3] @ d for _, _, kinds in rows)
                wsum = sum(kinds[k][6] for _, _, kinds in rows)
                scale[k] = max(float(rss) / max(wsum, 1e-12), 1e-12)
        noise = math.sqrt(scale[1])
        H, g = normal(scale)
        # cluster-robust information of the images: H M^-1 H, M the covariance of the blocks'
        # summed scores (both kinds of rows of a block together)
        d = np.linalg.lstsq(H, g, rcond=None)[0]
        meat = np.zeros((4, 4))
        for blk, nblk, kinds in rows:
            S = np.zeros((nblk, 4))
            for k, (Ck, Zk, wk, *_rest) in enumerate(kinds):
                u = wk * (Zk - Ck @ d) / scale[k]
                for c in range(4):
                    S[:, c] += np.bincount(blk, weights=Ck[:, c] * u, minlength=nblk)
            meat += S.T @ S
        meat += np.eye(4) * 1e-9 * max(float(np.trace(meat)), 1e-30)
        Mi = np.linalg.inv(meat)
        info_f = H @ Mi @ H
        # MAP step from the current point: data increment d (information info_f) and the prior
        info = info_f + info_p
        cov = np.linalg.inv(info)
        step = cov @ (info_f @ d - info_p @ (rvec - r0))
        # a trust region: the linearisation holds for small steps only
        nrm = float(np.linalg.norm(step))
        rvec = rvec + (step if nrm <= p.max_step else step * (p.max_step / nrm))
    return FoldEstimate({1: complex(rvec[0], rvec[1]), -1: complex(rvec[2], rvec[3])}, cov, n_used, noise)


# ----------------------------------------------------------------------------- correction
def correct_phase(b: np.ndarray, plan: FoldPlan, est: FoldEstimate, *, against: np.ndarray | None = None):
    """Remove the folded harmonics from an analytic image.

    Parameters
    ----------
    b : ndarray complex (coarse)
    plan : FoldPlan
    est : FoldEstimate
    against : ndarray float, optional
        The reference's smoothed corrected phase (``terms[2]`` of its own call): the error
        prediction's terms are then taken at the frame's smoothed phase with its difference to the
        reference shrunk by the noise of that difference (3 sigma), so that the bare plane, where
        frame and reference agree up to their noise, is predicted no error whatever ``r``'s
        uncertainty (at 5 px, N = 5 times the smoothed phase's noise times the first frames'
        uninformative ratios marked half of a flat first frame, QA qa10 F13).

    Returns
    -------
    corrected : ndarray complex64
        ``b / G(chi)``: the fundamental's analytic image.
    slope : ndarray float32
        ``d theta / d psi``: the measured phase's sensitivity to the true one (small: the
        correction amplifies the noise ``1 / slope`` times; negative: ambiguous).
    terms : (dict j -> ndarray complex, ndarray complex, ndarray float)
        ``gain_j e^{i j chi}`` and ``G`` at the smoothed phase (for the error prediction), and that
        phase.
    """
    b = np.asarray(b, np.complex64)
    psi, G, t, slope, _, goff = _solve(np.angle(b).astype(np.float32), plan, est.r, plan.params.newton_steps,
                                       check=16)
    # the error prediction at the smoothed phase: the sensor noise moves the measured chi, not the
    # true one (on the bare plane chi = chi_ref exactly and r does not matter)
    cs = plan.params.chi_smooth_periods * plan.carrier.period_px
    sig = (cs / plan.step[0], cs / plan.step[1])
    psi_s = np.angle(_smooth2(np.exp(1j * psi).astype(np.complex64), sig))
    at = psi_s
    if against is not None:
        # the noise of the smoothed difference: its robust deviation over the frame (mostly the bare
        # plane's), at most 3 times what the samples' own deviation from their smoothing gives over
        # the root of the samples the Gaussian averages (4 pi sy sx; neighbours share the band-
        # pass's noise, so that is a lower end), for frame and reference (sqrt 2)
        dlt = np.angle(np.exp(1j * (psi_s - against)))
        dev = np.abs(np.angle(np.exp(1j * (psi - psi_s))))
        low = 1.4826 * float(np.median(dev)) * math.sqrt(2.0 / max(4 * math.pi * sig[0] * sig[1], 1.0))
        s_n = min(1.4826 * float(np.median(np.abs(dlt))), 3 * low)
        dlt = np.sign(dlt) * np.maximum(np.abs(dlt) - 3 * s_n, 0.0)
        at = (against + dlt).astype(np.float32)
    Gs, ts, _ = _model(est.r, at, plan, *goff)
    return (b / G).astype(np.complex64), slope, (ts, Gs, psi_s)


def _predicted_error(est: FoldEstimate, tg, tg_ref) -> np.ndarray:
    """Standard deviation (rad) of the corrected phase difference due to the uncertainty of r.

    The phase error is ``d eps - d eps_ref`` with ``d eps = Im(sum_j dr_j t_j / G)``, linear in
    (Re, Im) of ``dr_j`` with the covariance ``est.cov``.
    """
    (t, G), (tr, Gr) = tg[:2], tg_ref[:2]
    J = []
    for j in (1, -1):
        d = t[j] / G - tr[j] / Gr
        J += [d.imag, d.real]
    c = est.cov
    var = np.zeros(G.shape, np.float64)
    for a in range(4):
        for bb in range(a, 4):
            if c[a, bb] != 0.0:
                var += (1.0 if a == bb else 2.0) * c[a, bb] * J[a] * J[bb]
    return np.sqrt(np.maximum(var, 0.0)).astype(np.float32)


@dataclass(frozen=True)
class FoldCorrector:
    """Per-frame removal of folded grid harmonics for the pipeline (immutable).

    ``corrector(b, prior=previous_estimate) -> (b_corrected, ok, estimate)``: the ratios are
    estimated from the frame, starting from ``prior`` (the previous frame's estimate: the ratios
    are a constant of the set-up, so the information accumulates over a movie; it is discounted
    by ``params.memory`` per frame so that a slow drift is followed) or, for the first frame,
    from the reference's own estimate. The frame and the reference are corrected, and the
    frame's analytic image is returned multiplied by ``b_ref / corrected(b_ref)`` so that
    ``angle(b_corrected conj(b_ref))`` and ``|b_corrected| / |b_ref|`` are the corrected phase
    difference and modulation ratio against the *uncorrected* reference the caller holds.
    ``ok`` is False where the correction is not safe: a phase that hardly follows the true one
    (``d theta / d psi < params.min_slope``, ambiguous), or a predicted error (2 sigma, from the
    ratios' uncertainty) above ``params.max_error_rad``.
    """

    plan: FoldPlan
    b_ref: np.ndarray = field(repr=False, compare=False)
    ref_estimate: FoldEstimate = field(repr=False, compare=False)
    min_modulation: float = 0.5

    @classmethod
    def for_demodulator(cls, demod, b_ref: np.ndarray, *, min_modulation: float = 0.5,
                        params: FoldParams = FoldParams()) -> "FoldCorrector | None":
        """The corrector for a :class:`moire.fringe.Demodulator`'s grid, or None if nothing folds."""
        cy, cx = demod.centre_bin
        plan = plan_folding(demod.coarse_shape, demod.carrier, step=demod.step,
                            demodulation=(cy / demod.shape[0], cx / demod.shape[1]),
                            radius_fraction=demod.radius_fraction, taper=demod.taper, params=params)
        if plan is None:
            return None
        b_ref = np.asarray(b_ref, np.complex64)
        # the reference alone is no help: at a coincident period (exactly 4 px) its beat chi is
        # constant, and near one (3.9, 4.2 px) chi runs slowly across the image, where the
        # high-pass leaves too little of the ripple to beat the illumination's structure (a
        # biased, over-confident estimate was measured); the frames' relief is what tells
        est = estimate_fold([], [], plan)
        return cls(plan=plan, b_ref=b_ref, ref_estimate=est, min_modulation=float(min_modulation))

    def estimate(self, b: np.ndarray, ok: np.ndarray | None = None, prior: FoldEstimate | None = None) -> FoldEstimate:
        """The ratios from the frame ``b`` and the prior (default: the reference's estimate)."""
        if ok is None:  # usable samples: the pipeline's modulation test
            ok = np.abs(b) >= self.min_modulation * np.abs(self.b_ref)
        pp = self.plan.params
        if prior is None:
            prior = self.ref_estimate
        elif max(prior.std(1), prior.std(-1)) <= pp.settled_std:
            # settled: the ratios are a constant of the set-up, known well enough from earlier
            # frames; the estimate is reused (the costly part of the correction skipped)
            return prior
        else:
            m = self.plan.params.memory
            # discounted information, never below the reference's own
            cov = np.linalg.inv(m * np.linalg.inv(prior.cov + np.eye(4) * 1e-12)
                                + np.linalg.inv(self.ref_estimate.cov + np.eye(4) * 1e-12))
            prior = FoldEstimate(prior.r, cov, prior.n_samples, prior.noise_rad)  # (no reference: r will move)
        # from an informative prior one Gauss-Newton pass suffices
        informative = max(prior.std(1), prior.std(-1)) <= pp.informative_std
        return estimate_fold([b], [ok], self.plan, prior=prior, iterations=1 if informative else None)

    def __call__(self, b: np.ndarray, ok: np.ndarray | None = None, prior: FoldEstimate | None = None, *,
                 frame: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, FoldEstimate]:
        # (frame: the pixels, unused here; :class:`FoldBound` takes the same call)
        est = self.estimate(b, ok, prior)
        if est.reference is None:
            est = replace(est, reference=correct_phase(self.b_ref, self.plan, est))
        rc, slope_r, tg_r = est.reference
        bc, slope, tg = correct_phase(b, self.plan, est, against=tg_r[2])
        err = _predicted_error(est, tg, tg_r)
        pp = self.plan.params
        good = (slope > pp.min_slope) & (slope_r > pp.min_slope) & (2 * err <= pp.max_error_rad)
        # bc conj(rc) = b_c conj(b_ref) with b_c = bc b_ref / rc; |b_c| / |b_ref| = |bc| / |rc|
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(np.abs(rc) > 0, self.b_ref / rc, 1.0)
        return (bc * scale).astype(np.complex64), good, est


# ----------------------------------------------------------------------------- orders not corrected: a bound
@dataclass(frozen=True)
class BoundParams:
    """Parameters of the folded-harmonic bound for orders above ``FoldParams.max_order``.

    Parameters
    ----------
    max_order : int
        Largest N bounded (6, 8, 10 px: the 5th/7th, 7th/9th, 9th/11th harmonics; ``fold_order``
        looks no further than ``FoldParams.n_max``, the 9th).
    max_error_rad : float
        Largest worst-case phase error (rad) the uncorrected folded harmonics may cause at a
        trusted sample. 0.05 rad: about twice the measured phase noise of a frame on the mass
        (0.02-0.03 rad), i.e. not a visible addition to the measurement's own error.
    fit_gain : float
        Samples whose phase feeds the harmonic fit pass either folded term by at most this
        fraction (the band-pass removed them: the phase there is the fundamental's).
    fit_shift : float
        ... and have a local frequency within this fraction of the carrier's (the band-pass
        follows the phase there without a visible error).
    flat_periods : float
        Gaussian sigma (periods) of the local mean the frame is divided by before the fit (the
        reflectance out: a mass darker or brighter than the plane); finer ones let the fringes
        into it (0.35 periods was measured to add 0.005-0.02 to a sinusoid's ratios).
    mean_periods : float
        Gaussian sigma (periods) of the local mean removed from the flattened frame.
    demod_periods : float
        Gaussian sigma (periods) of the local demodulation that gives the fundamental's amplitude
        and phase at the pixels; it passes a folded term by ``exp(-2 pi^2 sigma^2 df^2)``, at most
        0.05 at the fit's samples (``fit_gain`` and ``max_fit_gain`` of the flat-top band-pass).
    phase_periods : float
        Gaussian sigma (periods) of the smoothing (:func:`_smooth2`) of the band-passed phase
        about which the pixels are demodulated.
    block_periods : float
        Side of the blocks of the cluster-robust covariance (periods).
    max_pixels : int
        Pixels used per frame at most (a regular subsample beyond).
    margin : float
        Relative allowance on the measured ratios for what the fit does not model (the band-
        passed phase's own error, which dims the n-th harmonic by ``exp(-n^2 var / 2)``).
    memory : float
        Factor on earlier frames' information when it is combined with a new frame's.
    settled_std : float
        Uncertainty of the folded ratios below which no more frames are fitted.
    chi_smooth_periods : float
        Gaussian sigma (periods) of the smoothing of the phase difference in the bound.
    max_fit_gain : float
        Largest window gain of a folded term at the fit's samples when too few samples have
        ``fit_gain`` (the bound's allowance for it grows as ``gain / (2 (1 - gain))``).
    decide_std : float
        The content decides by its upper bounds (:meth:`HarmonicContent.upper`) once the standard
        uncertainty of both folded ratios is at most this, or when even their lower bounds (2 sigma)
        sum beyond ``max_error_rad``. Before, a sample is marked only where the bound at the
        ratios' lower bounds already exceeds ``max_error_rad``; samples that only the upper bounds
        would mark are kept and their frames counted (``HarmonicContent.undecided_frames``, in the
        note). At 10 px the bound's share from the uncertainty of ``chi`` grows as ``N^2``: with a
        pure sinusoid's ratios measured at 0.004 +- 0.004 it marked a ring about the mass's toe,
        which cut the mass off from the plane (the pipeline then drops it, QA).
    relief_rad : float
        A frame shows relief where its smoothed phase difference exceeds this (rad) beyond 3 times
        its noise (frames with relief kept before any content was measured are counted).
    min_design : float
        Smallest eigenvalue of the fit's Gram matrix ``X^T X / n`` (regressors 1, ``cos n Psi``,
        ``sin n Psi``; ideally 1 and 1/2) for a frame's fit to count: below it the samples take too few
        phases to tell the orders apart (a straight front: 1e-4), and the frame is not measured.
        0.14-0.48 on the slopes of mounds at 6-10 px.
    misfit_ratio, misfit_floor : float
        A block of the fit's samples (``block_periods``) is left out where the mean square of what
        the fit leaves exceeds ``misfit_ratio`` times (its sensor noise + the reference's leftover
        profile, :func:`profile_rest`) + ``misfit_floor ** 2`` (relative to the fundamental's
        amplitude): the pixels there are not the profile at the band-passed phase (a front's phase
        step; module doc). Only with the reference's leftover known (:class:`FoldBound` built with
        the reference image).
    misfit_rounds : int
        Refits after blocks were left out; a frame whose fit still fails is not measured.
    max_fit_error_rad : float
        Largest phase error (rad) of the highest folded harmonic, ``N + 1`` times the fundamental's
        worst-case error, at the samples of a fit that includes samples where the band-pass passes
        the folded terms (it dims that harmonic by about ``J0`` of it: 0.8 rad, 15 %, within
        ``margin``).
    """

    max_order: int = 10
    max_error_rad: float = 0.05
    fit_gain: float = 0.05
    fit_shift: float = 0.25
    flat_periods: float = 0.5
    mean_periods: float = 0.8
    demod_periods: float = 0.8
    phase_periods: float = 1.0
    block_periods: float = 2.0
    max_pixels: int = 1 << 16
    margin: float = 0.2
    memory: float = 0.9
    settled_std: float = 0.002
    chi_smooth_periods: float = 1.0
    max_fit_error_rad: float = 0.8
    max_fit_gain: float = 0.3
    relief_rad: float = 0.05
    decide_std: float = 0.002
    min_design: float = 0.05
    misfit_ratio: float = 2.0
    misfit_floor: float = 0.07
    misfit_rounds: int = 2


@dataclass(frozen=True)
class HarmonicContent:
    """The line profile's folded harmonics measured from the frames' pixels (``c_n / c_1``).

    Attributes
    ----------
    ratio : ndarray complex (N + 2,)
        ``c_n / c_1`` for n = N - 1 and N + 1 (``ratio[1] = 1``; ``ratio[0]`` the mean over ``c_1``),
        phases relative to the fundamental's; other orders 0 (not fitted).
    var : ndarray float (N + 2,)
        Variance of each (sum over real and imaginary parts; cluster-robust; inf: not fitted).
    order : int
        N of the folding: harmonics ``N - 1`` and ``N + 1`` fold onto the carrier.
    n_pixels : int
        Pixels that took part (all frames so far).
    gain : float
        Largest window gain of a folded term at the fit's samples (:meth:`upper`'s allowance).
    unbounded_frames : int
        Frames with relief kept before any could be measured (their error not bounded).
    undecided_frames : int
        Frames whose content was not yet precise enough to decide (``BoundParams.decide_std``) and
        where samples that its upper bounds would have marked were kept (not bounded).
    """

    ratio: np.ndarray = field(repr=False, compare=False)
    var: np.ndarray = field(repr=False, compare=False)
    order: int = 0
    n_pixels: int = 0
    gain: float = 0.0
    unbounded_frames: int = 0
    undecided_frames: int = 0

    def std(self, n: int) -> float:
        """Standard uncertainty of ``|c_n / c_1|`` (root of half the summed variance)."""
        return float(math.sqrt(max(self.var[n], 0.0) / 2))

    def folded(self) -> dict[int, float]:
        """``|r_j|`` of the folded terms (j = +1: harmonic N + 1, -1: N - 1)."""
        n = self.order
        return {j: float(abs(self.ratio[n + j])) if n + j < self.ratio.size else float("nan") for j in (1, -1)}

    def upper(self, margin: float) -> dict[int, float]:
        """An upper bound of ``|r_j|``.

        (1 + margin) times the measured value, plus what the folded terms' own ripple in the fit's
        phase may have taken (where the band-pass passed them by up to ``gain``: at most ``gain / 2``
        of the true sum ``S <= sum_j |r_j| / (1 - gain)``), plus 2 standard uncertainties.
        """
        f = self.folded()
        g = min(self.gain, 0.9)
        taken = g / 2 * (f[1] + f[-1]) / (1 - g)
        return {j: (1 + margin) * (f[j] + taken) + 2 * self.std(self.order + j) for j in (1, -1)}

    def to_dict(self) -> dict:
        n = self.order
        return {"order": n, "harmonics": [n - 1, n + 1], "ratio_abs": [self.folded()[-1], self.folded()[1]],
                "ratio_std": [self.std(n - 1), self.std(n + 1)], "n_pixels": self.n_pixels}


@dataclass(frozen=True)
class Unmeasured:
    """:class:`FoldBound`'s state while no frame's harmonic content could be measured.

    Attributes
    ----------
    order : int
        N of the folding.
    n_frames : int
        Frames with relief so far: kept, their folded-harmonic error not bounded.
    """

    order: int = 0
    n_frames: int = 0


def measure_harmonics(frame: np.ndarray, b: np.ndarray, usable: np.ndarray, plan: FoldPlan,
                      bp: BoundParams = BoundParams(), *, local=None, rest: float | None = None
                      ) -> HarmonicContent | None:
    """The grid's folded harmonics ``c_n / c_1`` (n = N - 1, N + 1) from a frame's pixels.

    Where a layer has a slope, the band-pass removes the folded terms (they move ``1 +- N`` times as
    fast as the fringes, out of the window) and the demodulated phase ``Psi`` is the fundamental's.
    There the relief makes the pixels sample the line profile at many phases, so the intensity,
    less its local mean and over the fundamental's amplitude, is regressed on ``cos n Psi`` and
    ``sin n Psi``: harmonics that the pixel grid folds are told apart by their phase, ``n Psi``,
    which the band-pass does not see. The reference alone cannot do it: at a coincident period
    it samples the profile at N phases only. Covariance cluster-robust over blocks of
    ``bp.block_periods`` periods (neighbouring pixels share texture, blur and the mean's error).
    The frame is first divided by its local mean (``bp.flat_periods``), and ``Psi`` and the
    amplitude at the pixels come from a local Gaussian demodulation (``bp.demod_periods``) about
    the band-passed phase smoothed over ``bp.phase_periods``: the reflectance's edges (a mass of
    another colour than the plane) would otherwise be read as folded harmonics (module doc).

    Parameters
    ----------
    frame : ndarray (ny, nx)
        The camera frame (pixels).
    b : ndarray complex (coarse)
        Its demodulated analytic image on the plan's grid.
    usable : ndarray bool (coarse)
        Samples of good modulation.
    plan : FoldPlan
    bp : BoundParams
    local : ((gy, gx), gains), optional
        The local frequency offset and window gains of ``b`` if already at hand.
    rest : float, optional
        The reference's leftover profile (:func:`profile_rest`): blocks of samples whose residual
        exceeds it and their noise (``bp.misfit_ratio``, ``bp.misfit_floor``) are left out. None: no
        such test.

    Returns
    -------
    HarmonicContent (``c_n / c_1`` for n up to N + 1), or None when too few pixels qualify (no
    slope in the band) or the folded terms spoil the phase the fit needs.
    """
    c = plan.carrier
    b = np.asarray(b, np.complex64)
    if local is None:
        es = _smooth(np.exp(1j * np.angle(b)).astype(np.complex64), plan.gain_sigma_samples)
        gy, gx = _local_offset(plan, es)
        local = ((gy, gx), window_gains(plan, gy, gx))
    (gy, gx), gains = local
    gmax = np.maximum(gains[1], gains[-1])
    base = np.asarray(usable, bool) & (np.hypot(gy, gx) / c.frequency <= bp.fit_shift)
    # first where the band-pass removed the folded terms (the phase is the fundamental's); if too
    # few samples qualify (gentle slopes: at 6 px the 5th harmonic's term leaves the band only
    # beyond 0.12 of the carrier's frequency), also where it passes them up to bp.max_fit_gain:
    # the fundamental's regressor, cos of a phase that carries the folded ripple, then holds a part
    # of the folded harmonics' pixel signal (first order: up to g/2 of the sum of the ratios, which
    # HarmonicContent.upper adds back), and the ripple dims the fitted harmonics (second order,
    # J0 of (N + 1) times the phase error: within the margin while below bp.max_fit_error_rad)
    for tier in (bp.fit_gain, bp.max_fit_gain):
        got = _fit_profile(frame, b, base & (gmax <= tier), plan, bp, tier, rest)
        if got is None:
            continue
        up = got.upper(bp.margin)
        delta = math.asin(min(1.0, (up[1] + up[-1]) * tier))
        if tier == bp.fit_gain or (plan.order + 1) * delta <= bp.max_fit_error_rad:
            return got
        return None  # the folded terms spoil the phase the fit needs: not measurable from this frame
    return None


def _fit_profile(frame: np.ndarray, b: np.ndarray, sel: np.ndarray, plan: FoldPlan, bp: BoundParams,
                 gain: float = 0.0, rest: float | None = None) -> HarmonicContent | None:
    """The regression of :func:`measure_harmonics` on the coarse samples ``sel`` (None: too few),
    ``gain`` the largest window gain of a folded term there, ``rest`` the reference's share of the
    profile that the fit leaves in its residual (:func:`profile_rest`; None: no misfit test)."""
    c = plan.carrier
    n_fit = plan.order + 1
    sy, sx = plan.step
    # away from unusable samples and the borders (the band-pass and the mean mix them in)
    ry = int(math.ceil(0.5 * c.period_px / sy))
    rx = int(math.ceil(0.5 * c.period_px / sx))
    sel = _erode(sel, ry, rx)
    by, bx = 4 * ry, 4 * rx
    sel[:by] = sel[-by:] = False
    sel[:, :bx] = sel[:, -bx:] = False
    if sel.sum() < 16:
        return None
    ny, nx = frame.shape
    iy = np.clip(np.rint(np.arange(ny) / sy).astype(np.intp), 0, sel.shape[0] - 1)
    ix = np.clip(np.rint(np.arange(nx) / sx).astype(np.intp), 0, sel.shape[1] - 1)
    rows = np.flatnonzero(sel[iy].any(axis=1))
    py, px = np.nonzero(sel[iy[rows]][:, ix])
    py = rows[py]
    if py.size > bp.max_pixels:  # a regular subsample: every k-th pixel in raster order
        k = int(math.ceil(py.size / bp.max_pixels))
        py, px = py[::k], px[::k]
    n_par = 7
    if py.size < 64 * n_par:
        return None
    P = c.period_px
    s_f, s_m, s_d = bp.flat_periods * P, bp.mean_periods * P, bp.demod_periods * P
    pad = int(math.ceil(3 * (s_f + s_m + s_d)))
    y0, y1 = max(int(py.min()) - pad, 0), min(int(py.max()) + pad + 1, ny)
    x0, x1 = max(int(px.min()) - pad, 0), min(int(px.max()) + pad + 1, nx)
    dev, zh, thp, y0, x0 = _local_fundamental(frame, b, plan, bp, (y0, y1, x0, x1))
    ly, lx = py - y0, px - x0
    z = np.empty(py.size, np.complex128)
    t_base = np.empty(py.size, np.float64)
    _at_pixels_nb(zh, thp, ly.astype(np.intp), lx.astype(np.intp), z, t_base)
    amp = 2 * np.abs(z)
    ok = amp > 0
    base = t_base + 2 * np.pi * (plan.demodulation[0] * py + plan.demodulation[1] * px)
    psi = (base + np.angle(z))[ok]
    yv = (dev[ly, lx].astype(np.float64) / np.where(ok, amp, 1.0))[ok]
    noise = None
    if rest is not None:
        # the sensor noise of yv at each pixel, from its second difference along the fringe lines
        noise = (_line_noise(dev, plan, (ly, lx)) / np.where(ok, amp, 1.0) ** 2)[ok]
    py, px = py[ok], px[ok]
    # the fundamental and the two folded harmonics; the others, orthogonal to these where the relief
    # makes Psi run through many cycles, are left in the residual (fewer unknowns: a narrow ring of
    # slope, as on a steep young cap, still gives enough independent blocks)
    orders = np.array([1, plan.order - 1, plan.order + 1])
    ph = psi[:, None] * orders[None, :]
    X_all = np.concatenate([np.ones((psi.size, 1)), np.cos(ph), np.sin(ph)], axis=1)
    B = max(2, int(round(bp.block_periods * c.period_px)))
    nbx = (nx + B - 1) // B
    cell = (py // B) * nbx + px // B
    keep = np.ones(psi.size, bool)
    for _ in range(bp.misfit_rounds + 1):
        if keep.sum() < 64 * n_par:
            return None
        X, yk = X_all[keep], yv[keep]
        XtX = X.T @ X
        # The orders are told apart only where Psi runs through many values over the samples: then
        # the regressors are orthogonal (their Gram matrix, XtX / n, is diag(1, 1/2, ..., 1/2)).
        # Where the samples take few phases - a straight front across the image (a layer flowing in
        # through its edge) gives a strip a few pixels wide, the same in every row: one phase per
        # column - the orders fold onto each other as at the bare plane's pixels, the Gram matrix
        # loses its rank, and the front's phase step is fitted as harmonics (QA qa10 F2: |c9/c1| =
        # 0.67 on a pure cosine grid at 10 px, smallest eigenvalue 1e-4; the whole movie was then
        # marked). Measured >= 0.14 on the slopes of mounds.
        if np.linalg.eigvalsh(XtX / yk.size).min() < bp.min_design:
            return None
        try:
            bread = np.linalg.inv(XtX)
        except np.linalg.LinAlgError:
            return None
        beta = bread @ (X.T @ yk)
        e = yk - X @ beta
        _, blk = np.unique(cell[keep], return_inverse=True)
        n_blk = int(blk.max()) + 1
        if n_blk < n_par:
            return None  # too few independent pieces of the image for the covariance
        if rest is None:
            break
        # The model's check: what the fit leaves must be what the plane's pixels leave - the
        # profile's other harmonics (the reference's, ``rest``) and the sensor noise - in every
        # block. Where the band-pass cannot follow the phase at the pixels (a front's step of 2.2
        # rad within a pixel or two, which it spreads over two periods), the pixels do not show
        # the profile at Psi: residuals of 0.12-0.34 of the fundamental (0.01-0.06 on mounds) and
        # |c11/c1| = 0.19 read on a pure cosine at a front 10 degrees off the lines (QA qa10 F2).
        # Such blocks are left out and the rest fitted again; a frame still failing is not measured.
        cnt = np.bincount(blk, minlength=n_blk)
        e2 = np.bincount(blk, weights=e * e, minlength=n_blk) / cnt
        nz = np.bincount(blk, weights=noise[keep], minlength=n_blk) / cnt
        bad = e2 > bp.misfit_ratio * (nz + rest) + bp.misfit_floor ** 2
        if not bad.any():
            break
        idx = np.flatnonzero(keep)
        keep[idx[bad[blk]]] = False
    else:
        return None
    psi_k = psi[keep]
    S = np.stack([np.bincount(blk, weights=X[:, k] * e, minlength=n_blk) for k in range(n_par)], axis=1)
    corr = n_blk / (n_blk - 1) * (psi_k.size - 1) / max(psi_k.size - n_par, 1)
    cov = corr * bread @ (S.T @ S) @ bread
    k = orders.size
    a = beta[1:k + 1] - 1j * beta[k + 1:]  # 2 c_n / |c1| for the orders
    va = np.diag(cov)[1:k + 1] + np.diag(cov)[k + 1:]
    ratio = np.zeros(n_fit + 1, np.complex128)
    var = np.full(n_fit + 1, np.inf)  # orders not fitted: unknown
    ratio[orders] = a / a[0]
    var[orders] = va / abs(a[0]) ** 2
    var[1] = 0.0
    ratio[0] = 2 * beta[0] / a[0]
    var[0] = 0.0
    return HarmonicContent(ratio=ratio, var=var, order=plan.order, n_pixels=int(psi_k.size), gain=float(gain))


def _local_fundamental(frame: np.ndarray, b: np.ndarray, plan: FoldPlan, bp: BoundParams,
                       box: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """The flattened frame and its fundamental, by local demodulation, in a box of the frame.

    Returns
    -------
    dev : ndarray float32 (box)
        The frame divided by its local mean, less its local mean.
    zh : ndarray float32 (half box, 2)
        ``z = G * (dev exp(-i base))`` on the 2 x 2 means (half-pixel ``(j, i)`` centred on pixel
        ``(2 j + 0.5, 2 i + 0.5)`` of the box): the fundamental's amplitude is ``2 |z|``, its phase
        ``base + arg z``.
    thp : ndarray float32 (box, 2)
        The band-passed phasor smoothed over ``bp.phase_periods`` at the box's pixels (``base`` is
        its angle plus the demodulation's carrier).
    y0, x0 : int
        The box's first row and column (the box is made even: it may grow by one up or left).
    """
    import cv2

    y0, y1, x0, x1 = box
    ny, nx = frame.shape
    sy, sx = plan.step
    P = plan.carrier.period_px
    s_f, s_m, s_d = bp.flat_periods * P, bp.mean_periods * P, bp.demod_periods * P
    # The profile is read from the frame flattened by its local mean (a fine Gaussian: the
    # reflectance multiplies the fringes, and the edge of a mass darker or brighter than the plane
    # is a step in it), less its mean, over the fundamental's amplitude and at its phase as a local
    # Gaussian demodulation gives them at the pixels (short reach, no ringing), about the band-
    # passed phase smoothed over a period. Read from ``b`` itself (a flat-top band-pass, whose
    # response to such a step reaches two to three periods into the mass and rings at the
    # window's edge, where the folded terms' beat lies at the fit's samples) and against a mean
    # over a period, grains of 0.6 of the plane's reflectance at 10 px read as |c9/c1| = 0.01-0.02
    # on a pure sinusoid (QA) and the resting deposit was marked untrusted.
    # an even box (the smooth fields below live on its 2 x 2 means): grown inside the frame, or
    # its last row / column repeated
    y1, y0 = (y1 + 1, y0) if (y1 - y0) % 2 and y1 < ny else ((y1, y0 - 1) if (y1 - y0) % 2 and y0 > 0 else (y1, y0))
    x1, x0 = (x1 + 1, x0) if (x1 - x0) % 2 and x1 < nx else ((x1, x0 - 1) if (x1 - x0) % 2 and x0 > 0 else (x1, x0))
    roi = np.ascontiguousarray(frame[y0:y1, x0:x1], np.float32)
    if roi.shape[0] % 2 or roi.shape[1] % 2:
        roi = np.pad(roi, ((0, roi.shape[0] % 2), (0, roi.shape[1] % 2)), mode="edge")
    hy, hx = roi.shape[0] // 2, roi.shape[1] // 2

    def blur(a, sig):
        k = 2 * int(math.ceil(3 * sig)) + 1
        return cv2.GaussianBlur(a, (k, k), sigmaX=sig, sigmaY=sig, borderType=cv2.BORDER_REFLECT)

    # Gaussians of 5 px and more, on the 2 x 2 means (half-pixel (j, i) is centred on pixel
    # (2 j + 0.5, 2 i + 0.5)) and back bilinearly: what they pass is smooth on that grid
    def half(a):
        return cv2.resize(a, (hx, hy), interpolation=cv2.INTER_AREA)

    def smooth(a, sig):
        return cv2.resize(blur(half(a), sig / 2), (2 * hx, 2 * hy), interpolation=cv2.INTER_LINEAR)

    level = smooth(roi, s_f)
    floor = np.float32(1e-6 * max(float(np.abs(level).max()), 1e-30))
    u = roi / np.maximum(level, floor)
    dev = u - smooth(u, s_m)
    # the phase about which the pixels are demodulated: the band-passed phase smoothed over a
    # period (its ringing and any folded ripple left out), bilinear on the half grid and then at the
    # pixels, plus the demodulation's carrier
    sm = bp.phase_periods * P
    unit = np.where(np.abs(b) > 0, b / np.maximum(np.abs(b), 1e-30), 1.0).astype(np.complex64)
    th = _smooth2(unit, (sm / sy, sm / sx))
    mapy = np.repeat(((y0 + 2 * np.arange(hy) + 0.5) / sy).astype(np.float32)[:, None], hx, axis=1)
    mapx = np.repeat(((x0 + 2 * np.arange(hx) + 0.5) / sx).astype(np.float32)[None, :], hy, axis=0)
    two = np.ascontiguousarray(np.stack([th.real, th.imag], axis=-1), np.float32)
    thp = cv2.resize(cv2.remap(two, mapx, mapy, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE),
                     (2 * hx, 2 * hy), interpolation=cv2.INTER_LINEAR)
    # dev exp(-i base), exp(-i base) = conj(t) exp(-i carrier) (t the smoothed phasor made unit, the
    # carrier's phasor separable), in one pass
    ry_, rx_ = y0 + np.arange(2 * hy), x0 + np.arange(2 * hx)
    ey = np.exp(-2j * np.pi * np.mod(plan.demodulation[0] * ry_, 1.0))
    ex = np.exp(-2j * np.pi * np.mod(plan.demodulation[1] * rx_, 1.0))
    dz = np.empty(dev.shape + (2,), np.float32)
    _demodulate_nb(np.ascontiguousarray(dev, np.float32), thp, ey.real.copy(), ey.imag.copy(), ex.real.copy(),
                   ex.imag.copy(), dz)
    # z = G * (dev exp(-i base)) is smooth (sigma s_d, at least 6 px): on the half grid, read
    # bilinearly at the pixels
    zh = np.ascontiguousarray(blur(half(dz), s_d / 2), np.float32)
    return dev, zh, thp, y0, x0


def _line_step(plan: FoldPlan) -> tuple[int, int]:
    """The pixel step (dy, dx) along which the carrier's phase changes least (modulo a cycle): about
    along the fringe lines."""
    kx, ky = plan.carrier.kx, plan.carrier.ky
    steps = ((1, 0), (0, 1), (1, 1), (1, -1))
    return min(steps, key=lambda s: abs((ky * s[0] + kx * s[1] + 0.5) % 1.0 - 0.5))


def _line_noise(dev: np.ndarray, plan: FoldPlan, at: tuple[np.ndarray, np.ndarray] | None = None,
                lag: int = 3) -> np.ndarray:
    """The noise variance of ``dev``, ``d2^2 / 6`` per pixel with ``d2`` its second difference along
    the fringe lines at ``lag`` pixels (``var(d2) = 6 sigma^2`` for white noise; the profile changes
    little along the lines). 3 px: a camera's blur or the grains' texture correlate neighbouring
    pixels, whose difference then misses most of their noise (1 px read a third of a 10 % texture's).
    Unsmoothed: the callers average it over blocks. ``at`` = (rows, columns): only there."""
    dy, dx = _line_step(plan)
    dy, dx = lag * dy, lag * dx
    ny, nx = dev.shape
    if at is None:
        rows, cols = np.mgrid[0:ny, 0:nx]
    else:
        rows, cols = at
    f = dev[np.clip(rows + dy, 0, ny - 1), np.clip(cols + dx, 0, nx - 1)]
    b = dev[np.clip(rows - dy, 0, ny - 1), np.clip(cols - dx, 0, nx - 1)]
    d2 = f.astype(np.float64) - 2 * dev[rows, cols] + b
    return d2 * d2 / 6.0


def profile_rest(reference: np.ndarray, b_ref: np.ndarray, plan: FoldPlan, bp: BoundParams = BoundParams(),
                 box_px: int = 384) -> float:
    """What the fundamental leaves of the plane's pixels, less the sensor noise: the share (of the
    fundamental's amplitude, squared) of the line profile's harmonics that :func:`measure_harmonics`
    leaves in its residual.

    At the reference's pixels the folded harmonics ``N -+ 1`` beat with the fundamental and are part
    of it (at a coincident period they are the same frequency there); every other harmonic is left
    over, as on the slopes where the frames' fit has ``N -+ 1`` among its regressors. The median over
    blocks of ``bp.block_periods`` periods in a central box of at most ``box_px`` (the profile is the
    grid's, the same everywhere; a band of 4 periods along the borders stays out).

    Parameters
    ----------
    reference : ndarray (ny, nx)
        The reference image (pixels).
    b_ref : ndarray complex (coarse)
        Its band-passed analytic image on the plan's grid.
    plan : FoldPlan
    bp : BoundParams
    box_px : int
        Side of the central box read (px), within the border band.

    Returns
    -------
    float
        ``max(mean (y - cos psi)^2 - noise, 0)`` with ``y`` the flattened pixels over the
        fundamental's amplitude and ``psi`` its phase.
    """
    import cv2

    ref = np.asarray(reference, np.float32)
    ny, nx = ref.shape
    m = int(math.ceil(4 * plan.carrier.period_px))
    hy, hx = min(ny, box_px + 2 * m), min(nx, box_px + 2 * m)
    by0, bx0 = (ny - hy) // 2, (nx - hx) // 2
    dev, zh, thp, y0, x0 = _local_fundamental(ref, b_ref, plan, bp, (by0, by0 + hy, bx0, bx0 + hx))
    h, w = dev.shape
    zf = cv2.resize(zh, (w, h), interpolation=cv2.INTER_LINEAR)
    z = zf[..., 0] + 1j * zf[..., 1]
    amp = 2 * np.abs(z)
    ry_, rx_ = y0 + np.arange(h), x0 + np.arange(w)
    base = (np.arctan2(thp[..., 1], thp[..., 0]) + 2 * np.pi * (plan.demodulation[0] * ry_[:, None]
                                                                + plan.demodulation[1] * rx_[None, :]))
    ok = amp > 1e-6 * max(float(amp.max()), 1e-30)
    r2 = np.where(ok, (dev / np.where(ok, amp, 1.0) - np.cos(base + np.angle(z))) ** 2, np.nan)
    nz = np.where(ok, _line_noise(dev, plan) / np.where(ok, amp, 1.0) ** 2, np.nan)
    # (m from the box's edges: the image's border band, or the box's own, where its smoothing reflects)
    B = max(2, int(round(bp.block_periods * plan.carrier.period_px)))
    r2, nz = r2[m:h - m, m:w - m], nz[m:h - m, m:w - m]
    if r2.shape[0] < B or r2.shape[1] < B:
        return float(max(np.nanmedian(r2) - np.nanmedian(nz), 0.0))
    hb, wb = r2.shape[0] // B, r2.shape[1] // B

    def blocks(a):
        return np.nanmean(a[:hb * B, :wb * B].reshape(hb, B, wb, B), axis=(1, 3))

    with np.errstate(all="ignore"):
        return float(max(np.nanmedian(blocks(r2) - blocks(nz)), 0.0))


@njit(cache=True, nogil=True)
def _demodulate_nb(dev, thp, eyr, eyi, exr, exi, out):  # pragma: no cover - compiled
    """``out[..., 0] + i out[..., 1] = dev conj(t / |t|) e_y e_x`` per pixel (``t = thp[..., 0] + i
    thp[..., 1]``, ``e_y + i ...`` the carrier's phasors along y and x)."""
    ny, nx = dev.shape
    for i in range(ny):
        a, c = eyr[i], eyi[i]
        for j in range(nx):
            tr, ti = thp[i, j, 0], thp[i, j, 1]
            m = math.sqrt(tr * tr + ti * ti)
            if m > 0.0:
                tr /= m
                ti /= m
            er = a * exr[j] - c * exi[j]
            ei = a * exi[j] + c * exr[j]
            d = dev[i, j]
            out[i, j, 0] = d * (tr * er + ti * ei)
            out[i, j, 1] = d * (tr * ei - ti * er)


@njit(cache=True, nogil=True)
def _at_pixels_nb(zh, thp, ly, lx, z, base):  # pragma: no cover - compiled
    """At pixels ``(ly, lx)`` of the box: ``z`` bilinear from the half grid ``zh`` (half-pixel ``(j, i)``
    centred on pixel ``(2 j + 0.5, 2 i + 0.5)``), ``base`` the phase of ``thp`` there."""
    hy, hx = zh.shape[0], zh.shape[1]
    for k in range(ly.size):
        fy, fx = (ly[k] - 0.5) / 2.0, (lx[k] - 0.5) / 2.0
        j0 = min(max(int(math.floor(fy)), 0), hy - 2)
        i0 = min(max(int(math.floor(fx)), 0), hx - 2)
        ty = min(max(fy - j0, 0.0), 1.0)
        tx = min(max(fx - i0, 0.0), 1.0)
        w00, w01, w10, w11 = (1 - ty) * (1 - tx), (1 - ty) * tx, ty * (1 - tx), ty * tx
        re = w00 * zh[j0, i0, 0] + w01 * zh[j0, i0 + 1, 0] + w10 * zh[j0 + 1, i0, 0] + w11 * zh[j0 + 1, i0 + 1, 0]
        im = w00 * zh[j0, i0, 1] + w01 * zh[j0, i0 + 1, 1] + w10 * zh[j0 + 1, i0, 1] + w11 * zh[j0 + 1, i0 + 1, 1]
        z[k] = complex(re, im)
        base[k] = math.atan2(thp[ly[k], lx[k], 1], thp[ly[k], lx[k], 0])


def _combine(old: HarmonicContent | None, new: HarmonicContent | None, memory: float) -> HarmonicContent | None:
    """Inverse-variance combination of two measurements of the same profile (earlier discounted)."""
    if old is None or new is None:
        return new if old is None else old
    w_old = memory / np.maximum(old.var, 1e-12)
    w_new = 1.0 / np.maximum(new.var, 1e-12)
    w = w_old + w_new
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(w > 0, (old.ratio * w_old + new.ratio * w_new) / w, 0.0)
        var = np.where(w > 0, 1.0 / w, np.inf)
    var[1] = 0.0
    ratio[1] = 1.0
    return HarmonicContent(ratio=ratio, var=var, order=new.order, n_pixels=old.n_pixels + new.n_pixels,
                           gain=max(old.gain, new.gain), unbounded_frames=max(old.unbounded_frames, new.unbounded_frames),
                           undecided_frames=max(old.undecided_frames, new.undecided_frames))


@njit(cache=True, nogil=True)
def _bound_nb(mode, dth, chi, chi_ref, gp, gm, gpr, gmr, n, up_p, up_m, rp, rm, var_p, var_m, stop, out):  # pragma: no cover
    """Per sample, the smaller of the worst-case bound (``mode & 1``, :func:`fold_error_bound`) and
    the predicted error with its allowances (``mode & 2``, :func:`predicted_fold_error`), rad; the
    prediction is skipped where the worst case is already at most ``stop``. Serial, as the
    pipeline's per-sample kernels (a thread gang beside the read-ahead thread's FFT would wait)."""
    ny, nx = dth.shape
    arp, arm = abs(rp), abs(rm)
    sp, sm = math.sqrt(max(var_p, 0.0)), math.sqrt(max(var_m, 0.0))
    for i in range(ny):
        for j in range(nx):
            a, b, ar, br = gp[i, j], gm[i, j], gpr[i, j], gmr[i, j]
            rs = up_p * a + up_m * b
            rr = up_p * ar + up_m * br
            best = math.inf
            if mode & 1:
                best = math.asin(min(rs, 1.0)) + math.asin(min(rr, 1.0))
                big = max(rs, rr)
                if big < 1.0:
                    k = big * n / (1.0 - big)
                    if k < 1.0:
                        dg = up_p * abs(a - ar) + up_m * abs(b - br)
                        best = min(best, (k * abs(dth[i, j]) + dg / (1.0 - big)) / (1.0 - k))
            if mode & 2 and rs < 1.0 and rr < 1.0 and best > stop:
                # chi from the measured phase carries N times the folded error: one fixed-point step
                # leaves q = N x / (1 - x) of it, plus N times what the prediction does not know; this
                # part alone can settle it (a sharp grid: the rest is not worth computing)
                pred = 0.0
                for side in range(2):
                    g1 = a if side == 0 else ar
                    g2 = b if side == 0 else br
                    x = rs if side == 0 else rr
                    slack = ((up_p - arp) * g1 + (up_m - arm) * g2) / (1.0 - x)
                    q = n * x / (1.0 - x)
                    pred += x / (1.0 - x) * (q * n * math.asin(min(x, 1.0)) + n * slack)
            if mode & 2 and rs < 1.0 and rr < 1.0 and best > stop and (stop < 0.0 or pred <= stop):
                g_f = 1.0 + 0j
                g_r = 1.0 + 0j
                tpf = tmf = tpr = tmr = 0j
                for side in range(2):
                    c = chi[i, j] if side == 0 else chi_ref[i, j]
                    g1 = a if side == 0 else ar
                    g2 = b if side == 0 else br
                    e = complex(math.cos(c), math.sin(c))
                    g0 = 1.0 + rp * g1 * e + rm * g2 * e.conjugate()
                    c1 = c - n * math.atan2(g0.imag, g0.real)
                    e = complex(math.cos(c1), math.sin(c1))
                    tp, tm = g1 * e, g2 * e.conjugate()
                    gg = 1.0 + rp * tp + rm * tm
                    if side == 0:
                        g_f, tpf, tmf = gg, tp / gg, tm / gg
                    else:
                        g_r, tpr, tmr = gg, tp / gg, tm / gg
                ratio = g_f * g_r.conjugate()
                pred += abs(math.atan2(ratio.imag, ratio.real))
                # var = E |dr|^2, isotropic: Var Im(dr d) = |d|^2 E |dr|^2 / 2
                pred += 2.0 * math.sqrt(var_p * abs(tpf - tpr) ** 2 / 2 + var_m * abs(tmf - tmr) ** 2 / 2)
                sys_ = (up_p - arp - 2 * sp) * (abs(tpf) + abs(tpr)) + (up_m - arm - 2 * sm) * (abs(tmf) + abs(tmr))
                pred += max(sys_, 0.0)
                best = min(best, pred)
            elif mode & 2 and rs < 1.0 and rr < 1.0 and best > stop:
                best = min(best, pred)  # (its first part: already beyond stop)
            out[i, j] = best


def _bound_call(mode, dth, chi, chi_ref, gains, gains_ref, upper, order, content=None, stop=-1.0):
    """:func:`_bound_nb` on arrays (float32) and the content's ratios; returns the bound, rad."""
    shape = np.shape(dth)
    f32 = lambda v: np.ascontiguousarray(v, np.float32).reshape(-1, shape[-1] if shape else 1)  # noqa: E731
    dth = f32(dth)
    out = np.empty(dth.shape, np.float32)
    rp = rm = 0j
    vp = vm = 0.0
    if content is not None:
        n = content.order
        rp, rm = complex(content.ratio[n + 1]), complex(np.conj(content.ratio[n - 1]))
        vp, vm = float(content.var[n + 1]), float(content.var[n - 1])
    _bound_nb(int(mode), dth, f32(chi), f32(chi_ref), f32(gains[1]), f32(gains[-1]), f32(gains_ref[1]),
              f32(gains_ref[-1]), float(order), float(upper[1]), float(upper[-1]), rp, rm, vp, vm, float(stop), out)
    return out.reshape(shape)


def fold_error_bound(dtheta: np.ndarray, gains: dict, gains_ref: dict, upper: dict[int, float], order: int
                     ) -> np.ndarray:
    """Worst-case phase error (rad) of the folded terms in a phase difference against the reference.

    The error is ``arg G(chi; g) - arg G(chi_ref; g_ref)`` with ``G = 1 + sum_j r_j g_j e^{i j chi}``.
    Two bounds, the smaller one holds: each term alone is at most ``asin(sum_j |r_j| g_j)``; and
    along the way from the reference's ``(chi_ref, g_ref)`` to the frame's, ``|d arg G| <= |dG| /
    |G|`` with ``|G| >= 1 - R`` (R the larger of the two sums) gives ``|err| <= K |dpsi| + D`` with
    ``K = R N / (1 - R)``, ``D = sum_j |r_j| |g_j - g_ref_j| / (1 - R)``, since ``chi - chi_ref = N
    dpsi`` (N an integer: a wrapped difference will do). ``dpsi`` is the *true* difference; the
    measured one is ``dtheta = dpsi + err``, so ``|err| <= (K |dtheta| + D) / (1 - K)`` where ``K <
    1`` (the map from true to measured phase is monotonic); where ``K >= 1`` a measured difference
    near 0 may hide a true one (the measured phase goes back and forth: a sharp grid), and only the
    first bound is left. The second is what keeps the bare plane of a soft grid: there the frame's
    ripple is the reference's and cancels.

    Parameters
    ----------
    dtheta : ndarray float
        Measured phase difference frame - reference (wrapped), rad.
    gains, gains_ref : dict j -> ndarray
        Window gains of the folded terms at the frame's and the reference's local frequency.
    upper : dict j -> float
        Upper bounds of ``|r_j|``.
    order : int
        N.
    """
    z = np.zeros(np.shape(dtheta), np.float32)
    return _bound_call(1, dtheta, z, z, gains, gains_ref, upper, order)


def predicted_fold_error(chi: np.ndarray, chi_ref: np.ndarray, gains: dict, gains_ref: dict,
                         content: HarmonicContent, margin: float) -> np.ndarray:
    """The folded terms' phase error in a phase difference as predicted from the measured ratios,
    plus its uncertainty (rad): an upper bound, tighter than :func:`fold_error_bound` when the
    ratios are small and known.

    With ``r_+ = c_{N+1} / c_1`` and ``r_- = conj(c_{N-1} / c_1)`` (phases as
    :func:`measure_harmonics` measures them, against the fundamental's phase ``Psi``: the model's
    convention with ``chi = N theta + alpha``), the error is ``eps = arg G(chi; g) - arg G(chi_ref;
    g_ref)``. Added to ``|eps|``: 2 standard deviations from the ratios' covariance (linearised,
    ``d eps = Im(sum_j dr_j (g_j e^{i j chi} / G - ...ref))``); the systematic allowance of
    :meth:`HarmonicContent.upper` (``margin`` times ``|r_j|`` and what the fit's own ripple took),
    at most ``(|g_j / G| + |g_ref_j / G_ref|)`` rad per unit; and the error of ``chi`` itself, taken
    from the measured phase (``N`` times the fundamental's worst-case error, times ``R / (1 - R)``,
    the largest ``|d eps / d chi|``), for frame and reference, after one fixed-point step that takes
    the predicted error out of ``chi``.

    Parameters
    ----------
    chi, chi_ref : ndarray float
        The beat ``N theta + alpha`` of the frame and of the reference (smoothed phases), rad.
    gains, gains_ref : dict j -> ndarray
        Window gains of the folded terms.
    content : HarmonicContent
    margin : float
        As :class:`BoundParams`.
    """
    z = np.zeros(np.shape(chi), np.float32)
    return _bound_call(2, z, chi, chi_ref, gains, gains_ref, content.upper(margin), content.order, content)


@dataclass(frozen=True)
class FoldBound:
    """Per-frame trust test for folded harmonics of an order that is not corrected (immutable).

    At 6 and 8 px (N = 6, 8) the folded 5th/7th or 7th/9th harmonics are not removed
    (module doc: their ripple cannot be estimated soundly from the band-passed image). Instead
    the grid's harmonic content is measured from the frames' pixels (:func:`measure_harmonics`),
    and a sample is trusted only where the phase error those harmonics can cause
    (:func:`fold_error_bound` and :func:`predicted_fold_error`, with upper bounds of the measured
    ratios) stays within ``params.max_error_rad``: a soft grid keeps everything, a sharp one loses
    the mass and, where the measured phase is not monotonic in the true one, the plane too. Before
    any frame could be measured (no usable slope yet) nothing is marked: the movie is, by the
    note (:func:`fold_note`), with the number of such frames; while the ratios are not yet known
    to ``params.decide_std``, only samples beyond the bound at the ratios' lower bounds are marked
    (the frames where more would have been are counted in ``HarmonicContent.undecided_frames``).

    ``bound(b, ok=None, prior=None, frame=...) -> (b, good, content)``: ``b`` returned unchanged,
    ``good`` the trust mask (coarse), ``content`` the :class:`HarmonicContent` so far (pass it
    back as ``prior`` with the next frame), or :class:`Unmeasured` while no frame had a usable
    slope (then nothing is marked, the frames with relief are counted and the note says so).
    """

    plan: FoldPlan
    b_ref: np.ndarray = field(repr=False, compare=False)
    gains_ref: dict = field(repr=False, compare=False)
    theta_ref: np.ndarray = field(repr=False, compare=False)
    unit_ref: np.ndarray = field(repr=False, compare=False)
    min_modulation: float = 0.5
    params: BoundParams = BoundParams()
    ref_gain_max: tuple = (math.inf, math.inf)  # largest gains_ref[+1], gains_ref[-1] (the quick test)
    rest: float | None = None  # the reference's leftover profile (profile_rest), None if not given

    @classmethod
    def for_demodulator(cls, demod, b_ref: np.ndarray, *, min_modulation: float = 0.5,
                        params: BoundParams = BoundParams(), fold_params: FoldParams = FoldParams(),
                        reference: np.ndarray | None = None) -> "FoldBound | None":
        """The bound for a :class:`moire.fringe.Demodulator`'s grid, or None if nothing folds or the
        order is corrected (:class:`FoldCorrector`). With the ``reference`` image (pixels), the
        harmonic fits are checked against the profile the plane shows (:func:`profile_rest`)."""
        found = fold_order(demod.carrier, radius_fraction=demod.radius_fraction, n_max=fold_params.n_max)
        if found is None or not fold_params.max_order < found[0] <= params.max_order:
            return None
        cy, cx = demod.centre_bin
        plan = plan_folding(demod.coarse_shape, demod.carrier, step=demod.step,
                            demodulation=(cy / demod.shape[0], cx / demod.shape[1]),
                            radius_fraction=demod.radius_fraction, taper=demod.taper,
                            params=replace(fold_params, max_order=found[0]))
        b_ref = np.asarray(b_ref, np.complex64)
        es = _smooth(np.exp(1j * np.angle(b_ref)).astype(np.complex64), plan.gain_sigma_samples)
        gains_ref = window_gains(plan, *_local_offset(plan, es))
        cs = params.chi_smooth_periods * plan.carrier.period_px
        theta_ref = np.angle(_smooth2(np.exp(1j * np.angle(b_ref)).astype(np.complex64),
                                      (cs / plan.step[0], cs / plan.step[1]))).astype(np.float32)
        mag = np.abs(b_ref)
        unit_ref = np.where(mag > 0, b_ref / np.maximum(mag, 1e-30), 1.0).astype(np.complex64)
        rest = None if reference is None else profile_rest(reference, b_ref, plan, params)
        return cls(plan=plan, b_ref=b_ref, gains_ref=gains_ref, theta_ref=theta_ref, unit_ref=unit_ref,
                   min_modulation=float(min_modulation), params=params,
                   ref_gain_max=(float(gains_ref[1].max()), float(gains_ref[-1].max())), rest=rest)

    def __call__(self, b: np.ndarray, ok: np.ndarray | None = None,
                 prior: "HarmonicContent | Unmeasured | None" = None, *, frame: np.ndarray | None = None
                 ) -> "tuple[np.ndarray, np.ndarray, HarmonicContent | Unmeasured]":
        bp, plan = self.params, self.plan
        b = np.asarray(b, np.complex64)
        if ok is None:
            ok = np.abs(b) >= self.min_modulation * np.abs(self.b_ref)
        unmeasured = prior if isinstance(prior, Unmeasured) else None
        known = prior if isinstance(prior, HarmonicContent) else None
        settled = known is not None and max(known.std(plan.order - 1), known.std(plan.order + 1)) <= bp.settled_std
        mag = np.abs(b)
        unit = np.where(mag > 0, b / np.maximum(mag, 1e-30), 1.0).astype(np.complex64)  # exp(i theta)
        offset = _local_offset(plan, _smooth(unit, plan.gain_sigma_samples))
        content = known
        if settled and isinstance(prior, HarmonicContent):
            # a settled, soft grid (the usual case: a sinusoid or a defocused grid at 10 px): if the
            # worst case of every lit sample, asin(r_+ g_+ + r_- g_-) for frame and reference
            # (fold_error_bound without its slope term), is within the budget, every lit sample
            # passes and the per-sample bound below (as dear as the rest of the frame's analysis)
            # has nothing to decide
            upper = content.upper(bp.margin)
            rs = _max_fold_gain_nb(offset[0], offset[1], ok, _geo(plan), upper[1], upper[-1])
            rr = upper[1] * self.ref_gain_max[0] + upper[-1] * self.ref_gain_max[1]
            if rs < 1.0 and rr < 1.0 and math.asin(rs) + math.asin(rr) <= bp.max_error_rad:
                return b, np.ones(b.shape, bool), content
        gains = window_gains(plan, *offset)
        if frame is not None and not settled:
            content = _combine(known, measure_harmonics(np.asarray(frame), b, ok, plan, bp, local=(offset, gains),
                                                        rest=self.rest),
                               bp.memory)
        precise = True
        if content is not None:
            n = plan.order
            f, sd = content.folded(), content.std(n - 1) + content.std(n + 1)
            # decisive: precise, or clearly too sharp even at its lower bound. Otherwise only what
            # the lower bounds already condemn is marked (below): a first frame with a thin ring of
            # slope measures a few hundred pixels, whose 2 sigma alone would mark it all, and at
            # 10 px a sinusoid measured to +- 0.004 lost a ring about its mass's toe
            precise = (max(content.std(n - 1), content.std(n + 1)) <= bp.decide_std
                       or f[1] + f[-1] - 2 * sd > bp.max_error_rad)
        if content is not None and unmeasured is not None:
            content = replace(content, unbounded_frames=unmeasured.n_frames)
        cs = bp.chi_smooth_periods * plan.carrier.period_px
        sig = (cs / plan.step[0], cs / plan.step[1])
        bb = unit * np.conj(self.unit_ref)
        d = _smooth2(bb, sig)
        ds = np.angle(d)
        raw = np.angle(bb)
        dev = np.abs(np.angle(bb * np.conj(d)))
        noise = 1.4826 * float(np.median(dev[ok])) if np.any(ok) else 0.0
        if content is None:
            # nothing measured yet: no slope steep enough for measure_harmonics (a gentle mass at 6 px
            # never has one; and where the ripple beats as slowly as the relief varies, frames cannot
            # tell a ripple from relief at all). The samples are kept and the movie is marked instead
            # (fold_note): the frames with relief so far are counted, their folded error is not bounded
            relief = np.count_nonzero(ok & (np.abs(ds) > 3 * noise + bp.relief_rad)) >= 16
            n = (unmeasured.n_frames if unmeasured is not None else 0) + int(relief)
            return b, np.ones(b.shape, bool), Unmeasured(order=plan.order, n_frames=n)
        upper = content.upper(bp.margin)
        # the larger of the smoothed and the raw phase difference (its local maximum, less 3 times the
        # noise's robust deviation about the smoothed one): the smoothing keeps the sensor noise out
        # of the bound on the bare plane (there the true beat is the reference's whatever the noise),
        # but alone it would hide the toe of a mass, where the difference rises within its reach
        dth = np.maximum(np.abs(ds), _dilate(np.abs(raw), plan) - 3 * noise)
        # the worst case, and the error predicted from the measured (complex) ratios: far tighter
        # when the ratios are small and known; either bound holds, the smaller is taken
        th = np.angle(_smooth2(unit, sig))
        chi, chi_ref = plan.order * th + plan.alpha, plan.order * self.theta_ref + plan.alpha
        err = _bound_call(3, dth, chi, chi_ref, gains, self.gains_ref, upper, plan.order, content,
                          stop=bp.max_error_rad)
        good = err <= bp.max_error_rad
        if not precise:
            # not yet precise: mark only where the ratios' lower bounds (2 sigma below the measured
            # magnitudes, known exactly) already give an error beyond the budget; what only the upper
            # bounds would mark is kept, and the frame counted (the note says so)
            low, lo_content = _lower_content(content)
            good = _bound_call(3, dth, chi, chi_ref, gains, self.gains_ref, low, plan.order, lo_content,
                               stop=bp.max_error_rad) <= bp.max_error_rad
            if np.any(ok & good & ~(err <= bp.max_error_rad)):
                content = replace(content, undecided_frames=content.undecided_frames + 1)
        return b, good, content


def _lower_content(content: HarmonicContent) -> tuple[dict[int, float], HarmonicContent]:
    """Lower bounds ``max(|r_j| - 2 sigma, 0)`` of the folded ratios, as the bound's ``upper`` and as
    a content with those magnitudes (the measured phases) and no uncertainty."""
    n = content.order
    ratio, var = content.ratio.copy(), content.var.copy()
    low = {}
    for j in (1, -1):
        mag = abs(ratio[n + j])
        lo = max(mag - 2 * content.std(n + j), 0.0)
        ratio[n + j] = ratio[n + j] * (lo / mag) if mag > 0 else 0.0
        var[n + j] = 0.0
        low[j] = lo
    return low, replace(content, ratio=ratio, var=var)


def fold_note(carrier: Carrier, estimate: "FoldEstimate | HarmonicContent | None", *, radius_fraction: float = 0.5,
              bounded: bool = False, params: BoundParams = BoundParams()) -> str | None:
    """The pipeline's note on folded harmonics (None if none folds).

    Parameters
    ----------
    carrier : Carrier
    estimate : FoldEstimate, HarmonicContent or None
        The last frame's estimate (:class:`FoldCorrector`) or harmonic content (:class:`FoldBound`),
        or None when no correction ran or no frame's content could be measured.
    radius_fraction : float
        The band-pass radius (fraction of the carrier frequency).
    bounded : bool
        A :class:`FoldBound` ran (the order is not corrected; samples beyond its bound are marked).
    params : BoundParams
        The bound's parameters (its error bound, for the note).
    """
    from moire.fringe import aliased_harmonics

    folded = aliased_harmonics(carrier, radius_fraction=radius_fraction, n_max=FoldParams().n_max if bounded else 7)
    if not folded:
        return None
    head = f"fringe period {carrier.period_px:.2f} px: the grid's harmonic(s) {folded} fold into the band"
    if bounded or isinstance(estimate, (HarmonicContent, Unmeasured)):
        if not isinstance(estimate, HarmonicContent):
            n = getattr(estimate, "n_frames", 0)
            return head + ("; not corrected at this order, and their content could not be measured from the frames "
                           "(no slope where the band-pass removes the folded terms): samples were kept, but on the "
                           f"{n} frame(s) with relief their phase error is not bounded - up to 2 asin(|c(N-1)| + "
                           "|c(N+1)|) / |c1|, about 0.5 rad for a square wave, a few hundredths of a rad for a "
                           "defocused grid; defocus the projector or change the period to be sure")
        n = estimate.order
        fo = estimate.folded()
        tail = (f"; not corrected at this order: samples where they can shift the phase by more than "
                f"{params.max_error_rad:g} rad are marked invalid (measured from the frames' pixels: |c{n - 1}/c1| = "
                f"{fo[-1]:.3f} +- {estimate.std(n - 1):.3f}, |c{n + 1}/c1| = {fo[1]:.3f} +- {estimate.std(n + 1):.3f}"
                "; a sharper grid loses more of the mass, and the plane too where the measured phase goes back and "
                "forth as the true one advances: defocus the projector or change the period)")
        if estimate.unbounded_frames:
            tail += (f"; the first {estimate.unbounded_frames} frame(s) with relief came before any could be measured "
                     "and were kept unbounded")
        if estimate.undecided_frames:
            tail += (f"; on {estimate.undecided_frames} frame(s) the ratios were not yet known to +- "
                     f"{params.decide_std:g}: only samples beyond the bound at their lower ends were marked, others "
                     "were kept whose error is not bounded")
        return head + tail
    if estimate is None:
        return head + ("; a sharp line grid then leaves height-dependent phase errors that the quality mask "
                       "cannot see (not corrected at this order; defocus the projector or change the period)")
    rp, rm = estimate.r[1], estimate.r[-1]
    return head + (f"; their ripple was estimated from the frames and removed (moire.harmonics; last frame: "
                   f"r- = {rm.real:+.3f}{rm.imag:+.3f}j +- {estimate.std(-1):.3f}, "
                   f"r+ = {rp.real:+.3f}{rp.imag:+.3f}j +- {estimate.std(1):.3f}); samples where the correction is "
                   "ambiguous or uncertain are marked invalid")
