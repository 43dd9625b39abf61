"""Sweep throughput: cases per minute in-process and on a LocalCluster of 1 and 2 workers.

    python benchmarks/sweep_throughput.py [--cases 8] [--repeats 3] [--quick]

Every engine runs the same sweep (the medium cap at several angles, a 3 mm
grid, 2 s of flow) into a fresh folder per repeat, so no case is reused. The
plain baseline is the serial engine in this process (one case after the
other, Numba limited to one thread like a worker). Cluster start-up and the
warm-up of each worker (its first case loads the Numba kernels from the
on-disk cache, or compiles them) are timed apart from the sweep; the table
gives medians over the repeats, the machine's core count and the threads
used. Every worker is a process with one thread (``NUMBA_NUM_THREADS=1``).
"CPU s/case" is the CPU time a case used in its worker; "CPU share" is the
CPU time over (wall time x workers): 1 on an idle machine, lower when other
processes take the cores (then the cases/min of the rows are not comparable
with another run's).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

BASE = """
[plane]
angle_deg = 23.0
x_min_m = -0.12
x_max_m = 0.6
y_min_m = -0.24
y_max_m = 0.24

[release]
shape = "cap"
preset = "medium"

[numerics]
scheme = "godunov"
dx_m = {dx}
t_end_s = {t_end}
output_every_s = 0.1
"""


def make_sweep(folder: Path, n_cases: int, dx: float, t_end: float) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "base.toml").write_text(BASE.format(dx=dx, t_end=t_end))
    angles = [round(22.0 + 3.0 * i / max(1, n_cases - 1), 4) for i in range(n_cases)]
    path = folder / "sweep.toml"
    path.write_text('base = "base.toml"\n[vary]\n"plane.angle_deg" = [' + ", ".join(repr(a) for a in angles) + "]\n")
    return path


def load_average() -> str:
    try:
        return f"{os.getloadavg()[0]:.1f}"
    except (AttributeError, OSError):  # not on Windows
        return "n/a"


def timed_sweep(sweep, engine, folder: Path) -> tuple[float, float]:
    """Wall time of the sweep (s) and the CPU time its cases used (s, summed over the workers)."""
    from moire.sweep import run_sweep

    if folder.exists():
        shutil.rmtree(folder)
    t0 = time.perf_counter()
    rows = run_sweep(sweep, folder, engine, threads_per_case=1, progress=False, plot=False)
    wall = time.perf_counter() - t0
    bad = [r for r in rows if r["status"] != "ok"]
    if bad:
        raise RuntimeError(f"{len(bad)} case(s) failed: {bad[0]['error']}")
    return wall, sum(r["cpu_time_s"] for r in rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dx-m", type=float, default=3e-3)
    ap.add_argument("--t-end-s", type=float, default=2.0)
    ap.add_argument("--quick", action="store_true", help="4 cases, 1 repeat, 1 s of flow")
    args = ap.parse_args()
    if args.quick:
        args.cases, args.repeats, args.t_end_s = 4, 1, 1.0

    from moire.sweep import load_sweep, machine_cores, open_engine

    tmp = Path(tempfile.mkdtemp(prefix="sweep_bench_"))
    try:
        sweep = load_sweep(make_sweep(tmp / "in", args.cases, args.dx_m, args.t_end_s))
        warm = load_sweep(make_sweep(tmp / "warm", 2, args.dx_m, 0.2))
        cores = machine_cores()
        print(f"sweep throughput: {args.cases} cases (medium cap, dx = {args.dx_m * 1e3:g} mm, "
              f"t_end = {args.t_end_s:g} s), {args.repeats} repeat(s), {cores} core(s) available, "
              f"load average {load_average()}", flush=True)
        results = []
        configs = [("serial (baseline)", None), ("LocalCluster", 1), ("LocalCluster", 2)]
        for label, n in configs:
            t0 = time.perf_counter()
            engine = open_engine(serial=True) if n is None else open_engine(n_workers=n)
            start = time.perf_counter() - t0
            try:
                # warm-up: every worker loads (or compiles) the Numba kernels once
                t0 = time.perf_counter()
                timed_sweep(warm, engine, tmp / "warm_out")
                warmup = time.perf_counter() - t0
                runs = [timed_sweep(sweep, engine, tmp / f"out_{label[:6]}_{n}_{r}") for r in range(args.repeats)]
            finally:
                engine.close()
            walls = [w for w, _ in runs]
            med = statistics.median(walls)
            cpu = statistics.median(c for _, c in runs)
            # share of the workers' cores the cases got: 1 on an idle machine, less when shared
            share = statistics.median(c / (w * (n or 1)) for w, c in runs)
            results.append((label, n or 1, start, warmup, med, min(walls), 60.0 * args.cases / med,
                            cpu / args.cases, share))
            print(f"  {label:18s} workers={n or 1}: median {med:.2f} s", flush=True)
        base_rate = results[0][6]
        print()
        print("| engine | workers x threads | cores | start-up (s) | warm-up (s) | sweep median (s) | "
              "min (s) | cases/min | vs serial | CPU s/case | CPU share |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for label, n, start, warmup, med, best, rate, cpu_case, share in results:
            print(f"| {label} | {n} x 1 | {cores} | {start:.2f} | {warmup:.2f} | {med:.2f} | {best:.2f} | "
                  f"{rate:.1f} | {rate / base_rate:.2f} | {cpu_case:.2f} | {share:.2f} |")
        print(f"\nload average at the end: {load_average()} (other processes share the cores: "
              f"compare the rows of one run, not runs on a busy machine)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":  # the guard matters: LocalCluster workers are spawned processes
    sys.exit(main())
