"""The optional second order (numerics.order = 2, sim.muscl): convergence, the dam break,
conservation, symmetry, the static rule, the flow rule, and a scene through ``moire simulate``.

Small grids; one Numba thread (results do not depend on it, and the machine is shared).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from moire.cli import main
from moire.movie import InputError, deposit_figures
from sim import muscl
from sim.analytic import DamBreak
from sim.friction import Material, friction_params, h_start, h_stop, steady_velocity
from sim.run import FrameList, simulate, simulate_godunov
from sim.scene import initial_thickness, scene_from_dict


pytestmark = pytest.mark.usefixtures("one_thread")


def run(d, **kw):
    w = FrameList(np.float64)
    out = simulate_godunov(scene_from_dict(d), writer=w, **kw)
    return out, w


def wave(n, order, cfl=0.45, L=0.1, t=0.2):
    """A smooth periodic standing wave (h = 1 cm + 2 mm sin) released from rest on a horizontal,
    frictionless plane, at t = 0.2 s: before its halves steepen into shocks (~0.6 s)."""
    dx = L / n
    d = {"plane": {"angle_deg": 0.0, "x_min_m": 0.0, "x_max_m": L, "y_min_m": 0.0, "y_max_m": dx},
         "material": {"friction": "coulomb", "coulomb_deg": 0.0},
         "release": {"shape": "none"}, "layer": {"thickness": 0.01},
         "numerics": {"scheme": "godunov", "dx_m": dx, "t_end_s": t, "output_every_s": t, "cfl": cfl,
                      "stop_at_rest": False, "order": order, "boundary_x": "periodic", "boundary_y": "periodic"}}
    x = (np.arange(n) + 0.5) * dx
    h0 = (0.01 + 0.002 * np.sin(2 * np.pi * x / L))[None, :]
    out, _ = run(d, h0=h0)
    return out["h"][0]


@pytest.mark.parametrize("cfl", [0.45, 0.9])
def test_second_order_on_a_smooth_wave(cfl):
    errs, rates = {}, {}
    for order in (1, 2):
        ref = wave(512, order, cfl)  # each order against its own fine solution (cell averages)
        errs[order] = [np.abs(wave(n, order, cfl) - ref.reshape(n, -1).mean(axis=1)).mean() for n in (32, 64, 128)]
        rates[order] = [math.log2(a / b) for a, b in zip(errs[order], errs[order][1:])]
    assert all(0.7 <= r <= 1.3 for r in rates[1]), rates
    assert all(r >= 1.8 for r in rates[2]), rates
    assert errs[2][-1] < 0.05 * errs[1][-1], errs


def strip(dx, order, t_end=0.3, cfl=0.45):
    """The Mangeney dam break of moire.bench: one row, a 0.5 m, 2 cm box behind x = 0, 30 deg, Coulomb 21 deg."""
    return {"plane": {"angle_deg": 30.0, "x_min_m": -0.6, "x_max_m": 0.6, "y_min_m": -dx / 2, "y_max_m": dx / 2},
            "material": {"friction": "coulomb", "coulomb_deg": 21.0},
            "release": {"shape": "box", "length_m": 0.5, "thickness_m": 0.02},
            "numerics": {"scheme": "godunov", "dx_m": dx, "t_end_s": t_end, "output_every_s": 0.1,
                         "stop_at_rest": False, "order": order, "cfl": cfl}}


@pytest.mark.parametrize("cfl", [0.45, 0.9])
def test_mangeney_dam_break_beats_first_order_and_stays_positive(cfl):
    dam = DamBreak(0.02, math.radians(30.0), math.radians(21.0))
    err = {}
    for order in (1, 2):
        out, w = run(strip(2e-3, order, cfl=cfl))
        x = out["x"]
        win = x > -0.25  # the rear of the reservoir has not reached it at 0.3 s
        ha = dam.thickness(x, 0.3)
        err[order] = np.abs(out["h"][0] - ha)[win].sum() / ha[win].sum()
        for t, h, u in zip(w.t, w.h, w.u):
            assert np.all(np.isfinite(h)) and np.all(np.isfinite(u)) and np.all(h >= 0.0)
            # dry ahead of the front (numerical diffusion spreads a film a few cm at most): exactly 0.0
            ahead = x[0] > dam.front(t) + 0.06 if t > 0 else x[0] > 0.0
            assert np.all(h[0, ahead] == 0.0) and np.all(u[0, ahead] == 0.0)
        assert abs(w.h[-1].sum() - w.h[0].sum()) <= 1e-12 * w.h[0].sum()  # nothing reached the edges
    assert err[2] <= 0.003 and err[2] < 0.35 * err[1], err


def test_volume_conserved_with_periodic_boundaries():
    d = {"plane": {"angle_deg": 28.0, "x_min_m": -0.06, "x_max_m": 0.06, "y_min_m": -0.03, "y_max_m": 0.03},
         "release": {"shape": "box", "length_m": 0.03, "thickness_m": 0.01, "width_m": 0.03},
         "numerics": {"scheme": "godunov", "dx_m": 1.5e-3, "t_end_s": 1.0, "output_every_s": 0.25, "order": 2,
                      "boundary_x": "periodic", "boundary_y": "periodic", "stop_at_rest": False}}
    out, w = run(d)
    v0 = w.h[0].sum()
    assert np.any(out["u"] != 0.0) and np.all(out["h"] >= 0.0)
    for hh in w.h[1:]:
        assert abs(hh.sum() - v0) <= 1e-12 * v0


def test_centred_cap_on_incline_keeps_y_symmetry():
    d = {"plane": {"angle_deg": 25.0, "x_min_m": -0.06, "x_max_m": 0.24, "y_min_m": -0.09, "y_max_m": 0.09},
         "release": {"shape": "cap", "preset": "small"},
         "numerics": {"scheme": "godunov", "dx_m": 3e-3, "t_end_s": 0.6, "output_every_s": 0.3, "order": 2,
                      "stop_at_rest": False}}
    out, _ = run(d)
    h, u, v = out["h"], out["u"], out["v"]
    assert np.any(np.abs(v) > 1e-3 * np.abs(u).max()) and np.any(u > 0.0)
    for f in (h, u):
        assert np.abs(f - f[::-1, :]).max() <= 1e-12 * np.abs(f).max()
    assert np.abs(v + v[::-1, :]).max() <= 1e-12 * np.abs(u).max()


def test_mirror_symmetry_is_exact_in_films_at_cfl_0_9():
    """A small cap sliding off under Coulomb 19 deg at 30 deg leaves micrometre films at 1 s: there the
    predictor's y-momentum, summed term by term, broke the mirror symmetry by 1e-6 of h max (QA).
    With each face's flux summed first, the mirror cell computes the exact negation: 0.0."""
    d = {"plane": {"angle_deg": 30.0, "x_min_m": -0.06, "x_max_m": 0.24, "y_min_m": -0.09, "y_max_m": 0.09},
         "material": {"friction": "coulomb", "coulomb_deg": 19.0},
         "release": {"shape": "cap", "preset": "small"},
         "numerics": {"scheme": "godunov", "dx_m": 3e-3, "t_end_s": 1.0, "output_every_s": 0.5, "order": 2,
                      "cfl": 0.9, "stop_at_rest": False}}
    out, w = run(d)
    assert out["h"].max() < 1e-5  # films
    for h, u, v in zip(w.h, w.u, w.v):
        assert np.array_equal(h, h[::-1]) and np.array_equal(u, u[::-1]) and np.array_equal(v, -v[::-1])


