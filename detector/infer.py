"""Running a trained detector on captures; results in the COCO results format.

Each detection is ``{image_id, category_id, bbox [x, y, w, h], score, keypoints [x, y, 2]}``
in the per-angle frame. The keypoint comes from a *centre function*
``centre_fn(boxes (N, 4) xyxy, capture) -> (N, 2)``; the default :func:`box_centre` takes
the box centre. The accurate refiner can be swapped in by passing another function.

Inputs are prepared exactly as in training (:mod:`detector.dataset`): demosaic with the
checkpoint's method, area-resize to the checkpoint's image size, the representation,
with saturated superpixels flagged (their polarization channels are zeroed).

Convention: pixels
    Boxes and keypoints are in the per-angle frame of :mod:`moldsim.conventions`
    (integer = pixel centre); resized coordinates map back with ``(x + 0.5) / s - 0.5``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from detector.capture import Capture, read_capture
from detector.demosaic import REFINE_DEMOSAIC
from moldsim.conventions import POLARIZER_ANGLES

CentreFn = Callable[[np.ndarray, Capture], np.ndarray]


def box_centre(boxes: np.ndarray, capture: Capture | None = None) -> np.ndarray:
    """Default centre function: the centres of ``boxes`` (N, 4) xyxy -> (N, 2)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2], axis=1)


def refined_centre(image: str = "dolp", method: str = "model", demosaic: str = REFINE_DEMOSAIC,
                   use_view: bool = True, view_file=None) -> CentreFn:
    """A centre function that refines each box with :func:`detector.refine.refine_crosses`
    on the capture's ``image`` demosaiced by ``demosaic`` (default
    :data:`detector.demosaic.REFINE_DEMOSAIC`, not the network's demosaic) (``s0``, ``dolp``, ... see :func:`detector.polarimetry.image_by_name`),
    or ``"mosaic"``: :func:`detector.refine.mosaic.refine_crosses_mosaic` on the raw mosaic
    (the model method with the view; without one every box is rejected), or ``"auto"``: the
    mosaic where the capture carries its full view, else DoLP
    (:func:`detector.refine.resolve_refine_image`).
    With ``use_view`` the "model" refiner gets the capture's view
    (:func:`detector.refine.view_for_capture`: ``view_file``, else a sample's meta.json).

    Rejected boxes get NaN centres (the results then carry ``v = 0``).
    """

    def centre(boxes: np.ndarray, capture: Capture | None = None) -> np.ndarray:
        from detector.polarimetry import image_by_name
        from detector.refine import refine_crosses, resolve_refine_image, view_for_capture
        from detector.refine.view import CameraIntrinsics

        if capture is None:
            raise ValueError("refined_centre needs the capture")
        view = view_for_capture(capture.source, view_file, capture.crop_origin) \
            if use_view and method == "model" else None
        name = resolve_refine_image(image, method, view)  # "auto": the mosaic with a full view
        stokes = None
        if isinstance(view, CameraIntrinsics):  # intrinsics alone: the panel's pose from the markers on S0
            from detector.refine.height_field import resolve_view

            stokes = capture.stokes(demosaic, saturated_as_nan=True)
            view = resolve_view(view, np.asarray(stokes[0], dtype=np.float64), boxes)
        if name == "mosaic":  # the relief fit on the raw mosaic's own pixels (detector.refine.mosaic)
            from detector.refine.mosaic import refine_crosses_mosaic

            fits = refine_crosses_mosaic(capture.mosaic, capture.layout, np.asarray(boxes, dtype=np.float64), view,
                                         saturated=capture.saturated)
        else:
            img = image_by_name(*(stokes or capture.stokes(demosaic, saturated_as_nan=True)), name)
            fits = refine_crosses(np.asarray(img, dtype=np.float64), np.asarray(boxes, dtype=np.float64),
                                  method=method, view=view)
        return np.array([[f.x, f.y] for f in fits], dtype=np.float64).reshape(-1, 2)

    return centre


def capture_stokes(capture: Capture, meta: dict):
    """``(s0, s1, s2, saturated, scale)`` of a capture at a checkpoint's image size."""
    from detector.dataset import resize_scale, resize_stack
    from moldsim.conventions import stokes_from_intensities

    per = capture.per_angle(meta["demosaic"])
    stack = np.stack([per[a] for a in POLARIZER_ANGLES])
    scale = resize_scale(stack.shape[2], stack.shape[1], int(meta["image_size"]))
    stack = resize_stack(stack, scale)
    sat = capture.saturated_per_angle().astype(np.uint8)[None]
    sat = resize_stack(sat.astype(np.float32), scale)[0] > 0  # any saturated pixel flags the output pixel
    return (*stokes_from_intensities(*stack), sat, scale)


