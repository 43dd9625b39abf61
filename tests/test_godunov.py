"""The HLL/Godunov scheme: analytic dam break, flow rule, hysteresis, rest, symmetry, conservation."""

import math

import numpy as np
import pytest

from sim import godunov as gd
from sim.analytic import mangeney_dam_break
from sim.friction import G, Material, friction_params, h_start, h_stop, steady_velocity
from sim.run import FrameList, SimulationBlowUp, simulate_godunov
from sim.scene import initial_thickness, scene_from_dict


def run(d, **kw):
    w = FrameList(np.float64)
    out = simulate_godunov(scene_from_dict(d), writer=w, **kw)
    return out, w


def strip(dx, angle=30.0, length=0.5, h0=0.02, t_end=0.3, **num):
    """A 1-D strip (one row, periodic across) with a box behind a gate at x = 0."""
    return {"plane": {"angle_deg": angle, "x_min_m": -0.6, "x_max_m": 0.6, "y_min_m": -dx / 2, "y_max_m": dx / 2},
            "material": {"friction": "coulomb", "coulomb_deg": 21.0},
            "release": {"shape": "box", "length_m": length, "thickness_m": h0},
            "numerics": {"scheme": "godunov", "dx_m": dx, "t_end_s": t_end, "output_every_s": t_end,
                         "stop_at_rest": False, "boundary_y": "periodic", **num}}


def test_mangeney_dam_break_and_convergence():
    errs = {}
    for dx in (2e-3, 1e-3):
        out, _ = run(strip(dx))
        x, h = out["x"], out["h"][0]
        assert out["t_s"] == pytest.approx(0.3)
        ha = mangeney_dam_break(x, 0.3, 0.02, math.radians(30.0), math.radians(21.0))
        w = x > -0.25  # the rear of the 0.5 m reservoir has not reached this window at t = 0.3 s
        errs[dx] = np.abs(h - ha)[w].sum() / ha[w].sum()
    assert errs[1e-3] <= 0.02
    rate = math.log2(errs[2e-3] / errs[1e-3])
    assert 0.6 <= rate <= 1.3, (errs, rate)


def test_numba_kernel_matches_numpy_version():
    rng = np.random.default_rng(0)
    h = np.maximum(rng.uniform(-0.002, 0.01, (24, 31)), 0.0)
    hu = np.where(rng.random(h.shape) < 0.5, 0.0, rng.normal(0, 2e-3, h.shape)) * (h > 0)
    hv = np.where(rng.random(h.shape) < 0.5, 0.0, rng.normal(0, 2e-3, h.shape)) * (h > 0)
    for gamma, per, alpha in [(1e-3, (False, False), 1.0), (1.0, (True, True), 4 / 3), (1e-3, (True, False), 1.0)]:
        fp = friction_params(Material(gamma=gamma))
        a = gd.step_numba(h, hu, hv, 2e-4, 2e-3, math.radians(23), alpha, 1.29, fp, per)
        b = gd.step_numpy(h, hu, hv, 2e-4, 2e-3, math.radians(23), alpha, 1.29, fp, per)
        for x, y in zip(a[:3], b):
            assert np.allclose(x, y, rtol=0, atol=1e-15)
            assert np.array_equal(x == 0.0, y == 0.0)


@pytest.mark.parametrize("shape, per, box", [((258, 256), (True, True), None), ((1100, 60), (False, True), None),
                                             ((270, 260), (False, False), (3, 265, 2, 256))])
