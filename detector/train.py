"""Training the approximate detector (paper §4.2: Faster R-CNN, Adam, batch 8, 100 epochs).

``train(TrainConfig(...))`` writes into ``out``:

* ``run_args.json`` the configuration, versions and split sizes (written first);
* ``model.pt``     the checkpoint with the best validation mAP50 (the last epoch if the
                   validation split is empty);
* ``last.pt``      the checkpoint of the last epoch;
* ``history.json`` per-epoch mean loss, validation mAP50 and seconds.

Channel normalisation (the model transform's ``image_mean``/``image_std``) is measured
on the training split without augmentation and stored in the checkpoint.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from moldsim.errors import ConfigError
from moldsim.provenance import record_run


@dataclass
class TrainConfig:
    """Arguments of a training run (units: px, epochs, learning rate per step)."""

    dataset: str
    out: str
    representation: str = "dolp"
    augment: str = "none"
    model: str = "r50"
    epochs: int = 100
    image_size: int = 800
    batch_size: int = 8
    lr: float = 1e-4
    weights: str | None = None
    seed: int = 0
    split_seed: int = 0
    split_fractions: tuple = (0.65, 0.15, 0.20)
    demosaic: str = "superpixel"
    workers: int = 0
    device: str = "auto"
    max_steps_per_epoch: int | None = None
    crop_size: int | None = None  # train on random windows of this side (px, network-input frame)
    cache: bool = False  # keep resized training images in memory
    distractors: int = 0  # paste up to this many polarized non-marker shapes per training item
    relight: float = 0.0  # probability of relighting a training item (dimmer + ambient light, its noise)
    schedule: str = "constant"  # or "cosine": linear warm-up, then cosine decay to 0 over all steps
    warmup_steps: int = 100
    val_every: int = 1  # validate (and pick model.pt) every this many epochs, and after the last
    progress: bool = True
    detector_kwargs: dict = field(default_factory=dict)  # torchvision FasterRCNN options


SCHEDULES = ("constant", "cosine")


def lr_factor(step: int, total_steps: int, schedule: str, warmup_steps: int) -> float:
    """Learning-rate multiplier at optimiser ``step`` (0-based) of ``total_steps``.

    "constant": 1. "cosine": linear warm-up over ``warmup_steps``, then half a cosine from
    1 to 0 at ``total_steps`` (from-scratch detectors are unstable at full rate early on).
    """
    import math

    if schedule == "constant":
        return 1.0
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(1, total_steps - warmup_steps)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - warmup_steps) / span)))


def proposal_kwargs(proposals: int | None) -> dict:
    """FasterRCNN options keeping ``proposals`` RPN proposals per image (train and test)
    and sampling at most that many RoIs per image for the box head; {} = torchvision's
    defaults (2000/1000 proposals, 512 RoIs). Fewer is much faster on a CPU."""
    if proposals is None:
        return {}
    n = int(proposals)
    if n < 1:
        raise ConfigError(f"proposals: must be >= 1, got {n}")
    return {"rpn_pre_nms_top_n_train": 2 * n, "rpn_post_nms_top_n_train": n, "rpn_pre_nms_top_n_test": 2 * n,
            "rpn_post_nms_top_n_test": n, "box_batch_size_per_image": min(512, n)}


def resolve_device(name: str):
    """``torch.device`` for "auto" (CUDA if available, else CPU), "cpu", "cuda" or "cuda:N"."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device: {name!r} requested but torch sees no CUDA device")
    try:
        return torch.device(name)
    except RuntimeError:
        raise ConfigError(f"device: {name!r} is not a torch device name") from None


def _datasets(cfg: TrainConfig):
    from detector.dataset import MoldsimDetectionDataset

    common = dict(representation=cfg.representation, image_size=cfg.image_size, seed=cfg.seed,
                  split_seed=cfg.split_seed, split_fractions=cfg.split_fractions, demosaic=cfg.demosaic)
    train_ds = MoldsimDetectionDataset(cfg.dataset, "train", augment=cfg.augment, crop_size=cfg.crop_size,
                                       cache=cfg.cache, distractors=cfg.distractors, relight=cfg.relight,
                                       **common)
    val_ds = MoldsimDetectionDataset(cfg.dataset, "val", augment="none", cache=cfg.cache, **common)
    if len(train_ds) == 0:
        raise ConfigError(f"{cfg.dataset}: the training split is empty ({len(train_ds.splits['all'])} images)")
    return train_ds, val_ds


