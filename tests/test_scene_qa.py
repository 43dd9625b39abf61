"""Scene QA fixes: presets over a file's own cap, tiny fixed steps, boundary near misses."""

import pytest

from moire.movie import InputError
from sim.scene import CAP_PRESETS, apply_overrides, load_scene

HEMI = """
[plane]
angle_deg = 27.0
x_min_m = -0.06
x_max_m = 0.06
y_min_m = -0.06
y_max_m = 0.06
[release]
shape = "cap"
height_m = 0.03
sphere_radius_m = 0.03
[numerics]
dx_m = 3e-3
"""


def _write(tmp_path, text):
    f = tmp_path / "s.toml"
    f.write_text(text)
    return f


def test_set_preset_replaces_a_cap_given_by_size_without_preset(tmp_path):
    f = _write(tmp_path, HEMI)
    assert load_scene(f).release.height_m == 0.03
    s = load_scene(f, ["release.preset=small"])
    small = CAP_PRESETS["small"]
    assert s.release.preset == "small"
    assert (s.release.height_m, s.release.sphere_radius_m) == (small["height_m"], small["sphere_radius_m"])
    assert s.release.mass_kg == small["mass_kg"]
    # a size set in the same --set list wins over the preset's, whatever the order
    for over in (["release.preset=small", "release.height_m=0.01"], ["release.height_m=0.01", "release.preset=small"]):
        s = load_scene(f, over)
        assert s.release.height_m == 0.01 and s.release.sphere_radius_m == small["sphere_radius_m"]
        assert s.release.mass_kg is None  # not the preset's cap: its mass does not apply


def test_apply_overrides_is_the_one_rule_and_leaves_its_input_alone():
    base = {"release": {"height_m": 0.03, "sphere_radius_m": 0.03, "bulk_density": 1500.0}}
    out = apply_overrides(base, {"release.preset": "large", "release.bulk_density": 1600.0, "plane.angle_deg": 20})
    assert out == {"release": {"preset": "large", "bulk_density": 1600.0}, "plane": {"angle_deg": 20}}
    assert base == {"release": {"height_m": 0.03, "sphere_radius_m": 0.03, "bulk_density": 1500.0}}
    # without a preset among the overrides the file's sizes stay
    assert apply_overrides(base, {"release.height_m": 0.02})["release"]["sphere_radius_m"] == 0.03
    with pytest.raises(InputError, match="'plane' is a value"):
        apply_overrides({"plane": 3}, {"plane.angle_deg": 20}, where="sweep x")


@pytest.mark.parametrize("key", ["dt_s", "lagrange_dt_s"])
def test_tiny_fixed_step_is_refused_naming_the_numbers(tmp_path, key):
    f = _write(tmp_path, HEMI)
    for dt in ("1e-9", "1e-30"):
        with pytest.raises(InputError, match=rf"numerics.{key} = {float(dt):g} s is below the smallest step 1e-07 s") as exc:
            load_scene(f, [f"numerics.{key}={dt}"])
        assert "\n" not in str(exc.value)
    # above the collapse limit but too many steps to reach t_end_s
    with pytest.raises(InputError, match=rf"numerics.{key} = 1e-06 s needs 1e\+09 steps to reach t_end_s = "
                                         r"1000 s, more than 1e\+08"):
        load_scene(f, [f"numerics.{key}=1e-6", "numerics.t_end_s=1000"])
    assert getattr(load_scene(f, [f"numerics.{key}=1e-6", "numerics.t_end_s=10"]).numerics, key) == 1e-6


@pytest.mark.parametrize("key", ["boundary_x", "boundary_y"])
@pytest.mark.parametrize("typo", ["perodic", "Periodic", "PERIODIC"])
def test_boundary_typo_gets_the_near_miss(tmp_path, key, typo):
    f = _write(tmp_path, HEMI)
    with pytest.raises(InputError) as exc:
        load_scene(f, [f"numerics.{key}={typo}"])
    assert str(exc.value) == (f"numerics.{key} must be one of ('open', 'periodic'), got {typo!r} "
                              "(did you mean 'periodic'?)")


def test_suggestion_ignores_case_for_every_enumeration(tmp_path):
    f = _write(tmp_path, HEMI)
    with pytest.raises(InputError, match=r"did you mean 'godunov'\?"):
        load_scene(f, ["numerics.scheme=Godunov"])
    with pytest.raises(InputError, match=r"did you mean 'small'\?"):
        load_scene(f, ["release.preset=Small"])
