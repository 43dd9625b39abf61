"""The "reaches the image border" note for a mass that leaves the field through the unmeasured
border band (QA qa10 F4).

A 4 mm mound ((1 - r^2)^2, 25 px radius) of grains as bright as the plane is released at frame 2
and moves 14 px per frame downslope, out through the right border of the 256 px field. The FFT's
border band (where the joint with the opposite border spoils the phase) is untrusted once the
mass nears the border, and nothing outlines the mass in the intensity: the measured mass ended at
the band, the outline with it, and the notes said nothing while the deposit figures were lower
bounds (QA: volume 0.50 for 1.28 cm^3 in view). A measured mass that borders on untrusted samples
connected to the image border within the band now gets the note.
"""

from __future__ import annotations

import numpy as np
import pytest

from moire import synth
from moire.calibrate import PlateCalibration
from moire.fringe import detect_carrier
from moire.pipeline import ProcessOptions, _deposit_notes, process

N = 256


def leaving_mound(n_frames, h0=4e-3, r=25.0, x0=120.0, speed=14.0, n_before=2):
    yy, xx = np.mgrid[0:N, 0:N].astype(float)
    hs = [np.zeros((N, N))] * n_before
    for k in range(n_frames - n_before):
        r2 = ((xx - x0 - speed * k) ** 2 + (yy - N / 2) ** 2) / r ** 2
        hs.append(h0 * np.clip(1.0 - r2, 0.0, None) ** 2)
    return hs


def border_notes(report):
    return [n for n in report["notes"] if n.startswith("the mass reaches the image border")]


@pytest.fixture(scope="module")
def movie():
    g = synth.FringeGeometry()
    cam = synth.CameraModel(grain_reflectance=1.0)
    hs = leaving_mound(12)
    ref = synth.render(None, g, cam, shape=(N, N), seed=7)
    cal = PlateCalibration(phase_per_m=g.phase_per_m, phase_per_m_std=0.0, curvature_per_m=0.0, plates=(),
                           carrier=detect_carrier(ref.image))
    frames = [f.image for f in synth.render_movie(hs, g, cam, seed=7)]
    return hs, frames, ref.image, cal, ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0)


def test_a_mass_leaving_through_the_unmeasured_border_band_gets_the_border_note(movie):
    hs, frames, ref, cal, opts = movie
    res = process(frames, ref, cal, opts, progress=False)
    last = res.movie.thickness[-1]
    measured = np.nan_to_num(last) > opts.contour_m
    # the premise: the mass reaches the border (columns up to 255) but is measured only up to the band
    assert np.nonzero((hs[-1] > opts.contour_m).any(axis=0))[0].max() == N - 1
    last_col = int(np.nonzero(measured.any(axis=0))[0].max())
    assert N - 3 * 10 <= last_col < N - 2
    assert not res.movie.fields["outline"][-1][:, -2:].any()
    notes = border_notes(res.report)
    assert len(notes) == 1 and "unmeasured band" in notes[0], res.report["notes"]
    # four frames before, the whole mound is inside the field and measured: no note
    early = process(frames[:-4], ref, cal, opts, progress=False)
    assert np.nonzero((hs[-5] > opts.contour_m).any(axis=0))[0].max() < N - 35
    assert border_notes(early.report) == [], early.report["notes"]


def test_the_band_counts_only_where_the_mass_borders_on_it():
    opts = ProcessOptions(pixel_size_m=1e-3)
    h = np.full((100, 100), 2e-3)
    valid = np.ones((100, 100), bool)
    valid[:, 90:] = False  # the band along the right border, 10 px deep, not measured
    outline = np.zeros((100, 100), bool)
    outline[40:60, 60:90] = True  # measured mass up to the band
    (note,) = _deposit_notes(valid, outline, h, opts, border_band_px=30)
    assert note.startswith("the mass reaches the image border in the last frame, or the unmeasured band")
    assert _deposit_notes(valid, outline, h, opts) == []  # without the band: the outline alone
    outline[40:60, 85:90] = False  # 5 px of measured plane between the mass and the band
    assert _deposit_notes(valid, outline, h, opts, border_band_px=30) == []
    outline[40:60, 85:90] = True
    valid[:, 90:] = True
    valid[30:70, 90:95] = False  # an untrusted strip that does not reach the border (a flank, not the band)
    assert _deposit_notes(valid, outline, h, opts, border_band_px=30) == []
