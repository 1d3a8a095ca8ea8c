"""The two implementations of the "model" refiner's hot steps, behind one interface.

:class:`NumpyBackend` is the reference (the code of :mod:`detector.refine.cross`,
:mod:`detector.refine.start` and :mod:`detector.refine.solve`); :class:`NumbaBackend`
runs the same steps as compiled loops (:mod:`detector.refine._numba`: the whole
Levenberg-Marquardt loop in one call, the coarse start after the image gradients, the
band selection, the arm figures, the texture-tolerant fit's Radon sums), ~4x faster per
marker. The two give the same fits to rounding (1e-9 is tested). ``ModelParams.backend``
picks one: :func:`get_backend`.

Convention: pixels
    As :mod:`detector.refine.cross`: crop-local pixel-centre coordinates ``(X, Y)``.
"""

from __future__ import annotations

import warnings

import numpy as np

from detector.refine import cross, start
from detector.refine.cross import PROFILES, S
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

BACKENDS = ("auto", "numba", "numpy")
_EMPTY = np.zeros(0)  # the kernels' "no weights"
_NUMBA = []  # [module or None, the import error] once tried


def kernels(backend: str = "auto"):
    """The compiled kernels (:mod:`detector.refine._numba`) for ``backend``, or None for the
    numpy path. Imported on first use (importing numba ~1 s; each kernel is compiled on
    its first call, ~20 s in all once per machine, or loaded from numba's cache, ~0.3 s).

    Raises ImportError when ``backend == "numba"`` and numba cannot be imported.
    """
    if backend == "numpy":
        return None
    if not _NUMBA:
        try:
            from detector.refine import _numba
            _NUMBA[:] = [_numba, None]
        except Exception as exc:  # numba missing, broken or without a cache directory: numpy
            if not isinstance(exc, ImportError):
                warnings.warn(f"detector.refine: numba kernels unavailable ({exc!r}); using numpy", RuntimeWarning,
                              stacklevel=2)
            _NUMBA[:] = [None, exc]
    if _NUMBA[0] is None and backend == "numba":
        raise ImportError(f"ModelParams(backend='numba') needs numba: {_NUMBA[1]}")
    return _NUMBA[0]


class NumpyBackend:
    """The reference implementation (numpy)."""

    name = "numpy"

    def evaluate(self, vec, xx, yy, profile: str) -> np.ndarray:
        """Model values (N,) of a 14-, 16- or 18-vector (:func:`detector.refine.cross.evaluate`)."""
        return cross.evaluate(vec, xx, yy, profile)[0]

    def select_band(self, vec, xx, yy, data, margin_sigmas: float, margin_px: float):
        """``(xx, yy, data)`` of the finite pixels in :func:`detector.refine.cross.band_mask`."""
        mask = cross.band_mask(vec, xx, yy, margin_sigmas, margin_px) & np.isfinite(data)
        return xx[mask], yy[mask], data[mask]

    def band_mask(self, vec, xx, yy, margin_sigmas: float, margin_px: float) -> np.ndarray:
        """:func:`detector.refine.cross.band_mask` (bool (N,))."""
        return cross.band_mask(vec, xx, yy, margin_sigmas, margin_px)

    def normal_equations(self, problem, q):
        """``(cost, J^T J, J^T r, data residual)`` of a :class:`detector.refine.solve.Problem`
        at ``q`` (:meth:`~detector.refine.solve.Problem.normal_equations`)."""
        return problem.normal_equations(q)

    def coarse_start(self, pixels, xx, yy, finite, binned, min_separation_deg: float, phis=None):
        """:func:`detector.refine.start.coarse_start`."""
        return start.coarse_start(pixels, xx, yy, finite, binned, min_separation_deg, phis)

    def radon_directions(self, values, bx, by, min_separation_deg: float):
        """:func:`detector.refine.start.radon_directions` (the texture-tolerant fit's axes)."""
        return start.radon_directions(values, bx, by, min_separation_deg)

    def levenberg_marquardt(self, problem, q, max_iterations: int, tolerance: tuple[float, float]):
        """:func:`detector.refine.solve.levenberg_marquardt`."""
        from detector.refine.solve import levenberg_marquardt
        return levenberg_marquardt(problem, q, max_iterations, tolerance)

    def arm_figures(self, vec, profile: str, xx, yy, data, noise: float, half_extent, weights=None):
        """:func:`detector.refine.accept.arm_figures` (``weights`` None: unweighted)."""
        from detector.refine.accept import arm_figures
        return arm_figures(vec, profile, xx, yy, data, weights, noise, half_extent)

    def bar_values(self, vec, xx, yy, profile: str):
        """Each bar's value ``B_k`` (two (N,) arrays, :func:`detector.refine.cross.bar_values`)."""
        return cross.bar_values(vec, xx, yy, profile)

    def centre_covariance(self, hessian: np.ndarray) -> np.ndarray:
        """The (x, y) block of ``inv(hessian)``; NaN where it is singular."""
        try:
            return np.linalg.inv(hessian)[:2, :2]
        except np.linalg.LinAlgError:
            return np.full((2, 2), np.nan)


