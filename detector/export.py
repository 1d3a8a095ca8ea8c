"""Writing polarimetric images to files: float32 EXR/TIFF, and PNG previews
(``moldsim polar``). numpy, OpenEXR, tifffile and matplotlib are imported where used."""

from __future__ import annotations

#: File formats of :func:`write_float_image`.
FLOAT_FORMATS = ("exr", "tiff")


def write_float_image(path, image, fmt: str) -> None:
    """One float32 image as single-channel EXR (channel "Y") or TIFF."""
    import numpy as np

    data = np.ascontiguousarray(image, dtype=np.float32)
    if fmt == "exr":
        import OpenEXR

        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        OpenEXR.File(header, {"Y": data}).write(str(path))
    else:
        import tifffile

        tifffile.imwrite(str(path), data)


def write_previews(out, s0, dolp, aolp, invalid) -> list[str]:
    """PNG previews: S0 (grey, 0.5-99.5 % stretch), DoLP (grey, 0..1), AoLP with a cyclic
    map ('twilight'), and AoLP as hue with DoLP as saturation (HSV, value = S0)."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import hsv_to_rgb

    lo, hi = np.percentile(s0[np.isfinite(s0)], [0.5, 99.5]) if np.isfinite(s0).any() else (0.0, 1.0)
    s0n = np.clip((s0 - lo) / max(hi - lo, 1e-12), 0, 1)
    names = []
    plt.imsave(out / "s0.png", s0n, cmap="gray", vmin=0, vmax=1)
    plt.imsave(out / "dolp.png", dolp, cmap="gray", vmin=0, vmax=1)
    plt.imsave(out / "aolp.png", np.where(invalid, np.nan, aolp), cmap="twilight", vmin=0, vmax=180)
    hsv = np.stack([aolp / 180.0, np.clip(dolp / max(float(np.percentile(dolp, 99)), 1e-6), 0, 1), s0n], -1)
    plt.imsave(out / "aolp_dolp_hsv.png", hsv_to_rgb(hsv))
    names += ["s0.png", "dolp.png", "aolp.png", "aolp_dolp_hsv.png"]
    return names
