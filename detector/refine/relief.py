"""The relief model of a molded cross: top face, walls and base, fitted for the top-face centre.

A molded cross is a 3-D relief (:mod:`detector.refine.view`). Across each bar ``j`` (axis
direction ``u_j = (cos phi_j, sin phi_j)``, normal ``n_j = (-sin phi_j, cos phi_j)``, ``d``
the signed distance from the **top face's** axis along ``n_j``), the image is a set of
strips, each a blurred box (or profile) with its own intensity:

- the top face, ``|d| <= w_j / 2``;
- the wall on the ``+n`` side, from the top's edge ``w_j / 2`` to the base's edge
  ``b_j + w_j / 2 + t_j`` (visible when that is wider than the top, i.e. ``t_j + b_j > 0``);
- the wall on the ``-n`` side, from ``b_j - w_j / 2 - t_j`` to ``-w_j / 2`` (``t_j - b_j > 0``);
- on each side, the **mirror** strip: the visible wall's image in the glossy panel, from
  the base's edge to the mirrored top edge at ``2 b_j +- w_j / 2`` (where ``|b_j| > t_j``);
- on each side, the **halo** beyond the outer edge: the panel there sees less of the
  diffuse light, the sky hidden by a wall of height ``H`` at distance ``x`` being
  ``1 - x / sqrt(x^2 + H^2)`` (measured on the clean renders: a dark tail in S0 beside
  every wall, which pulled the centre toward the base);

with ``t_j`` the draft (the base is wider by ``t_j`` on each side) and ``b_j = -p . n_j`` the
base axis's offset, ``p`` the projected height vector, **the same for both bars**. Along
each bar the strips run between the arm ends (four arm lengths), and each arm end whose
end wall faces the camera adds a cap strip. The bars combine as a union of top faces, each
bar's strips hidden under the other bar's top face; a background plane ``a + gx X + gy Y``
completes the model. The intensities (:data:`LINEAR_NAMES`: top face, four walls, four
caps, four halos, four mirrors) and the plane are linear and are solved for at every
evaluation (variable projection); the nonlinear
parameters are the top-face centre, the two axes, the blur and the arm lengths, plus
``p`` where the view is unknown. ``p = 0`` and ``t = 0`` is the plain 2-D cross.

Two ways to know the geometry:

- **with a view** (:class:`~detector.refine.view.MarkerView`: camera and panel pose known)
  ``w_j``, ``t_j`` and ``b_j`` come from the view (:meth:`MarkerView.bar_geometry`) and are
  held fixed;
- **from the image alone**, ``p`` is free and the marker's CAD dimensions fix the rest up
  to the scale: ``w_1 = (l_2+ + l_2-) bar_width / size`` (the scale across bar 1 is the
  scale along bar 2), ``t_j = w_j h tan(draft) / bar_width``, and each bar's two arms have
  one length (the cross is symmetric), so the arm ends place the centre along each bar.

As in :mod:`detector.refine.model`, ``s^2 = blur^2 + 1/12`` folds the pixel's area into one
Gaussian. Least squares by ``scipy.optimize.least_squares`` (or, opt-in,
:mod:`detector.refine.relief_solver`) on the band of pixels around the bars, given the
exact Jacobian ``J`` of the variable-projection residual (:meth:`_Relief.jacobian`:
forward-mode derivatives of the design matrix, :mod:`detector.refine._dual`, or the compiled
kernel :mod:`detector.refine._numba.relief`);
the covariance of the nonlinear parameters is ``sigma^2 (J^T J)^-1`` (the linear ones
profiled out). The model itself (design matrix, residual, Jacobian) is
:mod:`detector.refine.relief_model`; this module starts, runs and reports the fit.

Convention: pixels
    From :mod:`moldsim.conventions`: x right, y down, integer = pixel centre; ``X, Y`` are
    crop-local pixel-centre coordinates (the caller's reference point subtracted).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from detector.refine.relief_model import LINEAR_NAMES, _bar_coordinates, _features, _Relief, relief_kernel
from detector.refine.relief_solver import STOPPED, levenberg_marquardt
from detector.refine.relief_start import bar_offsets_grid
from detector.refine.texture import CAUCHY
from detector.refine.view import BarGeometry, MarkerDims
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

__all__ = ["LINEAR_NAMES", "ReliefFit", "ReliefStart", "fit_relief", "relief_kernel", "relief_residuals"]

START_CANDIDATES = 2  # per bar, the grid's best top-axis offsets at least 0.75 px apart (with a view)
_MIN_S = math.sqrt(1.0 / 12.0)  # the pixel's area alone
#: the relief fit stops once the centre's remaining error, bounded from its last two
#: steps, is below this fraction of the centre's own standard deviation
CENTRE_TOL_SIGMA = 0.01
#: the reason of a fit whose normal equations are singular at some point (e.g. a box whose few
#: unclipped pixels cannot determine the background's planes)
SINGULAR_REASON = "the usable pixels do not determine the model (singular normal equations)"
#: the reason (its start; scipy's message follows) of a fit on whose numbers scipy's optimiser raised
OPTIMISER_REASON = "the optimiser failed"
#: the slowest rate of convergence assumed by that extrapolation (measured 0.5-0.85)
SETTLE_RATE = 0.85


class _OptimiserFailed(Exception):
    """scipy's least_squares raised on a fit's numbers (not on its arguments): the fit is
    rejected with :data:`OPTIMISER_REASON`, it does not raise out of the refiner."""


class _CentreSettled:
    """The relief fit's stopping rule, as ``least_squares``' callback and Jacobian.

    The iterations converge linearly (with the exact Jacobian too: a near-degenerate
    direction of the arms, blur and centre whose residual curvature is a large part of the
    Gauss-Newton Hessian; measured rates 0.5-0.85, the steps zigzagging), so scipy's
    ``ftol`` 1e-10 runs many steps of 1e-5 px. After each accepted step the centre's
    remaining error is bounded by its last two steps, ``max(step_k, step_k-1) * RATE / (1 -
    RATE)`` (:data:`SETTLE_RATE`), and the fit stops (StopIteration) when that is below
    ``tol`` times the centre's standard deviation at the new point (from the Jacobian just
    evaluated there and the residuals' variance). ``tol`` None: never (scipy's tolerances).
    A step the optimiser marks ``damped`` (:func:`~detector.refine.relief_solver.levenberg_marquardt`:
    shortened by the damping after rejected steps) bounds nothing: the last two steps must
    both be undamped (without it, two 1e-8 px damped steps stopped a textured fit 8 % above
    the cost scipy's reached, make demo's sample 2)."""

    def __init__(self, jac, x0, tol: float | None):
        self.jac, self.tol = jac, tol
        self.last, self.steps, self.J = np.array(x0[:2], dtype=np.float64), [math.inf], None

    def jacobian(self, q):
        self.J = self.jac(q)
        return self.J

    def __call__(self, intermediate_result):
        centre = np.asarray(intermediate_result.x[:2], dtype=np.float64)
        step = float(np.hypot(*(centre - self.last)))
        if self.tol is None or step == 0.0 or self.J is None:  # a rejected step: x did not move
            return
        if getattr(intermediate_result, "damped", False):  # shortened by the damping: counts as no bound
            self.last, self.steps = centre.copy(), [math.inf]
            return
        self.last, self.steps = centre.copy(), [self.steps[-1], step]
        residual = np.asarray(intermediate_result.fun)
        dof = max(residual.size - self.J.shape[1], 1)
        # pinv, as the fit's reported covariance: a parameter the pixels do not see (an arm
        # running out of the crop: its Jacobian column made zeros) makes J^T J singular, and
        # an inverse that failed there let such fits run on to scipy's ftol
        cov = np.linalg.pinv(self.J.T @ self.J, rcond=1e-12, hermitian=True)[:2, :2] * float(residual @ residual) / dof
        sigma = math.sqrt(max(float(np.trace(cov)), 0.0))
        if max(self.steps) * SETTLE_RATE / (1.0 - SETTLE_RATE) < self.tol * sigma:
            raise StopIteration


@dataclass
class ReliefStart:
    """Where the relief fit starts: crop-local centre, axes (radians, y down), blur ``s``
    (including the pixel area) and arm lengths ``(l1+, l1-, l2+, l2-)``, px."""

    cx: float
    cy: float
    phi1: float
    phi2: float
    s: float
    arms: tuple[float, float, float, float]


@dataclass
class ReliefFit:
    """A relief fit in crop-local pixels.

    ``centre`` top-face centre (2,); ``p`` projected height vector (2,) (top minus base);
    ``base`` = ``centre - p``; ``cov`` (4, 4) covariance of (cx, cy, px, py) (the p block
    is 0 when p came from the view); ``phis`` axes; ``s`` blur incl. pixel area; ``arms``;
    ``geometry`` the two bars' :class:`BarGeometry`; ``amplitudes`` by
    :data:`LINEAR_NAMES`; ``residual_variance`` per degree of freedom; ``n_pixels``;
    ``success`` of the optimiser; ``view`` whether p came from a view; per arm
    ``(l1+, l1-, l2+, l2-)``, ``arm_amplitudes``: the arm's own least-squares scale of its
    bar's fitted strips (1 when the arm is as strong as its bar) and ``arm_signals``: the
    norm of those strips on the arm (image units; over the noise sigma, its SNR).
    """

    centre: np.ndarray
    p: np.ndarray
    cov: np.ndarray
    phis: tuple[float, float]
    s: float
    arms: tuple[float, float, float, float]
    geometry: list
    amplitudes: dict
    residual_variance: float
    n_pixels: int
    success: bool
    view: bool
    quality: dict = field(default_factory=dict)
    arm_amplitudes: tuple = ()
    arm_signals: tuple = ()

    @property
    def base(self) -> np.ndarray:
        return self.centre - self.p


#: the design-matrix columns of each bar's own strips: walls, caps, halos, mirrors
_BAR_COLUMNS = ([4, 5, 8, 9, 12, 13, 16, 17], [6, 7, 10, 11, 14, 15, 18, 19])


def _arm_figures(model: _Relief, q, m, geometry, coef, residual):
    """Per arm: the arm's own scale of its bar's fitted strips (beyond the other bar's
    top face), and the norm of those strips there, from the design matrix ``m`` at ``q``.
    A cross has four arms of one strength; an L, a T, a line or texture has not."""
    cx, cy, phi1, phi2, s, _, _ = model.unpack(q)
    amplitudes, signals = [], []
    for j, phi in enumerate((phi1, phi2)):
        cols = [c + len(LINEAR_NAMES) * b for b in range(model.n_blocks) for c in _BAR_COLUMNS[j]]
        component = m[:, cols] @ coef[cols]
        t, _ = _bar_coordinates(model.xx - cx, model.yy - cy, phi)
        overlap = 0.5 * geometry[1 - j].width + geometry[1 - j].draft + 2.0 * s
        for arm in (t > overlap, t < -overlap):
            part = np.where(arm, component, 0.0)
            energy = float(part @ part)
            amplitudes.append(1.0 + float(part @ residual) / energy if energy > 0 else 0.0)
            signals.append(math.sqrt(energy))
    return tuple(amplitudes), tuple(signals)


#: the hop's scan across each bar: offsets (px) of the top axis from the fit's
HOP_OFFSETS = np.arange(-4.0, 4.001, 0.25)
HOP_MIN_GAIN = 0.01  # a hop is taken where the cost is lower by more than this fraction


def hop_costs(model: _Relief, q, j: int) -> tuple[np.ndarray, list]:
    """The cost (sum of squared residuals, amplitudes solved for) with the centre moved by
    each :data:`HOP_OFFSETS` along bar ``j``'s normal, the other bar's arm ends held where
    they are (its two arms lengthened and shortened by the move along it), with the
    parameter vectors: the fit's cost along the one direction its least squares cannot
    cross (a bar's top face put on a wall, a mirror or a weave edge: local minima a pixel or
    two apart)."""
    phis = (q[2], q[3])
    n = np.array([-math.sin(phis[j]), math.cos(phis[j])])
    k = 1 - j
    along = float(n @ np.array([math.cos(phis[k]), math.sin(phis[k])]))
    costs, points = [], []
    for delta in HOP_OFFSETS:
        qq = np.array(q, dtype=np.float64)
        qq[:2] += delta * n
        qq[5 + 2 * k] -= delta * along
        qq[6 + 2 * k] += delta * along
        costs.append(float(np.sum(model.residual(qq) ** 2)))
        points.append(qq)
    return np.array(costs), points


def _hop_across_bars(model: _Relief, q, cost: float, lower) -> np.ndarray | None:
    """The parameters of the lowest cost of :func:`hop_costs` over both bars, where it is
    lower than ``cost`` (the sum of squared residuals at ``q``) by more than
    :data:`HOP_MIN_GAIN` (and the arms stay above their bound), else None."""
    best, best_cost = None, cost * (1.0 - HOP_MIN_GAIN)
    for j in range(2):
        costs, points = hop_costs(model, q, j)
        for cost, qq in zip(costs, points):
            if cost < best_cost and np.all(qq[5:9] > np.asarray(lower[5:9])):
                best, best_cost = qq, cost
    return best


def _mad_sigma(residual: np.ndarray) -> float:
    """The robust (1.4826 MAD) sigma of the residuals, those exactly 0 left out (a mapped
    pixel alone in its group carries none); 0 when all are."""
    nonzero = residual[residual != 0]
    return 1.4826 * float(np.median(np.abs(nonzero))) if nonzero.size else 0.0


def _centre_unconstrained(jac: np.ndarray, rcond: float = 1e-12) -> bool:
    """Whether the data leave the centre (the first two parameters) free: a null direction
    of ``J^T J`` (eigenvalue <= ``rcond`` of the largest) that moves it (a fit off the
    cross, where every column is ~0; not a hidden cap's arm, whose null direction is its
    own)."""
    values, vectors = np.linalg.eigh(jac.T @ jac)
    null = values <= rcond * max(float(values[-1]), 1e-300)
    return bool(np.any(np.abs(vectors[:2, null]) > 1e-6))


def _masked_inputs(mask: np.ndarray, stokes_factors, cells, fixed_columns) -> tuple:
    """``(factors (m, 3), groups (m,), fixed (m, k))`` of the ``mask``-ed pixels (each None
    where its input is), as :func:`fit_relief` and :func:`relief_residuals` take them."""
    factors = None if stokes_factors is None else np.asarray(stokes_factors, dtype=np.float64).reshape(-1, 3)[mask]
    groups = None if cells is None else np.asarray(cells).ravel()[mask]
    fixed = None if fixed_columns is None else np.asarray(fixed_columns).reshape(mask.size, -1)[mask]
    return factors, groups, fixed


def fit_relief(pixels, use, xx, yy, start: ReliefStart, dims: MarkerDims,
               geometry: list[BarGeometry] | None = None, free_top: bool = False,
               max_nfev: int = 60, jacobian: str = "analytic", backend: str = "auto",
               stokes_factors=None, cells=None, fixed_columns=None, hops: int = 0,
               robust_rounds: int = 0, centre_tol: float | None = CENTRE_TOL_SIGMA,
               solver: str = "trf") -> ReliefFit | str:
    """Fit the relief model to one crop.

    Called directly (not through :func:`detector.refine.refine_cross`, which does it), run it
    inside :func:`detector.refine.one_blas_thread`: with OpenBLAS's default two threads on a
    2-core machine the same fit took 3-4x as long (its small products do not pay for the
    threads; measured on the full-resolution benchmark frame's crops, session 21).

    Parameters
    ----------
    pixels : (h, w) or (n,) float crop; use : the same shape, bool: the pixels to fit (the
        finite ones of the bars' band, e.g. :func:`detector.refine.model._band_mask`).
    xx, yy : (n,) crop-local pixel-centre coordinates of the crop's pixels, flattened.
    start : :class:`ReliefStart` (from the 2-D cross fit: axes, arms, blur, a centre
        within a few pixels); its blur is taken as at least 0.35 px to start from.
    dims : the marker's CAD dimensions.
    geometry : the two bars' :class:`BarGeometry` from a view (p known), or None (p
        estimated from the image).
    free_top : give the top face its own intensity (True), or make it read as the
        background (False, the default: the top face is parallel to the panel and of the
        same resin, so it reflects, and polarizes, much as the panel does; a free top-face
        strip can stand in for a wall line, the 2-D model's bias). The grid search that
        starts the fit always ties it, for the same reason.
    max_nfev : the optimiser's budget of residual evaluations, per round.
    jacobian : ``"analytic"`` (:meth:`_Relief.jacobian`, the default) or ``"2-point"``
        (scipy's finite differences: the reference the analytic one is checked and timed
        against, ``benchmarks/bench_refine.py --relief``).
    backend : ``"auto"`` (the compiled kernel, :mod:`detector.refine._numba.relief`, where
        numba imports; else numpy), ``"numba"`` (ImportError without it) or ``"numpy"``
        (the reference path, :mod:`detector.refine._dual`); they agree to rounding.
    stokes_factors : None (``pixels`` are one image), or (n,) x 3 per pixel of ``pixels``
        (flattened) the factors of S0, S1 and S2 in its value: the pixels are a DoFP
        mosaic's, each at its own place (``xx, yy`` in per-angle pixels), and each strip has
        an S0, an S1 and an S2 amplitude (:func:`detector.refine.mosaic.refine_cross_mosaic`). The start is then
        taken as it is (no grid search: its 1-D models are of one image), and the blur's
        floor is that of the mosaic's pixel (half a per-angle pixel wide).
    cells : None, or per pixel of ``pixels`` (flattened) a group label: each group's mean
        is projected out of the data and of every column (a free constant per group: a
        mosaic's 2 x 2 cell, :class:`~detector.refine.pixel_map.PixelMap`); the S0 plane
        is then not fitted (its constant is projected out, and its slopes within a cell are
        the S1 and S2 planes' pattern).
    fixed_columns : None, or (n,) x k columns per pixel of ``pixels`` that do not depend on
        the parameters (a texture image), fitted with free amplitudes of their own.
    hops : with a view, after the first (unweighted) fit at most this many
        hops across the bars: the cost scanned across each bar (:func:`hop_costs`), the fit
        run again from the lowest point where that is lower by more than
        :data:`HOP_MIN_GAIN`, kept where it ends lower.
    centre_tol : with the analytic Jacobian, the optimiser stops once the centre's
        remaining error (extrapolated from its steps) is below this fraction of its standard
        deviation (:class:`_CentreSettled`: about half the iterations); None: scipy's
        tolerances alone (``xtol`` 1e-8, ``ftol`` 1e-10) [:data:`CENTRE_TOL_SIGMA`].
    solver : with the analytic Jacobian, ``"trf"`` (``scipy.optimize.least_squares``, the
        default) or ``"lm"`` (:func:`detector.refine.relief_solver.levenberg_marquardt`:
        less overhead per iteration; on drawn crosses with a view the same centres to 8e-5 px,
        1.1-1.2x faster; on make demo's textured crops, whose cost has several minima, other
        minima than trf's in 85 of 130 fits, 50 lower and 35 higher, with more evaluations:
        not the default, see docs/refiner.md); the 2-point Jacobian always runs scipy's.
    robust_rounds : refits with Cauchy weights (scale :data:`~detector.refine.texture.CAUCHY`
        robust sigmas of the residuals at the previous fit), each from the previous fit;
        the covariance is then that of the last weighted problem.

    Returns
    -------
    :class:`ReliefFit`, or a reason string when the crop cannot be fitted (too few pixels,
    singular normal equations, or scipy's optimiser raising on the fit's numbers).
    """
    if solver not in ("lm", "trf"):
        raise ValueError(f"solver must be 'trf' or 'lm', not {solver!r}")
    mask = use.ravel()
    if mask.sum() < 40:
        return "too few pixels in the bars' band"
    bx, by, data = xx[mask], yy[mask], pixels.ravel()[mask]
    mosaic = stokes_factors is not None
    factors, groups, fixed = _masked_inputs(mask, stokes_factors, cells, fixed_columns)
    s0 = max(start.s, 0.35)
    if mosaic:
        offsets, base_offsets = [[0.0], [0.0]], [[0.0], [0.0]]
    else:
        offsets, base_offsets = bar_offsets_grid(bx, by, data, start, s0, dims, geometry,
                                                 candidates=START_CANDIDATES if geometry is not None else 1,
                                                 kernel=relief_kernel(backend))
    normals = np.array([[-math.sin(phi), math.cos(phi)] for phi in (start.phi1, start.phi2)])
    try:
        inverse = np.linalg.inv(normals)
    except np.linalg.LinAlgError:
        return "axes too close to parallel"
    shifts = [inverse @ np.array([o1, o2]) for o1 in offsets[0] for o2 in offsets[1]]
    if geometry is None:
        p0, view_p = -inverse @ np.array([base_offsets[0][0], base_offsets[1][0]]), None
    else:  # the view's p, from its offsets b_j = -p . n_j of both bars
        p0, view_p = None, inverse @ np.array([-g.offset for g in geometry])

    def make_model(weights=None):
        return _Relief(bx, by, data, dims, geometry, view_p, free_top, kernel=relief_kernel(backend),
                       stokes_factors=factors, cells=groups, fixed_columns=fixed, weights=weights)

    try:
        model = make_model()
        q0 = [start.cx + shifts[0][0], start.cy + shifts[0][1], start.phi1, start.phi2, s0]
        arms = list(start.arms)
        min_s = _MIN_S * (0.5 if mosaic else 1.0)
        if geometry is not None:
            q0 += arms
            lower = [-np.inf] * 4 + [min_s] + [2.0] * 4
        else:
            q0 += [0.5 * (arms[0] + arms[1]), 0.5 * (arms[2] + arms[3]), *p0]
            lower = [-np.inf] * 4 + [min_s] + [2.0] * 2 + [-np.inf] * 2
        upper = [np.inf] * len(q0)
        # a rejected 2-D fit's arm may be shorter than the bound
        q0 = np.maximum(np.asarray(q0, dtype=np.float64), np.asarray(lower) + 1e-6)
        if len(shifts) > 1:  # the grid's candidate pairs, judged by the whole model's cost
            def start_cost(shift):
                q = q0.copy()
                q[:2] = [start.cx + shift[0], start.cy + shift[1]]
                return float(np.sum(model.residual(q) ** 2)), q

            q0 = min((start_cost(shift) for shift in shifts), key=lambda c: c[0])[1]
        starts = [q0]
        if geometry is None and not mosaic and np.any(p0 != 0):
            q_flat = q0.copy()
            q_flat[7:9] = 0.0
            q_flat[:2] = [start.cx, start.cy]
            starts.append(q_flat)
        def run(model, q):
            try:
                return run_optimiser(model, q)
            except np.linalg.LinAlgError:  # a ValueError too: the singular design, said below
                raise
            except ValueError as error:
                # trf's "`x` is not within the trust region" (scipy.optimize._lsq.common): met on a
                # textured render's crop with four reweighting rounds (scenes/paper.yaml seed 4071,
                # session 24); the numbers of one fit, so that fit is rejected, not the run
                raise _OptimiserFailed(str(error)) from error

        def run_optimiser(model, q):
            if jacobian != "analytic":
                return least_squares(model.residual, q, jac=jacobian, bounds=(lower, upper), method="trf",
                                     x_scale="jac", max_nfev=max_nfev, xtol=1e-8, ftol=1e-10)
            settled = _CentreSettled(model.jacobian, q, centre_tol)
            if solver == "lm":
                return levenberg_marquardt(model.residual, settled.jacobian, q, lower, upper, max_nfev=max_nfev,
                                           callback=settled)
            return least_squares(model.residual, q, jac=settled.jacobian, bounds=(lower, upper), method="trf",
                                 x_scale="jac", max_nfev=max_nfev, xtol=1e-8, ftol=1e-10, callback=settled)

        def hop(model, best):
            for _ in range(hops if geometry is not None else 0):
                q_hop = _hop_across_bars(model, best.x, 2.0 * best.cost, lower)  # least_squares' cost is half
                if q_hop is None:
                    break
                res = run(model, q_hop)
                if not res.cost < best.cost:
                    break
                best = res
            return best

        best = None
        for q in starts:
            res = run(model, q)
            if best is None or res.cost < best.cost:
                best = res
        best = hop(model, best)
        for _ in range(robust_rounds):
            # iteratively reweighted: Cauchy weights from the residuals at the fit, their scale
            # the robust (MAD) sigma of the unweighted residuals
            unweighted = model.unweighted(model.residual(best.x))
            scale = _mad_sigma(unweighted)
            if not scale > 0:
                break
            model = make_model(1.0 / (1.0 + (unweighted / (CAUCHY * scale)) ** 2))
            best = run(model, best.x)
        m, geom = model.design(best.x)
        coef, residual = model.solve(m)
        m, _ = model.fitted(m)
        n_lin = int(np.sum(np.abs(coef[_features(coef.size)]) > 0)) + 3 * model.n_blocks
        groups = 0 if model.pixel_map is None else model.pixel_map.n_groups
        dof = max(residual.size - groups - best.x.size - n_lin, 1)
        residual_variance = float(residual @ residual) / dof
        jac = best.jac
        # pinv: a parameter the crop does not constrain (the arm of a hidden cap, say) has a zero
        # column and must not make the centre's variance undefined
        cov_q = residual_variance * np.linalg.pinv(jac.T @ jac, rcond=1e-12, hermitian=True)
        if _centre_unconstrained(jac):  # pinv would give such a centre a variance of 0
            cov_q[:2, :2] = np.inf
        cx, cy, phi1, phi2, s, arms_fit, p = model.unpack(best.x)
        cov = np.zeros((4, 4))
        cov[:2, :2] = cov_q[:2, :2]
        if geometry is None:
            cov[2:, 2:] = cov_q[7:9, 7:9]
            cov[:2, 2:] = cov_q[:2, 7:9]
            cov[2:, :2] = cov_q[7:9, :2]
        amplitudes = dict(zip(model.linear_names(), (float(c) for c in coef)))
        arm_amplitudes, arm_signals = _arm_figures(model, best.x, m, geom, coef, residual)
        return ReliefFit(centre=np.array([cx, cy]), p=np.asarray(p, dtype=np.float64), cov=cov, phis=(phi1, phi2),
                         s=float(s), arms=tuple(float(a) for a in arms_fit), geometry=geom, amplitudes=amplitudes,
                         residual_variance=residual_variance, n_pixels=int(residual.size),
                         success=bool(best.success or best.status == STOPPED),  # stopped by _CentreSettled
                         view=geometry is not None,
                         quality={"relief_nfev": float(best.nfev),
                                  "relief_residual_mad_sigma": _mad_sigma(model.unweighted(residual)),
                                  "relief_dof": float(dof)},
                         arm_amplitudes=arm_amplitudes, arm_signals=arm_signals)
    except np.linalg.LinAlgError:  # a design the few usable pixels cannot determine (a box all but clipped)
        return SINGULAR_REASON
    except _OptimiserFailed as error:
        return f"{OPTIMISER_REASON} ({error})"


def relief_residuals(pixels, use, xx, yy, fit: ReliefFit, dims: MarkerDims, geometry: list[BarGeometry],
                     free_top: bool = False, backend: str = "auto", stokes_factors=None, cells=None,
                     fixed_columns=None) -> np.ndarray | None:
    """The residuals of a view's relief fit, at its parameters, on other pixels.

    Two fits of one crop made from different starts were each judged on their own pixels
    (the bars' band round the start); to say which explains the crop better, both are
    evaluated here on one set (:func:`detector.refine.mosaic_band.costs_on_common_band`). The
    linear amplitudes are solved again on ``use``, without robust weights.

    Parameters
    ----------
    pixels, use, xx, yy, stokes_factors, cells, fixed_columns : as :func:`fit_relief`'s.
    fit : the :class:`ReliefFit` (its centre, axes, blur, arms) of a fit with a view.
    geometry : the two bars' :class:`BarGeometry` the fit was made with (p from the view).

    Returns
    -------
    (n,) float residuals on the noise's scale, one per ``use`` pixel (a pixel map's projection
    undone, :meth:`_Relief.unweighted`), or None where fewer than 40 pixels are used or they
    cannot determine the amplitudes.
    """
    mask = np.asarray(use, dtype=bool).ravel()
    if mask.sum() < 40:
        return None
    factors, groups, fixed = _masked_inputs(mask, stokes_factors, cells, fixed_columns)
    # the fit's own p: the view's, as its model held it (from the start's axes, fixed in the fit)
    model = _Relief(xx[mask], yy[mask], pixels.ravel()[mask], dims, geometry, np.asarray(fit.p, np.float64), free_top,
                    kernel=relief_kernel(backend), stokes_factors=factors, cells=groups, fixed_columns=fixed)
    q = np.array([fit.centre[0], fit.centre[1], *fit.phis, fit.s, *fit.arms], dtype=np.float64)
    try:
        return model.unweighted(model.residual(q))
    except np.linalg.LinAlgError:  # these pixels cannot determine the amplitudes
        return None
