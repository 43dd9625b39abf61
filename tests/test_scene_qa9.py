"""Scene QA round 3 (qa9): file releases with unmeasured pixels, mass outside the domain, unit guards."""

import math

import numpy as np
import pytest

from moire.movie import InputError, MovieWriter
from sim.scene import (
    FILL_MAX_VOLUME_SHARE, cap_volume, fill_unmeasured, grid, initial_thickness, release_notes, scene_from_dict,
)

R, H = 0.06, 0.031  # the paper's medium cap
A = math.sqrt(2 * R * H - H * H)  # its footprint radius, 52.5 mm
V = cap_volume(H, R)


def cap(X, Y):
    return np.maximum(np.sqrt(np.maximum(R * R - X * X - Y * Y, 0.0)) - (R - H), 0.0)


def scene_dict(**release):
    """The medium cap's domain at 3 mm cells (80 x 80), a file release."""
    return {"plane": {"x_min_m": -0.12, "x_max_m": 0.12, "y_min_m": -0.12, "y_max_m": 0.12},
            "release": {"shape": "file", **release}, "numerics": {"dx_m": 3e-3}}


def measured_movie(path, nan_rings=((0.040, 0.0455),), nan_top=0.01, dx=1e-3, valid_only=False):
    """A measured-looking release movie of the medium cap on a 1 mm camera grid: NaN (valid 0) on
    the steep flanks and on a square top, as fringe analysis loses them on a fresh release."""
    x = np.arange(-0.1 + dx / 2, 0.1, dx)
    Y, X = np.meshgrid(x, x, indexing="ij")
    h = cap(X, Y)
    r = np.hypot(X, Y)
    lost = np.zeros(h.shape, bool)
    for r0, r1 in nan_rings:
        lost |= (r > r0) & (r < r1)
    lost |= (np.abs(X) < nan_top) & (np.abs(Y) < nan_top)
    # valid_only: the pixels keep a (wrong) value and only `valid` says they were not trusted
    hh = np.where(lost, 0.0 if valid_only else np.nan, h).astype(np.float32)
    with MovieWriter(path, x, x, kind="experiment", angle_deg=23.0, fields=("valid",)) as w:
        w.append(0.0, hh, valid=(~lost).astype(np.uint8))
    return h.sum() * dx * dx, lost


@pytest.mark.parametrize("valid_only", [False, True])
def test_movie_release_fills_unmeasured_flanks_instead_of_bare_plane(tmp_path, valid_only):
    # F1: the NaN flanks and top were taken for bare plane: -21 % of the volume, exit 0, no word
    clean_vol, _ = measured_movie(tmp_path / "clean.h5", nan_rings=(), nan_top=0.0)
    measured_movie(tmp_path / "m.h5", valid_only=valid_only)
    s0 = scene_from_dict(scene_dict(path=str(tmp_path / "clean.h5")))
    s = scene_from_dict(scene_dict(path=str(tmp_path / "m.h5")))
    v0 = initial_thickness(s0).sum() * 9e-6
    v = initial_thickness(s).sum() * 9e-6
    assert v0 == pytest.approx(V, rel=5e-3)
    assert v == pytest.approx(v0, rel=5e-3)  # was 0.79 v0 (NaN read as 0)
    info = s.to_dict()["release"]
    assert 0.15 < info["file_unmeasured_fraction"] < 0.45
    assert info["file_volume_m3"] == pytest.approx(v, rel=1e-12)
    assert info["file_measured_volume_m3"] < 0.85 * v  # what was measured before the fill
    assert 0.15 < info["file_filled_volume_share"] < FILL_MAX_VOLUME_SHARE
    (note,) = release_notes(s)
    assert "unmeasured" in note and "filled" in note and "\n" not in note
    assert release_notes(s0) == [] and s0.to_dict()["release"]["file_unmeasured_fraction"] == 0.0
    # the resolved scene rebuilds the same scene (the derived keys are recomputed, not read)
    assert scene_from_dict(s.to_dict()) == s


