"""A plate image holding two plates as bright as the plane (QA round 4, qa10_moire F12)."""

import numpy as np
import pytest

from moire import synth
from moire.calibrate import measure_plate
from moire.fringe import detect_carrier
from moire.movie import InputError

N = 256


def _images(plates):
    g = synth.FringeGeometry()
    h = sum(synth.plate_profile((N, N), box, t) for box, t in plates)
    ref = synth.render(None, g, shape=(N, N), seed=3).image.astype(np.float32)
    img = synth.render(h, g, seed=3, frame_seed=9).image.astype(np.float32)
    return g, ref, img


def test_two_plates_in_one_image_are_refused_and_each_is_measured_with_its_roi():
    """A 5 mm and a 14 mm plate: the finder took one of them for whatever --plate-thickness-mm said
    (14 mm for the 5 mm one: every thickness x2.8, exit 0, no note). It refuses now, and each plate
    with its own --plate-roi gives the geometry's phase per metre."""
    a, b = (20, 150, 120, 250), (140, 20, 240, 120)
    g, ref, img = _images([(a, 5e-3), (b, 14e-3)])
    carrier = detect_carrier(ref)
    with pytest.raises(InputError, match="two plates"):
        measure_plate(ref, img, 14e-3, carrier)
    for box, t in ((a, 5e-3), (b, 14e-3)):
        cycles = round(t * np.tan(g.projector_angle_rad) / (g.period_px * g.pixel_size_m))
        m = measure_plate(ref, img, t, carrier, roi=box, projector_side="-x", plate_cycles=cycles)
        assert abs(m.phase_rad) / t == pytest.approx(g.phase_per_m, rel=0.03)
    # one plate alone is found, and measured alike
    g1, ref1, img1 = _images([(a, 5e-3)])
    m = measure_plate(ref1, img1, 5e-3, detect_carrier(ref1), projector_side="-x")
    assert abs(m.phase_rad) / 5e-3 == pytest.approx(g1.phase_per_m, rel=0.03)
