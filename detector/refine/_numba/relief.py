"""Compiled kernel of the relief model (numba): :meth:`detector.refine.relief_model._Relief._columns`
written as one loop over the band's pixels.

The numpy path (forward-mode duals on arrays, :mod:`detector.refine._dual`) spends its
time in ~150 array operations per evaluation and in the normal CDF of every pixel for
every edge; here each pixel's 20 design-matrix columns and their derivatives by the
``P`` nonlinear parameters are formed in registers-sized work arrays, edges more than 9
blur widths away skip the transcendental functions (:func:`detector.refine._numba.fit._gauss_cdf`),
and the Jacobian's two sums over pixels (``dM_k c`` and ``dM_k^T r``) are accumulated on
the way, so the (P, 20, n) derivative array is never stored. The arithmetic is the numpy
path's (same edges, same products, in the same order up to the grouping of the edges'
offsets); ``tests/detector/refine/test_relief.py`` checks the two agree to 1e-9.

Every edge of a bar is an argument ``z = sign * u + offset`` of the normal CDF, ``u`` the
pixel's coordinate along (``t``) or across (``d``) the bar, ``offset`` pixel-independent:
the caller passes the offsets and their derivatives by the parameters (computed by the
numpy path's own geometry code on scalar duals), so this kernel knows only the fixed
order of the edges (:data:`EDGES`) and that ``cx, cy, phi1, phi2, s`` are parameters 0-4.

``cache=True`` as :mod:`detector.refine._numba`: compiled once per machine and version of
this file (measured 15 s on one core of a loaded machine), then loaded from the cache.

Convention: pixels
    As :mod:`detector.refine.relief_model`: crop-local pixel-centre coordinates ``(X, Y)``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from detector.refine._numba.fit import _gauss_cdf
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

_JIT = dict(cache=True, nogil=True, error_model="numpy")
#: the relief model's nonlinear parameters, with a view (cx, cy, phi1, phi2, s, four arms) or
#: without (cx, cy, phi1, phi2, s, two arms, px, py): a compile-time constant, so that the
#: loops over them are unrolled (the derivative call 0.72 -> 0.59 ms on 2018 pixels)
N_PAR = 9
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)

#: per bar, the edges ``(on t (1) or d (0), sign)`` in the order of the offsets the caller
#: passes: 0 t + lm, 1 t - lp, 2 d + half, 3 d - half, 4 d - half - e+, 5 d + half + e-,
#: 6 -(d + half + e-), 7 d - half - draft - b, 8 d - half - 2b, 9 d + half - 2b,
#: 10 d + half + draft - b, 11 t - lp - f+, 12 t + lm + f- (each edge once: the top face's
#: edges are also the walls' inner edges, the arm ends the caps' inner edges)
EDGES = ((1, 1.0), (1, 1.0), (0, 1.0), (0, 1.0), (0, 1.0), (0, 1.0), (0, -1.0), (0, 1.0), (0, 1.0), (0, 1.0),
         (0, 1.0), (1, 1.0), (1, 1.0))
N_EDGES = len(EDGES)
_ON_T = np.array([e[0] for e in EDGES], dtype=np.int64)
_SIGN = np.array([e[1] for e in EDGES])
# per bar quantities in the work arrays: the bar's factors, then its top face times along
ALONG, TOP, WALLP, WALLM, HALOP, HALOM, MIRP, MIRM, CAPP, CAPM, TOPALONG = range(11)
#: the blurred boxes ``Phi(first) - Phi(second)``: (quantity, first edge, second edge)
BOXES = ((ALONG, 0, 1), (TOP, 2, 3), (WALLP, 3, 4), (WALLM, 5, 2), (MIRP, 7, 8), (MIRM, 9, 10), (CAPP, 1, 11),
         (CAPM, 12, 0))
HALO_EDGES = (4, 6)  # the halos' arguments x: beyond the + wall's outer edge, beyond the - wall's


@numba.njit(**_JIT)
def relief_columns(xx, yy, cx, cy, phis, s, offsets, d_offsets, heights, d_heights, mirrors, derivatives,
                   coef, residual, weights, diag_column, m_out, dm_coef, dm_r, d_diag):
    """The design matrix (and, with ``derivatives``, the Jacobian's sums) at one parameter point.

    Parameters
    ----------
    xx, yy : (n,) pixel coordinates; cx, cy, s : floats; phis : (2,) the axes.
    offsets : (2, N_EDGES) per bar the edges' offsets (:data:`EDGES`); d_offsets : (2,
        N_EDGES, P) their derivatives by the parameters.
    heights, d_heights : (2,), (2, P): the halo's wall height per bar and its derivatives.
    mirrors : (2, 2) bool: per bar whether the + and - mirror strips are shown.
    derivatives : bool; the rest is read only with it. The fitted design matrix is
        ``B`` blocks of these 20 columns, block ``b``'s row ``i`` scaled by a factor
        ``F_ib`` (1 for one image; a mosaic's pixel's Stokes factors, B = 3,
        :class:`~detector.refine.relief_model._Relief`):
        coef (n, 20) each pixel's ``sum_b F_ib c_b`` of the amplitudes ``c``; residual (n,
        B) ``F_ib r_i``; weights (n, B) ``F_ib^2``.
    m_out : (n, 20) out: the design matrix. With ``derivatives``, also (all out):
        dm_coef (n, P) ``dM_k c``; dm_r (B, P, 20) ``dM_k^T r`` per block; d_diag (B, P,
        20) the derivatives of the gram matrix's diagonal ``sum_i F_ib^2 M_ic^2`` at
        ``diag_column``, zeros elsewhere (the caller needs one: accumulating all 20 B was a
        third of the kernel's time).
    """
    n = xx.size
    n_par = N_PAR  # d_offsets.shape[2], checked by the caller
    n_blocks = residual.shape[1]
    acc_r = np.zeros((n_blocks, 20, n_par))  # dM_k^T r and d diag, accumulated here (in cache), stored at the end
    acc_diag = np.zeros(n_par)
    diag_b, diag_c = (diag_column // 20, diag_column % 20) if 0 <= diag_column < 20 * n_blocks else (-1, -1)
    ux = np.array([math.cos(phis[0]), math.cos(phis[1])])
    uy = np.array([math.sin(phis[0]), math.sin(phis[1])])
    ev = np.empty((2, N_EDGES))  # Phi(z / s)
    eg = np.zeros((2, N_EDGES, n_par))  # its derivatives
    xv = np.empty(2)  # halo+ / halo- argument (the edge's z)
    qv = np.empty((2, 11))
    qg = np.zeros((2, 11, n_par))
    cv = np.empty(20)
    cg = np.zeros((20, n_par))
    gu = np.zeros((2, n_par))  # derivatives of t and of d
    inv_s = 1.0 / s
    for i in range(n):
        dx = xx[i] - cx
        dy = yy[i] - cy
        for j in range(2):
            t = dx * ux[j] + dy * uy[j]
            d = -dx * uy[j] + dy * ux[j]
            if derivatives:
                gu[:] = 0.0
                gu[1, 0], gu[1, 1], gu[1, 2 + j] = -ux[j], -uy[j], d  # t
                gu[0, 0], gu[0, 1], gu[0, 2 + j] = uy[j], -ux[j], -t  # d
            for e in range(N_EDGES):
                if (e == 7 or e == 8) and not mirrors[j, 0] or (e == 9 or e == 10) and not mirrors[j, 1]:
                    continue  # a hidden mirror strip's edges
                if e == 6:  # Phi(-(d + half + e-)) as 1 - Phi(d + half + e-), edge 5 (as the numpy path)
                    xv[1] = -(d + offsets[j, 5])
                    ev[j, 6] = 1.0 - ev[j, 5]
                    if derivatives:
                        for k in range(n_par):
                            eg[j, 6, k] = -eg[j, 5, k]
                    continue
                u = t if _ON_T[e] == 1 else d
                z = _SIGN[e] * u + offsets[j, e]
                w = z * inv_s
                g, cdf = _gauss_cdf(w)
                ev[j, e] = cdf
                if e == 4:
                    xv[0] = z
                if derivatives:
                    if g == 0.0:  # beyond the tail (see _gauss_cdf): no derivative
                        for k in range(n_par):
                            eg[j, e, k] = 0.0
                        continue
                    pdf = g * _INV_SQRT_2PI * inv_s
                    row = _ON_T[e]
                    for k in range(n_par):
                        eg[j, e, k] = pdf * (_SIGN[e] * gu[row, k] + d_offsets[j, e, k])
                    eg[j, e, 4] -= pdf * w
            # boxes: along, top, walls, mirrors, cap edges
            for quantity, first, second in BOXES:
                shown = True
                if quantity == MIRP:
                    shown = mirrors[j, 0]
                elif quantity == MIRM:
                    shown = mirrors[j, 1]
                if shown:
                    qv[j, quantity] = ev[j, first] - ev[j, second]
                    if derivatives:
                        for k in range(n_par):
                            qg[j, quantity, k] = eg[j, first, k] - eg[j, second, k]
                else:
                    qv[j, quantity] = 0.0
                    if derivatives:
                        qg[j, quantity, :] = 0.0
            # halos: Phi(x / s) (1 - xp / sqrt(xp^2 + H^2)), xp = max(x, 0)
            height = heights[j]
            for side in range(2):
                x = xv[side]
                xp = max(x, 0.0)
                root = math.sqrt(xp * xp + height * height)
                halo = 1.0 - xp / root
                e = HALO_EDGES[side]
                quantity = HALOP + side
                qv[j, quantity] = ev[j, e] * halo
                if derivatives:
                    cube = root * root * root
                    dh_dx = -height * height / cube if x > 0.0 else 0.0
                    dh_dh = xp * height / cube
                    for k in range(n_par):
                        dx_k = _SIGN[e] * gu[0, k] + d_offsets[j, e, k]
                        qg[j, quantity, k] = (eg[j, e, k] * halo
                                              + ev[j, e] * (dh_dx * dx_k + dh_dh * d_heights[j, k]))
            # caps times the top face; the top face times along
            top = qv[j, TOP]
            along = qv[j, ALONG]
            for quantity in (CAPP, CAPM):
                value = qv[j, quantity]
                qv[j, quantity] = value * top
                if derivatives:
                    for k in range(n_par):
                        qg[j, quantity, k] = qg[j, quantity, k] * top + value * qg[j, TOP, k]
            qv[j, TOPALONG] = top * along
            if derivatives:
                for k in range(n_par):
                    qg[j, TOPALONG, k] = qg[j, TOP, k] * along + top * qg[j, ALONG, k]
        # the columns, in the order of relief_model.LINEAR_NAMES
        t0, t1 = qv[0, TOPALONG], qv[1, TOPALONG]
        cv[0], cv[1], cv[2] = 1.0, dx, dy
        cv[3] = t0 + t1 - t0 * t1
        if derivatives:
            cg[0:3, :] = 0.0
            cg[1, 0] = -1.0
            cg[2, 1] = -1.0
            for k in range(n_par):
                cg[3, k] = qg[0, TOPALONG, k] * (1.0 - t1) + qg[1, TOPALONG, k] * (1.0 - t0)
        for j in range(2):
            hide = 1.0 - qv[1 - j, TOPALONG]
            along = qv[j, ALONG]
            # walls (4 + 2j), halos (12 + 2j), mirrors (16 + 2j): (feature * along) * (1 - other top)
            for quantity, column in ((WALLP, 4 + 2 * j), (WALLM, 5 + 2 * j), (HALOP, 12 + 2 * j),
                                     (HALOM, 13 + 2 * j), (MIRP, 16 + 2 * j), (MIRM, 17 + 2 * j)):
                feature = qv[j, quantity] * along
                cv[column] = feature * hide
                if derivatives:
                    for k in range(n_par):
                        d_feature = qg[j, quantity, k] * along + qv[j, quantity] * qg[j, ALONG, k]
                        cg[column, k] = d_feature * hide - feature * qg[1 - j, TOPALONG, k]
            cv[8 + 2 * j] = qv[j, CAPP]
            cv[9 + 2 * j] = qv[j, CAPM]
            if derivatives:
                for k in range(n_par):
                    cg[8 + 2 * j, k] = qg[j, CAPP, k]
                    cg[9 + 2 * j, k] = qg[j, CAPM, k]
        for c in range(20):
            m_out[i, c] = cv[c]
        if derivatives:
            for k in range(n_par):
                dm_coef[i, k] = 0.0
            for c in range(20):
                if cv[c] == 0.0:  # a column of zeros here whose derivatives vanish adds nothing
                    live = False
                    for k in range(n_par):
                        if cg[c, k] != 0.0:
                            live = True
                            break
                    if not live:
                        continue
                a = coef[i, c]
                for k in range(n_par):
                    dm_coef[i, k] += a * cg[c, k]
                for b in range(n_blocks):
                    r = residual[i, b]
                    for k in range(n_par):
                        acc_r[b, c, k] += cg[c, k] * r
                if c == diag_c:
                    two_m = 2.0 * cv[c] * weights[i, diag_b]
                    for k in range(n_par):
                        acc_diag[k] += two_m * cg[c, k]
    if derivatives:
        for b in range(n_blocks):
            for c in range(20):
                for k in range(n_par):
                    dm_r[b, k, c] = acc_r[b, c, k]
                    d_diag[b, k, c] = acc_diag[k] if (b == diag_b and c == diag_c) else 0.0


@numba.njit(**_JIT)
def expand_and_project(m, factors, index, weights, root_w, w_sum, grouped, out):
    """``out = T (blocks of m times factors)``: :meth:`detector.refine.pixel_map.PixelMap.apply`
    of the fitted design matrix ``out[i, b k + c] = factors[i, b] m[i, c]`` (``m`` (n, k),
    ``factors`` (n, B); ones (n, 1) for a plain matrix), its group's weighted mean taken away
    (``index`` (n,) each pixel's group, ``w_sum`` (G,) the groups' weight sums; when
    ``grouped``), then times ``root_w``. Two passes over the pixels; numpy's way (a gather by
    a padded group table, the block product and the spread) copies the (n, B k) matrix five
    times, ~9 ms of a mosaic fit's ~18 ms per evaluation."""
    n, k = m.shape
    n_blocks = factors.shape[1]
    width = n_blocks * k
    sums = np.zeros((w_sum.shape[0] if grouped else 0, width))
    if grouped:
        for i in range(n):
            g = index[i]
            for b in range(n_blocks):
                fw = factors[i, b] * weights[i]
                for c in range(k):
                    sums[g, b * k + c] += fw * m[i, c]
        for g in range(sums.shape[0]):
            inv = 1.0 / w_sum[g]
            for j in range(width):
                sums[g, j] *= inv
    for i in range(n):
        g = index[i]
        rw = root_w[i]
        for b in range(n_blocks):
            f = factors[i, b]
            for c in range(k):
                v = f * m[i, c]
                if grouped:
                    v -= sums[g, b * k + c]
                out[i, b * k + c] = rw * v


