"""t = 0 and the origin of a fresh mass that is wholly untrusted in its first frames (QA qa10 F1).

A steep mound (8 or 6 mm, (1 - r^2)^2 profile, 30 px radius) of grains as bright as the plane
appears at frame 2 of a movie that shows the bare plane in frames 0-1, then spreads and moves
5 px per frame downslope. At a projection angle of tan 0.9 (0.8 for 6 mm) its flanks shift the
fringe frequency beyond the trusted band, the enclosed mass cannot be unwrapped, and nothing in
the intensity outlines it: frames 2 (and 3) are all NaN over the mound. The release and the
origin used to move to the first frame that measured it (release 3 for 2, origin 74.0 px for
70; the 8 mm mound: origin 86.5 px, the centre of a 64 px intensity patch on its lee side). A
region of bare plane newly untrusted against the earlier frames now counts as the change and as
the footprint, with a note. And a recording that starts after the release (F10) is noted.
"""

from __future__ import annotations

import numpy as np
import pytest

from moire import synth
from moire.calibrate import PlateCalibration
from moire.fringe import detect_carrier
from moire.pipeline import ProcessOptions, process

N = 256
CX, CY = 70.0, 128.0  # the mound's centre in its first frame (px)


def mound_movie(h0, n_before=2, n_after=5, r0=30.0, grow=4.0, speed=5.0):
    """Frames of the bare plane, then a volume-conserving mound spreading and moving downslope (m)."""
    yy, xx = np.mgrid[0:N, 0:N].astype(float)
    hs = [np.zeros((N, N))] * n_before
    for k in range(n_after):
        r = r0 + grow * k
        r2 = ((xx - CX - speed * k) ** 2 + (yy - CY) ** 2) / r ** 2
        hs.append(h0 * (r0 / r) ** 2 * np.clip(1.0 - r2, 0.0, None) ** 2)
    return hs


def measure(hs, tan_projection, grain_reflectance, *, seed=5, defects=None, frames=None):
    g = synth.FringeGeometry(projector_angle_rad=float(np.arctan(tan_projection)))
    cam = synth.CameraModel(grain_reflectance=grain_reflectance)
    ref = synth.render(None, g, cam, shape=(N, N), seed=seed)
    # the geometry's factor (the calibration is not the subject here)
    cal = PlateCalibration(phase_per_m=g.phase_per_m, phase_per_m_std=0.0, curvature_per_m=0.0, plates=(),
                           carrier=detect_carrier(ref.image))
    if frames is None:
        frames = [f.image for f in synth.render_movie(hs, g, cam, seed=seed)]
    opts = ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0)
    return process(frames, ref.image, cal, opts, progress=False, defects=defects)


def notes_on_lost(report):
    return [n for n in report["notes"] if "untrusted samples" in n]


@pytest.mark.parametrize("h0, tan_projection", [(6e-3, 0.9), (6e-3, 0.8), (8e-3, 0.9)])
def test_a_fresh_mass_of_the_planes_colour_untrusted_in_its_first_frame_sets_t0_and_the_origin(h0, tan_projection):
    res = measure(mound_movie(h0), tan_projection, grain_reflectance=1.0)
    rep = res.report
    valid = res.movie.fields["valid"].astype(bool)
    mound = mound_movie(h0)[2] > 0
    # the premise: the release frame measures nothing of the mound
    assert valid[2][mound].mean() < 0.01
    print(f"h0 {h0 * 1e3:g} mm, tan {tan_projection}: release {rep['release_frame']}, origin {rep['origin_px']}")
    assert rep["release_frame"] == 2  # was 3 (6 mm)
    assert np.hypot(rep["origin_px"][0] - CX, rep["origin_px"][1] - CY) < 1.5  # was 74.0-74.1 / 86.5 px
    assert res.movie.time[2] == 0.0
    lost = notes_on_lost(rep)
    assert any(n.startswith("the origin rests wholly on untrusted samples") and "frame 2" in n for n in lost), lost
    if h0 == 6e-3:  # the 8 mm mound's lee side shows a 64 px intensity patch: the release rests on that too
        assert any(n.startswith("t = 0 (frame 2) rests on untrusted samples only") for n in lost), lost
        assert any("frame 3 is the first to measure one" in n for n in lost), lost


def test_a_darker_mass_keeps_its_outline_and_gets_no_note():
    # grains at 0.7 of the plane's reflectance: the intensity outline shows the mound (release 2,
    # origin 70.2 px, before and after), and nothing rests on untrusted samples alone
    res = measure(mound_movie(8e-3), 0.9, grain_reflectance=0.7)
    rep = res.report
    assert rep["release_frame"] == 2
    assert np.hypot(rep["origin_px"][0] - CX, rep["origin_px"][1] - CY) < 1.5
    assert notes_on_lost(rep) == []
    assert not any(n.startswith("the first frame already shows a mass") for n in rep["notes"])


def test_a_speck_appearing_on_the_bare_plane_is_no_release():
    # a 3 x 3 px black speck (dust on the sensor, dead pixels) from frame 2 on, masked by the defect
    # detector with about a fringe period around it: samples of the bare plane turn untrusted, but
    # that is no mass (counted, it would be: its core is 4 x 4 coarse samples)
    from moire.defects import DefectDetector, DefectParams

    hs = [np.zeros((N, N))] * 6
    g = synth.FringeGeometry()
    frames = [f.image.copy() for f in synth.render_movie(hs, g, synth.CameraModel(), seed=5)]
    for f in frames[2:]:
        f[120:123, 140:143] = 0
    ref = synth.render(None, g, synth.CameraModel(), shape=(N, N), seed=5)
    det = DefectDetector.from_reference(ref.image, 255.0, g.period_px, DefectParams())
    res = measure(hs, 0.7, 1.0, frames=frames, defects=det)
    valid = res.movie.fields["valid"].astype(bool)
    assert not valid[3][121, 141] and valid[1][121, 141]  # the premise: the speck is masked
    assert res.report["release_frame"] == 0
    assert any(n.startswith("no release detected") for n in res.report["notes"]), res.report["notes"]
    assert notes_on_lost(res.report) == []


