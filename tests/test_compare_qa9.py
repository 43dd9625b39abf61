"""compare: QA round 3 (qa9_compare.md) fixes, one test (or a few) per finding."""

import os

import numpy as np
import pytest

from compare.report import compare_movies, write_report
from moire.cli import main
from moire.movie import InputError, ThicknessMovie, read_movie

DX = 1e-3
X = -0.04 + (np.arange(200) + 0.5) * DX
Y = -0.05 + (np.arange(100) + 0.5) * DX
XX, YY = np.meshgrid(X, Y)


def cap(t, sx=0.0, sy=0.0, t_rest=1.0):
    """A round 12 mm cap (r = 2 cm) spreading into an elliptic 2.3 mm deposit centred 6 cm downslope,
    at rest from ``t_rest`` on; before t = 0 the cap at rest. ``sx``, ``sy``: a shift (m)."""
    s = min(max(t / t_rest, 0.0), 1.0)
    a, b = 0.02 + 0.04 * s, 0.02 + 0.015 * s
    h0 = 0.012 * 0.02 * 0.02 / (a * b)
    return np.clip(h0 * (1 - ((XX - 0.06 * s - sx) / a) ** 2 - ((YY - sy) / b) ** 2), 0.0, None)


def movie(kind, times, fn, valid=None):
    h = np.stack([fn(t) for t in times]).astype(np.float32)
    fields = {}
    if kind == "experiment":
        v = np.ones(h.shape, np.uint8) if valid is None else valid.astype(np.uint8)
        h = np.where(v == 1, h, np.nan).astype(np.float32)
        fields["valid"] = v
    attrs = {} if kind == "experiment" else {"time_to_rest_s": 1.0}
    return ThicknessMovie(h, np.asarray(times, float), X, Y, kind, 23.0, fields=fields, attrs=attrs)


T = np.round(np.arange(0, 1.6, 0.1), 10)


# --- F7: a report folder that holds the inputs ------------------------------------------------
def test_rewriting_a_report_folder_keeps_the_movies_it_holds(tmp_path):
    """QA F7: `moire compare A/experiment.h5 A/model.h5 -o A`, A the demo's folder (holds a
    scores.json), deleted both movies and everything else in A, exit 0."""
    a = tmp_path / "A"
    movie("experiment", T, cap).save(tmp_path / "experiment.h5")
    movie("simulation", T, lambda t: cap(t, 0.004, -0.002)).save(tmp_path / "model.h5")
    write_report(tmp_path / "experiment.h5", tmp_path / "model.h5", a)  # a report folder ...
    for name in ("experiment.h5", "model.h5"):  # ... holding the movies, as the demo's does
        os.replace(tmp_path / name, a / name)
    (a / "demo.json").write_text("{}\n")
    (a / "notes").mkdir()
    (a / "notes" / "run1.txt").write_text("sand batch 3\n")
    (a / "figures" / "stale.png").write_bytes(b"old")
    os.symlink("experiment.h5", a / "latest.h5")
    before = read_movie(a / "experiment.h5").thickness
    assert main(["compare", str(a / "experiment.h5"), str(a / "model.h5"), "-o", str(a),
                 "--time-offset-search-s", "0.2"]) == 0
    names = sorted(p.name for p in a.iterdir())
    assert names == ["demo.json", "experiment.h5", "figures", "index.html", "latest.h5", "model.h5", "notes",
                     "scores.json"]
    np.testing.assert_array_equal(read_movie(a / "experiment.h5").thickness, before)
    assert read_movie(a / "model.h5").kind == "simulation"
    assert (a / "notes" / "run1.txt").read_text() == "sand batch 3\n"
    assert os.readlink(a / "latest.h5") == "experiment.h5"
    # the report's own entries are replaced whole: a stale figure does not survive
    assert not (a / "figures" / "stale.png").exists() and (a / "figures" / "deposit.png").is_file()
    # nothing left beside it
    assert [p.name for p in tmp_path.iterdir()] == ["A"]
    # and the comparison itself is right: the model's (+4, -2) mm shift undone
    import json
    s = json.loads((a / "scores.json").read_text())
    assert s["alignment"]["shift_x_m"] == pytest.approx(-0.004, abs=1e-4)
    assert s["alignment"]["shift_y_m"] == pytest.approx(0.002, abs=1e-4)


