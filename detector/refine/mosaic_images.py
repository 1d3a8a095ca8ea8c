"""The raw-mosaic relief fit's inputs (:mod:`detector.refine.mosaic`): the per-angle images
its starts are fitted on, the Stokes factors of each raw pixel, the raw pixels' noise.

Convention: pixels
    From :mod:`moldsim.conventions`, as :mod:`detector.refine.mosaic`: ``layout[row][col]``
    is the polarizer angle (degrees) of the mosaic's 2 x 2 cell; mosaic pixel ``(r, c)``
    lies behind the polarizer ``layout[r % 2][c % 2]``.
"""

from __future__ import annotations

import numpy as np

from detector.refine.common import robust_noise_sigma
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

__all__ = ["START_IMAGES", "mosaic_noise_sigma", "per_angle_images", "stokes_factors"]

#: the per-angle images whose relief fits start the mosaic's, in this order
START_IMAGES = ("s0", "dolp")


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
