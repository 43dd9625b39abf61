"""Command-line conventions: bad input exits 2 with one line, no traceback."""

import os
import subprocess
import sys


from moire.cli import main


def test_unknown_subcommand_is_bad_input(capsys):
    assert main(["frobnicate"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_missing_required_flag_is_bad_input(capsys):
    assert main(["simulate"]) == 2
    assert "Traceback" not in capsys.readouterr().err


def test_console_entry_point_runs():
    r = subprocess.run([sys.executable, "-m", "moire.cli", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("moire ")


def test_numba_cache_moves_out_of_a_read_only_package(tmp_path):
    import subprocess

    from moire import numba_cache_dir

    pkg, home = str(tmp_path / "site" / "moire"), tmp_path / "home"
    (home / ".cache").mkdir(parents=True)
    read_only = {pkg}
    writable = lambda p: p not in read_only  # noqa: E731
    assert numba_cache_dir(pkg, {"HOME": str(home)}, writable) == str(home / ".cache" / "moire-numba")
    assert numba_cache_dir(pkg, {"HOME": str(home), "NUMBA_CACHE_DIR": "/mine"}, writable) is None
    assert numba_cache_dir(pkg, {"HOME": str(home)}, lambda p: True) is None
    read_only.add(str(home / ".cache"))
    assert numba_cache_dir(pkg, {"HOME": str(home)}, writable).endswith("moire-numba")
    # and a cached kernel compiles and runs with the cache somewhere else entirely
    code = ("import numpy as np; from sim.friction import Material, friction_params, mu_start_nb;"
            "print(mu_start_nb(1e-3, friction_params(Material())))")
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "nbcache"), "PATH": "/usr/bin:/bin"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       cwd=str(__import__("pathlib").Path(__file__).resolve().parents[1]))
    assert r.returncode == 0, r.stderr
    assert 0.4 < float(r.stdout) < 0.6
    assert any((tmp_path / "nbcache").rglob("*.nbi"))


def test_openmp_wait_defaults_leave_a_users_choice_alone():
    from moire import OMP_SPIN_COUNT, openmp_wait_defaults

    assert openmp_wait_defaults({}) == {"GOMP_SPINCOUNT": str(OMP_SPIN_COUNT)}
    assert openmp_wait_defaults({"OMP_WAIT_POLICY": "active"}) == {}
    assert openmp_wait_defaults({"GOMP_SPINCOUNT": "0"}) == {}
    # set in a fresh process by importing the simulator, before any parallel launch
    code = "import os, sim.godunov; print(os.environ.get('GOMP_SPINCOUNT'))"
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       cwd=str(__import__("pathlib").Path(__file__).resolve().parents[1]))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(OMP_SPIN_COUNT)


def test_direction_flags_take_a_spaced_minus_value():
    # QA: "--projector-side -x" stopped with argparse's "expected one argument"; only "=-x" worked
    from moire.cli import _join_directions, build_parser

    argv = _join_directions(["process", "f", "--reference", "r.png", "--plate", "p.png", "--pixel-size-mm", "1", "--projector-side",
                             "-x", "--downslope", "-y", "-o", "o.h5"])
    args = build_parser().parse_args(argv)
    assert args.projector_side == "-x" and args.downslope == "-y"
    assert _join_directions(["--downslope", "+x", "-o", "-x"]) == ["--downslope=+x", "-o", "-x"]