def test_an_input_inside_the_reports_own_entries_is_refused(tmp_path, capsys):
    a = tmp_path / "A"
    a.mkdir()
    movie("experiment", T, cap).save(tmp_path / "e.h5")
    movie("simulation", T, cap).save(tmp_path / "m.h5")
    write_report(tmp_path / "e.h5", tmp_path / "m.h5", a)
    os.replace(tmp_path / "m.h5", a / "figures" / "m.h5")
    with pytest.raises(InputError, match="part of the report"):
        write_report(tmp_path / "e.h5", a / "figures" / "m.h5", a)
    assert (a / "figures" / "m.h5").is_file()


# --- F2: frames before the release -------------------------------------------------------------
def test_frames_before_the_release_are_not_paired_and_the_release_frame_is_aligned_on():
    """QA F2: an experiment at 25 fps from -0.2 s (the bare plane before the release, as `moire
    process` keeps it) against a model every 0.1 s: the flat -0.04 s frame was paired with the
    model's t = 0 cap and the translation read on it (noise 0.05 mm: shift (-12.6, -12.6) mm for a
    true (-5, +3) mm, deposit Jaccard 0.50)."""
    rng = np.random.default_rng(1)
    te = np.round(np.arange(-0.2, 1.3, 0.04), 10)
    tm = np.round(np.arange(0, 1.5, 0.1), 10)
    exp = movie("experiment", te, lambda t: (cap(t) if t >= 0 else 0 * XX) + rng.normal(0, 5e-5, XX.shape))
    for sx, sy in ((0.0, 0.0), (0.005, -0.003)):
        s = compare_movies(exp, movie("simulation", tm, lambda t: cap(t, sx, sy)))
        a = s["alignment"]
        assert a["frame_time_s"] == 0.0 and a["aligned_on_frame"] == "release"
        assert a["shift_x_m"] == pytest.approx(-sx, abs=1e-4) and a["shift_y_m"] == pytest.approx(-sy, abs=1e-4)
        # the first pair is the release with the release; no frame before it is scored
        assert (s["times"][0]["time_s"], s["times"][0]["model_time_s"]) == (0.0, 0.0)
        assert min(t["time_s"] for t in s["times"]) == 0.0
        assert s["contours"][0]["jaccard"] > 0.97
        assert abs(s["deposit"]["relative_error"]["runout_m"]) < 0.01


# --- F1: a time offset off the frame grid ------------------------------------------------------
def test_a_model_late_by_a_fraction_of_a_frame_scores_perfect():
    """QA F1: the same flow released 0.27 s late on the model's clock, frames every 0.1 s on both
    sides: the translation was read between the experiment's t = 0 and the model's nearest frame,
    0.03 s apart, and took the cap's 1.8 mm in that time (runout -1.4 %, deposit Jaccard 0.958)."""
    exp = movie("experiment", T, cap)
    model = movie("simulation", np.round(np.arange(0, 1.9, 0.1), 10), lambda t: cap(t - 0.27))
    s = compare_movies(exp, model, time_offset_search_s=1.0)
    a = s["alignment"]
    assert a["time_offset_s"] == pytest.approx(-0.27, abs=3e-3)
    assert abs(a["shift_x_m"]) < 0.1 * DX and abs(a["shift_y_m"]) < 0.1 * DX
    rel = s["deposit"]["relative_error"]
    for k in ("runout_m", "deposit_length_m", "deposit_width_m", "max_thickness_m"):
        assert rel[k] == pytest.approx(0.0, abs=1e-3), k
    assert s["contours"][0]["jaccard"] > 0.995
    assert s["profile"]["rmse_m"] < 2e-5