def test_in_place_step_by_blocks_matches_numpy_version(shape, per, box):
    """update() in place (as advance steps), its rows cut into blocks whose edge rows are deferred.

    Most cells at rest, some dry, the layer such that the static rule keeps some and starts
    others: the stay flags of the rows next to a block's edges need its neighbours' rows as they
    were at the start of the step (deferring one row instead of two at each block edge changed
    the in-place result in each of these cases). In place must equal out of place bit for bit, and
    the NumPy version to round-off. The grids have at least gd.PARALLEL_MIN_CELLS cells: smaller
    ones are stepped as one block.
    """
    fp = friction_params(Material())
    th, dt, dx = math.radians(23.0), 1e-3, 2e-3
    k = G * math.cos(th)
    j0, j1, i0, i1 = box if box is not None else (0, shape[0], 0, shape[1])
    sides = set()
    assert (j1 - j0) * (i1 - i0) >= gd.PARALLEL_MIN_CELLS
    for seed in range(4):
        rng = np.random.default_rng(seed)
        # a rough layer near h_stop(23 deg) = 2.7 mm with dry holes; 30 % of the cells moving
        h = np.where(rng.random(shape) < 0.1, 0.0, 3.2e-3 * (1.0 + 0.1 * rng.standard_normal(shape)))
        moving = rng.random(shape) < 0.3
        hu = np.where(moving, rng.normal(0.05, 0.05, shape), 0.0) * h
        hv = np.where(moving, rng.normal(0.0, 0.05, shape), 0.0) * h
        out = [a.copy() for a in (h, hu, hv)]
        info = np.zeros((j1 - j0, 5))
        gd.update(h, hu, hv, *out, np.sqrt(k * h), j0, j1, i0, i1, per[0], per[1], dt, dx, 1.0, k,
                  G * math.sin(th), G * math.cos(th), fp, info, 0.0)
        ip = [a.copy() for a in (h, hu, hv)]
        info2 = np.zeros((j1 - j0, 5))
        gd.update(*ip, *ip, np.sqrt(k * h), j0, j1, i0, i1, per[0], per[1], dt, dx, 1.0, k,
                  G * math.sin(th), G * math.cos(th), fp, info2, 0.0)
        for a, b in zip(out, ip):
            assert np.array_equal(a, b), seed
        assert np.array_equal(info, info2)
        stay = np.zeros(shape, dtype=np.uint8)
        gd.static_pass(h, hu, hv, stay, 0, shape[0], 0, shape[1], per[0], per[1], dt, dx, 1.0, k,
                       G * math.sin(th), G * math.cos(th), fp, 0.0)
        sides |= set(stay[(h > gd.H_DRY) & (hu == 0.0) & (hv == 0.0)].tolist())
        ref = gd.step_numpy(h, hu, hv, dt, dx, th, 1.0, 1.0, fp, per)
        for a, r in zip(out, ref):
            if box is None:
                assert np.allclose(a, r, rtol=0, atol=1e-15)
                assert np.array_equal(a == 0.0, r == 0.0)
            else:  # inside the box (its edge cells see the cells outside as the NumPy version does)
                assert np.allclose(a[j0:j1, i0:i1], r[j0:j1, i0:i1], rtol=0, atol=1e-15)
    assert sides == {0, 1}  # wet cells at rest that stay and that start


def layer(h, angle, t_end, dx=2e-3, n=8, **num):
    return {"plane": {"angle_deg": angle, "x_min_m": 0.0, "x_max_m": n * dx, "y_min_m": 0.0, "y_max_m": n * dx},
            "release": {"shape": "none"}, "layer": {"thickness": h},
            "numerics": {"scheme": "godunov", "dx_m": dx, "t_end_s": t_end, "output_every_s": t_end / 4,
                         "stop_at_rest": False, "boundary_x": "periodic", "boundary_y": "periodic", **num}}


@pytest.mark.parametrize("angle, factor", [(25.0, 1.3), (23.0, 1.6)])
def test_steady_uniform_flow_reaches_flow_rule(angle, factor):
    th = math.radians(angle)
    h = factor * float(h_start(th, Material()))
    out, w = run(layer(h, angle, 30.0, dx=5e-3, n=4))
    u_rule = float(steady_velocity(h, th, Material()))
    u = out["u"]
    assert np.all(out["h"] == h)  # uniform layer: no gradient, no change of thickness
    assert np.allclose(u, u.flat[0], rtol=1e-12) and np.all(out["v"] == 0)
    assert u.flat[0] == pytest.approx(u_rule, rel=0.01)
    # converged: the last two frames agree closely
    assert w.u[-1].flat[0] == pytest.approx(w.u[-2].flat[0], rel=1e-3)


