"""QA round 5 (qa11_moire) on the measurement side: textured and bright grains taken for specks and
glints (F1, F7), NaN pixels of float frames (F2), frames missing from a numbered folder (F6), a
--bit-depth below the frames' codes (F3).

The frames come from a small renderer of this file (not moire.synth): a grid of vertical lines of
period P px projected at tan(a) = 0.7 from the vertical, so that a point at height h shows the line
that would hit the plane h tan(a) / pixel upstream (phase shift linear in h, 0.55 rad/mm at 10 px
and 0.8 mm pixels); grains' albedo texture is Gaussian noise filtered over 0.7 px.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from moire.calibrate import PlateCalibration
from moire.defects import DefectDetector, DefectParams
from moire.fringe import detect_carrier
from moire.pipeline import ProcessOptions, process

N = 128
P = 10.0
PIX = 0.8e-3
TAN = 0.7
K = 2 * math.pi * TAN / (P * PIX)  # rad of phase per m of thickness


def mound(k, cx=40.0, cy=64.0, h0=5e-3, r0=20.0):
    """Frame k's thickness (m): nothing in frames 0-1, then a (1 - r^2)^2 mound spreading downslope."""
    if k < 2:
        return np.zeros((N, N))
    s = k - 2
    rx, ry = r0 + 3.0 * s, r0 + 1.5 * s
    yy, xx = np.mgrid[0:N, 0:N].astype(float)
    r2 = ((xx - cx - 3.0 * s) / rx) ** 2 + ((yy - cy) / ry) ** 2
    return h0 * r0 * r0 / (rx * ry) * np.clip(1 - r2, 0, None) ** 2


def render(h, *, texture=0.0, albedo=1.0, noise=0.01, peak=0.85, seed=0, full=255):
    """Code values of the grid on a surface of thickness h (m): lit between 0.2 and 1 of ``peak`` of
    the full scale on the plane, grains' mean albedo ``albedo`` with a pixel texture of relative
    spread ``texture`` where h > 20 um, Gaussian noise of ``noise`` of the full scale."""
    rng = np.random.default_rng(seed)
    o = (np.arange(3) + 0.5) / 3 - 0.5  # 3 x 3 supersampling
    xs = (np.arange(N)[:, None] + o[None, :]).ravel()
    hs = ndimage.zoom(h, 3, order=1, mode="nearest")[:, :]
    u = xs[None, :] - hs * TAN / PIX
    grid = 0.2 + 0.8 * 0.5 * (1 + np.cos(2 * np.pi * u / P))
    img = grid.reshape(N, 3, N, 3).mean(axis=(1, 3))
    tex = ndimage.gaussian_filter(rng.standard_normal((N, N)), 0.7)
    a = albedo * (1 + texture * tex / tex.std())
    img = img * np.where(h > 2e-5, a, 1.0)
    sig = img * peak * full + rng.normal(0, noise * full, (N, N))
    return np.clip(np.rint(sig), 0, full)


def measure(frames, ref, *, defects=True, fps=10.0):
    """moire.pipeline.process with the renderer's exact calibration and the CLI's default defect detector."""
    # (as moire process does: a reference's NaN pixels filled for the carrier and the detector)
    seen = np.where(np.isfinite(ref), ref, np.nanmean(ref))
    carrier = detect_carrier(seen)
    full = 255.0 if np.nanmax(ref) > 2 else 1.0
    det = DefectDetector.from_reference(seen, full, carrier.period_px, DefectParams(margin_periods=0.0)) \
        if defects else None
    # the sign of the phase a mass gives: measured on a flat shift of the grid (no mass needed)
    cal = PlateCalibration(phase_per_m=K * _phase_sign(seen, carrier), phase_per_m_std=0.0, curvature_per_m=0.0,
                           plates=(), carrier=carrier)
    return process(frames, ref, cal, ProcessOptions(pixel_size_m=PIX, fps=fps), carrier=carrier, progress=False,
                   defects=det)


def _phase_sign(ref, carrier):
    from moire.fringe import analytic_signal

    shifted = render(np.full((N, N), 1e-3), noise=0.0)  # 1 mm everywhere, uniform grains
    a, b = analytic_signal(shifted, carrier), analytic_signal(render(np.zeros((N, N)), noise=0.0), carrier)
    return float(np.sign(np.median(np.angle(a * np.conj(b)))))


def last_frame_figures(res, truth):
    h = res.movie.thickness[-1].astype(float)
    mass = truth > 5e-4
    trusted = float(np.isfinite(h[mass]).mean())
    vol = float(np.nansum(h)) / float(truth.sum())  # measured / true volume
    return trusted, vol


