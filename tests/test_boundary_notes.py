"""sim.run.boundary_notes: a deposit at an open edge, and mass through it, are said (QA qa10_sim F3)."""

from pathlib import Path

import h5py
import numpy as np
import pytest

from moire.cli import main
from sim.run import boundary_notes, simulate
from sim.scene import initial_thickness, load_scene, scene_from_dict

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def test_a_plane_too_short_for_the_deposit_is_noted(tmp_path, capsys):
    """The paper's medium cap on a plane cut at x = 0.30 m (its deposit runs out to 0.37 m): the
    run's figures are bounds, which the JSON alone did not say (QA: exit 0, no note)."""
    over = ["numerics.dx_m=3e-3", "numerics.scheme=godunov", "numerics.t_end_s=6"]
    out = tmp_path / "cut.h5"
    assert main(["simulate", str(SCENES / "medium_cap_23deg.toml"), "-o", str(out), "--set", "plane.x_max_m=0.3",
                 *[a for o in over for a in ("--set", o)]]) == 0
    err = capsys.readouterr().err
    assert "open edge x = 0.3 m" in err and "bounds" in err
    with h5py.File(out) as f:
        assert "open edge x = 0.3 m" in f.attrs["notes"]
        assert f.attrs["runout_m"] == pytest.approx(0.3)
    # the full plane: the deposit ends inside, nothing left, no note
    full = simulate(load_scene(SCENES / "medium_cap_23deg.toml", over))
    assert full.notes == [] and full.figures["runout_m"] < 0.38
    assert full.movie.attrs["notes"] == ""


def test_volume_through_an_open_edge_is_noted_with_its_share():
    """A box released against the open downslope edge: what leaves is the initial volume minus the
    final one, to round-off, and the note gives that share."""
    d = {"plane": {"angle_deg": 30.0, "x_min_m": -0.1, "x_max_m": 0.06, "y_min_m": -0.005, "y_max_m": 0.005},
         "material": {"friction": "coulomb", "coulomb_deg": 21.0},
         "release": {"shape": "box", "length_m": 0.1, "thickness_m": 0.01},
         "numerics": {"scheme": "godunov", "dx_m": 1e-3, "t_end_s": 0.6, "stop_at_rest": False,
                      "output_every_s": 0.3, "boundary_y": "periodic"}}
    scene = scene_from_dict(d)
    res = simulate(scene)
    h0 = initial_thickness(scene)
    share = 1 - res.final_h.sum() / h0.sum()
    assert share > 0.05
    notes = boundary_notes(scene, h0, res.final_h)
    assert any(f"{100 * share:.3g} % of the released volume left" in n for n in notes), notes
    assert any("open edge x = 0.06 m" in n for n in notes) == bool(res.final_h[:, -1].max() > 5e-4)
    # periodic along x: nothing leaves, no note
    d["numerics"]["boundary_x"] = "periodic"
    per = simulate(scene_from_dict(d))
    assert per.notes == [] and np.isclose(per.final_h.sum(), h0.sum(), rtol=1e-12)


def test_the_element_scheme_is_told_apart_its_window_has_no_edges():
    """The element scheme keeps the mass beyond its output window (QA qa11 sim F3): its notes say the
    deposit reaches the window's edge and how much lies outside it, not that an edge held anything."""
    scene = load_scene(SCENES / "medium_cap_23deg.toml", ["numerics.dx_m=3e-3", "numerics.scheme=lagrange",
                                                          "plane.x_max_m=0.3"])
    res = simulate(scene)
    assert res.scheme == "lagrange"
    h0 = initial_thickness(scene)
    share = 1 - res.final_h.sum() / h0.sum()
    assert share > 0.03
    assert any("output window's edge x = 0.3 m" in n for n in res.notes), res.notes
    assert any(f"{100 * share:.3g} % of the released volume lies outside the output window" in n for n in res.notes)
    assert not any("held back" in n or "left the domain" in n for n in res.notes)
    fv = boundary_notes(scene, h0, res.final_h, "godunov")
    assert any("held back" in n for n in fv) and any("left the domain" in n for n in fv)
