"""The least-squares fit of the "model" refiner: the residuals of the cross model
(:mod:`detector.refine.cross`) with a weak prior on the arm lengths, Levenberg-Marquardt
on the normal equations, and the two-stage (binned, then full-resolution) fit.

Convention: pixels
    As :mod:`detector.refine.cross`: crop-local pixel-centre coordinates ``(X, Y)``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from detector.refine.cross import ARMS, CX, CY, E1, E2, MAX_ASYMMETRY, S, W, W2, C, evaluate
from detector.refine.start import BIN_VARIANCE
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

PRIOR_WEIGHT = 0.05  # arm-length prior: residual per px of length, in units of |C|


class Problem:
    """Residuals and Jacobian of the fit, in fitted coordinates (width and blur as
    logarithms, so they stay positive without bounds), plus one weak prior row per arm
    length pulling it to its coarse value: an arm that runs off the crop is not seen by
    the data, and the prior keeps it (and the covariance) defined; a visible tip carries
    ~100x more information than the prior."""

    def __init__(self, xx, yy, data, profile, start_vec, prior_weight, half_size, weights=None):
        self.xx, self.yy, self.data, self.profile = xx, yy, data, profile
        self.prior_centre = start_vec[list(ARMS)].copy()
        self.prior_weight = prior_weight
        self.half_size = half_size
        # square roots of the pixels' weights (the robust fit's IRLS weights), or None
        self.sqrt_weights = weights

    def plausible(self, vec) -> bool:
        """Whether a trial point lies in the region worth searching: centre in the crop,
        width(s) and blur between 0.05 px and the crop's size, arms no longer than 4x it
        (and wall asymmetries within +-0.6: both walls seen, or the axis would be
        undefined between them). Steps out of it are refused, which keeps
        noise crops from diverging for long."""
        size = self.half_size
        return (abs(vec[CX]) <= size and abs(vec[CY]) <= size and 0.05 <= vec[W] <= 2 * size
                and 0.2 <= vec[S] <= 0.5 * size and max(abs(vec[i]) for i in ARMS) <= 4 * size
                and (vec.shape[0] == 14 or 0.05 <= vec[W2] <= 2 * size)
                and (vec.shape[0] < 18 or max(abs(vec[E1]), abs(vec[E2])) <= MAX_ASYMMETRY))

    @staticmethod
    def to_internal(vec):
        q = vec.copy()
        q[W], q[S] = math.log(vec[W]), math.log(vec[S])
        if vec.shape[0] > 14:
            q[W2] = math.log(vec[W2])
        return q

    @staticmethod
    def to_full(q):
        vec = q.copy()
        # clipped: a wild trial step must not overflow (plausible() refuses it anyway)
        vec[W], vec[S] = math.exp(min(max(q[W], -30.0), 30.0)), math.exp(min(max(q[S], -30.0), 30.0))
        if q.shape[0] > 14:
            vec[W2] = math.exp(min(max(q[W2], -30.0), 30.0))
        return vec

    def _data_terms(self, q, jacobian: bool):
        """``(vec, data residual, its Jacobian or None, prior residual)`` at ``q``: residuals
        weighted by the IRLS weights (the weighted residual is what is minimised), the
        Jacobian in fitted coordinates (width and blur as logarithms)."""
        vec = self.to_full(q)
        model, jac = evaluate(vec, self.xx, self.yy, self.profile, jacobian=jacobian)
        residual = model - self.data
        if self.sqrt_weights is not None:
            residual = residual * self.sqrt_weights
        prior = self.prior_weight * (vec[list(ARMS)] - self.prior_centre)
        if jacobian:
            jac[:, W] *= vec[W]
            jac[:, S] *= vec[S]
            if vec.shape[0] > 14:
                jac[:, W2] *= vec[W2]
            if self.sqrt_weights is not None:
                jac = jac * self.sqrt_weights[:, None]
        return vec, residual, jac, prior

    def residual_jac(self, q, jacobian: bool = True):
        """Stacked residuals (data, then the arm-length prior) and their Jacobian."""
        vec, data_residual, jac, prior = self._data_terms(q, jacobian)
        residual = np.concatenate([data_residual, prior])
        if not jacobian:
            return residual, None
        prior_jac = np.zeros((4, vec.shape[0]))
        prior_jac[range(4), list(ARMS)] = self.prior_weight
        return residual, np.vstack([jac, prior_jac])

    def normal_equations(self, q, jacobian: bool = True):
        """``(cost, J^T J, J^T r, data residual)`` of the stacked problem without stacking
        (speed: the prior rows are diagonal, their terms are added in place)."""
        _, residual, jac, prior = self._data_terms(q, jacobian)
        cost = float(residual @ residual + prior @ prior)
        if not jacobian:
            return cost, None, None, residual
        hessian, gradient = jac.T @ jac, jac.T @ residual
        hessian[list(ARMS), list(ARMS)] += self.prior_weight**2
        gradient[list(ARMS)] += self.prior_weight * prior
        return cost, hessian, gradient, residual


def levenberg_marquardt(problem: Problem, q: np.ndarray, max_iterations: int, tolerance: tuple[float, float]):
    """Minimise the sum of squared residuals (Marquardt's scaled damping).

    Written here rather than calling scipy.optimize.least_squares for speed: that one
    factorises the whole (N, p) Jacobian every iteration (measured ~0.3 ms for 1500 x 14
    here); the normal equations need one (p, p) product and solve (~0.03 ms).
    ``ModelParams(solver="scipy")`` runs least_squares instead, to cross-check this.

    Converged: a near-Gauss-Newton step that moves the centre by < ``tolerance[0]`` px
    and is predicted to lower the cost by < ``tolerance[1]`` of it (convergence is
    quadratic there: a further step would be far smaller). That last step is taken
    without a new Jacobian; the ``J^T J`` returned is from the point before it.

    Returns ``(q, data residual, J^T J, iterations)``.
    """
    cost, hessian, gradient, residual = problem.normal_equations(q)
    if not problem.plausible(problem.to_full(q)):
        return q, residual, hessian, 0
    damping = 1e-4  # the coarse start is close: begin near Gauss-Newton
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        scale = np.maximum(np.diag(hessian), 1e-12 * np.diag(hessian).max())
        while True:
            cost_new, last = np.inf, False
            try:
                step = np.linalg.solve(hessian + np.diag(damping * scale), -gradient)
                predicted = -(2.0 * gradient @ step + step @ hessian @ step)
                last = damping < 1e-2 and np.abs(step[:2]).max() < tolerance[0] and predicted <= tolerance[1] * cost
                if problem.plausible(problem.to_full(q + step)):
                    cost_new, hessian_new, gradient_new, residual_new = problem.normal_equations(q + step, not last)
            except np.linalg.LinAlgError:
                pass
            if np.isfinite(cost_new) and cost_new <= cost:
                break
            damping *= 10.0
            if damping > 1e6:
                return q, residual, hessian, iterations
        decrease = cost - cost_new
        q, residual, cost = q + step, residual_new, cost_new
        if last:
            break
        hessian, gradient = hessian_new, gradient_new
        damping = max(damping / 10.0, 1e-9)
        if decrease <= 1e-6 * cost:
            break
    return q, residual, hessian, iterations


def solve(problem: Problem, q0: np.ndarray, solver: str, backend, tolerance: tuple[float, float],
          max_iterations: int):
    """Minimise ``problem`` from ``q0``: ``(q, residual, J^T J, iterations)``; ``solver``
    "lm" (:func:`levenberg_marquardt`, by the ``backend``) or "scipy" (least_squares "trf",
    for cross-checks)."""
    if solver == "lm":
        return backend.levenberg_marquardt(problem, q0, max_iterations, tolerance)
    res = least_squares(lambda q: problem.residual_jac(q)[0], q0, jac=lambda q: problem.residual_jac(q)[1],
                        method="trf", x_scale="jac", max_nfev=max_iterations * 4)
    _, hessian, _, residual = problem.normal_equations(res.x)
    return res.x, residual, hessian, res.nfev


def fit_binned_then_full(vec0, profile, pixels, xx, yy, binned, solver: str, max_iterations: int,
                         centre_tolerance: float, early_reason, backend):
    """Fit one profile: most iterations on the 2x2-binned crop (4x fewer pixels, with
    the bin's area added to the blur), then full resolution to convergence.

    ``early_reason(vec, residual_variance)`` judges the binned fit cheaply; a non-empty
    reason skips the full-resolution fit. Returns ``(problem, vec, data residual, J^T J,
    iterations, reason)``.
    """
    prior_weight = PRIOR_WEIGHT * abs(vec0[C])
    half_size = 0.5 * max(pixels.shape)
    vec = vec0.copy()
    values, bx, by = binned
    selected = backend.select_band(vec, bx, by, values, 4.0, 2.5)
    if selected[0].size > 30:
        vec[S] = math.sqrt(vec[S] ** 2 + BIN_VARIANCE)
        problem = Problem(*selected, profile, vec0, prior_weight, half_size)
        q, r, *_ = solve(problem, problem.to_internal(vec), solver, backend, (0.05, 1e-2), max_iterations)
        residual_variance = float(r @ r) / max(r.size - 14, 1)
        vec = problem.to_full(q)
        vec[S] = math.sqrt(max(vec[S] ** 2 - BIN_VARIANCE, 0.1))
        reason = early_reason(vec, residual_variance)
        if reason:
            return None, vec, None, None, 0, reason
    selected = backend.select_band(vec, xx, yy, pixels.ravel(), 3.5, 1.5)
    problem = Problem(*selected, profile, vec0, prior_weight, half_size)
    q, residual, hessian, iterations = solve(problem, problem.to_internal(vec), solver, backend,
                                             (centre_tolerance, 1e-2), max_iterations)
    return problem, problem.to_full(q), residual, hessian, iterations, ""
