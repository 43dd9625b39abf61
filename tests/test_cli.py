"""Command-line conventions: bad input exits 2 with one line, no traceback."""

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
