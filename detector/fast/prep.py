"""The fast detector's polarimetry: a raw DoFP mosaic in memory -> its small input image.

The network sees a 2-channel image on a coarse grid (:data:`GRID_PITCH_MM` on the sensor,
8 sensor pixels of the IMX253MZR = 4 per-angle pixels): channel 0 is S0 divided by a robust
per-image scale, channel 1 the DoLP. Both come from the four polarizer intensities averaged
over ``factor x factor`` superpixels, which is where the speed is:

* the mosaic is never converted to floating point at full resolution: its two row
  parities are viewed (no copy) as 2-channel images whose channels are the two column
  parities, and ``cv2.resize(INTER_AREA)`` averages each at the integer ``factor`` in one
  pass (OpenCV does the exact box mean at an integer factor, on the mosaic's own integer
  type; the mean is rounded to the nearest DN, a quantisation of 0.29 DN rms, far below the
  shot noise of any lit pixel);
* Stokes and DoLP are then float32 on the ``factor**2``-times smaller grid.

For refinement the full-resolution DoLP (or S0) is computed only inside each detected box
(:func:`crop_image`): the whole-frame Stokes images at full resolution are never formed.

The DoLP of block means is not the block mean of the DoLP: the network is trained on inputs
made by this same function, so training and inference see the same quantity.

Convention: frames
    Per-angle frame of :mod:`moldsim.conventions` (integer = pixel centre). Grid pixel
    ``(u, v)`` averages per-angle pixels ``[f u, f u + f) x [f v, f v + f)``, so its centre is
    per-angle ``(f u + (f - 1) / 2, f v + (f - 1) / 2)``: ``x = f (u + 0.5) - 0.5``
    (:func:`grid_to_per_angle`). The superpixel split is used (each angle at its own
    +-0.25 px offset; negligible on the coarse grid, handled by the refiner at full size).
"""

from __future__ import annotations

import cv2
import numpy as np

from detector.demosaic import crop_mosaic
from moldsim.conventions import check_layout

#: Sensor distance between the centres of two grid pixels of the network input (mm):
#: 8 pixels of a 3.45 um sensor, so a 4096 x 3000 mosaic gives a 512 x 375 input.
GRID_PITCH_MM = 8 * 0.00345
#: Percentile of S0 (on a sparse subsample of the grid) that maps to 1 in channel 0.
S0_PERCENTILE = 99.0
_S0_CLIP = 4.0
_MIN_S0 = 1e-3


def grid_factor(pixel_pitch_mm: float) -> int:
    """Superpixels per grid pixel (per side) for a sensor of this pixel pitch (mm):
    ``round(GRID_PITCH_MM / (2 pitch))``, at least 1 (4 for 3.45 um pixels; 1 for a
    quarter-pixel-count render, whose pixels are 13.8 um)."""
    return max(1, int(round(GRID_PITCH_MM / (2.0 * float(pixel_pitch_mm)))))


def block_intensities(mosaic: np.ndarray, layout, factor: int) -> dict[int, np.ndarray]:
    """The four polarizer images averaged over ``factor x factor`` superpixels.

    Parameters
    ----------
    mosaic : (H, W) raw mosaic, uint8/uint16 (or float32), H and W even, C-contiguous
        rows. Rows and columns beyond a whole number of blocks are dropped.
    layout : 2x2 mosaic layout (degrees, ``layout[row][col]``).
    factor : block side in superpixels (>= 1).

    Returns
    -------
    ``{0, 45, 90, 135: (H // (2 factor), W // (2 factor)) float32}`` mean DN (black level
    not subtracted).
    """
    m = np.asarray(mosaic)
    if m.ndim != 2 or m.shape[0] % 2 or m.shape[1] % 2:
        raise ValueError(f"mosaic must be 2-D with even sides, got shape {m.shape}")
    f = int(factor)
    if f < 1:
        raise ValueError(f"factor must be >= 1, got {factor}")
    rows = check_layout(layout)
    h, w = m.shape
    gh, gw = h // (2 * f), w // (2 * f)
    if gh == 0 or gw == 0:
        raise ValueError(f"mosaic {w}x{h} is smaller than one {2 * f}-pixel block")
    m = m[: 2 * f * gh, : 2 * f * gw]
    if not m.flags.c_contiguous and m.strides[1] != m.itemsize:
        m = np.ascontiguousarray(m)
    # (gh*f, 2, gw*f, 2): [y, row parity, x, col parity]; each row parity is an image of
    # 2-channel pixels (the two column parities), rows strided but contiguous inside.
    v = m.reshape(gh * f, 2, gw * f, 2)
    out = {}
    for r in (0, 1):
        img = v[:, r]
        small = img if f == 1 else cv2.resize(img, (gw, gh), interpolation=cv2.INTER_AREA)
        small = small.reshape(gh, gw, 2)
        for c in (0, 1):
            out[rows[r][c]] = small[:, :, c].astype(np.float32)
    return out


