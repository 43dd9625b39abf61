"""moire.calibrate: the whole number of cycles of a plate's phase step, right or refused - never wrong.

The plate's step is measured modulo 2 pi; its whole cycles come from the plate's edges and cast
shadow (module doc of moire.calibrate, item 3). A wrong count gives a factor off by 2 pi / step (and
often of the wrong sign): every thickness of the movie wrong. Each case here either comes out right
or is refused with a one-line InputError that says what to give.
"""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from moire import synth
from moire.calibrate import AmbiguousPlateStep, PlateMeasurement, _settle_by_other_plates, calibrate_plate
from moire.cli import main
from moire.fringe import Carrier, aliased_harmonics, detect_carrier
from moire.movie import InputError

N = 224
BOX = (34, 40, 184, 190)
#: image size and plate for the grid: wide fringes need a larger plate (its core lies 2 periods inside)
SIZES = {6: (192, (30, 36, 150, 156)), 10: (192, (30, 36, 150, 156)), 16: (256, (40, 50, 190, 200)),
         20: (256, (40, 50, 190, 200))}


def _render(period, direction, step, softness, *, n=N, box=BOX, bits=8, rotate=None, camera=None, seed=7):
    g = synth.FringeGeometry(period_px=period, direction_rad=direction)
    cam = camera or synth.CameraModel(line_softness=softness, bits=bits)
    th = step / g.phase_per_m
    if rotate is None:
        h = synth.plate_profile((n, n), box, th)
    else:  # a plate turned by `rotate` against the image axes (and so against the carrier)
        yy, xx = np.mgrid[0:n, 0:n].astype(np.float64)
        cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        c, s = np.cos(rotate), np.sin(rotate)
        u, v = (xx - cx) * c + (yy - cy) * s, -(xx - cx) * s + (yy - cy) * c
        h = np.where((np.abs(u) < (box[2] - box[0]) / 2) & (np.abs(v) < (box[3] - box[1]) / 2), th, 0.0)
    ref = synth.render(None, g, cam, shape=(n, n), seed=seed)
    plate = synth.render(h, g, cam, seed=seed, frame_seed=99)
    # the detected carrier points along +x or +y: a projector on the other side measures -k
    sign = 1.0 if np.cos(direction) > -0.5 else -1.0
    return g, ref.image, plate.image, th, sign


def _right_or_refused(period, direction, step, softness, **kw):
    """'right' (phase and factor checked) or 'refused' (a one-line reason naming what to give)."""
    g, ref, img, th, sign = _render(period, direction, step, softness, **kw)
    try:
        cal = calibrate_plate(ref, [(img, th)])
    except InputError as e:
        msg = str(e)
        assert "\n" not in msg
        assert "ambiguous" in msg and ("--projector-side" in msg or "--plate-cycles" in msg), msg
        return "refused"
    p = cal.plates[0]
    # never a wrong whole cycle: the step within a fraction of a radian of the truth
    assert abs(p.phase_rad - sign * step) < 0.5, (p.phase_rad, sign * step)
    if not aliased_harmonics(cal.carrier) and step >= 3.0:
        # and the factor within 0.5 % - where the wrapped step itself is accurate: no harmonic of the line
        # grid folds onto the carrier (that biases it by up to ~0.2 rad), and a step large enough for the
        # wrapped step's few-hundredths-of-a-radian bias with sharp lines to stay under 0.5 %
        assert cal.phase_per_m == pytest.approx(sign * g.phase_per_m, rel=0.005)
    return "right"


# period x direction x step; softness alternates (sharp 0.1 / the default 0.35) over the grid
GRID = [(p, d, s, (0.1, 0.35)[i % 2]) for i, (p, d, s) in enumerate(
    itertools.product((6, 10, 16, 20), (0.0, 0.5, np.pi), (1.0, 3.3, 6.0, 9.5)))]


@pytest.mark.parametrize("period,direction,step,softness", GRID)
def test_grid_right_or_refused(period, direction, step, softness):
    n, box = SIZES[period]
    out = _right_or_refused(period, direction, step, softness, n=n, box=box)
    if period >= 10:
        # wide fringes: shadows of several pixels, decided
        assert out == "right"


