"""`moire process` / `moire batch` unit slips and a missing frame rate, refused at the start
(QA round 4, qa10_moire F6 and F11)."""

from __future__ import annotations

import shutil

from moire.cli import main
from tests.test_batch import _batch, lab  # noqa: F401  (lab: the batch tests' recordings, a fixture)
from tests.test_process_cli import _args, scene  # noqa: F401  (scene: a fixture)


def test_pixel_size_and_plate_thickness_in_the_wrong_unit_are_refused(scene, tmp_path, bad_input):  # noqa: F811
    """F11: --pixel-size-mm 0.0008 (m written as mm: a 192 px field 0.15 mm across), 800 (um: 154 m)
    and --plate-thickness-mm 0.01 (every thickness 1000x too small) ran, exit 0, 100 % trusted."""
    d, _, _ = scene
    out = tmp_path / "o.h5"
    for px in ("0.0008", "800"):
        e = bad_input(_args(d, out, **{"--pixel-size-mm": px}), out)
        assert "no granular-flow field" in e and "in mm" in e
    e = bad_input(_args(d, out, **{"--plate-thickness-mm": "0.01"}), out)
    assert "a calibration plate is 0.2 to 200 mm thick" in e
    assert main(_args(d, out, **{"--pixel-size-mm": "0.08", "--plate-thickness-mm": "0.5"})) == 0  # a 15 mm field


def test_image_frames_without_a_frame_rate_are_refused_before_any_work(lab, tmp_path, capsys):  # noqa: F811
    """F6: moire batch ran the other experiments and then failed the one without fps (exit 1,
    results written); moire process found it only after calibrating. Exit 2 before any runs now."""
    root, _ = lab
    d = tmp_path / "root" / "x"
    shutil.copytree(root / "run_a", d)
    (d / "experiment.toml").write_text('reference = "reference.png"\nplate = "plate.png"\npixel_size_mm = 0.8\n')
    shutil.copytree(root / "run_a", tmp_path / "root" / "y")  # a good one, which must not run either
    (tmp_path / "root" / "y" / "experiment.toml").write_text(
        'reference = "reference.png"\nplate = "plate.png"\npixel_size_mm = 0.8\nfps = 25.0\n')
    out = tmp_path / "out"
    rc, _, err = _batch([tmp_path / "root", "--serial", "-o", out], capsys)
    assert rc == 2 and "no frame rate" in err and err.count("\n") == 1, err
    assert not out.exists()


def test_an_experiment_file_carries_its_last_frames_deposit_figures(scene, tmp_path):  # noqa: F811
    """README: both producers' files carry the deposit figures as root attributes; a moire process
    file had none (QA qa10_moire, small item)."""
    import h5py
    import numpy as np
    import pytest

    from moire.movie import deposit_figures, read_movie

    d, _, _ = scene
    out = tmp_path / "exp.h5"
    assert main(_args(d, out)) == 0
    m = read_movie(out)
    ref = deposit_figures(m.thickness[-1], m.x, m.y)
    with h5py.File(out) as f:
        for key in ("deposit_length_m", "deposit_width_m", "runout_m", "max_thickness_m", "volume_m3"):
            assert f.attrs[key] == pytest.approx(ref[key], rel=1e-9), key
        assert 0.03 < f.attrs["deposit_length_m"] < 0.15 and np.isnan(f.attrs["time_to_rest_s"])
