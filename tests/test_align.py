"""compare.align: resampling, the overlap-maximising transform, time matching, refusals."""

import numpy as np
import pytest

from compare.align import (
    AlignOptions,
    align_movies,
    check_compatible,
    estimate_transform,
    match_times,
    resample_field,
    search_time_offset,
    transform_field,
)
from moire.movie import InputError, ThicknessMovie

DX = 1e-3


def grid(nx0=-60, nx1=80, ny=45):
    x = (np.arange(nx0, nx1) + 0.5) * DX
    y = (np.arange(-ny, ny) + 0.5) * DX
    return x, y


def tear(X, Y, cx=0.0, a=0.03, b=0.015, hmax=4e-3):
    """A lopsided smooth mound (no symmetry, so shift and rotation are both visible)."""
    u, v = (X - cx) / a, Y / b
    r2 = u * u + v * v + 0.35 * u * v - 0.2 * u * u * u
    return np.clip(hmax * (1 - r2), 0.0, None) ** 1.5 / np.sqrt(hmax)


def moved(shape, x, y, sx, sy, rot):
    X, Y = np.meshgrid(x, y)
    c, s = np.cos(rot), np.sin(rot)
    return shape(c * (X - sx) + s * (Y - sy), -s * (X - sx) + c * (Y - sy))


def movie(frames, t, x, y, kind="experiment", angle=23.0):
    return ThicknessMovie(np.asarray(frames, np.float32), np.asarray(t, float), x, y, kind, angle)


def test_resample_reproduces_a_linear_field_and_propagates_unknowns():
    x, y = grid(-10, 10, 8)
    X, Y = np.meshgrid(x, y)
    h = 2.0 * X - 3.0 * Y + 1.0
    Xq = np.array([[0.00012, -0.0031], [0.0055, 0.0]])
    Yq = np.array([[0.0007, 0.0021], [-0.0043, 0.0]])
    np.testing.assert_allclose(resample_field(h, x, y, Xq, Yq), 2 * Xq - 3 * Yq + 1.0, rtol=0, atol=1e-12)
    h[8, 10] = np.nan  # the cell centred at (0.5, 0.5) mm
    out = resample_field(h, x, y, np.array([0.0004, 0.003]), np.array([0.0006, 0.003]))
    assert np.isnan(out[0]) and np.isfinite(out[1])
    assert np.isnan(resample_field(h, x, y, np.array([1.0]), np.array([0.0]))[0])  # off the grid


def test_transform_field_moves_a_field_by_shift_then_rotation():
    x, y = grid()
    X, Y = np.meshgrid(x, y)
    sx, sy, rot = 3e-3, -2e-3, np.deg2rad(10.0)
    got = transform_field(tear(X, Y), x, y, x, y, sx, sy, rot)
    want = moved(tear, x, y, sx, sy, rot)
    ok = np.isfinite(got)
    assert np.max(np.abs(got[ok] - want[ok])) < 0.03 * want.max()  # bilinear interpolation error


@pytest.mark.parametrize("sx_cells, sy_cells", [(2.37, -1.61), (-4.05, 0.48)])
def test_translation_recovered_to_a_tenth_of_a_cell(sx_cells, sy_cells):
    x, y = grid()
    X, Y = np.meshgrid(x, y)
    model = tear(X, Y)
    exp = moved(tear, x, y, sx_cells * DX, sy_cells * DX, 0.0)
    sx, sy, rot = estimate_transform(exp, np.ones(exp.shape, bool), x, y, model, x, y)
    assert abs(sx / DX - sx_cells) < 0.1 and abs(sy / DX - sy_cells) < 0.1 and rot == 0.0


def test_shift_and_rotation_recovered_to_a_tenth_of_a_cell():
    x, y = grid()
    X, Y = np.meshgrid(x, y)
    model = tear(X, Y)
    sx0, sy0, rot0 = 1.73 * DX, -2.41 * DX, np.deg2rad(1.8)
    exp = moved(tear, x, y, sx0, sy0, rot0)
    sx, sy, rot = estimate_transform(exp, np.ones(exp.shape, bool), x, y, model, x, y, rotation=True)
    radius = 0.035  # farthest point of the mound from the release point, m
    assert abs(sx - sx0) < 0.1 * DX and abs(sy - sy0) < 0.1 * DX
    assert abs(rot - rot0) * radius < 0.1 * DX


