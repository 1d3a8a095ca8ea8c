"""The raw-mosaic relief fit's inputs (:mod:`detector.refine.mosaic`): the per-angle images
its starts are fitted on (clipped ones for a saturated box), the Stokes factors of each raw
pixel, the raw pixels' noise, the panel's texture as one more column.

Convention: pixels
    From :mod:`moldsim.conventions`, as :mod:`detector.refine.mosaic`: ``layout[row][col]``
    is the polarizer angle (degrees) of the mosaic's 2 x 2 cell; mosaic pixel ``(r, c)``
    lies behind the polarizer ``layout[r % 2][c % 2]``.
"""

from __future__ import annotations

import math

import numpy as np

from detector.refine.common import robust_noise_sigma
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

__all__ = ["START_IMAGES", "TEXTURE_PX", "box_texture", "clipped_start_images", "mosaic_noise_sigma",
           "per_angle_images", "stokes_factors", "texture_background"]

#: the per-angle images whose relief fits start the mosaic's, in this order
START_IMAGES = ("s0", "dolp")
#: the side (per-angle px) of the square of :func:`texture_background`, whose S0 is one more
#: column of the mosaic's fit with a free amplitude (0: none); wider than a bar's top face and
#: walls (~3 px at the default scene's half resolution), narrower than a tow (~10 px)
TEXTURE_PX = 5


def stokes_factors(layout, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """(n, 3) ``(1, cos 2t, sin 2t) / 2`` of mosaic pixels ``(rows, cols)`` behind ideal
    polarizers at ``t = layout[row % 2][col % 2]`` (a finite extinction ratio scales the S1
    and S2 factors alike, which the free amplitudes absorb)."""
    angles = np.deg2rad(np.asarray(layout, dtype=np.float64))[rows % 2, cols % 2]
    return 0.5 * np.stack([np.ones_like(angles), np.cos(2 * angles), np.sin(2 * angles)], axis=1)


def mosaic_noise_sigma(mosaic_crop: np.ndarray) -> float:
    """The raw pixels' noise sigma: the median over the four polarizer sub-lattices of each
    one's :func:`~detector.refine.common.robust_noise_sigma` (neighbours behind other
    polarizers differ by the polarization, not only by the noise)."""
    sigmas = [robust_noise_sigma(mosaic_crop[r::2, c::2]) for r in range(2) for c in range(2)]
    return float(np.median(sigmas))


def per_angle_images(mosaic: np.ndarray, layout, saturated: np.ndarray | None) -> dict:
    """The :data:`START_IMAGES` of a mosaic (bilinear demosaic; saturated superpixels NaN)."""
    from detector.demosaic import any_in_superpixel, demosaic
    from detector.polarimetry import image_by_name
    from moldsim.conventions import stokes_from_intensities

    i = demosaic(mosaic, layout, "bilinear")
    s0, s1, s2 = stokes_from_intensities(i[0], i[45], i[90], i[135])
    bad = None if saturated is None else any_in_superpixel(np.asarray(saturated, dtype=bool))
    out = {}
    for name in START_IMAGES:
        image = image_by_name(s0, s1, s2, name)
        if bad is not None:
            image = np.where(bad, np.nan, image)
        out[name] = image
    return out


def clipped_start_images(mosaic: np.ndarray, layout, box, margin: float) -> tuple[dict, tuple[int, int]]:
    """The :data:`START_IMAGES` around ``box`` (per-angle px, grown by ``margin``) with the
    saturated pixels kept at their clipped values, and the crop's per-angle origin ``(ox, oy)``.

    For the starts of a box mostly saturated (a marker under the ring light's reflection:
    the panel and the top face clipped, the walls, darker, not; ``scenes/paper.yaml``): there
    the NaN-masked images leave too few pixels for a start fit, while in the clipped ones the
    walls still draw the cross. Only the starts use them; the mosaic's fit leaves the
    saturated pixels out. Cut at even mosaic rows and columns (the layout kept:
    :func:`detector.demosaic.crop_mosaic`)."""
    from detector.demosaic import crop_mosaic

    sub, origin = crop_mosaic(mosaic, box, margin)
    return per_angle_images(sub, layout, None), origin


def texture_background(s0: np.ndarray, box) -> tuple[np.ndarray, tuple[int, int]] | None:
    """The panel's S0 near ``box`` without the thin lines: the mean of the openings-then-
    closings and closings-then-openings of the per-angle S0 by a :data:`TEXTURE_PX` square,
    which remove lines narrower than it (a bar's top face and walls, fireflies) and keep
    wider regions (a weave's tows) as they are, but for their corners. Returns the
    (h, w) background and its per-angle ``(x, y)`` origin, or None when ``TEXTURE_PX`` is
    0. NaN (saturated) pixels are filled with the crop's median for the filtering and
    stay NaN."""
    import cv2

    if not TEXTURE_PX:
        return None
    margin = TEXTURE_PX + 2
    x0, y0 = max(int(math.floor(box[0])) - margin, 0), max(int(math.floor(box[1])) - margin, 0)
    x1 = min(int(math.ceil(box[2])) + margin, s0.shape[1] - 1)
    y1 = min(int(math.ceil(box[3])) + margin, s0.shape[0] - 1)
    crop = np.asarray(s0[y0:y1 + 1, x0:x1 + 1], dtype=np.float64)
    finite = np.isfinite(crop)
    if not finite.any():
        return None
    f = np.where(finite, crop, np.median(crop[finite])).astype(np.float32)
    kernel = np.ones((TEXTURE_PX, TEXTURE_PX), np.uint8)

    def open_close(image, first, second):
        return cv2.morphologyEx(cv2.morphologyEx(image, first, kernel, borderType=cv2.BORDER_REPLICATE), second,
                                kernel, borderType=cv2.BORDER_REPLICATE).astype(np.float64)

    background = 0.5 * (open_close(f, cv2.MORPH_OPEN, cv2.MORPH_CLOSE) + open_close(f, cv2.MORPH_CLOSE, cv2.MORPH_OPEN))
    return np.where(finite, background, np.nan), (x0, y0)


def box_texture(per_angle: dict, clipped, box):
    """The :func:`texture_background` of the box: from the per-angle S0, or where the starts
    were fitted on the clipped images (a mostly saturated box), from the clipped S0, whose
    saturated superpixels are not NaN (NaN there would leave the fit the few raw pixels of
    superpixels with no pixel clipped)."""
    if clipped is None:
        return texture_background(per_angle["s0"], box)
    images, (ox, oy) = clipped
    texture = texture_background(images["s0"], (box[0] - ox, box[1] - oy, box[2] - ox, box[3] - oy))
    return None if texture is None else (texture[0], (texture[1][0] + ox, texture[1][1] + oy))