def test_npy_release_takes_the_same_rule_as_a_movie(tmp_path):
    # F1: a NaN in an .npy was refused while the same NaN in a movie became bare plane
    base = scene_from_dict(scene_dict(path="h.npy") | {"release": {"shape": "none"}})
    x, y = grid(base)
    X, Y = np.meshgrid(x, y)
    h = cap(X, Y)
    np.save(tmp_path / "clean.npy", h)
    hn = h.copy()
    r = np.hypot(X, Y)
    hn[(r > 0.040) & (r < 0.046)] = np.nan
    np.save(tmp_path / "h.npy", hn)
    s = scene_from_dict(scene_dict(path="h.npy"), base_dir=tmp_path)
    h0 = initial_thickness(s)
    assert np.all(np.isfinite(h0)) and h0.min() >= 0.0
    assert h0.sum() == pytest.approx(h.sum(), rel=1e-2)
    assert np.array_equal(h0[np.isfinite(hn)], hn[np.isfinite(hn)])  # measured cells untouched
    assert s.to_dict()["release"]["file_unmeasured_fraction"] > 0.1


def test_release_mostly_unmeasured_is_refused(tmp_path):
    # only the top 25 mm measured: the fill would hold more than half the volume
    measured_movie(tmp_path / "m.h5", nan_rings=((0.025, 0.06),), nan_top=0.0)
    with pytest.raises(InputError) as e:
        scene_from_dict(scene_dict(path=str(tmp_path / "m.h5")))
    msg = str(e.value)
    assert "\n" not in msg and "unmeasured" in msg and "% of its volume" in msg


def test_fill_unmeasured_regions_on_bare_plane_and_nothing_to_fill():
    h = np.zeros((40, 40))
    h[10:30, 10:30] = 0.01
    h[12:18, 12:18] = np.nan  # inside the mass: filled with the mass's thickness
    h[35:38, 2:5] = np.nan  # surrounded by bare plane: bare plane
    f, info = fill_unmeasured(h)
    assert np.allclose(f[12:18, 12:18], 0.01, rtol=1e-6)
    assert np.all(f[35:38, 2:5] == 0.0)
    assert info["unmeasured_cells"] == 36 and info["bare_cells"] == 9
    assert info["filled_sum"] == pytest.approx(400 * 0.01, rel=1e-6)
    assert info["footprint_fraction"] == pytest.approx(36 / 400)
    g, info2 = fill_unmeasured(np.nan_to_num(h))
    assert info2["unmeasured_cells"] == 0 and info2["filled_share"] == 0.0


def test_movie_release_with_mass_outside_the_domain_is_refused(tmp_path):
    # F2: the 0.5 mm movie of the medium cap (x -52.5..52.5 mm) in a domain from x = -0.03 was cut
    # to 0.90 of its volume without a word; a cap across the edge is refused
    measured_movie(tmp_path / "m.h5", nan_rings=(), nan_top=0.0)
    cut = scene_dict(path=str(tmp_path / "m.h5"))
    cut["plane"].update(x_min_m=-0.03, x_max_m=0.21)
    with pytest.raises(InputError) as e:
        scene_from_dict(cut)
    msg = str(e.value)
    assert "outside the domain" in msg and "\n" not in msg
    share = float(msg.split(": ")[1].split(" %")[0]) / 100
    x = np.arange(-0.1 + 5e-4, 0.1, 1e-3)
    Y, X = np.meshgrid(x, x, indexing="ij")
    h = cap(X, Y)
    assert share == pytest.approx(h[:, x < -0.03].sum() / h.sum(), rel=1e-2)  # 0.099 of the volume
    with pytest.raises(InputError, match="outside the domain"):
        scene_from_dict(scene_dict(shape="cap", preset="medium", path=None) | {"plane": cut["plane"]})
    # a domain that holds the mass, edge to edge of the footprint (the pixels there hold 0)
    fits = scene_dict(path=str(tmp_path / "m.h5"))
    fits["plane"].update(x_min_m=-0.054, x_max_m=0.21)
    s = scene_from_dict(fits)
    assert initial_thickness(s).sum() * 9e-6 == pytest.approx(V, rel=5e-3)


SMALL_PLANE = {"x_min_m": -0.06, "x_max_m": 0.24, "y_min_m": -0.06, "y_max_m": 0.06}  # QA's 0.30 x 0.12 m


