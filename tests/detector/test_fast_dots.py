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
    # (the shipped weights' own choice is off, and their dot boxes fused with a partner's instead)
    det = pipeline.FastDetector(threads=1, recentre_dots=True, dot_box_partner=False)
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


class _BrightestPixelPartner:
    """A stand-in partner network (stride 1): in each cut it sees, one dot box of side
    ``side`` centred on the cut's brightest channel-0 pixel, so the box it reports is where
    that pixel lies in the frame only if the cut's origin is handled right."""

    class_names = ["cross", "dot"]

    def __init__(self, side: float):
        import torch

        self.side = side
        self.calls = []

        class _Net(torch.nn.Module):
            stride = 1

            def forward(net, cuts):  # noqa: N805 - the partner's attributes, not the module's
                n, _, h, w = cuts.shape
                self.calls.append(tuple(cuts.shape))
                heat = torch.full((n, 2, h, w), -20.0)
                for k in range(n):
                    v, u = divmod(int(torch.argmax(cuts[k, 0])), w)
                    heat[k, 1, v, u] = 5.0
                reg = torch.zeros((n, 4, h, w))
                reg[:, :2] = float(np.log(self.side))
                return heat, reg

        self.net = _Net()


def _frame_with_bright_pixels(shape, points):
    x = np.zeros((2,) + shape, np.float32)
    for i, (u, v) in enumerate(points):
        x[0, v, u] = 1.0 + i
    return x


def test_each_dot_box_moves_to_the_mean_of_its_own_and_the_partners_box():
    from detector.fast.dots import fuse_dot_boxes

    # a dot near the frame's centre, one at its bottom-right corner (the cut is clipped to the
    # frame, so its origin is not the box centre - 48), and a cross (left as it is)
    x = _frame_with_bright_pixels((150, 200), [(60, 70), (195, 146)])
    partner = _BrightestPixelPartner(side=6.0)
    boxes = np.array([[55.0, 66.0, 63.0, 74.0],     # dot: centre (59, 70), side 8
                      [190.0, 141.0, 198.0, 149.0],  # dot: centre (194, 145)
                      [60.0, 70.0, 80.0, 90.0]])     # cross on the first bright pixel
    fused = fuse_dot_boxes(partner, x, boxes, np.array([True, True, False]))
    want0 = 0.5 * (boxes[0] + np.array([57.0, 67.0, 63.0, 73.0]))  # the partner's: centre (60, 70), side 6
    want1 = 0.5 * (boxes[1] + np.array([192.0, 143.0, 198.0, 149.0]))
    np.testing.assert_allclose(fused[0], want0, atol=1e-9)
    np.testing.assert_allclose(fused[1], want1, atol=1e-9)
    np.testing.assert_array_equal(fused[2], boxes[2])
    assert partner.calls == [(2, 2, 96, 96)]  # one batch of the dots' cuts


def test_a_dot_whose_partner_box_is_elsewhere_keeps_its_own():
    from detector.fast.dots import PARTNER_MIN_IOU, fuse_dot_boxes

    x = _frame_with_bright_pixels((64, 80), [(70, 10)])  # a frame smaller than a cut: zero-padded
    boxes = np.array([[10.0, 40.0, 18.0, 48.0]])  # the partner's box (67..73, 7..13) does not touch it
    fused = fuse_dot_boxes(_BrightestPixelPartner(6.0), x, boxes, np.array([True]))
    np.testing.assert_array_equal(fused, boxes)
    near = np.array([[64.0, 4.0, 72.0, 12.0]])  # overlapping it: IoU 30/70 >= PARTNER_MIN_IOU
    assert 30 / 70 >= PARTNER_MIN_IOU
    np.testing.assert_allclose(fuse_dot_boxes(_BrightestPixelPartner(6.0), x, near, np.array([True]))[0],
                               0.5 * (near[0] + np.array([67.0, 7.0, 73.0, 13.0])))
    assert fuse_dot_boxes(_BrightestPixelPartner(6.0), x, np.zeros((0, 4)), np.zeros(0, bool)).shape == (0, 4)


def test_the_detector_finds_its_weights_partner_beside_them(tmp_path):
    pytest.importorskip("torch")
    from detector.fast.net import build_net, save_fast
    from detector.fast.pipeline import FastDetector
    from moldsim.errors import ConfigError

    meta = {"class_names": ["cross", "dot"], "category_ids": [1, 2], "width": 8, "score_threshold": 0.5}
    save_fast(tmp_path / "partner" / "p.pt", build_net(2, 2, 8, 2), {**meta, "stride": 2})
    save_fast(tmp_path / "w.pt", build_net(2, 2, 8), {**meta, "dot_box_partner": "partner/p.pt"})
    save_fast(tmp_path / "alone.pt", build_net(2, 2, 8), meta)
    det = FastDetector(tmp_path / "w.pt")
    assert det.partner_path == tmp_path / "partner" / "p.pt" and det.partner.net.stride == 2
    assert FastDetector(tmp_path / "w.pt", dot_box_partner=False).partner is None
    assert FastDetector(tmp_path / "alone.pt").partner is None
    assert FastDetector(tmp_path / "alone.pt", dot_box_partner=tmp_path / "partner" / "p.pt").partner is not None
    with pytest.raises(ConfigError, match="name none"):
        FastDetector(tmp_path / "alone.pt", dot_box_partner=True)
    save_fast(tmp_path / "nodot.pt", build_net(1, 2, 8), {**meta, "class_names": ["cross"], "category_ids": [1]})
    with pytest.raises(ConfigError, match="no 'dot' class"):
        FastDetector(tmp_path / "w.pt", dot_box_partner=tmp_path / "nodot.pt")


