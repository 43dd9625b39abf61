"""moire.geometry: the parallel-axes phase-to-height relation, checked against ray tracing.

The ray tracer here is independent of the module: it follows the camera's line
of sight to the surface and the projector's ray back to the reference plane,
and reads the projected grating's phase there.
"""

import math

import numpy as np
import pytest

from moire.fringe import Carrier, analytic_signal, detect_carrier, phase_difference
from moire.geometry import (
    GeometryCalibration,
    geometry_from_mm,
    linear_factor_error,
    linear_plate_heights,
    max_linear_factor_error,
)
from moire.movie import InputError
from moire.synth import CameraModel, FringeGeometry, render

L, D, PIX = 0.8, 0.12, 0.4e-3


def _cal(direction=math.pi / 2, side=1, shape=(128, 128)):
    ny, nx = shape
    return GeometryCalibration(L_m=L, D_m=D, pixel_size_m=PIX, axis_x_px=(nx - 1) / 2, axis_y_px=(ny - 1) / 2,
                               side=side)


def _carrier(direction, period=8.0):
    return Carrier(kx=math.cos(direction) / period, ky=math.sin(direction) / period, period_px=period,
                   direction_rad=direction)


def _ray_traced_phase(surface, col, row, cal, carrier, perp_offset_m=0.05):
    """Phase shift and seen height at pixel (col, row) by ray tracing (rad, m).

    surface(X, Y) -> height (m), plane coordinates relative to the camera axis (m).
    The projector pupil sits at +D along the carrier direction plus an offset
    across it, which must not matter.
    """
    n = np.array([carrier.kx, carrier.ky]) / math.hypot(carrier.kx, carrier.ky)
    t = np.array([-n[1], n[0]])
    w0 = 2 * math.pi * math.hypot(carrier.kx, carrier.ky) / cal.pixel_size_m
    P = D * n + perp_offset_m * t
    Xp = np.array([(col - cal.axis_x_px) * PIX, (row - cal.axis_y_px) * PIX])
    # line of sight from (0, 0, L) to (Xp, 0): points (tau Xp, L (1 - tau)); find the surface by bisection
    lo, hi = 0.0, 1.0  # at tau = 0 the ray is above any surface, at tau = 1 on the plane (below or on it)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        Q = mid * Xp
        if L * (1 - mid) > surface(*Q):
            lo = mid
        else:
            hi = mid
    tau = 0.5 * (lo + hi)
    Q = tau * Xp
    z = L * (1 - tau)
    X0 = P + (Q - P) * L / (L - z)  # where the projector's ray through the surface point meets the plane
    return w0 * float(n @ (X0 - Xp)), z


@pytest.mark.parametrize("direction", [0.0, math.pi / 2, math.pi / 6, 2.3])
def test_exact_relation_matches_ray_tracing_flat_surfaces(direction):
    car = _carrier(direction)
    cal = _cal(direction)
    for h in (0.0, 1e-3, 5e-3, 30e-3):
        for col, row in ((0, 0), (63.5, 63.5), (127, 20), (5, 120)):
            dphi, z = _ray_traced_phase(lambda X, Y: h, col, row, cal, car)
            assert z == pytest.approx(h, abs=1e-12)
            assert float(cal.phase_of_height(h, car)) == pytest.approx(dphi, rel=1e-9, abs=1e-12)
            back = float(cal.thickness(np.array([dphi]), car)[0])
            assert back == pytest.approx(h, abs=2e-9 + 1e-6 * h)  # float32 output
    # the sign: a projector on the other side flips the phase
    assert float(_cal(side=-1).phase_of_height(5e-3, car)) == -float(cal.phase_of_height(5e-3, car))


def _bump(X, Y, x0=0.012, y0=-0.008, H=5e-3, R=0.012):
    return H * np.exp(-((X - x0) ** 2 + (Y - y0) ** 2) / (2 * R**2))


