"""Hard cases for the simulator: each run must stay finite, keep h >= 0, conserve volume, and
do what the physics says (thresholds of the friction law, shocks into material at rest, large
Froude numbers, thin films, gamma, CFL 0.9, 60 s at rest, a small mass on a huge grid).

Small grids and short times; costs are asserted as cell-update counts, never as seconds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from moire.bench import mangeney_dam_break
from sim import godunov as gd
from sim.friction import G, Material, friction_params, mu_start, mu_stop, steady_velocity
from sim.run import FrameList, simulate, simulate_godunov
from sim.scene import initial_thickness, scene_from_dict


pytestmark = pytest.mark.usefixtures("one_thread")


def sound(w: FrameList, v0: float, dx: float, rel: float = 1e-10):
    """No NaN, h >= 0, volume conserved in every frame (to the round-off of summing ~1e5 cells)."""
    for h, u, v in zip(w.h, w.u, w.v):
        assert np.all(np.isfinite(h)) and np.all(np.isfinite(u)) and np.all(np.isfinite(v))
        assert np.all(h >= 0.0)
        assert abs(h.sum() * dx * dx - v0) <= rel * v0


def run(d, h0=None, **kw):
    scene = scene_from_dict(d)
    w = FrameList(np.float64)
    out = simulate_godunov(scene, writer=w, h0=h0, **kw)
    v0 = float((initial_thickness(scene) if h0 is None else h0).sum()) * scene.numerics.dx_m ** 2
    return out, w, v0


def kernel_steps(h, hu, hv, n, dt, dx, theta, fp):
    """n steps of the Numba kernel on the whole (periodic) grid: no active box, no rest detection."""
    for _ in range(n):
        h, hu, hv, info = gd.step_numba(h, hu, hv, dt, dx, theta, 1.0, 1.0, fp, (True, True))
        assert not np.any(info[:, 3] != 0)
    return h, hu, hv


# --------------------------------------------------------------------------- thresholds
H_LAYER = 3e-3
MAT = Material()
TH_STOP = math.atan(float(mu_stop(H_LAYER, MAT)))    # a flowing 3 mm layer stops below this
TH_START = math.atan(float(mu_start(H_LAYER, MAT)))  # a static 3 mm layer starts above this
EPS = math.radians(0.05)


@pytest.mark.parametrize("theta, starts", [(TH_START - EPS, False), (TH_START + EPS, True)])
def test_static_layer_just_below_and_above_theta_start(theta, starts):
    fp = friction_params(MAT)
    h = np.full((4, 4), H_LAYER)
    z = np.zeros_like(h)
    H, U, V = kernel_steps(h, z, z, 5000, 1e-3, 5e-3, theta, fp)  # 5 s
    assert np.all(H >= 0) and H.sum() == pytest.approx(h.sum(), rel=1e-14)
    if starts:
        assert np.all(U > 0.0) and np.all(V == 0.0)  # the layer has started, downslope
    else:
        assert np.array_equal(H, h) and np.all(U == 0.0) and np.all(V == 0.0)  # exactly at rest


@pytest.mark.parametrize("theta, keeps_flowing", [(TH_STOP - EPS, False), (TH_STOP + EPS, True)])
def test_flowing_layer_just_below_and_above_theta_stop(theta, keeps_flowing):
    fp = friction_params(MAT)
    h = np.full((4, 4), H_LAYER)
    # start at the flow rule's speed for the angle just above theta_stop (0 would be "at rest")
    u0 = float(steady_velocity(H_LAYER, TH_STOP + EPS, MAT))
    assert u0 > 0
    H, U, V = kernel_steps(h, h * u0, np.zeros_like(h), 10000, 1e-3, 5e-3, theta, fp)  # 10 s
    assert np.all(np.isfinite(U)) and np.array_equal(H, h)  # uniform: the thickness never changes
    if keeps_flowing:
        # steady uniform flow at the flow rule (eq. 3.4): neither stops nor accelerates
        assert np.allclose(U / H, u0, rtol=1e-3)
    else:
        assert np.all(U == 0.0) and np.all(V == 0.0)  # stopped, exactly, never reversed


# --------------------------------------------------------------------------- thin layers
def test_cap_onto_a_layer_thinner_than_0_1_mm():
    d = {"plane": {"angle_deg": 23.0, "x_min_m": -0.06, "x_max_m": 0.3, "y_min_m": -0.08, "y_max_m": 0.08},
         "release": {"shape": "cap", "preset": "small"}, "layer": {"thickness": 5e-5},
         "numerics": {"scheme": "godunov", "dx_m": 4e-3, "t_end_s": 1.0, "output_every_s": 0.25,
                      "stop_at_rest": False}}
    out, w, v0 = run(d)
    sound(w, v0, 4e-3)
    x = out["x"]
    for h, u in zip(w.h, w.u):
        moved = (h != 5e-5) | (u != 0.0)
        front = x[np.flatnonzero(moved.any(axis=0))[-1]]
        ahead = x > front
        # the thin layer ahead of the avalanche is untouched, bit for bit
        assert np.all(h[:, ahead] == 5e-5) and np.all(u[:, ahead] == 0.0)
    # the avalanche runs over it: well past the cap's footprint (radius 3.3 cm)
    assert max(float(u.max()) for u in w.u) > 0.1 and front > 0.033 + 0.05


def test_thin_film_on_a_steep_plane_slides_within_the_friction_bounds():
    # 0.08 mm on 35 deg: tan(35) > mu_start(0) = tan d3 + tan d2 - tan d1, so it must slide, and it
    # can neither accelerate faster than with the largest friction nor slower than with the smallest
    th = math.radians(35.0)
    dx, T = 2e-3, 0.5
    d = {"plane": {"angle_deg": 35.0, "x_min_m": -0.1, "x_max_m": 0.8, "y_min_m": -dx / 2, "y_max_m": dx / 2},
         "release": {"shape": "box", "length_m": 0.05, "thickness_m": 8e-5},
         "numerics": {"scheme": "godunov", "dx_m": dx, "t_end_s": T, "output_every_s": 0.1,
                      "stop_at_rest": False}}
    out, w, v0 = run(d)
    sound(w, v0, dx)
    x = out["x"]
    shift = (out["h"][0] * x).sum() / out["h"][0].sum() - (-0.025)
    t1, t2, t3 = (math.tan(math.radians(a)) for a in (21.0, 30.7, 22.2))
    a_min = G * (math.sin(th) - math.cos(th) * (t3 + t2 - t1))
    a_max = G * (math.sin(th) - math.cos(th) * t1)
    assert 0.5 * a_min * T * T <= shift <= 0.5 * a_max * T * T
    c0 = math.sqrt(G * math.cos(th) * 8e-5)
    assert out["u"].max() <= a_max * T + 2 * c0


# --------------------------------------------------------------------------- large Froude number
def test_thick_steep_cap_runs_at_large_froude_number_within_its_bounds():
    th = math.radians(28.0)
    dx, T, H = 5e-3, 0.5, 0.05
    # long enough that nothing leaves the domain by T (the bound below stays under x_max) and wide
    # enough (the spreading film reaches y = +-0.2 m by T, and an open edge lets it out)
    d = {"plane": {"angle_deg": 28.0, "x_min_m": -0.1, "x_max_m": 1.2, "y_min_m": -0.25, "y_max_m": 0.25},
         "release": {"shape": "cap", "preset": None, "height_m": H, "sphere_radius_m": 0.06},
         "numerics": {"scheme": "godunov", "dx_m": dx, "t_end_s": T, "output_every_s": 0.1,
                      "stop_at_rest": False}}
    out, w, v0 = run(d)
    sound(w, v0, dx)
    x = out["x"]
    r0 = math.sqrt(2 * 0.06 * H - H * H)
    fr_max = 0.0
    for t, h, u, v in zip(w.t, w.h, w.u, w.v):
        wet = h > 2e-3
        fr_max = max(fr_max, float((np.hypot(u, v)[wet] / np.sqrt(G * h[wet])).max()))
        front = x[np.flatnonzero((h > 1e-4).any(axis=0))[-1]] + dx / 2
        # no faster than a frictionless-from-tan(d1) slide plus the dam-break front speed 2 c0
        bound = r0 + 2 * math.sqrt(G * math.cos(th) * H) * t + \
            0.5 * G * (math.sin(th) - math.cos(th) * math.tan(math.radians(21.0))) * t * t + 2 * dx
        assert front <= bound
    assert fr_max > 1.5  # supercritical soon after release
    assert x[np.flatnonzero((out["h"] > 1e-4).any(axis=0))[-1]] > r0 + 0.1  # and it has run downslope


# --------------------------------------------------------------------------- shock into a static layer
def test_release_onto_a_static_layer_drives_a_shock_into_material_at_rest():
    d = {"plane": {"angle_deg": 23.0, "x_min_m": -0.06, "x_max_m": 0.54, "y_min_m": -0.12, "y_max_m": 0.12},
         "release": {"shape": "cap", "preset": "small"}, "layer": {"thickness": "hstop"},
         "numerics": {"scheme": "godunov", "dx_m": 6e-3, "t_end_s": 2.0, "output_every_s": 0.4,
                      "stop_at_rest": False}}
    out, w, v0 = run(d)
    sound(w, v0, 6e-3)
    hs = w.h[0][0, 0]
    x = out["x"]
    jc = len(out["y"]) // 2
    fronts = []
    for h, u in zip(w.h[1:], w.u[1:]):
        moved = (h != hs) | (u != 0.0)
        k = np.flatnonzero(moved.any(axis=0))[-1]
        # ahead of the shock the layer is untouched, bit for bit
        assert np.all(h[:, k + 1:] == hs) and np.all(u[:, k + 1:] == 0.0)
        # the wave's front: the paper's 3 mm contour (fig. 8) over the 2.71 mm layer, on y = 0
        line = h[jc]
        behind = np.flatnonzero(line > 3e-3)
        # the first-order shock is smeared, and the pressure of the jump pushes the layer just ahead
        # of it (measured 2.4 to 6.6 cm at 6 mm cells); beyond that the layer has not felt anything
        assert behind.size and x[k] - x[behind[-1]] < 0.1
        fronts.append(x[behind[-1]])
    assert all(b > a for a, b in zip(fronts, fronts[1:]))  # it keeps running into the layer


# --------------------------------------------------------------------------- gamma
def _cap_deposit(gamma=1e-3, cfl=0.45, dx=6e-3):
    d = {"plane": {"angle_deg": 23.0, "x_min_m": -0.12, "x_max_m": 0.72, "y_min_m": -0.21, "y_max_m": 0.21},
         "material": {"gamma": gamma}, "release": {"shape": "cap", "preset": "medium"},
         "numerics": {"scheme": "godunov", "dx_m": dx, "cfl": cfl, "t_end_s": 20.0, "output_every_s": 1.0}}
    out, w, v0 = run(d)
    sound(w, v0, dx)
    from moire.movie import deposit_figures

    assert math.isfinite(out["time_to_rest_s"]) and np.all(out["u"] == 0.0) and np.all(out["v"] == 0.0)
    return deposit_figures(out["h"], out["x"], out["y"]), out


def test_gamma_from_1e_4_to_1():
    figs = {g: _cap_deposit(gamma=g)[0] for g in (1e-4, 1e-2, 1.0)}
    # the paper (sec. 5.3): a larger gamma stops the mass sooner, shorter and thicker
    assert figs[1.0]["deposit_length_m"] < figs[1e-4]["deposit_length_m"]
    assert figs[1.0]["max_thickness_m"] > figs[1e-4]["max_thickness_m"]
    assert figs[1e-4]["deposit_length_m"] >= figs[1e-2]["deposit_length_m"] >= figs[1.0]["deposit_length_m"]


# --------------------------------------------------------------------------- CFL 0.9
def test_cfl_0_9_dam_break_and_cap():
    dx = 2e-3
    d = {"plane": {"angle_deg": 30.0, "x_min_m": -0.6, "x_max_m": 0.6, "y_min_m": -dx / 2, "y_max_m": dx / 2},
         "material": {"friction": "coulomb", "coulomb_deg": 21.0},
         "release": {"shape": "box", "length_m": 0.5, "thickness_m": 0.02},
         "numerics": {"scheme": "godunov", "dx_m": dx, "t_end_s": 0.3, "output_every_s": 0.1, "stop_at_rest": False}}
    errs = {}
    for cfl in (0.45, 0.9):
        d["numerics"]["cfl"] = cfl
        out, w, v0 = run(d)
        sound(w, v0, dx)
        x, h = out["x"], out["h"][0]
        ha = mangeney_dam_break(x, 0.3, 0.02, math.radians(30.0), math.radians(21.0))
        m = x > -0.25
        errs[cfl] = np.abs(h - ha)[m].sum() / ha[m].sum()
    assert errs[0.9] < 0.02 and errs[0.9] < 1.5 * errs[0.45]
    f45, _ = _cap_deposit(cfl=0.45)
    f90, _ = _cap_deposit(cfl=0.9)
    assert abs(f90["deposit_length_m"] - f45["deposit_length_m"]) <= 2 * 6e-3
    assert f90["max_thickness_m"] == pytest.approx(f45["max_thickness_m"], rel=0.1)


# --------------------------------------------------------------------------- 60 s at rest
def test_sixty_seconds_at_rest_without_creep():
    th = math.radians(23.0)
    dx = 4e-3
    d = {"plane": {"angle_deg": 23.0, "x_min_m": -0.06, "x_max_m": 0.3, "y_min_m": -0.08, "y_max_m": 0.08},
         "release": {"shape": "cap", "preset": "small"},
         "numerics": {"scheme": "godunov", "dx_m": dx, "t_end_s": 20.0, "output_every_s": 1.0}}
    out, w, v0 = run(d)
    assert math.isfinite(out["time_to_rest_s"])
    dep = out["h"].copy()
    # 1) the kernel, stepped for 60 s on the whole grid with no rest detection at all
    c = math.sqrt(G * math.cos(th) * dep.max())
    dt = 0.45 * dx / c
    n = int(math.ceil(60.0 / dt))
    z = np.zeros_like(dep)
    H, U, V = kernel_steps(dep.copy(), z, z, n, dt, dx, th, friction_params(Material()))
    assert n * dt >= 60.0
    assert np.array_equal(H, dep) and np.all(U == 0.0) and np.all(V == 0.0)
    # 2) the driver, asked for 60 s more from the deposit: every frame is the deposit, velocity 0.0
    d2 = {**d, "numerics": {**d["numerics"], "t_end_s": 60.0, "stop_at_rest": False, "output_every_s": 5.0}}
    out2, w2, _ = run(d2, h0=dep, active=False)
    assert len(w2.t) == 13 and w2.t[-1] == pytest.approx(60.0)
    assert all(np.array_equal(h, dep) for h in w2.h)
    assert all(np.all(u == 0.0) and np.all(v == 0.0) for u, v in zip(w2.u, w2.v))
    assert out2["time_to_rest_s"] == 0.0


# --------------------------------------------------------------------------- a small mass on a huge grid
def test_small_mass_on_a_2048_by_1024_grid_costs_what_the_mass_needs():
    dx = 1e-3
    num = {"scheme": "godunov", "dx_m": dx, "t_end_s": 0.4, "output_every_s": 0.4, "stop_at_rest": False}
    small = {"plane": {"angle_deg": 23.0, "x_min_m": -0.1, "x_max_m": 0.3, "y_min_m": -0.1, "y_max_m": 0.1},
             "release": {"shape": "cap", "preset": "small"}, "numerics": num}
    big = {**small, "plane": {"angle_deg": 23.0, "x_min_m": -0.5, "x_max_m": 1.548, "y_min_m": -0.512,
                              "y_max_m": 0.512}}
    assert scene_from_dict(big).nx == 2048 and scene_from_dict(big).ny == 1024
    a, wa, va = run(small)
    b, wb, vb = run(big)
    sound(wb, vb, dx)
    # the mass never reached the small domain's edges, so both runs are the same computation ...
    assert a["n_steps"] == b["n_steps"] and a["cell_updates"] == b["cell_updates"]
    i0 = int(round((-0.1 - -0.5) / dx))
    j0 = int(round((-0.1 - -0.512) / dx))
    hb = b["h"][j0:j0 + a["h"].shape[0], i0:i0 + a["h"].shape[1]]
    # (equal to the round-off of the cell-centre coordinates the cap is sampled at)
    assert np.allclose(hb, a["h"], rtol=1e-9, atol=1e-15)
    assert b["h"].sum() == pytest.approx(a["h"].sum(), rel=1e-12)
    # ... and it costs a few times the mass's footprint per step, not the 2 Mcell grid
    per_step = b["cell_updates"] / b["n_steps"]
    footprint = np.count_nonzero(b["h"] > 0)
    assert per_step < 3 * footprint
    assert b["cell_updates"] < 0.01 * b["n_steps"] * 2048 * 1024


# --------------------------------------------------------------------------- the Lagrangian scheme
def test_lagrangian_scheme_on_the_thick_steep_cap_and_the_gamma_range():
    for gamma, angle, height, t_end in ((1e-4, 23.0, 0.031, 20.0), (1.0, 23.0, 0.031, 20.0), (1e-3, 28.0, 0.05, 0.6)):
        d = {"plane": {"angle_deg": angle, "x_min_m": -0.12, "x_max_m": 0.9, "y_min_m": -0.21, "y_max_m": 0.21},
             "material": {"gamma": gamma},
             "release": {"shape": "cap", "preset": None, "height_m": height, "sphere_radius_m": 0.06},
             "numerics": {"scheme": "lagrange", "dx_m": 6e-3, "n_elements": 16, "t_end_s": t_end,
                          "output_every_s": 0.2}}
        scene = scene_from_dict(d)
        w = FrameList(np.float64)
        res = simulate(scene, writer=w)
        # the frames hold the mesh's volume (the cap integrated over each element); the elements
        # keep it exactly and the rasteriser to round-off, re-entrant ("dart") elements included
        v0 = float(w.h[0].sum()) * 36e-6
        assert v0 == pytest.approx(float(initial_thickness(scene).sum()) * 36e-6, rel=0.02)
        sound(w, v0, 6e-3, rel=1e-12)
        if t_end > 1:
            assert math.isfinite(res.figures["time_to_rest_s"]) and np.all(res.final_u == 0.0)
