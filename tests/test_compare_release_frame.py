"""compare.align: the release alignment needs a release the experiment measured (QA qa8, item 4).

A box release's steep walls are all masked in the experiment's release frame: the translation read
there was 21.4 mm where the truth is ~0 (runout error +9.9 %, Jaccard 0.851 against 0.970 aligned
on the deposits), with no warning.
"""

import numpy as np
import pytest

from compare.align import AlignOptions, align_movies
from compare.report import compare_movies
from moire.movie import ThicknessMovie

DX = 2e-3
X = -0.1 + (np.arange(200) + 0.5) * DX
Y = -0.06 + (np.arange(60) + 0.5) * DX
T = np.round(np.arange(0, 11) * 0.1, 10)


def box_flow(t):
    """A 4 cm box of 6 mm at the origin that slumps into a mound moving 0.1 m downslope by 1 s."""
    s = min(t, 1.0)
    Xg, Yg = np.meshgrid(X, Y)
    if t == 0:
        return np.where((np.abs(Xg) < 0.02) & (np.abs(Yg) < 0.02), 6e-3, 0.0)
    a = 0.03 + 0.05 * s
    return np.clip(3e-3 * (1 - ((Xg - 0.1 * s) / a) ** 2 - (Yg / 0.03) ** 2), 0, None)


def movies(mask_release=True):
    h = np.stack([box_flow(t) for t in T]).astype(np.float32)
    valid = np.ones(h.shape, np.uint8)
    if mask_release:
        # the release frame: the box (and its walls, a cell around) unmeasured
        Xg, Yg = np.meshgrid(X, Y)
        valid[0][(np.abs(Xg) < 0.024) & (np.abs(Yg) < 0.024)] = 0
        # speckle on the bare plane beside it, where the correlation finds something
        rng = np.random.default_rng(3)
        h[0] += np.where(valid[0] == 1, rng.normal(0, 2e-4, h[0].shape), 0).astype(np.float32)
    he = np.where(valid == 1, h, np.nan).astype(np.float32)
    exp = ThicknessMovie(he, T, X, Y, "experiment", 26.0, fields={"valid": valid})
    model = ThicknessMovie(np.stack([box_flow(t) for t in T]).astype(np.float32), T, X, Y, "simulation", 26.0,
                           attrs={"time_to_rest_s": 1.0})
    return exp, model


def test_a_masked_release_is_not_aligned_on_and_the_report_says_so():
    exp, model = movies()
    pair = align_movies(exp, model)
    # the same flow on both sides: the truth is no shift
    assert abs(pair.alignment.shift_x_m) < 0.25 * DX and abs(pair.alignment.shift_y_m) < 0.25 * DX
    assert pair.align_frame == "first measured" and pair.alignment.frame_time_s == pytest.approx(0.1)
    assert pair.release_measured_fraction == 0.0
    s = compare_movies(exp, model)
    assert s["alignment"]["aligned_on_frame"] == "first measured"
    assert s["alignment"]["release_measured_fraction"] == 0.0
    assert "measured 0 % of the model's release footprint" in s["notes"][0]
    assert s["contours"][0]["jaccard"] == pytest.approx(1.0, abs=1e-6)
    assert s["deposit"]["relative_error"]["runout_m"] == pytest.approx(0.0, abs=1e-9)
    # no frame measured enough: the deposits are aligned
    pair = align_movies(exp, model, AlignOptions(min_release_measured=1.01))
    assert pair.align_frame == "deposit" and pair.alignment.frame_time_s == pytest.approx(1.0)
    assert "the deposits were aligned instead" in pair.align_note


def test_a_measured_release_is_aligned_on():
    exp, model = movies(mask_release=False)
    pair = align_movies(exp, model)
    assert pair.align_frame == "release" and pair.align_note is None
    assert pair.release_measured_fraction == 1.0 and pair.alignment.frame_time_s == 0.0