def test_invalid_experiment_pixels_do_not_pull_the_alignment():
    x, y = grid()
    X, Y = np.meshgrid(x, y)
    exp = moved(tear, x, y, 2e-3, 1e-3, 0.0)
    valid = np.ones(exp.shape, bool)
    valid[:, x > 0.05] = False
    exp_bad = np.where(valid, exp, 0.0)
    exp_bad[:, x > 0.05] = 9e-3  # garbage where the measurement failed
    sx, sy, _ = estimate_transform(exp_bad, valid, x, y, tear(X, Y), x, y)
    assert abs(sx - 2e-3) < 0.1 * DX and abs(sy - 1e-3) < 0.1 * DX


def test_model_on_a_coarser_grid_is_resampled_and_aligned():
    x, y = grid()
    xm = (np.arange(-40, 50) + 0.5) * 1.5e-3
    ym = (np.arange(-30, 30) + 0.5) * 1.5e-3
    t = [0.0, 1.0]
    Xm, Ym = np.meshgrid(xm, ym)
    exp = movie([moved(tear, x, y, 1.2e-3, -0.7e-3, 0.0)] * 2, t, x, y)
    model = movie([tear(Xm, Ym)] * 2, t, xm, ym, kind="simulation")
    pair = align_movies(exp, model)
    a = pair.alignment
    assert abs(a.shift_x_m - 1.2e-3) < 0.1 * DX and abs(a.shift_y_m + 0.7e-3) < 0.1 * DX
    assert pair.model.shape == (2, y.size, x.size)
    ok = pair.valid[0]
    assert np.max(np.abs(pair.model[0][ok] - pair.exp[0][ok])) < 0.05 * 4e-3


def test_release_alignment_keeps_a_runout_error_visible():
    """Aligning on the release must not slide a too-long model deposit back onto the measured one."""
    x, y = grid(-60, 160)
    X, Y = np.meshgrid(x, y)
    t = [0.0, 1.0, 2.0]
    exp = movie([tear(X, Y), tear(X, Y, cx=0.03), tear(X, Y, cx=0.05)], t, x, y)
    model = movie([tear(X, Y), tear(X, Y, cx=0.04), tear(X, Y, cx=0.07)], t, x, y, kind="simulation")
    pair = align_movies(exp, model)
    assert abs(pair.alignment.shift_x_m) < 0.1 * DX and pair.alignment.frame_time_s == 0.0
    deposit = align_movies(exp, model, AlignOptions(align_on="deposit")).alignment
    assert abs(deposit.shift_x_m + 0.02) < 0.1 * DX  # what aligning on the deposit would hide


def test_match_times_nearest_within_tolerance():
    ie, im = match_times(np.array([0.0, 0.04, 0.08, 0.5, 9.0]), np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5]))
    assert ie.tolist() == [0, 1, 2, 3] and im.tolist() == [0, 0, 1, 5]
    ie, im = match_times(np.array([0.3]), np.array([0.0, 0.1]), offset_s=0.2)
    assert ie.tolist() == [0] and im.tolist() == [1]


def test_time_offset_search_recovers_a_late_model():
    x, y = grid(-20, 120, 20)
    X, Y = np.meshgrid(x, y)
    te = np.arange(0, 2.0, 0.1)
    front = lambda t: 0.04 * t  # noqa: E731
    exp = np.stack([tear(X, Y, cx=front(t)) for t in te])
    tm = np.arange(0, 2.5, 0.05)
    model = np.stack([tear(X, Y, cx=front(t - 0.3)) for t in tm])  # model released 0.3 s late
    off = search_time_offset(exp, np.ones(exp.shape, bool), te, model, tm, max_offset_s=0.5)
    assert off == pytest.approx(-0.3, abs=1e-9)
    assert search_time_offset(exp, np.ones(exp.shape, bool), te, exp, te, max_offset_s=0.5) == 0.0