# --- F3: front_stop_s like for like -----------------------------------------------------------
def test_front_stop_leaves_out_the_experiments_unmeasured_pixels_on_the_models_side_too():
    """QA F3: identical movies but for an enclosed shadow over the last centimetre of the front's run
    (bare plane beyond, not reaching the border): the experiment's front stops when it enters the
    shadow (0.89 s here), the model's unmasked front 0.1 s later, and front_stop_s scored +11 %."""
    shadow = (XX > 0.103) & (XX < 0.118) & (np.abs(YY) < 0.02)
    valid = np.broadcast_to(~shadow, (T.size, *XX.shape))
    s = compare_movies(movie("experiment", T, cap, valid=valid), movie("simulation", T, cap))
    dep = s["deposit"]
    assert dep["experiment"]["front_stop_s"] < 0.95  # the shadow holds the measured front back
    assert dep["model"]["front_stop_s"] > 0.98  # the model's own front, all its cells
    assert dep["relative_error"]["front_stop_s"] == pytest.approx(0.0, abs=1e-9)
    for k in ("runout_m", "deposit_length_m", "volume_m3"):
        assert dep["relative_error"][k] == pytest.approx(0.0, abs=1e-9)
    # the shadow is an enclosed hole ending on bare plane: no edge, the figures compared like for like
    assert not dep["bounds"]["experiment"] and not dep["edges"]["experiment"]
    assert dep["model_in_field"]["front_stop_s"] == pytest.approx(dep["experiment"]["front_stop_s"], abs=1e-9)
    assert dep["model_in_field"]["runout_m"] == pytest.approx(dep["experiment"]["runout_m"], abs=1e-9)
    assert any("front's path" in n for n in s["notes"])


# --- F5: coordinates regular to float32 precision ----------------------------------------------
def test_coordinates_regular_to_float32_round_off_are_accepted():
    """QA F5: x = (arange(n, float32) + 0.5) * float32(dx) + x0, regular to a few 1e-5 of a cell,
    was refused as "not on a regular increasing grid" (rtol 1e-6)."""
    x32 = ((np.arange(X.size, dtype=np.float32) + np.float32(0.5)) * np.float32(DX) + np.float32(X[0] - DX / 2))
    y32 = ((np.arange(Y.size, dtype=np.float32) + np.float32(0.5)) * np.float32(DX) + np.float32(Y[0] - DX / 2))
    d = np.diff(x32.astype(np.float64))
    assert np.ptp(d) / DX > 1e-5  # the round-off the old rtol 1e-6 refused
    e = movie("experiment", T, cap)
    exp = ThicknessMovie(e.thickness, e.time, x32.astype(np.float64), y32.astype(np.float64), "experiment", 23.0,
                         fields=e.fields)
    s = compare_movies(exp, movie("simulation", T, cap))
    assert abs(s["alignment"]["shift_x_m"]) < 0.05 * DX and abs(s["alignment"]["shift_y_m"]) < 0.05 * DX
    assert s["contours"][0]["jaccard"] == pytest.approx(1.0, abs=1e-9)
    for k in ("runout_m", "deposit_length_m", "deposit_width_m"):
        assert s["deposit"]["relative_error"][k] == pytest.approx(0.0, abs=1e-6), k
    assert s["profile"]["rmse_m"] < 1e-6  # what 3e-5 of a cell of misplacement leaves
    # a grid that is really uneven is still refused, saying by how much
    xb = X.copy()
    xb[100:] += 0.2 * DX
    bad = ThicknessMovie(e.thickness, e.time, xb, Y, "experiment", 23.0, fields=e.fields)
    with pytest.raises(InputError, match=r"experiment x is not on a regular grid: .* 0\.2 of a cell from even"):
        compare_movies(bad, movie("simulation", T, cap))
    with pytest.raises(InputError, match="experiment x does not increase"):
        compare_movies(ThicknessMovie(e.thickness, e.time, np.r_[X[:50], X[49], X[51:]], Y, "experiment", 23.0,
                                      fields=e.fields), movie("simulation", T, cap))


