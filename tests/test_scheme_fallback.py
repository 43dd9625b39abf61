"""scheme = "auto" falls back to the finite-volume scheme when the element mesh fails.

The scene: the paper's large cap at 27 deg on a coarse grid (1 cm cells) with 20 x 20 elements;
the narrowing front of its mesh twists at t = 10.0 s (measured), a second of work.
"""

import h5py
import numpy as np
import pytest

from moire.movie import read_movie
from sim import lagrange as lg
from sim.run import run_to_file, simulate
from sim.scene import scene_from_dict

T_END = 10.5


def _scene(scheme="auto"):
    return scene_from_dict({
        "plane": {"angle_deg": 27.0, "x_min_m": -0.12, "x_max_m": 2.4, "y_min_m": -0.3, "y_max_m": 0.3},
        "release": {"shape": "cap", "preset": "large"},
        "numerics": {"scheme": scheme, "dx_m": 1e-2, "n_elements": 20, "t_end_s": T_END, "output_every_s": 0.5}})


@pytest.fixture(scope="module")
def godunov():
    """The same scene run with the finite-volume scheme asked for explicitly."""
    return simulate(_scene("godunov"))


def test_the_scene_twists_the_element_mesh():
    with pytest.raises(lg.LagrangeBlowUp) as exc:
        lg.simulate_lagrange(_scene())
    assert exc.value.reason == "twisted" and 9.0 < exc.value.time_s < T_END


def test_run_to_file_reruns_with_godunov_into_a_fresh_complete_file(tmp_path, capsys, godunov):
    out = tmp_path / "m.h5"
    res = run_to_file(_scene(), out)
    assert res.scheme == "godunov"
    assert res.scheme_reason.startswith("auto:") and "twisted at t = 10" in res.scheme_reason
    assert "finite-volume" in res.scheme_reason
    err = capsys.readouterr().err
    assert "twisted at t = 10" in err and "Warning" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.h5"]  # no partial file left
    with h5py.File(out) as h:
        assert h.attrs["complete"] == 1 and h.attrs["scheme"] == "godunov"
        assert "error" not in h.attrs
    mv = read_movie(out)
    # every frame from t = 0 to t_end, once, all from the finite-volume run (none of the
    # Lagrangian frames written before the twist)
    assert np.allclose(mv.time, np.arange(0.0, T_END + 1e-9, 0.5))
    assert mv.thickness.shape == godunov.movie.thickness.shape
    assert np.array_equal(mv.thickness, godunov.movie.thickness)
    assert np.array_equal(mv.fields["velocity_x"], godunov.movie.fields["velocity_x"])
    for key, val in godunov.figures.items():
        assert res.figures[key] == pytest.approx(val, nan_ok=True), key


def test_simulate_without_writer_reruns(godunov):
    res = simulate(_scene())
    assert res.scheme == "godunov" and "twisted" in res.scheme_reason
    assert res.movie.attrs["scheme"] == "godunov" and res.movie.attrs["scheme_reason"] == res.scheme_reason
    assert np.array_equal(res.movie.thickness, godunov.movie.thickness)
    assert np.array_equal(res.final_h, godunov.final_h)


def test_caller_writer_with_frames_gets_the_error_and_the_advice():
    got = []

    class W:
        def append(self, t, h, velocity_x, velocity_y):
            got.append(t)

    with pytest.raises(lg.LagrangeBlowUp) as exc:
        simulate(_scene(), writer=W())
    msg = str(exc.value)
    assert exc.value.one_line and "\n" not in msg
    assert "numerics.scheme = 'godunov'" in msg and "t = 10" in msg
    assert got and got[0] == 0.0 and exc.value.reason == "twisted"


def test_explicit_lagrange_does_not_fall_back(tmp_path):
    out = tmp_path / "l.h5"
    with pytest.raises(lg.LagrangeBlowUp):
        run_to_file(_scene("lagrange"), out)
    with h5py.File(out) as h:  # the partial Lagrangian file, marked incomplete
        assert h.attrs["complete"] == 0 and "twisted" in h.attrs["error"]