# --- F1: textured grains, a noisy sensor --------------------------------------------------------
def test_textured_grains_are_not_specks_and_the_deposit_is_measured():
    # grains' albedo spread 15 % per pixel: the ring test flagged a dozen texture pixels on the mass,
    # each masked with a fringe period around it, and the mass was NaN (QA: volume -82 %)
    hs = [mound(k) for k in range(5)]
    ref = render(hs[0], seed=1)
    frames = [render(h, texture=0.15, albedo=0.8, seed=10 + k) for k, h in enumerate(hs)]
    det = DefectDetector.from_reference(ref, 255.0, P, DefectParams(margin_periods=0.0))
    flagged = [int(det(f)[hs[k] > 5e-4].sum()) for k, f in enumerate(frames)]
    res = measure(frames, ref)
    trusted, vol = last_frame_figures(res, hs[-1])
    print("texture 15 %: flagged mass pixels per frame", flagged, f"last frame: mass trusted {trusted:.3f}, "
          f"volume ratio {vol:.3f}")
    assert sum(flagged[2:]) == 0  # was 3-5 per frame
    assert trusted > 0.97  # was 0.12 (QA: 0.00-0.21)
    assert vol == pytest.approx(1.0, abs=0.05)  # was 0.10 (QA: 0.18)
    assert "--no-defects" not in "; ".join(res.report["notes"])


def test_hot_and_dead_pixels_are_still_found():
    h = mound(4)
    ref = render(mound(0), seed=1)
    det = DefectDetector.from_reference(ref, 255.0, P, DefectParams(margin_periods=0.0))
    row, cols = 64, np.arange(40, 60)
    for texture in (0.0, 0.15):
        img = render(h, texture=texture, albedo=0.8, seed=3)
        assert not det(img).any()
        # on the mound: a hot pixel on a dark line, a dead one on a bright line
        dark = int(cols[np.argmin(img[row + 4, cols])])
        bright = int(cols[np.argmax(img[row, cols])])
        img[row + 4, dark] = 255.0
        img[row, bright] = 0.0
        m = det(img)
        assert m[row + 4, dark]
        # on uniform grains the dead pixel is found too; on grains of 15 % texture it stands out
        # from its ring by about 5 texture spreads and is kept: its phase error (about 0.03 rad
        # at 10 px) is that of the texture itself
        assert m[row, bright] == (texture == 0.0)
        assert m.sum() == 1 + (texture == 0.0)


def test_a_noisy_sensor_is_not_specks():
    # noise 4.5 % of full scale (11.5 codes of 255): 2-4 % of every frame was masked as specks (QA: 18-23 %)
    ref = render(mound(0), noise=0.045, seed=1)
    det = DefectDetector.from_reference(ref, 255.0, P, DefectParams(margin_periods=1.0))
    masked = [float(det(render(mound(k), noise=0.045, seed=20 + k)).mean()) for k in range(3, 5)]
    print("noise 4.5 %: masked fraction", masked)
    assert max(masked) == 0.0


# --- F7: grains brighter than the plane, crests clipped on the mass ------------------------------
@pytest.mark.parametrize("albedo", [1.15, 1.25])
def test_grains_brighter_than_the_plane_keep_their_clipped_crests(albedo):
    # the plane's crests at 0.88 of the full scale (224 of 255); grains 15-25 % brighter clip thin
    # stripes of their crests: taken for glints outside the reference's crest zone (QA: -99 %)
    hs = [mound(k) for k in range(5)]
    ref = render(hs[0], peak=0.88, seed=1)
    frames = [render(h, texture=0.05, albedo=albedo, peak=0.88, seed=10 + k) for k, h in enumerate(hs)]
    clipped = float((frames[-1][hs[-1] > 5e-4] >= 254).mean())
    res = measure(frames, ref)
    trusted, vol = last_frame_figures(res, hs[-1])
    print(f"albedo {albedo}: {100 * clipped:.1f} % of the mass clipped; mass trusted {trusted:.3f}, volume ratio "
          f"{vol:.3f}")
    assert clipped > 0.05
    assert trusted > 0.97  # was 0.0
    assert vol == pytest.approx(1.0, abs=0.05)  # was 0.01


