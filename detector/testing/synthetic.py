"""Analytic, area-sampled test images: crosses, edges, corners, lines and textures.

Used by the refiner tests and benchmark as ground truth that does not share code with
the refiners' models: a cross is drawn as the *exact* Gaussian blur of the union of two
finite rectangles (the central overlap is subtracted with a 1-D Gauss-Legendre
quadrature, exact for skewed axes too), and every pixel is the mean of a
``supersample x supersample`` grid of point samples of that blurred continuous image,
i.e. an area-sampled pixel.

Convention: pixels
    From :mod:`moldsim.conventions`: ``(x, y)``, x right, y down, an integer coordinate
    is the centre of a pixel (pixel ``(0, 0)`` covers ``[-0.5, 0.5)^2``).

Convention: angles
    A direction angle ``theta`` (degrees) is counter-clockwise as seen by the viewer,
    from +x towards image up, as the Stokes angles of :mod:`moldsim.conventions`; it
    points along ``(cos theta, -sin theta)`` in ``(x, y-down)`` pixel coordinates.

Arms of a cross are ordered ``(+axis1, -axis1, +axis2, -axis2)``; ``+axis k`` points
along direction ``angles_deg[k]``. An arm length is measured from the centre; a length
shorter than the central overlap (e.g. 0) draws a missing arm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter
from scipy.special import ndtr

from moldsim import conventions  # noqa: F401  (the pixel and angle conventions cited above)

_REACH = 7.0  # in sigmas: Phi(-7) = 1.3e-12
_MIN_SIGMA = 1e-9  # stands for "no blur": ndtr(d / 1e-9) is the exact step.


def direction(theta_deg: float) -> np.ndarray:
    """Unit vector ``(dx, dy)`` in pixel coordinates (y down) of direction ``theta_deg``."""
    t = np.deg2rad(theta_deg)
    return np.array([np.cos(t), -np.sin(t)])


def _sample_grid(shape, supersample: int):
    """Point-sample coordinates, shape ``(H*n, W*n)`` each, of an ``n x n`` grid per pixel."""
    h, w = shape
    n = int(supersample)
    sub = (np.arange(n) + 0.5) / n - 0.5
    xs = (np.arange(w)[:, None] + sub[None, :]).ravel()
    ys = (np.arange(h)[:, None] + sub[None, :]).ravel()
    return np.meshgrid(xs, ys)


def _area_mean(samples: np.ndarray, supersample: int) -> np.ndarray:
    n = int(supersample)
    h, w = samples.shape[0] // n, samples.shape[1] // n
    return samples.reshape(h, n, w, n).mean(axis=(1, 3))


def _box(z_lo, z_hi):
    """Blurred indicator of an interval: ``Phi(z_hi) - Phi(z_lo)``."""
    return ndtr(z_hi) - ndtr(z_lo)


def _blurred_rectangle(px, py, centre, u, half_width, t_lo, t_hi, sigma):
    """Exact Gaussian blur of the rectangle ``{|n.q| <= half_width, t_lo <= u.q <= t_hi}``
    (q relative to ``centre``, n = u rotated by 90 degrees), sampled at ``(px, py)``."""
    dx, dy = px - centre[0], py - centre[1]
    t = u[0] * dx + u[1] * dy
    d = -u[1] * dx + u[0] * dy
    # Speed: beyond _REACH sigma from an edge the blurred indicator is 0 or 1 to < 1e-15,
    # so the normal CDFs are evaluated only on the samples near the edges.
    reach = _REACH * sigma
    near = (np.abs(d) < half_width + reach) & (t > t_lo - reach) & (t < t_hi + reach)
    t, d = t[near], d[near]
    along = np.ones_like(t)
    tips = (t < t_lo + reach) | (t > t_hi - reach)
    along[tips] = _box((t[tips] - t_hi) / sigma, (t[tips] - t_lo) / sigma)
    out = np.zeros_like(px)
    out[near] = _box((d - half_width) / sigma, (d + half_width) / sigma) * along
    return out


def _blurred_overlap(px, py, centre, u1, u2, half_width, sigma):
    """Exact Gaussian blur of the parallelogram ``{|n1.q| <= h, |n2.q| <= h}``.

    In the orthonormal frame (n1, u1) the blur is isotropic, so integrating over
    ``n1.q`` in ``[-h, h]`` leaves, for each value, an interval along u1 whose blurred
    indicator is a difference of normal CDFs: a 1-D integral, done by quadrature.
    """
    n1 = np.array([-u1[1], u1[0]])
    n2 = np.array([-u2[1], u2[0]])
    dx, dy = px - centre[0], py - centre[1]
    p_n = n1[0] * dx + n1[1] * dy
    p_u = u1[0] * dx + u1[1] * dy
    a, b = float(n2 @ n1), float(n2 @ u1)  # n2.q = a * (n1.q) + b * (u1.q)
    out = np.zeros_like(px)
    if sigma < half_width / 8:  # (nearly) sharp: the quadrature cannot resolve the kernel
        return ((np.abs(p_n) <= half_width) & (np.abs(a * p_n + b * p_u) <= half_width)).astype(np.float64)
    # The integrand is smooth on the scale of sigma: Gauss-Legendre nodes sized to the
    # ratio half_width / sigma keep the quadrature error below 1e-9 (mass checked in tests).
    nodes, weights = np.polynomial.legendre.leggauss(int(np.clip(np.ceil(6 * half_width / sigma), 8, 32)))
    for node, weight in zip(nodes, weights):
        q_n = node * half_width
        lo, hi = sorted(((-half_width - a * q_n) / b, (half_width - a * q_n) / b))
        gauss = np.exp(-0.5 * ((q_n - p_n) / sigma) ** 2) / (np.sqrt(2 * np.pi) * sigma)
        out += weight * half_width * gauss * _box((lo - p_u) / sigma, (hi - p_u) / sigma)
    return out


def _overlap_extent(u_along, u1, u2, half_width) -> float:
    """Largest ``u_along . q`` over the corners of the central overlap parallelogram."""
    n1 = np.array([-u1[1], u1[0]])
    n2 = np.array([-u2[1], u2[0]])
    m = np.array([n1, n2])
    corners = [np.linalg.solve(m, [s1 * half_width, s2 * half_width]) for s1 in (-1, 1) for s2 in (-1, 1)]
    return max(float(u_along @ c) for c in corners)


def _arm_lengths(arm_length) -> np.ndarray:
    lengths = np.broadcast_to(np.asarray(arm_length, dtype=np.float64), (4,)).copy()
    if not np.all(np.isfinite(lengths)) or np.any(lengths < 0):
        raise ValueError(f"arm lengths must be finite and >= 0, got {arm_length!r}")
    return lengths


def _plane(shape, background) -> np.ndarray:
    """``a + gx * x + gy * y`` over the pixel grid, from a float or ``(a, gx, gy)``."""
    a, gx, gy = (float(background), 0.0, 0.0) if np.ndim(background) == 0 else map(float, background)
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]]
    return a + gx * xx + gy * yy


def add_noise(image: np.ndarray, rng: np.random.Generator | None, sigma: float = 0.0, poisson: bool = False):
    """Add Poisson (``image`` in expected counts, must be >= 0) then Gaussian noise.

    Parameters
    ----------
    image : (H, W) float array of noise-free values.
    rng : the generator to draw from; required as soon as any noise is asked for.
    sigma : standard deviation of the additive Gaussian noise (image units).
    poisson : draw each pixel from a Poisson law of mean ``image`` first.

    Returns
    -------
    (H, W) float64 array.
    """
    if sigma == 0.0 and not poisson:
        return np.asarray(image, dtype=np.float64).copy()
    if rng is None:
        raise ValueError("noise needs an explicit numpy.random.Generator (rng)")
    out = np.asarray(image, dtype=np.float64)
    if poisson:
        if np.any(out < 0):
            raise ValueError("Poisson noise needs a non-negative expected image (counts)")
        out = rng.poisson(out).astype(np.float64)
    if sigma:
        out = out + rng.normal(0.0, sigma, size=out.shape)
    return out


def _cross_rectangles(centre, angles_deg, bar_width, arm_length):
    """The two bars as ``(u, t_lo, t_hi)``, arm lengths clamped to the central overlap."""
    u1, u2 = direction(angles_deg[0]), direction(angles_deg[1])
    if abs(u1[0] * u2[1] - u1[1] * u2[0]) < 1e-6:
        raise ValueError(f"cross axes must not be parallel, got {angles_deg!r}")
    h = 0.5 * bar_width
    lengths = _arm_lengths(arm_length)
    e1 = _overlap_extent(u1, u1, u2, h)
    e2 = _overlap_extent(u2, u1, u2, h)
    bars = []
    for u, e, (lp, lm) in ((u1, e1, lengths[0:2]), (u2, e2, lengths[2:4])):
        bars.append((u, -max(lm, e), max(lp, e)))
    return bars, u1, u2, h


def _segment_outside(p, q, rect_centre, u, h, t_lo, t_hi):
    """Parts of segment p->q outside a rectangle (Cyrus-Beck clip): list of (a, b) points."""
    n = np.array([-u[1], u[0]])
    lo, hi = 0.0, 1.0
    dvec = q - p
    for axis, vmin, vmax in ((n, -h, h), (u, t_lo, t_hi)):
        start = axis @ (p - rect_centre)
        rate = axis @ dvec
        if abs(rate) < 1e-12:
            if not vmin <= start <= vmax:
                return [(p, q)]
            continue
        a, b = sorted(((vmin - start) / rate, (vmax - start) / rate))
        lo, hi = max(lo, a), min(hi, b)
    if lo >= hi:
        return [(p, q)]
    parts = []
    if lo > 1e-12:
        parts.append((p, p + lo * dvec))
    if hi < 1 - 1e-12:
        parts.append((p + hi * dvec, q))
    return parts


def cross_outline_segments(centre, angles_deg, bar_width, arm_length):
    """Wall segments of the cross outline (boundary of the union of its two bars).

    Returns
    -------
    list of ``(p, q)`` pairs of (2,) arrays, pixel coordinates.
    """
    c = np.asarray(centre, dtype=np.float64)
    bars, _, _, h = _cross_rectangles(c, angles_deg, bar_width, arm_length)
    segments = []
    for k, (u, t_lo, t_hi) in enumerate(bars):
        n = np.array([-u[1], u[0]])
        corners = [c + t * u + s * h * n for t, s in ((t_lo, -1), (t_hi, -1), (t_hi, 1), (t_lo, 1))]
        other_u, other_lo, other_hi = bars[1 - k]
        for i in range(4):
            segments += _segment_outside(corners[i], corners[(i + 1) % 4], c, other_u, h, other_lo, other_hi)
    return segments


def draw_cross(shape, centre, angles_deg, bar_width, arm_length, blur_sigma, contrast, background, rng=None, *,
               noise_sigma: float = 0.0, poisson: bool = False, profile: str = "bar", line_width: float = 0.6,
               supersample: int = 8) -> np.ndarray:
    """Area-sampled image of a blurred cross marker, with optional noise.

    Parameters
    ----------
    shape : (H, W) of the image.
    centre : (x, y) of the axes' intersection, pixels (see Convention).
    angles_deg : (theta1, theta2), directions of the two bar axes, degrees (see Convention).
    bar_width : bar width across its axis, pixels.
    arm_length : centre-to-tip length, pixels: one float or four (see module docstring).
    blur_sigma : standard deviation of the Gaussian blur, pixels (0: sharp edges).
    contrast : bar minus background intensity (signed: < 0 draws dark bars).
    background : a float, or ``(a, gx, gy)`` for the plane ``a + gx x + gy y``.
    rng : numpy Generator for the noise; needed only when noise is asked for.
    noise_sigma : additive Gaussian noise standard deviation.
    poisson : Poisson noise on the expected image (counts) before the Gaussian noise.
    profile : ``"bar"`` (filled bars) or ``"double_edge"``: only the walls of the outline,
        as lines of width ``line_width`` (the DoLP signature of a molded cross).
    line_width : width of the wall lines of ``"double_edge"``, pixels.
    supersample : point samples per pixel side (>= 8 keeps area-sampling errors < 1e-3).

    Returns
    -------
    image : (H, W) float64.
    """
    sigma = max(float(blur_sigma), _MIN_SIGMA)
    c = np.asarray(centre, dtype=np.float64)
    px, py = _sample_grid(shape, supersample)
    if profile == "bar":
        bars, u1, u2, h = _cross_rectangles(c, angles_deg, bar_width, arm_length)
        signal = sum(_blurred_rectangle(px, py, c, u, h, lo, hi, sigma) for u, lo, hi in bars)
        n1, n2 = np.array([-u1[1], u1[0]]), np.array([-u2[1], u2[0]])
        reach = h + _REACH * sigma  # the blurred overlap vanishes outside both bars' bands
        near = ((np.abs(n1[0] * (px - c[0]) + n1[1] * (py - c[1])) < reach)
                & (np.abs(n2[0] * (px - c[0]) + n2[1] * (py - c[1])) < reach))
        signal[near] -= _blurred_overlap(px[near], py[near], c, u1, u2, h, sigma)
    elif profile == "double_edge":
        signal = np.zeros_like(px)
        for p, q in cross_outline_segments(c, angles_deg, bar_width, arm_length):
            length = float(np.hypot(*(q - p)))
            if length > 1e-9:
                u = (q - p) / length
                signal += _blurred_rectangle(px, py, p, u, 0.5 * line_width, 0.0, length, sigma)
    else:
        raise ValueError(f"profile must be 'bar' or 'double_edge', got {profile!r}")
    image = _plane(shape, background) + contrast * _area_mean(signal, supersample)
    return add_noise(image, rng, noise_sigma, poisson)


def draw_edge(shape, point, angle_deg, blur_sigma, contrast, background, rng=None, *, noise_sigma=0.0,
              supersample: int = 4) -> np.ndarray:
    """A straight step edge through ``point`` along direction ``angle_deg``; the side to
    the left of the direction (as seen by the viewer) is brighter by ``contrast``.
    Parameters as :func:`draw_cross`; returns (H, W) float64."""
    px, py = _sample_grid(shape, supersample)
    u = direction(angle_deg)
    d = -u[1] * (px - point[0]) + u[0] * (py - point[1])  # > 0 on the right of u (y down)
    signal = ndtr(-d / max(blur_sigma, _MIN_SIGMA))
    return add_noise(_plane(shape, background) + contrast * _area_mean(signal, supersample), rng, noise_sigma)


def draw_corner(shape, apex, angles_deg, blur_sigma, contrast, background, rng=None, *, noise_sigma=0.0,
                supersample: int = 4) -> np.ndarray:
    """A wedge between two rays from ``apex`` along ``angles_deg`` (the convex side),
    brighter by ``contrast``: an L-shaped corner. Returns (H, W) float64."""
    px, py = _sample_grid(shape, supersample)
    sigma = max(blur_sigma, _MIN_SIGMA)
    u1, u2 = direction(angles_deg[0]), direction(angles_deg[1])
    inside = []
    for u, other in ((u1, u2), (u2, u1)):
        n = np.array([-u[1], u[0]])
        n = n if n @ other > 0 else -n  # normal of ray u pointing into the wedge
        inside.append(ndtr((n[0] * (px - apex[0]) + n[1] * (py - apex[1])) / sigma))
    signal = inside[0] * inside[1]  # blurred intersection of half-planes, approximated
    return add_noise(_plane(shape, background) + contrast * _area_mean(signal, supersample), rng, noise_sigma)


def draw_line(shape, point, angle_deg, width, blur_sigma, contrast, background, rng=None, *, noise_sigma=0.0,
              supersample: int = 4) -> np.ndarray:
    """One straight bar of ``width`` through ``point``, crossing the whole image (a cross
    with one axis only). Returns (H, W) float64."""
    px, py = _sample_grid(shape, supersample)
    u = direction(angle_deg)
    d = -u[1] * (px - point[0]) + u[0] * (py - point[1])
    sigma = max(blur_sigma, _MIN_SIGMA)
    signal = _box((d - 0.5 * width) / sigma, (d + 0.5 * width) / sigma)
    return add_noise(_plane(shape, background) + contrast * _area_mean(signal, supersample), rng, noise_sigma)


def draw_texture(shape, rng: np.random.Generator, kind: str, scale_px: float, amplitude: float, background: float,
                 *, noise_sigma: float = 0.0) -> np.ndarray:
    """A random texture (no marker in it).

    Parameters
    ----------
    shape : (H, W).
    rng : numpy Generator (the texture itself is random).
    kind : ``"smooth"``: white noise low-passed by a Gaussian of ``scale_px``, rescaled to
        standard deviation ``amplitude``; ``"weave"``: a CFRP-like twill, the product of two
        crossed sinusoidal gratings of period ``scale_px`` at a random orientation, plus
        10 % of smooth noise, peak-to-peak about ``2 amplitude``.
    scale_px : correlation length or period, pixels.
    amplitude, background : intensity scale and mean.
    noise_sigma : additive Gaussian noise standard deviation.

    Returns
    -------
    (H, W) float64.
    """
    if kind == "smooth":
        field = gaussian_filter(rng.normal(size=shape), scale_px)
        field = amplitude * field / max(field.std(), 1e-12)
    elif kind == "weave":
        yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
        t = rng.uniform(0, np.pi)
        phase = rng.uniform(0, 2 * np.pi, size=2)
        k = 2 * np.pi / scale_px
        a = np.cos(k * (np.cos(t) * xx + np.sin(t) * yy) + phase[0])
        b = np.cos(k * (-np.sin(t) * xx + np.cos(t) * yy) + phase[1])
        noise = gaussian_filter(rng.normal(size=shape), 2.0)
        field = amplitude * (a * b + 0.1 * noise / max(noise.std(), 1e-12))
    else:
        raise ValueError(f"texture kind must be 'smooth' or 'weave', got {kind!r}")
    return add_noise(background + field, rng, noise_sigma)


@dataclass(frozen=True)
class CrossCase:
    """One synthetic marker crop with its ground truth (pixel coordinates of ``image``)."""

    image: np.ndarray
    box: tuple[float, float, float, float]
    centre: tuple[float, float]
    angles_deg: tuple[float, float]
    bar_width: float
    arm_length: float
    blur_sigma: float
    contrast: float
    noise_sigma: float
    background: float
    profile: str
    poisson: bool


def random_cross_geometry(rng: np.random.Generator, size: int = 64, *, blur_range=(0.5, 2.0),
                          width_range=(1.5, 3.5), arm_range=(20.0, 26.0), skew_deg: float = 8.0,
                          box_jitter: float = 3.0) -> dict:
    """Random geometry of a cross in a ``size x size`` crop: a sub-pixel centre within
    1 px of the middle, a uniform rotation, an axis skew of up to ``skew_deg``, blur,
    width and arm length uniform in their ranges, and a detector-like box (arm extent
    plus 3 px, its centre jittered by up to ``box_jitter`` px).

    Returns
    -------
    dict with ``centre, angles_deg, bar_width, arm_length, blur_sigma`` (the keyword
    arguments of :func:`draw_cross`) and ``box``.
    """
    centre = (size / 2 - 0.5 + rng.uniform(-1, 1), size / 2 - 0.5 + rng.uniform(-1, 1))
    theta1 = rng.uniform(0, 180)
    geometry = {
        "centre": centre,
        "angles_deg": (theta1, theta1 + 90 + rng.uniform(-skew_deg, skew_deg)),
        "blur_sigma": rng.uniform(*blur_range),
        "bar_width": rng.uniform(*width_range),
        "arm_length": rng.uniform(*arm_range),
    }
    half = geometry["arm_length"] + 3.0
    bx, by = centre[0] + rng.uniform(-box_jitter, box_jitter), centre[1] + rng.uniform(-box_jitter, box_jitter)
    geometry["box"] = (bx - half, by - half, bx + half, by + half)
    return geometry


def random_cross_case(rng: np.random.Generator, *, cnr: float, size: int = 64, poisson: bool = False,
                      profile: str = "bar", contrast_sign: float = 1.0, background: float = 100.0,
                      **geometry_ranges) -> CrossCase:
    """A random cross crop (geometry from :func:`random_cross_geometry`, which takes
    ``geometry_ranges``) with contrast ``cnr x noise``: noise sigma 1, or
    ``sqrt(background)`` under Poisson noise (the image is then in counts)."""
    geometry = random_cross_geometry(rng, size, **geometry_ranges)
    box = geometry.pop("box")
    noise = float(np.sqrt(background)) if poisson else 1.0
    contrast = float(contrast_sign) * cnr * noise
    image = draw_cross((size, size), contrast=contrast, background=background, rng=rng,
                       noise_sigma=0.0 if poisson else noise, poisson=poisson, profile=profile, **geometry)
    return CrossCase(image, box, geometry["centre"], geometry["angles_deg"], geometry["bar_width"],
                     geometry["arm_length"], geometry["blur_sigma"], contrast, noise, background, profile, poisson)


def random_negative_crop(rng: np.random.Generator, kind: str, size: int) -> np.ndarray:
    """A ``size x size`` crop holding no cross: ``"noise"``, ``"edge"``, ``"corner"``,
    ``"line"`` (one bar only), ``"smooth"`` or ``"weave"`` texture, each with random
    geometry, contrast up to 40x the noise and noise sigma 1 around 100."""
    shape = (size, size)
    centre = np.array([size / 2, size / 2]) + rng.uniform(-size / 6, size / 6, size=2)
    contrast = rng.choice([-1, 1]) * rng.uniform(5, 40)
    blur = rng.uniform(0.5, 2.5)
    if kind == "noise":
        return add_noise(np.full(shape, 100.0), rng, rng.uniform(0.5, 5))
    if kind == "edge":
        return draw_edge(shape, centre, rng.uniform(0, 180), blur, contrast, 100.0, rng, noise_sigma=1.0)
    if kind == "corner":
        a = rng.uniform(0, 360)
        return draw_corner(shape, centre, (a, a + rng.uniform(60, 120)), blur, contrast, 100.0, rng, noise_sigma=1.0)
    if kind == "line":
        return draw_line(shape, centre, rng.uniform(0, 180), rng.uniform(1.5, 4), blur, contrast, 100.0, rng,
                         noise_sigma=1.0)
    if kind in ("smooth", "weave"):
        scale = rng.uniform(2, 8) if kind == "smooth" else rng.uniform(6, 20)
        return draw_texture(shape, rng, kind, scale, abs(contrast) / 2, 100.0, noise_sigma=1.0)
    raise ValueError(f"unknown negative kind {kind!r}")


NEGATIVE_KINDS = ("noise", "edge", "corner", "line", "smooth", "weave")


def random_crops(image: np.ndarray, rng: np.random.Generator, count: int, size_range=(40, 80)) -> list[np.ndarray]:
    """``count`` random square crops of ``image`` (sides drawn from ``size_range``).

    Returns
    -------
    list of 2-D float64 arrays (copies).
    """
    h, w = image.shape
    crops = []
    for _ in range(count):
        side = int(rng.integers(size_range[0], size_range[1] + 1))
        y0, x0 = int(rng.integers(0, h - side + 1)), int(rng.integers(0, w - side + 1))
        crops.append(np.asarray(image[y0 : y0 + side, x0 : x0 + side], dtype=np.float64).copy())
    return crops
