"""moire.harmonics: grid harmonics folded onto the carrier, estimated from the frames and removed."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import ndimage

from moire import synth
from moire.fringe import Carrier, Demodulator
from moire.harmonics import (FoldBound, FoldCorrector, FoldParams, HarmonicContent, Unmeasured, fold_error_bound,
                             fold_note, fold_order, plan_folding)

N = 256


def test_fold_order_finds_the_coincident_periods():
    assert fold_order(Carrier.from_period(4.0)) == (4, (0, 1))  # -3 k0 + 1 = k0 and 5 k0 - 1 = k0
    assert fold_order(Carrier.from_period(4.0, np.pi / 2)) == (4, (1, 0))
    assert fold_order(Carrier.from_period(2 * np.sqrt(2), np.pi / 4)) == (4, (1, 1))
    assert fold_order(Carrier.from_period(4.2))[0] == 4  # 4 k0 = 0.952: 0.048 from 1, inside the band
    assert fold_order(Carrier.from_period(8.0)) == (8, (0, 1))
    assert fold_order(Carrier.from_period(10.0)) == (10, (0, 1))  # the 9th harmonic
    assert fold_order(Carrier.from_period(11.0)) is None  # harmonics 10 and 12 are beyond n_max = 9
    # orders above max_order are not corrected (the 7th and 9th harmonics: see module doc; FoldBound bounds them)
    assert plan_folding((64, 64), Carrier.from_period(8.0)) is None
    assert plan_folding((64, 64), Carrier.from_period(8.0), params=FoldParams(max_order=8)).order == 8


def _mound_phase(period_px, tau=0.9):
    g = synth.FringeGeometry(period_px=period_px, pixel_size_m=0.8e-3, projector_angle_rad=float(np.arctan(0.7)))
    x = (np.arange(N) - 80) * g.pixel_size_m
    y = (np.arange(N) - N / 2) * g.pixel_size_m
    return g.phase_per_m * synth.spreading_release(x, y, tau)


def _line_grid(phi, period_px, harmonics, noise=0.0, seed=0):
    """A line grid with the given harmonics (n: c_n / c_1), sampled at the pixels, phase shift phi."""
    yy, xx = np.mgrid[0:N, 0:N]
    p = 2 * np.pi * xx / period_px + phi + 0.3
    img = 1 + 0.5 * (np.cos(p) + sum(a * np.cos(n * p) for n, a in harmonics.items()))
    return (img + noise * np.random.default_rng(seed).standard_normal(img.shape)).astype(np.float32)


def _run(phi, harmonics, period_px=4.0, noise=0.0):
    car = Carrier.from_period(period_px)
    d = Demodulator.plan((N, N), car)
    b_ref = d(_line_grid(0 * phi, period_px, harmonics, noise, seed=1))
    b = d(_line_grid(phi, period_px, harmonics, noise, seed=2))
    fc = FoldCorrector.for_demodulator(d, b_ref)
    out, ok, est = fc(b)
    sy, sx = d.step
    cy, cx = np.mgrid[0:d.coarse_shape[0], 0:d.coarse_shape[1]]
    truth = ndimage.map_coordinates(phi, [cy * sy, cx * sx], order=1)
    # compare where the band-pass passes the layer's slope undistorted (the pipeline's frequency test)
    gy, gx = np.gradient(truth)
    flat_enough = np.hypot(gx, gy) / (2 * np.pi / period_px * sx) < 0.25
    err0 = np.angle(b * np.conj(b_ref) * np.exp(-1j * truth))
    err1 = np.angle(out * np.conj(b_ref) * np.exp(-1j * truth))
    return est, ok, err0, err1, flat_enough & (truth > 0.3)


def test_ratios_of_the_folded_3rd_and_5th_harmonics_are_recovered_and_removed():
    # a line grid's series with the renderer's default softness (0.35): c3 / c1 = -0.204, c5 / c1 = 0.046
    phi = _mound_phase(4.0)
    est, ok, err0, err1, m = _run(phi, {3: -0.204, 5: 0.046})
    assert est.r[-1] == pytest.approx(-0.204, abs=0.01)  # r_- = c_{-3} / c1 = c3 / c1 (a real, even profile)
    assert est.r[1] == pytest.approx(0.046, abs=0.01)
    assert max(est.std(1), est.std(-1)) < 0.01
    rms0, rms1 = np.sqrt(np.mean(err0[m] ** 2)), np.sqrt(np.mean(err1[m] ** 2))
    assert rms0 > 0.25  # the ripple: ~0.2 sin(4 psi) and a 0.25 rad offset against the reference
    assert rms1 < 0.025  # what is left: the local-plane-wave model of the window's action
    assert ok[m].mean() > 0.9


def test_a_frame_without_relief_changes_nothing_and_loses_nothing():
    # exactly 4 px, no layer: the beat chi is the same in frame and reference, the ratios are not
    # measurable (they stay at the prior), and nothing needs them: the phase difference is untouched
    phi = np.zeros((N, N))
    est, ok, err0, err1, _ = _run(phi, {3: -0.204, 5: 0.046}, noise=0.01)
    assert abs(est.r[1]) < 0.1 and abs(est.r[-1]) < 0.1
    assert ok.mean() > 0.99
    assert np.sqrt(np.mean((err1 - err0) ** 2)) < 2e-3


def test_a_sinusoidal_grid_is_left_alone():
    phi = _mound_phase(4.0)
    est, ok, err0, err1, m = _run(phi, {}, noise=0.01)
    assert abs(est.r[1]) < 0.01 and abs(est.r[-1]) < 0.01
    assert ok[m].mean() > 0.99
    assert np.sqrt(np.mean(err1[m] ** 2)) <= np.sqrt(np.mean(err0[m] ** 2)) + 2e-3


def test_an_ambiguous_phase_is_marked_invalid():
    # a square wave at 4 px (c3 / c1 = -1/3, c5 / c1 = 1/5): N (|r_-| + |r_+|) > 1, the measured phase
    # goes back and forth as the true one advances - it has several true phases; uncorrected it is
    # silently wrong by up to 1 rad
    phi = _mound_phase(4.0)
    est, ok, err0, err1, m = _run(phi, {3: -1 / 3, 5: 1 / 5})
    assert np.abs(err0[m]).max() > 0.9
    assert est.r[-1].real < -0.2 and est.r[1].real > 0.05  # seen, if not exactly (the model is first order in r)
    trusted = m & ok
    assert trusted.sum() < 0.05 * m.sum() and (not trusted.any() or np.abs(err1[trusted]).max() < 0.15)


# --------------------------------------------------------------------------- orders not corrected: the bound
def _bound(period_px, harmonics, noise=0.01, scale=1.0):
    phi = _mound_phase(period_px) * scale
    car = Carrier.from_period(period_px)
    d = Demodulator.plan((N, N), car, radius_fraction=0.6)
    ref = _line_grid(0 * phi, period_px, harmonics, noise, seed=1)
    img = _line_grid(phi, period_px, harmonics, noise, seed=2)
    b_ref, b = d(ref), d(img)
    fb = FoldBound.for_demodulator(d, b_ref)
    _, good, content = fb(b, frame=img)
    dth = np.abs(np.angle(b * np.conj(b_ref)))
    return fb, good, content, dth > 0.3, dth < 0.02  # the mass, the bare plane


def test_the_folded_7th_and_9th_harmonics_are_measured_from_the_pixels():
    # a square wave's series at exactly 8 px: the 7th and 9th fold onto the carrier, where the
    # band-pass cannot tell them from the fundamental; the pixels on the slopes can (their phase
    # runs 7 and 9 times as fast as the fundamental's)
    fb, good, content, mass, bare = _bound(8.0, {3: -1 / 3, 5: 1 / 5, 7: -1 / 7, 9: 1 / 9, 11: -1 / 11, 13: 1 / 13})
    assert fb.plan.order == 8
    fo = content.folded()
    assert fo[-1] == pytest.approx(1 / 7, abs=0.01) and fo[1] == pytest.approx(1 / 9, abs=0.01)
    assert max(content.std(7), content.std(9)) < 0.005
    assert not good[mass].any()  # up to ~0.5 rad of error on the mass: all marked
    # and the plane too: with N (|r+| + |r-|) / (1 - ...) ~ 3 the measured phase goes back and forth as
    # the true one advances, so a measured difference of 0 may hide a layer
    assert good[bare].mean() < 0.1


@pytest.mark.parametrize("period_px", [8.0, 6.0])
def test_a_sinusoidal_grid_keeps_its_mass(period_px):
    fb, good, content, mass, _ = _bound(period_px, {})
    fo = content.folded()
    assert max(fo.values()) < 0.01
    assert good[mass].mean() > 0.99


def test_a_weak_folded_harmonic_keeps_the_mass_a_strong_one_does_not():
    # the renderer's default softness gives |c7/c1| ~ 0.006: within the bound; 0.05 is not
    _, good, content, mass, _ = _bound(8.0, {7: 0.006})
    assert content.folded()[-1] == pytest.approx(0.006, abs=0.003) and good[mass].mean() > 0.99
    _, good, content, mass, _ = _bound(8.0, {7: 0.05})
    assert content.folded()[-1] == pytest.approx(0.05, abs=0.005) and good[mass].mean() < 0.2


def test_fold_error_bound_holds_against_the_exact_error():
    # the bound, given the *measured* difference, against the exact error arg G(chi) - arg G(chi_ref),
    # over random ratios, true differences and gains; both the monotonic regime (K = R N / (1 - R) < 1:
    # small ratios, where the bare plane keeps a zero bound) and the sharp one
    rng = np.random.default_rng(0)
    n = 8
    for size in (0.02, 0.05, 0.15):
        rp, rm = size * np.exp(2j * np.pi * rng.random()), size * 1.5 * np.exp(2j * np.pi * rng.random())
        theta_ref = rng.uniform(0, 2 * np.pi, 4000)
        dpsi = rng.normal(0, 0.2, 4000) * (rng.random(4000) < 0.5)
        g = {1: rng.random(4000), -1: rng.random(4000)}
        g_ref = {j: np.where(dpsi == 0, g[j], rng.random(4000)) for j in (1, -1)}

        def arg_g(chi, gains):
            return np.angle(1 + rp * gains[1] * np.exp(1j * chi) + rm * gains[-1] * np.exp(-1j * chi))

        err = arg_g(n * (theta_ref + dpsi), g) - arg_g(n * theta_ref, g_ref)
        bound = fold_error_bound(dpsi + err, g, g_ref, {1: abs(rp), -1: abs(rm)}, n)
        assert np.all(np.abs(err) <= bound + 1e-6)
        assert bound.max() <= 2 * np.arcsin(2.5 * size) + 1e-6
        if size * 2.5 * n / (1 - size * 2.5) < 1:
            assert np.all(bound[dpsi == 0] == 0)  # where frame and reference agree, nothing to fear


def test_without_a_usable_slope_nothing_is_marked_and_the_note_says_the_error_is_not_bounded():
    # a mound 5 times lower: its slopes never leave the folded terms' band, so the content cannot be
    # measured; the samples are kept and the movie's note says the error is not bounded
    sq = {3: -1 / 3, 5: 1 / 5, 7: -1 / 7, 9: 1 / 9}
    fb, good, content, mass, _ = _bound(8.0, sq, scale=0.2)
    assert isinstance(content, Unmeasured) and content.n_frames == 1 and good.all()
    note = fold_note(fb.plan.carrier, content, radius_fraction=0.6, bounded=True)
    assert "could not be measured" in note and "not bounded" in note and "1 frame(s)" in note
    # a later frame with slopes measures it; the earlier frame is counted in the note
    car = fb.plan.carrier
    d = Demodulator.plan((N, N), car, radius_fraction=0.6)
    img = _line_grid(_mound_phase(8.0), 8.0, sq, 0.01, seed=3)
    _, good2, content2 = fb(d(img), prior=content, frame=img)
    assert isinstance(content2, HarmonicContent) and content2.unbounded_frames == 1
    assert "first 1 frame(s) with relief came before any could be measured" in fold_note(
        car, content2, radius_fraction=0.6, bounded=True)


def test_the_bound_with_an_early_stop_decides_as_the_full_one():
    # the kernel skips the prediction where the worst case already passes, or where its first part
    # alone fails: the trust decision must be the same as from both bounds in full
    from moire.harmonics import _bound_call, predicted_fold_error

    rng = np.random.default_rng(5)
    shape = (60, 70)
    for size in (0.005, 0.02, 0.08):
        ratio = np.zeros(10, complex)
        ratio[1], ratio[7], ratio[9] = 1, size * np.exp(2j * np.pi * rng.random()), 0.7 * size * np.exp(1j)
        var = np.full(10, np.inf)
        var[[0, 1]] = 0
        var[7] = var[9] = (0.2 * size) ** 2
        hc = HarmonicContent(ratio=ratio, var=var, order=8, n_pixels=1000, gain=0.05)
        chi, chi_ref = rng.uniform(0, 2 * np.pi, shape), rng.uniform(0, 2 * np.pi, shape)
        g = {j: rng.random(shape) for j in (1, -1)}
        g_ref = {j: np.where(rng.random(shape) < 0.5, g[j], rng.random(shape)) for j in (1, -1)}
        dth = np.abs(rng.normal(0, 0.05, shape))
        up = hc.upper(0.2)
        full = np.minimum(fold_error_bound(dth, g, g_ref, up, 8), predicted_fold_error(chi, chi_ref, g, g_ref, hc, 0.2))
        fast = _bound_call(3, dth, chi, chi_ref, g, g_ref, up, 8, hc, stop=0.05)
        assert np.array_equal(fast <= 0.05, full <= 0.05)
        assert np.array_equal(_bound_call(3, dth, chi, chi_ref, g, g_ref, up, 8, hc), full)


@pytest.mark.parametrize("harmonics, quick", [({}, True), ({7: 0.004}, True), ({7: 0.05}, False)])
def test_a_settled_soft_grid_skips_the_per_sample_bound_only_where_it_would_pass(harmonics, quick):
    # once the content is settled, a soft grid's frames take the quick test (the worst case over
    # the lit samples at their largest gains) instead of the per-sample bound: it may only pass
    # frames the per-sample bound passes, and a grid with a strong folded order never takes it
    fb, good, content, mass, _ = _bound(8.0, harmonics)
    settled = replace(content, var=np.where(np.isfinite(content.var), np.minimum(content.var, 1e-8), content.var))
    car = fb.plan.carrier
    d = Demodulator.plan((N, N), car, radius_fraction=0.6)
    img = _line_grid(_mound_phase(8.0, tau=0.8), 8.0, harmonics, 0.01, seed=4)
    b = d(img)
    lit = np.abs(b) >= fb.min_modulation * np.abs(fb.b_ref)
    _, good_quick, _ = fb(b, prior=settled, frame=img)
    # the same frame through the per-sample bound (the quick test switched off)
    _, good_full, _ = replace(fb, ref_gain_max=(np.inf, np.inf))(b, prior=settled, frame=img)
    assert good_quick.all() == quick
    assert np.array_equal(good_quick[lit], good_full[lit]) if quick else np.array_equal(good_quick, good_full)
    if quick:
        assert good_full[lit].all()
