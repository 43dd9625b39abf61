"""First order at a dry cell beside cells that stay (QA round 4, qa10_sim F1, first-order part)."""

import math

import numpy as np
import pytest

from sim import godunov as gd
from sim.friction import Material, friction_params
from sim.run import simulate
from sim.scene import scene_from_dict

BOX = {"plane": {"angle_deg": 28.0, "x_min_m": -0.12, "x_max_m": 0.6, "y_min_m": -0.06, "y_max_m": 0.06},
       "release": {"shape": "box", "length_m": 0.08, "width_m": 0.04, "thickness_m": 0.015},
       "numerics": {"scheme": "godunov", "dx_m": 4e-3, "t_end_s": 1.0, "output_every_s": 0.1}}


def test_a_dry_cell_takes_no_momentum_through_a_face_that_brings_no_mass():
    """A dry cell between a resting column that stays (east: its face carries pressure, k h^2 / 4,
    and no mass) and a flowing one (west) takes the west face's momentum only: it moved west
    against the flow that fills it (-4.65 m/s in a 66 um film in QA's box)."""
    fp = friction_params(Material())
    h = np.zeros((3, 5))
    h[:, 0:2] = 2e-3  # flowing in from the west at 0.2 m/s
    h[:, 3:] = 1e-3  # at rest, far below h_stop at 0 deg: it stays
    hu = np.where(np.arange(5) < 2, 0.2 * h, 0.0)
    k, lam = gd.G, 1e-3 / 2e-3
    west = gd._hll_np(h[1, 1], hu[1, 1], 0.0, 0.0, 0.0, 0.0, 1.0, k)  # mass and momentum through the west face
    for step in (gd.step_numba, gd.step_numpy):
        hn, qx, qy = step(h, hu, np.zeros_like(h), 1e-3, 2e-3, 0.0, 1.0, 1.0, fp, (False, True))[:3]
        assert hn[1, 2] == pytest.approx(lam * west[0], rel=1e-12)  # filled from the west
        assert qx[1, 2] == pytest.approx(lam * west[1], rel=1e-12)  # and its momentum only
        assert np.all(qx[:, 3:] == 0.0) and np.all(hn[:, 3:] == h[:, 3:])  # the column stays


@pytest.mark.parametrize("dt_s", [1.5e-3, None])
def test_a_box_at_28_deg_runs_at_the_flows_speeds_with_a_fixed_or_an_adaptive_step(dt_s):
    """QA's box (8 x 4 x 1.5 cm at 28 deg, 4 mm cells): with dt_s = 1.5 ms (the scene's bound 5.5 ms)
    first order stopped at 6 ms, a 18.5 um film at 10.1 m/s at the box's resting rear; now it runs,
    no cell faster than the flow (0.41 m/s; adaptive runs stored films of up to 295 m/s)."""
    d = {**BOX, "numerics": {**BOX["numerics"], **({"dt_s": dt_s} if dt_s else {})}}
    res = simulate(scene_from_dict(d))
    speed = np.hypot(res.movie.fields["velocity_x"], res.movie.fields["velocity_y"])
    assert float(np.nanmax(speed)) < 1.0
    assert res.figures["t_end_s"] == pytest.approx(1.0)
    assert math.isfinite(res.figures["volume_m3"])
