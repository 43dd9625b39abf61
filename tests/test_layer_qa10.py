"""A static layer over the whole field from the first frame (QA qa10 F5).

The paper's second set of experiments releases a cap on a static layer 2-3 mm thick that
covers the plane; the reference is the bare plane, taken before the layer was made. No frame
shows the bare plane, so the first frame's phase from the reference cannot be anchored at the
plane's level. It was all NaN from 1.88 rad of layer phase (the temporal step limit; the spatial
fallback trusts only regions with bare plane), read negative beyond pi, and the origin was the
centroid of the whole field. Now the layer's whole cycles put it in [0, 2 pi) in the direction
of positive thickness (a layer thinner than one fringe's worth), the notes say so, and the
origin is the centre of the relief above the layer.

Recordings are rendered here with moire.synth (fixed seeds), calibrated on a 10 mm plate.
"""

from __future__ import annotations

import numpy as np
import pytest

from moire import synth
from moire.calibrate import calibrate_plate
from moire.geometry import GeometryCalibration
from moire.movie import InputError
from moire.phase import unwrap_first, unwrap_spatial, wrap
from moire.pipeline import ProcessOptions, process

N = 192
PLATE_BOX = (30, 40, 120, 130)
MOUND_X, MOUND_Y = 60.0, 96.0  # the mound's centre at rest (px)


MOUND_R = 36.0  # px: gentle enough to be trusted whole (largest slope 0.21)
SPEED = 5.0  # px per frame once released


def mound(cx: float, cy: float = MOUND_Y, h0: float = 4e-3, r0: float = MOUND_R, n: int = N) -> np.ndarray:
    """A smooth mound h0 (1 - r^2)^2 of radius r0 px centred at (cx, cy) px (m)."""
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float64)
    r2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / r0 ** 2
    return np.where(r2 < 1.0, h0 * (1.0 - r2) ** 2, 0.0)


def layer_movie(layer_m: float, n_rest: int = 3, n_move: int = 3, speed_px: float = SPEED):
    """The mound resting on a uniform layer (frames 0..n_rest-1), then moving downslope (+x)."""
    hs = [layer_m + mound(MOUND_X)] * n_rest
    hs += [layer_m + mound(MOUND_X + speed_px * (k + 1)) for k in range(n_move)]
    return hs


def record(hs, g: synth.FringeGeometry, seed: int = 7):
    cam = synth.CameraModel()
    ref = synth.render(None, g, cam, shape=(N, N), seed=seed)
    plate = synth.render(synth.plate_profile((N, N), PLATE_BOX, 0.01), g, cam, seed=seed, frame_seed=seed + 77)
    cal = calibrate_plate(ref.image, [(plate.image, 0.01)])
    return ref.image, cal, [t.image for t in synth.render_movie(hs, g, cam, seed=seed)]


def far_from_mound(n: int = N, n_move: int = 3, margin_px: float = 8.0) -> np.ndarray:
    """Pixels of the layer alone in every frame (away from the mound's whole path and the borders)."""
    yy, xx = np.mgrid[0:n, 0:n]
    along = np.clip(xx, MOUND_X, MOUND_X + SPEED * n_move)  # nearest point of the centre's path
    near = np.hypot(xx - along, yy - MOUND_Y) < MOUND_R + margin_px
    inner = (yy > 20) & (yy < n - 20) & (xx > 20) & (xx < n - 20)
    return inner & ~near