def test_lateral_model_matches_ray_tracing_and_to_plane_inverts_it():
    shape = (128, 128)
    cal = _cal(shape=shape)
    car = _carrier(math.pi / 2)
    ny, nx = shape
    Xg = (np.arange(nx) - cal.axis_x_px) * PIX
    Yg = (np.arange(ny) - cal.axis_y_px) * PIX
    h_plane = _bump(Xg[None, :], Yg[:, None])
    seen = cal.seen_by_pixels(h_plane)
    rng = np.random.default_rng(3)
    for col, row in zip(rng.integers(0, nx, 40), rng.integers(0, ny, 40)):
        dphi, z = _ray_traced_phase(_bump, col, row, cal, car)
        # cubic interpolation of the bump sampled at 0.4 mm
        assert seen[row, col] == pytest.approx(z, abs=2e-7)
        assert float(cal.phase_map(h_plane, car)[row, col]) == pytest.approx(dphi, abs=2e-7 * 2000)
    # the shift is real (up to ~0.5 px here), and to_plane undoes it
    assert np.abs(seen - h_plane).max() > 2e-5
    (back,) = cal.to_plane(seen)
    inner = (slice(4, -4), slice(4, -4))
    assert np.nanmax(np.abs(back - h_plane)[inner]) < 2e-7
    # with an ROI the axis moves with the crop
    roi = (slice(30, 100), slice(20, 110))
    (back_roi,) = cal.to_plane(seen[roi], offset_px=(20, 30))
    assert np.nanmax(np.abs(back_roi - h_plane[roi])[4:-4, 4:-4]) < 2e-7
    # boolean fields move by nearest pixel and stay boolean
    valid = np.ones(shape, bool)
    valid[60:70, 60:70] = False
    _, v2 = cal.to_plane(seen, valid)
    assert v2.dtype == bool and 80 <= (~v2[4:-4, 4:-4]).sum() <= 120


def test_linear_factor_error_formula():
    cal = _cal()
    car = _carrier(math.pi / 2)
    h = np.linspace(0, 30e-3, 61)
    hp = 10e-3
    dphi = cal.phase_of_height(h, car)
    dphi_p = float(cal.phase_of_height(hp, car))
    h_lin = linear_plate_heights(dphi, dphi_p, hp)
    assert np.allclose(h_lin - h, linear_factor_error(h, hp, L), atol=1e-15)
    assert np.allclose(cal.linear_factor_error(h, hp), h * (h - hp) / (L - h))
    # zero at 0 and at the plate, negative between, positive beyond
    e = linear_factor_error(np.array([0.0, 5e-3, hp, 20e-3]), hp, L)
    assert e[0] == 0 and e[2] == 0 and e[1] < 0 < e[3]
    assert max_linear_factor_error(5e-3, hp, L) == pytest.approx(5e-3 * 5e-3 / 0.795, rel=1e-3)  # 0.031 mm
    assert max_linear_factor_error(30e-3, hp, L) == pytest.approx(30e-3 * 20e-3 / 0.77, rel=1e-3)  # 0.78 mm


def test_bad_geometry_is_bad_input():
    for kw in ({"D_m": 0.0}, {"D_m": -0.1}, {"L_m": 0.0}, {"pixel_size_m": 0.0}, {"L_m": float("nan")}):
        args = dict(L_m=L, D_m=D, pixel_size_m=PIX, axis_x_px=10.0, axis_y_px=10.0)
        args.update(kw)
        with pytest.raises(InputError):
            GeometryCalibration(**args)
    for text in ("800", "800,x", "800,120,3", "800,0", "-5,120"):
        with pytest.raises(InputError):
            geometry_from_mm(text, 0.4, (100, 100))
    # L and D in metres or centimetres: a 566 mm field under pupils 1.2 or 120 mm up (lenses of 180 and
    # 134 deg); the true 1200 mm (27 deg) is taken
    for text in ("1.2,0.3", "120,30"):
        with pytest.raises(InputError, match="in millimetres"):
            geometry_from_mm(text, 0.4, (1000, 1000))
    assert geometry_from_mm("1200,300", 0.4, (1000, 1000)).L_m == pytest.approx(1.2)
    g = geometry_from_mm("800,120", 0.4, (100, 200))
    assert (g.L_m, g.D_m, g.pixel_size_m, g.axis_x_px, g.axis_y_px) == (0.8, 0.12, 0.4e-3, 99.5, 49.5)
    car = _carrier(0.0)
    # phases that would mean heights of L/2 or more: L is below the measured heights
    big = float(g.phase_of_height(0.35, car))
    g.thickness(np.array([big]), car)
    with pytest.raises(InputError, match="L is below"):
        g.thickness(np.array([float(g.phase_of_height(0.5, car)) * 1.01]), car)
    with pytest.raises(InputError, match="L is below"):
        g.thickness(np.array([0.6 * 2 * math.pi / (8 * 0.4e-3) * 0.12]), car)  # beyond the pole side
    with pytest.raises(InputError):
        g.phase_of_height(0.9, car)


