"""Run the centre refiner over a dataset: boxes in, COCO results with refined keypoints out.

Boxes come from the ground truth (``annotations.json``: as in the paper's Table 3,
where the approximate stage found every marker) or from a detections file (e.g.
``moldsim detect``'s). For every sample, frame count, image and method the refiner
(:func:`detector.refine.refine_cross`) is run on each box — on a dot's box, with the view and
the model method, :func:`detector.refine.dot.refine_dot` (on the image given; on DoLP for
the raw mosaic; no CRLB) — and each result becomes one detection::

    {"image_id", "category_id", "bbox": [x, y, w, h], "score",
     "keypoints": [x, y, v],          # refined centre; v = 2 accepted, 0 rejected (x, y = box centre)
     "image_type": "dolp", "method": "model", "n_frames": 10,
     "accepted": true, "reason": "", "cov": [[..]] | null,       # the refiner's own covariance
     "candidate": [x, y],             # rejected fits only, where the refiner reports its candidate centre
     "crlb_cov": [[..]] | null, "crlb_inputs": {...}}            # validation.crlb, one per marker and image

Convention: pixels
    Per-angle frame of :mod:`moldsim.conventions`: boxes are cropped there (annotation
    boxes are per-angle px), and integer = pixel centre.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from moldsim import conventions  # noqa: F401  (the pixel convention cited above)
from moldsim import dataset_format
from validation.frames import instance_mask, load_sample, temporal_noise
from validation.groundtruth import load_annotations
from validation.matching import greedy_match

#: the refine "image" that is the raw mosaic itself (detector.names.REFINE_IMAGES)
MOSAIC = "mosaic"
#: The images of the paper's Table 3, in its order.
TABLE3_IMAGES = ("i0", "i45", "i90", "i135", "s0", "s1", "s2", "aolp", "dolp")
METHODS = ("hough", "model")


def _clean(v):
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, (list, tuple)):
        return [_clean(u) for u in v]
    if isinstance(v, (float, np.floating)):
        return None if not math.isfinite(float(v)) else float(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, dict):
        return {k: _clean(u) for k, u in v.items()}
    return v


def _boxes_of_image(coco: dict, image_id: int, detections: list[dict] | None):
    """``[(category_id, bbox xywh, score, annotation or None), ...]`` for one image."""
    anns = [a for a in coco["annotations"] if int(a["image_id"]) == image_id]
    if detections is None:
        return [(int(a["category_id"]), list(a["bbox"]), 1.0, a) for a in anns]
    dets = [d for d in detections if int(d["image_id"]) == image_id]
    match = greedy_match([d["bbox"] for d in dets], [d["score"] for d in dets], [a["bbox"] for a in anns])
    return [(int(d["category_id"]), list(d["bbox"]), float(d["score"]),
             anns[match.det_to_gt[k]] if match.det_to_gt[k] >= 0 else None) for k, d in enumerate(dets)]


def refine_dataset(dataset: str | Path, image_types=("dolp",), methods=("model",), frames=(None,),
                   detections: list[dict] | None = None, box_margin_px: float = 0.0, with_crlb: bool = True,
                   progress: bool = True, use_view: bool = True, workers: int = 1) -> list[dict]:
    """Refine every box of a dataset for each (frames, image type, method).

    Parameters
    ----------
    dataset : a moldsim dataset folder.
    image_types : names of ``detector.polarimetry.SINGLE_IMAGES`` (e.g. TABLE3_IMAGES), or
        "mosaic": the relief fit on the raw mosaic's own pixels
        (:func:`detector.refine.mosaic.refine_cross_mosaic`; "model" only: the other methods
        are not run on it; without a view its fits are rejected, saying so; no CRLB).
    methods : "model" and/or "hough".
    frames : frame counts to average (None = all of the sample's frames).
    detections : boxes to refine (COCO results); None = the ground-truth boxes.
    box_margin_px : each box is grown by this many per-angle px on every side before
        cropping (the reported bbox stays the original).
    with_crlb : attach ``crlb_cov`` / ``crlb_inputs`` (boxes that match a ground truth only).
    progress : tqdm bar over samples.
    use_view : give the "model" refiner each sample's view (camera and panel pose from its
        ``meta.json``, :func:`detector.refine.view_from_sample_meta`), so that its relief fit
        takes the markers' projected height vectors from it; False: the refiner sees the
        image alone, as on a capture with no known pose.
    workers : samples refined at once, each in its own process (:func:`moldsim.executor.run_tasks`,
        local pool); 1: one after the other in this process. The results are the same, in
        the same order, whatever the number (each sample's fits depend on it alone).

    Returns
    -------
    list of detection dicts (module docstring), JSON-ready.
    """
    from tqdm import tqdm

    from moldsim.executor import ExecutorConfig, Resources, TaskFailed, run_tasks

    root = Path(dataset)
    coco = load_annotations(root)
    images = sorted(coco["images"], key=lambda im: int(im["id"]))
    dot_ids = tuple(int(c["id"]) for c in coco.get("categories", []) if c.get("name") == "dot")
    options = (tuple(image_types), tuple(methods), tuple(frames), float(box_margin_px), bool(with_crlb), bool(use_view),
               dot_ids)
    jobs = []
    for k, im in enumerate(images):
        boxes = _boxes_of_image(coco, int(im["id"]), detections)
        if boxes:
            jobs.append((k, (str(root), int(im["id"]), str(Path(im["file_name"]).parent), boxes, options)))
    per_image = {}
    bar = tqdm(total=len(jobs), desc="refine", unit="sample", disable=not progress, file=sys.stderr,
               dynamic_ncols=True)
    try:
        for k, result in run_tasks(_refine_image, jobs, ExecutorConfig(workers=int(workers)), Resources(cpus=1)):
            if isinstance(result, TaskFailed):
                raise RuntimeError(f"refining {images[k]['file_name']}: {result.message}")
            if isinstance(result, BaseException):  # the job's own error, raised here as in one process
                raise result
            per_image[k] = result
            bar.update()
    finally:
        bar.close()
    return [det for k in sorted(per_image) for det in per_image[k]]


def _refine_image(root: str, image_id: int, folder: str, boxes, options):
    """Every fit of one sample (:func:`refine_dataset`'s loop body; a job of
    :func:`moldsim.executor.run_tasks`): its detection dicts, or the exception it met
    (returned, not raised, as the executor's jobs do)."""
    try:
        return _fits_of_image(image_id, Path(root) / folder, boxes, *options)
    except Exception as error:  # noqa: BLE001  (handed to the driver, which raises it)
        return error


def _fits_of_image(image_id: int, sample_dir: Path, boxes, image_types, methods, frames,
                   box_margin_px: float, with_crlb: bool, use_view: bool, dot_ids=()) -> list[dict]:
    """One sample's detection dicts (module docstring): each box refined for every frame
    count, image and method, in that order (a dot's with ``refine_dot`` where it can be:
    ``dot_ids`` the dot category's ids)."""
    from detector.refine import refine_cross, view_from_sample_meta
    from detector.refine.dot import refine_dot
    from validation.crlb import crlb_for_marker

    out: list[dict] = []
    masks = {}
    xyxys = [(x - box_margin_px, y - box_margin_px, x + w + box_margin_px, y + h + box_margin_px)
             for _, (x, y, w, h), _, _ in boxes]
    single = [t for t in image_types if t != MOSAIC]
    sigma_one = temporal_noise(sample_dir, single, xyxys) if with_crlb and single else {}
    for n_frames in frames:
        sample = load_sample(sample_dir, n_frames)
        view = view_from_sample_meta(sample.meta, str(sample_dir / dataset_format.META)) if use_view else None
        for image_type in image_types:
            if image_type == MOSAIC:
                pixels, refine_one = None, _mosaic_refiner(sample, view)
            else:
                pixels = sample.image(image_type)
                refine_pixels = sample.image(image_type, saturated_as_nan=True)  # saturation = missing

                def refine_one(box, method, refine_pixels=refine_pixels):
                    return refine_cross(refine_pixels, box, method=method, view=view)
            dot_pixels = None
            for b, (category_id, (x, y, w, h), score, ann) in enumerate(boxes):
                xyxy = xyxys[b]
                is_dot = category_id in dot_ids and hasattr(view, "local_frames")
                if is_dot and dot_pixels is None:  # the raw mosaic has no dot fit: its DoLP
                    dot_pixels = sample.image("dolp" if image_type == MOSAIC else image_type, saturated_as_nan=True)
                fits = {method: (refine_dot(dot_pixels, xyxy, view) if is_dot and method == "model"
                                 else refine_one(xyxy, method)) for method in methods
                        if image_type != MOSAIC or method == "model"}
                crlb_cov, crlb_inputs = None, None
                if with_crlb and ann is not None and pixels is not None and not is_dot:
                    # One bound per marker and image: it describes the data, not the method; the
                    # model fit's measured conditions are used where that fit was accepted.
                    mid = ann.get("marker_id")
                    if mid not in masks:
                        masks[mid] = instance_mask(sample_dir, mid) if mid is not None else None
                    sigma = sigma_one.get(image_type, [math.nan] * len(boxes))[b] / math.sqrt(sample.n_frames)
                    crlb_cov, crlb_inputs = crlb_for_marker(pixels, xyxy, fits.get("model"), masks[mid],
                                                            sample.meta, ann, noise_sigma=sigma)
                for method, fit in fits.items():
                    det = {"image_id": image_id, "category_id": category_id, "bbox": [x, y, w, h],
                           "score": score, "keypoints": [fit.x, fit.y, 2] if fit.accepted else
                           [x + 0.5 * w, y + 0.5 * h, 0],
                           "image_type": image_type, "method": method, "n_frames": sample.n_frames,
                           "accepted": bool(fit.accepted), "reason": fit.reason, "cov": fit.cov,
                           "crlb_cov": crlb_cov, "crlb_inputs": crlb_inputs}
                    if not fit.accepted and "candidate_x" in fit.quality:
                        det["candidate"] = [fit.quality["candidate_x"], fit.quality["candidate_y"]]
                    out.append(_clean(det))
    return out


def _mosaic_refiner(sample, view):
    """``refine(box, method) -> CrossFit`` on the sample's raw mosaic (its per-angle S0 and
    DoLP, as the other images are refined, start the fit)."""
    from detector.refine import mosaic

    per_angle = {name: sample.image(name, saturated_as_nan=True) for name in mosaic.START_IMAGES}

    def refine(box, method):
        return mosaic.refine_cross_mosaic(sample.mosaic, sample.layout, box, view,
                                          saturated=sample.mosaic_saturated, per_angle=per_angle)

    return refine