@pytest.mark.parametrize("sections, name", [
    ({"layer": {"thickness": 2.7}}, "layer.thickness = 2.7 m"),  # mm for m: was a 2.7 m layer, exit 0
    ({"layer": {"thickness": 0.2}}, "layer.thickness = 0.2 m"),  # thicker than half the plane is long
    ({"release": {"shape": "box", "length_m": 0.03, "width_m": 0.06, "thickness_m": 20.0}},
     "release.thickness_m = 20 m"),
    ({"release": {"preset": None, "height_m": 21.0, "sphere_radius_m": 37.0}}, "release.height_m = 21 m"),
])
def test_thickness_in_mm_for_m_is_refused(sections, name):
    d = {"plane": dict(SMALL_PLANE), "numerics": {"dx_m": 3e-3}, **sections}
    with pytest.raises(InputError) as e:
        scene_from_dict(d)
    msg = str(e.value)
    assert name in msg and "thicknesses are in m" in msg and "\n" not in msg, msg
    assert "at most 0.15 m" in msg  # half the 0.30 m plane


def test_npy_release_in_mm_is_refused(tmp_path):
    # F3: the medium cap saved in mm ran as a 31 m cap of 0.150 m^3, exit 0
    base = scene_from_dict(scene_dict(path="h.npy") | {"release": {"shape": "none"}})
    x, y = grid(base)
    X, Y = np.meshgrid(x, y)
    np.save(tmp_path / "mm.npy", cap(X, Y) * 1e3)
    with pytest.raises(InputError, match=r"thickest cell .* 31 m .*thicknesses are in m"):
        scene_from_dict(scene_dict(path="mm.npy"), base_dir=tmp_path)
    np.save(tmp_path / "m.npy", cap(X, Y))
    assert initial_thickness(scene_from_dict(scene_dict(path="m.npy"), base_dir=tmp_path)).max() == pytest.approx(
        H, rel=1e-2)


@pytest.mark.parametrize("release, words", [
    ({"preset": "small", "mass_kg": 62.0}, ["mass_kg = 62 kg", "1.492e+06 kg/m^3", "mass is in kg"]),
    ({"preset": "small", "bulk_density": 1.5}, ["bulk_density = 1.5 kg/m^3", "mass is in kg"]),
])
def test_mass_in_g_and_density_in_g_per_cm3_are_refused(release, words):
    with pytest.raises(InputError) as e:
        scene_from_dict({"plane": dict(SMALL_PLANE), "numerics": {"dx_m": 3e-3}, "release": release})
    msg = str(e.value)
    for w in words:
        assert w in msg, msg


def test_plausible_scenes_still_load():
    from pathlib import Path

    from sim.scene import load_scene

    scenes = Path(__file__).resolve().parent.parent / "scenes"
    dam = load_scene(scenes / "mangeney_dam_break.toml")  # 2 cm on a 1 cm wide strip: the longer side counts
    assert dam.release.thickness_m == 0.02
    for preset in ("small", "medium", "large"):
        s = load_scene(scenes / "medium_cap_23deg.toml", [f"release.preset={preset}"])
        assert 1400 < s.release.bulk_density < 1600
    # the tightest domain a large cap fits in (16 cm for its 14.3 cm footprint, 4 cm high)
    s = scene_from_dict({"plane": {"x_min_m": -0.08, "x_max_m": 0.08, "y_min_m": -0.08, "y_max_m": 0.08},
                         "release": {"preset": "large"}, "numerics": {"dx_m": 2e-3}})
    assert s.release.height_m == 0.04
    # light and heavy granular materials
    for rho in (15.0, 7800.0 * 0.6):
        assert scene_from_dict({"release": {"preset": "small", "bulk_density": rho},
                                "numerics": {"dx_m": 6e-3}}).release.bulk_density == rho
    assert scene_from_dict({"plane": dict(SMALL_PLANE), "numerics": {"dx_m": 3e-3},
                            "layer": {"thickness": 0.1}}).layer.thickness == 0.1


