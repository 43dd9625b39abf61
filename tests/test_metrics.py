"""compare.metrics on analytic shapes: ellipses, circles, known profiles."""

import math

import numpy as np
import pytest

from compare.metrics import (
    centreline_profile,
    contour_distances,
    contour_levels,
    deposit_comparison,
    frame_scores,
    jaccard,
    level_scores,
    profile_errors,
    relative_errors,
)

DX = 1e-3
X0 = (np.arange(-120, 120) + 0.5) * DX
Y0 = (np.arange(-70, 70) + 0.5) * DX
X, Y = np.meshgrid(X0, Y0)


def paraboloid(a, b, hmax=4e-3, cx=0.0, cy=0.0):
    """h = hmax (1 - ((x-cx)/a)^2 - ((y-cy)/b)^2)+ : the region h > l is an ellipse of
    semi-axes a sqrt(1 - l/hmax), b sqrt(1 - l/hmax)."""
    return np.clip(hmax * (1 - ((X - cx) / a) ** 2 - ((Y - cy) / b) ** 2), 0.0, None)


def test_ellipse_length_and_width_to_a_cell():
    level = 0.5e-3
    f = math.sqrt(1 - level / 4e-3)
    for a, b in ((0.081, 0.043), (0.0637, 0.0512)):
        d = deposit_comparison(paraboloid(a, b), paraboloid(a, b), X0, Y0, contour_m=level)
        assert abs(d["experiment"]["deposit_length_m"] - 2 * a * f) <= DX
        assert abs(d["experiment"]["deposit_width_m"] - 2 * b * f) <= DX
        assert d["experiment"]["max_thickness_m"] == pytest.approx(4e-3, rel=1e-3)
        assert all(v == 0.0 for v in d["relative_error"].values() if np.isfinite(v))


def test_jaccard_of_nested_ellipses_is_their_area_ratio():
    he, hm = paraboloid(0.08, 0.04), paraboloid(0.07, 0.033)
    for level in (0.5e-3, 1.5e-3, 3e-3):
        exact = (0.07 * 0.033) / (0.08 * 0.04)  # same factor (1 - l/hmax) on both areas
        assert abs(jaccard(he, hm, level) - exact) < 0.01


def test_jaccard_of_shifted_discs_is_the_lens_formula():
    r, d = 0.05, 0.023
    level = 0.0  # h > 0 is the disc of radius r
    lens = 2 * r * r * math.acos(d / (2 * r)) - d / 2 * math.sqrt(4 * r * r - d * d)
    exact = lens / (2 * math.pi * r * r - lens)
    j = jaccard(paraboloid(r, r), paraboloid(r, r, cx=d), level)
    assert abs(j - exact) < 0.01


def test_contour_distance_of_concentric_circles_is_the_radius_difference():
    level = 2e-3  # h > level is the disc of radius R / sqrt(2)
    r1, r2 = 0.04 / math.sqrt(2), 0.047 / math.sqrt(2)
    mean, haus = contour_distances(paraboloid(0.04, 0.04), paraboloid(0.047, 0.047), X0, Y0, level)
    assert mean == pytest.approx(r2 - r1, abs=0.05 * DX)
    assert haus == pytest.approx(r2 - r1, abs=0.05 * DX)


def test_hausdorff_of_shifted_circles_is_the_shift():
    d = 3.3e-3
    mean, haus = contour_distances(paraboloid(0.04, 0.04), paraboloid(0.04, 0.04, cx=d), X0, Y0, 1e-3)
    assert haus == pytest.approx(d, abs=0.05 * DX)
    # mean distance between two unit circles offset by d: (2/pi) d for d << r
    assert mean == pytest.approx(2 / math.pi * d, rel=0.05)


def test_identical_fields_score_perfectly():
    h = paraboloid(0.06, 0.03) + 0.3e-3 * np.sin(X / 0.01) * (paraboloid(0.06, 0.03) > 0)
    s = frame_scores(h, h, X0, Y0)
    assert s["jaccard"] == 1.0 and s["profile_rmse_m"] == 0.0 and s["profile_max_error_m"] == 0.0
    assert s["front_x_m"]["experiment"] == s["front_x_m"]["model"]
    assert len(s["contours"]) == 8
    for c in s["contours"]:
        assert c["jaccard"] == 1.0 and c["mean_distance_m"] == 0.0 and c["hausdorff_m"] == 0.0


