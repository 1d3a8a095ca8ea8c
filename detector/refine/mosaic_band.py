"""The mosaic fit's pixels: a start's band of raw pixels, and the fits' costs on a common band.

Split from :mod:`detector.refine.mosaic` (which runs the fits and holds their settings), so
that each reads in one sitting: here what a start is (:class:`MosaicStart`, made by
:func:`prepare_start` from a per-angle relief fit), the starts moved by the view's p
(:func:`with_shifted`), the accepted fits' costs on the union of their bands
(:func:`costs_on_common_band`) and the bars' skew on the panel (:func:`skew_deg`).

Convention: pixels
    As :mod:`detector.refine.mosaic`: boxes and results in per-angle pixels (x right, y
    down, integer = pixel centre); mosaic pixel ``(r, c)`` lies at per-angle ``((c - 0.5) /
    2, (r - 0.5) / 2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from detector.refine.cross import PIXEL_AREA_VARIANCE
from detector.refine.mosaic_images import stokes_factors
from detector.refine.relief import ReliefStart, relief_residuals
from detector.refine.view import MarkerView
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

if TYPE_CHECKING:
    from detector.refine.model import ModelParams

__all__ = ["PIXEL_AREA_MOSAIC", "MosaicStart", "costs_on_common_band", "prepare_start", "skew_deg", "with_shifted"]

PIXEL_AREA_MOSAIC = PIXEL_AREA_VARIANCE / 4.0  # a mosaic pixel's, in per-angle px^2 (half as wide)


@dataclass
class MosaicStart:
    """One start of the mosaic's fit, prepared once for its probe and its fit: the box's
    raw pixels (flattened, crop-local per-angle ``xx, yy`` to ``origin``), which of them the
    fit uses, their Stokes factors, the start and the view's bar geometry there, and the
    box's centre and half extent (crop-local)."""

    origin: tuple
    centre: tuple
    values: np.ndarray
    pixels: np.ndarray
    xx: np.ndarray
    yy: np.ndarray
    use: np.ndarray
    factors: np.ndarray
    start: ReliefStart
    geometry: list
    cells: np.ndarray | None
    fixed: np.ndarray | None
    tolerant: bool
    box_centre: tuple
    half_extent: tuple