def test_time_offset_between_grid_values_is_refined():
    # the QA case: a model released 0.30 s late, experiment frames every 0.04 s, model every 0.1 s.
    # The grid of offsets (step 0.04 s) holds -0.28 and -0.32 but not -0.30: the refinement finds it.
    x, y = grid(-40, 100, 20)
    X, Y = np.meshgrid(x, y)
    front = lambda t: 0.03 * np.clip(t, 0, None)  # noqa: E731  (m; 3 mm per model frame)
    te = np.round(np.arange(0, 51) * 0.04, 10)
    tm = np.round(np.arange(0, 21) * 0.1, 10)
    exp = np.stack([tear(X, Y, cx=front(t)) for t in te])
    model = np.stack([tear(X, Y, cx=front(t - 0.3)) for t in tm])
    off = search_time_offset(exp, np.ones(exp.shape, bool), te, model, tm, max_offset_s=0.5)
    assert off == pytest.approx(-0.30, abs=0.004)  # the grid alone gave -0.32
    # a search narrower than a frame interval is refined too (the grid held only 0)
    model2 = np.stack([tear(X, Y, cx=front(t - 0.013)) for t in te])
    assert search_time_offset(exp, np.ones(exp.shape, bool), te, model2, te, max_offset_s=0.03) == pytest.approx(
        -0.013, abs=0.002)


def test_a_searched_time_offset_takes_the_shift_from_the_frames_it_pairs():
    # the same flow, its clock 0.5 s late: the translation read at offset 0 paired two different
    # moments of the flow (a 16 mm shift); read again after the search it is zero
    x, y = grid(-20, 160, 20)
    X, Y = np.meshgrid(x, y)
    t = np.arange(0, 2.0, 0.1)
    frames = np.stack([tear(X, Y, cx=0.05 * tt * tt) for tt in t])
    exp = movie(frames, t, x, y)
    late = movie(frames, t + 0.5, x, y, "simulation")
    for opts in (AlignOptions(time_offset_search_s=1.0), AlignOptions(time_offset_search_s=1.0, align_on="deposit")):
        a = align_movies(exp, late, opts).alignment
        assert a.time_offset_s == pytest.approx(-0.5, abs=1e-9)
        assert abs(a.shift_x_m) < 0.1 * DX and abs(a.shift_y_m) < 0.1 * DX, a
    for bad in (float("nan"), float("inf"), -1.0):
        with pytest.raises(InputError, match="time offset search"):
            align_movies(exp, late, AlignOptions(time_offset_search_s=bad))
    a = align_movies(exp, late, AlignOptions(time_offset_search_s=1e9)).alignment  # bounded by the spans
    assert a.time_offset_s == pytest.approx(-0.5, abs=1e-9)


def test_refusals_are_one_line_input_errors():
    x, y = grid(-10, 10, 5)
    h = np.ones((2, y.size, x.size)) * 1e-3
    e = movie(h, [0, 1], x, y)
    with pytest.raises(InputError, match="plane angles differ"):
        check_compatible(e, movie(h, [0, 1], x, y, "simulation", angle=25.0))
    with pytest.raises(InputError, match="do not overlap in space"):
        check_compatible(e, movie(h, [0, 1], x + 1.0, y, "simulation"))
    with pytest.raises(InputError, match="no valid thickness"):
        check_compatible(movie(h * np.nan, [0, 1], x, y), movie(h, [0, 1], x, y, "simulation"))
    with pytest.raises(InputError, match="do not overlap in time"):
        align_movies(e, movie(h, [5.0, 6.0], x, y, "simulation"))
    with pytest.raises(InputError, match="grid must be"):
        align_movies(e, movie(h, [0, 1], x, y, "simulation"), AlignOptions(grid="camera"))
    h3 = np.ones((3, y.size, x.size)) * 1e-3
    with pytest.raises(InputError, match="time does not increase: frame 2 at 0.5 s"):
        check_compatible(movie(h3, [0, 0.5, 0.5], x, y), movie(h3, [0, 1, 2], x, y, "simulation"))


