"""Re-centring the fast detector's dot boxes (:mod:`detector.fast.dots`) on drawn dots."""

from __future__ import annotations

import numpy as np
import pytest

from detector.fast.dots import recentre_dot


def _dot(rng, centre, radius, shape=(64, 64), background=1.0, top=0.35, crescent=True, noise=0.03):
    """S0 of a dark top-face disc (4x supersampled edges) on a brighter panel, with the wall's
    bright crescent on one side as the renders show it."""
    yy, xx = (np.mgrid[0:shape[0] * 4, 0:shape[1] * 4] + 0.5) / 4 - 0.5
    d = np.hypot(xx - centre[0], yy - centre[1])
    img = np.where(d <= radius, top, background)
    if crescent:  # the wall facing the camera: a bright ring sector beyond the disc's left edge
        ang = np.arctan2(yy - centre[1], xx - centre[0])
        img = np.where((d > radius) & (d <= radius + 1.5) & (np.abs(np.abs(ang) - np.pi) < 1.0), 2.5, img)
    img = img.reshape(shape[0], 4, shape[1], 4).mean(axis=(1, 3))
    return img + rng.normal(0.0, noise, shape)


@pytest.mark.parametrize("crescent", [False, True])
@pytest.mark.parametrize("radius", [3.5, 6.0, 11.0])
def test_a_dot_box_off_by_a_third_of_its_width_is_moved_onto_the_disc(rng, radius, crescent):
    centre = np.array([31.3, 33.6])
    s0 = _dot(rng, centre, radius, crescent=crescent)
    w = 2.6 * radius  # the network's box: 1.3x the disc, its centre a third of the width off
    bc = centre + np.array([w / 3, -w / 4])  # 0.42 w = 1.08 radii from the disc's centre
    x, y = recentre_dot(s0, (bc[0] - w / 2, bc[1] - w / 2, bc[0] + w / 2, bc[1] + w / 2))
    err = np.hypot(x - centre[0], y - centre[1])
    if not crescent:  # a plain disc: its centre, to the pixel grid the argmax lives on
        assert err <= 1.0
    else:  # the bright wall pushes the minimum away from it, but it stays in the disc's inner half
        assert err < radius / 2


def test_a_flat_crop_keeps_the_box_centre(rng):
    x, y = recentre_dot(np.ones((40, 40)), (12.0, 14.0, 22.0, 26.0))
    assert (x, y) == (17.0, 20.0)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="2-D"):
        recentre_dot(np.ones((2, 8, 8)), (1, 1, 4, 4))
    with pytest.raises(ValueError, match="empty box"):
        recentre_dot(np.ones((8, 8)), (4, 1, 4, 5))


@pytest.mark.parametrize("pitch_mm, moved", [(0.00345, True), (0.0069, False)])
def test_the_detector_moves_a_dot_box_only_where_the_image_is_finer_than_its_grid(rng, monkeypatch, pitch_mm,
                                                                                  moved):
    """``detect_mosaic`` with the network's output replaced by one dot box, off by a third of its
    width: at grid factor 4 (3.45 um pixels) the box and keypoint move onto the drawn disc, at
    factor 2 they stay where the network put them."""
    pytest.importorskip("torch")
    from detector.fast import pipeline
    from detector.fast.prep import grid_factor

    centre, radius = np.array([61.3, 58.6]), 6.0
    per_angle = 1000.0 * _dot(rng, centre, radius, shape=(128, 128), crescent=False, noise=0.0)
    mosaic = np.repeat(np.repeat(per_angle / 2, 2, axis=0), 2, axis=1).astype(np.uint16)  # unpolarized
    f = grid_factor(pitch_mm)
    w = 2.6 * radius
    bc = centre + np.array([w / 3, -w / 4])
    box_grid = ((np.array([bc[0] - w / 2, bc[1] - w / 2, bc[0] + w / 2, bc[1] + w / 2]) + 0.5) / f - 0.5)[None]
    det = pipeline.FastDetector(threads=1, recentre_dots=True)  # (the shipped weights' own choice is off)
    monkeypatch.setattr(det, "boxes", lambda x, thr=None, grid_factor=None: (box_grid, np.array([0.9]), np.array([2])))
    (found,) = det.detect_mosaic(mosaic, [[90, 45], [135, 0]], pitch_mm, refine=False)
    x, y, bw, bh = found["bbox"]
    box_centre = np.array([x + bw / 2, y + bh / 2])
    assert (bw, bh) == pytest.approx((w, w))
    np.testing.assert_allclose(found["keypoints"][:2], box_centre)
    if moved:
        assert np.hypot(*(box_centre - centre)) <= 1.0
    else:
        np.testing.assert_allclose(box_centre, bc, atol=1e-9)
