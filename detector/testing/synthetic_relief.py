"""Analytic, area-sampled test images of molded (relief) markers: a cross and a dot seen
obliquely, their top faces, walls and (optionally) the walls' mirror images in the panel.

Split from :mod:`detector.testing.synthetic` (the 2-D crosses, edges, lines and textures),
whose pixel and angle conventions, and area sampling, these share. Independent of the
refiners' models: polygons rasterised on a finer grid, blurred there, area-averaged.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from detector.testing.synthetic import (_area_mean, _cross_rectangles, _sample_grid, add_noise, cross_outline_segments,
                                         direction)
from moldsim import conventions  # noqa: F401  (the pixel and angle conventions of detector.testing.synthetic)


def draw_relief_cross(shape, centre, angles_deg, bar_width, arm_length, draft, height_vector, blur_sigma,
                      background, wall_levels, top_level: float = 0.0, rng=None, *, noise_sigma: float = 0.0,
                      mirror_levels=None, supersample: int = 8) -> np.ndarray:
    """Area-sampled image of a molded (relief) cross seen obliquely, with optional noise.

    The top face is the cross of ``bar_width`` and centre-to-tip ``arm_length`` at
    ``centre``; the base outline is the same cross widened by ``draft`` on every side (tips
    included) and displaced by ``-height_vector`` (``p`` = top minus base, px); each wall is
    the quadrilateral between a top edge and its base edge, drawn where it faces the
    camera (its base edge lies outside its top edge), with the level of its outward
    direction; the top face is drawn over the walls. Independent of the refiner's model:
    polygons rasterised on a ``supersample``-times finer grid, blurred there, area-averaged.

    Parameters
    ----------
    shape : (H, W); centre : (x, y) top-face centre, px; angles_deg : the bar axes'
        directions (see Convention); bar_width, arm_length, draft : px.
    height_vector : (px, py), px.
    blur_sigma : Gaussian blur, px (on top of the pixel's area).
    background : the panel's level (the top face reads ``background + top_level``).
    wall_levels : levels (relative to the background) of the walls facing ``+n1, -n1,
        +n2, -n2``, with ``n_k`` bar k's normal (its direction turned by +90 degrees in
        (x, y-down) pixels: ``(-u_y, u_x)``); end walls take the level of their direction.
    top_level : the top face's level relative to the background.
    rng, noise_sigma : additive Gaussian noise.
    mirror_levels : None (no mirror), or the levels (as ``wall_levels``) of each visible
        side wall's image in a glossy panel: the quadrilateral between its base edge and
        the top edge mirrored in the panel (the top outline displaced by ``-2 p``), drawn
        where it lies outside the base edge (the end walls' images are left out, as in
        the refiner's model).

    Returns
    -------
    image : (H, W) float64.
    """
    from matplotlib.path import Path

    n = int(supersample)
    c = np.asarray(centre, dtype=np.float64)
    b = -np.asarray(height_vector, dtype=np.float64)
    bars, u1, u2, half = _cross_rectangles(c, angles_deg, bar_width, arm_length)
    normals = [np.array([-u1[1], u1[0]]), np.array([-u2[1], u2[0]])]
    directions = [normals[0], -normals[0], normals[1], -normals[1]]
    # The base outline is the top's widened by the draft (tips too) and displaced by b: the
    # outlines' segments come in the same order, so segment k of each bounds wall k.
    top = cross_outline_segments(c, angles_deg, bar_width, arm_length)
    base = cross_outline_segments(c + b, angles_deg, bar_width + 2 * draft, np.asarray(arm_length) + draft)
    mirrored = cross_outline_segments(c + 2 * b, angles_deg, bar_width, arm_length)
    px, py = _sample_grid(shape, n)
    points = np.stack([px.ravel(), py.ravel()], axis=1)
    signal = np.zeros(px.size)
    for (p0, p1), (q0, q1), (r0, r1) in zip(top, base, mirrored):
        edge = p1 - p0
        outward = np.array([edge[1], -edge[0]]) / np.linalg.norm(edge)
        if outward @ (p0 - c) < 0:  # every edge of a cross faces away from its centre
            outward = -outward
        if outward @ (q0 - p0) <= 1e-12:  # faces away from the camera: hidden behind the top face
            continue
        side = int(np.argmax([outward @ d for d in directions]))
        side_wall = abs(outward @ (p0 - c) - half) < 1e-6  # an end wall's distance is its arm's length
        if mirror_levels is not None and side_wall and outward @ (r0 - q0) > 1e-12:  # past the base
            signal[Path(np.array([q0, q1, r1, r0])).contains_points(points)] = mirror_levels[side]
        signal[Path(np.array([p0, p1, q1, q0])).contains_points(points)] = wall_levels[side]
    for u, t_lo, t_hi in bars:  # the top face over the walls: the union of the two bars
        nrm = np.array([-u[1], u[0]])
        corners = [c + t * u + side * half * nrm for t, side in ((t_lo, -1), (t_hi, -1), (t_hi, 1), (t_lo, 1))]
        signal[Path(np.array(corners)).contains_points(points)] = top_level
    signal = gaussian_filter(signal.reshape(px.shape), max(float(blur_sigma), 0.0) * n, mode="nearest")
    image = background + _area_mean(signal, n)
    return add_noise(image, rng, noise_sigma)


def random_relief_case(rng: np.random.Generator, px_per_mm: float, draft_mm: float, *, p_size: float | None = None,
                       blur_sigma: float = 0.15, noise_sigma: float = 0.03):
    """A random relief cross (:func:`draw_relief_cross`) of a 20 mm marker with 0.5 mm bars
    at ``px_per_mm``, as the relief tests draw them: ``(image, centre, p, box)``. The square
    crop is ~24.6 mm wide (81 px at 3.29 px/mm), the top-face centre within 0.5 px of its
    middle, the axes at a random angle, ``p`` uniform in [-1.5, 1.5]^2 px (or ``p_size``
    long at a random angle), the four walls' levels 0.3-1.0 of one random sign, Gaussian
    noise ``noise_sigma``; the box 0.9 of the half-width round the centre."""
    half = int(round(12.3 * px_per_mm))
    centre = np.array([half, half], dtype=np.float64) + rng.uniform(-0.5, 0.5, 2)
    theta = rng.uniform(0, 90)
    if p_size is None:
        p = rng.uniform(-1.5, 1.5, 2)
    else:
        angle = rng.uniform(0, 2 * np.pi)
        p = p_size * np.array([np.cos(angle), np.sin(angle)])
    walls = rng.uniform(0.3, 1.0, 4) * rng.choice([-1, 1])
    image = draw_relief_cross((2 * half + 1, 2 * half + 1), centre, (theta, theta + 90), 0.5 * px_per_mm,
                              10 * px_per_mm, draft_mm * px_per_mm, p, blur_sigma, 1.0, walls, rng=rng,
                              noise_sigma=noise_sigma)
    r = 0.9 * half
    return image, centre, p, (centre[0] - r, centre[1] - r, centre[0] + r, centre[1] + r)


def draw_relief_dot(shape, centre, jac, height_vector, radius_mm, base_radius_mm, blur_sigma, background,
                    wall_level, top_level, rng=None, *, noise_sigma: float = 0.0, supersample: int = 8,
                    steps: int = 41) -> np.ndarray:
    """Area-sampled image of a molded dot (a frustum) seen through a local affine view.

    The top face is the disc of ``radius_mm`` (mm) mapped by ``jac`` (2, 2: px per mm) round
    ``centre`` (px); the base the disc of ``base_radius_mm`` round ``centre - height_vector``
    (``p`` = top minus base, px); the silhouette the union of the frustum's cross-sections
    (``steps`` of them, radius and centre interpolated from base to top), the wall the
    silhouette outside the top face. Independent of the refiner's model
    (:mod:`detector.refine.dot`): point membership on a ``supersample``-times finer grid,
    blurred there, area-averaged.
    """
    xs, ys = _sample_grid(shape, supersample)
    jinv = np.linalg.inv(np.asarray(jac, dtype=np.float64))
    p = np.asarray(height_vector, dtype=np.float64)
    d = np.stack([xs - centre[0], ys - centre[1]], -1)

    def inside(offset, radius):
        q = (d - offset) @ jinv.T
        return np.hypot(q[..., 0], q[..., 1]) <= radius

    top = inside(np.zeros(2), radius_mm)
    sil = np.zeros_like(top)
    for t in np.linspace(0.0, 1.0, int(steps)):  # t = 0 the top face, 1 the base
        sil |= inside(-t * p, radius_mm + t * (base_radius_mm - radius_mm))
    samples = np.where(top, float(top_level), np.where(sil, float(wall_level), float(background)))
    if blur_sigma > 0:
        samples = gaussian_filter(samples, blur_sigma * supersample, mode="nearest")
    return add_noise(_area_mean(samples, supersample), rng, noise_sigma)
