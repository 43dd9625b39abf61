"""Second order at a cap's rim next to cells at rest (QA qa10 F1).

Before the fix, MUSCL-Hancock gave films of 0.2-30 um at the rim of the paper's caps 2-26 m/s
within the first steps (30 times the flow's speed) on 21 of 36 caps, cells and angles: a dry
cell took the pressure a resting neighbour put through a face that carried no mass, and a
reconstructed face much thinner than its cell took the whole cell's momentum change. The
adaptive step then fell 20-fold for a few steps, and a fixed ``dt_s`` stopped with exit 1 as
a CFL violation of the user's step. Small grids; one Numba thread.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sim import godunov as gd
from sim import muscl
from sim.friction import G, friction_params
from sim.run import FrameList, simulate_godunov
from sim.scene import initial_thickness, load_scene, scene_from_dict

pytestmark = pytest.mark.usefixtures("one_thread")

ROOT = Path(__file__).resolve().parents[1]
RIM = {"small": 0.0334, "medium": 0.0525, "large": 0.0693}  # footprint radii (m)


def rim_steps(preset, angle_deg, dx, order, n_steps=150, cfl=0.45):
    """``n_steps`` adaptive steps from release, as sim.run takes them (one per advance call);
    the largest |u| of a wet cell after each step, the smallest step, and the states."""
    L = math.ceil((RIM[preset] + 0.1) / dx) * dx  # nothing reaches an edge in 150 steps
    sc = scene_from_dict({
        "plane": {"angle_deg": angle_deg, "x_min_m": -L, "x_max_m": L + 0.3 - (0.3 % dx), "y_min_m": -L,
                  "y_max_m": L},
        "release": {"shape": "cap", "preset": preset},
        "numerics": {"scheme": "godunov", "dx_m": dx, "order": order}})
    th = math.radians(angle_deg)
    gsin, gcos = G * math.sin(th), G * math.cos(th)
    fp = friction_params(sc.material)
    h = np.ascontiguousarray(initial_thickness(sc), dtype=np.float64)
    hu, hv = np.zeros_like(h), np.zeros_like(h)
    hb, hub, hvb = h.copy(), hu.copy(), hv.copy()
    stay = np.ones(h.shape, np.uint8)
    info = np.zeros((h.shape[0], 5))
    ny, nx = h.shape
    box = np.array([0, ny, 0, nx], np.int64)
    smax = gd.max_speed(h, hu, hv, 0, ny, 0, nx, 1.0, gcos)
    adv = muscl.advance if order == 2 else gd.advance
    t, umax, dts, vols, edge = 0.0, [], [], [h.sum()], 0.0
    for _ in range(n_steps):
        dt = muscl._cfl_step(smax, gsin, cfl, dx, 1.0) if order == 2 else cfl * dx / smax
        t, code, smax, steps, _, _, _, dt = adv(h, hu, hv, hb, hub, hvb, stay, info, box, t, t + dt, 0.0, cfl, smax,
                                                dx, 1.0, gcos, gsin, gcos, fp, False, False, True, 3, 1e-7, 0.0)
        assert code == gd.ADV_DONE and steps == 1
        wet = h > 0.0
        s = np.where(wet, h, 1.0)
        umax.append(float(np.hypot(np.where(wet, hu / s, 0.0), np.where(wet, hv / s, 0.0)).max()))
        dts.append(dt)
        vols.append(h.sum())
        edge = max(edge, h[0].max(), h[-1].max(), h[:, 0].max(), h[:, -1].max())
    return np.array(umax), np.array(dts), np.array(vols), edge, (h, hu, hv)


@pytest.mark.parametrize("preset, angle_deg, dx, before", [
    ("large", 27.0, 4e-3, 26.4),   # QA's worst (a 0.6 um film at step 5)
    ("medium", 23.0, 5e-3, 18.4),
    ("small", 23.0, 3e-3, 13.7),   # the film F1 traced: 0.94 um at -13.7 m/s after step 2
    ("large", 27.0, 5e-3, 9.3),    # with the dry-cell rule alone: a film at 4.0 m/s at step 88
])
def test_rim_films_are_no_faster_than_first_order(preset, angle_deg, dx, before):
    """The largest |u| over the first 150 steps within 2x first order's (QA: first order
    0.37-0.68 m/s on these; second order gave the ``before`` m/s), the step within a factor 2
    of first order's (it fell to 7e-5-2.4e-4 s), volume to 1e-12, the mirror exact."""
    u2, dt2, vol2, edge2, (h, hu, hv) = rim_steps(preset, angle_deg, dx, 2)
    u1, dt1, _, _, _ = rim_steps(preset, angle_deg, dx, 1)
    assert 0.3 < u1.max() < 0.8
    assert u2.max() <= 2.0 * u1.max(), (u2.max(), int(np.argmax(u2)), u1.max())
    assert dt2.min() >= 0.5 * dt1.min(), (dt2.min(), dt1.min())
    assert edge2 == 0.0  # no mass at the edges: the volume must be kept
    assert np.abs(vol2 - vol2[0]).max() <= 1e-12 * vol2[0]
    assert np.array_equal(h, h[::-1]) and np.array_equal(hu, hu[::-1]) and np.array_equal(hv, -hv[::-1])


CAP = {"shape": "cap", "preset": "small"}
BOX = {"shape": "box", "length_m": 0.08, "width_m": 0.04, "thickness_m": 0.015}  # QA's boxfix.toml


