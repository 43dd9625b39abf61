"""moire.frames: videos, image folders/lists, TIFF stacks; order, values, bit depth, streaming, bad input."""

import tracemalloc

import cv2
import numpy as np
import pytest
import tifffile

from moire.frames import (
    Roi,
    numeric_sort,
    open_frames,
    parse_frame_range,
    read_image,
    reference_from_frames,
)
from moire.movie import InputError


def _write_seq(folder, values, dtype, prefix="img_", shape=(20, 30)):
    """Frames of constant-plus-ramp content; frame k's pixel [0, 0] holds values[k]."""
    folder.mkdir(exist_ok=True)
    paths = []
    for k, v in values.items():
        a = np.full(shape, v, dtype=dtype)
        a[1, 2] = 7  # a marker to check values away from the first pixel
        p = folder / f"{prefix}{k}.tif"
        tifffile.imwrite(p, a)
        paths.append(str(p))
    return paths


def test_numeric_sort_puts_2_before_10():
    names = ["a/img_10.tif", "a/img_2.tif", "a/img_1.tif", "a/img_002x.tif", "a/img_0100.tif"]
    assert numeric_sort(names) == ["a/img_1.tif", "a/img_2.tif", "a/img_002x.tif", "a/img_10.tif", "a/img_0100.tif"]


def test_numeric_sort_keeps_each_folders_frames_together():
    # QA: two folders' frames given as a list were interleaved by base name
    # (part1/frame_0, part2/frame_0, part1/frame_1, ...): RMS 0.43 mm, exit 0
    names = [f"run/part{k}/frame_{i}.png" for k in (10, 2, 1) for i in (11, 2, 0)]
    want = [f"run/part{k}/frame_{i}.png" for k in (1, 2, 10) for i in (0, 2, 11)]
    assert numeric_sort(names) == want


@pytest.mark.parametrize("dtype,vals,bits,full", [
    (np.uint8, {1: 10, 2: 20, 10: 200, 11: 255}, 8, 255.0),
    (np.uint16, {1: 100, 2: 2000, 10: 4095, 11: 3}, 12, 4095.0),   # 12-bit data in 16-bit containers
    (np.uint16, {1: 100, 2: 60000, 10: 65535, 11: 3}, 16, 65535.0),
])
def test_tiff_sequences_sorted_numerically_values_and_depth(tmp_path, dtype, vals, bits, full):
    # The first frame decides 12- vs 16-bit: for the 16-bit case it must exceed 4095.
    if bits == 16:
        vals = {1: 50000, 2: 60000, 10: 65535, 11: 3}
    paths = _write_seq(tmp_path / "seq", vals, dtype)
    for src in ([str(tmp_path / "seq")], list(reversed(paths)), sorted(paths)):  # folder; lists in any order
        fs = open_frames(src)
        assert fs.kind == "images" and fs.shape == (20, 30) and fs.n_frames == 4
        assert fs.bit_depth == bits and fs.full_scale == full and fs.dtype == np.dtype(dtype)
        got = [f for f in fs]
        assert all(f.dtype == np.float32 and f.ndim == 2 for f in got)
        assert [float(f[0, 0]) for f in got] == [float(vals[k]) for k in (1, 2, 10, 11)]
        assert all(float(f[1, 2]) == 7.0 for f in got)


def test_bit_depth_override(tmp_path):
    paths = _write_seq(tmp_path / "s", {1: 100, 2: 200}, np.uint16)
    fs = open_frames(paths, bit_depth=16)
    assert fs.bit_depth == 16 and fs.full_scale == 65535.0


def test_multipage_tiff_stack_and_list_of_stacks(tmp_path):
    stack = np.stack([np.full((8, 9), 100 * k + 1, np.uint16) for k in range(5)])
    tifffile.imwrite(tmp_path / "run_1.tif", stack[:3], photometric="minisblack")
    tifffile.imwrite(tmp_path / "run_2.tif", stack[3:], photometric="minisblack")
    fs = open_frames([str(tmp_path / "run_2.tif"), str(tmp_path / "run_1.tif")])
    assert fs.n_frames == 5
    assert [float(f[0, 0]) for f in fs] == [1.0, 101.0, 201.0, 301.0, 401.0]
    assert [k for k, _ in fs.frames(slice(1, 5, 2))] == [1, 3]
    assert float(fs.read(4)[3, 3]) == 401.0