def test_the_leads_case_near_pi_with_a_narrow_shadow():
    # 10 mm, period 16 px: +3.44 rad, an 8.75 px shadow on the +x side; a dark band of the plane's and the
    # plate's adjoining dark lines lies along the near edge (the old shadow measurement took it: -2.85 rad)
    n = 384
    g = synth.FringeGeometry(period_px=16)
    cam = synth.CameraModel(line_softness=0.1)
    ref = synth.render(None, g, cam, shape=(n, n), seed=7)
    pl = synth.render(synth.plate_profile((n, n), (60, 60, 200, 200), 0.01), g, cam, seed=7, frame_seed=99)
    cal = calibrate_plate(ref.image, [(pl.image, 0.01)])
    p = cal.plates[0]
    assert p.cycles_from == "shadow"
    assert p.phase_rad == pytest.approx(3.436, abs=0.05)
    assert cal.phase_per_m == pytest.approx(g.phase_per_m, rel=0.005)
    assert p.shadow_width_px == pytest.approx(8.75, abs=1.5)


def test_sixteen_bit_noisy_turned_plate():
    cam = synth.CameraModel(bits=16, read_noise=0.02, shot_noise=0.015)
    for step in (3.3, 6.5):
        g, ref, img, th, sign = _render(12, 0.3, step, 0.35, rotate=0.35, camera=cam, box=(60, 60, 190, 190))
        cal = calibrate_plate(ref, [(img, th)])
        assert cal.phase_per_m == pytest.approx(g.phase_per_m, rel=0.005)


def test_a_refused_step_is_settled_by_the_projector_side():
    # period 6 px, step near pi: shadows of ~3 px on either side, as wide as a dark line - refused
    g, ref, img, th, sign = _render(6, 0.0, 3.0, 0.35)
    with pytest.raises(AmbiguousPlateStep, match="--projector-side"):
        calibrate_plate(ref, [(img, th)])
    # the projector shines from the -x side (the carrier's -direction): the shadow, and the step, are +
    cal = calibrate_plate(ref, [(img, th)], projector_side="-x")
    assert cal.plates[0].phase_rad == pytest.approx(3.0, abs=0.3)
    # both stated: nothing is left to the image
    cal = calibrate_plate(ref, [(img, th)], projector_side="-x", plate_cycles=[0])
    assert cal.plates[0].cycles_from == "given" and cal.plates[0].phase_rad == pytest.approx(3.0, abs=0.3)
    # the wrong side gives the other sign: what the user states is obeyed
    assert calibrate_plate(ref, [(img, th)], projector_side="+x").plates[0].phase_rad < 0


def test_stated_cycles_pick_among_equal_signs():
    g, ref, img, th, sign = _render(10, 0.0, 9.5, 0.35)
    for cycles, want in ((2, 9.5), (1, 9.5 - 2 * np.pi)):
        cal = calibrate_plate(ref, [(img, th)], projector_side="-x", plate_cycles=[cycles])
        assert cal.plates[0].cycles_from == "given"
        assert cal.plates[0].phase_rad == pytest.approx(want, abs=0.3)


def test_a_stated_count_the_image_contradicts_is_obeyed_and_noted():
    # 9.5 rad: the image decides 1 whole cycle (rounded: 2); a count off by one either way is still
    # obeyed (test above), but the image's own step is kept beside it for the run's notes
    g, ref, img, th, sign = _render(10, 0.0, 9.5, 0.35)
    for cycles, noted in ((2, False), (1, True), (3, True)):
        p = calibrate_plate(ref, [(img, th)], projector_side="-x", plate_cycles=[cycles]).plates[0]
        assert p.cycles_from == "given"
        if noted:
            assert p.image_phase_rad == pytest.approx(9.5, abs=0.3)
            assert p.phase_rad == pytest.approx(9.5 + (cycles - 2) * 2 * np.pi, abs=0.3)
        else:
            assert np.isnan(p.image_phase_rad)
    # an image that cannot decide by itself (the near-pi plate) adds no note
    g, ref, img, th, sign = _render(6, 0.0, 3.0, 0.35)
    assert np.isnan(calibrate_plate(ref, [(img, th)], projector_side="-x").plates[0].image_phase_rad)


