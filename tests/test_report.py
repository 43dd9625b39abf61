"""compare.report and `moire compare`: the scores contract, the report folder, bad input."""

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from compare.report import compare_movies, write_report
from moire.cli import main
from moire.movie import MovieWriter, ThicknessMovie

DX = 2e-3
X = (np.arange(-25, 125) + 0.5) * DX
Y = (np.arange(-30, 30) + 0.5) * DX
XX, YY = np.meshgrid(X, Y)
T = np.linspace(0.0, 2.0, 9)


def spreading(t, cx_speed=0.05, hmax=6e-3):
    a, b = 0.04 + 0.03 * t, 0.03 + 0.005 * t
    return np.clip(hmax / (1 + t) * (1 - ((XX - cx_speed * t) / a) ** 2 - (YY / b) ** 2), 0.0, None)


def make(kind="experiment", angle=23.0, speed=0.05, x=X, t=T, params=None):
    frames = np.stack([spreading(tt, speed) for tt in t])
    fields = {"valid": np.ones(frames.shape, np.uint8)} if kind == "experiment" else {}
    return ThicknessMovie(frames, t, x, Y, kind, angle, parameters=params or {}, fields=fields)


MODEL_PARAMS = {"material": {"friction": "pouliquen", "delta1_deg": 21.0},
                "release": {"shape": "cap", "height_m": 0.031, "sphere_radius_m": 0.06}}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("movies")
    make().save(d / "exp.h5")
    make("simulation", speed=0.06, params=MODEL_PARAMS).save(d / "model.h5")
    return d


def test_identical_movies_score_perfectly():
    s = compare_movies(make(), make("simulation"))
    assert s["alignment"]["shift_x_m"] == 0.0 and s["alignment"]["shift_y_m"] == 0.0
    assert s["alignment"]["time_offset_s"] == 0.0 and s["alignment"]["max_time_mismatch_s"] == 0.0
    assert all(v == 0.0 for v in s["deposit"]["relative_error"].values() if v is not None)
    assert s["profile"] == {"rmse_m": 0.0, "max_error_m": 0.0}
    assert s["contours"] and all(c["jaccard"] == 1.0 and c["hausdorff_m"] == 0.0 and c["mean_distance_m"] == 0.0
                                 for c in s["contours"])
    assert len(s["times"]) == T.size
    for t in s["times"]:
        assert t["jaccard"] == 1.0 and t["profile_rmse_m"] == 0.0
        assert t["front_x_m"]["experiment"] == t["front_x_m"]["model"]


def test_notes_say_when_the_deposits_are_not_deposits():
    def at_rest(m, t_rest):
        m.attrs["time_to_rest_s"] = t_rest
        return m

    # the spreading flow's front moves 2 cm a frame up to its last frame: not arrested, a lower bound
    notes = compare_movies(make(), at_rest(make("simulation"), 2.0))["notes"]
    assert len(notes) == 1 and "experiment's front was still moving" in notes[0] and "(>= 2 s)" in notes[0]
    notes = compare_movies(make(), make("simulation"))["notes"]  # no time_to_rest_s: never at rest
    assert len(notes) == 3 and "had not come to rest by its last frame (t = 2 s)" in notes[0]
    assert "experiment's front was still moving" in notes[1] and "model's front was still moving" in notes[2]
    single = make(t=T[:1])  # the experiment's only frame is the release
    notes = compare_movies(single, at_rest(make("simulation"), 2.0))["notes"]
    assert len(notes) == 1 and "last frame (t = 0 s)" in notes[0] and "(t = 2 s)" in notes[0]


def test_scores_follow_the_contract_and_see_a_longer_runout():
    s = compare_movies(make(), make("simulation", speed=0.06))
    assert {"shift_x_m", "shift_y_m", "time_offset_s"} <= set(s["alignment"])
    assert set(s["deposit"]) == {"experiment", "model", "relative_error", "edges", "bounds"}  # nothing cut
    assert s["deposit"]["edges"] == {"experiment": [], "model": []}
    # the flow spreads up to its last frame: its front's arrest is a lower bound, no edge cuts anything
    assert s["deposit"]["bounds"]["experiment"] == {"front_stop_s": "lower"}
    assert s["deposit"]["experiment"]["front_stop_s"] == 2.0 and s["deposit"]["relative_error"]["front_stop_s"] is None
    assert {"level_m", "jaccard", "mean_distance_m", "hausdorff_m"} <= set(s["contours"][0])
    assert set(s["profile"]) == {"rmse_m", "max_error_m"}
    assert {"time_s", "jaccard", "profile_rmse_m", "front_x_m"} <= set(s["times"][0])
    json.dumps(s, allow_nan=False)  # strict JSON: undefined values are None
    dep = s["deposit"]
    # the model front runs 0.01 m/s faster for 2 s: 2 cm further, seen despite the alignment
    assert dep["model"]["runout_m"] - dep["experiment"]["runout_m"] == pytest.approx(0.02, abs=DX)
    assert dep["relative_error"]["runout_m"] > 0 and s["contours"][0]["jaccard"] < 1.0
    assert s["times"][0]["jaccard"] == 1.0  # same release


