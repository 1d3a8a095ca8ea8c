"""The relief fit's start: a grid search across each bar for the top face's axis.

:func:`detector.refine.relief.fit_relief` starts from the 2-D fit, whose bar may lie on the
top face, on a wall or on the wall's mirror image: its cost has a local minimum for each.
Across each bar's arms a 1-D model (the plane, the walls shown, the halos; the top face
read as the background) is fitted at every top-axis offset of a 0.25-px grid (and, without
a view, every base offset), and the best offsets start the 2-D fit. The compiled kernel
(:func:`detector.refine._numba.relief.bar_grid_costs`) computes the same costs as the
numpy code here, which is its reference (``tests/detector/refine/test_relief_model.py``).

:func:`box_centre_start` starts the mosaic's fit (:mod:`detector.refine.mosaic`) from the
box alone where every per-angle fit ended far from the box's centre.

Convention: pixels
    As :mod:`detector.refine.relief`: crop-local pixel-centre coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from detector.refine import _dual as dual
from detector.refine.relief_model import _bar_coordinates, _wall_and_halo_strips, _wall_reaches
from detector.refine.view import view_arm_lengths
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

GRID_MAX_COND = 1e10  # the grid's costs by the normal equations up to this condition number, else lstsq


def least_squares_costs(columns, values):
    """Per stacked design matrix ``columns[i]`` (k, n, m), the least-squares cost
    ``min_c |values - columns[i] c|^2``: by the normal equations, all at once, with the
    residual formed explicitly (the cost is insensitive, to second order, to the error of
    the coefficients); by ``numpy.linalg.lstsq`` (SVD) where a gram matrix is too badly
    conditioned for that (cond > 1e10)."""
    gram = np.matmul(columns.transpose(0, 2, 1), columns)
    rhs = np.matmul(values, columns)  # (k, m)
    costs = np.empty(len(columns))
    good = np.linalg.cond(gram) <= GRID_MAX_COND
    if good.any():
        coef = np.linalg.solve(gram[good], rhs[good][..., None])
        residual = values - np.matmul(columns[good], coef)[..., 0]
        costs[good] = np.einsum("ij,ij->i", residual, residual)
    for i in np.flatnonzero(~good):
        coef, *_ = np.linalg.lstsq(columns[i], values, rcond=1e-10)
        costs[i] = float(np.sum((values - columns[i] @ coef) ** 2))
    return costs.tolist()


def grid_costs_compiled(kernel, dd, tt, vals, deltas, half, height, s, draft, b_grid) -> np.ndarray:
    """(B, K) the grid's costs by the compiled ``bar_grid_costs``: its edges' shifts (each
    CDF computed once per distinct shift) and which walls each base offset shows."""
    reaches = np.array([_wall_reaches(draft, b) for b in b_grid], dtype=np.float64).reshape(-1, 2)
    plus = deltas[None, :] + reaches[:, :1]  # the + wall's outer edge: u = delta + e+
    minus = deltas[None, :] - reaches[:, 1:]  # the - wall's: v = delta - e-
    lo, lo_index = np.unique(np.r_[deltas, plus.ravel()], return_inverse=True)
    hi, hi_index = np.unique(np.r_[deltas, minus.ravel()], return_inverse=True)
    k = deltas.size
    return kernel.bar_grid_costs(dd, tt, vals, half, height, s, lo, hi, lo_index[k:].reshape(plus.shape),
                                 hi_index[k:].reshape(minus.shape), lo_index[:k], hi_index[:k], reaches > 0,
                                 GRID_MAX_COND)


def bar_offsets_grid(xx, yy, data, start, s: float, dims, geometry, candidates: int = 1, kernel=None):
    """Per bar, the top axis's offset from the start's axis (and, without a view, the
    base offset ``b_j``) that best explain the bar's arms, by a grid search of 1-D models
    across the bar (blur ``s``; the top face reads as the background, see
    :func:`fit_relief`): a robust start for the 2-D fit, whose cost has a local minimum
    for each wall the top face could be put beside. ``kernel``: the compiled relief kernel
    (:func:`~detector.refine.relief_model.relief_kernel`; its ``bar_grid_costs``), or None: numpy."""
    offsets, base_offsets = [], []
    lengths = (start.arms[0] + start.arms[1], start.arms[2] + start.arms[3])
    dx, dy = xx - start.cx, yy - start.cy
    for j, phi in enumerate((start.phi1, start.phi2)):
        t, d = _bar_coordinates(dx, dy, phi)
        inner = 0.6 * lengths[1 - j] * dims.bar_width_mm / dims.size_mm + 2.5 * s + 3.0
        sel = (np.abs(d) <= 7.0) & (((t > inner) & (t < start.arms[2 * j] - 2.0))
                                    | ((t < -inner) & (t > -start.arms[2 * j + 1] + 2.0)))
        if sel.sum() < 20:
            offsets.append([0.0])
            base_offsets.append([0.0])
            continue
        dd, tt, vals = d[sel], t[sel], data[sel]
        if geometry is not None:
            w, draft, b_grid = geometry[j].width, geometry[j].draft, [geometry[j].offset]
        else:
            w = lengths[1 - j] * dims.bar_width_mm / dims.size_mm
            draft = w * dims.draft_extension_mm / dims.bar_width_mm
            b_grid = np.arange(-3.0, 3.01, 0.25)
        half = 0.5 * w
        height = dims.height_mm * w / dims.bar_width_mm
        found = []
        deltas = np.arange(-4.0, 4.01, 0.25)
        if kernel is not None:  # the compiled grid (this code below is its reference)
            costs = grid_costs_compiled(kernel, dd, tt, vals, deltas, half, height, s, draft, b_grid)
            found = [(float(cost), float(delta), float(b)) for b, row in zip(b_grid, costs)
                     for cost, delta in zip(row, deltas)]
            b_grid = []
        z = dd[None, :] - deltas[:, None]  # every offset at once (elementwise: one offset's values)
        # the numpy path: the top face's edges, the same for every b
        inner = (dual.ndtr((z - half) / s), dual.ndtr((z + half) / s)) if len(b_grid) else None
        for b in b_grid:
            reaches = _wall_reaches(draft, b)
            walls, halos = _wall_and_halo_strips(z, half, reaches, height, s, inner)
            shown = [wall for wall, reach in zip(walls, reaches) if reach > 0]
            columns = np.stack([np.ones_like(z), z, np.broadcast_to(tt, z.shape), *shown, *halos], axis=2)
            costs = least_squares_costs(columns, vals)
            found += [(cost, float(delta), float(b)) for cost, delta in zip(costs, deltas)]
        found.sort()
        distinct = []  # the best candidates, at least 0.75 px apart
        for cost, delta, b in found:
            if all(abs(delta - d0) >= 0.75 for _, d0, _ in distinct):
                distinct.append((cost, delta, b))
            if len(distinct) == candidates:
                break
        offsets.append([d0 for _, d0, _ in distinct])
        base_offsets.append([b0 for _, _, b0 in distinct])
    return offsets, base_offsets


@dataclass(frozen=True)
class GivenStart:
    """A relief fit's start given field by field (:func:`box_centre_start`, a per-angle start
    with the view's arms: :func:`with_view_arms`), in the fields the mosaic's fit reads from a
    per-angle :class:`~detector.refine.relief.ReliefFit`: the centre (2,) crop-local to
    ``origin`` (per-angle px), the axes (radians, y down), the blur ``s`` (px, the pixel's
    area included) and the arms ``(l1+, l1-, l2+, l2-)`` px."""

    centre: np.ndarray
    phis: tuple[float, float]
    s: float
    arms: tuple[float, float, float, float]
    origin: tuple[float, float]


#: the axes' scan of :func:`box_centre_start`: its step (degrees), the lines' offsets from
#: the box's centre (px: the walls lie a bar's half width and |p| beside the top face's axis)
#: and the blur (px) of the image before the lines are summed (their width)
BOX_START_STEP_DEG = 0.5
BOX_START_OFFSETS = np.arange(-4.0, 4.001, 0.5)
BOX_START_BLUR = 1.5
BOX_START_S = 1.0  # the start's blur, px (the pixel's area included)


def box_centre_start(image: np.ndarray, box, view) -> GivenStart | None:
    """A start at the box's centre, for a marker whose per-angle fits all ended far from it.

    The first bar's direction is the one whose line through the box's centre (at the best
    of :data:`BOX_START_OFFSETS` beside it), together with the line the view makes
    perpendicular to it on the panel, collects the most of the blurred ``image`` (DoLP,
    whose walls are bright); the arms are the marker's half size at the view's scale along
    each bar (the scale across the other bar).
    Measured on ``scenes/paper.yaml``'s seed 4049 (development data): the axes within 2.5
    degrees of the truth where every per-angle start had ended 10-25 px away.

    Parameters
    ----------
    image : (H, W) per-angle image (NaN: missing, read as 0).
    box : ``(x0, y0, x1, y1)`` per-angle px.
    view : a :class:`~detector.refine.view.MarkerView` (its ``perpendicular``,
        ``bar_geometry`` and ``dims``).

    Returns
    -------
    :class:`GivenStart`, or None where the view's ray misses the panel.
    """
    from scipy.ndimage import gaussian_filter, map_coordinates

    x0, y0, x1, y1 = (float(v) for v in box)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    half = 0.5 * min(x1 - x0, y1 - y0)
    pad = half + float(np.max(np.abs(BOX_START_OFFSETS))) + 3.0 * BOX_START_BLUR + 2.0
    c0, r0 = max(int(np.floor(cx - pad)), 0), max(int(np.floor(cy - pad)), 0)
    crop = np.asarray(image[r0:int(np.ceil(cy + pad)) + 1, c0:int(np.ceil(cx + pad)) + 1], dtype=np.float64)
    smooth = gaussian_filter(np.where(np.isfinite(crop), crop, 0.0), BOX_START_BLUR)
    thetas = np.deg2rad(np.arange(0.0, 180.0, BOX_START_STEP_DEG))
    t = np.arange(-half, half + 1e-9, 0.5)
    cos, sin = np.cos(thetas)[:, None, None], np.sin(thetas)[:, None, None]
    d, t = BOX_START_OFFSETS[None, :, None], t[None, None, :]
    xs, ys = cx - c0 + t * cos - d * sin, cy - r0 + t * sin + d * cos
    sums = map_coordinates(smooth, [ys.ravel(), xs.ravel()], order=1, mode="constant").reshape(xs.shape).sum(axis=2)
    line = sums.max(axis=1)  # per direction, its best line beside the centre
    best, phis = -np.inf, None
    for i, theta in enumerate(thetas):
        other = view.perpendicular(cx, cy, float(theta))
        if other is None:
            return None
        k = int(round(np.rad2deg(other % np.pi) / BOX_START_STEP_DEG)) % len(thetas)
        if line[i] + line[k] > best:
            best, phis = line[i] + line[k], (float(theta), float(other))
    arms = view_arms(view, cx, cy, phis)
    if arms is None:
        return None
    origin = (float(round(cx)), float(round(cy)))
    return GivenStart(centre=np.array([cx - origin[0], cy - origin[1]]), phis=phis, s=BOX_START_S, arms=arms,
                      origin=origin)


def view_arms(view, x: float, y: float, phis) -> tuple[float, float, float, float] | None:
    """The arms ``(l1+, l1-, l2+, l2-)`` (px) of a cross at ``(x, y)`` (per-angle px) with
    axes ``phis``: the marker's half size at the view's scale along each bar (the scale across
    the other bar: its top face's width over the bar width); None where the ray misses."""
    geometry = view.bar_geometry(x, y, phis)
    if geometry is None:
        return None
    l1, l2 = view_arm_lengths(geometry, view.dims)
    return (l1, l1, l2, l2)


def with_view_arms(start, origin, view) -> GivenStart | None:
    """A per-angle start (``start``: its ``centre`` crop-local to ``origin``, ``phis``) with
    the view's arms (:func:`view_arms`) and the blur :data:`BOX_START_S`: where a per-angle
    fit ran off the cross its arms are 2 px (the bound) or 1e2-1e9 px, and the mosaic's band,
    laid along them, then misses an arm or spans the whole crop. None where the ray misses."""
    centre = np.asarray(start.centre, dtype=np.float64)
    arms = view_arms(view, origin[0] + centre[0], origin[1] + centre[1], start.phis)
    if arms is None:
        return None
    return GivenStart(centre=centre, phis=tuple(start.phis), s=BOX_START_S, arms=arms,
                      origin=(float(origin[0]), float(origin[1])))
