"""Reading a dataset's ground truth and checking detection files.

A dataset's ``annotations.json`` is COCO with moldsim's extra fields
(docs/dataset-format.md); a detections file is a COCO results list. Both are validated here so that a
bad file gives one line naming the file and the field (:class:`moldsim.errors.MoldsimError`).

Convention: pixels
    Everything is in the per-angle frame of :mod:`moldsim.conventions` (integer = pixel
    centre): ``bbox`` ``[x, y, w, h]``, ``keypoints`` ``[x, y, v]``, ``centre_base``.
"""

from __future__ import annotations

import math
from pathlib import Path

from moldsim import conventions  # noqa: F401  (the pixel convention cited above)
from moldsim import dataset_format
from moldsim.errors import MoldsimError

REQUIRED_DETECTION_FIELDS = ("image_id", "category_id", "bbox", "score")


def load_annotations(dataset: str | Path) -> dict:
    """The COCO dict of a dataset folder (or of an annotations.json path); a dataset
    folder of another format version is refused (:mod:`moldsim.dataset_format`)."""
    path = Path(dataset)
    if path.is_dir():
        dataset_format.check_dataset_version(path)
        path = path / dataset_format.ANNOTATIONS
    coco = dataset_format.read_json(path, "COCO JSON", f" (a moldsim dataset folder holds {dataset_format.ANNOTATIONS})")
    dataset_format.check_coco(coco, path)
    for key in ("images", "categories"):
        for k, item in enumerate(coco[key]):
            if not (isinstance(item, dict) and _is_int(item.get("id"))):
                raise MoldsimError(f"{path}: {key}[{k}].id: expected an integer, got "
                                   f"{item.get('id') if isinstance(item, dict) else item!r}")
    image_ids = {im["id"] for im in coco["images"]}
    for k, ann in enumerate(coco["annotations"]):
        if not isinstance(ann, dict):
            raise MoldsimError(f"{path}: annotations[{k}]: expected an object")
        for field in ("image_id", "category_id", "bbox", "keypoints"):
            if field not in ann:
                raise MoldsimError(f"{path}: annotations[{k}].{field}: missing")
        where = f"{path}: annotations[{k}]"
        if not _is_int(ann["image_id"]) or ann["image_id"] not in image_ids:
            raise MoldsimError(f"{where}.image_id: {ann['image_id']!r} is not the integer id of one of the images")
        if not _is_int(ann["category_id"]):
            raise MoldsimError(f"{where}.category_id: expected an integer, got {ann['category_id']!r}")
        _check_coordinates(ann["bbox"], 4, f"{where}.bbox", "[x, y, w, h]")
        _check_coordinates(ann["keypoints"], 3, f"{where}.keypoints", "[x, y, v]")
    return coco


#: Largest pixel coordinate accepted (far beyond any sensor; larger values break plotting).
MAX_COORD_PX = 1e6


def _check_coordinates(values, n: int, where: str, form: str) -> None:
    if not (isinstance(values, list) and len(values) >= n and all(_is_number(v) for v in values[:n])):
        raise MoldsimError(f"{where}: expected {form} finite numbers, got {values!r}")
    if any(abs(v) > MAX_COORD_PX for v in values[:n]):
        raise MoldsimError(f"{where}: {values!r} is beyond any image (|value| > {MAX_COORD_PX:g} px)")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def load_detections(path: str | Path) -> list[dict]:
    """A COCO results list, checked field by field (see :func:`check_detections`)."""
    path = Path(path)
    dets = dataset_format.read_json(path, "JSON")
    return check_detections(dets, str(path))


def check_detections(dets, source: str = "<detections>") -> list[dict]:
    """Validate a COCO results list; returns it. Raises MoldsimError naming the entry."""
    if not isinstance(dets, list):
        raise MoldsimError(f"{source}: expected a JSON list of detections, got {type(dets).__name__}")
    for k, d in enumerate(dets):
        if not isinstance(d, dict):
            raise MoldsimError(f"{source}: [{k}]: expected an object")
        for field in REQUIRED_DETECTION_FIELDS:
            if field not in d:
                raise MoldsimError(f"{source}: [{k}].{field}: missing")
        if not _is_int(d["image_id"]) or not _is_int(d["category_id"]):
            raise MoldsimError(f"{source}: [{k}].image_id, category_id: expected integers, got "
                               f"{d['image_id']!r}, {d['category_id']!r}")
        bbox = d["bbox"]
        if not (isinstance(bbox, list) and len(bbox) == 4):
            raise MoldsimError(f"{source}: [{k}].bbox: expected [x, y, w, h] numbers, got {bbox!r}")
        _check_coordinates(bbox, 4, f"{source}: [{k}].bbox", "[x, y, w, h]")
        kp = d.get("keypoints")
        if kp is not None and not (isinstance(kp, list) and len(kp) == 3 and all(_is_number(v) or v is None for v in kp)):
            raise MoldsimError(f"{source}: [{k}].keypoints: expected [x, y, v], got {kp!r}")
        if kp is not None and any(v is not None and abs(v) > MAX_COORD_PX for v in kp[:2]):
            raise MoldsimError(f"{source}: [{k}].keypoints: {kp!r} is beyond any image (|value| > {MAX_COORD_PX:g} px)")
        if not _is_number(d["score"]):
            raise MoldsimError(f"{source}: [{k}].score: expected a number, got {d['score']!r}")
    return dets


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def reference_centre(ann: dict, reference: str) -> tuple[float, float]:
    """The ground-truth centre of an annotation: "top" (keypoint = top-face centre) or
    "base" (``centre_base``, the base-plane centre), per-angle px."""
    if reference == "top":
        return float(ann["keypoints"][0]), float(ann["keypoints"][1])
    if reference == "base":
        if "centre_base" not in ann:
            raise MoldsimError(f"annotation {ann.get('id')}: centre_base: missing (needed by --reference base)")
        return float(ann["centre_base"][0]), float(ann["centre_base"][1])
    raise ValueError(f"reference must be 'top' or 'base', got {reference!r}")
