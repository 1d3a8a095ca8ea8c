"""Sub-pixel cross centre by fitting a parametric cross intensity model ("model").

The model: two finite bars (axes through one centre, two free directions) whose profile
across the axis is a blurred box (``"bar"``: filled bar, bright or dark) or two Gaussian
lines at +-w/2 (``"double_edge"``: the bright wall lines a molded cross shows in DoLP),
and whose profile along the axis is a blurred box from ``-L-`` to ``+L+`` (one length
per arm). The bars combine as a union, ``U = B1 + B2 - B1 B2``, on a background plane:

    I(X, Y) = a + bx X + by Y + C U(X, Y)

``s`` is the standard deviation of one Gaussian standing for the optics blur **and** the
pixel's area (a unit box has variance 1/12 along any direction, so for area-sampled
pixels ``s^2 = blur^2 + 1/12``): one erf per edge and pixel instead of a supersampled
integral. Fitting is Levenberg-Marquardt least squares with an analytic Jacobian, on
the pixels of the two bars' bands, from a coarse estimate made of a gradient-direction
histogram and projections of the crop across each axis. :mod:`detector.crlb` computes
the Cramer-Rao bound of the same model.

Two implementations of the same steps (``ModelParams.backend``): the numpy code here,
the reference, and the numba kernels of :mod:`detector.refine._numba` (the LM loop, the
coarse start after the image gradients, the arm figures), ~4x faster per marker, used
when numba can be imported; the two give the same fits to rounding (1e-9 is tested).

Parameter vector (``PARAM_NAMES``), crop-local pixel coordinates ``(X, Y)``: ``cx, cy``
centre; ``phi1, phi2`` axis directions, radians, image frame (y down: direction
``(cos phi, sin phi)``, so ``phi = -theta`` of the angle Convention); ``w`` bar width
(double_edge: distance between the wall lines); ``s`` blur sigma; ``C`` signed contrast;
``a, bx, by`` background plane; ``l1p, l1m, l2p, l2m`` arm lengths from the centre along
+u1, -u1, +u2, -u2.

The texture-tolerant fit (``ModelParams.texture_tolerant``, on by default) runs only
when that plain fit is rejected, so analytic crosses on a plane get exactly the fit
above. Rendered and real crosses do not sit on a plane: the panel is a twill weave of
bright and dark tows, a bar's two walls differ, and the two bars differ from each other
(in DoLP a wall's polarization depends on its orientation to the light). The second fit:

1. fits the crop's morphological top-hats (``tophat_px`` square): the white one
   ``f - open(f)`` for bright bars, the black one ``close(f) - f`` for dark ones, their
   difference for one of each: lines narrower than the square are kept as they are,
   the weave's tows and straight steps and any shading go to ~0 (its corners do not);
2. finds the axes by a Radon-like search (sums along lines in 1-degree steps of the
   binned top-hat magnitude: a long faint bar outweighs short texture segments and the
   sides of a bright bar, which the gradient histogram does not), then the projections
   of the coarse start, each bar's polarity, and arm lengths followed along each bar;
3. fits the extended vector (:data:`EXTENDED_NAMES`: each bar its own contrast ``C2``
   and width ``W2``; "double_edge" each bar its wall-line asymmetry ``E1, E2`` within
   +-0.6) with a Cauchy loss by iteratively reweighted least squares: 4 rounds, the
   scale annealed from half the weaker bar's peak down to ``robust_scale_floor`` of it
   (or the local residual MAD, or the noise, if larger), so that outliers (weave
   corners, false-DoLP edges, Monte Carlo fireflies) stop pulling the fit;
4. judges it against the *local* residual scale: each bar's contrast over the clutter
   (MAD of the top-hat away from the bars, or the noise) >= ``min_cnr``; the band's
   residual MAD over ``clutter^2 + (mismatch_rel_texture C)^2`` (reduced chi^2) <=
   ``max_reduced_chi2``; each bar explained (median |residual| / |signal| on its pixels
   <= ``max_bar_mismatch``); and the plain fit's geometric and per-arm tests, each
   arm's amplitude against its own bar's contrast.

Pixels that are NaN (e.g. saturated ones, set to NaN by the caller) are left out of
both fits, up to ``max_nonfinite_fraction`` of the crop.

Convention: pixels
    From :mod:`moldsim.conventions`: x right, y down, integer = pixel centre; ``X, Y``
    are pixel-centre coordinates minus a reference point chosen by the caller.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.special import ndtr

from detector.refine.common import NAN_COV, CrossFit, crop_box, direction_deg, quantile, rejected, robust_noise_sigma
from detector.refine.relief import ReliefFit, ReliefStart, fit_relief
from detector.refine.view import MarkerDims, MarkerView
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

PARAM_NAMES = ("cx", "cy", "phi1", "phi2", "w", "s", "C", "a", "bx", "by", "l1p", "l1m", "l2p", "l2m")
CX, CY, PHI1, PHI2, W, S, C, A, BX, BY, L1P, L1M, L2P, L2M = range(14)
#: the extended vector of the texture-tolerant fit: the second bar's own contrast and
#: width, and ("double_edge") each bar's wall-line asymmetry
EXTENDED_NAMES = PARAM_NAMES + ("C2", "W2", "E1", "E2")
C2, W2, E1, E2 = 14, 15, 16, 17
EXTENDED_SIZE = {"bar": 16, "double_edge": 18}
PROFILES = ("bar", "double_edge")
BACKENDS = ("auto", "numba", "numpy")
RELIEF_MODES = ("view", "image", "off")
PIXEL_AREA_VARIANCE = 1.0 / 12.0  # variance of a unit box, per axis
_REACH = 7.0  # in sigmas: beyond it the profiles are 0 (or 1) to 1e-11, so they are skipped
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_PRIOR_WEIGHT = 0.05  # arm-length prior: residual per px of length, in units of |C|
_MAX_ASYMMETRY = 0.6  # largest wall-line asymmetry |E| of the texture-tolerant fit (_numba.py has it too)
#: the 2-D fit's failures that a relief seen obliquely causes (a wall is not a bar; a faint
#: bar of two thin wall lines drifts onto the strong bar): only these are rescued by the
#: relief fit -- a missing arm, no contrast or a diverged fit are not
RESCUABLE_REASONS = ("axes too close to parallel", "reduced chi2", "an arm's contrast disagrees", "arms of unequal",
                     "bars too wide")
EARLY_MIN_CNR = 1.5  # the plain fit's early speed gate on the binned fit's contrast-to-noise


@dataclass(frozen=True)
class ModelParams:
    """Parameters of the "model" refiner (defaults in brackets).

    profile : across-axis profile, "bar", "double_edge" or "auto" (both are tried, the
        one the coarse projection favours first; the accepted one, else the one with the
        lower reduced chi^2, is kept) ["auto"].
    margin_px : pixels added to each side of the box before cropping [0].
    max_iterations : Levenberg-Marquardt iterations, per stage (binned, full) [12].
    centre_tolerance_px : the fit has converged when a step moves the centre by less,
        and the cost by less than 1 % (convergence is quadratic then: the next step would
        be far smaller) [0.01].
    solver : "lm" (ours: normal equations, ~10x cheaper per iteration than a QR of the
        Jacobian) or "scipy" (scipy.optimize.least_squares "trf", for cross-checks) ["lm"].
    backend : "numba" (the compiled kernels of :mod:`detector.refine._numba`: model,
        Jacobian, normal equations and the whole "lm" loop in one call each, ~4x faster
        per marker), "numpy" (the reference code here), or "auto" (numba when it can be
        imported, else numpy). The two give the same fits to rounding (1e-9 px) ["auto"].
    mismatch_rel : model-mismatch allowance: residuals are judged against
        ``noise^2 + (mismatch_rel * C)^2`` [0.03].
    mismatch_rel_double_edge : the same for the "double_edge" profile, cruder (its wall
        lines run through the central square and have no end caps) [0.15].
    max_reduced_chi2 : largest accepted reduced chi^2 of the fit against that [2.0].
    min_cnr : smallest accepted contrast over the clutter of the texture-tolerant fit [5].
        The plain fit has no contrast threshold: it is accepted on its information (each
        arm's ``min_arm_snr``, the centre's ``max_plain_centre_sigma_px``), so a faint,
        blurred but complete cross is kept.
    min_arm_ratio : each arm (not cut by the crop) at least this fraction of the
        longest [0.6].
    min_arm_px : each arm reaches at least this far beyond the central overlap [4].
    min_arm_amplitude : each arm's own least-squares amplitude, as a fraction of the
        fitted contrast, in [min_arm_amplitude, 1 / min_arm_amplitude] [0.5].
    min_arm_snr : each arm's model signal norm over the noise sigma [10].
    min_axis_separation_deg : smallest accepted angle between the axes [30].
    max_width_to_arm : largest accepted bar width over the median arm length [0.35].
    max_blur_px : largest accepted blur sigma (px) ("blurred" markers are rejected) [6].
    max_centre_sigma_px : largest accepted standard deviation of the texture-tolerant
        fit's centre [0.5].
    max_plain_centre_sigma_px : largest accepted standard deviation of the plain fit's
        centre (its covariance is the Cramer-Rao bound's, measured within 1.25x) [0.1].
    max_relief_centre_sigma_px : the same for the relief fit's centre [0.1] (measured:
        real-capture crops the relief rescue would take have sigma 0.18-0.36 px).
    min_crop_px : smallest accepted crop side [12].
    max_nonfinite_fraction : largest fraction of NaN/inf pixels in the crop (pass
        saturated pixels as NaN) [0.25].
    texture_tolerant : when the plain fit is rejected, run the texture-tolerant fit
        (module docstring) and keep it if it is accepted [True].
    tophat_px : side of the top-hat's square, px (wider than the bars) [7].
    robust_rounds : reweighting rounds of the texture-tolerant fit [4].
    robust_scale_floor : the Cauchy loss's smallest scale, as a fraction of the weaker
        bar's peak contrast [0.1].
    mismatch_rel_texture : model-mismatch allowance of the texture-tolerant fit's
        reduced chi^2, as a fraction of the stronger bar's contrast [0.15].
    max_bar_mismatch : largest median of |residual| / |model signal| on either bar's
        pixels (where its signal is over half its peak) [1.0].
    relief : after an accepted 2-D fit, fit the relief model (:mod:`detector.refine.relief`:
        top face, walls, base) and report its top-face centre: "view" (when a view is
        given, with the projected height vector from it; without one, the 2-D fit is
        kept), "image" (also without a view, p estimated from the image alone: measured
        far less accurate, see docs/refiner.md) or "off" ["view"].
    marker : the marker's CAD dimensions (:class:`~detector.refine.view.MarkerDims`) for
        the relief model without a view (a view brings its own) [20 mm, 0.5 mm bars,
        1.5 mm high, 5 degree draft].
    relief_free_top : give the relief model's top face its own intensity (True) or tie it
        to the background (False: measured better on the clean renders, where a free top
        face next to a bright wall can stand in for part of it) [False].
    max_relief_shift_px : largest accepted distance between the relief fit's centre and
        the 2-D fit's [4].
    relief_rescue : when the 2-D fit is rejected but finite, its centre in the box and its
        axes apart, still fit the relief from it and judge that fit on its own (the 2-D
        cross fails the chi^2 and arm tests on a relief seen obliquely) [True].
    mismatch_rel_relief : the relief fit's model-mismatch allowance, as a fraction of its
        strongest wall's intensity [0.15].
    """

    profile: str = "auto"
    margin_px: float = 0.0
    max_iterations: int = 12
    centre_tolerance_px: float = 0.01
    solver: str = "lm"
    backend: str = "auto"
    mismatch_rel: float = 0.03
    mismatch_rel_double_edge: float = 0.15
    max_reduced_chi2: float = 2.0
    min_cnr: float = 5.0
    min_arm_ratio: float = 0.6
    min_arm_px: float = 4.0
    min_arm_amplitude: float = 0.5
    min_arm_snr: float = 10.0
    min_axis_separation_deg: float = 30.0
    max_width_to_arm: float = 0.35
    max_blur_px: float = 6.0
    max_centre_sigma_px: float = 0.5
    max_plain_centre_sigma_px: float = 0.1
    max_relief_centre_sigma_px: float = 0.1
    min_crop_px: int = 12
    max_nonfinite_fraction: float = 0.25
    texture_tolerant: bool = True
    mismatch_rel_texture: float = 0.15
    tophat_px: int = 7
    robust_rounds: int = 4
    robust_scale_floor: float = 0.1
    max_bar_mismatch: float = 1.0
    relief: str = "view"
    marker: MarkerDims = MarkerDims()
    relief_free_top: bool = False
    max_relief_shift_px: float = 4.0
    relief_rescue: bool = True
    mismatch_rel_relief: float = 0.15

    def __post_init__(self):
        if self.profile not in PROFILES + ("auto",):
            raise ValueError(f"profile must be 'bar', 'double_edge' or 'auto', got {self.profile!r}")
        if self.solver not in ("lm", "scipy"):
            raise ValueError(f"solver must be 'lm' or 'scipy', got {self.solver!r}")
        if self.relief not in RELIEF_MODES:
            raise ValueError(f"relief must be one of {RELIEF_MODES}, got {self.relief!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")


_NUMBA = []  # [module or None, the import error] once tried


def kernels(backend: str = "auto"):
    """The compiled kernels (:mod:`detector.refine._numba`) for ``backend``, or None for the
    numpy path. Imported on first use (importing numba ~1 s; each kernel is compiled on
    its first call, ~20 s in all once per machine, or loaded from numba's cache, ~0.3 s).

    Raises ImportError when ``backend == "numba"`` and numba cannot be imported.
    """
    if backend == "numpy":
        return None
    if not _NUMBA:
        try:
            from detector.refine import _numba
            _NUMBA[:] = [_numba, None]
        except Exception as exc:  # numba missing, broken or without a cache directory: numpy
            if not isinstance(exc, ImportError):
                warnings.warn(f"detector.refine: numba kernels unavailable ({exc!r}); using numpy", RuntimeWarning,
                              stacklevel=2)
            _NUMBA[:] = [None, exc]
    if _NUMBA[0] is None and backend == "numba":
        raise ImportError(f"ModelParams(backend='numba') needs numba: {_NUMBA[1]}")
    return _NUMBA[0]


# --- the model -------------------------------------------------------------------------

def _bar(d, t, w, s, lp, lm, profile, jacobian):
    """One bar on the pixels of its band: value and derivatives w.r.t. (d, t, w, s, lp, lm).

    Rows of ``z`` (standardised distances): the two long edges (``"bar"``) or wall lines
    (``"double_edge"``) at ``d = -+w/2``, then the two tips at ``t = -lm`` and ``t = +lp``;
    stacked so that each transcendental function is one call (speed).
    """
    inv_s = 1.0 / s
    z = np.stack([d + 0.5 * w, d - 0.5 * w, t + lm, t - lp]) * inv_s
    if profile == "bar":
        cdf = ndtr(z)
        across = cdf[0] - cdf[1]
    else:
        cdf = ndtr(z[2:])
        cdf = (None, None, cdf[0], cdf[1])
    gauss = np.exp(-0.5 * z * z)
    if profile != "bar":
        across = gauss[0] + gauss[1]
    along = cdf[2] - cdf[3]
    if not jacobian:
        return across * along, None
    if profile == "bar":
        pdf = gauss * _INV_SQRT_2PI
        zpdf = z * pdf
        d_across, w_across, s_across = (pdf[0] - pdf[1]) * inv_s, 0.5 * (pdf[0] + pdf[1]) * inv_s, \
            (zpdf[1] - zpdf[0]) * inv_s
    else:
        pdf = gauss[2:] * _INV_SQRT_2PI
        pdf = (None, None, pdf[0], pdf[1])
        zpdf = (None, None, z[2] * pdf[2], z[3] * pdf[3])
        zg = z[:2] * gauss[:2]
        d_across, w_across, s_across = -(zg[0] + zg[1]) * inv_s, 0.5 * (zg[1] - zg[0]) * inv_s, \
            (z[0] * zg[0] + z[1] * zg[1]) * inv_s
    derivs = {
        "d": d_across * along,
        "t": across * (pdf[2] - pdf[3]) * inv_s,
        "w": w_across * along,
        "s": s_across * along + across * (zpdf[3] - zpdf[2]) * inv_s,
        "lp": across * pdf[3] * inv_s,
        "lm": across * pdf[2] * inv_s,
    }
    return across * along, derivs


def evaluate(params, xx: np.ndarray, yy: np.ndarray, profile: str, jacobian: bool = False):
    """Model intensities (and analytic Jacobian) at pixel coordinates.

    Parameters
    ----------
    params : (14,) parameter vector (see module docstring).
    xx, yy : (N,) pixel-centre coordinates relative to the reference point.
    profile : "bar" or "double_edge".
    jacobian : also return the (N, 14) Jacobian.

    Returns
    -------
    model : (N,) float64; jac : (N, 14) float64 or None.
    """
    p = np.asarray(params, dtype=np.float64)
    if profile not in PROFILES:
        raise ValueError(f"profile must be one of {PROFILES}, got {profile!r}")
    if p.shape[0] != 14:
        return _evaluate_extended(p, xx, yy, profile, jacobian)
    n = xx.shape[0]
    cos_sin = np.array([[math.cos(p[PHI1]), math.sin(p[PHI1])], [math.cos(p[PHI2]), math.sin(p[PHI2])]])
    offsets = np.vstack([xx - p[CX], yy - p[CY]])
    along = cos_sin @ offsets  # (2, N): t of each pixel along axis 1 and axis 2
    across = (cos_sin[:, ::-1] * [-1.0, 1.0]) @ offsets  # d = -sin dx + cos dy
    reach = _REACH * abs(p[S])
    # Speed: both bars' profiles are evaluated in one pass, on their bands only (about a
    # third of a crop). ``flat = bar * N + pixel`` lists the (bar, pixel) pairs of the bands.
    band = ((np.abs(across) < 0.5 * abs(p[W]) + reach) & (along > (-p[[L1M, L2M]] - reach)[:, None])
            & (along < (p[[L1P, L2P]] + reach)[:, None]))
    flat = np.flatnonzero(band)
    second = flat >= n  # the pair belongs to bar 2
    d_i, t_i = across.ravel()[flat], along.ravel()[flat]
    value, derivs = _bar(d_i, t_i, p[W], p[S], np.where(second, p[L2P], p[L1P]), np.where(second, p[L2M], p[L1M]),
                         profile, jacobian)
    bars = np.zeros(2 * n)
    bars[flat] = value
    b1, b2 = bars[:n], bars[n:]
    union = b1 + b2 - b1 * b2
    model = p[A] + p[BX] * xx + p[BY] * yy + p[C] * union
    if not jacobian:
        return model, None
    # Built as (14, N) rows (flat indices into it: row * N + pixel) so that the scatters
    # write contiguous memory; returned as its (N, 14) transpose.
    pix = flat % n
    jac_t = np.zeros((14, n))
    jac_t[C], jac_t[A], jac_t[BX], jac_t[BY] = union, 1.0, xx, yy
    factor = p[C] * (1.0 - bars[(flat + n) % (2 * n)])  # dI/dB_k of the union
    dd, dt = derivs["d"] * factor, derivs["t"] * factor
    cos_i, sin_i = np.where(second, cos_sin[1, 0], cos_sin[0, 0]), np.where(second, cos_sin[1, 1], cos_sin[0, 1])
    # d = -sin(phi) dx + cos(phi) dy, t = cos(phi) dx + sin(phi) dy, dx = X - cx
    jac_t[CX] = np.bincount(pix, sin_i * dd - cos_i * dt, n)
    jac_t[CY] = np.bincount(pix, -cos_i * dd - sin_i * dt, n)
    jac_t[W] = np.bincount(pix, derivs["w"] * factor, n)
    jac_t[S] = np.bincount(pix, derivs["s"] * factor, n)
    rows = jac_t.ravel()
    rows[PHI1 * n + flat] = -t_i * dd + d_i * dt  # row PHI1 + bar
    rows[L1P * n + flat + second * n] = derivs["lp"] * factor  # row L1P + 2 bar
    rows[L1M * n + flat + second * n] = derivs["lm"] * factor
    return model, jac_t.T


def _bar_extended(d, t, w, s, lp, lm, e, profile, jacobian):
    """:func:`_bar` with the wall-line asymmetry ``e`` of ``"double_edge"``: the line at
    ``d = -w/2`` weighs ``1 - e``, the one at ``+w/2`` ``1 + e`` (``e = 0``: :func:`_bar`).
    ``"bar"`` ignores ``e``. Derivatives also w.r.t. ``e``."""
    if profile == "bar":
        value, derivs = _bar(d, t, w, s, lp, lm, profile, jacobian)
        if derivs is not None:
            derivs["e"] = np.zeros_like(value)
        return value, derivs
    inv_s = 1.0 / s
    z = np.stack([d + 0.5 * w, d - 0.5 * w, t + lm, t - lp]) * inv_s
    cdf = ndtr(z[2:])
    gauss = np.exp(-0.5 * z * z)
    lo, hi = 1.0 - e, 1.0 + e
    across = lo * gauss[0] + hi * gauss[1]
    along = cdf[0] - cdf[1]
    if not jacobian:
        return across * along, None
    pdf = gauss[2:] * _INV_SQRT_2PI
    zg = z[:2] * gauss[:2]
    zpdf2, zpdf3 = z[2] * pdf[0], z[3] * pdf[1]
    derivs = {
        "d": -(lo * zg[0] + hi * zg[1]) * inv_s * along,
        "t": across * (pdf[0] - pdf[1]) * inv_s,
        "w": 0.5 * (hi * zg[1] - lo * zg[0]) * inv_s * along,
        "s": (lo * z[0] * zg[0] + hi * z[1] * zg[1]) * inv_s * along + across * (zpdf3 - zpdf2) * inv_s,
        "lp": across * pdf[1] * inv_s,
        "lm": across * pdf[0] * inv_s,
        "e": (gauss[1] - gauss[0]) * along,
    }
    return across * along, derivs


def _evaluate_extended(p, xx, yy, profile, jacobian):
    """:func:`evaluate` of the extended parameter vector (:data:`EXTENDED_NAMES`; 16
    entries: + ``C2, W2``, the second bar's own contrast and width; 18: + ``E1, E2``,
    each bar's wall-line asymmetry, ``"double_edge"``). The bars combine as
    ``C1 B1 + C2 B2 - (C1 + C2) / 2 B1 B2`` (``C U`` when ``C1 = C2``)."""
    n = xx.shape[0]
    count = p.shape[0]
    c1, c2 = p[C], p[C2]
    e = (p[E1], p[E2]) if count >= 18 else (0.0, 0.0)
    cos_sin = np.array([[math.cos(p[PHI1]), math.sin(p[PHI1])], [math.cos(p[PHI2]), math.sin(p[PHI2])]])
    offsets = np.vstack([xx - p[CX], yy - p[CY]])
    along = cos_sin @ offsets
    across = (cos_sin[:, ::-1] * [-1.0, 1.0]) @ offsets
    reach = _REACH * abs(p[S])
    band = ((np.abs(across) < 0.5 * np.abs(p[[W, W2]])[:, None] + reach) & (along > (-p[[L1M, L2M]] - reach)[:, None])
            & (along < (p[[L1P, L2P]] + reach)[:, None]))
    flat = np.flatnonzero(band)
    second = flat >= n
    d_i, t_i = across.ravel()[flat], along.ravel()[flat]
    value, derivs = _bar_extended(d_i, t_i, np.where(second, p[W2], p[W]), p[S], np.where(second, p[L2P], p[L1P]),
                                  np.where(second, p[L2M], p[L1M]), np.where(second, e[1], e[0]), profile, jacobian)
    bars = np.zeros(2 * n)
    bars[flat] = value
    b1, b2 = bars[:n], bars[n:]
    mean_c = 0.5 * (c1 + c2)
    model = p[A] + p[BX] * xx + p[BY] * yy + c1 * b1 + c2 * b2 - mean_c * b1 * b2
    if not jacobian:
        return model, None
    pix = flat % n
    jac_t = np.zeros((count, n))
    jac_t[C], jac_t[C2], jac_t[A], jac_t[BX], jac_t[BY] = b1 - 0.5 * b1 * b2, b2 - 0.5 * b1 * b2, 1.0, xx, yy
    own = np.where(second, c2, c1)
    factor = own - mean_c * bars[(flat + n) % (2 * n)]  # dI/dB_k
    dd, dt = derivs["d"] * factor, derivs["t"] * factor
    cos_i, sin_i = np.where(second, cos_sin[1, 0], cos_sin[0, 0]), np.where(second, cos_sin[1, 1], cos_sin[0, 1])
    jac_t[CX] = np.bincount(pix, sin_i * dd - cos_i * dt, n)
    jac_t[CY] = np.bincount(pix, -cos_i * dd - sin_i * dt, n)
    jac_t[S] = np.bincount(pix, derivs["s"] * factor, n)
    rows = jac_t.ravel()
    rows[PHI1 * n + flat] = -t_i * dd + d_i * dt
    rows[L1P * n + flat + second * n] = derivs["lp"] * factor
    rows[L1M * n + flat + second * n] = derivs["lm"] * factor
    rows[np.where(second, W2 * n, W * n) + pix] = derivs["w"] * factor
    if count >= 18:
        rows[E1 * n + flat] = derivs["e"] * factor
    return model, jac_t.T


def across_peak(w: float, s: float, profile: str) -> float:
    """Peak of the across-axis profile: the visible contrast over C."""
    if profile == "bar":
        return float(math.erf(0.5 * w / (math.sqrt(2.0) * s)))
    return float(1.0 + math.exp(-0.5 * min(w / s, 40.0) ** 2))


def overlap_extent(phi1: float, phi2: float, w: float) -> float:
    """How far from the centre the central overlap of the two bars reaches along either axis."""
    delta = phi2 - phi1
    return 0.5 * w * (1.0 + abs(math.cos(delta))) / max(abs(math.sin(delta)), 1e-6)


# --- coarse estimate -------------------------------------------------------------------

def _axis_directions(residual: np.ndarray, min_separation_deg: float) -> tuple[float, float]:
    """The two dominant edge directions (radians, image frame) of a crop.

    A histogram over [0, 180) of the direction perpendicular to each pixel's gradient,
    weighted by the squared gradient: its highest peak, and the highest peak at least
    ``min_separation_deg`` away from it.
    """
    gx, gy = _gradients(residual)
    axis_deg = (np.degrees(np.arctan2(gy, gx)) + 90.0) % 180.0
    hist = np.bincount(axis_deg.astype(np.intp).ravel() % 180, weights=(gx * gx + gy * gy).ravel(), minlength=180)
    hist = _smooth(hist, 2.0, wrap=True)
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


def _gradients(residual: np.ndarray):
    """Sobel gradients ``(gx, gy)`` of the crop smoothed by a Gaussian of sigma 1 px."""
    smooth = cv2.GaussianBlur(residual, (0, 0), 1.0)
    return cv2.Sobel(smooth, cv2.CV_64F, 1, 0, ksize=3), cv2.Sobel(smooth, cv2.CV_64F, 0, 1, ksize=3)


@functools.lru_cache(maxsize=None)
def _smoothing_kernel(sigma: float) -> np.ndarray:
    """Normalised Gaussian of ``sigma`` samples, ``ceil(3 sigma)`` to each side (cached:
    not to be modified)."""
    radius = int(math.ceil(3 * sigma))
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    kernel /= kernel.sum()
    return kernel


def _smooth(values: np.ndarray, sigma: float, wrap: bool = False) -> np.ndarray:
    """Gaussian smoothing of a short 1-D profile (np.convolve: ~6x cheaper than
    scipy.ndimage on ~100 samples, which matters at ~1 ms per marker)."""
    kernel = _smoothing_kernel(sigma)
    radius = (kernel.size - 1) // 2
    if wrap:
        return np.convolve(np.concatenate([values[-radius:], values, values[:radius]]), kernel, "valid")
    return np.convolve(values, kernel, "same")


def _binned_mean(coord: np.ndarray, values: np.ndarray):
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


def _projection(d: np.ndarray, signal: np.ndarray):
    """Background-free mean of the crop in unit bins across one axis; ``(profile, lo)``."""
    profile, counts, lo = _binned_mean(d, signal)
    valid = counts >= 0.3 * counts.max()
    if valid.sum() < 5:
        return None, lo
    return np.where(valid, profile - quantile(profile[valid], 0.5), 0.0), lo


def _bar_across(profile: np.ndarray, lo: int):
    """Offset, width and profile kind of the (bright) bar in a projection, or None.

    The offset is the centroid of the peak (the midpoint of two wall lines as well as the
    middle of a bar); the kind is "double_edge" when the peak's middle dips below 75 %
    of its sides.
    """
    heavy = _smooth(profile, 2.0)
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
    light = _smooth(profile[lo_i : hi_i + 1], 0.7)
    c_i = min(max(int(round(centre)) - lo_i, 0), light.size - 1)
    side = min(light[: c_i + 1].max(), light[c_i:].max())
    kind = "double_edge" if light[c_i] < 0.75 * side and right - left >= 3 else "bar"
    # width: the light profile's width at half maximum (the heavy one is broadened by
    # its own smoothing)
    above = np.flatnonzero(light >= 0.5 * light.max())
    return centre + lo, float(max(above[-1] - above[0], 1.0)), kind


def _arm_extent(t: np.ndarray, signal: np.ndarray, start: float):
    """Centre-to-tip lengths of the two arms of a bar, from the mean signal in unit bins
    along it: the last bin above 40 % of the bar's level before a gap of 3 bins. Returns
    ``[(length, cut), (length, cut)]`` for the + and - arms; ``cut`` when the arm runs to
    the crop's edge."""
    profile, counts, lo = _binned_mean(t, signal)
    present = counts > 0.5
    positions = np.arange(profile.size) + lo
    outside = present & (np.abs(positions) > start + 1)
    threshold = 0.4 * quantile(profile[outside], 0.75) if outside.any() else 0.0
    above = present & (profile >= threshold) & (threshold > 0)
    results = []
    for step in (1, -1):
        k = int(round(step * start)) - lo
        last, gap, cut = k, 0, True
        while 0 <= k < profile.size:
            if above[k]:
                last, gap = k, 0
            elif present[k]:
                gap += 1
                if gap >= 3:
                    cut = False
                    break
            k += step
        results.append((abs(last + lo) + 0.5, cut))
    return results


_BIN_VARIANCE = 3.0 / 12.0  # a 2x2-binned pixel is a box of variance 4/12; 1/12 is already in s


def _binned(pixels: np.ndarray) -> np.ndarray:
    """2x2 means of the crop (odd last row / column dropped), flattened."""
    h2, w2 = pixels.shape[0] // 2, pixels.shape[1] // 2
    return pixels[: 2 * h2, : 2 * w2].reshape(h2, 2, w2, 2).mean(axis=(1, 3)).ravel()


@functools.lru_cache(maxsize=64)
def _grids(h: int, w: int):
    """Crop-local pixel-centre coordinates ``(xx, yy)`` of an ``h x w`` crop (centred:
    reference ``((w - 1) / 2, (h - 1) / 2)``), flattened, and ``(bx, by)`` of its 2x2 bins
    (:func:`_binned`). Cached per shape: not to be modified."""
    ref_x, ref_y = (w - 1) / 2.0, (h - 1) / 2.0
    yy, xx = np.mgrid[0:h, 0:w]
    h2, w2 = h // 2, w // 2
    by, bx = np.mgrid[0:h2, 0:w2]
    return (xx.ravel() - ref_x, yy.ravel() - ref_y, 2 * bx.ravel() + 0.5 - ref_x, 2 * by.ravel() + 0.5 - ref_y)


def _residual(pixels: np.ndarray, finite: np.ndarray) -> np.ndarray:
    """The crop minus the median of its finite pixels, 0 where not finite."""
    if finite.all():  # speed: no masking
        return pixels - quantile(pixels.ravel(), 0.5)
    return np.where(finite, pixels - quantile(pixels[finite], 0.5), 0.0)


def _coarse_start(pixels: np.ndarray, xx: np.ndarray, yy: np.ndarray, finite: np.ndarray, binned,
                  params: ModelParams, kern=None, phis=None):
    """Coarse parameter vector and the profile kind the projections favour, as
    ``(vec, kind)``; or a rejection reason (str). ``kern``: numba kernels or None;
    ``phis``: the two axis directions, if known (else from the gradient histogram)."""
    if kern is not None:
        return _coarse_start_compiled(pixels, xx, yy, finite, binned, params, kern, phis)
    residual = _residual(pixels, finite)
    if phis is None:
        phis = _axis_directions(residual, params.min_axis_separation_deg)
    flat = residual.ravel()
    normals = np.array([[-math.sin(phi), math.cos(phi)] for phi in phis])
    offsets = normals @ np.array([xx, yy])  # (2, N): signed distance across each axis
    projections = [_projection(offsets[k], flat) for k in range(2)]
    if any(p is None for p, _ in projections):
        return "crop too small for projections"
    # polarity: the sign of the stronger extremes of the two projections
    polarity = 1.0 if sum(p.max() + p.min() for p, _ in projections) >= 0 else -1.0
    bars = [_bar_across(polarity * p, lo) for p, lo in projections]
    if any(b is None for b in bars):
        return "no bar in the projections"
    (off1, _, kind1), (off2, _, kind2) = bars
    centre = np.linalg.solve(normals, [off1, off2])  # the two bar lines meet at the centre
    kind = "double_edge" if kind1 == kind2 == "double_edge" else "bar"
    vec = _start_geometry(polarity * flat, xx, yy, phis, offsets, bars, centre)
    # contrast and plane by linear least squares at that geometry, on the binned crop
    values, bx, by = binned
    mask = _band_mask(vec, bx, by) & np.isfinite(values)
    vec[C], vec[S] = 1.0, math.sqrt(vec[S] ** 2 + _BIN_VARIANCE)
    unit, _ = evaluate(vec, bx[mask], by[mask], kind)
    vec[S] = math.sqrt(vec[S] ** 2 - _BIN_VARIANCE)
    design = np.column_stack([unit, np.ones(unit.size), bx[mask], by[mask]])
    try:
        vec[[C, A, BX, BY]] = np.linalg.solve(design.T @ design, design.T @ values[mask])
    except np.linalg.LinAlgError:
        return "degenerate crop"
    return vec, kind


def _start_geometry(signal, xx, yy, phis, offsets, bars, centre) -> np.ndarray:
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
        for (length, cut), index in zip(_arm_extent(t, signal[band], start), (L1P + 2 * k, L1M + 2 * k)):
            vec[index] = length + 1.0 if cut else length  # an arm cut by the crop reaches past it
    return vec


_COARSE_REASONS = ("", "crop too small for projections", "no bar in the projections", "degenerate crop")


def _coarse_start_compiled(pixels, xx, yy, finite, binned, params: ModelParams, kern, phis=None):
    """:func:`_coarse_start` by the numba kernels (the same steps)."""
    residual = _residual(pixels, finite)
    if phis is None:
        gx, gy = _gradients(residual)
        gx, gy = gx.ravel(), gy.ravel()
        phis = kern.axis_directions(np.arctan2(gy, gx), gx, gy, _smoothing_kernel(2.0),
                                    float(params.min_axis_separation_deg))
    else:
        phis = np.asarray(phis, dtype=np.float64)
    values, bx, by = binned
    status, vec, double_edge = kern.coarse_start(residual.ravel(), phis, xx, yy, values, bx, by, _smoothing_kernel(2.0),
                                                 _smoothing_kernel(0.7), _BIN_VARIANCE)
    if status:
        return _COARSE_REASONS[status]
    return vec, "double_edge" if double_edge else "bar"


def _band_mask(vec, xx, yy, margin_sigmas: float = 4.0, margin_px: float = 2.5) -> np.ndarray:
    """Pixels within ``w/2 + margin`` of either bar (and as far past its tips), where
    ``margin = margin_sigmas * s + margin_px``: the pixels a fit needs."""
    margin = margin_sigmas * vec[S] + margin_px
    mask = np.zeros(xx.shape, bool)
    widths = (vec[W], vec[W2] if vec.shape[0] > 14 else vec[W])
    for phi, lp, lm, width in ((vec[PHI1], vec[L1P], vec[L1M], widths[0]), (vec[PHI2], vec[L2P], vec[L2M], widths[1])):
        dx, dy = xx - vec[CX], yy - vec[CY]
        d = -math.sin(phi) * dx + math.cos(phi) * dy
        t = math.cos(phi) * dx + math.sin(phi) * dy
        mask |= (np.abs(d) <= 0.5 * width + margin) & (t >= -lm - margin) & (t <= lp + margin)
    return mask


def _select_band(vec, xx, yy, data, margin_sigmas: float, margin_px: float, kern=None):
    """``(xx, yy, data)`` of the finite pixels in :func:`_band_mask`."""
    if kern is not None:
        return kern.select_band(vec, xx, yy, data, margin_sigmas * vec[S] + margin_px)
    mask = _band_mask(vec, xx, yy, margin_sigmas, margin_px) & np.isfinite(data)
    return xx[mask], yy[mask], data[mask]


# --- the fit ---------------------------------------------------------------------------

ARMS = (L1P, L1M, L2P, L2M)


class _Problem:
    """Residuals and Jacobian of the fit, in fitted coordinates (width and blur as
    logarithms, so they stay positive without bounds), plus one weak prior row per arm
    length pulling it to its coarse value: an arm that runs off the crop is not seen by
    the data, and the prior keeps it (and the covariance) defined; a visible tip carries
    ~100x more information than the prior."""

    def __init__(self, xx, yy, data, profile, start_vec, prior_weight, half_size, kern=None, weights=None):
        self.xx, self.yy, self.data, self.profile = xx, yy, data, profile
        self.kern = kern  # numba kernels (the "lm" solver runs in one call), or None
        self.prior_centre = start_vec[list(ARMS)].copy()
        self.prior_weight = prior_weight
        self.half_size = half_size
        # square roots of the pixels' weights (the robust fit's IRLS weights), or None
        self.sqrt_weights = weights

    def plausible(self, vec) -> bool:
        """Whether a trial point lies in the region worth searching: centre in the crop,
        width(s) and blur between 0.05 px and the crop's size, arms no longer than 4x it
        (and wall asymmetries within +-0.6: both walls seen, or the axis would be
        undefined between them). Steps out of it are refused, which keeps
        noise crops from diverging for long."""
        size = self.half_size
        return (abs(vec[CX]) <= size and abs(vec[CY]) <= size and 0.05 <= vec[W] <= 2 * size
                and 0.2 <= vec[S] <= 0.5 * size and max(abs(vec[i]) for i in ARMS) <= 4 * size
                and (vec.shape[0] == 14 or 0.05 <= vec[W2] <= 2 * size)
                and (vec.shape[0] < 18 or max(abs(vec[E1]), abs(vec[E2])) <= _MAX_ASYMMETRY))

    @staticmethod
    def to_internal(vec):
        q = vec.copy()
        q[W], q[S] = math.log(vec[W]), math.log(vec[S])
        if vec.shape[0] > 14:
            q[W2] = math.log(vec[W2])
        return q

    @staticmethod
    def to_full(q):
        vec = q.copy()
        # clipped: a wild trial step must not overflow (plausible() refuses it anyway)
        vec[W], vec[S] = math.exp(min(max(q[W], -30.0), 30.0)), math.exp(min(max(q[S], -30.0), 30.0))
        if q.shape[0] > 14:
            vec[W2] = math.exp(min(max(q[W2], -30.0), 30.0))
        return vec

    def residual_jac(self, q, jacobian: bool = True):
        """Stacked residuals (data, then the arm-length prior) and their Jacobian."""
        vec = self.to_full(q)
        model, jac = evaluate(vec, self.xx, self.yy, self.profile, jacobian=jacobian)
        prior = self.prior_weight * (vec[list(ARMS)] - self.prior_centre)
        data_residual = model - self.data
        if self.sqrt_weights is not None:
            data_residual = data_residual * self.sqrt_weights
        residual = np.concatenate([data_residual, prior])
        if not jacobian:
            return residual, None
        jac[:, W] *= vec[W]
        jac[:, S] *= vec[S]
        if vec.shape[0] > 14:
            jac[:, W2] *= vec[W2]
        if self.sqrt_weights is not None:
            jac = jac * self.sqrt_weights[:, None]
        prior_jac = np.zeros((4, vec.shape[0]))
        prior_jac[range(4), list(ARMS)] = self.prior_weight
        return residual, np.vstack([jac, prior_jac])

    def normal_equations(self, q, jacobian: bool = True):
        """``(cost, J^T J, J^T r, data residual)`` of the stacked problem without stacking
        (speed: the prior rows are diagonal, their terms are added in place)."""
        vec = self.to_full(q)
        model, jac = evaluate(vec, self.xx, self.yy, self.profile, jacobian=jacobian)
        residual = model - self.data
        if self.sqrt_weights is not None:  # the weighted residual is what is minimised
            residual = residual * self.sqrt_weights
        prior = self.prior_weight * (vec[list(ARMS)] - self.prior_centre)
        cost = float(residual @ residual + prior @ prior)
        if not jacobian:
            return cost, None, None, residual
        jac[:, W] *= vec[W]
        jac[:, S] *= vec[S]
        if vec.shape[0] > 14:
            jac[:, W2] *= vec[W2]
        if self.sqrt_weights is not None:
            jac = jac * self.sqrt_weights[:, None]
        hessian, gradient = jac.T @ jac, jac.T @ residual
        hessian[list(ARMS), list(ARMS)] += self.prior_weight**2
        gradient[list(ARMS)] += self.prior_weight * prior
        return cost, hessian, gradient, residual


def _levenberg_marquardt(problem: _Problem, q: np.ndarray, max_iterations: int, tolerance: tuple[float, float]):
    """Minimise the sum of squared residuals (Marquardt's scaled damping).

    Written here rather than calling scipy.optimize.least_squares for speed: that one
    factorises the whole (N, p) Jacobian every iteration (measured ~0.3 ms for 1500 x 14
    here); the normal equations need one (p, p) product and solve (~0.03 ms).
    ``ModelParams(solver="scipy")`` runs least_squares instead, to cross-check this.

    Converged: a near-Gauss-Newton step that moves the centre by < ``tolerance[0]`` px
    and is predicted to lower the cost by < ``tolerance[1]`` of it (convergence is
    quadratic there: a further step would be far smaller). That last step is taken
    without a new Jacobian; the ``J^T J`` returned is from the point before it.

    Returns ``(q, data residual, J^T J, iterations)``.
    """
    cost, hessian, gradient, residual = problem.normal_equations(q)
    if not problem.plausible(problem.to_full(q)):
        return q, residual, hessian, 0
    damping = 1e-4  # the coarse start is close: begin near Gauss-Newton
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        scale = np.maximum(np.diag(hessian), 1e-12 * np.diag(hessian).max())
        while True:
            cost_new, last = np.inf, False
            try:
                step = np.linalg.solve(hessian + np.diag(damping * scale), -gradient)
                predicted = -(2.0 * gradient @ step + step @ hessian @ step)
                last = damping < 1e-2 and np.abs(step[:2]).max() < tolerance[0] and predicted <= tolerance[1] * cost
                if problem.plausible(problem.to_full(q + step)):
                    cost_new, hessian_new, gradient_new, residual_new = problem.normal_equations(q + step, not last)
            except np.linalg.LinAlgError:
                pass
            if np.isfinite(cost_new) and cost_new <= cost:
                break
            damping *= 10.0
            if damping > 1e6:
                return q, residual, hessian, iterations
        decrease = cost - cost_new
        q, residual, cost = q + step, residual_new, cost_new
        if last:
            break
        hessian, gradient = hessian_new, gradient_new
        damping = max(damping / 10.0, 1e-9)
        if decrease <= 1e-6 * cost:
            break
    return q, residual, hessian, iterations


def _solve(problem: _Problem, q0: np.ndarray, params: ModelParams, tolerance: tuple[float, float],
           max_iterations: int | None = None):
    """Minimise ``problem`` from ``q0``: ``(q, residual, J^T J, iterations)``."""
    max_iterations = params.max_iterations if max_iterations is None else max_iterations
    if params.solver == "lm" and problem.kern is not None and (q0.shape[0] > 14 or problem.sqrt_weights is not None):
        weights = problem.sqrt_weights if problem.sqrt_weights is not None else np.ones(problem.data.size)
        q, residual, hessian, iterations = problem.kern.levenberg_marquardt_ext(
            q0, problem.xx, problem.yy, problem.data, weights, PROFILES.index(problem.profile), problem.prior_centre,
            np.broadcast_to(np.asarray(problem.prior_weight, dtype=np.float64), (4,)).copy(), float(problem.half_size),
            int(max_iterations), float(tolerance[0]), float(tolerance[1]))
        return q, residual, hessian, int(iterations)
    if params.solver == "lm" and problem.kern is not None:
        q, residual, hessian, iterations = problem.kern.levenberg_marquardt(
            q0, problem.xx, problem.yy, problem.data, PROFILES.index(problem.profile), problem.prior_centre,
            float(problem.prior_weight), float(problem.half_size), int(params.max_iterations), float(tolerance[0]),
            float(tolerance[1]))
        return q, residual, hessian, int(iterations)
    if params.solver == "lm":
        return _levenberg_marquardt(problem, q0, max_iterations, tolerance)
    res = least_squares(lambda q: problem.residual_jac(q)[0], q0, jac=lambda q: problem.residual_jac(q)[1],
                        method="trf", x_scale="jac", max_nfev=max_iterations * 4)
    _, hessian, _, residual = problem.normal_equations(res.x)
    return res.x, residual, hessian, res.nfev


@dataclass
class _Outcome:
    """One fit of one profile, in crop-local coordinates, with its acceptance figures."""

    vec: np.ndarray
    profile: str
    reason: str
    cov: np.ndarray
    residual_variance: float
    reduced_chi2: float
    quality: dict


def _distance_to_edge(point, direction, half_extent) -> float:
    """Distance from ``point`` (inside) along unit ``direction`` to the crop's border."""
    distance = math.inf
    for p, u, half in zip(point, direction, half_extent):
        if abs(u) > 1e-9:
            distance = min(distance, (math.copysign(half, u) - p) / u)
    return float(distance)


def _median(values) -> float:
    """Median of a few numbers, as np.median (NaN if any is NaN)."""
    ordered = sorted(values)
    if any(math.isnan(v) for v in ordered):
        return math.nan
    half = len(ordered) // 2
    return float(ordered[half]) if len(ordered) % 2 else (ordered[half - 1] + ordered[half]) / 2.0


def _axis_separation_deg(vec) -> float:
    """The angle between the fit's two axes, degrees in [0, 90]."""
    separation = math.degrees(abs(vec[PHI2] - vec[PHI1])) % 180.0
    return min(separation, 180 - separation)


def _largest_eigenvalue_2x2(cov: np.ndarray) -> float:
    """Largest eigenvalue of a symmetric 2x2 matrix (its lower triangle, as eigvalsh)."""
    a, b, c = float(cov[0, 0]), float(cov[1, 0]), float(cov[1, 1])
    return 0.5 * (a + c) + math.hypot(0.5 * (a - c), b)


def _arm_figures(vec, profile, problem: _Problem, noise, half_extent):
    """Per arm (+u1, -u1, +u2, -u2): visible length beyond the central overlap, own
    least-squares amplitude over the fitted contrast, and model signal norm over noise."""
    xx, yy, data = problem.xx, problem.yy, problem.data
    extent = overlap_extent(vec[PHI1], vec[PHI2], vec[W])
    figures = []
    if problem.kern is not None:
        rows = problem.kern.arm_figures(vec, xx, yy, data, PROFILES.index(profile), extent, float(half_extent[0]),
                                        float(half_extent[1]), float(noise))
        return [tuple(row) for row in rows.tolist()]
    plane = vec[A] + vec[BX] * xx + vec[BY] * yy
    for k, phi in enumerate((vec[PHI1], vec[PHI2])):
        u = (math.cos(phi), math.sin(phi))
        d = -u[1] * (xx - vec[CX]) + u[0] * (yy - vec[CY])
        near = np.flatnonzero(np.abs(d) <= 0.5 * vec[W] + 2 * vec[S])
        d = d[near]
        t = u[0] * (xx[near] - vec[CX]) + u[1] * (yy[near] - vec[CY])
        signal, _ = _bar(d, t, vec[W], vec[S], vec[L1P + 2 * k], vec[L1M + 2 * k], profile, False)
        signal *= vec[C]
        excess = data[near] - plane[near]
        for sign, arm in ((1.0, L1P + 2 * k), (-1.0, L1M + 2 * k)):
            region = sign * t > extent + 2 * vec[S]
            model_arm = signal[region]
            energy = float(model_arm @ model_arm)
            amplitude = float(excess[region] @ model_arm / energy) if energy > 0 else 0.0
            edge = _distance_to_edge((vec[CX], vec[CY]), (sign * u[0], sign * u[1]), half_extent)
            visible = min(vec[arm], edge) - extent
            figures.append((visible, amplitude, math.sqrt(energy) / noise if noise > 0 else np.inf))
    return figures


def _early_geometry_reason(vec, params: ModelParams, box_local) -> str:
    """The geometric early tests shared by both fits: finite, centre near the box, axes apart."""
    if not np.all(np.isfinite(vec)):
        return "fit diverged"
    x0, y0, x1, y1 = box_local
    if not (x0 - 1 <= vec[CX] <= x1 + 1 and y0 - 1 <= vec[CY] <= y1 + 1):
        return "centre outside the box"
    if _axis_separation_deg(vec) < 0.8 * params.min_axis_separation_deg:
        return "axes too close to parallel"
    return ""


def _early_reason(vec, residual_variance, profile, noise, params: ModelParams, box_local, half_extent) -> str:
    """The cheap tests of :func:`_judge`, with margins, on the 2x2-binned fit (whose
    noise is half the pixels'): crops failing them skip the full-resolution fit."""
    reason = _early_geometry_reason(vec, params, box_local)
    if reason:
        return reason
    # a cheap floor for speed only (noise crops skip the full fit): far below what the
    # plain fit's information tests accept (measured: CNR 5 with blur 2 px peaks at ~2.8)
    cnr = abs(vec[C]) * across_peak(vec[W], vec[S], profile) / noise if noise > 0 else np.inf
    if cnr < EARLY_MIN_CNR:
        return f"contrast-to-noise {cnr:.1f} < {EARLY_MIN_CNR:g}"
    mismatch = params.mismatch_rel if profile == "bar" else params.mismatch_rel_double_edge
    allowance = 0.25 * noise * noise + (mismatch * vec[C]) ** 2
    chi2 = residual_variance / allowance if allowance > 0 else np.inf
    if chi2 > 2 * params.max_reduced_chi2:
        return f"reduced chi2 {chi2:.2f} > {params.max_reduced_chi2:g}"
    extent = overlap_extent(vec[PHI1], vec[PHI2], vec[W])
    for phi, arms in ((vec[PHI1], (L1P, L1M)), (vec[PHI2], (L2P, L2M))):
        for sign, arm in zip((1.0, -1.0), arms):
            edge = _distance_to_edge((vec[CX], vec[CY]), (sign * math.cos(phi), sign * math.sin(phi)), half_extent)
            if min(vec[arm], edge) - extent < 0.5 * params.min_arm_px:
                return "an arm is missing or too short"
    return ""


def _judge(vec, profile, problem: _Problem, residual, hessian, noise, params: ModelParams, half_extent, box_local):
    """Covariance, fit quality and the first failed acceptance test ('' if none), from the
    data residual and ``J^T J`` of the fit."""
    n = problem.data.size
    residual_variance = float(residual @ residual) / max(n - 14, 1)
    mismatch = params.mismatch_rel if profile == "bar" else params.mismatch_rel_double_edge
    allowance = noise * noise + (mismatch * vec[C]) ** 2
    chi2 = residual_variance / allowance if allowance > 0 else np.inf
    if problem.kern is not None:
        cov = residual_variance * problem.kern.centre_covariance_block(hessian)
    else:
        try:
            cov = residual_variance * np.linalg.inv(hessian)[:2, :2]
        except np.linalg.LinAlgError:
            cov = np.full((2, 2), np.nan)
    cnr = abs(vec[C]) * across_peak(vec[W], vec[S], profile) / noise if noise > 0 else np.inf
    blur = math.sqrt(max(vec[S] ** 2 - PIXEL_AREA_VARIANCE, 0.0))
    arms = _arm_figures(vec, profile, problem, noise, half_extent)
    quality = {"cnr": cnr, "pixels": float(n)}
    for i, (visible, amplitude, snr) in enumerate(arms):
        quality.update({f"arm{i}_visible_length": visible, f"arm{i}_amplitude": amplitude, f"arm{i}_snr": snr})
    visible = [v for v, _, _ in arms]
    x0, y0, x1, y1 = box_local
    finite_cov = bool(np.all(np.isfinite(cov)))
    sigma_max = math.sqrt(max(_largest_eigenvalue_2x2(cov), 0.0)) if finite_cov else np.inf
    tests = [
        (bool(np.all(np.isfinite(vec))), "fit diverged"),
        (_axis_separation_deg(vec) >= params.min_axis_separation_deg, "axes too close to parallel"),
        (x0 <= vec[CX] <= x1 and y0 <= vec[CY] <= y1, "centre outside the box"),
        (chi2 <= params.max_reduced_chi2, f"reduced chi2 {chi2:.2f} > {params.max_reduced_chi2:g}"),
        (blur <= params.max_blur_px, f"blurred: sigma {blur:.1f} px > {params.max_blur_px:g}"),
        (min(visible) >= params.min_arm_px, "an arm is missing or too short"),
        (min(visible) >= params.min_arm_ratio * max(visible), "arms of unequal length"),
        (all(params.min_arm_amplitude <= a <= 1 / params.min_arm_amplitude for _, a, _ in arms),
         "an arm's contrast disagrees with the cross"),
        (all(s >= params.min_arm_snr for _, _, s in arms), "an arm is too faint"),
        (vec[W] <= params.max_width_to_arm * (_median(visible) + overlap_extent(vec[PHI1], vec[PHI2], vec[W])),
         "bars too wide for their length"),
        (sigma_max <= params.max_plain_centre_sigma_px,
         f"centre too uncertain (sigma {sigma_max:.2f} px > {params.max_plain_centre_sigma_px:g})"),
    ]
    reason = next((why for ok, why in tests if not ok), "")
    return _Outcome(vec, profile, reason, cov, residual_variance, chi2, quality)


def _fit(vec0, profile, pixels, xx, yy, binned, params: ModelParams, early_reason, kern=None):
    """Fit one profile: most iterations on the 2x2-binned crop (4x fewer pixels, with
    the bin's area added to the blur), then full resolution to convergence.

    ``early_reason(vec, residual_variance)`` judges the binned fit cheaply; a non-empty
    reason skips the full-resolution fit. Returns ``(problem, vec, data residual, J^T J,
    iterations, reason)``.
    """
    prior_weight = _PRIOR_WEIGHT * abs(vec0[C])
    half_size = 0.5 * max(pixels.shape)
    vec = vec0.copy()
    values, bx, by = binned
    selected = _select_band(vec, bx, by, values, 4.0, 2.5, kern)
    if selected[0].size > 30:
        vec[S] = math.sqrt(vec[S] ** 2 + _BIN_VARIANCE)
        problem = _Problem(*selected, profile, vec0, prior_weight, half_size, kern)
        q, r, *_ = _solve(problem, problem.to_internal(vec), params, (0.05, 1e-2))
        residual_variance = float(r @ r) / max(r.size - 14, 1)
        vec = problem.to_full(q)
        vec[S] = math.sqrt(max(vec[S] ** 2 - _BIN_VARIANCE, 0.1))
        reason = early_reason(vec, residual_variance)
        if reason:
            return None, vec, None, None, 0, reason
    selected = _select_band(vec, xx, yy, pixels.ravel(), 3.5, 1.5, kern)
    problem = _Problem(*selected, profile, vec0, prior_weight, half_size, kern)
    q, residual, hessian, iterations = _solve(problem, problem.to_internal(vec), params,
                                             (params.centre_tolerance_px, 1e-2))
    return problem, problem.to_full(q), residual, hessian, iterations, ""


# --- the texture-tolerant fit ------------------------------------------------------------

_CAUCHY = 2.385  # Cauchy loss scale in residual sigmas: 95 % efficient on Gaussian noise


def _texture_suppressed(pixels: np.ndarray, finite: np.ndarray, size: int, polarity: int = 0) -> np.ndarray:
    """Morphological top-hats with a ``size x size`` square: ``polarity`` +1: the white
    top-hat ``f - open(f)`` (thin bright lines, as they were when narrower than the
    square), -1: minus the black one ``-(close(f) - f)`` (thin dark lines, negative),
    0: their sum (both; but the background wedges between two bright bars near their
    crossing are thin too, and come out negative). Smooth shading and the piecewise
    constant weave (straight steps, wide tows) come out ~0, but for its corners. NaN
    pixels stay NaN (they are filled with the crop's median for the filtering)."""
    if finite.all():
        src = pixels.astype(np.float32)
    else:
        src = np.where(finite, pixels, quantile(pixels[finite], 0.5)).astype(np.float32)
    kernel = np.ones((size, size), np.uint8)
    out = np.zeros(src.shape)
    if polarity >= 0:
        out += src - cv2.morphologyEx(src, cv2.MORPH_OPEN, kernel, borderType=cv2.BORDER_REPLICATE).astype(np.float64)
    if polarity <= 0:
        out -= cv2.morphologyEx(src, cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_REPLICATE).astype(np.float64) - src
    if not finite.all():
        out[~finite] = np.nan
    return out


def _mad_sigma(values: np.ndarray) -> float:
    """1.4826 x the median absolute value (a robust sigma of zero-centred values)."""
    values = values[np.isfinite(values)]
    return 1.4826 * quantile(np.abs(values), 0.5) if values.size else 0.0


def _cauchy_sqrt_weights(residual: np.ndarray, scale: float) -> np.ndarray:
    """Square roots of the IRLS weights of the Cauchy loss ``log(1 + (r / c)^2)``."""
    c = _CAUCHY * scale
    return 1.0 / np.sqrt(1.0 + (residual / c) ** 2)


def _evaluate_with(vec, xx, yy, profile, kern):
    """Model values of an extended vector: by the numba kernel when there is one (the
    same numbers to rounding), else :func:`evaluate`."""
    if kern is not None:
        return kern.evaluate_ext(vec, xx, yy, PROFILES.index(profile), False)[0]
    return evaluate(vec, xx, yy, profile)[0]


def _radon_directions(values: np.ndarray, bx: np.ndarray, by: np.ndarray, min_separation_deg: float):
    """The two axis directions (radians, image frame) of the longest straight lines of a
    (binned, positive) image: for every direction (1 degree steps) the sums of
    ``values - median`` along the lines of that direction, in unit bins across it; a
    direction's score is its largest (lightly smoothed) sum. The top score, and the top
    score at least ``min_separation_deg`` away from it, parabolically refined. Unlike
    the gradient histogram this weighs a line by its length times its contrast, so a
    faint long bar beats short texture segments and the sides of a bright bar."""
    finite = np.isfinite(values)
    v = np.where(finite, values - quantile(values[finite], 0.5), 0.0)
    count, step = 180, 1.0  # directions, degrees apart (a 60 px bar's peak is ~2 degrees wide)
    angles = np.radians((np.arange(count) + 0.5) * step)
    # a line along image direction phi has its across-coordinate -sin(phi) x + cos(phi) y
    across = np.outer(-np.sin(angles), bx) + np.outer(np.cos(angles), by)  # (count, N)
    reach = math.ceil(math.hypot(np.abs(bx).max(), np.abs(by).max())) + 1
    index = np.rint(across).astype(np.intp) + reach
    nbins = 2 * reach + 1
    sums = np.bincount((index + nbins * np.arange(count)[:, None]).ravel(), np.broadcast_to(v, index.shape).ravel(),
                       count * nbins).reshape(count, nbins)
    sums = 0.25 * sums[:, :-2] + 0.5 * sums[:, 1:-1] + 0.25 * sums[:, 2:]
    score = _smooth(sums.max(axis=1), 1.0, wrap=True)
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


def _extend(vec: np.ndarray, profile: str) -> np.ndarray:
    """The 14-vector as the extended one (:data:`EXTENDED_NAMES`): ``C2 = C``, ``W2 = W``,
    no wall asymmetry; 16 entries for "bar", 18 for "double_edge"."""
    extra = [vec[C], vec[W]] + ([0.0, 0.0] if profile == "double_edge" else [])
    return np.concatenate([vec, extra])


def _peak_extended(vec, k: int, profile: str) -> float:
    """Peak of bar ``k``'s across profile (its visible contrast over its contrast)."""
    width = vec[W] if k == 0 else vec[W2]
    if profile == "bar" or vec.shape[0] < 18:
        return across_peak(width, vec[S], profile)
    e = vec[E1 + k]
    g = math.exp(-0.5 * min(width / vec[S], 40.0) ** 2)
    return float(max(1.0 - e + (1.0 + e) * g, 1.0 + e + (1.0 - e) * g))


def _bar_signals(vec, xx, yy, profile, kern=None):
    """Each bar's own model signal ``C_k B_k`` at the pixels (two arrays)."""
    out = []
    for k in range(2):
        unit = vec.copy()
        unit[[A, BX, BY]] = 0.0
        unit[C], unit[C2] = (vec[C], 0.0) if k == 0 else (0.0, vec[C2])
        # B_k alone: the other bar's contrast 0 and no union term (its length 0 drops it)
        other = (L2P, L2M) if k == 0 else (L1P, L1M)
        unit[list(other)] = -1e6
        out.append(_evaluate_with(unit, xx, yy, profile, kern))
    return out


def _robust_arm_figures(vec, profile, xx, yy, data, sqrt_w, scale, half_extent, kern=None):
    """:func:`_arm_figures` of the extended fit: per arm (+u1, -u1, +u2, -u2) visible
    length beyond the central overlap, weighted least-squares amplitude over its own
    bar's contrast, and model signal norm over ``scale``."""
    extent = overlap_extent(vec[PHI1], vec[PHI2], max(vec[W], vec[W2]))
    plane = vec[A] + vec[BX] * xx + vec[BY] * yy
    signals = _bar_signals(vec, xx, yy, profile, kern)
    weights = sqrt_w * sqrt_w
    figures = []
    for k, phi in enumerate((vec[PHI1], vec[PHI2])):
        u = (math.cos(phi), math.sin(phi))
        d = -u[1] * (xx - vec[CX]) + u[0] * (yy - vec[CY])
        t = u[0] * (xx - vec[CX]) + u[1] * (yy - vec[CY])
        near = np.abs(d) <= 0.5 * vec[W + (W2 - W) * k] + 2 * vec[S]
        for sign, arm in ((1.0, L1P + 2 * k), (-1.0, L1M + 2 * k)):
            region = near & (sign * t > extent + 2 * vec[S])
            model_arm, excess, wr = signals[k][region], data[region] - plane[region], weights[region]
            energy = float(model_arm @ model_arm)
            weighted = float((wr * model_arm) @ model_arm)
            amplitude = float((wr * excess) @ model_arm / weighted) if weighted > 0 else 0.0
            edge = _distance_to_edge((vec[CX], vec[CY]), (sign * u[0], sign * u[1]), half_extent)
            visible = min(vec[arm], edge) - extent
            figures.append((visible, amplitude, math.sqrt(energy) / scale if scale > 0 else np.inf))
    return figures, signals


def _robust_fit(pixels, finite, xx, yy, params: ModelParams, box_local, half_extent, kern):
    """The texture-tolerant fit (see :func:`refine_model`): ``_Outcome`` (extended
    vector) or a rejection reason (str)."""
    white = _texture_suppressed(pixels, finite, params.tophat_px, 1)
    black = _texture_suppressed(pixels, finite, params.tophat_px, -1)
    tophat = white + black
    magnitude = white - black
    h, w = pixels.shape
    _, _, bx, by = _grids(h, w)
    binned = _binned(magnitude)
    phis = _radon_directions(binned, bx, by, params.min_axis_separation_deg)
    start = _coarse_start(magnitude, xx, yy, finite, (binned, bx, by), params, kern, phis)
    if isinstance(start, str):
        return start
    vec_start, hint = start
    order = [params.profile] if params.profile != "auto" else sorted(PROFILES, key=lambda p: p != hint)
    polarity_data = {}
    best = None
    for profile in order:
        vec = _extend(vec_start, profile)
        if profile == "double_edge" and hint == "bar":
            vec[C] *= 0.5
        # each bar's polarity: which top-hat is the stronger on its axis; bars of one
        # polarity are fitted on that one-sided top-hat (no artefacts between the bars)
        signs = []
        for k in range(2):
            single = vec.copy()
            single[[L1P, L1M] if k else [L2P, L2M]] = -1e6  # the other bar dropped
            width = vec[W2] if k else vec[W]
            on = _band_mask(single, xx, yy, 0.0, 0.5 * min(width, 2.0) - 0.5 * width) & finite.ravel()
            signs.append(1 if quantile(white.ravel()[on], 0.5) >= quantile(-black.ravel()[on], 0.5) else -1)
        polarity = signs[0] if signs[0] == signs[1] else 0
        if polarity not in polarity_data:
            data = {1: white, -1: black, 0: tophat}[polarity]
            polarity_data[polarity] = (data, robust_noise_sigma(data))
        data, noise = polarity_data[polarity]
        data_all = data.ravel()
        contrasts = _linear_contrasts(vec, profile, xx, yy, data_all, kern)
        if contrasts is None:
            return "degenerate crop"
        vec[[C, C2, A, BX, BY]] = contrasts
        _robust_arm_lengths(vec, xx, yy, data_all, finite.ravel())
        contrasts = _linear_contrasts(vec, profile, xx, yy, data_all, kern)
        if contrasts is None:
            return "degenerate crop"
        vec[[C, C2, A, BX, BY]] = contrasts
        weakest = min(abs(vec[c]) * _peak_extended(vec, k, profile) for k, c in enumerate((C, C2)))
        scale_floor = max(noise, params.robust_scale_floor * weakest)
        # the arm-length prior per arm, scaled by its own bar's contrast
        prior_weight = _PRIOR_WEIGHT * np.abs(vec[[C, C, C2, C2]])
        half_size = 0.5 * max(h, w)
        vec0 = vec.copy()
        iterations = 0
        sqrt_w = None
        outside = ~_band_mask(vec, xx, yy, 4.0, 4.0) & np.isfinite(data_all)
        clutter = _mad_sigma(data_all[outside] - quantile(data_all[outside], 0.5)) if outside.sum() >= 50 else 0.0
        reference = max(clutter, noise)
        early = ""
        for round_ in range(params.robust_rounds):
            # hopeless candidates (noise, texture) stop early, before the fit wanders
            early = _robust_early_reason(vec, profile, reference, params, box_local)
            if early:
                break
            sx, sy, sd = _select_band(vec, xx, yy, data_all, 3.5, 2.0)
            if sx.size < 30:
                break
            residual = _evaluate_with(vec, sx, sy, profile, kern) - sd
            # annealed: the first rounds nearly least squares (so that arms can still grow
            # into pixels the start left out), then down to the floor
            anneal = max(0.5 ** (round_ + 1), params.robust_scale_floor) * weakest
            scale = max(_mad_sigma(residual), scale_floor, anneal)
            sqrt_w = _cauchy_sqrt_weights(residual, scale)
            problem = _Problem(sx, sy, sd, profile, vec0, prior_weight, half_size, kern, sqrt_w)
            # the early rounds only set up the weights of the next: a few iterations each
            last_round = round_ == params.robust_rounds - 1
            q, _, _, its = _solve(problem, problem.to_internal(vec), params, (params.centre_tolerance_px, 1e-2),
                                  None if last_round else 8)
            iterations += its
            vec = problem.to_full(q)
            if not np.all(np.isfinite(vec)):
                break
        if early:
            outcome = _Outcome(vec, profile, early, NAN_COV, math.nan, math.inf, {"texture_tolerant": 1.0})
        else:
            outcome = _robust_judge(vec, profile, data, xx, yy, params, box_local, half_extent, noise, scale_floor,
                                    prior_weight, vec0, kern)
        outcome.quality["iterations"] = float(iterations)
        if best is None or (not outcome.reason and best.reason) or (
                bool(outcome.reason) == bool(best.reason) and outcome.reduced_chi2 < best.reduced_chi2):
            best = outcome
        if not best.reason:
            break
    return best


def _robust_arm_lengths(vec, xx, yy, data_all, finite):
    """Each arm's length re-estimated on the texture-suppressed crop (in place): the mean
    of the bar's band in unit bins along it (the bar's sign applied), smoothed over
    1.5 px (rendered thin walls break up into dots), followed outward from the central
    overlap to the last bin above 30 % of the bar's median level before 4 bins below it;
    an arm that reaches the crop's edge is taken 1 px past it."""
    extent = overlap_extent(vec[PHI1], vec[PHI2], max(vec[W], vec[W2]))
    for k in range(2):
        phi, width, sign = vec[PHI1 + k], vec[W + (W2 - W) * k], math.copysign(1.0, vec[C + (C2 - C) * k])
        u = (math.cos(phi), math.sin(phi))
        d = -u[1] * (xx - vec[CX]) + u[0] * (yy - vec[CY])
        t = u[0] * (xx - vec[CX]) + u[1] * (yy - vec[CY])
        band = (np.abs(d) <= 0.5 * width + 1.0) & finite
        if band.sum() < 10:
            continue
        profile, counts, lo = _binned_mean(t[band], sign * data_all[band])
        present = counts > 0.5
        profile = _smooth(np.where(present, profile, 0.0), 1.5)
        positions = np.arange(profile.size) + lo
        outside = present & (np.abs(positions) > extent + 2)
        if not outside.any():
            continue
        level = 0.3 * quantile(profile[outside], 0.5)
        if level <= 0:
            continue
        for step, index in ((1, L1P + 2 * k), (-1, L1M + 2 * k)):
            i = int(round(step * (extent + 2))) - lo
            last, gap, cut = i, 0, True
            while 0 <= i < profile.size:
                if present[i] and profile[i] >= level:
                    last, gap = i, 0
                elif present[i]:
                    gap += 1
                    if gap >= 4:
                        cut = False
                        break
                i += step
            vec[index] = abs(last + lo) + 0.5 + (1.0 if cut else 0.0)


def _robust_early_reason(vec, profile, reference, params: ModelParams, box_local) -> str:
    """The cheap tests of :func:`_robust_judge`, with margins (as :func:`_early_reason`),
    during the texture-tolerant fit: contrast to the start's clutter, axes, centre."""
    reason = _early_geometry_reason(vec, params, box_local)
    if reason:
        return reason
    cnr = min(abs(vec[c]) * _peak_extended(vec, k, profile) for k, c in enumerate((C, C2)))
    cnr = cnr / reference if reference > 0 else np.inf
    if cnr < 0.5 * params.min_cnr:
        return f"contrast-to-clutter {cnr:.1f} < {params.min_cnr:g}"
    return ""


def _linear_contrasts(vec, profile, xx, yy, data_all, kern=None):
    """``(C1, C2, a, bx, by)`` by linear least squares at the geometry of ``vec`` on its
    band's finite pixels, or None."""
    sx, sy, sd = _select_band(vec, xx, yy, data_all, 4.0, 2.5)
    if sx.size < 30:
        return None
    unit = vec.copy()
    unit[[A, BX, BY]] = 0.0
    columns = []
    for c1, c2 in ((1.0, 0.0), (0.0, 1.0)):
        unit[C], unit[C2] = c1, c2
        columns.append(_evaluate_with(unit, sx, sy, profile, kern))
    design = np.column_stack(columns + [np.ones(sx.size), sx, sy])
    try:
        return np.linalg.solve(design.T @ design, design.T @ sd)
    except np.linalg.LinAlgError:
        return None


def _robust_judge(vec, profile, tophat, xx, yy, params: ModelParams, box_local, half_extent, noise, scale_floor,
                  prior_weight, vec0, kern) -> _Outcome:
    """Acceptance of the texture-tolerant fit, against the local residual scale."""
    if not np.all(np.isfinite(vec)):
        return _Outcome(vec, profile, "fit diverged", NAN_COV, math.nan, math.inf, {})
    data_all = tophat.ravel()
    band = _band_mask(vec, xx, yy, 3.5, 2.0) & np.isfinite(data_all)
    sx, sy, sd = xx[band], yy[band], data_all[band]
    model = _evaluate_with(vec, sx, sy, profile, kern)
    residual = model - sd
    local = _mad_sigma(residual)  # the band's residual scale
    outside = ~_band_mask(vec, xx, yy, 4.0, 4.0) & np.isfinite(data_all)
    clutter = _mad_sigma(data_all[outside] - quantile(data_all[outside], 0.5)) if outside.sum() >= 50 else local
    scale = max(local, scale_floor)
    sqrt_w = _cauchy_sqrt_weights(residual, scale)
    problem = _Problem(sx, sy, sd, profile, vec0, prior_weight, 0.5 * max(tophat.shape), None, sqrt_w)
    _, hessian, _, weighted = problem.normal_equations(problem.to_internal(vec))
    n, p = sd.size, vec.shape[0]
    residual_variance = float(weighted @ weighted) / max(n - p, 1)
    try:
        cov = residual_variance * np.linalg.inv(hessian)[:2, :2]
    except np.linalg.LinAlgError:
        cov = np.full((2, 2), np.nan)
    mismatch = params.mismatch_rel_texture
    contrast = max(abs(vec[C]), abs(vec[C2]))
    reference = max(clutter, noise)
    allowance = reference * reference + (mismatch * contrast) ** 2
    chi2 = local * local / allowance if allowance > 0 else np.inf
    cnrs = [abs(vec[c]) * _peak_extended(vec, k, profile) / reference if reference > 0 else np.inf
            for k, c in enumerate((C, C2))]
    arms, signals = _robust_arm_figures(vec, profile, sx, sy, sd, sqrt_w, max(reference, 1e-300), half_extent, kern)
    # each bar explained: on the pixels where its signal is over half its peak, the
    # median of |residual| / |signal|
    mismatches = []
    for k, c in enumerate((C, C2)):
        peak = abs(vec[c]) * _peak_extended(vec, k, profile)
        on_bar = np.abs(signals[k]) >= 0.5 * peak
        ratio = np.abs(residual[on_bar]) / np.abs(signals[k][on_bar])
        mismatches.append(quantile(ratio, 0.5) if ratio.size >= 10 else np.inf)
    inliers = max(mismatches)
    blur = math.sqrt(max(vec[S] ** 2 - PIXEL_AREA_VARIANCE, 0.0))
    quality = {"cnr": min(cnrs), "cnr_bar1": cnrs[0], "cnr_bar2": cnrs[1], "pixels": float(n),
               "local_sigma": local, "clutter_sigma": clutter, "bar_mismatch": inliers,
               "contrast2": float(vec[C2]), "texture_tolerant": 1.0}
    quality["bar_width2"] = float(vec[W2])
    if p >= 18:
        quality.update(asymmetry1=float(vec[E1]), asymmetry2=float(vec[E2]))
    for i, (visible, amplitude, snr) in enumerate(arms):
        quality.update({f"arm{i}_visible_length": visible, f"arm{i}_amplitude": amplitude, f"arm{i}_snr": snr})
    visible = [v for v, _, _ in arms]
    x0, y0, x1, y1 = box_local
    finite_cov = bool(np.all(np.isfinite(cov)))
    sigma_max = math.sqrt(max(_largest_eigenvalue_2x2(cov), 0.0)) if finite_cov else np.inf
    tests = [
        (_axis_separation_deg(vec) >= params.min_axis_separation_deg, "axes too close to parallel"),
        (x0 <= vec[CX] <= x1 and y0 <= vec[CY] <= y1, "centre outside the box"),
        (min(cnrs) >= params.min_cnr, f"contrast-to-clutter {min(cnrs):.1f} < {params.min_cnr:g}"),
        (chi2 <= params.max_reduced_chi2, f"local reduced chi2 {chi2:.2f} > {params.max_reduced_chi2:g}"),
        (inliers <= params.max_bar_mismatch, f"bars unexplained: mismatch {inliers:.2f} > {params.max_bar_mismatch:g}"),
        (blur <= params.max_blur_px, f"blurred: sigma {blur:.1f} px > {params.max_blur_px:g}"),
        (min(visible) >= params.min_arm_px, "an arm is missing or too short"),
        (min(visible) >= params.min_arm_ratio * max(visible), "arms of unequal length"),
        (all(params.min_arm_amplitude <= a <= 1 / params.min_arm_amplitude for _, a, _ in arms),
         "an arm's contrast disagrees with its bar"),
        (all(s >= params.min_arm_snr for _, _, s in arms), "an arm is too faint"),
        (max(vec[W], vec[W2]) <= params.max_width_to_arm * (_median(visible) + overlap_extent(vec[PHI1], vec[PHI2], max(vec[W], vec[W2]))),
         "bars too wide for their length"),
        (sigma_max <= params.max_centre_sigma_px, "centre too uncertain"),
    ]
    reason = next((why for ok, why in tests if not ok), "")
    return _Outcome(vec, profile, reason, cov, residual_variance, chi2, quality)


def refine_model(image: np.ndarray, box, params: ModelParams, view: MarkerView | None = None) -> CrossFit:
    """Fit the cross model to the crop of ``box`` (image and box already validated).

    Parameters
    ----------
    image : (H, W) float64 image.
    box : ``(x0, y0, x1, y1)``, pixel coordinates (see Convention).
    params : :class:`ModelParams`.
    view : the camera and panel pose (:class:`~detector.refine.view.MarkerView`) for the
        relief fit's projected height vector, or None (estimated from the image).

    Returns
    -------
    :class:`~detector.refine.common.CrossFit` in full-image coordinates.
    """
    crop = crop_box(image, box, params.margin_px)
    if crop is None or min(crop.pixels.shape) < params.min_crop_px:
        return rejected("box too small or outside the image", box, "model")
    pixels = crop.pixels
    finite = np.isfinite(pixels)
    if not finite.all() and 1.0 - finite.mean() > params.max_nonfinite_fraction:
        return rejected("too many non-finite pixels", box, "model")
    h, w = pixels.shape
    ref_x, ref_y = (w - 1) / 2.0, (h - 1) / 2.0  # crop-local coordinates are centred
    xx, yy, bx, by = _grids(h, w)
    binned = (_binned(pixels), bx, by)
    kern = kernels(params.backend)
    start = _coarse_start(pixels, xx, yy, finite, binned, params, kern)
    if isinstance(start, str):
        return rejected(start, box, "model")
    vec_start, hint = start
    noise = robust_noise_sigma(pixels)
    box_local = (box[0] - crop.x0 - ref_x, box[1] - crop.y0 - ref_y, box[2] - crop.x0 - ref_x,
                 box[3] - crop.y0 - ref_y)
    half_extent = (ref_x + 0.5, ref_y + 0.5)
    order = [params.profile] if params.profile != "auto" else sorted(PROFILES, key=lambda p: p != hint)
    best = None
    for profile in order:
        vec0 = vec_start.copy()
        if profile == "double_edge" and hint == "bar":
            vec0[C] *= 0.5  # two wall lines carry about twice a bar's peak
        problem, vec, residual, hessian, iterations, reason = _fit(vec0, profile, pixels, xx, yy, binned, params,
                                                        lambda v, rv: _early_reason(v, rv, profile, noise, params,
                                                                                    box_local, half_extent), kern)
        if reason:
            outcome = _Outcome(vec, profile, reason, NAN_COV, math.nan, math.inf, {})
        else:
            outcome = _judge(vec, profile, problem, residual, hessian, noise, params, half_extent, box_local)
        outcome.quality["iterations"] = float(iterations)
        if best is None or (not outcome.reason and best.reason) or (
                bool(outcome.reason) == bool(best.reason) and outcome.reduced_chi2 < best.reduced_chi2):
            best = outcome
        if not best.reason:
            break
    plain = best
    if best.reason and params.texture_tolerant:
        robust = _robust_fit(pixels, finite, xx, yy, params, box_local, half_extent, kern)
        if isinstance(robust, _Outcome) and not robust.reason:
            best = robust
        elif isinstance(robust, _Outcome):
            best = _Outcome(robust.vec, robust.profile, f"{best.reason}; texture-tolerant fit: {robust.reason}",
                            robust.cov, robust.residual_variance, robust.reduced_chi2, robust.quality)
        else:
            best.reason = f"{best.reason}; texture-tolerant fit: {robust}"
    relief_on = params.relief == "image" or (params.relief == "view" and view is not None)
    origin = (crop.x0 + ref_x, crop.y0 + ref_y)
    fit = None
    if best.reason and relief_on and params.relief_rescue and plain.reason.startswith(RESCUABLE_REASONS):
        # the 2-D cross may fail only because it is not the relief (a wall beside the top
        # face is not a bar, a faint bar of two wall lines drifts onto the strong one): the
        # relief fit then starts from it, or from the coarse start, and is judged on its own
        fit, rescue_from = _rescue(pixels, finite, xx, yy, (plain.vec, vec_start), origin, params, view, noise,
                                   box_local, half_extent)
        if not isinstance(fit, str):
            fit.quality["relief_rescued"] = 1.0
            best = _Outcome(rescue_from, plain.profile, "", plain.cov, plain.residual_variance, plain.reduced_chi2,
                            dict(plain.quality))
        elif fit:
            best.reason = f"{best.reason}; relief fit: {fit}"
    vec = best.vec
    x, y = origin[0] + vec[CX], origin[1] + vec[CY]
    if best.reason:
        return rejected(best.reason, box, "model", candidate_x=x, candidate_y=y, **best.quality)
    relief = {}
    if relief_on:
        if fit is None:
            fit = _relief(pixels, finite, xx, yy, vec, origin, params, view, noise, half_extent)
        if isinstance(fit, str):
            return rejected(f"relief fit: {fit}", box, "model", candidate_x=x, candidate_y=y, **best.quality)
        x, y = origin[0] + fit.centre[0], origin[1] + fit.centre[1]
        best.cov = fit.cov[:2, :2].copy()
        best.quality.update(fit.quality)
        relief = dict(height_vector=(float(fit.p[0]), float(fit.p[1])),
                      base_centre=(float(x - fit.p[0]), float(y - fit.p[1])), relief_cov=fit.cov, view=fit.view)
    angles = tuple(direction_deg((math.cos(phi), math.sin(phi))) for phi in (vec[PHI1], vec[PHI2]))
    return CrossFit(float(x), float(y), True, "", angles, best.cov, "model", tuple(box), **relief,
                    bar_width=float(vec[W]), blur_sigma=math.sqrt(max(vec[S] ** 2 - PIXEL_AREA_VARIANCE, 0.0)),
                    contrast=float(vec[C]), profile=best.profile,
                    noise_sigma=best.quality.get("clutter_sigma", noise),
                    residual_variance=best.residual_variance, reduced_chi2=best.reduced_chi2,
                    quality=best.quality)


def _rescuable(vec, params: ModelParams, box_local) -> bool:
    """Whether a rejected 2-D fit is a place to start the relief fit from: finite, its
    centre in the box, its axes apart."""
    if vec is None or not np.all(np.isfinite(vec[:14])):
        return False
    x0, y0, x1, y1 = box_local
    return bool(x0 <= vec[CX] <= x1 and y0 <= vec[CY] <= y1
                and _axis_separation_deg(vec) >= params.min_axis_separation_deg)


def _unsigned_start(pixels, finite, xx, yy, phis, midpoint: bool = False):
    """A start for the relief fit at known axes ``phis``: each bar's line and arm ends from
    the projections of ``|crop - median|``, so that a bar whose visible wall is bright
    beside one whose wall is dark (a tilted view under a ring light) is found as well;
    with ``midpoint``, the centre is the middle of the first bar's extent (its arms are
    equal), for a second bar too faint to place itself (its wall seen edge-on). None
    when a projection holds no bar."""
    flat = np.abs(_residual(pixels, finite)).ravel()
    flat = flat - quantile(flat, 0.5)
    normals = np.array([[-math.sin(phi), math.cos(phi)] for phi in phis])
    offsets = normals @ np.array([xx, yy])
    bars = []
    for k in range(2):
        profile, lo = _projection(offsets[k], flat)
        bar = None if profile is None else _bar_across(profile, lo)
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
        (plus, _), (minus, _) = _arm_extent(t, flat[band], 0.0)
        centre = centre + 0.5 * (plus - minus) * u
    return _start_geometry(flat, xx, yy, phis, offsets, bars, centre)


def _rescue(pixels, finite, xx, yy, vecs, origin, params: ModelParams, view, noise, box_local, half_extent):
    """The relief fit from a rejected 2-D fit: from each of ``vecs`` (the 2-D fit, the
    coarse start) that is usable, then, with a view, from the coarse start redone with each
    of its axes and the axis perpendicular to it on the panel (a faint bar of two thin wall
    lines loses the axis search to texture or noise; the strong bar's axis and the view
    give it back). The first accepted fit and its start, else the last reason ('' if none
    could start) and None."""
    starts = [v for v in vecs if _rescuable(v, params, box_local)]
    coarse = vecs[-1]
    if view is not None and coarse is not None:
        for axis, midpoint in ((PHI1, False), (PHI2, False), (PHI1, True), (PHI2, True)):
            starts.append((float(coarse[axis]), midpoint))
    reason = ""
    for start in starts:
        if isinstance(start, tuple):
            phi, midpoint = start
            other = view.perpendicular(origin[0] + coarse[CX], origin[1] + coarse[CY], phi)
            start = None if other is None else _unsigned_start(pixels, finite, xx, yy, (phi, other), midpoint)
            if start is None or not _rescuable(start, params, box_local):
                continue
        fit = _relief(pixels, finite, xx, yy, start, origin, params, view, noise, half_extent, rescued=True)
        if not isinstance(fit, str):
            return fit, start
        reason = fit
    return reason, None


def _relief(pixels, finite, xx, yy, vec, origin, params: ModelParams, view: MarkerView | None, noise: float,
            half_extent, rescued: bool = False) -> ReliefFit | str:
    """The relief fit (:func:`detector.refine.relief.fit_relief`) on the bars' band, started
    from the accepted 2-D fit ``vec``, in crop-local pixels (``origin``: the crop's reference
    point in the image), with its acceptance figures in ``quality``; or a reason string."""
    phis = (float(vec[PHI1]), float(vec[PHI2]))
    start = ReliefStart(float(vec[CX]), float(vec[CY]), *phis, float(vec[S]), tuple(float(v) for v in vec[L1P:L2M + 1]))
    geometry, dims = None, params.marker
    if view is not None:
        dims = view.dims
        geometry = view.bar_geometry(origin[0] + vec[CX], origin[1] + vec[CY], phis)
        if geometry is None:
            return "the view's ray misses the panel"
    use = _band_mask(vec, xx, yy, margin_sigmas=2.5, margin_px=6.0) & finite.ravel()
    fit = fit_relief(pixels, use, xx, yy, start, dims, geometry, params.relief_free_top)
    if isinstance(fit, str):
        return fit
    shift = math.hypot(fit.centre[0] - vec[CX], fit.centre[1] - vec[CY])
    if not shift <= params.max_relief_shift_px:
        return f"centre moved {shift:.1f} px from the 2-D fit's (> {params.max_relief_shift_px:g})"
    if view is not None and not rescued:
        # an accepted 2-D cross's bar lies on its top face, a wall or the wall's mirror image:
        # across bar j within 2 |b_j| + draft + half the top face of the top-face axis (a
        # weave's steps can pull the relief fit further, along the other bar)
        for phi, g in zip(fit.phis, fit.geometry):
            across = abs(-math.sin(phi) * (fit.centre[0] - vec[CX]) + math.cos(phi) * (fit.centre[1] - vec[CY]))
            if across > 2.0 * abs(g.offset) + g.draft + 0.5 * g.width + 0.5:
                return f"centre moved {across:.1f} px across a bar from the 2-D fit's, beyond its walls"
    sigma = math.sqrt(max(_largest_eigenvalue_2x2(fit.cov[:2, :2]), 0.0))
    if not sigma <= params.max_relief_centre_sigma_px:
        return f"centre sigma {sigma:.2f} px > {params.max_relief_centre_sigma_px:g}"
    if not (abs(fit.centre[0]) <= half_extent[0] and abs(fit.centre[1]) <= half_extent[1]):
        return "centre outside the crop"
    contrast = max(abs(fit.amplitudes[k]) for k in ("wall1+", "wall1-", "wall2+", "wall2-"))
    allowance = noise * noise + (params.mismatch_rel_relief * contrast) ** 2
    chi2 = fit.residual_variance / allowance if allowance > 0 else math.inf
    if not chi2 <= params.max_reduced_chi2:
        return f"reduced chi2 {chi2:.2f} > {params.max_reduced_chi2:g}"
    for amplitude, signal in zip(fit.arm_amplitudes, fit.arm_signals):
        if not params.min_arm_amplitude <= amplitude <= 1.0 / params.min_arm_amplitude:
            return "an arm's contrast disagrees with the cross"
        if noise > 0 and signal / noise < params.min_arm_snr:
            return "an arm is too faint"
    expected = None
    if view is not None:  # the arm length the view predicts: half the marker's size, seen at the centre
        g = fit.geometry
        expected = [0.5 * view.dims.size_mm * g[1 - j].width / view.dims.bar_width_mm for j in range(2)]
    for j, phi in enumerate(fit.phis):
        for sign, arm in zip((1.0, -1.0), fit.arms[2 * j:2 * j + 2]):
            edge = _distance_to_edge(tuple(fit.centre), (sign * math.cos(phi), sign * math.sin(phi)), half_extent)
            longest = expected[j] if expected is not None else max(fit.arms)
            # an arm cut by the crop must reach its edge, and show at least min_arm_ratio of itself
            # or of the crop's extent beyond the centre, never less than min_arm_px
            need = max(min(params.min_arm_ratio * longest, edge - 1.0), params.min_arm_px)
            if min(arm, edge) < need:
                return "an arm is missing or too short"
    if view is not None:  # the view's own p at the fitted centre (the fit used it at the start's)
        fit.p = np.asarray(view.height_vector(origin[0] + fit.centre[0], origin[1] + fit.centre[1]), dtype=np.float64)
    fit.quality.update(relief_shift_px=shift, relief_residual_variance=fit.residual_variance, relief_blur=fit.s,
                       relief_reduced_chi2=chi2)
    return fit
