"""The ``moire`` command line: ``process | simulate | compare | demo | sweep | bench``.

Only argument parsing, progress and exit codes live here; every subcommand
hands plain values to a library function. Exit status: 0 done, 2 bad input
(one line on stderr, no traceback), 1 internal error or numerical blow-up.
``simulate`` and ``compare`` print a JSON object of their figures as the last
line of standard output; progress goes to standard error.

Nothing imports this module.
"""

from __future__ import annotations

import argparse
import json
import sys
import traceback
from typing import Callable, Sequence

from moire.movie import InputError

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as bad input (exit 2, one line)."""

    def error(self, message: str) -> None:  # noqa: D401
        raise InputError(f"{self.prog}: {message}")


def _print_json(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj, sort_keys=True, allow_nan=False, default=float) + "\n")
    sys.stdout.flush()


def _pixel_box(text: str) -> tuple[int, int, int, int]:
    try:
        vals = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X0,Y0,X1,Y1 in pixels, got {text!r}") from None
    if len(vals) != 4:
        raise argparse.ArgumentTypeError(f"expected X0,Y0,X1,Y1 in pixels, got {text!r}")
    return vals  # type: ignore[return-value]


# --- process ----------------------------------------------------------------------
def _add_process(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("process", help="camera frames -> thickness movie (HDF5)")
    p.add_argument("frames", nargs="+", help="a video file, a folder of images, or a list of images")
    p.add_argument("--reference", required=True, help="image of the flat plane with the projected grid")
    cal = p.add_mutually_exclusive_group(required=True)
    cal.add_argument("--plate", help="image of a plate of known thickness on the plane")
    cal.add_argument("--geometry-mm", help="L,D: pupils-to-plane distance and camera-projector separation (mm)")
    p.add_argument("--plate-thickness-mm", type=float, default=10.0)
    p.add_argument("--plate-roi", type=_pixel_box, help="X0,Y0,X1,Y1 of the plate in pixels")
    p.add_argument("--pixel-size-mm", type=float, required=True, help="size of one pixel on the plane (mm)")
    p.add_argument("--roi", type=_pixel_box, help="X0,Y0,X1,Y1: process only this region (pixels)")
    p.add_argument("--fps", type=float, help="frame rate (default: from the video container)")
    p.add_argument("--angle-deg", type=float, default=0.0, help="plane inclination (degrees)")
    p.add_argument("-o", "--output", required=True, help="output thickness movie (.h5)")
    p.set_defaults(run=_run_process)


def _run_process(args: argparse.Namespace) -> int:
    raise InputError("moire process is not available yet")


# --- simulate ---------------------------------------------------------------------
def _add_simulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="scene.toml -> simulated thickness movie (HDF5)")
    p.add_argument("scene", help="scene file (TOML)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a scene value")
    p.add_argument("-o", "--output", required=True, help="output thickness movie (.h5)")
    p.set_defaults(run=_run_simulate)


def _run_simulate(args: argparse.Namespace) -> int:
    raise InputError("moire simulate is not available yet")


# --- compare ----------------------------------------------------------------------
def _add_compare(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="experiment.h5 + model.h5 -> scores, figures, report")
    p.add_argument("experiment", help="measured thickness movie")
    p.add_argument("model", help="simulated thickness movie")
    p.add_argument("-o", "--output", required=True, help="report folder")
    p.add_argument("--rotation", action="store_true", help="also fit a small rotation about the release point")
    p.add_argument("--align-on", choices=("release", "deposit", "none"), default="release",
                   help="frame the spatial alignment is measured on (default: the release)")
    p.add_argument("--time-offset-search-s", type=float, default=None, metavar="S",
                   help="search a time offset within +-S seconds (default: none, match by release time)")
    p.add_argument("--grid", choices=("experiment", "model"), default="experiment",
                   help="common grid (default: the measurement's)")
    p.set_defaults(run=_run_compare)


def _run_compare(args: argparse.Namespace) -> int:
    from pathlib import Path

    from compare.report import summary, write_report

    scores = write_report(args.experiment, args.model, args.output, rotation=args.rotation,
                          align_on=args.align_on, time_offset_search_s=args.time_offset_search_s, grid=args.grid)
    print(f"report: {Path(args.output) / 'index.html'}", file=sys.stderr)
    _print_json(dict(summary(scores), report=str(Path(args.output) / "index.html")))
    return EXIT_OK


# --- demo -------------------------------------------------------------------------
def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="process the shipped sample, simulate it, compare, write a report")
    p.add_argument("-o", "--output", default="demo_out", help="report folder (default ./demo_out)")
    p.set_defaults(run=_run_demo)


def _run_demo(args: argparse.Namespace) -> int:
    raise InputError("moire demo is not available yet")


# --- sweep ------------------------------------------------------------------------
def _add_sweep(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="parameter sweep of simulations on Dask")
    p.add_argument("sweep", help="sweep file (TOML): base scene + [vary] / [[cases]]")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scene value in every case")
    p.add_argument("--threads-per-case", type=int, default=1, help="Numba threads per case (default 1)")
    from moire.sweep import add_engine_arguments  # light: the module imports Dask only when it runs

    add_engine_arguments(p)
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.set_defaults(run=_run_sweep)


def _run_sweep(args: argparse.Namespace) -> int:
    from moire import sweep as sw

    if args.threads_per_case < 1:
        raise InputError(f"--threads-per-case must be at least 1, got {args.threads_per_case}")
    plan = sw.load_sweep(args.sweep, overrides=args.set)  # every case checked before any runs
    with sw.engine_from_args(args) as engine:
        print(f"moire sweep: {len(plan.cases)} case(s) on {engine.description}", file=sys.stderr)
        rows = sw.run_sweep(plan, args.output, engine, threads_per_case=args.threads_per_case,
                            progress=not args.no_progress)
    failed = [r for r in rows if r.get("status") != "ok"]
    summary = {"cases": len(rows), "ok": len(rows) - len(failed), "failed": len(failed),
               "cached": sum(bool(r.get("cached")) for r in rows),
               "results_csv": str(sw.Path(args.output) / "results.csv")}
    _print_json(summary)
    if failed:
        print(f"moire: error: {len(failed)} of {len(rows)} case(s) failed, first {failed[0]['name']}: "
              f"{failed[0].get('error')} (see {summary['results_csv']})", file=sys.stderr)
        return EXIT_INTERNAL
    return EXIT_OK


# --- bench ------------------------------------------------------------------------
def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="speed-versus-error benchmark suites")
    p.add_argument("--quick", action="store_true", help="small sizes, few repeats")
    p.add_argument("-o", "--output", default="bench_out", help="output folder")
    p.set_defaults(run=_run_bench)


def _run_bench(args: argparse.Namespace) -> int:
    raise InputError("moire bench is not available yet")


# ----------------------------------------------------------------------------------
_SUBCOMMANDS: tuple[Callable[[argparse._SubParsersAction], None], ...] = (
    _add_process,
    _add_simulate,
    _add_compare,
    _add_demo,
    _add_sweep,
    _add_bench,
)


def build_parser() -> argparse.ArgumentParser:
    from moire import __version__

    parser = _Parser(prog="moire", description=__doc__.split("\n\n")[0])
    parser.add_argument("--version", action="version", version=f"moire {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in _SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    try:
        args = build_parser().parse_args(argv)
        return int(args.run(args) or EXIT_OK)
    except InputError as exc:
        print(f"moire: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("moire: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # internal error: keep the traceback for the bug report
        if getattr(exc, "one_line", False):  # e.g. a numerical blow-up, reported with time and place
            print(f"moire: error: {exc}", file=sys.stderr)
        else:
            traceback.print_exc()
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
