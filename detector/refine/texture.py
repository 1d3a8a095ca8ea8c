"""The texture-tolerant fit of the "model" refiner, run when the plain fit is rejected.

Rendered and real crosses do not sit on a plane: the panel is a twill weave of bright and
dark tows, a bar's two walls differ, and the two bars differ from each other (in DoLP a
wall's polarization depends on its orientation to the light). This fit:

1. fits the crop's morphological top-hats (``tophat_px`` square): the white one
   ``f - open(f)`` for bright bars, the black one ``close(f) - f`` for dark ones, their
   difference for one of each: lines narrower than the square are kept as they are,
   the weave's tows and straight steps and any shading go to ~0 (its corners do not);
2. finds the axes by a Radon-like search (:func:`detector.refine.start.radon_directions`),
   then the projections of the coarse start, each bar's polarity, and arm lengths
   followed along each bar;
3. fits the extended vector (:data:`detector.refine.cross.EXTENDED_NAMES`: each bar its
   own contrast ``C2`` and width ``W2``; "double_edge" each bar its wall-line asymmetry
   ``E1, E2`` within +-0.6) with a Cauchy loss by iteratively reweighted least squares:
   ``robust_rounds`` rounds, the scale annealed from half the weaker bar's peak down to
   ``robust_scale_floor`` of it (or the local residual MAD, or the noise, if larger), so
   that outliers (weave corners, false-DoLP edges, Monte Carlo fireflies) stop pulling;
4. is judged against the *local* residual scale (:func:`detector.refine.accept.judge_texture`).

Convention: pixels
    As :mod:`detector.refine.cross`: crop-local pixel-centre coordinates ``(X, Y)``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from detector.refine.accept import Outcome, better, judge_texture, texture_early_reason
from detector.refine.common import NAN_COV, quantile, robust_noise_sigma
from detector.refine.cross import (BX, BY, C2, CX, CY, L1M, L1P, L2M, L2P, PHI1, PHI2, PROFILES, A, C, W, W2,
                                   bar_peak, combine, extend, overlap_extent)
from detector.refine.solve import PRIOR_WEIGHT, Problem, solve
from detector.refine.start import binned_crop, binned_mean, follow_arm, grids, smooth, smoothing_kernel
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

CAUCHY = 2.385  # Cauchy loss scale in residual sigmas: 95 % efficient on Gaussian noise


def texture_suppressed(pixels: np.ndarray, finite: np.ndarray, size: int, polarity: int = 0) -> np.ndarray:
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


def mad_sigma(values: np.ndarray) -> float:
    """1.4826 x the median absolute value (a robust sigma of zero-centred values)."""
    values = values[np.isfinite(values)]
    return 1.4826 * quantile(np.abs(values), 0.5) if values.size else 0.0


def cauchy_sqrt_weights(residual: np.ndarray, scale: float) -> np.ndarray:
    """Square roots of the IRLS weights of the Cauchy loss ``log(1 + (r / c)^2)``."""
    c = CAUCHY * scale
    return 1.0 / np.sqrt(1.0 + (residual / c) ** 2)


def linear_contrasts(vec, profile, xx, yy, data_all, backend):
    """``(C1, C2, a, bx, by)`` by linear least squares at the geometry of ``vec`` on its
    band's finite pixels, or None."""
    sx, sy, sd = backend.select_band(vec, xx, yy, data_all, 4.0, 2.5)
    if sx.size < 30:
        return None
    b1, b2 = backend.bar_values(vec, sx, sy, profile)
    # the model's columns of C1 and C2 (cross.evaluate's at C1 = 1, C2 = 0 and the reverse)
    design = np.column_stack([b1 - 0.5 * b1 * b2, b2 - 0.5 * b1 * b2, np.ones(sx.size), sx, sy])
    try:
        return np.linalg.solve(design.T @ design, design.T @ sd)
    except np.linalg.LinAlgError:
        return None