def test_small_and_wide_glints_are_still_found_off_the_crests():
    ref = render(mound(0), peak=0.6, seed=1)  # crests near 150 of 255: nothing clips
    img = render(mound(0), peak=0.6, seed=2)
    det = DefectDetector.from_reference(ref, 255.0, P)  # with the margin of a fringe period
    assert not det(img).any()
    yy, xx = np.mgrid[0:N, 0:N]
    spots = [(30, 30, 1.0), (30, 90, 2.0), (90, 30, 3.2), (90, 90, 5.0)]  # 3, 5, 7 and 11 px across
    for r, c, rad in spots:
        img[(yy - r) ** 2 + (xx - c) ** 2 <= rad ** 2] = 255.0
    m = det(img)
    for r, c, rad in spots:
        disc = (yy - r) ** 2 + (xx - c) ** 2 <= (rad + P - 1) ** 2
        assert m[disc].all(), (r, c, rad)
    far = np.ones((N, N), bool)
    for r, c, rad in spots:
        far &= (yy - r) ** 2 + (xx - c) ** 2 > (rad + P + 2) ** 2
    assert not m[far].any()


def test_a_mass_lost_to_the_defect_mask_is_noted_with_no_defects():
    # a mass so bright that its crests clip over more than half a period: masked, rightly (the
    # module's rule); the note now says how much of it the defect mask took and names --no-defects
    hs = [mound(k) for k in range(5)]
    ref = render(hs[0], peak=0.88, seed=1)
    frames = [render(h, texture=0.05, albedo=1.9, peak=0.88, seed=10 + k) for k, h in enumerate(hs)]
    res = measure(frames, ref)
    notes = "; ".join(res.report["notes"])
    trusted, _ = last_frame_figures(res, hs[-1])
    print(f"albedo 1.9: mass trusted {trusted:.3f}; notes: {notes}")
    assert trusted < 0.5
    assert "--no-defects" in notes and "masked as saturated or as specks" in notes


# --- F2: NaN pixels of float frames --------------------------------------------------------------
def test_nan_pixels_of_float_frames_are_filled_or_masked_not_poison():
    # a flat-field-corrected float stack marks dead pixels NaN: each frame holding one was NaN
    # throughout (the transform spreads it), a reference holding one had "no fringes"
    hs = [mound(k) for k in range(5)]
    ref = (render(hs[0], seed=1) / 255).astype(np.float32)
    frames = [(render(h, seed=10 + k) / 255).astype(np.float32) for k, h in enumerate(hs)]
    clean = measure([f.copy() for f in frames], ref.copy(), defects=False)
    dead = [(20, 100), (110, 15), (64, 52)]  # (row, column); the last one under the mound
    for f in frames:
        for r, c in dead:
            f[r, c] = np.nan
    frames[3][100:106, 100:106] = np.nan  # a patch in one frame
    ref[15, 110] = np.nan
    res = measure(frames, ref)
    v = res.movie.fields["valid"].astype(bool)
    trusted = v.reshape(len(frames), -1).mean(axis=1)
    trusted_clean = clean.movie.fields["valid"].reshape(len(frames), -1).mean(axis=1)
    mass_trusted, vol = last_frame_figures(res, hs[-1])
    h, h_clean = res.movie.thickness, clean.movie.thickness
    both = v & np.isfinite(h_clean)
    diff = float(np.abs(h[both] - h_clean[both]).max())
    notes = "; ".join(res.report["notes"])
    print("trusted per frame", np.round(trusted, 3), "without the NaN", np.round(trusted_clean, 3),
          f"largest change of a trusted sample {diff * 1e3:.4f} mm; mass {mass_trusted:.3f}, volume ratio {vol:.3f}")
    # isolated dead pixels are filled from their neighbours along the fringes and measured (the
    # thickness near them moves by under 0.02 mm); the patch is masked in its frame alone
    assert np.all(trusted[[0, 1, 2, 4]] >= trusted_clean[[0, 1, 2, 4]] - 0.002)  # was 0.0 in every frame
    assert trusted[3] >= trusted_clean[3] - 0.1 and not v[3, 100:106, 100:106].any()
    assert diff < 2e-5
    assert mass_trusted > 0.97 and vol == pytest.approx(1.0, abs=0.03)
    assert "isolated pixels with no value" in notes and "the reference (1 px) and 5 frame(s) (0, 1, 2, 3, 4; up to 3 px)" in notes
    assert "patches of pixels with no value (NaN or infinite) in 1 frame(s) (3; up to 36 px)" in notes


