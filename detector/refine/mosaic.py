"""The relief fit on a DoFP mosaic's own pixels: the centre without the mosaic's false polarization.

A division-of-focal-plane camera sees each polarizer angle at its own pixel. Any image made
from the mosaic (S0, DoLP, ...) interpolates each angle to the others' places first, and
at an edge sharper than the optics' blur the four angles see different sides of it: the
DoLP reads polarization that is not there, strongest at the walls of a molded cross, the
very lines the relief fit places (docs/validation.md, ``benchmarks/bench_false_dolp.py``).
Here the relief model (:mod:`detector.refine.relief`) is fitted to the raw pixels
instead, each at its own place, each the polarizer's mix of the Stokes images
``(S0 + S1 cos 2t + S2 sin 2t) / 2``: every strip (top face, walls, caps, halos, mirrors)
and the background plane get an S0, an S1 and an S2 amplitude (60 linear amplitudes,
solved for at every evaluation), the geometry (centre, axes, blur, arms; p from the view)
is shared. Nothing is interpolated, so nothing is polarized falsely, and the intensity
and the polarization contrasts of the walls both place the cross.

The fit starts from every relief fit on the per-angle S0 and DoLP (bilinear demosaic) of
the same mosaic, accepted or not (:func:`detector.refine.model.refine_model`'s
``relief_fits``), each as it is and moved by the view's p, those within
:data:`START_RADIUS` of the box's centre ranked by the residual there; from the
best-ranked until :data:`MOSAIC_FITS` are accepted, the one with the smallest residual
kept; where every fit is rejected, the same starts are fitted again with the view's arms
(:data:`VIEW_ARMS_RETRY`: a per-angle fit run off the cross leaves its arms at the bound or
far beyond the marker). A box too saturated for the per-angle fits is started from its
clipped images (:data:`CLIPPED_STARTS`: the walls, darker, are not clipped); the box's own start
(:data:`BOX_START`, off by default: measured, not adopted) can be fitted where every start
ended far from the box's centre. Each is judged on its own: its centre's sigma, its shift
from the start, its residuals' robust sigma against the raw pixels' noise, four arms of one
strength, each seen in unclipped pixels (:data:`ARMS_SEEN`).

A textured panel (a twill weave's tows, in every raw pixel of the band and not in the
relief model) is met four ways, each measured on ``make demo``'s renders (docs/refiner.md);
since session 16 this texture-tolerant fit is the mosaic fit on every panel (with the plain
fit first, :data:`MOSAIC_PLAIN_FIRST`, kept centres were 0.2-0.8 px off on lightly textured
ones):

- a free S0 constant per 2 x 2 cell (:data:`PROJECT_CELLS`): the cell's four pixels see one
  place of the panel, so whatever its intensity there, it is projected out, leaving the
  contrasts between the cell's polarizers (S1, S2: a weave is polarized little) and the
  edges within the cell (the walls' S0, sharper than a cell);
- the per-angle S0 without its thin lines (:func:`texture_background`) as one more column
  with a free amplitude: what is left of the weave's edges within the cells;
- Cauchy-reweighted refits (:data:`MOSAIC_ROBUST_ROUNDS`): fireflies and the weave's corners;
- hops across the bars (:data:`MOSAIC_HOPS`): the cost has a local minimum for each strip
  a bar's top face can be put on, a pixel or two apart, which the least squares cannot
  leave; it is scanned across each bar and the fit run again from a lower point.

Convention: pixels
    From :mod:`moldsim.conventions`: boxes and results are in **per-angle** pixels
    (x right, y down, integer = pixel centre); per-angle pixel ``(i, j)`` is centred at
    mosaic ``(2 i + 0.5, 2 j + 0.5)``, so mosaic pixel ``(r, c)`` lies at per-angle
    ``((c - 0.5) / 2, (r - 0.5) / 2)``. ``layout[row][col]`` is the polarizer angle
    (degrees) of the mosaic's 2 x 2 cell, as :mod:`detector.demosaic`.
"""

from __future__ import annotations

import math

import numpy as np

