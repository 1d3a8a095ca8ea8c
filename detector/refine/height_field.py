"""The projected height vector across one image, pooled over its markers (no view needed).

Every relief marker of one flat panel stands the same height ``h`` on the same plane, so
their projected height vectors ``p`` (top-face centre minus base centre, px) are one field
over the image. To first order in ``h / Z`` (a pinhole camera, focal length ``f``,
principal point ``c``; ``n`` the panel's normal in camera axes, ``Z`` the depth), the top
point ``T = B + h n`` projects ``p = -(h n_z / Z) (u - v)`` from the base point ``B``:

    p(u) = kappa(u) (u - v),   kappa(u) = k0 + kx u_x + ky u_y,

with ``v = c + f n_xy / n_z`` the image of the normal's vanishing point and ``kappa``
affine in the image because ``1 / Z`` is on a plane. Five numbers, none of them needing
the camera's calibration, describe every marker's ``p``; the markers' own relief fits
from the image alone (``relief="image"``, each ``p`` to ~0.3-2 px) are pooled into them
by a robust least-squares fit, and each marker is then refitted with ``p`` fixed at the
field's value (:class:`FieldView`), as with a known view. Neglected: the second order in
``h / Z`` (0.3 % of ``p`` at 550 mm), lens distortion's change of scale (0.5 % at the
corners for k1 = -0.02), and a curved panel's turning normal (``v`` moves across it).

With the camera's intrinsics known (a calibrated camera whose pose is not), the markers'
sizes do better (:func:`fit_panel`, :func:`estimate_panel`): a marker's size fixes its
depth, the change of size across the image and its foreshortening the panel's tilt, and
the pose makes a :class:`~detector.refine.view.MarkerView` like a known one. The
single-marker ``p`` is weak because the top face reads like the panel: a bar seen
obliquely shows one wall strip, the same whichever of its edges is the top face's.

Convention: pixels
    From :mod:`moldsim.conventions`: x right, y down, integer = pixel centre, in the
    coordinates of the image the markers were refined in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.optimize import least_squares

from detector.refine.view import BarGeometry, MarkerDims
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

#: fewest markers for the five-number field; from MIN_MARKERS_CONSTANT on, kappa is
#: taken constant (three numbers); fewer markers are not pooled
MIN_MARKERS_FULL = 5
MIN_MARKERS_CONSTANT = 3
#: the robust loss's scale, px: single-marker p from the image are ~0.3 px off when right
#: and 1-4 px off when the fit took the wrong wall (docs/refiner.md)
LOSS_SCALE_PX = 0.3


@dataclass(frozen=True)
class HeightField:
    """``p(u) = (k0 + kx (u_x - ox) + ky (u_y - oy)) (u - v)``, px (``origin`` ``(ox,
    oy)`` the markers' mean position, for conditioning). ``n_markers`` pooled,
    ``rms_px`` the RMS of the pooled markers' ``|p - p(u)|`` within 3 loss scales,
    ``inliers`` how many that is, ``parameters`` 5 or 3 (kappa constant)."""

    k: tuple[float, float, float]
    v: tuple[float, float]
    origin: tuple[float, float]
    n_markers: int
    inliers: int
    rms_px: float
    parameters: int

    def height_vector(self, x: float, y: float) -> np.ndarray:
        kappa = self.k[0] + self.k[1] * (x - self.origin[0]) + self.k[2] * (y - self.origin[1])
        return kappa * np.array([x - self.v[0], y - self.v[1]])


def _field(theta: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``p`` at ``uv`` (N, 2), already relative to the origin, for ``theta`` = (k0, kx, ky,
    vx, vy) (v relative to the origin too): (N, 2)."""
    kappa = theta[0] + theta[1] * uv[:, 0] + theta[2] * uv[:, 1]
    return kappa[:, None] * (uv - theta[3:5])


def fit_height_field(positions, height_vectors) -> HeightField | None:
    """Pool the markers' projected height vectors into one :class:`HeightField`.

    Parameters
    ----------
    positions : (N, 2) array-like, the markers' top-face centres, px.
    height_vectors : (N, 2) array-like, their ``p`` from the image alone, px.

    Returns
    -------
    :class:`HeightField`, or None with fewer than :data:`MIN_MARKERS_CONSTANT` markers
    (or inliers) or where the pooled field is degenerate (every ``p`` ~ 0 gives no ``v``).

    The fit: ``p = kappa u - q`` (kappa constant, linear in ``kappa, q``) for a start;
    kappa constant again by ``scipy.optimize.least_squares`` with a soft-L1 loss of scale
    :data:`LOSS_SCALE_PX` on each component, whose markers within 3 scales are the
    inliers; then the five numbers (three with fewer than :data:`MIN_MARKERS_FULL`
    inliers) by least squares on the inliers alone, so that a marker whose own fit took
    the wrong wall does not pull the field.
    """
    uv = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    p = np.asarray(height_vectors, dtype=np.float64).reshape(-1, 2)
    if uv.shape != p.shape:
        raise ValueError(f"positions {uv.shape} and height_vectors {p.shape} differ in shape")
    keep = np.isfinite(uv).all(axis=1) & np.isfinite(p).all(axis=1)
    uv, p = uv[keep], p[keep]
    n = len(uv)
    if n < MIN_MARKERS_CONSTANT:
        return None
    origin = uv.mean(axis=0)
    uv = uv - origin
    # start: kappa constant; p_x = kappa u_x - q_x, p_y = kappa u_y - q_y
    a = np.zeros((2 * n, 3))
    a[0::2, 0], a[1::2, 0] = uv[:, 0], uv[:, 1]
    a[0::2, 1], a[1::2, 2] = -1.0, -1.0
    (kappa, qx, qy), *_ = np.linalg.lstsq(a, p.ravel(), rcond=None)
    if not math.isfinite(kappa) or abs(kappa) < 1e-9:
        return None
    theta = np.array([kappa, 0.0, 0.0, qx / kappa, qy / kappa])

    def residual(t, free, rows):
        trial = theta.copy()
        trial[free] = t
        return (_field(trial, uv[rows]) - p[rows]).ravel()

    # which markers are right: kappa constant (three numbers, the most redundancy) under a
    # soft-L1 loss; then least squares on those alone (soft-L1 still pulls by a constant
    # influence: measured, one marker 3 px off among seven left the five-number field's
    # RMS error 1.4-2x the least-squares prediction's)
    constant = [0, 3, 4]
    res = least_squares(residual, theta[constant], loss="soft_l1", f_scale=LOSS_SCALE_PX, x_scale="jac",
                        args=(constant, np.ones(n, dtype=bool)))
    theta[constant] = res.x
    inlier = np.hypot(*(_field(theta, uv) - p).T) <= 3.0 * LOSS_SCALE_PX
    if inlier.sum() < MIN_MARKERS_CONSTANT:
        return None
    free = [0, 1, 2, 3, 4] if inlier.sum() >= MIN_MARKERS_FULL else constant
    res = least_squares(residual, theta[free], x_scale="jac", args=(free, inlier))
    theta[free] = res.x
    gaps = np.hypot(*(_field(theta, uv) - p).T)
    inlier = gaps <= 3.0 * LOSS_SCALE_PX
    rms = float(np.sqrt(np.mean(gaps[inlier] ** 2))) if inlier.any() else math.nan
    return HeightField(k=(float(theta[0]), float(theta[1]), float(theta[2])),
                       v=(float(theta[3] + origin[0]), float(theta[4] + origin[1])),
                       origin=(float(origin[0]), float(origin[1])), n_markers=n, inliers=int(inlier.sum()),
                       rms_px=rms, parameters=len(free))


@dataclass(frozen=True)
class FieldView:
    """The view a :class:`HeightField` gives one marker: ``p`` from the field, and each
    bar's top-face width and draft from that marker's own relief fit from the image
    (``bars``: ``(phi, BarGeometry)`` per bar, radians, y down), matched to the bar asked
    for by its direction; where ``bars`` is None, the widths of the marker's CAD dimensions
    at ``px_per_mm`` (the same in every direction). It stands in for a :class:`~detector.refine.view.MarkerView`
    in :func:`detector.refine.model.refine_model`."""

    field: HeightField
    bars: tuple | None
    dims: MarkerDims = MarkerDims()
    px_per_mm: float = math.nan

    def height_vector(self, x: float, y: float) -> np.ndarray:
        return self.field.height_vector(x, y)

    def perpendicular(self, x: float, y: float, phi: float) -> float:
        return phi + 0.5 * math.pi

    def bar_geometry(self, x: float, y: float, phis) -> list[BarGeometry]:
        p = self.field.height_vector(x, y)
        out = []
        for phi in phis:
            if self.bars:  # the marker's own bar nearest in direction (mod pi)
                _, own = min(self.bars, key=lambda b: abs(math.remainder(b[0] - phi, math.pi)))
                width, draft = own.width, own.draft
            else:
                width, draft = self.dims.bar_width_mm * self.px_per_mm, self.dims.draft_extension_mm * self.px_per_mm
            normal = np.array([-math.sin(phi), math.cos(phi)])
            out.append(BarGeometry(width=width, draft=draft, offset=float(-p @ normal)))
        return out


def refine_pooled(pixels: np.ndarray, boxes, params, intrinsics=None) -> list:
    """The "model" refiner on many boxes of one image, the projected height vector ``p``
    pooled over them (no view: every marker of one panel has the same height).

    First every box is refined with ``p`` from the image alone (``params.relief ==
    "image"``). Then, with ``intrinsics`` ``(K, dist)``, the panel's pose is fitted to the
    accepted markers' arm lengths (:func:`fit_panel`) and every box is refined again with
    the view that pose makes (p, bar widths and draft from it, as with a known pose);
    without intrinsics (or where that fit fails), the accepted markers' ``p`` are pooled
    into one field (:func:`fit_height_field`) and every box is refined again with ``p``
    fixed at the field's value (:class:`FieldView`; bar widths from the marker's own first
    fit, or the pooled markers' median scale). Where neither can be fitted (fewer than
    :data:`MIN_MARKERS_CONSTANT` accepted), the first fits are returned. The second fits
    say ``view=False`` and carry in ``quality``: ``pooled_markers`` (how many were
    pooled), ``pooled_inliers``, and ``panel_tilt_deg`` / ``panel_length_rms`` (panel
    fit) or ``p_field_rms_px`` (field).

    Parameters
    ----------
    pixels : (H, W) float64 image, checked.
    boxes : list of checked ``(x0, y0, x1, y1)``.
    params : :class:`~detector.refine.model.ModelParams` with ``relief="image"``.
    intrinsics : None, or ``(K (3, 3), dist (5,))`` of the image's pixels.

    Returns
    -------
    list of :class:`~detector.refine.common.CrossFit`, in the order of ``boxes``.
    """
    from detector.refine.model import refine_model

    first, own = _first_fits(pixels, boxes, params)
    accepted = [i for i, f in enumerate(first) if f.accepted]
    centres = [(first[i].x, first[i].y) for i in accepted]
    panel = None if intrinsics is None else _panel_of(pixels, boxes, first, own, intrinsics, params)
    if panel is not None:
        views = [panel.view] * len(boxes)
        pooled = dict(pooled_markers=float(panel.n_markers), pooled_inliers=float(panel.inliers),
                      panel_tilt_deg=panel.tilt_deg, panel_length_rms=panel.rms)
    else:
        field = fit_height_field(centres, [first[i].height_vector for i in accepted])
        if field is None:
            return first
        scales = [g.width / params.marker.bar_width_mm for i in accepted for g in own[i].geometry]
        px_per_mm = float(np.median(scales))
        views = [FieldView(field, None if fit is None else tuple(zip(fit.phis, fit.geometry)), params.marker, px_per_mm)
                 for fit in own]
        pooled = dict(pooled_markers=float(field.n_markers), pooled_inliers=float(field.inliers),
                      p_field_rms_px=field.rms_px)
    out = []
    for box, view in zip(boxes, views):
        fit = refine_model(pixels, box, params, view)
        out.append(replace(fit, view=False, quality={**fit.quality, **pooled}))
    return out


def _first_fits(pixels, boxes, params, view=None):
    """Every box refined with the relief fit (p from the image alone, or from ``view``):
    the CrossFits and, for each accepted one, its relief fit (else None)."""
    from detector.refine.model import refine_model

    params = replace(params, relief="image")
    first, own = [], []
    for box in boxes:
        sink: list = []
        fit = refine_model(pixels, box, params, view, relief_fits=sink)
        first.append(fit)
        # an accepted fit's relief fit is the last one made (model.py returns on acceptance)
        own.append(sink[-1][0] if fit.accepted and sink else None)
    return first, own


def _panel_of(pixels, boxes, first, own, intrinsics, params):
    """The panel fitted to the image-only fits' arm lengths (and p), then once more to the
    arm lengths of every marker refitted with that panel's view: with the walls placed by
    the view, a fit's arm ends are better placed (analytic relief crosses: each arm to
    ~0.2 px against ~0.3-1 px from the image alone; on the capture of
    test_refine_cli.py's intrinsics test, the lengths' RMS error 1.7 % -> 0.6 % and the
    facing panel's tilt 2.5 -> 0.3 deg)."""
    def fitted(fits, relief, with_p):
        kept = [i for i, f in enumerate(fits) if f.accepted]
        return fit_panel([(fits[i].x, fits[i].y) for i in kept], [relief[i].phis for i in kept],
                         [(relief[i].arms[0] + relief[i].arms[1], relief[i].arms[2] + relief[i].arms[3]) for i in kept],
                         *intrinsics, params.marker, [fits[i].height_vector for i in kept] if with_p else None)

    panel = fitted(first, own, True)
    if panel is None:
        return None
    again = fitted(*_first_fits(pixels, boxes, params, panel.view), False)  # p came from the view: not data
    return panel if again is None else again


def estimate_panel(image, boxes, intrinsics, params=None):
    """The panel's pose from one image of its markers, the camera's intrinsics known.

    Parameters
    ----------
    image : (H, W) array (S0 measures the markers' sizes best: in DoLP only the walls show).
    boxes : (N, 4) array-like of ``(x0, y0, x1, y1)``, the markers' boxes.
    intrinsics : ``(K (3, 3), dist (5,))`` of the image's pixels.
    params : :class:`~detector.refine.model.ModelParams` or None (defaults).

    Returns
    -------
    :class:`PanelFit` (its ``view`` a :class:`~detector.refine.view.MarkerView` to pass to
    :func:`detector.refine.refine_crosses` for this or another image of the same capture,
    e.g. its DoLP), or None where fewer than :data:`MIN_MARKERS_CONSTANT` markers' relief
    fits from the image alone were accepted or the fit failed.
    """
    from detector.refine.common import check_boxes, check_image, one_blas_thread
    from detector.refine.model import ModelParams

    params = ModelParams() if params is None else params
    with one_blas_thread():
        pixels, boxes = check_image(image), check_boxes(boxes)
        first, own = _first_fits(pixels, boxes, params)
        return _panel_of(pixels, boxes, first, own, intrinsics, params)


def resolve_view(view, s0, boxes):
    """The view to refine with: ``view`` itself, or, where it is a
    :class:`~detector.refine.view.CameraIntrinsics` (a calibrated camera, pose unknown),
    the :class:`~detector.refine.view.MarkerView` of the panel's pose fitted to the markers
    of ``boxes`` on ``s0`` (:func:`estimate_panel`; None where it cannot be fitted: then
    the 2-D fit is kept, as without a view)."""
    from detector.refine.model import ModelParams
    from detector.refine.view import CameraIntrinsics

    if not isinstance(view, CameraIntrinsics):
        return view
    if len(boxes) == 0:
        return None
    panel = estimate_panel(s0, boxes, (view.K, view.dist), ModelParams(marker=view.dims))
    return None if panel is None else panel.view


#: the camera looking straight at the panel (world z toward the camera, y flipped): the
#: plane fit's zero rotation
_FACING = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
#: the arm lengths' robust scale (relative): accepted image-only fits measure a marker's
#: scale to 0.3-4 % (development render relief_clean.yaml; 16-37 % where a DoLP fit went wrong)
LENGTH_SCALE = 0.02
#: the image-only p's scale in the panel fit, px (accepted fits: 0.35-0.75 px median error,
#: mostly too short; development render relief_clean.yaml)
P_SCALE_PX = 0.5


@dataclass(frozen=True)
class PanelFit:
    """A flat panel's pose fitted to its markers' arm lengths (``view``: the
    :class:`~detector.refine.view.MarkerView` it makes with the given intrinsics),
    ``tilt_deg`` its normal's angle to the optical axis, ``distance_mm`` where it crosses
    the axis, ``n_markers`` given, ``inliers`` within 3 scales, ``rms`` their relative
    RMS length error."""

    view: object
    tilt_deg: float
    distance_mm: float
    n_markers: int
    inliers: int
    rms: float


def _panel_view(theta, K, dist, dims):
    from detector.refine.view import MarkerView

    rot, _ = cv2.Rodrigues(np.array([theta[0], theta[1], 0.0]))
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = rot @ _FACING, (0.0, 0.0, theta[2])
    return MarkerView(np.asarray(K, dtype=np.float64), np.asarray(dist, dtype=np.float64), w2c, None, dims)


def predicted_arm_lengths(view, centre, phis) -> np.ndarray | None:
    """Each bar's whole length (tip to tip, px) that ``view`` predicts for a marker whose
    top face is seen at ``centre`` with bars along ``phis`` (radians, y down): the CAD size
    over the panel-to-image scale along each bar; None where the ray misses the panel."""
    hit = view.top_point(*centre)
    if hit is None:
        return None
    _, jac = view._local_projection(*hit)
    inv = np.linalg.inv(jac)
    return np.array([view.dims.size_mm / np.linalg.norm(inv @ (math.cos(phi), math.sin(phi))) for phi in phis])


def fit_panel(centres, phis, lengths, K, dist, dims: MarkerDims = MarkerDims(), height_vectors=None) -> PanelFit | None:
    """The pose of a flat panel from its markers' images, the camera's intrinsics known.

    Parameters
    ----------
    centres : (N, 2) top-face centres, px; phis : (N, 2) bar directions, radians, y down;
    lengths : (N, 2) each bar's tip-to-tip length, px (a relief fit's ``arms`` summed).
    K : (3, 3) per-angle intrinsics; dist : (5,) OpenCV distortion; dims : the markers'.
    height_vectors : None, or (N, 2) the markers' ``p`` from the image alone, px: they
        join the fit at :data:`P_SCALE_PX` (their directions tell the tilt where the
        lengths hardly do: a panel nearly facing the camera).

    Returns
    -------
    :class:`PanelFit`, or None with fewer than :data:`MIN_MARKERS_CONSTANT` markers (or
    inliers) or no convergence.

    Three numbers (the normal's two rotation angles, the distance along the optical axis)
    are fitted so that the view's predicted arm lengths (:func:`predicted_arm_lengths`)
    match the measured ones (relative errors over :data:`LENGTH_SCALE`; with
    ``height_vectors``, also the view's ``p`` against them over :data:`P_SCALE_PX`; a
    soft-L1 loss, then least squares on the markers within 3 scales). A marker's size fixes the depth, its
    foreshortening and the change of size across the image the tilt, so no pose is needed
    -- but the intrinsics are: the focal length turns sizes into depths.
    """
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    phis = np.asarray(phis, dtype=np.float64).reshape(-1, 2)
    lengths = np.asarray(lengths, dtype=np.float64).reshape(-1, 2)
    ps = np.full_like(centres, np.nan) if height_vectors is None else np.asarray(height_vectors, np.float64).reshape(-1, 2)
    keep = np.isfinite(centres).all(1) & np.isfinite(phis).all(1) & np.isfinite(lengths).all(1) & (lengths > 0).all(1)
    centres, phis, lengths, ps = centres[keep], phis[keep], lengths[keep], ps[keep]
    n = len(centres)
    if n < MIN_MARKERS_CONSTANT:
        return None
    f = float(np.asarray(K)[0, 0])
    depth = f * dims.size_mm / float(np.median(lengths)) + dims.height_mm

    def residual(theta, rows, p_rows):
        """Per marker: two relative length errors and two p errors, each over its scale
        (0 where the marker is not in ``rows`` / ``p_rows``)."""
        view = _panel_view(theta, K, dist, dims)
        out = np.zeros((n, 4))
        for i, (c, ph, ln, p) in enumerate(zip(centres, phis, lengths, ps)):
            if not (rows[i] or p_rows[i]):
                continue
            pred = predicted_arm_lengths(view, c, ph)
            if pred is None:
                out[i] = 10.0
                continue
            if rows[i]:
                out[i, :2] = (pred / ln - 1.0) / LENGTH_SCALE
            if p_rows[i]:
                out[i, 2:] = (view.height_vector(*c) - p) / P_SCALE_PX
        return out.ravel()

    every, with_p = np.ones(n, dtype=bool), np.isfinite(ps).all(axis=1)
    best = None
    # starts: facing, and tilted 20 degrees toward four sides (the cost is even in the
    # tilt to first order where the panel is nearly facing)
    for start in [(0.0, 0.0)] + [(0.35 * math.cos(a), 0.35 * math.sin(a)) for a in np.arange(4) * math.pi / 2]:
        res = least_squares(residual, (*start, depth), loss="soft_l1", f_scale=1.0, args=(every, with_p),
                            x_scale=(0.1, 0.1, 0.05 * depth))
        if best is None or res.cost < best.cost:
            best = res
    # the markers' lengths and their p are judged apart: a fit on the wrong wall has a
    # wrong p but may have measured the arms well
    scaled = np.abs(residual(best.x, every, with_p)).reshape(-1, 4)
    rows, p_rows = scaled[:, :2].max(axis=1) <= 3.0, with_p & (scaled[:, 2:].max(axis=1) <= 3.0)
    if rows.sum() < MIN_MARKERS_CONSTANT:
        return None
    res = least_squares(residual, best.x, args=(rows, p_rows), x_scale=(0.1, 0.1, 0.05 * depth))
    if not res.success:
        return None
    scaled = residual(res.x, every, np.zeros(n, dtype=bool)).reshape(-1, 4)
    inlier = np.abs(scaled[:, :2]).max(axis=1) <= 3.0
    rel = scaled[:, :2] * LENGTH_SCALE
    view = _panel_view(res.x, K, dist, dims)
    tilt = math.degrees(math.acos(min(1.0, abs(view.world_to_camera[2, 2]))))
    return PanelFit(view, tilt, float(res.x[2]), n, int(inlier.sum()),
                    float(np.sqrt(np.mean(rel[inlier] ** 2))) if inlier.any() else math.nan)
