"""compare (QA qa10): a release frame that does not determine the translation (F2), and the model's
film beyond the camera's field in the volume compared (F3).

The movies are analytic, written here with their ground truth: the experiment is the model's flow
moved by a known translation (F2), or the same flow on a smaller, finer grid (F3).
"""

import re

import numpy as np
import pytest
from scipy import ndimage

from compare.align import AlignOptions, align_movies, translation_information
from compare.report import compare_movies
from moire.movie import ThicknessMovie


def grid(x0, x1, dx):
    return x0 + (np.arange(int(round((x1 - x0) / dx))) + 0.5) * dx


# --- F2: a box whose steep walls are masked in its release frame ---------------------------------
DXE, DXM = 2e-3, 3e-3
XE, YE = grid(-0.07, 0.21, DXE), grid(-0.08, 0.08, DXE)
XM, YM = grid(-0.099, 0.249, DXM), grid(-0.099, 0.099, DXM)
T = np.round(np.arange(0, 11) * 0.1, 10)
SHIFT = (3.5e-3, -2.0e-3)  # the experiment = the model moved by this (m)
H_BOX = 12e-3


def ramp(u, w=1.5e-3):
    """0 outside, 1 inside, linear over 2 w across u = 0 (a box's wall, m)."""
    return np.clip(0.5 + u / (2 * w), 0.0, 1.0)


def box_flow(x, y, t, sx=0.0, sy=0.0):
    """An 8 x 8 cm box of 12 mm at (sx, sy) at t = 0 (flat top, walls 3 mm wide), then a mound of the
    same volume spreading and moving 8 cm downslope by 1 s."""
    X, Y = np.meshgrid(x - sx, y - sy)
    if t == 0:
        return H_BOX * ramp(0.04 - np.abs(X)) * ramp(0.04 - np.abs(Y))
    s = min(t, 1.0)
    a, b = 0.05 + 0.04 * s, 0.05 + 0.01 * s
    h0 = 2 * H_BOX * 0.08 * 0.08 / (np.pi * a * b)  # the box's volume
    return np.clip(h0 * (1 - ((X - 0.08 * s) / a) ** 2 - (Y / b) ** 2), 0, None)


def box_movies(grow_px=1):
    he = np.stack([box_flow(XE, YE, t, *SHIFT) for t in T])
    valid = np.ones(he.shape, np.uint8)
    gy, gx = np.gradient(he[0], YE, XE)
    walls = np.hypot(gx, gy) > 0.3  # what the fringes cannot follow, and a band around it
    if grow_px:
        walls = ndimage.binary_dilation(walls, iterations=grow_px)
    valid[0][walls] = 0
    exp = ThicknessMovie(np.where(valid == 1, he, np.nan).astype(np.float32), T, XE, YE, "experiment", 24.0,
                         fields={"valid": valid})
    hm = np.stack([box_flow(XM, YM, t) for t in T]).astype(np.float32)
    model = ThicknessMovie(hm, T, XM, YM, "simulation", 24.0, attrs={"time_to_rest_s": 1.0})
    return exp, model


def test_a_box_with_masked_walls_carries_no_translation_signal():
    exp, model = box_movies()
    he0 = np.where(exp.valid[0], exp.thickness[0], np.nan)
    # most of the footprint is measured (its flat top) ...
    foot = box_flow(XE, YE, 0.0, *SHIFT) > 0.5e-3
    assert 0.5 < np.isfinite(he0)[foot].mean() < 0.9
    # ... but none of what places it: at the true translation and at 2 mm off it alike
    for s in (SHIFT, (SHIFT[0] - 2e-3, SHIFT[1] + 2e-3)):
        assert translation_information(he0, np.isfinite(he0), XE, YE, model.thickness[0], XM, YM, *s) < 0.01
    he1 = exp.thickness[1]
    assert translation_information(he1, np.isfinite(he1), XE, YE, model.thickness[1], XM, YM,
                                   *SHIFT) == pytest.approx(1.0, abs=1e-6)
    # half of a smooth mound's gradient hidden (its downslope half unmeasured): about half the signal along x
    half = np.isfinite(he1) & (XE[None, :] < 0.08 * 0.1 + SHIFT[0])
    f = translation_information(he1, half, XE, YE, model.thickness[1], XM, YM, *SHIFT)
    assert 0.4 < f < 0.6


