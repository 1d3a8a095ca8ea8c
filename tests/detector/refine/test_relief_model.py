"""The relief model (detector.refine.relief_model) and the relief fit's hop and covariance
guards (detector.refine.relief); its pixel map is tested in test_pixel_map.py."""

from __future__ import annotations

import numpy as np
import pytest

from detector.refine.relief import _centre_unconstrained


def test_a_jacobian_column_of_rounding_noise_is_made_zeros(rng):
    """A parameter the pixels do not see has a Jacobian column of rounding noise (measured
    1.5e-12 against 3e4 on a demo render), which the optimiser's ``x_scale="jac"`` would
    scale by ~1e12: :meth:`_Relief.jacobian` makes it zeros, and leaves a small column
    (1e-6 of the largest) that is a real derivative as it is."""
    from detector.refine.relief_model import JACOBIAN_NOISE, _Relief

    jac = rng.normal(size=(300, 5)) * np.array([3e4, 1e3, 1.0, 1.0, 1.0])
    largest = np.linalg.norm(jac[:, 0])
    jac[:, 2] *= 0.1 * JACOBIAN_NOISE * largest / np.linalg.norm(jac[:, 2])  # noise: 1e-10 of the largest
    jac[:, 3] *= 1e-6 * largest / np.linalg.norm(jac[:, 3])  # a weak, real derivative
    jac[:, 4] = 0.0
    model = _Relief.__new__(_Relief)
    model.kernel = object()
    model._kernel_jacobian = lambda q: jac.copy()
    out = model.jacobian(np.zeros(5))
    np.testing.assert_array_equal(out[:, 2], 0.0)
    np.testing.assert_array_equal(out[:, [0, 1, 3]], jac[:, [0, 1, 3]])
    np.testing.assert_array_equal(out[:, 4], 0.0)


def test_a_centre_the_data_do_not_constrain_is_reported_unconstrained(rng):
    """A Jacobian whose centre columns are 0 (a fit off the cross) leaves the centre free
    (pinv would report a variance of 0); a hidden cap's arm (its own column 0) does not;
    a full-rank Jacobian does not."""
    jac = rng.normal(size=(200, 9))
    assert not _centre_unconstrained(jac)
    hidden_arm = jac.copy()
    hidden_arm[:, 6] = 0.0
    assert not _centre_unconstrained(hidden_arm)
    off_cross = jac.copy()
    off_cross[:, :2] = 0.0
    assert _centre_unconstrained(off_cross)


