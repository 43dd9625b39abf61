"""compare.metrics: levels and outlines are scored only where there is a region to score (QA qa8, item 5).

QA: times[k] Jaccard 0.0 where the experiment had a single pixel above the outline and the model
none; a contour level above the model's maximum by round-off (1.0008 mm against 1 mm, 19 cells
against 13755) gave Jaccard 0.0007 and a 0.6 m Hausdorff distance.
"""

import math

import numpy as np
import pytest

from compare.metrics import MIN_REGION_CELLS, frame_scores, level_scores, outline_jaccard

DX = 1e-3
X = (np.arange(200) - 100 + 0.5) * DX
Y = (np.arange(120) - 60 + 0.5) * DX


def cap(x0, r, hmax):
    Xg, Yg = np.meshgrid(X, Y)
    return np.clip(hmax * (1 - ((Xg - x0) ** 2 + Yg ** 2) / r ** 2), 0, None)


def test_a_pixel_above_the_outline_against_nothing_is_not_scored():
    he = np.zeros((Y.size, X.size))
    he[60, 100] = 0.8e-3  # one noisy pixel
    hm = np.zeros_like(he)
    assert math.isnan(outline_jaccard(he, hm, 0.5e-3))
    assert math.isnan(frame_scores(he, hm, X, Y)["jaccard"])
    # a real deposit against nothing is a real 0, and a pixel of noise does not change a real score
    hd = cap(0.0, 0.03, 2e-3)
    assert outline_jaccard(hd, hm, 0.5e-3) == 0.0
    assert outline_jaccard(hd + he, hd, 0.5e-3) == 1.0
    assert MIN_REGION_CELLS == 9


def test_a_level_one_side_reaches_by_round_off_is_not_scored():
    he = cap(0.0, 0.05, 1.25e-3)  # reaches 1 mm on a disc of radius 0.05 sqrt(0.2) = 22 mm
    hm = cap(0.01, 0.05, 1.0008e-3)  # above 1 mm on a disc of 1.4 mm: a handful of cells
    ls = level_scores(he, hm, X, Y, np.array([0.5e-3, 1e-3]))
    lo, hi = ls
    # outlines at 0.5 mm: circles of 38.7 mm and 35.4 mm, 10 mm apart: Hausdorff 10 + 3.3 mm
    r_e, r_m = 0.05 * math.sqrt(1 - 0.5 / 1.25), 0.05 * math.sqrt(1 - 0.5 / 1.0008)
    assert lo["hausdorff_m"] == pytest.approx(0.01 + r_e - r_m, abs=0.5 * DX) and lo["jaccard"] > 0.6
    assert 0 < hi["cells"]["model"] < MIN_REGION_CELLS and hi["cells"]["experiment"] > 1000
    assert math.isnan(hi["jaccard"]) and math.isnan(hi["mean_distance_m"]) and math.isnan(hi["hausdorff_m"])
    # 19 cells against the experiment's thousands: more than a handful, still 0.03 % of the model's outline
    hm2 = cap(0.01, 0.05, 1.0025e-3)
    hi2 = level_scores(he, hm2, X, Y, np.array([1e-3]))[0]
    assert hi2["cells"]["model"] >= MIN_REGION_CELLS and math.isnan(hi2["jaccard"])
    # a level both reach on real regions is scored
    hm3 = cap(0.01, 0.05, 1.2e-3)
    hi3 = level_scores(he, hm3, X, Y, np.array([1e-3]))[0]
    assert hi3["jaccard"] > 0.5 and hi3["hausdorff_m"] < 0.02
