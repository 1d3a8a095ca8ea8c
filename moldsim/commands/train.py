"""``moldsim train``: train the approximate detector (Faster R-CNN) on a moldsim dataset."""

from __future__ import annotations

import click

from detector.names import ARCHITECTURES, AUGMENT_MODES, REPRESENTATIONS
from moldsim.commands import options


@click.command("train")
@click.argument("dataset", type=click.Path(exists=True, file_okay=False))
@options.network_image()
@options.deprecated_alias("--repr", "--image", "representation", type=click.Choice(list(REPRESENTATIONS)))
@click.option("--augment", type=click.Choice(list(AUGMENT_MODES)), default="none",
              show_default=True, help="Augmentation mode (paper §3.3, §4.2).")
@options.arch()
@options.deprecated_alias("--model", "--arch", "arch", type=click.Choice(list(ARCHITECTURES)))
@click.option("--epochs", type=click.IntRange(min=1), default=100, show_default=True)
@click.option("--image-size", type=click.IntRange(min=32), default=800, show_default=True,
              help="Longer side of the network input in px (per-angle images are area-resized to it).")
@click.option("--batch-size", type=click.IntRange(min=1), default=8, show_default=True)
@click.option("--lr", type=click.FloatRange(min=0, min_open=True), default=1e-4, show_default=True,
              help="Adam learning rate.")
@click.option("--weights", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Local weights file to start from (e.g. COCO-pretrained .pth); nothing is downloaded.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of augmentation, shuffling and init.")
@click.option("--split-seed", type=int, default=0, show_default=True, help="Seed of the 65/15/20 split.")
@options.demosaic()
@click.option("--proposals", type=click.IntRange(min=1), default=None,
              help="RPN proposals kept per image in training and inference (default: torchvision's 2000/1000); "
                   "fewer is much faster on a CPU, e.g. 128 for a few markers per image.")
@click.option("--crop-size", type=click.IntRange(min=32), default=None,
              help="Train on random square windows of this side, px of the network input (mostly on a marker); "
                   "markers keep their resolution at a fraction of a frame's cost. Validation uses whole frames.")
@click.option("--distractors", type=click.IntRange(min=0), default=0, show_default=True,
              help="Paste up to N random polarized non-marker shapes (blobs, bars, rings, ellipses) into each "
                   "training item, clear of the markers: hard negatives against false detections.")
@click.option("--relight", type=click.FloatRange(0.0, 1.0), default=0.0, show_default=True,
              help="Probability of relighting a training item as if under dimmer light (x0.05-1) plus unpolarized "
                   "ambient light (up to 0.3 x the frame mean), with the matching shot and read noise from the "
                   "sample's meta.json: poorly lit markers from well-lit ones (synthetic datasets only).")
@click.option("--cache", is_flag=True, help="Keep the resized images in memory after the first epoch.")
@click.option("--schedule", type=click.Choice(["constant", "cosine"]), default="constant", show_default=True,
              help="Learning rate: constant, or linear warm-up (--warmup-steps) then cosine decay to 0.")
@click.option("--warmup-steps", type=click.IntRange(min=0), default=100, show_default=True,
              help="Optimiser steps of linear warm-up (cosine schedule).")
@click.option("--val-every", type=click.IntRange(min=1), default=1, show_default=True,
              help="Validate (val mAP50, best model.pt) every N epochs and after the last.")
@click.option("--workers", type=click.IntRange(min=0), default=0, show_default=True, help="DataLoader workers.")
@click.option("--device", default="auto", show_default=True,
              help="torch device: auto (CUDA if available, else CPU), cpu, cuda, cuda:N.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
              help="Run folder: run_args.json, model.pt (best val mAP50), last.pt, history.json.")
@options.no_progress()
def command(dataset, representation, augment, arch, epochs, image_size, batch_size, lr, weights, seed, split_seed,
            demosaic, proposals, crop_size, distractors, relight, cache, schedule, warmup_steps, val_every, workers, device,
            out_dir, no_progress):
    """Train a Faster R-CNN on DATASET's train split (validated on its val split)."""
    from detector.train import TrainConfig, proposal_kwargs, train

    cfg = TrainConfig(dataset=str(dataset), out=str(out_dir), representation=representation, augment=augment,
                      model=arch, epochs=epochs, image_size=image_size, batch_size=batch_size, lr=lr,
                      weights=weights, seed=seed, split_seed=split_seed, demosaic=demosaic, workers=workers,
                      device=device, progress=not no_progress, detector_kwargs=proposal_kwargs(proposals),
                      crop_size=crop_size, distractors=distractors, relight=relight, cache=cache, schedule=schedule,
                      warmup_steps=warmup_steps,
                      val_every=val_every)
    result = train(cfg)
    click.echo(f"model: {result['model']} (best val mAP50 {result['best_val_map50']:.3f})")