@pytest.mark.parametrize("grow_px", [1, 2])
def test_a_release_that_does_not_fix_the_translation_is_not_aligned_on(grow_px):
    exp, model = box_movies(grow_px)
    pair = align_movies(exp, model)
    # before: the flat top fitted every shift within the masked band: (3.50, -2.00) mm read as
    # (4.00, -2.00) / (4.08, -1.34) mm for these walls, runout +1.18 %, Jaccard 0.9935 / 0.9844
    assert pair.alignment.shift_x_m == pytest.approx(SHIFT[0], abs=0.05 * DXE)
    assert pair.alignment.shift_y_m == pytest.approx(SHIFT[1], abs=0.05 * DXE)
    assert pair.align_frame == "first measured" and pair.alignment.frame_time_s == pytest.approx(0.1)
    assert pair.release_measured_fraction > 0.5  # enough footprint: the old test alone let it through
    assert pair.release_gradient_fraction < 0.01 and pair.aligned_gradient_fraction > 0.99
    s = compare_movies(exp, model)
    a = s["alignment"]
    assert a["aligned_on_frame"] == "first measured" and a["release_gradient_fraction"] < 0.01
    assert "does not determine the translation" in s["notes"][0]
    assert "aligned on the first matched frame that measured enough of both the model's footprint and its " \
           "translation signal (100 %), t = 0.1 s" in s["notes"][0]
    assert s["contours"][0]["jaccard"] > 0.999
    assert s["deposit"]["relative_error"]["runout_m"] == pytest.approx(0.0, abs=1e-9)
    assert s["deposit_difference_m"]["rear_m"] == pytest.approx(0.0, abs=1e-9)
    assert s["profile"]["rmse_m"] < 2e-5


def test_when_no_frame_fixes_the_translation_the_deposits_are_aligned_and_the_note_says_so():
    exp, model = box_movies()
    # only the release and the deposit; the deposit's downslope half unmeasured: no frame suffices
    keep = [0, T.size - 1]
    valid = exp.valid[keep].astype(np.uint8)
    valid[1][:, XE > 0.08 + SHIFT[0]] = 0
    he = np.where(valid == 1, exp.thickness[keep], np.nan).astype(np.float32)
    e2 = ThicknessMovie(he, T[keep], XE, YE, "experiment", 24.0, fields={"valid": valid})
    pair = align_movies(e2, model, AlignOptions(min_release_gradient=0.6))
    assert pair.align_frame == "deposit" and pair.alignment.frame_time_s == pytest.approx(1.0)
    assert 0.3 < pair.aligned_gradient_fraction < 0.6
    assert "no matched frame did, so the deposits were aligned instead" in pair.align_note
    assert "the translation is uncertain" in pair.align_note


def test_a_frame_whose_mass_is_cut_by_the_fields_upslope_edge_is_not_aligned_on():
    """QA F10: a camera downstream of the release (its field starts at x = 3 cm; the 2 cm cap released
    at the origin is out of it, the front enters at ~0.1 s): the first frame with mass in the field
    shows the front's tip only, the rest of the model's mass and of its outline beyond the field.
    Before: (-4, -2) mm read as (-2.50, +2.13) mm there (t = 0.1 s), runout +2.2 %, Jaccard 0.848."""
    t = np.round(np.arange(0, 13) * 0.1, 10)
    xe, ye = grid(0.03, 0.14, 1e-3), grid(-0.06, 0.06, 1e-3)
    xm, ym = grid(-0.06, 0.18, 1.5e-3), grid(-0.09, 0.09, 1.5e-3)
    he = np.stack([flow(xe, ye, tt) for tt in t]).astype(np.float32)
    exp = ThicknessMovie(he, t, xe, ye, "experiment", 23.0, fields={"valid": np.ones(he.shape, np.uint8)})
    hm = np.stack([flow(xm - 0.004, ym - 0.002, tt) for tt in t]).astype(np.float32)  # released at (4, 2) mm
    model = ThicknessMovie(hm, t, xm, ym, "simulation", 23.0, attrs={"time_to_rest_s": 1.0})
    s = compare_movies(exp, model)
    a = s["alignment"]
    assert a["shift_x_m"] == pytest.approx(-0.004, abs=5e-5) and a["shift_y_m"] == pytest.approx(-0.002, abs=5e-5)
    assert a["aligned_on_frame"] == "first measured" and a["frame_time_s"] > 0.15
    assert a["aligned_gradient_fraction"] >= 0.1
    assert s["contours"][0]["jaccard"] > 0.999
    for k in ("runout_m", "deposit_width_m"):
        assert s["deposit"]["relative_error"][k] == pytest.approx(0.0, abs=1e-9), k