@pytest.mark.parametrize("layer_mm, period_px, tan_a", [
    (4.0, 10.0, 0.7),   # 2.2 rad: beyond the temporal step limit, was all NaN
    (7.0, 10.0, 0.7),   # 3.85 rad: beyond pi, was all NaN
    (2.7, 6.3, 1.0),    # the paper's layer on a fine grid, 3.37 rad: wrapped to -2.91, read -2.34 mm
])
def test_a_layer_over_the_whole_field_is_measured_and_the_origin_is_the_mound(layer_mm, period_px, tan_a):
    g = synth.FringeGeometry(period_px=period_px, projector_angle_rad=float(np.arctan(tan_a)))
    layer_m = layer_mm * 1e-3
    hs = layer_movie(layer_m)
    ref, cal, frames = record(hs, g)
    res = process(frames, ref, cal, ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0), progress=False)
    m, rep = res.movie, res.report
    valid = m.fields["valid"].astype(bool)
    # (the cap's steep flanks may stay untrusted in its first frames, and a band of 1.6 periods along
    # the borders that the FFT's joint spoils; the layer is measured everywhere else: was 0 %)
    assert rep["kept_fraction"] >= 0.7, rep["kept_fraction"]
    far = far_from_mound()
    for i in range(len(hs)):
        assert valid[i][far].mean() >= 0.99, (i, valid[i][far].mean())
        read = float(np.median(m.thickness[i][far & valid[i]]))
        assert read == pytest.approx(layer_m, rel=0.03), (i, read)
    # layer + mound where trusted, to the measurement's accuracy
    last = valid[-1]
    err = m.thickness[-1][last] - hs[-1][last]
    assert np.sqrt(np.mean(err.astype(np.float64) ** 2)) < 0.15e-3
    assert np.nanmin(m.thickness) > -0.5e-3  # nothing reads below the plane
    # the origin: the mound's centre at rest (not the whole field's centroid, the image centre)
    ox, oy = rep["origin_px"]
    assert abs(ox - MOUND_X) < 2.0 and abs(oy - MOUND_Y) < 2.0, rep["origin_px"]
    assert rep["release_frame"] in (3, 4), rep["release_frame"]  # the mound moves from frame 3
    # the note names the layer's thickness and the fringe's (a layer thicker by one reads the same)
    fringe_mm = 2 * np.pi / cal.phase_per_m * 1e3
    note = [n for n in rep["notes"] if n.startswith("the first frame reads")]
    assert len(note) == 1 and "no bare plane in view" in note[0], rep["notes"]
    assert float(note[0].split("reads ")[1].split(" mm")[0]) == pytest.approx(layer_mm, rel=0.03)
    assert float(note[0].split("one fringe's thickness, ")[1].split(" mm")[0]) == pytest.approx(fringe_mm, abs=0.01)
    thicker = float(note[0].split("by a whole fringe (")[1].split(" mm) would read the same")[0])
    assert thicker == pytest.approx(layer_mm + fringe_mm, rel=0.03)
    assert not any("not measured" in n for n in rep["notes"]), rep["notes"]


def test_unwrap_places_a_layer_without_plane_in_0_to_2pi_of_positive_thickness():
    yy, xx = np.mgrid[0:64, 0:64].astype(np.float64)
    bump = 4.0 * np.exp(-((xx - 30) ** 2 + (yy - 32) ** 2) / 60.0)
    mask = np.ones((64, 64), dtype=bool)
    for sign in (1, -1):
        for layer in (0.9, 2.2, 3.4, 5.0):
            true = sign * (layer + bump)
            # without the direction (as before): no bare plane, untrusted; or anchored by the bump's
            # flank crossing 0, a whole cycle off
            u0, rel0 = unwrap_spatial(wrap(true), mask)
            assert not rel0.any() or np.abs(u0 - true).max() > 6.0, layer  # untrusted, or a cycle off
            u, rel = unwrap_spatial(wrap(true), mask, positive_sign=sign)
            assert rel.all()
            np.testing.assert_allclose(u, true, atol=1e-4)
            # the first frame: from the reference's zero phase it was NaN (2.2) or wrapped (3.4, 5.0)
            u1, ok1, r1 = unwrap_first(wrap(true).astype(np.float32), mask, positive_sign=sign)
            assert r1.no_plane and ok1.all() and r1.n_placed == mask.sum()
            np.testing.assert_allclose(u1, true, atol=1e-4)
        # a bare plane in view: unchanged, a region below the plane anchors by its plane alone
        true = sign * np.where(xx < 20, 0.0, 2.5 + bump)
        true = np.where((xx >= 18) & (xx < 20), np.nan, true)  # the plane and a second region apart
        mk = np.isfinite(true)
        u0, r0 = unwrap_spatial(wrap(np.nan_to_num(true)), mk)
        u, r = unwrap_spatial(wrap(np.nan_to_num(true)), mk, positive_sign=sign)
        np.testing.assert_array_equal(np.isnan(u), np.isnan(u0))
        assert r[:, :18].all() and not r[:, 25:].any()  # the region beside the plane stays a guess
        if sign > 0:  # as before (the old rule read the lowest phase as the plane's level)
            np.testing.assert_array_equal(r, r0)
            np.testing.assert_allclose(u[r], u0[r], atol=1e-6)
        _, ok1, r1 = unwrap_first(wrap(np.nan_to_num(true)).astype(np.float32), mk, positive_sign=sign)
        assert not r1.no_plane and r1.n_placed == 0


