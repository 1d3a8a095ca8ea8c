"""Compiled kernels of the "model" refiner's coarse start (numba): the steps of
:func:`detector.refine.start.coarse_start` after the image gradients, as loops (the same
formulas, binning and thresholds as the numpy reference, so the two agree to rounding).

Written as plain loops rather than numba's versions of np.partition, np.convolve,
np.clip ...: the same results, and several times less compile time.

Convention: pixels
    As :mod:`detector.refine.cross`: crop-local pixel-centre coordinates ``(X, Y)``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from detector.refine._numba.fit import _JIT, BAR, DOUBLE_EDGE, _solve, band_mask, evaluate
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

CX, CY, PHI1, PHI2, W, S, C, A, BX, BY, L1P, L1M, L2P, L2M = range(14)


@numba.njit(**_JIT)
def binned_mean(coord, values):
    """``start.binned_mean``: means of ``values`` in unit bins of ``coord`` (linear
    splatting); ``(means, counts, lo)``, bin ``i`` centred at ``lo + i``."""
    lo = math.floor(coord.min())
    nbins = int(math.ceil(coord.max())) - lo + 1
    # the lower and upper neighbours' shares summed apart, then added (as the numpy
    # path's two bincounts: the same rounding)
    sums_lo, sums_hi = np.zeros(nbins + 1), np.zeros(nbins + 1)
    counts_lo, counts_hi = np.zeros(nbins + 1), np.zeros(nbins + 1)
    for i in range(coord.shape[0]):
        pos = coord[i] - lo
        i0 = int(pos)
        f = pos - i0
        sums_lo[i0] += (1 - f) * values[i]
        sums_hi[i0 + 1] += f * values[i]
        counts_lo[i0] += 1 - f
        counts_hi[i0 + 1] += f
    means, counts = np.empty(nbins), np.empty(nbins)
    for i in range(nbins):
        counts[i] = counts_lo[i] + counts_hi[i]
        means[i] = (sums_lo[i] + sums_hi[i]) / counts[i]
    return means, counts, lo


@numba.njit(**_JIT)
def _select(values, k):
    """The ``k``-th smallest of ``values`` (quickselect; reorders ``values``): what
    ``np.partition(values, k)[k]`` returns."""
    lo, hi = 0, values.size - 1
    while lo < hi:
        pivot = values[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while values[i] < pivot:
                i += 1
            while values[j] > pivot:
                j -= 1
            if i <= j:
                values[i], values[j] = values[j], values[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return values[k]


@numba.njit(**_JIT)
def _argmax(values):
    """Index of the first largest value (np.argmax, no NaN)."""
    best = 0
    for i in range(1, values.size):
        if values[i] > values[best]:
            best = i
    return best


@numba.njit(**_JIT)
def _convolve(values, kernel, start, size):
    """``np.convolve(values, kernel)[start : start + size]`` (full convolution)."""
    out = np.zeros(size)
    for o in range(size):
        full = start + o  # index into the full convolution
        acc = 0.0
        for j in range(max(0, full - values.size + 1), min(kernel.size, full + 1)):
            acc += values[full - j] * kernel[j]
        out[o] = acc
    return out


@numba.njit(**_JIT)
def _smooth(values, kernel, wrap):
    """``start.smooth`` with its (normalised, symmetric) ``kernel``: np.convolve
    "same" (the output as long as the longer input, centred), or circular (``wrap``)."""
    radius = (kernel.size - 1) // 2
    if wrap:
        n = values.size
        padded = np.empty(n + 2 * radius)
        for i in range(n + 2 * radius):
            padded[i] = values[(i - radius) % n]
        return _convolve(padded, kernel, 2 * radius, n)
    start = (min(values.size, kernel.size) - 1) // 2
    return _convolve(values, kernel, start, max(values.size, kernel.size))


@numba.njit(**_JIT)
def axis_directions(angle, gx, gy, kernel, min_separation_deg):
    """The histogram part of ``start.axis_directions``, from the Sobel gradients ``gx,
    gy`` (flattened) of the smoothed crop and their direction ``angle = arctan2(gy, gx)``
    (numpy's is ~5x faster than a libm call per pixel): the two axis directions
    (radians)."""
    hist = np.zeros(180)
    for i in range(gx.size):
        # (degrees + 90) % 180 as numpy's float remainder, exactly (fmod is exact here)
        axis_deg = angle[i] * (180.0 / math.pi) + 90.0
        if axis_deg < 0.0:
            axis_deg += 180.0
        elif axis_deg >= 180.0:
            axis_deg -= 180.0
        hist[int(axis_deg) % 180] += gx[i] * gx[i] + gy[i] * gy[i]
    hist = _smooth(hist, kernel, True)
    first = _argmax(hist)
    second, best = 0, -np.inf
    for k in range(180):
        distance = abs((k - first + 90) % 180 - 90)
        value = hist[k] if distance >= min_separation_deg else -1.0
        if value > best:
            second, best = k, value
    angles = np.empty(2)
    for j in range(2):
        k = first if j == 0 else second
        left, mid, right = hist[(k - 1) % 180], hist[k], hist[(k + 1) % 180]
        curvature = left - 2 * mid + right
        offset = 0.5 * (left - right) / curvature if curvature < 0 else 0.0
        angles[j] = math.radians(k + 0.5 + offset)
    return angles


@numba.njit(**_JIT)
def _projection(d, signal):
    """``start.projection``: ``(ok, profile, lo)``."""
    profile, counts, lo = binned_mean(d, signal)
    most = 0.0
    for i in range(counts.size):
        most = max(most, counts[i])
    valid = np.zeros(counts.size, np.bool_)
    kept = np.empty(counts.size)
    n = 0
    for i in range(counts.size):
        if counts[i] >= 0.3 * most:
            valid[i] = True
            kept[n] = profile[i]
            n += 1
    if n < 5:
        return False, profile, lo
    median = _select(kept[:n], min(int(0.5 * n), n - 1))
    out = np.zeros(profile.size)
    for i in range(profile.size):
        if valid[i]:
            out[i] = profile[i] - median
    return True, out, lo


@numba.njit(**_JIT)
def _bar_across(profile, lo, heavy_kernel, light_kernel):
    """``start.bar_across``: ``(ok, offset, width, double_edge)``."""
    heavy = _smooth(profile, heavy_kernel, False)
    k = _argmax(heavy)
    if heavy[k] <= 0:
        return False, 0.0, 0.0, False
    level = 0.5 * heavy[k]
    left, right = k, k
    while left > 0 and heavy[left - 1] >= level:
        left -= 1
    while right < profile.size - 1 and heavy[right + 1] >= level:
        right += 1
    lo_i, hi_i = max(left - 2, 0), min(right + 2, profile.size - 1)
    total, moment = 0.0, 0.0
    for i in range(lo_i, hi_i + 1):
        weight = max(profile[i], 0.0)
        total += weight
        moment += i * weight
    if total <= 0:
        return False, 0.0, 0.0, False
    centre = moment / total
    light = _smooth(profile[lo_i : hi_i + 1], light_kernel, False)
    c_i = min(max(int(round(centre)) - lo_i, 0), light.size - 1)
    left_max, right_max, top = -np.inf, -np.inf, -np.inf
    for i in range(light.size):
        if i <= c_i:
            left_max = max(left_max, light[i])
        if i >= c_i:
            right_max = max(right_max, light[i])
        top = max(top, light[i])
    side = min(left_max, right_max)
    double_edge = light[c_i] < 0.75 * side and right - left >= 3
    first, last = -1, -1
    for i in range(light.size):
        if light[i] >= 0.5 * top:
            if first < 0:
                first = i
            last = i
    return True, centre + lo, max(float(last - first), 1.0), double_edge


@numba.njit(**_JIT)
def _arm_extent(t, signal, start):
    """``start.arm_extent``: lengths ``(l+, l-)`` and whether each is cut by the crop."""
    profile, counts, lo = binned_mean(t, signal)
    kept = np.empty(profile.size)
    n = 0
    for i in range(profile.size):
        if counts[i] > 0.5 and abs(i + lo) > start + 1:
            kept[n] = profile[i]
            n += 1
    threshold = 0.4 * _select(kept[:n], min(int(0.75 * n), n - 1)) if n > 0 else 0.0
    lengths, cuts = np.zeros(2), np.zeros(2, np.bool_)
    for j in range(2):
        step = 1 if j == 0 else -1
        k = int(round(step * start)) - lo
        last, gap, cut = k, 0, True
        while 0 <= k < profile.size:
            present = counts[k] > 0.5
            if present and profile[k] >= threshold and threshold > 0:
                last, gap = k, 0
            elif present:
                gap += 1
                if gap >= 3:
                    cut = False
                    break
            k += step
        lengths[j], cuts[j] = abs(last + lo) + 0.5, cut
    return lengths, cuts


@numba.njit(**_JIT)
def overlap_extent(phi1, phi2, w):
    """``cross.overlap_extent``."""
    delta = phi2 - phi1
    return 0.5 * w * (1.0 + abs(math.cos(delta))) / max(abs(math.sin(delta)), 1e-6)


@numba.njit(**_JIT)
def _solve2(m00, m01, m10, m11, r0, r1):
    """2x2 solve (partial pivoting, as _solve)."""
    if abs(m10) > abs(m00):
        m00, m01, r0, m10, m11, r1 = m10, m11, r1, m00, m01, r0
    f = m10 / m00
    x1 = (r1 - f * r0) / (m11 - f * m01)
    return (r0 - m01 * x1) / m00, x1


@numba.njit(**_JIT)
def coarse_start(flat, phis, xx, yy, values, bx, by, heavy_kernel, light_kernel, bin_variance):
    """``start.coarse_start`` after the axis directions ``phis``: ``(status, vec,
    double_edge)``; status 0 ok, 1 "crop too small for projections", 2 "no bar in the
    projections", 3 "degenerate crop". ``flat``: the residual crop, flattened; ``values,
    bx, by``: the 2x2-binned crop and its coordinates."""
    vec = np.zeros(14)
    n = xx.size
    nx0, ny0, nx1, ny1 = -math.sin(phis[0]), math.cos(phis[0]), -math.sin(phis[1]), math.cos(phis[1])
    offsets = np.empty((2, n))
    for i in range(n):
        offsets[0, i] = nx0 * xx[i] + ny0 * yy[i]
        offsets[1, i] = nx1 * xx[i] + ny1 * yy[i]
    ok1, p1, lo1 = _projection(offsets[0], flat)
    ok2, p2, lo2 = _projection(offsets[1], flat)
    if not (ok1 and ok2):
        return 1, vec, False
    polarity = 1.0 if (p1.max() + p1.min()) + (p2.max() + p2.min()) >= 0 else -1.0
    ok1, off1, w1, de1 = _bar_across(polarity * p1, lo1, heavy_kernel, light_kernel)
    ok2, off2, w2, de2 = _bar_across(polarity * p2, lo2, heavy_kernel, light_kernel)
    if not (ok1 and ok2):
        return 2, vec, False
    cx, cy = _solve2(nx0, ny0, nx1, ny1, off1, off2)  # the two bar lines meet at the centre
    double_edge = de1 and de2
    width = 0.5 * (w1 + w2)
    vec[CX], vec[CY], vec[PHI1], vec[PHI2], vec[W], vec[S] = cx, cy, phis[0], phis[1], width, 1.0
    start = overlap_extent(phis[0], phis[1], width)
    t, signal = np.empty(n), np.empty(n)
    for k in range(2):
        off, wid = (off1, w1) if k == 0 else (off2, w2)
        c, s = math.cos(phis[k]), math.sin(phis[k])
        m = 0
        for i in range(n):
            if abs(offsets[k, i] - off) <= 0.5 * wid + 1.5:
                t[m] = c * (xx[i] - cx) + s * (yy[i] - cy)
                signal[m] = polarity * flat[i]
                m += 1
        lengths, cuts = _arm_extent(t[:m], signal[:m], start)
        for j in range(2):
            vec[L1P + 2 * k + j] = lengths[j] + 1.0 if cuts[j] else lengths[j]  # cut arms reach past the crop
    # contrast and plane by linear least squares at that geometry, on the binned crop
    mask = band_mask(vec, bx, by, 4.0 * vec[S] + 2.5)
    m = 0
    for i in range(bx.size):
        if mask[i] and np.isfinite(values[i]):
            m += 1
    sx, sy, sv = np.empty(m), np.empty(m), np.empty(m)
    m = 0
    for i in range(bx.size):
        if mask[i] and np.isfinite(values[i]):
            sx[m], sy[m], sv[m] = bx[i], by[i], values[i]
            m += 1
    vec[C], vec[S] = 1.0, math.sqrt(vec[S] ** 2 + bin_variance)
    unit, _ = evaluate(vec, sx, sy, DOUBLE_EDGE if double_edge else BAR, False)
    vec[S] = math.sqrt(vec[S] ** 2 - bin_variance)
    design = np.zeros((4, 4))
    rhs = np.zeros(4)
    row = np.empty(4)
    for i in range(m):
        row[0], row[1], row[2], row[3] = unit[i], 1.0, sx[i], sy[i]
        for a in range(4):
            rhs[a] += row[a] * sv[i]
            for b in range(4):
                design[a, b] += row[a] * row[b]
    solution, ok = _solve(design, rhs)
    if not ok:
        return 3, vec, double_edge
    vec[C], vec[A], vec[BX], vec[BY] = solution[0], solution[1], solution[2], solution[3]
    return 0, vec, double_edge


@numba.njit(**_JIT)
def radon_sums(v, bx, by, sines, cosines, reach):
    """:func:`detector.refine.start.radon_sums` as one loop (no (count, N) arrays): ``sines``,
    ``cosines`` of its directions, ``reach`` its :func:`~detector.refine.start.radon_reach`.
    Each sum is accumulated in the reference's order (its bincount's), from the same
    products, so the two agree bit for bit."""
    count, n = sines.size, v.size
    nbins = 2 * reach + 1
    out = np.zeros((count, nbins))
    for k in range(count):
        minus_sin, cos = -sines[k], cosines[k]
        for i in range(n):
            out[k, int(np.rint(minus_sin * bx[i] + cos * by[i])) + reach] += v[i]
    return out
