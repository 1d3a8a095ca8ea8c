"""The coarse start of the "model" refiner: axes, bars, centre, arms, contrast and plane of
a crop, from a gradient-direction histogram (or a Radon-like line search) and projections
of the crop across each axis (numpy reference; the numba kernels of
:mod:`detector.refine._numba.start` do the same steps).

Convention: pixels
    As :mod:`detector.refine.cross`: crop-local pixel-centre coordinates ``(X, Y)``.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from detector.refine.common import quantile
from detector.refine.cross import BX, BY, CX, CY, L1M, L1P, PHI1, PHI2, A, C, S, W, band_mask, evaluate, overlap_extent
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

#: the coarse start's rejections, by the status code of the compiled kernel
COARSE_REASONS = ("", "crop too small for projections", "no bar in the projections", "degenerate crop")
BIN_VARIANCE = 3.0 / 12.0  # a 2x2-binned pixel is a box of variance 4/12; 1/12 is already in s


def axis_directions(residual: np.ndarray, min_separation_deg: float) -> tuple[float, float]:
    """The two dominant edge directions (radians, image frame) of a crop.

    A histogram over [0, 180) of the direction perpendicular to each pixel's gradient,
    weighted by the squared gradient: its highest peak, and the highest peak at least
    ``min_separation_deg`` away from it.
    """
    gx, gy = gradients(residual)
    axis_deg = (np.degrees(np.arctan2(gy, gx)) + 90.0) % 180.0
    hist = np.bincount(axis_deg.astype(np.intp).ravel() % 180, weights=(gx * gx + gy * gy).ravel(), minlength=180)
    hist = smooth(hist, 2.0, wrap=True)
    first = int(np.argmax(hist))
    distance = np.abs((np.arange(180) - first + 90) % 180 - 90)
    second = int(np.argmax(np.where(distance >= min_separation_deg, hist, -1.0)))
    angles = []
    for k in (first, second):
        left, mid, right = hist[(k - 1) % 180], hist[k], hist[(k + 1) % 180]
        curvature = left - 2 * mid + right
        offset = 0.5 * (left - right) / curvature if curvature < 0 else 0.0
        angles.append(math.radians(k + 0.5 + offset))
    return angles[0], angles[1]


def gradients(residual: np.ndarray):
    """Sobel gradients ``(gx, gy)`` of the crop smoothed by a Gaussian of sigma 1 px."""
    smooth = cv2.GaussianBlur(residual, (0, 0), 1.0)
    return cv2.Sobel(smooth, cv2.CV_64F, 1, 0, ksize=3), cv2.Sobel(smooth, cv2.CV_64F, 0, 1, ksize=3)


@functools.lru_cache(maxsize=None)
def smoothing_kernel(sigma: float) -> np.ndarray:
    """Normalised Gaussian of ``sigma`` samples, ``ceil(3 sigma)`` to each side (cached:
    not to be modified)."""
    radius = int(math.ceil(3 * sigma))
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    kernel /= kernel.sum()
    return kernel


def smooth(values: np.ndarray, sigma: float, wrap: bool = False) -> np.ndarray:
    """Gaussian smoothing of a short 1-D profile (np.convolve: ~6x cheaper than
    scipy.ndimage on ~100 samples, which matters at ~1 ms per marker)."""
    kernel = smoothing_kernel(sigma)
    radius = (kernel.size - 1) // 2
    if wrap:
        return np.convolve(np.concatenate([values[-radius:], values, values[:radius]]), kernel, "valid")
    return np.convolve(values, kernel, "same")


def binned_mean(coord: np.ndarray, values: np.ndarray):
    """Mean of ``values`` in unit bins of ``coord`` (linear splatting).

    Returns ``(means, counts, lo)``: bin ``i`` is centred at ``lo + i``.
    """
    lo = math.floor(coord.min())
    nbins = int(math.ceil(coord.max())) - lo + 1
    pos = coord - lo
    i0 = pos.astype(np.intp)
    f = pos - i0
    sums = np.bincount(i0, (1 - f) * values, nbins + 1) + np.bincount(i0 + 1, f * values, nbins + 1)
    counts = np.bincount(i0, 1 - f, nbins + 1) + np.bincount(i0 + 1, f, nbins + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return sums[:nbins] / counts[:nbins], counts[:nbins], lo


def projection(d: np.ndarray, signal: np.ndarray):
    """Background-free mean of the crop in unit bins across one axis; ``(profile, lo)``."""
    profile, counts, lo = binned_mean(d, signal)
    valid = counts >= 0.3 * counts.max()
    if valid.sum() < 5:
        return None, lo
    return np.where(valid, profile - quantile(profile[valid], 0.5), 0.0), lo


def bar_across(profile: np.ndarray, lo: int):
    """Offset, width and profile kind of the (bright) bar in a projection, or None.

    The offset is the centroid of the peak (the midpoint of two wall lines as well as the
    middle of a bar); the kind is "double_edge" when the peak's middle dips below 75 %
    of its sides.
    """
    heavy = smooth(profile, 2.0)
    k = int(np.argmax(heavy))
    if heavy[k] <= 0:
        return None
    above = heavy >= 0.5 * heavy[k]
    left, right = k, k
    while left > 0 and above[left - 1]:
        left -= 1
    while right < profile.size - 1 and above[right + 1]:
        right += 1
    lo_i, hi_i = max(left - 2, 0), min(right + 2, profile.size - 1)
    weights = np.clip(profile[lo_i : hi_i + 1], 0, None)
    if weights.sum() <= 0:
        return None
    centre = float(np.arange(lo_i, hi_i + 1) @ weights / weights.sum())
    light = smooth(profile[lo_i : hi_i + 1], 0.7)
    c_i = min(max(int(round(centre)) - lo_i, 0), light.size - 1)
    side = min(light[: c_i + 1].max(), light[c_i:].max())
    kind = "double_edge" if light[c_i] < 0.75 * side and right - left >= 3 else "bar"
    # width: the light profile's width at half maximum (the heavy one is broadened by
    # its own smoothing)
    above = np.flatnonzero(light >= 0.5 * light.max())
    return centre + lo, float(max(above[-1] - above[0], 1.0)), kind


def arm_extent(t: np.ndarray, signal: np.ndarray, start: float):
    """Centre-to-tip lengths of the two arms of a bar, from the mean signal in unit bins
    along it: the last bin above 40 % of the bar's level before a gap of 3 bins. Returns
    ``[(length, cut), (length, cut)]`` for the + and - arms; ``cut`` when the arm runs to
    the crop's edge."""
    profile, counts, lo = binned_mean(t, signal)
    present = counts > 0.5
    positions = np.arange(profile.size) + lo
    outside = present & (np.abs(positions) > start + 1)
    threshold = 0.4 * quantile(profile[outside], 0.75) if outside.any() else 0.0
    above = present & (profile >= threshold) & (threshold > 0)
    results = []
    for step in (1, -1):
        last, cut = follow_arm(above, present, int(round(step * start)) - lo, step, 3)
        results.append((abs(last + lo) + 0.5, cut))
    return results