def test_a_first_frame_too_dark_to_tell_is_no_layer():
    # a dark first frame lit over a small patch only (a lamp warming up): nothing to say of a layer,
    # so no refusal for a calibration without the direction, and the patch is unwrapped as before
    w = np.full((64, 64), 2.5, dtype=np.float32)
    mask = np.zeros((64, 64), dtype=bool)
    mask[20:40, 20:40] = True
    u0, ok0, r0 = unwrap_first(w, mask)
    assert not r0.no_plane and r0.n_placed == 0
    u1, ok1, r1 = unwrap_first(w, mask, positive_sign=1)
    assert not r1.no_plane and r1.n_placed == 0
    np.testing.assert_array_equal(ok1, ok0)
    # lit over half the frame: the layer's rule applies
    mask[:, :32] = True
    u2, ok2, r2 = unwrap_first(w, mask, positive_sign=1)
    assert r2.no_plane and ok2[mask].all() and np.allclose(u2[mask], 2.5)


@pytest.mark.parametrize("layer_m", [2.7e-3, 4e-3])
def test_a_layer_with_no_known_direction_is_refused_in_one_line(layer_m):
    # a geometric calibration whose projector side is to be learned from a mass cannot place a
    # layer's whole cycles: refused, naming --projector-side (4 mm was all NaN, exit 0; 2.7 mm, 1.49
    # rad, was read from the reference's 0, the origin the whole field's centroid)
    g = synth.FringeGeometry()
    hs = [np.full((N, N), layer_m) + mound(MOUND_X)] * 2
    ref, _, frames = record(hs, g)
    geo = GeometryCalibration(L_m=0.8, D_m=0.1, pixel_size_m=g.pixel_size_m, axis_x_px=N / 2, axis_y_px=N / 2)
    with pytest.raises(InputError, match="no bare plane.*--projector-side"):
        process(frames, ref, geo, ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0), progress=False)


def test_a_sign_that_makes_the_mound_a_hole_in_the_layer_is_refused():
    # the mass stands out of the layer, not of 0: a plate factor (or a stated projector side) of the
    # wrong sign made the resting mound a 4 mm hole in a layer read 7.4 mm, origin at the image
    # centre, exit 0; as on a bare plane, it is refused; the right sign is not
    from dataclasses import replace

    g = synth.FringeGeometry()
    ref, cal, frames = record(layer_movie(4e-3, n_rest=2, n_move=0), g)
    opts = ProcessOptions(pixel_size_m=g.pixel_size_m, fps=10.0)
    with pytest.raises(InputError, match="makes the mass of frame 0 thinner than the plane"):
        process(frames, ref, replace(cal, phase_per_m=-cal.phase_per_m), opts, progress=False)
    rep = process(frames, ref, cal, opts, progress=False).report
    assert abs(rep["origin_px"][0] - MOUND_X) < 2.0 and abs(rep["origin_px"][1] - MOUND_Y) < 2.0
