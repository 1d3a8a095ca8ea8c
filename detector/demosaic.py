"""Demosaicing a DoFP mosaic into the four polarizer-angle images.

Two methods:

``superpixel`` (default)
    Each 2x2 superpixel gives one value per angle: angle ``a``'s image is the mosaic
    sub-grid ``mosaic[r::2, c::2]`` of its position ``(r, c)`` in the layout. No
    interpolation, so no smoothing, but each angle's image sits at its own offset of
    +-0.25 per-angle px from the superpixel centre (see "Convention: frames").
``bilinear``
    Every angle's sub-grid is bilinearly interpolated onto the superpixel centres, so
    all four angles describe the same points; this removes the offset-induced false
    polarization at intensity edges at the cost of a little blur. (OpenCV's Bayer
    demosaicing, used by some polarization toolkits, interpolates onto the mosaic grid
    and cannot be given an arbitrary polarizer layout, so we call scipy directly.)

Convention: frames
    Outputs are in the per-angle frame of :mod:`moldsim.conventions`: superpixel
    ``(i, j)`` is centred at mosaic ``(2i + 0.5, 2j + 0.5)``. With ``superpixel``,
    angle ``a``'s value ``[j, i]`` is the sample at per-angle ``(i + dx_a, j + dy_a)``
    with ``(dx_a, dy_a) = angle_offset_per_angle(layout, a)``; with ``bilinear`` it is
    the value at ``(i, j)`` itself.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from detector.names import DEMOSAIC_METHODS
from moldsim.conventions import POLARIZER_ANGLES, angle_offset_per_angle, angle_position_in_superpixel, check_layout

METHODS = DEMOSAIC_METHODS
#: the demosaic the refiners' images are made with (``moldsim refine``, ``detect``'s
#: refinement, ``score``, the 3-D experiment): with ``superpixel`` each angle sits +-0.25 px
#: off, and the false polarization that gives at every S0 edge (the bars' walls, the
#: weave) draws a line beside each wall in DoLP, on which the relief fit lands (development
#: renders, default scene seed 5, 10-frame DoLP: 9 of 21 accepted, median error 3.6 px,
#: against 6 of 21, 0.7 px, with ``bilinear``)
REFINE_DEMOSAIC = "bilinear"


def _check_mosaic(mosaic: np.ndarray) -> np.ndarray:
    m = np.asarray(mosaic)
    if m.ndim != 2:
        raise ValueError(f"mosaic must be 2-D (H, W), got shape {m.shape}")
    if m.shape[0] % 2 or m.shape[1] % 2 or m.size == 0:
        raise ValueError(f"mosaic must have even, non-zero height and width, got {m.shape}")
    return m


def split_superpixel(mosaic: np.ndarray, layout) -> dict[int, np.ndarray]:
    """Superpixel split: one (H/2, W/2) image per polarizer angle.

    Parameters
    ----------
    mosaic : (H, W) array, H and W even.
    layout : 2x2 mosaic layout (degrees, ``layout[row][col]``).

    Returns
    -------
    dict ``{0: I0, 45: I45, 90: I90, 135: I135}``, each (H/2, W/2) float64.
    """
    m = _check_mosaic(mosaic)
    check_layout(layout)
    out = {}
    for angle in POLARIZER_ANGLES:
        r, c = angle_position_in_superpixel(layout, angle)
        out[angle] = np.asarray(m[r::2, c::2], dtype=np.float64)
    return out


def bilinear(mosaic: np.ndarray, layout) -> dict[int, np.ndarray]:
    """Bilinear demosaicing onto the superpixel centres (one common per-angle grid).

    Angle ``a``'s sub-grid holds samples at per-angle ``(i + dx_a, j + dy_a)``; its value
    at the centre ``(i, j)`` is interpolated at sub-grid index ``(i - dx_a, j - dy_a)``
    (a quarter-pixel shift). Borders replicate the nearest sample.

    Parameters
    ----------
    mosaic : (H, W) array, H and W even.
    layout : 2x2 mosaic layout.

    Returns
    -------
    dict ``{angle: (H/2, W/2) float64}``, all on the superpixel-centre grid.
    """
    parts = split_superpixel(mosaic, layout)
    out = {}
    for angle, img in parts.items():
        dx, dy = angle_offset_per_angle(layout, angle)
        # ndimage.shift samples output[k] = input[k - shift]; we need input[k - d].
        out[angle] = ndimage.shift(img, shift=(dy, dx), order=1, mode="nearest", prefilter=False)
    return out


def demosaic(mosaic: np.ndarray, layout, method: str = "superpixel") -> dict[int, np.ndarray]:
    """Dispatch to :func:`split_superpixel` or :func:`bilinear` by ``method``."""
    if method == "superpixel":
        return split_superpixel(mosaic, layout)
    if method == "bilinear":
        return bilinear(mosaic, layout)
    raise ValueError(f"demosaic method must be one of {METHODS}, got {method!r}")


def any_in_superpixel(mask: np.ndarray) -> np.ndarray:
    """(H/2, W/2) bool: True where any of a 2x2 superpixel's four pixels of the (H, W) mask is
    (a saturated pixel spoils every angle of its superpixel)."""
    return mask[0::2, 0::2] | mask[0::2, 1::2] | mask[1::2, 0::2] | mask[1::2, 1::2]


def crop_mosaic(mosaic: np.ndarray, box, margin: float = 0.0):
    """The raw mosaic's superpixels of ``box`` (per-angle px, grown by ``margin`` on every
    side, clipped to the image): ``(sub (2h, 2w) view, (ox, oy))`` with ``(ox, oy)`` the
    per-angle position of its superpixel (0, 0). Cut at even mosaic rows and columns, so
    the crop keeps the mosaic's layout."""
    h, w = mosaic.shape[0] // 2, mosaic.shape[1] // 2
    x0 = int(np.clip(np.floor(box[0] - margin), 0, w - 1))
    y0 = int(np.clip(np.floor(box[1] - margin), 0, h - 1))
    x1 = int(np.clip(np.ceil(box[2] + margin) + 1, x0 + 1, w))
    y1 = int(np.clip(np.ceil(box[3] + margin) + 1, y0 + 1, h))
    return mosaic[2 * y0: 2 * y1, 2 * x0: 2 * x1], (x0, y0)