def prepare_capture(capture: Capture, meta: dict):
    """``(image tensor (C, H', W'), scale)`` of a capture for a checkpoint's model."""
    import torch

    from detector.polarimetry import representation

    s0, s1, s2, sat, scale = capture_stokes(capture, meta)
    img = representation(meta["representation"], s0, s1, s2, invalid=sat)
    return torch.from_numpy(img), scale


def _to_results(output: dict, scale: float, image_id: int, category_ids, score_threshold: float,
                centre_fn: CentreFn, capture: Capture | None) -> list[dict]:
    from detector.dataset import unscale_coords

    boxes = output["boxes"].detach().cpu().numpy().astype(np.float64).reshape(-1, 4)
    scores = output["scores"].detach().cpu().numpy()
    labels = output["labels"].detach().cpu().numpy()
    keep = scores >= score_threshold
    boxes, scores, labels = boxes[keep], scores[keep], labels[keep]
    boxes = np.concatenate([unscale_coords(boxes[:, :2], scale), unscale_coords(boxes[:, 2:], scale)], axis=1)
    centres = centre_fn(boxes, capture) if len(boxes) else np.zeros((0, 2))
    out = []
    for b, s, lab, c in zip(boxes, scores, labels, centres):
        ok = bool(np.isfinite(c).all())  # a refiner's rejection: the box centre, with v = 0
        c = c if ok else np.array([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2])
        out.append({"image_id": int(image_id), "category_id": int(category_ids[int(lab) - 1]),
                    "bbox": [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])],
                    "score": float(s), "keypoints": [float(c[0]), float(c[1]), 2 if ok else 0]})
    return out


def predict_batch(model, meta: dict, batch, score_threshold: float = 0.0) -> list[dict]:
    """Detections for dataset items ``[(image, target), ...]`` (targets give id and scale)."""
    import torch

    model.eval()
    device = next(model.parameters()).device
    with torch.no_grad():
        outputs = model([img.to(device) for img, _ in batch])
    dets = []
    for (_, tgt), out in zip(batch, outputs):
        dets.extend(_to_results(out, float(tgt["scale"]), int(tgt["image_id"]), meta["category_ids"],
                                score_threshold, box_centre, None))
    return dets


def detect_capture(model, meta: dict, capture: Capture, image_id: int = 1, score_threshold: float = 0.05,
                   centre_fn: CentreFn = box_centre, tta: bool = False) -> list[dict]:
    """Detections (COCO results) on one capture; ``tta``: fused over the frame's four
    mirror images (:func:`detector.tta.detect_mirrored`, four times the time)."""
    import torch

    if tta:
        from detector.tta import detect_mirrored

        s0, s1, s2, sat, scale = capture_stokes(capture, meta)
        out = detect_mirrored(model, meta["representation"], s0, s1, s2, invalid=sat)
        return _to_results(out, scale, image_id, meta["category_ids"], score_threshold, centre_fn, capture)
    img, scale = prepare_capture(capture, meta)
    model.eval()
    with torch.no_grad():
        out = model([img.to(next(model.parameters()).device)])[0]
    return _to_results(out, scale, image_id, meta["category_ids"], score_threshold, centre_fn, capture)


def detect_markers(model, capture_path: str | Path, camera=None, score_threshold: float = 0.5,
                   centre_fn: CentreFn = box_centre, tta: bool = False) -> list[dict]:
    """Markers found in one capture file/folder: the false-positive check on real captures.

    Parameters
    ----------
    model : a checkpoint path, or a ``(model, meta)`` pair from
        :func:`detector.model.load_checkpoint`.
    capture_path : raw file, burst folder or sample folder.
    camera : CameraModel, camera YAML path, or None (see :func:`detector.capture.read_capture`).
    score_threshold : minimum score kept.
    tta : fuse the detections of the frame's four mirror images (:mod:`detector.tta`).

    Returns
    -------
    list of COCO result dicts (empty when no marker is found).
    """
    if isinstance(model, (str, Path)):
        from detector.model import load_checkpoint

        model = load_checkpoint(model)
    net, meta = model
    return detect_capture(net, meta, read_capture(capture_path, camera), 1, score_threshold, centre_fn, tta)
