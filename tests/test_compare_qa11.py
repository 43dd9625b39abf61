"""compare and the movie reader (QA qa11): movies written by xarray (F5), ...

The movies are analytic, written here with their ground truth (an elliptical mound of known
thickness), not by the project's own writer where the finding is about other tools' files.
"""

import numpy as np
import pytest

from compare.report import _rest_time
from moire.movie import InputError, iter_frames, read_movie


def grid(x0, x1, dx):
    return x0 + (np.arange(int(round((x1 - x0) / dx))) + 0.5) * dx


def mound(x, y, t, sx=0.0, sy=0.0):
    """An elliptical mound h = H (1 - q)^1.5 growing from 4 x 4 cm to 8 x 5 cm by 1 s (m)."""
    s = min(t, 1.0)
    a, b = 0.02 + 0.02 * s, 0.02 + 0.005 * s
    X, Y = np.meshgrid(x - sx - 0.02 * s, y - sy)
    q = (X / a) ** 2 + (Y / b) ** 2
    return 8e-3 * 4e-4 / (a * b) * np.clip(1 - q, 0, None) ** 1.5


# --- F5: a movie written by xarray (h5netcdf) -----------------------------------------------------
XS, YS = grid(-0.05, 0.09, 2e-3), grid(-0.04, 0.04, 2e-3)
TS = np.round(np.arange(0, 6) * 0.2, 10)


def xarray_movie(path, encoding=None, **attrs):
    xr = pytest.importorskip("xarray")
    h = np.stack([mound(XS, YS, t) for t in TS]).astype(np.float32)
    xr.Dataset({"thickness": (("time", "y", "x"), h, {"units": "m", "long_name": "thickness"})},
               coords={"time": ("time", TS, {"units": "s", "long_name": "time since release"}),
                       "x": ("x", XS, {"units": "m", "long_name": "x"}), "y": ("y", YS, {"units": "m", "long_name": "y"})},
               attrs={"kind": "simulation", "angle_deg": 23.0, "software_version": "xarray", "parameters": "{}",
                      **attrs}).to_netcdf(path, engine="h5netcdf", encoding=encoding)
    return h


def test_a_movie_written_by_xarray_is_read_with_its_numeric_attributes(tmp_path):
    import h5py

    p = tmp_path / "xr.h5"
    h = xarray_movie(p, time_to_rest_s=1.0, complete=np.uint8(1))
    with h5py.File(p, "r") as f:  # what h5netcdf stores: 1-element arrays
        assert np.asarray(f.attrs["angle_deg"]).shape == (1,)
        assert np.asarray(f.attrs["complete"]).shape == (1,)
    m = read_movie(p)
    assert m.angle_deg == 23.0
    assert m.attrs["time_to_rest_s"] == 1.0 and _rest_time(m) == 1.0
    np.testing.assert_array_equal(m.thickness, h)
    np.testing.assert_array_equal(m.time, TS)
    # a file that says it is incomplete in that form is refused as such, not as "not 1 or 0"
    q = tmp_path / "xr_incomplete.h5"
    xarray_movie(q, complete=np.uint8(0), error="stopped at 0.6 s")
    with pytest.raises(InputError, match="incomplete .stopped at 0.6 s"):
        read_movie(q)
    assert read_movie(q, allow_incomplete=True).angle_deg == 23.0


def test_a_cf_packed_thickness_is_unpacked_and_an_offset_is_refused_by_name(tmp_path):
    p = tmp_path / "packed.h5"
    h = xarray_movie(p, encoding={"thickness": {"dtype": "int16", "scale_factor": 1e-5, "add_offset": 0.0,
                                                "_FillValue": -32768}})
    m = read_movie(p)
    # stored in steps of 0.01 mm: read back within half a step (it read 8.0e+02 m, refused as "in mm?")
    assert float(np.nanmax(h)) == pytest.approx(8e-3, rel=0.01)
    assert np.max(np.abs(m.thickness - h)) <= 0.5e-5 * (1 + 1e-3)
    t, h0 = next(iter_frames(p))
    assert np.max(np.abs(h0 - h[0])) <= 0.5e-5 * (1 + 1e-3)
    q = tmp_path / "offset.h5"
    xarray_movie(q, encoding={"thickness": {"dtype": "int16", "scale_factor": 1e-5, "add_offset": 1e-3,
                                            "_FillValue": -32768}})
    with pytest.raises(InputError, match="thickness is packed .CF scale_factor 1e-05, add_offset 0.001"):
        read_movie(q)