def _bare_movie_files(tmp_path, g, ref, img):
    """ref.png, plate.png and a movie/ of two frames of the bare plane under grid ``g``."""
    cv2.imwrite(str(tmp_path / "ref.png"), ref)
    cv2.imwrite(str(tmp_path / "plate.png"), img)
    (tmp_path / "movie").mkdir()
    for i in range(2):
        fr = synth.render(None, g, synth.CameraModel(line_softness=0.35), shape=(N, N), seed=7, frame_seed=200 + i)
        cv2.imwrite(str(tmp_path / "movie" / f"f{i}.png"), fr.image)


@pytest.mark.parametrize("period,step", [(10, 3.145), (16, 9.43), (12, 3.135)])
def test_a_right_count_for_a_step_near_half_a_cycle_is_not_taken_a_cycle_off(period, step):
    # round(|step| / 2 pi) of 3.145 rad is 1; measured 3.140 it rounds to 0, and the stated 1 was
    # taken for 9.42 rad (factor 3x off, QA). Within 0.06 rad of the boundary both counts are
    # admitted and the image decides between them
    g = synth.FringeGeometry(period_px=period, direction_rad=0.0)
    cam = synth.CameraModel(line_softness=0.35, read_noise=0.006, shot_noise=0.01)
    th = step / g.phase_per_m
    ref = synth.render(None, g, cam, shape=(N, N), seed=3).image
    img = synth.render(synth.plate_profile((N, N), (40, 40, 190, 190), th), g, cam, seed=3, frame_seed=50).image
    cal = calibrate_plate(ref, [(img, th)], projector_side="-x", plate_cycles=[int(np.floor(step / (2 * np.pi) + 0.5))])
    assert cal.phase_per_m == pytest.approx(g.phase_per_m, rel=0.01)
    assert np.isnan(cal.plates[0].image_phase_rad)


@pytest.mark.parametrize("step", [2.0, 5.0, 8.0])
def test_a_plate_strip_across_the_whole_image_along_the_carrier_is_not_decided(step):
    # its two edges across the rays lie outside the image: no edge, no shadow to score. Before, it was
    # decided 'from the shadow' at -1.28 rad for a true +5.0 (factor -0.26x)
    g = synth.FringeGeometry(period_px=10, direction_rad=0.0)
    cam = synth.CameraModel()
    th = step / g.phase_per_m
    ref = synth.render(None, g, cam, shape=(N, N), seed=3).image
    img = synth.render(synth.plate_profile((N, N), (0, 50, N, 180), th), g, cam, seed=3, frame_seed=50).image
    with pytest.raises(AmbiguousPlateStep, match="not in view"):
        calibrate_plate(ref, [(img, th)])


def test_process_notes_a_stated_count_the_image_contradicts(tmp_path):
    g, ref, img, th, sign = _render(10, 0.0, 9.5, 0.35)
    _bare_movie_files(tmp_path, g, ref, img)
    from moire.movie import read_movie

    for cycles in (2, 1):
        out = tmp_path / f"c{cycles}.h5"
        assert main(["process", "--quiet", str(tmp_path / "movie"), f"--reference={tmp_path / 'ref.png'}",
                     f"--plate={tmp_path / 'plate.png'}", f"--plate-thickness-mm={th * 1e3}", "--pixel-size-mm=0.8",
                     "--fps=25", "--projector-side=-x", f"--plate-cycles={cycles}", f"-o={out}"]) == 0
        notes = str(read_movie(out).attrs["notes"])
        assert ("the plate image's edges show +9.5" in notes) == (cycles == 1), notes
        if cycles == 1:
            assert "2.95 times" in notes  # 9.5 / (9.5 - 2 pi): the thicknesses it implies are 3x too large


def _two_plates(steps=(3.3, 6.6), period=10):
    """A reference and plates of 2 and 4 'units' whose true steps are ``steps`` (rad), linear law."""
    g = synth.FringeGeometry(period_px=period, direction_rad=0.0)
    cam = synth.CameraModel(line_softness=0.35)
    ref = synth.render(None, g, cam, shape=(N, N), seed=7)
    plates = []
    for i, st in enumerate(steps):
        th = st / g.phase_per_m
        plates.append((synth.render(synth.plate_profile((N, N), BOX, th), g, cam, seed=7, frame_seed=90 + i).image,
                       th))
    return g, ref.image, plates


