"""Work-precision of the finite-volume scheme: first order against MUSCL-Hancock (numerics.order = 2).

Error against wall time on the bench's two cases (moire.bench): the Mangeney dam break (1-D strip,
30 deg, Coulomb 21 deg, relative L1 of h at 0.3 s) and the medium cap at 23 deg (deposit: L1 of h
against a fine-grid reference, and L, W, h max, time to rest). Medians over repeats; Numba compile
time reported apart; one Numba thread unless --threads. Run under the bench lock:

    flock /work/coord/bench.lock /work/venv/bin/python benchmarks/muscl_work_precision.py dam
    flock /work/coord/bench.lock /work/venv/bin/python benchmarks/muscl_work_precision.py cap-ref
    flock /work/coord/bench.lock /work/venv/bin/python benchmarks/muscl_work_precision.py cap
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numba

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from moire import bench  # noqa: E402
from moire.movie import deposit_figures  # noqa: E402
from sim import muscl  # noqa: E402
from sim.scene import initial_thickness  # noqa: E402


def _with(scene, **num):
    return dataclasses.replace(scene, numerics=dataclasses.replace(scene.numerics, **num))


def _load():
    return os.getloadavg()


def _limiter(th):
    """Run order 2 with the limiter parameter th (module default otherwise)."""
    muscl.LIMITER_THETA = th


def dam(repeats: int) -> None:
    from sim.run import simulate_godunov

    t0 = time.perf_counter()
    for order in (1, 2):
        simulate_godunov(_with(bench._strip_scene(6e-3, 0.45), order=order), writer=bench._Null())
    print(f"# compile + first runs: {time.perf_counter() - t0:.1f} s")
    print("| order | limiter | dx mm | cfl | steps | wall s | L1 rel | load |")
    print("|---|---|---|---|---|---|---|---|")
    cases = [(1, None), (2, muscl.MC), (2, muscl.MINMOD)]
    for order, lim in cases:
        for cfl in (0.45, 0.9):
            if lim == muscl.MINMOD and cfl == 0.9:
                continue
            for dx in (4e-3, 2e-3, 1e-3, 0.5e-3, 0.25e-3):
                if order == 2 and dx < 0.5e-3:
                    continue
                if lim is not None:
                    _limiter(lim)
                sc = _with(bench._strip_scene(dx, cfl), order=order)
                wall, out = bench._median_run(lambda: simulate_godunov(sc, writer=bench._Null()), repeats)
                _limiter(muscl.MC)
                err = bench._dam_error(out["x"], out["h"][0])
                name = "-" if lim is None else ("MC" if lim == muscl.MC else "minmod")
                print(f"| {order} | {name} | {dx * 1e3:g} | {cfl} | {out['n_steps']} | {wall:.4f} | {err:.5f} | "
                      f"{_load()[0]:.2f} |", flush=True)


def _cap(order, dx, cfl):
    return bench._cap_scene(False, ["numerics.scheme=godunov", f"numerics.dx_m={dx}", f"numerics.cfl={cfl}",
                                    f"numerics.order={order}"])


def cap_ref(out_dir: Path) -> None:
    """The fine-grid reference of the medium cap (moire.bench's: second order at 0.75 mm), cached."""
    t0 = time.perf_counter()
    ref = bench.cap_reference(False, out_dir / "cache")
    print(f"reference (moire.bench, order {ref['order']}, {ref['dx_m'] * 1e3:g} mm): cached {ref['cached']}, "
          f"{time.perf_counter() - t0:.1f} s, {ref['figures']}")


def cap(out_dir: Path, repeats: int, dxs, cfls) -> None:
    ref = bench.cap_reference(False, out_dir / "cache")
    print(f"# reference: order {ref['order']} at {ref['dx_m'] * 1e3:g} mm {ref['figures']}")
    print("| order | dx mm | cfl | steps | cell updates | wall s | L1 vs ref | L mm | W mm | h max mm "
          "| t rest s | t end s | volume change | load |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for dx in dxs:
        for cfl in cfls:
            for order in (1, 2):
                sc = _cap(order, dx, cfl)
                wall, out = bench._median_run(lambda: bench._run_scene(sc), repeats)
                e = bench._cap_errors(out, ref)["l1_rel"]
                f = deposit_figures(out["h"], out["x"], out["y"])
                v0 = float(initial_thickness(sc).sum())
                dv = (float(out["h"].sum()) - v0) / v0
                print(f"| {order} | {dx * 1e3:g} | {cfl} | {out['n_steps']} | {out['cell_updates']:.3g} | {wall:.2f} | "
                      f"{e:.4f} | {f['deposit_length_m'] * 1e3:.1f} | {f['deposit_width_m'] * 1e3:.1f} | "
                      f"{f['max_thickness_m'] * 1e3:.3f} | {out['time_to_rest_s']:.3g} | {out['t_s']:.3g} | {dv:.1e} | "
                      f"{_load()[0]:.2f} |", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("case", choices=["dam", "cap-ref", "cap"])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default="/tmp/muscl_bench")
    p.add_argument("--dx-mm", default="3,1.5,1")
    p.add_argument("--cfl", default="0.45")
    a = p.parse_args()
    numba.set_num_threads(a.threads)
    print(f"# {time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime())} UTC, numba threads {numba.get_num_threads()}, "
          f"load {_load()}")
    if a.case == "dam":
        dam(a.repeats)
    elif a.case == "cap-ref":
        cap_ref(Path(a.out))
    else:
        cap(Path(a.out), a.repeats, [float(v) * 1e-3 for v in a.dx_mm.split(",")],
            [float(v) for v in a.cfl.split(",")])
    print(f"# end: load {_load()}")


if __name__ == "__main__":
    main()
