"""``moldsim refine``: accurate cross centres in the boxes of one capture; fits JSON."""

from __future__ import annotations

import click

from moldsim.errors import MoldsimError

IMAGES = ("s0", "s1", "s2", "dolp", "aolp", "i0", "i45", "i90", "i135")


class BoxesError(MoldsimError):
    """A boxes file cannot be read or holds a malformed box."""


def read_boxes(path) -> list[tuple[float, float, float, float]]:
    """Boxes ``(x0, y0, x1, y1)`` (per-angle pixels, integer = pixel centre) from a JSON list
    of ``{"bbox": [x, y, w, h]}`` objects (COCO xywh, e.g. detections or annotations) or of
    ``[x0, y0, x1, y1]`` lists. Raises :class:`BoxesError` naming the file and the item."""
    import json
    import math

    try:
        items = json.loads(open(path, encoding="utf-8").read())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BoxesError(f"{path}: cannot read a JSON list of boxes ({exc})") from None
    if isinstance(items, dict) and isinstance(items.get("annotations"), list):
        items = items["annotations"]  # a COCO annotations file
    if not isinstance(items, list):
        raise BoxesError(f"{path}: must hold a JSON list of boxes, got {type(items).__name__}")
    boxes = []
    for k, item in enumerate(items):
        coco = isinstance(item, dict)
        values = item.get("bbox") if coco else item
        where = f"{path}: [{k}]{'.bbox' if coco else ''}"
        if not (isinstance(values, list) and len(values) == 4 and all(isinstance(v, (int, float)) for v in values)):
            raise BoxesError(f"{where}: must be 4 numbers, got {values!r}")
        if not all(math.isfinite(v) for v in values):
            raise BoxesError(f"{where}: must be finite, got {values!r}")
        x0, y0, a, b = (float(v) for v in values)
        box = (x0, y0, x0 + a, y0 + b) if coco else (x0, y0, a, b)
        if not (box[2] > box[0] and box[3] > box[1]):
            need = "w, h must be > 0" if coco else "need x1 > x0, y1 > y0"
            raise BoxesError(f"{where}: empty box {values!r} ({need})")
        boxes.append(box)
    return boxes


@click.command("refine")
@click.argument("capture", type=click.Path(exists=True))
@click.option("--boxes", "boxes_path", type=click.Path(exists=True, dir_okay=False), required=True,
              help='JSON list of boxes in per-angle pixels (integer = pixel centre): COCO objects '
                   '{"bbox": [x, y, w, h]} (detections, or a COCO file\'s "annotations"), or [x0, y0, x1, y1] lists.')
@click.option("--image", "image_name", type=click.Choice(IMAGES), default="dolp", show_default=True,
              help="Polarimetric image refined: Stokes s0/s1/s2 (DN), dolp (0-1), aolp (degrees), i0..i135 (DN).")
@click.option("--method", type=click.Choice(["model", "hough"]), default="model", show_default=True,
              help="model: least-squares cross-model fit with covariance; hough: the paper's algorithm.")
@click.option("--camera", "camera_path", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Camera YAML for a raw file (default: the sample's meta.json or the shipped camera of its size).")
@click.option("--view/--no-view", "use_view", default=True, show_default=True,
              help="Give the model refiner the capture's view (camera and panel pose: a sample's meta.json, or "
                   "--view-file), which predicts each marker's projected height so that the centre is the top "
                   "face's; --no-view fits the relief from the image alone.")
@click.option("--view-file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="JSON/YAML with a meta.json's camera (K_per_angle, distortion, world_to_camera; mm) and scene "
                   "(panel.curvature_radius_mm, markers.geometry) fields: the view of a real capture.")
@click.option("--margin-px", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Pixels (per-angle) added to every side of each box before refining.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True,
              help='Fits JSON: {"args": ..., "fits": [...]}, one fit per box, in order: x, y (per-angle px, '
                   'null if rejected), accepted, reason, angles (degrees, counter-clockwise from +x as seen), '
                   'cov (px^2), bar_width and blur_sigma (px), contrast (image units).')
def command(capture, boxes_path, image_name, method, camera_path, use_view, view_file, margin_px, out_path):
    """Refine the centres of the cross markers in the boxes of CAPTURE (a raw mosaic, a
    burst folder or a dataset sample folder), on one polarimetric image.

    Coordinates are per-angle pixels (one per 2x2 superpixel), x right, y down, integer =
    pixel centre; angles in degrees.
    """
    import json
    from pathlib import Path

    from moldsim import __version__
    from moldsim.fsio import check_out_file, write_text_atomic

    check_out_file(out_path)  # before any work
    try:
        from detector.capture import read_capture
        from detector.polarimetry import image_by_name
    except ImportError as exc:
        raise MoldsimError(f"detector.capture / detector.polarimetry unavailable: {exc}") from None
    from detector.refine import HoughParams, ModelParams, refine_crosses, view_for_capture

    boxes = read_boxes(boxes_path)
    view = view_for_capture(capture, view_file) if use_view and method == "model" else None
    s0, s1, s2 = read_capture(capture, camera_path).stokes()
    image = image_by_name(s0, s1, s2, image_name)
    params = (ModelParams if method == "model" else HoughParams)(margin_px=margin_px)
    fits = refine_crosses(image, boxes, method=method, params=params, view=view)
    args = {"command": "refine", "capture": str(capture), "boxes": str(boxes_path), "image": image_name,
            "method": method, "camera": camera_path, "view": view is not None, "view_file": view_file,
            "margin_px": margin_px, "out": str(out_path),
            "params": {k: v for k, v in vars(params).items()}, "moldsim_version": __version__}
    out = Path(out_path)
    write_text_atomic(out, json.dumps({"args": args, "fits": [f.to_dict() for f in fits]}, indent=1, default=str))
    accepted = sum(f.accepted for f in fits)
    how = f"{method} on {image_name}" + (", with the view" if view is not None else "")
    click.echo(f"{capture}: {accepted}/{len(fits)} cross centre(s) accepted ({how}) -> {out}")
