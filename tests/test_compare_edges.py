"""compare: a deposit cut by the edge of the compared region, and the front's arrest on each movie's clock.

The movies are analytic: an elliptic paraboloid h0 (1 - ((x - xc)/a)^2 - (y/b)^2)_+ whose centre,
length and height change linearly until it rests at T_REST, volume conserved.
"""

import json

import numpy as np
import pytest

from compare.metrics import deposit_edges, truncated_figures
from compare.report import compare_movies, write_report
from moire.movie import ThicknessMovie

DX = 2e-3
T_REST = 1.0
CONTOUR = 0.5e-3


def grid(x0, x1, dx=DX):
    return x0 + (np.arange(int(round((x1 - x0) / dx))) + 0.5) * dx


def mound(x, y, t, extra_m=0.0):
    s = min(max(t / T_REST, 0.0), 1.0)
    a, b = 0.04 + 0.06 * s, 0.04
    h0 = 8e-3 * 0.04 / a
    X, Y = np.meshgrid(x, y)
    return np.clip(h0 * (1 - ((X - 0.15 * s - extra_m * s) / a) ** 2 - (Y / b) ** 2), 0, None)


def movie(kind, x, y, t, extra_m=0.0, rest=None):
    h = np.stack([mound(x, y, tt, extra_m) for tt in t]).astype(np.float32)
    fields = {"valid": np.ones(h.shape, np.uint8)} if kind == "experiment" else {}
    attrs = {} if rest is None else {"time_to_rest_s": rest}
    return ThicknessMovie(h, np.asarray(t, float), x, y, kind, 23.0, fields=fields, attrs=attrs)


Y = grid(-0.06, 0.06)
T_EXP = np.round(np.arange(0, 38) * 0.04, 10)  # 25 fps to 1.48 s
T_MOD = np.round(np.arange(0, 16) * 0.1, 10)


def test_deposit_edges_see_the_grid_border_and_holes_at_the_extremes_only():
    x = grid(-0.1, 0.2)
    h = mound(x, Y, 1.0)  # rests on 0.058..0.242 m at h > 0.5 mm: cut by the border at 0.2 m
    assert deposit_edges(h, contour_m=CONTOUR) == ["x_max"]
    assert truncated_figures(["x_max"]) == {"runout_m": "lower", "deposit_length_m": "lower",
                                            "volume_m3": "lower", "front_stop_s": "lower"}
    x = grid(-0.1, 0.3)
    h = mound(x, Y, 1.0)
    assert deposit_edges(h, contour_m=CONTOUR) == []
    hole = np.ones(h.shape, bool)
    hole[np.ix_(np.abs(Y) < 0.02, (x > 0.12) & (x < 0.14))] = False  # a shadow inside: no edge of the deposit
    assert deposit_edges(h, hole, contour_m=CONTOUR) == []
    front = np.ones(h.shape, bool)
    front[:, x > 0.23] = False  # the front lies in unmeasured pixels
    assert deposit_edges(h, front, contour_m=CONTOUR) == ["x_max"]
    wide = np.ones(h.shape, bool)
    wide[np.ix_(np.abs(Y) < 0.004, np.abs(x - 0.15) < 0.01)] = False  # a shadow on the summit
    assert deposit_edges(h, wide, contour_m=CONTOUR) == ["peak"]


