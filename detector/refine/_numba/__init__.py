"""The numba kernels of the "model" refiner (:class:`detector.refine.backend.NumbaBackend`
calls them): :mod:`.fit` (the cross model, the band and the arm figures), :mod:`.solve`
(its normal equations and the Levenberg-Marquardt loop), :mod:`.start` (the coarse start)
and :mod:`.relief` (the relief model's design matrix and Jacobian sums, the relief start's
grid).

Importing this package imports numba; :mod:`detector.refine.backend` imports it lazily and
falls back to numpy when that fails.
"""

from __future__ import annotations

import math

import numpy as np

from detector.refine._numba.fit import (W, S, C, L1P, BAR, DOUBLE_EDGE, arm_figures, band_mask,
                                        bar_values, centre_covariance_block, evaluate, select_band)
from detector.refine._numba.solve import levenberg_marquardt, normal_equations
from detector.refine._numba import relief
from detector.refine._numba.start import axis_directions, binned_mean, coarse_start, radon_sums

__all__ = ["arm_figures", "axis_directions", "band_mask", "bar_values", "binned_mean", "centre_covariance_block",
           "coarse_start", "compile_all", "dispatchers", "evaluate", "levenberg_marquardt", "normal_equations",
           "radon_sums", "relief", "select_band"]


def compile_all() -> None:
    """Compile (or load from the cache) every kernel, with the argument types the refiner
    passes, by calling each once on a tiny problem."""
    vec = np.array([0.1, -0.2, 0.3, 1.9, 2.0, 1.1, 10.0, 1.0, 0.0, 0.0, 8.0, 8.0, 8.0, 8.0])
    yy, xx = (a.ravel().astype(np.float64) for a in np.mgrid[-10:11, -10:11])
    data = np.zeros(xx.size)
    prior = vec[L1P:].copy()
    kernel = np.full(5, 0.2)
    for profile in (BAR, DOUBLE_EDGE):
        ext = np.concatenate((vec, np.array([vec[C], vec[W], 0.1, -0.1])))[: 18 if profile == DOUBLE_EDGE else 16]
        for v in (vec, ext):
            for weights in (np.zeros(0), np.ones(xx.size)):
                arm_figures(v, xx, yy, data, weights, profile, 2.0, 10.5, 10.5, 1.0)
            bar_values(v, xx, yy, profile)
            evaluate(v, xx, yy, profile, True)
            evaluate(v, xx, yy, profile, False)
            q = v.copy()
            q[W], q[S] = math.log(v[W]), math.log(v[S])
            if v.shape[0] > 14:
                q[15] = math.log(v[15])
            for weighted in (False, True):
                levenberg_marquardt(q, xx, yy, data, np.ones(xx.size), weighted, profile, prior, np.full(4, 0.5),
                                    10.5, 2, 0.01, 0.01)
            band_mask(v, xx, yy, 4.0)
            select_band(v, xx, yy, data, 4.0)
    centre_covariance_block(np.eye(14))
    binned_mean(xx * 0.7, data)
    phis = axis_directions(xx, yy, xx, kernel, 30.0)
    coarse_start(data, phis, xx, yy, data, xx, yy, kernel, kernel, 0.25)
    radon_sums(data, xx, yy, np.sin(phis), np.cos(phis), 30)
    _compile_relief()


def _compile_relief() -> None:
    """The relief kernel, through the relief fit of a small analytic cross (with a view,
    and from the image alone: the kernel's two signatures)."""
    from detector.refine.relief import ReliefStart, fit_relief
    from detector.refine.view import BarGeometry, MarkerDims

    yy, xx = (a.ravel().astype(np.float64) for a in np.mgrid[-20:21, -20:21])
    pixels = np.exp(-0.5 * np.minimum(np.abs(xx), np.abs(yy)) ** 2)
    start = ReliefStart(0.0, 0.0, 0.0, 0.5 * math.pi, 0.8, (15.0, 15.0, 15.0, 15.0))
    use = np.ones(xx.size, bool)
    geometry = [BarGeometry(width=1.6, draft=0.4, offset=0.3), BarGeometry(width=1.6, draft=0.4, offset=-0.2)]
    for g in (geometry, None):
        fit_relief(pixels, use, xx, yy, start, MarkerDims(), g, backend="numba", max_nfev=2)


def dispatchers():
    """The compiled functions (numba dispatchers), for compile statistics."""
    return (evaluate, normal_equations, levenberg_marquardt, band_mask, select_band, arm_figures, bar_values,
            centre_covariance_block, binned_mean, axis_directions, coarse_start, radon_sums, relief.relief_columns,
            relief.bar_grid_costs)
