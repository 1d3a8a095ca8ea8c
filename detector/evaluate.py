"""mAP50 of a detector on a split of a moldsim dataset, with pycocotools.

``coco_map50`` runs ``COCOeval`` (bbox) with ``iouThrs = [0.5]`` and reads the AP at IoU
0.5 from its accumulated precision (all areas, 100 detections), the number
``summarize()`` prints as "AP @[ IoU=0.50 ]". Per-class AP50 is reported too.

Convention: pixels
    Ground truth (annotations.json) and detections are both in the per-angle frame of
    :mod:`moldsim.conventions`, COCO ``[x, y, w, h]``; no offset is applied to either.
"""

from __future__ import annotations

import contextlib
import copy
import io

import numpy as np


def coco_map50(coco_gt: dict, detections: list[dict], image_ids) -> dict:
    """AP at IoU 0.5 over ``image_ids``.

    Parameters
    ----------
    coco_gt : COCO dict (images, annotations, categories) of the dataset.
    detections : COCO results (``image_id, category_id, bbox [x, y, w, h], score``).
    image_ids : the images evaluated (e.g. the test split).

    Returns
    -------
    ``{"map50": float, "ap50_per_class": {name: float}, "n_images", "n_gt", "n_detections"}``.
    AP is 0.0 when there are no detections and -1 for a class with no ground truth.
    """
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    ids = sorted(int(i) for i in image_ids)
    keep = set(ids)
    gt = copy.deepcopy({k: coco_gt[k] for k in ("images", "annotations", "categories")})
    gt["images"] = [im for im in gt["images"] if int(im["id"]) in keep]
    gt["annotations"] = [a for a in gt["annotations"] if int(a["image_id"]) in keep]
    for k, a in enumerate(gt["annotations"]):
        a.setdefault("iscrowd", 0)
        a.setdefault("area", float(a["bbox"][2] * a["bbox"][3]))
        a.setdefault("id", k + 1)
    dets = [d for d in detections if int(d["image_id"]) in keep]
    names = {int(c["id"]): c["name"] for c in gt["categories"]}
    result = {"n_images": len(ids), "n_gt": len(gt["annotations"]), "n_detections": len(dets)}
    if not dets or not ids:
        has_gt = {int(a["category_id"]) for a in gt["annotations"]}
        return {"map50": 0.0 if gt["annotations"] else -1.0,
                "ap50_per_class": {names[c]: (0.0 if c in has_gt else -1.0) for c in names}, **result}
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints progress
        coco = COCO()
        coco.dataset = gt
        coco.createIndex()
        res = coco.loadRes(copy.deepcopy(dets))
        ev = COCOeval(coco, res, iouType="bbox")
        ev.params.iouThrs = np.array([0.5])
        ev.params.imgIds = ids
        ev.evaluate()
        ev.accumulate()
    # precision: [T=1 IoU, R=101 recall, K classes, A=4 areas (0 = all), M=3 maxDets (2 = 100)]
    prec = ev.eval["precision"][0, :, :, 0, 2]
    per_class = {}
    for k, cid in enumerate(ev.params.catIds):
        p = prec[:, k]
        per_class[names[int(cid)]] = float(p[p > -1].mean()) if np.any(p > -1) else -1.0
    valid = prec[prec > -1]
    return {"map50": float(valid.mean()) if valid.size else -1.0, "ap50_per_class": per_class, **result}


#: Score floor of the box head while scoring mAP: AP integrates the whole ranking, so the
#: low-score tail (below torchvision's default 0.05) can only add recall.
EVAL_SCORE_FLOOR = 0.001


def evaluate_dataset(model, meta: dict, dataset, batch_size: int = 2, score_threshold: float = 0.0,
                     progress: bool = False, tta: bool = False) -> dict:
    """Run ``model`` over ``dataset`` (a :class:`detector.dataset.MoldsimDetectionDataset`
    built with the checkpoint's representation and image size) and score mAP50.

    The box head keeps detections down to :data:`EVAL_SCORE_FLOOR` while scoring (restored
    afterwards). ``tta``: each frame's detections are fused over its four mirror images
    (:func:`detector.tta.detect_mirrored`; four times the time)."""
    from detector.infer import _to_results, box_centre, predict_batch
    from detector.tta import detect_mirrored

    dets = []
    items = range(len(dataset))
    if progress:
        from tqdm import tqdm

        items = tqdm(items, desc="evaluate", unit="img")
    heads = getattr(model, "roi_heads", None)
    floor = getattr(heads, "score_thresh", None)
    if floor is not None:
        heads.score_thresh = min(floor, EVAL_SCORE_FLOOR)
    try:
        batch = []
        for k in items:
            if tta:
                s0, s1, s2, iscale, scale = dataset.frame_stokes(k)
                out = detect_mirrored(model, meta["representation"], s0, s1, s2, intensity_scale=iscale)
                dets.extend(_to_results(out, scale, int(dataset.images[k]["id"]), meta["category_ids"],
                                        score_threshold, box_centre, None))
                continue
            batch.append(dataset[k])
            if len(batch) == batch_size or k == len(dataset) - 1:
                dets.extend(predict_batch(model, meta, batch, score_threshold))
                batch = []
    finally:
        if floor is not None:
            heads.score_thresh = floor
    ids = [int(im["id"]) for im in dataset.images]
    out = coco_map50(dataset.coco, dets, ids)
    out["detections"] = dets
    return out