def test_periodic_layer_is_one_period_of_an_unbounded_layer():
    # a periodic 16 mm cell holds a 16 mm layer (steady-flow tests); 1 m stays the bound
    d = {"plane": {"x_min_m": 0.0, "x_max_m": 0.016, "y_min_m": 0.0, "y_max_m": 0.016}, "release": {"shape": "none"},
         "layer": {"thickness": 0.016}, "numerics": {"dx_m": 2e-3, "boundary_x": "periodic", "boundary_y": "periodic"}}
    assert scene_from_dict(d).layer.thickness == 0.016
    d["layer"]["thickness"] = 2.7
    with pytest.raises(InputError, match="at most 1 m: 1 m\\): thicknesses are in m"):
        scene_from_dict(d)
    d["layer"]["thickness"] = 0.016
    d["numerics"].update(boundary_x="open", boundary_y="open")
    with pytest.raises(InputError, match="half the domain's 0.016 m"):
        scene_from_dict(d)


@pytest.mark.parametrize("dx, axis, extent", [(3.0, "x", "0.3"), (0.5, "x", "0.3"), (0.15, "y", "0.12")])
def test_dx_larger_than_the_domain_says_dx_is_in_m(dx, axis, extent):
    # F4: dx_m = 0.5 on the 0.30 m plane got "use x_max_m = 0.44 or 0.44" (both bounds one cell)
    with pytest.raises(InputError) as e:
        scene_from_dict({"plane": dict(SMALL_PLANE), "numerics": {"dx_m": dx}})
    msg = str(e.value)
    assert msg == f"dx_m = {dx:g} is larger than the domain ({extent} m along {axis}): dx_m is in m"


def test_domain_off_the_cell_grid_still_gets_two_distinct_bounds():
    with pytest.raises(InputError) as e:
        scene_from_dict({"plane": dict(SMALL_PLANE, x_max_m=0.2405), "numerics": {"dx_m": 3e-3}})
    assert "use x_max_m = 0.24 or 0.243" in str(e.value)
    with pytest.raises(InputError) as e:  # between one and two cells
        scene_from_dict({"plane": dict(SMALL_PLANE), "numerics": {"dx_m": 0.2}, "release": {"shape": "none"}})
    assert "use x_max_m = 0.14 or 0.34" in str(e.value)


@pytest.mark.parametrize("preset", ["small", "medium", "large"])
@pytest.mark.parametrize("cells_across, shift", [(10.0, 0.0), (10.0, 0.37), (10.5, 0.5), (14.0, 0.1)])
def test_cap_cells_hold_its_volume_at_coarse_grids(preset, cells_across, shift):
    # F6: sampled at the centres the small cap was -0.55 % off at 6 mm and +0.48 % at 10.5 cells
    # across (up to -1.3 % with the grid shifted by half a cell); cell means: within 0.005 %
    from sim.scene import CAP_PRESETS

    p = CAP_PRESETS[preset]
    Hc, Rc = p["height_m"], p["sphere_radius_m"]
    a = math.sqrt(2 * Rc * Hc - Hc * Hc)
    dx = 2 * a / cells_across
    n = math.ceil(1.2 * a / dx)
    lo = -(n + shift) * dx
    d = {"plane": {"x_min_m": lo, "x_max_m": lo + (2 * n + 1) * dx, "y_min_m": -n * dx, "y_max_m": n * dx},
         "release": {"preset": preset}, "numerics": {"dx_m": dx}}
    s = scene_from_dict(d)
    h0 = initial_thickness(s)
    assert h0.sum() * dx * dx == pytest.approx(cap_volume(Hc, Rc), rel=5e-5)
    assert np.array_equal(h0, h0[::-1, :])  # y -> -y to the last bit
    assert 0.9 * Hc < h0.max() <= Hc


def test_cap_cell_means_keep_every_symmetry_of_a_centred_square_grid():
    s = scene_from_dict({"plane": {"x_min_m": -0.09, "x_max_m": 0.09, "y_min_m": -0.09, "y_max_m": 0.09},
                         "release": {"preset": "medium"}, "numerics": {"dx_m": 3e-3}})
    h0 = initial_thickness(s)
    assert np.array_equal(h0, h0[::-1, :]) and np.array_equal(h0, h0[:, ::-1]) and np.array_equal(h0, h0.T)
    assert h0.sum() * 9e-6 == pytest.approx(V, rel=1e-5)
    # the mean of a cell wholly inside the footprint is below the centre value (a concave cap)
    x, y = grid(s)
    centre = cap(x[None, :], y[:, None])
    inner = centre > 0.2 * H
    assert np.all(h0[inner] < centre[inner]) and np.all(h0[inner] > centre[inner] - 1e-4)