def test_hysteresis_layer_stays_exactly_at_rest_and_pile_below_threshold_never_moves():
    th = math.radians(23.0)
    mat = Material()
    fp = friction_params(mat)
    hs, hst = float(h_stop(th, mat)), float(h_start(th, mat))
    for h in (hs, 0.5 * (hs + hst), 0.999 * hst):
        H0 = np.full((6, 6), h)
        H, U, V = H0.copy(), np.zeros_like(H0), np.zeros_like(H0)
        for _ in range(20000):  # 10 s at dt = 5e-4 s, whole periodic grid every step
            H, U, V, code, _ = muscl.step(H, U, V, 5e-4, 2e-3, th, 1.0, 1.0, fp, (True, True))
        assert code == 0 and np.array_equal(H, H0) and np.all(U == 0.0) and np.all(V == 0.0)
    # just above h_start the same layer flows
    H, U, V = np.full((4, 4), 1.05 * hst), np.zeros((4, 4)), np.zeros((4, 4))
    H, U, V, _, _ = muscl.step(H, U, V, 5e-4, 2e-3, th, 1.0, 1.0, fp, (True, True))
    assert np.all(U > 0.0)
    # a low pile on a horizontal plane: its pressure gradient is below mu_start everywhere
    d = {"plane": {"angle_deg": 0.0, "x_min_m": -0.1, "x_max_m": 0.1, "y_min_m": -0.1, "y_max_m": 0.1},
         "release": {"shape": "cap", "preset": None, "height_m": 0.005, "sphere_radius_m": 0.5},
         "numerics": {"scheme": "godunov", "dx_m": 4e-3, "t_end_s": 2.0, "output_every_s": 0.5, "order": 2,
                      "stop_at_rest": False}}
    out, w = run(d, active=False)
    h0 = initial_thickness(scene_from_dict(d))
    assert out["time_to_rest_s"] == 0.0 and len(w.t) == 5
    assert np.array_equal(out["h"], h0) and np.all(out["u"] == 0.0) and np.all(out["v"] == 0.0)
    # a steeper pile (0.2 of its radius) spreads, then stops for good
    d["release"]["height_m"] = 0.02
    d["release"]["sphere_radius_m"] = 0.05
    d["numerics"]["stop_at_rest"] = True
    out, _ = run(d)
    assert 0.0 < out["time_to_rest_s"] < 2.0 and not np.array_equal(out["h"], initial_thickness(scene_from_dict(d)))
    out2, _ = run({**d, "numerics": {**d["numerics"], "stop_at_rest": False, "t_end_s": 0.3}}, h0=out["h"],
                  active=False)
    assert np.array_equal(out2["h"], out["h"]) and np.all(out2["u"] == 0.0)


