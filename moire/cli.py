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

from moire.movie import InputError, check_output_file

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as bad input (exit 2, one line)."""

    def error(self, message: str) -> None:  # noqa: D401
        raise InputError(f"{self.prog}: {message}")


#: Image directions, the values of --projector-side and --downslope.
_DIRECTIONS = ("+x", "-x", "+y", "-y")
#: A --carrier where the reference's spectrum holds less than this fraction of its peak power
#: (moire.fringe.carrier_power_fraction) is refused: the Hann window's side lobes a few bins off
#: the fringes are below 1e-3, the fringes themselves about 1.
STATED_CARRIER_MIN_POWER = 0.05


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
    p.add_argument("frames", nargs="+", help="a video file, a folder of images, a list of images or TIFF stacks, or an HDF5 stack "
                        "(FILE.h5 or FILE.h5:/dataset, [t, y, x])")
    p.add_argument("--reference", help="image of the flat plane with the projected grid")
    p.add_argument("--reference-frame", type=int, help="take the reference from frame N of the movie (flat)")
    p.add_argument("--reference-frames", help="A:B: average flat frames A..B-1 of the movie as the reference")
    cal = p.add_mutually_exclusive_group(required=True)
    cal.add_argument("--plate", action="append", help="image of a plate of known thickness on the plane (repeat for several plates)")
    cal.add_argument("--geometry-mm", help="L,D: pupils-to-plane distance and camera-projector separation (mm)")
    p.add_argument("--plate-thickness-mm", type=float, action="append",
                   help="thickness of each --plate (mm, default 10; repeat in the same order)")
    p.add_argument("--plate-roi", type=_pixel_box, action="append", help="X0,Y0,X1,Y1 of the plate in pixels (per --plate)")
    p.add_argument("--projector-side", choices=_DIRECTIONS,
                   help="image side the projector shines from (the plate's shadow lies on the other side); "
                        "needed when the plate image cannot tell the sign of the plate's phase step; with "
                        "--geometry-mm it fixes the sign of the thicknesses (else learned from the first frame "
                        "whose mass shifts the phase by 0.3 rad)")
    p.add_argument("--plate-cycles", type=int, action="append",
                   help="whole fringe periods of the plate's phase step, round(|step| / 2 pi) (per --plate); "
                        "needed when the plate image cannot tell them")
    p.add_argument("--pixel-size-mm", type=float, required=True, help="size of one pixel on the plane (mm)")
    p.add_argument("--roi", type=_pixel_box, help="X0,Y0,X1,Y1: process only this region (pixels)")
    p.add_argument("--fps", type=float, help="frame rate (default: from the video container)")
    p.add_argument("--angle-deg", type=float, default=0.0, help="plane inclination (degrees)")
    p.add_argument("--origin-px", help="X,Y: release point in pixels (default: centre of the first mass seen; "
                   "a box release's gate, its downslope edge)")
    p.add_argument("--downslope", default="+x", choices=_DIRECTIONS,
                   help="image direction pointing downslope (default +x: columns increase downslope)")
    p.add_argument("--decimate", type=int, default=1, help="output every N-th pixel (default 1: the camera's grid)")
    p.add_argument("--carrier", help="PERIOD_PX[,DIRECTION_DEG]: fringe carrier instead of detecting it")
    p.add_argument("--release-frame", type=int, help="frame index at t = 0 (default: first frame with a thickness change)")
    p.add_argument("--release-threshold-mm", type=float, default=0.5,
                   help="thickness change that marks the release (mm, default 0.5; lower it for thin flows)")
    p.add_argument("--max-frequency-shift", type=float, default=0.25,
                   help="largest trusted local shift of the fringe frequency, fraction of the carrier's (default "
                        "0.25, the band-pass's flat top; up to 0.5 trusts steeper flanks, with larger errors)")
    p.add_argument("--bit-depth", type=int, choices=(8, 10, 12, 14, 16),
                   help="bits per sample of the frames (default: from the files; 16-bit files whose first frame "
                        "has no code above 4095 are taken as 12-bit)")
    p.add_argument("--no-defects", action="store_true", help="do not mask saturated/dead pixels")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("-o", "--output", required=True, help="output thickness movie (.h5)")
    p.set_defaults(run=_run_process)


#: Thickness of a calibration plate, mm: from a 0.2 mm shim to a 20 cm block. A thickness in m
#: or cm given as mm falls outside (a plate of 0.01 "mm" made every thickness 1000x too small).
PLATE_THICKNESS_RANGE_MM = (0.2, 200.0)


def _process_setup(args: argparse.Namespace) -> argparse.Namespace:
    """What ``moire process`` checks before it reads more than the first frame: the frames open,
    the region, origin, options and carrier parse, the plate lists match, the plate regions and
    reference frames lie in the movie. ``moire batch`` runs it on every experiment before any
    runs (InputError: one line, exit 2)."""
    import math

    from moire.frames import Roi, open_frames, parse_frame_range
    from moire.fringe import Carrier
    from moire.pipeline import ProcessOptions

    # the reference and plate images are not frames, even in the frames' folder (QA: a reference.png
    # beside f_000.png ... sorted after them and became the movie's deposit, exit 0)
    not_frames = [args.reference, *(args.plate or [])]
    source = open_frames(args.frames, bit_depth=args.bit_depth, exclude=not_frames)
    shape = tuple(source.shape)
    roi = Roi.parse(list(args.roi)).check(shape) if args.roi else None
    x0, y0 = (roi.x0, roi.y0) if roi else (0, 0)
    origin = None
    if args.origin_px:
        try:
            ox, oy = (float(v) for v in args.origin_px.split(","))
        except ValueError:
            raise InputError(f"--origin-px expects X,Y in pixels, got {args.origin_px!r}") from None
        origin = (ox - x0, oy - y0)
    options = ProcessOptions(
        pixel_size_m=args.pixel_size_mm * 1e-3, fps=args.fps if args.fps is not None else source.fps,
        angle_deg=args.angle_deg,
        downslope=args.downslope, origin_px=origin, release_frame=args.release_frame, decimate=args.decimate,
        offset_px=(x0, y0), max_frequency_shift=args.max_frequency_shift,
        release_threshold_m=args.release_threshold_mm * 1e-3,
    )
    options.check(source.n_frames, shape)  # before the reference and the calibration are read
    if options.fps is None and source.n_frames != 1:
        # known now, from the source and the options (the frame loop found it only at its second
        # frame, after the reference and the calibration; moire batch only when the task ran)
        raise InputError("no frame rate: give --fps (the source has none)")
    given = [v is not None for v in (args.reference, args.reference_frame, args.reference_frames)]
    if sum(given) != 1:
        raise InputError("give exactly one of --reference, --reference-frame N, --reference-frames A:B")
    ref_frames = None
    if args.reference is None:
        ref_frames = parse_frame_range(str(args.reference_frame if args.reference_frame is not None
                                           else args.reference_frames))
        if source.n_frames is not None and ref_frames[-1] >= source.n_frames:
            raise InputError(f"reference frame {ref_frames[-1]} is beyond the end of the movie "
                             f"({source.n_frames} frames)")
    carrier = None
    if args.carrier:
        try:
            vals = [float(v) for v in args.carrier.split(",")]
        except ValueError:
            raise InputError(f"--carrier expects PERIOD_PX[,DIRECTION_DEG], got {args.carrier!r}") from None
        if len(vals) not in (1, 2):
            raise InputError(f"--carrier expects PERIOD_PX[,DIRECTION_DEG], got {args.carrier!r}")
        carrier = Carrier.from_period(vals[0], math.radians(vals[1]) if len(vals) == 2 else 0.0)
    if not args.plate and (args.plate_roi or args.plate_thickness_mm or args.plate_cycles):
        raise InputError("--plate-roi, --plate-thickness-mm and --plate-cycles belong to --plate "
                         "(not to --geometry-mm)")
    thicknesses = rois = cycles = None
    if args.plate:
        thicknesses = args.plate_thickness_mm or [10.0]
        if len(thicknesses) == 1 and len(args.plate) > 1:
            thicknesses = thicknesses * len(args.plate)
        if len(thicknesses) != len(args.plate):
            raise InputError("give one --plate-thickness-mm per --plate (or one for all)")
        lo, hi = PLATE_THICKNESS_RANGE_MM
        for t_mm in thicknesses:
            if not lo <= t_mm <= hi:
                raise InputError(f"--plate-thickness-mm {t_mm:g}: a calibration plate is {lo:g} to {hi:g} mm thick "
                                 f"(the paper's: 10 mm); the thickness is in mm")
        rois = args.plate_roi or [None] * len(args.plate)
        if len(rois) != len(args.plate):
            raise InputError("give one --plate-roi per --plate")
        for r in rois:
            if r is not None:
                Roi.parse(list(r)).check(shape)
        cycles = args.plate_cycles or [None] * len(args.plate)
        if len(cycles) != len(args.plate):
            raise InputError("give one --plate-cycles per --plate")
    return argparse.Namespace(source=source, shape=shape, roi=roi, offset=(x0, y0), options=options,
                              reference_frames=ref_frames, carrier=carrier, plate_thicknesses_mm=thicknesses,
                              plate_rois=rois, plate_cycles=cycles, not_frames=not_frames)


def check_process_argv(argv: Sequence[str]) -> None:
    """Parse ``moire process`` arguments (``argv`` starts with "process") and run
    :func:`_process_setup` on them: InputError for what the run would refuse at its start."""
    _process_setup(build_parser().parse_args(_join_directions(list(argv))))


def _run_process(args: argparse.Namespace) -> int:
    import math
    import os

    import numpy as np

    from moire.calibrate import AmbiguousPlateStep, calibrate_plate, pending_sign_calibration
    from moire.frames import (fill_unmeasured, frame_numbering, open_frames, read_image, reference_from_frames,
                              stray_note)
    from moire.fringe import carrier_power_fraction, detect_carrier
    from moire.pipeline import process

    out = check_output_file(args.output, [*args.frames, args.reference, *(args.plate or [])])
    setup = _process_setup(args)
    source, shape, roi, options = setup.source, setup.shape, setup.roi, setup.options
    x0, y0 = setup.offset

    def crop(img: np.ndarray) -> np.ndarray:
        return img if roi is None else roi.crop(img)

    if args.reference is not None:
        ref = read_image(args.reference, like=source)
        if source.depth_guessed and ref.max() > 4095:
            # the reference (same camera, same type) disproves the 12 bits guessed from a dim first frame
            source = open_frames(args.frames, bit_depth=16, exclude=setup.not_frames)
    else:
        ref = reference_from_frames(source, setup.reference_frames)
    if tuple(ref.shape) != shape:
        raise InputError(f"frames are {shape[1]}x{shape[0]} px but the reference is {ref.shape[1]}x{ref.shape[0]} px")
    ref = crop(ref)
    # NaN pixels (a corrected float image's dead pixels) filled for the carrier, the plates and the
    # defect detector; process() gets them as they are and masks them (QA qa11 F2)
    ref_given, ref = ref, fill_unmeasured(ref)[0]
    carrier = setup.carrier
    if carrier is not None:
        if carrier_power_fraction(ref, carrier) < STATED_CARRIER_MIN_POWER:
            # QA: a wrong --carrier went on to the plate finder, whose refusals pointed at the plate
            # ("no plate found", "plate tilted"), or was accepted with 2.7x the error (20 deg off)
            try:
                seen = detect_carrier(ref)
                where = f"its fringes: {seen.period_px:.2f} px, {round(math.degrees(seen.direction_rad), 1) + 0.0:.1f} deg"
            except InputError:
                where = "it shows no fringes"
            raise InputError(f"--carrier {args.carrier} finds no fringes in the reference ({where}); give those "
                             "or leave --carrier out")
    else:
        carrier = detect_carrier(ref)
    if args.plate:
        plates = []
        for path, t_mm in zip(args.plate, setup.plate_thicknesses_mm):
            img = read_image(path, like=source)
            if tuple(img.shape) != shape:
                raise InputError(f"plate image {path} is {img.shape[1]}x{img.shape[0]} px, frames are {shape[1]}x{shape[0]} px")
            plates.append((fill_unmeasured(crop(img))[0], t_mm * 1e-3))
        cycles = setup.plate_cycles
        rel = [None if r is None else (r[0] - x0, r[1] - y0, r[2] - x0, r[3] - y0) for r in setup.plate_rois]
        try:
            calibration = calibrate_plate(ref, plates, carrier=carrier, rois=rel, projector_side=args.projector_side,
                                          plate_cycles=cycles)
        except AmbiguousPlateStep as refusal:
            if len(plates) > 1 or args.projector_side is not None or any(c is not None for c in cycles):
                raise
            # only the step's sign open: the movie's first mass tells it (or the run stops, saying so)
            calibration = pending_sign_calibration(refusal, carrier)
            if not args.quiet:
                print("moire: the plate image leaves the sign of its step open; it is taken from the first frame "
                      "with a mass (a mass is thicker than the plane)", file=sys.stderr)
    else:
        from moire.geometry import geometry_from_mm

        calibration = geometry_from_mm(args.geometry_mm, args.pixel_size_mm, shape)
        if args.projector_side is not None:
            calibration = calibration.with_projector_side(args.projector_side, carrier)
    defects = None
    if not args.no_defects:
        from dataclasses import replace

        from moire.defects import DefectDetector, DefectParams

        # per-frame glints and stuck pixels, plus the reference's own; no margin here: the pipeline's
        # quality mask already removes one fringe period around every untrusted sample. Float images
        # have no top code to saturate at (their full scale is a guess from the first frame: QA, a
        # brightening float movie lost its brightest pixels as 'saturated'); specks are still found
        params = DefectParams(margin_periods=0.0)
        if source.bit_depth is None:
            params = replace(params, saturation_level=None)
        defects = DefectDetector.from_reference(ref, float(source.full_scale), carrier.period_px, params)

    input_notes = []
    if source.excluded:
        given = [(args.reference, "--reference"), *((q, "--plate") for q in args.plate or [])]

        def role(p):
            for q, r in given:
                try:
                    if q and os.path.samefile(p, q):
                        return r
                except OSError:
                    pass
            return "--reference/--plate"

        named = ", ".join(f"{os.path.basename(p)} (the {role(p)} image)" for p in source.excluded)
        one = len(source.excluded) == 1
        input_notes.append(f"{named} {'lies' if one else 'lie'} among the frames given and {'was' if one else 'were'} "
                           f"left out of the movie ({source.n_frames} frames read)")
    stray = stray_note(source)
    if stray:
        input_notes.append(stray)
    # a numbered folder with a frame missing is timed by its numbers (QA qa11 F6)
    places, numbering = frame_numbering(source)
    if numbering:
        input_notes.append(numbering)
    frames = (crop(f) for f in source)
    res = process(frames, ref_given, calibration, options, output=out, carrier=carrier, progress=not args.quiet,
                  n_frames=source.n_frames, defects=defects, input_notes=input_notes, frame_places=places,
                  parameters={"sources": [str(s) for s in args.frames], "roi_px": list(args.roi) if args.roi else None,
                              "excluded_from_frames": [str(p) for p in source.excluded]})
    rep = res.report
    for note in rep.get("notes", []):
        print(f"moire: note: {note}", file=sys.stderr)
    print(f"moire: wrote {res.path} ({rep['n_frames_written']} frames, release at frame {rep['release_frame']}, "
          f"{len(rep['temporal_fallback_frames'])} frames with spatial fallback, "
          f"{100 * rep['kept_fraction']:.1f} % of samples trusted)", file=sys.stderr)
    return EXIT_OK


# --- simulate ---------------------------------------------------------------------
def _add_simulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="scene.toml -> simulated thickness movie (HDF5)")
    p.add_argument("scene", help="scene file (TOML)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a scene value")
    p.add_argument("-o", "--output", required=True, help="output thickness movie (.h5)")
    p.set_defaults(run=_run_simulate)


def _run_simulate(args: argparse.Namespace) -> int:
    import os

    from tqdm import tqdm

    from sim.run import choose_scheme, run_to_file
    from sim.scene import load_scene, release_notes

    scene = load_scene(args.scene, args.set)
    release = [os.path.join(scene.base_dir or "", scene.release.path)] if scene.release.shape == "file" else []
    out = os.path.abspath(check_output_file(args.output, [args.scene, *release]))
    scheme, reason = choose_scheme(scene)
    print(f"moire simulate: scheme {scheme} ({reason})", file=sys.stderr)
    for note in release_notes(scene):
        print(f"moire simulate: note: {note}", file=sys.stderr)
    bar = tqdm(total=scene.numerics.t_end_s, unit="s", desc="simulated time", file=sys.stderr,
               bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s [{elapsed}<{remaining}]")
    try:
        res = run_to_file(scene, out, progress=bar)
    finally:
        bar.close()
    if res.scheme != scheme:
        print(f"moire simulate: ran {res.scheme} ({res.scheme_reason})", file=sys.stderr)
    for note in res.notes:
        print(f"moire simulate: note: {note}", file=sys.stderr)
    import math

    figures = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in res.figures.items()}
    _print_json({**figures, "scheme": res.scheme, "output": out})  # NaN (e.g. not at rest) -> null
    return EXIT_OK


# --- compare ----------------------------------------------------------------------
def _add_compare(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="experiment.h5 + model.h5 -> scores, figures, report")
    p.add_argument("experiment", help="measured thickness movie")
    p.add_argument("model", help="simulated thickness movie")
    p.add_argument("-o", "--output", required=True, help="report folder")
    p.add_argument("--rotation", action="store_true",
                   help="also fit a small rotation about the release point, within +-D degrees "
                        "(--max-rotation-deg; one found at that bound is noted)")
    p.add_argument("--max-rotation-deg", type=float, default=None, metavar="D",
                   help="bound of the --rotation search, degrees (default 3, at most 45); "
                        "giving it implies --rotation")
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

    # a bound for the rotation search asks for the search (it was ignored without --rotation)
    rotation = args.rotation or args.max_rotation_deg is not None
    bound = 3.0 if args.max_rotation_deg is None else args.max_rotation_deg
    scores = write_report(args.experiment, args.model, args.output, rotation=rotation,
                          max_rotation_deg=bound, align_on=args.align_on,
                          time_offset_search_s=args.time_offset_search_s, grid=args.grid)
    print(f"report: {Path(args.output) / 'index.html'}", file=sys.stderr)
    _print_json(dict(summary(scores), report=str(Path(args.output) / "index.html")))
    return EXIT_OK


# --- demo -------------------------------------------------------------------------
def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="process the shipped sample, simulate it, compare, write a report")
    p.add_argument("-o", "--output", default="demo_out", help="report folder (default ./demo_out)")
    p.add_argument("--sample", help="sample folder (default: the shipped sample_frames/)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="change the model's scene (e.g. numerics.dx_m=0.003)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(run=_run_demo)


def _run_demo(args: argparse.Namespace) -> int:
    from moire.demo import run_demo

    res = run_demo(args.output, sample_dir=args.sample, model_overrides=args.set, progress=not args.quiet)
    s, w = res["summary"], res["wall_s"]
    rel = s["relative_error"]

    def pct(v):
        return "n/a" if v is None else f"{100 * v:+.1f} %"

    print(f"moire demo: measured, simulated and compared in {w['total_s']:.1f} s "
          f"(measure {w['measure_s']:.1f} s, simulate {w['simulate_s']:.1f} s, compare {w['compare_s']:.1f} s); "
          f"model vs experiment: L {pct(rel['deposit_length_m'])}, W {pct(rel['deposit_width_m'])}, "
          f"h max {pct(rel['max_thickness_m'])}, deposit Jaccard {s['deposit_jaccard']:.3f}", file=sys.stderr)
    print(f"report: {res['report']}")
    return EXIT_OK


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
    return _run_on_engine(args, "sweep", "case", plan.cases,
                          lambda engine: sw.run_sweep(plan, args.output, engine, threads_per_case=args.threads_per_case,
                                                      progress=not args.no_progress))


def _run_on_engine(args: argparse.Namespace, command: str, noun: str, tasks, run) -> int:
    """Run ``run(engine)`` (sweep or batch) on the engine the arguments ask for; JSON summary, exit code.

    Every task was checked before this is called; a failed task is a row of results.csv with
    its error, and the command exits naming the first one: 2 when every failure was bad input
    (a corrupt frame, a corrupt experiment movie), as the single command would, else 1.
    """
    from pathlib import Path

    from moire import sweep as sw

    sw.check_output_folder(args.output)
    with sw.engine_from_args(args) as engine:
        print(f"moire {command}: {len(tasks)} {noun}(s) on {engine.description}", file=sys.stderr)
        rows = run(engine)
    failed = [r for r in rows if r.get("status") != "ok"]
    summary = {f"{noun}s": len(rows), "ok": len(rows) - len(failed), "failed": len(failed),
               "cached": sum(bool(r.get("cached")) for r in rows),
               "results_csv": str(Path(args.output) / "results.csv")}
    _print_json(summary)
    if failed:
        print(f"moire: error: {len(failed)} of {len(rows)} {noun}(s) failed, first {failed[0]['name']}: "
              f"{failed[0].get('error')} (see {summary['results_csv']})", file=sys.stderr)
        return EXIT_BAD_INPUT if all(r.get("bad_input") for r in failed) else EXIT_INTERNAL
    return EXIT_OK


# --- batch ------------------------------------------------------------------------
def _add_batch(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("batch", help="moire process over many experiment folders, on Dask")
    p.add_argument("roots", nargs="+", metavar="ROOT",
                   help="an experiment folder (with experiment.toml) or a folder of them")
    p.add_argument("--threads-per-task", type=int, default=1, help="Numba threads per movie (default 1)")
    from moire.sweep import add_engine_arguments  # light: the module imports Dask only when it runs

    add_engine_arguments(p)
    p.add_argument("-o", "--output", required=True, help="output folder: one thickness movie per experiment")
    p.set_defaults(run=_run_batch)


def _run_batch(args: argparse.Namespace) -> int:
    from moire import batch

    if args.threads_per_task < 1:
        raise InputError(f"--threads-per-task must be at least 1, got {args.threads_per_task}")
    experiments = batch.find_experiments(args.roots)  # every folder checked before any runs
    return _run_on_engine(args, "batch", "experiment", experiments,
                          lambda engine: batch.run_batch(experiments, args.output, engine,
                                                         threads_per_task=args.threads_per_task,
                                                         progress=not args.no_progress))


# --- bench ------------------------------------------------------------------------
def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="speed-versus-error benchmark suites (tables and plots)")
    p.add_argument("--quick", action="store_true", help="tiny sizes, one repeat (a smoke test, not figures)")
    p.add_argument("--suite", action="append", choices=("measurement", "simulation", "cost", "all"),
                   help="suite to run (repeat for several; default all)")
    p.add_argument("--repeats", type=int, default=None, help="repeats of each timing (default: per suite)")
    p.add_argument("--threads", type=int, default=None,
                   help="Numba threads (default: numba's, NUMBA_NUM_THREADS); printed beside every timing")
    p.add_argument("--cost-dx-mm", type=float, default=None,
                   help="cell size of the cap scenes in the cost suite (default: the scenes' own, 1.5 mm)")
    p.add_argument("--compile-time", action="store_true",
                   help="also measure Numba compile time in a fresh interpreter with an empty cache (slow)")
    p.add_argument("--cache", default=None, help="folder for the cap reference (default OUTPUT/cache)")
    p.add_argument("-o", "--output", default="bench_out", help="output folder")
    p.set_defaults(run=_run_bench)


def _run_bench(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from moire import bench

    suites = set(args.suite or ["all"])
    if "all" in suites:
        suites = {"measurement", "simulation", "cost"}
    if args.repeats is not None and args.repeats < 1:
        raise InputError(f"--repeats must be at least 1, got {args.repeats}")
    if args.threads is not None:
        import numba

        if not 1 <= args.threads <= numba.config.NUMBA_NUM_THREADS:
            raise InputError(f"--threads must be in 1..{numba.config.NUMBA_NUM_THREADS}, got {args.threads}")
        numba.set_num_threads(args.threads)
    if args.cost_dx_mm is not None and not args.cost_dx_mm > 0:
        raise InputError(f"--cost-dx-mm must be > 0, got {args.cost_dx_mm}")
    out = Path(args.output)
    if not out.parent.exists():
        raise InputError(f"output folder's parent does not exist: {out.parent}")
    out.mkdir(exist_ok=True)
    t_start = time.perf_counter()

    def log(msg: str) -> None:
        print(f"moire bench [{time.perf_counter() - t_start:7.1f} s] {msg}", file=sys.stderr, flush=True)

    info = bench.thread_info()
    log(f"threads: numba {info['numba_threads']} (NUMBA_NUM_THREADS={info['NUMBA_NUM_THREADS']}), "
        f"scipy.fft workers {info['fft_workers']}, {info['cpu_count']} CPUs, load {info['load_average']:.1f}")
    summary: dict = {"threads": info, "quick": bool(args.quick), "output": str(out), "tables": []}
    first = bench.first_call_times() if suites & {"simulation", "cost"} else {}
    summary["first_call_s"] = first
    if args.compile_time:
        summary["numba_compile_s"] = bench.numba_compile_times()
        log(f"Numba compile time (fresh cache): {summary['numba_compile_s']}")
    th = f"Numba threads {info['numba_threads']}, load average {info['load_average']:.1f} at start"
    if "measurement" in suites:
        rows = bench.measurement_suite(quick=args.quick, repeats=args.repeats, log=log)
        notes = [f"scipy.fft workers {info['fft_workers']} and a read-ahead thread (moire process's defaults; "
                 f"no Numba in the pipeline); {th}",
                 "RMS error over trusted pixels against the rendered truth; exact phase factor (no plate)",
                 "Pareto front: ms per frame vs RMS error, among rows of the same scene and read_noise that "
                 "are eligible: max error < 0.3 mm and >= 90 % of the group's best coverage of the mass"]
        bench.write_tables(rows, bench.MEASUREMENT_COLUMNS, out, "measurement", "Measurement: error vs time per frame",
                           notes)
        for k, scene in enumerate(dict.fromkeys(r["scene"] for r in rows)):  # one plot per movie (and worst case)
            sel = [r for r in rows if r["scene"] == scene]
            bench.plot_front(sel, out, f"measurement_{k + 1}", x="ms_per_frame", y="rms_error_mm", label="varied",
                             xlabel="ms per frame", ylabel="RMS thickness error (mm)",
                             title=f"fringe pipeline, {scene} movie ({info['fft_workers']} FFT workers)")
        summary["tables"].append("measurement")
        summary["measurement_defaults"] = bench.defaults_on_front(
            rows, ("scene", "period_px", "radius_fraction", "taper", "unwrap", "size_px", "read_noise"),
            ("scene", "read_noise"))
    if "simulation" in suites:
        rows = bench.simulation_suite(quick=args.quick, repeats=args.repeats, cache_dir=args.cache or out / "cache",
                                      log=log)
        notes = [f"{th}; first call (compile/cache load) apart: {first}",
                 "l1_rel: integral of |h - h_ref| over integral of h_ref; *_rel_err: deposit figures vs the reference",
                 "Pareto front per case: wall time vs l1_rel"]
        bench.write_tables(rows, bench.SIMULATION_COLUMNS, out, "simulation", "Simulation: error vs wall time", notes)
        for k, case in enumerate(sorted({r["case"] for r in rows})):
            sel = [dict(r, label=r["scheme"] + (f" cfl {r['cfl']:g}" if r.get("cfl") else
                                                f" dt {r['dt_s']:g} s" if r.get("dt_s") else ""))
                   for r in rows if r["case"] == case]
            bench.plot_front(sel, out, f"simulation_{k + 1}", x="wall_s", y="l1_rel", label="label", title=case,
                             xlabel=f"wall time (s), Numba threads {info['numba_threads']}",
                             ylabel="relative L1 error of h")
        summary["tables"].append("simulation")
        summary["simulation_defaults"] = bench.defaults_on_front(
            rows, ("scheme", "dx_mm", "cfl", "n_elements", "dt_s"), "case")
    if "cost" in suites:
        rows = bench.cost_suite(quick=args.quick, repeats=args.repeats,
                                dx_m=None if args.cost_dx_mm is None else args.cost_dx_mm * 1e-3, log=log)
        notes = [f"{th}; first call (compile/cache load) apart: {first}",
                 "vs_plain: wall time of the plain run (whole grid, no stop at rest) over the row's"]
        bench.write_tables(rows, bench.COST_COLUMNS, out, "cost", "Cost: model only what a scene needs", notes)
        summary["tables"].append("cost")
    import json

    for key in ("measurement_defaults", "simulation_defaults"):
        for d in summary.get(key, []):
            sch = "" if "on_scheme_front" not in d else \
                f", {'on' if d['on_scheme_front'] else 'NOT on'} its scheme's front"
            log(f"default {d['settings']} ({d['group']}): {'on' if d['on_front'] else 'NOT on'} the Pareto front"
                + sch + ("" if d["on_front"] else f"; beaten by {d['beaten_by']}"))
    import math

    def clean(v):  # NaN (e.g. no deposit) -> null, numpy scalars -> Python
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if hasattr(v, "item") and not isinstance(v, (str, bytes)):
            v = v.item()
        return None if isinstance(v, float) and not math.isfinite(v) else v

    summary = clean(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    log(f"done: tables in {out}")
    _print_json(summary)
    return EXIT_OK


# ----------------------------------------------------------------------------------
_SUBCOMMANDS: tuple[Callable[[argparse._SubParsersAction], None], ...] = (
    _add_process,
    _add_simulate,
    _add_compare,
    _add_demo,
    _add_sweep,
    _add_batch,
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


#: Flags whose values are image directions: "-x" and "-y" read as options to argparse when spaced.
_DIRECTION_FLAGS = ("--projector-side", "--downslope")


def _join_directions(argv: Sequence[str]) -> list[str]:
    """``--downslope -x`` -> ``--downslope=-x`` (argparse took -x for an option: "expected one argument")."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] in _DIRECTION_FLAGS and i + 1 < len(argv) and argv[i + 1] in _DIRECTIONS:
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    try:
        args = build_parser().parse_args(_join_directions(sys.argv[1:] if argv is None else list(argv)))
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