# --- F3: the model's film beyond the camera's field ---------------------------------------------
def flow(x, y, t, film=0.0, extra_m=0.0):
    """A 12 mm paraboloid of 2 cm radius spreading to rest at 1 s on a uniform film (m)."""
    s = min(max(t, 0.0), 1.0)
    a, b = 0.02 + 0.04 * s, 0.02 + 0.015 * s
    X, Y = np.meshgrid(x, y)
    h = 2 * (np.pi / 2 * 0.012 * 4e-4) / (np.pi * a * b)
    return np.clip(h * (1 - ((X - (0.04 + extra_m) * s) / a) ** 2 - (Y / b) ** 2), 0, None) + film


def film_movies(film, extra_m=0.0, field_x1=0.14):
    t = np.round(np.arange(0, 13) * 0.1, 10)
    xe, ye = grid(-0.04, field_x1, 1e-3), grid(-0.06, 0.06, 1e-3)
    xm, ym = grid(-0.06, 0.24, 1.5e-3), grid(-0.09, 0.09, 1.5e-3)
    he = np.stack([flow(xe, ye, tt, film) for tt in t]).astype(np.float32)
    exp = ThicknessMovie(he, t, xe, ye, "experiment", 23.0, fields={"valid": np.ones(he.shape, np.uint8)})
    hm = np.stack([flow(xm, ym, tt, film, extra_m) for tt in t]).astype(np.float32)
    model = ThicknessMovie(hm, t, xm, ym, "simulation", 23.0, attrs={"time_to_rest_s": 1.0})
    return exp, model, xe, ye, xm, ym


@pytest.mark.parametrize("film", [0.3e-3, 0.02e-3])
def test_a_film_beyond_the_field_is_not_counted_in_the_volume_compared(film):
    exp, model, xe, ye, xm, ym = film_movies(film)
    s = compare_movies(exp, model)
    dep = s["deposit"]
    # the experiment's volume: the paraboloid and the film on its 18 x 12 cm field
    v_par = np.pi / 2 * 0.012 * 4e-4
    assert dep["experiment"]["volume_m3"] == pytest.approx(v_par + film * 0.18 * 0.12, rel=2e-3)
    # the model's own volume holds its film on its whole 30 x 18 cm plane
    assert dep["model"]["volume_m3"] == pytest.approx(v_par + film * 0.30 * 0.18, rel=2e-3)
    # compared like for like, within the field: before +0.693 (0.3 mm) and +0.081 (0.02 mm) here
    # (QA's repro: +0.462 and +0.054), with a note that the experiment lacked pixels
    assert abs(dep["relative_error"]["volume_m3"]) < 1e-4
    assert dep["model_in_field"]["volume_m3"] == pytest.approx(dep["experiment"]["volume_m3"], rel=1e-4)
    for k in ("runout_m", "deposit_length_m", "deposit_width_m"):
        assert dep["relative_error"][k] == pytest.approx(0.0, abs=1e-9), k
    notes = " ".join(s["notes"])
    assert "the experiment lacks pixels" not in notes  # it lacks none
    # the film on the model's plane beyond the field (to half a model cell at its border, where the
    # resampled model ends at its last cell centres)
    left = film * (0.30 * 0.18 - 0.18 * 0.12)
    said = re.search(r"the model has ([0-9.e+-]+) m3", notes)
    assert said and float(said.group(1)) == pytest.approx(left, rel=0.05)
    assert "left out of the volume compared" in notes


def test_a_model_running_out_of_the_field_keeps_the_rim_of_its_deposit_in_its_volume():
    """What the film's exclusion must not drop (passes before the fix too): counting the model's
    deposit alone beyond the field, not its rim, would make this volume 1.2 % short."""
    # no film: the model runs 6 cm further than the experiment (front 0.10 m), to 0.16 m, past the
    # field's end at 0.14 m; its deposit and the rim around it (under the 0.5 mm outline) beyond the
    # field are its volume
    exp, model, *_ = film_movies(0.0, extra_m=0.06)
    s = compare_movies(exp, model)
    dep = s["deposit"]
    assert dep["edges"]["experiment"] == [] and "x_max" in dep["edges"]["model_in_field"]
    assert dep["relative_error"]["volume_m3"] == pytest.approx(0.0, abs=1e-3)
    assert dep["relative_error"]["runout_m"] > 0.1
    assert "left out of the volume compared" not in " ".join(s["notes"])