def stokes_dolp(i0, i45, i90, i135, black_level: float = 0.0):
    """``(S0, DoLP)`` float32 from four intensity images (Equations 1 and 5 of
    :mod:`moldsim.conventions`, restated here in float32 for speed). DoLP is 0 where
    S0 <= 1e-3 DN and clipped to [0, 1].

    Returns
    -------
    s0, dolp : (h, w) float32 each.
    """
    b = np.float32(black_level)
    s0 = (i0 + i45 + i90 + i135) * np.float32(0.5) - np.float32(2.0) * b
    s1 = i0 - i90
    s2 = i45 - i135
    np.hypot(s1, s2, out=s1)
    ok = s0 > _MIN_S0
    np.divide(s1, s0, out=s1, where=ok)
    s1[~ok] = 0.0
    np.clip(s1, 0.0, 1.0, out=s1)
    return s0, s1


def s0_scale(s0: np.ndarray) -> float:
    """Robust per-image intensity scale: the :data:`S0_PERCENTILE` percentile of S0 on
    every 4th grid pixel of every 4th row (>= 1e-3 DN)."""
    sub = s0[::4, ::4]
    return float(max(np.percentile(sub, S0_PERCENTILE), _MIN_S0))


def input_from_intensities(i0, i45, i90, i135, black_level: float = 0.0, scale: float | None = None) -> np.ndarray:
    """``(2, h, w)`` float32 [S0 / scale clipped to 4, DoLP] of four (block) intensity
    images; ``scale`` None = :func:`s0_scale` of this S0 (a training crop passes its
    frame's)."""
    s0, dolp = stokes_dolp(i0, i45, i90, i135, black_level)
    k = s0_scale(s0) if scale is None else max(float(scale), _MIN_S0)
    np.multiply(s0, np.float32(1.0 / k), out=s0)
    np.clip(s0, 0.0, _S0_CLIP, out=s0)
    return np.stack([s0, dolp])


def network_input(mosaic: np.ndarray, layout, factor: int, black_level: float = 0.0) -> np.ndarray:
    """The fast detector's input: ``(2, h, w)`` float32, [S0 / s0_scale (clipped to 4), DoLP].

    Parameters
    ----------
    mosaic : (H, W) raw mosaic (see :func:`block_intensities`).
    layout : mosaic layout; factor : superpixels per grid pixel (:func:`grid_factor`).
    black_level : DN subtracted from every intensity.
    """
    i = block_intensities(mosaic, layout, factor)
    return input_from_intensities(i[0], i[45], i[90], i[135], black_level)


def grid_to_per_angle(xy, factor: int) -> np.ndarray:
    """Grid coordinates -> per-angle coordinates: ``f (x + 0.5) - 0.5`` (see Convention)."""
    return float(factor) * (np.asarray(xy, dtype=np.float64) + 0.5) - 0.5


def crop_image(mosaic: np.ndarray, layout, box, name: str = "dolp", black_level: float = 0.0,
               margin: float = 0.0, demosaic: str = "superpixel"):
    """One polarimetric image at full per-angle resolution inside ``box`` only.

    Parameters
    ----------
    mosaic : (H, W) raw mosaic.
    layout : mosaic layout.
    box : ``(x0, y0, x1, y1)`` per-angle pixels.
    name : "dolp" or "s0".
    black_level : DN subtracted.
    margin : per-angle pixels added on every side before cropping.
    demosaic : "superpixel" (the split, as :func:`detector.demosaic.split_superpixel`) or
        "bilinear" (:func:`detector.demosaic.bilinear`: every angle on the superpixel
        centres, what the refiners are given, :data:`detector.demosaic.REFINE_DEMOSAIC`).

    Returns
    -------
    image : (h, w) float32.
    origin : ``(ox, oy)`` per-angle position of the crop's pixel (0, 0).
    """
    sub, (x0, y0) = crop_mosaic(mosaic, box, margin)
    rows = check_layout(layout)
    if demosaic == "bilinear":
        from detector.demosaic import bilinear

        per = {a: img.astype(np.float32) for a, img in bilinear(sub, layout).items()}
    elif demosaic == "superpixel":
        per = {rows[r][c]: sub[r::2, c::2].astype(np.float32) for r in (0, 1) for c in (0, 1)}
    else:
        raise ValueError(f"crop_image: demosaic must be 'superpixel' or 'bilinear', got {demosaic!r}")
    s0, dolp = stokes_dolp(per[0], per[45], per[90], per[135], black_level)
    if name == "dolp":
        return dolp, (x0, y0)
    if name == "s0":
        return s0, (x0, y0)
    raise ValueError(f"crop_image: name must be 'dolp' or 's0', got {name!r}")


__all__ = ["GRID_PITCH_MM", "block_intensities", "crop_image", "crop_mosaic", "grid_factor", "grid_to_per_angle",
           "input_from_intensities", "network_input", "s0_scale", "stokes_dolp"]
