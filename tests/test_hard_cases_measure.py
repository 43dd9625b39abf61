"""Hard cases for the fringe pipeline: each is measured within its stated error or marked
invalid, never silently wrong.

"Silently wrong" is a trusted pixel (valid == 1) whose thickness is off by more than the
paper's stated accuracy of 0.3 mm; every case asserts there is none, on top of an RMS bound.
Covers what tests/test_pipeline.py does not: 4 px fringes (where a sharp line grid's 3rd
harmonic aliases onto the carrier), 12-bit sensors at several noise levels, a mass that moves more than
pi of phase at every frame of a movie (and the spatial unwrapping option), saturated glints.
"""

from __future__ import annotations

import numpy as np
import pytest

from moire import synth
from moire.calibrate import PlateCalibration
from moire.defects import DefectDetector, DefectParams
from moire.fringe import detect_carrier
from moire.pipeline import ProcessOptions, process

N = 256
X0_PX = 80  # the release point's column: the spreading mound stays > 2 fringe periods from the border
PAPER_ACCURACY_M = 0.3e-3


def axes(g, n=N, x0_px=X0_PX):
    return (np.arange(n) - x0_px) * g.pixel_size_m, (np.arange(n) - n / 2) * g.pixel_size_m


def measure(hs, g, cam=synth.CameraModel(), *, to_12_bit=False, glints=None, defects=True, **opts):
    """Render a movie of thickness fields, process it with the exact phase factor; (movie, truths, images)."""
    ref = synth.render(None, g, cam, shape=hs[0].shape, seed=2)
    truths = list(synth.render_movie(hs, g, cam, seed=2))
    imgs = [t.image for t in truths]
    ref_img = ref.image
    full = 255.0 if cam.bits == 8 else 65535.0
    if to_12_bit:  # a 12-bit sensor: codes 0..4095 (in 16-bit containers)
        imgs = [(im >> 4).astype(np.uint16) for im in imgs]
        ref_img = (ref_img >> 4).astype(np.uint16)
        full = 4095.0
    if glints is not None:
        imgs = [glints(im.copy(), full) for im in imgs]
    car = detect_carrier(ref_img)
    cal = PlateCalibration(phase_per_m=g.phase_per_m, phase_per_m_std=0.0, curvature_per_m=0.0, plates=(),
                           carrier=car)
    det = DefectDetector.from_reference(ref_img, full, car.period_px, DefectParams(margin_periods=0.0)) \
        if defects else None
    o = ProcessOptions(pixel_size_m=g.pixel_size_m, fps=25.0, origin_px=(float(X0_PX), hs[0].shape[0] / 2),
                       release_frame=0, **opts)
    res = process(imgs, ref_img, cal, o, carrier=car, progress=False, defects=det)
    return res, truths


def errors(res, truths):
    """RMS and max |error| over trusted pixels, and the trusted fraction of the mass (h > 0.5 mm)."""
    m = res.movie
    e2, n, emax, kept, mass = 0.0, 0, 0.0, 0, 0
    for i, t in enumerate(truths):
        v = m.fields["valid"][i].astype(bool)
        e = (m.thickness[i].astype(np.float64) - t.thickness)[v]
        assert np.all(np.isfinite(e)) and np.all(np.isnan(m.thickness[i][~v]))  # invalid is NaN, valid finite
        e2 += float(np.sum(e * e))
        n += e.size
        emax = max(emax, float(np.abs(e).max()) if e.size else 0.0)
        mk = t.thickness > 0.5e-3
        kept += int((v & mk).sum())
        mass += int(mk.sum())
    return np.sqrt(e2 / max(n, 1)), emax, kept / max(mass, 1)


# --------------------------------------------------------------------------- 4 px fringes
def _four_px(line_softness, *, period_px=4.0, direction_rad=0.0, n_harmonics=7, taus=(0.7, 0.8, 0.9, 1.0),
             folding=True, min_flat=0.9):
    g = synth.FringeGeometry(period_px=period_px, pixel_size_m=0.8e-3, projector_angle_rad=float(np.arctan(0.7)),
                             direction_rad=direction_rad)
    cam = synth.CameraModel(blur_px=0.5, line_softness=line_softness, n_harmonics=n_harmonics)
    x, y = axes(g)
    hs = [synth.spreading_release(x, y, t) for t in taus]
    res, truths = measure(hs, g, cam)
    rms, emax, kept = errors(res, truths)
    print(f"{period_px:.3f} px, direction {direction_rad:.3f} rad, line softness {line_softness}, "
          f"{n_harmonics} harmonics: rms {rms * 1e3:.4f} mm, max {emax * 1e3:.3f} mm, mass kept {kept:.3f}")
    flat = truths[-1].thickness == 0
    if min_flat is not None:
        assert res.movie.fields["valid"][-1][flat].mean() > min_flat  # the bare plane is measured
    # the note says whether folded harmonics were corrected (moire.harmonics)
    notes = " ".join(res.report["notes"])
    assert ("estimated from the frames and removed" in notes) == folding
    _four_px.last_notes = notes
    return rms, emax, kept


