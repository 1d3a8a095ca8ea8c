"""The dot refiner (:mod:`detector.refine.dot`): drawn dots with known top-face centres."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detector.refine.dot import MAX_CENTRE_SIGMA_PX, refine_dot
from detector.refine.view import LocalView, MarkerDims
from detector.testing.synthetic import random_negative_crop
from detector.testing.synthetic_relief import draw_relief_dot

DIMS = MarkerDims()  # 3 mm dots, 1.5 mm high, 5 degree draft
R_TOP, R_BASE = 0.5 * DIMS.dot_diameter_mm, 0.5 * DIMS.dot_diameter_mm + DIMS.draft_extension_mm


class AffineView:
    """A view known locally with any affine scale (a tilted panel foreshortens the dot)."""

    def __init__(self, p, jac, dims=DIMS):
        self.p, self.jac, self.dims = np.asarray(p, float), np.asarray(jac, float), dims

    def local_frames(self, x, y):
        return self.p, self.jac, self.jac * 0.995  # the base a little farther


def _jacobian(px_per_mm, turn_rad=0.0, squash=1.0):
    r = np.array([[math.cos(turn_rad), -math.sin(turn_rad)], [math.sin(turn_rad), math.cos(turn_rad)]])
    return px_per_mm * r @ np.diag([1.0, squash]) @ r.T


def _silhouette_box(centre, jac, p, shift=(0.0, 0.0)):
    """The dot's box from its drawn geometry (top and base ellipses' extents), shifted."""
    ext = lambda j, r: r * np.hypot(j[:, 0], j[:, 1])  # noqa: E731  (half-extents of an ellipse)
    lo = np.minimum(centre - ext(jac, R_TOP), centre - p - ext(jac * 0.995, R_BASE))
    hi = np.maximum(centre + ext(jac, R_TOP), centre - p + ext(jac * 0.995, R_BASE))
    return (lo[0] + shift[0], lo[1] + shift[1], hi[0] + shift[0], hi[1] + shift[1])


def _draw(centre, jac, p, rng=None, noise=0.0, size=60):
    return draw_relief_dot((size, size), centre, jac, p, R_TOP, R_BASE * 0.995, 0.8, 1.0, 2.0, 0.3, rng,
                           noise_sigma=noise)


@pytest.mark.parametrize("px_per_mm", [3.0, 6.0])
@pytest.mark.parametrize("turn, squash", [(0.0, 1.0), (0.6, 0.8)])
@pytest.mark.parametrize("p", [(0.0, 0.0), (2.0, -1.0), (4.0, 3.0), (-3.0, 0.5)])
def test_a_drawn_dot_is_centred_to_a_hundredth_of_a_pixel(rng, px_per_mm, turn, squash, p):
    """Noise-free drawn dots, straight-on (p = 0: the base ring round the top) and oblique (the
    wall a crescent on the base's side), round and foreshortened, from a box 1 px off: the
    fitted top-face centre within 0.01 px (issue 10's bias goal for analytic markers), where
    the box's own centre is 0.5-3 px off."""
    centre = np.array([30.3, 28.7]) + rng.uniform(-0.5, 0.5, 2)
    jac, p = _jacobian(px_per_mm, turn, squash), np.asarray(p)
    fit = refine_dot(_draw(centre, jac, p), _silhouette_box(centre, jac, p, (1.0, -0.7)), AffineView(p, jac))
    assert fit.accepted, fit.reason
    assert math.hypot(fit.x - centre[0], fit.y - centre[1]) <= 0.01
    np.testing.assert_allclose(fit.base_centre, [fit.x - p[0], fit.y - p[1]])
    # its box: the outline's extents (top and base ellipses traced point by point) + 0.25 px,
    # as simgen's annotation boxes; within the centre's 0.01 px
    t = np.linspace(0.0, 2 * np.pi, 3601)
    ring = np.stack([np.cos(t), np.sin(t)], 1)
    outline = np.concatenate([centre + R_TOP * ring @ jac.T, centre - p + R_BASE * ring @ (0.995 * jac).T])
    want = np.concatenate([outline.min(axis=0) - 0.25, outline.max(axis=0) + 0.25])
    np.testing.assert_allclose(fit.silhouette_box, want, atol=0.011)


def test_the_reported_covariance_is_the_scatter_of_repeated_noisy_fits(rng):
    """40 noisy draws of one oblique dot: the centres' scatter per axis equals the reported
    standard deviation within the sample's own uncertainty (the standard deviation of 40
    values is known to ~11 %: 0.66-1.34 is 3 of those), and their mean is the noise-free
    fit's centre within 3 standard errors (the noise adds no bias; the model's own, under
    0.01 px, is the test above's)."""
    centre, p = np.array([30.2, 29.6]), np.array([2.5, -1.5])
    jac = _jacobian(4.0, 0.3, 0.9)
    clean = _draw(centre, jac, p)
    exact = refine_dot(clean, _silhouette_box(centre, jac, p, (0.6, 0.4)), AffineView(p, jac))
    fits = [refine_dot(clean + rng.normal(0.0, 0.05, clean.shape), _silhouette_box(centre, jac, p, (0.6, 0.4)),
                       AffineView(p, jac)) for _ in range(40)]
    assert all(f.accepted for f in fits), [f.reason for f in fits if not f.accepted]
    xy = np.array([[f.x, f.y] for f in fits])
    reported = np.sqrt(np.mean([np.diag(f.cov) for f in fits], axis=0))
    ratio = xy.std(axis=0, ddof=1) / reported
    assert np.all((ratio > 0.66) & (ratio < 1.34)), ratio
    assert np.all(np.abs(xy.mean(axis=0) - [exact.x, exact.y]) <= 3 * reported / math.sqrt(len(fits)))
    assert reported.max() <= MAX_CENTRE_SIGMA_PX


def test_crops_without_a_dot_are_rejected(rng):
    """Noise, edges, corners, lines and textures (detector.testing.synthetic's non-markers)
    given as a dot's box: at most 1 in 60 accepted, and a flat crop never."""
    view = LocalView(p=(1.5, -1.0), px_per_mm=4.0, dims=DIMS)
    accepted = 0
    for k in range(60):
        kind = ("noise", "edge", "corner", "line", "smooth", "weave")[k % 6]
        crop = random_negative_crop(rng, kind, 40)
        accepted += refine_dot(crop, (12.0, 12.0, 28.0, 28.0), view).accepted
    assert accepted <= 1
    flat = refine_dot(np.full((40, 40), 100.0), (12.0, 12.0, 28.0, 28.0), view)
    assert not flat.accepted and flat.reason == "no contrast"


def test_what_cannot_be_fitted_says_why():
    view = LocalView(p=(0.0, 0.0), px_per_mm=4.0, dims=DIMS)
    assert refine_dot(np.ones((30, 30)), (10.0, 10.0, 10.0, 20.0), view).reason == "empty box"
    assert refine_dot(np.ones((30, 30)), (100.0, 100.0, 110.0, 110.0), view).reason == "box outside the image"

    class Missing:
        dims = DIMS

        def local_frames(self, x, y):
            return None

    fit = refine_dot(np.ones((30, 30)), (10.0, 10.0, 20.0, 20.0), Missing())
    assert not fit.accepted and fit.reason == "the view misses the panel" and math.isnan(fit.x)
    with pytest.raises(ValueError, match="2-D"):
        refine_dot(np.ones((3, 30, 30)), (10.0, 10.0, 20.0, 20.0), view)


def test_an_optimiser_raising_on_the_fits_numbers_rejects_the_dot_with_a_reason(rng, monkeypatch):
    """scipy's trf can raise on a fit's numbers ("`x` is not within the trust region", met by
    the relief fit, session 24): the dot comes back rejected saying so, NaN, not raising."""
    import scipy.optimize

    def failing(*args, **kwargs):
        raise ValueError("`x` is not within the trust region.")

    centre, jac, p = np.array([30.3, 29.6]), 4.0 * np.eye(2), np.array([0.8, -0.4])
    image = _draw(centre, jac, p, rng, noise=0.01)
    box = _silhouette_box(centre, jac, p, (0.6, 0.4))
    assert refine_dot(image, box, AffineView(p, jac)).accepted  # the drawn dot itself is fitted
    monkeypatch.setattr(scipy.optimize, "least_squares", failing)  # imported where it is used
    fit = refine_dot(image, box, AffineView(p, jac))
    assert not fit.accepted and fit.reason.startswith("the optimiser failed") and math.isnan(fit.x)
