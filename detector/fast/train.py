"""Training the fast detector (:mod:`detector.fast.net`) on a moldsim dataset.

``train_fast(FastTrainConfig(...))`` writes into ``out``: ``run_args.json`` (first), then
``model.pt`` (the weights of the best validation mAP50, with the score threshold chosen on
validation, see :func:`choose_threshold`), ``history.json`` and ``provenance.json``.

Data: every finished sample of the dataset(s) is read once (:func:`load_items`; several
datasets, e.g. renders at two resolution scales, through :func:`load_datasets`) into its
network input (:func:`detector.fast.prep.network_input`, the same function inference runs)
and its boxes on the input grid; the images are split train/val by
:func:`detector.dataset.split_image_ids` (``split_fractions``, default 85/15/0: the
held-out test is a separate dataset of another seed). Training items are random
``crop`` px windows (most on a marker), half of them with 1-3 polarized non-marker shapes
pasted in (hard negatives, :func:`detector.augment.paste_distractors`), half relit as under dimmer light plus
ambient light with the matching sensor noise (:mod:`detector.relight`), flipped and
transposed at random (S0 and DoLP are scalars: a mirror or a transpose of the image is a
valid image), with channel 0 scaled by a log-uniform gain in [0.7, 1.4].

Loss (CenterNet): the penalty-reduced focal loss on the heat maps (alpha 2, beta 4) with
Gaussian targets of sigma = max(0.8, box side / (6 S)) cells (S the output stride); L1 on
log-size and centre offset at each box's centre cell, weight 1 each.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from moldsim import dataset_format
from moldsim.errors import ConfigError


@dataclass
class FastTrainConfig:
    """Arguments of a fast-detector training run (px of the network input grid)."""

    dataset: str | tuple  # one dataset folder, or several (their images pooled, then split)
    out: str
    steps: int = 3000
    batch_size: int = 16
    crop: int = 160
    lr: float = 2e-3
    width: int = 16
    stride: int = 4  # output stride of the heat maps (detector.fast.net.STRIDES: 4, or 2)
    seed: int = 0
    split_seed: int = 0
    split_fractions: tuple = (0.85, 0.15, 0.0)
    val_every: int = 250
    relight: float = 0.5  # probability of relighting a training crop (dimmer + ambient, with its noise)
    init: str | None = None  # start from these fast-detector weights (continue a run)
    distractors: float = 0.5  # probability of pasting 1-3 polarized non-marker shapes into a crop
    # also thresholds per grid factor (choose_operating_point); off: measured noisier than the
    # pooled ones with ~25 validation images of a resolution (docs/fast_detector.md)
    thresholds_per_grid: bool = False
    # whether inference moves the dots' boxes onto their top face (detector.fast.dots), stored
    # in the weights (meta["recentre_dots"]): a choice made on validation for these weights
    recentre_dots: bool = True
    threads: int = 2
    progress: bool = True


def _to_grid(xy: np.ndarray, f: int) -> np.ndarray:
    return (np.asarray(xy, dtype=np.float64) + 0.5) / f - 0.5


class Item(NamedTuple):
    """One image: its block intensities, their S0 scale, boxes on the grid and its noise."""

    image_id: int
    intensities: np.ndarray  # (4, h, w) float32 block-mean DN at 0, 45, 90, 135 degrees, black level subtracted
    scale: float  # the frame's S0 scale (detector.fast.prep.s0_scale)
    boxes: np.ndarray  # (N, 4) xyxy grid px
    labels: np.ndarray  # (N,) 1-based
    factor: int  # superpixels per grid pixel
    noise: object  # detector.relight.SensorNoise of a block mean, or None

    def input(self) -> np.ndarray:
        """The network input of the whole frame (as inference computes it)."""
        from detector.fast.prep import input_from_intensities

        return input_from_intensities(*self.intensities, scale=self.scale)


def load_items(root, image_ids=None):
    """``[Item]`` of a dataset's finished samples (optionally only ``image_ids``), plus
    ``(coco, class_names, category_ids)``."""
    from detector.capture import read_capture
    from detector.dataset import load_dataset_index
    from detector.fast.prep import block_intensities, grid_factor, s0_scale, stokes_dolp
    from detector.relight import SensorNoise

    root = Path(root)
    manifest, coco = load_dataset_index(root)
    done = dataset_format.done_dirs(manifest)
    cats = sorted(coco["categories"], key=lambda c: c["id"])
    label_of = {int(c["id"]): k + 1 for k, c in enumerate(cats)}
    anns: dict[int, list] = {}
    for a in coco["annotations"]:
        anns.setdefault(int(a["image_id"]), []).append(a)
    items = []
    for im in sorted(coco["images"], key=lambda i: int(i["id"])):
        if str(Path(im["file_name"]).parent) not in done:
            continue
        if image_ids is not None and int(im["id"]) not in image_ids:
            continue
        sample = (root / im["file_name"]).parent
        cap = read_capture(sample)
        f = grid_factor(cap.camera.pixel_pitch_mm)
        i = block_intensities(cap.mosaic, cap.camera.mosaic_layout, f)
        stack = np.stack([i[0], i[45], i[90], i[135]])
        try:
            meta = json.loads((sample / dataset_format.META).read_text())
            noise = SensorNoise.from_meta(meta, cap.n_frames, float(f * f))
        except (OSError, ValueError, KeyError, TypeError):
            noise = None
        boxes, labels = [], []
        for a in anns.get(int(im["id"]), []):
            bx, by, bw, bh = a["bbox"]
            boxes.append([*_to_grid([bx, by], f), *_to_grid([bx + bw, by + bh], f)])
            labels.append(label_of[int(a["category_id"])])
        items.append(Item(int(im["id"]), stack, s0_scale(stokes_dolp(*stack)[0]),
                          np.array(boxes, np.float64).reshape(-1, 4), np.array(labels, np.int64), f, noise))
    return items, (coco, [c["name"] for c in cats], [int(c["id"]) for c in cats])


#: image ids of the k-th pooled dataset are offset by k times this (moldsim's ids are the
#: sample index, far below it)
POOLED_ID_STRIDE = 1_000_000


def load_datasets(roots):
    """:func:`load_items` of each dataset in ``roots`` (a folder or a sequence of them), pooled:
    the k-th dataset's image and annotation ids offset by ``k * POOLED_ID_STRIDE`` in its
    items and in one merged COCO dict. The datasets must share their categories."""
    roots = [roots] if isinstance(roots, (str, Path)) else list(roots)
    if len(roots) == 1:
        return load_items(roots[0])
    items, images, annotations, first = [], [], [], None
    for k, root in enumerate(roots):
        its, (coco, names, cat_ids) = load_items(root)
        if first is None:
            first = (coco, names, cat_ids)
        elif (names, cat_ids) != (first[1], first[2]):
            raise ConfigError(f"{root}: categories {list(zip(cat_ids, names))} differ from "
                              f"{roots[0]}'s {list(zip(first[2], first[1]))}")
        if any(int(im["id"]) >= POOLED_ID_STRIDE for im in coco["images"]):
            raise ConfigError(f"{root}: image ids must be below {POOLED_ID_STRIDE} to be pooled")
        off = k * POOLED_ID_STRIDE
        items += [it._replace(image_id=it.image_id + off) for it in its]
        images += [{**im, "id": int(im["id"]) + off} for im in coco["images"]]
        annotations += [{**a, "id": int(a["id"]) + off, "image_id": int(a["image_id"]) + off}
                        for a in coco["annotations"]]
    return items, ({**first[0], "images": images, "annotations": annotations}, first[1], first[2])


def pooled_split(train_args: dict, dataset) -> dict[str, list[int]] | None:
    """The train/val/test image ids *of* ``dataset`` in the split a run made of its pooled
    datasets (:func:`load_datasets`: ids offset by ``k * POOLED_ID_STRIDE``, then
    :func:`detector.dataset.split_image_ids` over the finished samples of all of them), in
    ``dataset``'s own ids; None when ``dataset`` is not one of the run's
    (``train_args["dataset"]``, compared as resolved paths)."""
    from detector.dataset import load_dataset_index, split_image_ids

    roots = train_args.get("dataset")
    roots = [roots] if isinstance(roots, str) else list(roots or [])
    resolved = [Path(r).resolve() for r in roots]
    want = Path(dataset).resolve()
    if want not in resolved:
        return None
    k_want = resolved.index(want)
    ids = []
    for k, root in enumerate(roots):
        manifest, coco = load_dataset_index(Path(root))
        done = dataset_format.done_dirs(manifest)
        ids += [int(im["id"]) + k * POOLED_ID_STRIDE for im in coco["images"]
                if str(Path(im["file_name"]).parent) in done]
    split = split_image_ids(ids, tuple(train_args.get("split_fractions", (0.85, 0.15, 0.0))),
                            int(train_args.get("split_seed", 0)))
    lo = k_want * POOLED_ID_STRIDE
    return {name: [i - lo for i in v if lo <= i < lo + POOLED_ID_STRIDE] for name, v in split.items()}


def targets(boxes, labels, shape, num_classes: int, stride: int = 4):
    """CenterNet targets on the output grid (``stride`` input px a cell) of an input of
    ``shape`` (h, w).

    Returns
    -------
    heat (K, h/S, w/S) float32 Gaussian peaks; reg (4, ...) log w, log h, dx, dy;
    mask (h/S, w/S) float32 = 1 at each box's centre cell.
    """
    S = int(stride)
    h, w = shape[0] // S, shape[1] // S
    heat = np.zeros((num_classes, h, w), np.float32)
    reg = np.zeros((4, h, w), np.float32)
    mask = np.zeros((h, w), np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    for b, lab in zip(boxes, labels):
        bw, bh = b[2] - b[0], b[3] - b[1]
        cx, cy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
        u, v = (cx + 0.5) / S - 0.5, (cy + 0.5) / S - 0.5  # in output cells
        iu, iv = int(np.floor(u + 0.5)), int(np.floor(v + 0.5))
        if not (0 <= iu < w and 0 <= iv < h) or bw < 1 or bh < 1:
            continue
        sigma = max(0.8, min(bw, bh) / (6 * S))
        g = np.exp(-((xx - iu) ** 2 + (yy - iv) ** 2) / (2 * sigma * sigma)).astype(np.float32)
        np.maximum(heat[lab - 1], g, out=heat[lab - 1])
        reg[:, iv, iu] = (np.log(bw), np.log(bh), u - iu, v - iv)
        mask[iv, iu] = 1.0
    return heat, reg, mask


def _crop(item: Item, rng, size: int, relight_p: float = 0.5, distract_p: float = 0.0):
    """A random ``size`` square window (2 in 3 centred near a marker) of an item as network
    input; with probability ``distract_p`` 1-3 polarized non-marker shapes pasted clear of
    the markers (:func:`detector.augment.paste_distractors`); relit
    (:func:`detector.relight.relight`: light x0.2-1, ambient up to 0.2 x the mean, with its
    noise) with probability ``relight_p``; mirrored/transposed at random."""
    from detector.fast.prep import input_from_intensities
    from detector.relight import relight

    x, boxes, labels = item.intensities, item.boxes, item.labels
    c, h, w = x.shape
    if len(boxes) and rng.random() < 2 / 3:
        b = boxes[rng.integers(len(boxes))]
        cx, cy = (b[0] + b[2]) / 2 + rng.uniform(-0.4, 0.4) * size, (b[1] + b[3]) / 2 + rng.uniform(-0.4, 0.4) * size
        x0, y0 = int(round(cx - size / 2)), int(round(cy - size / 2))
    else:
        x0 = int(rng.integers(-size // 4, max(1 - size // 4, w - 3 * size // 4)))
        y0 = int(rng.integers(-size // 4, max(1 - size // 4, h - 3 * size // 4)))
    win = np.zeros((c, size, size), np.float32)
    sx0, sy0, sx1, sy1 = max(0, x0), max(0, y0), min(w, x0 + size), min(h, y0 + size)
    if sx1 > sx0 and sy1 > sy0:
        win[:, sy0 - y0: sy1 - y0, sx0 - x0: sx1 - x0] = x[:, sy0:sy1, sx0:sx1]
    bx = boxes - np.array([x0, y0, x0, y0], np.float64)
    if distract_p > 0 and rng.random() < distract_p:  # hard negatives, clear of the markers' boxes
        from detector.augment import paste_distractors

        win = paste_distractors(win, rng, int(rng.integers(1, 4)), avoid_boxes=bx, max_size=max(8, size // 3))
    scale = item.scale
    if item.noise is not None and rng.random() < relight_p:
        factor = float(np.exp(rng.uniform(np.log(0.2), 0.0)))
        ambient = float(rng.uniform(0.0, 0.2)) * float(x.mean())
        win = relight(win, factor, ambient, item.noise, rng)
        scale = factor * scale + 2 * ambient
    out = input_from_intensities(*win, scale=scale)
    cxs, cys = (bx[:, 0] + bx[:, 2]) / 2, (bx[:, 1] + bx[:, 3]) / 2
    keep = (cxs >= 0) & (cxs < size) & (cys >= 0) & (cys < size)
    bx, lab = bx[keep], labels[keep]
    if rng.random() < 0.5:  # mirror left-right: x -> size - 1 - x
        out = out[:, :, ::-1]
        bx = np.stack([size - 1 - bx[:, 2], bx[:, 1], size - 1 - bx[:, 0], bx[:, 3]], axis=1)
    if rng.random() < 0.5:  # mirror up-down
        out = out[:, ::-1, :]
        bx = np.stack([bx[:, 0], size - 1 - bx[:, 3], bx[:, 2], size - 1 - bx[:, 1]], axis=1)
    if rng.random() < 0.5:  # transpose
        out = out.transpose(0, 2, 1)
        bx = bx[:, [1, 0, 3, 2]]
    out = np.ascontiguousarray(out)
    out[0] *= np.float32(np.exp(rng.uniform(np.log(0.7), np.log(1.4))))
    return out, bx.reshape(-1, 4), lab


def focal_loss(logits, heat):
    """CenterNet's penalty-reduced pixel-wise focal loss, normalised by the number of peaks."""
    import torch

    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = heat.eq(1).float()
    neg = 1 - pos
    pos_loss = torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = torch.log(1 - p) * p ** 2 * (1 - heat) ** 4 * neg
    n = pos.sum().clamp(min=1)
    return -(pos_loss.sum() + neg_loss.sum()) / n


