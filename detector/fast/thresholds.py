"""Choosing a fast detector's score thresholds again, on its own validation images, through
the inference path (``moldsim fast-thresholds``, docs/fast_detector.md).

``moldsim train-fast`` chooses the thresholds from the network's own boxes on its validation
images. Whatever inference adds after the network — a dot-box partner
(:func:`detector.fast.dots.fuse_dot_boxes`) — moves boxes and so matches and false
positives; :func:`rethreshold` runs each validation image through
:meth:`detector.fast.pipeline.FastDetector.detect_capture` exactly as ``moldsim detect``
and ``moldsim evaluate`` do, chooses the thresholds by the same rule
(:func:`detector.fast.train.choose_operating_point`) and writes a copy of the weights (the
network unchanged) that carries them, the partner and the rule.
"""

from __future__ import annotations

import os
from pathlib import Path

from moldsim.errors import ConfigError


def validation_detections(det, datasets, progress: bool = False):
    """``(coco, detections, image_ids)`` of ``det`` (a FastDetector, boxes only) on the
    validation images of each of ``datasets`` in its weights' own pooled split
    (:func:`detector.fast.train.pooled_split`), ids offset as the run pooled them
    (``k * POOLED_ID_STRIDE``, k the dataset's place in the run's list)."""
    from detector.dataset import load_dataset_index
    from detector.fast.evaluate import evaluate_fast
    from detector.fast.train import POOLED_ID_STRIDE, pooled_split

    targs = det.meta.get("train_args", {})
    roots = targs.get("dataset")
    roots = [roots] if isinstance(roots, str) else list(roots or [])
    resolved = [Path(r).resolve() for r in roots]
    coco, dets, ids = None, [], []
    for ds in datasets:
        split = pooled_split(targs, ds)
        if split is None:
            raise ConfigError(f"{ds}: not one of the datasets {det.path} was trained on ({', '.join(roots) or 'none'})")
        off = resolved.index(Path(ds).resolve()) * POOLED_ID_STRIDE
        _, own = load_dataset_index(Path(ds))
        result = evaluate_fast(det, ds, split["val"], progress=progress)
        keep = set(split["val"])
        images = [{**im, "id": int(im["id"]) + off} for im in own["images"] if int(im["id"]) in keep]
        anns = [{**a, "id": int(a["id"]) + off, "image_id": int(a["image_id"]) + off}
                for a in own["annotations"] if int(a["image_id"]) in keep]
        if coco is None:
            coco = {**own, "images": [], "annotations": []}
        coco["images"] += images
        coco["annotations"] += anns
        dets += [{**d, "image_id": int(d["image_id"]) + off} for d in result["detections"]]
        ids += [int(im["id"]) for im in images]
    return coco, dets, ids


def rethreshold(model, datasets, out, dot_box_partner=None, count_localization: bool = True,
                progress: bool = False) -> dict:
    """Write ``out``: ``model``'s weights with thresholds chosen on its validation images of
    ``datasets`` through the inference path, with ``dot_box_partner`` (a weights path,
    False for none, None for the model's own) and the rule (``count_localization``:
    :func:`detector.fast.metrics.choose_threshold`'s). Returns ``{"meta": the new entries,
    "sweeps", "point": the validation operating point at them}``."""
    from detector.fast.net import save_fast
    from detector.fast.pipeline import FastDetector
    from detector.fast.train import choose_operating_point

    det = FastDetector(model, score_threshold=0.01, dot_box_partner=dot_box_partner)
    coco, dets, ids = validation_detections(det, datasets, progress)
    if not ids:
        raise ConfigError(f"{', '.join(map(str, datasets))}: no finished validation images of {model}")
    entries, sweeps, point = choose_operating_point(coco, dets, ids, det.class_names, det.category_ids,
                                                    count_localization=count_localization)
    out = Path(out)
    partner = None if det.partner_path is None else os.path.relpath(det.partner_path.resolve(), out.parent.resolve())
    meta = {k: v for k, v in det.meta.items() if k not in ("class_score_thresholds_by_grid", "dot_box_partner")}
    meta.update(entries)
    meta["threshold_rule"] = {"split": "val", "datasets": [str(d) for d in datasets], "max_fp_per_image": 0.05,
                              "count_localization": bool(count_localization), "through": "FastDetector.detect_capture"}
    if partner is not None:
        meta["dot_box_partner"] = partner
    save_fast(out, det.net, meta)  # the network as loaded, unchanged
    return {"meta": entries, "sweeps": sweeps, "point": point, "dot_box_partner": partner}


__all__ = ["rethreshold", "validation_detections"]