def test_oriented_chooses_positive_heights():
    car = _carrier(0.0)
    cal = _cal()
    h = np.zeros((40, 40))
    h[10:20, 10:20] = 3e-3
    for true_side in (1, -1):
        dphi = _cal(side=true_side).phase_of_height(h, car) + np.random.default_rng(0).normal(0, 0.01, h.shape)
        o = cal.oriented(dphi)
        assert o.side == true_side
        assert np.median(o.thickness(dphi, car)[10:20, 10:20]) == pytest.approx(3e-3, rel=1e-2)
    with pytest.raises(InputError):
        cal.oriented(np.full((4, 4), np.nan))


def test_to_dict_is_json():
    import json

    d = _cal().to_dict()
    assert json.loads(json.dumps(d))["kind"] == "geometry" and d["L_m"] == L and d["D_m"] == D


@pytest.mark.parametrize("direction", [math.pi / 2, 0.0, math.pi / 6, 0.8 * math.pi])
def test_rendered_lines_in_any_direction_recover_heights(direction):
    """Exact-geometry images, lines horizontal / vertical / oblique: heights within 0.03 mm RMS.

    0.8 pi is a carrier the detector reports with the opposite sign (its
    larger component is made positive): orientation from the data fixes it.
    """
    shape = (160, 160)
    ny, nx = shape
    cal_true = _cal(direction, side=-1, shape=shape)  # moire.synth puts the projector on the -carrier side
    fg = FringeGeometry(period_px=8.0, direction_rad=direction, pixel_size_m=PIX,
                        projector_angle_rad=math.atan(D / L), phase0_rad=0.4)
    car_true = _carrier(direction)
    cam = CameraModel(bits=16, read_noise=0.002, shot_noise=0.002, plane_texture=0.01, grain_texture=0.01,
                      grain_reflectance=0.9, illumination_gradient=0.2)
    Xg = (np.arange(nx) - cal_true.axis_x_px) * PIX
    Yg = (np.arange(ny) - cal_true.axis_y_px) * PIX
    # a 5 mm mound 20 px wide (sigma), off the optical axis, 3 sigma clear of the image edges
    h_plane = _bump(Xg[None, :], Yg[:, None], x0=0.1 * nx * PIX, y0=-0.08 * ny * PIX, R=0.008)
    kw = dict(phase_of_height=cal_true.phase_model(car_true), lateral_shift=cal_true.lateral_shift)
    ref = render(None, fg, cam, shape=shape, seed=5, **kw)
    img = render(h_plane, fg, cam, seed=5, **kw)
    car = detect_carrier(ref.image)
    assert car.period_px == pytest.approx(8.0, rel=5e-3)
    dphi = phase_difference(analytic_signal(img.image, car), analytic_signal(ref.image, car))
    assert np.abs(dphi).max() < math.pi  # 5 mm stays below one fringe here: no unwrapping needed
    cal = _cal(direction, shape=shape).oriented(dphi)
    (h,) = cal.to_plane(cal.thickness(dphi, car))
    inner = (slice(16, -16), slice(16, -16))  # away from the FFT's image edges
    err = (h - h_plane)[inner]
    rms = float(np.sqrt(np.nanmean(err**2)))
    assert rms < 0.03e-3, f"RMS {rms * 1e3:.4f} mm"
    # the bump's top is recovered, not just the flat part
    top = h_plane[inner] > 4e-3
    assert abs(float(np.nanmean(err[top]))) < 0.03e-3


def test_with_projector_side_states_the_side_along_the_carrier():
    car = _carrier(0.0)
    assert _cal().with_projector_side("-x", car).side == -1
    given = _cal().with_projector_side("+x", car)
    assert given.side == 1 and given.side_from == "given" and given.to_dict()["side_from"] == "given"
    with pytest.raises(InputError, match="along the fringe lines"):
        _cal().with_projector_side("+y", car)