def test_hysteresis_layer_between_h_stop_and_h_start_stays_exactly_at_rest():
    th = math.radians(23.0)
    mat = Material()
    hs, hst = float(h_stop(th, mat)), float(h_start(th, mat))
    fp = friction_params(mat)
    for h in (hs, 0.5 * (hs + hst), 0.999 * hst):
        H = np.full((6, 6), h)
        U = np.zeros_like(H)
        V = np.zeros_like(H)
        dt = 5e-4
        for _ in range(20000):  # 10 s, whole grid every step (no active box)
            H, U, V, info = gd.step_numba(H, U, V, dt, 2e-3, th, 1.0, 1.0, fp, (True, True))
        assert np.all(H == h) and np.all(U == 0.0) and np.all(V == 0.0)
    # the paper's 2.71 mm layer through the driver, and a layer above h_start flows
    out, w = run(layer("hstop", 23.0, 10.0))
    assert all(np.all(f == 0.0) for f in w.u) and np.all(out["h"] == hs)
    out, w = run(layer(1.05 * hst, 23.0, 1.0))
    assert np.all(out["u"] > 0.0)


def test_pile_on_horizontal_plane_below_threshold_does_not_move():
    d = {"plane": {"angle_deg": 0.0, "x_min_m": -0.1, "x_max_m": 0.1, "y_min_m": -0.1, "y_max_m": 0.1},
         "release": {"shape": "cap", "preset": None, "height_m": 0.005, "sphere_radius_m": 0.5},
         "numerics": {"scheme": "godunov", "dx_m": 2e-3, "t_end_s": 2.0, "output_every_s": 0.5,
                      "stop_at_rest": False}}
    out, w = run(d)
    h0 = initial_thickness(scene_from_dict(d))
    assert out["time_to_rest_s"] == 0.0
    assert np.array_equal(out["h"], h0) and np.all(out["u"] == 0.0) and np.all(out["v"] == 0.0)
    assert len(w.t) == 5


def test_steep_pile_on_horizontal_plane_spreads_and_stops_symmetric():
    d = {"plane": {"angle_deg": 0.0, "x_min_m": -0.12, "x_max_m": 0.12, "y_min_m": -0.12, "y_max_m": 0.12},
         "release": {"shape": "cap", "preset": "small"},
         "numerics": {"scheme": "godunov", "dx_m": 3e-3, "t_end_s": 3.0, "output_every_s": 0.5}}
    out, _ = run(d)
    h = out["h"]
    assert math.isfinite(out["time_to_rest_s"]) and out["time_to_rest_s"] < 3.0
    assert np.all(out["u"] == 0.0)
    # x -> -x and y -> -y and x <-> y symmetry of a centred cap on a horizontal plane
    tol = 1e-12 * h.max()
    assert np.abs(h - h[::-1, :]).max() <= tol
    assert np.abs(h - h[:, ::-1]).max() <= tol
    assert np.abs(h - h.T).max() <= tol
    assert h.sum() * 9e-6 == pytest.approx(initial_thickness(scene_from_dict(d)).sum() * 9e-6, rel=1e-12)


def test_centred_cap_on_incline_keeps_y_symmetry():
    d = {"plane": {"angle_deg": 25.0, "x_min_m": -0.06, "x_max_m": 0.24, "y_min_m": -0.09, "y_max_m": 0.09},
         "release": {"shape": "cap", "preset": "small"},
         "numerics": {"scheme": "godunov", "dx_m": 3e-3, "t_end_s": 0.6, "output_every_s": 0.3,
                      "stop_at_rest": False}}
    out, w = run(d)
    h, u, v = out["h"], out["u"], out["v"]
    assert np.any(v != 0.0) and np.any(u > 0.0)
    for f in (h, u):
        assert np.abs(f - f[::-1, :]).max() <= 1e-12 * np.abs(f).max()
    assert np.abs(v + v[::-1, :]).max() <= 1e-12 * np.abs(u).max()


def test_volume_conserved_with_periodic_boundaries():
    d = {"plane": {"angle_deg": 28.0, "x_min_m": -0.06, "x_max_m": 0.06, "y_min_m": -0.03, "y_max_m": 0.03},
         "release": {"shape": "box", "length_m": 0.03, "thickness_m": 0.01, "width_m": 0.03},
         "numerics": {"scheme": "godunov", "dx_m": 1.5e-3, "t_end_s": 1.0, "output_every_s": 0.25,
                      "boundary_x": "periodic", "boundary_y": "periodic", "stop_at_rest": False}}
    out, w = run(d)
    v0 = w.h[0].sum()
    assert np.any(out["u"] != 0)  # it flowed (and crossed the periodic boundary)
    for hh in w.h[1:]:
        assert abs(hh.sum() - v0) <= 1e-12 * v0


