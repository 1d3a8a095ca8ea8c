"""The parametric cross of the "model" refiner: two blurred bars on a background plane.

Two finite bars (axes through one centre, two free directions) whose profile across the
axis is a blurred box (``"bar"``: filled bar, bright or dark) or two Gaussian lines at
+-w/2 (``"double_edge"``: the bright wall lines a molded cross shows in DoLP), and whose
profile along the axis is a blurred box from ``-L-`` to ``+L+`` (one length per arm), on
a background plane:

    I(X, Y) = a + bx X + by Y + C1 B1 + C2 B2 - (C1 + C2) / 2 B1 B2

``s`` is the standard deviation of one Gaussian standing for the optics blur **and** the
pixel's area (a unit box has variance 1/12 along any direction, so for area-sampled
pixels ``s^2 = blur^2 + 1/12``): one erf per edge and pixel instead of a supersampled
integral.

One model, three parameter vectors (the smaller ones are the larger one's tied cases):

- 14 (:data:`PARAM_NAMES`, the plain cross): ``cx, cy`` centre; ``phi1, phi2`` axis
  directions, radians, image frame (y down: direction ``(cos phi, sin phi)``, so
  ``phi = -theta`` of the angle Convention); ``w`` bar width (double_edge: distance
  between the wall lines); ``s`` blur sigma; ``C`` signed contrast; ``a, bx, by``
  background plane; ``l1p, l1m, l2p, l2m`` arm lengths from the centre along +u1, -u1,
  +u2, -u2. Both bars share ``C`` and ``w``: the bars combine as their union
  ``C (B1 + B2 - B1 B2)``;
- 16 (+ ``C2, W2``): the second bar's own contrast and width;
- 18 (+ ``E1, E2``, "double_edge"): each bar's wall-line asymmetry: the line at
  ``d = -w/2`` weighs ``1 - e``, the one at ``+w/2`` ``1 + e``.

:mod:`detector.crlb` computes the Cramer-Rao bound of the same model; the numba kernels
(:mod:`detector.refine._numba.fit`) evaluate it the same way, to rounding.

Convention: pixels
    From :mod:`moldsim.conventions`: x right, y down, integer = pixel centre; ``X, Y``
    are pixel-centre coordinates minus a reference point chosen by the caller.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ndtr

from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

PARAM_NAMES = ("cx", "cy", "phi1", "phi2", "w", "s", "C", "a", "bx", "by", "l1p", "l1m", "l2p", "l2m")
CX, CY, PHI1, PHI2, W, S, C, A, BX, BY, L1P, L1M, L2P, L2M = range(14)
#: the extended vector: the second bar's own contrast and width, and ("double_edge")
#: each bar's wall-line asymmetry
EXTENDED_NAMES = PARAM_NAMES + ("C2", "W2", "E1", "E2")
C2, W2, E1, E2 = 14, 15, 16, 17
EXTENDED_SIZE = {"bar": 16, "double_edge": 18}
ARMS = (L1P, L1M, L2P, L2M)
PROFILES = ("bar", "double_edge")
PIXEL_AREA_VARIANCE = 1.0 / 12.0  # variance of a unit box, per axis
MAX_ASYMMETRY = 0.6  # largest wall-line asymmetry |E| (_numba/fit.py has it too)
_REACH = 7.0  # in sigmas: beyond it the profiles are 0 (or 1) to 1e-11, so they are skipped
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def _bar(d, t, w, s, lp, lm, e, profile, jacobian):
    """One bar on the pixels of its band: value and derivatives w.r.t. (d, t, w, s, lp,
    lm, e); ``e`` the wall-line asymmetry ("double_edge"; "bar" ignores it).

    Rows of ``z`` (standardised distances): the two long edges (``"bar"``) or wall lines
    (``"double_edge"``) at ``d = -+w/2``, then the two tips at ``t = -lm`` and ``t = +lp``;
    stacked so that each transcendental function is one call (speed).
    """
    inv_s = 1.0 / s
    z = np.stack([d + 0.5 * w, d - 0.5 * w, t + lm, t - lp]) * inv_s
    gauss = np.exp(-0.5 * z * z)
    if profile == "bar":
        cdf = ndtr(z)
        across, along = cdf[0] - cdf[1], cdf[2] - cdf[3]
    else:
        cdf = ndtr(z[2:])
        lo, hi = 1.0 - e, 1.0 + e
        across, along = lo * gauss[0] + hi * gauss[1], cdf[0] - cdf[1]
    if not jacobian:
        return across * along, None
    pdf = gauss[2:] * _INV_SQRT_2PI  # the tips
    zpdf = z[2:] * pdf
    if profile == "bar":
        edge = gauss[:2] * _INV_SQRT_2PI
        zedge = z[:2] * edge
        d_across, w_across, s_across = (edge[0] - edge[1]) * inv_s, 0.5 * (edge[0] + edge[1]) * inv_s, \
            (zedge[1] - zedge[0]) * inv_s
        e_across = np.zeros_like(across)
    else:
        zg = z[:2] * gauss[:2]
        d_across, w_across = -(lo * zg[0] + hi * zg[1]) * inv_s, 0.5 * (hi * zg[1] - lo * zg[0]) * inv_s
        s_across = (lo * z[0] * zg[0] + hi * z[1] * zg[1]) * inv_s
        e_across = gauss[1] - gauss[0]
    derivs = {
        "d": d_across * along,
        "t": across * (pdf[0] - pdf[1]) * inv_s,
        "w": w_across * along,
        "s": s_across * along + across * (zpdf[1] - zpdf[0]) * inv_s,
        "lp": across * pdf[1] * inv_s,
        "lm": across * pdf[0] * inv_s,
        "e": e_across * along,
    }
    return across * along, derivs


def _bars(p, xx, yy, profile: str, jacobian: bool):
    """Both bars' values on their bands, in one pass: ``(bars (2 N,): bar k's values at
    ``k * N + pixel``, 0 outside its band; flat: the (bar, pixel) pairs of the bands; their
    d and t; the derivatives of :func:`_bar` there; the bars' (cos, sin) (2, 2))``."""
    if profile not in PROFILES:
        raise ValueError(f"profile must be one of {PROFILES}, got {profile!r}")
    n, count = xx.shape[0], p.shape[0]
    if count not in (14, 16, 18):
        raise ValueError(f"a parameter vector has 14, 16 or 18 entries, got {count}")
    tied = count == 14
    widths = p[[W, W]] if tied else p[[W, W2]]
    cos_sin = np.array([[math.cos(p[PHI1]), math.sin(p[PHI1])], [math.cos(p[PHI2]), math.sin(p[PHI2])]])
    offsets = np.vstack([xx - p[CX], yy - p[CY]])
    along = cos_sin @ offsets  # (2, N): t of each pixel along axis 1 and axis 2
    across = (cos_sin[:, ::-1] * [-1.0, 1.0]) @ offsets  # d = -sin dx + cos dy
    reach = _REACH * abs(p[S])
    # Speed: both bars' profiles are evaluated in one pass, on their bands only (about a
    # third of a crop). ``flat = bar * N + pixel`` lists the (bar, pixel) pairs of the bands.
    band = ((np.abs(across) < 0.5 * np.abs(widths)[:, None] + reach) & (along > (-p[[L1M, L2M]] - reach)[:, None])
            & (along < (p[[L1P, L2P]] + reach)[:, None]))
    flat = np.flatnonzero(band)
    second = flat >= n  # the pair belongs to bar 2
    d_i, t_i = across.ravel()[flat], along.ravel()[flat]
    width = p[W] if tied else np.where(second, p[W2], p[W])
    e = np.where(second, p[E2], p[E1]) if count >= 18 else 0.0
    value, derivs = _bar(d_i, t_i, width, p[S], np.where(second, p[L2P], p[L1P]), np.where(second, p[L2M], p[L1M]),
                         e, profile, jacobian)
    bars = np.zeros(2 * n)
    bars[flat] = value
    return bars, flat, d_i, t_i, derivs, cos_sin


