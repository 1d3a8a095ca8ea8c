"""Compiled least squares of the "model" refiner (numba): the normal equations and the
Levenberg-Marquardt loop of :mod:`detector.refine.solve`, on the cross model of
:mod:`detector.refine._numba.fit` (one call runs the whole loop: model, Jacobian and
normal equations in one pass over the band pixels per evaluation; the gram only for the
steps taken). The arithmetic is the numpy path's, step by step, as in
:mod:`detector.refine._numba.fit` (``tests/detector/refine/test_backend.py``).

``cache=True`` as :mod:`detector.refine._numba.fit`.

Convention: pixels
    As :mod:`detector.refine.cross`: crop-local pixel-centre coordinates ``(X, Y)``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from detector.refine._numba.fit import (_JIT, _MAX_ASYMMETRY, CX, CY, E1, E2, L1M, L1P, L2M, L2P, S, W, W2,
                                        _fill, _solve)
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)


# fastmath "reassoc" (and "contract": fused multiply-adds): the sums may be reordered,
# i.e. vectorised, as BLAS reorders those of the numpy path's ``jac.T @ jac``
@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"reassoc", "contract"})
def _gram(jt, residual, n, hessian, gradient):
    """``hessian = jt[:, :n] jt[:, :n]^T`` (upper triangle) and ``gradient = jt[:, :n]
    residual[:n]``, for ``p = hessian.shape[0]`` parameters."""
    p = hessian.shape[0]
    for a in range(p):
        acc = 0.0
        for i in range(n):
            acc += jt[a, i] * residual[i]
        gradient[a] = acc
        for b in range(a, p):
            acc = 0.0
            for i in range(n):
                acc += jt[a, i] * jt[b, i]
            hessian[a, b] = acc


@numba.njit(**_JIT)
def to_full(q):
    """``solve.Problem.to_full``: the widths and the blur from their logarithms (clipped)."""
    vec = q.copy()
    vec[W] = math.exp(min(max(q[W], -30.0), 30.0))
    vec[S] = math.exp(min(max(q[S], -30.0), 30.0))
    if q.shape[0] > 14:
        vec[W2] = math.exp(min(max(q[W2], -30.0), 30.0))
    return vec


@numba.njit(**_JIT)
def plausible(vec, size):
    """``solve.Problem.plausible``."""
    longest = max(max(abs(vec[L1P]), abs(vec[L1M])), max(abs(vec[L2P]), abs(vec[L2M])))
    ok = (abs(vec[CX]) <= size and abs(vec[CY]) <= size and 0.05 <= vec[W] <= 2 * size
          and 0.2 <= vec[S] <= 0.5 * size and longest <= 4 * size)
    if ok and vec.shape[0] > 14:
        ok = 0.05 <= vec[W2] <= 2 * size
    if ok and vec.shape[0] >= 18:
        ok = max(abs(vec[E1]), abs(vec[E2])) <= _MAX_ASYMMETRY
    return ok


@numba.njit(**_JIT)
def normal_equations(q, xx, yy, data, sqrt_w, weighted, profile, prior_centre, prior_weights, want_jac, residual,
                     hessian, gradient, jt):
    """``solve.Problem.normal_equations``: fills ``residual`` (N,; times ``sqrt_w``, the
    IRLS weights' square roots, when ``weighted``), and with ``want_jac`` the transposed
    Jacobian ``jt`` (p, >= N, the widths and the blur in log units), ``hessian`` (p, p)
    = J^T J and ``gradient`` (p,) = J^T r, the arm-length prior's terms included (one
    weight per arm); returns the cost (squared residuals plus the prior's)."""
    cost = _residual_and_jacobian(q, xx, yy, data, sqrt_w, weighted, profile, prior_centre, prior_weights, want_jac,
                                  residual, jt)
    if want_jac:
        _normal_from_jacobian(q, xx.shape[0], prior_centre, prior_weights, residual, jt, hessian, gradient)
    return cost


@numba.njit(**_JIT)
def _residual_and_jacobian(q, xx, yy, data, sqrt_w, weighted, profile, prior_centre, prior_weights, want_jac,
                           residual, jt):
    """:func:`normal_equations`' first half: the residual, the cost and (``want_jac``) the
    scaled, weighted transposed Jacobian ``jt``; not its O(p^2 N) products."""
    vec = to_full(q)
    n, p = xx.shape[0], q.shape[0]
    _fill(vec, xx, yy, profile, want_jac, residual, jt)
    cost = 0.0
    for i in range(n):
        r = residual[i] - data[i]
        if weighted:
            r *= sqrt_w[i]
        residual[i] = r
        cost += r * r
    if want_jac:
        # row by row (contiguous, vectorised): each entry sees the same multiplications in
        # the same order as pixel by pixel (the log-unit scale, then the weight)
        for i in range(n):
            jt[W, i] *= vec[W]
        for i in range(n):
            jt[S, i] *= vec[S]
        if p > 14:
            for i in range(n):
                jt[W2, i] *= vec[W2]
        if weighted:
            for k in range(p):
                for i in range(n):
                    jt[k, i] *= sqrt_w[i]
    for j in range(4):
        prior = prior_weights[j] * (vec[L1P + j] - prior_centre[j])
        cost += prior * prior
    return cost


@numba.njit(**_JIT)
def _normal_from_jacobian(q, n, prior_centre, prior_weights, residual, jt, hessian, gradient):
    """:func:`normal_equations`' second half: ``hessian`` = J^T J and ``gradient`` = J^T r
    from :func:`_residual_and_jacobian`'s ``jt`` and ``residual`` at ``q``, the prior's
    terms added."""
    vec = to_full(q)
    p = q.shape[0]
    _gram(jt, residual, n, hessian, gradient)
    for j in range(4):
        prior = prior_weights[j] * (vec[L1P + j] - prior_centre[j])
        hessian[L1P + j, L1P + j] += prior_weights[j] * prior_weights[j]
        gradient[L1P + j] += prior_weights[j] * prior
    for a in range(p):
        for b in range(a):
            hessian[a, b] = hessian[b, a]


@numba.njit(**_JIT)
def levenberg_marquardt(q, xx, yy, data, sqrt_w, weighted, profile, prior_centre, prior_weights, half_size,
                        max_iterations, centre_tolerance, cost_tolerance):
    """``solve.levenberg_marquardt``, step by step. Returns ``(q, data residual, J^T J,
    iterations)`` (the residual weighted when ``weighted``)."""
    n, p = xx.shape[0], q.shape[0]
    residual, hessian, gradient = np.empty(n), np.empty((p, p)), np.empty(p)
    residual_new, hessian_new, gradient_new = np.empty(n), np.empty((p, p)), np.empty(p)
    jt = np.empty((p, n))
    cost = normal_equations(q, xx, yy, data, sqrt_w, weighted, profile, prior_centre, prior_weights, True, residual,
                            hessian, gradient, jt)
    if not plausible(to_full(q), half_size):
        return q, residual, hessian, 0
    damping = 1e-4
    iterations = 0
    step = np.zeros(p)
    system = np.empty((p, p))
    for iteration in range(1, max_iterations + 1):
        iterations = iteration
        largest = hessian[0, 0]
        for a in range(1, p):
            largest = max(largest, hessian[a, a])
        while True:
            cost_new, last = np.inf, False
            for a in range(p):
                for b in range(p):
                    system[a, b] = hessian[a, b]
                system[a, a] += damping * max(hessian[a, a], 1e-12 * largest)
            step, ok = _solve(system, -gradient)
            if ok:
                predicted = -(2.0 * (gradient @ step) + step @ (hessian @ step))
                last = (damping < 1e-2 and max(abs(step[0]), abs(step[1])) < centre_tolerance
                        and predicted <= cost_tolerance * cost)
                trial = q + step
                if plausible(to_full(trial), half_size):
                    # the gram (O(p^2 N)) only once the step is taken: a rejected step needs its cost alone
                    cost_new = _residual_and_jacobian(trial, xx, yy, data, sqrt_w, weighted, profile, prior_centre,
                                                      prior_weights, not last, residual_new, jt)
            if np.isfinite(cost_new) and cost_new <= cost:
                if not last:
                    _normal_from_jacobian(trial, n, prior_centre, prior_weights, residual_new, jt, hessian_new,
                                          gradient_new)
                break
            damping *= 10.0
            if damping > 1e6:
                return q, residual, hessian, iterations
        decrease = cost - cost_new
        q = q + step
        residual, residual_new = residual_new, residual
        cost = cost_new
        if last:
            break
        hessian, hessian_new = hessian_new, hessian
        gradient, gradient_new = gradient_new, gradient
        damping = max(damping / 10.0, 1e-9)
        if decrease <= 1e-6 * cost:
            break
    return q, residual, hessian, iterations