# --- F6, F3: the frames' folder ------------------------------------------------------------------
def _write_movie(d, numbers, dtype=np.uint8, scale=1.0):
    import cv2

    d.mkdir()
    for k in numbers:
        cv2.imwrite(str(d / f"img_{k}.png"), (render(mound(k), seed=10 + k) * scale).astype(dtype))
    return d


def _argv(tmp_path, frames, out, ref_scale=1.0, dtype=np.uint8, extra=()):
    import cv2

    cv2.imwrite(str(tmp_path / "ref.png"), (render(mound(0), seed=1) * ref_scale).astype(dtype))
    return ["process", "--quiet", str(frames), "--reference", str(tmp_path / "ref.png"), "--geometry-mm", "800,120",
            "--pixel-size-mm", "0.8", "-o", str(out), *extra]


@pytest.mark.parametrize("numbers,fps,times", [
    # img_4 dropped: img_5 and img_6 were timed 0.1 s early
    ((0, 1, 2, 3, 5, 6), 10.0, [-0.2, -0.1, 0.0, 0.1, 0.3, 0.4]),
    # every other frame saved at a constant step: timed as the files given, with a note
    ((0, 2, 4, 6, 8), 10.0, [-0.1, 0.0, 0.1, 0.2, 0.3]),
])
def test_a_numbered_folder_is_timed_by_its_numbers(tmp_path, numbers, fps, times):
    from moire.cli import main
    from moire.movie import read_movie

    # (mound(k) releases at k = 2: with numbers 0, 2, 4 ... the release is the file img_2, index 1)
    frames = _write_movie(tmp_path / "frames", numbers)
    out = tmp_path / "out.h5"
    assert main(_argv(tmp_path, frames, out, extra=["--fps", str(fps)])) == 0
    m = read_movie(out)
    notes = m.attrs["notes"]
    print(numbers, "times", m.time, "notes:", notes)
    assert m.time == pytest.approx(times, abs=1e-9)
    if numbers[4] - numbers[3] != numbers[1] - numbers[0]:
        assert "file numbers jump (3 to 5; 1 gap(s), about 1 frame(s) missing)" in notes
    else:
        assert "file numbers step by 2 (0, 2, ... 8)" in notes


@pytest.mark.parametrize("bits", [8, 12])
def test_a_bit_depth_below_the_frames_codes_is_refused(tmp_path, bad_input, bits):
    # 16-bit frames with codes up to about 57000 and --bit-depth 8 (or 12): every pixel was taken
    # for saturated, 0.0 % trusted, exit 0 with notes blaming the border band and steep flanks
    frames = _write_movie(tmp_path / "frames", range(4), dtype=np.uint16, scale=257.0)
    out = tmp_path / "out.h5"
    err = bad_input(_argv(tmp_path, frames, out, ref_scale=257.0, dtype=np.uint16,
                          extra=["--fps", "10", "--bit-depth", str(bits)]), out)
    print(err)
    assert f"--bit-depth {bits}: the first frame holds codes up to" in err and "give --bit-depth 16" in err


# --- F11: the modulation test is a visibility ----------------------------------------------------
@pytest.mark.parametrize("exposure,albedo", [(0.3, 0.8), (0.45, 0.8), (1.0, 0.4)])
def test_dim_frames_and_dark_grains_are_measured(exposure, albedo):
    # |A| / |A_ref| >= 0.5 failed everywhere on frames exposed at under half the reference's exposure
    # (0.0 % trusted) and on grains darker than half the plane (mass NaN, volume -99 %), while the
    # fringes' visibility, |A| against the local mean light, is the reference's
    hs = [mound(k) for k in range(5)]
    ref = render(hs[0], seed=1)
    frames = [render(h, albedo=albedo, texture=0.05, peak=0.85 * exposure, seed=10 + k) for k, h in enumerate(hs)]
    res = measure(frames, ref)
    v = res.movie.fields["valid"].astype(bool)
    trusted, vol = last_frame_figures(res, hs[-1])
    print(f"exposure {exposure}, grains {albedo}: trusted {v.mean():.3f}, mass {trusted:.3f}, volume ratio {vol:.3f}, "
          f"release {res.report['release_frame']}")
    assert v[:2].mean() > 0.97  # the bare plane (was 0.0 at 0.3 and 0.45)
    # (was 0.0 and 0.0; the sharp albedo step 1 -> 0.4 at the mass's edge leaks into the band:
    # +9.5 % here on this small steep mound, -0.25 % on QA's larger one)
    assert trusted > 0.97 and vol == pytest.approx(1.0, abs=0.05 if albedo > 0.5 else 0.12)
    assert res.report["release_frame"] == 2