def saturated_as_nan(image: np.ndarray, saturated: np.ndarray | None) -> np.ndarray:
    """A per-angle ``image`` (H/2, W/2) with NaN where :func:`any_in_superpixel` of the
    mosaic's (H, W) ``saturated`` mask is set (the refiners treat NaN pixels as missing), or
    ``image`` itself when ``saturated`` is None."""
    if saturated is None:
        return image
    return np.where(any_in_superpixel(np.asarray(saturated, dtype=bool)), np.nan, image)


def mosaic_from_angles(per_angle: dict[int, np.ndarray], layout) -> np.ndarray:
    """Inverse of :func:`split_superpixel`: interleave four (h, w) images into (2h, 2w).

    Parameters
    ----------
    per_angle : dict ``{0, 45, 90, 135: (h, w) array}`` (same shapes).
    layout : 2x2 mosaic layout.

    Returns
    -------
    (2h, 2w) array of the inputs' common dtype.
    """
    check_layout(layout)
    shapes = {np.shape(per_angle[a]) for a in POLARIZER_ANGLES}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"per-angle images must be 2-D and share one shape, got {sorted(shapes)}")
    h, w = next(iter(shapes))
    dtype = np.result_type(*(np.asarray(per_angle[a]).dtype for a in POLARIZER_ANGLES))
    out = np.empty((2 * h, 2 * w), dtype=dtype)
    for angle in POLARIZER_ANGLES:
        r, c = angle_position_in_superpixel(layout, angle)
        out[r::2, c::2] = per_angle[angle]
    return out