def follow_arm(above: np.ndarray, present: np.ndarray, k: int, step: int, max_gap: int) -> tuple[int, bool]:
    """Walk a bar's binned profile from bin ``k`` in direction ``step`` (+1 / -1): the last
    bin ``above`` its level before ``max_gap`` ``present`` bins below it, and whether the
    walk ran off the profile instead (the arm is cut by the crop). Bins not ``present``
    (no pixels) neither extend the arm nor end it."""
    last, gap = k, 0
    while 0 <= k < above.size:
        if above[k]:
            last, gap = k, 0
        elif present[k]:
            gap += 1
            if gap >= max_gap:
                return last, False
        k += step
    return last, True


def binned_crop(pixels: np.ndarray) -> np.ndarray:
    """2x2 means of the crop (odd last row / column dropped), flattened."""
    h2, w2 = pixels.shape[0] // 2, pixels.shape[1] // 2
    return pixels[: 2 * h2, : 2 * w2].reshape(h2, 2, w2, 2).mean(axis=(1, 3)).ravel()


@functools.lru_cache(maxsize=64)
def grids(h: int, w: int):
    """Crop-local pixel-centre coordinates ``(xx, yy)`` of an ``h x w`` crop (centred:
    reference ``((w - 1) / 2, (h - 1) / 2)``), flattened, and ``(bx, by)`` of its 2x2 bins
    (:func:`binned`). Cached per shape: not to be modified."""
    ref_x, ref_y = (w - 1) / 2.0, (h - 1) / 2.0
    yy, xx = np.mgrid[0:h, 0:w]
    h2, w2 = h // 2, w // 2
    by, bx = np.mgrid[0:h2, 0:w2]
    return (xx.ravel() - ref_x, yy.ravel() - ref_y, 2 * bx.ravel() + 0.5 - ref_x, 2 * by.ravel() + 0.5 - ref_y)


