"""`moire process` end to end on PNG files, and its bad-input exits (2, one line, no output)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from moire import synth
from moire.cli import main
from moire.movie import read_movie

N = 192


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    g = synth.FringeGeometry()
    x = (np.arange(N) - 60) * g.pixel_size_m
    y = (np.arange(N) - N / 2) * g.pixel_size_m
    ref = synth.render(None, g, shape=(N, N), seed=4)
    cv2.imwrite(str(d / "ref.png"), ref.image)
    plate = synth.render(synth.plate_profile((N, N), (40, 50, 140, 150), 0.01), g, seed=4, frame_seed=50)
    cv2.imwrite(str(d / "plate.png"), plate.image)
    (d / "movie").mkdir()
    truths = []
    # a small release that stays inside the 154 mm field
    hs = [np.zeros((N, N))] + [synth.spreading_release(x, y, t, volume_m3=8e-6, start_radius_m=0.025,
                                                       end_semi_axes_m=(0.05, 0.04), travel_m=0.02)
                               for t in (0.7, 0.85, 1.0)]
    for i, fr in enumerate(synth.render_movie(hs, g, seed=4)):
        cv2.imwrite(str(d / "movie" / f"f{i}.png"), fr.image)
        truths.append(fr)
    flat = np.full((N, N), 120, np.uint8)
    cv2.imwrite(str(d / "flat.png"), flat)
    cv2.imwrite(str(d / "small.png"), ref.image[:100, :100])
    (d / "empty").mkdir()
    return d, g, truths


def _args(d, out, **over):
    a = {"frames": [str(d / "movie")], "--reference": str(d / "ref.png"), "--plate": str(d / "plate.png"),
         "--pixel-size-mm": "0.8", "--fps": "25", "-o": str(out)}
    a.update(over)
    argv = ["process", "--quiet"]
    for k, v in a.items():
        if v is None:
            continue
        if k == "frames":
            argv += v
        else:
            argv += [f"{k}={v}"]  # "=" form: values such as "-x" are not options
    return argv


def test_process_writes_a_thickness_movie(scene, tmp_path, capsys):
    d, g, truths = scene
    out = tmp_path / "exp.h5"
    assert main(_args(d, out)) == 0
    m = read_movie(out)
    assert m.kind == "experiment" and m.thickness.shape == (4, N, N)
    assert m.time[1] == 0.0 and m.time[2] == pytest.approx(0.04)
    v = m.fields["valid"].astype(bool)
    err = (m.thickness - np.stack([t.thickness for t in truths]))[v]
    assert np.sqrt(np.mean(err**2)) < 0.03e-3
    assert m.parameters["calibration"]["kind"] == "plate"
    assert abs(m.parameters["calibration"]["phase_per_m"] / g.phase_per_m - 1) < 0.005
    assert "wrote" in capsys.readouterr().err


def test_plate_roi_and_overrides(scene, tmp_path):
    d, g, truths = scene
    out = tmp_path / "roi.h5"
    assert main(_args(d, out, **{"--plate-roi": "40,50,140,150", "--carrier": "10,0", "--origin-px": "60,96",
                                 "--release-frame": "1", "--decimate": "2", "--downslope": "-x"})) == 0
    m = read_movie(out)
    assert m.thickness.shape == (4, N // 2, N // 2)
    assert np.all(np.diff(m.x) > 0)
    assert m.x.min() < 0 < m.x.max()


def test_bad_inputs_exit_2_without_output(scene, tmp_path, bad_input):
    d, g, _ = scene
    out = tmp_path / "bad.h5"
    bad_input(_args(d, out, frames=[str(d / "nope")]), out)
    bad_input(_args(d, out, **{"--reference": str(d / "missing.png")}), out)
    bad_input(_args(d, out, **{"--reference": str(d / "small.png")}), out)  # size mismatch
    e = bad_input(_args(d, out, **{"--reference": str(d / "flat.png"), "--plate": str(d / "flat.png")}), out)
    assert "fringes" in e
    e = bad_input(_args(d, out, **{"--plate": str(d / "ref.png")}), out)  # no plate in the image
    assert "plate" in e
    bad_input(_args(d, out, **{"--pixel-size-mm": None}), out)
    bad_input(_args(d, out, **{"--pixel-size-mm": "0"}), out)
    bad_input(_args(d, out, frames=[str(d / "empty")]), out)
    bad_input(_args(d, out, frames=[str(d / "small.png")], **{"--reference": str(d / "ref.png")}), out)
    bad_input(_args(d, out, **{"--plate": None, "--geometry-mm": "800,120", "--plate-roi": "1,1,50,50"}), out)
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"this is not a video" * 100)
    bad_input(_args(d, out, frames=[str(junk)]), out)
    for flag, value in [("--pixel-size-mm", "inf"), ("--fps", "inf"), ("--angle-deg", "nan"), ("--angle-deg", "95"),
                        ("--plate-thickness-mm", "inf"), ("--release-frame", "4"), ("--release-frame", "-1"),
                        ("--decimate", "13")]:
        e = bad_input(_args(d, out, **{flag: value}), out)
        assert flag.lstrip("-").split("-")[0] in e, (flag, e)
    # an output path that is a folder: refused before any work, nothing left beside it
    folder = tmp_path / "out_folder"
    folder.mkdir()
    e = bad_input(_args(d, folder), folder / "nothing")
    assert "folder" in e
    ref = (d / "ref.png").read_bytes()
    assert "one of the inputs" in bad_input(_args(d, d / "ref.png"), tmp_path / "nothing")
    assert (d / "ref.png").read_bytes() == ref
    assert not (tmp_path / "out_folder.partial").exists()


def test_process_reads_an_encoded_video(scene, tmp_path):
    d, g, truths = scene
    path = tmp_path / "movie.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (N, N), isColor=False)
    assert vw.isOpened()
    for t in truths:
        vw.write(t.image)
    vw.release()
    out = tmp_path / "video.h5"
    assert main(_args(d, out, frames=[str(path)], **{"--fps": None})) == 0
    m = read_movie(out)
    assert m.thickness.shape[0] == len(truths)
    assert m.time[2] - m.time[1] == pytest.approx(1 / 20.0)  # frame rate from the container
    v = m.fields["valid"].astype(bool)
    err = (m.thickness - np.stack([t.thickness for t in truths]))[v]
    assert v[-1].mean() > 0.9
    assert np.sqrt(np.mean(err**2)) < 0.1e-3  # JPEG artefacts, still well inside the paper's 0.3 mm
    # a release frame beyond the video's end: known only once the video is read, still no output
    late = tmp_path / "late.h5"
    code = main(_args(d, late, frames=[str(path)], **{"--fps": None, "--release-frame": "25"}))
    assert code == 2 and not late.exists() and not (tmp_path / "late.h5.partial").exists()


def test_process_reads_an_hdf5_stack_like_the_same_frames_as_images(scene, tmp_path):
    import h5py

    d, g, truths = scene
    with h5py.File(tmp_path / "stack.h5", "w") as f:
        f.create_dataset("frames", data=np.stack([t.image for t in truths]), chunks=(1, N, N))
        f["frames"].attrs["frame_rate"] = 25.0
    a, b = tmp_path / "from_h5.h5", tmp_path / "from_png.h5"
    assert main(_args(d, a, frames=[str(tmp_path / "stack.h5")], **{"--fps": None})) == 0
    assert main(_args(d, b)) == 0
    ma, mb = read_movie(a), read_movie(b)
    np.testing.assert_array_equal(ma.time, mb.time)  # 25 fps from the attribute, as given on the line
    np.testing.assert_array_equal(ma.thickness, mb.thickness)


def test_reference_and_plate_at_another_bit_depth_than_the_frames(scene, tmp_path, bad_input, capsys):
    # QA: a 16-bit TIFF reference and plate (the camera software's stills) beside 8-bit frames: every
    # reference pixel was "saturated" on the frames' 255 scale and the modulation ratio 1/257, so
    # 0.0 % of the samples were trusted, exit 0. Each image is now read on the frames' scale.
    import tifffile

    d, g, truths = scene
    out8 = tmp_path / "all8.h5"
    assert main(_args(d, out8)) == 0
    ref = cv2.imread(str(d / "ref.png"), cv2.IMREAD_UNCHANGED)
    plate = cv2.imread(str(d / "plate.png"), cv2.IMREAD_UNCHANGED)
    # 16-bit data, and 12-bit data in 16-bit files (x 16 is 4080 at the top, not 4095: the 8-bit
    # codes 254 no longer count as saturated, a few per cent more samples are trusted)
    for scale, name, tol in ((257, "16", 0.005), (16, "12in16", 0.04)):
        tifffile.imwrite(tmp_path / f"ref{name}.tif", ref.astype(np.uint16) * scale)
        tifffile.imwrite(tmp_path / f"plate{name}.tif", plate.astype(np.uint16) * scale)
        out = tmp_path / f"ref{name}.h5"
        assert main(_args(d, out, **{"--reference": str(tmp_path / f"ref{name}.tif"),
                                     "--plate": str(tmp_path / f"plate{name}.tif")})) == 0
        a, b = read_movie(out8), read_movie(out)
        assert b.fields["valid"].mean() == pytest.approx(a.fields["valid"].mean(), abs=tol)
        v = b.fields["valid"].astype(bool)
        err = (b.thickness - np.stack([t.thickness for t in truths]))[v]
        assert np.sqrt(np.mean(err**2)) < 0.03e-3
    # one frame saved at another depth among 8-bit ones: refused like a frame of another size
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for i, t in enumerate(truths):
        if i == 2:
            tifffile.imwrite(mixed / f"f{i}.tif", t.image.astype(np.uint16) * 257)
        else:
            cv2.imwrite(str(mixed / f"f{i}.png"), t.image)
    capsys.readouterr()  # the runs above
    e = bad_input(_args(d, tmp_path / "mixed.h5", frames=[str(mixed)]), tmp_path / "mixed.h5")
    assert "f2.tif" in e and "16-bit" in e and "8-bit" in e


def test_a_carrier_the_reference_does_not_show_is_refused(scene, tmp_path, bad_input):
    # QA: --carrier 10,90 for vertical lines reached the plate finder ("no plate found"), and
    # --carrier 10,20 was accepted with 2.7 times the error; both name the reference's fringes now
    d, g, _ = scene
    out = tmp_path / "c.h5"
    for wrong in ("10,90", "10,20", "12", "7.5,0"):
        e = bad_input(_args(d, out, **{"--carrier": wrong}), out)
        assert f"--carrier {wrong} finds no fringes in the reference (its fringes: 9.99 px, 0.0 deg)" in e, e
    assert main(_args(d, out, **{"--carrier": "10.1,180"})) == 0  # the same lines, a period rounded


def test_a_dim_first_frame_does_not_make_a_16_bit_movie_12_bit(scene, tmp_path, bad_input, capsys):
    # QA: a 16-bit movie whose first frame is dark was taken as 12-bit data and every later code
    # above 4095 marked saturated (0.0 % trusted, exit 0). The reference (same camera and type)
    # now disproves the guess; without one, a later frame above 4095 is refused naming
    # --bit-depth, which states it.
    import tifffile

    d, g, truths = scene
    mov = tmp_path / "movie16"
    mov.mkdir()
    for i, t in enumerate(truths):
        img = t.image.astype(np.uint16) * 257
        tifffile.imwrite(mov / f"f{i:02d}.tif", (img // 20) if i == 0 else img)  # frame 0: shutter half open
    ref = cv2.imread(str(d / "ref.png"), cv2.IMREAD_UNCHANGED)
    plate = cv2.imread(str(d / "plate.png"), cv2.IMREAD_UNCHANGED)
    tifffile.imwrite(tmp_path / "ref16.tif", ref.astype(np.uint16) * 257)
    tifffile.imwrite(tmp_path / "plate16.tif", plate.astype(np.uint16) * 257)
    base = {"frames": [str(mov)], "--plate": str(tmp_path / "plate16.tif")}
    out = tmp_path / "o.h5"
    assert main(_args(d, out, **base, **{"--reference": str(tmp_path / "ref16.tif")})) == 0
    m = read_movie(out)
    assert m.fields["valid"][1:].mean() > 0.75  # was 0.0
    # the reference from the movie's own frame 0 (dim): the guess stands until frame 1 disproves it
    capsys.readouterr()
    e = bad_input(_args(d, tmp_path / "r.h5", **base, **{"--reference": None, "--reference-frame": "0"}),
                  tmp_path / "r.h5")
    assert "above 4095" in e and "--bit-depth 16" in e
    stated = tmp_path / "s16.h5"
    assert main(_args(d, stated, **base, **{"--reference": str(tmp_path / "ref16.tif"), "--bit-depth": "16"})) == 0
    assert read_movie(stated).fields["valid"][1:].mean() == pytest.approx(m.fields["valid"][1:].mean(), abs=1e-9)


def test_float_frames_brighter_than_the_first_are_not_saturated(scene, tmp_path):
    # QA: float images (a flat-fielded export) carry no top code; their full scale is the first
    # frame's maximum, and a later, brighter frame lost its brightest pixels as 'saturated'
    import tifffile

    d, g, truths = scene
    valid = []
    for gain in (0.0, 0.04):  # the same frames, and brightening by 4 % a frame
        mov = tmp_path / f"float{gain}"
        mov.mkdir()
        for i, t in enumerate(truths):
            tifffile.imwrite(mov / f"f{i}.tif", t.image.astype(np.float32) * np.float32(1.0 + gain * i))
        out = tmp_path / f"f{gain}.h5"
        assert main(_args(d, out, frames=[str(mov)])) == 0
        valid.append(read_movie(out).fields["valid"][-1].mean())
    assert valid[1] == pytest.approx(valid[0], abs=0.01)
