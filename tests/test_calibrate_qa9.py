"""moire.calibrate on fine grids under a steep projector: a plate step of more than 3 whole cycles (QA qa9 F4).

A 10 mm plate at tan(projection) 0.7 and 0.8 mm pixels casts an 8.75 px shadow: on a 2.6 px grid that is
3.37 periods, a step of 21.15 rad. Only steps up to 3 cycles (18.85 rad) were offered to the image, so the
nearest offered one, 14.86 rad, won "from the shadow": every thickness 1.42x, exit 0. Each case here is
either right (the factor within 0.5 %) or refused naming the candidates - never a step a cycle off.

Over 192 plates (periods 2.4-3.2 px, tan 0.3-0.9, three directions, two phases, two blurs): with QA's
sinusoidal renderer 71 wrong / 79 right / 42 refused before the fix, 0 / 171 / 21 after; with
moire.synth's line grids 76 / 33 / 83 before, 2 / 71 / 119 after (those 2: sharp lines at 2.8 px, whose
carrier is detected at the 3rd harmonic's fold, a 14 px period - moire.fringe, not the step's count).
"""

from __future__ import annotations

import numpy as np
import pytest

from moire import synth
from moire.calibrate import AmbiguousPlateStep, calibrate_plate

N = 200
BOX = (60, 60, 140, 140)
TH = 0.01


def _plate(period, direction, phase0, softness, tan_angle=0.7):
    g = synth.FringeGeometry(period_px=period, direction_rad=direction, phase0_rad=phase0,
                             projector_angle_rad=float(np.arctan(tan_angle)))
    cam = synth.CameraModel(line_softness=softness)
    ref = synth.render(None, g, cam, shape=(N, N), seed=3).image
    img = synth.render(synth.plate_profile((N, N), BOX, TH), g, cam, seed=3, frame_seed=9).image
    return g, ref, img


CASES = [(2.6, d, ph, soft) for d in (0.0, 0.5) for ph in (0.0, 2.2) for soft in (0.1, 0.35)]


@pytest.mark.parametrize("period,direction,phase0,softness", CASES)
def test_a_step_beyond_three_cycles_is_right_or_refused(period, direction, phase0, softness):
    g, ref, img = _plate(period, direction, phase0, softness)
    true_step = g.phase_per_m * TH
    shadow_px = TH * np.tan(g.projector_angle_rad) / g.pixel_size_m
    assert shadow_px / period > 3 and true_step > 3 * 2 * np.pi  # 8.75 px, 3.37 periods, 21.15 rad
    try:
        cal = calibrate_plate(ref, [(img, TH)])
    except AmbiguousPlateStep as refusal:
        # refused: the true step is among those named (the old code never offered it)
        assert "ambiguous" in str(refusal) and "--plate-cycles" in str(refusal)
        assert any(abs(phase - true_step) < 0.3 for phase, _ in refusal.candidates), refusal.candidates
        return
    # the detected carrier points along +x (direction 0) or along the grid's own direction: k > 0
    assert cal.plates[0].phase_rad == pytest.approx(true_step, abs=0.3)
    assert cal.phase_per_m == pytest.approx(g.phase_per_m, rel=0.005)
    assert cal.plates[0].shadow_width_px == pytest.approx(shadow_px, abs=1.5)


def test_some_fine_grid_plates_are_decided_right():
    # not all refused: the oblique grid (0.5 rad) samples the edges at many fringe phases
    decided = 0
    for direction, phase0 in ((0.5, 0.0), (0.5, 2.2)):
        g, ref, img = _plate(2.6, direction, phase0, 0.1)
        try:
            cal = calibrate_plate(ref, [(img, TH)])
        except AmbiguousPlateStep:
            continue
        assert cal.phase_per_m == pytest.approx(g.phase_per_m, rel=0.005)
        decided += 1
    assert decided >= 1


def test_a_stated_count_above_three_cycles_is_taken():
    # --plate-cycles 3 for the 21.15 rad step (3.37 cycles): it was refused, 'no plate step fits the given
    # projector side / plate cycles', as no step above 3 cycles was considered
    g, ref, img = _plate(2.6, 0.0, 0.0, 0.35)
    cal = calibrate_plate(ref, [(img, TH)], plate_cycles=[3])
    assert cal.plates[0].cycles_from == "given"
    assert cal.phase_per_m == pytest.approx(g.phase_per_m, rel=0.005)
    # a count a cycle off is obeyed as stated (the image's own step noted where it decides one)
    cal = calibrate_plate(ref, [(img, TH)], plate_cycles=[4])
    assert cal.plates[0].phase_rad == pytest.approx(g.phase_per_m * TH + 2 * np.pi, abs=0.3)


def test_the_qa_case_four_cycles_is_not_taken_for_the_widest_step_offered():
    # tan 0.9 on a 3.2 px grid: 11.25 px shadow, 22.09 rad (3.5 cycles); the old code took 15.80 (1.40x)
    g, ref, img = _plate(3.2, 0.0, 0.0, 0.35, tan_angle=0.9)
    true_step = g.phase_per_m * TH
    try:
        cal = calibrate_plate(ref, [(img, TH)])
    except AmbiguousPlateStep as refusal:
        assert any(abs(phase - true_step) < 0.3 for phase, _ in refusal.candidates)
        return
    assert cal.phase_per_m == pytest.approx(g.phase_per_m, rel=0.005)
