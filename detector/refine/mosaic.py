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
``relief_fits``), each as it is and moved by the view's p, ranked by the residual there;
from the best-ranked until :data:`MOSAIC_FITS` are accepted, the one with the smallest
residual kept. Each is judged on its own: its centre's sigma, its shift from the start,
its reduced chi^2 against the pixels' noise and a model-mismatch allowance, four arms of
one strength. It models what the relief model models: on a textured panel (a twill weave)
the weave's S0 is in every raw pixel and not in the model, and the fit is measured no
better than the per-angle images (docs/refiner.md).

Convention: pixels
    From :mod:`moldsim.conventions`: boxes and results are in **per-angle** pixels
    (x right, y down, integer = pixel centre); per-angle pixel ``(i, j)`` is centred at
    mosaic ``(2 i + 0.5, 2 j + 0.5)``, so mosaic pixel ``(r, c)`` lies at per-angle
    ``((c - 0.5) / 2, (r - 0.5) / 2)``. ``layout[row][col]`` is the polarizer angle
    (degrees) of the mosaic's 2 x 2 cell, as :mod:`detector.demosaic`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from detector.refine.accept import relief_shared_reason
from detector.refine.common import CrossFit, check_box, direction_deg, rejected, robust_noise_sigma
from detector.refine.cross import PIXEL_AREA_VARIANCE
from detector.refine.model import ModelParams, refine_model
from detector.refine.relief import ReliefStart, fit_relief
from detector.refine.view import MarkerView
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

__all__ = ["MOSAIC_MAX_RESIDUAL_SCALE", "START_IMAGES", "per_angle_images", "refine_cross_mosaic",
           "refine_crosses_mosaic", "stokes_factors"]

#: the per-angle images whose relief fits start the mosaic's, in this order
START_IMAGES = ("s0", "dolp")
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
#: starts closer than this (px) to one already tried are not tried again
DISTINCT_START_PX = 0.3
_PIXEL_AREA_MOSAIC = PIXEL_AREA_VARIANCE / 4.0  # a mosaic pixel's, in per-angle px^2 (half as wide)


