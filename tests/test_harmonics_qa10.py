"""moire.harmonics (QA round 4, F2): a layer's front is not read as folded grid harmonics.

A 4 mm layer flowing in through the upslope image edge on a pure cosine grid at 10 px (the 9th
and 11th harmonics fold onto the carrier there, an order that is bounded, not corrected): the
front is a phase step of 2.2 rad within a pixel or two, which the band-pass spreads over two
periods. Its spread ramp looked like a slope to the harmonic fit, whose samples, a strip along
the front, do not show the line profile at the band-passed phase: the fit read |c9/c1| = 0.67
(straight front: the strip takes one phase per column, the orders fold onto each other) or
|c11/c1| = 0.19 (a front 10 degrees off the lines), and the bound then marked every sample of
every later frame, bare plane included, exit 0 (QA: 0.0 % trusted from frame 3 on).

The frames come from a renderer of this file (not moire.synth): parallel projection, a point at
height h shows the plane's pattern at x - h tan(a) / pixel (so the front's face compresses the
fringes, as a real one does), 3 x 3 sub-pixel integration, illumination gradient, noise, 8 bits.
"""

from __future__ import annotations

import numpy as np
import pytest

from moire.calibrate import PlateCalibration
from moire.fringe import Demodulator, detect_carrier
from moire import harmonics as mh
from moire.harmonics import FoldBound, HarmonicContent
from moire.pipeline import ProcessOptions, default_radius_fraction, process

NY, NX = 256, 192
PIX_M = 0.8e-3
TAN_A = 0.7
PERIOD = 10.0
K = 2 * np.pi * TAN_A / (PERIOD * PIX_M)  # rad per m of thickness (a layer's phase is -K h here)


def _front(i, layer_m=4e-3, angle_deg=0.0, speed_px=20.0, x0_px=10.0, width_px=1.0, ss=3):
    """Thickness (m) on a 3 x 3 sub-pixel grid of frame i: the layer enters at frame 2."""
    o = (np.arange(ss) + 0.5) / ss - 0.5
    y = (np.arange(NY)[:, None] + o[None, :]).ravel()[:, None]
    x = (np.arange(NX)[:, None] + o[None, :]).ravel()[None, :]
    if i < 2:
        return np.zeros((y.size, x.size))
    xf = x0_px + speed_px * (i - 2) + np.tan(np.radians(angle_deg)) * (y - NY / 2)
    return layer_m * 0.5 * (1 - np.tanh((x - xf) / width_px))


def _render(h_sub, *, seed, harmonics=None, contrast=0.8, ss=3, noise=0.008):
    """One 8-bit frame of the sub-pixel thickness ``h_sub`` (m)."""
    x = (np.arange(NX)[:, None] + ((np.arange(ss) + 0.5) / ss - 0.5)[None, :]).ravel()[None, :] * np.ones((NY * ss, 1))
    phi = 2 * np.pi * (x - h_sub * TAN_A / PIX_M) / PERIOD + 0.7
    prof = np.cos(phi) + sum(a * np.cos(n * phi) for n, a in (harmonics or {}).items())
    lum = (1 + contrast * prof).reshape(NY, ss, NX, ss).mean(axis=(1, 3))
    illum = 0.55 * (1 + 0.2 * (np.arange(NX)[None, :] / NX - 0.5)) * np.ones((NY, 1))
    img = illum * lum + noise * np.random.default_rng(seed).standard_normal((NY, NX))
    return np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)


def _movie(n=8, **kw):
    frame_kw = {k: kw.pop(k) for k in ("harmonics", "contrast") if k in kw}
    hs = [_front(i, **kw) for i in range(n)]
    imgs = [_render(h, seed=50 + i, **frame_kw) for i, h in enumerate(hs)]
    ref = _render(_front(0), seed=7, **frame_kw)
    truth = [h.reshape(NY, 3, NX, 3).mean(axis=(1, 3)) for h in hs]
    return ref, imgs, truth


def _process(ref, imgs):
    car = detect_carrier(ref)
    cal = PlateCalibration(phase_per_m=-K, phase_per_m_std=0.0, curvature_per_m=0.0, plates=(), carrier=car)
    o = ProcessOptions(pixel_size_m=PIX_M, fps=10.0, origin_px=(10.0, NY / 2), release_frame=2)
    return process(imgs, ref, cal, o, carrier=car, progress=False)


