"""moire.harmonics (QA round 3, F1): a mass darker or brighter than the plane is not read as grid harmonics.

A pure cosine grid at a coincident period (10 px: the 9th and 11th harmonics fold onto the
carrier) with grains of 0.6 of the plane's reflectance: the edge of the mass is a step in the
reflectance that multiplies the fringes. The folded-harmonic bound (FoldBound) measured |c9/c1| ~
0.01-0.02 "from the frames' pixels" on single frames, content that is not in the grid, and marked
the resting deposit's centre untrusted (QA: 36 % of the mass, h max 2.12 mm for 3.15).

The frames are rendered here by a renderer of our own (not moire.synth): intensity = illumination
x reflectance x (1 + m cos(carrier + k h)), grains where h > 0.2 mm, a faint fixed texture, blur,
noise, 8 bits.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from moire.calibrate import PlateCalibration
from moire.fringe import Demodulator, detect_carrier
from moire.harmonics import FoldBound, HarmonicContent, measure_harmonics
from moire.pipeline import ProcessOptions, default_radius_fraction, process

NY, NX = 180, 230
PIX_M = 0.8e-3
TAN_A = 0.7


def _k(period_px):
    return 2 * np.pi * TAN_A / (period_px * PIX_M)  # rad per m of thickness


def _mound(xc, height_m, a_px, b_px):
    yy, xx = np.mgrid[0:NY, 0:NX].astype(float)
    r2 = ((xx - xc) / a_px) ** 2 + ((yy - NY / 2) / b_px) ** 2
    return np.where(r2 < 1, height_m * (1 - r2) ** 2, 0.0)


def _image(h, period_px, mass_refl, *, seed, noise=0.0, harmonics=None, contrast=0.8, blur_px=0.8, grain_texture=0.0):
    """One 8-bit frame: a cosine grid (plus ``harmonics`` {n: c_n/c_1} if given) on the plane and the mass;
    ``grain_texture`` the RMS of the grains' own texture (new in every frame)."""
    yy, xx = np.mgrid[0:NY, 0:NX].astype(float)
    phi = 2 * np.pi * xx / period_px + 0.7 + _k(period_px) * h
    prof = np.cos(phi) + sum(a * np.cos(n * phi) for n, a in (harmonics or {}).items())
    illum = 0.75 * (1 + 0.3 * (xx / NX - 0.5)) * (1 - 0.1 * (((xx - NX / 2) / NX) ** 2 + ((yy - NY / 2) / NY) ** 2))
    tex = 1 + 0.03 * ndimage.gaussian_filter(np.random.default_rng(0).standard_normal((NY, NX)), 1.0)
    grains = mass_refl * (1 + grain_texture * np.random.default_rng(seed + 1).standard_normal((NY, NX)))
    refl = np.where(h > 0.2e-3, grains, 1.0) * tex
    img = illum * refl * (1 + contrast * prof)
    img = ndimage.gaussian_filter(img, blur_px) if blur_px else img
    img = img / 1.6 + noise * np.random.default_rng(seed).standard_normal((NY, NX))
    return np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)


def _flow(n_rest=3, n_move=5, n_deposit=0, height_m=6e-3, radius_px=40):
    """A smooth mound (6 mm, radius 40 px) at rest, then moving 5 px per frame and spreading, then at rest."""
    a0 = radius_px
    hs = [_mound(70, height_m, a0, a0)] * n_rest
    for s in range(1, n_move + 1):
        a, b = a0 + 1.5 * s, a0 + 1.05 * s
        hs.append(_mound(70 + 5 * s, height_m * a0 * a0 / (a * b), a, b))
    return hs + [hs[-1]] * n_deposit


def _bound_setup(period_px, mass_refl, **kw):
    ref = _image(np.zeros((NY, NX)), period_px, mass_refl, seed=7, **kw)
    car = detect_carrier(ref)
    d = Demodulator.plan(ref.shape, car, radius_fraction=default_radius_fraction(car), taper=0.5, oversample=2.0)
    b_ref = d(ref.astype(np.float32))
    fb = FoldBound.for_demodulator(d, b_ref)
    return d, b_ref, fb


@pytest.mark.parametrize("period_px, mass_refl", [(10.0, 0.6), (10.0, 1.2), (8.0, 0.6), (6.0, 0.6)])
def test_a_reflectance_edge_is_not_read_as_folded_harmonics(period_px, mass_refl):
    # single frames of the moving mound, each measured alone: a pure cosine grid has no harmonics;
    # measured before (band-passed amplitude and phase, a mean over a period): up to 0.0175 at 10 px,
    # 0.011 at 8 and 6 px with grains 0.6; now at most 0.005
    d, b_ref, fb = _bound_setup(period_px, mass_refl)
    n = fb.plan.order
    worst, measured = 0.0, 0
    for i, h in enumerate(_flow(n_rest=1, n_move=5)):
        img = _image(h, period_px, mass_refl, seed=100 + i).astype(np.float32)
        b = d(img)
        got = measure_harmonics(img, b, np.abs(b) >= 0.5 * np.abs(b_ref), fb.plan)
        if got is None:
            continue
        measured += 1
        f = got.folded()
        worst = max(worst, f[1], f[-1])
    print(f"{period_px} px, grains {mass_refl}: {measured} frames measured, largest folded ratio {worst:.4f}")
    assert measured >= 3
    assert worst < 0.008


