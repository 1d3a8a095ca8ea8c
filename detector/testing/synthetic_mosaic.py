"""A molded cross drawn on a DoFP mosaic's own grid (each raw pixel at its own place, twice
the per-angle resolution), optionally on a twill weave: the known answers of the raw-mosaic
relief fit's tests (:mod:`detector.refine.mosaic`) and benchmarks.

Split from ``tests/detector/refine/test_mosaic.py`` so that other tests use it without
importing a test module. The cross itself is :func:`detector.testing.synthetic_relief.draw_relief_cross`
(independent of the refiner's model); each raw pixel is its polarizer's mix of the drawn
Stokes images.

Convention: pixels and polarizer layout
    From :mod:`moldsim.conventions`: per-angle pixel ``(i, j)`` is centred at mosaic
    ``(2 i + 0.5, 2 j + 0.5)``; ``LAYOUT[row][col]`` is the polarizer angle (degrees) of the
    mosaic's 2 x 2 cell.
"""

from __future__ import annotations

import math

import numpy as np

from detector.refine.mosaic_images import stokes_factors
from detector.refine.view import MarkerDims
from detector.testing.synthetic_relief import draw_relief_cross
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

DIMS = MarkerDims()
#: per-angle px per mm (the default scene at half resolution)
K_SCALE = 3.29
#: the tests' polarizer layout (degrees, ``LAYOUT[row][col]``)
LAYOUT = ((90, 45), (135, 0))


def draw_twill(shape, tow_px: float, angle_deg: float, levels, rng) -> np.ndarray:
    """A 2/2 twill weave's S0 on the mosaic's grid: tows ``tow_px`` wide along the weave's two
    directions at ``angle_deg``, warp on top where ``(i - j) mod 4 < 2`` (the stair steps of
    a twill), each tow's level one of two ``levels``, edges sharp at the pixel."""
    rows, cols = np.mgrid[:shape[0], :shape[1]].astype(np.float64)
    a = math.radians(angle_deg)
    u = (cols * math.cos(a) + rows * math.sin(a)) / tow_px + rng.uniform(0, 4)
    v = (-cols * math.sin(a) + rows * math.cos(a)) / tow_px + rng.uniform(0, 4)
    warp = np.mod(np.floor(u) - np.floor(v), 4) < 2
    return np.where(warp, levels[0], levels[1])


def mosaic_cross_case(rng, noise_dn: float = 4.0, weave: bool = False, with_axes: bool = False, theta=None,
                      weave_angle=None):
    """A molded cross drawn on the mosaic's own grid (each pixel at its own place, twice the
    per-angle resolution): S0 with dark walls, S1 and S2 with walls polarized across their
    direction, mixed per pixel by its polarizer, plus Gaussian noise. Returns the mosaic,
    the per-angle box, the per-angle top-face centre and p."""
    c = np.array([40.0, 40.0]) + rng.uniform(-0.5, 0.5, 2)  # per-angle px
    theta = rng.uniform(0, 90) if theta is None else theta
    p = rng.uniform(-1.5, 1.5, 2)
    # each wall (facing +n1, -n1, +n2, -n2) polarized along its own direction in the image
    normals = [theta + 90, theta - 90, theta + 180, theta]
    strength = rng.uniform(150.0, 300.0, 4)
    s1_walls = strength * np.cos(np.deg2rad(2 * np.array(normals)))
    s2_walls = strength * np.sin(np.deg2rad(2 * np.array(normals)))
    common = dict(shape=(162, 162), centre=2 * c + 0.5, angles_deg=(theta, theta + 90), bar_width=2 * 0.5 * K_SCALE,
                  arm_length=2 * 10 * K_SCALE, draft=2 * DIMS.draft_extension_mm * K_SCALE, height_vector=2 * p,
                  blur_sigma=0.3)
    s0 = draw_relief_cross(background=2000.0, wall_levels=-rng.uniform(300.0, 700.0, 4), **common)
    s1 = draw_relief_cross(background=30.0, wall_levels=s1_walls, **common)
    s2 = draw_relief_cross(background=-10.0, wall_levels=s2_walls, **common)
    if weave:  # the panel's weave beside the cross (its polarization a few percent), not on it
        panel = draw_relief_cross(background=0.0, wall_levels=np.ones(4), top_level=1.0, **common) < 1e-3
        weave_angle = rng.uniform(-10, 10) if weave_angle is None else weave_angle
        weave_s0 = draw_twill((162, 162), 20.0, weave_angle, (-400.0, 400.0), rng)
        s0 = s0 + np.where(panel, weave_s0, 0.0)
        s1 = s1 + np.where(panel, 0.02 * weave_s0, 0.0)
    rows, cols = np.mgrid[:162, :162]
    f = stokes_factors(LAYOUT, rows.ravel(), cols.ravel()).reshape(162, 162, 3)
    mosaic = f[..., 0] * s0 + f[..., 1] * s1 + f[..., 2] * s2 + rng.normal(0.0, noise_dn, (162, 162))
    box = (c[0] - 36, c[1] - 36, c[0] + 36, c[1] + 36)
    if with_axes:  # and the bars' axes, radians in (x, y-down) pixels (theta is counter-clockwise as seen)
        return mosaic, box, c, p, (-math.radians(theta), -math.radians(theta + 90))
    return mosaic, box, c, p
