"""Speed of the finite-volume scheme: Numba kernel vs the plain NumPy version, 1 and 2 threads.

Run from the repository root::

    /work/venv/bin/python benchmarks/sim_speed.py [--sizes 256 512 1024] [--repeats 5] [--quick]

In one run:

* **compile**: the first call of the kernels (``static_pass``, ``update``, ``max_speed``,
  ``copy_box``, ``advance``) in a fresh interpreter with an empty Numba
  cache (NUMBA_CACHE_DIR in a temporary folder), minus the steady-state time of one step:
  the compile time, reported apart from every other figure;
* **flowing layer**: a uniform 5 mm layer flowing down a 25 deg plane with periodic
  boundaries (every cell moving, so every face carries the full HLL flux and every cell
  the dynamic friction), n x n cells, stepped by the driver (``advance``, a fixed dt, the
  whole grid): per step ``update`` (static rule and update, one parallel region) in place
  and the reductions for the next step, no Python between steps. Printed: cell updates per
  second = n^2 / (median time per step) with 1 and 2 Numba threads; the same per second of
  CPU time used by the process (on a shared machine the wall-clock rate of 2 threads is
  what the other jobs leave; the CPU time of 2 threads counts the short spin of the idle
  one, ``moire.openmp_wait_defaults``); the best repeat's rate ("best": what the kernel
  does when the other jobs leave a core free); the 1-minute load average.
  The NumPy version (``sim.godunov.step_numpy``, the same scheme and arithmetic with
  whole-array operations, each face's HLL flux computed once, single-threaded) is timed
  stepping on from the same layer after one untimed step, 2e6 cell updates per repeat (at
  least one step; 3 repeats above 512^2), as a NumPy solver runs:
  its allocator is then warm (single steps from a fresh start page-faulted their large
  temporaries, 4300 minor faults per 256^2 step against 500, and ran 1.5x slower, which
  flattered the kernel before). "speed-up" is median against median, "best/best" best
  repeat against best repeat (the ratio the load disturbs least). The repeats of NumPy and
  of each thread count are interleaved, so that a burst of load falls on all alike. The
  largest difference between one step of each is printed (the two agree to round-off);
* **medium cap to rest**: the paper's medium cap at 23 deg, dx = 1.5 mm, Godunov with
  the active box, wall time from release to rest (no output file), with 1 and 2 threads;
  the NumPy version is not run to rest (hours): its wall time is estimated as the run's
  cell updates divided by its measured rate on the 512^2 layer, and labelled so.

Medians over ``--repeats`` repeats. The machine is shared: thread counts are printed
beside every figure; rerun when it is quiet.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numba  # noqa: E402

from sim import godunov as gd  # noqa: E402
from sim.friction import G, Material, friction_params  # noqa: E402

THETA = math.radians(25.0)
DX = 1e-3

_COMPILE_SNIPPET = r"""
import math, time, sys
sys.path.insert(0, {root!r})
import numpy as np
t0 = time.perf_counter()
from sim import godunov as gd
from sim.friction import friction_params, Material
fp = friction_params(Material())
n = 64
h = np.full((n, n), 5e-3); hu = 0.3 * h; hv = np.zeros_like(h)
t1 = time.perf_counter()
gd.step_numba(h, hu, hv, 1e-4, 1e-3, math.radians(25), 1.0, 1.0, fp, (True, True))
t2 = time.perf_counter()
gd.max_speed(h, hu, hv, 0, n, 0, n, 1.0, 9.0)
gd.static_pass(h, hu, hv, np.ones((n, n), np.uint8), 0, n, 0, n, True, True, 1e-4, 1e-3, 1.0, 9.0, 3.8, 9.0, fp, 0.0)
gd.copy_box(h, hu, hv, h.copy(), hu.copy(), hv.copy(), 0, n, 0, n)
box = np.array([0, n, 0, n], dtype=np.int64)
gd.advance(h, hu, hv, h.copy(), hu.copy(), hv.copy(), np.ones((n, n), np.uint8), np.zeros((n, 5)), box,
           0.0, 1e-3, 0.0, 0.45, 1.0, 1e-3, 1.0, 9.0, 3.8, 9.0, fp, True, True, True, 3, 1e-7, 0.0)
