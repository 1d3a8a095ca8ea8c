"""Compiled kernels of the "model" refiner's fit (numba): the cross model of
:mod:`detector.refine.cross`, the band selection and the arm figures, written as loops
over pixels (its normal equations and Levenberg-Marquardt loop, :mod:`detector.refine.solve`'s,
are :mod:`detector.refine._numba.solve`). One kernel per step: the plain 14-parameter cross is the extended vector's
tied case (``C2 = C``, ``W2 = W``, no asymmetry), as in :mod:`detector.refine.cross`.

The numpy path spends its time in per-call overhead (~100 small array operations per
model evaluation, ~10 evaluations per marker, and as many again in the coarse start and
the acceptance figures); here one call runs the whole Levenberg-Marquardt loop (model,
Jacobian and normal equations in one pass over the band pixels per evaluation), one the
coarse start after the image gradients, one the arm figures. The arithmetic is the numpy
path's, step by step (same formulas, band and reach tests, binning, thresholds and
convergence rules), so the two agree to rounding
(``tests/detector/refine/test_backend.py`` checks 1e-9); only the order of some sums
(as BLAS reorders them) and the Gaussian tails beyond 9 sigma (below 1e-17) differ.

``cache=True``: the compiled code is stored beside this file (``__pycache__``), or in
numba's user-wide cache when that is not writable, so the compile (~20 s on one core)
happens once per machine and version of this file, not once per process; loading it from
the cache takes ~0.3 s. :func:`detector.refine._numba.compile_all` does either up front.

Importing this module imports numba; :mod:`detector.refine.backend` imports it lazily and
falls back to numpy when that fails.

Convention: pixels
    As :mod:`detector.refine.cross`: crop-local pixel-centre coordinates ``(X, Y)``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

# parameter indices, as detector.refine.cross (not imported: numba needs them as globals
# of this module, and cross.py stays importable without numba)
CX, CY, PHI1, PHI2, W, S, C, A, BX, BY, L1P, L1M, L2P, L2M = range(14)
C2, W2, E1, E2 = 14, 15, 16, 17
_MAX_ASYMMETRY = 0.6  # cross.MAX_ASYMMETRY
BAR, DOUBLE_EDGE = 0, 1  # profile codes
_REACH = 7.0
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_INV_SQRT_2 = 1.0 / math.sqrt(2.0)

# error_model="numpy": x / 0 gives inf / nan as in numpy (no ZeroDivisionError); no
# fastmath: NaN tests and the operation order must stay as written.
_JIT = dict(cache=True, nogil=True, error_model="numpy")
# helpers called per pixel: inlined by numba itself (no call, no reference counting of
# the arrays they take)
_INLINE = dict(_JIT, inline="always")


# Beyond |z| = 9 (standardised distance from an edge) exp(-z^2 / 2) < 2.6e-18 and the
# normal CDF is within 1.2e-19 of 0 or 1 (1 exactly in float64): both are taken as such,
# which skips the transcendental functions on most pixels (an arm's middle is 9 s from
# its tips). The numpy path computes them; the difference is below 1e-17 absolute.
_TAIL = 9.0


@numba.njit(**_INLINE)
def _gauss_cdf(z):
    """``(exp(-z^2 / 2), Phi(z))``, Phi the standard normal CDF.

    Phi as cephes ``ndtr`` (scipy.special.ndtr): ``0.5 + 0.5 erf(x)`` for ``|x| < 1``,
    else ``0.5 erfc(|x|)`` (reflected for ``x > 0``), ``x = z / sqrt(2)``, with cephes'
    rational approximations of erf (T / U) and erfc (P / Q, ``1 <= |x| < 8``); the
    ``exp(-x^2)`` of erfc is the Gaussian returned (one exp for both). Accurate to
    ~1e-16, and ~2x cheaper than a libm ``erfc`` call.
    """
    if z > _TAIL:
        return 0.0, 1.0
    if z < -_TAIL:
        return 0.0, 0.0
    g = math.exp(-0.5 * z * z)
    x = z * _INV_SQRT_2
    ax = abs(x)
    if ax < 1.0:
        x2 = x * x
        t = ((((9.60497373987051638749E0 * x2 + 9.00260197203842689217E1) * x2 + 2.23200534594684319226E3) * x2
              + 7.00332514112805075473E3) * x2 + 5.55923013010394962768E4)
        u = (((((x2 + 3.35617141647503099647E1) * x2 + 5.21357949780152679795E2) * x2 + 4.59432382970980127987E3)
              * x2 + 2.26290000613890934246E4) * x2 + 4.92673942608635921086E4)
        return g, 0.5 + 0.5 * (x * t / u)
    p = ((((((((2.46196981473530512524E-10 * ax + 5.64189564831068821977E-1) * ax + 7.46321056442269912687E0)
               * ax + 4.86371970985681366614E1) * ax + 1.96520832956077098242E2) * ax
             + 5.26445194995477358631E2) * ax + 9.34528527171957607540E2) * ax + 1.02755188689515710272E3) * ax
         + 5.57535335369399327526E2)
    q = ((((((((ax + 1.32281951154744992508E1) * ax + 8.67072140885989742329E1) * ax + 3.54937778887819891062E2)
              * ax + 9.75708501743205489753E2) * ax + 1.82390916687909736289E3) * ax
            + 2.24633760818710981792E3) * ax + 1.65666309194161350182E3) * ax + 5.57535340817727675546E2)
    y = 0.5 * g * p / q  # 0.5 erfc(|x|), |x| < 9 / sqrt(2) < 8
    return g, (1.0 - y if x > 0 else y)


@numba.njit(**_INLINE)
def _gauss(z):
    """``exp(-z^2 / 2)`` (0 beyond ``|z| > 9``, see ``_TAIL``)."""
    if abs(z) > _TAIL:
        return 0.0
    return math.exp(-0.5 * z * z)


@numba.njit(**_JIT)
def _bar(d, t, w, s, lp, lm, e, profile):
    """One bar at one pixel: value and its derivatives w.r.t. (d, t, w, s, lp, lm, e), as
    ``cross._bar`` (``e``: the wall-line asymmetry of "double_edge", whose lines weigh
    ``1 -+ e``; "bar" ignores it)."""
    inv_s = 1.0 / s
    z0 = (d + 0.5 * w) * inv_s
    z1 = (d - 0.5 * w) * inv_s
    z2 = (t + lm) * inv_s
    z3 = (t - lp) * inv_s
    g2, cdf2 = _gauss_cdf(z2)
    g3, cdf3 = _gauss_cdf(z3)
    along = cdf2 - cdf3
    pdf2, pdf3 = g2 * _INV_SQRT_2PI, g3 * _INV_SQRT_2PI
    if profile == BAR:
        g0, cdf0 = _gauss_cdf(z0)
        g1, cdf1 = _gauss_cdf(z1)
        across = cdf0 - cdf1
        pdf0, pdf1 = g0 * _INV_SQRT_2PI, g1 * _INV_SQRT_2PI
        d_across = (pdf0 - pdf1) * inv_s
        w_across = 0.5 * (pdf0 + pdf1) * inv_s
        s_across = (z1 * pdf1 - z0 * pdf0) * inv_s
        e_across = 0.0
    else:
        g0, g1 = _gauss(z0), _gauss(z1)
        lo, hi = 1.0 - e, 1.0 + e
        across = lo * g0 + hi * g1
        zg0, zg1 = z0 * g0, z1 * g1
        d_across = -(lo * zg0 + hi * zg1) * inv_s
        w_across = 0.5 * (hi * zg1 - lo * zg0) * inv_s
        s_across = (lo * z0 * zg0 + hi * z1 * zg1) * inv_s
        e_across = g1 - g0
    return (across * along, d_across * along, across * (pdf2 - pdf3) * inv_s, w_across * along,
            s_across * along + across * (z3 * pdf3 - z2 * pdf2) * inv_s, across * pdf3 * inv_s,
            across * pdf2 * inv_s, e_across * along)


@numba.njit(**_JIT)
def _bar_value(d, t, w, s, lp, lm, e, profile):
    """One bar at one pixel, value only (no derivatives)."""
    inv_s = 1.0 / s
    z0 = (d + 0.5 * w) * inv_s
    z1 = (d - 0.5 * w) * inv_s
    along = _gauss_cdf((t + lm) * inv_s)[1] - _gauss_cdf((t - lp) * inv_s)[1]
    if along == 0.0:
        return 0.0
    if profile == BAR:
        return (_gauss_cdf(z0)[1] - _gauss_cdf(z1)[1]) * along
    return ((1.0 - e) * _gauss(z0) + (1.0 + e) * _gauss(z1)) * along


@numba.njit(**_INLINE)
def _one_bar(c, s, lp, lm, w, sigma, e, dx, dy, reach, half, profile, want_jac):
    """One bar at one pixel: ``(inside, d, t, value, dd, dt, dw, ds, dlp, dlm, de)``, all 0
    outside its band (``7 s`` beyond its edges and tips, as ``cross.evaluate``); ``c, s``:
    cosine and sine of its direction, ``dx, dy``: the pixel minus the centre. Scalars
    only (arrays passed per pixel would cost a reference count each)."""
    t = c * dx + s * dy
    d = -s * dx + c * dy
    if not (abs(d) < half and t > -lm - reach and t < lp + reach):
        return False, d, t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    if want_jac:
        value, dd, dt, dw, ds, dlp, dlm, de = _bar(d, t, w, sigma, lp, lm, e, profile)
        return True, d, t, value, dd, dt, dw, ds, dlp, dlm, de
    return True, d, t, _bar_value(d, t, w, sigma, lp, lm, e, profile), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0


@numba.njit(**_JIT)
def _fill(vec, xx, yy, profile, want_jac, model, jt):
    """``cross.evaluate`` into ``model`` (N,) and, with ``want_jac``, the transposed
    Jacobian ``jt`` (p, >= N), p = 14 (tied: one contrast and width, the bars' union
    ``I = a + bx X + by Y + C (B1 + B2 - B1 B2)``), 16 (each bar its contrast and width:
    ``C1 B1 + C2 B2 - (C1 + C2) / 2 B1 B2``) or 18 (+ each bar's wall asymmetry). Each
    bar is evaluated only inside its band."""
    p = vec.shape[0]
    tied = p == 14
    cx, cy, sigma = vec[CX], vec[CY], vec[S]
    c1, a, bx, by = vec[C], vec[A], vec[BX], vec[BY]
    w1 = vec[W]
    c2, w2, iw2 = c1, w1, W  # the second bar's contrast, width and width row
    if not tied:
        c2, w2, iw2 = vec[C2], vec[W2], W2
    e1, e2 = 0.0, 0.0
    if p >= 18:
        e1, e2 = vec[E1], vec[E2]
    mean_c = 0.5 * (c1 + c2)
    l1p, l1m, l2p, l2m = vec[L1P], vec[L1M], vec[L2P], vec[L2M]
    co1, si1, co2, si2 = math.cos(vec[PHI1]), math.sin(vec[PHI1]), math.cos(vec[PHI2]), math.sin(vec[PHI2])
    reach = _REACH * abs(sigma)
    half1, half2 = 0.5 * abs(w1) + reach, 0.5 * abs(w2) + reach
    if want_jac:  # zeroed row by row (contiguous, vectorised), not pixel by pixel
        for k in range(p):
            for i in range(xx.shape[0]):
                jt[k, i] = 0.0
    for i in range(xx.shape[0]):
        x, y = xx[i], yy[i]
        dx, dy = x - cx, y - cy
        in1, d1, t1, b1, dd1, dt1, dw1, ds1, dlp1, dlm1, de1 = _one_bar(co1, si1, l1p, l1m, w1, sigma, e1, dx, dy,
                                                                        reach, half1, profile, want_jac)
        in2, d2, t2, b2, dd2, dt2, dw2, ds2, dlp2, dlm2, de2 = _one_bar(co2, si2, l2p, l2m, w2, sigma, e2, dx, dy,
                                                                        reach, half2, profile, want_jac)
        if tied:
            union = b1 + b2 - b1 * b2
            model[i] = a + bx * x + by * y + c1 * union
        else:
            model[i] = a + bx * x + by * y + c1 * b1 + c2 * b2 - mean_c * b1 * b2
        if not want_jac:
            continue
        # factor = dI/dB_k
        if tied:
            jt[C, i] = union
            factor1, factor2 = c1 * (1.0 - b2), c1 * (1.0 - b1)
        else:
            jt[C, i], jt[C2, i] = b1 - 0.5 * b1 * b2, b2 - 0.5 * b1 * b2
            factor1, factor2 = c1 - mean_c * b2, c2 - mean_c * b1
        jt[A, i], jt[BX, i], jt[BY, i] = 1.0, x, y
        # d = -sin(phi) dx + cos(phi) dy, t = cos(phi) dx + sin(phi) dy, dx = X - cx
        if in1:
            dd, dt = dd1 * factor1, dt1 * factor1
            jt[CX, i] += si1 * dd - co1 * dt
            jt[CY, i] += -co1 * dd - si1 * dt
            jt[W, i] += dw1 * factor1
            jt[S, i] += ds1 * factor1
            jt[PHI1, i] = -t1 * dd + d1 * dt
            jt[L1P, i] = dlp1 * factor1
            jt[L1M, i] = dlm1 * factor1
            if p >= 18:
                jt[E1, i] = de1 * factor1
        if in2:
            dd, dt = dd2 * factor2, dt2 * factor2
            jt[CX, i] += si2 * dd - co2 * dt
            jt[CY, i] += -co2 * dd - si2 * dt
            jt[iw2, i] += dw2 * factor2
            jt[S, i] += ds2 * factor2
            jt[PHI2, i] = -t2 * dd + d2 * dt
            jt[L2P, i] = dlp2 * factor2
            jt[L2M, i] = dlm2 * factor2
            if p >= 18:
                jt[E2, i] = de2 * factor2


@numba.njit(**_JIT)
def evaluate(vec, xx, yy, profile, want_jac):
    """``cross.evaluate``: model ``(N,)`` and Jacobian ``(N, p)`` (``(0, p)`` unless
    ``want_jac``)."""
    n, p = xx.shape[0], vec.shape[0]
    model = np.empty(n)
    jt = np.zeros((p, n if want_jac else 1))
    _fill(vec, xx, yy, profile, want_jac, model, jt)
    if not want_jac:
        return model, np.zeros((0, p))
    return model, np.ascontiguousarray(jt.T)


@numba.njit(**_JIT)
def _solve(matrix, rhs):
    """Solve ``matrix x = rhs`` (LU with partial pivoting, as LAPACK gesv); ``ok`` is
    False where numpy raises LinAlgError (an exactly zero pivot)."""
    n = rhs.shape[0]
    lu = matrix.copy()
    x = rhs.copy()
    for k in range(n):
        p = k
        best = abs(lu[k, k])
        for i in range(k + 1, n):
            if abs(lu[i, k]) > best:
                best, p = abs(lu[i, k]), i
        if lu[p, k] == 0.0:
            return x, False
        if p != k:
            for j in range(n):
                lu[k, j], lu[p, j] = lu[p, j], lu[k, j]
            x[k], x[p] = x[p], x[k]
        inv = 1.0 / lu[k, k]
        for i in range(k + 1, n):
            f = lu[i, k] * inv
            if f != 0.0:
                for j in range(k + 1, n):
                    lu[i, j] -= f * lu[k, j]
                x[i] -= f * x[k]
    for k in range(n - 1, -1, -1):
        acc = x[k]
        for j in range(k + 1, n):
            acc -= lu[k, j] * x[j]
        x[k] = acc / lu[k, k]
    return x, True


@numba.njit(**_JIT)
def band_mask(vec, xx, yy, margin):
    """``cross.band_mask``: pixels within ``w_k/2 + margin`` of either bar and as far past
    its tips (``w_2 = W2`` of an extended vector)."""
    n = xx.shape[0]
    mask = np.zeros(n, np.bool_)
    for k in range(2):
        width = vec[W2] if k == 1 and vec.shape[0] > 14 else vec[W]
        half = 0.5 * width + margin
        phi = vec[PHI1 + k]
        c, s = math.cos(phi), math.sin(phi)
        lp, lm = vec[L1P + 2 * k], vec[L1M + 2 * k]
        for i in range(n):
            dx, dy = xx[i] - vec[CX], yy[i] - vec[CY]
            d = -s * dx + c * dy
            t = c * dx + s * dy
            if abs(d) <= half and t >= -lm - margin and t <= lp + margin:
                mask[i] = True
    return mask


@numba.njit(**_JIT)
def select_band(vec, xx, yy, data, margin):
    """The pixels a fit uses: ``band_mask(vec, xx, yy, margin)`` and finite ``data``, as
    compacted ``(xx, yy, data)`` copies."""
    mask = band_mask(vec, xx, yy, margin)
    n = 0
    for i in range(xx.size):
        mask[i] = mask[i] and np.isfinite(data[i])
        n += mask[i]
    sx, sy, sd = np.empty(n), np.empty(n), np.empty(n)
    n = 0
    for i in range(xx.size):
        if mask[i]:
            sx[n], sy[n], sd[n] = xx[i], yy[i], data[i]
            n += 1
    return sx, sy, sd


@numba.njit(**_JIT)
def _distance_to_edge(px, py, ux, uy, hx, hy):
    """``accept.distance_to_edge``: from ``(px, py)`` along unit ``(ux, uy)`` to the
    border of the crop ``|X| <= hx, |Y| <= hy``."""
    distance = np.inf
    if abs(ux) > 1e-9:
        distance = min(distance, (math.copysign(hx, ux) - px) / ux)
    if abs(uy) > 1e-9:
        distance = min(distance, (math.copysign(hy, uy) - py) / uy)
    return distance


@numba.njit(**_JIT)
def arm_figures(vec, xx, yy, data, weights, profile, extent, hx, hy, scale):
    """``accept.arm_figures``: per arm (+u1, -u1, +u2, -u2) a row ``(visible length,
    amplitude, snr)`` of a 14-, 16- or 18-vector, the amplitude weighted by ``weights``
    (N,), or not when it is empty. The sums run over the pixels within ``w_k/2 + 2 s`` of
    bar k's axis and more than ``extent + 2 s`` from the centre along it."""
    p = vec.shape[0]
    weighted = weights.shape[0] > 0
    energy, product, weighted_energy = np.zeros(4), np.zeros(4), np.zeros(4)
    for k in range(2):
        width = vec[W2] if k == 1 and p > 14 else vec[W]
        contrast = vec[C2] if k == 1 and p > 14 else vec[C]
        e = vec[E1 + k] if p >= 18 else 0.0
        near = 0.5 * width + 2 * vec[S]
        phi = vec[PHI1 + k]
        c, s = math.cos(phi), math.sin(phi)
        lp, lm = vec[L1P + 2 * k], vec[L1M + 2 * k]
        for i in range(xx.shape[0]):
            dx, dy = xx[i] - vec[CX], yy[i] - vec[CY]
            d = -s * dx + c * dy
            if abs(d) > near:
                continue
            t = c * dx + s * dy
            if t > extent + 2 * vec[S]:
                arm = 2 * k
            elif -t > extent + 2 * vec[S]:
                arm = 2 * k + 1
            else:
                continue
            signal = _bar_value(d, t, width, vec[S], lp, lm, e, profile) * contrast
            excess = data[i] - (vec[A] + vec[BX] * xx[i] + vec[BY] * yy[i])
            energy[arm] += signal * signal
            if weighted:
                weighted_energy[arm] += weights[i] * signal * signal
                product[arm] += weights[i] * excess * signal
            else:
                product[arm] += excess * signal
    if not weighted:
        weighted_energy = energy
    figures = np.empty((4, 3))
    for arm in range(4):
        k, sign = arm // 2, 1.0 if arm % 2 == 0 else -1.0
        phi = vec[PHI1 + k]
        edge = _distance_to_edge(vec[CX], vec[CY], sign * math.cos(phi), sign * math.sin(phi), hx, hy)
        figures[arm, 0] = min(vec[L1P + arm], edge) - extent
        figures[arm, 1] = product[arm] / weighted_energy[arm] if weighted_energy[arm] > 0 else 0.0
        figures[arm, 2] = math.sqrt(energy[arm]) / scale if scale > 0 else np.inf
    return figures


@numba.njit(**_JIT)
def bar_values(vec, xx, yy, profile):
    """``cross.bar_values``: each bar's value (2, N), 0 outside its band, as :func:`_fill`
    computes them (the same scalars and the same per-pixel function)."""
    n, p = xx.shape[0], vec.shape[0]
    out = np.zeros((2, n))
    sigma = vec[S]
    reach = _REACH * abs(sigma)
    for k in range(2):
        width = vec[W2] if k == 1 and p > 14 else vec[W]
        e = vec[E1 + k] if p >= 18 else 0.0
        co, si = math.cos(vec[PHI1 + k]), math.sin(vec[PHI1 + k])
        lp, lm = vec[L1P + 2 * k], vec[L1M + 2 * k]
        half = 0.5 * abs(width) + reach
        for i in range(n):
            out[k, i] = _one_bar(co, si, lp, lm, width, sigma, e, xx[i] - vec[CX], yy[i] - vec[CY], reach, half,
                                 profile, False)[3]
    return out


@numba.njit(**_JIT)
def centre_covariance_block(hessian):
    """The (x, y) block of ``inv(hessian)`` (two LU solves); NaN where numpy's inv raises
    (a zero pivot)."""
    n = hessian.shape[0]
    block = np.empty((2, 2))
    for j in range(2):
        unit = np.zeros(n)
        unit[j] = 1.0
        column, ok = _solve(hessian, unit)
        if not ok:
            block[:, :] = np.nan
            return block
        block[0, j], block[1, j] = column[0], column[1]
    return block