# --- F8: deposit.model on the model's own grid -------------------------------------------------
def test_deposit_model_is_the_models_own_figures_on_its_own_grid():
    """QA F8: deposit.model was the model resampled (bilinear, moved) onto the experiment's grid:
    on the demo its maximum read 2.760 mm for the model file's own 2.789 mm, and the h max error
    carried that -1 % bias."""
    from moire.movie import deposit_figures

    dxm = 1.5e-3
    xm = -0.04 + (np.arange(134) + 0.5) * dxm
    ym = -0.05 + (np.arange(66) + 0.5) * dxm
    XM, YM = np.meshgrid(xm, ym)

    def cap_on(Xg, Yg, t, sx=0.0):
        s = min(max(t, 0.0), 1.0)
        a, b = 0.02 + 0.04 * s, 0.02 + 0.015 * s
        h0 = 0.012 * 0.02 * 0.02 / (a * b)
        # a peaked deposit (a cone's tip), which resampling between cell centres cuts
        r = np.sqrt(((Xg - 0.06 * s - sx) / a) ** 2 + (Yg / b) ** 2)
        return np.clip(h0 * (1 - r), 0.0, None)

    exp = movie("experiment", T, lambda t: cap_on(XX, YY, t))
    hm = np.stack([cap_on(XM, YM, t, sx=0.0006) for t in T]).astype(np.float32)
    model = ThicknessMovie(hm, T, xm, ym, "simulation", 23.0, attrs={"time_to_rest_s": 1.0})
    s = compare_movies(exp, model)
    a = s["alignment"]
    assert a["shift_x_m"] == pytest.approx(-0.0006, abs=2e-4) and abs(a["shift_y_m"]) < 2e-4
    own = deposit_figures(hm[-1], xm + a["shift_x_m"], ym + a["shift_y_m"], time_to_rest_s=1.0)
    got = s["deposit"]["model"]
    for k, v in own.items():
        assert got[k] == pytest.approx(v, rel=1e-12, abs=1e-15), k
    assert got["max_thickness_m"] == pytest.approx(float(hm[-1].max()), rel=1e-7)  # the file's own maximum
    # nothing the experiment lacks touches it: the relative errors are against these figures
    e = s["deposit"]["experiment"]
    assert s["deposit"]["relative_error"]["max_thickness_m"] == pytest.approx(
        got["max_thickness_m"] / e["max_thickness_m"] - 1, rel=1e-9)
    assert "model_in_field" not in s["deposit"]
    # with a rotation the model's own grid is not along the experiment's axes: the extended common grid
    r = compare_movies(exp, model, rotation=True)
    assert r["deposit"]["model"]["deposit_length_m"] == pytest.approx(own["deposit_length_m"], abs=2 * dxm)


# --- F12, F13: the offset search and the release translation chosen together ------------------
def test_a_model_ahead_of_the_experiment_is_found_with_its_shift():
    """QA F12: the model's t = 0 frame shows the flow 0.2 s on (true offset +0.2 s), shifted by
    (5, -3) mm: the search gave +0.117 s and (-11, 3) mm (the shift read at offset 0, between two
    moments of the flow, kept the search there), deposit Jaccard 0.865."""
    model = movie("simulation", np.round(np.arange(0, 1.4, 0.1), 10), lambda t: cap(t + 0.2, 0.005, -0.003))
    s = compare_movies(movie("experiment", T, cap), model, time_offset_search_s=1.0)
    a = s["alignment"]
    assert a["time_offset_s"] == pytest.approx(0.2, abs=3e-3)
    assert a["shift_x_m"] == pytest.approx(-0.005, abs=1e-4) and a["shift_y_m"] == pytest.approx(0.003, abs=1e-4)
    assert s["contours"][0]["jaccard"] > 0.995
    assert s["deposit"]["relative_error"]["runout_m"] == pytest.approx(0.0, abs=1e-3)