def test_process_a_thin_mass_with_a_geometric_calibration(tmp_path):
    # QA: a 0.8 mm mass never reached the 0.3 rad the side is learned from, and was measured -0.56 mm
    # with exit 0 and no note (--projector-side was refused with --geometry-mm). Now it is noted, and
    # --projector-side gives the right sign
    import cv2

    from moire.cli import main
    from moire.movie import read_movie

    shape = (160, 160)
    ny, nx = shape
    cal_true = _cal(0.0, side=-1, shape=shape)  # moire.synth: the projector on the -carrier side (-x here)
    fg = FringeGeometry(period_px=8.0, direction_rad=0.0, pixel_size_m=PIX, projector_angle_rad=math.atan(D / L))
    car_true = _carrier(0.0)
    cam = CameraModel(bits=16, read_noise=0.002, shot_noise=0.002)
    kw = dict(phase_of_height=cal_true.phase_model(car_true), lateral_shift=cal_true.lateral_shift)
    Xg = (np.arange(nx) - cal_true.axis_x_px) * PIX
    h = 0.6e-3 * np.exp(-(Xg[None, :] ** 2 + Xg[:, None] ** 2) / (2 * 0.008**2))
    assert float(np.abs(cal_true.phase_of_height(h, car_true)).max()) < 0.3
    cv2.imwrite(str(tmp_path / "ref.png"), render(None, fg, cam, shape=shape, seed=5, **kw).image)
    (tmp_path / "movie").mkdir()
    for i, hh in enumerate((0 * h, h, h)):
        cv2.imwrite(str(tmp_path / "movie" / f"f{i}.png"), render(hh, fg, cam, seed=5, frame_seed=i, **kw).image)
    base = ["process", "--quiet", str(tmp_path / "movie"), f"--reference={tmp_path / 'ref.png'}",
            "--geometry-mm=800,120", f"--pixel-size-mm={PIX * 1e3}", "--fps=25", "--release-frame=1"]
    centre = (slice(70, 90), slice(70, 90))
    assert main(base + [f"-o={tmp_path / 'a.h5'}"]) == 0
    m = read_movie(tmp_path / "a.h5")
    assert "the projector's side was not learned" in str(m.attrs["notes"])
    assert np.nanmean(m.thickness[-1][centre]) < 0  # the default side: the wrong sign, said so
    assert main(base + ["--projector-side=-x", f"-o={tmp_path / 'b.h5'}"]) == 0
    m = read_movie(tmp_path / "b.h5")
    assert "not learned" not in str(m.attrs["notes"])
    assert np.nanmean(m.thickness[-1][centre]) == pytest.approx(np.mean(h[centre]), rel=0.15)


def test_a_wrong_projector_side_with_a_geometric_calibration_is_refused(tmp_path, capsys):
    # QA: --geometry-mm with the wrong --projector-side wrote a negative movie (scale -1.03), exit 0.
    # As with a plate, the first frame with a mass (0.3 rad) must come out thicker than the plane
    import cv2

    from moire.cli import main

    shape = (160, 160)
    nx = shape[1]
    cal_true = _cal(0.0, side=-1, shape=shape)  # the projector on the -x side
    fg = FringeGeometry(period_px=8.0, direction_rad=0.0, pixel_size_m=PIX, projector_angle_rad=math.atan(D / L))
    cam = CameraModel(bits=16, read_noise=0.002, shot_noise=0.002)
    kw = dict(phase_of_height=cal_true.phase_model(_carrier(0.0)), lateral_shift=cal_true.lateral_shift)
    Xg = (np.arange(nx) - cal_true.axis_x_px) * PIX
    h = 3e-3 * np.exp(-(Xg[None, :] ** 2 + Xg[:, None] ** 2) / (2 * 0.008**2))
    cv2.imwrite(str(tmp_path / "ref.png"), render(None, fg, cam, shape=shape, seed=5, **kw).image)
    (tmp_path / "movie").mkdir()
    for i, hh in enumerate((0 * h, h)):
        cv2.imwrite(str(tmp_path / "movie" / f"f{i}.png"), render(hh, fg, cam, seed=5, frame_seed=i, **kw).image)
    argv = ["process", "--quiet", str(tmp_path / "movie"), f"--reference={tmp_path / 'ref.png'}",
            "--geometry-mm=800,120", f"--pixel-size-mm={PIX * 1e3}", "--fps=25", "--projector-side=+x",
            f"-o={tmp_path / 'w.h5'}"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--projector-side makes the mass of frame 1 thinner than the plane" in err[0]
    assert not (tmp_path / "w.h5").exists()