def test_four_pixel_fringes_of_a_soft_grid():
    # a defocused grid (3rd harmonic ~6 % of the fundamental): measured like a 10 px one
    rms, emax, kept = _four_px(0.8)
    assert emax < PAPER_ACCURACY_M and rms <= 0.03e-3 and kept >= 0.95


# (was a strict xfail, moire-core: "trusted pixels measured 0.17 mm low on average, up to 0.40 mm, RMS
# 0.11 mm"; fixed by moire.harmonics: the folded 3rd and 5th harmonics' ripple is estimated from the
# frames and removed, ambiguous or uncertain samples are marked invalid - marker removed, moire-io)
def test_four_pixel_fringes_of_a_sharp_line_grid_are_not_silently_wrong():
    rms, emax, kept = _four_px(0.35)
    assert emax < PAPER_ACCURACY_M and rms <= 0.03e-3 and kept >= 0.95


@pytest.mark.parametrize("period_px, direction_rad, softness, n_harmonics, folding, bound_mm", [
    (4.0, 0.0, 1.0, 1, True, 0.02),  # a sinusoid at 4 px: nothing to remove, no pixel lost for trying
    (4.2, 0.0, 0.35, 7, True, 0.03),  # near 4 px: the folded harmonic beats slowly across the image
    (3.9, 0.0, 0.35, 7, True, 0.03),
    (4.0, np.pi / 2, 0.35, 7, True, 0.03),  # horizontal lines
    (2 * np.sqrt(2), np.pi / 4, 0.35, 7, True, 0.03),  # diagonal: 4 k0 = (1, 1) folds onto both axes
    (8.0, 0.0, 0.35, 7, False, 0.03),  # 8 px: the 7th harmonic folds too, but weak: not corrected, fine
    (8.0, 0.0, 1.0, 1, False, 0.03),  # a sinusoid at 8 px: its (absent) 7th/9th measured ~0, nothing marked
    (8.0, np.pi / 2, 0.35, 7, False, 0.03),
])
def test_fringes_near_coincident_periods_are_measured(period_px, direction_rad, softness, n_harmonics, folding,
                                                       bound_mm):
    rms, emax, kept = _four_px(softness, period_px=period_px, direction_rad=direction_rad, n_harmonics=n_harmonics,
                               taus=(0.7, 0.85, 1.0), folding=folding)
    assert emax < PAPER_ACCURACY_M and rms <= bound_mm * 1e-3 and kept >= 0.95


# --------------------------------------------------------------------------- 12-bit sensors
@pytest.mark.parametrize("noise_dn, bound_mm", [(2, 0.02), (8, 0.03), (32, 0.08)])
def test_twelve_bit_sensor_noise_levels(noise_dn, bound_mm):
    g = synth.FringeGeometry(period_px=8.0, pixel_size_m=0.8e-3)
    s = noise_dn / 4095.0
    cam = synth.CameraModel(bits=16, read_noise=s, shot_noise=s)
    x, y = axes(g)
    hs = [np.zeros((N, N))] + [synth.spreading_release(x, y, t) for t in (0.8, 0.9, 1.0)]
    res, truths = measure(hs, g, cam, to_12_bit=True)
    rms, emax, kept = errors(res, truths)
    print(f"12 bit, {noise_dn} DN: rms {rms * 1e3:.4f} mm, max {emax * 1e3:.3f} mm, mass kept {kept:.3f}")
    assert rms <= bound_mm * 1e-3 and emax < PAPER_ACCURACY_M and kept >= 0.9
    # the defect detector, told the 12-bit full scale, finds no defect in clean 12-bit frames
    assert res.report["kept_fraction"] > 0.9


# --------------------------------------------------------------------------- moving more than pi per frame
@pytest.mark.parametrize("unwrap", ["temporal", "spatial"])
def test_mass_moving_more_than_pi_of_phase_at_every_frame(unwrap):
    g = synth.FringeGeometry(period_px=10.0, pixel_size_m=0.8e-3)
    x, y = axes(g, n=320)
    mound = lambda shift: synth.spreading_release(x - shift, y, 0.3)  # noqa: E731  (11 mm high)
    hs = [np.zeros((320, 320))] + [mound(0.025 * k) for k in range(4)]  # 25 mm downslope per frame
    steps = [np.abs(hs[k + 1] - hs[k]).max() * g.phase_per_m for k in range(len(hs) - 1)]
    assert min(steps) > np.pi  # every frame steps more than pi somewhere: temporal unwrapping alone aliases
    res, truths = measure(hs, g, unwrap=unwrap)
    rms, emax, kept = errors(res, truths)
    print(f"moving ({unwrap}): rms {rms * 1e3:.4f} mm, max {emax * 1e3:.3f} mm, mass kept {kept:.3f}, "
          f"fallbacks {[f['frame'] for f in res.report['temporal_fallback_frames']]}")
    assert emax < PAPER_ACCURACY_M and rms <= 0.04e-3 and kept >= 0.95
    if unwrap == "temporal":
        # every frame with a step beyond pi needed (and reported) the spatial fallback
        fb = {f["frame"] for f in res.report["temporal_fallback_frames"]}
        assert set(range(1, len(hs))) <= fb


