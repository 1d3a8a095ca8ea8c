"""Sub-pixel cross centre by fitting a parametric cross intensity model ("model").

The steps, each in its module:

1. :mod:`detector.refine.start`: a coarse estimate of the cross (axes from a
   gradient-direction histogram, bars and centre from projections of the crop across each
   axis, arm ends followed along each bar, contrast and plane by linear least squares);
2. :mod:`detector.refine.solve`: the plain fit of the 2-D cross model of
   :mod:`detector.refine.cross` (two blurred bars on a plane, 14 parameters): most
   iterations on the 2x2-binned crop, then full resolution, Levenberg-Marquardt on the
   normal equations with an analytic Jacobian;
3. :mod:`detector.refine.accept`: accepted on its information (the model explains the
   crop, four complete arms, the centre's sigma small), not on a fixed contrast;
4. when the plain fit is rejected, :mod:`detector.refine.texture`: the texture-tolerant
   fit (top-hats of the crop, each bar its own contrast and width, a Cauchy loss by
   IRLS), judged against the local residual scale;
5. after an accepted 2-D fit, with a view (or ``relief="image"``):
   :mod:`detector.refine.relief`, the 3-D relief (top face, walls, base displaced by the
   projected height vector ``p``), which reports the top-face centre; a 2-D fit that a
   relief seen obliquely made fail is *rescued* by it (:data:`RESCUABLE_REASONS`).

:mod:`detector.refine.mosaic` fits the same relief model to a DoFP mosaic's own raw
pixels (S0, S1 and S2 amplitudes per strip), started from this module's relief fits
(``relief_fits``). :mod:`detector.crlb` computes the Cramer-Rao bound of the same models. The numpy
reference and the numba kernels (:mod:`detector.refine.backend`) give the same fits to
rounding (1e-9 is tested).

Pixels that are NaN (e.g. saturated ones, set to NaN by the caller) are left out of every
fit, up to ``max_nonfinite_fraction`` of the crop.

Convention: pixels
    From :mod:`moldsim.conventions`: x right, y down, integer = pixel centre; ``X, Y``
    are pixel-centre coordinates minus a reference point (the crop's centre).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from detector.refine.accept import EARLY_MIN_CNR, Outcome, better, early_reason, judge, judge_relief
from detector.refine.backend import BACKENDS, get_backend, kernels
from detector.refine.common import NAN_COV, CrossFit, crop_box, direction_deg, rejected, robust_noise_sigma
from detector.refine.cross import (ARMS, BX, BY, C2, CX, CY, E1, E2, EXTENDED_NAMES, EXTENDED_SIZE, L1M, L1P, L2M,
                                   L2P, PARAM_NAMES, PHI1, PHI2, PIXEL_AREA_VARIANCE, PROFILES, W2, A, C, S, W,
                                   across_peak, axis_separation_deg, band_mask, evaluate, overlap_extent)
from detector.refine.relief import ReliefFit, ReliefStart, fit_relief
from detector.refine.solve import fit_binned_then_full
from detector.refine.start import binned_crop, grids, unsigned_start
from detector.refine.texture import fit_texture
from detector.refine.view import MarkerDims, MarkerView
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

__all__ = ["ARMS", "BACKENDS", "BX", "BY", "C", "C2", "CX", "CY", "E1", "E2", "EARLY_MIN_CNR", "EXTENDED_NAMES",
           "EXTENDED_SIZE", "FLAT_RELIEF_PX", "L1M", "L1P", "L2M", "L2P", "NONFINITE_REASON", "PARAM_NAMES", "PHI1",
           "PHI2", "PIXEL_AREA_VARIANCE", "PROFILES", "RELIEF_MODES", "RESCUABLE_REASONS", "A", "ModelParams", "S", "W",
           "W2", "across_peak", "evaluate", "kernels", "overlap_extent", "refine_model"]

#: the reason of a crop with more than ``max_nonfinite_fraction`` NaN/inf pixels
NONFINITE_REASON = "too many non-finite pixels"

RELIEF_MODES = ("view", "image", "off")
#: below this base offset and draft (px) a view's relief is taken as flat: the 2-D fit is kept
FLAT_RELIEF_PX = 0.005
#: a rescued relief fit (its 2-D fit was rejected: only the rescue's coarse starts placed
#: it) must lie within this fraction of its box's size from the box's centre -- the box is
#: the detector's claim of where the cross is -- except along an axis where the box meets
#: the image's border (development render, default scene seed 5, noise-free S0: a weave
#: crossing 22.8 px from the marker was accepted without it)
RESCUE_BOX_FRACTION = 0.25
#: the 2-D fit's failures that a relief seen obliquely causes (a wall is not a bar; a faint
#: bar of two thin wall lines drifts onto the strong bar): only these are rescued by the
#: relief fit -- a missing arm, no contrast or a diverged fit are not
RESCUABLE_REASONS = ("axes too close to parallel", "reduced chi2", "an arm's contrast disagrees", "arms of unequal",
                     "bars too wide")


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
        per marker), "numpy" (the reference code), or "auto" (numba when it can be
        imported, else numpy): :mod:`detector.refine.backend`. The two give the same fits
        to rounding (1e-9 px) ["auto"].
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
        (:mod:`detector.refine.texture`) and keep it if it is accepted [True].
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
        the 2-D fit's, px [4]; or ``max_relief_shift_mm`` on the panel at the marker's
        scale, whichever is larger (:func:`detector.refine.accept.max_relief_shift`).
    max_relief_shift_mm : the same on the panel, mm [1.2: the 4 px at the default scene's
        half resolution, 3.29 px/mm]: the relief's displacement is a length on the panel,
        so in pixels it grows with the magnification (full resolution, 6.6 px/mm: 2-D fits
        4.2-4.6 px from the relief fit's centre, which the 4 px rejected).
    relief_solver : the relief fit's least squares: ``"trf"`` (scipy's) or ``"lm"`` (its own
        Levenberg-Marquardt with NL2SOL's secant term, :mod:`detector.refine.relief_solver`:
        1.2-1.3x faster with a view, the same centres where the cost has one minimum, other
        minima on textured crops; docs/refiner.md) ["trf"].
    relief_rescue : when the 2-D fit is rejected but finite, its centre in the box and its
        axes apart, still fit the relief from it and judge that fit on its own (the 2-D
        cross fails the chi^2 and arm tests on a relief seen obliquely) [True].
    mismatch_rel_relief : the relief fit's model-mismatch allowance, as a fraction of its
        strongest wall's intensity [0.15].
    relief_pool : with ``relief="image"`` and no view, :func:`detector.refine.refine_crosses`
        pools the markers over the image (:mod:`detector.refine.height_field`: every marker
        of one panel has the same height): their ``p`` into one field, or, given the
        camera's intrinsics, their sizes into the panel's pose; then refits each marker
        with ``p`` from it [True]. :func:`detector.refine.refine_cross` (one box) cannot.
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
    max_relief_shift_mm: float = 1.2
    relief_solver: str = "trf"
    relief_rescue: bool = True
    mismatch_rel_relief: float = 0.15
    relief_pool: bool = True

    def __post_init__(self):
        if self.profile not in PROFILES + ("auto",):
            raise ValueError(f"profile must be 'bar', 'double_edge' or 'auto', got {self.profile!r}")
        if self.solver not in ("lm", "scipy"):
            raise ValueError(f"solver must be 'lm' or 'scipy', got {self.solver!r}")
        if self.relief_solver not in ("trf", "lm"):
            raise ValueError(f"relief_solver must be 'trf' or 'lm', got {self.relief_solver!r}")
        if self.relief not in RELIEF_MODES:
            raise ValueError(f"relief must be one of {RELIEF_MODES}, got {self.relief!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")


def refine_model(image: np.ndarray, box, params: ModelParams, view: MarkerView | None = None,
                 relief_fits: list | None = None) -> CrossFit:
    """Fit the cross model to the crop of ``box`` (image and box already validated).

    Parameters
    ----------
    image : (H, W) float64 image.
    box : ``(x0, y0, x1, y1)``, pixel coordinates (see Convention).
    params : :class:`ModelParams`.
    view : the camera and panel pose (:class:`~detector.refine.view.MarkerView`) for the
        relief fit's projected height vector, or None (estimated from the image).
    relief_fits : a list, or None: every relief fit made, accepted or not, is appended as
        ``(ReliefFit, origin)`` (crop-local fit, the crop's reference point in the image):
        the starts of the fit on the mosaic's pixels (:mod:`detector.refine.mosaic`).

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
        return rejected(NONFINITE_REASON, box, "model")
    h, w = pixels.shape
    ref_x, ref_y = (w - 1) / 2.0, (h - 1) / 2.0  # crop-local coordinates are centred
    xx, yy, bx, by = grids(h, w)
    binned = (binned_crop(pixels), bx, by)
    backend = get_backend(params.backend)
    start = backend.coarse_start(pixels, xx, yy, finite, binned, params.min_axis_separation_deg)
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
        problem, vec, residual, hessian, iterations, reason = fit_binned_then_full(
            vec0, profile, pixels, xx, yy, binned, params.solver, params.max_iterations, params.centre_tolerance_px,
            lambda v, rv: early_reason(v, rv, profile, noise, params, box_local, half_extent), backend)
        if reason:
            outcome = Outcome(vec, profile, reason, NAN_COV, math.nan, math.inf, {})
        else:
            outcome = judge(vec, profile, problem, residual, hessian, noise, params, half_extent, box_local, backend)
        outcome.quality["iterations"] = float(iterations)
        if better(outcome, best):
            best = outcome
        if not best.reason:
            break
    plain = best
    if best.reason and params.texture_tolerant:
        robust = fit_texture(pixels, finite, xx, yy, params, box_local, half_extent, backend)
        if isinstance(robust, Outcome) and not robust.reason:
            best = robust
        elif isinstance(robust, Outcome):
            best = Outcome(robust.vec, robust.profile, f"{best.reason}; texture-tolerant fit: {robust.reason}",
                            robust.cov, robust.residual_variance, robust.reduced_chi2, robust.quality)
        else:
            best.reason = f"{best.reason}; texture-tolerant fit: {robust}"
    relief_on = params.relief == "image" or (params.relief == "view" and view is not None)
    origin = (crop.x0 + ref_x, crop.y0 + ref_y)
    if view is not None and relief_on and _flat_in_view(view, origin, best.vec if not best.reason else vec_start):
        relief_on = False  # p = 0, t = 0: the 2-D cross is the relief model (a printed or flat marker)
        best.quality["relief_negligible"] = 1.0
    fit = None
    if best.reason and relief_on and params.relief_rescue and plain.reason.startswith(RESCUABLE_REASONS):
        # the 2-D cross may fail only because it is not the relief (a wall beside the top
        # face is not a bar, a faint bar of two wall lines drifts onto the strong one): the
        # relief fit then starts from it, or from the coarse start, and is judged on its own
        fit, rescue_from = _rescue(pixels, finite, xx, yy, (plain.vec, vec_start), origin, params, view, noise,
                                   box_local, half_extent, relief_fits)
        if not isinstance(fit, str) and not _near_box_centre(np.add(origin, fit.centre), box, image.shape):
            fit = f"centre more than {RESCUE_BOX_FRACTION:g} of the box from its centre"
        if not isinstance(fit, str):
            fit.quality["relief_rescued"] = 1.0
            best = Outcome(rescue_from, plain.profile, "", plain.cov, plain.residual_variance, plain.reduced_chi2,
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
            fit = _relief(pixels, finite, xx, yy, vec, origin, params, view, noise, half_extent, sink=relief_fits)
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


def _near_box_centre(centre, box, shape) -> bool:
    """Whether ``centre`` (x, y) lies within :data:`RESCUE_BOX_FRACTION` of ``box``'s size
    from its centre, on each axis whose box edges are both inside the image ``shape``."""
    for k, size in ((0, shape[1]), (1, shape[0])):
        lo, hi = box[k], box[k + 2]
        if lo <= 0.5 or hi >= size - 1.5:  # cut by the image's border: the box is not the cross's extent
            continue
        if abs(centre[k] - 0.5 * (lo + hi)) > RESCUE_BOX_FRACTION * (hi - lo):
            return False
    return True


def _flat_in_view(view: MarkerView, origin, vec) -> bool:
    """Whether the view sees the marker as flat: every bar's base offset and draft below
    :data:`FLAT_RELIEF_PX` at the fit's centre (a wall that narrow moves the 2-D fit by
    less than ~0.01 px; the relief model, whose top face reads as the panel, could not
    represent a flat cross at all)."""
    phis = (float(vec[PHI1]), float(vec[PHI2]))
    geometry = view.bar_geometry(origin[0] + vec[CX], origin[1] + vec[CY], phis)
    return geometry is not None and all(max(abs(g.offset), g.draft) < FLAT_RELIEF_PX for g in geometry)


def _rescuable(vec, params: ModelParams, box_local) -> bool:
    """Whether a rejected 2-D fit is a place to start the relief fit from: finite, its
    centre in the box, its axes apart."""
    if vec is None or not np.all(np.isfinite(vec[:14])):
        return False
    x0, y0, x1, y1 = box_local
    return bool(x0 <= vec[CX] <= x1 and y0 <= vec[CY] <= y1
                and axis_separation_deg(vec) >= params.min_axis_separation_deg)


def _rescue(pixels, finite, xx, yy, vecs, origin, params: ModelParams, view, noise, box_local, half_extent,
            sink=None):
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
            start = None if other is None else unsigned_start(pixels, finite, xx, yy, (phi, other), midpoint)
            if start is None or not _rescuable(start, params, box_local):
                continue
        fit = _relief(pixels, finite, xx, yy, start, origin, params, view, noise, half_extent, rescued=True,
                      sink=sink)
        if not isinstance(fit, str):
            return fit, start
        reason = fit
    return reason, None


def _relief(pixels, finite, xx, yy, vec, origin, params: ModelParams, view: MarkerView | None, noise: float,
            half_extent, rescued: bool = False, sink: list | None = None) -> ReliefFit | str:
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
    use = band_mask(vec, xx, yy, margin_sigmas=2.5, margin_px=6.0) & finite.ravel()
    fit = fit_relief(pixels, use, xx, yy, start, dims, geometry, params.relief_free_top, backend=params.backend,
                     solver=params.relief_solver)
    if isinstance(fit, str):
        return fit
    if sink is not None:
        sink.append((fit, origin))
    reason = judge_relief(fit, vec, view, origin, params, noise, half_extent, rescued)
    if reason:
        return reason
    if view is not None:  # the view's own p at the fitted centre (the fit used it at the start's)
        fit.p = np.asarray(view.height_vector(origin[0] + fit.centre[0], origin[1] + fit.centre[1]), dtype=np.float64)
    return fit