def robust_arm_lengths(vec, xx, yy, data_all, finite):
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
        profile, counts, lo = binned_mean(t[band], sign * data_all[band])
        if profile.size < smoothing_kernel(1.5).size:
            # a bar shorter than its smoothing kernel (a tiny box): nothing to re-estimate, and
            # np.convolve's "same" would come back longer than the profile (it had raised a
            # ValueError out of refine_cross on a quarter-resolution crop)
            continue
        present = counts > 0.5
        profile = smooth(np.where(present, profile, 0.0), 1.5)
        positions = np.arange(profile.size) + lo
        outside = present & (np.abs(positions) > extent + 2)
        if not outside.any():
            continue
        level = 0.3 * quantile(profile[outside], 0.5)
        if level <= 0:
            continue
        above = present & (profile >= level)
        for step, index in ((1, L1P + 2 * k), (-1, L1M + 2 * k)):
            last, cut = follow_arm(above, present, int(round(step * (extent + 2))) - lo, step, 4)
            vec[index] = abs(last + lo) + 0.5 + (1.0 if cut else 0.0)


def fit_texture(pixels, finite, xx, yy, params, box_local, half_extent, backend):
    """The texture-tolerant fit (module docstring) of a crop (``params``: the refiner's
    :class:`~detector.refine.model.ModelParams`): an :class:`Outcome` (extended vector),
    or a rejection reason (str)."""
    white = texture_suppressed(pixels, finite, params.tophat_px, 1)
    black = texture_suppressed(pixels, finite, params.tophat_px, -1)
    tophat = white + black
    magnitude = white - black
    h, w = pixels.shape
    _, _, bx, by = grids(h, w)
    binned = binned_crop(magnitude)
    phis = backend.radon_directions(binned, bx, by, params.min_axis_separation_deg)
    start = backend.coarse_start(magnitude, xx, yy, finite, (binned, bx, by), params.min_axis_separation_deg, phis)
    if isinstance(start, str):
        return start
    vec_start, hint = start
    order = [params.profile] if params.profile != "auto" else sorted(PROFILES, key=lambda p: p != hint)
    polarity_data = {}
    best = None
    for profile in order:
        vec = extend(vec_start, profile)
        if profile == "double_edge" and hint == "bar":
            vec[C] *= 0.5
        # each bar's polarity: which top-hat is the stronger on its axis; bars of one
        # polarity are fitted on that one-sided top-hat (no artefacts between the bars)
        signs = []
        for k in range(2):
            single = vec.copy()
            single[[L1P, L1M] if k else [L2P, L2M]] = -1e6  # the other bar dropped
            width = vec[W2] if k else vec[W]
            on = backend.band_mask(single, xx, yy, 0.0, 0.5 * min(width, 2.0) - 0.5 * width) & finite.ravel()
            signs.append(1 if quantile(white.ravel()[on], 0.5) >= quantile(-black.ravel()[on], 0.5) else -1)
        polarity = signs[0] if signs[0] == signs[1] else 0
        if polarity not in polarity_data:
            data = {1: white, -1: black, 0: tophat}[polarity]
            polarity_data[polarity] = (data, robust_noise_sigma(data))
        data, noise = polarity_data[polarity]
        data_all = data.ravel()
        contrasts = linear_contrasts(vec, profile, xx, yy, data_all, backend)
        if contrasts is None:
            return "degenerate crop"
        vec[[C, C2, A, BX, BY]] = contrasts
        robust_arm_lengths(vec, xx, yy, data_all, finite.ravel())
        contrasts = linear_contrasts(vec, profile, xx, yy, data_all, backend)
        if contrasts is None:
            return "degenerate crop"
        vec[[C, C2, A, BX, BY]] = contrasts
        weakest = min(abs(vec[c]) * bar_peak(vec, k, profile) for k, c in enumerate((C, C2)))
        scale_floor = max(noise, params.robust_scale_floor * weakest)
        # the arm-length prior per arm, scaled by its own bar's contrast
        prior_weight = PRIOR_WEIGHT * np.abs(vec[[C, C, C2, C2]])
        half_size = 0.5 * max(h, w)
        vec0 = vec.copy()
        iterations = 0
        sqrt_w = None
        outside = ~backend.band_mask(vec, xx, yy, 4.0, 4.0) & np.isfinite(data_all)
        clutter = mad_sigma(data_all[outside] - quantile(data_all[outside], 0.5)) if outside.sum() >= 50 else 0.0
        reference = max(clutter, noise)
        early = ""
        for round_ in range(params.robust_rounds):
            # hopeless candidates (noise, texture) stop early, before the fit wanders
            early = texture_early_reason(vec, profile, reference, params, box_local)
            if early:
                break
            sx, sy, sd = backend.select_band(vec, xx, yy, data_all, 3.5, 2.0)
            if sx.size < 30:
                break
            residual = backend.evaluate(vec, sx, sy, profile) - sd
            # annealed: the first rounds nearly least squares (so that arms can still grow
            # into pixels the start left out), then down to the floor
            anneal = max(0.5 ** (round_ + 1), params.robust_scale_floor) * weakest
            scale = max(mad_sigma(residual), scale_floor, anneal)
            sqrt_w = cauchy_sqrt_weights(residual, scale)
            problem = Problem(sx, sy, sd, profile, vec0, prior_weight, half_size, sqrt_w)
            # the early rounds only set up the weights of the next: a few iterations each
            last_round = round_ == params.robust_rounds - 1
            q, _, _, its = solve(problem, problem.to_internal(vec), params.solver, backend,
                                 (params.centre_tolerance_px, 1e-2), params.max_iterations if last_round else 8)
            iterations += its
            vec = problem.to_full(q)
            if not np.all(np.isfinite(vec)):
                break
        if early:
            outcome = Outcome(vec, profile, early, NAN_COV, math.nan, math.inf, {"texture_tolerant": 1.0})
        else:
            outcome = _judged(vec, profile, data, xx, yy, params, box_local, half_extent, noise, scale_floor,
                              prior_weight, vec0, backend)
        outcome.quality["iterations"] = float(iterations)
        if better(outcome, best):
            best = outcome
        if not best.reason:
            break
    return best


