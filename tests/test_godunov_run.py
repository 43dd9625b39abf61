"""simulate / run_to_file / `moire simulate`: scheme choice, files, figures, exit codes."""

import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest

from moire.cli import main
from moire.movie import InputError, deposit_figures, read_movie
from sim.run import SimulationBlowUp, choose_scheme, run_to_file, simulate
from sim.scene import load_scene, scene_from_dict

SCENES = Path(__file__).resolve().parent.parent / "scenes"

SMALL_CAP = {"plane": {"angle_deg": 23.0, "x_min_m": -0.069, "x_max_m": 0.255, "y_min_m": -0.09, "y_max_m": 0.09},
             "release": {"shape": "cap", "preset": "small"},
             "numerics": {"scheme": "godunov", "dx_m": 3e-3, "t_end_s": 10.0, "output_every_s": 0.5}}


def test_choose_scheme_rule():
    med = load_scene(SCENES / "medium_cap_23deg.toml")
    assert choose_scheme(med)[0] == "lagrange"
    assert choose_scheme(load_scene(SCENES / "small_cap_on_layer_23deg.toml"))[0] == "godunov"
    assert "layer" in choose_scheme(load_scene(SCENES / "small_cap_on_layer_23deg.toml"))[1]
    dam = load_scene(SCENES / "mangeney_dam_break.toml", ["numerics.scheme=auto"])
    assert choose_scheme(dam)[0] == "godunov" and "periodic" in choose_scheme(dam)[1]
    assert choose_scheme(load_scene(SCENES / "medium_cap_23deg.toml", ["numerics.scheme=godunov"]))[0] == "godunov"
    with pytest.raises(InputError, match="layer"):
        choose_scheme(load_scene(SCENES / "small_cap_on_layer_23deg.toml", ["numerics.scheme=lagrange"]))


def test_simulate_movie_and_figures():
    res = simulate(scene_from_dict(SMALL_CAP))
    assert res.scheme == "godunov"
    m = res.movie
    assert m.thickness.shape[1:] == (60, 108) and m.time[0] == 0.0
    assert np.all(np.diff(m.time) > 0)
    assert set(m.fields) == {"velocity_x", "velocity_y"}
    t_rest = res.figures["time_to_rest_s"]
    assert 0.5 < t_rest < 10.0 and m.time[-1] == pytest.approx(t_rest)
    ref = deposit_figures(res.final_h, res.x, res.y, time_to_rest_s=t_rest)
    for key, val in ref.items():
        assert res.figures[key] == pytest.approx(val, nan_ok=True)
    # frames every output_every_s
    assert np.allclose(m.time[1:-1], 0.5 * np.arange(1, m.time.size - 1))
    assert res.figures["volume_m3"] == pytest.approx(float(m.thickness[0].astype(float).sum()) * 9e-6, rel=1e-6)