def test_the_offset_search_does_not_move_a_deposit_that_only_came_at_another_speed():
    """QA F13: the same release and the same deposit, reached at 1.3 s instead of 1.0 s: with the
    search the translation was re-read between the experiment's release and the model 0.18 s into
    its flow: shift -8 mm, runout -7.1 %, deposit Jaccard 0.823 (1.000 without the search)."""
    exp = movie("experiment", np.round(np.arange(0, 2.0, 0.1), 10), cap)
    for t_rest in (1.3, 0.8):
        model = movie("simulation", np.round(np.arange(0, 3.0, 0.1), 10), lambda t: cap(t, t_rest=t_rest))
        s = compare_movies(exp, model, time_offset_search_s=1.0)
        a = s["alignment"]
        assert abs(a["shift_x_m"]) < 0.1 * DX and abs(a["shift_y_m"]) < 0.1 * DX, t_rest
        assert s["contours"][0]["jaccard"] == pytest.approx(1.0, abs=1e-9)
        for k in ("runout_m", "deposit_length_m", "volume_m3"):
            assert s["deposit"]["relative_error"][k] == pytest.approx(0.0, abs=1e-9), (t_rest, k)
        assert s["deposit_difference_m"]["rear_m"] == pytest.approx(0.0, abs=1e-9)
        assert abs(a["time_offset_s"]) < 0.15  # a compromise between the two speeds, not a registration


# --- F11: the model's mass beyond the experiment's field ----------------------------------------
def test_the_translation_counts_the_models_mass_beyond_the_experiments_field():
    """QA F11: the camera's field starts 4 mm above the cap's rim; the model (a larger 1.5 mm grid)
    released 12 mm further up: the unmoved model was sampled on the field only, its part beyond
    lost, and the shift read 10.76 mm for 12 (deposit Jaccard 0.971, runout -0.7 %)."""
    xe = -0.024 + (np.arange(184) + 0.5) * DX
    xm = -0.12 + (np.arange(240) + 0.5) * 1.5e-3
    ym = -0.09 + (np.arange(120) + 0.5) * 1.5e-3

    def cap_on(xg, yg, t, sx=0.0):
        Xg, Yg = np.meshgrid(xg, yg)
        s = min(max(t, 0.0), 1.0)
        a, b = 0.02 + 0.04 * s, 0.02 + 0.015 * s
        return np.clip(0.012 * 4e-4 / (a * b) * (1 - ((Xg - 0.06 * s - sx) / a) ** 2 - (Yg / b) ** 2), 0, None)

    he = np.stack([cap_on(xe, Y, t) for t in T]).astype(np.float32)
    exp = ThicknessMovie(he, T, xe, Y, "experiment", 23.0, fields={"valid": np.ones(he.shape, np.uint8)})
    for sx in (-0.012, -0.008, 0.008):
        hm = np.stack([cap_on(xm, ym, t, sx) for t in T]).astype(np.float32)
        s = compare_movies(exp, ThicknessMovie(hm, T, xm, ym, "simulation", 23.0, attrs={"time_to_rest_s": 1.0}))
        assert s["alignment"]["shift_x_m"] == pytest.approx(-sx, abs=0.1 * DX), sx
        assert abs(s["alignment"]["shift_y_m"]) < 0.1 * DX
        assert s["contours"][0]["jaccard"] > 0.995
        assert s["deposit"]["relative_error"]["runout_m"] == pytest.approx(0.0, abs=2e-3)


# --- F10: the rear's error is a difference, not a relative error ----------------------------------
def test_the_rear_is_scored_by_its_difference_not_relative_to_a_position_near_zero():
    """QA F10: a model 10 % longer about the deposit's centre: rear 0.0072 m against 0.0016 m scored
    -78 % (a position measured from the release point, within mm of 0)."""
    exp = movie("experiment", T, cap)
    model = movie("simulation", T, lambda t: cap(t) if t < 1 else
                  np.clip(cap(t) * 0 + 0.012 * 4e-4 / (0.066 * 0.035)
                          * (1 - ((XX - 0.06) / 0.066) ** 2 - (YY / 0.035) ** 2), 0, None))
    s = compare_movies(exp, model, align_on="none")
    dep = s["deposit"]
    assert dep["relative_error"]["rear_m"] is None
    d = s["deposit_difference_m"]
    for k in ("rear_m", "runout_m", "deposit_length_m", "deposit_width_m"):
        assert d[k] == pytest.approx(dep["model"][k] - dep["experiment"][k], abs=0.51 * DX), k
    assert d["rear_m"] < -0.004 and d["runout_m"] > 0.004  # 6 mm further each way, to a cell
    assert dep["relative_error"]["deposit_length_m"] == pytest.approx(
        dep["model"]["deposit_length_m"] / dep["experiment"]["deposit_length_m"] - 1, abs=0.02)