from detector.refine.accept import max_relief_shift, relief_shared_reason, unseen_arm_reason
from detector.refine.common import CrossFit, check_box, direction_deg, one_blas_thread, rejected
from detector.refine.model import NONFINITE_REASON, ModelParams, refine_model
from detector.refine.mosaic_band import (PIXEL_AREA_MOSAIC, MosaicStart, costs_on_common_band, prepare_start,
                                        skew_deg, with_shifted)
from detector.refine.mosaic_images import (START_IMAGES, TEXTURE_PX, box_texture, clipped_start_images,
                                          mosaic_noise_sigma, per_angle_images, stokes_factors, texture_background)
from detector.refine.relief import fit_relief
from detector.refine.relief_start import box_centre_start, with_view_arms
from detector.refine.view import MarkerView, shifted_view
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

__all__ = ["MOSAIC_MAX_RESIDUAL_SCALE", "START_IMAGES", "TEXTURE_PX", "per_angle_images", "refine_cross_mosaic",
           "refine_crosses_mosaic", "stokes_factors", "texture_background"]

#: the largest accepted robust (1.4826 MAD) sigma of the fit's residuals over the raw
#: pixels' noise sigma: set on development data (``benchmarks/bench_mosaic_fit.py`` on
#: ``scenes/checks/relief_clean.yaml`` straight and tilted, windows at 1024 spp and at the
#: default 64 spp, 10-frame bursts; ``make demo``'s six samples, 2-frame bursts): the
#: textureless panel's fits 0.93-1.41 (2.8-2.9 for the markers at the frame's corners,
#: within 0.18 px), the textured demo's 3.9-46 (most 0.4-4.9 px off). Its root mean square
#: is not used: a render's sparse fireflies (the default windows) inflate it to 14x
MOSAIC_MAX_RESIDUAL_SCALE = 3.3
#: fits from the best-ranked starts until this many are accepted (then the best is kept):
#: on the development renders (relief_clean straight and tilted, 14 markers) every centre
#: is the one of fitting from every start, at 1.3x the speed
MOSAIC_FITS = 2
#: threads the mosaic's fits from different starts run on (the same results whatever the
#: number: :func:`_fit_all`); 2 for the project's 2-core machines
MOSAIC_FIT_THREADS = 2
#: starts closer than this (px) to one already tried are not tried again
DISTINCT_START_PX = 0.3
#: starts further than this fraction of the box's shorter side from its centre are not
#: tried (a per-angle fit on a weave's edge: on ``make demo``'s renders those started 10-38 px
#: from the top face, the good ones within 2.2 px; set on those, development data)
START_RADIUS = 0.2
# The panel's texture (each measured on make demo's six samples, development data, with
# the others on; docs/refiner.md "On a textured panel"):
#: a free S0 constant per 2 x 2 cell (projected out: :class:`~detector.refine.pixel_map.PixelMap`)
PROJECT_CELLS = True
# the per-angle S0 without its thin lines, one more column of the fit: TEXTURE_PX and
# texture_background, in detector.refine.mosaic_images
#: Cauchy-reweighted refits after the plain one (fireflies, the weave's corners)
MOSAIC_ROBUST_ROUNDS = 2
#: hops across the bars (:func:`detector.refine.relief.hop_costs`) after the first
#: (unweighted) fit, at most this many
MOSAIC_HOPS = 3
#: the largest accepted angle (degrees) between the fit's second bar and the perpendicular,
#: on the panel, to its first (:func:`~detector.refine.mosaic_band.skew_deg`): on the development renders (relief_clean,
#: make demo) the kept fits' were 0.00-0.27; a fit on an analytic cross on a twill, its second
#: bar on a weave's edge, 3.5 px off, was 7 (tests/detector/refine/test_mosaic.py)
MAX_SKEW_DEG = 2.0
#: when to fit from the box's own start (:func:`~detector.refine.relief_start.box_centre_start`):
#: "far" where no per-angle start lies within START_RADIUS of the box's centre, "rejected"
#: also where every fit from the per-angle starts was rejected, "off" never. Measured on
#: ``scenes/paper.yaml``'s seeds 2024, 4049 and 4051 (development data, docs/validation.md):
#: "far" put 1 of its 3 such markers within 0.5 px and kept 2 at 0.76-0.78 px; "rejected"
#: gained on ground-truth boxes (whose centre is the answer) and nothing on a detector's
BOX_START = "off"
BOX_START_NAME = "box centre"
#: where a start image's crop is too saturated for a fit, fit its clipped image instead
#: (:func:`~detector.refine.mosaic_images.clipped_start_images`; chosen on the same sets)
CLIPPED_STARTS = True
#: where every fit is rejected, fit the near starts again with the view's arms
#: (:func:`~detector.refine.relief_start.with_view_arms`): a per-angle fit run off the cross
#: leaves arms at the 2 px bound or of 1e2-1e9 px, and the band laid along them misses an arm
#: or spans the crop (docs/validation.md, session 22)
VIEW_ARMS_RETRY = True
#: the arms' signal-to-noise test against the smaller of the raw pixels' noise (first
#: differences, :func:`mosaic_noise_sigma`) and the fit's residuals' robust sigma: in a box
#: mostly saturated (the ring light's reflection on the panel and the top face) the pixels
#: left are the walls, whose edges the differences read as noise, 2-4.5x the residuals' sigma
#: (``scenes/paper.yaml``, development data, docs/validation.md, session 23)
ARM_NOISE_FROM_RESIDUALS = True
#: reject a fit with an arm not seen in unclipped pixels to the view's length
#: (:func:`~detector.refine.accept.unseen_arm_reason`)
ARMS_SEEN = True
#: the smallest fraction of an arm's wall pixels that must be unclipped: 0.23-0.35 on the
#: saturated markers of ``scenes/paper.yaml`` (seed 4057, development data), 0.01 for a drawn
#: arm erased in a clipped box (tests/detector/refine/test_mosaic_starts.py)
MIN_SEEN_FRACTION = 0.08
_TEXTURE_TOLERANT = True  # False: the plain fit only (the tests' and benchmark's comparison)
#: run the plain fit first and the texture-tolerant one only where it is rejected (until
#: session 16; docs/fast_detector.md): on lightly textured panels the plain fit passes its
#: residual test 0.2-0.8 px off where the tolerant fit lands within 0.1 px
MOSAIC_PLAIN_FIRST = False


