"""The top-face centre of a dot marker, from its image and the view (:func:`refine_dot`).

A molded dot is a short frustum: a top-face disc of the CAD diameter, standing the marker's
height above the panel, its base wider by the draft. Seen obliquely, its image is the
top-face ellipse plus the visible wall: the part of the silhouette (the hull of the top
ellipse and the base ellipse, displaced by the projected height vector ``p``) outside the
top face. With the view (:class:`detector.refine.view.MarkerView`, or a
:class:`~detector.refine.view.LocalView`) the ellipses' shapes and ``p`` are known at the
dot, so only the centre and the blur are fitted; the image is modelled as

    I(x) = b0 + bx x + by y + a_top T(x) + (a_w + b_w cos t + c_w sin t) W(x)
           + (a_m + b_m cos t + c_m sin t) M(x) + a_h H(x),

``T`` the blurred top-face ellipse (the normal CDF of its signed distance in px over the
blur), ``W`` the blurred silhouette minus ``T`` (the visible wall), ``M`` the wall's mirror
image in the glossy panel (the hull of the base and the top face mirrored below it, outside
the silhouette), ``H`` the halo (the panel round the base, which sees less diffuse light),
``t`` the angle round the dot (the light's direction brightens one side); the eleven
amplitudes are linear and solved at every evaluation (variable projection), the centre and
the blur by scipy's ``least_squares``, from the best of a 5 x 5 grid of starts round the box.

Why by hand: no library fits a projected frustum's two-region image; OpenCV's ellipse fits
need a segmented contour, which the walls' highlight and the panel's texture break up.

The signed distances are computed in the top face's panel frame (mm, where the top ellipse
is a circle and the silhouette an uneven capsule: a circle of the top's radius and one of
the base's, joined by their common tangents; cf. I. Quilez's 2-D distance functions) and
turned into px by the local scale across the edge (``1 / |J^-T g|``, ``g`` the unit gradient
in mm) — exact for the top ellipse's edge, first order for the silhouette (the base's own
scale is folded into its radius).

Convention: pixels
    Crop coordinates of :mod:`moldsim.conventions`: x right, y down, integer = pixel centre;
    the view's ``p`` is top minus base, px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: margin (px) added round the box on every side, at least, for the background plane
MARGIN_PX = 3.0
#: the largest standard deviation of the fitted centre (px, either axis) that is accepted
MAX_CENTRE_SIGMA_PX = 0.1
#: least peak |signal| of the dot (the model less its background plane), in residual sigmas
MIN_CONTRAST_SIGMA = 5.0
#: the starts' grid round the box's top-face estimate, x the top face's radius in px
START_GRID = (-0.5, -0.25, 0.0, 0.25, 0.5)
#: margin (px) of the silhouette box on every side: the annotations' boxes reach half a sensor
#: pixel (a quarter of a per-angle one) beyond the projected outline (simgen.groundtruth)
BOX_MARGIN_PX = 0.25
#: blur (px) of the starts; bounds of the fitted blur
START_BLUR_PX, BLUR_BOUNDS_PX = 0.8, (0.2, 6.0)


@dataclass
class DotFit:
    """Result of :func:`refine_dot`. ``x, y``: the top-face centre (crop px; NaN where no fit
    was made); ``accepted`` and, where not, ``reason``; ``cov`` (2, 2) px^2 of the centre;
    ``base_centre`` (2,) = centre - p; ``blur`` px; ``intensities`` {background, top, wall,
    mirror, halo}; ``silhouette_box`` ``(x0, y0, x1, y1)`` crop px, the fitted top face's and
    base's extents (+ :data:`BOX_MARGIN_PX`), NaN where no fit was made."""

    x: float = math.nan
    y: float = math.nan
    accepted: bool = False
    reason: str = ""
    cov: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))
    base_centre: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    height_vector: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    blur: float = math.nan
    intensities: dict = field(default_factory=dict)
    residual_sigma: float = math.nan
    quality: dict = field(default_factory=dict)  #: as a CrossFit's (none reported yet)
    silhouette_box: tuple = (math.nan,) * 4


def _norm_cdf(z):
    from scipy.special import ndtr

    return ndtr(z)