@pytest.mark.parametrize("angle_deg", [0.0, 10.0])
def test_a_layer_entering_through_the_edge_is_measured_not_marked(angle_deg):
    ref, imgs, truth = _movie(angle_deg=angle_deg)
    res = _process(ref, imgs)
    m = res.movie
    assert m.thickness.shape[0] == len(imgs)
    valid = m.fields["valid"].astype(bool)
    kept = valid.reshape(len(imgs), -1).mean(axis=1)
    # behind the front (more than 3 periods from it and from the image's borders): the flat layer
    inner = (np.arange(NX)[None, :] > 30) & (np.abs(np.arange(NY)[:, None] - NY / 2) < NY / 2 - 30)
    layer = [(truth[i] > 3.99e-3) & inner for i in range(len(imgs))]
    layer = [lay & (np.roll(truth[i], -30, axis=1) > 3.99e-3) for i, lay in enumerate(layer)]
    got = [np.median(m.thickness[i][valid[i] & layer[i]]) if (valid[i] & layer[i]).any() else np.nan
           for i in range(len(imgs))]
    share = [(valid[i] & layer[i]).sum() / max(layer[i].sum(), 1) for i in range(len(imgs))]
    notes = " ".join(res.report["notes"])
    print(f"angle {angle_deg}: trusted per frame {np.round(kept, 2)}, layer read (mm) {np.round(np.array(got) * 1e3, 3)}, "
          f"layer trusted {np.round(share, 2)}; {notes[:400]}")
    # before: trusted 1.0, 1.0, 0.9x, then 0.00 in every later frame (plane included)
    assert kept[:2].min() > 0.97 and kept[3:].min() > 0.5
    for i in range(5, len(imgs)):
        assert got[i] == pytest.approx(4e-3, rel=0.02)
        assert share[i] > 0.9
    bare = [(truth[i] == 0) & (np.arange(NX)[None, :] < NX - 30) for i in range(len(imgs))]
    for i in range(3, len(imgs)):
        assert valid[i][bare[i]].mean() > 0.8  # the plane ahead of the front stays trusted
        assert np.abs(m.thickness[i][valid[i] & bare[i]]).max() < 0.15e-3
    # no folded content is claimed for a pure cosine (before: |c9/c1| = 0.67 or |c11/c1| = 0.19)
    if "measured from the frames' pixels" in notes:
        ratios = [float(v) for v in __import__("re").findall(r"\|c\d+/c1\| = ([0-9.]+)", notes)]
        assert max(ratios) < 0.02


def _flow_with_front(n=6):
    """A mound moving downslope (the slopes the fit needs) and a layer entering through the upslope
    edge with a straight front 10 degrees off the lines, at the pixel centres."""
    yy, xx = np.mgrid[0:NY, 0:NX].astype(float)
    hs = []
    for i in range(n):
        r2 = ((xx - 120 - 4 * i) / 36) ** 2 + ((yy - NY / 2) / 36) ** 2
        mound = np.where(r2 < 1, 6e-3 * (1 - r2) ** 2, 0.0)
        hs.append(mound + _front(i + 2, angle_deg=10.0, speed_px=6.0, x0_px=25.0, ss=1))
    return hs


def test_a_genuine_folded_harmonic_is_still_measured_beside_a_front():
    # a sharp grid's 1/9 and 1/11 (of opposite signs): the front's blocks are left out of the fit
    # (what it leaves there is far above the plane's noise), the mound's slopes give the ratios.
    # Sampled at the pixel centres: a pixel's area passes the 9th harmonic (0.9 cycles/px) by 0.11
    grid = dict(harmonics={9: 1 / 9, 11: -1 / 11}, contrast=0.4, ss=1)
    ref = _render(_front(0, ss=1), seed=7, **grid)
    car = detect_carrier(ref)
    d = Demodulator.plan(ref.shape, car, radius_fraction=default_radius_fraction(car), taper=0.5, oversample=2.0)
    b_ref = d(ref.astype(np.float32))
    fb = FoldBound.for_demodulator(d, b_ref, reference=ref)
    assert fb.plan.order == 10 and fb.rest == pytest.approx(0.0, abs=2e-4)  # no other harmonic in the grid
    content = None
    for i, h in enumerate(_flow_with_front()):
        img = _render(h, seed=100 + i, **grid).astype(np.float32)
        _, good, content = fb(d(img), prior=content, frame=img)
    assert isinstance(content, HarmonicContent)
    f = content.folded()
    print("folded ratios", f, "std", content.std(9), content.std(11))
    assert f[-1] == pytest.approx(1 / 9, rel=0.15) and f[1] == pytest.approx(1 / 11, rel=0.15)


