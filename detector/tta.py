"""Test-time augmentation: detect on a frame and its three mirror images, fuse the boxes.

Each mirror image is computed from the *mirrored Stokes images*, not by flipping the
network input: a mirror reverses the sense of every polarization angle, so an odd
number of mirrors negates S2 (Eq. 7: I45 and I135 swap; S1 and every DoLP unchanged).
The model then sees four physically valid frames; their detections are mapped back
and fused by score-weighted box fusion (:func:`fuse_detections`).

Convention: pixels, Stokes
    A horizontal mirror of a W-pixel-wide frame sends pixel centre x to W - 1 - x, so a
    box edge at x (a half-integer) goes to W - 1 - x; likewise vertically. AoLP is
    counter-clockwise in the image (:mod:`moldsim.conventions`): a mirror sends it to
    -AoLP (mod 180), which S2 -> -S2 gives.
"""

from __future__ import annotations

import numpy as np

#: (horizontal, vertical) mirrors of the four passes.
MIRRORS = ((False, False), (True, False), (False, True), (True, True))


def _mirror(a, horizontal: bool, vertical: bool) -> np.ndarray:
    a = np.asarray(a)
    if horizontal:
        a = a[:, ::-1]
    if vertical:
        a = a[::-1, :]
    return np.ascontiguousarray(a)


def mirror_stokes(s0, s1, s2, horizontal: bool, vertical: bool):
    """Stokes images (H, W) of the mirrored frame (see module docstring)."""
    out = [_mirror(a, horizontal, vertical) for a in (s0, s1, s2)]
    if horizontal != vertical:  # one mirror: the polarization's sense reverses
        out[2] = -out[2]
    return tuple(out)


def unmirror_boxes(boxes: np.ndarray, width: int, height: int, horizontal: bool, vertical: bool) -> np.ndarray:
    """(N, 4) xyxy boxes found in a mirrored frame, in the frame's own pixels."""
    b = np.array(boxes, dtype=np.float64).reshape(-1, 4)
    if horizontal:
        b[:, [0, 2]] = (width - 1) - b[:, [2, 0]]
    if vertical:
        b[:, [1, 3]] = (height - 1) - b[:, [3, 1]]
    return b


def fuse_detections(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, n_passes: int,
                    iou: float = 0.55) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Score-weighted box fusion of the detections of ``n_passes`` passes.

    Greedy, by score: each kept box gathers every box of its label overlapping it by
    >= ``iou``; the fused box is their score-weighted mean and its score their summed
    score / ``n_passes`` (a box found in one pass of four keeps a quarter of its score, so
    agreement between passes ranks first). Hand-written: torchvision has NMS but no box
    fusion, and the ``ensemble_boxes`` package wants boxes normalised to [0, 1].

    Parameters
    ----------
    boxes : (N, 4) xyxy. scores : (N,). labels : (N,) int. n_passes : passes pooled.

    Returns
    -------
    ``(boxes (M, 4), scores (M,), labels (M,))``, by decreasing score.
    """
    import torch
    import torchvision

    b = torch.as_tensor(np.asarray(boxes, dtype=np.float64).reshape(-1, 4))
    s = torch.as_tensor(np.asarray(scores, dtype=np.float64).reshape(-1))
    lab = torch.as_tensor(np.asarray(labels, dtype=np.int64).reshape(-1))
    if len(b) == 0:
        return np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64)
    keep = torchvision.ops.batched_nms(b, s, lab, iou)
    overlap = torchvision.ops.box_iou(b[keep], b)
    fused_b, fused_s = [], []
    for row, k in enumerate(keep):
        member = (overlap[row] >= iou) & (lab == lab[k])
        w = s[member]
        fused_b.append(((b[member] * w[:, None]).sum(0) / w.sum()).numpy())
        fused_s.append(min(1.0, float(w.sum()) / n_passes))
    order = np.argsort(-np.asarray(fused_s), kind="stable")
    return np.asarray(fused_b)[order], np.asarray(fused_s)[order], lab[keep].numpy()[order]


def detect_mirrored(model, name: str, s0, s1, s2, intensity_scale: float | None = None, invalid=None) -> dict:
    """Detections of ``model`` on a frame's Stokes images, fused over its four mirror images.

    Parameters
    ----------
    model : a torchvision detection model (eval mode is set here).
    name : the representation (:data:`detector.polarimetry.REPRESENTATIONS`).
    s0, s1, s2 : (H, W) Stokes images of the network-input frame.
    intensity_scale, invalid : as for :func:`detector.polarimetry.representation` (the
        scale defaults to the unmirrored frame's, so all four passes share it).

    Returns
    -------
    ``{"boxes": (M, 4) tensor, "scores": (M,), "labels": (M,)}`` in the frame's pixels,
    like a torchvision model's output.
    """
    import torch

    from detector.polarimetry import default_intensity_scale, representation

    h, w = np.shape(s0)
    scale = default_intensity_scale(s0) if intensity_scale is None else intensity_scale
    model.eval()
    device = next(model.parameters()).device
    all_b, all_s, all_l = [], [], []
    for hor, ver in MIRRORS:
        m = mirror_stokes(s0, s1, s2, hor, ver)
        bad = None if invalid is None else _mirror(invalid, hor, ver)
        img = torch.from_numpy(representation(name, *m, intensity_scale=scale, invalid=bad))
        with torch.no_grad():
            out = model([img.to(device)])[0]
        all_b.append(unmirror_boxes(out["boxes"].cpu().numpy(), w, h, hor, ver))
        all_s.append(out["scores"].cpu().numpy())
        all_l.append(out["labels"].cpu().numpy())
    b, s, lab = fuse_detections(np.concatenate(all_b), np.concatenate(all_s), np.concatenate(all_l), len(MIRRORS))
    return {"boxes": torch.as_tensor(b, dtype=torch.float32).reshape(-1, 4),
            "scores": torch.as_tensor(s, dtype=torch.float32), "labels": torch.as_tensor(lab, dtype=torch.int64)}