@pytest.mark.parametrize("with_view", [True, False])
def test_the_start_grid_search_compiled_agrees_with_numpy(rng, with_view):
    """``bar_offsets_grid`` by the compiled ``bar_grid_costs`` and by its numpy reference:
    the same candidates (offsets and base offsets) on a drawn relief cross, and the same
    costs to 1e-9 relative on random bar pixels, including candidates whose gram matrix
    is singular (a wall's column all zeros: the lstsq branch)."""
    import math

    from detector.refine.relief import ReliefStart, relief_kernel
    from detector.refine.relief_start import bar_offsets_grid, grid_costs_compiled, least_squares_costs
    from detector.refine.view import BarGeometry, MarkerDims
    from detector.testing.synthetic_relief import draw_relief_cross

    kernel = relief_kernel("numba")
    dims, scale = MarkerDims(), 3.29
    c, theta, p = np.array([40.3, 39.8]), float(rng.uniform(0, 90)), rng.uniform(-1.5, 1.5, 2)
    image = draw_relief_cross((81, 81), c, (theta, theta + 90), 0.5 * scale, 10 * scale,
                              dims.draft_extension_mm * scale, p, 0.15, 1.0, rng.uniform(0.3, 1.0, 4),
                              rng=rng, noise_sigma=0.03)
    yy, xx = (a.ravel().astype(np.float64) for a in np.mgrid[:81, :81])
    phi = math.radians(theta)
    start = ReliefStart(c[0] + 0.8, c[1] - 0.6, phi, phi + math.pi / 2, 0.7, (31.0, 33.0, 32.0, 34.0))
    geometry = ([BarGeometry(1.6, 0.5, float(-p @ [-math.sin(f), math.cos(f)])) for f in (phi, phi + math.pi / 2)]
                if with_view else None)
    found = [bar_offsets_grid(xx, yy, image.ravel(), start, 0.7, dims, geometry, 2 if with_view else 1, kern)
             for kern in (None, kernel)]
    assert found[0] == found[1]
    # costs on random pixels, and where every pixel has one t (the t column a multiple of the
    # constant's: a singular gram matrix, the lstsq branch)
    from scipy.special import ndtr

    dd, values = rng.uniform(-7, 7, 300), rng.normal(size=300)
    deltas, draft, b_grid, height = np.arange(-4.0, 4.01, 0.25), 0.45, np.array([-0.6, 0.0, 0.3, 0.7]), 3.3
    reaches = np.maximum(np.stack([draft + b_grid, draft - b_grid], axis=1), 0.0)  # hidden walls at -0.6 and 0.7
    for tt in (rng.uniform(-30, 30, 300), np.full(300, 5.0)):
        compiled = grid_costs_compiled(kernel, dd, tt, values, deltas, 0.8, height, 0.6, draft, b_grid)
        for b, (e_plus, e_minus) in enumerate(reaches):
            z = dd[None, :] - deltas[:, None]
            lo, hi = ndtr((z - 0.8) / 0.6), ndtr((z + 0.8) / 0.6)
            cp, cm = ndtr((z - 0.8 - e_plus) / 0.6), ndtr((z + 0.8 + e_minus) / 0.6)
            xp, xm = np.maximum(z - 0.8 - e_plus, 0), np.maximum(-(z + 0.8 + e_minus), 0)
            walls = [w for w, e in ((lo - cp, e_plus), (cm - hi, e_minus)) if e > 0]
            halos = cp * (1 - xp / np.hypot(xp, height)), (1 - cm) * (1 - xm / np.hypot(xm, height))
            columns = np.stack([np.ones_like(z), z, np.broadcast_to(tt, z.shape), *walls, *halos], axis=2)
            np.testing.assert_allclose(compiled[b], least_squares_costs(columns, values), rtol=1e-9)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_the_plain_2d_cross_is_the_flat_relief_with_a_free_top_face(rng, backend):
    """Issue 10's special case p = 0: with no draft and no base offset (a flat marker) the
    relief model's columns hold the plain 2-D cross ("bar" profile, :mod:`detector.refine.cross`)
    exactly: the plane plus C times its top-face union column is ``cross.evaluate``'s image
    to 1e-11 (cross.py skips edges beyond 7 sigma); its walls, caps and mirror strips are
    all zeros (the halos are free columns the 2-D cross has at amplitude 0)."""
    import math

    from detector.refine import cross
    from detector.refine.relief_model import _Relief, relief_kernel
    from detector.refine.view import BarGeometry, MarkerDims

    yy, xx = (a.ravel().astype(np.float64) - 30.0 for a in np.mgrid[:61, :61])
    cx, cy, phi = *rng.uniform(-1, 1, 2), rng.uniform(0, math.pi / 2)
    w, s, contrast, a, bx, by = 2.3, 0.8, -0.7, 1.2, 0.01, -0.02
    arms = rng.uniform(18, 24, 4)
    vec = np.array([cx, cy, phi, phi + math.pi / 2 + 0.05, w, s, contrast, a, bx, by, *arms])
    model = _Relief(xx, yy, np.zeros(xx.size), MarkerDims(), [BarGeometry(w, 0.0, 0.0)] * 2, np.zeros(2), True,
                    kernel=relief_kernel(backend))
    m, _ = model.design(np.array([cx, cy, vec[2], vec[3], s, *arms]))
    plane = m[:, 0] * (a + bx * cx + by * cy) + m[:, 1] * bx + m[:, 2] * by  # the relief's plane is about the centre
    np.testing.assert_allclose(plane + contrast * m[:, 3], cross.evaluate(vec, xx, yy, "bar")[0], rtol=0, atol=1e-11)
    assert np.all(m[:, 4:12] == 0.0) and np.all(m[:, 16:20] == 0.0)
    assert np.abs(m[:, 12:16]).max() > 0.1
