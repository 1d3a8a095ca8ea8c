"""Placing a dot's box: the network's box fused with a partner network's, or re-centred.

**Fused with a partner network's box** (:func:`fuse_dot_boxes`, the shipped weights' choice,
``meta["dot_box_partner"]``; docs/fast_detector.md, session 17). A dot is 2-10 grid px wide,
and the shipped network (stride 4) places its box 1-3 grid px off often enough that a fifth
of the validation dots' boxes missed COCO's IoU 0.5 ("localization" false positives); the
stride-2 network trained on the same data places them better, but scores real non-marker
scenes too high to decide what is a marker. So the first network decides (its scores), and
each of its dot boxes moves to the mean of its own and the partner's best-overlapping dot box,
the partner run on a small cut of the same input round the dot (two estimates of one box
with independent errors: their mean is closer than either; cf. weighted boxes fusion, whose
score averaging is not wanted here). Why by hand: ``ensemble_boxes`` fuses whole detection
lists and averages their scores; here one box per dot is moved and the scores are kept.

**Re-centred on its top face** (:func:`recentre_dot`, weights that ask for it, not the
shipped ones). The network places boxes on its coarse grid (:mod:`detector.fast.prep`: 8
sensor pixels a cell); at a full-resolution capture (grid factor ``f = 4``) the earlier
weights' dot box centres were off by ~1 grid px, a third of a dot's width. The per-angle
image is ``f`` times finer than the grid, so the dot's top face (a disc, darker in S0 than
the wall crescent and, on most panels, than the panel round it) can be found there: the
minimum of a band-pass
(difference of Gaussians at the disc's scale) of S0 near the network's centre. The box
keeps the network's size and moves to that point, and the point is the dot's keypoint.

Why by hand: scikit-image's ``blob_dog``/``blob_log`` search every scale and threshold the
response; here the scale is the network's box and one response near one point is wanted
(a few Gaussian blurs of a small crop: well under a millisecond). A scale search was tried
on the development renders and placed the dots worse (median centre error 17 % of the
width against 10 %).

Convention: pixels
    Boxes and points in the per-angle frame of :mod:`moldsim.conventions` (integer = pixel
    centre); :func:`fuse_dot_boxes` works in the network's grid px (:mod:`detector.fast.prep`).
"""

from __future__ import annotations

import numpy as np

#: the two Gaussians of the band-pass, x the box's half-size / sqrt(2)
DOG_SIGMAS = (0.8, 1.6)
#: the search radius round the network's centre, x the box's half-size
SEARCH_RADIUS = 1.2
#: grid factors (per-angle px per grid px) from which the re-centring is applied. Chosen on
#: the validation split of the stride-2 run (runs/fast5_s2, docs/fast_detector.md): at f = 4
#: (a full-resolution capture) it raised the dots' AP50 0.26 -> 0.52, at f = 2 it lowered it
#: 0.26 -> 0.21 (the stride-2 network places those as well), and at f = 1 the per-angle
#: image *is* the network's grid
MIN_GRID_FACTOR = 4


#: side (grid px, a multiple of 16) of the cut of the network input the partner sees round a dot
PARTNER_CROP = 96
#: least IoU of the partner's dot box with the network's for the two to be one dot's
PARTNER_MIN_IOU = 0.1
#: lowest partner score looked at (its scores decide nothing, its box is what is used)
PARTNER_SCORE_FLOOR = 0.01


#: grid factors from which a dot's top-face centre is fitted (:func:`detector.refine.dot.refine_dot`,
#: with the view) instead of reported at its box centre. Chosen on development sets (detect ->
#: score, docs/fast_detector.md, session 17): at quarter resolution (f = 1, the per-angle image
#: is the network's grid, dots 2.5-9 px wide) the box centre is the closer (23 of 42 within
#: 0.5 px against 14 fitted); at half (f = 2) 3 of 26 against 12, at full 1 of 11 against 9
DOT_FIT_MIN_GRID_FACTOR = 2


