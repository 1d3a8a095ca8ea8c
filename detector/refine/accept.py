"""Acceptance of the "model" refiner's fits: the figures each test needs, and the tests.

A fit is accepted when the model explains the crop (reduced chi^2 against the noise and a
model-mismatch allowance) and is a complete cross whose centre is well determined: four
arms, each long enough, of one strength and well above the noise, bars not too wide or
blurred, and the centre's own standard deviation small. The plain 2-D fit, the
texture-tolerant fit and the relief fit share those cross tests (:func:`cross_tests`);
each adds what its residuals mean (:func:`judge`, :func:`judge_texture`,
:func:`judge_relief`). A rejection's reason is the first failed test's.

Convention: pixels
    As :mod:`detector.refine.cross`: crop-local pixel-centre coordinates ``(X, Y)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from detector.refine.common import quantile
from detector.refine.cross import (BX, BY, C2, CX, CY, E1, L1M, L1P, L2M, L2P, PHI1, PHI2, PIXEL_AREA_VARIANCE, A, C,
                                   S, W, W2, _bar, across_peak, axis_separation_deg, bar_peak, contrasts,
                                   overlap_extent, widths)
from detector.refine.view import view_arm_lengths
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

EARLY_MIN_CNR = 1.5  # the plain fit's early speed gate on the binned fit's contrast-to-noise
#: with a view, an accepted 2-D cross lies on the visible walls, on the base's side of the
#: top face: the relief fit started from it must move toward the top face, along p by at
#: least this fraction of |p| (development renders, 37 accepted fits <= 0.5 px off moved
#: 1.25-2x |p|; four 1.2-4.1 px off moved -2.4 to +0.1 px) ...
MIN_MOVE_ALONG_P = 0.5
#: ... where |p| is at least this (px): below it the walls are thin and the 2-D cross
#: already sits on the top face
MIN_P_FOR_MOVE_PX = 0.3


@dataclass
class Outcome:
    """One fit of one profile, in crop-local coordinates, with its acceptance figures."""

    vec: np.ndarray
    profile: str
    reason: str
    cov: np.ndarray
    residual_variance: float
    reduced_chi2: float
    quality: dict


def better(outcome: Outcome, best: Outcome | None) -> bool:
    """Whether ``outcome`` (one profile's fit) should replace ``best``: an accepted fit beats a
    rejected one, and between two alike the lower reduced chi^2 wins."""
    return best is None or (not outcome.reason and bool(best.reason)) or (
        bool(outcome.reason) == bool(best.reason) and outcome.reduced_chi2 < best.reduced_chi2)


def distance_to_edge(point, direction, half_extent) -> float:
    """Distance from ``point`` (inside) along unit ``direction`` to the crop's border."""
    distance = math.inf
    for p, u, half in zip(point, direction, half_extent):
        if abs(u) > 1e-9:
            distance = min(distance, (math.copysign(half, u) - p) / u)
    return float(distance)


def median(values) -> float:
    """Median of a few numbers, as np.median (NaN if any is NaN)."""
    ordered = sorted(values)
    if any(math.isnan(v) for v in ordered):
        return math.nan
    half = len(ordered) // 2
    return float(ordered[half]) if len(ordered) % 2 else (ordered[half - 1] + ordered[half]) / 2.0


def largest_eigenvalue_2x2(cov: np.ndarray) -> float:
    """Largest eigenvalue of a symmetric 2x2 matrix (its lower triangle, as eigvalsh)."""
    a, b, c = float(cov[0, 0]), float(cov[1, 0]), float(cov[1, 1])
    return 0.5 * (a + c) + math.hypot(0.5 * (a - c), b)


def centre_sigma(cov: np.ndarray) -> float:
    """The centre's largest standard deviation (inf for a non-finite covariance)."""
    if not np.all(np.isfinite(cov)):
        return math.inf
    return math.sqrt(max(largest_eigenvalue_2x2(cov), 0.0))


def arm_figures(vec, profile, xx, yy, data, weights, scale, half_extent):
    """Per arm (+u1, -u1, +u2, -u2): the visible length beyond the central overlap, the
    arm's own least-squares amplitude (weighted by ``weights``, or not) over its bar's
    contrast, and its model signal norm over ``scale``: ``[(visible, amplitude, snr)]``.

    The sums run over the pixels within ``w_k/2 + 2 s`` of bar k's axis and more than
    ``overlap + 2 s`` from the centre along it; ``xx, yy, data`` are the fit's pixels.
    """
    w1, w2 = widths(vec)
    extent = overlap_extent(vec[PHI1], vec[PHI2], max(w1, w2))
    plane = vec[A] + vec[BX] * xx + vec[BY] * yy
    figures = []
    for k, (phi, width, contrast) in enumerate(zip((vec[PHI1], vec[PHI2]), (w1, w2), contrasts(vec))):
        u = (math.cos(phi), math.sin(phi))
        d = -u[1] * (xx - vec[CX]) + u[0] * (yy - vec[CY])
        near = np.flatnonzero(np.abs(d) <= 0.5 * width + 2 * vec[S])
        d = d[near]
        t = u[0] * (xx[near] - vec[CX]) + u[1] * (yy[near] - vec[CY])
        e = vec[E1 + k] if vec.shape[0] >= 18 else 0.0
        signal, _ = _bar(d, t, width, vec[S], vec[L1P + 2 * k], vec[L1M + 2 * k], e, profile, False)
        signal *= contrast
        excess = data[near] - plane[near]
        for sign, arm in ((1.0, L1P + 2 * k), (-1.0, L1M + 2 * k)):
            region = sign * t > extent + 2 * vec[S]
            model_arm = signal[region]
            energy = float(model_arm @ model_arm)
            if weights is None:
                amplitude = float(excess[region] @ model_arm / energy) if energy > 0 else 0.0
            else:
                wr = weights[near][region]
                weighted = float((wr * model_arm) @ model_arm)
                amplitude = float((wr * excess[region]) @ model_arm / weighted) if weighted > 0 else 0.0
            edge = distance_to_edge((vec[CX], vec[CY]), (sign * u[0], sign * u[1]), half_extent)
            visible = min(vec[arm], edge) - extent
            figures.append((visible, amplitude, math.sqrt(energy) / scale if scale > 0 else np.inf))
    return figures


def arm_quality(arms) -> dict:
    """The arm figures as ``quality`` entries."""
    quality = {}
    for i, (visible, amplitude, snr) in enumerate(arms):
        quality.update({f"arm{i}_visible_length": visible, f"arm{i}_amplitude": amplitude, f"arm{i}_snr": snr})
    return quality


def cross_tests(vec, arms, sigma: float, max_sigma: float, params, amplitude_reason: str) -> list[tuple[bool, str]]:
    """The tests every 2-D fit of a cross must pass (in this order, after its own): not
    blurred away, four arms long enough, of equal length and strength and above the
    noise, bars not too wide for their arms, and the centre's sigma within ``max_sigma``."""
    widest = max(widths(vec))
    visible = [v for v, _, _ in arms]
    blur = math.sqrt(max(vec[S] ** 2 - PIXEL_AREA_VARIANCE, 0.0))
    return [
        (blur <= params.max_blur_px, f"blurred: sigma {blur:.1f} px > {params.max_blur_px:g}"),
        (min(visible) >= params.min_arm_px, "an arm is missing or too short"),
        (min(visible) >= params.min_arm_ratio * max(visible), "arms of unequal length"),
        (all(params.min_arm_amplitude <= a <= 1 / params.min_arm_amplitude for _, a, _ in arms), amplitude_reason),
        (all(s >= params.min_arm_snr for _, _, s in arms), "an arm is too faint"),
        (widest <= params.max_width_to_arm * (median(visible) + overlap_extent(vec[PHI1], vec[PHI2], widest)),
         "bars too wide for their length"),
        (sigma <= max_sigma, f"centre too uncertain (sigma {sigma:.2f} px > {max_sigma:g})"),
    ]


def verdict(tests) -> str:
    """The first failed test's reason, or '' when all pass."""
    return next((why for ok, why in tests if not ok), "")


def early_geometry_reason(vec, params, box_local) -> str:
    """The geometric early tests shared by both fits: finite, centre near the box, axes apart."""
    if not np.all(np.isfinite(vec)):
        return "fit diverged"
    x0, y0, x1, y1 = box_local
    if not (x0 - 1 <= vec[CX] <= x1 + 1 and y0 - 1 <= vec[CY] <= y1 + 1):
        return "centre outside the box"
    if axis_separation_deg(vec) < 0.8 * params.min_axis_separation_deg:
        return "axes too close to parallel"
    return ""


def _mismatch(profile, params) -> float:
    return params.mismatch_rel if profile == "bar" else params.mismatch_rel_double_edge


def early_reason(vec, residual_variance, profile, noise, params, box_local, half_extent) -> str:
    """The cheap tests of :func:`judge`, with margins, on the 2x2-binned fit (whose noise
    is half the pixels'): crops failing them skip the full-resolution fit."""
    reason = early_geometry_reason(vec, params, box_local)
    if reason:
        return reason
    # a cheap floor for speed only (noise crops skip the full fit): far below what the
    # plain fit's information tests accept (measured: CNR 5 with blur 2 px peaks at ~2.8)
    cnr = abs(vec[C]) * across_peak(vec[W], vec[S], profile) / noise if noise > 0 else np.inf
    if cnr < EARLY_MIN_CNR:
        return f"contrast-to-noise {cnr:.1f} < {EARLY_MIN_CNR:g}"
    allowance = 0.25 * noise * noise + (_mismatch(profile, params) * vec[C]) ** 2
    chi2 = residual_variance / allowance if allowance > 0 else np.inf
    if chi2 > 2 * params.max_reduced_chi2:
        return f"reduced chi2 {chi2:.2f} > {params.max_reduced_chi2:g}"
    extent = overlap_extent(vec[PHI1], vec[PHI2], vec[W])
    for phi, arms in ((vec[PHI1], (L1P, L1M)), (vec[PHI2], (L2P, L2M))):
        for sign, arm in zip((1.0, -1.0), arms):
            edge = distance_to_edge((vec[CX], vec[CY]), (sign * math.cos(phi), sign * math.sin(phi)), half_extent)
            if min(vec[arm], edge) - extent < 0.5 * params.min_arm_px:
                return "an arm is missing or too short"
    return ""


def judge(vec, profile, problem, residual, hessian, noise, params, half_extent, box_local, backend) -> Outcome:
    """The plain fit: covariance, fit quality and the first failed acceptance test ('' if
    none), from the data residual and ``J^T J`` of the fit on ``problem``'s pixels."""
    n = problem.data.size
    residual_variance = float(residual @ residual) / max(n - 14, 1)
    allowance = noise * noise + (_mismatch(profile, params) * vec[C]) ** 2
    chi2 = residual_variance / allowance if allowance > 0 else np.inf
    cov = residual_variance * backend.centre_covariance(hessian)
    cnr = abs(vec[C]) * across_peak(vec[W], vec[S], profile) / noise if noise > 0 else np.inf
    arms = backend.arm_figures(vec, profile, problem.xx, problem.yy, problem.data, noise, half_extent)
    quality = {"cnr": cnr, "pixels": float(n), **arm_quality(arms)}
    x0, y0, x1, y1 = box_local
    tests = [
        (bool(np.all(np.isfinite(vec))), "fit diverged"),
        (axis_separation_deg(vec) >= params.min_axis_separation_deg, "axes too close to parallel"),
        (x0 <= vec[CX] <= x1 and y0 <= vec[CY] <= y1, "centre outside the box"),
        (chi2 <= params.max_reduced_chi2, f"reduced chi2 {chi2:.2f} > {params.max_reduced_chi2:g}"),
        *cross_tests(vec, arms, centre_sigma(cov), params.max_plain_centre_sigma_px, params,
                     "an arm's contrast disagrees with the cross"),
    ]
    return Outcome(vec, profile, verdict(tests), cov, residual_variance, chi2, quality)


def texture_early_reason(vec, profile, reference, params, box_local) -> str:
    """The cheap tests of :func:`judge_texture`, with margins (as :func:`early_reason`),
    during the texture-tolerant fit: contrast to the start's clutter, axes, centre."""
    reason = early_geometry_reason(vec, params, box_local)
    if reason:
        return reason
    cnr = min(abs(c) * bar_peak(vec, k, profile) for k, c in enumerate(contrasts(vec)))
    cnr = cnr / reference if reference > 0 else np.inf
    if cnr < 0.5 * params.min_cnr:
        return f"contrast-to-clutter {cnr:.1f} < {params.min_cnr:g}"
    return ""


def judge_texture(vec, profile, fitted, signals, local, clutter, noise, cov, residual_variance, params, box_local,
                  half_extent, backend) -> Outcome:
    """The texture-tolerant fit, against the local residual scale: ``fitted`` the
    ``(xx, yy, data, model, sqrt_weights)`` of its band, ``signals`` each bar's own model
    signal there, ``local`` the band's residual MAD sigma, ``clutter`` the top-hat's MAD
    away from the bars."""
    sx, sy, sd, model, sqrt_w = fitted
    residual = model - sd
    reference = max(clutter, noise)
    contrast = max(abs(vec[C]), abs(vec[C2]))
    allowance = reference * reference + (params.mismatch_rel_texture * contrast) ** 2
    chi2 = local * local / allowance if allowance > 0 else np.inf
    cnrs = [abs(c) * bar_peak(vec, k, profile) / reference if reference > 0 else np.inf
            for k, c in enumerate(contrasts(vec))]
    arms = backend.arm_figures(vec, profile, sx, sy, sd, max(reference, 1e-300), half_extent, sqrt_w * sqrt_w)
    # each bar explained: on the pixels where its signal is over half its peak, the
    # median of |residual| / |signal|
    mismatches = []
    for k, c in enumerate(contrasts(vec)):
        peak = abs(c) * bar_peak(vec, k, profile)
        on_bar = np.abs(signals[k]) >= 0.5 * peak
        ratio = np.abs(residual[on_bar]) / np.abs(signals[k][on_bar])
        mismatches.append(quantile(ratio, 0.5) if ratio.size >= 10 else np.inf)
    inliers = max(mismatches)
    quality = {"cnr": min(cnrs), "cnr_bar1": cnrs[0], "cnr_bar2": cnrs[1], "pixels": float(sd.size),
               "local_sigma": local, "clutter_sigma": clutter, "bar_mismatch": inliers,
               "contrast2": float(vec[C2]), "texture_tolerant": 1.0, "bar_width2": float(vec[W2])}
    if vec.shape[0] >= 18:
        quality.update(asymmetry1=float(vec[E1]), asymmetry2=float(vec[E1 + 1]))
    quality.update(arm_quality(arms))
    x0, y0, x1, y1 = box_local
    tests = [
        (axis_separation_deg(vec) >= params.min_axis_separation_deg, "axes too close to parallel"),
        (x0 <= vec[CX] <= x1 and y0 <= vec[CY] <= y1, "centre outside the box"),
        (min(cnrs) >= params.min_cnr, f"contrast-to-clutter {min(cnrs):.1f} < {params.min_cnr:g}"),
        (chi2 <= params.max_reduced_chi2, f"local reduced chi2 {chi2:.2f} > {params.max_reduced_chi2:g}"),
        (inliers <= params.max_bar_mismatch, f"bars unexplained: mismatch {inliers:.2f} > {params.max_bar_mismatch:g}"),
        *cross_tests(vec, arms, centre_sigma(cov), params.max_centre_sigma_px, params,
                     "an arm's contrast disagrees with its bar"),
    ]
    return Outcome(vec, profile, verdict(tests), cov, residual_variance, chi2, quality)


def max_relief_shift(fit, dims, params) -> float:
    """The largest accepted move of a relief fit's centre (px): ``params.max_relief_shift_px``
    or ``params.max_relief_shift_mm`` at the fit's scale (its two top faces' mean width in
    px over the CAD's ``dims.bar_width_mm``), whichever is larger."""
    widths = [g.width for g in fit.geometry]
    px_per_mm = float(np.mean(widths)) / dims.bar_width_mm if widths and dims.bar_width_mm > 0 else 0.0
    scaled = params.max_relief_shift_mm * px_per_mm
    return max(params.max_relief_shift_px, scaled if math.isfinite(scaled) else 0.0)


def judge_relief(fit, vec, view, origin, params, noise, half_extent, rescued: bool) -> str:
    """The relief fit (:class:`~detector.refine.relief.ReliefFit`, crop-local) started
    from the 2-D fit ``vec``: the first failed test, or ''. Its own tests: near the 2-D
    fit's centre, well determined, explained (reduced chi^2 against the strongest wall),
    four arms of one strength above the noise, each as long as the view (or the longest
    arm) says, or cut by the crop."""
    shift = math.hypot(fit.centre[0] - vec[CX], fit.centre[1] - vec[CY])
    limit = max_relief_shift(fit, view.dims if view is not None else params.marker, params)
    if not shift <= limit:
        return f"centre moved {shift:.1f} px from the 2-D fit's (> {limit:.3g})"
    if view is not None and not rescued:
        # an accepted 2-D cross's bar lies on its top face, a wall or the wall's mirror image:
        # across bar j within 2 |b_j| + draft + half the top face of the top-face axis (a
        # weave's steps can pull the relief fit further, along the other bar)
        for phi, g in zip(fit.phis, fit.geometry):
            across = abs(-math.sin(phi) * (fit.centre[0] - vec[CX]) + math.cos(phi) * (fit.centre[1] - vec[CY]))
            if across > 2.0 * abs(g.offset) + g.draft + 0.5 * g.width + 0.5:
                return f"centre moved {across:.1f} px across a bar from the 2-D fit's, beyond its walls"
        size = math.hypot(fit.p[0], fit.p[1])
        if size >= MIN_P_FOR_MOVE_PX:
            along = ((fit.centre[0] - vec[CX]) * fit.p[0] + (fit.centre[1] - vec[CY]) * fit.p[1]) / size
            if along < MIN_MOVE_ALONG_P * size:
                return (f"centre moved {along:+.2f} px along p from the 2-D fit's (toward the top face: "
                        f">= {MIN_MOVE_ALONG_P:g} |p| = {MIN_MOVE_ALONG_P * size:.2f})")
    contrast = max(abs(fit.amplitudes[k]) for k in ("wall1+", "wall1-", "wall2+", "wall2-"))
    allowance = noise * noise + (params.mismatch_rel_relief * contrast) ** 2
    chi2 = fit.residual_variance / allowance if allowance > 0 else math.inf
    reason = relief_shared_reason(fit, fit.centre, half_extent, chi2, params.max_reduced_chi2, noise, params, view)
    if reason:
        return reason
    fit.quality.update(relief_shift_px=shift, relief_residual_variance=fit.residual_variance, relief_blur=fit.s)
    return ""


def relief_shared_reason(fit, offset, half_extent, chi2: float, max_chi2: float, noise: float, params, view) -> str:
    """The tests a relief fit on one image (:func:`judge_relief`) and on a mosaic's pixels
    (:mod:`detector.refine.mosaic`) share, in order: the centre's sigma; the centre
    (``offset`` from the middle of the crop, px) inside the crop's ``half_extent``; the
    caller's reduced chi^2 ``chi2`` at most ``max_chi2`` (set as
    ``quality["relief_reduced_chi2"]``); four arms of one strength above the pixels' noise
    sigma ``noise``; each arm as long as the view (or, without one, the longest arm) says,
    or cut by the crop. The first failed test, or ''."""
    sigma = centre_sigma(fit.cov[:2, :2])
    if not sigma <= params.max_relief_centre_sigma_px:
        return f"centre sigma {sigma:.2f} px > {params.max_relief_centre_sigma_px:g}"
    if not (abs(offset[0]) <= half_extent[0] and abs(offset[1]) <= half_extent[1]):
        return "centre outside the crop"
    fit.quality["relief_reduced_chi2"] = chi2
    if not chi2 <= max_chi2:
        return f"reduced chi2 {chi2:.2f} > {max_chi2:g}"
    for amplitude, signal in zip(fit.arm_amplitudes, fit.arm_signals):
        if not params.min_arm_amplitude <= amplitude <= 1.0 / params.min_arm_amplitude:
            return "an arm's contrast disagrees with the cross"
        if noise > 0 and signal / noise < params.min_arm_snr:
            return "an arm is too faint"
    expected = None
    if view is not None:  # the arm length the view predicts: half the marker's size, seen at the centre
        expected = view_arm_lengths(fit.geometry, view.dims)
    for j, phi in enumerate(fit.phis):
        for sign, arm in zip((1.0, -1.0), fit.arms[2 * j:2 * j + 2]):
            edge = distance_to_edge(tuple(offset), (sign * math.cos(phi), sign * math.sin(phi)), half_extent)
            longest = expected[j] if expected is not None else max(fit.arms)
            # an arm cut by the crop must reach its edge, and show at least min_arm_ratio of itself
            # or of the crop's extent beyond the centre, never less than min_arm_px
            if min(arm, edge) < arm_need(longest, edge, params):
                return "an arm is missing or too short"
    return ""


def arm_need(longest: float, edge: float, params) -> float:
    """How far (px) an arm must reach beyond the centre: ``params.min_arm_ratio`` of the
    ``longest`` (the view's arm length, or the longest fitted), or, where the crop's ``edge``
    cuts it sooner, to 1 px of that edge; never less than ``params.min_arm_px``."""
    return max(min(params.min_arm_ratio * longest, edge - 1.0), params.min_arm_px)


def unseen_arm_reason(fit, seen, xx, yy, box_centre, half_extent, dims, params, min_fraction: float) -> str:
    """'' where each arm of the relief ``fit`` is seen, else the reason: of the pixels on its
    walls (where ``fit.geometry``, the view's, puts them, widened by the blur) on the outer half
    of ``params.min_arm_ratio`` of the view's arm length (half the CAD's ``dims.size_mm`` at the
    fit's scale; or of the way to the crop's edge), at least ``min_fraction`` are ``seen``
    (bool, per pixel of ``xx, yy``, crop-local like ``fit.centre``; ``box_centre`` and
    ``half_extent`` the crop's). A clipped pixel is left out of a fit, so it cannot refute an
    arm: in a box clipped but for its walls, an arm that is not there (its place as bright as
    the clipped panel) is no data, and the fit runs it on across the crop (measured: a drawn
    cross with one arm erased, accepted without this test). A real arm's walls are darker than
    the panel, and seen."""
    seen = np.asarray(seen, dtype=bool)
    if seen.all():
        return ""
    dx, dy = xx - fit.centre[0], yy - fit.centre[1]
    widen = 1.5 * fit.s + 0.5
    for phi, g, expected in zip(fit.phis, fit.geometry, view_arm_lengths(fit.geometry, dims)):
        t = dx * math.cos(phi) + dy * math.sin(phi)
        d = -dx * math.sin(phi) + dy * math.cos(phi)
        # the walls: between the top face's edges (+-w/2) and the base's (offset +- (w/2 + draft))
        half = 0.5 * g.width
        lo, hi = min(g.offset - half - g.draft, -half), max(g.offset + half + g.draft, half)
        walls = ((d >= lo - widen) & (d <= -half + widen)) | ((d >= half - widen) & (d <= hi + widen))
        for sign in (1.0, -1.0):
            edge = distance_to_edge((fit.centre[0] - box_centre[0], fit.centre[1] - box_centre[1]),
                                    (sign * math.cos(phi), sign * math.sin(phi)), half_extent)
            need = arm_need(expected, edge, params)
            on = walls & (sign * t >= max(params.min_arm_px, 0.5 * need)) & (sign * t <= need)
            if on.any() and seen[on].mean() < min_fraction:
                return (f"an arm is not seen: {100 * seen[on].mean():.0f} % of its walls' pixels unclipped "
                        f"(< {100 * min_fraction:.0f} %)")
    return ""
