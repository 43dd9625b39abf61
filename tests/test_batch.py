"""``moire batch``: ``moire process`` over experiment folders as tasks on the sweep engine.

Synthetic experiments (moire.synth): a known thickness field rendered into
fringe images, so that the batch's movies can be checked against the truth
and against a direct ``moire process`` of the same folder.
"""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from moire import batch, synth
from moire.cli import main
from moire.movie import movie_info, read_movie
from moire.sweep import read_results

N = 192


def _experiment(folder, g, volume_m3, seed):
    """Reference, plate and a 3-frame movie of a spreading release; returns the true last frame."""
    folder.mkdir(parents=True)
    x = (np.arange(N) - 60) * g.pixel_size_m
    y = (np.arange(N) - N / 2) * g.pixel_size_m
    ref = synth.render(None, g, shape=(N, N), seed=seed)
    cv2.imwrite(str(folder / "reference.png"), ref.image)
    plate = synth.render(synth.plate_profile((N, N), (40, 50, 140, 150), 0.01), g, seed=seed, frame_seed=50)
    cv2.imwrite(str(folder / "plate.png"), plate.image)
    (folder / "frames").mkdir()
    hs = [np.zeros((N, N))] + [synth.spreading_release(x, y, t, volume_m3=volume_m3) for t in (0.85, 1.0)]
    frames = list(synth.render_movie(hs, g, seed=seed))
    for i, fr in enumerate(frames):
        cv2.imwrite(str(folder / "frames" / f"f{i}.png"), fr.image)
    (folder / "experiment.toml").write_text('reference = "reference.png"\nplate = "plate.png"\n'
                                            "plate_thickness_mm = 10.0\n")
    return frames


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """ROOT with shared defaults, two good experiment folders and one whose reference is too small."""
    root = tmp_path_factory.mktemp("lab")
    g = synth.FringeGeometry()
    (root / "experiment.toml").write_text(f"pixel_size_mm = {g.pixel_size_m * 1e3!r}\nfps = 25.0\nangle_deg = 23.0\n")
    truth = {"run_a": _experiment(root / "run_a", g, 15e-6, seed=4),
             "run b": _experiment(root / "run b", g, 20e-6, seed=5)}
    _experiment(root / "run_c", g, 8e-6, seed=6)
    cv2.imwrite(str(root / "run_c" / "reference.png"), np.full((64, 64), 100, np.uint8))
    return root, truth


def _batch(args, capsys):
    rc = main(["batch", *[str(a) for a in args], "--no-progress"])
    out, err = capsys.readouterr()
    return rc, json.loads(out.strip().splitlines()[-1]) if out.strip() else None, err


def test_batch_on_a_cluster_measures_each_folder_like_moire_process(lab, scheduler, tmp_path, capsys):
    root, truth = lab
    out = tmp_path / "out"
    rc, summary, err = _batch([root, "--scheduler", scheduler, "-o", out], capsys)
    # run_c fails (bad input, as `moire process` alone exits 2 on it); the others finish; the batch
    # exits 2 as well (QA qa11 F12: 1, the internal-error status, which a retrying script cannot tell
    # from a crash)
    assert rc == 2
    assert summary["experiments"] == 3 and summary["ok"] == 2 and summary["failed"] == 1
    rows = {r["name"]: r for r in read_results(out / "results.csv")}
    assert set(rows) == {"run_a", "run-b", "run_c"}  # names made filesystem-safe
    assert rows["run_c"]["status"] == "failed" and "reference" in rows["run_c"]["error"]
    assert not (out / "run_c.h5").exists()

    for name, folder in (("run_a", "run_a"), ("run-b", "run b")):
        r = rows[name]
        assert r["status"] == "ok" and r["n_frames"] == 3 and r["angle_deg"] == 23.0
        m = read_movie(out / f"{name}.h5")
        assert m.kind == "experiment" and movie_info(out / f"{name}.h5")["complete"] == 1
        # the measured thickness is the rendered one (the pipeline's accuracy survives the batch)
        v = m.fields["valid"].astype(bool)
        err_m = (m.thickness - np.stack([fr.thickness for fr in truth[folder]]))[v]
        assert np.sqrt(np.mean(err_m ** 2)) < 0.05e-3
        # ... and bit for bit what `moire process` writes for the same folder
        direct = tmp_path / f"direct_{name}.h5"
        exp = next(e for e in batch.find_experiments([root]) if e.name == name)
        assert main(exp.argv(direct)) == 0
        np.testing.assert_array_equal(read_movie(direct).thickness, m.thickness)
    assert rows["run-b"]["volume_m3"] > rows["run_a"]["volume_m3"]  # 20 against 15 cm3 released

    # rerun: the finished folders are skipped, the failing one is tried again
    stamps = {p.name: p.stat().st_mtime_ns for p in out.glob("*.h5")}
    rc, summary, err = _batch([root, "--scheduler", scheduler, "-o", out], capsys)
    assert rc == 2 and summary["cached"] == 2 and summary["failed"] == 1
    assert stamps == {p.name: p.stat().st_mtime_ns for p in out.glob("*.h5")}


