"""The friction law of sec. 3.2: fits, inversions, continuity, NumPy vs Numba."""

import math

import numpy as np
import pytest

from sim.friction import (
    G, Material, friction_params, h_start, h_stop, mu_dynamic, mu_dynamic_nb, mu_start, mu_start_nb,
    mu_stop, mu_stop_nb, steady_velocity,
)

MAT = Material()


def test_fits_at_limits():
    t1, t2, t3 = (math.tan(math.radians(d)) for d in (21.0, 30.7, 22.2))
    assert mu_stop(0.0, MAT) == pytest.approx(t2)
    assert mu_start(0.0, MAT) == pytest.approx(t3 + t2 - t1)
    assert mu_stop(1e3, MAT) == pytest.approx(t1, abs=1e-6)
    assert mu_stop(0.65e-3, MAT) == pytest.approx(t1 + (t2 - t1) / 2)
    h = np.linspace(0, 0.02, 50)
    assert np.allclose(mu_start(h, MAT) - mu_stop(h, MAT), t3 - t1)


def test_h_stop_23_deg_is_the_papers_layer():
    assert float(h_stop(math.radians(23.0), MAT)) == pytest.approx(2.71e-3, abs=0.005e-3)


@pytest.mark.parametrize("theta_deg", [21.5, 23.0, 25.0, 28.0])
def test_h_stop_h_start_invert_the_fits(theta_deg):
    th = math.radians(theta_deg)
    hs, hst = float(h_stop(th, MAT)), float(h_start(th, MAT))
    assert mu_stop(hs, MAT) == pytest.approx(math.tan(th), rel=1e-12)
    if theta_deg > 22.2:
        assert mu_start(hst, MAT) == pytest.approx(math.tan(th), rel=1e-12)
        assert hst > hs
    else:
        assert math.isinf(hst)


def test_h_stop_out_of_range():
    assert math.isinf(float(h_stop(math.radians(20.0), MAT)))
    assert float(h_stop(math.radians(31.0), MAT)) == 0.0


def test_continuity_at_fr_beta():
    h = np.array([0.5e-3, 2e-3, 5e-3, 2e-2])
    b = MAT.beta
    below = mu_dynamic(h, b * (1 - 1e-12), MAT)
    above = mu_dynamic(h, b * (1 + 1e-12), MAT)
    assert np.allclose(below, above, rtol=1e-9)
    assert np.allclose(mu_dynamic(h, b, MAT), mu_stop(h, MAT))


def test_low_froude_branch_tends_to_mu_start():
    h = 3e-3
    for gamma in (1e-3, 1.0):
        mat = Material(gamma=gamma)
        assert mu_dynamic(h, 0.0, mat) == pytest.approx(float(mu_start(h, mat)))
        fr = MAT.beta / 2
        expect = 0.5 ** gamma * (mu_stop(h, mat) - mu_start(h, mat)) + mu_start(h, mat)
        assert mu_dynamic(h, fr, mat) == pytest.approx(float(expect))
    # gamma = 1 is linear in Fr between mu_start and mu_stop
    mat = Material(gamma=1.0)
    frs = np.linspace(0, MAT.beta, 7)
    vals = mu_dynamic(h, frs, mat)
    assert np.allclose(np.diff(vals, 2), 0.0, atol=1e-14)


def test_steady_flow_inversion():
    """mu(h, Fr(u)) = tan(theta) for the flow-rule speed u = beta sqrt(g h) h / h_stop(theta)."""
    for theta_deg in (22.0, 23.0, 25.0, 27.0):
        th = math.radians(theta_deg)
        hs = float(h_stop(th, MAT))
        for h in (1.2 * hs, 2 * hs, 5 * hs):
            u = float(steady_velocity(h, th, MAT))
            assert u == pytest.approx(MAT.beta * math.sqrt(G * h) * h / hs)
            fr = u / math.sqrt(G * h)
            assert float(mu_dynamic(h, fr, MAT)) == pytest.approx(math.tan(th), rel=1e-12)


def test_coulomb_is_constant():
    mat = Material(friction="coulomb", coulomb_deg=21.0)
    t = math.tan(math.radians(21.0))
    h = np.array([0.0, 1e-3, 1e-2])
    for f in (mu_stop(h, mat), mu_start(h, mat), mu_dynamic(h, 0.3, mat), mu_dynamic(h, 0.0, mat)):
        assert np.allclose(f, t)
    p = friction_params(mat)
    assert mu_dynamic_nb(1e-3, 0.5, p) == pytest.approx(t)
    assert mu_start_nb(1e-3, p) == pytest.approx(t)


@pytest.mark.parametrize("gamma", [1e-3, 0.5, 1.0])
def test_numba_matches_numpy(gamma):
    mat = Material(gamma=gamma)
    p = friction_params(mat)
    rng = np.random.default_rng(1)
    hs = rng.uniform(0, 0.03, 200)
    frs = np.concatenate([[0.0, MAT.beta], rng.uniform(0, 1.0, 198)])
    for h, fr in zip(hs, frs):
        assert mu_dynamic_nb(h, fr, p) == pytest.approx(float(mu_dynamic(h, fr, mat)), rel=1e-13)
        assert mu_start_nb(h, p) == pytest.approx(float(mu_start(h, mat)), rel=1e-13)
        assert mu_stop_nb(h, p) == pytest.approx(float(mu_stop(h, mat)), rel=1e-13)


def test_high_froude_branch_rises_to_tan_delta2():
    """mu_stop(h beta / Fr): faster flow mobilises more friction, up to tan(delta2)."""
    h = 3e-3
    frs = np.array([0.2, 0.5, 1.0, 5.0, 1e4])
    mu = mu_dynamic(h, frs, MAT)
    assert np.all(np.diff(mu) > 0)
    assert mu[-1] == pytest.approx(math.tan(math.radians(30.7)), rel=1e-3)
