"""The shipped sample and `moire demo`: measure, simulate, compare on the sample frames."""

import json
from pathlib import Path

import numpy as np
import pytest

from compare.metrics import centreline_profile, profile_errors
from moire.cli import main
from moire.demo import find_sample
from moire.movie import InputError, deposit_figures, read_movie

SAMPLE = Path(__file__).resolve().parent.parent / "sample_frames"


def test_the_sample_is_complete_small_and_consistent_with_its_truth():
    meta = json.loads((SAMPLE / "sample.json").read_text())
    frames = sorted((SAMPLE / "frames").glob("frame_*.png"))
    assert len(frames) == meta["n_frames"] and 30 <= len(frames) <= 50
    size = sum(p.stat().st_size for p in SAMPLE.rglob("*") if p.is_file())
    assert size <= 20e6
    truth = read_movie(SAMPLE / "truth.h5", frames=[-1])
    fig = deposit_figures(truth.thickness[0], truth.x, truth.y)
    for k in ("deposit_length_m", "deposit_width_m", "max_thickness_m", "runout_m"):
        assert fig[k] == pytest.approx(meta["truth_deposit"][k], rel=1e-4)
    # the paper's medium cap at 23 deg: a deposit near 45 cm long and 3 mm thick (sec. 5.3)
    assert 0.38 < fig["deposit_length_m"] < 0.50 and 2.4e-3 < fig["max_thickness_m"] < 3.4e-3
    assert find_sample() == SAMPLE or (find_sample() / "sample.json").read_text() == (SAMPLE / "sample.json").read_text()


def test_demo_measures_the_truth_and_writes_a_complete_report(tmp_path, capsys):
    out = tmp_path / "demo"
    # a coarse finite-volume model keeps the test short; the demo itself runs the scene as it is
    assert main(["demo", "-o", str(out), "--quiet", "--set", 'numerics.scheme="godunov"',
                 "--set", "numerics.dx_m=0.006"]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == f"report: {out / 'index.html'}"
    for name in ("experiment.h5", "model.h5", "scores.json", "index.html", "demo.json"):
        assert (out / name).is_file(), name
    assert (out / "figures" / "time_evolution.png").is_file()
    res = json.loads((out / "demo.json").read_text())
    assert res["model"]["scheme"] == "godunov" and set(res["wall_s"]) >= {"measure_s", "simulate_s", "compare_s"}
    html = (out / "index.html").read_text()
    assert "experiment.h5" in html and ".partial" not in html
    # the measurement recovers the ground truth's deposit
    m = res["measurement"]
    for k in ("deposit_length_m", "deposit_width_m"):
        assert abs(m["relative_error_vs_truth"][k]) < 0.02, k
    # the deposit's thickness along y = 0 (the truth on the same pixels, the measured
    # origin may differ from the true one by a fraction of a pixel)
    exp = read_movie(out / "experiment.h5", frames=[-1])
    truth = read_movie(SAMPLE / "truth.h5", frames=[-1])
    pe = centreline_profile(exp.thickness[0], exp.y)
    pt = np.interp(exp.x, truth.x, centreline_profile(truth.thickness[0], truth.y))
    err = profile_errors(pt, pe)
    assert err["rmse_m"] < 0.15e-3 and err["max_error_m"] < 1e-3  # the band-pass rounds the sharp front
    # the comparison sees the same release and a model deposit of the paper's size
    s = json.loads((out / "scores.json").read_text())
    assert s["times"][0]["time_s"] == 0.0 and s["times"][0]["jaccard"] > 0.9
    assert abs(s["alignment"]["shift_x_m"]) < 3e-3 and abs(s["alignment"]["shift_y_m"]) < 3e-3
    assert abs(s["deposit"]["relative_error"]["deposit_length_m"]) < 0.15
    assert [p.name for p in tmp_path.iterdir()] == ["demo"]


def test_demo_refuses_a_folder_that_is_not_a_previous_demo(tmp_path, capsys):
    d = tmp_path / "notes"
    d.mkdir()
    (d / "keep.txt").write_text("mine")
    assert main(["demo", "-o", str(d), "--quiet"]) == 2
    assert "not a previous demo" in capsys.readouterr().err
    assert (d / "keep.txt").read_text() == "mine"
    with pytest.raises(InputError, match="not a sample folder"):
        find_sample(tmp_path)
