"""moire.fringe: carrier detection, band-pass window, analytic images, fast demodulator."""

from __future__ import annotations

import numpy as np
import pytest

from moire import synth
from moire.fringe import Carrier, Demodulator, analytic_signal, band_window, detect_carrier, phase_difference
from moire.movie import InputError

N = 128


def _sinusoid(period, direction, phase=None, n=N):
    yy, xx = np.mgrid[0:n, 0:n].astype(float)
    arg = 2 * np.pi * (np.cos(direction) * xx + np.sin(direction) * yy) / period
    if phase is not None:
        arg = arg + phase
    return 100 + 50 * np.cos(arg)


@pytest.mark.parametrize("period,direction", [(10.37, 0.0), (7.3, 0.3), (12.6, np.pi / 2), (9.1, -1.1)])
def test_detect_carrier_sub_bin(period, direction):
    c = detect_carrier(_sinusoid(period, direction))
    assert c.period_px == pytest.approx(period, rel=2e-3)
    # direction up to the sign convention (larger component positive)
    d = np.angle(np.exp(1j * (c.direction_rad - direction)))
    assert min(abs(d), abs(abs(d) - np.pi)) < 3e-3


def test_detect_carrier_on_a_rendered_grid():
    g = synth.FringeGeometry(period_px=11.3, direction_rad=0.2)
    c = detect_carrier(synth.render(None, g, shape=(N, N)).image)
    assert c.period_px == pytest.approx(11.3, rel=5e-3) and c.direction_rad == pytest.approx(0.2, abs=5e-3)


def test_no_fringes_is_bad_input():
    rng = np.random.default_rng(0)
    with pytest.raises(InputError, match="no fringes"):
        detect_carrier(100 + rng.normal(0, 3, (N, N)))
    with pytest.raises(InputError):
        detect_carrier(np.full((N, N), 7.0))
    with pytest.raises(InputError):
        Carrier.from_period(1.9)


def test_window_rejects_zero_order_and_second_harmonic():
    c = Carrier.from_period(10.0)
    f = np.array([0.0, 0.1, 0.2, 0.125, 0.135])
    w = band_window(f, np.zeros_like(f), c)
    assert w[0] == 0 and w[1] == 1 and w[2] == 0
    assert w[3] == 1  # flat top out to a quarter of |k0|
    assert 0 < w[4] < 1  # cosine taper
    # near the sampling limit the band is cut below Nyquist
    c3 = Carrier.from_period(2.5)
    assert band_window(np.array([0.5]), np.array([0.0]), c3)[0] == 0


def test_phase_difference_of_a_known_modulation():
    yy, xx = np.mgrid[0:N, 0:N].astype(float)
    phi = 2.0 * np.exp(-((xx - 64) ** 2 + (yy - 64) ** 2) / (2 * 15.0**2))
    c = Carrier.from_period(8.0)
    a = analytic_signal(_sinusoid(8.0, 0.0, phi), c)
    a_ref = analytic_signal(_sinusoid(8.0, 0.0), c)
    d = phase_difference(a, a_ref)
    # the band-pass truncates the far tails of exp(i phi)'s spectrum: < 1 % of the 2 rad peak
    err = (d - phi)[8:-8, 8:-8]
    assert np.abs(err).max() < 0.015 and np.sqrt(np.mean(err**2)) < 3e-3
    assert np.abs(a_ref).mean() == pytest.approx(25.0, rel=1e-3)  # |A| = b / 2


@pytest.mark.parametrize("direction", [0.0, np.pi / 2, 0.7])
def test_demodulator_matches_the_full_analytic_image(direction):
    yy, xx = np.mgrid[0:N, 0:N].astype(float)
    phi = 1.5 * np.sin(2 * np.pi * xx / N) * np.cos(2 * np.pi * yy / N)
    img, ref = _sinusoid(9.0, direction, phi), _sinusoid(9.0, direction)
    c = detect_carrier(ref)
    dem = Demodulator.plan((N, N), c)
    assert dem.coarse_shape[0] < N / 3
    d_coarse = phase_difference(dem(img), dem(ref))
    d_full = phase_difference(analytic_signal(img, c), analytic_signal(ref, c))
    ys, xs = dem.coarse_coordinates()
    iy, ix = np.round(ys).astype(int), np.round(xs).astype(int)
    exact = (np.abs(ys - iy)[:, None] < 1e-9) & (np.abs(xs - ix)[None, :] < 1e-9)
    diff = np.angle(np.exp(1j * (d_coarse - d_full[np.ix_(iy, ix)])))
    assert exact.any() and np.abs(diff[exact]).max() < 1e-3
    with pytest.raises(InputError):
        dem(img[:-1])


def test_aliased_harmonics_are_found_at_the_coincident_periods():
    from moire.fringe import aliased_harmonics

    assert aliased_harmonics(Carrier.from_period(10.0)) == []
    assert 4 in aliased_harmonics(Carrier.from_period(2.6))  # 4 k0 = 1.54 -> -0.46, mirror 0.46 near 0.385
    assert 2 not in aliased_harmonics(Carrier.from_period(2.6)) and 3 not in aliased_harmonics(Carrier.from_period(2.6))
    assert 3 in aliased_harmonics(Carrier.from_period(4.0))  # -3 k0 folds exactly onto +k0
    assert 2 in aliased_harmonics(Carrier.from_period(3.0))  # -2 k0 = -2/3 -> +1/3
    assert aliased_harmonics(Carrier.from_period(4.0, 0.0)) == aliased_harmonics(Carrier.from_period(4.0, np.pi / 2))
