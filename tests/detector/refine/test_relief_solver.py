"""The relief fit's Levenberg-Marquardt (``detector.refine.relief_solver``).

Known answers: a linear least-squares problem (one Gauss-Newton step is exact), a bounded
one whose unconstrained minimum lies outside the box (the answer: the bound for that
parameter and the constrained least squares for the other), Rosenbrock's function as a
residual (minimum (1, 1)); and, on drawn relief crosses with a view, the same centre as
scipy's ``least_squares`` ("trf") to well within the tolerance both run to.
"""

from __future__ import annotations

import math
from functools import partial
from unittest import mock

import numpy as np
import pytest

from detector.refine import refine_cross
from detector.refine.relief_solver import STOPPED, levenberg_marquardt
from detector.refine.view import LocalView, MarkerDims
from detector.testing.synthetic_relief import random_relief_case


def _linear(a, b):
    return (lambda x: a @ x - b), (lambda x: a)


def test_a_linear_problem_ends_at_its_least_squares_solution(rng):
    a, b = rng.normal(size=(50, 4)), rng.normal(size=50)
    residual, jacobian = _linear(a, b)
    res = levenberg_marquardt(residual, jacobian, np.zeros(4), np.full(4, -np.inf), np.full(4, np.inf),
                              xtol=1e-15, ftol=1e-15, gtol=0.0)
    expected = np.linalg.lstsq(a, b, rcond=None)[0]
    np.testing.assert_allclose(res.x, expected, rtol=1e-9, atol=1e-12)
    assert res.success and res.cost == pytest.approx(0.5 * np.sum((a @ expected - b) ** 2), rel=1e-12)


def test_a_bound_that_cuts_the_minimum_holds_the_parameter_there(rng):
    """Unconstrained minimum x0 < 0 with the bound x0 >= 0.5: the answer is x0 = 0.5 and
    x1 the least squares with x0 held there (the KKT point of a convex problem)."""
    a = rng.normal(size=(40, 2))
    b = a @ np.array([-1.0, 2.0]) + 0.01 * rng.normal(size=40)
    residual, jacobian = _linear(a, b)
    res = levenberg_marquardt(residual, jacobian, np.array([2.0, 0.0]), np.array([0.5, -np.inf]),
                              np.array([np.inf, np.inf]))
    x1 = float(a[:, 1] @ (b - 0.5 * a[:, 0]) / (a[:, 1] @ a[:, 1]))
    assert res.x[0] == 0.5
    assert res.x[1] == pytest.approx(x1, rel=1e-8)
    assert (res.jac.T @ res.fun)[0] > 0  # the gradient pushes out of the box: a true bound


def _rosenbrock():
    """Rosenbrock's function as residuals ``(10 (y - x^2), 1 - x)`` and their Jacobian."""
    def residual(x):
        return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])

    def jacobian(x):
        return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])

    return residual, jacobian


def test_rosenbrock_as_residuals_reaches_its_minimum():
    residual, jacobian = _rosenbrock()
    res = levenberg_marquardt(residual, jacobian, np.array([-1.2, 1.0]), np.full(2, -np.inf), np.full(2, np.inf),
                              max_nfev=200, xtol=1e-12, ftol=1e-15)
    np.testing.assert_allclose(res.x, [1.0, 1.0], atol=1e-6)
    assert res.nfev < 200


def _dennis_schnabel(lam):
    """Dennis & Schnabel's large-residual example (Numerical Methods for Unconstrained
    Optimization, example 10.2.4): ``r(x) = (x + 1, lam x^2 + x - 1)``, minimum x = 0 with
    residuals (1, -1) for |lam| < 1, where Gauss-Newton converges linearly at the rate |lam|
    (the residuals' curvature -2 lam against J^T J = 2)."""
    def residual(x):
        return np.array([x[0] + 1.0, lam * x[0] ** 2 + x[0] - 1.0])

    def jacobian(x):
        return np.array([[1.0], [2.0 * lam * x[0] + 1.0]])

    return residual, jacobian


def test_the_secant_term_makes_a_large_residual_problem_converge_superlinearly():
    """lam = 0.9, from x = 1: plain Levenberg-Marquardt converges linearly (the error shrinks
    by ~0.9 an evaluation near the minimum: 3.7e-3 after 30 when written), so it stays more
    than 1e-3 away; the secant term's fit is superlinear (8.8e-14 after 10 when written),
    within 1e-10. The test fails if either loses its kind of convergence."""
    residual, jacobian = _dennis_schnabel(0.9)
    run = partial(levenberg_marquardt, residual, jacobian, np.array([1.0]), np.array([-np.inf]), np.array([np.inf]),
                  max_nfev=30, xtol=0.0, ftol=0.0, gtol=0.0)
    plain, secant = run(secant=False), run(secant=True)
    assert abs(plain.x[0]) > 1e-3
    assert abs(secant.x[0]) < 1e-10


