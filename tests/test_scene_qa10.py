"""Scene loading, QA round 4 (qa10_sim F4, F6, F7): --set paths, overrides that do not reach the
scene, the friction law's L in mm."""

from pathlib import Path

import numpy as np
import pytest

from moire.cli import main
from moire.movie import InputError
from sim.scene import initial_thickness, load_scene

SCENES = Path(__file__).resolve().parent.parent / "scenes"


@pytest.mark.parametrize("scene, override, words", [
    ("mangeney_dam_break", "release.preset=medium", "release.shape = 'box' does not use it"),
    ("medium_cap_23deg", "release.length_m=0.1", "release.shape = 'cap' does not use it"),
    ("medium_cap_23deg", "layer.thickness_m=0.002", "does not reach the scene"),
])
def test_an_override_the_scene_does_not_use_is_refused(scene, override, words, tmp_path, capsys):
    """F6: `moire simulate --set release.preset=medium` on the box scene ran the 2 cm box (exit 0,
    no word); moire sweep refused the same override. Both refuse it now, in one line."""
    with pytest.raises(InputError, match=words):
        load_scene(SCENES / f"{scene}.toml", [override])
    out = tmp_path / "o.h5"
    assert main(["simulate", str(SCENES / f"{scene}.toml"), "--set", override, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err and not out.exists()


def test_overrides_that_reach_the_scene_still_load():
    s = load_scene(SCENES / "medium_cap_23deg.toml", ["plane.angle_deg=24", "release.preset=small",
                                                      "numerics.dx_m=3e-3", "layer.thickness=hstop"])
    from sim.scene import layer_thickness

    assert s.plane.angle_deg == 24.0 and s.release.preset == "small" and layer_thickness(s) > 1e-3


def test_friction_length_in_mm_is_refused():
    """F7: material.L_m = 0.65 (the paper's 0.65 mm written as m) ran the medium cap to half its
    length and 6x its thickness, exit 0: the law is then Coulomb at delta2 for any lab thickness."""
    for bad in (0.65, 65.0):
        with pytest.raises(InputError, match=r"material\.L_m = .* grain-scale length.*in m, not mm"):
            load_scene(SCENES / "medium_cap_23deg.toml", [f"material.L_m={bad}"])
    for good in (0.65e-3, 0.02):  # glass beads; a coarse gravel's centimetre
        assert load_scene(SCENES / "medium_cap_23deg.toml", [f"material.L_m={good}"]).material.L_m == good


def test_a_release_path_given_by_set_is_relative_to_the_working_folder(tmp_path, monkeypatch):
    """F4: `--set release.path=h0.npy` took the scene folder's h0.npy (another experiment's) silently;
    a path typed on the command line is relative to where it is typed."""
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "scene.toml").write_text(
        '[plane]\nangle_deg = 23.0\nx_min_m = -0.05\nx_max_m = 0.05\ny_min_m = -0.05\ny_max_m = 0.05\n'
        '[release]\nshape = "file"\npath = "h0.npy"\n[numerics]\ndx_m = 2e-3\n')
    h = np.zeros((50, 50))
    h[20:30, 20:30] = 2e-3
    np.save(a / "h0.npy", h)
    np.save(b / "h0.npy", 0.5 * h)
    assert initial_thickness(load_scene(a / "scene.toml")).max() == pytest.approx(2e-3)  # the file's own
    monkeypatch.chdir(b)
    s = load_scene(Path("..") / "a" / "scene.toml", ["release.path=h0.npy"])
    assert initial_thickness(s).max() == pytest.approx(1e-3)
    assert Path(s.release.path).is_absolute() and Path(s.base_dir).is_absolute()


def test_none_unsets_a_key_whose_default_is_not_given_and_a_bom_is_read(tmp_path, capsys):
    """QA round 4 (qa10_sim, also noticed): a scene file's fixed dt_s could not be removed with --set
    (TOML has no null: 'must be a number'), so the scene could not run the element scheme; a scene
    file saved with a UTF-8 BOM was refused as invalid TOML at line 1."""
    f = tmp_path / "s.toml"
    f.write_bytes("\ufeff[numerics]\ndt_s = 1e-3\nscheme = \"godunov\"\n".encode("utf-8"))
    assert load_scene(f).numerics.dt_s == 1e-3
    s = load_scene(f, ["numerics.dt_s=none", "numerics.scheme=lagrange"])
    assert s.numerics.dt_s is None and s.numerics.scheme == "lagrange"
    # a key whose default is a value keeps "none" as a value: release.shape = none is no release
    assert load_scene(f, ["release.shape=none"]).release.shape == "none"
    assert main(["simulate", str(f), "--set", "numerics.scheme=lagrange", "-o", str(tmp_path / "o.h5")]) == 2
    assert "--set numerics.dt_s=none" in capsys.readouterr().err
