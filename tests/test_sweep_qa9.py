"""Sweep QA round 3 (qa9): a rerun notices a release file or an experiment movie changed under its path."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from moire import sweep as sw
from moire.movie import ThicknessMovie, read_movie

BASE = """
[plane]
angle_deg = 23.0
x_min_m = -0.06
x_max_m = 0.18
y_min_m = -0.06
y_max_m = 0.06

[release]
shape = "file"
path = "h0.npy"

[numerics]
scheme = "godunov"
dx_m = 3e-3
t_end_s = 0.2
output_every_s = 0.1
"""


def small_cap(nx=80, ny=40, dx=3e-3):
    x = -0.06 + (np.arange(nx) + 0.5) * dx
    y = -0.06 + (np.arange(ny) + 0.5) * dx
    X, Y = np.meshgrid(x, y)
    R, H = 0.037, 0.021
    return np.maximum(np.sqrt(np.maximum(R * R - X * X - Y * Y, 0.0)) - (R - H), 0.0)


def make(folder: Path, body: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "base.toml").write_text(BASE)
    np.save(folder / "h0.npy", small_cap())
    (folder / "sweep.toml").write_text('base = "base.toml"\n' + body)
    return folder / "sweep.toml"


def run(path: Path, out: Path) -> list[dict]:
    with sw.SerialEngine() as engine:
        return sw.run_sweep(sw.load_sweep(path), out, engine, progress=False, plot=False)


def test_a_changed_release_file_is_run_again(tmp_path):
    # F5: the release was re-measured (twice the thickness) under the same name; the rerun
    # reported both cases "cached" with the old volume 4.12e-5 m^3 (the direct run: 7.07e-5)
    path = make(tmp_path, '[vary]\n"plane.angle_deg" = [22.0, 24.0]\n')
    out = tmp_path / "out"
    first = run(path, out)
    assert [r["status"] for r in first] == ["ok", "ok"]

    def released(row):  # the volume of the movie's first frame, m^3
        return float(read_movie(out / Path(row["movie"]).name).thickness[0].sum(dtype=np.float64)) * 9e-6

    v1 = released(first[0])
    assert v1 == pytest.approx(small_cap().sum() * 9e-6, rel=1e-6)
    again = run(path, out)  # unchanged: reused
    assert all(r["cached"] for r in again)
    assert again[0]["figures"]["volume_m3"] == first[0]["figures"]["volume_m3"]
    np.save(tmp_path / "h0.npy", 2 * small_cap())
    third = run(path, out)
    assert [r["cached"] for r in third] == [False, False]
    assert released(third[0]) == pytest.approx(2 * v1, rel=1e-6)
    assert third[0]["figures"]["volume_m3"] > 1.5 * first[0]["figures"]["volume_m3"]
    # the same volume moved by 3 cells: nothing in the resolved scene but the file's hash differs
    np.save(tmp_path / "h0.npy", np.roll(2 * small_cap(), 3, axis=1))
    fourth = run(path, out)
    assert [r["cached"] for r in fourth] == [False, False]
    m = read_movie(out / Path(fourth[0]["movie"]).name)
    assert np.array_equal(m.thickness[0], np.roll(2 * small_cap(), 3, axis=1).astype(np.float32))
    stored = m.parameters["release"]["file_sha256"]
    assert stored == sw.load_sweep(path).cases[0].resolved["release"]["file_sha256"]


def test_a_release_file_changed_after_the_sweep_was_checked_fails_its_case(tmp_path):
    path = make(tmp_path, '[vary]\n"plane.angle_deg" = [22.0]\n')
    sweep = sw.load_sweep(path)
    np.save(tmp_path / "h0.npy", 2 * small_cap())  # between the check and the run
    with sw.SerialEngine() as engine:
        (row,) = sw.run_sweep(sweep, tmp_path / "out", engine, progress=False, plot=False)
    assert row["status"] == "failed" and "changed since this scene was resolved" in row["error"]


def test_a_changed_experiment_movie_is_scored_again(tmp_path):
    path = make(tmp_path, 'experiment = "exp.h5"\n[vary]\n"plane.angle_deg" = [23.0]\n')
    out = tmp_path / "out"
    seed = make(tmp_path / "seed", '[vary]\n"plane.angle_deg" = [23.0]\n')
    (model,) = run(seed, tmp_path / "seed" / "out")
    m = read_movie(tmp_path / "seed" / "out" / Path(model["movie"]).name)

    def experiment(scale):
        ThicknessMovie(thickness=m.thickness * scale, time=m.time, x=m.x, y=m.y, kind="experiment",
                       angle_deg=m.angle_deg, fields={"valid": np.ones(m.thickness.shape, np.uint8)}
                       ).save(tmp_path / "exp.h5")

    experiment(1.0)
    (row,) = run(path, out)
    h_exp = row["scores"]["deposit"]["experiment"]["max_thickness_m"]
    assert h_exp == pytest.approx(row["scores"]["deposit"]["model"]["max_thickness_m"], rel=1e-6)
    assert row["scores"]["profile"]["rmse_m"] == pytest.approx(0.0, abs=1e-9)
    (row,) = run(path, out)
    assert row["cached"]
    experiment(0.5)  # re-processed under the same name: half as thick
    (row,) = run(path, out)
    assert not row["cached"]  # was reused with the old scores
    assert row["scores"]["deposit"]["experiment"]["max_thickness_m"] == pytest.approx(h_exp / 2, rel=1e-6)
    assert row["scores"]["profile"]["rmse_m"] > 1e-4
    side = json.loads((out / f"{row['name']}.json").read_text())
    assert side["experiment_sha256"] == sw.load_sweep(path).cases[0].experiment_sha256


def test_a_movie_made_by_another_software_version_is_run_again(tmp_path):
    import h5py

    from moire.movie import SOFTWARE_VERSION

    path = make(tmp_path, '[vary]\n"plane.angle_deg" = [22.0]\n')
    out = tmp_path / "out"
    (row,) = run(path, out)
    movie = out / Path(row["movie"]).name
    (again,) = run(path, out)
    assert again["cached"]
    with h5py.File(movie, "r+") as f:
        assert f.attrs["software_version"] == SOFTWARE_VERSION
        f.attrs["software_version"] = "0.0.1"
    (third,) = run(path, out)
    assert not third["cached"]
    with h5py.File(movie, "r") as f:
        assert f.attrs["software_version"] == SOFTWARE_VERSION
