"""Scene files: loading, overrides, presets, geometry and one-line validation."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from moire.movie import InputError, MovieWriter
from sim.scene import (
    CAP_PRESETS, cap_volume, grid, initial_thickness, layer_thickness, load_scene, release_bbox,
    release_thickness_at, scene_from_dict,
)

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def small(**sections):
    """A small valid scene (medium-size domain at a coarse dx) with sections overridden."""
    d = {"plane": {"x_min_m": -0.06, "x_max_m": 0.06, "y_min_m": -0.06, "y_max_m": 0.06},
         "numerics": {"dx_m": 4e-3}}
    for k, v in sections.items():
        d.setdefault(k, {}).update(v)
    return d


@pytest.mark.parametrize("name", ["medium_cap_23deg", "small_cap_on_layer_23deg", "mangeney_dam_break"])
def test_example_scenes_load_and_round_trip(name):
    s = load_scene(SCENES / f"{name}.toml")
    d = s.to_dict()
    json.dumps(d)
    assert scene_from_dict(json.loads(json.dumps(d))) == s


@pytest.mark.parametrize("preset", list(CAP_PRESETS))
def test_cap_presets_density_and_volume(preset):
    s = scene_from_dict(small(release={"preset": preset}, plane={"x_min_m": -0.09, "x_max_m": 0.09,
                                                                 "y_min_m": -0.09, "y_max_m": 0.09},
                              numerics={"dx_m": 1e-3}))
    r = s.release
    assert 1400 < r.bulk_density < 1600
    assert r.bulk_density == pytest.approx(r.mass_kg / cap_volume(r.height_m, r.sphere_radius_m))
    h0 = initial_thickness(s)
    vol = h0.sum() * 1e-6
    assert vol == pytest.approx(cap_volume(r.height_m, r.sphere_radius_m), rel=2e-3)
    assert h0.max() == pytest.approx(r.height_m, abs=2e-4)
    # footprint centred on the origin: symmetric in x and y
    assert np.array_equal(h0, h0[::-1, :]) and np.array_equal(h0, h0[:, ::-1])
    x, y = grid(s)
    assert np.array_equal(y, -y[::-1])
    a = math.sqrt(2 * r.sphere_radius_m * r.height_m - r.height_m ** 2)
    assert release_bbox(s) == pytest.approx((-a, a, -a, a))
    assert release_thickness_at(s, 0.0, 0.0) == pytest.approx(r.height_m)
    assert release_thickness_at(s, a * 1.001, 0.0) == 0.0


def test_own_cap_size_does_not_take_the_presets_mass():
    s = scene_from_dict(small(release={"height_m": 0.01, "sphere_radius_m": 0.05}))
    assert s.release.mass_kg is None and s.release.height_m == 0.01
    s = scene_from_dict(small(release={"height_m": 0.01, "sphere_radius_m": 0.05, "bulk_density": 1500.0}))
    assert s.release.mass_kg == pytest.approx(1500.0 * cap_volume(0.01, 0.05))


def test_grid_cell_centres():
    s = scene_from_dict(small())
    x, y = grid(s)
    assert x.size == 30 and y.size == 30
    assert x[0] == pytest.approx(-0.06 + 2e-3) and x[-1] == pytest.approx(0.06 - 2e-3)


def test_box_release_gate_at_zero():
    s = scene_from_dict(small(release={"shape": "box", "length_m": 0.04, "thickness_m": 0.01},
                              numerics={"dx_m": 2e-3}))
    x, y = grid(s)
    h0 = initial_thickness(s)
    assert release_bbox(s) == pytest.approx((-0.04, 0.0, -0.06, 0.06))  # whole width by default
    inside = (x >= -0.04) & (x <= 0.0)
    assert np.all(h0[:, inside] == 0.01) and np.all(h0[:, ~inside] == 0.0)
    assert h0.sum() * 4e-6 == pytest.approx(0.04 * 0.12 * 0.01)


def test_layer_hstop_and_thickness():
    s = scene_from_dict(small(layer={"thickness": "hstop"}))
    assert layer_thickness(s) == pytest.approx(2.7095e-3, rel=1e-3)
    s2 = scene_from_dict(small(layer={"thickness": 0.002}, release={"shape": "none"}))
    assert np.all(initial_thickness(s2) == 0.002)


def test_overrides(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[plane]\nangle_deg = 25.0\n[numerics]\ndx_m = 1.5e-3\n')
    s = load_scene(f, ["plane.angle_deg=24", "release.preset=small", "numerics.stop_at_rest=false",
                       "model.K=1.29"])
    assert s.plane.angle_deg == 24.0 and s.release.preset == "small" and s.release.height_m == 0.021
    assert s.numerics.stop_at_rest is False and s.model.K == 1.29


def test_file_release_npy_and_movie(tmp_path):
    base = scene_from_dict(small(release={"shape": "none"}))
    x, y = grid(base)
    h = np.where((np.abs(x[None, :]) < 0.03) & (np.abs(y[:, None]) < 0.03), 0.01, 0.0)
    np.save(tmp_path / "h0.npy", h)
    s = scene_from_dict(small(release={"shape": "file", "path": "h0.npy"}), base_dir=tmp_path)
    assert np.array_equal(initial_thickness(s), h)
    assert release_thickness_at(s, 0.0, 0.0) == pytest.approx(0.01)
    with MovieWriter(tmp_path / "m.h5", x, y, kind="simulation", angle_deg=23.0) as w:
        w.append(0.0, np.zeros_like(h))
        w.append(0.1, h)
    s2 = scene_from_dict(small(release={"shape": "file", "path": str(tmp_path / "m.h5"), "frame": 1}))
    assert np.allclose(initial_thickness(s2), h, atol=1e-7)


@pytest.mark.parametrize("d, words", [
    (small(plane={"angel_deg": 23.0}), ["plane.angel_deg", "angle_deg"]),
    (small(numerics={"dx": 1e-3}), ["numerics.dx", "dx_m"]),
    ({"planes": {}}, ["planes", "plane"]),
    (small(numerics={"dx_m": -1e-3}), ["dx_m", "> 0"]),
    (small(numerics={"dx_m": 0.0}), ["dx_m"]),
    (small(plane={"angle_deg": 90.0}), ["angle_deg", "[0, 90)"]),
    (small(plane={"angle_deg": -1.0}), ["angle_deg"]),
    (small(release={"preset": "medum"}), ["preset", "medium"]),
    (small(plane={"x_max_m": 0.032}), ["outside the domain"]),
    (small(numerics={"dx_m": 12e-3}), ["too coarse", "cells across"]),
    (small(plane={"x_max_m": 0.061}), ["whole number of cells", "x_max_m = 0.06"]),
    (small(numerics={"dt_s": 0.05}), ["dt_s", "CFL"]),
    (small(release={"shape": "box", "length_m": 0.04}), ["thickness_m"]),
    (small(release={"height_m": -0.01}), ["height_m", "> 0"]),
    (small(layer={"thickness": -1e-3}), ["layer.thickness"]),
    (small(layer={"thickness": "hstp"}), ["hstop"]),
    (small(material={"friction": "coulom"}), ["coulomb"]),
    (small(numerics={"boundary_x": "wall"}), ["boundary_x"]),
    (small(plane={"angle_deg": "steep"}), ["angle_deg", "number"]),
])
def test_bad_input_one_line(d, words):
    with pytest.raises(InputError) as e:
        scene_from_dict(d)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_fixed_dt_within_cfl_accepted():
    s = scene_from_dict(small(numerics={"dt_s": 5e-4}))
    assert s.numerics.dt_s == 5e-4


def test_missing_and_bad_files(tmp_path):
    with pytest.raises(InputError):
        load_scene(tmp_path / "nope.toml")
    f = tmp_path / "bad.toml"
    f.write_text("[plane\nangle = ")
    with pytest.raises(InputError) as e:
        load_scene(f)
    assert "\n" not in str(e.value)
    with pytest.raises(InputError):
        load_scene(SCENES / "medium_cap_23deg.toml", ["plane.angle_deg"])
    with pytest.raises(InputError, match="planee"):
        load_scene(SCENES / "medium_cap_23deg.toml", ["planee.angle_deg=3"])
    with pytest.raises(InputError, match="not found"):
        scene_from_dict(small(release={"shape": "file", "path": "x.npy"}), base_dir=tmp_path)
    np.save(tmp_path / "wrong.npy", np.zeros((3, 3)))
    with pytest.raises(InputError, match="shape"):
        scene_from_dict(small(release={"shape": "file", "path": "wrong.npy"}), base_dir=tmp_path)
    # a file release must be resolved like a cap or a box, and hold real thicknesses
    base = scene_from_dict(small(release={"shape": "none"}))
    x, y = grid(base)
    for n, ok in ((9, False), (10, True)):  # cells across (along x; 12 along y)
        h = np.zeros((y.size, x.size))
        h[9:21, 10:10 + n] = 0.01
        np.save(tmp_path / "narrow.npy", h)
        d = small(release={"shape": "file", "path": "narrow.npy"})
        if ok:
            scene_from_dict(d, base_dir=tmp_path)
        else:
            with pytest.raises(InputError, match="9 cells across"):
                scene_from_dict(d, base_dir=tmp_path)
    np.save(tmp_path / "complex.npy", h.astype(np.complex128))
    with pytest.raises(InputError, match="complex128"):
        scene_from_dict(small(release={"shape": "file", "path": "complex.npy"}), base_dir=tmp_path)
    empty = tmp_path / "empty.toml"
    empty.write_text("\n  \n")
    with pytest.raises(InputError, match="empty"):
        load_scene(empty)
    empty.write_text("# all defaults\n")
    assert load_scene(empty).release.preset == "medium"


def test_resolved_release_keeps_only_the_keys_of_its_shape():
    box = small(release={"shape": "box", "length_m": 0.05, "thickness_m": 0.01, "width_m": 0.045})
    cap = scene_from_dict({**box, "release": {**box["release"], "shape": "cap"}})
    assert cap.release.preset == "medium" and cap.release.height_m > 0
    assert cap.release.length_m is None and cap.release.thickness_m is None and cap.release.width_m is None
    rel = scene_from_dict(box).release
    assert (rel.length_m, rel.thickness_m, rel.width_m) == (0.05, 0.01, 0.045)
    assert rel.preset is None and rel.height_m is None and rel.path is None


@pytest.mark.parametrize("length,width", [(0.0413, 0.0517), (0.04, 0.05), (0.041, 0.051)])
def test_box_release_holds_its_volume_wherever_its_faces_fall(length, width):
    # QA: sampled at cell centres, a box whose faces fell between centres (or on them: 41 cells for
    # 40) started with 2.5-3.8 % too much mass; the cells now hold the box's mean over them
    s = scene_from_dict(small(release={"shape": "box", "length_m": length, "thickness_m": 0.01, "width_m": width},
                              numerics={"dx_m": 2e-3}))
    h0 = initial_thickness(s)
    assert h0.sum() * 4e-6 == pytest.approx(length * width * 0.01, rel=1e-12)
    assert np.array_equal(h0, h0[::-1])  # y -> -y symmetric to the bit
    assert h0.max() == 0.01 and h0.min() == 0.0


def test_movie_frame_release_keeps_the_frame_volume_on_any_grid(tmp_path):
    """A movie frame's release is the cell means of its pixels: the volume inside the domain is
    the frame's to round-off on cells coarser and finer than its pixels (point sampling missed
    a ridge narrower than a cell, +14 % at 3 mm here), and a ridge along y keeps y -> -y symmetry."""
    from moire.movie import MovieWriter
    from sim.scene import grid, initial_thickness, scene_from_dict

    ps = 0.6e-3
    xs = np.arange(-0.10, 0.34, ps) + ps / 2
    ys = (np.arange(-0.12, 0.12, ps) + ps / 2)[::-1]  # rows from +y to -y, as a camera may store them
    X, Y = np.meshgrid(xs, ys)
    r2 = (X - 0.05) ** 2 + Y ** 2
    h = np.where(r2 < 0.05 ** 2, 0.004 * np.sqrt(np.clip(1 - r2 / 0.05 ** 2, 0, None)), 0.0)
    h += np.where((np.abs(X - 0.2) < 0.0008) & (np.abs(Y) < 0.05), 0.002, 0.0)  # 1.6 mm wide
    h = h.astype(np.float32)
    with MovieWriter(tmp_path / "rel.h5", xs, ys, kind="experiment", angle_deg=23.0, parameters={}) as w:
        w.append(0.0, h)
    inside = (xs > -0.1) & (xs < 0.32)
    volume = float(h.astype(np.float64)[np.abs(ys) < 0.105][:, inside].sum()) * ps * ps
    for dx in (3e-3, 1.5e-3, 0.7e-3):
        scene = scene_from_dict({
            "plane": {"angle_deg": 23.0, "x_min_m": -0.1, "x_max_m": 0.32, "y_min_m": -0.105, "y_max_m": 0.105},
            "release": {"shape": "file", "path": str(tmp_path / "rel.h5")}, "numerics": {"dx_m": dx}})
        h0 = initial_thickness(scene)
        assert h0.sum() * dx * dx == pytest.approx(volume, rel=1e-12)
        x, _ = grid(scene)
        ridge = h0[:, (x > 0.19) & (x < 0.21)].sum(axis=1) * dx  # the ridge's cross-section, m^2
        assert ridge.max() == pytest.approx(0.002 * ps * np.count_nonzero(np.abs(xs - 0.2) < 0.0008), rel=1e-6)
        np.testing.assert_allclose(h0, h0[::-1], rtol=0, atol=1e-12 * h0.max())


def test_frame_cell_means_marks_cells_over_unmeasured_pixels():
    """A cell overlapping a NaN pixel is NaN (then filled with the rule of fill_unmeasured); the
    others are the overlap-weighted means, and the plane beyond the frame counts as bare."""
    from sim.scene import frame_cell_means

    xs = np.arange(8) * 1.0 + 0.5  # pixels of 1 m on [0, 8]
    ys = np.arange(4) * 1.0 + 0.5
    src = np.tile(np.arange(8, dtype=float), (4, 1))
    src[1, 5] = np.nan
    x = np.array([1.0, 3.0, 5.0, 7.0, 9.0])  # cells of 2 m; the last one half beyond the frame
    y = np.array([1.0, 3.0])
    h = frame_cell_means(src, xs, ys, x, y, 2.0)
    assert np.isnan(h[0, 2]) and np.isfinite(h[1, 2])
    np.testing.assert_allclose(h[:, :2], [[0.5, 2.5], [0.5, 2.5]])
    assert h[1, 2] == pytest.approx(4.5) and h[0, 3] == pytest.approx(6.5)
    assert h[0, 4] == pytest.approx(0.0)  # pixels 8.. do not exist: bare plane
    x2 = np.array([8.0])  # a cell straddling the frame's edge: half of pixel 7, half bare plane
    assert frame_cell_means(src, xs, ys, x2, y, 1.0)[0, 0] == pytest.approx(3.5)