# --- F14: a frame without a front after the arrest ------------------------------------------------
def test_a_frame_without_a_front_does_not_move_the_arrest():
    from compare.metrics import front_stop_time

    t = np.round(np.arange(20) * 0.1, 10)
    front = 0.05 + 0.1 * np.minimum(t, 1.0)  # 1 cm per frame until it rests at 1.0 s
    # the last frame away (0.9 s, 1 cm off) and its speed: within 1 mm at 0.99 s
    assert front_stop_time(t, front, 1e-3) == pytest.approx(0.99, abs=1e-9)
    for gone in ([15], [12, 13], [5]):  # unmeasured frames: no front there
        f = front.copy()
        f[gone] = np.nan
        assert front_stop_time(t, f, 1e-3) == pytest.approx(0.99, abs=1e-9), gone  # before: 1.6, 1.4 s
    f = front.copy()
    f[-1] = np.nan
    assert np.isnan(front_stop_time(t, f, 1e-3))  # no front at the end: no arrest to read


def test_a_dropped_experiment_frame_after_the_arrest_keeps_a_faster_models_error():
    """QA F14: the experiment's 1.5 s frame wholly unmeasured put its arrest at 1.6 s, and a model
    at rest 30 % earlier scored 0.0 (its like-for-like fronts were cut by the same frame)."""
    t = np.round(np.arange(20) * 0.1, 10)
    xe, ye = grid(-0.04, 0.14, 1e-3), grid(-0.06, 0.06, 1e-3)
    xm, ym = grid(-0.06, 0.18, 1.5e-3), grid(-0.09, 0.09, 1.5e-3)
    he = np.stack([flow(xe, ye, tt) for tt in t]).astype(np.float32)
    valid = np.ones(he.shape, np.uint8)
    valid[15] = 0
    he[15] = np.nan
    exp = ThicknessMovie(he, t, xe, ye, "experiment", 23.0, fields={"valid": valid})
    runs = {}
    for rest in (1.0, 0.7):  # the same deposit, reached at 1.0 s or at 0.7 s
        hm = np.stack([flow(xm, ym, tt / rest) for tt in t]).astype(np.float32)
        model = ThicknessMovie(hm, t, xm, ym, "simulation", 23.0, attrs={"time_to_rest_s": rest})
        runs[rest] = compare_movies(exp, model)["deposit"]
    stop = runs[1.0]["experiment"]["front_stop_s"]
    assert 0.9 < stop < 1.0  # before: 1.6 s
    assert runs[1.0]["relative_error"]["front_stop_s"] == pytest.approx(0.0, abs=0.02)
    assert runs[0.7]["relative_error"]["front_stop_s"] == pytest.approx(-0.3, abs=0.03)  # before: 0.0


# --- F12: a time offset at the bound of its search ------------------------------------------------
def test_an_offset_at_the_bound_of_the_search_is_noted():
    """QA F12: the experiment's clock starts 0.35 s after the release; searched within 0.3 s the
    offset came out as the bound, -0.300 s, with a spurious shift and no note."""
    te = np.round(np.arange(0, 26) * 0.05, 10)
    tm = np.round(np.arange(0, 21) * 0.1, 10)
    xe, ye = grid(-0.04, 0.14, 2e-3), grid(-0.06, 0.06, 2e-3)
    xm, ym = grid(-0.06, 0.18, 3e-3), grid(-0.09, 0.09, 3e-3)
    he = np.stack([flow(xe, ye, tt + 0.35) for tt in te]).astype(np.float32)
    exp = ThicknessMovie(he, te, xe, ye, "experiment", 23.0, fields={"valid": np.ones(he.shape, np.uint8)})
    hm = np.stack([flow(xm, ym, tt) for tt in tm]).astype(np.float32)
    model = ThicknessMovie(hm, tm, xm, ym, "simulation", 23.0, attrs={"time_to_rest_s": 1.0})
    s = compare_movies(exp, model, time_offset_search_s=0.3)
    assert s["alignment"]["time_offset_s"] == pytest.approx(-0.3, abs=1e-4)
    assert any("is at the bound of the range searched (+-0.3 s)" in n for n in s["notes"])
    s = compare_movies(exp, model, time_offset_search_s=0.5)
    assert s["alignment"]["time_offset_s"] == pytest.approx(-0.35, abs=2e-3)
    assert not any("bound of the range searched" in n for n in s["notes"])