def test_plates_that_contradict_each_other_are_refused():
    g, ref, plates = _two_plates()
    cal = calibrate_plate(ref, plates)
    assert cal.phase_per_m == pytest.approx(g.phase_per_m, rel=0.01)
    # the truth is 1 whole cycle (rounded) on each; one plate stated a cycle off: before, fitted with
    # the pupils a few plate thicknesses up (or below the plane) and exit 0
    for cycles in ([1, 2], [2, 1]):
        with pytest.raises(InputError, match="plate calibration inconsistent") as e:
            calibrate_plate(ref, plates, projector_side="-x", plate_cycles=cycles)
        assert "\n" not in str(e.value) and "--plate-cycles" in str(e.value)
    # a wrong thickness: the thinner plate's factor 40 % off the thicker one's
    with pytest.raises(InputError, match="inconsistent"):
        calibrate_plate(ref, [plates[0], (plates[1][0], plates[1][1] * 0.5)])
    # plates of one thickness whose steps disagree (the second twice the first)
    with pytest.raises(InputError, match="off the relation"):
        calibrate_plate(ref, [plates[0], (plates[1][0], plates[0][1])])


def test_bad_statements_are_bad_input():
    g, ref, img, th, sign = _render(10, 0.0, 3.3, 0.35)
    with pytest.raises(InputError, match="along the fringe lines"):
        calibrate_plate(ref, [(img, th)], projector_side="+y")  # carrier along x: +y tells nothing
    with pytest.raises(InputError, match="projector side must be"):
        calibrate_plate(ref, [(img, th)], projector_side="left")
    with pytest.raises(InputError, match="whole number"):
        calibrate_plate(ref, [(img, th)], plate_cycles=[-1])
    with pytest.raises(InputError, match="one plate cycle count per plate"):
        calibrate_plate(ref, [(img, th)], plate_cycles=[0, 1])


def _meas(phase, th, freq=0.1):
    return PlateMeasurement(thickness_m=th, phase_rad=phase, phase_std_rad=0.01, box=(0, 0, 1, 1), n_pixels=100,
                            cycles_from="shadow", shadow_width_px=1.0, frequency_cycles_per_px=freq)


def test_other_plates_settle_an_undecided_one():
    carrier = Carrier.from_period(10.0)
    k = 550.0  # rad/m
    amb = AmbiguousPlateStep("plate step ambiguous: ...", [(-3.0, 1.0), (k * 0.006, 1.02)])
    amb.measurement = _meas(-3.0, 0.006)
    out = _settle_by_other_plates([_meas(k * 0.004, 0.004), amb, _meas(k * 0.01, 0.01)], carrier)
    assert out[1].phase_rad == pytest.approx(k * 0.006) and out[1].cycles_from == "plates"
    # alone, or with no candidate near the others' factor, the refusal stands
    with pytest.raises(AmbiguousPlateStep):
        _settle_by_other_plates([amb], carrier)
    far = AmbiguousPlateStep("plate step ambiguous: ...", [(-3.0, 1.0), (9.0, 1.02)])
    far.measurement = _meas(-3.0, 0.006)
    with pytest.raises(AmbiguousPlateStep):
        _settle_by_other_plates([_meas(k * 0.004, 0.004), far], carrier)


def test_process_cli_refuses_then_takes_the_projector_side(tmp_path, bad_input, capsys):
    g, ref, img, th, sign = _render(6, 0.0, 3.0, 0.35)
    _bare_movie_files(tmp_path, g, ref, img)
    out = tmp_path / "out.h5"
    argv = ["process", "--quiet", str(tmp_path / "movie"), f"--reference={tmp_path / 'ref.png'}",
            f"--plate={tmp_path / 'plate.png'}", f"--plate-thickness-mm={th * 1e3}", "--pixel-size-mm=0.8",
            "--fps=25", f"-o={out}"]
    err = bad_input(argv, out)
    assert "ambiguous" in err and "--projector-side" in err
    assert main(argv + ["--projector-side=-x"]) == 0
    assert out.exists()
    out.unlink()
    capsys.readouterr()
    bad_input(argv + ["--plate-cycles=0", "--plate-cycles=1"], out)  # one per --plate