def test_one_experiment_folder_serially(lab, tmp_path, capsys):
    root, _ = lab
    rc, summary, err = _batch([root / "run_a", "--serial", "-o", tmp_path], capsys)
    # without ROOT's defaults the folder lacks its pixel size: refused before anything runs
    assert rc == 2 and "pixel_size_mm is missing" in err
    (tmp_path / "one").mkdir()
    single = tmp_path / "one" / "run_a"
    single.mkdir()
    for f in ("reference.png", "plate.png"):
        (single / f).write_bytes((root / "run_a" / f).read_bytes())
    (single / "frames").symlink_to(root / "run_a" / "frames")
    (single / "experiment.toml").write_text((root / "run_a" / "experiment.toml").read_text()
                                            + "pixel_size_mm = 0.5\nfps = 25.0\n")
    rc, summary, err = _batch([single, "--serial", "-o", tmp_path / "o"], capsys)
    assert rc == 0 and summary["ok"] == 1, err
    assert read_results(tmp_path / "o" / "results.csv")[0]["n_frames"] == 3


@pytest.mark.parametrize("toml, reason", [
    ('reference = "reference.png"\nplate = "plate.png"\npixel_size_m = 0.5\n', "did you mean 'pixel_size_mm'?"),
    ('reference = "nope.png"\nplate = "plate.png"\npixel_size_mm = 0.5\n', "reference not found"),
    ('plate = "plate.png"\npixel_size_mm = 0.5\n', "exactly one of reference"),
    ('reference = "reference.png"\npixel_size_mm = 0.5\n', "one calibration"),
    ('reference = "reference.png"\nplate = "plate.png"\npixel_size_mm = 0.5\nno_defects = 1\n', "true or false"),
    ('reference = "reference.png"\nplate = "plate.png"\npixel_size_mm = 0.5\n', "no images"),  # frames/ empty
])
def test_bad_experiment_folder_exits_2_before_any_runs(toml, reason, lab, tmp_path, capsys):
    root, _ = lab
    d = tmp_path / "root" / "x"
    d.mkdir(parents=True)
    for f in ("reference.png", "plate.png"):
        (d / f).write_bytes((root / "run_a" / f).read_bytes())
    (d / "frames").mkdir()
    (d / "experiment.toml").write_text(toml)
    out = tmp_path / "out"
    rc, _, err = _batch([tmp_path / "root", "--serial", "-o", out], capsys)
    assert rc == 2 and reason in err and err.count("\n") == 1
    assert not out.exists()


def test_a_root_without_experiments_is_bad_input(tmp_path, capsys):
    rc, _, err = _batch([tmp_path, "--serial", "-o", tmp_path / "out"], capsys)
    assert rc == 2 and "no experiment.toml" in err
    assert not (tmp_path / "out").exists()
    (tmp_path / "notes.txt").write_text("a file, not a folder")
    rc, _, err = _batch([tmp_path / "notes.txt", "--serial", "-o", tmp_path / "out"], capsys)
    assert rc == 2 and "not a folder" in err


