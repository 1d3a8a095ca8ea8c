"""``moldsim polar``: Stokes, DoLP and AoLP images of a DoFP capture, with previews."""

from __future__ import annotations

import click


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


@click.command("polar")
@click.argument("capture", type=click.Path(exists=True))
@click.option("--camera", "camera_path", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Camera YAML (assets/cameras/*.yaml). Default: a sample folder's meta.json, "
                   "else the shipped camera matching the file's size.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True, help="Output folder.")
@click.option("--demosaic", type=click.Choice(["superpixel", "bilinear"]), default="superpixel", show_default=True,
              help="superpixel: one value per 2x2 superpixel, each angle at its own +-0.25 px offset; "
                   "bilinear: all angles interpolated onto the superpixel centres.")
@click.option("--format", "fmt", type=click.Choice(["exr", "tiff"]), default="exr", show_default=True,
              help="File format of the float32 images.")
@click.option("--aolp-convention", type=click.Choice(["image", "facing-source"]), default="image",
              show_default=True,
              help="image: AoLP counter-clockwise as the viewer of the image sees it (the library's, Mitsuba's); "
                   "facing-source: counter-clockwise as seen looking into the beam, the sense of a "
                   "polarizer's angle mark (= 180 - image).")
def command(capture, camera_path, out_dir, demosaic, fmt, aolp_convention):
    """Write S0, S1, S2 (DN, black level removed), DoLP (fraction 0..1) and AoLP (degrees,
    [0, 180), counter-clockwise as seen by the viewer, or facing the source with
    --aolp-convention facing-source) of CAPTURE as float32 images in the
    per-angle frame (one pixel per 2x2 superpixel), plus PNG previews and args.json.

    CAPTURE is a raw mosaic (PNG/TIFF), a burst folder (frames averaged) or a sample folder.
    """
    import json
    from pathlib import Path

    import numpy as np

    from moldsim.fsio import check_out_folder, staged_folder

    out = Path(out_dir)
    check_out_folder(out)  # before any work
    from detector.capture import read_capture
    from detector.polarimetry import invalid_mask, safe_aolp, safe_dolp
    from moldsim import __version__

    cap = read_capture(capture, camera_path)
    s0, s1, s2 = cap.stokes(demosaic)
    invalid = invalid_mask(s0, s1, s2, saturated=cap.saturated_per_angle())
    dolp, aolp = safe_dolp(s0, s1, s2, invalid), safe_aolp(s0, s1, s2, invalid)
    if aolp_convention == "facing-source":
        from moldsim.conventions import aolp_facing_source_deg

        aolp = np.where(invalid, 0.0, aolp_facing_source_deg(aolp))
    ext = "exr" if fmt == "exr" else "tiff"
    files = [f"{name}.{ext}" for name in ("s0", "s1", "s2", "dolp", "aolp")]
    args = {"command": "polar", "capture": str(capture), "camera": camera_path, "demosaic": demosaic, "format": fmt,
            "aolp_convention": aolp_convention,
            "out": str(out), "moldsim_version": __version__, "camera_used": cap.camera.model_dump(),
            "n_frames": cap.n_frames, "per_angle_size": [int(s0.shape[1]), int(s0.shape[0])],
            "saturated_superpixels": int(cap.saturated_per_angle().sum()), "invalid_pixels": int(invalid.sum()),
            "files": files, "units": {"s0": "DN", "s1": "DN", "s2": "DN", "dolp": "fraction", "aolp": "degrees"}}
    with staged_folder(out) as stage:  # the files appear only once all of them are written
        for name, img in zip(files, (s0, s1, s2, dolp, aolp)):
            write_float_image(stage / name, img, fmt)
        files += write_previews(stage, s0, dolp, aolp, invalid)
        (stage / "args.json").write_text(json.dumps({**args, "files": files}, indent=2, default=list))
    click.echo(f"wrote {len(files)} files to {out} ({s0.shape[1]}x{s0.shape[0]} per-angle px, "
               f"{cap.n_frames} frame(s), median DoLP {float(np.median(dolp)):.3f})")
