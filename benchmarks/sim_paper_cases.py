"""The paper's cases with the finite-volume scheme: a table of deposit figures and the layer wave.

Medium cap on the empty plane at 23 deg (sec. 4.1 and 5.3 of the paper): deposit length,
width, runout, maximum thickness and time to rest at dx = 3, 1.5 and 0.75 mm, for gamma =
1e-3 and gamma = 1, and the alpha = 4/3 and K = 1.29 variants (sec. 5.1-5.2; alpha also on the layer case, as
in the paper), beside the
paper's figures (sec. 5.3: gamma = 1e-3: L = 45 cm, h = 2.8 mm; gamma = 1: L = 41 cm, 3.3 mm).
The paper's L is read here as the deposit length (its fig. 7 "maximum length L").

Small cap on the static layer h_stop(23 deg) = 2.71 mm (sec. 4.2): the wave's front (the
furthest x on y = 0 where h exceeds the 3 mm contour of the paper's fig. 8) is tracked in
time; its speed is the slope of a straight-line fit over the last half of the run, and its
front thickness the maximum of h on y = 0 at the end.

Run:  python benchmarks/sim_paper_cases.py [--dx 3e-3,1.5e-3,0.75e-3] [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sim.run import simulate_godunov  # noqa: E402
from sim.scene import load_scene  # noqa: E402

PAPER = {1e-3: {"L_m": 0.45, "h_m": 2.8e-3}, 1.0: {"L_m": 0.41, "h_m": 3.3e-3}}


class Track:
    """Writer that keeps the centre line y = 0 of each frame (cheap)."""

    def __init__(self, jc):
        self.jc = jc
        self.t, self.line = [], []

    def append(self, t, h, velocity_x, velocity_y):
        self.t.append(t)
        self.line.append(np.asarray(h)[self.jc].copy())


def medium(dx, extra=()):
    from moire.movie import deposit_figures

    s = load_scene(ROOT / "scenes" / "medium_cap_23deg.toml",
                   [f"numerics.dx_m={dx}", "numerics.scheme=godunov", "numerics.output_every_s=1.0", *extra])
    t0 = time.perf_counter()
    out = simulate_godunov(s, writer=Track(0))
    wall = time.perf_counter() - t0
    f = deposit_figures(out["h"], out["x"], out["y"], time_to_rest_s=out["time_to_rest_s"])
    f.update(wall_s=wall, cell_updates=out["cell_updates"], n_steps=out["n_steps"])
    return f


def layer_wave(dx, t_end=8.0, extra=()):
    s = load_scene(ROOT / "scenes" / "small_cap_on_layer_23deg.toml",
                   [f"numerics.dx_m={dx}", f"numerics.t_end_s={t_end}", "numerics.output_every_s=0.1",
                    "numerics.stop_at_rest=false", *extra])
    from sim.scene import grid

    x, y = grid(s)
    jc = int(np.argmin(np.abs(y)))
    w = Track(jc)
    t0 = time.perf_counter()
    out = simulate_godunov(s, writer=w)
    wall = time.perf_counter() - t0
    t = np.array(w.t)
    front = np.array([x[np.flatnonzero(l > 3e-3)[-1]] + dx / 2 if np.any(l > 3e-3) else np.nan for l in w.line])
    late = t >= t_end / 2
    ok = late & np.isfinite(front)
    speed = float(np.polyfit(t[ok], front[ok], 1)[0]) if ok.sum() > 2 else float("nan")
    early = (t >= t_end / 4) & (t < t_end / 2) & np.isfinite(front)
    speed_early = float(np.polyfit(t[early], front[early], 1)[0]) if early.sum() > 2 else float("nan")
    return {"dx_m": dx, "front_speed_m_s": speed, "front_speed_quarter2_m_s": speed_early,
            "front_thickness_m": float(w.line[-1].max()), "front_x_end_m": float(front[-1]),
            "wall_s": wall, "cell_updates": out["cell_updates"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dx", default="3e-3,1.5e-3,0.75e-3")
    ap.add_argument("--quick", action="store_true", help="dx = 3 mm only")
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    ap.add_argument("--layer-dx", type=float, default=None, help="dx of the layer-wave runs (default: as variants)")
    ap.add_argument("--layer-t-end", type=float, default=6.0, help="duration of the layer-wave runs, s")
    ap.add_argument("--no-variants", action="store_true", help="skip the K = 1.29 and layer-wave runs")
    a = ap.parse_args(argv)
    dxs = [3e-3] if a.quick else [float(v) for v in a.dx.split(",")]
    rows = []
    hdr = f"{'case':34s} {'dx mm':>6s} {'L cm':>6s} {'W cm':>6s} {'runout cm':>9s} {'h_max mm':>8s} {'t_rest s':>8s} {'paper L, h':>14s} {'wall s':>7s}"
    print(hdr)
    print("-" * len(hdr))

    def show(name, dx, f, paper=""):
        print(f"{name:34s} {dx * 1e3:6.2f} {f['deposit_length_m'] * 100:6.1f} {f['deposit_width_m'] * 100:6.1f} "
              f"{f['runout_m'] * 100:9.1f} {f['max_thickness_m'] * 1e3:8.2f} {f['time_to_rest_s']:8.2f} "
              f"{paper:>14s} {f['wall_s']:7.1f}", flush=True)
        rows.append({"case": name, "dx_m": dx, **f})

    cases = [("medium cap, gamma=1e-3", 1e-3, ()), ("medium cap, gamma=1", 1.0, ("material.gamma=1.0",))]
    for dx in sorted(dxs, reverse=True):
        for name, g, extra in cases:
            p = PAPER[g]
            show(name, dx, medium(dx, extra), f"{p['L_m'] * 100:.0f} cm, {p['h_m'] * 1e3:.1f} mm")
    dxv = 1.5e-3 if 1.5e-3 in dxs else dxs[0]
    if a.no_variants:
        if a.json:
            Path(a.json).write_text(json.dumps(rows, indent=1, default=float))
        return
    dxl = a.layer_dx or dxv
    # alpha = 4/3 on the empty plane: the equations are singular at a dry front (the term
    # (alpha - 1) u^2 d(ln h)/dx); sim.godunov damps films below 0.1 mm then (H_THIN_ALPHA).
    # The paper varied alpha on the layer case of its fig. 8 (below).
    show("medium cap, gamma=1e-3, alpha=4/3", dxv, medium(dxv, ("model.alpha=1.3333333333333333",)), "~2 % (fig. 8)")
    show("medium cap, gamma=1e-3, K=1.29", dxv, medium(dxv, ("model.K=1.29",)), "wider, shorter")
    print()
    print(f"{'small cap on the 2.71 mm layer':34s} {'dx mm':>6s} {'speed cm/s':>10s} {'T/4-T/2':>8s} {'front h mm':>10s} {'front x cm':>10s} {'wall s':>7s}")
    for name, extra in (("alpha=1, K=1", ()), ("alpha=4/3", ("model.alpha=1.3333333333333333",)),
                        ("K=1.29", ("model.K=1.29",)), ("gamma=1", ("material.gamma=1.0",))):
        if name != "alpha=1, K=1" and a.quick:
            continue
        r = layer_wave(dxl, t_end=a.layer_t_end, extra=extra)
        rows.append({"case": "small cap on layer, " + name, **r})
        print(f"{name:34s} {dxl * 1e3:6.2f} {r['front_speed_m_s'] * 100:10.2f} {r['front_speed_quarter2_m_s'] * 100:8.2f} "
              f"{r['front_thickness_m'] * 1e3:10.2f} {r['front_x_end_m'] * 100:10.1f} {r['wall_s']:7.1f}", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