def test_cap_rim_holds_no_sliver_cells():
    # cell means alone leave cells of 1e-7 m at the rim, next to cells a thousand times thicker,
    # which the finite-volume pressure sets moving on a pile far below threshold
    s = scene_from_dict({"plane": {"angle_deg": 0.0, "x_min_m": -0.1, "x_max_m": 0.1, "y_min_m": -0.1, "y_max_m": 0.1},
                         "release": {"preset": None, "height_m": 0.005, "sphere_radius_m": 0.5},
                         "numerics": {"dx_m": 2e-3}})
    h0 = initial_thickness(s)
    x, y = grid(s)
    a = math.sqrt(2 * 0.5 * 0.005 - 0.005 ** 2)
    inside = np.hypot(x[None, :], y[:, None]) < a
    assert np.array_equal(h0 > 0, inside)  # the footprint of centre sampling
    assert h0.sum() * 4e-6 == pytest.approx(cap_volume(0.005, 0.5), rel=1e-5)
    assert h0[inside].min() > 1e-5  # the thinnest rim cell: 4.6e-5 m, 1 % of the top (cell means alone: 8.6e-8 m)


def noisy_movie(path, sigma=5e-5, spike=None, dx=1e-3):
    """The medium cap with measurement noise everywhere (std sigma, bounded at 6 sigma) and NaN flanks."""
    x = np.arange(-0.1 + dx / 2, 0.1, dx)
    Y, X = np.meshgrid(x, x, indexing="ij")
    rng = np.random.default_rng(7)
    h = cap(X, Y) + np.clip(rng.normal(0.0, sigma, X.shape), -6 * sigma, 6 * sigma)
    r = np.hypot(X, Y)
    lost = (r > 0.040) & (r < 0.0455)
    if spike is not None:
        h[150, 30] = spike
    hh = np.where(lost, np.nan, h).astype(np.float32)
    with MovieWriter(path, x, x, kind="experiment", angle_deg=23.0, fields=("valid",)) as w:
        w.append(0.0, hh, valid=(~lost).astype(np.uint8))
    return x


def test_a_measured_frame_with_noise_about_the_bare_plane_is_a_release(tmp_path):
    # F8: every frame of a measured movie was refused ("holds negative or non-finite thickness"):
    # its noise about the bare plane is negative in a third of the pixels
    noisy_movie(tmp_path / "m.h5")
    s = scene_from_dict(scene_dict(path=str(tmp_path / "m.h5")))
    h0 = initial_thickness(s)
    assert h0.min() == 0.0
    info = s.to_dict()["release"]
    assert info["file_negative_cells"] > 0.2 * h0.size
    # each 3 mm cell is the mean of 3 x 3 pixels of 1 mm: the noise's std there is sigma / 3
    assert -6 * 5e-5 / 3 <= info["file_negative_min_m"] < -2 * 5e-5 / 3
    # the cap plus the positive half of the noise: (sigma / 3) / sqrt(2 pi) per cell
    noise = (h0.size - np.count_nonzero(h0 > 1e-3)) * 9e-6 * 5e-5 / 3 / math.sqrt(2 * math.pi)
    assert V < h0.sum() * 9e-6 < V + 1.2 * noise + 5e-3 * V
    # the NaN flanks were filled, not left to the noise: the mass is the one touching the cap
    assert 0.1 < info["file_unmeasured_fraction"] < 0.3
    notes = release_notes(s)
    assert len(notes) == 2 and "below 0" in notes[0] and "mm" in notes[0] and "filled" in notes[1]


