"""``moire demo``: the whole chain on the shipped sample movie.

1. **measure**: the frames of ``sample_frames/`` (the medium cap released at
   23 deg, rendered by ``moire.synth`` from a fine simulation, see
   ``sample_frames/make_sample.py``) are processed by
   :func:`moire.pipeline.process` with the plate calibration into
   ``DIR/experiment.h5``;
2. **simulate**: the sample's scene (``sample_frames/scene.toml``, the paper's
   medium cap at 23 deg with its own numerics) is run by
   :func:`sim.run.run_to_file` into ``DIR/model.h5``;
3. **compare**: :func:`compare.report.write_report` scores the model against
   the measurement and writes ``scores.json``, ``figures/`` and ``index.html``
   into ``DIR``;

plus ``DIR/demo.json``: the wall time of every stage and the measurement's
deposit against the sample's ground truth.

Like :mod:`moire.cli`, this module is an orchestrator at the edge: it uses all
three packages and nothing imports it. Everything is made in a temporary
sibling folder renamed to ``DIR`` when complete.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Sequence

from moire.movie import InputError

__all__ = ["find_sample", "run_demo", "SAMPLE_ENV"]

#: Environment variable naming a sample folder (overrides the search).
SAMPLE_ENV = "MOIRE_SAMPLE_DIR"
_NEEDED = ("sample.json", "scene.toml", "reference.png", "plate.png", "frames")


def _is_sample(p: Path) -> bool:
    return p.is_dir() and all((p / n).exists() for n in _NEEDED)


def find_sample(sample_dir: str | os.PathLike | None = None) -> Path:
    """The sample folder: the one given, ``$MOIRE_SAMPLE_DIR``, the installed
    ``moire.sample_frames`` package data, ``./sample_frames``, or the source tree's.

    Raises
    ------
    InputError
        When none holds a complete sample.
    """
    if sample_dir is not None:
        p = Path(sample_dir)
        if not _is_sample(p):
            raise InputError(f"not a sample folder (needs {', '.join(_NEEDED)}): {p}")
        return p
    candidates = []
    if os.environ.get(SAMPLE_ENV):
        candidates.append(Path(os.environ[SAMPLE_ENV]))
    try:  # installed as package data
        from moire import sample_frames  # type: ignore[attr-defined]  (installed: sample_frames/ maps here)

        candidates.append(Path(sample_frames.__file__).resolve().parent)
    except ImportError:
        pass
    candidates += [Path.cwd() / "sample_frames", Path(__file__).resolve().parent.parent / "sample_frames"]
    for p in candidates:
        if _is_sample(p):
            return p
    raise InputError("sample frames not found: run from the source tree, or set "
                     f"{SAMPLE_ENV} to a folder made by sample_frames/make_sample.py")


def _measure(sample: Path, meta: dict, out: Path, progress: bool) -> dict:
    import numpy as np

    from moire.calibrate import calibrate_plate
    from moire.frames import open_frames, read_image
    from moire.fringe import detect_carrier
    from moire.pipeline import ProcessOptions, process

    source = open_frames(sample / "frames")
    ref = read_image(sample / "reference.png", like=source)
    plate = read_image(sample / "plate.png", like=source)
    carrier = detect_carrier(ref)
    calibration = calibrate_plate(ref, [(plate, float(meta["plate_thickness_mm"]) * 1e-3)], carrier=carrier,
                                  rois=[tuple(int(v) for v in meta["plate_roi_px"])])
    options = ProcessOptions(
        pixel_size_m=float(meta["pixel_size_mm"]) * 1e-3, fps=float(meta["fps"]), angle_deg=float(meta["angle_deg"]),
        downslope=str(meta.get("downslope", "+x")),
        # the frame the cap was lifted is part of the experiment's record (as a lab notes it)
        release_frame=int(meta["release_frame"]),
    )
    res = process((np.asarray(f) for f in source), ref, calibration, options, output=out, carrier=carrier,
                  progress=progress, n_frames=source.n_frames, parameters={"sources": [str(sample / "frames")]})
    return res.report


def _simulate(sample: Path, out: Path, overrides: Sequence[str], progress: bool) -> dict:
    from sim.run import run_to_file
    from sim.scene import load_scene

    scene = load_scene(sample / "scene.toml", list(overrides))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=scene.numerics.t_end_s, unit="s", desc="simulated time", file=sys.stderr,
                   bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s [{elapsed}]")
    try:
        res = run_to_file(scene, out, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    return {"scheme": res.scheme, "scheme_reason": res.scheme_reason, **res.figures}


def run_demo(out_dir: str | os.PathLike = "demo_out", *, sample_dir: str | os.PathLike | None = None,
             model_overrides: Sequence[str] = (), progress: bool = True) -> dict:
    """Measure the sample, simulate its scene, compare, and write everything into ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        Output folder (replaced if it holds a previous demo).
    sample_dir : path-like, optional
        Sample folder (default: :func:`find_sample`).
    model_overrides : sequence of str
        ``section.key=value`` changes to the sample's scene for the model.
    progress : bool
        Progress bars on standard error.

    Returns
    -------
    dict
        ``report`` (path of index.html), ``scores`` (the comparison), the
        stage timings ``wall_s`` and the measurement-versus-truth check.
    """
    from compare.metrics import relative_errors
    from compare.report import json_ready, staged_folder, summary, write_report
    from moire.movie import deposit_figures, read_movie

    out_dir = Path(out_dir)
    sample = find_sample(sample_dir)
    meta = json.loads((sample / "sample.json").read_text())
    wall: dict[str, float] = {}
    with staged_folder(out_dir, marker="demo.json", what="demo") as tmp:
        t0 = time.perf_counter()
        if progress:
            print(f"moire demo: measuring {sample / 'frames'}", file=sys.stderr)
        measured = _measure(sample, meta, tmp / "experiment.h5", progress)
        wall["measure_s"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        if progress:
            print(f"moire demo: simulating {sample / 'scene.toml'}", file=sys.stderr)
        # model frames at the camera's frame times, so that frames are compared at equal times
        overrides = [f"numerics.output_every_s={1.0 / float(meta['fps'])!r}", *model_overrides]
        simulated = _simulate(sample, tmp / "model.h5", overrides, progress)
        wall["simulate_s"] = time.perf_counter() - t1
        t2 = time.perf_counter()
        if progress:
            print("moire demo: comparing", file=sys.stderr)
        scores = write_report(tmp / "experiment.h5", tmp / "model.h5", tmp / "report",
                              labels=("experiment.h5", "model.h5"))
        for item in (tmp / "report").iterdir():
            os.replace(item, tmp / item.name)
        (tmp / "report").rmdir()
        wall["compare_s"] = time.perf_counter() - t2
        wall["total_s"] = time.perf_counter() - t0
        # the measurement against the ground truth the sample was rendered from
        exp = read_movie(tmp / "experiment.h5", frames=[-1])
        measured_deposit = deposit_figures(exp.thickness[0], exp.x, exp.y)
        truth = {k: v for k, v in meta.get("truth_deposit", {}).items() if k != "time_to_rest_s"}
        info = {
            "sample": str(sample),
            "wall_s": wall,
            "threads": os.cpu_count(),
            "measurement": {"release_frame": measured.get("release_frame"), "origin_px": measured.get("origin_px"),
                            "kept_fraction": measured.get("kept_fraction"),
                            "deposit": measured_deposit, "truth_deposit": truth,
                            "relative_error_vs_truth": relative_errors(truth, measured_deposit)},
            "model": simulated,
            "summary": summary(scores),
        }
        (tmp / "demo.json").write_text(json.dumps(json_ready(info), indent=1, allow_nan=False) + "\n")
    return {"report": str(out_dir / "index.html"), "scores": scores, **json_ready(info)}