def refine_cross_mosaic(mosaic: np.ndarray, layout, box, view: MarkerView, params: ModelParams | None = None,
                        saturated: np.ndarray | None = None, per_angle: dict | None = None) -> CrossFit:
    """Refine the top-face centre of the molded cross in ``box`` on the mosaic's own pixels.

    Parameters
    ----------
    mosaic : (2H, 2W) float raw mosaic, DN (black level subtracted; a burst's mean).
    layout : 2 x 2 polarizer angles, degrees (see Convention).
    box : ``(x0, y0, x1, y1)`` in per-angle pixels (see Convention).
    view : the camera and panel pose (:class:`~detector.refine.view.MarkerView`): p and the
        bars' geometry come from it (None: rejected, saying so).
    params : :class:`ModelParams` of the start fits and of the acceptance tests (its
        ``max_relief_centre_sigma_px``, ``max_relief_shift_px`` and ``_mm``, ``min_arm_amplitude``,
        ``min_arm_snr``, ``min_arm_ratio``, ``min_arm_px``; the residuals' test is
        :data:`MOSAIC_MAX_RESIDUAL_SCALE`).
    saturated : (2H, 2W) bool, pixels left out (any frame at the maximum DN), or None.
    per_angle : the ``START_IMAGES`` of this mosaic as a dict ``name -> (H, W)`` float64
        (saturated superpixels NaN), or None: made here by the bilinear demosaic (pass them when
        refining many boxes of one mosaic).

    Returns
    -------
    :class:`CrossFit` (method "model", profile "mosaic") in per-angle pixels, with
    ``height_vector``, ``base_centre`` and ``relief_cov``; rejected (NaN) with a reason
    when no start fit exists or the fit fails a test. Never raises on image content.

    Raises
    ------
    ValueError : ``mosaic`` not 2-D with even sides, ``saturated`` of another shape, a
        malformed box.

    BLAS runs on one thread meanwhile (:func:`~detector.refine.common.one_blas_thread`).
    """
    with one_blas_thread():
        return _refine_cross_mosaic(mosaic, layout, box, view, params, saturated, per_angle)