class NumbaBackend(NumpyBackend):
    """The compiled implementation (:mod:`detector.refine._numba`)."""

    name = "numba"

    def __init__(self, kern):
        self.kern = kern

    def evaluate(self, vec, xx, yy, profile: str) -> np.ndarray:
        return self.kern.evaluate(vec, xx, yy, PROFILES.index(profile), False)[0]

    def select_band(self, vec, xx, yy, data, margin_sigmas: float, margin_px: float):
        return self.kern.select_band(vec, xx, yy, data, margin_sigmas * vec[S] + margin_px)

    def band_mask(self, vec, xx, yy, margin_sigmas: float, margin_px: float) -> np.ndarray:
        return self.kern.band_mask(vec, xx, yy, margin_sigmas * vec[S] + margin_px)

    @staticmethod
    def _problem_args(problem) -> tuple:
        """A :class:`detector.refine.solve.Problem` as the kernels take it: ``(xx, yy, data,
        sqrt weights (empty when unweighted: the kernels then read none), weighted, profile
        code, prior centre, prior weights (4,))``."""
        weighted = problem.sqrt_weights is not None
        prior = problem.prior_weight
        # speed (~1.5 % of a rendered crop's fit went to building these two small arrays):
        # a scalar weight filled in, a (4,) float64 array passed as it is
        if np.ndim(prior) == 0:
            prior = np.full(4, float(prior))
        elif not (isinstance(prior, np.ndarray) and prior.dtype == np.float64 and prior.flags.c_contiguous):
            prior = np.broadcast_to(np.asarray(prior, dtype=np.float64), (4,)).copy()
        return (problem.xx, problem.yy, problem.data, problem.sqrt_weights if weighted else _EMPTY, weighted,
                PROFILES.index(problem.profile), problem.prior_centre, prior)

    def normal_equations(self, problem, q):
        n, p = problem.data.size, q.shape[0]
        residual, hessian, gradient, jt = np.empty(n), np.empty((p, p)), np.empty(p), np.empty((p, n))
        cost = self.kern.normal_equations(np.asarray(q, dtype=np.float64), *self._problem_args(problem), True,
                                          residual, hessian, gradient, jt)
        return float(cost), hessian, gradient, residual

    def coarse_start(self, pixels, xx, yy, finite, binned, min_separation_deg: float, phis=None):
        residual = start.centred(pixels, finite)
        if phis is None:
            gx, gy = start.gradients(residual)
            gx, gy = gx.ravel(), gy.ravel()
            phis = self.kern.axis_directions(np.arctan2(gy, gx), gx, gy, start.smoothing_kernel(2.0),
                                             float(min_separation_deg))
        else:
            phis = np.asarray(phis, dtype=np.float64)
        values, bx, by = binned
        status, vec, double_edge = self.kern.coarse_start(residual.ravel(), phis, xx, yy, values, bx, by,
                                                          start.smoothing_kernel(2.0), start.smoothing_kernel(0.7),
                                                          start.BIN_VARIANCE)
        if status:
            return start.COARSE_REASONS[status]
        return vec, "double_edge" if double_edge else "bar"

    _RADON_SIN, _RADON_COS = np.sin(start.RADON_ANGLES), np.cos(start.RADON_ANGLES)

    def radon_directions(self, values, bx, by, min_separation_deg: float):
        reach = start.radon_reach(bx, by)
        return start.radon_directions(values, bx, by, min_separation_deg, lambda v, x, y: self.kern.radon_sums(
            v, x, y, self._RADON_SIN, self._RADON_COS, reach))

    def levenberg_marquardt(self, problem, q, max_iterations: int, tolerance: tuple[float, float]):
        q, residual, hessian, iterations = self.kern.levenberg_marquardt(
            q, *self._problem_args(problem), float(problem.half_size), int(max_iterations), float(tolerance[0]),
            float(tolerance[1]))
        return q, residual, hessian, int(iterations)

    def arm_figures(self, vec, profile: str, xx, yy, data, noise: float, half_extent, weights=None):
        extent = cross.overlap_extent(vec[cross.PHI1], vec[cross.PHI2], max(cross.widths(vec)))
        rows = self.kern.arm_figures(vec, xx, yy, data, _EMPTY if weights is None else weights,
                                     PROFILES.index(profile), extent, float(half_extent[0]), float(half_extent[1]),
                                     float(noise))
        return [tuple(row) for row in rows.tolist()]

    def bar_values(self, vec, xx, yy, profile: str):
        values = self.kern.bar_values(vec, xx, yy, PROFILES.index(profile))
        return values[0], values[1]

    def centre_covariance(self, hessian: np.ndarray) -> np.ndarray:
        return self.kern.centre_covariance_block(hessian)


def get_backend(name: str = "auto") -> NumpyBackend:
    """The backend ``name`` ("auto": numba when it can be imported, else numpy)."""
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
    kern = kernels(name)
    return NumpyBackend() if kern is None else NumbaBackend(kern)


__all__ = ["BACKENDS", "NumbaBackend", "NumpyBackend", "get_backend", "kernels"]
