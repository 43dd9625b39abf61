"""The thickness-movie container: round trip, contract layout, atomic writes."""

import json

import h5py
import numpy as np
import pytest

from moire.movie import InputError, MovieWriter, ThicknessMovie, movie_info, read_movie


def _movie(nt=4, ny=30, nx=50, kind="simulation"):
    rng = np.random.default_rng(0)
    h = (rng.random((nt, ny, nx)) * 3e-3).astype(np.float32)
    h[:, :3, :] = np.nan
    fields = {"velocity_x": rng.standard_normal((nt, ny, nx)).astype(np.float32),
              "velocity_y": rng.standard_normal((nt, ny, nx)).astype(np.float32)}
    return ThicknessMovie(h, np.arange(nt) * 0.25, np.arange(nx) * 1.5e-3 - 0.01,
                          np.arange(ny) * 1.5e-3 - 0.02, kind=kind, angle_deg=23.0,
                          parameters={"plane": {"angle_deg": 23.0}}, fields=fields,
                          attrs={"runout_m": 0.41})


@pytest.mark.parametrize("background", [False, True])
def test_round_trip_is_exact(tmp_path, background):
    m = _movie()
    path = m.save(tmp_path / "m.h5", background=background)
    r = read_movie(path)
    np.testing.assert_array_equal(r.thickness, m.thickness)  # NaN where NaN
    for k in ("velocity_x", "velocity_y"):
        np.testing.assert_array_equal(r.fields[k], m.fields[k])
    np.testing.assert_array_equal(r.time, m.time)
    np.testing.assert_array_equal(r.x, m.x)
    assert r.kind == "simulation" and r.angle_deg == 23.0
    assert r.parameters == {"plane": {"angle_deg": 23.0}}
    assert r.attrs["runout_m"] == pytest.approx(0.41)


def test_layout_follows_the_contract(tmp_path):
    path = _movie().save(tmp_path / "m.h5")
    with h5py.File(path) as f:
        d = f["thickness"]
        assert d.dtype == np.float32 and d.chunks == (1, 30, 50)
        assert d.compression == "gzip" and d.shuffle
        assert d.maxshape[0] is None
        assert [dim[0].name for dim in d.dims] == ["/time", "/y", "/x"]
        for name in ("thickness", "time", "x", "y", "velocity_x"):
            assert "units" in f[name].attrs and "long_name" in f[name].attrs
        assert f.attrs["kind"] == "simulation"
        json.loads(f.attrs["parameters"])
        assert f.attrs["complete"] == 1


def test_xarray_opens_it_with_coordinates_and_units(tmp_path):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    m = _movie()
    path = m.save(tmp_path / "m.h5")
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        assert ds.thickness.dims == ("time", "y", "x")
        np.testing.assert_allclose(ds.x.values, m.x)
        np.testing.assert_allclose(ds.y.values, m.y)
        np.testing.assert_allclose(ds.time.values, m.time)
        assert ds.thickness.attrs["units"] == "m"
        assert ds.x.attrs["units"] == "m" and ds.time.attrs["units"] == "s"
        assert ds.velocity_x.attrs["units"] == "m/s"
        np.testing.assert_array_equal(ds.thickness.values, m.thickness)


def test_interrupted_write_leaves_no_finished_looking_file(tmp_path):
    out = tmp_path / "m.h5"
    with pytest.raises(RuntimeError):
        with MovieWriter(out, np.arange(5.0), np.arange(4.0), kind="experiment", angle_deg=0) as w:
            w.append(0.0, np.zeros((4, 5)))
            assert w.tmp_path.exists() and not out.exists()
            raise RuntimeError("crash")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_kept_partial_file_is_marked_incomplete(tmp_path):
    out = tmp_path / "m.h5"
    w = MovieWriter(out, np.arange(5.0), np.arange(4.0), kind="simulation", angle_deg=0, keep_on_error=True)
    w.append(0.0, np.zeros((4, 5)))
    w.abort("blow-up at t=1.0 s")
    assert movie_info(out)["complete"] == 0
    with pytest.raises(InputError, match="incomplete"):
        read_movie(out)
    assert read_movie(out, allow_incomplete=True).shape == (1, 4, 5)


@pytest.mark.parametrize("content", [b"", b"not hdf5 at all"])
def test_bad_files_are_input_errors(tmp_path, content):
    p = tmp_path / "bad.h5"
    p.write_bytes(content)
    with pytest.raises(InputError):
        read_movie(p)
    with pytest.raises(InputError, match="no such file"):
        read_movie(tmp_path / "missing.h5")


def test_wrong_frame_shape_is_refused(tmp_path):
    with MovieWriter(tmp_path / "m.h5", np.arange(5.0), np.arange(4.0), kind="experiment", angle_deg=0) as w:
        with pytest.raises(InputError, match="shape"):
            w.append(0.0, np.zeros((5, 4)))
        w.append(0.0, np.zeros((4, 5)))


def test_deposit_figures_of_an_ellipse():
    from moire.movie import deposit_figures

    dx = 1e-3
    x = np.arange(-0.1, 0.3, dx) + dx / 2
    y = np.arange(-0.1, 0.1, dx) + dx / 2
    X, Y = np.meshgrid(x, y)
    a, b, h0 = 0.12, 0.05, 3e-3  # semi-axes, m; centre at x=0.1
    r2 = ((X - 0.1) / a) ** 2 + (Y / b) ** 2
    h = np.where(r2 < 1, h0 * (1 - r2), 0.0)
    h[0, 0] = 5e-3  # an isolated pixel is not the deposit (but counts in max and volume)
    level = 0.5e-3
    fig = deposit_figures(h, x, y, contour_m=level)
    s = np.sqrt(1 - level / h0)  # the contour is an ellipse scaled by s
    assert abs(fig["deposit_length_m"] - 2 * a * s) <= dx
    assert abs(fig["deposit_width_m"] - 2 * b * s) <= dx
    assert abs(fig["runout_m"] - (0.1 + a * s)) <= dx
    assert fig["max_thickness_m"] == pytest.approx(5e-3)
    vol = np.pi * a * b * h0 / 2 + 5e-3 * dx * dx  # paraboloid volume + the pixel
    assert fig["volume_m3"] == pytest.approx(vol, rel=2e-3)


