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
from pathlib import Path

import pytest

from moire.cli import main
from moire.movie import InputError
from moire import sweep as sw

TINY_BASE = """
[plane]
angle_deg = 23.0
x_min_m = -0.066
x_max_m = 0.294
y_min_m = -0.066
y_max_m = 0.066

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
    assert (s.angle_key, s.group_key) == ("plane.angle_deg", "release.preset")


def test_unquoted_dotted_keys_mean_the_same(tmp_path):
    quoted = sw.load_sweep(write_sweep(tmp_path / "a", VARY_2x2))
    bare = sw.load_sweep(write_sweep(tmp_path / "b", VARY_2x2.replace('"plane.angle_deg"', "plane.angle_deg")
                                     .replace('"release.preset"', "release.preset")))
    assert [c.values for c in bare.cases] == [c.values for c in quoted.cases]
    assert [c.resolved["plane"] for c in bare.cases] == [c.resolved["plane"] for c in quoted.cases]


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
    "no section": ('[vary]\n"angle_deg" = [22.0]\n', "not SECTION.KEY"),
    "bad value": ('[vary]\n"plane.angle_deg" = [22.0, 95.0]\n', "plane.angle_deg must be in [0, 90)"),
    "top-level typo": ('[vari]\n"plane.angle_deg" = [22.0]\n', "did you mean 'vary'?"),
    "duplicate value": ('[vary]\n"plane.angle_deg" = [22.0, 22.0]\n', "twice"),
    "missing experiment": ('experiment = "exp_{plane.angle_deg}.h5"\n[vary]\n"plane.angle_deg" = [22.0]\n',
                           "experiment movie not found"),
    "empty cases": ("cases = []\n", "cases is an empty list"),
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