@pytest.mark.parametrize("angle, factor", [(25.0, 1.3), (23.0, 1.6)])
def test_layer_above_h_start_reaches_the_flow_rule(angle, factor):
    th = math.radians(angle)
    h = factor * float(h_start(th, Material()))
    d = {"plane": {"angle_deg": angle, "x_min_m": 0.0, "x_max_m": 0.02, "y_min_m": 0.0, "y_max_m": 0.02},
         "release": {"shape": "none"}, "layer": {"thickness": h},
         "numerics": {"scheme": "godunov", "dx_m": 5e-3, "t_end_s": 30.0, "output_every_s": 7.5, "order": 2,
                      "stop_at_rest": False, "boundary_x": "periodic", "boundary_y": "periodic"}}
    out, w = run(d)
    u_rule = float(steady_velocity(h, th, Material()))  # u = beta sqrt(g h) h / h_stop(theta), eq. 3.4
    assert np.all(out["h"] == h) and np.all(out["v"] == 0.0)
    assert np.allclose(out["u"], out["u"].flat[0], rtol=1e-12)
    assert out["u"].flat[0] == pytest.approx(u_rule, rel=0.01)
    assert w.u[-1].flat[0] == pytest.approx(w.u[-2].flat[0], rel=1e-3)


def test_order_2_scene_through_moire_simulate(tmp_path, capsys):
    scene = tmp_path / "cap.toml"
    scene.write_text("""
[plane]
angle_deg = 23.0
x_min_m = -0.069
x_max_m = 0.255
y_min_m = -0.09
y_max_m = 0.09
[release]
shape = "cap"
preset = "small"
[numerics]
scheme = "godunov"
order = 2
dx_m = 3e-3
t_end_s = 10.0
output_every_s = 1.0
""")
    out = tmp_path / "cap.h5"
    assert main(["simulate", str(scene), "-o", str(out)]) == 0
    fig = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out.exists()
    res1 = simulate(scene_from_dict({**_toml(scene), "numerics": {**_toml(scene)["numerics"], "order": 1}}))
    res2 = simulate(scene_from_dict(_toml(scene)))
    # at rest for good (cells held by friction are first order, without slopes: with their
    # thickness reconstructed four cells of this deposit kept a velocity of 2e-4 m/s for ever)
    assert res2.scheme == "godunov" and math.isfinite(fig["time_to_rest_s"]) and fig["time_to_rest_s"] < 6.0
    for key in ("deposit_length_m", "deposit_width_m", "max_thickness_m", "volume_m3"):
        assert fig[key] == pytest.approx(res2.figures[key], rel=1e-6)
        assert fig[key] == pytest.approx(res1.figures[key], rel=0.1), key  # the same deposit, within 10 %
    assert fig["volume_m3"] == pytest.approx(deposit_figures(res2.movie.thickness[0], res2.x, res2.y)["volume_m3"],
                                             rel=1e-6)
    assert res2.final_h.min() >= 0.0 and np.all(res2.final_u == 0.0) and np.all(res2.final_v == 0.0)
    # the deposit stays exactly as it stopped: 0.5 s more on the whole grid
    d = _toml(scene)
    d["numerics"].update(stop_at_rest=False, t_end_s=0.5)
    again, _ = run(d, h0=res2.final_h, active=False)
    assert np.array_equal(again["h"], res2.final_h) and np.all(again["u"] == 0.0)
    # the second order is not the first: its deposit differs
    assert not np.array_equal(res1.final_h, res2.final_h)
    # order 3 is refused with a one-line reason
    with pytest.raises(InputError, match="order"):
        scene_from_dict({**_toml(scene), "numerics": {**_toml(scene)["numerics"], "order": 3}})