def _refine_cross_mosaic(mosaic, layout, box, view, params, saturated, per_angle) -> CrossFit:
    mosaic = np.asarray(mosaic, dtype=np.float64)
    if mosaic.ndim != 2 or mosaic.shape[0] % 2 or mosaic.shape[1] % 2:
        raise ValueError(f"mosaic must be 2-D with even sides, got shape {mosaic.shape}")
    if saturated is not None and np.shape(saturated) != mosaic.shape:
        raise ValueError(f"saturated must have the mosaic's shape {mosaic.shape}, got {np.shape(saturated)}")
    box = check_box(box)
    if view is None:
        return rejected("the mosaic fit needs the view (camera and panel pose)", box, "model")
    params = params or ModelParams()
    if per_angle is None:
        per_angle = per_angle_images(mosaic, layout, saturated)
    starts, reasons, clipped = _start_fits(per_angle, box, params, view, mosaic, layout)
    if not starts:
        return rejected("no relief fit to start from (" + "; ".join(reasons) + ")", box, "model")
    # the texture-tolerant fit (PROJECT_CELLS, TEXTURE_PX, MOSAIC_ROBUST_ROUNDS, MOSAIC_HOPS);
    # with MOSAIC_PLAIN_FIRST the plain one first, the tolerant one where it is rejected;
    # without _TEXTURE_TOLERANT the plain one alone
    best, reason = None, ""
    if MOSAIC_PLAIN_FIRST or not _TEXTURE_TOLERANT:
        best, reason = _fit_starts(mosaic, layout, saturated, box, view, params, starts, tolerant=False,
                                   dolp=per_angle["dolp"])
    if best is None and _TEXTURE_TOLERANT:
        best, tolerant_reason = _fit_starts(mosaic, layout, saturated, box, view, params, starts, tolerant=True,
                                            texture=box_texture(per_angle, clipped, box), dolp=per_angle["dolp"])
        reason = f"{reason}; texture-tolerant fit: {tolerant_reason}" if reason else tolerant_reason
    return best if best is not None else rejected(reason, box, "model")


def _start_fits(per_angle: dict, box, params: ModelParams, view: MarkerView, mosaic=None,
                layout=None) -> tuple[list, list, tuple | None]:
    """The mosaic fit's starts: every relief fit, accepted or not, of the per-angle
    :data:`START_IMAGES` (``per_angle``: :func:`per_angle_images`) in ``box``, each as
    ``(image name, ReliefFit, crop origin)``, per image without one its reason, and the
    clipped images used (or None). Where an image's crop has too many saturated (NaN) pixels
    for a fit and the ``mosaic`` is given, the start is fitted on its clipped image instead
    (:func:`clipped_start_images`: measured on ``scenes/paper.yaml``'s seed 4049, development
    data, 3 of its 4 such markers then within 0.1 px of the top face)."""
    starts, reasons, clipped = [], [], None
    for name in START_IMAGES:
        sink: list = []
        fit = refine_model(per_angle[name], box, params, view, relief_fits=sink)
        if not sink and fit.reason == NONFINITE_REASON and mosaic is not None and CLIPPED_STARTS:
            if clipped is None:
                clipped = clipped_start_images(mosaic, layout, box, params.margin_px + 2.0)
            images, (ox, oy) = clipped
            local = (box[0] - ox, box[1] - oy, box[2] - ox, box[3] - oy)
            fit = refine_model(images[name], local, params, shifted_view(view, ox, oy), relief_fits=sink)
            sink = [(f, (origin[0] + ox, origin[1] + oy)) for f, origin in sink]
        starts += [(name, *s) for s in sink]
        if not sink:
            reasons.append(f"{name}: {fit.reason}")
    return starts, reasons, clipped


def _start_text(name: str) -> str:
    """How a reason names a start: "the s0 relief fit", ..., or "the box's centre"."""
    return "the box's centre" if name == BOX_START_NAME else f"the {name} relief fit"


