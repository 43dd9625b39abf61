"""QA qa10_compare F8, F11, F14: the front's arrest of a front still moving at the end of a movie, frames
without a front, and the maximum of a flat-topped deposit that fills the field's width.

The movies are written here from analytic flows whose figures are known: an elliptic paraboloid of
6 cm3 released at the origin, spreading and moving downslope until ``t_rest`` and frozen from then on
(its 0.5 mm outline's front moves at 0.0518 / t_rest m/s when it stops), and a flume flow uniform
across the field with a flat top.
"""

import math

import numpy as np
import pytest

from compare.metrics import MOVING_FIGURES, deposit_edges, front_stop_time
from compare.report import compare_movies
from moire.movie import ThicknessMovie

VOLUME = 6e-6  # m3
CONTOUR = 5e-4  # m


def grid(x0, x1, y0, y1, d):
    nx, ny = int(round((x1 - x0) / d)), int(round((y1 - y0) / d))
    return x0 + (np.arange(nx) + 0.5) * d, y0 + (np.arange(ny) + 0.5) * d


def _state(t, t_rest):
    s = min(max(t / t_rest, 0.0), 1.0)
    a, b, xc = 0.02 + 0.03 * s, 0.02 + 0.01 * s, 0.03 * s  # semi-axes and centre, m
    return a, b, xc, 2 * VOLUME / (np.pi * a * b)


def mound(x, y, t, t_rest):
    a, b, xc, hmax = _state(t, t_rest)
    X, Y = np.meshgrid(x, y)
    return hmax * np.clip(1 - ((X - xc) / a) ** 2 - (Y / b) ** 2, 0.0, None)


def outline_front(t, t_rest):
    """x of the 0.5 mm outline's front, m."""
    a, _, xc, hmax = _state(t, t_rest)
    return xc + a * math.sqrt(1 - CONTOUR / hmax)


def _speed(t_rest):
    return (outline_front(t_rest, t_rest) - outline_front(t_rest - 1e-5, t_rest)) / 1e-5


def arrival(t_rest, cell):
    """When the outline's front comes within a cell of its rest position (it moves at its speed at rest), s."""
    return t_rest - cell / _speed(t_rest)


def cell_time(t_rest, cell):
    """Time the front takes to cross a cell as it stops, s: fronts step by whole cells, so the arrest is
    known to about this."""
    return cell / _speed(t_rest)


def movie(frames, t, x, y, kind, **attrs):
    fields = {"valid": np.isfinite(frames).astype(np.uint8)} if kind == "experiment" else {}
    return ThicknessMovie(np.asarray(frames, np.float32), np.asarray(t, np.float64), x, y, kind, 23.0,
                          fields=fields, attrs=attrs)


XE, YE = grid(-0.04, 0.12, -0.045, 0.045, 1e-3)  # the camera: 1 mm pixels
XM, YM = grid(-0.05, 0.13, -0.05, 0.05, 1.5e-3)  # the model: 1.5 mm cells, a larger plane


def mounds(x, y, t, t_rest):
    return np.stack([mound(x, y, tt, t_rest) for tt in t])


# --- F14: a frame without a front is no motion -----------------------------------------------------------
def test_a_frame_without_a_front_is_skipped_not_counted_as_motion():
    front = lambda t: 0.04 + 0.21 * np.clip(t, 0, 1)  # noqa: E731  (m; 0.21 m/s, at rest from 1 s)
    t = np.round(np.arange(20) * 0.1, 10)
    truth = 1 - 1e-3 / 0.21  # within 1 mm of its rest position
    assert front_stop_time(t, front(t), 1e-3) == pytest.approx(truth, abs=1e-9)
    for dropped in ((15,), (12, 13), (9,), (9, 15)):  # after the arrest (was 1.6 s, 1.4 s) and during it
        f = front(t)
        f[list(dropped)] = np.nan
        assert front_stop_time(t, f, 1e-3) == pytest.approx(truth, abs=1e-9), dropped


