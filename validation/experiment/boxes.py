"""The experiment's boxes from the shipped fast detector (``measurement.boxes: detector``).

Each view is a window of the full-resolution sensor (``crop_px``, views.py). The fast
detector (detector/fast/, ``assets/detector/fast_centrenet.pt``) works on a coarse grid
of fixed *sensor* pitch (:data:`detector.fast.prep.GRID_PITCH_MM`: 8 sensor pixels of
3.45 um; a full 4096 x 3000 frame gives its 512 x 375 input). It is fully convolutional,
so the window runs through it at the grid pitch it was trained on: a full-resolution
640 x 640 window gives an 80 x 80 input (the superpixel factor of
:func:`detector.fast.prep.grid_factor`, exactly as ``moldsim detect`` runs a capture), and a
marker has the same size in grid pixels as in a full frame. A render coarser than the grid
(``render.resolution_scale`` < 0.25: per-angle pixels larger than a grid pixel) is brought
to the grid pitch by bilinear upsampling of its per-angle intensities (the tiny CI
configuration, 1/8 scale, is upsampled 2x). What differs from a full frame: the S0
normalisation (a percentile of S0) is the window's, and the window's border is closer.

Matching: the box of the view's target marker is the detection of class "cross" whose
box, grown by ``box_margin_px``, contains the marker's projected top-face centre, the
nearest by centre when several do; none is a *missed view* (an invalid observation with
its reason, like a rejected fit). The projected centre is the ground truth's; a real cell
projects the marker's nominal position through the measured pose, which moves it by
< 1 px at the tracker's errors, against boxes ~20-70 px wide: the match is the same.

Convention: pixels
    Boxes ``[x, y, w, h]`` in the per-angle frame of :mod:`moldsim.conventions` (integer
    = pixel centre), the window's frame, like every centre of the experiment.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np


#: Minimum score of a detection matched to the target (the decoder's peaks above it are
#: kept). The weights' recommended 0.61 was chosen for <= 0.05 false positives per whole
#: frame without a prior; here the position gate (a box must contain the projected marker)
#: does that job. Chosen on development views (seed 1, 12 views x 2 noise draws, none of
#: the experiment's; docs/experiment.md): at 0.61 the detector found 0 of 24 targets; every
#: cross peak above 0.02 that the gate kept was the target (IoU 0.21-0.82 with its true box).
GATED_SCORE_THRESHOLD = 0.02


def load_detector():
    """The shipped fast detector (:class:`detector.fast.pipeline.FastDetector`) at its
    recommended score threshold."""
    from detector.fast.pipeline import FastDetector

    return FastDetector()


def detector_record(det) -> dict:
    """What identifies the detector in ``summary.json``: weights file, sha256, threshold."""
    h = hashlib.sha256(det.path.read_bytes()).hexdigest()
    return {"weights": det.path.name, "sha256": h, "score_threshold": GATED_SCORE_THRESHOLD,
            "weights_recommended_threshold": det.thresholds["cross"],  # the targets are crosses
            "weights_recommended_thresholds": dict(det.thresholds),
            "weights_recommended_thresholds_by_grid": {str(f): dict(t) for f, t in det.thresholds_by_grid.items()},
            "classes": list(det.class_names)}


def recommended_thresholds(det, pixel_pitch_mm: float) -> dict:
    """The weights' recommended ``{class name: threshold}`` for a window of this pixel pitch:
    its grid factor's own where the weights have them and the window is on the shipped path
    (:meth:`FastDetector.thresholds_at`), else the per-class ones."""
    from detector.fast.prep import grid_factor

    return det.thresholds_at(grid_factor(pixel_pitch_mm)) if grid_ratio(pixel_pitch_mm) >= 1.0 else det.thresholds


def grid_ratio(pixel_pitch_mm: float) -> float:
    """Per-angle pixels per grid pixel: ``GRID_PITCH_MM / (2 pitch)`` (4 at 3.45 um; 0.5 for
    a 1/8-scale render)."""
    from detector.fast.prep import GRID_PITCH_MM

    return GRID_PITCH_MM / (2.0 * float(pixel_pitch_mm))


def detect(det, mosaic: np.ndarray, layout, pixel_pitch_mm: float, score_threshold: float | None = None) -> list[dict]:
    """The fast detector's boxes on one window (no refinement).

    Parameters
    ----------
    det : a :class:`~detector.fast.pipeline.FastDetector`.
    mosaic : (H, W) raw mosaic of the window, black level subtracted (DN, float).
    layout : mosaic layout; pixel_pitch_mm : the render's sensor pixel pitch (mm).
    score_threshold : minimum score kept; None = the weights' recommended one.

    Returns
    -------
    list of ``{"class": name, "bbox": [x, y, w, h] per-angle px, "score": float}``.
    """
    mosaic = np.ascontiguousarray(mosaic, dtype=np.float32)
    q = grid_ratio(pixel_pitch_mm)
    if q >= 1.0:  # the shipped path of `moldsim detect` (integer superpixel factor)
        dets = det.detect_mosaic(mosaic, layout, pixel_pitch_mm, 0.0, refine=False, score_threshold=score_threshold)
        return [{"class": det.class_names[det.category_ids.index(d["category_id"])], "bbox": d["bbox"],
                 "score": d["score"]} for d in dets]
    import cv2

    from detector.fast.prep import block_intensities, input_from_intensities

    i = block_intensities(mosaic, layout, 1)
    h, w = i[0].shape
    up = (int(round(w / q)), int(round(h / q)))
    # per-angle pixel centre x maps to grid (x + 0.5) / q - 0.5 under cv2.resize's
    # pixel-centre convention, the inverse of the mapping below
    x = input_from_intensities(*(cv2.resize(i[a], up, interpolation=cv2.INTER_LINEAR) for a in (0, 45, 90, 135)))
    boxes, scores, labels = det.boxes(x, score_threshold)  # a window finer than the grid: no factor of its own
    sx, sy = w / up[0], h / up[1]
    out = []
    for b, s, lab in zip(boxes, scores, labels):
        x0, y0 = (b[0] + 0.5) * sx - 0.5, (b[1] + 0.5) * sy - 0.5
        x1, y1 = (b[2] + 0.5) * sx - 0.5, (b[3] + 0.5) * sy - 0.5
        out.append({"class": det.class_names[int(lab) - 1], "bbox": [float(x0), float(y0), float(x1 - x0),
                                                                     float(y1 - y0)], "score": float(s)})
    return out


def iou(a, b) -> float:
    """Intersection over union of two ``[x, y, w, h]`` boxes."""
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def match(dets: list[dict], target_xy, margin_px: float) -> dict | None:
    """The target marker's detection (module docstring), or None."""
    u, v = (float(c) for c in target_xy)
    best, best_d = None, math.inf
    for d in dets:
        x, y, w, h = d["bbox"]
        if d["class"] != "cross" or not (x - margin_px <= u <= x + w + margin_px
                                         and y - margin_px <= v <= y + h + margin_px):
            continue
        dist = math.hypot(x + w / 2 - u, y + h / 2 - v)
        if dist < best_d:
            best, best_d = d, dist
    return best


