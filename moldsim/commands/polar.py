"""``moldsim polar``: Stokes, DoLP and AoLP images of a DoFP capture, with previews."""

from __future__ import annotations

import click

from detector.export import FLOAT_FORMATS, write_float_image, write_previews
from moldsim.commands import options


@click.command("polar")
@click.argument("capture", type=click.Path(exists=True))
@options.camera()
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True, help="Output folder.")
@options.demosaic()
@click.option("--format", "fmt", type=click.Choice(list(FLOAT_FORMATS)), default="exr", show_default=True,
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
    per-angle frame (one pixel per 2x2 superpixel), plus PNG previews; the arguments go to run_args.json.

    CAPTURE is a raw mosaic (PNG/TIFF), a burst folder (frames averaged) or a sample folder.
    """
    from pathlib import Path

    import numpy as np

    from moldsim.fsio import check_out_folder, staged_folder
    from moldsim.provenance import record_run

    out = Path(out_dir)
    check_out_folder(out)  # before any work
    from detector.capture import read_capture
    from detector.polarimetry import invalid_mask, safe_aolp, safe_dolp

    cap = read_capture(capture, camera_path)
    s0, s1, s2 = cap.stokes(demosaic)
    invalid = invalid_mask(s0, s1, s2, saturated=cap.saturated_per_angle())
    dolp, aolp = safe_dolp(s0, s1, s2, invalid), safe_aolp(s0, s1, s2, invalid)
    if aolp_convention == "facing-source":
        from moldsim.conventions import aolp_facing_source_deg

        aolp = np.where(invalid, 0.0, aolp_facing_source_deg(aolp))
    ext = "exr" if fmt == "exr" else "tiff"
    files = [f"{name}.{ext}" for name in ("s0", "s1", "s2", "dolp", "aolp")]
    args = {"capture": str(capture), "camera": camera_path, "demosaic": demosaic, "format": fmt,
            "aolp_convention": aolp_convention, "out": str(out)}
    made = {"camera_used": cap.camera.model_dump(), "n_frames": cap.n_frames,
            "per_angle_size": [int(s0.shape[1]), int(s0.shape[0])],
            "saturated_superpixels": int(cap.saturated_per_angle().sum()), "invalid_pixels": int(invalid.sum()),
            "units": {"s0": "DN", "s1": "DN", "s2": "DN", "dolp": "fraction", "aolp": "degrees"}}
    with staged_folder(out) as stage:  # the files appear only once all of them are written
        for name, img in zip(files, (s0, s1, s2, dolp, aolp)):
            write_float_image(stage / name, img, fmt)
        files += write_previews(stage, s0, dolp, aolp, invalid)
    record_run(out, "polar", args, folder=True, **made, files=files)
    click.echo(f"wrote {len(files)} files to {out} ({s0.shape[1]}x{s0.shape[0]} per-angle px, "
               f"{cap.n_frames} frame(s), median DoLP {float(np.median(dolp)):.3f})")
