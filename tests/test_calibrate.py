"""moire.calibrate: plate factor, its uncertainty, steps beyond pi, several plates."""

from __future__ import annotations

import numpy as np
import pytest

from moire import synth
from moire.calibrate import calibrate_plate
from moire.movie import InputError

N = 192
BOX = (50, 40, 150, 150)


def _images(g, th=0.01, cam=synth.CameraModel(), model=None, frame_seed=21, box=BOX):
    ref = synth.render(None, g, cam, shape=(N, N), seed=5)
    pl = synth.render(synth.plate_profile((N, N), box, th), g, cam, seed=5, frame_seed=frame_seed, phase_of_height=model)
    return ref, pl


@pytest.mark.parametrize("tan_angle,direction", [(0.7, 0.0), (0.7, np.pi / 2), (1.2, 0.0), (0.9, 0.35), (0.7, np.pi)])
def test_plate_step_beyond_pi(tan_angle, direction):
    g = synth.FringeGeometry(projector_angle_rad=float(np.arctan(tan_angle)), direction_rad=direction)
    step = g.phase_per_m * 0.01
    assert step > np.pi  # 5.5 to 9.4 rad: unwrapping across the edge would lose cycles
    ref, pl = _images(g)
    cal = calibrate_plate(ref.image, [(pl.image, 0.01)])
    p = cal.plates[0]
    assert p.cycles_from == "shadow"
    # projector on the other side (direction pi): the detected carrier points the other way, k < 0
    sign = 1.0 if np.cos(direction) > -0.5 else -1.0
    assert cal.phase_per_m == pytest.approx(sign * g.phase_per_m, rel=0.005)
    # the stated uncertainty is meaningful: small, and the error within ~3 of it
    assert cal.relative_uncertainty < 0.005
    assert abs(abs(cal.phase_per_m) / g.phase_per_m - 1) < 3 * cal.relative_uncertainty + 1e-3
    # nothing was unwrapped across the edge: the region used lies inside the plate
    x0, y0, x1, y1 = p.box
    assert x0 >= BOX[0] and y0 >= BOX[1] and x1 <= BOX[2] and y1 <= BOX[3]
    assert cal.thickness(np.array([sign * step]), cal.carrier)[0] == pytest.approx(0.01, rel=0.005)


def test_plate_roi_gives_the_same_factor():
    g = synth.FringeGeometry()
    ref, pl = _images(g)
    a = calibrate_plate(ref.image, [(pl.image, 0.01)])
    b = calibrate_plate(ref.image, [(pl.image, 0.01)], rois=[BOX])
    assert b.phase_per_m == pytest.approx(a.phase_per_m, rel=2e-3)
    with pytest.raises(InputError, match="outside"):
        calibrate_plate(ref.image, [(pl.image, 0.01)], rois=[(0, 0, N + 5, 10)])


def test_several_plates_fit_the_crossed_axes_relation():
    g = synth.FringeGeometry()
    k, L = g.phase_per_m, 0.4
    model = lambda h: k * h / (1 - h / L)  # noqa: E731 - h = dphi / (k + dphi / L)
    ref = synth.render(None, g, shape=(N, N), seed=5)
    plates = []
    for i, th in enumerate((0.004, 0.008, 0.012, 0.016)):
        pl = synth.render(synth.plate_profile((N, N), BOX, th), g, seed=5, frame_seed=30 + i, phase_of_height=model)
        plates.append((pl.image, th))
    cal = calibrate_plate(ref.image, plates)
    assert cal.phase_per_m == pytest.approx(k, rel=0.01)
    assert 1 / cal.curvature_per_m == pytest.approx(L, rel=0.2)
    h = np.array([0.002, 0.01, 0.02])
    got = cal.thickness(model(h), cal.carrier)
    np.testing.assert_allclose(got, h, rtol=0.005)
    # a single plate's linear factor is off by ~ h (h - h_plate) / (L - h) away from the plate's thickness
    lin = calibrate_plate(ref.image, plates[1:2])
    err_lin = lin.thickness(model(np.array([0.02])), lin.carrier)[0] - 0.02
    assert err_lin > 0.5 * 0.02 * (0.02 - 0.008) / (L - 0.02)
    assert abs(got[2] - 0.02) < 0.3 * err_lin


def test_no_plate_found_is_bad_input():
    g = synth.FringeGeometry()
    ref = synth.render(None, g, shape=(N, N), seed=5)
    other = synth.render(None, g, shape=(N, N), seed=5, frame_seed=77)
    with pytest.raises(InputError, match="no plate"):
        calibrate_plate(ref.image, [(other.image, 0.01)])
    with pytest.raises(InputError):
        calibrate_plate(ref.image, [(other.image[:-2], 0.01)])
    with pytest.raises(InputError):
        calibrate_plate(ref.image, [(other.image, -1.0)])


def test_plate_step_of_almost_whole_cycles_is_found_by_its_brightness():
    g = synth.FringeGeometry()
    th = (2 * np.pi + 0.2) / g.phase_per_m  # 11.8 mm: wraps to 0.2 rad, invisible in the wrapped phase
    ref, pl = _images(g, th=th)
    cal = calibrate_plate(ref.image, [(pl.image, th)])
    assert cal.plates[0].cycles_from == "shadow"
    assert cal.phase_per_m == pytest.approx(g.phase_per_m, rel=0.005)


@pytest.mark.parametrize("th", [0.005, 0.01, 0.02])
def test_a_plate_seven_periods_across_is_found_at_any_thickness(th):
    # 70 px plate, 10 px fringes: the uniform part left after the edges' spread is ~6 periods
    g = synth.FringeGeometry()
    box = (60, 60, 130, 130)
    ref, pl = _images(g, th=th, box=box)
    cal = calibrate_plate(ref.image, [(pl.image, th)])
    x0, y0, x1, y1 = cal.plates[0].box
    assert box[0] <= x0 and box[1] <= y0 and x1 <= box[2] and y1 <= box[3]
    err = abs(cal.phase_per_m / g.phase_per_m - 1)
    assert err < 0.006 and err < 3 * cal.relative_uncertainty + 1e-3


def test_a_plate_too_small_for_the_grid_says_how_large_it_should_be():
    g = synth.FringeGeometry()
    ref, pl = _images(g, box=(60, 60, 100, 100))  # 4 periods across
    with pytest.raises(InputError, match="6 fringe periods, 60 px"):
        calibrate_plate(ref.image, [(pl.image, 0.01)])