def train(cfg: TrainConfig) -> dict:
    """Train per ``cfg``; returns ``{"model": path, "history": [...], "best_val_map50": x}``."""
    import numpy as np
    import torch
    from torch.utils.data import DataLoader

    from detector.dataset import channel_stats, collate_detection
    from detector.evaluate import evaluate_dataset
    from detector.model import build_model, save_checkpoint
    from detector.polarimetry import n_channels

    if cfg.epochs < 1 or cfg.batch_size < 1 or cfg.image_size < 32 or not cfg.lr > 0:
        raise ConfigError("train: epochs and batch size must be >= 1, image size >= 32 px, lr > 0")
    if cfg.val_every < 1:
        raise ConfigError(f"train: val every must be >= 1 epoch, got {cfg.val_every}")
    if cfg.crop_size is not None and cfg.crop_size < 32:
        raise ConfigError(f"train: crop size must be >= 32 px, got {cfg.crop_size}")
    if cfg.schedule not in SCHEDULES or cfg.warmup_steps < 0:
        raise ConfigError(f"train: schedule must be one of {', '.join(SCHEDULES)} and warm-up steps >= 0")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)  # weight init and torchvision's RPN/RoI sampling
    train_ds, val_ds = _datasets(cfg)
    mean, std = channel_stats(train_ds)
    meta = {"model": cfg.model, "representation": train_ds.representation, "image_size": int(cfg.image_size),
            "class_names": train_ds.class_names, "category_ids": train_ds.category_ids,
            "in_channels": n_channels(train_ds.representation), "image_mean": mean, "image_std": std,
            "demosaic": cfg.demosaic, "detector_kwargs": dict(cfg.detector_kwargs),
            "train_args": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}}
    record_run(out, "train", meta["train_args"], folder=True,
               split_sizes={k: len(v) for k, v in train_ds.splits.items()}, image_mean=mean, image_std=std)
    model = build_model(cfg.model, len(train_ds.class_names), meta["in_channels"], mean, std, cfg.image_size,
                        cfg.weights, **cfg.detector_kwargs)
    device = resolve_device(cfg.device)
    model.to(device)
    optimiser = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.lr)
    loader = DataLoader(train_ds, batch_size=cfg.batch_size, shuffle=True, num_workers=cfg.workers,
                        collate_fn=collate_detection, generator=torch.Generator().manual_seed(cfg.seed))
    steps_per_epoch = len(loader) if cfg.max_steps_per_epoch is None else min(len(loader), cfg.max_steps_per_epoch)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimiser, lambda k: lr_factor(k, cfg.epochs * steps_per_epoch, cfg.schedule, cfg.warmup_steps))
    history, best = [], None
    for epoch in range(cfg.epochs):
        train_ds.set_epoch(epoch)
        model.train()
        t0, losses = time.perf_counter(), []
        batches = loader
        if cfg.progress:
            from tqdm import tqdm

            batches = tqdm(loader, desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="batch", leave=False)
        for step, (images, targets) in enumerate(batches):
            if cfg.max_steps_per_epoch is not None and step >= cfg.max_steps_per_epoch:
                break
            images = [im.to(device) for im in images]
            targets = [{k: v.to(device) for k, v in t.items() if k in ("boxes", "labels")} for t in targets]
            loss_dict = model(images, targets)
            loss = sum(loss_dict.values())
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            scheduler.step()
            losses.append(float(loss.detach()))
            if cfg.progress:
                batches.set_postfix(loss=f"{losses[-1]:.3f}")
        train_s = time.perf_counter() - t0
        validate = len(val_ds) and ((epoch + 1) % cfg.val_every == 0 or epoch + 1 == cfg.epochs)
        val_map = evaluate_dataset(model, meta, val_ds)["map50"] if validate else None
        record = {"epoch": epoch + 1, "loss": float(np.mean(losses)) if losses else None, "val_map50": val_map,
                  "train_seconds": train_s, "steps": len(losses), "lr": float(optimiser.param_groups[0]["lr"])}
        history.append(record)
        if cfg.progress:
            print(f"epoch {epoch + 1}/{cfg.epochs}: loss {record['loss']:.4f}, val mAP50 "
                  f"{'n/a' if val_map is None else f'{val_map:.3f}'}, {train_s:.1f} s")
        ckpt_meta = {**meta, "epoch": epoch + 1, "metrics": record}
        save_checkpoint(out / "last.pt", model, ckpt_meta)
        if not len(val_ds):  # nothing to choose by: the last epoch
            best = -1.0
            save_checkpoint(out / "model.pt", model, ckpt_meta)
        elif val_map is not None and (best is None or val_map > best):
            best = val_map
            save_checkpoint(out / "model.pt", model, ckpt_meta)
        (out / "history.json").write_text(json.dumps(history, indent=2))
    return {"model": str(out / "model.pt"), "history": history, "best_val_map50": best}