def test_a_thickness_far_below_zero_is_refused_with_its_place(tmp_path):
    x = noisy_movie(tmp_path / "m.h5", spike=-5e-3)
    with pytest.raises(InputError) as e:
        scene_from_dict(scene_dict(path=str(tmp_path / "m.h5")))
    msg = str(e.value)
    assert "below -0.001 m" in msg and "\n" not in msg
    assert "-0.005 m at x = " in msg  # the spike's pixel (row 150, column 30), on the movie's own grid
    assert float(msg.split("at x = ")[1].split(",")[0]) == pytest.approx(x[30], abs=1e-6)
    assert float(msg.split("y = ")[1].split(" m")[0]) == pytest.approx(x[150], abs=1e-6)
    base = scene_from_dict(scene_dict(path="h.npy") | {"release": {"shape": "none"}})
    gx, gy = grid(base)
    h = cap(*np.meshgrid(gx, gy))
    h[10, 70] = -2e-3
    np.save(tmp_path / "h.npy", h)
    with pytest.raises(InputError, match=f"-0.002 m at x = {gx[70]:.4g}, y = {gy[10]:.4g} m"):
        scene_from_dict(scene_dict(path="h.npy"), base_dir=tmp_path)
    h[10, 70] = -2e-4  # noise: clipped
    np.save(tmp_path / "h.npy", h)
    s = scene_from_dict(scene_dict(path="h.npy"), base_dir=tmp_path)
    assert initial_thickness(s)[10, 70] == 0.0 and s.to_dict()["release"]["file_negative_cells"] == 1


@pytest.mark.parametrize("num, words", [
    ({"output_every_s": 1e-8, "t_end_s": 1e-3}, ["output_every_s = 1e-08 s is below the smallest step"]),
    ({"output_every_s": 1e-4, "t_end_s": 20.0}, ["2e+05 frames of 100 x 40 cells", "more than 1e+05 frames"]),
])
def test_an_output_interval_asking_for_too_many_frames_is_refused(num, words):
    # F7: output_every_s = 1e-8 ran on, writing 179 MB for a 1 ms run, until killed
    with pytest.raises(InputError) as e:
        scene_from_dict({"plane": dict(SMALL_PLANE), "numerics": {"dx_m": 3e-3, **num}})
    for w in words:
        assert w in str(e.value), str(e.value)
    s = scene_from_dict({"plane": dict(SMALL_PLANE), "numerics": {"dx_m": 3e-3, "output_every_s": 1e-3,
                                                                  "t_end_s": 20.0}})
    assert s.numerics.output_every_s == 1e-3  # 20001 frames: allowed
    with pytest.raises(InputError, match="GB before compression"):  # 2e4 frames of 6.6e5 cells: 1.6e11 bytes
        scene_from_dict({"plane": {"x_min_m": -0.12, "x_max_m": 0.72, "y_min_m": -0.21, "y_max_m": 0.21},
                         "numerics": {"dx_m": 0.75e-3, "output_every_s": 1e-3, "t_end_s": 20.0}})


def test_a_frame_given_for_an_npy_release_is_refused(tmp_path):
    base = scene_from_dict(scene_dict(path="h.npy") | {"release": {"shape": "none"}})
    gx, gy = grid(base)
    np.save(tmp_path / "h.npy", cap(*np.meshgrid(gx, gy)))
    with pytest.raises(InputError, match="release.frame = 3 picks a frame of a thickness movie"):
        scene_from_dict(scene_dict(path="h.npy", frame=3), base_dir=tmp_path)


def test_hstop_below_delta1_says_every_layer_is_static():
    with pytest.raises(InputError) as e:
        scene_from_dict({"plane": {"angle_deg": 20.0}, "layer": {"thickness": "hstop"}, "numerics": {"dx_m": 6e-3}})
    assert "is inf: every layer is static at this angle" in str(e.value)


def test_noise_outside_the_domain_is_no_mass_outside(tmp_path):
    # a camera field (-0.1..0.1 m) wider than the domain along y, the cap inside: its noise beyond
    # the domain (about 0.6 % of the cap's volume in positive noise) is not mass cut off
    noisy_movie(tmp_path / "m.h5")
    d = scene_dict(path=str(tmp_path / "m.h5"))
    d["plane"].update(y_min_m=-0.06, y_max_m=0.06)
    s = scene_from_dict(d)
    assert initial_thickness(s).sum() * 9e-6 == pytest.approx(V, rel=2e-2)
    d["plane"].update(y_min_m=-0.03, y_max_m=0.03)  # the cap itself cut: refused
    with pytest.raises(InputError, match="outside the domain"):
        scene_from_dict(d)
