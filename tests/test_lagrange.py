"""The Lagrangian element scheme (sim/lagrange.py): conservation, static rule, inversion,
the dam-break of Mangeney et al. (2000), the paper's medium cap, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from moire.movie import InputError
from sim import lagrange as lg
from sim.analytic import DamBreak
from sim.friction import Material, friction_params
from sim.godunov import H_DRY
from sim.scene import scene_from_dict

G = 9.81


def _box_mesh(x0, x1, y0, y1, nx, ny, h0, symmetric=(False, False, False, False)):
    xn, yn = lg.mesh_rectangle(x0, x1, y0, y1, nx, ny)
    return lg.LagrangeMesh(xn, yn, h0 * lg.element_areas(xn, yn), symmetric)


def _coarse_cap(**numerics):
    num = {"scheme": "lagrange", "n_elements": 16, "dx_m": 3e-3, "output_every_s": 0.25}
    num.update(numerics)
    return scene_from_dict({"plane": {"x_min_m": -0.12, "x_max_m": 0.6, "y_min_m": -0.15, "y_max_m": 0.15},
                            "numerics": num})


# --------------------------------------------------------------------------- mass
def test_rasterisation_keeps_volume_to_round_off_on_a_distorted_mesh():
    rng = np.random.default_rng(3)
    xn, yn = lg.mesh_disc(0.01, -0.004, 0.05, 12)
    h_at = lambda X, Y: np.maximum(0.02 - 5.0 * (X * X + Y * Y), 0.0) + 1e-4
    vol = lg.element_volumes(xn, yn, h_at)
    # a random (but not inverting) shear of the nodes, then a stretch
    xd = 2.3 * xn + 0.3 * yn + rng.uniform(-2e-4, 2e-4, xn.shape)
    yd = 1.1 * yn + rng.uniform(-2e-4, 2e-4, yn.shape)
    assert np.all(lg.element_areas(xd, yd) > 0)
    x = np.arange(-0.2, 0.2, 1e-3) + 5e-4
    y = np.arange(-0.1, 0.1, 1e-3) + 5e-4
    u = np.ones_like(xd) * 0.3
    h, uu, vv = lg.rasterise(xd, yd, u, 0 * u, vol, x, y)
    assert abs(h.sum() * 1e-6 - vol.sum()) <= 1e-13 * vol.sum()
    assert h.min() >= 0.0
    assert np.allclose(uu[h > H_DRY], 0.3, rtol=0, atol=1e-14)  # a uniform velocity stays uniform
    assert np.all(uu[h <= H_DRY] == 0.0)  # and none in slivers thinner than dry
    # a grid that holds part of the mesh gets what the whole grid had there (elements wholly off
    # it are skipped, those across its edges kept), and only the volume inside it
    for cols, rows in ((slice(150, 260), slice(0, 200)), (slice(0, 400), slice(100, 130)), (slice(200, 202), slice(99, 101))):
        hp, up, _ = lg.rasterise(xd, yd, u, 0 * u, vol, x[cols], y[rows])
        assert np.allclose(hp, h[rows, cols], rtol=1e-12, atol=1e-18)
        assert np.allclose(up, uu[rows, cols], rtol=0, atol=1e-14)


def test_rasterisation_of_dart_elements_keeps_volume_to_round_off():
    # a regular mesh with one interior node pushed past the diagonal of the element ahead of
    # it: that element is a dart (one re-entrant corner; its bilinear map folds over, which
    # made the rasteriser drop part of the fold and gain 0.5 % of the element's volume)
    xn, yn = lg.mesh_rectangle(0.0, 0.04, 0.0, 0.04, 4, 4)
    xn[2, 2] = yn[2, 2] = 0.028
    a = lg.element_areas(xn, yn)
    assert np.all(a > 0)
    c = lambda j0, i0, j1, i1, j2, i2: lg._corner_test(xn[j0, i0], yn[j0, i0], xn[j1, i1], yn[j1, i1],
                                                      xn[j2, i2], yn[j2, i2])
    assert c(2, 2, 2, 3, 3, 2) < 0  # corner (2, 2) of element (2, 2) is re-entrant
    vol = a * (1e-3 + 2e-2 * np.arange(16).reshape(4, 4) / 16)  # uneven thicknesses
    x = np.arange(-0.01, 0.05, 1e-3) + 5e-4
    u = np.full_like(xn, 0.3)
    for dx in (1e-3, 5e-3):
        x = np.arange(-0.01, 0.05, dx) + 0.5 * dx
        for sym in ((False,) * 4, (True,) * 4):
            h, uu, _ = lg.rasterise(xn, yn, u, 0 * u, vol, x, x, symmetric=sym)
            assert abs(h.sum() * dx * dx - vol.sum()) <= 1e-13 * vol.sum()
            assert h.min() >= 0.0
            assert np.allclose(uu[h > H_DRY], 0.3, rtol=0, atol=1e-14)
            assert np.all(uu[h <= H_DRY] == 0.0)
    # the dart alone: its constant thickness over its own (straight-edged) footprint
    one = np.zeros_like(vol)
    one[2, 2] = vol[2, 2]
    x = np.arange(-0.01, 0.05, 1e-3) + 5e-4
    h, _, _ = lg.rasterise(xn, yn, u, 0 * u, one, x, x)
    assert abs(h.sum() * 1e-6 - one.sum()) <= 1e-13 * one.sum()
    assert h.max() <= vol[2, 2] / a[2, 2] * (1 + 1e-12)


def test_rasterisation_of_an_aligned_element_is_exact():
    # one element covering 2 x 3 cells exactly, uniform reconstruction (all sides symmetric)
    xn, yn = lg.mesh_rectangle(0.0, 0.002, 0.0, 0.003, 1, 1)
    vol = np.array([[6e-6 * 2e-3]])  # 2 mm thick
    x = np.arange(-2, 4) * 1e-3 + 5e-4
    y = np.arange(-2, 5) * 1e-3 + 5e-4
    h, _, _ = lg.rasterise(xn, yn, 0 * xn, 0 * xn, vol, x, y, symmetric=(True, True, True, True))
    inside = (x[None, :] > 0) & (x[None, :] < 0.002) & (y[:, None] > 0) & (y[:, None] < 0.003)
    assert np.allclose(h[inside], 2e-3, rtol=1e-12)
    assert np.all(np.abs(h[~inside]) < 1e-15)


def test_mass_conserved_exactly_through_a_run_and_its_frames():
    scene = _coarse_cap(t_end_s=1.0)
    mesh = lg.build_mesh(scene)
    from sim.scene import grid, release_thickness_at

    # the elements hold the cap's volume (quadrature of the analytic cap; the polygonal
    # footprint misses thin slivers along the rim)
    rel = scene.release
    H, R = rel.height_m, rel.sphere_radius_m
    cap = math.pi * H * H * (3 * R - H) / 3
    assert abs(mesh.volume.sum() - cap) < 2e-3 * cap
    frames = []

    class W:
        def append(self, t, h, velocity_x, velocity_y):
            frames.append((t, np.array(h), np.array(velocity_x)))

    x, y = grid(scene)
    res = lg.run_mesh(mesh, angle_rad=scene.plane.angle_rad, K=1.0, fric=friction_params(scene.material),
                      dt=5e-4, t_end=1.0, x=x, y=y, output_every=0.25, writer=W())
    assert [f[0] for f in frames] == pytest.approx([0.0, 0.25, 0.5, 0.75, 1.0])
    dx = x[1] - x[0]
    for t, h, u in frames:
        assert abs(h.sum() * dx * dx - mesh.volume.sum()) <= 1e-12 * mesh.volume.sum(), t
    # thickness x current area of every element is still its initial volume
    a = lg.element_areas(res["xn"], res["yn"])
    assert np.all(a > 0)
    h_e = mesh.volume / a
    assert np.allclose(h_e * a, mesh.volume, rtol=1e-15, atol=0)
    assert np.max(frames[-1][2]) > 0.02  # the mass did move
    assert release_thickness_at(scene, 0.0, 0.0) == pytest.approx(H)


def test_last_frame_at_t_end_when_the_interval_does_not_divide_it():
    # QA: stop_at_rest = false, rest before t_end, 0.7 s frames to t_end = 8.0: the last frame was at
    # 7.7 s; the run's last state belongs at t_end
    scene = _coarse_cap(t_end_s=8.0, stop_at_rest=False, output_every_s=0.7)
    from sim.scene import grid

    x, y = grid(scene)
    r = lg.run_mesh(lg.build_mesh(scene), angle_rad=scene.plane.angle_rad, K=1.0,
                    fric=friction_params(scene.material), dt=5e-4, x=x, y=y, output_every=0.7, t_end=8.0,
                    stop_at_rest=False)
    assert r["time_to_rest_s"] < 7.7
    times = [f[0] for f in r["frames"]]
    assert times == pytest.approx(list(0.7 * np.arange(12)) + [8.0])
    assert np.array_equal(r["frames"][-1][1], r["frames"][-2][1])  # the resting state


def test_a_fixed_step_that_divides_neither_the_interval_nor_t_end_ends_on_both():
    # note 8: with lagrange_dt_s = 7e-4, 0.05 s frames and t_end 0.33 s, the frames came every
    # 71 steps (0.0497 s: frame 6 at 0.2982 s) and the run stopped at 471 steps, 0.3297 s
    scene = _coarse_cap(t_end_s=0.33, output_every_s=0.05, lagrange_dt_s=7e-4, stop_at_rest=False)
    res = lg.simulate_lagrange(scene)
    np.testing.assert_allclose(res.movie.time, list(0.05 * np.arange(7)) + [0.33], rtol=0, atol=1e-12)
    assert res.figures["t_end_s"] == pytest.approx(0.33, abs=1e-12)
    # 0.33 / 7e-4 = 471.4: 471 whole steps and 7 shortened ones (one per interval, 0.05 / 7e-4 = 71.4)
    assert res.figures["n_steps"] == 6 * 72 + 43
    # the same physics as the whole-step run up to the first frame (72 steps, the last 0.3 of one)
    ref = lg.simulate_lagrange(_coarse_cap(t_end_s=0.05, output_every_s=0.05, lagrange_dt_s=0.05 / 72,
                                           stop_at_rest=False))
    np.testing.assert_allclose(res.movie.thickness[1], ref.movie.thickness[1], rtol=0,
                               atol=0.02 * float(ref.movie.thickness[1].max()))


def test_frames_after_rest_reuse_one_rasterisation_and_are_the_resting_state(monkeypatch):
    # stop_at_rest = False: once every node is at rest the nodes cannot move again (the static
    # rule keeps the velocities exactly 0), so the frames left are one rasterisation of the
    # resting state, not one per frame
    scene = _coarse_cap(t_end_s=8.0, stop_at_rest=False, output_every_s=0.25)
    mesh = lg.build_mesh(scene)
    from sim.scene import grid

    x, y = grid(scene)
    calls = []
    real = lg.rasterise

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(lg, "rasterise", counting)
    kw = dict(angle_rad=scene.plane.angle_rad, K=1.0, fric=friction_params(scene.material), dt=5e-4, x=x, y=y,
              output_every=0.25)
    r = lg.run_mesh(mesh, t_end=8.0, stop_at_rest=False, **kw)
    t_rest = r["time_to_rest_s"]
    assert t_rest is not None and 1.0 < t_rest < 7.0
    times = [f[0] for f in r["frames"]]
    assert times == pytest.approx(0.25 * np.arange(33))
    before = int(np.floor(t_rest / 0.25 + 1e-9)) + 1  # frames made while moving, t = 0 included
    assert len(calls) == before + 1  # plus one of the resting state
    final = real(r["xn"], r["yn"], r["un"], r["vn"], mesh.volume, x, y, mesh.symmetric)
    for t, h, u, v in r["frames"][before:]:
        assert np.array_equal(h, final[0]) and np.array_equal(u, final[1]) and np.all(u == 0.0)
    assert np.array_equal(r["h"], final[0])
    # the frames while moving are those of the run that stops at rest
    calls.clear()
    s = lg.run_mesh(mesh, t_end=8.0, stop_at_rest=True, **kw)
    assert s["time_to_rest_s"] == t_rest and np.array_equal(s["xn"], r["xn"])
    for a, b in zip(s["frames"][:before], r["frames"][:before]):
        assert a[0] == b[0] and np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])
    assert np.array_equal(s["frames"][-1][1], final[0])  # its last frame: the resting state


# --------------------------------------------------------------------------- friction
def test_node_at_rest_stays_exactly_at_rest_below_mu_start():
    # a low flat cap (slopes < 0.1) at 21.5 deg: tan(21.5) + slope < mu_start(h) everywhere
    scene = scene_from_dict({
        "plane": {"angle_deg": 21.5, "x_min_m": -0.09, "x_max_m": 0.09, "y_min_m": -0.09, "y_max_m": 0.09},
        "release": {"shape": "cap", "preset": None, "height_m": 2e-3, "sphere_radius_m": 0.6},
        "numerics": {"scheme": "lagrange", "n_elements": 12, "dx_m": 3e-3, "t_end_s": 2.0,
                     "stop_at_rest": False, "output_every_s": 1.0}})
    mesh = lg.build_mesh(scene)
    res = lg.run_mesh(mesh, angle_rad=scene.plane.angle_rad, K=1.0, fric=friction_params(scene.material),
                      dt=5e-4, t_end=2.0, stop_at_rest=False)
    assert res["time_to_rest_s"] == 0.0
    assert np.all(res["un"] == 0.0) and np.all(res["vn"] == 0.0)
    assert np.array_equal(res["xn"], mesh.x) and np.array_equal(res["yn"], mesh.y)
    # the same pile 4 degrees steeper (above mu_start) flows
    res2 = lg.run_mesh(mesh, angle_rad=math.radians(25.5), K=1.0, fric=friction_params(scene.material),
                       dt=5e-4, t_end=0.2, stop_at_rest=False)
    assert np.max(res2["un"]) > 0.02


def test_sliding_layer_stops_at_the_coulomb_time_and_never_reverses():
    # uniform thin layer, started at 1 m/s on a 10 deg slope with 21 deg Coulomb friction:
    # du/dt = g (sin 10 - cos 10 tan 21), stops at t = u0 / |a| and stays stopped
    th = math.radians(10.0)
    a = G * (math.sin(th) - math.cos(th) * math.tan(math.radians(21.0)))
    mesh = _box_mesh(0.0, 0.1, -0.05, 0.05, 4, 4, 1e-4, symmetric=(False, False, True, True))
    fric = friction_params(Material(friction="coulomb", coulomb_deg=21.0))
    xn, yn = mesh.x.copy(), mesh.y.copy()
    un = np.ones_like(xn)
    vn = np.zeros_like(xn)
    area0 = lg.element_areas(xn, yn)
    mass = lg.nodal_mass(mesh.volume)
    sym = np.array([0, 0, 1, 1])
    dt = 1e-3
    u_hist = []
    for _ in range(800):
        st, done, _, _ = lg.advance(xn, yn, un, vn, mesh.volume, area0, mass, sym, fric, th, 1.0, G, dt, 1, False)
        assert st in (0, 1)
        u_hist.append(un[2, 2])
    u_hist = np.array(u_hist)
    assert u_hist.min() >= 0.0  # never reversed
    t_stop = (np.flatnonzero(u_hist == 0.0)[0] + 1) * dt
    assert t_stop == pytest.approx(1.0 / abs(a), abs=2 * dt)
    assert np.all(u_hist[int(t_stop / dt):] == 0.0)  # and stays at rest (tan 10 < tan 21)
    travel = xn[2, 2] - mesh.x[2, 2]
    assert travel == pytest.approx(1.0 / (2 * abs(a)), rel=5e-3)


# --------------------------------------------------------------------------- failures
def test_element_inversion_is_detected_with_time_and_element():
    mesh = _box_mesh(0.0, 0.1, 0.0, 0.1, 10, 10, 1e-3)
    # drive one interior node through its downslope neighbour: a 10 m/s kick on a frictionless,
    # level plane; the node crosses the next one (1 cm ahead) after about 1 ms
    fric = friction_params(Material(friction="coulomb", coulomb_deg=0.0))
    xn, yn = mesh.x.copy(), mesh.y.copy()
    un = np.zeros_like(xn)
    un[4, 4] = 10.0
    vn = np.zeros_like(xn)
    st, done, ej, ei = lg.advance(xn, yn, un, vn, mesh.volume, lg.element_areas(mesh.x, mesh.y),
                                  lg.nodal_mass(mesh.volume), np.zeros(4, dtype=np.int64), fric, 0.0, 1.0, G,
                                  1e-4, 100, True)
    assert st == 2
    assert (ej, ei) in {(3, 4), (4, 4)}  # the elements ahead of the node
    assert 8 <= done <= 11  # detected at the step where it happened (~0.001 s)
    err = lg._failure(st, done * 1e-4, ej, ei, xn, yn, mesh.volume, lg.element_areas(mesh.x, mesh.y), 1e-4,
                      0.0, 1.0)
    assert isinstance(err, lg.LagrangeBlowUp) and err.one_line is True
    assert err.element == (ej, ei) and err.time_s == pytest.approx(done * 1e-4)
    assert err.reason in ("inverted", "twisted")
    assert "\n" not in str(err) and f"row {ej}, column {ei}" in str(err) and "t = 0.00" in str(err)


def test_inversion_in_a_run_raises_one_line_error():
    # a mesh whose downslope column is folded back behind its neighbour: detected at t = 0
    mesh = _box_mesh(-0.05, 0.0, -0.02, 0.02, 5, 4, 5e-3)
    x = mesh.x.copy()
    x[2, -1] = x[2, -2] - 2e-3
    bad = lg.LagrangeMesh(x, mesh.y, mesh.volume, mesh.symmetric)
    with pytest.raises(lg.LagrangeBlowUp) as exc:
        lg.run_mesh(bad, angle_rad=math.radians(23), K=1.0, fric=friction_params(Material()), dt=5e-4, t_end=0.1)
    assert exc.value.one_line and exc.value.element in {(1, 4), (2, 4)} and exc.value.time_s == 0.0


def test_time_step_above_the_stability_bound_is_bad_input():
    scene = _coarse_cap(lagrange_dt_s=0.05)
    with pytest.raises(InputError, match="stability bound") as exc:
        lg.simulate_lagrange(scene)
    assert "\n" not in str(exc.value)


def test_default_step_follows_the_bound_and_gives_the_papers_fixed_step_deposit():
    # lagrange_dt_s unset: each step 0.9 of the mesh's bound at its start, ending on the frame
    # times; the deposit is that of appendix A's fixed 5e-4 s (the scheme's error is spatial)
    scene = _coarse_cap(t_end_s=8.0, output_every_s=0.25)
    mesh = lg.build_mesh(scene)
    bound, _ = lg.stability_dt(mesh.x, mesh.y, mesh.volume, scene.plane.angle_rad, 1.0, symmetric=mesh.symmetric,
                               fric=friction_params(scene.material))
    frames = []

    class W:
        def append(self, t, h, velocity_x, velocity_y):
            frames.append(t)

    auto = lg.simulate_lagrange(scene, writer=W())
    assert 0.8 * bound < auto.stats["dt_s"] <= 0.9 * bound  # the mean step (the bound grows as the mass thins)
    rest = auto.figures["time_to_rest_s"]
    assert rest is not None and np.allclose(frames[:-1], 0.25 * np.arange(len(frames) - 1), rtol=0, atol=1e-12)
    assert frames[-1] == pytest.approx(rest) and frames[-2] < rest
    fixed = lg.simulate_lagrange(_coarse_cap(t_end_s=8.0, output_every_s=0.25, lagrange_dt_s=5e-4))
    for key in ("deposit_length_m", "deposit_width_m", "runout_m"):
        assert abs(auto.figures[key] - fixed.figures[key]) <= 3e-3, key  # one output cell
    assert abs(auto.figures["max_thickness_m"] / fixed.figures["max_thickness_m"] - 1) < 0.005
    assert abs(rest - fixed.figures["time_to_rest_s"]) < 0.05
    assert abs(auto.figures["volume_m3"] / fixed.figures["volume_m3"] - 1) < 1e-9


def test_default_step_holds_where_the_bound_falls_at_once():
    # Coulomb friction below the slope: every node moves from the first step and the rim's bound
    # falls by ~17 % within it - a step fixed at 0.9 of the initial bound broke it at t = 3 ms
    def scene(**numerics):
        return scene_from_dict({"plane": {"x_min_m": -0.12, "x_max_m": 0.6, "y_min_m": -0.15, "y_max_m": 0.15},
                                "material": {"friction": "coulomb", "coulomb_deg": 20.0},
                                "numerics": {"scheme": "lagrange", "n_elements": 16, "dx_m": 3e-3,
                                             "output_every_s": 0.1, "t_end_s": 0.3, **numerics}})

    res = lg.simulate_lagrange(scene())
    assert res.figures["t_end_s"] == pytest.approx(0.3) and np.isfinite(res.final_h).all()
    with pytest.raises(lg.LagrangeBlowUp, match="stability bound"):
        lg.simulate_lagrange(scene(lagrange_dt_s=0.9 * res.stats["stability_dt_s"]))


def test_scheme_is_stable_just_below_its_stability_bound():
    # a laterally uniform column of gravity waves (level, frictionless; every mode excited):
    # at 0.97 of the bound the oscillation stays bounded over thousands of steps, and the
    # kernel refuses a step above it (status 3) instead of going on silently; both for the
    # dissipation-free scheme (visc = 0, bound A / (d c)) and with the numerical viscosity
    # (bound 4 / (gam + sqrt(gam^2 + 16 w^2)), w = d c / A, gam = 2 C c sum 1 / l over the
    # node's mesh-line neighbours, the mirror nodes of the symmetry lines included)
    mesh = _box_mesh(0.0, 0.1, -0.01, 0.01, 20, 1, 0.01, symmetric=(True, True, True, True))
    x = mesh.x.copy()
    x[:, 1:-1] += 1e-5 * np.sin(2.1 * np.arange(1, 20))[None, :]
    m = lg.LagrangeMesh(x, mesh.y, mesh.volume, mesh.symmetric)
    c = math.sqrt(G * 0.01)
    w = c * math.hypot(0.005, 0.02) / (0.005 * 0.02)
    gam = 2 * lg.VISCOSITY * c * (2 / 0.005 + 2 / 0.02)  # two neighbours along x, a node and its mirror along y
    expected = {0.0: 1.0 / w, lg.VISCOSITY: 4.0 / (gam + math.sqrt(gam * gam + 16 * w * w))}
    # frictionless, but of Pouliquen's form with an infinite beta: the viscosity acts at every node
    fric = friction_params(Material())
    fric[1:4] = 0.0
    fric[5] = np.inf
    for visc, bound_expected in expected.items():
        bound, _ = lg.stability_dt(m.x, m.y, m.volume, 0.0, visc=visc, symmetric=m.symmetric, fric=fric)
        assert bound == pytest.approx(bound_expected, rel=0.05)
        r = lg.run_mesh(m, angle_rad=0.0, K=1.0, fric=fric, dt=0.97 * bound, t_end=5000 * 0.97 * bound,
                        stop_at_rest=False, visc=visc)
        assert np.all(np.abs(r["xn"] - mesh.x) < 3e-5)
        xn, yn = m.x.copy(), m.y.copy()
        st, done, _, _ = lg.advance(xn, yn, 0 * xn, 0 * xn, m.volume, lg.element_areas(xn, yn),
                                    lg.nodal_mass(m.volume), np.ones(4, dtype=np.int64), fric, 0.0, 1.0, G,
                                    1.05 * bound, 10, False, visc)
        assert st == 3 and done == 0
    assert expected[lg.VISCOSITY] < expected[0.0]


# --------------------------------------------------------------------------- dam-break
def test_dam_break_on_30_deg_with_21_deg_coulomb_matches_mangeney():
    theta, delta, h0, T = math.radians(30.0), math.radians(21.0), 0.02, 1.0
    fric = friction_params(Material(friction="coulomb", coulomb_deg=21.0))
    errs, lags = [], []
    for nx in (50, 200):
        # 1 m reservoir behind the gate at x = 0; laterally uniform (sides are symmetry lines);
        # the rear's own rarefaction reaches the front region only after L / (2 c0) = 1.2 s
        mesh = _box_mesh(-1.0, 0.0, -0.05, 0.05, nx, 2, h0, symmetric=(False, False, True, True))
        r = lg.run_mesh(mesh, angle_rad=theta, K=1.0, fric=fric, dt=5e-4, t_end=T, stop_at_rest=False)
        X = r["xn"]
        he = (mesh.volume / lg.element_areas(X, r["yn"]))[0]
        xc = 0.5 * (X[0, 1:] + X[0, :-1])
        lens = X[0, 1:] - X[0, :-1]
        dam = DamBreak(h0, theta, delta)
        hx, xa, xf = dam.thickness(xc, T), dam.rear(T), dam.front(T)
        sel = xc >= xa
        errs.append(np.sum(np.abs(he - hx)[sel] * lens[sel]) / np.sum(hx[sel] * lens[sel]))
        lags.append((xf - X[:, -1].mean()) / xf)
        # the 0.5 mm contour of the profile against the analytic one
        xp, hp = np.append(xc, X[0, -1]), np.append(he, 0.0)
        k = np.flatnonzero(hp > 5e-4)[-1]
        x_c = xp[k] + (hp[k] - 5e-4) / (hp[k] - hp[k + 1]) * (xp[k + 1] - xp[k])
        x_c_exact = dam.contour(T, 5e-4)
        if nx == 200:
            assert abs(x_c - x_c_exact) / x_c_exact < 0.02
    # relative L1 error of h over the rarefaction (measured 0.014 and 0.004)
    assert errs[1] < 0.008 and errs[0] < 0.025
    assert errs[1] < 0.5 * errs[0]  # converges (about first order)
    # the mesh edge (the material front, h -> 0) lags the analytic x_F = 2 c0 t + m t^2 / 2:
    # the last element carries finite mass where the exact solution has almost none
    assert 0 < lags[1] < lags[0] and lags[1] < 0.10


# --------------------------------------------------------------------------- symmetry and the cap
def test_centred_cap_keeps_y_symmetry():
    scene = _coarse_cap()
    mesh = lg.build_mesh(scene)
    r = lg.run_mesh(mesh, angle_rad=scene.plane.angle_rad, K=1.0, fric=friction_params(scene.material),
                    dt=5e-4, t_end=1.0)
    xn, yn = r["xn"], r["yn"]
    assert np.max(np.abs(xn - xn[::-1])) < 1e-12
    assert np.max(np.abs(yn + yn[::-1])) < 1e-12
    assert np.max(np.abs(r["vn"] + r["vn"][::-1])) < 1e-11


def test_medium_cap_at_23_deg_deposit():
    """The paper's medium cap at 23 deg, default 35 x 35 elements, against the finite-volume
    result at its finest resolution (dx = 0.75 mm; converged: 1 mm gives the same figures to
    1 %) and the paper's section 5.3 (gamma = 1e-3: L = 45 cm, 2.8 mm).

    Without the weakening-branch viscosity the maximum thickness was 8 % above the
    finite-volume one here (rear nodes stopping early on element-scale noise);
    benchmarks/lagrange_vs_godunov.py prints the table.
    """
    scene = scene_from_dict({"numerics": {"scheme": "lagrange", "output_every_s": 1.0}})
    assert scene.numerics.n_elements == 35
    res = lg.simulate_lagrange(scene)
    f = res.figures
    assert res.scheme == "lagrange"
    # finite volume: 4.0 s at 1.5 mm; 4.4 to 5.7 s at 0.75 mm (its last cells creep to rest)
    assert 3.8 < f["time_to_rest_s"] < 5.0
    for key, ref in FV_MEDIUM_CAP_23.items():
        assert f[key] == pytest.approx(ref, rel=0.05), key
    assert f["deposit_length_m"] == pytest.approx(0.45, rel=0.05)  # the paper
    assert f["max_thickness_m"] == pytest.approx(2.8e-3, rel=0.05)
    m = res.movie
    assert m.thickness.shape[1:] == (scene.ny, scene.nx) and set(m.fields) == {"velocity_x", "velocity_y"}
    assert m.attrs["scheme"] == "lagrange" and m.time[-1] == pytest.approx(f["time_to_rest_s"])
    assert np.all(m.fields["velocity_x"][-1] == 0.0)
    v_frames = m.thickness.astype(np.float64).sum(axis=(1, 2)) * 1.5e-3 ** 2
    assert np.allclose(v_frames, f["volume_m3"], rtol=1e-6)  # float32 frames
    # The flat rear of the deposit (0.5 to 3 cm from its rear edge on the centre line) is no
    # thicker than h_stop(23 deg) = 2.71 mm: a layer thicker than h_stop on a flat surface
    # accelerates (mu_stop(h) < tan(theta)), so it can only rest thicker where a slope holds it.
    # The dissipation-free scheme left it at 2.735 mm (+1.5 % on the finite-volume 2.694,
    # 2.694 and 2.693 mm at dx = 0.75, 1 and 1.5 mm); now 2.705 mm.
    from sim.friction import h_stop

    h = m.thickness[-1].astype(np.float64)
    x, y = m.x, m.y
    centre = h[np.argsort(np.abs(y))[:2]].mean(axis=0)
    rear = x[np.flatnonzero(centre > 5e-4)[0]]
    flat = (x > rear + 0.005) & (x < rear + 0.03)
    assert np.median(centre[flat]) <= 1.005 * h_stop(scene.plane.angle_rad, scene.material)
    assert np.median(centre[flat]) == pytest.approx(2.694e-3, rel=0.006)


def test_viscosity_is_consistent_and_never_acts_at_rest():
    # on a distorted mesh: zero force for a velocity field linear along the mesh lines (a
    # uniform one, a uniform stretch on a regular mesh), zero with every node at rest, a
    # force against an element-scale zigzag, and none where Fr >= beta or for Coulomb friction
    xn, yn = lg.mesh_disc(0.0, 0.0, 0.05, 8)
    sym = np.zeros(4, dtype=np.int64)
    pou = friction_params(Material())
    c2 = G * math.cos(math.radians(23))

    def force(u, v, fric=pou, x=xn, y=yn):
        a = lg.element_areas(x, y)
        mass, anode = lg.nodal_mass(3e-3 * a), lg.nodal_mass(a)  # 3 mm thick
        fx, fy, rate = np.zeros_like(x), np.zeros_like(x), np.zeros_like(x)
        lg._viscous_forces(x, y, u, v, mass, anode, sym, c2, 0.5, fric, G, fx, fy, rate)
        return fx, fy, rate

    fx, fy, rate = force(np.full_like(xn, 0.01), np.full_like(xn, -0.004))
    assert np.abs(fx).max() < 1e-18 and np.abs(fy).max() < 1e-18 and rate.max() > 0
    fx, fy, rate = force(0 * xn, 0 * xn)
    assert np.all(fx == 0) and np.all(fy == 0)
    xr, yr = lg.mesh_rectangle(0.0, 0.04, 0.0, 0.02, 8, 4)
    fx, _, _ = force(0.1 * xr, 0 * xr, x=xr, y=yr)  # du/dx = 0.1 /s: linear, Fr < beta
    assert np.abs(fx).max() < 1e-18
    zig = 0.01 * (-1.0) ** np.add.outer(np.arange(9), np.arange(9))
    fx, _, _ = force(zig, 0 * zig)
    inner = (slice(1, -1), slice(1, -1))
    assert np.all(fx[inner] * zig[inner] < 0)  # damps it
    fx, _, _ = force(zig + 1.0, 0 * zig)  # 1 m/s on 3 mm: Fr = 5.8 > beta
    assert np.all(fx == 0)
    fx, _, _ = force(zig, 0 * zig, fric=friction_params(Material(friction="coulomb", coulomb_deg=21.0)))
    assert np.all(fx == 0)


#: Finite-volume figures of the medium cap at 23 deg (gamma = 1e-3, first-order Godunov,
#: dx = 0.75 mm), measured with sim.run.simulate (benchmarks/lagrange_vs_godunov.py re-measures them).
FV_MEDIUM_CAP_23 = {
    "deposit_length_m": 0.444,
    "deposit_width_m": 0.207,
    "runout_m": 0.38475,
    "max_thickness_m": 2.73e-3,
}


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("patch, words", [
    ({"release": {"shape": "none"}}, "none"),
    ({"layer": {"thickness": "hstop"}}, "layer"),
    ({"model": {"alpha": 4.0 / 3.0}}, "alpha"),
    ({"numerics": {"boundary_x": "periodic"}}, "periodic"),
])
def test_bad_input_is_one_line_input_error(patch, words):
    d = {"numerics": {"scheme": "lagrange", "dx_m": 3e-3}}
    for k, v in patch.items():
        d.setdefault(k, {}).update(v)
    scene = scene_from_dict(d)
    with pytest.raises(InputError, match=words) as exc:
        lg.simulate_lagrange(scene)
    assert "\n" not in str(exc.value)


def test_file_release_covering_the_domain_is_refused(tmp_path):
    base = {"plane": {"x_min_m": -0.03, "x_max_m": 0.03, "y_min_m": -0.03, "y_max_m": 0.03},
            "numerics": {"scheme": "lagrange", "dx_m": 1e-3, "n_elements": 10}}
    np.save(tmp_path / "full.npy", np.full((60, 60), 2e-3))
    scene = scene_from_dict({**base, "release": {"shape": "file", "path": "full.npy", "preset": None}},
                            base_dir=tmp_path)
    with pytest.raises(InputError, match="domain boundary") as exc:
        lg.simulate_lagrange(scene)
    assert "\n" not in str(exc.value)
    # a mound inside the domain is meshed (star-shaped about its centroid) and keeps its volume
    x = (np.arange(60) - 29.5) * 1e-3
    r2 = x[None, :] ** 2 + x[:, None] ** 2
    np.save(tmp_path / "mound.npy", np.maximum(4e-3 - 8.0 * r2, 0.0))
    scene = scene_from_dict({**base, "release": {"shape": "file", "path": "mound.npy", "preset": None}},
                            base_dir=tmp_path)
    mesh = lg.build_mesh(scene)
    v_grid = np.maximum(4e-3 - 8.0 * r2, 0.0).sum() * 1e-6
    assert mesh.volume.sum() == pytest.approx(v_grid, rel=0.03)


def test_auto_runs_the_element_scheme_on_an_empty_plane_and_routes_its_refusals_to_godunov():
    from sim.run import choose_scheme, simulate

    base = {"numerics": {"dx_m": 3e-3, "n_elements": 12, "output_every_s": 1.0}}
    res = simulate(scene_from_dict(base))
    assert res.scheme == "lagrange" and "empty plane" in res.scheme_reason
    assert res.movie.attrs["scheme"] == "lagrange" and math.isfinite(res.figures["time_to_rest_s"])
    for patch, word in (({"model": {"alpha": 4.0 / 3.0}}, "alpha"),
                        ({"numerics": {"boundary_x": "periodic"}}, "periodic")):
        d = {k: dict(v) for k, v in base.items()}
        for k, v in patch.items():
            d.setdefault(k, {}).update(v)
        scheme, reason = choose_scheme(scene_from_dict(d))
        assert scheme == "godunov" and word in reason


def test_a_deposit_frozen_on_a_creeping_fixed_point_comes_to_rest():
    # QA: with gamma = 1 (and K = 1.29) the small cap's deposit froze by 1.4 s (thickness
    # bit-identical) while nodes kept ~1e-15 m/s, so the run stepped on to t_end and reported
    # time_to_rest_s null. Two outputs with the nodes in place to 1e-13 of the mesh and every node
    # slower than 1 mm/s now count as rest from the first, as the finite-volume run does.
    from pathlib import Path

    from sim.run import simulate
    from sim.scene import load_scene

    sc = load_scene(Path(__file__).parents[1] / "sample_frames" / "scene.toml", ["material.gamma=1", "model.K=1.29",
                                                              "numerics.scheme=lagrange", "release.preset=small"])
    r = simulate(sc)
    rest = r.figures["time_to_rest_s"]
    assert 1.0 < rest < 2.0, rest
    assert r.movie.time[-1] == pytest.approx(rest)  # stop_at_rest: the run ends there
    assert max(np.abs(r.final_u).max(), np.abs(r.final_v).max()) < 1e-12
    # the deposit of the frozen state is the deposit: the last two frames are the same field
    assert np.max(np.abs(r.movie.thickness[-1] - r.movie.thickness[-2])) <= 1e-12 * r.movie.thickness[-1].max()
    # a release that has barely started, with outputs 1e-7 s apart: its nodes are in place to
    # 1e-13 of the mesh and slower than 1 mm/s, but speeding up: not at rest (QA)
    d = {"plane": {"angle_deg": 23.0, "x_min_m": -0.06, "x_max_m": 0.3, "y_min_m": -0.09, "y_max_m": 0.09},
         "release": {"shape": "cap", "height_m": 0.002, "sphere_radius_m": 0.3},
         "numerics": {"scheme": "lagrange", "dx_m": 3e-3, "t_end_s": 2e-6, "output_every_s": 1e-7}}
    early = simulate(scene_from_dict(d))
    assert math.isnan(early.figures["time_to_rest_s"]) and len(early.movie.time) == 21