def test_one_dropped_camera_frame_after_the_arrest_leaves_the_front_stop_and_its_error():
    """QA F14: the experiment's front at rest from 1 s, one wholly unmeasured frame at 1.5 s, a model with
    the same deposit at rest from 0.7 s: the arrest was put at 1.6 s on both sides alike, error 0.0 for a
    model that stops 30 % early."""
    te = np.round(np.arange(20) * 0.1, 10)
    tm = np.round(np.arange(21) * 0.1, 10)
    model = movie(mounds(XM, YM, tm, 0.7), tm, XM, YM, "simulation", time_to_rest_s=0.7)
    he = mounds(XE, YE, te, 1.0)
    full = compare_movies(movie(he, te, XE, YE, "experiment"), model)
    he[15] = np.nan  # a dropped / blacked-out camera frame: valid 0 and NaN
    drop = compare_movies(movie(he, te, XE, YE, "experiment"), model)
    for s in (full, drop):
        d = s["deposit"]
        # 0.967 s for 0.981 s, and 0.680 s for 0.680 s
        assert d["experiment"]["front_stop_s"] == pytest.approx(arrival(1.0, 1e-3), abs=cell_time(1.0, 1e-3))
        assert d["model"]["front_stop_s"] == pytest.approx(arrival(0.7, 1.5e-3), abs=cell_time(0.7, 1.5e-3))
        # like for like (the model's fronts on the camera's pixels): (0.6865 - 0.9807) / 0.9807 = -0.300
        assert d["relative_error"]["front_stop_s"] == pytest.approx(-0.30, abs=0.015)
        assert d["bounds"]["experiment"] == {} and d["bounds"]["model"] == {}
        assert not any("front" in n for n in s["notes"])
    assert drop["deposit"]["experiment"]["front_stop_s"] == full["deposit"]["experiment"]["front_stop_s"]
    assert drop["deposit"]["relative_error"]["front_stop_s"] == full["deposit"]["relative_error"]["front_stop_s"]


# --- F8: a front still moving at the end of the movie has not arrested -------------------------------------
def test_a_front_still_moving_at_the_last_frame_gives_the_last_frame_as_a_lower_bound():
    front = lambda t: 0.04 + 0.072 * np.clip(t, 0, 1)  # noqa: E731  (m; 0.072 m/s, at rest from 1 s)
    cut = np.round(np.arange(16) * 0.04, 10)  # frames every 0.04 s up to 0.6 s: 2.9 mm a frame
    assert front_stop_time(cut, front(cut), 8e-4) == 0.6  # was 0.6 - 0.8 mm / 0.072 m/s = 0.589 s, an "arrest"
    from compare.metrics import front_stop

    assert front_stop(cut, front(cut), 8e-4) == (0.6, "lower")
    # a simulation that says it is at rest in its last frame: the crossing is its arrest
    assert front_stop(cut, front(cut), 8e-4, at_rest=True) == (pytest.approx(0.6 - 8e-4 / 0.072, abs=1e-9), None)
    # dense frames (0.36 mm apart, under the 1 mm tolerance): still moving, also a bound (was 0.586 s)
    dense = np.round(np.arange(121) * 0.005, 10)
    assert front_stop(dense, front(dense), 1e-3) == (0.6, "lower")
    # the same frames going on to 1.3 s show the arrest: 1 - 1 mm / 0.072 m/s
    for tt in (np.round(np.arange(34) * 0.04, 10), np.round(np.arange(261) * 0.005, 10)):
        assert front_stop(tt, front(tt), 1e-3) == (pytest.approx(1 - 1e-3 / 0.072, abs=1e-9), None)


def test_an_experiment_cut_short_while_flowing_has_no_arrest_to_score():
    """QA F8 (a): frames up to 0.6 s of a flow at rest from 1 s: front_stop_s 0.58 s, +68.6 % against the
    complete model, no bound."""
    te = np.round(np.arange(16) * 0.04, 10)
    tm = np.round(np.arange(21) * 0.1, 10)
    s = compare_movies(movie(mounds(XE, YE, te, 1.0), te, XE, YE, "experiment"),
                       movie(mounds(XM, YM, tm, 1.0), tm, XM, YM, "simulation", time_to_rest_s=1.0))
    d = s["deposit"]
    # its last frame, 1.4 s before the model's, is no deposit: its runout, length, width, maximum are bounds
    # too (QA qa11 F2)
    assert d["experiment"]["front_stop_s"] == 0.6 and d["bounds"]["experiment"] == MOVING_FIGURES
    assert d["relative_error"]["front_stop_s"] is None
    assert d["model"]["front_stop_s"] == pytest.approx(arrival(1.0, 1.5e-3), abs=cell_time(1.0, 1.5e-3))
    assert d["bounds"]["model"] == {}
    moving = [n for n in s["notes"] if "front was still moving" in n]
    assert len(moving) == 1 and moving[0].startswith("the experiment's front") and "(>= 0.6 s)" in moving[0]
    assert d["edges"]["experiment"] == []  # no edge: the bound is the movie's end, not the field's