def test_open_boundaries_let_mass_out_but_never_in():
    # a uniform layer moving at (u, v) > 0 on an open grid: through the west and north edges the
    # flow points into the domain, and nothing may come in; through the east and south edges it
    # leaves with its own flux h u (h v). A plain copy of the edge cell as ghost supplied h u
    # through the west edge, and a box release touching the upslope edge gained 3.5x its volume
    ny, nx, dx, dt = 20, 30, 2e-3, 2e-4
    h0, u, v = 5e-3, 0.3, 0.1
    h = np.full((ny, nx), h0)
    fp = friction_params(Material())
    for step in (gd.step_numba, gd.step_numpy):
        hn = step(h, u * h, v * h, dt, dx, math.radians(23), 1.0, 1.0, fp, (False, False))[0]
        lost = dt * dx * (ny * h0 * u + nx * h0 * v)  # m^3 through the east and south edges
        assert hn.sum() * dx * dx == pytest.approx(h.sum() * dx * dx - lost, rel=1e-12)
        # the west column (away from the corners) only loses through its east face
        assert np.allclose(hn[1:-1, 0], h0 * (1.0 - dt / dx * u), rtol=1e-12, atol=0)
    for order in (1, 2):
        d = {"plane": {"angle_deg": 23.0, "x_min_m": -0.1, "x_max_m": 0.3, "y_min_m": -0.1, "y_max_m": 0.1},
             "release": {"shape": "box", "length_m": 0.1, "thickness_m": 0.01, "width_m": 0.1},
             "numerics": {"scheme": "godunov", "order": order, "dx_m": 4e-3, "t_end_s": 2.0,
                          "output_every_s": 0.25, "stop_at_rest": False}}
        out, w = run(d)
        v0 = w.h[0].sum()
        assert max(hh.sum() for hh in w.h) <= v0 * (1 + 1e-12), order
        assert w.h[-1][:, 0].max() < 0.5 * w.h[0][:, 0].max()  # the rear thins as the mass moves off


def test_deposit_stays_exactly_as_it_stopped():
    """The HLL trap: a deposit at rest must not diffuse or leak (DESIGN.md, Known traps)."""
    d = {"plane": {"angle_deg": 23.0, "x_min_m": -0.069, "x_max_m": 0.255, "y_min_m": -0.09, "y_max_m": 0.09},
         "release": {"shape": "cap", "preset": "small"},
         "numerics": {"scheme": "godunov", "dx_m": 3e-3, "t_end_s": 10.0, "output_every_s": 1.0}}
    out, _ = run(d)
    assert math.isfinite(out["time_to_rest_s"])
    d2 = {**d, "numerics": {**d["numerics"], "stop_at_rest": False, "t_end_s": 0.5}}
    # whole grid every step, from the deposit: nothing moves, exactly
    out2, w2 = run(d2, h0=out["h"], active=False)
    assert np.array_equal(out2["h"], out["h"]) and np.all(out2["u"] == 0.0)


def test_active_box_gives_the_same_result_as_the_whole_grid():
    d = {"plane": {"angle_deg": 24.0, "x_min_m": -0.06, "x_max_m": 0.18, "y_min_m": -0.06, "y_max_m": 0.06},
         "release": {"shape": "cap", "preset": "small"}, "layer": {"thickness": 1e-3},
         "numerics": {"scheme": "godunov", "dx_m": 3e-3, "t_end_s": 0.8, "output_every_s": 0.4,
                      "stop_at_rest": False, "dt_s": 1e-3}}  # fixed dt: the adaptive one sees only the box
    a, _ = run(d)
    b, _ = run(d, active=False)
    assert np.array_equal(a["h"], b["h"]) and np.array_equal(a["u"], b["u"]) and np.array_equal(a["v"], b["v"])
    assert a["cell_updates"] < b["cell_updates"]