@pytest.mark.parametrize("what, plane, release, dx, dt_s", [
    # QA's o2fix.toml: stopped at t = 0.002 s ("wave speed 4.95 m/s ... needs dt <= 0.000606 s")
    ("small cap 23 deg, dx 3 mm, dt 1 ms",
     {"angle_deg": 23.0, "x_min_m": -0.06, "x_max_m": 0.36, "y_min_m": -0.09, "y_max_m": 0.09}, CAP, 3e-3, 1e-3),
    # QA's fixdt3.py: at 28 deg every fraction 0.3-0.9 of the accepted bound (3.52 ms) failed
    ("small cap 28 deg, dx 3 mm, 0.3 of the bound",
     {"angle_deg": 28.0, "x_min_m": -0.06, "x_max_m": 1.2, "y_min_m": -0.09, "y_max_m": 0.09}, CAP, 3e-3, 1.0571e-3),
    # the paper's scene at 4 mm: stopped at t = 0.005 s (wave speed 6.17 m/s at the rim)
    ("scenes/medium_cap_23deg.toml at dx 4 mm", None, None, 4e-3, 1e-3),
    # QA's boxfix.toml with order 2: stopped at 6 ms (10.2 m/s) and, at 0.09 of the bound, 1.5 ms (53.6 m/s)
    ("8 x 4 x 1.5 cm box 28 deg, dx 4 mm, dt 1.5 ms",
     {"angle_deg": 28.0, "x_min_m": -0.12, "x_max_m": 0.6, "y_min_m": -0.06, "y_max_m": 0.06}, BOX, 4e-3, 1.5e-3),
    ("8 x 4 x 1.5 cm box 28 deg, dx 4 mm, dt 0.5 ms",
     {"angle_deg": 28.0, "x_min_m": -0.12, "x_max_m": 0.6, "y_min_m": -0.06, "y_max_m": 0.06}, BOX, 4e-3, 5e-4),
])
def test_fixed_steps_qa_listed_run_to_the_end(what, plane, release, dx, dt_s):
    num = {"scheme": "godunov", "order": 2, "dt_s": dt_s, "t_end_s": 0.3, "output_every_s": 0.05,
           "stop_at_rest": False, "dx_m": dx}
    if plane is None:
        scene = load_scene(ROOT / "scenes" / "medium_cap_23deg.toml",
                           [f"numerics.{k}={v if not isinstance(v, bool) else str(v).lower()}" for k, v in num.items()])
    else:
        scene = scene_from_dict({"plane": plane, "release": release, "numerics": num})
    w = FrameList(np.float64)
    out = simulate_godunov(scene, writer=w)  # raised SimulationBlowUp (CFL) within 2-7 steps
    assert out["t_s"] == pytest.approx(0.3)
    u = max(np.abs(np.array(w.u)).max(), np.abs(np.array(w.v)).max())
    assert 0.3 < u < 0.75, (what, u)  # the flow's own speeds (caps: first order 0.37-0.48 m/s; box: 2 c0 = 0.72)
    assert np.all(out["h"] >= 0.0)


def test_fixed_step_message_names_a_film_outlier_and_still_blames_a_step_too_large():
    """A fixed step's CFL failure whose speed is a film's (thinner than 1 % of the deepest cell,
    the rest of the flow within the bound) says so; before, QA's o2fix.toml read only "fixed
    numerics.dt_s = 0.001 s breaks the CFL condition ... (wave speed 4.95 m/s ...)" for a 0.3 um
    film at the rim, the cells holding the mass needing dt <= 3.45 ms. A flow too fast for the
    step is still told so."""
    from sim.run import SimulationBlowUp, _film_outlier

    k = G * math.cos(math.radians(23.0))
    h = np.zeros((10, 10))
    h[4:6, 4:6] = 0.02  # a pile at rest: wave speed 2 sqrt(k h) = 0.850 m/s
    h[5, 3] = 1e-6     # a film at its rim, at -14 m/s
    hu, hv = np.zeros_like(h), np.zeros_like(h)
    hu[5, 3] = -14.0 * 1e-6
    box = np.array([0, 10, 0, 10])
    note = _film_outlier(h, hu, hv, box, 5, 3, 1e-3, 3e-3, 1.0, k)
    assert "a film's (1 um thick at 14 m/s)" in note and "up to 0.85 m/s" in note and "dt <= 0.00353 s" in note
    assert "numerical outlier" in note
    hu[4:6, 4:6] = 3.0 * 0.02  # the mass itself moving at 3 m/s: the step (Courant 1.28) is too large
    assert _film_outlier(h, hu, hv, box, 5, 3, 1e-3, 3e-3, 1.0, k) == ""
    assert _film_outlier(h, hu, hv, box, 5, 4, 1e-3, 3e-3, 1.0, k) == ""  # not a film
    # QA's fixdt3.py at 34 deg, 0.9 of the accepted bound: the flow's own 0.92 m/s breaks it (both orders)
    scene = scene_from_dict({
        "plane": {"angle_deg": 34.0, "x_min_m": -0.06, "x_max_m": 1.2, "y_min_m": -0.09, "y_max_m": 0.09},
        "release": {"shape": "cap", "preset": "small"},
        "numerics": {"scheme": "godunov", "order": 2, "dx_m": 3e-3, "dt_s": 3.27296e-3, "t_end_s": 0.5}})
    with pytest.raises(SimulationBlowUp) as exc:
        simulate_godunov(scene, writer=FrameList())
    msg = str(exc.value)
    assert "breaks the CFL condition" in msg and "film" not in msg
    assert 0.9 < float(msg.split("wave speed ")[1].split(" m/s")[0]) < 1.0