def _far_from_box_centre(centre, box) -> bool:
    """Whether a start's ``centre`` (per-angle px) lies further than :data:`START_RADIUS` of
    the box's shorter side from the box's centre (such a start is not tried)."""
    box_centre = (0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3]))
    return math.dist(centre, box_centre) > START_RADIUS * min(box[2] - box[0], box[3] - box[1])


def _fit_starts(mosaic, layout, saturated, box, view, params, starts, tolerant: bool, texture=None, dolp=None):
    """``(best accepted fit or None, the first reason)`` of the mosaic's fits from
    ``starts``, plain or texture-tolerant (``texture``: its :func:`texture_background`, or
    None). Every distinct start (a per-angle fit may have put the top face on the base or a
    wall: the error is then ~|p|, and the mosaic's fit from there stays there), ranked by
    the residual at the start (one evaluation each), is fitted in that order until
    :data:`MOSAIC_FITS` are accepted; the accepted fit that explains the pixels best is kept.
    With :data:`BOX_START` "far", where no start lies within :data:`START_RADIUS` of the
    box's centre (with "rejected", also where every fit was rejected), the box's own start
    (:func:`~detector.refine.relief_start.box_centre_start` on the per-angle ``dolp``) is fitted."""
    probes, reason, tried, far, near = [], "", [], 0, []

    def probe_from(name, start_fit, origin, shift):
        nonlocal reason
        prepared = prepare_start(mosaic, layout, saturated, box, view, start_fit, origin, shift, tolerant, texture,
                                 project_cells=PROJECT_CELLS)
        probe = prepared if isinstance(prepared, str) else _fit_from(prepared, box, view, params, probe=True)
        if isinstance(probe, str):
            reason = reason or f"mosaic fit from {_start_text(name)}: {probe}"
        else:
            probes.append((probe.residual_variance, len(probes), name, prepared))

    for name, start_fit, origin, shift in with_shifted(starts, view):
        centre = np.add(origin, start_fit.centre) + shift
        if any(math.dist(centre, c) < DISTINCT_START_PX for c in tried):
            continue
        if _far_from_box_centre(centre, box):
            far += 1
            continue
        tried.append(centre)
        near.append((name, start_fit, origin, shift))
        probe_from(name, start_fit, origin, shift)
    box_tried = False

    def probe_box():
        nonlocal box_tried
        box_tried = True
        start = box_centre_start(dolp, box, view)
        if start is not None:
            probe_from(BOX_START_NAME, start, start.origin, np.zeros(2))

    def judged(name, prepared, outcome, relief):
        nonlocal reason
        if isinstance(outcome, CrossFit):
            outcome.quality["mosaic_start"] = float((*START_IMAGES, BOX_START_NAME).index(name))
            outcome.quality["mosaic_texture_tolerant"] = float(prepared.tolerant)
            accepted.append((outcome, prepared, relief))
        else:
            reason = reason or f"mosaic fit from {_start_text(name)}: {outcome}"

    if not probes and BOX_START != "off" and dolp is not None:  # every start far off: the box's own
        probe_box()

    def fit_ranked(candidates):
        ranked = [item[2:] for item in sorted(candidates, key=lambda item: item[:2])]
        while ranked and len(accepted) < MOSAIC_FITS:
            # the next fits that could complete MOSAIC_FITS, at once, and where fewer are needed
            # than there are threads, the next-ranked ones beside them (speculatively: a result
            # is used only while MOSAIC_FITS are not yet accepted, in rank order), so the outcome
            # is the one-by-one loop's, to the bit (tested)
            width = max(MOSAIC_FITS - len(accepted), MOSAIC_FIT_THREADS)
            batch, ranked = ranked[:width], ranked[width:]
            for (name, prepared), (outcome, relief) in zip(batch, _fit_all(batch, box, view, params)):
                if len(accepted) == MOSAIC_FITS:
                    break  # a fit the one-by-one loop would not have made
                judged(name, prepared, outcome, relief)

    accepted = []
    fit_ranked(probes)
    if not accepted and VIEW_ARMS_RETRY:  # every fit rejected: the near starts again, the view's arms
        n_probes = len(probes)
        for name, start_fit, origin, shift in near:
            start = with_view_arms(start_fit, origin, view)
            if start is not None:
                probe_from(name, start, origin, shift)
        fit_ranked(probes[n_probes:])
    if not accepted and BOX_START == "rejected" and not box_tried and dolp is not None:
        n_probes = len(probes)  # every fit from the per-angle starts rejected: the box's own
        probe_box()
        fit_ranked(probes[n_probes:])
    if not probes and far and not reason:
        reason = (f"no start within {START_RADIUS:g} of the box's side of its centre "
                  f"({far} start fit{'s' if far > 1 else ''} further)")
    return _best_fit(accepted, view, params), reason


