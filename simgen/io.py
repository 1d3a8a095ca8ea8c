"""File writers of the dataset format: 16-bit PNG mosaics, float32 EXR images, hashes."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np

#: zlib level of PNG files (fixed, so that the same data gives the same bytes).
PNG_COMPRESSION = 1


def write_png16(path: str | Path, image: np.ndarray) -> None:
    """Write a (H, W) uint16 image as a 16-bit greyscale PNG."""
    if image.dtype != np.uint16 or image.ndim != 2:
        raise ValueError(f"expected a 2-D uint16 image, got {image.dtype} {image.shape}")
    if not cv2.imwrite(str(path), image, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION]):
        raise OSError(f"{path}: could not write PNG")


def write_exr(path: str | Path, channels: dict[str, np.ndarray], dtype=np.float32) -> None:
    """Write channels of equal shape (H, W) to one OpenEXR file (ZIP compressed), as
    ``dtype``: float32 (FLOAT) or float16 (HALF)."""
    import OpenEXR

    chans = {name: np.ascontiguousarray(a, dtype=dtype) for name, a in channels.items()}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, chans) as f:
        f.write(str(path))


def read_exr(path: str | Path) -> dict[str, np.ndarray]:
    """Read every channel of an OpenEXR file as float32 (H, W) arrays."""
    import OpenEXR

    with OpenEXR.File(str(path), separate_channels=True) as f:
        return {name: np.array(ch.pixels, dtype=np.float32) for name, ch in f.channels().items()}


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
