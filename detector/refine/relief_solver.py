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
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

#: status codes, as scipy.optimize.least_squares': budget, gtol, ftol, xtol, stopped by the callback
BUDGET, GTOL, FTOL, XTOL, STOPPED = 0, 1, 2, 3, -2
_LAMBDA0 = 1e-3  # the first step is Gauss-Newton's, barely damped (the start is the 2-D fit's, close)
_LAMBDA_MAX = 1e16  # damping beyond this: no step lowers the cost any more
#: an accepted step shorter than this fraction of the Gauss-Newton step was set by the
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
                        ftol: float = 1e-10, gtol: float = 1e-8, callback=None) -> LMResult:
    """Minimise ``|residual(x)|^2 / 2`` within ``lower <= x <= upper``.

    Parameters
    ----------
    residual : callable (P,) -> (n,); jacobian : callable (P,) -> (n, P), called only at
        accepted points (after ``residual`` at the same point).
    x0 : (P,) start, clipped into the box; lower, upper : (P,) bounds (+-inf: none).
    max_nfev : budget of residual evaluations; xtol, ftol, gtol : scipy's tolerances.
    callback : None, or called after every accepted step with an object with ``x``,
        ``fun`` (the residual there) and ``damped`` (whether the step was shorter than
        :data:`DAMPED` of the Gauss-Newton step: a step the damping shortened says nothing of
        how far the minimum is); raising StopIteration ends the fit (status -2).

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
    while nfev < max_nfev:
        grad = jac.T @ r
        gram = jac.T @ jac
        diag = np.diag(gram).copy()
        scale = np.where(diag > 0, diag, 1.0)
        if float(np.max(np.abs(grad) / np.sqrt(scale), initial=0.0)) < gtol * max(np.sqrt(2.0 * cost), 1e-300):
            status = GTOL
            break
        # active set: on a bound with the gradient pushing outwards, held for this step
        held = ((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0))
        free = ~held
        step = np.zeros_like(x)
        try:
            step[free] = -np.linalg.solve(gram[np.ix_(free, free)] + lam * np.diag(scale[free]), grad[free])
            # the undamped (Gauss-Newton) step's length: a step much shorter was set by the damping
            full = float(np.linalg.norm(np.linalg.lstsq(gram[np.ix_(free, free)], grad[free], rcond=1e-12)[0]))
        except np.linalg.LinAlgError:
            lam *= nu
            nu *= 2.0
            if lam > _LAMBDA_MAX:
                break
            continue
        x_new = np.clip(x + step, lower, upper)
        step = x_new - x
        predicted = -(float(grad @ step) + 0.5 * float(step @ gram @ step))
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
        x, r, cost = x_new, r_new, cost_new
        jac = jacobian(x)
        njev += 1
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
