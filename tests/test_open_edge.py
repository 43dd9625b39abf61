"""Open edges are a window onto a longer plane (sim.godunov module doc, QA qa10 sim F3).

The paper's medium cap at 23 deg (dx 3 mm) on its full plane against the same scene on a
plane cut short of the deposit: the mass that ends beyond the cut on the full plane should
leave through the open edge, and the deposit inside the window should be the full plane's.
With the edge cell copied into the ghost (zero gradient) the edge held a slowly arriving
deposit back like a wall: at a cut 6.6 cm short of the runout 0.23 % of the 5.4 % beyond
it left, the edge cell ended 3.3 mm thick for 1.9, the window's deposit differed by 0.73 mm
6 cm from the cut, and the run never came to rest.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sim.run import simulate
from sim.scene import load_scene, scene_from_dict

pytestmark = pytest.mark.usefixtures("one_thread")

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "medium_cap_23deg.toml"
DX = 3e-3


def _run(order, *extra):
    sc = load_scene(SCENE, [f"numerics.dx_m={DX}", "numerics.scheme=godunov", f"numerics.order={order}", *extra])
    return simulate(sc)


@pytest.fixture(scope="module", params=[1, 2])
def full(request):
    return request.param, _run(request.param)


def _window(full_run, cut_run):
    """(share of the volume that ends outside the window on the full plane, share that left the cut
    plane, |h_cut - h_full| over the window, each cell's distance to the window's edge, m)."""
    hf = full_run.final_h
    ix = int(np.argmin(np.abs(full_run.x - cut_run.x[0])))
    iy = int(np.argmin(np.abs(full_run.y - cut_run.y[0])))
    ny, nx = cut_run.final_h.shape
    assert np.allclose(full_run.x[ix:ix + nx], cut_run.x) and np.allclose(full_run.y[iy:iy + ny], cut_run.y)
    inside = hf[iy:iy + ny, ix:ix + nx]
    v0 = hf.sum()
    X, Y = np.meshgrid(cut_run.x, cut_run.y)
    dist = np.minimum.reduce([X - cut_run.x[0], cut_run.x[-1] - X, Y - cut_run.y[0], cut_run.y[-1] - Y])
    return (v0 - inside.sum()) / v0, (v0 - cut_run.final_h.sum()) / v0, np.abs(cut_run.final_h - inside), dist


@pytest.mark.parametrize("cut", ["plane.x_max_m=0.3", "plane.y_min_m=-0.09,plane.y_max_m=0.09"])
def test_a_deposit_drains_out_of_an_open_edge_as_on_a_longer_plane(full, cut):
    order, ref = full
    run = _run(order, *cut.split(","))
    outside, left, dh, dist = _window(ref, run)
    assert outside > 0.02  # the cut is well inside the full plane's deposit
    # what ends beyond the cut leaves (old ghost, first order: 4 % of it across x, 56 % across y;
    # second order 85 % and 86 %). Across y, second order lets out 1.33 times what ends beyond
    # the cut (3.4 % for 2.6: the ghost's outward pressure on a flow that is spreading sideways)
    assert 0.9 * outside <= left <= 1.4 * outside, (outside, left)
    # the window's deposit is the full plane's away from the cut (old: 0.73 mm at 6 cm)
    assert dh[dist >= 0.06].max() <= 1.2e-4
    assert dh[dist >= 0.02].max() <= 3e-4
    assert math.isfinite(run.figures["time_to_rest_s"])  # old: the edge cells crept to t_end
    # the edge cells hold no pile of what could not leave (old: 3.3 mm, the maximum, at the cut)
    assert run.figures["max_thickness_m"] == pytest.approx(ref.figures["max_thickness_m"], rel=0.02)


def test_a_ramp_at_rest_that_friction_holds_stays_bit_for_bit_up_to_its_open_edges(tmp_path):
    """The ghost's thickness continues the ramp: its pressure gradient is the ramp's, below mu_start."""
    n, dx = 40, 2e-3
    x = (np.arange(n) + 0.5) * dx
    # a roof falling to every open edge: 2.4 mm at the x edges, slope 0.04, and gently across y
    h0 = np.tile(4e-3 - 0.04 * np.abs(x - n * dx / 2), (n, 1))
    h0 = h0 * (1.0 - 0.02 * np.abs(np.arange(n) + 0.5 - n / 2)[:, None] / (n / 2))
    np.save(tmp_path / "h0.npy", h0)
    scene = scene_from_dict({
        "plane": {"angle_deg": 10.0, "x_min_m": 0.0, "x_max_m": n * dx, "y_min_m": 0.0, "y_max_m": n * dx},
        "release": {"shape": "file", "path": "h0.npy"},
        "numerics": {"scheme": "godunov", "dx_m": dx, "t_end_s": 1.0, "output_every_s": 1.0,
                     "stop_at_rest": False}}, base_dir=tmp_path)
    out = simulate(scene)
    assert np.array_equal(out.final_h, h0)
    assert not out.final_u.any() and not out.final_v.any()


@pytest.mark.parametrize("order, edge_tol", [(1, 0.1e-3), (2, 0.25e-3)])
def test_a_static_layer_does_not_drain_out_of_an_open_edge_below_itself(order, edge_tol):
    """The plane beyond an open edge holds the scene's layer too: the ghost is never thinner
    (QA qa11 F1). The small cap on the h_stop layer, its plane cut at y = +-4.5 cm (the cap's rim at
    +-3.3 cm): with a ghost extrapolated below the layer, the layer beside the spreading cap drained
    out sideways, the window lost 14 % of its volume (second order; first order left the edge
    2.41 mm thick for 2.65), and the edge rows stopped at 0.8-1.8 mm, far below h_stop (2.71 mm)."""
    def run(half_width):
        return simulate(scene_from_dict({
            "plane": {"angle_deg": 23.0, "x_min_m": -0.06, "x_max_m": 0.6, "y_min_m": -half_width,
                      "y_max_m": half_width},
            "release": {"shape": "cap", "preset": "small"}, "layer": {"thickness": "hstop"},
            "numerics": {"scheme": "godunov", "order": order, "dx_m": DX, "t_end_s": 3.0, "output_every_s": 3.0,
                         "stop_at_rest": False}}))

    wide, cut = run(0.15), run(0.045)
    _, left, dh, dist = _window(wide, cut)
    ny = cut.final_h.shape[0]
    iy = int(np.argmin(np.abs(wide.y - cut.y[0])))
    inside = wide.final_h[iy:iy + ny]
    layer = wide.final_h[0, 0]
    assert layer == pytest.approx(2.71e-3, abs=1e-5)
    # the window keeps its volume within 5 % (no floor: -14 %; first order +1.1 %, second order -4.8 %)
    assert abs(cut.final_h.sum() / inside.sum() - 1.0) <= 0.05
    # the edge rows stay near the layer the wide plane has there (no floor: 0.24 mm below it in
    # first order, 1.9 mm in second order; with it 0.04 and 0.18 mm)
    for row in (0, -1):
        assert cut.final_h[row].min() >= inside[row].min() - edge_tol
    assert dh.max() <= 0.8e-3
