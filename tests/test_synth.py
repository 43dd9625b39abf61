"""moire.synth: the renderer's ground truth is self-consistent and physical."""

from __future__ import annotations

import numpy as np
import pytest

from moire import synth

N = 128


def test_reference_is_a_line_grid_with_harmonics():
    g = synth.FringeGeometry(period_px=8.0)
    cam = synth.CameraModel(read_noise=0, shot_noise=0, plane_texture=0, illumination_gradient=0, vignetting=0,
                            blur_px=0, gamma=1.0)
    img = synth.render(None, g, cam, shape=(N, N)).image.astype(float)
    row = img[N // 2] - img[N // 2].mean()
    p = np.abs(np.fft.rfft(row)) ** 2
    k1, k2, k3 = N // 8, 2 * N // 8, 3 * N // 8
    assert np.argmax(p) == k1
    # a square-ish line profile: odd harmonics strong, 3rd within a factor ~10 in amplitude of the 1st
    assert p[k3] > 0.01 * p[k1]
    assert p[k2] < 0.01 * p[k1]  # duty 0.5 has no even harmonics


def test_default_phase_is_linear_in_height_and_pluggable():
    g = synth.FringeGeometry()
    h = np.full((N, N), 2e-3)
    fr = synth.render(h, g, shadows=False)
    np.testing.assert_allclose(fr.phase, g.phase_per_m * 2e-3)
    assert g.phase_per_m == pytest.approx(2 * np.pi * np.tan(g.projector_angle_rad) / (g.period_px * g.pixel_size_m))
    L, D, w0 = 0.8, 0.12, 2 * np.pi / (g.period_px * g.pixel_size_m)
    exact = lambda hh: -w0 * D * hh / (L - hh)  # noqa: E731 - parallel axes
    fr2 = synth.render(h, g, phase_of_height=exact, shadows=False)
    np.testing.assert_allclose(fr2.phase, -w0 * D * 2e-3 / (L - 2e-3))


def test_lateral_shift_moves_the_seen_thickness():
    g = synth.FringeGeometry()
    h = np.zeros((N, N))
    h[:, 60:70] = 1e-3
    fr = synth.render(h, g, lateral_shift=lambda hh, xx, yy: (np.full_like(xx, 3.0), np.zeros_like(yy)), shadows=False)
    # pixel x sees the point x + 3: the strip appears at columns 57..66
    assert fr.thickness[0, 57] == pytest.approx(1e-3) and fr.thickness[0, 67] == pytest.approx(0.0)


def test_shadow_behind_a_plate_is_as_wide_as_the_fringe_shift():
    g = synth.FringeGeometry(projector_angle_rad=float(np.arctan(0.8)))
    h = synth.plate_profile((N, N), (30, 30, 70, 100), 0.01)
    fr = synth.render(h, g)
    width = fr.shadow[60].sum()
    expect = 0.01 * np.tan(g.projector_angle_rad) / g.pixel_size_m  # 10 px
    assert abs(width - expect) <= 1
    assert fr.shadow[60, 70:70 + int(expect) - 1].all()  # on the side the light travels to (+carrier)
    assert not fr.shadow[:, :30].any()
    lit = fr.image[60, 20:28].astype(float)
    dark = fr.image[60, 71:78].astype(float)
    assert dark.max() < 0.3 * lit.max()


def test_quantisation_and_noise():
    g = synth.FringeGeometry()
    a = synth.render(None, g, synth.CameraModel(bits=16), shape=(N, N))
    assert a.image.dtype == np.uint16 and a.image.max() > 4096
    b = synth.render(None, g, synth.CameraModel(bits=8), shape=(N, N))
    assert b.image.dtype == np.uint8
    # the same plane (seed) with other sensor noise (frame_seed) differs only by the noise
    c = synth.render(None, g, synth.CameraModel(bits=8), shape=(N, N), frame_seed=99)
    d = c.image.astype(float) - b.image.astype(float)
    assert 0.5 < d.std() < 6.0
    with pytest.raises(ValueError):
        synth.render(None, g, synth.CameraModel(bits=12), shape=(N, N))


def test_spreading_release_conserves_volume():
    x = np.linspace(-0.1, 0.2, 601)
    y = np.linspace(-0.1, 0.1, 401)
    dx, dy = x[1] - x[0], y[1] - y[0]
    vols = [synth.spreading_release(x, y, t).sum() * dx * dy for t in (0.0, 0.5, 1.0)]
    np.testing.assert_allclose(vols, 30e-6, rtol=2e-3)
    h0 = synth.spreading_release(x, y, 0.0)
    assert 0.02 < h0.max() < 0.03  # a 2-3 cm cap ...
    assert 3e-3 < synth.spreading_release(x, y, 1.0).max() < 8e-3  # ... spreading to a few mm