def test_argv_spells_every_option_as_moire_process_flags(tmp_path):
    e = batch.Experiment(index=0, name="a", folder=str(tmp_path), options={
        "frames": ["/d/f0.png", "/d/f1.png"], "reference": "/d/r.png", "plate": ["/d/p1.png", "/d/p2.png"],
        "plate_thickness_mm": [5.0, 10.0], "plate_roi": [[1, 2, 3, 4], [5, 6, 7, 8]], "pixel_size_mm": 0.25,
        "downslope": "-x", "no_defects": True, "roi": [0, 0, 64, 64], "projector_side": "+x", "plate_cycles": [0, 1]})
    assert e.argv("/o/a.h5") == [
        "process", "/d/f0.png", "/d/f1.png", "--reference=/d/r.png", "--plate=/d/p1.png", "--plate=/d/p2.png",
        "--plate-thickness-mm=5.0", "--plate-thickness-mm=10.0", "--plate-roi=1,2,3,4", "--plate-roi=5,6,7,8",
        "--projector-side=+x", "--plate-cycles=0", "--plate-cycles=1", "--pixel-size-mm=0.25", "--roi=0,0,64,64", "--downslope=-x", "--no-defects", "--quiet", "--output=/o/a.h5"]


@pytest.mark.parametrize("line, reason", [
    ("fps = -3", "--fps must be finite and > 0"),
    ("roi = [10, 10]", "--roi: expected X0,Y0,X1,Y1"),
    ('carrier = "abc"', "--carrier expects PERIOD_PX"),
    ("plate_thickness_mm = [10, 5]", "one --plate-thickness-mm per --plate"),
    ("plate_roi = [0, 0, 900, 900]", "outside"),
    ("release_frame = 99", "--release-frame 99"),
    ("bit_depth = 7", "--bit-depth"),
])
def test_bad_option_values_exit_2_before_any_runs(line, reason, lab, tmp_path, capsys):
    # QA: values `moire process` refuses at its start were found only when the task ran: exit 1
    # and an output folder after the whole batch
    root, _ = lab
    d = tmp_path / "root" / "x"
    shutil.copytree(root / "run_a", d)
    keys = {"reference": '"reference.png"', "plate": '"plate.png"', "plate_thickness_mm": "10.0",
            "pixel_size_mm": "0.8", "fps": "25.0"}
    key, value = (v.strip() for v in line.split("=", 1))
    keys[key] = value
    (d / "experiment.toml").write_text("".join(f"{k} = {v}\n" for k, v in keys.items()))
    out = tmp_path / "out"
    rc, _, err = _batch([tmp_path / "root", "--serial", "-o", out], capsys)
    assert rc == 2 and reason in err and err.count("\n") == 1, err
    assert "experiment.toml" in err and not out.exists()


def test_the_results_row_takes_the_files_deposit_figures_not_a_dark_last_frame(tmp_path):
    """moire process takes the deposit figures from the last frame that shows fringes (lights off
    before the camera stopped); the batch's row read the last frame itself: volume 0, L and W NaN
    (QA qa11 F8)."""
    from moire.movie import MovieWriter, deposit_figures

    x = np.arange(60) * 1e-3
    y = (np.arange(40) - 20) * 1e-3
    X, Y = np.meshgrid(x, y)
    h = np.clip(3e-3 * (1 - ((X - 0.03) / 0.02) ** 2 - (Y / 0.012) ** 2), 0, None)
    fig = deposit_figures(h, x, y)
    path = tmp_path / "m.h5"
    w = MovieWriter(path, x, y, kind="experiment", angle_deg=23.0, fields=("valid",))
    w.append(0.0, h, valid=np.ones(h.shape, np.uint8))
    w.append(0.1, np.full(h.shape, np.nan), valid=np.zeros(h.shape, np.uint8))  # the lights went off
    w.set_attrs(**fig)
    w.close()
    row = batch._movie_summary(path)
    assert row["n_frames"] == 2
    assert row["figures"]["volume_m3"] == pytest.approx(fig["volume_m3"], rel=1e-12) and fig["volume_m3"] > 0
    assert row["figures"]["deposit_length_m"] == pytest.approx(fig["deposit_length_m"])