def fuse_dot_boxes(partner, x: np.ndarray, boxes: np.ndarray, is_dot: np.ndarray) -> np.ndarray:
    """``boxes`` with each dot's moved to the mean of it and the partner network's.

    Parameters
    ----------
    partner : a :class:`detector.fast.pipeline.FastDetector` with a "dot" class.
    x : (2, h, w) float32 network input of the frame (:func:`detector.fast.prep.network_input`).
    boxes : (N, 4) xyxy grid px, the first network's boxes on ``x``.
    is_dot : (N,) bool, which of them are dots.

    Returns
    -------
    (N, 4) xyxy grid px: the non-dots as given; each dot the mean of its box and the partner's
    dot box of the highest IoU with it (at least :data:`PARTNER_MIN_IOU`) on a
    :data:`PARTNER_CROP`-px cut of ``x`` round it, or as given where the partner has none.
    """
    import torch

    from detector.fast.metrics import iou_xywh
    from detector.fast.net import decode

    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    is_dot = np.asarray(is_dot, dtype=bool).reshape(-1)
    if x.ndim != 3 or len(is_dot) != len(boxes):
        raise ValueError(f"fuse_dot_boxes: x must be (C, h, w) and is_dot one per box, got {x.shape}, "
                         f"{len(is_dot)} for {len(boxes)} boxes")
    which = np.flatnonzero(is_dot)
    out = boxes.copy()
    if not len(which):
        return out
    label = partner.class_names.index("dot") + 1
    c, h, w = x.shape
    s = PARTNER_CROP
    cuts, origins = np.zeros((len(which), c, s, s), np.float32), []
    for n, k in enumerate(which):
        cx, cy = 0.5 * (boxes[k, 0] + boxes[k, 2]), 0.5 * (boxes[k, 1] + boxes[k, 3])
        x0 = int(np.clip(round(cx) - s // 2, 0, max(0, w - s)))
        y0 = int(np.clip(round(cy) - s // 2, 0, max(0, h - s)))
        part = x[:, y0:y0 + s, x0:x0 + s]  # zero beyond the frame's bottom/right, as pad_to
        cuts[n, :, :part.shape[1], :part.shape[2]] = part
        origins.append((x0, y0))
    with torch.inference_mode():
        heat, reg = partner.net(torch.from_numpy(cuts))
    for n, k in enumerate(which):
        pb, _, pl = decode(heat[n], reg[n], PARTNER_SCORE_FLOOR, stride=partner.net.stride)
        pb = np.asarray(pb, dtype=np.float64)[np.asarray(pl) == label] + np.tile(origins[n], 2)
        if not len(pb):
            continue
        own = boxes[k]
        iou = iou_xywh([[own[0], own[1], own[2] - own[0], own[3] - own[1]]],
                       np.stack([pb[:, 0], pb[:, 1], pb[:, 2] - pb[:, 0], pb[:, 3] - pb[:, 1]], 1))[0]
        best = int(np.argmax(iou))
        if iou[best] >= PARTNER_MIN_IOU:
            out[k] = 0.5 * (own + pb[best])
    return out


def recentre_dot(s0: np.ndarray, box) -> tuple[float, float]:
    """The point a dot's box moves to: the darkest band-passed point of its S0 near its centre.

    Parameters
    ----------
    s0 : (h, w) S0 of a crop round the box at full per-angle resolution, the box's side
        added on every side (the search reaches :data:`SEARCH_RADIUS` x its half-size, the
        blurs beyond; cut at the crop's edge).
    box : ``(x0, y0, x1, y1)`` in the crop's per-angle px (x1 > x0, y1 > y0).

    Returns
    -------
    (x, y) crop px; the box's own centre where the crop is flat (no minimum).
    """
    import cv2

    s0 = np.asarray(s0, dtype=np.float32)
    if s0.ndim != 2:
        raise ValueError(f"recentre_dot: s0 must be 2-D, got shape {s0.shape}")
    x0, y0, x1, y1 = (float(v) for v in box)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"recentre_dot: empty box {box!r}")
    r = 0.25 * ((x1 - x0) + (y1 - y0))
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    s = r / np.sqrt(2.0)
    # the large blur minus the small: high where the disc's scale is darker than round it
    resp = cv2.GaussianBlur(s0, (0, 0), DOG_SIGMAS[1] * s) - cv2.GaussianBlur(s0, (0, 0), DOG_SIGMAS[0] * s)
    yy, xx = np.mgrid[0:s0.shape[0], 0:s0.shape[1]]
    near = (xx - cx) ** 2 + (yy - cy) ** 2 <= (SEARCH_RADIUS * r) ** 2
    if not near.any() or np.ptp(resp[near]) <= 0:
        return cx, cy
    resp[~near] = -np.inf
    y, x = divmod(int(np.argmax(resp)), s0.shape[1])
    return float(x), float(y)


__all__ = ["DOG_SIGMAS", "DOT_FIT_MIN_GRID_FACTOR", "MIN_GRID_FACTOR", "PARTNER_CROP", "PARTNER_MIN_IOU",
           "SEARCH_RADIUS",
           "fuse_dot_boxes", "recentre_dot"]
