"""Wall time of the comparison stage, stage by stage, on a measured and a simulated movie.

Usage (from the repository root)::

    python benchmarks/compare_speed.py [EXPERIMENT.h5 MODEL.h5] [--repeats 3]

Without files it measures the shipped sample (``sample_frames/``) against its
own ground truth (``truth.h5``), which is the same size as the demo's movies.
Prints one table: median and minimum over the repeats of reading, alignment,
scores (every matched time and level) and figures + HTML, plus the CPU time,
with the thread count beside it (the stage is single-threaded NumPy/SciPy;
matplotlib dominates the report). The plain baseline in the same run is
``np.copy`` of both movies' thickness, a floor for any pass over the data.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    from compare.align import AlignOptions, align_movies
    from compare.report import compare_aligned, write_report
    from moire.movie import read_movie

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="*", help="EXPERIMENT.h5 MODEL.h5 (default: the sample against its truth)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    if args.files and len(args.files) != 2:
        ap.error("give EXPERIMENT.h5 and MODEL.h5, or nothing")
    if args.files:
        exp_path, model_path = (Path(p) for p in args.files)
    else:
        # the measurement of the sample is made once by the pipeline (not timed here)
        from moire.demo import _measure, find_sample
        import json

        sample = find_sample()
        tmpd = Path(tempfile.mkdtemp(prefix="compare_speed-"))
        exp_path = tmpd / "experiment.h5"
        _measure(sample, json.loads((sample / "sample.json").read_text()), exp_path, progress=False)
        model_path = sample / "truth.h5"

    rows: dict[str, list[float]] = {k: [] for k in ("baseline copy", "read", "align", "scores", "report (figures+html)",
                                                      "total write_report")}
    cpu: list[float] = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        exp = read_movie(exp_path)
        model = read_movie(model_path)
        rows["read"].append(time.perf_counter() - t)
        t = time.perf_counter()
        np.copy(exp.thickness), np.copy(model.thickness)
        rows["baseline copy"].append(time.perf_counter() - t)
        t = time.perf_counter()
        pair = align_movies(exp, model, AlignOptions())
        rows["align"].append(time.perf_counter() - t)
        t = time.perf_counter()
        compare_aligned(pair)
        rows["scores"].append(time.perf_counter() - t)
        with tempfile.TemporaryDirectory() as d:
            c0 = time.process_time()
            t = time.perf_counter()
            write_report(exp_path, model_path, Path(d) / "report")
            total = time.perf_counter() - t
            cpu.append(time.process_time() - c0)
        rows["total write_report"].append(total)
        rows["report (figures+html)"].append(total - rows["read"][-1] - rows["align"][-1] - rows["scores"][-1])
    print(f"compare stage: {exp.shape[0]} x {exp.shape[2]}x{exp.shape[1]} experiment, "
          f"{model.shape[0]} x {model.shape[2]}x{model.shape[1]} model, {len(pair.time_s)} matched frames; "
          f"threads: {os.cpu_count()} cores, single-threaded stage; {args.repeats} repeats")
    print(f"{'stage':<24s} {'median s':>9s} {'min s':>8s}")
    for k, v in rows.items():
        print(f"{k:<24s} {statistics.median(v):9.3f} {min(v):8.3f}")
    print(f"{'CPU of write_report':<24s} {statistics.median(cpu):9.3f} {min(cpu):8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
