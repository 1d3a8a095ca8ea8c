"""Reading boxes (per-angle pixels, integer = pixel centre) from a JSON file: COCO
detections or annotations, or plain ``[x0, y0, x1, y1]`` lists."""

from __future__ import annotations

import json
import math

from moldsim.errors import MoldsimError


class BoxesError(MoldsimError):
    """A boxes file cannot be read or holds a malformed box."""


def read_boxes(path) -> list[tuple[float, float, float, float]]:
    """Boxes ``(x0, y0, x1, y1)`` (per-angle pixels, integer = pixel centre) from a JSON list
    of ``{"bbox": [x, y, w, h]}`` objects (COCO xywh, e.g. detections or annotations) or of
    ``[x0, y0, x1, y1]`` lists. Raises :class:`BoxesError` naming the file and the item."""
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