def test_movies_with_decreasing_image_rows_are_aligned_like_increasing_ones():
    x, y = grid()
    X, Y = np.meshgrid(x, y)
    t = [0.0, 1.0]
    exp = movie([moved(tear, x, y, 1.5e-3, 0.8e-3, 0.0)] * 2, t, x, y)
    flipped = movie(exp.thickness[:, ::-1, :], t, x, y[::-1])  # rows running against y, as in an image
    model = movie([tear(X, Y)] * 2, t, x, y, kind="simulation")
    a = align_movies(exp, model).alignment
    b = align_movies(flipped, model).alignment
    assert abs(b.shift_x_m - 1.5e-3) < 0.1 * DX and abs(b.shift_y_m - 0.8e-3) < 0.1 * DX
    assert (a.shift_x_m, a.shift_y_m) == pytest.approx((b.shift_x_m, b.shift_y_m), abs=1e-9)


def test_a_shadow_under_the_mass_does_not_bias_the_shift():
    """A hole in the measurement on one flank: plain overlap would drag the model out of it."""
    x, y = grid()
    X, Y = np.meshgrid(x, y)
    sx0, sy0 = 0.63 * DX, -0.37 * DX
    exp = moved(tear, x, y, sx0, sy0, 0.0)
    valid = ~((X > 0.012) & (X < 0.03) & (np.abs(Y) < 0.01))  # shadow behind the crest
    assert np.count_nonzero(~valid & (exp > 0)) > 200
    sx, sy, _ = estimate_transform(np.where(valid, exp, np.nan), valid, x, y, tear(X, Y), x, y)
    assert abs(sx - sx0) < 0.1 * DX and abs(sy - sy0) < 0.1 * DX


def test_rotation_is_read_on_the_deposit_when_the_release_is_round():
    """A round cap shows no rotation; the camera's rotation is found on the elongated deposit."""
    x, y = grid(-60, 160)
    X, Y = np.meshgrid(x, y)
    rot0, sx0, sy0 = np.deg2rad(1.5), 0.8 * DX, -0.6 * DX
    cap = lambda X, Y: np.clip(6e-3 * (1 - (X ** 2 + Y ** 2) / 0.02 ** 2), 0.0, None)  # noqa: E731
    deposit = lambda X, Y: tear(X, Y, cx=0.04, a=0.06, b=0.02)  # noqa: E731
    t = [0.0, 1.0]
    model = movie([cap(X, Y), deposit(X, Y)], t, x, y, kind="simulation")
    exp = movie([moved(cap, x, y, sx0, sy0, rot0), moved(deposit, x, y, sx0, sy0, rot0)], t, x, y)
    a = align_movies(exp, model, AlignOptions(rotation=True)).alignment
    assert abs(a.rotation_rad - rot0) * 0.1 < 0.1 * DX  # over the deposit's 10 cm
    assert abs(a.shift_x_m - sx0) < 0.1 * DX and abs(a.shift_y_m - sy0) < 0.1 * DX


def test_rotation_read_on_the_deposit_survives_a_shadow_on_the_release():
    x, y = grid(-60, 160)
    X, Y = np.meshgrid(x, y)
    rot0 = np.deg2rad(-1.2)
    cap = lambda X, Y: np.clip(6e-3 * (1 - (X ** 2 + Y ** 2) / 0.02 ** 2), 0.0, None)  # noqa: E731
    deposit = lambda X, Y: tear(X, Y, cx=0.04, a=0.06, b=0.02)  # noqa: E731
    t = [0.0, 1.0]
    model = movie([cap(X, Y), deposit(X, Y)], t, x, y, kind="simulation")
    release = moved(cap, x, y, 0.0, 0.0, rot0)
    release[(X > 0.008) & (X < 0.018) & (np.abs(Y) < 0.006)] = np.nan  # shadow on the cap's flank
    exp = movie([release, moved(deposit, x, y, 0.0, 0.0, rot0)], t, x, y)
    a = align_movies(exp, model, AlignOptions(rotation=True)).alignment
    assert abs(a.rotation_rad - rot0) * 0.1 < 0.1 * DX
    assert abs(a.shift_x_m) < 0.1 * DX and abs(a.shift_y_m) < 0.1 * DX