# --- F4: the rotation search's bound --------------------------------------------------------------
def long_mound(x, y, t, sx=0.0, sy=0.0, rot_deg=0.0):
    """An elongated mound (10 x 5 cm by 1 s, at rest after) released at (sx, sy), rotated by rot_deg
    about it (m)."""
    s = min(t, 1.0)
    a, b = 0.02 + 0.03 * s, 0.02 + 0.005 * s
    X, Y = np.meshgrid(x - sx, y - sy)
    c, si = np.cos(np.radians(rot_deg)), np.sin(np.radians(rot_deg))
    Xr, Yr = c * X + si * Y, -si * X + c * Y
    q = ((Xr - 0.03 * s) / a) ** 2 + (Yr / b) ** 2
    return 8e-3 * 4e-4 / (a * b) * np.clip(1 - q, 0, None) ** 1.5


def rotated_pair(rot_deg):
    from moire.movie import ThicknessMovie

    t = np.round(np.arange(0, 8) * 0.2, 10)
    xm, ym = grid(-0.04, 0.12, 2e-3), grid(-0.05, 0.05, 2e-3)
    xe, ye = grid(-0.035, 0.115, 1.5e-3), grid(-0.045, 0.045, 1.5e-3)
    model = ThicknessMovie(np.stack([long_mound(xm, ym, s) for s in t]).astype(np.float32), t, xm, ym,
                           "simulation", 23.0, attrs={"time_to_rest_s": 1.0})
    exp = ThicknessMovie(np.stack([long_mound(xe, ye, s, 1e-3, 1e-3, rot_deg) for s in t]).astype(np.float32),
                         t, xe, ye, "experiment", 23.0)
    return exp, model


def test_a_rotation_at_the_bound_of_the_search_is_noted_and_the_bound_can_be_widened():
    from compare.report import compare_movies

    exp, model = rotated_pair(6.0)
    s = compare_movies(exp, model, rotation=True)
    # the search's default bound, +-3 deg: the rotation found is the bound, and a note says so
    assert np.degrees(s["alignment"]["rotation_rad"]) == pytest.approx(3.0, abs=0.02)
    assert s["contours"][0]["jaccard"] < 0.95
    assert any("rotation found, +3 deg, is at the bound of the range searched (+-3 deg)" in n for n in s["notes"])
    # widened, the camera's 6 deg is found, the deposit overlaps, no note
    s = compare_movies(exp, model, rotation=True, max_rotation_deg=8.0)
    assert np.degrees(s["alignment"]["rotation_rad"]) == pytest.approx(6.0, abs=0.1)
    assert s["contours"][0]["jaccard"] > 0.99
    assert s["deposit"]["relative_error"]["deposit_width_m"] == pytest.approx(0.0, abs=1e-9)
    assert not any("rotation found" in n for n in s["notes"])
    # a rotation inside the bound: no note
    s = compare_movies(*rotated_pair(2.0), rotation=True)
    assert np.degrees(s["alignment"]["rotation_rad"]) == pytest.approx(2.0, abs=0.1)
    assert not any("rotation found" in n for n in s["notes"])
    with pytest.raises(InputError, match="rotation search bound must be > 0 and at most 45 deg"):
        compare_movies(exp, model, rotation=True, max_rotation_deg=0.0)