def test_a_model_running_out_of_the_field_keeps_its_runout_and_the_cut_figures_are_not_scored():
    # the experiment's field ends at x = 0.20 m, its deposit (0.058..0.242 m) is cut there;
    # the model runs 4 cm further, on a grid out to 0.36 m
    exp = movie("experiment", grid(-0.1, 0.2), Y, T_EXP)
    model = movie("simulation", grid(-0.12, 0.36), Y, T_MOD, extra_m=0.04, rest=T_REST)
    s = compare_movies(exp, model)
    dep = s["deposit"]
    assert dep["edges"] == {"experiment": ["x_max"], "model": [], "model_in_field": ["x_max"]}
    assert dep["experiment"]["runout_m"] == pytest.approx(0.20, abs=1e-9)  # the field's edge
    assert dep["bounds"]["experiment"]["runout_m"] == "lower"
    assert dep["bounds"]["experiment"]["deposit_length_m"] == "lower"
    # the model's own deposit: 0.098..0.282 m (grid cells of 2 mm), not cut at the field's edge
    assert dep["model"]["runout_m"] == pytest.approx(0.282, abs=DX)
    assert dep["model"]["deposit_length_m"] == pytest.approx(0.184, abs=DX)
    assert dep["model_in_field"]["runout_m"] == pytest.approx(0.20, abs=1e-9)
    # the volume outside the field is the model's too: the whole paraboloid, pi a b h0 / 2
    assert dep["model"]["volume_m3"] == pytest.approx(np.pi * 0.1 * 0.04 * 3.2e-3 / 2, rel=0.01)
    rel = dep["relative_error"]
    for k in ("runout_m", "deposit_length_m", "volume_m3", "front_stop_s"):
        assert rel[k] is None, k
    # what the edge does not cut is still scored, like for like within the field
    assert rel["deposit_width_m"] == pytest.approx(0.0, abs=1e-12)
    assert rel["max_thickness_m"] == pytest.approx(0.0, abs=0.01)
    notes = " ".join(s["notes"])
    assert "experiment's deposit reaches the edge of the compared region (downslope, front at x = 0.2 m)" in notes
    assert "deposit.model holds its figures on its whole grid" in notes
    # through time: the experiment's front (h = 0.5 mm at xc + a sqrt(1 - 0.5 mm / h0)) reaches the
    # last column's centre, 0.199 m
    a = 0.04 + 0.06 * T_EXP
    reach = 0.15 * T_EXP + a * np.sqrt(1 - CONTOUR * a / (8e-3 * 0.04)) > 0.199
    at_edge = [r["time_s"] for r in s["times"] if r["front_at_edge"]["experiment"]]
    assert at_edge == list(T_EXP[reach]) and 0.7 < at_edge[0] < 0.85
    assert not s["times"][0]["front_at_edge"]["experiment"]


def test_the_report_says_when_the_field_cuts_the_deposit(tmp_path):
    small_t = T_EXP[::5]
    movie("experiment", grid(-0.1, 0.2), Y, small_t).save(tmp_path / "e.h5")
    movie("simulation", grid(-0.12, 0.36), Y, T_MOD[::5], extra_m=0.04, rest=T_REST).save(tmp_path / "m.h5")
    s = write_report(tmp_path / "e.h5", tmp_path / "m.h5", tmp_path / "rep")
    html = (tmp_path / "rep" / "index.html").read_text()
    assert "reaches the edge of the compared region" in html
    assert "&ge; 20 cm" in html  # the experiment's runout shown as a lower bound
    assert json.loads((tmp_path / "rep" / "scores.json").read_text())["deposit"]["bounds"] == s["deposit"]["bounds"]


def test_front_stop_is_read_on_each_movie_own_frames():
    # the same flow sampled every 0.04 s (experiment) and 0.1 s (model): the front comes within one
    # cell (2 mm) of its rest position at 1 - 0.002 / 0.21 = 0.9905 s, on both clocks
    x = grid(-0.1, 0.35)
    s = compare_movies(movie("experiment", x, Y, T_EXP), movie("simulation", x, Y, T_MOD, rest=T_REST))
    fs = {side: s["deposit"][side]["front_stop_s"] for side in ("experiment", "model")}
    assert fs["experiment"] == pytest.approx(0.9905, abs=0.01) and fs["model"] == pytest.approx(0.9905, abs=0.01)
    assert abs(fs["experiment"] - fs["model"]) < 0.005  # was 1.00 vs 0.96 (nearest-frame pairing)
    # a model at rest at 0.5 s: its own clock says so (was reported as the paired experiment time)
    fast = ThicknessMovie(np.stack([mound(x, Y, min(2 * t, 1.0)) for t in T_MOD]).astype(np.float32), T_MOD, x, Y,
                          "simulation", 23.0, attrs={"time_to_rest_s": 0.5})
    s = compare_movies(movie("experiment", x, Y, T_EXP), fast)
    assert s["deposit"]["model"]["front_stop_s"] == pytest.approx(0.9905 / 2, abs=0.005)
    assert s["deposit"]["relative_error"]["front_stop_s"] == pytest.approx(-0.5, abs=0.01)


