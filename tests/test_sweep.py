"""``moire sweep``: sweep files, validation before any case runs, Dask and serial runs.

The simulated scenes are tiny (6 mm cells, 0.3 s of flow) so that the whole
file stays well under a minute on two cores; the physics of the runs is
checked only as far as a sweep can break it (mass per case, ordering of the
cases, identical numbers on every engine).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from moire.cli import main
from moire.movie import InputError
from moire import sweep as sw

TINY_BASE = """
[plane]
angle_deg = 23.0
x_min_m = -0.102
x_max_m = 0.354
y_min_m = -0.156
y_max_m = 0.156

[release]
shape = "cap"
preset = "small"

[numerics]
scheme = "godunov"
dx_m = 6e-3
t_end_s = 0.3
output_every_s = 0.1
"""


def write_sweep(folder: Path, body: str, base: str = TINY_BASE, name: str = "sweep.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "base.toml").write_text(base)
    path = folder / name
    path.write_text('base = "base.toml"\n' + body)
    return path


VARY_2x2 = """
[vary]
"plane.angle_deg" = [22.0, 25.0]
"release.preset" = ["small", "medium"]
"""


# --------------------------------------------------------------------------- the sweep file
def test_cartesian_product_in_file_order_with_names_from_values(tmp_path):
    s = sw.load_sweep(write_sweep(tmp_path, VARY_2x2))
    assert s.columns == ("plane.angle_deg", "release.preset")
    assert [c.values for c in s.cases] == [
        (("plane.angle_deg", 22.0), ("release.preset", "small")),
        (("plane.angle_deg", 22.0), ("release.preset", "medium")),
        (("plane.angle_deg", 25.0), ("release.preset", "small")),
        (("plane.angle_deg", 25.0), ("release.preset", "medium")),
    ]
    assert [c.name for c in s.cases] == ["angle_deg=22__preset=small", "angle_deg=22__preset=medium",
                                         "angle_deg=25__preset=small", "angle_deg=25__preset=medium"]
    # each override reached the resolved scene; a new preset replaces the cap, not only its name
    med = s.cases[1].resolved
    assert med["plane"]["angle_deg"] == 22.0
    assert med["release"]["preset"] == "medium" and med["release"]["height_m"] == pytest.approx(0.031)
    assert (s.angle_key, s.group_keys) == ("plane.angle_deg", ("release.preset",))


def test_unquoted_dotted_keys_mean_the_same(tmp_path):
    quoted = sw.load_sweep(write_sweep(tmp_path / "a", VARY_2x2))
    bare = sw.load_sweep(write_sweep(tmp_path / "b", VARY_2x2.replace('"plane.angle_deg"', "plane.angle_deg")
                                     .replace('"release.preset"', "release.preset")))
    assert [c.values for c in bare.cases] == [c.values for c in quoted.cases]
    assert [c.resolved["plane"] for c in bare.cases] == [c.resolved["plane"] for c in quoted.cases]


def test_sweep_and_base_scene_saved_with_a_byte_order_mark_read_as_without(tmp_path):
    """Windows editors write a UTF-8 BOM; the scene loader read it, the sweep loader refused it."""
    plain = sw.load_sweep(write_sweep(tmp_path / "a", VARY_2x2))
    path = write_sweep(tmp_path / "b", VARY_2x2)
    for f in (path, path.parent / "base.toml"):
        f.write_bytes(b"\xef\xbb\xbf" + f.read_bytes())
    bom = sw.load_sweep(path)
    def scenes(sweep):  # the folders differ, nothing else
        return [{k: v for k, v in c.resolved.items() if k != "base_dir"} for c in sweep.cases]

    assert len(bom.cases) == 4 and scenes(bom) == scenes(plain)


def test_explicit_cases_crossed_with_vary_and_set(tmp_path):
    body = """