def box_record(dets: list[dict], chosen: dict | None, meta: dict, recommended: dict) -> dict:
    """Per view: detections, the chosen box, its IoU with the target's true box, and the
    detections scoring at least the weights' ``recommended`` threshold of their class
    (``{class name: threshold}``, :func:`recommended_thresholds`) that match no
    marker of the view (IoU < 0.5 with every true box: false positives as the detector's
    own evaluation counts them; below it the decoder's weak peaks are not detections)."""
    truths = [t["bbox"] for t in meta["markers"] if t.get("bbox") is not None]
    target = meta["markers"][0].get("bbox")
    fp = sum(1 for d in dets if d["score"] >= recommended[d["class"]] and all(iou(d["bbox"], t) < 0.5 for t in truths))
    return {"detections": len(dets), "false_positives": fp,
            "box": None if chosen is None else [float(c) for c in chosen["bbox"]],
            "box_score": None if chosen is None else float(chosen["score"]),
            "box_iou": None if chosen is None or target is None else float(iou(chosen["bbox"], target))}


def summarise(rows_by_repeat: list[list[dict]], record: dict) -> dict:
    """``summary["detector"]``: the detector's recall of the target markers on the views
    attempted (visible enough), the chosen boxes' IoU, false positives, missed views."""
    tried = [(r, row) for r, rows in enumerate(rows_by_repeat) for row in rows if "detections" in row]
    found = [row for _, row in tried if row["box"] is not None]
    ious = np.array([row["box_iou"] for row in found if row["box_iou"] is not None])
    strong = [row for row in found if row["box_score"] >= record["weights_recommended_threshold"]]
    return {**record, "views_tried": len(tried), "views_found": len(found),
            "recall": len(found) / len(tried) if tried else math.nan,
            "recall_at_recommended_threshold": len(strong) / len(tried) if tried else math.nan,
            "box_iou_median": float(np.median(ious)) if len(ious) else math.nan,
            "box_iou_min": float(ious.min()) if len(ious) else math.nan,
            "false_positives_at_recommended_threshold": int(sum(row["false_positives"] for _, row in tried)),
            "missed": [{"repeat": r, "view": row["view"], "reason": row["reason"]}
                       for r, row in tried if row["box"] is None]}