def test_lzw_tiffs_from_opencv_are_read_page_for_page(tmp_path):
    # cv2.imwrite writes LZW by default, which tifffile leaves to the optional imagecodecs
    pages = [np.arange(7 * 9, dtype=np.uint16).reshape(7, 9) * (k + 3) for k in range(3)]
    for k, a in enumerate(pages):
        assert cv2.imwrite(str(tmp_path / f"f_{k}.tif"), a)
    assert cv2.imwritemulti(str(tmp_path / "stack.tif"), pages)
    with tifffile.TiffFile(tmp_path / "stack.tif") as tf:
        assert tf.pages[0].compression == 5  # LZW: the case under test
    assert np.array_equal(read_image(tmp_path / "f_1.tif"), pages[1])
    for src in ([str(tmp_path / f"f_{k}.tif") for k in range(3)], [str(tmp_path / "stack.tif")]):
        fs = open_frames(src)
        assert fs.n_frames == 3
        assert all(np.array_equal(f, a) for f, a in zip(fs, pages))
        assert np.array_equal(fs.read(2), pages[2])


def test_colour_png_converted_to_luminance_and_16bit_png(tmp_path):
    bgr = np.zeros((6, 7, 3), np.uint8)
    bgr[..., 0], bgr[..., 1], bgr[..., 2] = 10, 100, 200  # B, G, R
    cv2.imwrite(str(tmp_path / "c.png"), bgr)
    g = read_image(tmp_path / "c.png")
    assert g.shape == (6, 7) and g.dtype == np.float32
    assert g[0, 0] == pytest.approx(0.299 * 200 + 0.587 * 100 + 0.114 * 10, abs=1e-3)
    a16 = (np.arange(42, dtype=np.uint16).reshape(6, 7) * 1500)
    cv2.imwrite(str(tmp_path / "d.png"), a16)
    assert np.array_equal(read_image(tmp_path / "d.png"), a16.astype(np.float32))


def test_real_encoded_video_round_trip(tmp_path):
    path = str(tmp_path / "m.avi")
    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 48), True)
    assert w.isOpened()
    y, x = np.mgrid[0:48, 0:64]
    levels = [20 + 9 * k for k in range(12)]
    for v in levels:
        img = np.clip(v + 0.5 * x, 0, 255).astype(np.uint8)  # a smooth ramp: JPEG keeps it to ~1 code
        w.write(np.dstack([img, img, img]))  # colour video -> gray on reading
    w.release()
    fs = open_frames([path])
    assert fs.kind == "video" and fs.shape == (48, 64) and fs.bit_depth == 8 and fs.full_scale == 255.0
    assert fs.fps == pytest.approx(25.0)
    assert fs.n_frames is None  # unknown until read (containers' counts are unreliable)
    got = list(fs)
    assert len(got) == 12 and fs.n_frames == 12
    for v, f in zip(levels, got):
        assert f.dtype == np.float32
        assert np.abs(f - (v + 0.5 * x)).mean() < 2.0
    # the reference from frames 2..5 is their mean
    ref = reference_from_frames(fs, range(2, 6))
    assert np.abs(ref - np.mean(got[2:6], axis=0)).max() < 1e-3
    with pytest.raises(InputError, match="beyond"):
        reference_from_frames(fs, [12])


def test_truncated_and_junk_video_are_bad_input(tmp_path):
    path = str(tmp_path / "m.avi")
    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48), False)
    rng = np.random.default_rng(0)
    for _ in range(30):
        w.write(rng.integers(0, 255, (48, 64), dtype=np.uint8))
    w.release()
    data = open(path, "rb").read()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="truncated"):
        fs = open_frames([str(cut)])
        for _ in fs:
            pass
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video" * 50)
    with pytest.raises(InputError):
        open_frames([str(junk)])