[set]
"numerics.t_end_s" = 0.2
[vary]
"plane.angle_deg" = [22.0, 23.0]
[[cases]]
name = "soft"
"model.K" = 0.5
[[cases]]
"model.K" = 1.0
"""
    s = sw.load_sweep(write_sweep(tmp_path, body))
    assert len(s.cases) == 4
    assert s.columns == ("model.K", "plane.angle_deg")
    assert [c.name for c in s.cases] == ["soft", "soft__2", "K=1__angle_deg=22", "K=1__angle_deg=23"]
    assert all(c.resolved["numerics"]["t_end_s"] == 0.2 for c in s.cases)
    assert [c.resolved["model"]["K"] for c in s.cases] == [0.5, 0.5, 1.0, 1.0]


def test_cli_set_overrides_every_case(tmp_path):
    s = sw.load_sweep(write_sweep(tmp_path, VARY_2x2), overrides=["numerics.t_end_s=0.1", "model.K=0.7"])
    assert {c.resolved["numerics"]["t_end_s"] for c in s.cases} == {0.1}
    assert {c.resolved["model"]["K"] for c in s.cases} == {0.7}


@pytest.mark.parametrize("values, expected", [
    ((("plane.angle_deg", 23.0),), "angle_deg=23"),
    ((("plane.angle_deg", 22.5),), "angle_deg=22.5"),
    ((("material.gamma", 1e-3),), "gamma=0.001"),
    ((("model.alpha", 4 / 3),), "alpha=1.3333333333333333"),
    ((("release.path", "runs/a b/h0.npy"),), "path=runs-a-b-h0.npy"),
    ((("release.preset", "../etc"),), "preset=..-etc"),  # no separator left: stays in DIR
    ((("numerics.stop_at_rest", False), ("numerics.dx_m", 3e-3)), "stop_at_rest=false__dx_m=0.003"),
])
def test_case_names_are_filesystem_safe_and_readable(values, expected):
    name = sw.case_name(values)
    assert name == expected
    assert "/" not in name and " " not in name and not name.startswith(".")


def test_long_names_stay_unique_and_short():
    a = sw.case_name([("release.path", "x" * 300 + "a")])
    b = sw.case_name([("release.path", "x" * 300 + "b")])
    assert a != b and len(a) <= 120 and len(b) <= 120


def test_short_names_fall_back_to_full_keys_when_they_clash():
    short = sw._short_keys(["plane.angle_deg", "material.delta1_deg", "numerics.dx_m", "other.dx_m"])
    assert short["plane.angle_deg"] == "angle_deg"
    assert short["numerics.dx_m"] == "numerics.dx_m" and short["other.dx_m"] == "other.dx_m"


# --------------------------------------------------------------------------- bad input: exit 2
BAD_SWEEPS = {
    "unknown key": ('[vary]\n"plane.angle" = [22.0]\n', "unknown key plane.angle (did you mean 'angle_deg'?)"),
    "unknown section": ('[vary]\n"plain.angle_deg" = [22.0]\n', "did you mean 'plane'?"),
    "empty list": ('[vary]\n"plane.angle_deg" = []\n', "is an empty list"),
    "not a list": ('[vary]\n"plane.angle_deg" = 22.0\n', "must be a list"),
    "no section": ('[vary]\n"angle_deg" = [22.0]\n', "is not section.key"),
    "bad value": ('[vary]\n"plane.angle_deg" = [22.0, 95.0]\n', "plane.angle_deg must be in [0, 90)"),
    "top-level typo": ('[vari]\n"plane.angle_deg" = [22.0]\n', "did you mean 'vary'?"),
    "duplicate value": ('[vary]\n"plane.angle_deg" = [22.0, 22.0]\n', "twice"),
    "duplicate int and float": ('[vary]\n"plane.angle_deg" = [22, 22.0]\n', "twice"),
    "missing experiment": ('experiment = "exp_{plane.angle_deg}.h5"\n[vary]\n"plane.angle_deg" = [22.0]\n',
                           "experiment movie not found"),
    "empty cases": ("cases = []\n", "cases is an empty list"),
    "derived key": ('[vary]\n"layer.thickness_m" = [1e-3, 2e-3]\n', "does not reach the scene"),
    "no effect": ('[set]\n"release.shape" = "box"\n"release.length_m" = 0.09\n"release.thickness_m" = 0.01\n'
                  '[vary]\n"release.preset" = ["small", "large"]\n', "release.preset = 'small' does not reach"),
    # QA qa10_sim: the same key in [set] and [vary] was blamed on the [set] value "not reaching the scene"
    "set and varied": ('[set]\n"plane.angle_deg" = 30.0\n[vary]\n"plane.angle_deg" = [22.0, 23.0]\n',
                       "plane.angle_deg is set in [set] and varied too"),
}


@pytest.mark.parametrize("label", sorted(BAD_SWEEPS))
def test_bad_sweep_exits_2_with_one_line_before_any_case_runs(label, tmp_path, capsys):
    body, reason = BAD_SWEEPS[label]
    path = write_sweep(tmp_path, body)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--serial", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert reason in err
    assert not out.exists()  # nothing written, nothing run


def test_only_the_bad_case_is_named(tmp_path):
    path = write_sweep(tmp_path, '[vary]\n"plane.angle_deg" = [22.0, 23.0]\n"numerics.dx_m" = [6e-3, 7e-3]\n')
    with pytest.raises(InputError, match=r"case angle_deg=22__dx_m=0.007: the domain .* not a whole number"):
        sw.load_sweep(path)


def test_a_broken_base_scene_is_blamed_as_such(tmp_path):
    path = write_sweep(tmp_path, VARY_2x2, base=TINY_BASE.replace("dx_m = 6e-3", "dx_m = 6e-3\ndxx = 1"))
    with pytest.raises(InputError, match=r"base scene: unknown key numerics.dxx"):
        sw.load_sweep(path)


@pytest.mark.parametrize("flags, reason", [
    (["--scheduler", "tcp://127.0.0.1:9", "--timeout-s", "1"], "cannot reach the Dask scheduler at tcp://127.0.0.1:9"),
    (["--scheduler-file", "no-such-scheduler.json"], "no such scheduler file"),
    (["--workers", "0"], "--workers must be at least 1"),
])
def test_bad_engine_exits_2_before_any_case_runs(flags, reason, tmp_path, capsys):
    path = write_sweep(tmp_path, VARY_2x2)
    out = tmp_path / "out"
    assert main(["sweep", str(path), *flags, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and reason in err and "Traceback" not in err
    assert not out.exists()


# --------------------------------------------------------------------------- running sweeps
def run_cli(args, capsys):
    rc = main(["sweep", *[str(a) for a in args], "--no-progress"])
    out, err = capsys.readouterr()
    summary = json.loads(out.strip().splitlines()[-1]) if out.strip() else None
    return rc, summary, err


STATIC_COLS = ("wall_time_s", "cpu_time_s", "cached")  # what may differ between engines and reruns


def table(path: Path) -> list[dict]:
    return sw.read_results(path / "results.csv")


def same_results(a: list[dict], b: list[dict]) -> None:
    """Rows equal value for value (NaN equal to NaN), apart from timing and cache flags."""

    def key(row):
        return {k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
                for k, v in row.items() if k not in STATIC_COLS}

    assert [r["name"] for r in a] == [r["name"] for r in b]
    for ra, rb in zip(a, b):
        assert key(ra) == key(rb)


def test_sweep_on_a_cluster_equals_serial_and_conserves_each_case(tmp_path, scheduler, capsys):
    path = write_sweep(tmp_path, VARY_2x2)
    rc, summary, err = run_cli([path, "--scheduler", scheduler, "-o", tmp_path / "dask"], capsys)
    assert rc == 0, err
    assert summary == {"cases": 4, "ok": 4, "failed": 0, "cached": 0, "results_csv": str(tmp_path / "dask" / "results.csv")}
    rc, _, err = run_cli([path, "--serial", "-o", tmp_path / "serial"], capsys)
    assert rc == 0, err
    dask_rows, serial_rows = table(tmp_path / "dask"), table(tmp_path / "serial")
    same_results(dask_rows, serial_rows)  # bit for bit: the engine changes nothing

    from moire.movie import movie_info, read_movie
    from sim.scene import cap_volume, CAP_PRESETS

    by = {(r["plane.angle_deg"], r["release.preset"]): r for r in dask_rows}
    for (angle, preset), r in by.items():
        assert r["status"] == "ok" and r["error"] is None and r["scheme"] == "godunov"
        movie = tmp_path / "dask" / r["movie"]
        info = movie_info(movie)
        assert info["complete"] == 1 and info["angle_deg"] == angle
        assert info["parameters"]["release"]["preset"] == preset
        m = read_movie(movie)
        v0 = float(np.nansum(m.thickness[0], dtype=np.float64)) * m.dx * m.dy
        assert r["volume_m3"] == pytest.approx(v0, rel=1e-5)  # nothing left the domain
    for angle in (22.0, 25.0):  # the medium cap holds 3.6 times the small one's volume
        ratio = by[(angle, "medium")]["volume_m3"] / by[(angle, "small")]["volume_m3"]
        exact = cap_volume(**{k: CAP_PRESETS["medium"][k] for k in ("height_m", "sphere_radius_m")}) / \
            cap_volume(**{k: CAP_PRESETS["small"][k] for k in ("height_m", "sphere_radius_m")})
        assert ratio == pytest.approx(exact, rel=0.1)
    for preset in ("small", "medium"):  # steeper plane, further front at the same time
        assert by[(25.0, preset)]["runout_m"] > by[(22.0, preset)]["runout_m"]
    doc = json.loads((tmp_path / "dask" / "results.json").read_text())
    assert doc["varied"] == ["plane.angle_deg", "release.preset"] and len(doc["rows"]) == 4
    assert (tmp_path / "dask" / "L_W_vs_angle.png").stat().st_size > 0

    # rerun: every case is found finished and skipped; nothing is rewritten
    stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "dask").glob("*.h5")}
    rc, summary, err = run_cli([path, "--scheduler", scheduler, "-o", tmp_path / "dask"], capsys)
    assert rc == 0 and summary["cached"] == 4, err
    assert stamps == {p.name: p.stat().st_mtime_ns for p in (tmp_path / "dask").glob("*.h5")}
    again = table(tmp_path / "dask")
    assert all(r["cached"] == 1 for r in again)
    same_results(again, dask_rows)
    assert [r["wall_time_s"] for r in again] == [r["wall_time_s"] for r in dask_rows]  # recorded, not re-timed


def test_a_failing_case_is_recorded_while_the_others_finish(tmp_path, scheduler, capsys):
    path = write_sweep(tmp_path, VARY_2x2)
    out = tmp_path / "out"
    out.mkdir()
    blocker = out / "angle_deg=22__preset=medium.h5.partial"
    blocker.mkdir()  # the movie's temporary file cannot be created: this case fails on its worker
    rc, summary, err = run_cli([path, "--scheduler", scheduler, "-o", out], capsys)
    assert rc == 1
    assert summary["ok"] == 3 and summary["failed"] == 1
    assert "1 of 4 case(s) failed, first angle_deg=22__preset=medium" in err and "Traceback" not in err
    rows = {r["name"]: r for r in table(out)}
    bad = rows["angle_deg=22__preset=medium"]
    assert bad["status"] == "failed" and bad["error"] and math.isnan(bad["deposit_length_m"])
    assert not (out / "angle_deg=22__preset=medium.h5").exists()
    assert not (out / "angle_deg=22__preset=medium.json").exists()
    assert all(r["status"] == "ok" for n, r in rows.items() if n != bad["name"])

    blocker.rmdir()  # fixed: the rerun runs only the failed case (cluster named by a scheduler file this time)
    sched_file = tmp_path / "scheduler.json"
    sched_file.write_text(json.dumps({"address": scheduler}))
    rc, summary, err = run_cli([path, "--scheduler-file", sched_file, "-o", out], capsys)
    assert rc == 0 and summary == dict(summary, ok=4, failed=0, cached=3), err


def test_a_changed_scene_is_run_again_not_reused(tmp_path, capsys):
    path = write_sweep(tmp_path, '[vary]\n"plane.angle_deg" = [23.0]\n')
    out = tmp_path / "out"
    assert run_cli([path, "--serial", "-o", out], capsys)[0] == 0
    rc, summary, err = run_cli([path, "--serial", "--set", "numerics.t_end_s=0.2", "-o", out], capsys)
    assert rc == 0 and summary["cached"] == 0, err
    (row,) = table(out)
    assert row["t_end_s"] == pytest.approx(0.2)


def test_default_local_cluster_is_one_single_threaded_process_per_worker():
    engine = sw.open_engine(n_workers=2, local_kwargs={"host": "127.0.0.1"})
    try:
        info = engine.client.scheduler_info(n_workers=-1)["workers"]
        assert len(info) == 2 and all(w["nthreads"] == 1 for w in info.values())
        env = engine.client.run(lambda: (os.environ.get("NUMBA_NUM_THREADS"), os.getpid()))
        assert {v[0] for v in env.values()} == {"1"}
        assert len({v[1] for v in env.values()} | {os.getpid()}) == 3  # separate processes
    finally:
        engine.close()


def test_interrupt_leaves_finished_cases_and_no_complete_looking_partial(tmp_path):
    # slower cases (finer grid, longer flow) so that the interrupt lands between cases
    base = TINY_BASE.replace("dx_m = 6e-3", "dx_m = 3e-3").replace("t_end_s = 0.3", "t_end_s = 1.0")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                        os.environ.get("PYTHONPATH", "")]))
    # the interrupt is sent once the first case has finished; on a fast machine the rest may finish
    # before it lands, so the sweep grows until one is cut short (a sweep that ignores it fails)
    for n_cases in (4, 8, 16):
        angles = ", ".join(f"{22.0 + 3.0 * k / n_cases:.4f}" for k in range(n_cases))
        path = write_sweep(tmp_path / f"n{n_cases}", f'[vary]\n"plane.angle_deg" = [{angles}]\n', base=base)
        out = tmp_path / f"n{n_cases}" / "out"
        # SIGINT at its default in the child: a test run started in the background of a shell without
        # job control inherits it ignored, and Python then installs no KeyboardInterrupt handler
        proc = subprocess.Popen([sys.executable, "-m", "moire.cli", "sweep", str(path), "--serial", "--no-progress",
                                 "-o", str(out)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        deadline = time.monotonic() + 60
        while not list(out.glob("angle_deg=*.json")) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        if proc.returncode != 0:
            break
    assert proc.returncode == 130, err
    from moire.movie import movie_info

    rows = table(out)
    done = {r["name"] for r in rows if r["status"] == "ok"}
    assert done and {r["status"] for r in rows} <= {"ok", "interrupted"}
    assert "interrupted" in {r["status"] for r in rows}
    for movie in out.glob("*.h5"):  # a movie at its final name is complete only if its case finished
        if movie.stem not in done:
            assert movie_info(movie)["complete"] == 0
    rc = subprocess.run([sys.executable, "-m", "moire.cli", "sweep", str(path), "--serial", "--no-progress",
                         "-o", str(out)], env=env, capture_output=True, text=True)
    assert rc.returncode == 0, rc.stderr
    summary = json.loads(rc.stdout.strip().splitlines()[-1])
    assert summary["ok"] == n_cases and summary["cached"] == len(done)


def test_cases_are_scored_against_their_experiment(tmp_path, capsys):
    from moire.movie import ThicknessMovie, read_movie

    # an "experiment": the K = 1 run itself, stored as a measured movie
    seed = write_sweep(tmp_path / "seed", '[vary]\n"model.K" = [1.0]\n')
    assert run_cli([seed, "--serial", "-o", tmp_path / "seed" / "out"], capsys)[0] == 0
    m = read_movie(tmp_path / "seed" / "out" / "K=1.h5")
    ThicknessMovie(thickness=m.thickness, time=m.time, x=m.x, y=m.y, kind="experiment", angle_deg=m.angle_deg,
                   fields={"valid": np.ones(m.thickness.shape, np.uint8)}).save(tmp_path / "exp_23.h5")

    path = write_sweep(tmp_path, 'experiment = "exp_{plane.angle_deg}.h5"\n'
                                 '[vary]\n"plane.angle_deg" = [23.0]\n"model.K" = [1.0, 0.5]\n')
    out = tmp_path / "out"
    rc, summary, err = run_cli([path, "--serial", "-o", out], capsys)
    assert rc == 0 and summary["ok"] == 2, err
    same, other = table(out)
    assert same["experiment"].endswith("exp_23.h5")
    assert same["score.deposit_jaccard"] == pytest.approx(1.0)
    assert same["score.profile_rmse_m"] == pytest.approx(0.0, abs=1e-9)
    assert same["score.relative_error.runout_m"] == pytest.approx(0.0, abs=1e-9)
    # half the pressure: another deposit
    assert other["score.deposit_jaccard"] < 1.0 and other["score.profile_rmse_m"] > 1e-5
    doc = json.loads((out / "results.json").read_text())
    assert doc["rows"][1]["scores"]["deposit"]["experiment"]["runout_m"] == pytest.approx(same["runout_m"])


def test_a_scheduler_without_workers_is_bad_input(tmp_path, capsys):
    from distributed import LocalCluster

    path = write_sweep(tmp_path, VARY_2x2)
    with LocalCluster(n_workers=0, processes=True, host="127.0.0.1", dashboard_address=":0",
                      silence_logs=40) as empty:
        rc, _, err = run_cli([path, "--scheduler", empty.scheduler_address, "--timeout-s", "1",
                              "-o", tmp_path / "out"], capsys)
    assert rc == 2 and "no Dask worker joined the scheduler" in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name, n_cases", [("fig7.toml", 21), ("sensitivity.toml", 16), ("grid_convergence.toml", 4)])
def test_shipped_example_sweeps_validate(name, n_cases):
    s = sw.load_sweep(Path(__file__).resolve().parents[1] / "sweeps" / name)
    assert len(s.cases) == n_cases and len({c.name for c in s.cases}) == n_cases


def test_figure7_lines_are_one_per_value_of_the_other_varied_keys(tmp_path):
    s = sw.load_sweep(write_sweep(tmp_path, '[vary]\n"plane.angle_deg" = [22.0, 23.0]\n"model.K" = [0.5, 1.0]\n'))
    rows = [{"status": "ok", "figures": {"deposit_length_m": 0.1 * (i + 1), "deposit_width_m": 0.05}}
            for i in range(len(s.cases))]
    rows[3]["status"] = "failed"  # not drawn
    runs = sw._fig7_runs(s, rows)
    assert [(r["angle_deg"], r["cap"], r["length_m"]) for r in runs] == [
        (22.0, "K=0.5", 0.1), (22.0, "K=1", 0.2), (23.0, "K=0.5", 0.30000000000000004)]
    assert all(r["kind"] == "simulation" for r in runs)
    caps = sw.load_sweep(write_sweep(tmp_path / "caps", VARY_2x2))
    labels = {r["cap"] for r in sw._fig7_runs(caps, [{"status": "ok", "figures": {}}] * 4)}
    assert labels == {"small", "medium"}  # the paper's line styles are keyed by preset name


def test_an_output_that_is_a_file_is_bad_input(tmp_path, capsys):
    path = write_sweep(tmp_path, VARY_2x2)
    (tmp_path / "taken").write_text("not a folder")
    rc, _, err = run_cli([path, "--serial", "-o", tmp_path / "taken" / "out"], capsys)
    assert rc == 2 and "is not a folder" in err and err.count("\n") == 1


def test_a_case_is_the_run_moire_simulate_makes_with_the_same_overrides(tmp_path, capsys):
    from moire.movie import movie_info, read_movie

    # a base with an explicit small cap: the sweep's preset must replace it, as --set does
    base = TINY_BASE.replace('preset = "small"', 'preset = "small"\nheight_m = 0.021\nsphere_radius_m = 0.037')
    path = write_sweep(tmp_path, '[vary]\n"plane.angle_deg" = [25.0]\n"release.preset" = ["medium"]\n', base=base)
    assert run_cli([path, "--serial", "-o", tmp_path / "out"], capsys)[0] == 0
    direct = tmp_path / "direct.h5"
    assert main(["simulate", str(tmp_path / "base.toml"), "--set", "plane.angle_deg=25",
                 "--set", "release.preset=medium", "-o", str(direct)]) == 0
    capsys.readouterr()
    case = tmp_path / "out" / "angle_deg=25__preset=medium.h5"
    assert movie_info(case)["parameters"] == movie_info(direct)["parameters"]
    np.testing.assert_array_equal(read_movie(case).thickness, read_movie(direct).thickness)


@pytest.mark.parametrize("label_deg, reason", [
    (25.0, "plane angles differ: experiment 25 deg, model 23 deg"),
    (float("nan"), "experiment movie's plane angle is not a finite number"),
])
def test_an_experiment_at_another_angle_is_refused_before_any_case_runs(tmp_path, capsys, label_deg, reason):
    from moire.movie import ThicknessMovie

    x = (np.arange(20) + 0.5) * 6e-3
    h = np.zeros((2, 10, 20), np.float32)
    h[:, 4:6, 2:5] = 2e-3
    ThicknessMovie(h, np.array([0.0, 0.1]), x, x[:10] - 0.03, "experiment", label_deg,
                   fields={"valid": np.ones(h.shape, np.uint8)}).save(tmp_path / "exp_23.h5")
    path = write_sweep(tmp_path, 'experiment = "exp_{plane.angle_deg:g}.h5"\n[vary]\n"plane.angle_deg" = [23.0]\n')
    with pytest.raises(InputError, match=reason):
        sw.load_sweep(path)
    out = tmp_path / "out"
    rc, summary, err = run_cli([path, "--serial", "-o", out], capsys)
    assert rc == 2 and summary is None and err.count("\n") == 1 and "case angle_deg=23" in err and reason in err
    assert not out.exists()  # checked before any case ran: no movie, no folder
    # the same experiment labelled at the case's angle is accepted
    ThicknessMovie(h, np.array([0.0, 0.1]), x, x[:10] - 0.03, "experiment", 23.02,
                   fields={"valid": np.ones(h.shape, np.uint8)}).save(tmp_path / "exp_23.h5")
    assert sw.load_sweep(path).cases[0].experiment.endswith("exp_23.h5")
