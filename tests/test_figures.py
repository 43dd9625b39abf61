"""compare.figures: every figure function draws on small inputs, in the paper's units."""

import math

import numpy as np
import pytest
from matplotlib.figure import Figure

from compare import figures as F

X = (np.arange(-15, 45) + 0.5) * 2e-3
Y = (np.arange(-12, 12) + 0.5) * 2e-3
XX, YY = np.meshgrid(X, Y)


def mound(cx=0.0, hmax=3e-3):
    return np.clip(hmax * (1 - ((XX - cx) / 0.03) ** 2 - (YY / 0.015) ** 2), 0.0, None)


def test_draw_contours_in_cm_at_every_half_millimetre():
    ax = Figure().subplots()
    cs = F.draw_contours(ax, mound(), X, Y)
    np.testing.assert_allclose(cs.levels, [0.5, 1.0, 1.5, 2.0, 2.5])  # mm
    assert ax.get_xlabel() == "x (cm)" and ax.get_ylabel() == "y (cm)"
    assert F.draw_contours(Figure().subplots(), np.zeros_like(XX), X, Y) is None  # nothing above 0.5 mm
    ax = Figure().subplots()
    cs = F.draw_contours(ax, mound(hmax=31e-3), X, Y, title="cap")  # 61 levels at 0.5 mm: thinned
    assert len(cs.levels) <= 24 and np.allclose(np.diff(cs.levels), 1.5) and ax.get_title() == "cap, every 1.5 mm"
    # log colour scale: the deposit's first levels keep distinct colours under a 3 cm cap
    norm = F.level_norm(31e-3)
    assert norm(2.0) - norm(0.5) > 0.3


def test_profiles_in_mm_solid_experiment_dotted_model():
    ax = Figure().subplots()
    le, lm = F.draw_profiles(ax, X, mound()[12], mound(0.004)[12])
    assert le.get_linestyle() == "-" and lm.get_linestyle() == ":"
    assert max(le.get_ydata()) == pytest.approx(mound()[12].max() * 1e3)


def test_time_evolution_has_three_rows_of_five(tmp_path):
    times = [0.0, 0.5, 1.0, 1.5, 2.0]
    ex = [mound(0.01 * k) for k in range(5)]
    mo = [mound(0.011 * k) for k in range(5)]
    fig = F.figure_time_evolution(times, ex, mo, X, Y, release_radius_m=0.02)
    panels = [a for a in fig.axes if a.get_label() != "<colorbar>"]
    assert len(panels) == 15
    paths = F.save_figure(fig, tmp_path, "evolution")
    assert [p.suffix for p in paths] == [".png", ".pdf"] and all(p.stat().st_size > 1000 for p in paths)


def test_deposits_side_by_side_for_several_angles():
    cols = [(f"{a} deg", (mound(0.01 * k), X, Y), (mound(0.012 * k), X, Y)) for k, a in enumerate((22, 23, 24))]
    fig = F.figure_deposits(cols)
    assert len([a for a in fig.axes if a.get_label() != "<colorbar>"]) == 6


def test_length_width_lines_for_model_markers_for_experiments(tmp_path):
    runs = []
    for cap, scale in (("small", 0.6), ("medium", 1.0), ("large", 1.3)):
        for a in (22.0, 23.0, 24.0, 25.0):
            runs.append({"angle_deg": a, "cap": cap, "kind": "simulation", "length_m": 0.2 * scale * (a - 20),
                         "width_m": 0.1 * scale})
            runs.append({"angle_deg": a, "cap": cap, "kind": "experiment", "length_m": 0.21 * scale * (a - 20),
                         "width_m": 0.08 * scale})
    runs.append({"angle_deg": 26.0, "cap": "large", "kind": "simulation", "length_m": float("nan"), "width_m": 0.1})
    fig = F.figure_length_width(runs)
    ax_l, ax_w = fig.axes
    model_lines = [ln for ln in ax_l.lines if ln.get_linestyle() != "None"]
    markers = [ln for ln in ax_l.lines if ln.get_linestyle() == "None"]
    assert len(model_lines) == 3 and len(markers) == 3
    assert max(max(ln.get_xdata()) for ln in ax_l.lines) == 25.0  # the NaN run was skipped
    # lengths in cm
    assert max(max(ln.get_ydata()) for ln in ax_l.lines) == pytest.approx(0.21 * 1.3 * 5 * 100)
    # the same through a sweep's results.csv
    csv = tmp_path / "results.csv"
    csv.write_text("plane.angle_deg,release.preset,deposit_length_m,deposit_width_m,status\n"
                   "22,medium,0.30,0.12,ok\n23,medium,0.40,0.13,ok\n24,medium,,,failed\n")
    got = F.runs_from_csv(csv)
    assert [r["angle_deg"] for r in got] == [22.0, 23.0] and got[0]["cap"] == "medium"


