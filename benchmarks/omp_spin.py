"""How idle OpenMP threads should wait: the finite-volume step with 1 and 2 threads per wait setting.

Run from the repository root::

    /work/venv/bin/python benchmarks/omp_spin.py [--size 256] [--repeats 7] [--spins 0 1000 2000 3000 10000 300000]

Every step of the driver is one parallel launch (:func:`sim.godunov.update`). Between two
launches the worker thread of GNU OpenMP (Numba's "omp" layer) either spins for
``GOMP_SPINCOUNT`` ``pause`` loops or sleeps; waking it costs tens of microseconds on a
virtual machine, a good part of a 256^2 step, while spinning takes a core that another job
may need. Each setting runs in a fresh interpreter (the runtime reads it once) and times the
flowing layer of ``benchmarks/sim_speed.py`` (the same driver, steps and medians), first on the
machine as it is ("quiet"), then beside a busy loop that keeps one core taken ("one core busy":
a shared machine). 0 is ``OMP_WAIT_POLICY=passive`` (sleep at once), 300000 libgomp's own
default, the package's default is ``moire.OMP_SPIN_COUNT``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_SNIPPET = r"""
import sys
sys.path.insert(0, {root!r})
import numba
from benchmarks.sim_speed import time_numba
n = {n}
steps = max(2, int(2e7 // (n * n)))
for th in (1, 2):
    numba.set_num_threads(th)
    t, c, tb = time_numba(n, {repeats}, steps)
    print(n * n / t / 1e6, n * n / tb / 1e6)
"""


def run(spin: int, n: int, repeats: int) -> list[tuple[float, float]]:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    if spin == 0:
        env["OMP_WAIT_POLICY"] = "passive"
    else:
        env["GOMP_SPINCOUNT"] = str(spin)
    r = subprocess.run([sys.executable, "-c", _SNIPPET.format(root=str(ROOT), n=n, repeats=repeats)],
                       capture_output=True, text=True, env=env, check=True)
    return [tuple(map(float, line.split())) for line in r.stdout.split("\n") if line.strip()]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--spins", type=int, nargs="+", default=[0, 1000, 2000, 3000, 10000, 300000])
    a = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from moire import OMP_SPIN_COUNT

    print(f"machine: {os.cpu_count()} CPUs; {a.size}^2 flowing layer, Mcell/s, median (best) of "
          f"{a.repeats}; package default GOMP_SPINCOUNT={OMP_SPIN_COUNT}")
    run(a.spins[0], 64, 1)  # compile into the cache first
    hdr = f"{'GOMP_SPINCOUNT':>15s} {'condition':>14s} {'1 thread':>15s} {'2 threads':>15s} {'2 / 1':>6s} {'load':>5s}"
    print(hdr)
    print("-" * len(hdr))
    for condition in ("quiet", "one core busy"):
        hog = None
        if condition != "quiet":
            hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
            time.sleep(1.0)
        try:
            for spin in a.spins:
                (m1, b1), (m2, b2) = run(spin, a.size, a.repeats)
                name = "0 (passive)" if spin == 0 else str(spin)
                print(f"{name:>15s} {condition:>14s} {m1:7.1f} ({b1:5.1f}) {m2:7.1f} ({b2:5.1f}) {m2 / m1:6.2f} "
                      f"{os.getloadavg()[0]:5.2f}", flush=True)
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()


if __name__ == "__main__":
    main()