def test_a_rotation_bound_alone_asks_for_the_rotation_search(tmp_path, capsys):
    """`--max-rotation-deg D` without `--rotation` was silently ignored: no rotation fitted."""
    import json

    from moire.cli import main

    exp, model = rotated_pair(6.0)
    exp.save(tmp_path / "exp.h5")
    model.save(tmp_path / "model.h5")
    assert main(["compare", str(tmp_path / "exp.h5"), str(tmp_path / "model.h5"), "-o", str(tmp_path / "rep"),
                 "--max-rotation-deg", "8"]) == 0
    capsys.readouterr()
    s = json.loads((tmp_path / "rep" / "scores.json").read_text())
    assert np.degrees(s["alignment"]["rotation_rad"]) == pytest.approx(6.0, abs=0.1)


def test_the_compare_help_gives_the_rotation_bound(capsys):
    from moire.cli import main

    with pytest.raises(SystemExit):
        main(["compare", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--max-rotation-deg D" in out and "(default 3, at most 45)" in out


# --- F2: a movie that ends while its flow still moves ---------------------------------------------
def mound_pair(t_exp, t_model, rest_model):
    from moire.movie import ThicknessMovie

    xm, ym = grid(-0.04, 0.12, 2e-3), grid(-0.05, 0.05, 2e-3)
    xe, ye = grid(-0.035, 0.115, 1e-3), grid(-0.045, 0.045, 1e-3)
    model = ThicknessMovie(np.stack([long_mound(xm, ym, s) for s in t_model]).astype(np.float32), t_model, xm, ym,
                           "simulation", 23.0, attrs={"time_to_rest_s": rest_model})
    exp = ThicknessMovie(np.stack([long_mound(xe, ye, s, 1e-3, -1e-3) for s in t_exp]).astype(np.float32),
                         t_exp, xe, ye, "experiment", 23.0)
    return exp, model


MOVING = {"front_stop_s": "lower", "runout_m": "lower", "deposit_length_m": "lower", "deposit_width_m": "lower",
          "max_thickness_m": "upper"}


@pytest.mark.parametrize("short", ["experiment", "model"])
def test_a_movie_ending_while_its_flow_moves_gives_bounds_not_deposit_errors(short):
    from compare.report import compare_movies

    long_t, short_t = np.round(np.arange(15) * 0.1, 10), np.round(np.arange(16) * 0.04, 10)  # to 1.4 s, to 0.6 s
    if short == "experiment":  # the camera's buffer ends at 0.6 s; the model at rest from 1 s
        exp, model = mound_pair(short_t, long_t, 1.0)
    else:  # the model's t_end_s 0.6 s, not at rest (NaN); the camera to 1.4 s
        exp, model = mound_pair(long_t, np.round(np.arange(7) * 0.1, 10), float("nan"))
    s = compare_movies(exp, model)
    dep = s["deposit"]
    # a perfect model, found to the 1 mm of the shift
    assert s["alignment"]["shift_x_m"] == pytest.approx(1e-3, abs=5e-5)
    assert s["alignment"]["shift_y_m"] == pytest.approx(-1e-3, abs=5e-5)
    # the short side's last frame is no deposit: the front is 2.6 cm short of its final 8 cm (it scored
    # runout +38.5 % / -27.8 %, length +24.2 % / -19.5 %, h max -30.2 % / +42.6 %, deposit Jaccard 0.656)
    side = "model" if short == "model" else "experiment"
    other = "experiment" if short == "model" else "model"
    def front(t, sx):  # the 0.5 mm outline's downslope end (m)
        a, b = 0.02 + 0.03 * t, 0.02 + 0.005 * t
        return sx + 0.03 * t + a * np.sqrt(1 - (0.5e-3 / (8e-3 * 4e-4 / (a * b))) ** (2 / 3))

    assert dep[side]["runout_m"] == pytest.approx(front(0.6, 1e-3 if side == "experiment" else 0.0), abs=1.5e-3)
    assert dep[other]["runout_m"] == pytest.approx(front(1.0, 1e-3 if other == "experiment" else 0.0), abs=1.5e-3)
    assert dep["bounds"][side] == MOVING and dep["bounds"][other] == {}
    for k in MOVING:
        assert dep["relative_error"][k] is None, k
    assert dep["relative_error"]["volume_m3"] == pytest.approx(0.0, abs=2e-3)  # conserved: still scored
    assert s["deposit_difference_m"]["runout_m"] is None
    assert all(c["jaccard"] is None and c["hausdorff_m"] is None for c in s["contours"])
    assert s["profile"] == {"rmse_m": None, "max_error_m": None}
    assert any(n.startswith(f"the {side}'s front was still moving") and "is no deposit: its "
               "runout_m, deposit_length_m, deposit_width_m are lower bounds and its max_thickness_m an upper "
               "bound" in n for n in s["notes"])
    assert any(f"the {side}'s last frame is no deposit and the two last frames are at different times" in n
               for n in s["notes"])
    # the matched frames still say the model is perfect
    last = [t for t in s["times"] if t["time_s"] == pytest.approx(0.6)][0]
    assert last["jaccard"] > 0.98
    assert last["front_x_m"]["model"] == pytest.approx(last["front_x_m"]["experiment"], abs=1e-3)


def test_both_movies_ending_at_rest_or_at_the_same_time_score_their_last_frames():
    from compare.report import compare_movies

    s = compare_movies(*mound_pair(np.round(np.arange(36) * 0.04, 10), np.round(np.arange(15) * 0.1, 10), 1.0))
    dep = s["deposit"]
    assert dep["bounds"] == {"experiment": {}, "model": {}}
    for k in ("runout_m", "deposit_length_m", "deposit_width_m"):
        assert dep["relative_error"][k] == pytest.approx(0.0, abs=0.02), k
    assert s["contours"][0]["jaccard"] > 0.95

    # both movies end at 0.6 s, still moving: their last frames are the same moment, compared as such
    # (the front's arrest alone a bound on both sides)
    t = np.round(np.arange(7) * 0.1, 10)
    s = compare_movies(*mound_pair(t, t, float("nan")))
    dep = s["deposit"]
    assert dep["bounds"] == {"experiment": {"front_stop_s": "lower"}, "model": {"front_stop_s": "lower"}}
    for k in ("runout_m", "deposit_length_m", "deposit_width_m"):
        assert dep["relative_error"][k] == pytest.approx(0.0, abs=0.02), k
    assert s["contours"][0]["jaccard"] > 0.95
    assert not any("no deposit" in n for n in s["notes"])


# --- F3: an unmeasured band across the deposit ----------------------------------------------------
def banded_pair(x0, x1):
    """The mound pair at rest from 1 s, the experiment unmeasured (valid 0, NaN) over x0 < x < x1 (m)
    across the whole field, in every frame (a beam across the camera's view)."""
    exp, model = mound_pair(np.round(np.arange(36) * 0.04, 10), np.round(np.arange(15) * 0.1, 10), 1.0)
    band = (exp.x > x0) & (exp.x < x1)
    valid = np.ones(exp.thickness.shape, np.uint8)
    valid[:, :, band] = 0
    h = np.where(valid == 1, exp.thickness, np.nan).astype(np.float32)
    from moire.movie import ThicknessMovie

    return ThicknessMovie(h, exp.time, exp.x, exp.y, "experiment", 23.0, fields={"valid": valid}), model


def test_a_band_across_the_deposit_does_not_cut_the_front_measured_beyond_it():
    from compare.report import compare_movies

    s = compare_movies(*banded_pair(0.045, 0.055))
    dep = s["deposit"]
    # the deposit runs from -0.02 to 0.072 m, its peak at 0.03: the band cuts it in two, its front beyond is
    # measured, on bare plane
    assert dep["experiment"]["runout_m"] == pytest.approx(0.072, abs=1.5e-3)
    assert dep["edges"]["experiment"] == [] and dep["bounds"]["experiment"] == {}  # was ['x_max'], 4 bounds
    for k in ("runout_m", "deposit_length_m", "deposit_width_m", "volume_m3"):
        assert dep["relative_error"][k] == pytest.approx(0.0, abs=0.01), k
    assert dep["relative_error"]["front_stop_s"] is not None
    # fronts at the edge only while the front is under the band (0.045-0.055 m: 0.48 to 0.68 s)
    at_edge = [t["time_s"] for t in s["times"] if t["front_at_edge"]["experiment"]]
    assert at_edge == pytest.approx(np.round(np.arange(12, 18) * 0.04, 10))  # was every frame from 0.48 s on
    assert not any("reaches the edge" in n for n in s["notes"])


def test_a_sliver_of_the_front_past_a_band_still_marks_the_edge():
    from compare.report import compare_movies

    s = compare_movies(*banded_pair(0.066, 0.0695))
    dep = s["deposit"]
    # what lies past the band holds under 1 % of the deposit: not measured as part of it, so the body's
    # front at the band, with mass past it, is a lower bound
    assert dep["experiment"]["runout_m"] == pytest.approx(0.066, abs=1.5e-3)
    assert "x_max" in dep["edges"]["experiment"]
    assert dep["bounds"]["experiment"]["runout_m"] == "lower" and dep["relative_error"]["runout_m"] is None


# --- F6: a speck beside the thickest pixel ---------------------------------------------------------
def specked_pair(cells):
    """The mound pair at rest from 1 s, the experiment's pixels ``cells`` ((drow, dcol) from its last
    frame's thickest pixel) unmeasured in every frame."""
    from moire.movie import ThicknessMovie

    exp, model = mound_pair(np.round(np.arange(36) * 0.04, 10), np.round(np.arange(15) * 0.1, 10), 1.0)
    j, i = np.unravel_index(np.argmax(exp.thickness[-1]), exp.thickness.shape[1:])
    valid = np.ones(exp.thickness.shape, np.uint8)
    for a, b in cells:
        valid[:, j + a, i + b] = 0
    h = np.where(valid == 1, exp.thickness, np.nan).astype(np.float32)
    return ThicknessMovie(h, exp.time, exp.x, exp.y, "experiment", 23.0, fields={"valid": valid}), model


def test_a_speck_beside_the_thickest_pixel_does_not_cut_the_maximum():
    from compare.report import compare_movies

    ring = [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1) if (a, b) != (0, 0)]
    for cells in ([(0, 1)], ring):  # one dead pixel beside it; the 8 round it
        s = compare_movies(*specked_pair(cells))
        dep = s["deposit"]
        assert dep["edges"]["experiment"] == [] and dep["bounds"]["experiment"] == {}  # was ['peak'], h max lower
        # the thickest pixel is measured: 2.56 mm of the analytic summit, the model's within 0.5 %
        assert dep["experiment"]["max_thickness_m"] == pytest.approx(8e-3 * 4e-4 / (0.05 * 0.025), rel=0.01)
        assert dep["relative_error"]["max_thickness_m"] == pytest.approx(0.0, abs=0.005)
        assert not any("thickest cell" in n for n in s["notes"])
    # a glare of 5 x 5 pixels beside the summit may hide a thicker cell: the maximum stays a lower bound
    glare = [(a, b) for a in range(-2, 3) for b in range(1, 6)]
    dep = compare_movies(*specked_pair(glare))["deposit"]
    assert "peak" in dep["edges"]["experiment"] and dep["bounds"]["experiment"]["max_thickness_m"] == "lower"
    assert dep["relative_error"]["max_thickness_m"] is None


# --- F8: 2-D coordinate datasets -------------------------------------------------------------------
def test_meshgrid_coordinates_are_refused_in_one_line(tmp_path):
    import h5py

    h = np.stack([mound(XS, YS, t) for t in TS]).astype(np.float32)
    X, Y = np.meshgrid(XS, YS)
    for name, (x, y, t) in {"x": (X, YS, TS), "y": (XS, Y, TS), "time": (XS, YS, TS[:, None])}.items():
        p = tmp_path / f"{name}2d.h5"
        with h5py.File(p, "w") as f:
            f.attrs.update(kind="experiment", angle_deg=23.0, software_version="other", parameters="{}")
            for k, v in (("thickness", h), ("time", t), ("x", x), ("y", y)):
                f.create_dataset(k, data=v).attrs["units"] = "s" if k == "time" else "m"
        # was a TypeError traceback from the thickness check (exit 1)
        with pytest.raises(InputError, match=f"^{name} must be a 1-D coordinate dataset, got shape "
                                             f"\\({', '.join(map(str, np.shape({'x': x, 'y': y, 'time': t}[name])))}\\)"):
            read_movie(p)


# --- F7: the centre line is the release axis --------------------------------------------------------
def test_the_profile_is_read_along_the_release_axis_when_the_experiments_origin_is_off_it():
    from compare.report import compare_movies
    from moire.movie import ThicknessMovie

    t = np.round(np.arange(15) * 0.1, 10)
    sx, sy = 0.02, -0.0155  # the release in the experiment's coordinates (another tool's origin)
    xm, ym = grid(-0.04, 0.12, 1e-3), grid(-0.0505, 0.0505, 1e-3)  # moved, on the experiment's cells
    xe, ye = grid(-0.02, 0.13, 1e-3), grid(-0.06, 0.03, 1e-3)
    model = ThicknessMovie(np.stack([1.1 * long_mound(xm, ym, s) for s in t]).astype(np.float32), t, xm, ym,
                           "simulation", 23.0, attrs={"time_to_rest_s": 1.0})  # 10 % thicker everywhere
    exp = ThicknessMovie(np.stack([long_mound(xe, ye, s, sx, sy) for s in t]).astype(np.float32), t, xe, ye,
                         "experiment", 23.0)
    s = compare_movies(exp, model)
    assert s["alignment"]["shift_x_m"] == pytest.approx(sx, abs=1e-4)
    assert s["alignment"]["shift_y_m"] == pytest.approx(sy, abs=1e-4)
    # along the axis the error is a tenth of the experiment's thickness there
    h_axis = long_mound(xe, np.array([sy]), 1.0, sx, sy)[0]
    span = np.flatnonzero(h_axis > 0.5e-3)
    d = 0.1 * h_axis[span[0]: span[-1] + 1]
    assert s["profile"]["rmse_m"] == pytest.approx(np.sqrt(np.mean(d ** 2)), rel=0.01)  # was 15.5 mm off it
    assert s["profile"]["max_error_m"] == pytest.approx(d.max(), rel=0.01)
    last = s["times"][-1]
    assert last["profile_rmse_m"] == pytest.approx(np.sqrt(np.mean(d ** 2)), rel=0.01)


# --- F1: the front's arrest does not depend on where the camera's pixels fall ---------------------
def easing_mound(x, y, t, sx=0.0):
    """:func:`long_mound` whose growth eases out to rest at 1 s (s = 1 - (1 - t)^2): a front that
    decelerates smoothly, as the paper's do."""
    s = 1.0 - (1.0 - min(max(t, 0.0), 1.0)) ** 2
    return long_mound(x, y, s, sx)


def easing_front(t):
    """The 0.5 mm outline's downslope end of :func:`easing_mound` (m)."""
    s = 1.0 - (1.0 - np.clip(t, 0.0, 1.0)) ** 2
    a, b = 0.02 + 0.03 * s, 0.02 + 0.005 * s
    return 0.03 * s + a * np.sqrt(1 - (0.5e-3 / (8e-3 * 4e-4 / (a * b))) ** (2 / 3))


def test_the_fronts_arrest_of_a_perfect_model_does_not_depend_on_the_cameras_sub_pixel_position():
    from compare.report import compare_movies
    from moire.movie import ThicknessMovie

    tm, te = np.round(np.arange(15) * 0.1, 10), np.round(np.arange(36) * 0.04, 10)  # scene default; 25 fps
    xm, ym = grid(-0.039, 0.12, 1.5e-3), grid(-0.0495, 0.0495, 1.5e-3)
    model = ThicknessMovie(np.stack([easing_mound(xm, ym, s) for s in tm]).astype(np.float32), tm, xm, ym,
                           "simulation", 23.0, attrs={"time_to_rest_s": 1.0})
    xe, ye = grid(-0.035, 0.115, 1e-3), grid(-0.045, 0.045, 1e-3)
    # truth: the continuous front comes within one camera pixel (1 mm) of its last position at 0.857 s
    tt = np.linspace(0.0, 1.0, 100001)
    truth = tt[np.flatnonzero(easing_front(1.0) - easing_front(tt) > 1e-3)[-1] + 1]
    assert truth == pytest.approx(0.857, abs=1e-3)
    stops, errors = [], []
    for sx in (0.0, 0.25e-3, 0.5e-3, 0.75e-3):  # the same flow, a quarter pixel further each time
        exp = ThicknessMovie(np.stack([easing_mound(xe, ye, s, sx) for s in te]).astype(np.float32), te, xe, ye,
                             "experiment", 23.0)
        s = compare_movies(exp, model)
        assert s["alignment"]["shift_x_m"] == pytest.approx(sx, abs=1e-4)
        stops.append(s["deposit"]["experiment"]["front_stop_s"])
        errors.append(s["deposit"]["relative_error"]["front_stop_s"])
    # the experiment's arrest within 0.2 % of the truth at every shift (it was 0.880 / 0.840 s), and the
    # perfect model's error the same at every shift, within 0.5 % (it was -5.3 % / +1.2 %; -1.8 % with the
    # sub-cell front alone: the model's 0.1 s frames, through which the approach at the larger of two mean
    # speeds placed the decelerating front's arrest early)
    assert np.max(np.abs(np.array(stops) / truth - 1)) < 0.002
    assert np.ptp(errors) < 0.002 and np.max(np.abs(errors)) < 0.005


def test_a_decelerating_fronts_arrest_does_not_depend_on_the_frame_interval():
    from compare.metrics import front_stop_time

    tt = np.linspace(0.0, 1.0, 100001)
    for tol in (1e-3, 1.5e-3):
        truth = tt[np.flatnonzero(easing_front(1.0) - easing_front(tt) > tol)[-1] + 1]
        for dt in (0.02, 0.04, 0.1):  # the max-speed rule alone: -0.2, -0.3, -2.1 % (1 mm)
            t = np.round(np.arange(0, int(round(1.6 / dt)) + 1) * dt, 10)
            assert front_stop_time(t, easing_front(t), tol) == pytest.approx(truth, rel=0.002), (tol, dt)


def test_spelled_out_length_units_are_read(tmp_path):
    """QA qa11 (noticed): "mm" and "micrometre" were read, "millimetre" and "centimetre" refused."""
    xr = pytest.importorskip("xarray")
    h = np.stack([mound(XS, YS, t) for t in TS])
    for unit, k in (("millimetre", 1e3), ("millimeters", 1e3), ("centimetre", 1e2)):
        p = tmp_path / f"{unit}.h5"
        xr.Dataset({"thickness": (("time", "y", "x"), (h * k).astype(np.float32), {"units": unit})},
                   coords={"time": ("time", TS, {"units": "s"}), "x": ("x", XS * k, {"units": unit}),
                           "y": ("y", YS * k, {"units": unit})},
                   attrs={"kind": "experiment", "angle_deg": 23.0, "parameters": "{}"}).to_netcdf(p, engine="h5netcdf")
        m = read_movie(p)
        np.testing.assert_allclose(m.thickness, h, rtol=1e-6, atol=1e-12)
        np.testing.assert_allclose(m.x, XS, rtol=1e-12)
