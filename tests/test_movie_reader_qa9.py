"""moire.movie's reader: QA round 3 (qa9_compare.md F4, F6): the datasets' units, malformed files."""

import h5py
import numpy as np
import pytest

from moire.cli import main
from moire.movie import InputError, ThicknessMovie, iter_frames, movie_info, read_movie

DX = 1e-3
X = -0.02 + (np.arange(60) + 0.5) * DX
Y = -0.015 + (np.arange(30) + 0.5) * DX
T = np.array([0.0, 0.1, 0.2])


def frames():
    XX, YY = np.meshgrid(X, Y)
    return np.stack([np.clip(3e-3 - 3 * ((XX - 0.01 * t) ** 2 + YY ** 2), 0, None) for t in T]).astype(np.float32)


def hand(path, *, units=None, scale=None, attrs=None, group=None):
    """A movie written by hand (another tool's export): ``scale[name]`` multiplies a dataset's values,
    ``units[name]`` sets its units attribute, ``group`` makes that name a group."""
    scale, units = scale or {}, units or {}
    data = {"thickness": frames(), "time": T, "x": X, "y": Y}
    with h5py.File(path, "w") as f:
        f.attrs["kind"] = "experiment"
        f.attrs["angle_deg"] = 23.0
        for k, v in (attrs or {}).items():
            f.attrs[k] = v
        for k, v in data.items():
            if k == group:
                f.create_group(k)
                continue
            d = f.create_dataset(k, data=(v * scale.get(k, 1)).astype(v.dtype))
            if k in units:
                d.attrs["units"] = units[k]
    return path