@pytest.fixture(scope="module")
def report(files, tmp_path_factory):
    out = tmp_path_factory.mktemp("reports") / "report"
    return out, write_report(files / "exp.h5", files / "model.h5", out)


def test_report_folder_scores_figures_and_html(report):
    out, s = report
    assert json.loads((out / "scores.json").read_text()) == s
    shipped = sorted(p.name for p in (out / "figures").iterdir())
    assert {"time_evolution.png", "time_evolution.pdf", "deposit.png", "friction_law.pdf"} <= set(shipped)
    html = (out / "index.html").read_text()
    for name in shipped:  # the HTML names every figure it ships ...
        assert f"figures/{name}" in html
    assert sorted(Path(p).name for p in s["figures"]) == shipped
    # ... and opens from disk: images embedded, links relative
    for ref in re.findall(r"(?:src|href)='([^']*)'", html):
        assert ref.startswith("data:image/png;base64,") or not (ref.startswith("/") or "://" in ref)
        if not ref.startswith("data:"):
            assert (out / ref).is_file()
    assert "Jaccard" in html and "delta1_deg" in html  # score tables and the model's parameters
    assert [p.name for p in out.parent.iterdir()] == ["report"]  # no temporary folder left


def test_rewriting_a_report_replaces_it_but_never_a_foreign_folder(files, report, tmp_path):
    out = tmp_path / "report"
    shutil.copytree(report[0], out)
    (out / "figures" / "stale.png").write_bytes(b"x")
    write_report(files / "exp.h5", files / "model.h5", out)
    assert not (out / "figures" / "stale.png").exists()
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "chapter1.tex").write_text("precious")
    assert main(["compare", str(files / "exp.h5"), str(files / "model.h5"), "-o", str(foreign)]) == 2
    assert (foreign / "chapter1.tex").read_text() == "precious"


def test_cli_prints_the_figures_json_last(files, tmp_path, capsys):
    assert main(["compare", str(files / "exp.h5"), str(files / "model.h5"), "-o", str(tmp_path / "rep")]) == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["relative_error"]["runout_m"] > 0 and last["matched_times"] == T.size
    assert (tmp_path / "rep" / "index.html").is_file()


def _empty_movie(path):
    w = MovieWriter(path, X, Y, kind="simulation", angle_deg=23.0)
    w.close()


@pytest.mark.parametrize("case, reason", [
    ("not_a_movie", "not an HDF5 file"),
    ("angle", "plane angles differ"),
    ("space", "do not overlap in space"),
    ("time", "do not overlap in time"),
    ("empty", "empty"),
])
def test_bad_input_exits_2_with_one_line_and_no_report(files, tmp_path, capsys, case, reason):
    model = tmp_path / "model.h5"
    if case == "not_a_movie":
        model.write_text("this is not HDF5\n")
    elif case == "angle":
        make("simulation", angle=25.0).save(model)
    elif case == "space":
        make("simulation", x=X + 2.0).save(model)
    elif case == "time":
        make("simulation", t=T + 10.0).save(model)
    else:
        _empty_movie(model)
    out = tmp_path / "rep"
    assert main(["compare", str(files / "exp.h5"), str(model), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and reason in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.h5"]  # nothing written


def test_the_inputs_own_notes_travel_with_the_scores(files, tmp_path):
    # moire process's notes (a misregistered reference, folded harmonics) qualify every score of
    # the comparison; they were left behind in the experiment's file
    import shutil

    import h5py

    exp = tmp_path / "exp.h5"
    shutil.copy(files / "exp.h5", exp)
    note = "the bare plane around the mass reads +0.34 to +0.35 mm in 4 of the 4 frames where it is in view"
    with h5py.File(exp, "r+") as f:
        f.attrs["notes"] = note
    s = write_report(exp, files / "model.h5", tmp_path / "r")
    assert s["inputs"]["experiment"]["notes"] == note and s["inputs"]["model"]["notes"] == ""
    assert f"<b>The experiment's own notes</b> (from the file): {note}" in (tmp_path / "r" / "index.html").read_text()
    assert json.loads((tmp_path / "r" / "scores.json").read_text())["inputs"]["experiment"]["notes"] == note