@pytest.mark.parametrize("friction", ["coulomb", "pouliquen"])
def test_friction_stops_but_never_reverses(friction):
    mat = Material(friction=friction, coulomb_deg=20.0)
    fp = friction_params(mat)
    n = 4
    h = np.full((n, n), 5e-3)
    u0 = 0.5
    H, U, V = h.copy(), np.full((n, n), u0 * 5e-3), np.zeros((n, n))
    dt = 1e-3
    speeds = []
    for _ in range(1000):
        H, U, V, _ = gd.step_numba(H, U, V, dt, 5e-3, 0.0, 1.0, 1.0, fp, (True, True))
        speeds.append(U[0, 0] / H[0, 0])
    speeds = np.array(speeds)
    assert np.all(speeds >= 0.0) and np.all(np.diff(speeds) <= 0.0)
    stop = int(np.argmax(speeds == 0.0))
    assert speeds[stop] == 0.0 and np.all(speeds[stop:] == 0.0)
    if friction == "coulomb":  # constant deceleration g tan(20 deg): stops within one step of u0 / a
        t_stop = u0 / (G * math.tan(math.radians(20.0)))
        assert abs((stop + 1) * dt - t_stop) <= dt


def test_blow_up_is_reported_with_time_and_place():
    d = strip(2e-3, t_end=0.1)
    s = scene_from_dict(d)
    h0 = initial_thickness(s)
    h0[0, 100] = np.nan
    with pytest.raises(SimulationBlowUp) as e:
        simulate_godunov(s, writer=FrameList(np.float64), h0=h0)
    msg = str(e.value)
    assert e.value.one_line and "t = " in msg and "x = " in msg and "\n" not in msg


def test_fixed_dt_breaking_cfl_during_the_run_is_reported():
    # accepted at the start (fluid at rest) but the accelerating flow breaks it later
    c0 = math.sqrt(G * math.cos(math.radians(30.0)) * 0.02)
    dt = 0.95 * 2e-3 / (2 * c0)
    with pytest.raises(SimulationBlowUp, match="CFL"):
        run(strip(2e-3, t_end=0.3, dt_s=dt))


def test_alpha_four_thirds_on_a_dry_front_stays_with_the_mass():
    """alpha > 1 is singular at a dry front; the film regularisation keeps the run sound.

    A film (< 0.15 mm, under the deposit contour) still runs some 12 cm ahead of the small
    cap's deposit with alpha = 4/3, hence the long domain.
    """
    base = {"plane": {"angle_deg": 23.0, "x_min_m": -0.069, "x_max_m": 0.6, "y_min_m": -0.09, "y_max_m": 0.09},
            "release": {"shape": "cap", "preset": "small"},
            "numerics": {"scheme": "godunov", "dx_m": 3e-3, "t_end_s": 10.0, "output_every_s": 1.0}}
    a, _ = run(base)
    b, wb = run({**base, "model": {"alpha": 4 / 3}})
    v0 = wb.h[0].sum()
    assert abs(b["h"].sum() - v0) <= 1e-12 * v0  # no film runs out of the domain
    assert math.isfinite(b["time_to_rest_s"]) and b["n_steps"] < 3 * a["n_steps"]
    from moire.movie import deposit_figures
    fa = deposit_figures(a["h"], a["x"], a["y"])
    fb = deposit_figures(b["h"], b["x"], b["y"])
    assert fb["deposit_length_m"] == pytest.approx(fa["deposit_length_m"], rel=0.05)
    assert fb["max_thickness_m"] == pytest.approx(fa["max_thickness_m"], rel=0.05)


def test_the_dam_break_solution_refuses_angles_where_it_does_not_hold():
    # QA: at 20 deg with 25 deg friction (m < 0) the similarity solution slid the reservoir 7 cm
    # upslope while the schemes (rightly) held it; it holds for theta >= delta only
    from sim.analytic import DamBreak

    with pytest.raises(ValueError, match="theta >= delta"):
        DamBreak(0.02, math.radians(20.0), math.radians(25.0))
    with pytest.raises(ValueError, match="h0 > 0"):
        DamBreak(0.0, math.radians(30.0), math.radians(21.0))
    dam = DamBreak(0.02, math.radians(25.0), math.radians(25.0))  # m = 0: the frictionless-like fan
    assert dam.acceleration == pytest.approx(0.0, abs=1e-12)
    assert dam.rear(0.3) == pytest.approx(-dam.c0 * 0.3) and dam.front(0.3) == pytest.approx(2 * dam.c0 * 0.3)
