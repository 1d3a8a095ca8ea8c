"""``moldsim refine``: accurate cross centres in the boxes of one capture; fits JSON."""

from __future__ import annotations

import click

from detector.boxes import read_boxes
from detector.names import REFINE_IMAGES
from moldsim.commands import options
from moldsim.errors import MoldsimError


@click.command("refine")
@click.argument("capture", type=click.Path(exists=True))
@click.option("--boxes", "boxes_path", type=click.Path(exists=True, dir_okay=False), required=True,
              help='JSON list of boxes in per-angle pixels (integer = pixel centre): COCO objects '
                   '{"bbox": [x, y, w, h]} (detections, or a COCO file\'s "annotations"), or [x0, y0, x1, y1] lists.')
@options.image(param="image_name", choices=("auto",) + REFINE_IMAGES, default="auto",
               note="mosaic = the relief fit on the raw mosaic's own pixels (--method model, with the view); "
                    "auto: mosaic where the capture carries its full view (camera and panel pose) and --method "
                    "is model, else dolp. The mosaic fit is the more accurate and the slower (seconds a cross "
                    "at full resolution).")
@options.method()
@options.camera()
@options.view()
@options.view_file()
@options.box_margin()
@options.deprecated_alias("--margin-px", "--box-margin", "box_margin", type=click.FloatRange(min=0))
@click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True,
              help='Fits JSON: {"fits": [...]}, one fit per box, in order: x, y (per-angle px, '
                   'null if rejected), accepted, reason, angles (degrees, counter-clockwise from +x as seen), '
                   'cov (px^2), bar_width and blur_sigma (px), contrast (image units). The arguments and the '
                   "refiner's parameters go to OUT with the suffix .run_args.json.")
def command(capture, boxes_path, image_name, method, camera_path, use_view, view_file, box_margin, out_path):
    """Refine the centres of the cross markers in the boxes of CAPTURE (a raw mosaic, a
    burst folder or a dataset sample folder), on one polarimetric image.

    Coordinates are per-angle pixels (one per 2x2 superpixel), x right, y down, integer =
    pixel centre; angles in degrees.
    """
    import json
    from pathlib import Path

    from moldsim.fsio import check_out_file, write_text_atomic
    from moldsim.provenance import record_run

    check_out_file(out_path)  # before any work
    try:
        from detector.capture import read_capture
        from detector.demosaic import REFINE_DEMOSAIC
        from detector.polarimetry import image_by_name
    except ImportError as exc:
        raise MoldsimError(f"detector.capture / detector.polarimetry unavailable: {exc}") from None
    from detector.refine import HoughParams, ModelParams, refine_crosses, resolve_refine_image, view_for_capture
    from detector.refine.view import CameraIntrinsics

    boxes = read_boxes(boxes_path)
    if image_name == "mosaic" and method != "model":
        raise MoldsimError("--image mosaic: only --method model refines the mosaic")
    view = view_for_capture(capture, view_file) if use_view and method == "model" else None
    asked, image_name = image_name, resolve_refine_image(image_name, method, view)
    if image_name == "mosaic" and view is None:
        raise MoldsimError(f"{capture}: --image mosaic needs the capture's view (a sample folder's meta.json, or "
                           "--view-file)")
    raw = read_capture(capture, camera_path)
    params = (ModelParams if method == "model" else HoughParams)(margin_px=box_margin)
    stokes = None
    if isinstance(view, CameraIntrinsics):  # intrinsics alone (no pose): the panel's pose from the markers on S0
        from detector.refine.height_field import resolve_view

        stokes = raw.stokes(REFINE_DEMOSAIC, saturated_as_nan=True)  # a clipped pixel is missing
        view = resolve_view(view, stokes[0], boxes)
    if image_name == "mosaic":
        from detector.refine.mosaic import refine_crosses_mosaic

        fits = refine_crosses_mosaic(raw.mosaic, raw.layout, boxes, view, params, raw.saturated)
    else:
        s0, s1, s2 = stokes or raw.stokes(REFINE_DEMOSAIC, saturated_as_nan=True)
        image = image_by_name(s0, s1, s2, image_name)
        fits = refine_crosses(image, boxes, method=method, params=params, view=view)
    args = {"capture": str(capture), "boxes": str(boxes_path), "image": asked, "refined_on": image_name,
            "method": method, "camera": camera_path, "view": view is not None, "view_file": view_file, "box_margin_px": box_margin,
            "out": str(out_path)}
    out = Path(out_path)
    write_text_atomic(out, json.dumps({"fits": [f.to_dict() for f in fits]}, indent=1, default=str))
    record_run(out, "refine", args, folder=False, params=dict(vars(params)))
    accepted = sum(f.accepted for f in fits)
    how = f"{method} on {image_name}" + (", with the view" if view is not None else "")
    click.echo(f"{capture}: {accepted}/{len(fits)} cross centre(s) accepted ({how}) -> {out}")
