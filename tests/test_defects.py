"""moire.defects: glints and stuck pixels found on fringe images, masked with a one-period margin."""

import math

import numpy as np
import pytest

from moire.defects import DefectDetector, DefectParams, defect_mask, defect_summary, grow_mask, outlier_pixels, saturated_pixels
from moire.synth import CameraModel, FringeGeometry, cap_profile, render


def _fringes(bits=8, shape=(128, 128), period=8.0):
    fg = FringeGeometry(period_px=period, direction_rad=math.pi / 2, pixel_size_m=0.4e-3)
    return render(None, fg, CameraModel(bits=bits), shape=shape, seed=1).image


@pytest.mark.parametrize("bits,top", [(8, 255), (16, 65535)])
@pytest.mark.parametrize("direction", [math.pi / 2, 0.0, math.pi / 6, 0.8 * math.pi])
def test_fringe_images_with_clipped_crests_and_a_mass_have_no_defects(bits, top, direction):
    # The renderer's default exposure clips some crests on its bright side: thin
    # stripes, harmless to the phase, which must not be masked; nor must the
    # edges of a 20 mm cap and of its shadow.
    fg = FringeGeometry(period_px=8.0, direction_rad=direction, pixel_size_m=0.4e-3)
    x = np.arange(160) * 0.4e-3 - 0.032
    img = render(cap_profile(x, x, 0.02, 0.03), fg, CameraModel(bits=bits), seed=1)
    assert img.shadow.any()
    f = img.image.astype(np.float32)
    assert saturated_pixels(f, top).sum() > 10
    assert not defect_mask(f, top, 8.0).any()


def test_glints_and_stuck_pixels_are_found_and_grown_by_one_period():
    fg = FringeGeometry(period_px=8.0, direction_rad=math.pi / 2, pixel_size_m=0.4e-3)
    cam = CameraModel(bits=8, brightness=0.6)  # crests near 190 of 255: nothing clips
    ref = render(None, fg, cam, shape=(128, 128), seed=1).image.astype(np.float32)
    img = render(None, fg, cam, shape=(128, 128), seed=1, frame_seed=7).image.astype(np.float32)
    assert ref.max() < 0.9 * 255
    yy, xx = np.mgrid[0:128, 0:128]
    glints = [(30, 40, 3), (90, 100, 4), (50, 90, 2), (70, 60, 1)]  # row, column, radius (px)
    for r, c, rad in glints:
        img[(yy - r) ** 2 + (xx - c) ** 2 <= rad**2] = 255
    img[64, 20:22] = 0.0   # two dead pixels
    img[100, 30] = 250.0   # a hot pixel, not saturated
    detector = DefectDetector.from_reference(ref, 255, 8.0)
    assert not detector.zone.any() and not detector.reference_mask.any()
    assert not detector(render(None, fg, cam, shape=(128, 128), seed=1, frame_seed=9).image.astype(np.float32)).any()
    m = detector(img)
    # every glint, whatever its size, and every stuck pixel is covered with a margin of one period (8 px) ...
    specks = [(r, c, rad) for r, c, rad in glints] + [(64, 20, 0), (64, 21, 0), (100, 30, 0)]
    for r, c, rad in specks:
        e = rad + 7
        assert m[r, c] and m[r + e, c] and m[r, c - e] and m[r - 5, c + 5]
    # ... and nothing far from them
    far = np.ones_like(m)
    for r, c, rad in specks:
        far[max(r - rad - 10, 0):r + rad + 11, max(c - rad - 10, 0):c + rad + 11] = False
    assert not m[far].any()
    s = defect_summary(m)
    assert s["regions"] == 6 and 0 < s["masked_fraction"] < 0.2
    # the stuck pixels are isolated outliers; the glints saturated
    out = outlier_pixels(img, 255)
    assert out[64, 20] and out[64, 21] and out[100, 30]
    assert saturated_pixels(img, 255).sum() == sum(int(((yy - r) ** 2 + (xx - c) ** 2 <= rad**2).sum())
                                                  for r, c, rad in glints)
    # a defect of the reference spoils every frame
    ref2 = ref.copy()
    ref2[10, 10] = 0.0 if ref2[10, 10] > 80 else 255.0
    assert DefectDetector.from_reference(ref2, 255, 8.0)(ref)[10, 10]


def test_glints_wider_than_half_a_period_are_found_where_crests_clip():
    # the renderer's default exposure clips crests: there, only glints at least
    # half a period wide count as defects
    img = _fringes(8).astype(np.float32)
    detector = DefectDetector.from_reference(img, 255, 8.0)
    assert detector.zone.mean() > 0.3
    assert not detector(img).any()
    yy, xx = np.mgrid[0:128, 0:128]
    img[(yy - 60) ** 2 + (xx - 64) ** 2 <= 9] = 255
    assert detector.zone[60, 64] and detector(img)[60, 64]


def test_twelve_bit_full_scale_and_switches():
    img = _fringes(16).astype(np.float32) / 16.0  # 12-bit data
    img[50:53, 50:53] = 4095
    assert defect_mask(img, 4095, 8.0)[51, 51]
    assert not defect_mask(img, 65535, 8.0, DefectParams(outlier_fraction=None))[51, 51]  # wrong full scale: missed
    assert not defect_mask(img, 4095, 8.0, DefectParams(saturation_level=None, outlier_fraction=None)).any()


def test_grow_mask_radius():
    m = np.zeros((41, 41), bool)
    m[20, 20] = True
    g = grow_mask(m, 6)
    assert g[20, 26] and g[14, 20] and not g[20, 27] and not g[13, 20]
    assert g.sum() == pytest.approx(math.pi * 6.5**2, rel=0.15)
    assert np.array_equal(grow_mask(m, 0), m)
