"""moire.pipeline.process on synthetic movies: accuracy against the rendered truth.

Each case renders a reference, a 10 mm plate and a movie with moire.synth,
calibrates on the plate, processes the movie and compares thickness with the
ground truth over the trusted pixels (valid == 1). The figures asserted are
those of issue 2: RMS <= 0.03 mm with realistic noise, plate factor within
0.5 %, >= 95 % of the lit pixels kept.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from moire import synth
from moire.calibrate import calibrate_plate
from moire.pipeline import ProcessOptions, process

N = 256
PLATE_BOX = (40, 60, 150, 170)


def _axes(g, n=N, x0_px=80):
    x = (np.arange(n) - x0_px) * g.pixel_size_m
    y = (np.arange(n) - n / 2) * g.pixel_size_m
    return x, y


def recording(hs, g=synth.FringeGeometry(), cam=synth.CameraModel(), *, seed=3):
    """Render a reference, a 10 mm plate and the movie of ``hs``; calibrate on the plate.
    Returns (reference render, calibration, frame renders)."""
    ref = synth.render(None, g, cam, shape=(N, N), seed=seed)
    plate = synth.render(synth.plate_profile((N, N), PLATE_BOX, 0.01), g, cam, seed=seed, frame_seed=seed + 77)
    cal = calibrate_plate(ref.image, [(plate.image, 0.01)])
    return ref, cal, list(synth.render_movie(hs, g, cam, seed=seed))


def run_case(hs, g=synth.FringeGeometry(), cam=synth.CameraModel(), *, seed=3, opts=None):
    """Render, calibrate, process; return (result, truths, plate error)."""
    ref, cal, truths = recording(hs, g, cam, seed=seed)
    options = opts or ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0)
    res = process([t.image for t in truths], ref.image, cal, options, progress=False)
    return res, truths, cal.phase_per_m / g.phase_per_m - 1.0


def scores(res, truths, frames=None):
    m = res.movie
    err2, n, kept, lit = 0.0, 0, 0, 0
    idx = range(len(truths)) if frames is None else frames
    for i in idx:
        t = truths[i]
        v = m.fields["valid"][i].astype(bool)
        e = (m.thickness[i] - t.thickness)[v]
        err2 += float(np.sum(e.astype(np.float64) ** 2))
        n += e.size
        kept += int((v & ~t.shadow).sum())
        lit += int((~t.shadow).sum())
    return np.sqrt(err2 / max(n, 1)), kept / max(lit, 1)


def release_series(g, n_move=10, n_rest=3, n_before=2):
    x, y = _axes(g)
    hs = [np.zeros((N, N))] * n_before
    hs += [synth.spreading_release(x, y, tau) for tau in np.linspace(0.0, 1.0, n_move)]
    hs += [synth.spreading_release(x, y, 1.0)] * n_rest
    return hs


def test_paper_like_release_accuracy():
    g = synth.FringeGeometry()
    hs = release_series(g)
    res, truths, plate_err = run_case(hs, g)
    rms, kept = scores(res, truths)
    print(f"paper-like: rms {rms * 1e3:.4f} mm, plate {plate_err * 100:+.3f} %, kept {kept:.3f}")
    assert abs(plate_err) < 0.005
    assert rms <= 0.03e-3
    assert kept >= 0.95
    rep = res.report
    assert rep["release_frame"] == 2
    assert res.movie.time[2] == 0.0 and res.movie.time[0] == pytest.approx(-0.2)
    # origin: the cap's centre is at column 80, row 128
    assert abs(rep["origin_px"][0] - 80) < 4 and abs(rep["origin_px"][1] - 128) < 4
    # plane coordinates: x = 0 at the release point
    assert abs(res.movie.x[80]) < 4 * g.pixel_size_m
    # the deposit's volume is conserved by the renderer; the measurement must find it
    dep = np.nan_to_num(res.movie.thickness[-1])
    vol = dep.sum() * g.pixel_size_m**2
    assert vol == pytest.approx(30e-6, rel=0.03)
    # the thick cap appearing in one frame needs the spatial fallback, and it is reported
    assert any(f["frame"] == 2 for f in rep["temporal_fallback_frames"])


def test_period_near_sampling_limit():
    # 2.6 px: the band-pass radius is cut to 0.5 - 1/2.6 = 0.115 cycles/px by the Nyquist frequency
    # and the grid's 3rd harmonic aliases to 0.15 cycles/px, 0.23 from the carrier
    g = synth.FringeGeometry(period_px=2.6, pixel_size_m=0.8e-3, projector_angle_rad=float(np.arctan(0.24)))
    cam = synth.CameraModel(blur_px=0.4)
    x, y = _axes(g)
    hs = [np.zeros((N, N))] + [synth.spreading_release(x, y, t) for t in (0.6, 0.8, 1.0)]
    res, truths, plate_err = run_case(hs, g, cam)
    rms, kept = scores(res, truths)
    print(f"period 2.6 px: rms {rms * 1e3:.4f} mm, plate {plate_err * 100:+.3f} %, kept {kept:.3f}")
    assert res.report["carrier"]["period_px"] == pytest.approx(2.6, rel=2e-3)
    assert abs(plate_err) < 0.005
    assert rms <= 0.03e-3
    assert kept >= 0.95


def test_strong_illumination_gradient():
    g = synth.FringeGeometry()
    # the left of the image gets a third of the light of the right, plus a vignetting fall-off
    # (exposure set below saturation, as in a lab)
    cam = synth.CameraModel(illumination_gradient=0.7, vignetting=0.4, brightness=0.55)
    x, y = _axes(g)
    hs = [np.zeros((N, N))] + [synth.spreading_release(x, y, t) for t in (0.6, 0.8, 1.0)]
    res, truths, plate_err = run_case(hs, g, cam)
    lo, hi = truths[0].image[:, :20].mean(), truths[0].image[:, -20:].mean()
    assert hi > 2.5 * lo
    rms, kept = scores(res, truths)
    print(f"illumination: rms {rms * 1e3:.4f} mm, plate {plate_err * 100:+.3f} %, kept {kept:.3f}")
    assert abs(plate_err) < 0.005 and rms <= 0.03e-3 and kept >= 0.95


def test_heavy_noise_degrades_gracefully():
    g = synth.FringeGeometry()
    cam = synth.CameraModel(read_noise=0.04, shot_noise=0.03)
    x, y = _axes(g)
    hs = [np.zeros((N, N))] + [synth.spreading_release(x, y, t) for t in (0.6, 0.8, 1.0)]
    res, truths, plate_err = run_case(hs, g, cam)
    rms, kept = scores(res, truths)
    print(f"heavy noise: rms {rms * 1e3:.4f} mm, plate {plate_err * 100:+.3f} %, kept {kept:.3f}")
    # ~6x the sensor noise: still far inside the paper's +-0.3 mm, nothing unwrapped wrongly
    assert rms <= 0.05e-3 and abs(plate_err) < 0.01 and kept >= 0.9
    assert np.nanmax(np.abs(res.movie.thickness - np.stack([t.thickness for t in truths]))) < 1e-3


def test_shadows_are_masked_and_outlined():
    # steep projector and a true spherical cap (edge slope ~1.2): shadow behind it
    g = synth.FringeGeometry(projector_angle_rad=float(np.arctan(1.0)))
    x, y = _axes(g)
    cap = synth.cap_profile(x, y, 0.021, 0.037)
    hs = [np.zeros((N, N)), cap, cap]
    res, truths, _ = run_case(hs, g)
    sh = truths[1].shadow
    assert sh.sum() > 100
    v = res.movie.fields["valid"][1].astype(bool)
    assert not np.any(v & sh), "a shadowed pixel was trusted"
    assert np.all(np.isnan(res.movie.thickness[1][sh]))
    # trusted pixels are right even next to the shadow
    rms, kept = scores(res, truths, frames=[1, 2])
    print(f"shadows: rms {rms * 1e3:.4f} mm, kept {kept:.3f}")
    assert rms <= 0.03e-3
    # the outline covers the mass inside the shadow (estimated from intensity)
    out = res.movie.fields["outline"][1].astype(bool)
    mass_in_shadow = sh & (truths[1].thickness > 0.5e-3)
    assert out[mass_in_shadow].mean() > 0.9
    mass = truths[1].thickness > 0.5e-3
    jac = (out & mass).sum() / (out | mass).sum()
    print(f"shadows: {sh.sum()} px in shadow, outline covers {out[mass_in_shadow].mean():.3f} of the mass in "
          f"shadow, outline/mass Jaccard {jac:.3f}")
    assert jac > 0.8


def test_fast_motion_falls_back_to_spatial():
    g = synth.FringeGeometry()
    x, y = _axes(g)
    # a mound (9 mm, 5 rad) that jumps 40 mm downslope between two frames: steps beyond pi
    hs = [np.zeros((N, N)), synth.spreading_release(x, y, 0.5), synth.spreading_release(x - 0.04, y, 0.5)]
    res, truths, _ = run_case(hs, g)
    rep = res.report["temporal_fallback_frames"]
    print(rep)
    assert any(f["frame"] == 2 and f["n_fallback_px"] > 0 for f in rep)
    # the region reported is where the mound moved
    x0, y0, x1, y1 = next(f for f in rep if f["frame"] == 2)["region_px"]
    rows, cols = np.nonzero(np.abs(hs[2] - hs[1]) > 1e-3)
    assert x0 <= np.median(cols) <= x1 and y0 <= np.median(rows) <= y1
    rms, kept = scores(res, truths)
    print(f"fast motion: rms {rms * 1e3:.4f} mm, kept {kept:.3f}")
    assert rms <= 0.03e-3 and kept >= 0.95


def test_frame_without_mass():
    g = synth.FringeGeometry()
    hs = [np.zeros((N, N))] * 3
    res, truths, _ = run_case(hs, g)
    h = res.movie.thickness
    v = res.movie.fields["valid"].astype(bool)
    assert v.mean() > 0.99
    print(f"no mass: rms {np.sqrt(np.nanmean(h[v] ** 2)) * 1e3:.4f} mm, kept {v.mean():.3f}")
    assert np.sqrt(np.nanmean(h[v] ** 2)) < 0.01e-3
    assert res.movie.fields["outline"].sum() == 0
    assert any(n.startswith("no release detected (no change of 0.5 mm over 50 px): t = 0 at the first frame")
               for n in res.report["notes"])


def test_16_bit_input():
    g = synth.FringeGeometry()
    cam = synth.CameraModel(bits=16)
    x, y = _axes(g)
    hs = [np.zeros((N, N)), synth.spreading_release(x, y, 0.8), synth.spreading_release(x, y, 1.0)]
    res, truths, plate_err = run_case(hs, g, cam)
    assert truths[1].image.dtype == np.uint16 and truths[1].image.max() > 255
    rms, kept = scores(res, truths)
    print(f"16 bit: rms {rms * 1e3:.4f} mm, plate {plate_err * 100:+.3f} %, kept {kept:.3f}")
    assert abs(plate_err) < 0.005 and rms <= 0.03e-3 and kept >= 0.95


def test_downslope_and_decimate_change_only_the_grid(tmp_path):
    g = synth.FringeGeometry()
    x, y = _axes(g)
    hs = [synth.spreading_release(x, y, 1.0)]
    ref = synth.render(None, g, shape=(N, N), seed=3)
    fr = synth.render(hs[0], g, seed=3, frame_seed=5)
    from moire.calibrate import PlateCalibration
    from moire.fringe import detect_carrier

    car = detect_carrier(ref.image)
    cal = PlateCalibration(phase_per_m=g.phase_per_m, phase_per_m_std=0.0, curvature_per_m=0.0, plates=(), carrier=car)
    base = ProcessOptions(pixel_size_m=g.pixel_size_m, fps=1.0, origin_px=(80.0, 128.0), release_frame=0)
    a = process([fr.image], ref.image, cal, base, progress=False).movie
    b = process([fr.image], ref.image, cal, replace(base, downslope="-x"), progress=False).movie
    c = process([fr.image], ref.image, cal, replace(base, decimate=4), progress=False).movie
    np.testing.assert_allclose(b.thickness[0], a.thickness[0][::-1, ::-1], equal_nan=True)
    np.testing.assert_allclose(b.x, -a.x[::-1])
    assert c.thickness.shape == (1, N // 4, N // 4)
    assert c.x[1] - c.x[0] == pytest.approx(4 * g.pixel_size_m)
    # decimated samples agree with the full grid at the same points (sample (j, i) at pixel 4j+1.5)
    full = a.thickness[0]
    sub = 0.5 * (full[1::4, 1::4] + full[2::4, 2::4])
    ok = np.isfinite(sub) & np.isfinite(c.thickness[0])
    assert np.abs(sub[ok] - c.thickness[0][ok]).max() < 0.05e-3
    # written to a file: same numbers
    p = tmp_path / "m.h5"
    r = process([fr.image], ref.image, cal, base, output=p, progress=False)
    from moire.movie import read_movie

    m = read_movie(r.path)
    np.testing.assert_allclose(m.thickness, a.thickness, equal_nan=True)
    assert set(m.fields) >= {"valid", "outline"}


def test_memory_does_not_grow_with_movie_length(tmp_path):
    import tracemalloc

    g = synth.FringeGeometry()
    n = 128
    ref = synth.render(None, g, shape=(n, n), seed=3)
    x = (np.arange(n) - 40) * g.pixel_size_m
    y = (np.arange(n) - n / 2) * g.pixel_size_m
    h = synth.spreading_release(x, y, 1.0, volume_m3=4e-6, end_semi_axes_m=(0.04, 0.03), start_radius_m=0.02)
    frame = synth.render(h, g, seed=3, frame_seed=8).image
    from moire.calibrate import PlateCalibration
    from moire.fringe import detect_carrier

    cal = PlateCalibration(phase_per_m=g.phase_per_m, phase_per_m_std=0.0, curvature_per_m=0.0, plates=(),
                           carrier=detect_carrier(ref.image))
    opts = ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0)
    peaks = []
    for count in (5, 40):
        gen = (frame.copy() for _ in range(count))  # a stream: frames exist one at a time
        tracemalloc.start()
        process(gen, ref.image, cal, opts, output=tmp_path / f"m{count}.h5", progress=False)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    assert peaks[1] < 1.5 * peaks[0] + 1e6


def test_crossed_axes_non_uniform_grid_and_two_plates():
    """Crossed optical axes: the grid's frequency drifts across the field (+-15 %) and the
    phase-to-height relation is not linear (L = 0.4 m). Two plates on the left of the field
    calibrate the mound measured on the right."""
    g = synth.FringeGeometry(chirp=0.3)
    k, L = g.phase_per_m, 0.4
    model = lambda h: k * h / (1 - h / L)  # noqa: E731
    ref = synth.render(None, g, shape=(N, N), seed=3)
    plates = []
    for i, th in enumerate((0.005, 0.015)):
        pl = synth.render(synth.plate_profile((N, N), (15, 60, 100, 200), th), g, seed=3, frame_seed=60 + i,
                          phase_of_height=model)
        plates.append((pl.image, th))
    cal = calibrate_plate(ref.image, plates)
    x = (np.arange(N) - 125) * g.pixel_size_m  # the mound (centre near column 165) stays inside the frame
    y = (np.arange(N) - N / 2) * g.pixel_size_m
    h = synth.spreading_release(x, y, 0.6, volume_m3=15e-6, end_semi_axes_m=(0.05, 0.045), start_radius_m=0.03)
    fr = synth.render(h, g, seed=3, frame_seed=70, phase_of_height=model)
    opts = ProcessOptions(pixel_size_m=g.pixel_size_m, fps=1.0, release_frame=0)
    m = process([fr.image], ref.image, cal, opts, progress=False).movie
    v = m.fields["valid"][0].astype(bool)
    rms = np.sqrt(np.mean((m.thickness[0] - fr.thickness)[v] ** 2))
    # the paper's way: one plate, linear factor, uniform grid assumed
    one = calibrate_plate(ref.image, plates[:1])
    lin = replace(one, phase_per_m=one.plates[0].phase_rad / 0.005, frequency_normalised=False)
    m2 = process([fr.image], ref.image, lin, opts, progress=False).movie
    v2 = m2.fields["valid"][0].astype(bool)
    rms_lin = np.sqrt(np.mean((m2.thickness[0] - fr.thickness)[v2] ** 2))
    print(f"crossed axes: h max {h.max() * 1e3:.1f} mm, rms {rms * 1e3:.4f} mm (2 plates, normalised), "
          f"{rms_lin * 1e3:.4f} mm (1 plate, linear), kept {v.mean():.3f}")
    assert rms <= 0.03e-3
    assert rms_lin > 3 * rms


def test_release_is_the_first_frame_that_moves_not_noise_on_a_resting_cap():
    # A thick cap rests for four frames (each with its own sensor noise), then spreads: the
    # steep flanks flicker between trusted and untrusted and the intensity outline flickers at
    # its edge, neither of which is a release.
    g = synth.FringeGeometry()
    x, y = _axes(g)
    cap = synth.spreading_release(x, y, 0.0)
    hs = [cap] * 4 + [synth.spreading_release(x, y, tau) for tau in (0.15, 0.3)]
    res, _, _ = run_case(hs, g)
    assert res.report["release_frame"] == 4


def test_a_mass_entering_through_the_frame_edge_is_not_trusted_where_the_fft_joint_spoils_it():
    # the FFT joins the left and right borders: while the mass enters through the left edge
    # (first only in the outermost period, then cut there at full height) the step across that
    # joint rings into both borders' bands. Without the seam's outer-band and unseen-side tests the
    # outermost period kept errors of 0.5 mm (thin front at the edge) and 0.4 mm (far side)
    g = synth.FringeGeometry()
    x = np.arange(N) * g.pixel_size_m
    y = (np.arange(N) - N / 2) * g.pixel_size_m
    kw = dict(volume_m3=20e-6, start_radius_m=0.03, end_semi_axes_m=(0.07, 0.045), travel_m=0.03)
    hs = [np.zeros((N, N))] * 2 + [synth.spreading_release(x + 0.035 - 0.1 * tau, y, tau, **kw)
                                   for tau in np.linspace(0.0, 1.0, 10)]
    res, truths, _ = run_case(hs, g)
    rms, kept = scores(res, truths)
    assert rms <= 0.03e-3 and kept >= 0.9
    band = int(np.ceil(g.period_px))
    worst = 0.0
    for i, t in enumerate(truths):
        v = res.movie.fields["valid"][i].astype(bool)
        e = np.abs(res.movie.thickness[i] - t.thickness)
        for cols in (slice(0, band), slice(N - band, N)):
            if v[:, cols].any():
                worst = max(worst, float(e[:, cols][v[:, cols]].max()))
    print(f"entering mass: rms {rms * 1e3:.4f} mm, kept {kept:.3f}, worst in the border periods {worst * 1e3:.3f} mm")
    assert worst < 0.15e-3


def test_the_first_column_on_the_ffts_joint_is_not_trusted_where_its_modulation_vanishes():
    # 12 px fringes at 10 deg on 384 x 256 px: 31.3 periods across, so the grid jumps at the
    # joint between the last and the first column, and the first coarse column (on pixel 0) read
    # up to 0.33 rad (0.64 mm) on a bare plane, trusted
    shape = (256, 384)
    g = synth.FringeGeometry(period_px=12.0, direction_rad=np.radians(10.0), pixel_size_m=0.8e-3,
                             projector_angle_rad=float(np.arctan(0.7)))
    ref = synth.render(None, g, shape=shape, seed=11)
    plate = synth.render(synth.plate_profile(shape, (216, 30, 300, 114), 0.01), g, seed=11, frame_seed=88)
    cal = calibrate_plate(ref.image, [(plate.image, 0.01)])
    frames = [synth.render(np.zeros(shape), g, seed=11, frame_seed=100 + k).image for k in range(2)]
    res = process(frames, ref.image, cal, ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0), progress=False)
    h, v = res.movie.thickness, res.movie.fields["valid"].astype(bool)
    worst = float(np.abs(h[:, :, :8][v[:, :, :8]]).max())
    print(f"bare plane, first 8 columns: worst trusted {worst * 1e3:.3f} mm, kept {v.mean():.3f}")
    assert worst < 0.1e-3 and v.mean() > 0.97


def test_deposit_notes_say_when_the_mass_is_unmeasured_or_at_the_border():
    # QA: an 8 mm cap's steep flanks untrusted (deposit length 37 of 73 mm) and a mass leaving the
    # field (27 % short), both silent. The notes come from the last frame's outline and valid samples
    from moire.pipeline import ProcessOptions, _deposit_notes

    opts = ProcessOptions(pixel_size_m=1e-3)
    outline = np.zeros((100, 100), bool)
    outline[30:70, 20:60] = True  # 1600 samples, inside the field
    valid = outline.copy()
    h = np.full(outline.shape, 2e-3)  # 2 mm where measured: the outline holds measured mass
    assert _deposit_notes(valid, outline, h, opts) == []
    valid[30:70, 20:32] = False  # 30 % of the outline unmeasured
    (note,) = _deposit_notes(valid, outline, h, opts)
    assert note.startswith("30 % of the last frame's mass outline is not measured")
    valid[30:70, 20:32] = True
    valid[30:70, 20:26] = False  # 15 %: below the 20 % that is noted
    assert _deposit_notes(valid, outline, h, opts) == []
    outline[30:70, 60:] = True  # reaches the downslope border
    notes = _deposit_notes(outline.copy(), outline, h, opts)
    assert len(notes) == 1 and "reaches the image border" in notes[0]
    # a mass smaller than the release's pixel count is not judged
    small = np.zeros((100, 100), bool)
    small[0:5, 0:5] = True
    assert _deposit_notes(small & False, small, h, opts) == []


@pytest.mark.parametrize("flag", ["--max-frequency-shift=0", "--max-frequency-shift=0.6", "--release-threshold-mm=-1",
                                  "--release-threshold-mm=nan"])
def test_measurement_thresholds_out_of_range_are_refused(flag):
    from moire.movie import InputError

    name, value = flag[2:].split("=")
    kw = {"max_frequency_shift": float(value)} if name == "max-frequency-shift" else {
        "release_threshold_m": float(value) * 1e-3}
    with pytest.raises(InputError, match=name):
        ProcessOptions(pixel_size_m=1e-3, **kw).check()


def test_a_reference_shifted_against_the_movie_is_noted():
    # QA: a reference taken 0.3 px (0.03 of a fringe) off the movie offset the whole plane by
    # 2 pi 0.03 / k = +0.34 mm, every sample trusted, no note; a camera jolted by as much at the
    # release read -0.34 mm from there on (the deposit's volume negative). The bare plane's median
    # around the mass now gives a note naming its level and the first frame; a registered
    # reference gives none.
    from scipy import ndimage

    g = synth.FringeGeometry()
    x, y = _axes(g)
    hs = [np.zeros((N, N))] * 2 + [synth.spreading_release(x, y, tau) for tau in (0.3, 0.6)]
    ref, cal, truths = recording(hs, g)
    frames = [t.image for t in truths]
    opts = ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0)
    shift_px = 0.3
    offset_mm = 2 * np.pi * shift_px / g.period_px / g.phase_per_m * 1e3

    def moved(img):
        return ndimage.shift(img.astype(np.float32), (0.0, shift_px), order=3, mode="nearest")

    cases = [(ref.image, frames, None, None), (moved(ref.image), frames, offset_mm, 0),
             (ref.image, frames[:2] + [moved(f) for f in frames[2:]], -offset_mm, 2)]
    for reference, movie, offset, first in cases:
        notes = process(movie, reference, cal, opts, progress=False).report["notes"]
        level = [n for n in notes if n.startswith("the bare plane around the mass reads")]
        assert not any(n.startswith("the first frame reads") for n in notes)
        if offset is None:
            assert level == [], level
            continue
        assert len(level) == 1 and "not registered" in level[0], notes
        lo, hi = (float(v) for v in level[0].split("reads ")[1].split(" mm")[0].split(" to "))
        assert lo == pytest.approx(offset, rel=0.15) and hi == pytest.approx(offset, rel=0.15)
        n_off = len(movie) - first
        assert f"in {n_off} of the {len(movie)} frames where it is in view (median; first frame {first})" in level[0]
    # a layer over the whole view (no bare plane to read): the first frame's median names it
    layer = [t.image for t in synth.render_movie([np.full((N, N), 1e-3)] * 2, g, seed=3)]
    notes = process(layer, ref.image, cal, opts, progress=False).report["notes"]
    first = [n for n in notes if n.startswith("the first frame reads")]
    assert len(first) == 1 and "a layer on the plane" in first[0], notes
    assert float(first[0].split("reads ")[1].split(" mm")[0]) == pytest.approx(1.0, rel=0.05)


def test_release_is_found_when_the_first_frame_could_not_measure_the_resting_mass():
    # QA: at 4-5 px the harmonic estimate left the whole resting cap untrusted in the first frame,
    # so no pixel of the mass could show a change against it and t = 0 fell to the intensity
    # outline (one frame early or late with the noise). Each pixel's baseline is now its first
    # trusted value. Here frame 0 loses a gentle mound (a defect mask), frames 1-3 rest, frame 4
    # moves it 6 px (less than the fringe period the outline test waits for).
    g = synth.FringeGeometry()
    yy, xx = np.mgrid[0:N, 0:N]

    def mound(cx):
        return 3e-3 * np.exp(-((xx - cx) ** 2 + (yy - 128) ** 2) / (2 * 15.0 ** 2))

    hs = [mound(100.0)] * 4 + [mound(100.0 + 6 * k) for k in range(1, 4)]
    ref, cal, truths = recording(hs, g)
    frames = [t.image for t in truths]
    lost = hs[0] > 2e-4
    seen = []

    def first_frame_loses_the_mass(frame):
        seen.append(1)
        return lost if len(seen) == 1 else None

    opts = ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0)
    plain = process(frames, ref.image, cal, opts, progress=False)
    assert plain.report["release_frame"] == 4
    res = process(frames, ref.image, cal, opts, progress=False, defects=first_frame_loses_the_mass)
    assert np.isnan(res.movie.thickness[0][lost]).mean() > 0.9
    assert res.report["release_frame"] == 4


def test_a_burned_in_timestamp_moves_neither_the_origin_nor_the_notes():
    # QA: a camera's timestamp box in a corner (its pixels differ from the reference's) was taken
    # into the first frame's outline: origin 17-41 px off, "the mass reaches the image border"
    import cv2

    g = synth.FringeGeometry()
    x, y = _axes(g)
    hs = [np.zeros((N, N))] * 2 + [synth.spreading_release(x, y, tau) for tau in (0.0, 0.3, 0.6)]
    ref, cal, truths = recording(hs, g)
    frames = [t.image for t in truths]
    stamped = []
    for i, f in enumerate(frames):
        f = f.copy()
        cv2.rectangle(f, (2, 2), (110, 16), 0, -1)
        cv2.putText(f, f"12:00:0{i}.{3 * i:03d}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, 255, 1)
        stamped.append(f)
    opts = ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0)
    plain = process(frames, ref.image, cal, opts, progress=False).report
    res = process(stamped, ref.image, cal, opts, progress=False).report
    assert np.hypot(*np.subtract(res["origin_px"], plain["origin_px"])) < 1.0, (res["origin_px"], plain["origin_px"])
    assert not any("border" in n for n in res["notes"]), res["notes"]
    assert res["release_frame"] == plain["release_frame"]