def test_run_to_file_and_cli(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text("\n".join(
        [f"[{sec}]\n" + "\n".join(f"{k} = {json.dumps(v)}" for k, v in kv.items()) for sec, kv in SMALL_CAP.items()]))
    out = tmp_path / "o.h5"
    assert main(["simulate", str(f), "--set", "numerics.t_end_s=1.0", "-o", str(out)]) == 0
    cap = capsys.readouterr()
    fig = json.loads(cap.out.strip().splitlines()[-1])
    assert "godunov" in cap.err and fig["scheme"] == "godunov"
    mv = read_movie(out)
    assert mv.kind == "simulation" and mv.time[-1] == pytest.approx(1.0)
    assert mv.parameters["numerics"]["t_end_s"] == 1.0
    with h5py.File(out) as h:
        assert h.attrs["complete"] == 1
        assert h.attrs["deposit_length_m"] == pytest.approx(fig["deposit_length_m"])
    # bad input: exit 2, one line, no output file
    bad = tmp_path / "bad.h5"
    assert main(["simulate", str(f), "--set", "plane.angel_deg=3", "-o", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "angle_deg" in err and not bad.exists()
    assert main(["simulate", str(f), "--set", "numerics.dt_s=1.0", "-o", str(bad)]) == 2
    assert not bad.exists() and not Path(str(bad) + ".partial").exists()


def test_simulate_refuses_before_it_runs(tmp_path, bad_input):
    """What would fail after the run (the final rename) or at the start of a scheme is refused
    up front: one line, nothing written."""
    f = tmp_path / "s.toml"
    f.write_text("\n".join(
        [f"[{sec}]\n" + "\n".join(f"{k} = {json.dumps(v)}" for k, v in kv.items()) for sec, kv in SMALL_CAP.items()]))
    text = f.read_text()
    folder = tmp_path / "out"
    folder.mkdir()
    assert "folder" in bad_input(["simulate", str(f), "-o", str(folder)], folder / "none")
    assert not (tmp_path / "out.partial").exists()
    assert "one of the inputs" in bad_input(["simulate", str(f), "-o", str(f)], tmp_path / "none")
    assert f.read_text() == text
    # nor the release file of a file release
    sc = scene_from_dict(SMALL_CAP)
    from sim.scene import initial_thickness

    np.save(tmp_path / "h0.npy", initial_thickness(sc))
    g = tmp_path / "file.toml"
    g.write_text(text.replace('shape = "cap"', 'shape = "file"\npath = "h0.npy"').replace('preset = "small"\n', ""))
    h0 = (tmp_path / "h0.npy").read_bytes()
    assert "one of the inputs" in bad_input(["simulate", str(g), "-o", str(tmp_path / "h0.npy")], tmp_path / "none")
    assert (tmp_path / "h0.npy").read_bytes() == h0
    out = tmp_path / "o.h5"
    e = bad_input(["simulate", str(f), "--set", "numerics.scheme=lagrange", "--set", "numerics.boundary_x=periodic",
                   "-o", str(out)], out)
    assert "periodic" in e
    e = bad_input(["simulate", str(f), "--set", "numerics.scheme=lagrange", "--set", "numerics.lagrange_dt_s=0.05",
                   "-o", str(out)], out)
    assert "stability bound" in e


def test_the_lagrangian_scheme_refuses_finite_volume_options():
    for over in ("numerics.dt_s=1e-3", "numerics.order=2"):
        with pytest.raises(InputError, match="finite-volume option"):
            choose_scheme(load_scene(SCENES / "medium_cap_23deg.toml", ["numerics.scheme=lagrange", over]))


def test_auto_takes_the_finite_volume_scheme_for_its_own_options():
    for over, why in ((["numerics.dt_s=1e-3"], "dt_s"), (["numerics.order=2"], "order")):
        scheme, reason = choose_scheme(load_scene(SCENES / "medium_cap_23deg.toml", ["numerics.scheme=auto", *over]))
        assert scheme == "godunov" and why in reason
    assert choose_scheme(load_scene(SCENES / "medium_cap_23deg.toml", ["numerics.scheme=auto"]))[0] == "lagrange"


def test_blow_up_keeps_partial_file_marked_incomplete(tmp_path, capsys):
    c0 = math.sqrt(9.81 * math.cos(math.radians(30.0)) * 0.02)
    d = {"plane": {"angle_deg": 30.0, "x_min_m": -0.6, "x_max_m": 0.6, "y_min_m": -1e-3, "y_max_m": 1e-3},
         "material": {"friction": "coulomb", "coulomb_deg": 21.0},
         "release": {"shape": "box", "length_m": 0.5, "thickness_m": 0.02},
         "numerics": {"scheme": "godunov", "dx_m": 2e-3, "t_end_s": 0.3, "output_every_s": 0.01,
                      "stop_at_rest": False, "boundary_y": "periodic", "dt_s": 0.95 * 2e-3 / (2 * c0)}}
    out = tmp_path / "b.h5"
    with pytest.raises(SimulationBlowUp):
        run_to_file(scene_from_dict(d), out)
    with h5py.File(out) as h:
        assert h.attrs["complete"] == 0 and "CFL" in h.attrs["error"]
        assert h["time"].shape[0] >= 1
    # through the CLI: exit 1, one line
    f = tmp_path / "b.toml"
    f.write_text("\n".join(
        [f"[{sec}]\n" + "\n".join(f"{k} = {json.dumps(v)}" for k, v in kv.items()) for sec, kv in d.items()]))
    assert main(["simulate", str(f), "-o", str(tmp_path / "c.h5")]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "t = " in err


def _run_with_stepper(monkeypatch, stepper):
    """A 5 mm box at 24 deg, 0.1 s frames to 1 s, stepped by ``stepper`` instead of sim.godunov.advance."""
    from sim import godunov as gd
    from sim import run as run_mod

    monkeypatch.setattr(gd, "advance", stepper)
    d = {"plane": {"angle_deg": 24.0, "x_min_m": -0.06, "x_max_m": 0.06, "y_min_m": -0.03, "y_max_m": 0.03},
         "release": {"shape": "box", "length_m": 0.03, "thickness_m": 0.005, "width_m": 0.03},
         "numerics": {"scheme": "godunov", "dx_m": 2e-3, "t_end_s": 1.0, "output_every_s": 0.1}}
    w = run_mod.FrameList(np.float64)
    return w, run_mod.simulate_godunov(scene_from_dict(d), writer=w)


def test_the_frozen_deposit_rule_wants_two_slow_outputs_in_a_row(monkeypatch):
    # slow, fast, slow, fast...: the slow outputs are alike, but the mass ran in between
    from sim import godunov as gd

    def stepper(h, hu, hv, hb, hub, hvb, stay, info, box, t, t_stop, *rest_):
        wet = h > 0
        hu[wet] = h[wet] * (4e-6 if round(t_stop / 0.1) % 2 else 0.02)
        return t_stop, gd.ADV_DONE, 1.0, 1, int(h.size), -1, -1, t_stop - t

    w, out = _run_with_stepper(monkeypatch, stepper)
    assert math.isnan(out["time_to_rest_s"]) and w.t[-1] == pytest.approx(1.0)


@pytest.mark.parametrize("speed,changing,rest", [(4e-6, 0.0, True), (4e-6, 2e-16, True), (0.02, 0.0, False),
                                                 (4e-6, 1e-9, False)])
def test_a_creeping_fixed_point_counts_as_rest(monkeypatch, speed, changing, rest):
    """The driver's rule for a fixed point short of rest (sim.run module doc), with the stepper
    replaced by one that moves the mass at ``speed`` (m/s) and changes its thickness by the
    relative ``changing`` every interval, up and down (round-off at 2e-16, as QA's large cap at
    24 deg did): at rest from the first of the two outputs found alike. A steady flow (2 cm/s)
    and a slow change (1e-9 a step) are not."""
    from sim import godunov as gd

    def stepper(h, hu, hv, hb, hub, hvb, stay, info, box, t, t_stop, *rest_):
        wet = h > 0
        hu[wet] = h[wet] * speed
        h[wet] *= 1.0 + changing * (-1) ** round(t_stop / 0.1)
        return t_stop, gd.ADV_DONE, 1.0, 1, int(h.size), -1, -1, t_stop - t

    w, out = _run_with_stepper(monkeypatch, stepper)
    if rest:
        # outputs 0.1 and 0.2 s identical: at rest from 0.1 s, the run stopped (stop_at_rest)
        assert out["time_to_rest_s"] == pytest.approx(0.1) and w.t[-1] == pytest.approx(0.2)
        assert np.max(np.abs(out["u"])) == pytest.approx(speed)  # the creep is kept in the output
    else:
        assert math.isnan(out["time_to_rest_s"]) and w.t[-1] == pytest.approx(1.0)


def test_a_layer_speeding_up_from_rest_is_not_taken_for_a_frozen_deposit():
    """A uniform periodic layer just past its Coulomb threshold (24.9 deg at 25 deg) keeps its
    thickness exactly while it speeds up below 1 mm/s for the first outputs: the fixed-point rule
    must not stop it. Its velocity is the analytic g (sin theta - cos theta tan delta) t."""
    d = {"plane": {"angle_deg": 25.0, "x_min_m": 0.0, "x_max_m": 0.03, "y_min_m": 0.0, "y_max_m": 0.03},
         "material": {"friction": "coulomb", "coulomb_deg": 24.9},
         "release": {"shape": "none"}, "layer": {"thickness": 0.005},
         "numerics": {"scheme": "godunov", "dx_m": 3e-3, "t_end_s": 0.2, "output_every_s": 0.01,
                      "boundary_x": "periodic", "boundary_y": "periodic"}}
    out = simulate(scene_from_dict(d))
    a = 9.81 * (math.sin(math.radians(25.0)) - math.cos(math.radians(25.0)) * math.tan(math.radians(24.9)))
    assert math.isnan(out.figures["time_to_rest_s"])
    assert out.figures["t_end_s"] == pytest.approx(0.2) and np.allclose(out.final_u, a * 0.2, rtol=1e-9)


@pytest.mark.parametrize("angle_deg, release, rest_s", [(23.0, {"shape": "cap", "preset": "small"}, (1.4, 2.0)),
                                                     (20.0, {"shape": "cap", "preset": "small"}, (0.0, 0.7)),
                                                     (23.0, {"shape": "none"}, (0.0, 0.0))])
def test_last_frame_at_t_end_when_output_interval_does_not_divide_it(angle_deg, release, rest_s):
    """stop_at_rest = false: the run's last state is written at t_end also after rest (QA: frames
    0, 0.7, 1.4 for t_end 2.0), and a moving run ends on t_end as well."""
    d = {**SMALL_CAP, "plane": {**SMALL_CAP["plane"], "angle_deg": angle_deg}, "release": release,
         "numerics": {**SMALL_CAP["numerics"], "output_every_s": 0.7, "t_end_s": 2.0, "stop_at_rest": False}}
    res = simulate(scene_from_dict(d))
    assert rest_s[0] <= res.figures["time_to_rest_s"] <= rest_s[1]  # rest in the interval meant
    assert np.allclose(res.movie.time, [0.0, 0.7, 1.4, 2.0])
    assert np.array_equal(res.movie.thickness[-1], res.final_h.astype(res.movie.thickness.dtype))
    if rest_s[1] <= 1.4:
        assert np.array_equal(res.movie.thickness[-1], res.movie.thickness[-2])  # at rest: the same state
    moving = simulate(scene_from_dict({**d, "numerics": {**d["numerics"], "t_end_s": 0.3, "output_every_s": 0.2}}))
    assert np.allclose(moving.movie.time, [0.0, 0.2, 0.3])


def test_fixed_dt_cfl_and_dt_collapse_failures_name_the_cell(monkeypatch):
    """The fixed-dt CFL failure and the step collapse say where, as the other blow-ups do (QA)."""
    import sim.run as run

    # the fastest cell: an analytic wave speed alpha |u| + sqrt((alpha^2 - alpha) u^2 + K g cos h) + sqrt(K g cos h)
    h = np.full((6, 7), 0.01)
    hu = np.zeros_like(h)
    hu[4, 2] = 0.01 * 0.8
    assert run._fastest_cell(h, hu, np.zeros_like(h), np.array([0, 6, 0, 7]), 1.0, 9.81) == (4, 2)
    assert run._fastest_cell(h, hu, np.zeros_like(h), np.array([0, 6, 3, 7]), 1.0, 9.81)[0] == 0  # in the box

    d = {**SMALL_CAP, "plane": {**SMALL_CAP["plane"], "angle_deg": 35.0},
         "numerics": {**SMALL_CAP["numerics"], "dt_s": 3.3e-3, "t_end_s": 2.0}}
    scene = scene_from_dict(d)
    with pytest.raises(SimulationBlowUp) as exc:
        simulate(scene)
    msg, (bj, bi) = str(exc.value), exc.value.cell
    x, y = run.grid(scene)
    assert (f"breaks the CFL condition at t = {exc.value.time_s:.4f} s in cell (row {bj}, column {bi}) at "
            f"x = {x[bi]:.4f} m, y = {y[bj]:.4f} m (wave speed") in msg
    assert 0.0 < exc.value.time_s < 0.2 and abs(y[bj]) < 0.03 and 0.0 < x[bi] < 0.1  # in the sliding cap

    # a collapse at the first step (limit raised): the fastest cell is the cap's top, next to the origin
    monkeypatch.setattr(run, "DT_MIN_S", 1.0)
    with pytest.raises(SimulationBlowUp, match=r"time step collapsed to .* at t = 0\.00000 s in cell "
                                               r"\(row \d+, column \d+\) at x = -?0\.0015 m, y = -?0\.0015 m"):
        simulate(scene_from_dict(SMALL_CAP))


def test_simulate_names_the_filled_part_of_a_measured_release(tmp_path, capsys, monkeypatch):
    # a release file with unmeasured (NaN) cells is filled (sim.scene); `moire simulate` says how
    # much on stderr, with the volume measured and with the fill
    from sim.scene import grid, initial_thickness

    base = load_scene(SCENES / "medium_cap_23deg.toml", ["numerics.dx_m=0.006", "numerics.scheme=godunov"])
    h0 = initial_thickness(base)
    x, y = grid(base)
    X, Y = np.meshgrid(x, y)
    h = np.where(np.hypot(X, Y) < 0.012, np.nan, h0)  # the cap's top unmeasured
    np.save(tmp_path / "h0.npy", h)
    f = tmp_path / "s.toml"
    f.write_text((SCENES / "medium_cap_23deg.toml").read_text())
    out = tmp_path / "o.h5"
    monkeypatch.chdir(tmp_path)  # a release.path given by --set is relative to the working folder
    args = ["simulate", str(f), "--set", 'release.shape="file"', "--set", 'release.path="h0.npy"',
            "--set", "numerics.dx_m=0.006", "--set", "numerics.scheme=godunov", "--set", "numerics.t_end_s=0.05",
            "-o", str(out)]
    assert main(args) == 0
    err = capsys.readouterr().err
    (note,) = [ln for ln in err.splitlines() if "unmeasured (NaN), filled" in ln]
    assert note.startswith(f"moire simulate: note: release file {tmp_path / 'h0.npy'}:")
    measured = float(note.split("volume ")[1].split(" m^3")[0])
    assert measured == pytest.approx(float(np.nansum(h)) * 0.006 ** 2, rel=1e-3)


def test_shipped_dam_break_scene_is_the_similarity_solution_at_its_end():
    """QA round 4 (qa10_sim F2): the shipped scene's 20 cm reservoir left the similarity solution at
    0.24 s (h max 15.4 mm at t_end for 20 mm). Its 50 cm reservoir holds to t_end: the plateau at
    h0 and the profile within the 2 mm grid's L1 error of the validation (0.0085)."""
    from sim.analytic import mangeney_dam_break

    scene = load_scene(SCENES / "mangeney_dam_break.toml", ["numerics.dx_m=2e-3"])
    res = simulate(scene)
    h = res.final_h.mean(axis=0)
    ha = mangeney_dam_break(res.x, scene.numerics.t_end_s, 0.02, math.radians(30.0), math.radians(21.0))
    window = res.x > -0.25
    assert float(h.max()) == pytest.approx(0.02, rel=1e-6)
    assert np.abs(h - ha)[window].sum() / ha[window].sum() < 0.012
