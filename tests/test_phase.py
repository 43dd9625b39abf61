"""moire.phase: spatial and temporal unwrapping, fallback reports, quality mask."""

from __future__ import annotations

import numpy as np

from moire.phase import quality_mask, tears, unwrap_spatial, unwrap_temporal, wrap

N = 64
YY, XX = np.mgrid[0:N, 0:N].astype(float)


def bump(amp, x0=32.0, s=10.0):
    return amp * np.exp(-((XX - x0) ** 2 + (YY - 32) ** 2) / (2 * s * s))


def test_wrap_range_and_identity():
    p = np.linspace(-20, 20, 1001)
    w = wrap(p)
    assert w.min() >= -np.pi and w.max() < np.pi
    np.testing.assert_allclose(np.exp(1j * w), np.exp(1j * p), atol=1e-12)


def test_unwrap_spatial_masked_no_nan_hang():
    true = bump(25.0)
    w = wrap(true).astype(float)
    mask = np.ones((N, N), bool)
    mask[10:14, 5:20] = False
    w[~mask] = np.nan  # NaN input must not reach scikit-image
    u, rel = unwrap_spatial(w, mask)
    assert rel[mask].all()
    np.testing.assert_allclose(u[mask], true[mask], atol=1e-5)
    assert np.isnan(u[~mask]).all()


def test_unwrap_spatial_reports_an_island_without_plane():
    true = bump(25.0)
    mask = np.zeros((N, N), bool)
    mask[28:36, 28:36] = True  # only the top of the bump: nothing at the plane's level
    u, rel = unwrap_spatial(wrap(true), mask)
    assert not rel.any()


def test_temporal_follows_slow_growth_exactly_without_fallback():
    prev_u = np.zeros((N, N))
    prev_w = np.zeros((N, N))
    mask = np.ones((N, N), bool)
    for amp in np.arange(1.0, 30.0, 1.5):  # steps of at most 1.5 rad
        true = bump(amp)
        w = wrap(true)
        u, ok, rep = unwrap_temporal(prev_u, prev_w, w, mask)
        assert not rep.fallback
        np.testing.assert_allclose(u, true, atol=1e-4)
        prev_u, prev_w = u, w


def test_temporal_falls_back_and_reports_a_jump():
    mask = np.ones((N, N), bool)
    true0 = bump(3.0)
    true1 = bump(20.0)  # jumps by up to 17 rad: temporal alone would be silently wrong
    u, ok, rep = unwrap_temporal(true0, wrap(true0), wrap(true1), mask)
    assert rep.fallback and rep.n_fallback > 0 and "stepped" in rep.reason
    np.testing.assert_allclose(u[ok], true1[ok], atol=1e-4)
    assert ok.mean() > 0.99


def test_temporal_refuses_a_cut_off_region_that_jumped():
    # a thick mass appears and its steep rim is lost: the top keeps a small wrapped step
    true0 = np.zeros((N, N))
    true1 = bump(4 * np.pi + 0.3, s=6.0)
    mask = np.ones((N, N), bool)
    r = np.hypot(XX - 32, YY - 32)
    mask[(r > 4) & (r < 14)] = False
    u, ok, rep = unwrap_temporal(true0, wrap(true0), wrap(true1), mask)
    top = r <= 4
    assert not ok[top].any(), "the cut-off top was trusted"
    assert rep.n_unreliable > 0
    np.testing.assert_allclose(u[ok], true1[ok], atol=1e-3)


def test_tears_and_quality_mask():
    p = np.zeros((N, N))
    p[:, 40:] = 4.0
    t = tears(p, np.ones((N, N), bool))
    assert t[:, 39].all() and t[:, 40].all() and t.sum() == 2 * N
    mod = np.ones((N, N))
    mod[5, 5] = 0.1
    slope = 0.1 * XX  # rad per sample: 0.16 of the carrier's 0.63
    q = quality_mask(mod, slope, carrier_rad_per_sample=2 * np.pi / 10 * 1.0, max_frequency_shift=0.3, margin=1)
    assert q[20, 20] and not q[5, 5] and not q[5, 6]
    q2 = quality_mask(mod, slope, carrier_rad_per_sample=2 * np.pi / 10 * 1.0, max_frequency_shift=0.5, margin=0)
    assert q2[20, 20] and not q2[5, 5]
    q3 = quality_mask(mod, 4 * slope, carrier_rad_per_sample=2 * np.pi / 10 * 1.0, max_frequency_shift=0.5, margin=0)
    assert not q3[20:40, 20:40].any()  # a shift of 0.64 of the carrier: outside the band


def test_seam_mask_marks_border_bands_only_where_the_joint_is_unequal():
    from moire.phase import seam_mask

    ok = np.ones((N, N), bool)
    flat = np.full((N, N), 0.7)  # a uniform offset: the joint is continuous
    assert not seam_mask(flat, ok, 3).any()
    u = np.zeros((N, N))
    u[20:30, :12] = 1.0  # a mass near the left border on rows 20..29
    bad = seam_mask(u, ok, 3)
    assert bad[25, :3].all() and bad[25, -3:].all()  # both sides of the joint
    assert not bad[25, 3:-3].any()  # only the bands
    assert not bad[50, :].any()  # rows far from the mass keep their border
    assert not bad[:3, :].any() and not bad[-3:, :].any()  # the y joint is continuous