def prepare_start(mosaic, layout, saturated, box, view: MarkerView, start_fit, origin, shift, tolerant: bool = False,
                  texture=None, *, project_cells: bool) -> MosaicStart | str:
    """The :class:`MosaicStart` from one per-angle relief fit (crop-local to ``origin``), its
    centre moved by ``shift`` (2,), for the plain or the texture-tolerant fit (``texture``:
    its :func:`~detector.refine.mosaic_images.texture_background`, or None), or a reason
    string. ``project_cells``: with ``tolerant``, a free S0 constant per 2 x 2 cell
    (:data:`detector.refine.mosaic.PROJECT_CELLS`)."""
    ox, oy = origin
    x0, y0, x1, y1 = box
    # the mosaic pixels whose per-angle place lies in the box
    r0, r1 = max(math.ceil(2 * y0 + 0.5), 0), min(math.floor(2 * y1 + 0.5), mosaic.shape[0] - 1)
    c0, c1 = max(math.ceil(2 * x0 + 0.5), 0), min(math.floor(2 * x1 + 0.5), mosaic.shape[1] - 1)
    if r1 - r0 < 8 or c1 - c0 < 8:
        return "box too small"
    rows, cols = np.mgrid[r0:r1 + 1, c0:c1 + 1]
    # the pixels cell by cell (each 2 x 2 cell's four in a row: the fit's per-cell sums)
    cells = (rows // 2) * (mosaic.shape[1] // 2) + cols // 2
    order = np.argsort(cells.ravel(), kind="stable")
    rows, cols, cells = rows.ravel()[order], cols.ravel()[order], cells.ravel()[order]
    xx, yy = (cols - 0.5) / 2.0 - ox, (rows - 0.5) / 2.0 - oy
    values = mosaic[r0:r1 + 1, c0:c1 + 1]
    if saturated is not None:  # missing, for the noise's estimate too (a clipped crop's differences are 0)
        values = np.where(np.asarray(saturated, dtype=bool)[r0:r1 + 1, c0:c1 + 1], np.nan, values)
    pixels = values.ravel()[order]
    usable = np.isfinite(pixels)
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
    s = math.sqrt(max(start_fit.s ** 2 - PIXEL_AREA_VARIANCE, 0.0) + PIXEL_AREA_MOSAIC)
    use = band & usable
    fixed = None
    if tolerant and texture is not None:  # the texture's S0 at each raw pixel's place, times its S0 factor 1/2
        from scipy.ndimage import map_coordinates

        image, (tx, ty) = texture
        fixed = 0.5 * map_coordinates(image, [(rows - 0.5) / 2.0 - ty, (cols - 0.5) / 2.0 - tx], order=1,
                                      mode="nearest")
        use &= np.isfinite(fixed)
        fixed = np.where(np.isfinite(fixed), fixed, 0.0)[:, None]
    if not (tolerant and project_cells):
        cells = None
    else:
        alone = np.bincount(cells[use] - cells.min(), minlength=cells.max() - cells.min() + 1)[cells - cells.min()] < 2
        use &= ~alone
    return MosaicStart(origin=(ox, oy), centre=(cx, cy), values=values, pixels=pixels, xx=xx, yy=yy, use=use,
                       cells=cells, fixed=fixed, tolerant=tolerant, factors=stokes_factors(layout, rows, cols),
                       start=ReliefStart(cx, cy, *start_fit.phis, s, start_fit.arms), geometry=geometry,
                       box_centre=(0.5 * (x0 + x1) - ox, 0.5 * (y0 + y1) - oy),
                       half_extent=((c1 - c0) / 4.0 + 0.25, (r1 - r0) / 4.0 + 0.25))


def with_shifted(starts, view: MarkerView):
    """Each start ``(name, fit, origin)`` as it is and moved by the view's p (shift (2,)):
    a per-angle fit that put the top face on the base is off by -p, and the mosaic's fit
    from there stays there (measured: held-out relief render, straight, one of seven)."""
    for name, fit, origin in starts:
        yield name, fit, origin, np.zeros(2)
    for name, fit, origin in starts:
        p = view.height_vector(origin[0] + fit.centre[0], origin[1] + fit.centre[1])
        if p is not None and np.all(np.isfinite(p)):
            yield name, fit, origin, np.asarray(p, dtype=np.float64)


def costs_on_common_band(accepted, view: MarkerView, params: ModelParams) -> list[float]:
    """The cost each accepted fit ``(CrossFit, MosaicStart, ReliefFit)`` minimised, evaluated on the
    union of their bands at its own parameters (:func:`~detector.refine.relief.relief_residuals`):
    the sum of squares for plain fits; for texture-tolerant ones (Cauchy-reweighted) the
    Cauchy loss at one scale for all, the median of their residuals' robust sigmas there.

    Each fit's own residual is over its own band, laid round its start: a start on a weave's
    edge 12 px off gets a larger band, more of it plain panel that any model explains, so a
    lower mean residual (found on the detector's held-out set ``fast_heldout_half_1492``,
    development data for this, sample 17: the fit 12.7 px off kept over one 0.4 px off, 2018
    against 2485 on 10353 and 7508 pixels). All starts share the box, so their pixels are one
    list and the bands' union one mask."""
    from detector.refine.relief import _mad_sigma  # the fits' own scale (robust_rounds)
    from detector.refine.texture import CAUCHY

    use = np.logical_or.reduce([prepared.use for _, prepared, _ in accepted])
    residuals = [relief_residuals(prepared.pixels, use, prepared.xx, prepared.yy, relief, view.dims,
                                  prepared.geometry, params.relief_free_top, params.backend, prepared.factors,
                                  prepared.cells, prepared.fixed) for _, prepared, relief in accepted]
    if not accepted[0][1].tolerant:
        return [math.inf if r is None else float(r @ r) for r in residuals]
    scale = float(np.median([_mad_sigma(r) for r in residuals if r is not None] or [math.nan]))
    return [math.inf if r is None or not scale > 0 else float(np.sum(np.log1p((r / (CAUCHY * scale)) ** 2)))
            for r in residuals]


def skew_deg(fit, view: MarkerView, origin) -> float:
    """How far (degrees) the fit's second bar is from perpendicular, on the panel, to its
    first one, as the view sees them (:meth:`MarkerView.perpendicular`): a molded cross's
    bars are perpendicular (the CAD), so a fit whose second bar follows a weave's edge is
    not the cross. inf when the view's ray misses the panel."""
    x, y = origin[0] + fit.centre[0], origin[1] + fit.centre[1]
    other = view.perpendicular(x, y, fit.phis[0])
    if other is None:
        return math.inf
    difference = (fit.phis[1] - other) % math.pi
    return math.degrees(min(difference, math.pi - difference))