@pytest.mark.parametrize("exposure", [0.3, 0.45])
def test_a_dim_first_frame_is_the_bare_plane(exposure):
    # QA F10: a first frame at 0.15-0.45 of the exposure (lamps warming up) was untrusted and all
    # 'outline', taken for a box release filling the field: origin at the far edge, t = 0 late
    # (under 0.2 of the reference's fringes it is still untrusted: MIN_ABSOLUTE_MODULATION)
    hs = [mound(k) for k in range(5)]
    ref = render(hs[0], seed=1)
    frames = [render(h, albedo=0.8, texture=0.05, peak=0.85 * (exposure if k == 0 else 1.0), seed=10 + k)
              for k, h in enumerate(hs)]
    res = measure(frames, ref)
    ox, oy = res.report["origin_px"]
    print(f"first frame at {exposure}: release {res.report['release_frame']}, origin ({ox:.1f}, {oy:.1f})")
    assert res.report["release_frame"] == 2
    assert abs(ox - 40.0) < 1.5 and abs(oy - 64.0) < 1.5
    assert "box release" not in "; ".join(res.report["notes"])


def test_a_dark_sleeve_at_the_border_is_not_read_as_relief():
    # a surface at 0.15 of the plane's reflectance (an operator's sleeve) in a corner in frames 1-3:
    # trusted on its visibility alone, its border's wrap-around read as relief and became the origin
    hs = [mound(k) for k in range(5)]
    ref = render(hs[0], seed=1)
    frames = [render(h, seed=10 + k) for k, h in enumerate(hs)]
    for k in (1, 2, 3):
        sleeve = render(hs[k], albedo=0.15, texture=0.0, seed=30 + k)
        frames[k][90:, :30] = sleeve[90:, :30]
    res = measure(frames, ref)
    ox, oy = res.report["origin_px"]
    print(f"release {res.report['release_frame']}, origin ({ox:.1f}, {oy:.1f})")
    assert math.hypot(ox - 40.0, oy - 64.0) < 2.0


def test_shadows_and_black_frames_stay_unmeasured():
    # what the modulation test is for: no fringes (a black frame, a shadow with ambient light only)
    hs = [mound(k) for k in range(5)]
    ref = render(hs[0], seed=1)
    frames = [render(h, seed=10 + k) for k, h in enumerate(hs)]
    frames[3] = np.clip(np.rint(np.random.default_rng(3).normal(3.0, 2.5, (N, N))), 0, 255)  # lights off
    shade = frames[4].copy()
    shade[90:120, 70:110] = np.clip(np.rint(15 + np.random.default_rng(4).normal(0, 2.5, (30, 40))), 0, 255)
    frames[4] = shade  # a patch lit by ambient light only (6 % of the lit level), no fringes
    res = measure(frames, ref)
    v = res.movie.fields["valid"].astype(bool)
    print("trusted per frame", v.reshape(5, -1).mean(axis=1), "in the shade", v[4, 95:115, 75:105].mean())
    assert not v[3].any() and not v[4, 92:118, 72:108].any()
    assert "1 frame(s) show no fringes" in "; ".join(res.report["notes"])


def test_lights_off_at_the_end_leave_the_deposit_figures_of_the_last_lit_frame():
    # QA F8: two black frames at the end made the file's deposit figures NaN and its volume 0.0
    hs = [mound(k) for k in range(5)]
    ref = render(hs[0], seed=1)
    rng = np.random.default_rng(8)
    frames = [render(h, seed=10 + k) for k, h in enumerate(hs)]
    frames += [np.clip(np.rint(rng.normal(3.0, 2.5, (N, N))), 0, 255) for _ in range(2)]
    res = measure(frames, ref)
    dep = res.report["deposit"]
    true_volume = float(hs[-1].sum()) * PIX * PIX
    notes = "; ".join(res.report["notes"])
    print("deposit", {k: round(v, 6) for k, v in dep.items() if isinstance(v, float)}, "true volume", true_volume)
    assert dep["volume_m3"] == pytest.approx(true_volume, rel=0.05)  # was 0.0
    assert math.isfinite(dep["deposit_length_m"]) and math.isfinite(dep["max_thickness_m"])  # were NaN
    assert "are those of frame 4, the last that shows fringes (frames 5-6 show none)" in notes