def test_a_recording_that_starts_after_the_release_is_noted():
    # QA qa10 F10: frames 3-11 of a movie (the mass flowing from the first one) got t = 0 at frame 1 and
    # the origin at the first frame's mass, with no note. Now a note says that the times may be early
    # and the origin not the release point; a mass resting in the first frames, or a bare start, gets none
    g = synth.FringeGeometry()
    x = (np.arange(N) - 80) * g.pixel_size_m
    y = (np.arange(N) - N / 2) * g.pixel_size_m
    flowing = [synth.spreading_release(x, y, tau) for tau in (0.2, 0.35, 0.5, 0.65)]
    resting = [synth.spreading_release(x, y, 0.0)] * 3 + [synth.spreading_release(x, y, 0.15)]
    late = [n for n in notes_of(flowing, release=1) if n.startswith("the first frame already shows a mass")]
    assert len(late) == 1 and "--release-frame and --origin-px" in late[0]
    assert not any(n.startswith("the first frame already shows a mass") for n in notes_of(resting, release=3))


def notes_of(hs, release):
    res = measure(hs, 0.7, 0.8)
    assert res.report["release_frame"] == release
    return res.report["notes"]


def box_movie(wall_px=3.0, n_rest=2, n_move=3):
    """A 5 mm box release, x 20-80 px (the gate at 80), y 68-188 px, resting, then spreading downslope."""
    yy, xx = np.mgrid[0:N, 0:N].astype(float)

    def sm(z, w):
        return 0.5 * (1.0 + np.tanh(z / w))

    across = sm(yy - 68.0, wall_px) * sm(188.0 - yy, wall_px)
    hs = [5e-3 * sm(xx - 20.0, wall_px) * sm(80.0 - xx, wall_px) * across] * n_rest
    for k in range(1, n_move + 1):
        length = 60.0 + 12.0 * k
        hs.append(5e-3 * 60.0 / length * sm(xx - 20.0, 2 * wall_px) * sm(20.0 + length - xx, wall_px + k) * across)
    return hs


@pytest.mark.parametrize("downslope, gate_x", [("+x", 80.0), ("-x", 20.0)])
def test_a_box_release_has_its_origin_at_the_gate(downslope, gate_x):
    # QA qa10 F7: the contract's origin of a box release is its gate (the downslope edge), but the
    # footprint's centroid was taken: 32.5 px (26 mm) upslope of it. The gate is where the wall falls
    # to half the box's thickness (the band-pass blurs it symmetrically; the outline lies ~7 px out)
    g = synth.FringeGeometry(period_px=12.0, projector_angle_rad=float(np.arctan(0.5)))
    cam = synth.CameraModel(grain_reflectance=0.75)
    ref = synth.render(None, g, cam, shape=(N, N), seed=9)
    cal = PlateCalibration(phase_per_m=g.phase_per_m, phase_per_m_std=0.0, curvature_per_m=0.0, plates=(),
                           carrier=detect_carrier(ref.image))
    frames = [f.image for f in synth.render_movie(box_movie(), g, cam, seed=9)]
    res = process(frames, ref.image, cal, ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0, downslope=downslope),
                  progress=False)
    ox, oy = res.report["origin_px"]
    print(f"box, downslope {downslope}: origin ({ox:.2f}, {oy:.2f}) for ({gate_x}, 128)")
    assert abs(ox - gate_x) < 1.5 and abs(oy - 128.0) < 1.5  # was (47-50, 128): the centroid
    assert any(n.startswith("the first mass's footprint is a rectangle (a box release)") for n in res.report["notes"])


def test_a_release_frame_whose_mass_was_masked_is_noted():
    # QA qa10 F13: at 5 px the harmonic correction could not resolve the fresh mound in its first
    # frame and masked it whole (a mask the newly-untrusted test leaves aside, as it does the defect
    # mask: a settling estimate or a glint is no mass); t = 0 came a frame late, silently. Here the
    # defect mask hides the mound in frame 2: t = 0 is frame 3, and the note names frame 2
    hs = mound_movie(4e-3)
    hide = np.zeros((N, N), bool)
    hide[128 - 50:128 + 50, 70 - 50:70 + 50] = True
    calls = []

    def defects(frame):
        calls.append(1)
        return hide if len(calls) == 3 else None

    res = measure(hs, 0.7, 1.0, defects=defects)
    rep = res.report
    assert np.isnan(res.movie.thickness[2][hs[2] > 0]).all()
    assert rep["release_frame"] == 3
    notes = [n for n in rep["notes"] if n.startswith("t = 0 is frame 3, but")]
    assert len(notes) == 1 and "the release may be frame 2" in notes[0], rep["notes"]
    # unmasked: t = 0 is frame 2, with no such note
    plain = measure(hs, 0.7, 1.0).report
    assert plain["release_frame"] == 2 and not any(n.startswith("t = 0 is frame") for n in plain["notes"])