# --- F13: a blacked-out last camera frame ----------------------------------------------------------
@pytest.mark.parametrize("blank", [[19], [18, 19]])
def test_an_experiment_whose_last_frames_hold_no_trusted_pixel_is_scored_on_its_last_measured_one(blank):
    """QA F13: every pixel of the last frame (or two) valid = 0 refused the pair as "movies do not
    overlap in space (no pixel known on both sides)"; the deposit (at rest from 1 s) is the frame
    before them."""
    t = np.round(np.arange(20) * 0.1, 10)
    xe, ye = grid(-0.04, 0.14, 1e-3), grid(-0.06, 0.06, 1e-3)
    xm, ym = grid(-0.06, 0.18, 1.5e-3), grid(-0.09, 0.09, 1.5e-3)
    he = np.stack([flow(xe, ye, tt) for tt in t]).astype(np.float32)
    valid = np.ones(he.shape, np.uint8)
    valid[blank] = 0
    he[blank] = np.nan
    exp = ThicknessMovie(he, t, xe, ye, "experiment", 23.0, fields={"valid": valid})
    hm = np.stack([flow(xm - 0.004, ym - 0.002, tt) for tt in t]).astype(np.float32)
    model = ThicknessMovie(hm, t, xm, ym, "simulation", 23.0, attrs={"time_to_rest_s": 1.0})
    s = compare_movies(exp, model)
    a = s["alignment"]
    assert a["shift_x_m"] == pytest.approx(-0.004, abs=5e-5) and a["shift_y_m"] == pytest.approx(-0.002, abs=5e-5)
    rel = s["deposit"]["relative_error"]
    for k in ("runout_m", "deposit_length_m", "deposit_width_m"):
        assert rel[k] == pytest.approx(0.0, abs=1e-9), k
    assert rel["volume_m3"] == pytest.approx(0.0, abs=1e-3)
    assert rel["front_stop_s"] == pytest.approx(0.0, abs=0.02)  # read on the frames up to the deposit
    assert s["contours"][0]["jaccard"] > 0.998  # the 1.5 mm model resampled on 1 mm pixels
    last = float(t[blank[0] - 1])
    assert any(f"hold{'s' if len(blank) == 1 else ''} no trusted pixel: its deposit is its frame at t = {last:g} s"
               in n for n in s["notes"])


# --- F5: the release circle of the time-evolution figure -----------------------------------------
def test_the_release_circle_is_drawn_where_the_aligned_model_was_released(tmp_path, monkeypatch):
    """QA F5: the cap's footprint circle on the first model panel sat at the origin while the model
    drawn there had been moved by the alignment's translation."""
    from compare import figures as F
    from compare.report import write_report
    from moire.movie import write_movie

    t = np.round(np.arange(0, 13) * 0.1, 10)
    xe, ye = grid(-0.04, 0.14, 2e-3), grid(-0.06, 0.06, 2e-3)
    he = np.stack([flow(xe - 0.006, ye - 0.004, tt) for tt in t]).astype(np.float32)  # released at (6, 4) mm
    exp = ThicknessMovie(he, t, xe, ye, "experiment", 23.0, fields={"valid": np.ones(he.shape, np.uint8)})
    hm = np.stack([flow(xe, ye, tt) for tt in t]).astype(np.float32)
    cap = {"release": {"shape": "cap", "height_m": 0.012, "sphere_radius_m": (4e-4 + 1.44e-4) / 0.024}}
    model = ThicknessMovie(hm, t, xe, ye, "simulation", 23.0, parameters=cap, attrs={"time_to_rest_s": 1.0})
    write_movie(exp, tmp_path / "e.h5")
    write_movie(model, tmp_path / "m.h5")
    drawn = []
    real = F.draw_release
    monkeypatch.setattr(F, "draw_release", lambda ax, r, centre_m=(0.0, 0.0): drawn.append((r, centre_m))
                        or real(ax, r, centre_m))
    s = write_report(tmp_path / "e.h5", tmp_path / "m.h5", tmp_path / "out")
    assert s["alignment"]["shift_x_m"] == pytest.approx(0.006, abs=1e-4)
    assert len(drawn) == 1
    r, (cx, cy) = drawn[0]
    assert r == pytest.approx(0.02, rel=1e-9)  # the cap's footprint radius
    assert (cx, cy) == (s["alignment"]["shift_x_m"], s["alignment"]["shift_y_m"])  # before: (0, 0)


# --- F6: the frames whose front is at the edge, in words -------------------------------------------
def test_the_note_names_the_frames_whose_front_is_at_the_edge():
    """QA F6: a release frame flagged alone, then 27 frames that were not, then the field's end from
    1.716 s: the note said "from t = -0.06 s on"."""
    from compare.report import _frames_text

    t = np.round(np.arange(10) * 0.1 - 0.06, 10)
    assert _frames_text(t, [0]) == "at t = -0.06 s"
    assert _frames_text(t, [0, 7, 8, 9]) == "at t = -0.06 s, from 0.64 s on"
    assert _frames_text(t, [3, 4, 5, 6, 7, 8, 9]) == "from t = 0.24 s on"
    assert _frames_text(t, [1, 2, 4]) == "at t = 0.04 to 0.14 s, 0.34 s"