def test_a_genuine_folded_harmonic_beside_a_dark_mass_is_still_measured():
    # the same frames with a 9th and an 11th harmonic in the grid (a sharp grid's 1/9 and 1/11, of
    # opposite signs): the estimator, flattened and locally demodulated, still finds them
    # (no blur: a blur applied to the sampled image would dim the folded terms by their local frequency)
    grid = dict(harmonics={9: 1 / 9, 11: -1 / 11}, contrast=0.4, blur_px=0.0)
    d, b_ref, fb = _bound_setup(10.0, 0.6, **grid)
    content = None
    for i, h in enumerate(_flow(n_rest=1, n_move=5)):
        img = _image(h, 10.0, 0.6, seed=100 + i, **grid)
        _, good, content = fb(d(img.astype(np.float32)), prior=content, frame=img)
    assert isinstance(content, HarmonicContent)
    f = content.folded()
    assert f[-1] == pytest.approx(1 / 9, rel=0.15) and f[1] == pytest.approx(1 / 11, rel=0.15)
    assert not good[np.abs(d(img.astype(np.float32))) > 0].all()  # samples are marked


def _process(period_px, mass_refl, hs, noise=0.0, **kw):
    ref = _image(np.zeros((NY, NX)), period_px, mass_refl, seed=7, noise=noise, **kw)
    imgs = [_image(h, period_px, mass_refl, seed=100 + i, noise=noise, **kw) for i, h in enumerate(hs)]
    car = detect_carrier(ref)
    cal = PlateCalibration(phase_per_m=_k(period_px), phase_per_m_std=0.0, curvature_per_m=0.0, plates=(), carrier=car)
    o = ProcessOptions(pixel_size_m=PIX_M, fps=10.0, origin_px=(70.0, NY / 2), release_frame=0)
    return process(imgs, ref, cal, o, carrier=car, progress=False)


def _scores(res, hs):
    """Per frame: the trusted fraction of the mass (h > 0.5 mm), the RMS and largest error of the
    trusted thickness (m); and the last frame's largest trusted thickness (m)."""
    m = res.movie
    kept, rms, worst = [], [], 0.0
    for i, h in enumerate(hs):
        v = m.fields["valid"][i].astype(bool)
        mass = h > 0.5e-3
        kept.append((v & mass).sum() / mass.sum())
        e = m.thickness[i][v] - h[v]
        rms.append(float(np.sqrt(np.mean(e ** 2))) if e.size else 0.0)
        worst = max(worst, float(np.abs(e).max()) if e.size else 0.0)
    hm = np.where(m.fields["valid"][-1].astype(bool), m.thickness[-1], 0.0)
    print("kept", np.round(kept, 2), "rms mm", np.round(np.array(rms) * 1e3, 4), "max error mm", round(worst * 1e3, 3),
          "h max mm", round(float(hm.max()) * 1e3, 3), "of", round(float(hs[-1].max()) * 1e3, 3))
    return np.array(kept), np.array(rms), worst, float(hm.max())


def test_a_sinusoidal_grid_keeps_a_dark_mass_at_10_px():
    # the QA's case through the whole pipeline (1 % noise); before, frame 3 lost 27 % of the mass
    # to the bound, the QA's longer movie up to 92 % (and its resting deposit 36 %)
    hs = _flow(n_move=8, n_deposit=3)
    kept, rms, worst, hmax = _scores(_process(10.0, 0.6, hs, 0.01), hs)
    # the steep flanks of the resting cap (frames 0-2) are the frequency test's, not the bound's
    assert kept.min() > 0.75 and kept[3:].mean() > 0.97
    assert rms.max() < 0.05e-3
    assert abs(hmax - hs[-1].max()) < 0.1e-3


@pytest.mark.parametrize("mass_refl", [1.0, 0.8])
def test_a_sinusoidal_grid_keeps_a_gentle_textured_mass_at_10_px(mass_refl):
    # a lower mound (4 mm, radius 45 px) of grains with a texture of their own (10 % RMS, new in every
    # frame): its ratios were measured to +- 0.004, and the bound at their upper ends marked a ring
    # about the toe, which cut the mass off (before: 0 % of the mass trusted in frames 3-7 at 0.8)
    hs = _flow(n_move=5, height_m=4e-3, radius_px=45)
    res = _process(10.0, mass_refl, hs, 0.006, grain_texture=0.1)
    kept, rms, worst, hmax = _scores(res, hs)
    assert kept.min() > 0.97
    assert rms.max() < 0.05e-3 and worst < 0.3e-3
    notes = " ".join(res.report["notes"])
    assert "measured from the frames' pixels" in notes


def test_a_sharp_grid_beside_a_dark_mass_is_still_marked():
    # real 9th and 11th harmonics (1/9 and -1/11 of the fundamental) with the dark mass: the mass is
    # marked, and what stays trusted is right
    grid = dict(harmonics={9: 1 / 9, 11: -1 / 11}, contrast=0.4, blur_px=0.0)
    hs = _flow(n_rest=1, n_move=5)
    res = _process(10.0, 0.6, hs, 0.006, **grid)
    kept, rms, worst, _ = _scores(res, hs)
    assert kept[1:].max() < 0.2
    assert worst < 0.1e-3
    notes = " ".join(res.report["notes"])
    assert "marked invalid" in notes and "|c9/c1| = 0.1" in notes