def test_bad_input(tmp_path):
    with pytest.raises(InputError, match="no such"):
        open_frames([str(tmp_path / "missing.tif")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no images"):
        open_frames([str(tmp_path / "empty")])
    with pytest.raises(InputError):
        open_frames([])
    tifffile.imwrite(tmp_path / "f_1.tif", np.zeros((10, 12), np.uint8))
    tifffile.imwrite(tmp_path / "f_2.tif", np.zeros((11, 12), np.uint8))
    fs = open_frames([str(tmp_path / "f_1.tif"), str(tmp_path / "f_2.tif")])
    with pytest.raises(InputError, match="12x11"):
        list(fs)
    (tmp_path / "bad.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(InputError):
        read_image(tmp_path / "bad.png")
    ok, png = cv2.imencode(".png", np.arange(40 * 40, dtype=np.uint16).reshape(40, 40))
    (tmp_path / "cut.png").write_bytes(png.tobytes()[: png.size // 2])
    with pytest.raises(InputError, match="truncated PNG"):
        read_image(tmp_path / "cut.png")
    # a TIFF stack cut off: its page chain ends early, and tifffile would read on with the pages before
    pages = [np.full((16, 20), 100 * k, np.uint16) for k in range(8)]
    assert cv2.imwritemulti(str(tmp_path / "stack.tif"), pages)
    data = (tmp_path / "stack.tif").read_bytes()
    (tmp_path / "stack_cut.tif").write_bytes(data[: 2 * len(data) // 3])
    assert open_frames([str(tmp_path / "stack.tif")]).n_frames == 8
    with pytest.raises(InputError, match="cut off"):
        open_frames([str(tmp_path / "stack_cut.tif")])


def test_reference_averaging_lowers_noise_and_index_checks(tmp_path):
    rng = np.random.default_rng(1)
    folder = tmp_path / "flat"
    folder.mkdir()
    truth = np.full((32, 32), 1000.0)
    for k in range(16):
        tifffile.imwrite(folder / f"f{k}.tif", (truth + rng.normal(0, 20, truth.shape)).astype(np.uint16))
    fs = open_frames([str(folder)])
    sd = [float(np.std(reference_from_frames(fs, range(n)) - truth)) for n in (1, 4, 16)]
    assert sd[0] == pytest.approx(20, rel=0.15)
    assert sd[1] == pytest.approx(20 / 2, rel=0.15) and sd[2] == pytest.approx(20 / 4, rel=0.15)
    with pytest.raises(InputError, match="beyond"):
        reference_from_frames(fs, 16)
    with pytest.raises(InputError, match="beyond"):
        reference_from_frames(fs, parse_frame_range("10:20"))
    assert parse_frame_range("0:5") == range(0, 5) and parse_frame_range("3") == range(3, 4)
    for bad in ("a:b", "5:2", "-1"):
        with pytest.raises(InputError):
            parse_frame_range(bad)


def test_roi_crop_and_checks():
    f = np.arange(20 * 30, dtype=np.float32).reshape(20, 30)
    roi = Roi.parse("5,2,25,12")
    c = roi.crop(f)
    assert c.shape == (10, 20) == roi.shape and c[0, 0] == f[2, 5] and c[-1, -1] == f[11, 24]
    assert Roi.parse("0,0,30,20").crop(f).shape == f.shape
    for bad in ("0,0,31,20", "-1,0,10,10", "10,5,10,8", "0,0,10,21"):
        with pytest.raises(InputError, match="outside"):
            Roi.parse(bad).check(f.shape)
    with pytest.raises(InputError):
        Roi.parse("1,2,3")


def test_streaming_memory_does_not_grow_with_length(tmp_path):
    stack = np.zeros((60, 128, 128), np.uint16)
    stack += np.arange(60, dtype=np.uint16)[:, None, None]
    tifffile.imwrite(tmp_path / "long.tif", stack, photometric="minisblack")
    fs = open_frames([str(tmp_path / "long.tif")])
    frame_bytes = 128 * 128 * 4
    tracemalloc.start()
    total = 0.0
    for f in fs:
        total += float(f[0, 0])
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert total == sum(range(60))
    assert peak < 8 * frame_bytes  # a few frames in flight, not 60


def test_large_16bit_tiff_sequence(tmp_path):
    # 1280 x 1024 16-bit frames with numeric suffixes, read in numeric order with exact values.
    rng = np.random.default_rng(2)
    frames = [rng.integers(0, 65536, (1024, 1280), dtype=np.uint16) for _ in range(3)]
    frames[0][0, 0] = 65535
    for k, a in zip((9, 10, 100), frames):
        tifffile.imwrite(tmp_path / f"cam_{k}.tiff", a)
    fs = open_frames([str(tmp_path)])
    assert fs.shape == (1024, 1280) and fs.bit_depth == 16
    for a, f in zip(frames, fs):
        assert np.array_equal(f, a.astype(np.float32))


def test_hdf5_stack_values_fps_depth_and_selection(tmp_path):
    import h5py

    stack = np.stack([np.full((8, 9), 100 * k + 1, np.uint16) for k in range(5)])
    stack[:, 2, 3] = 4000  # 12 bits used in 16-bit samples
    with h5py.File(tmp_path / "run.h5", "w") as f:
        d = f.create_dataset("camera/frames", data=stack, chunks=(1, 8, 9))
        d.attrs["fps"] = 250.0
        f.create_dataset("camera/exposure_s", data=np.ones(5))  # 1-D: not a frame stack
    for name in (tmp_path / "run.h5", f"{tmp_path / 'run.h5'}:/camera/frames"):
        fs = open_frames(name)
        assert (fs.kind, fs.n_frames, fs.shape, fs.fps) == ("hdf5", 5, (8, 9), 250.0)
        assert (fs.bit_depth, fs.full_scale) == (12, 4095.0)
        assert [float(f[0, 0]) for f in fs] == [1.0, 101.0, 201.0, 301.0, 401.0]
        assert [k for k, _ in fs.frames(slice(1, 5, 2))] == [1, 3]
        assert float(fs.read(4)[0, 0]) == 401.0 and fs.read(4).dtype == np.float32
    with pytest.raises(InputError, match="beyond"):
        open_frames(tmp_path / "run.h5").read(5)


def test_hdf5_stack_bad_input(tmp_path):
    import h5py

    with h5py.File(tmp_path / "two.h5", "w") as f:
        f["a"] = np.zeros((2, 4, 4), np.uint8)
        f["b"] = np.zeros((2, 4, 4), np.uint8)
        f["flat"] = np.zeros((4, 4), np.uint8)
        f["none"] = np.zeros((0, 4, 4), np.uint8)
    with pytest.raises(InputError, match="several frame datasets"):
        open_frames(tmp_path / "two.h5")
    assert open_frames(f"{tmp_path / 'two.h5'}:b").n_frames == 2
    with pytest.raises(InputError, match="no dataset"):
        open_frames(f"{tmp_path / 'two.h5'}:/c")
    with pytest.raises(InputError, match=r"\[t, y, x\]"):
        open_frames(f"{tmp_path / 'two.h5'}:/flat")
    with pytest.raises(InputError, match="no frames"):
        open_frames(f"{tmp_path / 'two.h5'}:/none")
    with pytest.raises(InputError, match="no such file"):
        open_frames(tmp_path / "missing.h5")
    (tmp_path / "junk.h5").write_bytes(b"not an HDF5 file" * 10)
    with pytest.raises(InputError, match="cannot read HDF5"):
        open_frames(tmp_path / "junk.h5")
    with pytest.raises(InputError, match="alone"):
        open_frames([tmp_path / "two.h5", tmp_path / "junk.h5"])


def test_a_png_corrupted_in_its_middle_is_refused_in_one_line(tmp_path, capfd):
    # one flipped byte inside the image data: its CRC no longer matches. Refused before libpng,
    # which printed "libpng error: IDAT: CRC error" on stderr beside our line
    img = (np.random.default_rng(1).random((200, 300)) * 65535).astype(np.uint16)
    ok, png = cv2.imencode(".png", img)
    data = bytearray(png.tobytes())
    (tmp_path / "ok.png").write_bytes(bytes(data))
    np.testing.assert_array_equal(read_image(tmp_path / "ok.png"), img.astype(np.float32))
    data[len(data) // 2] ^= 0x55
    (tmp_path / "mid.png").write_bytes(bytes(data))
    capfd.readouterr()
    with pytest.raises(InputError, match="CRC error in its 'IDAT' chunk"):
        read_image(tmp_path / "mid.png")
    assert "libpng" not in capfd.readouterr().err


def test_a_later_frame_above_4095_disproves_the_12_bit_guess(tmp_path):
    # QA: a dark first frame (shutter still closed) made a 16-bit movie 12-bit, every later code
    # above 4095 'saturated': 0.0 % trusted, exit 0. A later frame above 4095 is refused, naming
    # --bit-depth; stated, the depth is 16 and every frame reads.
    import tifffile

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 3000, (32, 32)).astype(np.uint16)] + \
             [rng.integers(0, 60000, (32, 32)).astype(np.uint16) for _ in range(2)]
    for i, f in enumerate(frames):
        tifffile.imwrite(tmp_path / f"f{i}.tif", f)
    src = open_frames(tmp_path)
    assert src.bit_depth == 12 and src.depth_guessed
    with pytest.raises(InputError, match=r"frame f1.tif holds codes up to \d+, above 4095.*--bit-depth 16"):
        list(src)
    src16 = open_frames(tmp_path, bit_depth=16)
    assert src16.full_scale == 65535.0 and not src16.depth_guessed
    assert np.array_equal(np.stack(list(src16)), np.stack(frames).astype(np.float32))