# --------------------------------------------------------------------------- saturated pixels
def test_saturated_glints_are_marked_invalid_and_the_rest_is_measured():
    g = synth.FringeGeometry(period_px=8.0, pixel_size_m=0.8e-3)
    cam = synth.CameraModel(brightness=0.6)  # crests well below full scale: only the glints saturate
    x, y = axes(g)
    hs = [synth.spreading_release(x, y, t) for t in (0.8, 0.9, 1.0)]
    yy, xx = np.mgrid[0:N, 0:N]
    spots = [(96, 60, 3), (80, 75, 2), (110, 50, 4), (96, 120, 3)]  # on the mass and on the plane
    hit = np.zeros((N, N), bool)
    for r, c, rad in spots:
        hit |= (yy - r) ** 2 + (xx - c) ** 2 <= rad * rad

    def glints(im, full):
        im[hit] = int(full)  # specular reflections of the beads: clipped at full scale
        return im

    res, truths = measure(hs, g, cam, glints=glints)
    v = res.movie.fields["valid"].astype(bool)
    assert not np.any(v[:, hit])  # every saturated pixel is marked invalid ...
    rms, emax, kept = errors(res, truths)
    print(f"glints: rms {rms * 1e3:.4f} mm, max {emax * 1e3:.3f} mm, mass kept {kept:.3f}")
    assert emax < PAPER_ACCURACY_M and rms <= 0.03e-3 and kept >= 0.8  # ... and the rest is right
    # without the defect mask the glints corrupt the phase around them: the quality mask alone must
    # still not trust anything silently wrong
    res2, _ = measure(hs, g, cam, glints=glints, defects=False)
    rms2, emax2, _ = errors(res2, truths)
    print(f"glints, no defect mask: rms {rms2 * 1e3:.4f} mm, max {emax2 * 1e3:.3f} mm")
    assert emax2 < PAPER_ACCURACY_M


# --------------------------------------------------------------------------- a mass at the image border
# (was a strict xfail; fixed by moire-core: moire.phase.seam_mask marks the border bands where the
# FFT's wrap-around joins unequal phases - removed the marker, moire-core)
def test_mass_at_the_image_border_is_not_silently_wrong():
    g = synth.FringeGeometry(period_px=8.0, pixel_size_m=0.8e-3)
    x, y = axes(g, n=192, x0_px=60)  # the mound's rear edge reaches x = -45 mm, 4 px from column 0
    hs = [np.zeros((192, 192))] + [synth.spreading_release(x, y, t) for t in (0.8, 0.9, 1.0)]
    res, truths = measure(hs, g)
    rms, emax, kept = errors(res, truths)
    print(f"border: rms {rms * 1e3:.4f} mm, max {emax * 1e3:.3f} mm, mass kept {kept:.3f}")
    assert emax < PAPER_ACCURACY_M


# --------------------------------------------------------------------------- sharp grids at 6 and 8 px
#: The bound the trusted pixels of a sharp grid must meet (issue 7: the paper's ~0.1 mm), mm.
SHARP_MAX_MM, SHARP_RMS_MM = 0.1, 0.03


@pytest.mark.parametrize("period_px, direction_rad", [(8.0, 0.0), (8.0, np.pi / 2), (6.0, 0.0), (6.0, np.pi / 2),
                                                       (10.0, 0.0), (2 * np.sqrt(8.0), np.pi / 4)])
def test_sharp_grid_at_6_and_8_px_is_measured_within_the_bound_or_marked_invalid(period_px, direction_rad):
    # a square wave (15 harmonics, hardly softened): at 8 px the 7th and 9th fold onto the carrier
    # (|c7/c1| = 0.13, |c9/c1| = 0.09), at 6 px the 5th and 7th, at 10 px the 9th and 11th, on the
    # diagonal of 5.66 px (8 k0 = (1, 1)) the 7th and 9th; not corrected, so uncorrected they were
    # trusted and wrong by up to 0.6 mm (8 px), 0.86 mm (6 px), 0.41 mm (10 px), 0.39 mm (diagonal).
    # moire.harmonics.FoldBound measures them from the frames' pixels and marks the samples whose
    # error can exceed its bound
    rms, emax, kept = _four_px(0.05, period_px=period_px, direction_rad=direction_rad, n_harmonics=15,
                               taus=(0.7, 0.85, 1.0), folding=False, min_flat=None)
    # (the plane goes too: with |r+| + |r-| ~ 0.2-0.3 the measured phase goes back and forth as the
    # true one advances, and a measured difference near 0 may hide a layer)
    assert emax < SHARP_MAX_MM * 1e-3 and rms <= SHARP_RMS_MM * 1e-3  # what is trusted is right ...
    # ... and what is not is marked, with a note that says why
    res_notes = _four_px.last_notes
    assert "marked invalid" in res_notes and "can shift the phase by more than" in res_notes
    assert "measured from the frames' pixels: |c" in res_notes  # the mound's flanks were steep enough