def _toml(path):
    import tomllib

    return tomllib.loads(path.read_text())


def test_active_box_gives_the_same_result_as_the_whole_grid():
    d = {"plane": {"angle_deg": 24.0, "x_min_m": -0.06, "x_max_m": 0.18, "y_min_m": -0.06, "y_max_m": 0.06},
         "release": {"shape": "cap", "preset": "small"}, "layer": {"thickness": 1e-3},
         "numerics": {"scheme": "godunov", "dx_m": 3e-3, "t_end_s": 0.8, "output_every_s": 0.4, "order": 2,
                      "stop_at_rest": False, "dt_s": 1e-3}}  # fixed dt: the adaptive one sees only the box
    a, _ = run(d)
    b, _ = run(d, active=False)
    assert np.array_equal(a["h"], b["h"]) and np.array_equal(a["u"], b["u"]) and np.array_equal(a["v"], b["v"])
    assert a["cell_updates"] < b["cell_updates"]


def test_rough_fields_stay_positive_and_conservative():
    """Thick cells next to films and dry cells, fast in every direction, at CFL 0.9: h >= 0 and
    volume to round-off (the slopes vanish next to films; the a posteriori first-order
    fallback is the guard behind it, not triggered by these fields)."""
    rng = np.random.default_rng(3)
    fp = friction_params(Material())
    k = 9.81 * math.cos(math.radians(30.0))
    for _ in range(20):
        h = np.where(rng.random((16, 16)) < 0.3, 0.0, rng.uniform(0.0, 0.01, (16, 16)) ** 2 / 0.01)
        h[rng.random(h.shape) < 0.2] = 2e-6
        hu = h * rng.normal(0.0, 1.0, h.shape)
        hv = h * rng.normal(0.0, 1.0, h.shape)
        u, v = hu / np.where(h > 0, h, 1), hv / np.where(h > 0, h, 1)
        smax = np.max((np.abs(u) + np.sqrt(k * h)) + (np.abs(v) + np.sqrt(k * h)))
        H, U, V, code, nfo = muscl.step(h, hu, hv, 0.9 * 2e-3 / smax, 2e-3, math.radians(30.0), 1.0, 1.0, fp,
                                        (True, True))
        assert code == 0 and np.all(H >= 0.0) and np.all(np.isfinite(U)) and np.all(np.isfinite(V))
        assert abs(H.sum() - h.sum()) <= 1e-12 * h.sum()
        assert np.all(U[H <= 1e-9] == 0.0) and np.all(V[H <= 1e-9] == 0.0)
        assert np.any(H != h)