def predict_items(net, items, category_ids, score_floor: float = 0.01) -> list[dict]:
    """COCO results (per-angle boxes) of the network on whole items, no refinement."""
    import torch

    from detector.fast.net import decode, pad_to
    from detector.fast.prep import grid_to_per_angle

    net.eval()
    dets = []
    with torch.inference_mode():
        for it in items:
            image_id, f = it.image_id, it.factor
            heat, box = net(torch.from_numpy(pad_to(it.input()))[None])
            boxes, scores, labels = decode(heat[0], box[0], score_floor, stride=net.stride)
            boxes = np.concatenate([grid_to_per_angle(boxes[:, :2], f), grid_to_per_angle(boxes[:, 2:], f)], 1)
            for b, s, lab in zip(boxes, scores, labels):
                dets.append({"image_id": image_id, "category_id": int(category_ids[lab - 1]),
                             "bbox": [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])],
                             "score": float(s)})
    return dets


def train_fast(cfg: FastTrainConfig) -> dict:
    """Train per ``cfg``; returns ``{"model", "best_val_map50", "score_threshold" (the single
    one), "class_score_thresholds" (in use), "class_score_thresholds_by_grid" (``{str(f):
    {class: threshold}}``, :func:`choose_operating_point`), "seconds", "val_at_threshold" (at
    those), ...}``."""
    import torch

    from detector.dataset import split_image_ids
    from detector.evaluate import coco_map50
    from detector.fast.net import build_net
    from moldsim.provenance import record_run

    if cfg.steps < 1 or cfg.batch_size < 1 or cfg.crop < 32 or cfg.crop % 16 or not cfg.lr > 0:
        raise ConfigError("train-fast: steps and batch size must be >= 1, crop a multiple of 16 >= 32 px, lr > 0")
    torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    items, (coco, class_names, category_ids) = load_datasets(cfg.dataset)
    if not items:
        names = cfg.dataset if isinstance(cfg.dataset, str) else ", ".join(cfg.dataset)
        raise ConfigError(f"{names}: no finished samples")
    split = split_image_ids([it.image_id for it in items], cfg.split_fractions, cfg.split_seed)
    train_items = [it for it in items if it.image_id in set(split["train"])]
    val_items = [it for it in items if it.image_id in set(split["val"])]
    args = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}
    record_run(out, "train-fast", args, folder=True, split_sizes={k: len(v) for k, v in split.items()})
    net = build_net(len(class_names), 2, cfg.width, cfg.stride)
    if cfg.init is not None:
        from detector.fast.net import load_fast

        start, start_meta = load_fast(cfg.init)
        theirs = (start_meta["class_names"], int(start_meta["width"]), int(start_meta.get("stride", 4)))
        if theirs != (class_names, cfg.width, cfg.stride):
            raise ConfigError(f"{cfg.init}: classes/width/stride {theirs[0]}/{theirs[1]}/{theirs[2]} differ "
                              f"from the dataset's/--width/--stride {class_names}/{cfg.width}/{cfg.stride}")
        net.load_state_dict(start.state_dict())
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.steps, pct_start=0.1)
    history, best, point = [], -2.0, {}
    losses = []
    for step in range(cfg.steps):
        net.train()
        xs, hs, rs, ms = [], [], [], []
        for _ in range(cfg.batch_size):
            x, b, lab = _crop(train_items[rng.integers(len(train_items))], rng, cfg.crop, cfg.relight, cfg.distractors)
            h, r, m = targets(b, lab, x.shape[1:], len(class_names), cfg.stride)
            xs.append(x), hs.append(h), rs.append(r), ms.append(m)
        x, heat, reg, mask = (torch.from_numpy(np.stack(a)) for a in (xs, hs, rs, ms))
        logits, pred = net(x)
        n = mask.sum().clamp(min=1)
        reg_loss = (torch.abs(pred - reg) * mask[:, None]).sum() / n
        loss = focal_loss(logits, heat) + reg_loss
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        last = step + 1 == cfg.steps
        if (step + 1) % cfg.val_every == 0 or last:
            dets = predict_items(net, val_items, category_ids) if val_items else []
            val = coco_map50(coco, dets, [it.image_id for it in val_items]) if val_items else {"map50": -1.0}
            rec = {"step": step + 1, "loss": float(np.mean(losses)), "val_map50": val["map50"],
                   "seconds": time.perf_counter() - t_start}
            losses = []
            history.append(rec)
            if cfg.progress:
                print(f"step {rec['step']}/{cfg.steps}: loss {rec['loss']:.4f}, val mAP50 {rec['val_map50']:.4f}, "
                      f"{rec['seconds']:.0f} s", flush=True)
            if val["map50"] >= best:  # saved at once: an interrupted run keeps its best weights
                best = val["map50"]
                point = _save_best(out, net, cfg, args, class_names, category_ids, coco, val_items, dets, best, rec)
            (out / "history.json").write_text(json.dumps(history, indent=2))
    seconds = time.perf_counter() - t_start
    return {"model": str(out / "model.pt"), "best_val_map50": best, "score_threshold": point["single_score_threshold"],
            "class_score_thresholds": point["class_score_thresholds"],
            "class_score_thresholds_by_grid": point.get("class_score_thresholds_by_grid", {}), "seconds": seconds,
            "val_at_threshold": point, "history": history}