def test_a_model_output_stopping_while_flowing_has_no_arrest_unless_it_says_it_is_at_rest():
    """QA F8 (b): the model's output ends at 0.6 s, not at rest (time_to_rest_s NaN): front_stop_s 0.58 s,
    -39.8 %. A model that stops at rest and writes its last frame then (stop_at_rest) is at rest there."""
    te = np.round(np.arange(20) * 0.1, 10)
    exp = movie(mounds(XE, YE, te, 1.0), te, XE, YE, "experiment")
    tm = np.round(np.arange(7) * 0.1, 10)
    s = compare_movies(exp, movie(mounds(XM, YM, tm, 1.0), tm, XM, YM, "simulation", time_to_rest_s=float("nan")))
    d = s["deposit"]
    assert d["model"]["front_stop_s"] == 0.6 and d["bounds"]["model"] == MOVING_FIGURES  # QA qa11 F2
    assert d["relative_error"]["front_stop_s"] is None
    assert d["experiment"]["front_stop_s"] == pytest.approx(arrival(1.0, 1e-3), abs=cell_time(1.0, 1e-3))
    assert any(n.startswith("the model's front was still moving") and "(>= 0.6 s)" in n for n in s["notes"])
    # at rest from 0.7 s, its last frame at 0.7 s (more than a cell from the one before): its arrest, scored
    tm = np.round(np.arange(8) * 0.1, 10)
    s = compare_movies(exp, movie(mounds(XM, YM, tm, 0.7), tm, XM, YM, "simulation", time_to_rest_s=0.7))
    d = s["deposit"]
    assert d["model"]["front_stop_s"] == pytest.approx(arrival(0.7, 1.5e-3), abs=cell_time(0.7, 1.5e-3))
    assert d["bounds"]["model"] == {} and d["relative_error"]["front_stop_s"] == pytest.approx(-0.30, abs=0.015)


# --- F11: a maximum also reached away from the edge is not cut --------------------------------------------
def test_a_flat_top_across_the_whole_field_is_not_a_cut_peak():
    h = np.zeros((20, 50))
    h[:, 10:30] = 2e-3  # a plateau over every row: the field's width cuts its width, not its top
    assert deposit_edges(h) == ["y_min", "y_max"]  # was [..., "peak"] (np.argmax: row 0)
    h32 = h.astype(np.float32).astype(np.float64)
    h32[0, 10:30] *= 1 + 2e-7  # float32 round-off on the border row: still a tie
    assert deposit_edges(h32) == ["y_min", "y_max"]
    h[0, 10:30] = 2.02e-3  # thicker on the border row alone (1 %): its maximum may go on beyond it
    assert deposit_edges(h) == ["y_min", "y_max", "peak"]
    h = np.zeros((20, 50))
    h[:, 10:30] = 1e-3
    h[5:15, 19] = 2e-3  # a ridge whose every cell borders unknown ones: cut
    h[:, 20] = np.nan  # (inside the deposit, measured on both sides: no x_max edge, QA qa11 F3)
    assert deposit_edges(h) == ["y_min", "y_max", "peak"]
    h[8, 12] = 2e-3  # the same maximum also reached inside
    assert deposit_edges(h) == ["y_min", "y_max"]


def flume(x, y, t, sx=0.0, scale=1.0):
    """A flat-topped flow filling the field's width: a trapezoid along x spreading to rest at 1 s."""
    s = min(max(t, 0.0), 1.0)
    half, top = 0.02 + 0.03 * s, 6e-3 * (0.05 / (0.05 + 0.06 * s))  # half length (m), plateau (m)
    X, _ = np.meshgrid(x, y)
    ramp = 0.01  # m
    return scale * top * np.clip((half - np.abs(X - sx - 0.03 * s)) / ramp, 0.0, 1.0)


def test_a_flume_deposit_filling_the_width_scores_its_maximum():
    """QA F11: a flat-topped flume flow over the whole width: 'peak' flagged from a tie, h max unscored."""
    t = np.round(np.arange(0, 2.01, 0.25), 10)
    xe, ye = grid(-0.05, 0.12, -0.02, 0.02, 1e-3)
    xm, ym = grid(-0.07, 0.14, -0.021, 0.021, 1.5e-3)
    exp = movie(np.stack([flume(xe, ye, tt) for tt in t]), t, xe, ye, "experiment")
    top = 6e-3 * 0.05 / 0.11
    for scale, sx in ((1.0, 0.0), (1.1, 0.004)):
        model = movie(np.stack([flume(xm, ym, tt, sx, scale) for tt in t]), t, xm, ym, "simulation",
                      time_to_rest_s=1.0)
        d = compare_movies(exp, model)["deposit"]
        assert d["edges"]["experiment"] == ["y_min", "y_max"]
        assert "max_thickness_m" not in d["bounds"]["experiment"]
        assert d["experiment"]["max_thickness_m"] == pytest.approx(top, rel=1e-6)
        assert d["relative_error"]["max_thickness_m"] == pytest.approx(scale - 1.0, abs=1e-6)  # was null