def test_the_model_own_figures_are_not_cut_by_pixels_the_experiment_lacks():
    # QA s4: the experiment's field ends with a band of unmeasured pixels (a plate's shadow) that cuts
    # its deposit; the model runs out to 0.282 m on its own grid. Its own figures (whole grid, all its
    # cells) were flagged 'lower' and its volume lost the cells under the band (146.3 of 149.95 cm3).
    x = grid(-0.1, 0.2)
    exp = movie("experiment", x, Y, T_EXP)
    band = (x > 0.17)[None, None, :] & np.ones(exp.thickness.shape, bool)
    exp.thickness[band] = np.nan
    exp.fields["valid"][band] = 0
    model = movie("simulation", grid(-0.12, 0.36), Y, T_MOD, extra_m=0.04, rest=T_REST)
    s = compare_movies(exp, model)
    dep = s["deposit"]
    assert dep["edges"]["experiment"] == ["x_max"]
    assert dep["edges"]["model"] == [] and dep["bounds"]["model"] == {}
    assert dep["model"]["runout_m"] == pytest.approx(0.282, abs=DX)
    assert dep["model"]["volume_m3"] == pytest.approx(np.pi * 0.1 * 0.04 * 3.2e-3 / 2, rel=0.01)
    # within the field (like for like) the model is cut where the experiment is
    assert "x_max" in dep["edges"]["model_in_field"]
    assert dep["bounds"]["model_in_field"]["runout_m"] == "lower"
    assert dep["model_in_field"]["runout_m"] == pytest.approx(0.17, abs=DX)
    assert dep["relative_error"]["runout_m"] is None and dep["relative_error"]["volume_m3"] is None
    assert not any("model's deposit reaches the edge" in n for n in s["notes"])


def test_unmeasured_pixels_at_the_front_cut_it_only_at_the_field_border_or_where_the_mass_goes_on():
    # QA s2r/s4: a fresh release's steep flanks are unmeasured, so every t = 0 frame had its front
    # flagged at the edge (note "from t = 0 s on"; the real flags began at 3.3 s)
    x = grid(-0.1, 0.3)
    h = mound(x, Y, 1.0)  # h > 0.5 mm on 0.058..0.242 m
    flank = np.ones(h.shape, bool)
    flank[:, (x > 0.235) & (x < 0.25)] = False  # the front's steep flank, bare plane measured beyond
    flank[:2] = flank[-2:] = True  # enclosed: measured rows at y = +-0.06 m
    assert deposit_edges(h, flank, contour_m=CONTOUR) == []
    onward = flank.copy()
    onward[:, (x > 0.2) & (x < 0.22)] = False  # a shadow inside the mass, the mass measured past it
    onward[:, (x >= 0.22) & (x <= 0.235)] = True
    # the mass past the shadow is part of the deposit measured: its front is the extreme, at the enclosed
    # flank (QA qa11 F3: the largest region alone made the shadow the front's edge)
    assert deposit_edges(np.where(onward, h, np.nan), onward, contour_m=CONTOUR) == []
    sliver = flank.copy()
    sliver[:, (x > 0.2) & (x < 0.233)] = False  # past it a sliver too small to count: the mass goes on
    assert "x_max" in deposit_edges(np.where(sliver, h, np.nan), sliver, contour_m=CONTOUR)
    band = np.ones(h.shape, bool)
    band[:, x > 0.235] = False  # unmeasured up to the field's border: the field ends there
    assert deposit_edges(h, band, contour_m=CONTOUR) == ["x_max"]
    # through time: the release frame's masked flanks do not make its front a lower bound
    t = T_EXP[::4]
    exp = movie("experiment", x, Y, t)
    for k, tt in enumerate(t):
        a = 0.04 + 0.06 * min(tt / T_REST, 1.0)
        front = 0.15 * min(tt / T_REST, 1.0) + a
        ring = (x > front - 0.008) & (x < front + 0.006)
        exp.fields["valid"][k][:, ring] = 0
        exp.fields["valid"][k][:2] = exp.fields["valid"][k][-2:] = 1
    s = compare_movies(exp, movie("simulation", x, Y, T_MOD, rest=T_REST))
    assert not any(r["front_at_edge"]["experiment"] for r in s["times"])
    assert not any("downslope edge from t" in n for n in s["notes"])