def stokes_factors(layout, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """(n, 3) ``(1, cos 2t, sin 2t) / 2`` of mosaic pixels ``(rows, cols)`` behind ideal
    polarizers at ``t = layout[row % 2][col % 2]`` (a finite extinction ratio scales the S1
    and S2 factors alike, which the free amplitudes absorb)."""
    angles = np.deg2rad(np.asarray(layout, dtype=np.float64))[rows % 2, cols % 2]
    return 0.5 * np.stack([np.ones_like(angles), np.cos(2 * angles), np.sin(2 * angles)], axis=1)


def mosaic_noise_sigma(mosaic_crop: np.ndarray) -> float:
    """The raw pixels' noise sigma: the median over the four polarizer sub-lattices of each
    one's :func:`~detector.refine.common.robust_noise_sigma` (neighbours behind other
    polarizers differ by the polarization, not only by the noise)."""
    sigmas = [robust_noise_sigma(mosaic_crop[r::2, c::2]) for r in range(2) for c in range(2)]
    return float(np.median(sigmas))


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
        ``max_relief_centre_sigma_px``, ``max_relief_shift_px``, ``min_arm_amplitude``,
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
    """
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
    starts, reasons = [], []
    for name in START_IMAGES:
        sink: list = []
        fit = refine_model(per_angle[name], box, params, view, relief_fits=sink)
        starts += [(name, *s) for s in sink]
        if not sink:
            reasons.append(f"{name}: {fit.reason}")
    if not starts:
        return rejected("no relief fit to start from (" + "; ".join(reasons) + ")", box, "model")
    # every distinct start (a per-angle fit may have put the top face on the base or a wall:
    # the error is then ~|p|, and the mosaic's fit from there stays there), ranked by the
    # residual at the start (one evaluation each) and fitted in that order until MOSAIC_FITS
    # are accepted; the accepted fit that explains the pixels best is kept
    probes, reason, tried = [], "", []
    for name, start_fit, origin, shift in _with_shifted(starts, view):
        centre = np.add(origin, start_fit.centre) + shift
        if any(math.dist(centre, c) < DISTINCT_START_PX for c in tried):
            continue
        tried.append(centre)
        prepared = _prepare(mosaic, layout, saturated, box, view, start_fit, origin, shift)
        probe = prepared if isinstance(prepared, str) else _fit_from(prepared, box, view, params, probe=True)
        if isinstance(probe, str):
            reason = reason or f"mosaic fit from the {name} relief fit: {probe}"
        else:
            probes.append((probe.residual_variance, len(probes), name, prepared))
    best, accepted = None, 0
    for _, _, name, prepared in sorted(probes, key=lambda item: item[:2]):
        outcome = _fit_from(prepared, box, view, params)
        if isinstance(outcome, CrossFit):
            outcome.quality["mosaic_start"] = float(START_IMAGES.index(name))
            if best is None or outcome.residual_variance < best.residual_variance:
                best = outcome
            accepted += 1
            if accepted == MOSAIC_FITS:
                break
        else:
            reason = reason or f"mosaic fit from the {name} relief fit: {outcome}"
    return best if best is not None else rejected(reason, box, "model")


def refine_crosses_mosaic(mosaic: np.ndarray, layout, boxes, view: MarkerView, params: ModelParams | None = None,
                          saturated: np.ndarray | None = None) -> list[CrossFit]:
    """:func:`refine_cross_mosaic` for many boxes of one mosaic (the per-angle start images
    made once). ``boxes`` (N, 4) ``(x0, y0, x1, y1)`` per-angle px; N may be 0."""
    from detector.refine.common import check_boxes

    boxes = check_boxes(boxes)
    per_angle = per_angle_images(np.asarray(mosaic, dtype=np.float64), layout, saturated) if len(boxes) else None
    return [refine_cross_mosaic(mosaic, layout, box, view, params, saturated, per_angle) for box in boxes]


def _with_shifted(starts, view: MarkerView):
    """Each start ``(name, fit, origin)`` as it is and moved by the view's p (shift (2,)):
    a per-angle fit that put the top face on the base is off by -p, and the mosaic's fit
    from there stays there (measured: held-out relief render, straight, one of seven)."""
    for name, fit, origin in starts:
        yield name, fit, origin, np.zeros(2)
    for name, fit, origin in starts:
        p = view.height_vector(origin[0] + fit.centre[0], origin[1] + fit.centre[1])
        if p is not None and np.all(np.isfinite(p)):
            yield name, fit, origin, np.asarray(p, dtype=np.float64)


def per_angle_images(mosaic: np.ndarray, layout, saturated: np.ndarray | None) -> dict:
    """The :data:`START_IMAGES` of a mosaic (bilinear demosaic; saturated superpixels NaN)."""
    from detector.demosaic import any_in_superpixel, demosaic
    from detector.polarimetry import image_by_name
    from moldsim.conventions import stokes_from_intensities

    i = demosaic(mosaic, layout, "bilinear")
    s0, s1, s2 = stokes_from_intensities(i[0], i[45], i[90], i[135])
    bad = None if saturated is None else any_in_superpixel(np.asarray(saturated, dtype=bool))
    out = {}
    for name in START_IMAGES:
        image = image_by_name(s0, s1, s2, name)
        if bad is not None:
            image = np.where(bad, np.nan, image)
        out[name] = image
    return out


@dataclass
class _Start:
    """One start of the mosaic's fit, prepared once for its probe and its fit: the box's
    raw pixels (flattened, crop-local per-angle ``xx, yy`` to ``origin``), which of them the
    fit uses, their Stokes factors, the start and the view's bar geometry there, and the
    box's centre and half extent (crop-local)."""

    origin: tuple
    centre: tuple
    values: np.ndarray
    xx: np.ndarray
    yy: np.ndarray
    use: np.ndarray
    factors: np.ndarray
    start: ReliefStart
    geometry: list
    box_centre: tuple
    half_extent: tuple


def _prepare(mosaic, layout, saturated, box, view: MarkerView, start_fit, origin, shift) -> _Start | str:
    """The :class:`_Start` from one per-angle relief fit (crop-local to ``origin``), its
    centre moved by ``shift`` (2,), or a reason string."""
    ox, oy = origin
    x0, y0, x1, y1 = box
    # the mosaic pixels whose per-angle place lies in the box
    r0, r1 = max(math.ceil(2 * y0 + 0.5), 0), min(math.floor(2 * y1 + 0.5), mosaic.shape[0] - 1)
    c0, c1 = max(math.ceil(2 * x0 + 0.5), 0), min(math.floor(2 * x1 + 0.5), mosaic.shape[1] - 1)
    if r1 - r0 < 8 or c1 - c0 < 8:
        return "box too small"
    rows, cols = np.mgrid[r0:r1 + 1, c0:c1 + 1]
    rows, cols = rows.ravel(), cols.ravel()
    xx, yy = (cols - 0.5) / 2.0 - ox, (rows - 0.5) / 2.0 - oy
    values = mosaic[r0:r1 + 1, c0:c1 + 1]
    usable = np.isfinite(values.ravel())
    if saturated is not None:
        usable &= ~np.asarray(saturated, dtype=bool)[r0:r1 + 1, c0:c1 + 1].ravel()
    cx, cy = (float(v) for v in start_fit.centre + shift)
    geometry = view.bar_geometry(ox + cx, oy + cy, start_fit.phis)
    if geometry is None:
        return "the view's ray misses the panel"
    band = np.zeros(xx.size, dtype=bool)  # the bars' band, as the per-angle fit's
    for j, phi in enumerate(start_fit.phis):
        g = geometry[j]
        t = (xx - cx) * math.cos(phi) + (yy - cy) * math.sin(phi)
        d = -(xx - cx) * math.sin(phi) + (yy - cy) * math.cos(phi)
        half = 2.0 * abs(g.offset) + g.draft + 0.5 * g.width + 2.5 * start_fit.s + 4.0
        band |= (np.abs(d) <= half) & (t <= start_fit.arms[2 * j] + 6.0) & (t >= -start_fit.arms[2 * j + 1] - 6.0)
    s = math.sqrt(max(start_fit.s ** 2 - PIXEL_AREA_VARIANCE, 0.0) + _PIXEL_AREA_MOSAIC)
    return _Start(origin=(ox, oy), centre=(cx, cy), values=values, xx=xx, yy=yy, use=band & usable,
                  factors=stokes_factors(layout, rows, cols), start=ReliefStart(cx, cy, *start_fit.phis, s,
                                                                                  start_fit.arms),
                  geometry=geometry, box_centre=(0.5 * (x0 + x1) - ox, 0.5 * (y0 + y1) - oy),
                  half_extent=((c1 - c0) / 4.0 + 0.25, (r1 - r0) / 4.0 + 0.25))


def _fit_from(prepared: _Start, box, view: MarkerView, params: ModelParams, probe: bool = False):
    """The mosaic's relief fit from a :class:`_Start`: an accepted :class:`CrossFit`, or a
    reason string; with ``probe``, the unjudged :class:`~detector.refine.relief.ReliefFit`
    after one evaluation (its residual is the start's)."""
    fit = fit_relief(prepared.values.ravel(), prepared.use, prepared.xx, prepared.yy, prepared.start, view.dims,
                     prepared.geometry, params.relief_free_top, max_nfev=1 if probe else 60, backend=params.backend,
                     stokes_factors=prepared.factors)
    if isinstance(fit, str) or probe:
        return fit
    noise = mosaic_noise_sigma(prepared.values)
    cx, cy = prepared.centre
    reason = _judge(fit, (cx, cy), view, params, noise, prepared.box_centre, prepared.half_extent)
    if reason:
        return reason
    ox, oy = prepared.origin
    x, y = ox + fit.centre[0], oy + fit.centre[1]
    p = np.asarray(view.height_vector(x, y), dtype=np.float64)
    angles = tuple(direction_deg((math.cos(phi), math.sin(phi))) for phi in fit.phis)
    quality = dict(fit.quality, relief_reduced_chi2=fit.quality.get("relief_reduced_chi2", math.nan),
                   relief_shift_px=math.hypot(fit.centre[0] - cx, fit.centre[1] - cy), mosaic=1.0)
    return CrossFit(float(x), float(y), True, "", angles, fit.cov[:2, :2].copy(), "model", tuple(box),
                    height_vector=(float(p[0]), float(p[1])), base_centre=(float(x - p[0]), float(y - p[1])),
                    relief_cov=fit.cov, view=True, blur_sigma=math.sqrt(max(fit.s ** 2 - _PIXEL_AREA_MOSAIC, 0.0)),
                    profile="mosaic", noise_sigma=noise, residual_variance=fit.residual_variance,
                    reduced_chi2=quality["relief_reduced_chi2"], quality=quality)


def _judge(fit, start_centre, view: MarkerView, params: ModelParams, noise: float, centre_box, half_extent) -> str:
    """The first failed test of the mosaic's relief fit, or '' (the per-angle relief fit's
    tests, :func:`detector.refine.accept.judge_relief`, on the mosaic's figures)."""
    shift = math.hypot(fit.centre[0] - start_centre[0], fit.centre[1] - start_centre[1])
    if not shift <= params.max_relief_shift_px:
        return f"centre moved {shift:.1f} px from the start's (> {params.max_relief_shift_px:g})"
    # explained to near the raw pixels' noise: a weave's texture is in every raw pixel and
    # not in the model, and there the fit's small sigma would hide a biased centre; the
    # residuals' robust (MAD) sigma, so that a render's sparse fireflies do not count
    # (MOSAIC_MAX_RESIDUAL_SCALE)
    scale = fit.quality["relief_residual_mad_sigma"]
    chi2 = (scale / noise) ** 2 if noise > 0 else math.inf
    offset = (fit.centre[0] - centre_box[0], fit.centre[1] - centre_box[1])
    return relief_shared_reason(fit, offset, half_extent, chi2, MOSAIC_MAX_RESIDUAL_SCALE ** 2, noise, params, view)