def centred(pixels: np.ndarray, finite: np.ndarray) -> np.ndarray:
    """The crop minus the median of its finite pixels, 0 where not finite."""
    if finite.all():  # speed: no masking
        return pixels - quantile(pixels.ravel(), 0.5)
    return np.where(finite, pixels - quantile(pixels[finite], 0.5), 0.0)


def coarse_start(pixels: np.ndarray, xx: np.ndarray, yy: np.ndarray, finite: np.ndarray, binned,
                 min_separation_deg: float, phis=None):
    """Coarse parameter vector and the profile kind the projections favour, as
    ``(vec, kind)``; or a rejection reason (str, one of :data:`COARSE_REASONS`).

    ``binned``: ``(values, bx, by)``, the 2x2-binned crop and its coordinates; ``phis``:
    the two axis directions, if known (else from the gradient histogram, its peaks at
    least ``min_separation_deg`` apart). The numpy reference of
    :meth:`detector.refine.backend.NumbaBackend.coarse_start`."""
    residual = centred(pixels, finite)
    if phis is None:
        phis = axis_directions(residual, min_separation_deg)
    flat = residual.ravel()
    normals = np.array([[-math.sin(phi), math.cos(phi)] for phi in phis])
    offsets = normals @ np.array([xx, yy])  # (2, N): signed distance across each axis
    projections = [projection(offsets[k], flat) for k in range(2)]
    if any(p is None for p, _ in projections):
        return COARSE_REASONS[1]
    # polarity: the sign of the stronger extremes of the two projections
    polarity = 1.0 if sum(p.max() + p.min() for p, _ in projections) >= 0 else -1.0
    bars = [bar_across(polarity * p, lo) for p, lo in projections]
    if any(b is None for b in bars):
        return COARSE_REASONS[2]
    (off1, _, kind1), (off2, _, kind2) = bars
    centre = np.linalg.solve(normals, [off1, off2])  # the two bar lines meet at the centre
    kind = "double_edge" if kind1 == kind2 == "double_edge" else "bar"
    vec = start_geometry(polarity * flat, xx, yy, phis, offsets, bars, centre)
    # contrast and plane by linear least squares at that geometry, on the binned crop
    values, bx, by = binned
    mask = band_mask(vec, bx, by) & np.isfinite(values)
    vec[C], vec[S] = 1.0, math.sqrt(vec[S] ** 2 + BIN_VARIANCE)
    unit, _ = evaluate(vec, bx[mask], by[mask], kind)
    vec[S] = math.sqrt(vec[S] ** 2 - BIN_VARIANCE)
    design = np.column_stack([unit, np.ones(unit.size), bx[mask], by[mask]])
    try:
        vec[[C, A, BX, BY]] = np.linalg.solve(design.T @ design, design.T @ values[mask])
    except np.linalg.LinAlgError:
        return COARSE_REASONS[3]
    return vec, kind


def start_geometry(signal, xx, yy, phis, offsets, bars, centre) -> np.ndarray:
    """A start vector's geometry (centre, axes, width, blur 1 px, arm lengths; the rest 0)
    from each bar's ``(offset, width, kind)`` across its axis (``offsets``: (2, N) signed
    distances of the pixels across each axis) and the ``centre``; the arms are followed
    along each bar in ``signal`` (bright bars)."""
    cx, cy = centre
    width = 0.5 * (bars[0][1] + bars[1][1])
    vec = np.zeros(14)
    vec[[CX, CY, PHI1, PHI2, W, S]] = cx, cy, phis[0], phis[1], width, 1.0
    start = overlap_extent(phis[0], phis[1], width)
    for k, (off, wid, _) in enumerate(bars):
        band = np.abs(offsets[k] - off) <= 0.5 * wid + 1.5
        t = math.cos(phis[k]) * (xx[band] - cx) + math.sin(phis[k]) * (yy[band] - cy)
        for (length, cut), index in zip(arm_extent(t, signal[band], start), (L1P + 2 * k, L1M + 2 * k)):
            vec[index] = length + 1.0 if cut else length  # an arm cut by the crop reaches past it
    return vec


#: the Radon search's directions: this many, degrees apart (a 60 px bar's peak is ~2 degrees wide)
RADON_COUNT, RADON_STEP_DEG = 180, 1.0
#: those directions, radians (image frame), ``(k + 0.5) RADON_STEP_DEG``
RADON_ANGLES = np.radians((np.arange(RADON_COUNT) + 0.5) * RADON_STEP_DEG)


