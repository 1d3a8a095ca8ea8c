"""``moldsim evaluate``: mAP50 (pycocotools) of a trained detector on a dataset split."""

from __future__ import annotations

import click


@click.command("evaluate")
@click.argument("model_path", metavar="MODEL", type=click.Path(exists=True, dir_okay=False))
@click.argument("dataset", type=click.Path(exists=True, file_okay=False))
@click.option("--split", type=click.Choice(["train", "val", "test", "all"]), default="test", show_default=True,
              help="Split of the deterministic 65/15/20 partition (seeded by the model's training split seed).")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), default=None,
              help="Result JSON with the arguments (default: evaluate-<split>.json next to MODEL).")
@click.option("--batch-size", type=click.IntRange(min=1), default=2, show_default=True)
@click.option("--tta", is_flag=True,
              help="Test-time augmentation: fuse the detections of each frame and its three mirror images "
                   "(polarization mirrored with them); about 4x the time.")
def command(model_path, dataset, split, out_path, batch_size, tta):
    """Print the mAP at IoU 0.5 of MODEL on DATASET's SPLIT (COCOeval, iouThrs = [0.5])."""
    import json
    from pathlib import Path

    from detector.dataset import MoldsimDetectionDataset
    from detector.evaluate import evaluate_dataset
    from detector.model import load_checkpoint
    from moldsim import __version__

    model, meta = load_checkpoint(model_path)
    targs = meta.get("train_args", {})
    ds = MoldsimDetectionDataset(dataset, split, representation=meta["representation"], augment="none",
                                 image_size=int(meta["image_size"]), split_seed=int(targs.get("split_seed", 0)),
                                 split_fractions=tuple(targs.get("split_fractions", (0.65, 0.15, 0.2))),
                                 demosaic=meta["demosaic"])
    result = evaluate_dataset(model, meta, ds, batch_size=batch_size, tta=tta)
    dets = result.pop("detections")
    click.echo(f"mAP50 = {result['map50']:.4f}{' (mirror TTA)' if tta else ''} on {result['n_images']} {split} image(s), "
               f"{result['n_gt']} ground-truth box(es), {len(dets)} detection(s)")
    for name, ap in result["ap50_per_class"].items():
        click.echo(f"  AP50[{name}] = {ap:.4f}")
    out = Path(out_path) if out_path else Path(model_path).parent / f"evaluate-{split}.json"
    out.write_text(json.dumps({"command": "evaluate", "model": str(model_path), "dataset": str(dataset),
                               "split": split, "batch_size": batch_size, "tta": tta, "moldsim_version": __version__,
                               **result}, indent=2))
