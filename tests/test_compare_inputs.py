"""`moire compare` refuses inputs in the wrong role or with an unusable angle (exit 2, one line)."""

import numpy as np
import pytest

from compare.report import compare_movies
from moire.cli import main
from moire.movie import ThicknessMovie

DX = 2e-3
X = (np.arange(-20, 60) + 0.5) * DX
Y = (np.arange(-20, 20) + 0.5) * DX
XX, YY = np.meshgrid(X, Y)
T = np.linspace(0.0, 1.0, 5)


def make(kind, angle=23.0):
    frames = np.stack([np.clip(4e-3 * (1 - ((XX - 0.05 * t) / 0.03) ** 2 - (YY / 0.02) ** 2), 0, None) for t in T])
    fields = {"valid": np.ones(frames.shape, np.uint8)} if kind == "experiment" else {}
    return ThicknessMovie(frames.astype(np.float32), T, X, Y, kind, angle, fields=fields)


@pytest.mark.parametrize("kinds, reason", [
    (("experiment", "experiment"), "exp_b.h5 is an 'experiment' movie, not a simulation"),
    (("simulation", "experiment"), "exp_a.h5 is a 'simulation' movie, not an experiment"),
    (("simulation", "simulation"), "exp_a.h5 is a 'simulation' movie, not an experiment"),
])
def test_movies_in_the_wrong_role_exit_2(tmp_path, capsys, kinds, reason):
    make(kinds[0]).save(tmp_path / "exp_a.h5")
    make(kinds[1]).save(tmp_path / "exp_b.h5")
    out = tmp_path / "rep"
    assert main(["compare", str(tmp_path / "exp_a.h5"), str(tmp_path / "exp_b.h5"), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and reason in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("side", ["experiment", "model"])
def test_a_non_finite_angle_is_refused(tmp_path, capsys, side):
    exp = make("experiment", angle=np.nan if side == "experiment" else 23.0)
    model = make("simulation", angle=np.nan if side == "model" else 23.0)
    with pytest.raises(Exception, match=f"{side} movie's plane angle is not a finite number"):
        compare_movies(exp, model)
    exp.save(tmp_path / "e.h5")
    model.save(tmp_path / "m.h5")
    assert main(["compare", str(tmp_path / "e.h5"), str(tmp_path / "m.h5"), "-o", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a finite number" in err
    # a finite angle 0.04 deg away is still accepted (within the tolerance)
    assert compare_movies(make("experiment", 23.0), make("simulation", 23.04))["alignment"]["time_offset_s"] == 0.0


def test_a_refusal_while_reading_names_the_file(tmp_path, capsys):
    import h5py

    make("experiment").save(tmp_path / "e.h5")
    make("simulation").save(tmp_path / "short_time.h5")
    with h5py.File(tmp_path / "short_time.h5", "a") as f:
        f["time"].resize((3,))  # 3 times for 5 frames
    assert main(["compare", str(tmp_path / "e.h5"), str(tmp_path / "short_time.h5"), "-o", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"model {tmp_path / 'short_time.h5'}: coordinates do not match" in err
    assert "time (3,)" in err and not (tmp_path / "r").exists()