def test_profile_rest_is_the_plane_s_harmonics_that_the_fit_leaves():
    # at the plane's pixels the folded 9th and 11th are part of the fundamental; a 2nd and a 3rd
    # harmonic are left over: (0.3^2 + 0.2^2) / 2 of the fundamental's squared amplitude (none at the
    # pixels' Nyquist frequency, 0.5 cycles/px, whose samples' power depends on its phase)
    for harmonics, want in (({2: 0.3, 3: 0.2}, (0.09 + 0.04) / 2), ({}, 0.0)):
        ref = _render(_front(0, ss=1), seed=7, harmonics=harmonics, contrast=0.3, ss=1)
        car = detect_carrier(ref)
        d = Demodulator.plan(ref.shape, car, radius_fraction=default_radius_fraction(car), taper=0.5, oversample=2.0)
        fb = FoldBound.for_demodulator(d, d(ref.astype(np.float32)))
        got = mh.profile_rest(ref, d(ref.astype(np.float32)), fb.plan)
        print(harmonics, got, want)
        assert got == pytest.approx(want, rel=0.15, abs=5e-4)


def test_flat_first_frames_at_5_px_are_not_marked_for_the_unknown_ratios():
    # QA qa10 F13: at 5.0 px (the 4th and 6th harmonics fold; corrected) the first frames, flat, came
    # out 44 % and 84 % trusted and the bare plane of the release frame 13 %: the error predicted from
    # the ratios' uncertainty (still the uninformative prior, 0.15) was taken at the frame's noisy
    # smoothed phase, N = 5 times its noise off the reference's. Where frame and reference agree
    # within their noise the correction changes nothing, whatever the ratios.
    period = 5.0
    yy, xx = np.mgrid[0:NY, 0:NX].astype(float)

    def render(h, seed):
        phi = 2 * np.pi * (xx - h * TAN_A / PIX_M) / period + 0.7
        img = 0.55 * (1 + 0.8 * np.cos(phi)) + 0.008 * np.random.default_rng(seed).standard_normal((NY, NX))
        return np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)

    r2 = ((xx - 70) ** 2 + (yy - NY / 2) ** 2) / 30.0 ** 2
    mound = np.where(r2 < 1, 6e-3 * (1 - r2) ** 2, 0.0)
    hs = [0 * mound, 0 * mound, mound]
    ref = render(0 * mound, 7)
    imgs = [render(h, 60 + i) for i, h in enumerate(hs)]
    car = detect_carrier(ref)
    k = 2 * np.pi * TAN_A / (period * PIX_M)
    cal = PlateCalibration(phase_per_m=-k, phase_per_m_std=0.0, curvature_per_m=0.0, plates=(), carrier=car)
    o = ProcessOptions(pixel_size_m=PIX_M, fps=10.0, origin_px=(70.0, NY / 2), release_frame=2)
    res = process(imgs, ref, cal, o, carrier=car, progress=False)
    valid = res.movie.fields["valid"].astype(bool)
    bare = r2 > 2.0  # the plane, a period beyond the mound's toe
    kept = [valid[i][bare].mean() for i in range(len(hs))]
    print("bare plane trusted per frame", np.round(kept, 3), res.report["notes"][0][:160])
    assert "[4, 6] fold" in res.report["notes"][0]
    assert min(kept) > 0.9  # before: 0.93, 0.97, 0.52 (QA's movie: 0.44, 0.84, 0.13 of the frames)
    e = res.movie.thickness[:2][valid[:2]]
    assert np.abs(e).max() < 0.1e-3
