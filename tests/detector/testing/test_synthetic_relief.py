"""The relief markers' test images (detector.testing.synthetic_relief) against the 2-D cross
of detector.testing.synthetic, which is drawn another way (the exact blur of rectangles)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detector.testing.synthetic import draw_cross
from detector.testing.synthetic_relief import draw_relief_cross


@pytest.mark.parametrize("theta, centre", [(0.0, (40.0, 40.0)), (23.0, (40.3, 39.6)), (61.0, (39.8, 40.45))])
def test_a_flat_relief_cross_converges_to_the_2d_cross(theta, centre):
    """No height and no draft leave no wall: the relief cross is its top face, the 2-D cross
    of the same geometry. Its polygons are point-sampled on an n x n grid per pixel, so an
    edge is placed to within 1/(2n) px and, blurred by sigma, a pixel is off by at most
    contrast * 1/(2n) * phi(0) / sigma; the error is first order, so it about halves from
    n = 8 to n = 16 (asked: by at least a quarter). A cross drawn off by a fraction of a
    pixel stays off whatever n."""
    sigma, contrast = 1.0, 0.7
    diffs = []
    for n in (8, 16):
        relief = draw_relief_cross((81, 81), centre, (theta, theta + 90), 2.0, 30.0, 0.0, (0.0, 0.0), sigma, 1.0,
                                   (0.5,) * 4, top_level=contrast, supersample=n)
        plain = draw_cross((81, 81), centre, (theta, theta + 90), 2.0, 30.0, sigma, contrast, 1.0, supersample=n)
        diffs.append(float(np.abs(relief - plain).max()))
    bound = contrast / (2 * 8) / (sigma * math.sqrt(2 * math.pi))
    assert diffs[0] <= bound
    assert diffs[1] <= 0.75 * diffs[0]
