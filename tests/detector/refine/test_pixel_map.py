"""The relief model's pixel map (detector.refine.pixel_map.PixelMap)."""

from __future__ import annotations

import numpy as np
import pytest

from detector.refine.pixel_map import PixelMap


def _groups(rng, n: int) -> np.ndarray:
    """Group labels of ``n`` pixels: groups of 1 to 4 in a random order (a mosaic's cells,
    some cut by the band's edge)."""
    sizes = rng.integers(1, 5, n)
    labels = np.repeat(np.arange(n), sizes)[:n]
    return rng.permutation(labels) * 7 + 3  # neither contiguous nor starting at 0


def test_pixel_map_removes_a_constant_per_group_and_keeps_what_is_within_it(rng):
    """Unweighted: any per-group constant maps to 0 and the map is idempotent; a vector with
    zero mean in every group maps to itself."""
    n = 400
    groups = _groups(rng, n)
    m = PixelMap(n, groups)
    constant_per_group = rng.normal(size=groups.max() + 1)[groups]
    np.testing.assert_allclose(m.apply(constant_per_group), 0.0, atol=1e-12)
    v = rng.normal(size=(n, 3))
    once = m.apply(v)
    np.testing.assert_allclose(m.apply(once), once, atol=1e-12)
    np.testing.assert_allclose(m.apply(once[:, 0]), once[:, 0], atol=1e-12)


def test_pixel_map_transpose_is_its_adjoint_with_weights(rng):
    """With weights, ``T v = sqrt(w) (v - weighted group mean)``: ``(T a) . b = a . (T^T b)``
    for random vectors (the Jacobian's ``dM^T T^T r`` relies on it), and the weighted
    group mean of ``T v / sqrt(w)`` is 0."""
    n = 300
    groups = _groups(rng, n)
    w = rng.uniform(0.05, 1.0, n)
    m = PixelMap(n, groups, w)
    a, b = rng.normal(size=n), rng.normal(size=n)
    np.testing.assert_allclose(m.apply(a) @ b, a @ m.apply_transposed(b), rtol=1e-12)
    projected = m.apply(a) / np.sqrt(w)
    _, index = np.unique(groups, return_inverse=True)
    np.testing.assert_allclose(np.bincount(index, w * projected), 0.0, atol=1e-10)


def test_pixel_map_noise_factor_makes_projected_noise_unit_variance(rng):
    """Gaussian noise in groups of four, projected: times ``noise_factor`` (sqrt(4/3)) its
    variance is the noise's (within 3 standard errors of a variance estimate of 4000
    samples, sqrt(2/4000) ~ 2.2 %)."""
    n = 4000
    m = PixelMap(n, np.arange(n) // 4)
    residual = m.unweighted(m.apply(rng.normal(size=n)))
    assert abs(np.var(residual) - 1.0) < 3 * np.sqrt(2.0 / n) * (4 / 3) ** 0.5


def test_pixel_map_numba_kernel_is_the_numpy_reference(rng):
    """The compiled expansion and projection (``_numba.relief.expand_and_project``) gives
    numpy's ``T`` of the blocks ``factors[:, b] * m`` to rounding, grouped or not, weighted
    or not, and for a plain (n, k) matrix."""
    pytest.importorskip("numba")
    from detector.refine.backend import kernels

    n = 500
    groups = _groups(rng, n)
    m, factors = rng.normal(size=(n, 20)), rng.normal(size=(n, 3))
    for g, w in ((groups, None), (groups, rng.uniform(0.05, 1.0, n)), (None, rng.uniform(0.05, 1.0, n))):
        reference, compiled = PixelMap(n, g, w), PixelMap(n, g, w, kernels("numba").relief)
        np.testing.assert_allclose(compiled.expand(m, factors), reference.expand(m, factors), rtol=0, atol=1e-12)
        np.testing.assert_allclose(compiled.apply(m), reference.apply(m), rtol=0, atol=1e-12)
    # and the reference is what it says: block b of the expansion is T (factors[:, b] m)
    np.testing.assert_allclose(reference.expand(m, factors)[:, 20:40], reference.apply(factors[:, 1:2] * m),
                               atol=1e-12)