def _save_best(out, net, cfg, args, class_names, category_ids, coco, val_items, dets, val_map50, rec) -> dict:
    """Choose the thresholds on validation and write ``model.pt`` (+ threshold_sweep.json);
    returns the validation operating point at the per-class thresholds (its ``threshold``),
    with ``single_score_threshold`` and ``class_score_thresholds`` added."""
    from detector.fast.net import save_fast

    factors = {it.image_id: it.factor for it in val_items} if cfg.thresholds_per_grid else None
    meta, sweep, point = choose_operating_point(coco, dets, [it.image_id for it in val_items], class_names,
                                                category_ids, factors)
    meta.update({"width": cfg.width, "in_channels": 2, "val_map50": val_map50, "step": rec["step"],
                 "recentre_dots": bool(cfg.recentre_dots), "train_args": args})
    save_fast(out / "model.pt", net, meta)
    (out / "threshold_sweep.json").write_text(json.dumps(sweep, indent=1))
    return {**point, "single_score_threshold": meta["score_threshold"],
            "class_score_thresholds": meta["class_score_thresholds"],
            "class_score_thresholds_by_grid": meta.get("class_score_thresholds_by_grid", {})}


#: a grid factor gets thresholds of its own where the validation split holds this many of its images
MIN_GRID_IMAGES = 10


