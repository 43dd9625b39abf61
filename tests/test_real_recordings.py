"""Recordings from other set-ups, end to end through `moire process` (issue 8).

A synthetic 16-bit TIFF recording rendered with the exact parallel-axes
geometry (L = 800 mm, D = 120 mm, pixel 0.4 mm, horizontal lines of 8 px): a
mound growing to 5 mm, off the optical axis, with a few saturated glints in
the last frames, files named with numeric suffixes (rec_1 ... rec_11, which
sort wrongly as text). Checks: the geometric calibration recovers the heights
within 0.03 mm RMS; the plate's linear factor shows the error
h (h - h_p) / (L - h); glints are masked and the rest stays within that error;
the noise floor of a flat movie falls as more reference frames are averaged;
bad input exits 2 with one line and no output.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import tifffile

from moire.cli import main
from moire.fringe import Carrier
from moire.geometry import GeometryCalibration, linear_factor_error
from moire.movie import read_movie
from moire.synth import CameraModel, FringeGeometry, plate_profile, render

L_M, D_M, PIX_M, PERIOD = 0.8, 0.12, 0.4e-3, 8.0
NY, NX = 160, 160
H_PLATE = 10e-3
NAMES = [1, 2, 3, 10, 11]  # numeric suffixes: lexically 1, 10, 11, 2, 3
CAM = CameraModel(bits=16, read_noise=0.002, shot_noise=0.002, plane_texture=0.01, grain_texture=0.01,
                  grain_reflectance=0.9, illumination_gradient=0.2)
GLINTS = [(60, 98, 3), (72, 112, 4), (50, 84, 3)]  # row, column, radius (px), on the mound


def _truth_geometry():
    # moire.synth puts the projector on the -carrier side: side = -1 in moire.geometry's convention
    cal = GeometryCalibration(L_m=L_M, D_m=D_M, pixel_size_m=PIX_M, axis_x_px=(NX - 1) / 2, axis_y_px=(NY - 1) / 2,
                              side=-1)
    car = Carrier.from_period(PERIOD, math.pi / 2)
    fg = FringeGeometry(period_px=PERIOD, direction_rad=math.pi / 2, pixel_size_m=PIX_M,
                        projector_angle_rad=math.atan(D_M / L_M), phase0_rad=0.4)
    kw = dict(phase_of_height=cal.phase_model(car), lateral_shift=cal.lateral_shift)
    return cal, fg, kw


def _mound(height_m):
    x = (np.arange(NX) - (NX - 1) / 2) * PIX_M
    y = (np.arange(NY) - (NY - 1) / 2) * PIX_M
    X, Y = np.meshgrid(x, y)
    return height_m * np.exp(-((X - 0.1 * NX * PIX_M) ** 2 + (Y + 0.08 * NY * PIX_M) ** 2) / (2 * 0.008**2))


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("real")
    cal, fg, kw = _truth_geometry()
    heights = [0.0, 2e-3, 3.5e-3, 4.5e-3, 5e-3]
    truths, seen = [], []
    (d / "movie").mkdir()
    (d / "clean").mkdir()
    yy, xx = np.mgrid[0:NY, 0:NX]
    glint_px = np.zeros((NY, NX), bool)
    for r, c, rad in GLINTS:
        glint_px |= (yy - r) ** 2 + (xx - c) ** 2 <= rad**2
    for k, (name, H) in enumerate(zip(NAMES, heights)):
        hp = _mound(H)
        fr = render(hp, fg, CAM, seed=3, frame_seed=100 + k, **kw)
        img = fr.image.copy()
        tifffile.imwrite(d / "clean" / f"rec_{name}.tif", img)
        if k >= 3:  # glints in the last two frames
            img[glint_px] = 65535
        tifffile.imwrite(d / "movie" / f"rec_{name}.tif", img)
        truths.append(hp)
        seen.append(fr.thickness)
    ref = render(None, fg, CAM, shape=(NY, NX), seed=3, frame_seed=7, **kw)
    tifffile.imwrite(d / "ref.tif", ref.image)
    plate = render(plate_profile((NY, NX), (30, 30, 130, 130), H_PLATE), fg, CAM, seed=3, frame_seed=8, **kw)
    tifffile.imwrite(d / "plate.tif", plate.image)
    return d, np.stack(truths), np.stack(seen), glint_px


def _run(d, out, *extra, frames="movie", reference=True):
    argv = ["process", "--quiet", str(d / frames), "--pixel-size-mm", "0.4", "--fps", "50", "-o", str(out)]
    if reference:
        argv += ["--reference", str(d / "ref.tif")]
    return main(argv + list(extra))


def _rms(a):
    return float(np.sqrt(np.nanmean(np.square(a))))


INNER = (slice(None), slice(16, -16), slice(16, -16))  # away from the image edges (FFT)


def test_geometric_calibration_recovers_heights(recording, tmp_path):
    d, truth, _, glint_px = recording
    out = tmp_path / "geo.h5"
    assert _run(d, out, "--geometry-mm", "800,120", frames="clean") == 0
    m = read_movie(out)
    assert m.thickness.shape == (5, NY, NX)
    assert m.parameters["calibration"]["kind"] == "geometry"
    assert m.parameters["calibration"]["side"] == -1  # oriented from the data
    v = m.fields["valid"].astype(bool)
    err = np.where(v, m.thickness - truth, np.nan)[INNER]
    assert np.isfinite(err).mean() > 0.95  # nearly everything trusted
    rms = _rms(err)
    assert rms < 0.03e-3, f"{rms * 1e3:.4f} mm"
    # frames in numeric order: the mound grows (rec_10, rec_11 last)
    peak = [np.nanmax(np.where(v[k], m.thickness[k], np.nan)) for k in range(5)]
    assert np.all(np.diff(peak) > 0) and peak[-1] == pytest.approx(5e-3, abs=0.05e-3)
    # on the mound's top too, not only on the flat plane
    top = (truth > 4e-3) & v
    assert abs(float(np.mean((m.thickness - truth)[top]))) < 0.03e-3


def test_linear_plate_factor_shows_the_predicted_error(recording, tmp_path):
    d, truth, seen, _ = recording
    out = tmp_path / "plate.h5"
    assert _run(d, out, "--plate", str(d / "plate.tif"), "--plate-thickness-mm", "10", frames="clean") == 0
    geo = tmp_path / "geo.h5"
    assert _run(d, geo, "--geometry-mm", "800,120", frames="clean") == 0
    m, g = read_movie(out), read_movie(geo)
    # the plate itself is measured right (the formula assumes an exact plate factor; its small
    # measurement error delta adds delta h (L - h_p) / (L - h))
    cal, _, _ = _truth_geometry()
    exact = abs(float(cal.phase_of_height(H_PLATE, Carrier.from_period(PERIOD, math.pi / 2)))) / H_PLATE
    delta = exact / m.parameters["calibration"]["phase_per_m"] - 1.0
    assert abs(delta) < 0.005
    # Both runs share the same measured phase: the plate's heights against the exact ones, taken back
    # to the pixels that saw them (the plate calibration has no lateral correction), differ by eq. (3).
    from scipy import ndimage

    gv = g.fields["valid"].astype(bool)
    v = m.fields["valid"].astype(bool)
    diffs, hs = [], []
    for k in range(1, 5):
        h_pix = cal.seen_by_pixels(np.where(gv[k], g.thickness[k], 0.0))
        ok = v[k] & ndimage.binary_erosion(gv[k], iterations=3)
        ok[:16] = ok[-16:] = False
        ok[:, :16] = ok[:, -16:] = False
        diffs.append((m.thickness[k] - h_pix)[ok])
        hs.append(h_pix[ok])
    dh, h = np.concatenate(diffs), np.concatenate(hs)
    formula = linear_factor_error(h, H_PLATE, L_M)
    pred = formula + delta * h * (L_M - H_PLATE) / (L_M - h)
    for lo, hi in ((0.5e-3, 1.5e-3), (1.5e-3, 2.5e-3), (2.5e-3, 3.5e-3), (3.5e-3, 4.5e-3), (4.5e-3, 5.1e-3)):
        b = (h >= lo) & (h < hi)
        assert b.sum() > 100
        assert float(np.mean(dh[b])) == pytest.approx(float(np.mean(pred[b])), abs=0.002e-3), (lo, hi)
    top = h > 4.5e-3
    assert float(np.mean(formula[top])) < -0.029e-3 and float(np.mean(dh[top])) < -0.02e-3
    assert _rms(dh - pred) < 0.003e-3
    # against the truth, the plate run carries the same error on top of the measurement's own
    err = (m.thickness - seen)[v]
    assert _rms(err - linear_factor_error(seen[v], H_PLATE, L_M)) < 0.03e-3


def test_glints_are_masked_and_the_rest_keeps_its_accuracy(recording, tmp_path):
    d, truth, _, glint_px = recording
    out = tmp_path / "glints.h5"
    assert _run(d, out, "--geometry-mm", "800,120") == 0
    m = read_movie(out)
    v = m.fields["valid"].astype(bool)
    # every glint pixel, and a margin around it, is invalid in the frames that have glints
    from scipy import ndimage

    near = ndimage.binary_dilation(glint_px, iterations=4)
    for k in (3, 4):
        assert not v[k][near].any()
        assert v[k].mean() > 0.85
    assert v[2][near].all()  # frames without glints keep those pixels
    err = np.where(v, m.thickness - truth, np.nan)[INNER]
    assert _rms(err) < 0.03e-3
    # without the masks the glints pollute the heights around them
    raw = tmp_path / "raw.h5"
    assert _run(d, raw, "--geometry-mm", "800,120", "--no-defects") == 0
    r = read_movie(raw)
    rv = r.fields["valid"].astype(bool)
    ring = ndimage.binary_dilation(glint_px, iterations=10) & rv[4]
    assert _rms((r.thickness[4] - truth[4])[ring]) > 3 * 0.03e-3


def test_roi_and_reference_from_the_movie(recording, tmp_path):
    d, truth, _, _ = recording
    out = tmp_path / "roi.h5"
    # an off-centre ROI: the lateral correction must use full-frame coordinates
    assert _run(d, out, "--geometry-mm", "800,120", "--roi", "40,20,150,130", "--reference-frame", "0",
                frames="clean", reference=False) == 0
    m = read_movie(out)
    assert m.thickness.shape == (5, 110, 110)
    v = m.fields["valid"].astype(bool)
    sub = truth[:, 20:130, 40:150]
    err = np.where(v, m.thickness - sub, np.nan)[:, 16:-16, 16:-16]
    assert _rms(err) < 0.03e-3


@pytest.mark.parametrize("direction", [0.0, 0.8 * math.pi])
def test_vertical_and_oblique_lines_end_to_end(tmp_path, direction):
    # 0.8 pi: the detector reports this carrier with the opposite sign; orientation from the data copes
    cal = GeometryCalibration(L_m=L_M, D_m=D_M, pixel_size_m=PIX_M, axis_x_px=(NX - 1) / 2,
                              axis_y_px=(NY - 1) / 2, side=-1)
    car = Carrier(kx=math.cos(direction) / PERIOD, ky=math.sin(direction) / PERIOD, period_px=PERIOD,
                  direction_rad=direction)
    fg = FringeGeometry(period_px=PERIOD, direction_rad=direction, pixel_size_m=PIX_M,
                        projector_angle_rad=math.atan(D_M / L_M), phase0_rad=0.4)
    kw = dict(phase_of_height=cal.phase_model(car), lateral_shift=cal.lateral_shift)
    d = tmp_path / "m"
    d.mkdir()
    truth = np.stack([_mound(0.0), _mound(5e-3)])
    for k, hp in enumerate(truth):
        tifffile.imwrite(d / f"f_{k}.tif", render(hp, fg, CAM, seed=3, frame_seed=100 + k, **kw).image)
    tifffile.imwrite(tmp_path / "ref.tif", render(None, fg, CAM, shape=(NY, NX), seed=3, frame_seed=7, **kw).image)
    out = tmp_path / "o.h5"
    assert main(["process", "--quiet", str(d), "--reference", str(tmp_path / "ref.tif"), "--geometry-mm", "800,120",
                 "--pixel-size-mm", "0.4", "--fps", "50", "-o", str(out)]) == 0
    m = read_movie(out)
    v = m.fields["valid"].astype(bool)
    err = np.where(v, m.thickness - truth, np.nan)[INNER]
    assert np.isfinite(err).mean() > 0.95
    assert _rms(err) < 0.03e-3


def test_noise_floor_falls_with_more_reference_frames(tmp_path):
    _, fg, kw = _truth_geometry()
    n_frames = 12
    d = tmp_path / "flat"
    d.mkdir()
    cam = CameraModel(bits=16, read_noise=0.01, shot_noise=0.0, plane_texture=0.01, illumination_gradient=0.2)
    for k in range(n_frames):
        tifffile.imwrite(d / f"flat_{k}.tif", render(None, fg, cam, shape=(96, 96), seed=3, frame_seed=500 + k,
                                                     **kw).image)
    floors = {}
    for n_ref in (1, 2, 8):
        out = tmp_path / f"flat{n_ref}.h5"
        assert main(["process", "--quiet", str(d), "--reference-frames", f"0:{n_ref}", "--geometry-mm", "800,120",
                     "--pixel-size-mm", "0.4", "--fps", "50", "-o", str(out)]) == 0
        m = read_movie(out)
        v = m.fields["valid"].astype(bool)
        h = np.where(v, m.thickness, np.nan)[8:, 12:-12, 12:-12]  # frames 8.. are in no reference
        floors[n_ref] = _rms(h)
    # each frame's noise adds to the reference's, which falls like 1/sqrt(N): floor ~ sqrt(1 + 1/N)
    assert floors[1] > floors[2] > floors[8]
    pred = math.sqrt((1 + 1 / 8) / (1 + 1))
    assert floors[8] / floors[1] == pytest.approx(pred, rel=0.15)
    assert floors[1] < 0.03e-3


def test_bad_input_exits_2(recording, tmp_path, bad_input):
    d, _, _, _ = recording
    out = tmp_path / "bad.h5"
    base = ["process", "--quiet", str(d / "clean"), "--pixel-size-mm", "0.4", "--fps", "50", "-o", str(out)]
    ref = ["--reference", str(d / "ref.tif")]
    assert "D" in bad_input(base + ref + ["--geometry-mm", "800,0"], out)
    bad_input(base + ref + ["--geometry-mm", "800,-120"], out)
    bad_input(base + ref + ["--geometry-mm", "800"], out)
    bad_input(base + ref + ["--geometry-mm", "eight,120"], out)
    # L and D given in metres instead of mm: refused before any frame is read (the field is 110 L
    # across), no longer only once the measured heights exceed L
    assert "in millimetres" in bad_input(base + ref + ["--geometry-mm", "0.8,0.12"], out)
    assert "outside" in bad_input(base + ref + ["--geometry-mm", "800,120", "--roi", "0,0,161,100"], out)
    bad_input(base + ref + ["--geometry-mm", "800,120", "--roi", "50,50,40,60"], out)
    assert "beyond" in bad_input(base + ["--reference-frame", "5", "--geometry-mm", "800,120"], out)
    assert "beyond" in bad_input(base + ["--reference-frames", "2:9", "--geometry-mm", "800,120"], out)