def test_a_callback_that_stops_ends_the_fit_there(rng):
    a, b = rng.normal(size=(30, 3)), rng.normal(size=30)
    residual, jacobian = _linear(a, b)
    seen = []

    def stop(point):
        seen.append(point.x.copy())
        raise StopIteration

    res = levenberg_marquardt(residual, jacobian, np.zeros(3), np.full(3, -np.inf), np.full(3, np.inf),
                              callback=stop)
    assert res.status == STOPPED and not res.success and len(seen) == 1
    np.testing.assert_array_equal(res.x, seen[0])
    np.testing.assert_allclose(res.fun, residual(res.x))


def test_the_relief_fit_with_a_view_finds_the_centre_scipy_finds(rng):
    """Six drawn relief crosses, the view's p, both optimisers run to their tolerances
    (``centre_tol=None``): ftol 1e-10 of a cost of ~dof/2 noise variances leaves the
    centre ~sqrt(2e-10 dof) ~ 1e-3 of its standard deviation from the minimum, so the two
    agree to 2e-3 sigma where they end in the same minimum (measured over 48 crosses:
    within 8e-5 px, sigma ~0.01 px)."""
    from detector.refine import model
    from detector.refine.relief import fit_relief

    scale = 3.29
    for _ in range(6):
        image, _, p, box = random_relief_case(rng, scale, MarkerDims().draft_extension_mm)
        view = LocalView(tuple(p), scale)
        fits = []
        for solver in ("lm", "trf"):
            with mock.patch.object(model, "fit_relief", partial(fit_relief, centre_tol=None, solver=solver)):
                fits.append(refine_cross(image, box, view=view))
        lm, trf = fits
        assert lm.accepted and trf.accepted
        sigma = math.sqrt(np.trace(trf.cov))
        assert math.hypot(lm.x - trf.x, lm.y - trf.y) <= 2e-3 * sigma


def test_fit_relief_names_an_unknown_solver():
    from detector.refine.relief import ReliefStart, fit_relief

    start = ReliefStart(0.0, 0.0, 0.0, math.pi / 2, 1.0, (10.0, 10.0, 10.0, 10.0))
    with pytest.raises(ValueError, match="solver must be"):
        fit_relief(np.zeros(4), np.ones(4, bool), np.zeros(4), np.zeros(4), start, MarkerDims(), solver="dogleg")



def test_steps_shortened_by_the_damping_are_reported_as_such():
    """Rosenbrock from (-1.2, 1): the Gauss-Newton step overshoots the valley, is rejected,
    and the damped step that is then accepted is reported ``damped``; the undamped steps
    near the minimum are not."""
    residual, jacobian = _rosenbrock()
    flags = []
    levenberg_marquardt(residual, jacobian, np.array([-1.2, 1.0]), np.full(2, -np.inf), np.full(2, np.inf),
                        max_nfev=200, callback=lambda point: flags.append(point.damped))
    assert any(flags) and not all(flags) and not flags[-1]


def test_the_centre_settled_rule_ignores_damped_steps():
    """``_CentreSettled``: two tiny steps stop the fit, unless the optimiser marks them
    damped (a damped step says nothing of the distance left: without this, two 1e-8 px
    damped steps stopped a textured fit of make demo 8 % above scipy's cost)."""
    from types import SimpleNamespace

    from detector.refine.relief import _CentreSettled

    jac = np.vstack([np.eye(3), np.eye(3)])
    fun = np.full(6, 0.1)
    for damped, stops in ((True, False), (False, True)):
        rule = _CentreSettled(lambda q: jac, np.zeros(3), tol=0.01)
        rule.jacobian(np.zeros(3))
        rule(SimpleNamespace(x=np.array([1.0, 0.0, 0.0]), fun=fun))  # a large first step
        stopped = False
        try:
            for k in range(2):
                rule(SimpleNamespace(x=np.array([1.0 + 1e-9 * (k + 1), 0.0, 0.0]), fun=fun, damped=damped))
        except StopIteration:
            stopped = True
        assert stopped == stops


def test_model_params_choose_the_relief_solver(rng):
    """``ModelParams(relief_solver=...)`` reaches the relief fit: "lm" and "trf" both stop
    within ``CENTRE_TOL_SIGMA`` of the one minimum (so within twice that of each other); a
    third name is refused."""
    from detector.refine import ModelParams
    from detector.refine.relief import CENTRE_TOL_SIGMA

    image, _, p, box = random_relief_case(rng, 3.29, MarkerDims().draft_extension_mm)
    view = LocalView(tuple(p), 3.29)
    lm, trf = (refine_cross(image, box, view=view, params=ModelParams(relief_solver=s)) for s in ("lm", "trf"))
    assert lm.accepted and trf.accepted and (lm.x, lm.y) != (trf.x, trf.y)
    assert math.hypot(lm.x - trf.x, lm.y - trf.y) <= 2 * CENTRE_TOL_SIGMA * math.sqrt(np.trace(trf.cov))
    with pytest.raises(ValueError, match="relief_solver"):
        ModelParams(relief_solver="dogleg")