def radon_sums(v: np.ndarray, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    """Per direction of :data:`RADON_ANGLES` the sums of ``v`` (N,) over the unit bins of
    the across-coordinate ``-sin(phi) x + cos(phi) y`` (rounded to the nearest integer), bin
    ``j`` at ``j - reach``: (RADON_COUNT, 2 reach + 1), ``reach`` the crop's half-diagonal
    plus one. The reference of the compiled
    :func:`detector.refine._numba.start.radon_sums` (the same sums, bit for bit)."""
    across = np.outer(-np.sin(RADON_ANGLES), bx) + np.outer(np.cos(RADON_ANGLES), by)  # (count, N)
    reach = radon_reach(bx, by)
    index = np.rint(across).astype(np.intp) + reach
    nbins = 2 * reach + 1
    return np.bincount((index + nbins * np.arange(RADON_COUNT)[:, None]).ravel(),
                       np.broadcast_to(v, index.shape).ravel(), RADON_COUNT * nbins).reshape(RADON_COUNT, nbins)


def radon_reach(bx: np.ndarray, by: np.ndarray) -> int:
    """:func:`radon_sums`' bins reach: the largest |across-coordinate|, rounded up, plus one."""
    return math.ceil(math.hypot(np.abs(bx).max(), np.abs(by).max())) + 1


def radon_directions(values: np.ndarray, bx: np.ndarray, by: np.ndarray, min_separation_deg: float,
                     sums=radon_sums):
    """The two axis directions (radians, image frame) of the longest straight lines of a
    (binned, positive) image: for every direction (1 degree steps) the sums of
    ``values - median`` along the lines of that direction, in unit bins across it
    (``sums``: :func:`radon_sums` or its compiled twin); a
    direction's score is its largest (lightly smoothed) sum. The top score, and the top
    score at least ``min_separation_deg`` away from it, parabolically refined. Unlike
    the gradient histogram this weighs a line by its length times its contrast, so a
    faint long bar beats short texture segments and the sides of a bright bar."""
    finite = np.isfinite(values)
    v = np.where(finite, values - quantile(values[finite], 0.5), 0.0)
    count, step = RADON_COUNT, RADON_STEP_DEG
    sums = sums(v, bx, by)
    sums = 0.25 * sums[:, :-2] + 0.5 * sums[:, 1:-1] + 0.25 * sums[:, 2:]
    score = smooth(sums.max(axis=1), 1.0, wrap=True)
    first = int(np.argmax(score))
    distance = np.abs((np.arange(count) - first + count // 2) % count - count // 2) * step
    second = int(np.argmax(np.where(distance >= min_separation_deg, score, -np.inf)))
    out = []
    for k in (first, second):
        left, mid, right = score[(k - 1) % count], score[k], score[(k + 1) % count]
        curvature = left - 2 * mid + right
        offset = 0.5 * (left - right) / curvature if curvature < 0 else 0.0
        out.append(math.radians((k + 0.5 + offset) * step))
    return out[0], out[1]


def unsigned_start(pixels, finite, xx, yy, phis, midpoint: bool = False):
    """A start for the relief fit at known axes ``phis``: each bar's line and arm ends from
    the projections of ``|crop - median|``, so that a bar whose visible wall is bright
    beside one whose wall is dark (a tilted view under a ring light) is found as well;
    with ``midpoint``, the centre is the middle of the first bar's extent (its arms are
    equal), for a second bar too faint to place itself (its wall seen edge-on). None
    when a projection holds no bar."""
    flat = np.abs(centred(pixels, finite)).ravel()
    flat = flat - quantile(flat, 0.5)
    normals = np.array([[-math.sin(phi), math.cos(phi)] for phi in phis])
    offsets = normals @ np.array([xx, yy])
    bars = []
    for k in range(2):
        profile, lo = projection(offsets[k], flat)
        bar = None if profile is None else bar_across(profile, lo)
        if bar is None:
            return None
        bars.append(bar)
    try:
        centre = np.linalg.solve(normals, [bars[0][0], bars[1][0]])
    except np.linalg.LinAlgError:
        return None
    if midpoint:
        u = np.array([math.cos(phis[0]), math.sin(phis[0])])
        band = np.abs(offsets[0] - bars[0][0]) <= 0.5 * bars[0][1] + 1.5
        t = u[0] * (xx[band] - centre[0]) + u[1] * (yy[band] - centre[1])
        (plus, _), (minus, _) = arm_extent(t, flat[band], 0.0)
        centre = centre + 0.5 * (plus - minus) * u
    return start_geometry(flat, xx, yy, phis, offsets, bars, centre)