@pytest.mark.parametrize("pitch_mm, fitted", [(0.00345, True), (0.0069, True), (0.0138, False)])
def test_the_detector_fits_a_dots_top_face_where_it_has_the_view_and_the_frame_is_fine_enough(rng, monkeypatch,
                                                                                           pitch_mm, fitted):
    """``detect_mosaic`` with the network's output replaced by one dot box 1 px off: with a
    view, at grid factors 4 and 2 the keypoint is the fitted top-face centre of the drawn
    (polarized-wall) dot, not the box's; at grid factor 1 (quarter resolution) and without
    a view, the box centre."""
    pytest.importorskip("torch")
    from detector.fast import pipeline
    from detector.fast.prep import grid_factor
    from detector.refine.view import LocalView, MarkerDims
    from detector.testing.synthetic_relief import draw_relief_dot

    dims = MarkerDims()
    r_top, r_base = 0.5 * dims.dot_diameter_mm, 0.5 * dims.dot_diameter_mm + dims.draft_extension_mm
    centre, k, p = np.array([45.3, 42.6]), 5.0, np.array([2.0, -1.5])
    jac = k * np.eye(2)
    layout = [[90, 45], [135, 0]]
    mosaic = np.zeros((192, 192), np.uint16)
    for i in range(2):
        for j in range(2):  # each polarizer pixel sees the scene at its own place in the superpixel
            at = centre - np.array([(j - 0.5) / 2, (i - 0.5) / 2])  # mosaic (r, c) is per-angle ((c-.5)/2, (r-.5)/2)
            s0 = draw_relief_dot((96, 96), at, jac, p, r_top, r_base, 0.8, 1000.0, 1400.0, 700.0, supersample=4)
            dolp = draw_relief_dot((96, 96), at, jac, p, r_top, r_base, 0.8, 0.02, 0.5, 0.0, supersample=4)
            a = np.deg2rad(layout[i][j])
            mosaic[i::2, j::2] = np.round(0.5 * s0 * (1.0 + dolp * np.cos(2 * a))).astype(np.uint16)  # S1 = DoLP S0
    f = grid_factor(pitch_mm)
    half = r_base * k
    lo, hi = np.minimum(centre - r_top * k, centre - p - half), np.maximum(centre + r_top * k, centre - p + half)
    box = np.array([lo[0], lo[1], hi[0], hi[1]]) + np.array([1.0, -0.5, 1.0, -0.5])
    det = pipeline.FastDetector(threads=1, recentre_dots=False, dot_box_partner=False)
    monkeypatch.setattr(det, "boxes", lambda x, thr=None, grid_factor=None:
                        (((box + 0.5) / f - 0.5)[None], np.array([0.9]), np.array([2])))
    view = LocalView(p=tuple(p), px_per_mm=k, dims=dims)
    (found,) = det.detect_mosaic(mosaic, layout, pitch_mm, refine=True, view=view)
    box_centre = 0.5 * (box[:2] + box[2:])
    if fitted:
        assert found["keypoints"][2] == 2 and "reason" not in found
        # (wiring: the box centre is 1.7 px off; through the demosaic the fit is within ~0.03 px)
        assert np.hypot(*(np.array(found["keypoints"][:2]) - centre)) <= 0.15
        # the box: the fitted outline's (1 px closer than the network's), the network's beside it
        np.testing.assert_allclose(found["network_bbox"], [box[0], box[1], box[2] - box[0], box[3] - box[1]])
        fitted = np.array(found["bbox"])
        np.testing.assert_allclose(fitted[:2] + 0.25, lo, atol=0.15)
        np.testing.assert_allclose(fitted[:2] + fitted[2:] - 0.25, hi, atol=0.15)
    else:
        np.testing.assert_allclose(found["keypoints"], [*box_centre, 2], atol=1e-9)
        assert "network_bbox" not in found
    (plain,) = det.detect_mosaic(mosaic, layout, pitch_mm, refine=True, view=None)  # no view: the box centre
    np.testing.assert_allclose(plain["keypoints"], [*box_centre, 2], atol=1e-9)
    (low,) = det.detect_mosaic(mosaic, layout, pitch_mm, refine=True, view=view, refine_min_score=0.95)
    np.testing.assert_allclose(low["keypoints"], [*box_centre, 2], atol=1e-9)  # scored 0.9 < 0.95: not refined
    det.fit_dots = False  # asked not to (detect --no-fit-dots): the box centre
    (kept,) = det.detect_mosaic(mosaic, layout, pitch_mm, refine=True, view=view)
    np.testing.assert_allclose(kept["keypoints"], [*box_centre, 2], atol=1e-9)