@pytest.mark.parametrize("roi", [(20, 26, 160, 166), (40, 46, 140, 146)])
def test_loose_or_tight_plate_roi(roi):
    # a user's box 10 px too large (its core then reaches past the plate's edges and into the shadow)
    # or 10 px too small: the edges are fitted where they are
    g, ref, img, th, sign = _render(10, 0.0, 6.0, 0.35, n=192, box=(30, 36, 150, 156))
    cal = calibrate_plate(ref, [(img, th)], rois=[roi])
    assert cal.plates[0].cycles_from == "shadow"
    assert cal.phase_per_m == pytest.approx(g.phase_per_m, rel=0.005)


def test_a_sign_the_plate_leaves_open_is_taken_from_the_movies_mass(tmp_path, bad_input, capsys):
    # the refused near-pi plate of the test above, now with a movie in which a mass is released: a mass
    # is thicker than the plane, so its phase tells the factor's sign and the run goes on without asking
    g, ref, img, th, sign = _render(6, 0.0, 3.0, 0.35)
    cam = synth.CameraModel(line_softness=0.35)
    cv2.imwrite(str(tmp_path / "ref.png"), ref)
    cv2.imwrite(str(tmp_path / "plate.png"), img)
    (tmp_path / "movie").mkdir()
    x = (np.arange(N) - 70) * g.pixel_size_m
    y = (np.arange(N) - N / 2) * g.pixel_size_m
    hs = [np.zeros((N, N))] + [synth.spreading_release(x, y, t, volume_m3=4e-6, start_radius_m=0.02,
                                                       end_semi_axes_m=(0.04, 0.03), travel_m=0.01)
                               for t in (0.8, 1.0)]
    truths = list(synth.render_movie(hs, g, cam, seed=7))
    for i, fr in enumerate(truths):
        cv2.imwrite(str(tmp_path / "movie" / f"f{i}.png"), fr.image)
    out = tmp_path / "out.h5"
    argv = ["process", "--quiet", str(tmp_path / "movie"), f"--reference={tmp_path / 'ref.png'}",
            f"--plate={tmp_path / 'plate.png'}", f"--plate-thickness-mm={th * 1e3}", "--pixel-size-mm=0.8",
            "--fps=25", f"-o={out}"]
    assert main(argv) == 0
    from moire.movie import read_movie

    m = read_movie(out)
    cal = m.parameters["calibration"]
    assert cal["plates"][0]["cycles_from"] == "movie" and cal["plates"][0]["phase_rad"] == pytest.approx(3.0, abs=0.3)
    assert "taken from the first frame with a mass" in str(m.attrs["notes"])
    v = m.fields["valid"][-1].astype(bool)
    e = (m.thickness[-1] - truths[-1].thickness)[v]
    print(f"sign from the movie: rms {np.sqrt(np.mean(e ** 2)) * 1e3:.4f} mm, h max {truths[-1].thickness.max() * 1e3:.2f} mm")
    assert truths[-1].thickness.max() > 2e-3 and np.sqrt(np.mean(e ** 2)) < 0.05e-3  # right sign, right factor
    # the side stated, rightly and wrongly: a wrong one made the mass thinner than the plane (-3 mm)
    wrong = tmp_path / "wrong.h5"
    argv = [a for a in argv if not a.startswith("-o=")]
    stated = {s_: main(argv + [f"-o={tmp_path / (s_ + '.h5')}", f"--projector-side={s_}"]) for s_ in ("+x", "-x")}
    assert sorted(stated.values()) == [0, 2], stated
    bad = next(s_ for s_, rc in stated.items() if rc == 2)
    capsys.readouterr()
    assert "thinner than the plane" in bad_input(argv + [f"-o={wrong}", f"--projector-side={bad}"], wrong)
    good = next(s_ for s_, rc in stated.items() if rc == 0)
    assert read_movie(tmp_path / f"{good}.h5").parameters["calibration"]["plates"][0]["phase_rad"] == pytest.approx(
        cal["plates"][0]["phase_rad"])