# --- F5: a thin flow's origin --------------------------------------------------------------------
def test_a_thin_flow_takes_its_origin_from_the_change_that_marked_the_release():
    # a 0.3 mm mound, under the 0.5 mm contour in every frame, released at frame 2 at (40, 64), with
    # --release-threshold-mm 0.1 and a hot pixel on it in frame 5: the release was right, the origin
    # the image centre (or, on QA's movie, the centre of the speck's mask: 18 mm off)
    hs = [mound(k, h0=0.3e-3, r0=24.0) for k in range(7)]
    ref = render(hs[0], seed=1)
    frames = [render(h, texture=0.05, seed=10 + k) for k, h in enumerate(hs)]
    cols = np.arange(45, 60)
    frames[5][60, int(cols[np.argmin(frames[5][60, cols])])] = 255.0
    carrier = detect_carrier(ref)
    det = DefectDetector.from_reference(ref, 255.0, carrier.period_px, DefectParams(margin_periods=0.0))
    cal = PlateCalibration(phase_per_m=K * _phase_sign(ref, carrier), phase_per_m_std=0.0, curvature_per_m=0.0,
                           plates=(), carrier=carrier)
    res = process(frames, ref, cal, ProcessOptions(pixel_size_m=PIX, fps=10.0, release_threshold_m=1e-4),
                  carrier=carrier, progress=False, defects=det)
    ox, oy = res.report["origin_px"]
    notes = "; ".join(res.report["notes"])
    print(f"release {res.report['release_frame']}, origin ({ox:.1f}, {oy:.1f}); notes: {notes}")
    assert res.report["release_frame"] == 2
    assert math.hypot(ox - 40.0, oy - 64.0) < 2.5  # was (63.5, 63.5)
    assert "the origin is the centre of the change that marked the release (frame 2, above 0.1 mm" in notes


# --- F4: light drifting across the field ---------------------------------------------------------
def test_light_drifting_across_the_field_leaves_the_border_bands_out():
    # the light of frame k is the reference's times a gradient growing to 25 % across the field (a
    # lamp warming on one side): the FFT's joint between opposite borders no longer cancels against
    # the reference's, and the band a period deep along the border read relief, trusted
    hs = [mound(k) for k in range(5)]
    ref = render(hs[0], seed=1)
    yy, xx = np.mgrid[0:N, 0:N].astype(float)
    s = ((xx - N / 2) * math.cos(math.radians(30)) + (yy - N / 2) * math.sin(math.radians(30))) / N
    frames = []
    for k, h in enumerate(hs):
        gain = np.exp(math.log(1 + 0.25 * k / 4) * s)
        frames.append(np.clip(np.rint(render(h, seed=10 + k, noise=0.0) * gain
                                      + np.random.default_rng(k).normal(0, 2.55, (N, N))), 0, 255))
    res = measure(frames, ref)
    h = res.movie.thickness[-1].astype(float)
    band = np.zeros((N, N), bool)
    band[:8], band[-8:], band[:, :8], band[:, -8:] = True, True, True, True
    err = np.abs(h[band & np.isfinite(h)]) if np.isfinite(h[band]).any() else np.zeros(1)
    _, vol = last_frame_figures(res, hs[-1])
    notes = "; ".join(res.report["notes"])
    print(f"border band: trusted {np.isfinite(h[band]).mean():.3f}, max |h| {err.max() * 1e3:.3f} mm; volume ratio "
          f"{vol:.3f}")
    assert err.max() < 0.05e-3  # was 0.10 mm, trusted (QA: 0.26 mm, volume +10 %)
    assert vol == pytest.approx(1.0, abs=0.03)  # (1.009 before as well on this small movie)
    assert "differently at opposite image borders" in notes


# --- F13: grains left on the plane in the reference ----------------------------------------------
def test_a_pile_in_the_reference_is_noted_as_a_pit():
    # a 0.8 mm pile in the reference, gone from the movie: a trusted -0.73 mm pit in every frame and no
    # note (QA); at 1.5-2 mm the plate's sign check refused the movie blaming the plate
    yy, xx = np.mgrid[0:N, 0:N].astype(float)
    pile = 0.8e-3 * np.clip(1 - ((xx - 100) ** 2 + (yy - 30) ** 2) / 15.0 ** 2, 0, None) ** 2
    hs = [mound(k) for k in range(5)]
    res = measure([render(h, seed=10 + k) for k, h in enumerate(hs)], render(pile, seed=1))
    notes = "; ".join(res.report["notes"])
    print(notes)
    assert float(np.nanmin(res.movie.thickness[0])) < -0.4e-3  # the pit is read (the reference's relief)
    assert "the first frame reads below the plane, down to -0." in notes and "image pixel (100, 30)" in notes
