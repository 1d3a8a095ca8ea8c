"""Reading the rendered-cross fixtures that ``scripts/make_refiner_fixture.py`` writes
(``tests/data/rendered_crosses.npz``, development; ``..._heldout.npz``, held out): one
place for how a stored crop becomes the image the refiner gets."""

from __future__ import annotations

import numpy as np


def crop_pixels(data, image: str, setting: str, i: int, prefix: str = "") -> np.ndarray:
    """Crop ``i`` of ``image`` ("s0", "dolp") at ``setting`` ("clean", "single", "avg10")
    as the refiner gets it: float64, saturated pixels NaN in the frames. ``prefix``
    selects another crop set of the file (e.g. the held-out file's marker-free crops,
    stored padded to a common size: cut to their own ``size``)."""
    pixels = data[f"{prefix}{image}_{setting}"][i].astype(np.float64)
    if setting != "clean":
        pixels = np.where(data[f"{prefix}sat_{setting}"][i], np.nan, pixels)
    if prefix:
        size = int(data[f"{prefix}size"][i])
        pixels = pixels[:size, :size]
    return pixels


def fully_visible(data) -> np.ndarray:
    """Indices of the crosses at least 99 % visible."""
    return np.flatnonzero(data["visible_fraction"] >= 0.99)
