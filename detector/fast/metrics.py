"""Operating-point metrics of a detector: recall, false positives per image, the threshold.

mAP50 comes from :func:`detector.evaluate.coco_map50` (pycocotools); this module adds what
COCO's AP hides, at one score threshold: detections are matched greedily by score to
unmatched ground truth of the same class at IoU >= 0.5 (COCO's rule), per image.

* ``recall_complete``: matched fraction of the *complete* markers (``visible_fraction`` and
  ``in_frame_fraction`` >= 0.99 where the annotations give them);
* ``recall_all``: matched fraction of every annotated marker;
* ``fp_per_image``: unmatched detections per image (a detection of a partly visible
  annotated marker is a match, not a false positive);
* ``false_positive_kinds``: what each unmatched detection is, so that a threshold can be
  judged by what it lets through: ``duplicate`` (IoU >= 0.5 with a marker of its class
  that a higher-scored detection matched), ``localization`` (its class's best IoU in
  [0.1, 0.5): the right marker, a box too far off), ``class`` (IoU >= 0.1 with a marker of
  another class only) and ``background`` (none of these); ``false_positives_by_class`` counts
  them per detected category id.
"""

from __future__ import annotations

import numpy as np


def iou_xywh(a, b) -> np.ndarray:
    """IoU matrix (N, M) of COCO boxes ``a`` (N, 4) and ``b`` (M, 4), ``[x, y, w, h]``."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    ax1, ay1, bx1, by1 = a[:, 0] + a[:, 2], a[:, 1] + a[:, 3], b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]
    iw = np.clip(np.minimum(ax1[:, None], bx1[None]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(ay1[:, None], by1[None]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = iw * ih
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def _complete(a: dict) -> bool:
    return a.get("visible_fraction", 1.0) >= 0.99 and a.get("in_frame_fraction", 1.0) >= 0.99


def operating_point(coco: dict, detections: list[dict], image_ids, threshold) -> dict:
    """Recall and false positives of ``detections`` with score >= ``threshold`` (module
    docstring) over ``image_ids``; ``threshold`` a float, or ``{category_id: threshold}``
    (one per class, :func:`choose_class_thresholds`). Returns ``{threshold, recall_complete,
    recall_all, fp_per_image, n_images, n_complete, n_gt, false_positives, missed_complete}``."""
    if isinstance(threshold, dict):
        per = {int(k): float(v) for k, v in threshold.items()}
        kept = [d for d in detections if d["score"] >= per.get(int(d["category_id"]), np.inf)]
        return {**operating_point(coco, kept, image_ids, 0.0), "threshold": {str(k): v for k, v in per.items()}}
    ids = sorted(int(i) for i in image_ids)
    keep = set(ids)
    gts: dict[int, list] = {i: [] for i in ids}
    for a in coco["annotations"]:
        if int(a["image_id"]) in keep:
            gts[int(a["image_id"])].append(a)
    dets: dict[int, list] = {i: [] for i in ids}
    for d in detections:
        if int(d["image_id"]) in keep and d["score"] >= threshold:
            dets[int(d["image_id"])].append(d)
    fp, hit_all, hit_complete, n_complete, n_gt, missed = 0, 0, 0, 0, 0, []
    kinds = {k: 0 for k in FP_KINDS}
    by_class: dict[str, int] = {}
    for i in ids:
        g, ds = gts[i], sorted(dets[i], key=lambda d: -d["score"])
        matched = np.zeros(len(g), bool)
        iou = iou_xywh([d["bbox"] for d in ds], [a["bbox"] for a in g]) if ds and g else None
        for k, d in enumerate(ds):
            best, best_j = 0.5, -1
            for j, a in enumerate(g):
                if not matched[j] and int(a["category_id"]) == int(d["category_id"]) and iou[k, j] >= best:
                    best, best_j = iou[k, j], j
            if best_j < 0:
                fp += 1
                kinds[_fp_kind(d, g, matched, iou[k] if iou is not None else np.zeros(len(g)))] += 1
                by_class[str(int(d["category_id"]))] = by_class.get(str(int(d["category_id"])), 0) + 1
            else:
                matched[best_j] = True
        for j, a in enumerate(g):
            n_gt += 1
            hit_all += bool(matched[j])
            if _complete(a):
                n_complete += 1
                hit_complete += bool(matched[j])
                if not matched[j]:
                    missed.append({"image_id": i, "bbox": a["bbox"], "category_id": a["category_id"]})
    return {"threshold": float(threshold), "recall_complete": hit_complete / n_complete if n_complete else float("nan"),
            "recall_all": hit_all / n_gt if n_gt else float("nan"), "fp_per_image": fp / len(ids) if ids else 0.0,
            "n_images": len(ids), "n_complete": n_complete, "n_gt": n_gt, "false_positives": fp,
            "false_positive_kinds": kinds, "false_positives_by_class": by_class, "missed_complete": missed}


def operating_point_per_grid(coco: dict, detections: list[dict], image_ids, grid_of: dict, thresholds_of_grid) -> dict:
    """:func:`operating_point` with each image cut at the per-class thresholds of its grid
    factor: ``grid_of`` ``{image_id: f}``, ``thresholds_of_grid(f)`` -> ``{category_id:
    threshold}``. Its ``threshold`` is ``{str(f): {str(category_id): threshold}}`` of the grid
    factors of ``image_ids``."""
    ids = [int(i) for i in image_ids]
    cuts = {f: {int(c): float(t) for c, t in thresholds_of_grid(f).items()} for f in {grid_of[i] for i in ids}}
    kept = [d for d in detections if int(d["image_id"]) in grid_of
            and d["score"] >= cuts.get(grid_of[int(d["image_id"])], {}).get(int(d["category_id"]), np.inf)]
    point = operating_point(coco, kept, ids, 0.0)
    point["threshold"] = {str(f): {str(c): t for c, t in cut.items()} for f, cut in sorted(cuts.items())}
    return point


#: the kinds of false positive :func:`operating_point` tells apart (module docstring)
FP_KINDS = ("duplicate", "localization", "class", "background")


def _fp_kind(det: dict, gts: list[dict], matched: np.ndarray, ious: np.ndarray) -> str:
    same = np.array([int(a["category_id"]) == int(det["category_id"]) for a in gts], bool)
    if np.any(same & matched & (ious >= 0.5)):
        return "duplicate"
    if np.any(same & (ious >= 0.1)):
        return "localization"
    if np.any(~same & (ious >= 0.1)):
        return "class"
    return "background"


def sweep_thresholds(coco: dict, detections: list[dict], image_ids, thresholds) -> list[dict]:
    """:func:`operating_point` at each of ``thresholds`` (floats), without the missed list."""
    sweep = []
    for t in thresholds:
        p = operating_point(coco, detections, image_ids, float(t))
        p.pop("missed_complete")
        sweep.append(p)
    return sweep


def counted_fp_per_image(point: dict, count_localization: bool = True) -> float:
    """False positives per image of an :func:`operating_point`, the "localization" kind (a
    marker's own box placed too far off) left out unless ``count_localization``."""
    n = point["false_positives"] - (0 if count_localization else point["false_positive_kinds"]["localization"])
    return n / point["n_images"] if point["n_images"] else 0.0


def choose_threshold(coco: dict, detections: list[dict], image_ids, max_fp_per_image: float = 0.05,
                     grid=None, count_localization: bool = True) -> tuple[float, list[dict]]:
    """The recommended score threshold, from validation data only.

    Among thresholds on ``grid`` (default 0.05, 0.06, ..., 0.95) whose false positives per
    image are <= ``max_fp_per_image``, those with the highest ``recall_complete``; of these
    the middle one (the median of that interval: the margin on both sides is what keeps it
    from being tuned to the last detection); with no complete marker, the middle of those
    within the budget. Falls back to 0.5 without validation data. ``count_localization``
    False: a box on a marker of its class but too far off for IoU 0.5 does not count against
    the budget (it is a placement error, made at any threshold; it still counts as a false
    positive in every operating point reported).

    Returns
    -------
    threshold, sweep (the operating point of every grid threshold, without the missed list).
    """
    ids = list(image_ids)
    if not ids:
        return 0.5, []
    grid = np.round(np.arange(0.05, 0.951, 0.01), 2) if grid is None else np.asarray(grid)
    sweep = sweep_thresholds(coco, detections, ids, grid)
    ok = [p for p in sweep if counted_fp_per_image(p, count_localization) <= max_fp_per_image] or sweep

    def recall(p):  # no complete marker (NaN): every threshold ties
        return p["recall_complete"] if p["recall_complete"] == p["recall_complete"] else 0.0

    best = max(recall(p) for p in ok)
    top = [p["threshold"] for p in ok if recall(p) >= best]
    return float(top[len(top) // 2]), sweep


def choose_class_thresholds(coco: dict, detections: list[dict], image_ids, category_ids,
                            max_fp_per_image: float = 0.05, grid=None,
                            count_localization: bool = True) -> tuple[dict, dict]:
    """One recommended score threshold per class, from validation data only.

    :func:`choose_threshold`'s rule applied to each class alone (its markers, its
    detections), each with an equal share of the false-positive budget
    (``max_fp_per_image / len(category_ids)``), so that the classes' thresholds together keep
    at most ``max_fp_per_image``. (One threshold for all let the dots' poorly placed boxes,
    false positives of the "localization" kind, set the crosses' threshold too.)
    ``count_localization``: as :func:`choose_threshold`'s.

    Returns
    -------
    ``{category_id: threshold}``, ``{category_id: sweep}``.
    """
    cats = [int(c) for c in category_ids]
    budget = float(max_fp_per_image) / max(1, len(cats))
    thresholds, sweeps = {}, {}
    for c in cats:
        coco_c = {**coco, "annotations": [a for a in coco["annotations"] if int(a["category_id"]) == c]}
        dets_c = [d for d in detections if int(d["category_id"]) == c]
        thresholds[c], sweeps[c] = choose_threshold(coco_c, dets_c, image_ids, budget, grid, count_localization)
    return thresholds, sweeps
