"""Re-centring a dot's box on its top face, at the full per-angle resolution.

The network places boxes on its coarse grid (:mod:`detector.fast.prep`: 8 sensor pixels a
cell); a dot is 2-10 grid px wide there, and at a full-resolution capture (grid factor
``f = 4``) its box centre was off by ~1 grid px — a third of its width, enough to miss
COCO's IoU 0.5 (docs/fast_detector.md). The per-angle image is ``f`` times finer than the
grid, so the dot's top face (a disc, darker in S0 than the wall crescent and, on most
panels, than the panel round it) can be found there: the minimum of a band-pass
(difference of Gaussians at the disc's scale) of S0 near the network's centre. The box
keeps the network's size and moves to that point, and the point is the dot's keypoint.

Why by hand: scikit-image's ``blob_dog``/``blob_log`` search every scale and threshold the
response; here the scale is the network's box and one response near one point is wanted
(a few Gaussian blurs of a small crop: well under a millisecond). A scale search was tried
on the development renders and placed the dots worse (median centre error 17 % of the
width against 10 %).

Convention: pixels
    Boxes and points in the per-angle frame of :mod:`moldsim.conventions` (integer = pixel
    centre).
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


__all__ = ["DOG_SIGMAS", "MIN_GRID_FACTOR", "SEARCH_RADIUS", "recentre_dot"]
