"""QA round 4 (qa10 F3): the reference and plate images kept in the frames' folder are not frames.

A camera often writes everything into one folder. ``reference.png`` and ``plate.png`` have no
digits in their names and sorted after ``f_000.png ... f_NNN.png``: they became the movie's last
two frames, so the "deposit" was the plate or the flat plane (h max 0, every deposit figure
NaN), exit 0 and no note. ``open_frames(..., exclude=...)`` leaves the named files out whatever
the path that names them, and ``moire process`` says so in a note; other images of the folder
whose names do not follow its numbered pattern are named in a note with the frame they became.
"""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest

from moire import synth
from moire.cli import main
from moire import frames as mframes
from moire.frames import open_frames
from moire.movie import InputError, deposit_figures, read_movie


def _folder(d, n=4, extra=("reference.png", "plate.png")):
    d.mkdir(exist_ok=True)
    for i in range(n):
        cv2.imwrite(str(d / f"f_{i:03d}.png"), np.full((16, 24), 10 * (i + 1), np.uint8))
    for k, name in enumerate(extra):
        cv2.imwrite(str(d / name), np.full((16, 24), 200 + k, np.uint8))
    return d


def test_named_reference_and_plate_are_left_out_of_a_folder_whatever_the_path(tmp_path, monkeypatch):
    d = _folder(tmp_path / "mixed")
    src = open_frames(d)  # nothing excluded: the old order, both images after the frames
    assert src.n_frames == 6 and [f[0, 0] for f in src][4:] == [201, 200]
    assert [os.path.basename(p) for _, p, _ in src.strays] == ["plate.png", "reference.png"]
    assert [k for k, _, _ in src.strays] == [4, 5]
    # by another path to the same files: relative, through a symbolic link
    monkeypatch.chdir(tmp_path)
    os.symlink(d / "plate.png", tmp_path / "plate_link.png")
    src = open_frames(str(d), exclude=["mixed/reference.png", str(tmp_path / "plate_link.png"), None])
    assert src.n_frames == 4
    assert [float(f[0, 0]) for f in src] == [10.0, 20.0, 30.0, 40.0]
    assert sorted(os.path.basename(p) for p in src.excluded) == ["plate.png", "reference.png"]
    assert src.strays == () and mframes.stray_note(src) is None
    # a list of files (a shell glob) holding the reference: the same
    files = sorted(str(p) for p in d.iterdir())
    src = open_frames(files, exclude=[d / "reference.png"])
    assert src.n_frames == 5 and [os.path.basename(p) for p in src.excluded] == ["reference.png"]
    assert float(list(src)[-1][0, 0]) == 201.0  # plate.png, not excluded here, is still read (listed by hand)


def test_a_stray_image_is_named_with_the_frame_it_became(tmp_path):
    d = _folder(tmp_path / "dark", n=5, extra=("zz_dark.png",))
    src = open_frames(d)
    assert src.n_frames == 6 and src.strays[0][0] == 5
    note = mframes.stray_note(src)
    assert note.startswith("zz_dark.png (frame 5) does not follow") and "f_N.png" in note
    # no shared numbered pattern (two names, two patterns): nothing to say
    e = tmp_path / "two"
    e.mkdir()
    for name in ("left_1.png", "right_1.png"):
        cv2.imwrite(str(e / name), np.zeros((8, 8), np.uint8))
    assert open_frames(e).strays == ()


def test_a_folder_of_only_the_named_images_is_refused(tmp_path):
    d = _folder(tmp_path / "only", n=0)
    with pytest.raises(InputError, match="no images but the reference"):
        open_frames(d, exclude=[d / "reference.png", d / "plate.png"])
    with pytest.raises(InputError, match="no frames left"):
        open_frames([d / "reference.png"], exclude=[d / "reference.png"])


N = 128