def _fit_all(batch: list, box, view: MarkerView, params: ModelParams) -> list:
    """:func:`_fit_and_judge` of each ``(name, MosaicStart)`` of ``batch``, on up to
    :data:`MOSAIC_FIT_THREADS` threads (the compiled relief kernel and BLAS release the GIL;
    each fit has its own model, so they share nothing but the read-only pixels)."""
    if MOSAIC_FIT_THREADS < 2 or len(batch) < 2:
        return [_fit_and_judge(prepared, box, view, params) for _, prepared in batch]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(min(MOSAIC_FIT_THREADS, len(batch))) as pool:
        return list(pool.map(lambda item: _fit_and_judge(item[1], box, view, params), batch))


def _best_fit(accepted: list, view: MarkerView, params: ModelParams) -> CrossFit | None:
    """Of the accepted fits ``(CrossFit, MosaicStart, ReliefFit)``, the one whose model explains
    the union of their bands best (:func:`~detector.refine.mosaic_band.costs_on_common_band`), or None."""
    if len(accepted) < 2:
        return accepted[0][0] if accepted else None
    return accepted[int(np.argmin(costs_on_common_band(accepted, view, params)))][0]


def refine_crosses_mosaic(mosaic: np.ndarray, layout, boxes, view: MarkerView, params: ModelParams | None = None,
                          saturated: np.ndarray | None = None) -> list[CrossFit]:
    """:func:`refine_cross_mosaic` for many boxes of one mosaic (the per-angle start images
    made once). ``boxes`` (N, 4) ``(x0, y0, x1, y1)`` per-angle px; N may be 0."""
    from detector.refine.common import check_boxes

    boxes = check_boxes(boxes)
    per_angle = per_angle_images(np.asarray(mosaic, dtype=np.float64), layout, saturated) if len(boxes) else None
    return [refine_cross_mosaic(mosaic, layout, box, view, params, saturated, per_angle) for box in boxes]


def _fit_from(prepared: MosaicStart, box, view: MarkerView, params: ModelParams, probe: bool = False):
    """The mosaic's relief fit from a :class:`MosaicStart`: an accepted :class:`CrossFit`,
    or a reason string; with ``probe``, the unjudged :class:`~detector.refine.relief.ReliefFit`
    after one evaluation (its residual is the start's)."""
    if probe:
        return _relief_from(prepared, view, params, probe=True)
    return _fit_and_judge(prepared, box, view, params)[0]


def _relief_from(prepared: MosaicStart, view: MarkerView, params: ModelParams, probe: bool = False):
    """The :class:`~detector.refine.relief.ReliefFit` (or a reason string) from a :class:`MosaicStart`."""
    return fit_relief(prepared.pixels, prepared.use, prepared.xx, prepared.yy, prepared.start, view.dims,
                     prepared.geometry, params.relief_free_top, max_nfev=1 if probe else 60, backend=params.backend,
                     hops=MOSAIC_HOPS if prepared.tolerant and not probe else 0,
                     robust_rounds=MOSAIC_ROBUST_ROUNDS if prepared.tolerant and not probe else 0,
                     stokes_factors=prepared.factors, cells=prepared.cells, fixed_columns=prepared.fixed,
                     solver=params.relief_solver)