def _capsule_sdf(q, r1, r2, axis):
    """Signed distance (mm), its unit gradient (N, 2) and the edge's radius of curvature (N,
    mm; inf on the straight sides) of ``q`` (N, 2, mm, relative to the first circle's centre)
    to the hull of a circle of radius ``r1`` at the origin and one of ``r2`` at ``axis`` (2,)."""
    h = float(np.hypot(*axis))
    if h <= abs(r1 - r2) + 1e-9:  # one circle holds the other: the larger one
        c, r = (np.zeros(2), r1) if r1 >= r2 else (np.asarray(axis, float), r2)
        d = q - c
        n = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)
        return n - r, d / n[:, None], np.full(len(q), r)
    e_par = np.asarray(axis, float) / h
    e_perp = np.array([e_par[1], -e_par[0]])
    u, v = q @ e_perp, q @ e_par  # the capsule's axis is +v
    s = np.where(u < 0, -1.0, 1.0)
    au = np.abs(u)
    b = (r1 - r2) / h
    a = math.sqrt(max(0.0, 1.0 - b * b))
    k = -b * au + a * v
    d0 = np.hypot(au, v)
    d1 = np.hypot(au, v - h)
    dist = np.where(k < 0, d0 - r1, np.where(k > a * h, d1 - r2, a * au + b * v - r1))
    g0 = np.stack([au, v], 1) / np.maximum(d0, 1e-12)[:, None]
    g1 = np.stack([au, v - h], 1) / np.maximum(d1, 1e-12)[:, None]
    gs = np.broadcast_to(np.array([a, b]), g0.shape)
    g = np.where((k < 0)[:, None], g0, np.where((k > a * h)[:, None], g1, gs))
    g_img = (s * g[:, 0])[:, None] * e_perp + g[:, 1:2] * e_par
    rho = np.where(k < 0, r1, np.where(k > a * h, r2, np.inf))
    return dist, g_img, rho


class _DotModel:
    """The two-region image of one dot over the crop's pixels (module docstring)."""

    def __init__(self, xx, yy, values, p, jac_top, jac_base, radius_mm, base_radius_mm, height_mm):
        self.xx, self.yy, self.values = xx, yy, values
        self.p = np.asarray(p, dtype=np.float64)
        self.jac = np.asarray(jac_top, dtype=np.float64)
        self.jinv = np.linalg.inv(self.jac)
        self.det = abs(float(np.linalg.det(self.jac)))
        self.jinv_t = self.jinv.T
        self.r1 = float(radius_mm)
        # the base's own scale folded into its radius (the base is ~h/Z farther)
        self.r2 = float(base_radius_mm) * math.sqrt(abs(np.linalg.det(jac_base) / np.linalg.det(jac_top)))
        self.axis = self.jinv @ (-self.p)  # base centre minus top centre, mm in the top's frame
        # the halo's height: the marker's, in px at the top face's scale
        self.height_px = float(height_mm) * math.sqrt(abs(np.linalg.det(jac_top)))
        cx, cy = xx.mean(), yy.mean()
        scale = max(float(np.ptp(xx)), float(np.ptp(yy)), 1.0)
        self.plane = np.stack([np.ones_like(xx), (xx - cx) / scale, (yy - cy) / scale], 1)

    def _edge(self, d_mm, g_mm, rho_mm, blur):
        """The blurred indicator of a convex region from its signed distance (mm), the
        distance's unit gradient and the edge's radius of curvature (mm, a circle's in the
        top face's frame): the distance in px (``1 / |J^-T g|`` px per mm across the edge),
        moved outward by ``blur^2 / (2 rho)`` with ``rho`` the edge's radius of curvature in
        the image (``rho_mm |J t|^3 / |det J|``, ``t`` the tangent: an affine image of a
        circle), since a blurred curved edge reads inside its line by that much."""
        per_mm = 1.0 / np.maximum(np.hypot(*(g_mm @ self.jinv).T), 1e-12)  # |J^-T g| = |g^T J^-1|
        tangent = np.stack([-g_mm[:, 1], g_mm[:, 0]], 1) @ self.jac.T
        rho_px = rho_mm * np.hypot(tangent[:, 0], tangent[:, 1]) ** 3 / self.det
        d_px = d_mm * per_mm + blur * blur / (2.0 * rho_px)
        return _norm_cdf(-d_px / blur)

    def columns(self, cx, cy, blur):
        q = np.stack([self.xx - cx, self.yy - cy], 1) @ self.jinv_t  # mm, top face's frame
        n = np.maximum(np.hypot(q[:, 0], q[:, 1]), 1e-12)
        top = self._edge(n - self.r1, q / n[:, None], self.r1, blur)
        d_sil, g_sil, rho = _capsule_sdf(q, self.r1, self.r2, self.axis)
        sil = self._edge(d_sil, g_sil, rho, blur)
        wall = np.clip(sil - top, 0.0, None)
        # the mirror: the visible wall's image in the glossy panel, the hull of the base and
        # the top face mirrored below it (centre at top - 2 p), outside the silhouette
        d_mir, g_mir, rho_m = _capsule_sdf(q - self.axis, self.r2, self.r1, self.axis)
        mirror = np.clip(self._edge(d_mir, g_mir, rho_m, blur) - sil, 0.0, None)
        # the halo: the panel beyond the silhouette sees less of the diffuse light
        out = np.maximum(d_sil / np.maximum(np.hypot(*(g_sil @ self.jinv).T), 1e-12), 0.0)
        halo = (1.0 - sil) * (1.0 - out / np.sqrt(out * out + self.height_px ** 2))
        # the wall's and the mirror's brightness change round the dot (the light's direction)
        c, s_ = q[:, 0] / n, q[:, 1] / n
        return np.column_stack([self.plane, top, wall, wall * c, wall * s_, mirror, mirror * c, mirror * s_, halo])

    def solve(self, theta):
        a = self.columns(*theta)
        coef, *_ = np.linalg.lstsq(a, self.values, rcond=None)
        return a, coef, self.values - a @ coef


