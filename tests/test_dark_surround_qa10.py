"""A field of view wider than the plane: a dark surround in the reference and the frames alike
(QA qa10 F8).

The relative modulation test |A| / |A_ref| passes a band with no fringes at all (it is as dark
in the reference), so its noise was trusted as thickness (QA: -1.17..+0.98 mm in every frame),
the origin was put in it and t = 0 came a frame early; with 5 % of the light the plate's sign
check refused the movie for a "mass of frame 0 thinner than the plane". Samples whose reference
shows under 0.1 of the lit field's fringe amplitude, over regions two periods across, are now
neither measured nor outlined, with a note. And a dark frame (F14) is no evidence of mass.
"""

from __future__ import annotations

import numpy as np
import pytest

from moire import synth
from moire.calibrate import PlateCalibration
from moire.fringe import detect_carrier
from moire.pipeline import ProcessOptions, process

N = 256
DARK_ROWS = 40  # rows 0-39 and 216-255 beyond the plane


def mound_movie(n_before=2, n_after=4, cx=70.0, cy=128.0, h0=6e-3, r0=30.0):
    yy, xx = np.mgrid[0:N, 0:N].astype(float)
    hs = [np.zeros((N, N))] * n_before
    for k in range(n_after):
        r = r0 + 4.0 * k
        r2 = ((xx - cx - 5.0 * k) ** 2 + (yy - cy) ** 2) / r ** 2
        hs.append(h0 * (r0 / r) ** 2 * np.clip(1.0 - r2, 0.0, None) ** 2)
    return hs


def surround(image, level, rng):
    """The image with its top and bottom bands at ``level`` of the light, and 1 % sensor noise."""
    light = np.ones((N, N))
    light[:DARK_ROWS] = light[-DARK_ROWS:] = level
    out = image.astype(float) * light + 2.55 * rng.standard_normal((N, N))
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("level", [0.0, 0.05])
def test_a_dark_surround_is_not_measured_and_does_not_move_the_origin(level):
    g = synth.FringeGeometry()
    cam = synth.CameraModel(read_noise=0.002, shot_noise=0.002, illumination_gradient=0.0, vignetting=0.0)
    rng = np.random.default_rng(11)
    ref = surround(synth.render(None, g, cam, shape=(N, N), seed=4).image, level, rng)
    frames = [surround(f.image, level, rng) for f in synth.render_movie(mound_movie(), g, cam, seed=4)]
    cal = PlateCalibration(phase_per_m=g.phase_per_m, phase_per_m_std=0.0, curvature_per_m=0.0, plates=(),
                           carrier=detect_carrier(ref))
    res = process(frames, ref, cal, ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0), progress=False)
    rep = res.report
    valid = res.movie.fields["valid"].astype(bool)
    band = np.r_[0:DARK_ROWS - 4, N - DARK_ROWS + 4:N]
    print(f"level {level}: release {rep['release_frame']}, origin {rep['origin_px']}, "
          f"trusted in the dark bands {valid[:, band].mean():.3f}")
    assert valid[:, band].mean() < 0.01  # was about half, at -1.2..+1.0 mm of noise
    assert rep["release_frame"] == 2
    assert np.hypot(rep["origin_px"][0] - 70.0, rep["origin_px"][1] - 128.0) < 1.5
    # the plane between the bands is measured, the mound too
    lit = slice(DARK_ROWS + 12, N - DARK_ROWS - 12)
    assert valid[:, lit].mean() > 0.95
    assert any("no fringes in the reference" in n for n in rep["notes"]), rep["notes"]


def test_a_dark_first_frame_is_no_mass_for_the_origin():
    # QA qa10 F14: a black first frame (lights or projector not yet on; sensor noise, mean 3 codes)
    # differs from the reference everywhere: its whole field was the first mass's outline and the
    # origin came out at the image centre (127.5, 127.5), 46 mm off, with no note
    g = synth.FringeGeometry()
    cam = synth.CameraModel()
    rng = np.random.default_rng(12)
    ref = synth.render(None, g, cam, shape=(N, N), seed=4).image
    black = np.clip(np.rint(3.0 + 1.5 * rng.standard_normal((N, N))), 0, 255).astype(np.uint8)
    frames = [black] + [f.image for f in synth.render_movie(mound_movie(), g, cam, seed=4)]
    cal = PlateCalibration(phase_per_m=g.phase_per_m, phase_per_m_std=0.0, curvature_per_m=0.0, plates=(),
                           carrier=detect_carrier(ref))
    res = process(frames, ref, cal, ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0), progress=False)
    rep = res.report
    print(f"dark first frame: release {rep['release_frame']}, origin {rep['origin_px']}")
    assert rep["release_frame"] == 3  # the mound appears in the third frame after the dark one
    assert np.hypot(rep["origin_px"][0] - 70.0, rep["origin_px"][1] - 128.0) < 1.5
    assert not res.movie.fields["valid"][0].any()
    assert any(n.startswith("1 frame(s) show no fringes") and "a stray image): 0;" in n for n in rep["notes"]), \
        rep["notes"]