def _fit_and_judge(prepared: MosaicStart, box, view: MarkerView, params: ModelParams):
    """``(accepted CrossFit or a reason string, the ReliefFit or None)`` from a :class:`MosaicStart`."""
    fit = _relief_from(prepared, view, params)
    if isinstance(fit, str):
        return fit, None
    noise = mosaic_noise_sigma(prepared.values)
    cx, cy = prepared.centre
    reason = _judge(fit, (cx, cy), view, params, noise, prepared.box_centre, prepared.half_extent, prepared.origin)
    if not reason and ARMS_SEEN:
        reason = unseen_arm_reason(fit, np.isfinite(prepared.pixels), prepared.xx, prepared.yy, prepared.box_centre,
                                   prepared.half_extent, view.dims, params, MIN_SEEN_FRACTION)
    if reason:
        return reason, fit
    ox, oy = prepared.origin
    x, y = ox + fit.centre[0], oy + fit.centre[1]
    p = np.asarray(view.height_vector(x, y), dtype=np.float64)
    angles = tuple(direction_deg((math.cos(phi), math.sin(phi))) for phi in fit.phis)
    quality = dict(fit.quality, relief_reduced_chi2=fit.quality.get("relief_reduced_chi2", math.nan),
                   relief_shift_px=math.hypot(fit.centre[0] - cx, fit.centre[1] - cy), mosaic=1.0)
    return CrossFit(float(x), float(y), True, "", angles, fit.cov[:2, :2].copy(), "model", tuple(box),
                    height_vector=(float(p[0]), float(p[1])), base_centre=(float(x - p[0]), float(y - p[1])),
                    relief_cov=fit.cov, view=True, blur_sigma=math.sqrt(max(fit.s ** 2 - PIXEL_AREA_MOSAIC, 0.0)),
                    profile="mosaic", noise_sigma=noise, residual_variance=fit.residual_variance,
                    reduced_chi2=quality["relief_reduced_chi2"], quality=quality), fit


def _judge(fit, start_centre, view: MarkerView, params: ModelParams, noise: float, centre_box, half_extent,
           origin) -> str:
    """The first failed test of the mosaic's relief fit, or '': the bars perpendicular on the
    panel (:data:`MAX_SKEW_DEG`), then the per-angle relief fit's tests
    (:func:`detector.refine.accept.judge_relief`) on the mosaic's figures."""
    skew = skew_deg(fit, view, origin)
    fit.quality["mosaic_skew_deg"] = skew
    if not skew <= MAX_SKEW_DEG:
        return f"bars {skew:.1f} deg from perpendicular on the panel (> {MAX_SKEW_DEG:g})"
    shift = math.hypot(fit.centre[0] - start_centre[0], fit.centre[1] - start_centre[1])
    limit = max_relief_shift(fit, view.dims, params)
    if not shift <= limit:
        return f"centre moved {shift:.1f} px from the start's (> {limit:.3g})"
    # explained to near the raw pixels' noise: a weave's texture is in every raw pixel and
    # not in the model, and there the fit's small sigma would hide a biased centre; the
    # residuals' robust (MAD) sigma, so that a render's sparse fireflies do not count
    # (MOSAIC_MAX_RESIDUAL_SCALE)
    scale = fit.quality["relief_residual_mad_sigma"]
    chi2 = (scale / noise) ** 2 if noise > 0 else math.inf
    offset = (fit.centre[0] - centre_box[0], fit.centre[1] - centre_box[1])
    # the arms' signal over the noise: where the residuals' sigma (per degree of freedom: a
    # cell's free constant takes one of its few unclipped pixels' four) is below the
    # differences' estimate, theirs (ARM_NOISE_FROM_RESIDUALS)
    dof = fit.quality.get("relief_dof", 0.0)
    residual_noise = scale * math.sqrt(fit.n_pixels / dof) if dof > 0 else math.inf
    arm_noise = min(noise, residual_noise) if ARM_NOISE_FROM_RESIDUALS and residual_noise > 0 else noise
    fit.quality["mosaic_arm_noise"] = arm_noise
    return relief_shared_reason(fit, offset, half_extent, chi2, MOSAIC_MAX_RESIDUAL_SCALE ** 2, arm_noise, params,
                                view)