def _judged(vec, profile, tophat, xx, yy, params, box_local, half_extent, noise, scale_floor, prior_weight, vec0,
            backend) -> Outcome:
    """The texture-tolerant fit's figures on its band (the residual scale there, the clutter
    away from the bars, the covariance of the weighted fit) and its verdict
    (:func:`detector.refine.accept.judge_texture`)."""
    if not np.all(np.isfinite(vec)):
        return Outcome(vec, profile, "fit diverged", NAN_COV, math.nan, math.inf, {})
    data_all = tophat.ravel()
    sx, sy, sd = backend.select_band(vec, xx, yy, data_all, 3.5, 2.0)
    b1, b2 = backend.bar_values(vec, sx, sy, profile)
    model = combine(vec, sx, sy, b1, b2)
    residual = model - sd
    local = mad_sigma(residual)  # the band's residual scale
    outside = ~backend.band_mask(vec, xx, yy, 4.0, 4.0) & np.isfinite(data_all)
    clutter = mad_sigma(data_all[outside] - quantile(data_all[outside], 0.5)) if outside.sum() >= 50 else local
    sqrt_w = cauchy_sqrt_weights(residual, max(local, scale_floor))
    problem = Problem(sx, sy, sd, profile, vec0, prior_weight, 0.5 * max(tophat.shape), sqrt_w)
    _, hessian, _, weighted = backend.normal_equations(problem, problem.to_internal(vec))
    residual_variance = float(weighted @ weighted) / max(sd.size - vec.shape[0], 1)
    try:
        cov = residual_variance * np.linalg.inv(hessian)[:2, :2]
    except np.linalg.LinAlgError:
        cov = np.full((2, 2), np.nan)
    signals = (vec[C] * b1, vec[C2] * b2)  # each bar's own model signal C_k B_k
    return judge_texture(vec, profile, (sx, sy, sd, model, sqrt_w), signals, local, clutter, noise, cov,
                         residual_variance, params, box_local, half_extent, backend)