def _film(n=40, rear=3, rows=4):
    """A y-uniform film of 0.5-0.7 um creeping at a few mm/s towards the open east edge (the last
    state before a false blow-up that QA found: a full-width box, Coulomb 19 deg at 28 deg)."""
    c = np.arange(n)
    h = (6.8e-7 - 2.1e-7 * (c - rear) / (n - rear)) * np.clip((c - rear) / 5.0, 0.0, 1.0) ** 2
    h[-2:] *= (0.9, 0.47)
    u = 7.7e-3 * (h / 6.7e-7) ** 3
    h = np.repeat(h[None], rows, 0)
    return h, h * np.repeat(u[None], rows, 0), np.zeros_like(h)


def test_first_order_fallback_judges_a_cell_by_the_flags_it_was_computed_with():
    """A 0.1 s step (its start-of-step Courant number 0.43, as the first-order CFL rule allows): the
    predictor's half step of gravity makes the second-order fluxes cross several cells and the
    fallback must make every wet cell first order. Judged by the flags its neighbours' checks had
    just set, an edge cell (its own east and south neighbour) looked first order while its value
    was still second order's: a false blow-up (status 2). The fallback's result is first order's."""
    from sim import godunov as gd

    fp = friction_params(Material(friction="coulomb", coulomb_deg=19.0))
    h, hu, hv = _film()
    k = 9.81 * math.cos(math.radians(28.0))
    u = hu / np.where(h > 0, h, 1.0)
    assert 0.1 * np.max(u + 2 * np.sqrt(k * h)) / 3e-3 < 0.45
    H, U, V, code, nfo = muscl.step(h, hu, hv, 0.1, 3e-3, math.radians(28.0), 1.0, 1.0, fp)
    assert code == 0 and np.all(H >= 0.0)
    assert nfo >= np.count_nonzero(h)
    H1, U1, V1 = gd.step_numba(h, hu, hv, 0.1, 3e-3, math.radians(28.0), 1.0, 1.0, fp)[:3]
    assert np.abs(H - H1).max() <= 1e-14 * h.max() and np.abs(U - U1).max() <= 1e-14 * np.abs(U1).max()


@pytest.mark.parametrize("smax", [0.0, 1e-4, 0.013, 0.3, 3.0])
def test_second_order_time_step_counts_the_speed_gravity_adds_by_mid_step(smax):
    gsin, cfl, dx = 9.81 * math.sin(math.radians(28.0)), 0.45, 3e-3
    dt = muscl._cfl_step(smax, gsin, cfl, dx, 0.1)
    if smax == 0.0:
        assert dt == 0.1  # nothing wet in the box
        return
    assert (smax + 0.5 * gsin * dt) * dt == pytest.approx(cfl * dx, rel=1e-12)
    # fast flows: first order's cfl dx / smax within 1 %; a nearly still film: far below it
    assert dt <= cfl * dx / smax
    if smax >= 3.0:
        assert dt > 0.99 * cfl * dx / smax
    assert muscl._cfl_step(smax, 0.0, cfl, dx, 0.1) == pytest.approx(cfl * dx / smax, rel=1e-14)


def test_full_width_box_sliding_out_through_the_downslope_corner():
    """QA's case, smaller: a full-width box, Coulomb 19 deg at 28 deg, open boundaries, order 2, default
    CFL 0.45. Its thin film reached the downslope edges and the run stopped at 2.4 s with a
    "negative thickness" at the corner (both defects above). It now runs to the end: h >= 0,
    and the volume only ever falls (mass leaves through the open edges, never enters)."""
    W = 0.09
    d = {"plane": {"angle_deg": 28.0, "x_min_m": -0.06, "x_max_m": 0.24, "y_min_m": -W / 2, "y_max_m": W / 2},
         "material": {"friction": "coulomb", "coulomb_deg": 19.0},
         "release": {"shape": "box", "length_m": 0.03, "thickness_m": 0.012, "width_m": W},
         "numerics": {"scheme": "godunov", "order": 2, "dx_m": 3e-3, "t_end_s": 3.0, "output_every_s": 0.1}}
    out, w = run(d)
    assert out["t_s"] == pytest.approx(3.0)
    vols = [hh.sum() for hh in w.h]
    assert all(np.all(hh >= 0.0) and np.all(np.isfinite(hh)) for hh in w.h)
    assert all(b <= a * (1 + 1e-12) for a, b in zip(vols, vols[1:]))
    assert vols[-1] < 1e-3 * vols[0]  # the box has slid out (Coulomb 19 deg cannot hold it at 28 deg)