def _law():
    L = 0.65e-3
    tan1, tan2, tan3 = (math.tan(math.radians(d)) for d in (21.0, 30.7, 22.2))
    stop = lambda h: tan1 + (tan2 - tan1) / (np.asarray(h) / L + 1)  # noqa: E731
    start = lambda h: tan3 + (tan2 - tan1) / (np.asarray(h) / L + 1)  # noqa: E731
    beta = 0.136

    def mu(h, fr):
        h, fr = np.broadcast_arrays(np.asarray(h, float), np.asarray(fr, float))
        with np.errstate(divide="ignore"):
            high = stop(h * beta / np.where(fr > 0, fr, 1.0))
        low = (fr / beta) ** 1e-3 * (stop(h) - start(h)) + start(h)
        return np.where(fr >= beta, high, low)

    return stop, start, mu, beta


def test_friction_law_thresholds_and_coefficient():
    stop, start, mu, beta = _law()
    fig = F.figure_friction_law(stop, start, mu, beta, h_values_m=(1e-3, 4e-3))
    a, b = fig.axes
    th_start, th_stop = (ln.get_ydata() for ln in a.lines)
    assert np.all(th_start > th_stop)  # start above stop at every h
    assert th_stop[-1] == pytest.approx(math.degrees(math.atan(stop(10e-3))))
    stars = [ln for ln in b.lines if ln.get_marker() == "*"]
    assert [s.get_ydata()[0] for s in stars] == pytest.approx([start(1e-3), start(4e-3)])


def test_friction_law_from_the_simulators_material():
    pytest.importorskip("sim.friction")
    stop, start, mu, beta = F.friction_law_from_material({"delta1_deg": 21.0, "unknown_key": 1})
    s2, st2, mu2, b2 = _law()
    h = np.array([0.5e-3, 2e-3, 8e-3])
    np.testing.assert_allclose(stop(h), s2(h), rtol=1e-12)
    np.testing.assert_allclose(start(h), st2(h), rtol=1e-12)
    np.testing.assert_allclose(mu(h, np.array([0.05, 0.2, 0.6])), mu2(h, np.array([0.05, 0.2, 0.6])), rtol=1e-12)
    assert b2 == beta


def test_speed_against_error_from_a_benchmark_table(tmp_path):
    csv = tmp_path / "bench.csv"
    csv.write_text("label,wall_s,error\ngodunov,1.0,0.1\ngodunov,4.0,0.03\nlagrange,0.5,0.2\nlagrange,2.0,0.05\n"
                   "lagrange,nan,0.01\n")
    fig = F.figure_speed_error(F.read_table(csv))
    ax = fig.axes[0]
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log" and len(ax.lines) == 2
    assert sorted(len(ln.get_xdata()) for ln in ax.lines) == [2, 2]


def test_scores_through_time():
    times = [{"time_s": t, "jaccard": 1 - 0.1 * t, "front_x_m": {"experiment": 0.1 * t, "model": None}}
             for t in (0.0, 1.0, 2.0)]
    fig = F.figure_scores_vs_time(times)
    front, jac = fig.axes
    assert np.isnan(front.lines[1].get_ydata()).all() and jac.lines[0].get_ydata()[-1] == pytest.approx(0.8)


def test_model_panels_are_titled_with_the_model_time():
    times, model_times = [0.0, 0.48, 0.96], [0.0, 0.5, 1.0]  # nearest model frames of a 0.1 s model
    ex = [mound(0.01 * k) for k in range(3)]
    fig = F.figure_time_evolution(times, ex, ex, X, Y, model_times_s=model_times)
    titles = [a.get_title() for a in fig.axes if a.get_label() != "<colorbar>"]
    assert titles[3:6] == ["model, t = 0.00 s", "model, t = 0.50 s", "model, t = 1.00 s"]
    assert titles[0:3] == ["experiment, t = 0.00 s", "experiment, t = 0.48 s", "experiment, t = 0.96 s"]
    assert titles[6:9] == ["y = 0, t = 0.00 s", "y = 0, t = 0.48 s (model 0.50 s)", "y = 0, t = 0.96 s (model 1.00 s)"]