def test_a_plate_whose_edges_are_not_in_view_is_never_given_a_sign_from_the_movie():
    # 60 px plate at 10 px periods, 11.0 rad (two whole cycles): too small for its edges to be
    # scored, so the candidates offered are merely the smallest steps (+4.72 and -1.56 rad); taking
    # the movie's sign between them measured every thickness 2.3x too large (QA)
    from moire.calibrate import pending_sign_calibration

    shape = (256, 384)
    g = synth.FringeGeometry(period_px=10.0, direction_rad=np.radians(5.0), pixel_size_m=0.8e-3,
                             projector_angle_rad=float(np.arctan(0.7)))
    th = 0.02
    ref = synth.render(None, g, shape=shape, seed=11).image
    img = synth.render(synth.plate_profile(shape, (240, 30, 300, 90), th), g, seed=11, frame_seed=88).image
    with pytest.raises(AmbiguousPlateStep) as refusal:
        calibrate_plate(ref, [(img, th)])
    assert "not in view" in str(refusal.value)
    assert all(abs(phase - g.phase_per_m * th) > 1.0 for phase, _ in refusal.value.candidates[:2])
    with pytest.raises(AmbiguousPlateStep):
        pending_sign_calibration(refusal.value, detect_carrier(ref))


def test_a_fit_with_the_pupils_below_the_plane_is_noted(tmp_path):
    # the 12 mm plate labelled 3 % thick: the two-plate fit then needs c < 0 (pupils ~0.2 m below the
    # plane), within the refusal's bound; the run goes on, and its notes say so. The true labels: no note
    from moire.movie import read_movie

    g, ref, plates = _two_plates()
    _bare_movie_files(tmp_path, g, ref, plates[0][0])
    cv2.imwrite(str(tmp_path / "plate2.png"), plates[1][0])
    for f, noted in ((1.0, False), (1.03, True)):
        out = tmp_path / f"p{f}.h5"
        assert main(["process", "--quiet", str(tmp_path / "movie"), f"--reference={tmp_path / 'ref.png'}",
                     f"--plate={tmp_path / 'plate.png'}", f"--plate-thickness-mm={plates[0][1] * 1e3}",
                     f"--plate={tmp_path / 'plate2.png'}", f"--plate-thickness-mm={plates[1][1] * 1e3 * f}",
                     "--pixel-size-mm=0.8", "--fps=25", f"-o={out}"]) == 0
        m = read_movie(out)
        assert ("below the plane" in str(m.attrs["notes"])) == noted, (f, m.parameters["calibration"]["curvature_per_m"])


@pytest.mark.parametrize("inset", [0, 3])
def test_a_plate_at_the_border_on_its_shadow_side_is_refused_not_taken_for_a_small_step(inset):
    # QA: the plate's shadow-side edge at the image border (carrier at 20 deg, 12 px, 6.6 rad): its
    # shadow lies outside the image, and the reference shifted by a wide candidate's s was read past
    # the border (clamped), so the candidate without a shadow won: 0.31 rad taken for 6.6, every
    # thickness 21x too large. Now refused, naming both counts and what to give
    n = 224
    g = synth.FringeGeometry(period_px=12.0, direction_rad=0.35)
    cam = synth.CameraModel()
    th = 6.6 / g.phase_per_m
    ref = synth.render(None, g, cam, shape=(n, n), seed=5).image
    img = synth.render(synth.plate_profile((n, n), (120, 40, n - inset, 180), th), g, cam, seed=5,
                       frame_seed=51).image
    with pytest.raises(AmbiguousPlateStep, match="not in view") as refusal:
        calibrate_plate(ref, [(img, th)])
    # every step the wrapped one allows is named (QA: the two offered could both be wrong), and how to count
    msg = str(refusal.value)
    assert "--plate-cycles" in msg and "round(plate thickness x tan(projection angle)" in msg
    listed = msg.split(" among ")[1].split(" rad;")[0].split(", ")
    assert len(listed) == 6 and any(abs(float(v) - 6.6) < 0.05 for v in listed)
    # told the count and the side, it takes the true step
    cal = calibrate_plate(ref, [(img, th)], projector_side="-x", plate_cycles=[1])
    assert cal.plates[0].phase_rad == pytest.approx(6.6, abs=0.1)