def test_dataset_units_are_converted_to_si(tmp_path):
    """QA F4: a thickness in mm with units = "mm" was read as metres (max 2.29 m, exit 0); x, y in mm
    were refused as not overlapping, a time in ms accepted with one matched frame."""
    ref = read_movie(hand(tmp_path / "si.h5", units={"thickness": "m", "time": "s", "x": "m", "y": "m"}))
    cases = {
        "mm": ({"thickness": 1e3, "x": 1e3, "y": 1e3, "time": 1e3}, {"thickness": "mm", "x": "mm", "y": "mm", "time": "ms"}),
        "cm": ({"thickness": 1e2, "x": 1e2, "y": 1e2}, {"thickness": "cm", "x": "cm", "y": "cm", "time": "seconds"}),
        "um": ({"thickness": 1e6}, {"thickness": "um", "x": "metre", "y": "m"}),
        "µm": ({"thickness": 1e6}, {"thickness": "\u00b5m"}),
    }
    for name, (scale, units) in cases.items():
        m = read_movie(hand(tmp_path / f"{name}.h5", scale=scale, units=units))
        np.testing.assert_allclose(m.thickness, ref.thickness, rtol=1e-6, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(m.time, ref.time, rtol=1e-12, atol=1e-15, err_msg=name)
        np.testing.assert_allclose(m.x, ref.x, rtol=1e-12, err_msg=name)
        np.testing.assert_allclose(m.y, ref.y, rtol=1e-12, err_msg=name)
        assert float(np.nanmax(m.thickness)) == pytest.approx(2.9985e-3, rel=1e-6)  # metres, not mm
        (t0, h0), = list(iter_frames(tmp_path / f"{name}.h5"))[:1]
        assert t0 == 0.0 and float(h0.max()) == pytest.approx(2.9985e-3, rel=1e-6)
    # a movie written by the project (units m and s) reads back unchanged
    mv = ThicknessMovie(frames(), T, X, Y, "experiment", 23.0, fields={"valid": np.ones((3, 30, 60), np.uint8)})
    np.testing.assert_array_equal(read_movie(mv.save(tmp_path / "w.h5")).thickness, frames())


def test_unknown_units_are_refused_in_one_line(tmp_path, capsys):
    p = hand(tmp_path / "in.h5", units={"thickness": "inch"})
    with pytest.raises(InputError, match=r"thickness has units 'inch'.*\(m, cm, mm, um\)"):
        read_movie(p)
    q = hand(tmp_path / "days.h5", units={"time": "days"})
    with pytest.raises(InputError, match=r"time has units 'days'"):
        read_movie(q)
    assert main(["compare", str(p), str(q), "-o", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "inch" in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "rep").exists()


def test_malformed_files_are_input_errors_not_tracebacks(tmp_path, capsys):
    """QA F6: a root attribute complete = "no" (ValueError in int()) and a thickness that is an HDF5
    group (TypeError on indexing) ended `moire compare` with a traceback and exit 1."""
    good = ThicknessMovie(frames(), T, X, Y, "simulation", 23.0).save(tmp_path / "model.h5")
    bad = {"complete": hand(tmp_path / "c.h5", attrs={"complete": "no"}),
           "group": hand(tmp_path / "g.h5", group="thickness")}
    with pytest.raises(InputError, match="complete = 'no' is not 1 or 0"):
        read_movie(bad["complete"])
    with pytest.raises(InputError, match="thickness is a group, not a dataset"):
        read_movie(bad["group"])
    with pytest.raises(InputError, match="thickness is a group"):
        movie_info(bad["group"])
    for name, p in bad.items():
        assert main(["compare", str(p), str(good), "-o", str(tmp_path / f"rep_{name}")]) == 2, name
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "Traceback" not in err[0], (name, err)
        assert not (tmp_path / f"rep_{name}").exists()
    # the writer's own values still read: complete 1 (uint8), and "1"/"true" from other tools
    for v in (np.uint8(1), "1", "true", True):
        assert read_movie(hand(tmp_path / "ok.h5", attrs={"complete": v})).shape == (3, 30, 60)
    with pytest.raises(InputError, match="incomplete"):
        read_movie(hand(tmp_path / "no.h5", attrs={"complete": np.uint8(0)}))


def test_a_thickness_in_mm_stored_as_m_is_refused_by_every_reader(tmp_path, capsys):
    """Note 8 section 4: a thickness in mm under units = "m" (or none) was read as metres (3.0 m on a
    6 cm field: every deposit figure 1000x off). It exceeds what a layer on that plane can be
    (half its longer side, 3 cm; 1 m at most): refused in one line by read_movie, moire compare and
    a scene's file release; the same thickness in m, and a periodic model's, still read."""
    for units in ("m", None):
        p = hand(tmp_path / f"mm_{units}.h5", scale={"thickness": 1e3}, units={} if units is None else {"thickness": units})
        with pytest.raises(InputError, match=r"thickness of 3 m, more than .*at most 0\.03 m, half its field's longer "
                                             r"side of 0\.06 m.*in mm\?"):
            read_movie(p)
    good = read_movie(hand(tmp_path / "m.h5", units={"thickness": "m"}))
    assert float(good.thickness.max()) == pytest.approx(2.9985e-3, rel=1e-6)
    assert main(["compare", str(tmp_path / "mm_m.h5"), str(tmp_path / "m.h5"), "-o", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "in mm?" in err[0] and not (tmp_path / "rep").exists()
    from sim.scene import scene_from_dict

    with pytest.raises(InputError, match="in mm"):
        scene_from_dict({"plane": {"angle_deg": 23.0, "x_min_m": -0.02, "x_max_m": 0.04, "y_min_m": -0.015,
                                   "y_max_m": 0.015},
                         "release": {"shape": "file", "path": str(tmp_path / "mm_m.h5")}, "numerics": {"dx_m": 1e-3}})
    # a model run on a periodic domain: one period of an unbounded layer, thicker than half its side
    thick = hand(tmp_path / "periodic.h5", scale={"thickness": 20.0},
                 attrs={"parameters": '{"numerics": {"boundary_x": "periodic", "boundary_y": "open"}}'})
    assert float(read_movie(thick).thickness.max()) == pytest.approx(0.05997, rel=1e-4)


def test_fill_values_are_unmeasured_and_an_undeclared_one_is_refused(tmp_path, capsys):
    """QA round 4 (qa10_compare F1): unmeasured pixels stored as -9999 (with or without _FillValue,
    the netCDF way xarray honours) were read as a thickness of -9999 m: moire compare gave a volume
    of -43 m^3, exit 0. A declared fill value (_FillValue or missing_value) is NaN now; an undeclared
    one, below minus what a layer on the plane can be, is refused in one line."""
    truth = frames()
    for key in ("_FillValue", "missing_value"):
        p = hand(tmp_path / f"{key}.h5")
        with h5py.File(p, "r+") as f:
            d = f["thickness"]
            d[...] = np.where(truth > 0, truth, np.float32(-9999.0))
            d.attrs[key] = np.float32(-9999.0)
        m = read_movie(p)
        np.testing.assert_array_equal(np.isnan(m.thickness), truth <= 0)
        np.testing.assert_array_equal(m.thickness[truth > 0], truth[truth > 0])
        (t0, h0), = list(iter_frames(p))[:1]
        np.testing.assert_array_equal(np.isnan(h0), truth[0] <= 0)
    p = hand(tmp_path / "undeclared.h5")
    with h5py.File(p, "r+") as f:
        f["thickness"][...] = np.where(truth > 0, truth, np.float32(-9999.0))
    with pytest.raises(InputError, match=r"thickness of -9999 m, below -0\.03 m: a fill value"):
        read_movie(p)
    assert main(["compare", str(p), str(tmp_path / "_FillValue.h5"), "-o", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "_FillValue" in err[0] and not (tmp_path / "rep").exists()
    # a measurement's noise and unwrapping errors below the plane (a few mm) still read
    q = hand(tmp_path / "noise.h5")
    with h5py.File(q, "r+") as f:
        f["thickness"][0, 3, 4] = np.float32(-6e-3)
    assert float(np.nanmin(read_movie(q).thickness)) == pytest.approx(-6e-3)


def test_untrusted_samples_do_not_count_as_implausible_thickness(tmp_path):
    """QA round 4 (qa10_compare F4): values under valid = 0 (an unwrapping failure's 0.2 m, another
    tool's 9999) made the reader refuse the movie as "in mm?"; only trusted samples are checked."""
    truth = frames()
    valid = np.ones(truth.shape, np.uint8)
    valid[:, 10:14, 20:24] = 0
    for bad in (9999.0, 0.2, -9999.0):
        p = hand(tmp_path / f"v{bad}.h5")
        with h5py.File(p, "r+") as f:
            h = truth.copy()
            h[valid == 0] = bad
            f["thickness"][...] = h
            f.create_dataset("valid", data=valid)
        m = read_movie(p)
        assert float(m.thickness[m.fields["valid"] == 1].max()) == pytest.approx(float(truth[valid == 1].max()))
        with h5py.File(p, "r+") as f:
            f["valid"][...] = 1  # the same values trusted: refused
        with pytest.raises(InputError, match="in mm|fill value"):
            read_movie(p)


def test_a_static_valid_mask_holds_in_every_frame_and_other_data_is_left_alone(tmp_path):
    """QA round 4 (qa10_compare F7, F9): a 2-D valid mask [y, x] was dropped (the 30 mm of garbage
    under it scored: deposit Jaccard 0.34, exit 0); a dataset beside the movie that is not on its
    grid (the raw camera frames) made the whole file unreadable (exit 2)."""
    truth = frames()
    p = hand(tmp_path / "v2d.h5")
    mask = np.ones(truth.shape[1:], np.uint8)
    mask[10:15, 30:35] = 0
    with h5py.File(p, "r+") as f:
        h = truth.copy()
        h[:, mask == 0] = 0.03
        f["thickness"][...] = h
        f.create_dataset("valid", data=mask)
        f.create_dataset("raw_frames", data=np.zeros((3, 60, 120), np.uint8))
        f.create_dataset("dark_frame", data=np.zeros((60, 120), np.uint8))
    m = read_movie(p)
    assert m.fields["valid"].shape == truth.shape and set(m.fields) == {"valid"}
    assert np.all(m.fields["valid"][:, mask == 0] == 0)
    assert float(m.thickness[m.fields["valid"] == 1].max()) == pytest.approx(float(truth.max()))
    q = hand(tmp_path / "bad.h5")
    with h5py.File(q, "r+") as f:
        f.create_dataset("valid", data=np.ones((5, 5), np.uint8))
    with pytest.raises(InputError, match=r"field 'valid' has shape \(5, 5\), expected \(3, 30, 60\)"):
        read_movie(q)