t3 = time.perf_counter()
gd.step_numba(h, hu, hv, 1e-4, 1e-3, math.radians(25), 1.0, 1.0, fp, (True, True))
t4 = time.perf_counter()
print(t2 - t1 + t3 - t2 - (t4 - t3), t1 - t0)
"""


def compile_time() -> float:
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp)
        r = subprocess.run([sys.executable, "-c", _COMPILE_SNIPPET.format(root=str(ROOT))],
                           capture_output=True, text=True, env=env, check=True)
        return float(r.stdout.split()[0])


def layer(n):
    h = np.full((n, n), 5e-3)
    rng = np.random.default_rng(0)
    h *= 1.0 + 0.01 * rng.standard_normal((n, n))  # not exactly uniform, so fluxes differ
    hu = 0.3 * h
    hv = 0.01 * h
    return h, hu, hv


def parity(n):
    """Largest |difference| of (h, hu, hv) after one step of each version from the layer."""
    fp = friction_params(Material())
    h, hu, hv = layer(n)
    dt = 0.3 * DX / 1.0
    a = gd.step_numba(h, hu, hv, dt, DX, THETA, 1.0, 1.0, fp, (True, True))[:3]
    b = gd.step_numpy(h, hu, hv, dt, DX, THETA, 1.0, 1.0, fp, (True, True))
    return max(float(np.abs(x - y).max()) for x, y in zip(a, b))


def numba_repeat(n, steps):
    """A function that runs one repeat of the driver on a fresh n x n layer and returns its
    (wall, CPU) seconds per step.

    ``advance`` with a fixed dt on the whole periodic grid, ``steps`` steps per repeat: what a
    run does per step (``update`` in place, one parallel region, and the driver's reductions
    of the row maxima for the next step), with no Python between the steps.
    """
    fp = friction_params(Material())
    k = G * math.cos(THETA)
    gs = G * math.sin(THETA)
    dt = 0.3 * DX / 1.0
    info = np.zeros((n, 5))
    stay = np.ones((1, 1), np.uint8)  # not used by advance

    def run():
        h, hu, hv = layer(n)
        ck = np.empty_like(h)
        box = np.array([0, n, 0, n], dtype=np.int64)
        t0 = time.perf_counter()
        c0 = time.process_time()
        out = gd.advance(h, hu, hv, ck, hu, hv, stay, info, box, 0.0, steps * dt * (1 - 1e-9), dt, 0.45, 1.0,
                         DX, 1.0, k, gs, k, fp, True, True, False, 3, 1e-9, 0.0)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if out[1] != gd.ADV_DONE or out[3] != steps:
            raise RuntimeError(f"the {n}^2 layer did not run {steps} steps: {out}")
        return wall / steps, cpu / steps

    return run


def time_numba(n, repeats, steps):
    """(median, median CPU, best) seconds per step of the driver (:func:`numba_repeat`), after
    one untimed repeat."""
    run = numba_repeat(n, steps)
    run()
    times, cpu = zip(*(run() for _ in range(repeats)))
    return statistics.median(times), statistics.median(cpu), min(times)


def numpy_repeat(n):
    """A function that runs one repeat of the NumPy version and returns its seconds per step:
    it steps on from the layer (one untimed step first), 2e6 cell updates (at least one step)
    per repeat."""
    fp = friction_params(Material())
    dt = 0.3 * DX / 1.0
    steps = max(1, int(2e6 // (n * n)))
    h, hu, hv = gd.step_numpy(*layer(n), dt, DX, THETA, 1.0, 1.0, fp, (True, True))  # warm-up, not timed

    def run():
        nonlocal h, hu, hv
        t0 = time.perf_counter()
        for _ in range(steps):
            h, hu, hv = gd.step_numpy(h, hu, hv, dt, DX, THETA, 1.0, 1.0, fp, (True, True))
        return (time.perf_counter() - t0) / steps

    return run


def medium_cap(repeats):
    from sim.run import simulate_godunov
    from sim.scene import load_scene

    class Null:
        def append(self, *a, **k):
            pass

    s = load_scene(ROOT / "scenes" / "medium_cap_23deg.toml",
                   ["numerics.dx_m=1.5e-3", "numerics.scheme=godunov", "numerics.output_every_s=0.1"])
    walls, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = simulate_godunov(s, writer=Null())
        walls.append(time.perf_counter() - t0)
    return statistics.median(walls), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 512, 1024])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="256 and 512 only, 3 repeats, cap once")
    a = ap.parse_args(argv)
    sizes = [256, 512] if a.quick else a.sizes
    reps = 3 if a.quick else a.repeats
    threads = [t for t in (1, 2) if t <= numba.config.NUMBA_NUM_THREADS]
    print(f"machine: {os.cpu_count()} CPUs, Numba max threads {numba.config.NUMBA_NUM_THREADS}; "
          f"load average {os.getloadavg()[0]:.2f}")
    ct = compile_time()
    print(f"Numba compile time of the kernels (fresh cache): {ct:.1f} s (not included below)")
    print()
    hdr = (f"{'layer':>10s} {'threads':>7s} {'ms/step':>9s} {'Mcell/s':>9s} {'per CPU s':>9s} {'best':>7s} "
           f"{'NumPy ms/step':>14s} {'NumPy Mcell/s':>14s} {'speed-up':>9s} {'best/best':>9s} {'load':>5s}")
    print(hdr)
    print("-" * len(hdr))
    np_rate = {}
    for n in sizes:
        # the repeats of NumPy and of each thread count interleaved, so that a burst of load on
        # the shared host falls on all of them alike
        steps = max(2, int(2e7 // (n * n)))
        np_run = numpy_repeat(n)
        nb_run = numba_repeat(n, steps)
        np_reps = reps if n <= 512 else min(reps, 3)
        tn_all, tb_all = [], {th: [] for th in threads}
        for th in threads:
            numba.set_num_threads(th)
            nb_run()  # untimed
        for r in range(reps):
            if r < np_reps:
                tn_all.append(np_run())
            for th in threads:
                numba.set_num_threads(th)
                tb_all[th].append(nb_run())
        tn, tnb = statistics.median(tn_all), min(tn_all)
        np_rate[n] = n * n / tn
        for th in threads:
            walls, cpus = zip(*tb_all[th])
            t, c, tb = statistics.median(walls), statistics.median(cpus), min(walls)
            print(f"{n:>5d}^2   {th:>7d} {t * 1e3:9.2f} {n * n / t / 1e6:9.1f} {n * n / c / 1e6:9.1f} "
                  f"{n * n / tb / 1e6:7.1f} {tn * 1e3:14.1f} {n * n / tn / 1e6:14.2f} {tn / t:8.1f}x "
                  f"{tnb / tb:8.1f}x "
                  f"{os.getloadavg()[0]:5.2f}", flush=True)
    print(f"one step from the {sizes[0]}^2 layer, Numba vs NumPy: largest |difference| {parity(sizes[0]):.1e} "
          f"(h ~ 5e-3 m, hu ~ 1.5e-3 m^2/s)")
    print()
    print(f"{'medium cap, 23 deg, dx = 1.5 mm, to rest':44s} {'threads':>7s} {'wall s':>8s} {'t_rest s':>8s} "
          f"{'steps':>6s} {'Mcell upd':>9s} {'Mcell/s':>8s}")
    for th in threads:
        numba.set_num_threads(th)
        wall, out = medium_cap(1 if a.quick else min(reps, 3))
        cu = out["cell_updates"]
        print(f"{'Godunov (Numba, active box)':44s} {th:>7d} {wall:8.2f} {out['time_to_rest_s']:8.2f} "
              f"{out['n_steps']:>6d} {cu / 1e6:9.1f} {cu / wall / 1e6:8.1f}", flush=True)
    ref = 512 if 512 in np_rate else sizes[0]
    print(f"{'NumPy version (estimate: cell updates / rate)':44s} {1:>7d} {cu / np_rate[ref]:8.0f} "
          f"{'':8s} {'':6s} {cu / 1e6:9.1f} {np_rate[ref] / 1e6:8.2f}")
    print(f"\nNumba threading layer: {numba.threading_layer()}; load average at the end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