@pytest.mark.parametrize("level", [1, 3, 6])
def test_encoded_chunks_are_shuffled_zlib_streams_hdf5_reads(tmp_path, level):
    import zlib

    import h5py

    from moire.movie import encode_chunk

    rng = np.random.default_rng(3)
    frame = (1e-3 * rng.random((37, 53))).astype(np.float32)
    raw = zlib.decompress(encode_chunk(frame, level))
    assert raw == frame.view(np.uint8).reshape(-1, 4).T.tobytes()  # shuffle, then deflate
    with h5py.File(tmp_path / "c.h5", "w") as f:  # HDF5's own gzip + shuffle filters decode it
        d = f.create_dataset("h", shape=(1, 37, 53), dtype=np.float32, chunks=(1, 37, 53),
                             compression="gzip", compression_opts=level, shuffle=True)
        d.id.write_direct_chunk((0, 0, 0), encode_chunk(frame, level))
    with h5py.File(tmp_path / "c.h5", "r") as f:
        np.testing.assert_array_equal(f["h"][0], frame)


def test_deposit_in_two_parts_is_measured_whole_but_specks_are_not():
    # QA: two separate cones gave a runout of the upslope one only (0.025 m for 0.325): the deposit
    # was the largest connected region. Now every region of at least 1 % of the area counts; a
    # speck of noise does not
    from moire.movie import deposit_figures

    x = np.arange(400) * 1e-3 + 0.0005  # cell edges at whole mm
    y = np.arange(100) * 1e-3 - 0.0495
    h = np.zeros((100, 400))
    h[30:70, 10:60] = 2e-3  # 40 x 50 cells
    h[40:60, 300:330] = 1e-3  # 20 x 30 cells, 30 % of the first's area: part of the deposit
    f = deposit_figures(h, x, y)
    assert f["runout_m"] == pytest.approx(0.330) and f["rear_m"] == pytest.approx(0.010)
    assert f["deposit_length_m"] == pytest.approx(0.320) and f["deposit_width_m"] == pytest.approx(0.040)
    h[40:60, 300:330] = 0.0
    h[5, 390:392] = 3e-3  # a 2-cell speck: not the deposit, but counted in h max and the volume
    f = deposit_figures(h, x, y)
    assert f["runout_m"] == pytest.approx(0.060) and f["deposit_length_m"] == pytest.approx(0.050)
    assert f["max_thickness_m"] == 3e-3


def test_parameters_are_strict_json(tmp_path):
    # QA: a plate's undecided shadow width went into 'parameters' as NaN, which strict JSON readers refuse
    import json

    import h5py

    from moire.movie import MovieWriter

    with MovieWriter(tmp_path / "m.h5", np.arange(3) * 1e-3, np.arange(2) * 1e-3, kind="experiment",
                     angle_deg=23.0, parameters={"calibration": {"plates": [{"shadow_width_px": float("nan")}]},
                                                 "k": np.float32(2.5)}) as w:
        w.append(0.0, np.zeros((2, 3), np.float32))
    with h5py.File(tmp_path / "m.h5") as f:
        text = f.attrs["parameters"]
    assert "NaN" not in text
    assert json.loads(text) == {"calibration": {"plates": [{"shadow_width_px": None}]}, "k": 2.5}


def test_parameters_take_numpy_booleans_and_paths(tmp_path):
    # a NumPy boolean (a mask's any()) or a path in the parameters stopped the writer with a
    # TypeError (json.dumps knows neither); an object JSON cannot hold is still refused
    from pathlib import Path

    from moire.movie import json_ready

    params = {"flags": [np.bool_(True), np.bool_(False)], "source": Path("a") / "b.png", "n": np.int16(3)}
    with MovieWriter(tmp_path / "m.h5", np.arange(3) * 1e-3, np.arange(2) * 1e-3, kind="experiment",
                     angle_deg=23.0, parameters=params) as w:
        w.append(0.0, np.zeros((2, 3), np.float32))
    assert read_movie(tmp_path / "m.h5").parameters == {"flags": [True, False], "source": str(Path("a/b.png")),
                                                        "n": 3}
    with pytest.raises(TypeError, match="set"):
        json_ready({"x": {1, 2}})


def test_deposit_figures_of_a_one_row_strip():
    # QA: a 1-D run (one row of 1 mm cells) reported volume 0 and width 0
    from moire.movie import deposit_figures

    x = (np.arange(200) + 0.5) * 1e-3
    h = np.where((x > 0.05) & (x < 0.07), 0.02, 0.0)[None, :]
    for hh, xx, yy in ((h, x, np.array([0.0])), (h.T, np.array([0.0]), x)):
        f = deposit_figures(hh, xx, yy)
        assert f["volume_m3"] == pytest.approx(0.02 * 20 * 1e-6)
        along, across = ("deposit_length_m", "deposit_width_m") if hh is h else ("deposit_width_m", "deposit_length_m")
        assert f[along] == pytest.approx(0.020) and f[across] == pytest.approx(1e-3)
