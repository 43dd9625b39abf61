"""``moire bench``: Pareto marking on known points, and a --quick smoke of the CLI (table structure)."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from moire import bench
from moire.cli import main


def test_pareto_front_of_known_points():
    #            a    b    c    d    e    f    g (=b)  h (NaN)
    cost = [1.0, 2.0, 3.0, 2.5, 4.0, 0.5, 2.0, np.nan]
    err = [5.0, 2.0, 1.0, 3.0, 1.0, 9.0, 2.0, 0.1]
    front = bench.pareto_front(cost, err)
    # d is beaten by b (cheaper and better), e by c (same error, dearer); equal points b, g both stay;
    # NaN never lies on the front
    assert front.tolist() == [True, True, True, False, False, True, True, False]


def test_pareto_front_edge_cases():
    assert bench.pareto_front([], []).tolist() == []
    assert bench.pareto_front([1.0], [1.0]).tolist() == [True]
    assert bench.pareto_front([1.0, 1.0], [2.0, 1.0]).tolist() == [False, True]  # same cost, better error
    with pytest.raises(ValueError):
        bench.pareto_front([1.0], [1.0, 2.0])


def test_mark_front_groups_and_eligibility():
    rows = [{"g": 1, "c": 1.0, "e": 1.0}, {"g": 1, "c": 2.0, "e": 2.0},   # second beaten within group 1
            {"g": 2, "c": 3.0, "e": 3.0},                                # alone in group 2: on its front
            {"g": 1, "c": 0.5, "e": 0.5, "ok": False}]                   # would beat all, but ineligible
    bench.mark_front(rows, "c", "e", group=("g",), eligible="ok")
    assert [r["pareto"] for r in rows] == [True, False, True, False]


def test_mangeney_solution_conserves_the_reservoir_mass_that_left():
    # the analytic dam break: the volume ahead of the rarefaction's tail equals what left the
    # region behind it (mass conservation of the exact solution)
    th, de, h0, t = math.radians(30.0), math.radians(21.0), 0.02, 0.3
    x = np.linspace(-0.5, 0.8, 260001)
    h = bench.mangeney_dam_break(x, t, h0, th, de)
    dx = x[1] - x[0]
    gc = 9.81 * math.cos(th)
    m = gc * (math.tan(th) - math.tan(de))
    tail = -math.sqrt(gc * h0) * t + 0.5 * m * t * t
    ahead = x > tail
    # the reservoir behind x = 0 moved by m t^2 / 2 as a whole; mass in x > tail is h0 (0.5 m t^2 - tail)
    assert h[ahead].sum() * dx == pytest.approx(h0 * (0.5 * m * t * t - tail), rel=1e-4)
    assert h[0] == h0 and h[-1] == 0.0


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_bench_quick_cli_writes_tables_plots_and_marks_the_front(tmp_path, capsys):
    import numba

    out = tmp_path / "bench"
    before = numba.get_num_threads()
    try:  # one thread: on the shared 2-core machine the parallel kernels mostly wait for a core
        assert main(["bench", "--quick", "--threads", "1", "-o", str(out)]) == 0
    finally:
        numba.set_num_threads(before)
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["tables"] == ["measurement", "simulation", "cost"]
    assert summary["threads"]["numba_threads"] == 1
    for name, cols in (("measurement", bench.MEASUREMENT_COLUMNS), ("simulation", bench.SIMULATION_COLUMNS),
                       ("cost", bench.COST_COLUMNS)):
        rows = read_csv(out / f"{name}.csv")
        assert rows and list(rows[0].keys()) == cols
        md = (out / f"{name}.md").read_text().splitlines()
        header = [ln for ln in md if ln.startswith("| ")][0]
        assert header == "| " + " | ".join(cols) + " |"
        assert len([ln for ln in md if ln.startswith("| ")]) == len(rows) + 1  # header + one line a row
    for png in ("measurement_1.png", "simulation_1.png", "simulation_2.png"):
        assert (out / png).stat().st_size > 1000
    # the written Pareto marks are those of the front of the written numbers
    meas = read_csv(out / "measurement.csv")
    assert sum(r["is_default"] == "True" for r in meas) == 1
    for key in {(r["scene"], r["read_noise"]) for r in meas}:
        grp = [r for r in meas if (r["scene"], r["read_noise"]) == key]
        best = max(float(r["mass_kept_fraction"]) for r in grp)
        ok = [float(r["max_error_mm"]) < 0.3 and float(r["mass_kept_fraction"]) >= 0.9 * best for r in grp]
        assert [r["eligible"] == "True" for r in grp] == ok
        err = [float(r["rms_error_mm"]) if o else np.nan for r, o in zip(grp, ok)]
        f = bench.pareto_front([float(r["ms_per_frame"]) for r in grp], err)
        assert [r["pareto"] == "True" for r in grp] == f.tolist()
    sim = read_csv(out / "simulation.csv")
    assert {r["scheme"] for r in sim} == {"godunov-1", "lagrange"} | ({"godunov-2"} if bench._order2_available() else set())
    for case in {r["case"] for r in sim}:
        grp = [r for r in sim if r["case"] == case]
        f = bench.pareto_front([float(r["wall_s"]) for r in grp], [float(r["l1_rel"]) for r in grp])
        assert [r["pareto"] == "True" for r in grp] == f.tolist()
        assert all(0 < float(r["l1_rel"]) < 1 for r in grp)
        for scheme in ("godunov-1", "lagrange"):  # and the front of each scheme alone
            sub = [r for r in grp if r["scheme"] == scheme]
            f = bench.pareto_front([float(r["wall_s"]) for r in sub], [float(r["l1_rel"]) for r in sub])
            assert [r["pareto_scheme"] == "True" for r in sub] == f.tolist()
    # the dam break converges: the finer Godunov grid is closer to the analytic solution
    dam = {(float(r["dx_mm"]), float(r["cfl"])): float(r["l1_rel"]) for r in sim
           if r["scheme"] == "godunov-1" and r["case"].startswith("dam")}
    assert dam[(3.0, 0.45)] < dam[(6.0, 0.45)]
    cost = read_csv(out / "cost.csv")
    god = [r for r in cost if r["scheme"] == "godunov"]
    assert {(r["active_region"], r["stop_at_rest"]) for r in god} >= {("on", "True"), ("off", "False")}
    for scene in {r["scene"] for r in god}:
        on = [int(r["cell_updates"]) for r in god if r["scene"] == scene and r["active_region"] == "on"]
        off = [int(r["cell_updates"]) for r in god if r["scene"] == scene and r["active_region"] == "off"]
        assert max(on) < min(off)  # the active region updates fewer cells
    assert all(r["threads"] == "1" for r in cost)
    assert json.loads((out / "summary.json").read_text())["tables"] == summary["tables"]


def test_bench_bad_input_is_one_line_exit_2(tmp_path, capsys):
    assert main(["bench", "--quick", "--repeats", "0", "-o", str(tmp_path / "b")]) == 2
    assert "--repeats" in capsys.readouterr().err
    assert main(["bench", "--suite", "nonsense", "-o", str(tmp_path / "b")]) == 2
    assert not (tmp_path / "b").exists()


def test_worst_case_over_movies_takes_the_worse_error_and_both_eligibilities():
    def row(scene, r, ms, err, ok=True, default=False):
        return {"scene": scene, "varied": "filter", "period_px": 10.0, "radius_fraction": r, "taper": 0.5,
                "unwrap": "temporal", "read_noise": 0.006, "size_px": 512, "n_frames": 6, "ms_per_frame": ms,
                "rms_error_mm": err, "max_error_mm": 0.1, "mass_kept_fraction": 1.0, "eligible": ok,
                "repeats": 5, "fft_workers": 2, "is_default": default}

    rows = [row("late", 0.5, 4.0, 0.008, default=True), row("early", 0.5, 4.0, 0.009, default=True),
            row("late", 0.4, 3.0, 0.007), row("early", 0.4, 3.0, 0.030),      # better on one, much worse on the other
            row("late", 0.3, 2.0, 0.006), row("early", 0.3, 2.0, 0.005, ok=False),  # wrong pixels on one movie
            row("late", 0.6, 5.0, 0.010)]                                     # measured on one movie only
    out = bench.worst_case_rows(rows)
    assert [(r["radius_fraction"], r["rms_error_mm"], r["eligible"]) for r in out] == \
        [(0.5, 0.009, True), (0.4, 0.030, True), (0.3, 0.006, False)]
    assert [r["pareto"] for r in out] == [True, True, False] and out[0]["is_default"]
