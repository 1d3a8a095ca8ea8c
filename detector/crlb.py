"""Cramer-Rao lower bound on the centre of a cross marker.

The bound comes from the Fisher information of the full parametric cross model of the
"model" refiner (:func:`detector.refine.cross.evaluate`: centre, two axis angles, bar
width, blur, contrast, background plane, four arm lengths), every nuisance parameter
included, with a numerical (central-difference) Jacobian of that same model:

    F = J^T diag(1 / var) J,      CRLB(x, y) = (F^-1)[:2, :2]

Pixels are area-sampled: by default through the model's own approximation (the pixel's
box folded into the blur, ``s^2 = blur^2 + 1/12``), or, with ``supersample = n``, as the
mean of ``n x n`` point samples of the blurred model per pixel.

Convention: pixels
    From :mod:`moldsim.conventions`: x right, y down, integer = pixel centre; angles as
    in :mod:`detector.refine.common` (degrees, counter-clockwise as seen by the viewer).
"""

from __future__ import annotations

import math

import numpy as np

from detector.refine import cross
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)


def _grid(shape, supersample: int):
    """Point-sample coordinates ``(xx, yy)``, each ``(H*W*n*n,)``, ordered pixel by pixel."""
    h, w = shape
    sub = (np.arange(supersample) + 0.5) / supersample - 0.5
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    sx, sy = np.meshgrid(sub, sub)
    return (xx.ravel()[:, None] + sx.ravel()[None, :]).ravel(), (yy.ravel()[:, None] + sy.ravel()[None, :]).ravel()