def evaluate(params, xx: np.ndarray, yy: np.ndarray, profile: str, jacobian: bool = False):
    """Model intensities (and analytic Jacobian) at pixel coordinates.

    Parameters
    ----------
    params : (14,), (16,) or (18,) parameter vector (see module docstring).
    xx, yy : (N,) pixel-centre coordinates relative to the reference point.
    profile : "bar" or "double_edge".
    jacobian : also return the (N, p) Jacobian.

    Returns
    -------
    model : (N,) float64; jac : (N, p) float64 or None.
    """
    p = np.asarray(params, dtype=np.float64)
    n, count = xx.shape[0], p.shape[0]
    bars, flat, d_i, t_i, derivs, cos_sin = _bars(p, xx, yy, profile, jacobian)
    second = flat >= n  # the pair belongs to bar 2
    tied = count == 14
    c1, c2 = (p[C], p[C]) if tied else (p[C], p[C2])
    b1, b2 = bars[:n], bars[n:]
    model = combine(p, xx, yy, b1, b2)
    if not jacobian:
        return model, None
    union, mean_c = b1 + b2 - b1 * b2, 0.5 * (c1 + c2)
    # Built as (p, N) rows (flat indices into it: row * N + pixel) so that the scatters
    # write contiguous memory; returned as its (N, p) transpose.
    pix = flat % n
    jac_t = np.zeros((count, n))
    jac_t[A], jac_t[BX], jac_t[BY] = 1.0, xx, yy
    other = bars[(flat + n) % (2 * n)]
    if tied:
        jac_t[C] = union
        factor = c1 * (1.0 - other)  # dI/dB_k of the union
    else:
        jac_t[C], jac_t[C2] = b1 - 0.5 * b1 * b2, b2 - 0.5 * b1 * b2
        factor = np.where(second, c2, c1) - mean_c * other
    dd, dt = derivs["d"] * factor, derivs["t"] * factor
    cos_i, sin_i = np.where(second, cos_sin[1, 0], cos_sin[0, 0]), np.where(second, cos_sin[1, 1], cos_sin[0, 1])
    # d = -sin(phi) dx + cos(phi) dy, t = cos(phi) dx + sin(phi) dy, dx = X - cx
    jac_t[CX] = np.bincount(pix, sin_i * dd - cos_i * dt, n)
    jac_t[CY] = np.bincount(pix, -cos_i * dd - sin_i * dt, n)
    jac_t[S] = np.bincount(pix, derivs["s"] * factor, n)
    rows = jac_t.ravel()
    rows[PHI1 * n + flat] = -t_i * dd + d_i * dt  # row PHI1 + bar
    rows[L1P * n + flat + second * n] = derivs["lp"] * factor  # row L1P + 2 bar
    rows[L1M * n + flat + second * n] = derivs["lm"] * factor
    if tied:
        jac_t[W] = np.bincount(pix, derivs["w"] * factor, n)
    else:
        rows[np.where(second, W2 * n, W * n) + pix] = derivs["w"] * factor
    if count >= 18:
        rows[E1 * n + flat] = derivs["e"] * factor
    return model, jac_t.T