def test_invalid_experiment_pixels_are_left_out():
    he, hm = paraboloid(0.06, 0.03), paraboloid(0.05, 0.03)
    valid = np.ones(he.shape, bool)
    valid[:, :30] = False
    garbage = he.copy()
    garbage[:, :30] = 7e-3  # nonsense where the phase was not trusted
    a = frame_scores(he, hm, X0, Y0, valid)
    b = frame_scores(garbage, hm, X0, Y0, valid)
    assert a == b
    assert jaccard(garbage, hm, 0.5e-3, valid) == jaccard(he, hm, 0.5e-3, valid)


def test_centreline_profile_interpolates_between_rows_at_y0():
    h = np.tile(Y0[:, None] * 2.0 + 1.0, (1, 5))  # linear in y: value at y = 0 is 1
    np.testing.assert_allclose(centreline_profile(h, Y0), 1.0, rtol=0, atol=1e-12)
    assert np.all(np.isnan(centreline_profile(h, Y0, y0_m=5.0)))


def test_profile_errors_of_a_constant_offset_over_the_mass():
    p = np.r_[np.zeros(20), np.full(30, 3e-3), np.zeros(20)]
    q = p + np.r_[np.zeros(20), np.full(30, 0.4e-3), np.zeros(20)]
    e = profile_errors(p, q)
    assert e["rmse_m"] == pytest.approx(0.4e-3) and e["max_error_m"] == pytest.approx(0.4e-3)


def test_levels_and_relative_errors():
    np.testing.assert_allclose(contour_levels(np.array([2.2e-3]), np.array([1.0e-3])), [0.5e-3, 1e-3, 1.5e-3, 2e-3])
    r = relative_errors({"a": 2.0, "b": 0.0, "c": "x"}, {"a": 3.0, "b": 1.0, "c": "y"})
    assert r["a"] == 0.5 and math.isnan(r["b"]) and "c" not in r
    ls = level_scores(paraboloid(0.05, 0.05, hmax=1.2e-3), paraboloid(0.05, 0.05, hmax=2.2e-3), X0, Y0,
                      contour_levels(paraboloid(0.05, 0.05, hmax=1.2e-3), paraboloid(0.05, 0.05, hmax=2.2e-3)))
    # only the model reaches 1.5, 2 mm: no contour to compare there (scored only where both have a region)
    assert math.isnan(ls[-1]["jaccard"]) and math.isnan(ls[-1]["hausdorff_m"])
    assert ls[-1]["cells"]["experiment"] == 0 and ls[-1]["cells"]["model"] > 100
    assert ls[0]["jaccard"] > 0.3  # 0.5 mm: both have a region


def test_front_stop_time():
    from compare.metrics import front_stop_time

    t = np.arange(6) * 0.5
    # between the last frame away (0.1 m off at 1.0 s) and the next (at rest): where 1 mm is crossed
    assert front_stop_time(t, np.array([0.0, 0.1, 0.2, 0.3, 0.3005, 0.3]), 1e-3) == pytest.approx(1.495, abs=1e-12)
    assert front_stop_time(t, np.full(6, 0.2), 1e-3) == 0.0
    assert math.isnan(front_stop_time(t, np.r_[np.zeros(5), np.nan], 1e-3))
    assert front_stop_time(t, np.array([0.3, np.nan, 0.1, 0.3, 0.3, 0.3]), 1e-3) == pytest.approx(1.4975, abs=1e-12)
    # a frame without a front says nothing of it: skipped, the front at rest throughout (QA qa10 F14: it was 2.0,
    # the frame after it)
    assert front_stop_time(t, np.array([0.3, 0.3, 0.3, np.nan, 0.3, 0.3]), 1e-3) == 0.0
    # a front arriving linearly at 0.995238 s (within 1 mm of its rest position): the same from any sampling
    front = lambda tt: 0.04 + 0.21 * np.clip(tt, 0, 1)  # noqa: E731
    for dt in (0.04, 0.1, 0.25):
        tt = np.round(np.arange(0, int(round(2 / dt)) + 1) * dt, 10)
        assert front_stop_time(tt, front(tt), 1e-3) == pytest.approx(1 - 1e-3 / 0.21, abs=1e-9)
