"""Accuracy of the fast detector on a moldsim dataset, through the same path as inference.

Each finished sample is read (:func:`detector.capture.read_capture`) and run through
:meth:`detector.fast.pipeline.FastDetector.detect_capture` exactly as ``moldsim detect``
does; boxes are scored with pycocotools (:func:`detector.evaluate.coco_map50`, detections
down to a score of 0.01) and, at the detector's recommended threshold, with
:func:`detector.fast.metrics.operating_point` (recall of complete markers, false positives
per image).
"""

from __future__ import annotations

from pathlib import Path


#: score thresholds of the operating-point table ``moldsim evaluate`` prints
SWEEP = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


def evaluate_fast(det, dataset, image_ids=None, refine: bool = False, progress: bool = False,
                  fit_dots: bool = False) -> dict:
    """``{map50, ap50_per_class, n_images, n_gt, n_detections, at_threshold: {...}, sweep: [...],
    detections}``: ``at_threshold`` the operating point at the detector's thresholds (one per
    class where it has them, for each image's grid factor; its ``threshold`` ``{str(f):
    {str(category_id): threshold}}``), ``sweep`` the operating points (without the missed list) at
    each of the single thresholds :data:`SWEEP`.

    Parameters
    ----------
    det : :class:`detector.fast.pipeline.FastDetector`.
    dataset : dataset folder.
    image_ids : the images scored (default: every finished sample).
    refine : also refine the centres (slower; the box metrics do not use them).
    fit_dots : refine, as ``moldsim detect`` does with a view, the detections at or above the
        detector's lowest recommended threshold, with each sample's view (its ``meta.json``):
        an accepted dot fit's outline is then the dot's box, so the operating point is that of
        the boxes ``detect`` reports (mAP50 mixes them with the network's boxes below that
        threshold, which are not refined).
    """
    from detector.capture import read_capture
    from detector.dataset import load_dataset_index
    from detector.evaluate import coco_map50
    from detector.fast.metrics import operating_point_per_grid, sweep_thresholds
    from detector.fast.prep import grid_factor
    from detector.refine import view_for_capture
    from moldsim import dataset_format

    root = Path(dataset)
    manifest, coco = load_dataset_index(root)
    done = dataset_format.done_dirs(manifest)
    images = [im for im in coco["images"] if str(Path(im["file_name"]).parent) in done
              and (image_ids is None or int(im["id"]) in set(image_ids))]
    if progress:
        from tqdm import tqdm

        images = tqdm(images, desc="evaluate", unit="img")
    dets, grid_of = [], {}
    for im in images:
        folder = (root / im["file_name"]).parent
        cap = read_capture(folder)
        grid_of[int(im["id"])] = grid_factor(cap.camera.pixel_pitch_mm)
        view = view_for_capture(folder) if fit_dots else None
        dets.extend(det.detect_capture(cap, int(im["id"]), refine=refine or fit_dots, view=view, score_threshold=0.01,
                                       refine_min_score=det.score_threshold if fit_dots else 0.0))
    ids = [int(im["id"]) for im in images]
    result = coco_map50(coco, dets, ids)
    # each image at the thresholds of its grid factor (the same for every class without them)
    result["at_threshold"] = operating_point_per_grid(coco, dets, ids, grid_of, det.thresholds_by_category)
    result["sweep"] = sweep_thresholds(coco, dets, ids, SWEEP)
    result["detections"] = dets
    return result