def cross_crlb(*, contrast: float, noise_sigma: float, blur_sigma: float, bar_width: float, arm_length,
               angles_deg=(0.0, 90.0), centre=None, shape=None, background: float = 0.0, poisson: bool = False,
               profile: str = "bar", supersample: int = 1, relative_step: float = 1e-5) -> np.ndarray:
    """Cramer-Rao bound (2x2 covariance, px^2) on the centre ``(x, y)`` of a cross.

    Parameters
    ----------
    contrast : signed bar-minus-background intensity (image units; counts if ``poisson``).
    noise_sigma : standard deviation of the additive Gaussian noise (read noise if ``poisson``).
    blur_sigma : Gaussian optics blur, px (the pixel's area is added by the sampling).
    bar_width : px (double_edge: distance between the wall lines).
    arm_length : centre-to-tip length, px: one number or four (+u1, -u1, +u2, -u2).
    angles_deg : the two axis directions, degrees (see Convention).
    centre : ``(x, y)`` in the pixel grid; default: the middle of ``shape``.
    shape : ``(H, W)`` of the crop; default: a square holding the arms plus
        ``4 blur + 3`` px on every side.
    background : background intensity (matters for ``poisson`` only).
    poisson : pixel variance = expected value (counts) + ``noise_sigma^2``.
    profile : "bar" or "double_edge".
    supersample : 1: the model's area approximation; n > 1: n x n point samples per pixel.
    relative_step : central-difference step, relative to ``max(1, |parameter|)``.

    Returns
    -------
    crlb : (2, 2) float64, the lower bound on the covariance of any unbiased ``(x, y)``.
    """
    lengths = np.broadcast_to(np.asarray(arm_length, dtype=np.float64), (4,))
    if shape is None:
        side = 2 * int(math.ceil(lengths.max() + 4 * blur_sigma + 3)) + 1
        shape = (side, side)
    if centre is None:
        centre = ((shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0)
    n = int(supersample)
    s = math.sqrt(blur_sigma**2 + cross.PIXEL_AREA_VARIANCE) if n == 1 else max(blur_sigma, 1e-3)
    vec = np.zeros(14)
    vec[[cross.CX, cross.CY]] = centre
    vec[[cross.PHI1, cross.PHI2]] = [-math.radians(a) for a in angles_deg]  # image frame (y down)
    vec[[cross.W, cross.S, cross.C, cross.A]] = bar_width, s, contrast, background
    vec[[cross.L1P, cross.L1M, cross.L2P, cross.L2M]] = lengths
    xx, yy = _grid(shape, n)

    def pixels(p):
        values, _ = cross.evaluate(p, xx, yy, profile)
        return values.reshape(-1, n * n).mean(axis=1)

    jac = np.empty((shape[0] * shape[1], 14))
    for i in range(14):
        step = relative_step * max(1.0, abs(vec[i]))
        up, down = vec.copy(), vec.copy()
        up[i] += step
        down[i] -= step
        jac[:, i] = (pixels(up) - pixels(down)) / (2 * step)
    variance = np.full(jac.shape[0], float(noise_sigma) ** 2)
    if poisson:
        variance = variance + np.clip(pixels(vec), 0.0, None)
    if np.any(variance <= 0):
        raise ValueError("pixel variance must be > 0 (noise_sigma > 0, or poisson with a positive image)")
    fisher = jac.T @ (jac / variance[:, None])
    return np.linalg.inv(fisher)[:2, :2]


def relief_amplitudes(phis, wall_levels, background: float = 0.0) -> np.ndarray:
    """The relief model's intensities (:data:`detector.refine.relief.LINEAR_NAMES`) of a
    :func:`detector.testing.synthetic_relief.draw_relief_cross` cross with axes ``phis`` (radians, y
    down): the background, the top face at its level, the walls at ``wall_levels``, each
    end wall at the level of its direction, no halo or mirror."""
    from detector.refine.relief import LINEAR_NAMES

    normals = [np.array([-math.sin(phi), math.cos(phi)]) for phi in phis]
    directions = [normals[0], -normals[0], normals[1], -normals[1]]
    caps = []
    for phi in phis:
        u = np.array([math.cos(phi), math.sin(phi)])
        caps += [wall_levels[int(np.argmax([sign * u @ d for d in directions]))] for sign in (1.0, -1.0)]
    coef = np.zeros(len(LINEAR_NAMES))
    coef[:12] = [background, 0.0, 0.0, 0.0, *wall_levels, *caps]
    return coef


def relief_crlb(*, noise_sigma: float, blur_sigma: float, bar_width: float, arm_length: float, draft: float,
                height_vector, wall_levels, angles_deg=(0.0, 90.0), centre=None, shape=None,
                background: float = 0.0, p_free: bool = True, relative_step: float = 1e-5) -> np.ndarray:
    """Cramer-Rao bound (4x4, px^2) on the top-face centre and the projected height vector
    ``(x, y, px, py)`` of a relief cross, under the relief model the refiner fits
    (:mod:`detector.refine.relief`), every nuisance parameter included.

    The crosses of :func:`detector.testing.synthetic_relief.draw_relief_cross`: top face ``bar_width``
    wide, ``arm_length`` from centre to tip, at the background's level; base wider by
    ``draft`` on each side and displaced by ``-height_vector``; the walls facing ``+n1,
    -n1, +n2, -n2`` at ``wall_levels`` above the background, each end wall at the level of
    its direction; no halo; additive Gaussian noise ``noise_sigma``.

    p_free : True: the model fitted without a view (p free; the bar widths and drafts tied
        to the arm lengths by the CAD ratios, each bar's two arms one length, the top face
        at the background's level); False: the model fitted with a view (p, widths and
        drafts known; four arm lengths free) -- the p rows and columns are then 0.

    The Fisher information is ``J^T J / sigma^2`` over the nonlinear parameters (centre,
    axes, blur, arm lengths, p) and the linear amplitudes (background plane, walls, caps)
    together, ``J`` by central differences; walls hidden at this view carry no
    information and are left out. Angles and pixels as :func:`cross_crlb`.
    """
    from detector.refine.relief import _Relief
    from detector.refine.view import BarGeometry, MarkerDims

    if shape is None:
        side = 2 * int(math.ceil(arm_length + draft + 4 * blur_sigma + 3 + np.abs(height_vector).max())) + 1
        shape = (side, side)
    if centre is None:
        centre = ((shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0)
    p = np.asarray(height_vector, dtype=np.float64)
    phis = [-math.radians(a) for a in angles_deg]  # image frame (y down)
    s = math.sqrt(blur_sigma**2 + cross.PIXEL_AREA_VARIANCE)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    xx, yy = xx.ravel(), yy.ravel()
    if p_free:  # the CAD ratios of this cross, in px (1 "mm" = 1 px): height 1, tan(draft angle) = draft
        dims = MarkerDims(size_mm=2 * arm_length, bar_width_mm=bar_width, height_mm=1.0,
                          draft_deg=math.degrees(math.atan(draft)))
        relief = _Relief(xx, yy, np.zeros(xx.size), dims, None, None, free_top=False)
        q = np.array([*centre, *phis, s, arm_length, arm_length, *p])
    else:
        geometry = [BarGeometry(width=bar_width, draft=draft,
                                offset=float(-p @ np.array([-math.sin(phi), math.cos(phi)]))) for phi in phis]
        relief = _Relief(xx, yy, np.zeros(xx.size), MarkerDims(), geometry, p, free_top=False)
        q = np.array([*centre, *phis, s, *([arm_length] * 4)])
    coef = relief_amplitudes(phis, wall_levels, background)

    def image(qq):
        m, _ = relief.design(qq)
        m[:, 3] = 0.0  # the top face at the background's level
        return m @ coef

    cols = []
    for i in range(q.size):
        step = relative_step * max(1.0, abs(q[i]))
        up, down = q.copy(), q.copy()
        up[i] += step
        down[i] -= step
        cols.append((image(up) - image(down)) / (2 * step))
    m, _ = relief.design(q)
    keep = [k for k in range(m.shape[1]) if k != 3 and np.linalg.norm(m[:, k]) > 1e-9]
    jac = np.column_stack(cols + [m[:, k] for k in keep])
    cov = np.linalg.inv(jac.T @ jac) * float(noise_sigma) ** 2
    out = np.zeros((4, 4))
    index = [0, 1, q.size - 2, q.size - 1] if p_free else [0, 1]
    out[np.ix_(range(len(index)), range(len(index)))] = cov[np.ix_(index, index)]
    return out