def test_a_plate_image_that_shows_no_flat_plate_is_refused():
    # QA: a movie frame (a cap) given as the plate image was taken for a plate (its top spread 0.27
    # rad RMS; a plate's 0.003-0.02): every thickness 2.4x too large. The phase over a plate's top
    # is flat (a tilt aside); a cap's is not
    g = synth.FringeGeometry(period_px=12.0)
    cam = synth.CameraModel()
    n = 256
    ref = synth.render(None, g, cam, shape=(n, n), seed=2).image
    x = (np.arange(n) - n / 2) * g.pixel_size_m
    cap = synth.cap_profile(x, x, 2e-3, 0.3)  # its top spreads 0.039 rad RMS, the plane 0.001
    img = synth.render(cap, g, cam, seed=2, frame_seed=9).image
    with pytest.raises(InputError, match="not flat"):
        calibrate_plate(ref, [(img, 10e-3)])
    # a true plate of the same set-up passes the check
    plate = synth.render(synth.plate_profile((n, n), (60, 60, 200, 200), 4e-3), g, cam, seed=2, frame_seed=9).image
    assert calibrate_plate(ref, [(plate, 4e-3)]).phase_per_m == pytest.approx(g.phase_per_m, rel=0.01)


def test_a_stated_count_is_checked_against_a_plate_in_full_view(tmp_path):
    # QA: --plate-cycles 2 (no side) for a 6.1 rad plate in full view: the count left two steps of
    # opposite sign, the image chose between them, and 12.4 rad was used with no note (and recorded
    # as decided "from the shadow"). Now the image is asked among all steps too
    g, ref, img, th, sign = _render(12, 0.0, 6.1, 0.35)
    try:
        p = calibrate_plate(ref, [(img, th)], plate_cycles=[2]).plates[0]
    except AmbiguousPlateStep as refusal:  # neither count-2 step explains the edges: refused, also right
        assert "no step explains" in str(refusal)
    else:
        assert p.cycles_from == "given" and abs(p.phase_rad) == pytest.approx(6.1 + 2 * np.pi, abs=0.1)
        assert p.image_phase_rad == pytest.approx(sign * 6.1, abs=0.1) and p.image_checked
    for side in ("-x", "+x"):  # with the side, one step is left: obeyed, and the image's own is kept beside it
        try:
            p = calibrate_plate(ref, [(img, th)], plate_cycles=[2], projector_side=side).plates[0]
        except InputError:
            continue
        assert p.cycles_from == "given" and p.image_phase_rad == pytest.approx(sign * 6.1, abs=0.1)


def test_a_tilted_plate_is_refused():
    # QA: a wedge (0 -> 10 mm across it) was taken for a 10 mm plate: thicknesses 1.9x. A plate lies
    # flat: its phase changes by 0.05 rad across it at most in QA's recordings
    g = synth.FringeGeometry(period_px=12.0)
    cam = synth.CameraModel()
    n = 256
    ref = synth.render(None, g, cam, shape=(n, n), seed=2).image
    h = np.zeros((n, n))
    h[60:200, 60:200] = np.linspace(1e-3, 5e-3, 140)[:, None]  # tilted along y (1.8 rad), across the carrier
    img = synth.render(h, g, cam, seed=2, frame_seed=9).image
    with pytest.raises(InputError, match="tilted"):
        calibrate_plate(ref, [(img, 3e-3)], rois=[(60, 60, 200, 200)])  # (found alone: no uniform region)


def test_an_image_with_two_plates_is_refused():
    # QA: a 10 mm plate (its step near whole cycles, invisible in the wrapped phase) beside a 5 mm one:
    # the 5 mm one was found and taken for the 10 mm label, thicknesses 2x. The label's plate is not for
    # the larger region to decide
    g = synth.FringeGeometry(period_px=12.0)
    cam = synth.CameraModel()
    n = 320
    ref = synth.render(None, g, cam, shape=(n, 2 * n), seed=3).image
    h = synth.plate_profile((n, 2 * n), (60, 100, 200, 240), 6.2 / g.phase_per_m)
    h += synth.plate_profile((n, 2 * n), (380, 100, 520, 240), 4.0 / g.phase_per_m)
    img = synth.render(h, g, cam, seed=3, frame_seed=8).image
    with pytest.raises(InputError, match="two plates"):
        calibrate_plate(ref, [(img, 6.2 / g.phase_per_m)])
    # each alone, through its ROI, calibrates
    cal = calibrate_plate(ref, [(img, 4.0 / g.phase_per_m)], rois=[(380, 100, 520, 240)])
    assert abs(cal.phase_per_m) == pytest.approx(g.phase_per_m, rel=0.01)