@numba.njit(**_JIT)
def bar_grid_costs(dd, tt, values, half, height, s, lo_shifts, hi_shifts, plus_index, minus_index, delta_lo,
                   delta_hi, shown, max_cond):
    """The start's grid search across one bar (:func:`detector.refine.relief_start.bar_offsets_grid`,
    whose numpy code is the reference): per candidate ``(b, k)`` (a base offset, a top-axis
    offset ``delta_k``) the least-squares cost of the bar's 1-D model on the pixels ``(dd,
    tt, values)`` (n,): a plane ``1, z, t`` (``z = d - delta_k``), the walls shown, the
    two halos. As :func:`detector.refine.relief_start.least_squares_costs`: the normal equations
    where the gram matrix's condition number is at most ``max_cond``, else ``lstsq`` (rcond
    1e-10); the residual formed explicitly. Returns (B, K) costs.

    Every edge is ``Phi((d - u - half) / s)`` or ``Phi((d - v + half) / s)`` for a shift ``u``
    of ``lo_shifts`` (U,) or ``v`` of ``hi_shifts`` (V,): the top face's edges at ``u = v =
    delta_k`` (``delta_lo``, ``delta_hi`` (K,) the indices there), the + wall's outer edge at ``u = delta_k +
    e+`` (``plus_index`` (B, K) into ``lo_shifts``), the - wall's at ``v = delta_k - e-``
    (``minus_index`` into ``hi_shifts``); ``shown`` (B, 2) whether each wall is (its reach
    > 0). The candidates share few shifts (from the image alone 25 base offsets x 33 offsets
    on one 0.25-px grid: ~90 of them), so each edge's normal CDF is computed once per shift
    and pixel, not once per candidate: the numpy code took ~50 ms per marker there.
    """
    n = dd.size
    n_b, n_k = plus_index.shape
    inv_s = 1.0 / s
    lo = np.empty((lo_shifts.size, n))
    for u in range(lo_shifts.size):
        for i in range(n):
            lo[u, i] = _gauss_cdf((dd[i] - lo_shifts[u] - half) * inv_s)[1]
    hi = np.empty((hi_shifts.size, n))
    for v in range(hi_shifts.size):
        for i in range(n):
            hi[v, i] = _gauss_cdf((dd[i] - hi_shifts[v] + half) * inv_s)[1]
    costs = np.empty((n_b, n_k))
    rows = np.empty((7, n))  # the candidate's columns, as rows (contiguous for the products)
    for k in range(n_k):
        top_lo, top_hi = delta_lo[k], delta_hi[k]
        for b in range(n_b):
            up, vm = plus_index[b, k], minus_index[b, k]
            width = 5 + (1 if shown[b, 0] else 0) + (1 if shown[b, 1] else 0)
            for i in range(n):
                out_plus = dd[i] - lo_shifts[up] - half  # beyond the + wall's outer edge: > 0
                out_minus = -(dd[i] - hi_shifts[vm] + half)  # beyond the - wall's: > 0
                c_plus, c_minus = lo[up, i], hi[vm, i]
                rows[0, i] = 1.0
                rows[1, i] = dd[i] - lo_shifts[top_lo]
                rows[2, i] = tt[i]
                c = 3
                if shown[b, 0]:
                    rows[c, i] = lo[top_lo, i] - c_plus
                    c += 1
                if shown[b, 1]:
                    rows[c, i] = c_minus - hi[top_hi, i]
                    c += 1
                xp = max(out_plus, 0.0)
                rows[c, i] = c_plus * (1.0 - xp / math.sqrt(xp * xp + height * height))
                xm = max(out_minus, 0.0)
                rows[c + 1, i] = (1.0 - c_minus) * (1.0 - xm / math.sqrt(xm * xm + height * height))
            a = rows[:width]
            gram = a @ a.T
            eig = np.linalg.eigvalsh(gram)
            if eig[0] > 0 and eig[-1] <= max_cond * eig[0]:
                coef = np.linalg.solve(gram, a @ values)
            else:
                coef = np.linalg.lstsq(a.T.copy(), values, 1e-10)[0]
            fitted = coef @ a
            cost = 0.0
            for i in range(n):
                r = values[i] - fitted[i]
                cost += r * r
            costs[b, k] = cost
    return costs