# --- F9: the notes say what is so -----------------------------------------------------------------
def test_notes_for_an_empty_side_an_unknown_rest_and_a_far_offset():
    """QA F9: a model with no mass got "measured nan % of the model's release footprint"; a model file
    without time_to_rest_s "had not come to rest"; an experiment with no mass no note at all; and a
    deposit-only experiment at 10 s against a model of 0..1.2 s was refused with a search of 10 s
    that had been cut to 1.2 s."""
    exp = movie("experiment", T, cap)
    empty_model = movie("simulation", T, lambda t: 0 * XX)
    notes = compare_movies(exp, empty_model)["notes"]
    assert not any("nan" in n for n in notes)
    assert any("the model has no mass above 0.5 mm" in n for n in notes)
    assert any("the model's last frame (t = 1.5 s) shows no mass" in n for n in notes)
    no_rest = movie("simulation", T, cap)
    no_rest = ThicknessMovie(no_rest.thickness, T, X, Y, "simulation", 23.0)  # no time_to_rest_s
    notes = compare_movies(exp, no_rest)["notes"]
    assert any("or its file does not say (no time_to_rest_s)" in n for n in notes)
    nan_rest = ThicknessMovie(no_rest.thickness, T, X, Y, "simulation", 23.0, attrs={"time_to_rest_s": float("nan")})
    notes = compare_movies(exp, nan_rest)["notes"]  # what the simulator writes when it never came to rest
    assert any("had not come to rest" in n for n in notes) and not any("does not say" in n for n in notes)
    notes = compare_movies(movie("experiment", T, lambda t: 0 * XX), movie("simulation", T, cap))["notes"]
    assert any("the experiment's last frame (t = 1.5 s) shows no mass" in n for n in notes)
    # a deposit-only experiment, one frame at 10 s; the model stopped at rest at 1.2 s
    dep_only = movie("experiment", [10.0], lambda t: cap(2.0))
    s = compare_movies(dep_only, movie("simulation", np.round(np.arange(0, 1.3, 0.1), 10), cap),
                       time_offset_search_s=10.0)
    assert s["alignment"]["time_offset_s"] >= 10.0 - 1.2 - 0.05  # a model frame at rest paired with 10 s
    assert s["contours"][0]["jaccard"] == pytest.approx(1.0, abs=1e-9)


# --- F14: front_stop_s from frames of any sampling --------------------------------------------------
def test_front_stop_does_not_depend_on_the_sampling_when_the_front_stops_between_frames():
    """QA F14: the same flow coming to rest at 0.92 s: 0.910 s from frames every 0.04 s, 0.950 s
    every 0.1 s (the last interval's mean speed counted the time at rest), +4.4 %."""
    from compare.metrics import front_stop_time

    for t_rest in (0.92, 0.95, 0.97, 1.0):
        front = lambda t: 0.04 + 0.21 * np.clip(t, 0, t_rest)  # noqa: E731  (m; 0.21 m/s, then at rest)
        truth = t_rest - 1e-3 / 0.21
        for dt in (0.04, 0.1, 0.25):
            tt = np.round(np.arange(0, int(round(2 / dt)) + 1) * dt, 10)
            assert front_stop_time(tt, front(tt), 1e-3) == pytest.approx(truth, abs=1e-9), (t_rest, dt)
    # a front that slows down over its last intervals: never later than the interval's mean speed gives
    t = np.arange(6) * 0.5
    f = np.array([0.0, 0.2, 0.3, 0.34, 0.35, 0.35])
    assert 1.5 < front_stop_time(t, f, 1e-3) <= 1.5 + 0.5 * (0.01 - 1e-3) / 0.01