def refine_dot(image: np.ndarray, box, view) -> DotFit:
    """The top-face centre of the dot in ``box`` of ``image``, given the view.

    Parameters
    ----------
    image : (h, w) float image of the crop (DoLP or S0); NaN pixels are left out.
    box : ``(x0, y0, x1, y1)`` crop px, the dot's box (its silhouette).
    view : :class:`~detector.refine.view.MarkerView` or :class:`~detector.refine.view.LocalView`
        of the crop (its ``local_frames`` and ``dims.dot_diameter_mm``, ``draft_extension_mm``).

    Returns
    -------
    :class:`DotFit`; not accepted (with a reason, NaN where no fit was made) where the view
    misses the panel, the box is empty or outside the image, the fit does not converge, the
    centre's sigma exceeds :data:`MAX_CENTRE_SIGMA_PX`, the dot's signal peaks below
    :data:`MIN_CONTRAST_SIGMA` residual sigmas, or the centre leaves the box.
    """
    from scipy.optimize import least_squares

    image = np.asarray(image, dtype=np.float64)
    if image.ndim != 2:
        raise ValueError(f"refine_dot: image must be 2-D, got shape {image.shape}")
    x0, y0, x1, y1 = (float(v) for v in box)
    if not (x1 > x0 and y1 > y0):
        return DotFit(reason="empty box")
    bc = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)])
    frames = view.local_frames(*bc)
    if frames is None:
        return DotFit(reason="the view misses the panel")
    p, jac_top, jac_base = (np.asarray(v, dtype=np.float64) for v in frames)
    if not np.all(np.isfinite(p)):
        return DotFit(reason="the view misses the panel")
    radius = 0.5 * view.dims.dot_diameter_mm
    base_radius = radius + view.dims.draft_extension_mm
    m = max(MARGIN_PX, 0.25 * max(x1 - x0, y1 - y0))
    h, w = image.shape
    c0, c1 = max(0, int(math.floor(x0 - m))), min(w, int(math.ceil(x1 + m)) + 1)
    r0, r1 = max(0, int(math.floor(y0 - m))), min(h, int(math.ceil(y1 + m)) + 1)
    if c1 - c0 < 4 or r1 - r0 < 4:
        return DotFit(reason="box outside the image")
    yy, xx = np.mgrid[r0:r1, c0:c1]
    vals = image[r0:r1, c0:c1]
    use = np.isfinite(vals)
    if use.sum() < 20:
        return DotFit(reason="too few valid pixels")
    model = _DotModel(xx[use].astype(np.float64), yy[use].astype(np.float64), vals[use], p, jac_top, jac_base,
                      radius, base_radius, view.dims.height_mm)
    # the box is the silhouette's: its centre is the top face's minus half of p (base = top - p)
    guess = bc + 0.5 * p
    r_px = radius * math.sqrt(abs(np.linalg.det(jac_top)))
    starts = [guess + r_px * np.array([i, j]) for i in START_GRID for j in START_GRID]
    costs = [float(np.sum(model.solve((s[0], s[1], START_BLUR_PX))[2] ** 2)) for s in starts]
    start = starts[int(np.argmin(costs))]

    def fun(theta):
        return model.solve(theta)[2]

    lo = [x0 - m, y0 - m, BLUR_BOUNDS_PX[0]]
    hi = [x1 + m, y1 + m, BLUR_BOUNDS_PX[1]]
    theta0 = np.clip([start[0], start[1], START_BLUR_PX], np.add(lo, 1e-6), np.subtract(hi, 1e-6))
    try:
        sol = least_squares(fun, theta0, bounds=(lo, hi), x_scale=[1.0, 1.0, 0.5], method="trf", max_nfev=200)
    except np.linalg.LinAlgError:  # a ValueError too: the few pixels cannot determine the intensities
        return DotFit(reason="singular fit")
    except ValueError as error:  # trf on the fit's numbers ("`x` is not within the trust region"), as the relief fit
        return DotFit(reason=f"the optimiser failed ({error})")
    a, coef, res = model.solve(sol.x)
    dof = max(1, res.size - a.shape[1] - 3)
    s2 = float(res @ res) / dof
    fit = DotFit(x=float(sol.x[0]), y=float(sol.x[1]), blur=float(sol.x[2]), height_vector=p,
                 base_centre=sol.x[:2] - p, residual_sigma=math.sqrt(s2),
                 intensities={"background": float(coef[0]), "top": float(coef[3]), "wall": float(coef[4]),
                              "mirror": float(coef[7]), "halo": float(coef[10])})
    half_top = radius * np.hypot(jac_top[:, 0], jac_top[:, 1])  # an ellipse's half-extents in x and y
    half_base = base_radius * np.hypot(jac_base[:, 0], jac_base[:, 1])
    box_lo = np.minimum(sol.x[:2] - half_top, fit.base_centre - half_base) - BOX_MARGIN_PX
    box_hi = np.maximum(sol.x[:2] + half_top, fit.base_centre + half_base) + BOX_MARGIN_PX
    fit.silhouette_box = (float(box_lo[0]), float(box_lo[1]), float(box_hi[0]), float(box_hi[1]))
    jac = sol.jac
    try:
        cov = s2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        fit.reason = "singular fit"
        return fit
    fit.cov = cov[:2, :2]
    sigma = math.sqrt(max(cov[0, 0], cov[1, 1], 0.0))
    peak = float(np.max(np.abs(a[:, 3:] @ coef[3:])))  # the dot's signal above the background plane
    if not sol.success:
        fit.reason = f"no convergence ({sol.message})"
    elif not (x0 - 0.5 <= fit.x <= x1 + 0.5 and y0 - 0.5 <= fit.y <= y1 + 0.5):
        fit.reason = "centre outside the box"
    elif not peak > MIN_CONTRAST_SIGMA * fit.residual_sigma or peak <= 1e-9 * (abs(float(coef[0])) + 1.0):
        # (the second: a flat crop, no signal and no residual)
        fit.reason = "no contrast"
    elif not sigma <= MAX_CENTRE_SIGMA_PX:
        fit.reason = f"centre sigma {sigma:.2f} px > {MAX_CENTRE_SIGMA_PX}"
    else:
        fit.accepted = True
    return fit


__all__ = ["DotFit", "MAX_CENTRE_SIGMA_PX", "MIN_CONTRAST_SIGMA", "refine_dot"]