def choose_operating_point(coco, dets, ids, class_names, category_ids, factors=None, count_localization=True):
    """The recommended thresholds of a detector from its validation detections: one per class
    (:func:`detector.fast.metrics.choose_class_thresholds`), and the single one of
    :func:`~detector.fast.metrics.choose_threshold` beside it; with ``factors``
    (``{image_id: grid factor}``), also one per class for each grid factor of at least
    :data:`MIN_GRID_IMAGES` validation images, chosen on those alone (the network's scores
    need not be calibrated alike at every resolution), in
    ``meta["class_score_thresholds_by_grid"]`` ``{str(f): {class name: threshold}}``.
    ``count_localization``: :func:`detector.fast.metrics.choose_threshold`'s.
    Returns ``(meta entries, sweeps, validation operating point at the thresholds in use)``."""
    from detector.fast.metrics import (choose_class_thresholds, choose_threshold, operating_point,
                                       operating_point_per_grid)

    def by_name(per_category: dict) -> dict:
        return {name: per_category[int(c)] for name, c in zip(class_names, category_ids)}

    thr, sweep = choose_threshold(coco, dets, ids, count_localization=count_localization)
    per, per_sweeps = choose_class_thresholds(coco, dets, ids, category_ids, count_localization=count_localization)
    named = by_name(per)
    by_grid, grid_sweeps = {}, {}
    for f in sorted({int(factors[i]) for i in ids} if factors else ()):
        ids_f = [i for i in ids if int(factors[i]) == f]
        if len(ids_f) >= MIN_GRID_IMAGES:
            per_f, sweeps_f = choose_class_thresholds(coco, dets, ids_f, category_ids,
                                                      count_localization=count_localization)
            by_grid[f] = per_f
            grid_sweeps[str(f)] = by_name(sweeps_f)
    if by_grid:
        point = operating_point_per_grid(coco, dets, ids, {i: int(factors[i]) for i in ids},
                                         lambda f: by_grid.get(f, per))
    else:
        point = operating_point(coco, dets, ids, per) if ids else {"threshold": per}
    point = {k: v for k, v in point.items() if k != "missed_complete"}
    meta = {"class_names": class_names, "category_ids": category_ids, "score_threshold": thr,
            "class_score_thresholds": named, "val_at_threshold": point}
    if by_grid:
        meta["class_score_thresholds_by_grid"] = {str(f): by_name(cut) for f, cut in by_grid.items()}
    sweeps = {"single": sweep, **by_name(per_sweeps)}
    if grid_sweeps:
        sweeps["by_grid"] = grid_sweeps
    return meta, sweeps, point
