"""Levenberg-Marquardt with simple bounds, for the relief fit (opt-in: ``ModelParams(relief_solver="lm")``).

Written here rather than calling ``scipy.optimize.least_squares`` for speed: on the relief
fit's problems (n ~ 2000 band pixels, 9 parameters, ~14 iterations) scipy's "trf" spends
~0.3 ms per iteration on its own bookkeeping (an SVD of the Jacobian, the Coleman-Li
scaling of the bounded variables, its trust-region solve), against ~1 ms for the model's
residual and exact Jacobian (measured 2026-12-24 with ``benchmarks/bench_refine.py
--relief``). The relief fit's bounds (the blur and the arm lengths from below) are rarely
active, so an active-set projected step is enough: a parameter on its bound whose gradient
points out of the box is held there for the step, the others take the damped Gauss-Newton
step, clipped to the box. It is not the default: on the textured demo's crops, whose cost
has several minima, it ends in other minima than scipy's (lower about as often as higher),
so the figures measured with scipy's stand (docs/refiner.md); the tests check that the two
find the same minimum where there is one.

The step solves ``(J^T J + lam D) dx = -J^T r`` with Marquardt's scaling ``D =
diag(J^T J)`` (a column of zeros scaled by 1: a parameter the pixels do not see takes no
step; as scipy's ``x_scale="jac"``) and Nielsen's update of ``lam`` (H. B. Nielsen,
"Damping parameter in Marquardt's method", IMM-REP-1999-05): after an accepted step with
gain ratio ``rho``, ``lam *= max(1/3, 1 - (2 rho - 1)^3)``; after a rejected one ``lam *=
nu``, ``nu *= 2``. Stopping: ``ftol``, ``xtol`` and ``gtol`` as scipy defines them, the
evaluation budget ``max_nfev``, or the callback raising StopIteration (status -2).

With ``secant`` (the default) the step's Hessian is ``J^T J + S``, ``S`` a structured secant
estimate of the residuals' own curvature ``sum_i r_i H_i``, as in NL2SOL (Dennis, Gay &
Welsch, "An adaptive nonlinear least-squares algorithm", ACM TOMS 7, 1981): after each
accepted step ``s``, with ``y`` the gradient's change and ``y# = (J_new - J_old)^T r_new``,
``S`` is sized by ``min(1, |s.y#| / |s.S.s|)`` and given their symmetric rank-two update;
it is used where ``J^T J + S`` is positive definite (else the Gauss-Newton matrix). Why:
Gauss-Newton converges only linearly where the residuals stay large at the minimum, which
the relief fit's do on rendered crops (model mismatch: ~20 iterations a fit); the secant
term makes the convergence superlinear (tested on Dennis & Schnabel's large-residual
example). Measured on ``benchmarks/bench_fast_detect.py``'s frame (docs/refiner.md): the
DoLP relief fits 29 / 13 / 30 evaluations against 50 / 22 / 43 without it, same minima.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

#: status codes, as scipy.optimize.least_squares': budget, gtol, ftol, xtol, stopped by the callback
BUDGET, GTOL, FTOL, XTOL, STOPPED = 0, 1, 2, 3, -2
_LAMBDA0 = 1e-3  # the first step is Gauss-Newton's, barely damped (the start is the 2-D fit's, close)
_LAMBDA_MAX = 1e16  # damping beyond this: no step lowers the cost any more
#: an accepted step shorter than this fraction of the undamped step was set by the
#: damping (after rejected steps), not by the distance left: the callback is told so
DAMPED = 0.9


@dataclass
class LMResult:
    """What :func:`levenberg_marquardt` found: the fields of scipy's ``OptimizeResult``
    that the relief fit reads (``cost`` is half the sum of squared residuals, as scipy's)."""

    x: np.ndarray
    cost: float
    fun: np.ndarray
    jac: np.ndarray
    nfev: int
    njev: int
    status: int

    @property
    def success(self) -> bool:
        return self.status > 0


def levenberg_marquardt(residual, jacobian, x0, lower, upper, max_nfev: int = 60, xtol: float = 1e-8,
                        ftol: float = 1e-10, gtol: float = 1e-8, callback=None, secant: bool = True) -> LMResult:
    """Minimise ``|residual(x)|^2 / 2`` within ``lower <= x <= upper``.

    Parameters
    ----------
    residual : callable (P,) -> (n,); jacobian : callable (P,) -> (n, P), called only at
        accepted points (after ``residual`` at the same point).
    x0 : (P,) start, clipped into the box; lower, upper : (P,) bounds (+-inf: none).
    max_nfev : budget of residual evaluations; xtol, ftol, gtol : scipy's tolerances.
    callback : None, or called after every accepted step with an object with ``x``,
        ``fun`` (the residual there) and ``damped`` (whether the step was shorter than
        :data:`DAMPED` of the undamped step: a step the damping shortened says nothing of
        how far the minimum is); raising StopIteration ends the fit (status -2).
    secant : add the structured secant term ``S`` to the Gauss-Newton Hessian (the module's
        docstring); False: plain Levenberg-Marquardt.

    Returns
    -------
    :class:`LMResult`; ``jac`` is the Jacobian at ``x``.
    """
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    x = np.clip(np.asarray(x0, dtype=np.float64), lower, upper)
    r = residual(x)
    jac = jacobian(x)
    nfev, njev = 1, 1
    cost = 0.5 * float(r @ r)
    lam, nu, status = _LAMBDA0, 2.0, BUDGET
    curvature = np.zeros((x.size, x.size))  # S: the residuals' curvature, by secant updates
    while nfev < max_nfev:
        grad = jac.T @ r
        gram = jac.T @ jac
        diag = np.diag(gram).copy()
        scale = np.where(diag > 0, diag, 1.0)
        if float(np.max(np.abs(grad) / np.sqrt(scale), initial=0.0)) < gtol * max(np.sqrt(2.0 * cost), 1e-300):
            status = GTOL
            break
        hessian = gram
        if secant and np.any(curvature):
            augmented = gram + curvature
            try:
                np.linalg.cholesky(augmented)
                hessian = augmented
            except np.linalg.LinAlgError:  # not positive definite: the Gauss-Newton step
                pass
        # active set: on a bound with the gradient pushing outwards, held for this step
        held = ((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0))
        free = ~held
        step = np.zeros_like(x)
        try:
            step[free] = -np.linalg.solve(hessian[np.ix_(free, free)] + lam * np.diag(scale[free]), grad[free])
            # the undamped step's length: a step much shorter was set by the damping
            full = float(np.linalg.norm(np.linalg.lstsq(hessian[np.ix_(free, free)], grad[free], rcond=1e-12)[0]))
        except np.linalg.LinAlgError:
            lam *= nu
            nu *= 2.0
            if lam > _LAMBDA_MAX:
                break
            continue
        x_new = np.clip(x + step, lower, upper)
        step = x_new - x
        predicted = -(float(grad @ step) + 0.5 * float(step @ hessian @ step))
        r_new = residual(x_new)
        nfev += 1
        cost_new = 0.5 * float(r_new @ r_new)
        rho = (cost - cost_new) / predicted if predicted > 0 else -1.0
        if not (rho > 1e-4 and np.isfinite(cost_new)):
            lam *= nu
            nu *= 2.0
            if lam > _LAMBDA_MAX or not np.any(step):
                break
            continue
        gain = cost - cost_new
        jac_new = jacobian(x_new)
        njev += 1
        if secant:
            curvature = _secant_update(curvature, step, jac_new.T @ r_new - grad, (jac_new - jac).T @ r_new)
        x, r, cost, jac = x_new, r_new, cost_new, jac_new
        lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
        nu = 2.0
        if callback is not None:
            try:
                callback(SimpleNamespace(x=x, fun=r, damped=bool(np.linalg.norm(step) < DAMPED * full)))
            except StopIteration:
                status = STOPPED
                break
        if gain < ftol * cost_new and rho > 0.25:
            status = FTOL
            break
        if float(np.linalg.norm(step)) < xtol * (xtol + float(np.linalg.norm(x))):
            status = XTOL
            break
    return LMResult(x=x, cost=cost, fun=r, jac=jac, nfev=nfev, njev=njev, status=status)


def _secant_update(curvature: np.ndarray, s: np.ndarray, y: np.ndarray, y_sharp: np.ndarray) -> np.ndarray:
    """NL2SOL's update of ``S`` after the step ``s`` (Dennis, Gay & Welsch 1981, with their
    sizing): ``y`` the gradient's change, ``y_sharp = (J_new - J_old)^T r_new``; kept
    as it is where ``y.s <= 0`` (no curvature information along ``s``)."""
    ys = float(y @ s)
    if not ys > 0:
        return curvature
    sSs = float(s @ curvature @ s)
    if sSs != 0.0:
        curvature = curvature * min(1.0, abs(float(s @ y_sharp)) / abs(sSs))
    v = y_sharp - curvature @ s
    return curvature + (np.outer(v, y) + np.outer(y, v)) / ys - float(v @ s) * np.outer(y, y) / ys ** 2