def test_moire_process_on_a_folder_holding_the_reference_and_the_plate(tmp_path, capsys):
    """QA's layout end to end: the deposit is the last frame of the movie, not the plane."""
    g = synth.FringeGeometry()
    d = tmp_path / "run"
    d.mkdir()
    ref = synth.render(None, g, shape=(N, N), seed=7)
    cv2.imwrite(str(d / "reference.png"), ref.image)
    plate = synth.render(synth.plate_profile((N, N), (30, 30, 98, 98), 0.01), g, seed=7, frame_seed=40)
    cv2.imwrite(str(d / "plate.png"), plate.image)
    x = (np.arange(N) - 50) * g.pixel_size_m
    y = (np.arange(N) - N / 2) * g.pixel_size_m
    hs = [np.zeros((N, N))] + [synth.spreading_release(x, y, t, volume_m3=4e-6, start_radius_m=0.02,
                                                       end_semi_axes_m=(0.035, 0.03), travel_m=0.01)
                               for t in (0.6, 0.8, 1.0)]
    for i, fr in enumerate(synth.render_movie(hs, g, seed=7)):
        cv2.imwrite(str(d / f"f_{i:03d}.png"), fr.image)
    out = tmp_path / "exp.h5"
    argv = ["process", "--quiet", str(d), f"--reference={d / 'reference.png'}", f"--plate={d / 'plate.png'}",
            "--pixel-size-mm=0.8", "--fps=10", f"-o={out}"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    m = read_movie(out)
    assert m.thickness.shape[0] == 4  # the old code wrote 6 (plate and reference as frames 4 and 5)
    assert m.time[-1] == pytest.approx(0.2)  # release at frame 1
    h = np.where(m.fields["valid"][-1] > 0, m.thickness[-1], np.nan)
    fig, true = deposit_figures(h, m.x, m.y), deposit_figures(hs[-1], m.x, m.y)
    assert fig["max_thickness_m"] == pytest.approx(true["max_thickness_m"], rel=0.03)  # old: 0 (the plane)
    assert fig["volume_m3"] == pytest.approx(true["volume_m3"], rel=0.03)
    note = "plate.png (the --plate image), reference.png (the --reference image) lie among the frames given"
    assert note in err and note in m.attrs["notes"]
    assert sorted(os.path.basename(p) for p in m.parameters["excluded_from_frames"]) == ["plate.png",
                                                                                       "reference.png"]


def _synth_movie(d, n_flat=2):
    """Reference, plate and a movie (n_flat flat frames, then a spreading release) of moire.synth."""
    g = synth.FringeGeometry()
    d.mkdir(exist_ok=True)
    ref = synth.render(None, g, shape=(N, N), seed=7)
    cv2.imwrite(str(d / "reference.png"), ref.image)
    plate = synth.render(synth.plate_profile((N, N), (30, 30, 98, 98), 0.01), g, seed=7, frame_seed=40)
    cv2.imwrite(str(d / "plate.png"), plate.image)
    x = (np.arange(N) - 50) * g.pixel_size_m
    y = (np.arange(N) - N / 2) * g.pixel_size_m
    hs = [np.zeros((N, N))] * n_flat + [synth.spreading_release(x, y, t, volume_m3=4e-6, start_radius_m=0.02,
                                                                  end_semi_axes_m=(0.035, 0.03), travel_m=0.01)
                                        for t in (0.6, 0.8, 1.0)]
    (d / "frames").mkdir(exist_ok=True)
    for i, fr in enumerate(synth.render_movie(hs, g, seed=7)):
        cv2.imwrite(str(d / "frames" / f"f_{i:03d}.png"), fr.image)
    return hs


def test_reference_frames_holding_the_mass_are_refused_naming_the_frame(tmp_path, capsys):
    # QA qa10 F9: --reference-frames 0:4 of a movie whose mass appears at frame 2 averaged it into the
    # reference; the run then stopped blaming the plate ("its step has the wrong sign", "not flat")
    d = tmp_path / "rf"
    _synth_movie(d)
    out = tmp_path / "rf.h5"
    base = ["process", "--quiet", str(d / "frames"), f"--plate={d / 'plate.png'}", "--pixel-size-mm=0.8", "--fps=10",
            f"-o={out}"]
    assert main(base + ["--reference-frames=0:4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "reference frame 2 is not of the same flat plane as frame 0" in err[0]
    assert "--reference-frames 0:2" in err[0] and not out.exists()
    assert main(base + ["--reference-frames=0:2"]) == 0
    m = read_movie(out)
    assert m.thickness.shape[0] == 5 and m.attrs["release_frame"] == 2


def test_flat_reference_frames_with_flicker_and_noise_are_averaged(tmp_path):
    g = synth.FringeGeometry()
    d = tmp_path / "flat"
    d.mkdir()
    for i, gain in enumerate((1.0, 1.04, 0.97)):  # lamp flicker: +4 %, -3 %
        img = synth.render(None, g, shape=(N, N), seed=7, frame_seed=200 + i).image.astype(np.float64) * gain
        cv2.imwrite(str(d / f"f_{i:03d}.png"), np.clip(np.rint(img), 0, 255).astype(np.uint8))
    src = open_frames(d)
    ref = mframes.reference_from_frames(src, range(0, 3))
    assert ref.shape == (N, N)
    assert mframes._differs_from(list(src)[1], list(src)[0]) < 1e-3
