"""compare: figures that differ by round-off are the same figures (QA round trip qa8, item 1).

A model wholly inside the experiment's field, on a larger grid, had its figures on the extended grid
differ from those within the field by round-off (volume 1.2149998624382518e-4 against ...521e-4,
a front one cell away by 0.0012 m against a cell of 0.00119999999999999 m), which raised a false
"the model's mass extends beyond the compared region" note and a needless deposit.model_in_field.
"""

import numpy as np
import pytest

from compare.metrics import front_stop_time
from compare.report import _same_figures, compare_movies
from moire.movie import ThicknessMovie

CELL = 0.0011999999999999927  # the QA grid's x[1] - x[0]


def test_figures_equal_to_round_off_are_the_same_and_real_differences_are_not():
    a = {"volume_m3": 1.2149998624382518e-4, "runout_m": 0.6047311632870864, "front_stop_s": 10.8,
         "time_to_rest_s": None, "max_thickness_m": 1.0040826164186e-3}
    b = dict(a, volume_m3=1.2149998624382521e-4, runout_m=0.6047311632870864 + 0.05 * CELL)
    assert _same_figures(a, b, CELL)
    assert not _same_figures(a, dict(a, runout_m=a["runout_m"] + 0.5 * CELL), CELL)  # half a cell is a difference
    assert not _same_figures(a, dict(a, volume_m3=1.2149e-4), CELL)  # 7e-5 relative
    assert not _same_figures(a, dict(a, time_to_rest_s=11.2), CELL)
    assert not _same_figures(a, dict(a, front_stop_s=10.856), CELL)


def test_a_front_step_of_exactly_one_cell_is_within_one_cell_whatever_the_round_off():
    # the QA model's fronts (m) on its last frames: one cell behind at 10.8 s, one cell ahead at
    # 10.95 and 11.1 s, at rest at 11.23 s; the distances of one cell differ from the cell by round-off
    t = np.array([10.5, 10.65, 10.799999999999999, 10.95, 11.1, 11.229760419820535])
    f = np.array([0.5999311632870863, 0.6011311632870864, 0.6035311632870863, 0.6059311632870863,
                  0.6059311632870863, 0.6047311632870864])
    cell = 0.0012000000000000066
    assert abs(f[2] - f[-1]) > cell > abs(f[3] - f[-1])  # the round-off
    # two cells away at 10.65 s, one cell at 10.8 s: the front is within a cell from 10.8 s on
    # (the old rule counted 10.8 s as away and interpolated between two distances of one cell: 10.856 s)
    assert front_stop_time(t, f, cell) == pytest.approx(10.8, abs=1e-9)


def _cap(x, y, x0):
    X, Y = np.meshgrid(x, y)
    return np.clip(3e-3 * (1 - ((X - x0) ** 2 + Y ** 2) / 0.03 ** 2), 0, None)


def test_a_model_inside_the_field_on_a_larger_grid_has_no_in_field_figures_nor_note():
    dx = 1.2e-3
    xe = -0.0703 + np.arange(300) * dx
    ye = -0.0599 + np.arange(100) * dx
    xm = -0.1483 + np.arange(500) * dx  # the model's grid, larger on every side
    ym = -0.1081 + np.arange(180) * dx
    t = np.arange(0, 11) * 0.15
    x0 = lambda tt: 0.05 + 0.1 * min(tt / 1.2, 1.0)  # noqa: E731
    he = np.stack([_cap(xe, ye, x0(tt)) for tt in t]).astype(np.float32)
    hm = np.stack([_cap(xm, ym, x0(tt)) for tt in t]).astype(np.float32)
    exp = ThicknessMovie(he, t, xe, ye, "experiment", 25.0, fields={"valid": np.ones(he.shape, np.uint8)})
    model = ThicknessMovie(hm, t, xm, ym, "simulation", 25.0, attrs={"time_to_rest_s": 1.2})
    s = compare_movies(exp, model, align_on="none")
    dep = s["deposit"]
    assert "model_in_field" not in dep
    assert not any("extends beyond" in n for n in s["notes"])
    assert dep["model"]["volume_m3"] == pytest.approx(dep["experiment"]["volume_m3"], rel=1e-5)
    assert dep["relative_error"]["runout_m"] == pytest.approx(0.0, abs=1e-9)
    # the front arrives at 0.15 + 0.03 m at 1.2 s on both sides (fronts sampled every 0.15 s)
    assert dep["model"]["front_stop_s"] == pytest.approx(dep["experiment"]["front_stop_s"], abs=1e-9)