def combine(params, xx: np.ndarray, yy: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """The model (N,) from the bars' values ``b1, b2`` (N,) at the pixels: the plane plus
    the tied union ``C (B1 + B2 - B1 B2)`` (14 entries) or ``C1 B1 + C2 B2 - (C1 + C2) / 2
    B1 B2`` (16, 18), as :func:`evaluate` (the same operations in the same order)."""
    plane = params[A] + params[BX] * xx + params[BY] * yy
    if params.shape[0] == 14:
        return plane + params[C] * (b1 + b2 - b1 * b2)
    c1, c2 = params[C], params[C2]
    return plane + c1 * b1 + c2 * b2 - 0.5 * (c1 + c2) * b1 * b2


def bar_values(params, xx: np.ndarray, yy: np.ndarray, profile: str) -> tuple[np.ndarray, np.ndarray]:
    """Each bar's value ``B_k`` at the pixels (two (N,) arrays; 0 outside its band), as
    :func:`evaluate` computes them."""
    p = np.asarray(params, dtype=np.float64)
    bars = _bars(p, xx, yy, profile, False)[0]
    return bars[: xx.shape[0]], bars[xx.shape[0]:]


def extend(vec: np.ndarray, profile: str) -> np.ndarray:
    """The 14-vector as the extended one: ``C2 = C``, ``W2 = W``, no wall asymmetry; 16
    entries for "bar", 18 for "double_edge"."""
    extra = [vec[C], vec[W]] + ([0.0, 0.0] if profile == "double_edge" else [])
    return np.concatenate([vec, extra])


def widths(vec) -> tuple[float, float]:
    """The two bars' widths (``W`` twice for a 14-vector)."""
    return (vec[W], vec[W2]) if vec.shape[0] > 14 else (vec[W], vec[W])


def contrasts(vec) -> tuple[float, float]:
    """The two bars' contrasts (``C`` twice for a 14-vector)."""
    return (vec[C], vec[C2]) if vec.shape[0] > 14 else (vec[C], vec[C])


def across_peak(w: float, s: float, profile: str) -> float:
    """Peak of the across-axis profile: the visible contrast over C."""
    if profile == "bar":
        return float(math.erf(0.5 * w / (math.sqrt(2.0) * s)))
    return float(1.0 + math.exp(-0.5 * min(w / s, 40.0) ** 2))


def bar_peak(vec, k: int, profile: str) -> float:
    """Peak of bar ``k``'s across profile (its visible contrast over its contrast)."""
    width = widths(vec)[k]
    if profile == "bar" or vec.shape[0] < 18:
        return across_peak(width, vec[S], profile)
    e = vec[E1 + k]
    g = math.exp(-0.5 * min(width / vec[S], 40.0) ** 2)
    return float(max(1.0 - e + (1.0 + e) * g, 1.0 + e + (1.0 - e) * g))


def overlap_extent(phi1: float, phi2: float, w: float) -> float:
    """How far from the centre the central overlap of the two bars reaches along either axis."""
    delta = phi2 - phi1
    return 0.5 * w * (1.0 + abs(math.cos(delta))) / max(abs(math.sin(delta)), 1e-6)


def band_mask(vec, xx, yy, margin_sigmas: float = 4.0, margin_px: float = 2.5) -> np.ndarray:
    """Pixels within ``w_k/2 + margin`` of either bar (and as far past its tips), where
    ``margin = margin_sigmas * s + margin_px``: the pixels a fit needs."""
    margin = margin_sigmas * vec[S] + margin_px
    mask = np.zeros(xx.shape, bool)
    w1, w2 = widths(vec)
    for phi, lp, lm, width in ((vec[PHI1], vec[L1P], vec[L1M], w1), (vec[PHI2], vec[L2P], vec[L2M], w2)):
        dx, dy = xx - vec[CX], yy - vec[CY]
        d = -math.sin(phi) * dx + math.cos(phi) * dy
        t = math.cos(phi) * dx + math.sin(phi) * dy
        mask |= (np.abs(d) <= 0.5 * width + margin) & (t >= -lm - margin) & (t <= lp + margin)
    return mask


def axis_separation_deg(vec) -> float:
    """The angle between the vector's two axes, degrees in [0, 90]."""
    separation = math.degrees(abs(vec[PHI2] - vec[PHI1])) % 180.0
    return min(separation, 180 - separation)
