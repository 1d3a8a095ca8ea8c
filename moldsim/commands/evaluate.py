"""``moldsim evaluate``: mAP50 (pycocotools) of a trained detector on a dataset split."""

from __future__ import annotations

import click

from moldsim.commands import options


@click.command("evaluate")
@click.argument("model_path", metavar="MODEL", type=click.Path(exists=True, dir_okay=False))
@click.argument("dataset", type=click.Path(exists=True, file_okay=False))
@click.option("--split", type=click.Choice(["train", "val", "test", "all"]), default=None,
              help="Split of the deterministic 65/15/20 partition (seeded by the model's training split seed); "
                   "default: test. For a fast detector (`moldsim train-fast`) the default is all: its held-out "
                   "data is a dataset of its own; its val is the run's own validation images of DATASET (the "
                   "split of every dataset it pooled, DATASET must be one of them).")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), default=None,
              help="Result JSON (default: evaluate-<DATASET folder name>-<split>.json next to MODEL, or in the "
                   "current folder for the shipped weights, which live in the repository's assets); the arguments "
                   "go to OUT with the suffix .run_args.json.")
@click.option("--batch-size", type=click.IntRange(min=1), default=2, show_default=True)
@click.option("--score-threshold", type=click.FloatRange(0, 1), default=None,
              help="Fast detector only: the recall and false positives per image at this score threshold (0-1) "
                   "instead of at the model's recommended one; mAP50 does not depend on it.")
@click.option("--recentre-dots/--no-recentre-dots", default=None,
              help="Fast detector only: move the dots' boxes onto the dot's top face at full resolution before "
                   "scoring, or score the network's boxes as they are (docs/fast_detector.md). Default: the "
                   "weights' own choice (the shipped weights: off).")
@options.dot_box_partner()
@click.option("--fit-dots", is_flag=True,
              help="Fast detector: refine as `moldsim detect` does with each sample's view (meta.json) the "
                   "detections at or above the model's lowest recommended threshold, so that an accepted dot fit's "
                   "outline is the dot's box: the operating point is then that of the boxes detect reports with a "
                   "view (mAP50 mixes them with the network's boxes below that threshold). Slower.")
@options.tta()
@options.no_progress()
def command(model_path, dataset, split, out_path, batch_size, score_threshold, recentre_dots, dot_box_partner,
            no_dot_box_partner, fit_dots, tta, no_progress):
    """Print the mAP at IoU 0.5 of MODEL on DATASET's SPLIT (COCOeval, iouThrs = [0.5]); for a
    fast detector also recall of complete markers and false positives per image at its
    recommended score threshold."""
    import json
    from pathlib import Path

    from detector.fast.net import is_fast_checkpoint

    if is_fast_checkpoint(model_path):
        if tta:
            from moldsim.errors import ConfigError

            raise ConfigError("--tta: only for a Faster R-CNN model (the fast detector has no TTA)")
        return _evaluate_fast(model_path, dataset, split or "all", out_path, not no_progress, score_threshold,
                              recentre_dots, options.partner_choice(dot_box_partner, no_dot_box_partner), fit_dots)
    for flag, given in (("--score-threshold", score_threshold is not None),
                        ("--recentre-dots/--no-recentre-dots", recentre_dots is not None),
                        ("--dot-box-partner/--no-dot-box-partner", dot_box_partner is not None or no_dot_box_partner),
                        ("--fit-dots", fit_dots)):
        if given:
            from moldsim.errors import ConfigError

            raise ConfigError(f"{flag}: only for a fast detector")
    split = split or "test"

    from detector.dataset import MoldsimDetectionDataset
    from detector.evaluate import evaluate_dataset
    from detector.model import load_checkpoint
    from moldsim import __version__
    from moldsim.provenance import record_run

    model, meta = load_checkpoint(model_path)
    targs = meta.get("train_args", {})
    ds = MoldsimDetectionDataset(dataset, split, representation=meta["representation"], augment="none",
                                 image_size=int(meta["image_size"]), split_seed=int(targs.get("split_seed", 0)),
                                 split_fractions=tuple(targs.get("split_fractions", (0.65, 0.15, 0.2))),
                                 demosaic=meta["demosaic"])
    result = evaluate_dataset(model, meta, ds, batch_size=batch_size, tta=tta, progress=not no_progress)
    dets = result.pop("detections")
    click.echo(f"mAP50 = {result['map50']:.4f}{' (mirror TTA)' if tta else ''} on {result['n_images']} {split} image(s), "
               f"{result['n_gt']} ground-truth box(es), {len(dets)} detection(s)")
    for name, ap in result["ap50_per_class"].items():
        click.echo(f"  AP50[{name}] = {ap:.4f}")
    out = Path(out_path) if out_path else default_out(model_path, dataset, split)
    out.write_text(json.dumps({"command": "evaluate", "model": str(model_path), "dataset": str(dataset),
                               "split": split, "batch_size": batch_size, "tta": tta, "moldsim_version": __version__,
                               **result}, indent=2))
    record_run(out, "evaluate", {"model": str(model_path), "dataset": str(dataset), "split": split, "out": str(out),
                                 "batch_size": batch_size, "tta": tta}, folder=False)


def _evaluate_fast(model_path, dataset, split, out_path, progress, score_threshold=None, recentre_dots=None,
                   dot_box_partner=None, fit_dots=False):
    import json
    from pathlib import Path

    from detector.dataset import load_dataset_index, split_image_ids
    from detector.fast.evaluate import evaluate_fast
    from detector.fast.pipeline import FastDetector
    from detector.fast.train import pooled_split
    from moldsim import __version__
    from moldsim.provenance import record_run

    det = FastDetector(model_path, score_threshold, recentre_dots=recentre_dots, dot_box_partner=dot_box_partner)
    partner = None if det.partner_path is None else str(det.partner_path)
    ids = None
    if split != "all":
        targs = det.meta.get("train_args", {})
        pooled = pooled_split(targs, dataset) if isinstance(targs.get("dataset"), list) else None
        if pooled is not None:  # the run pooled several datasets: their joint split, DATASET's share
            ids = pooled[split]
        else:
            _, coco = load_dataset_index(Path(dataset))
            ids = split_image_ids([im["id"] for im in coco["images"]],
                                  tuple(targs.get("split_fractions", (0.85, 0.15, 0))),
                                  int(targs.get("split_seed", 0)))[split]
    result = evaluate_fast(det, dataset, ids, progress=progress, fit_dots=fit_dots)
    result.pop("detections")
    op = result["at_threshold"]
    name_of = {str(c): n for n, c in zip(det.class_names, det.category_ids)}
    used = "; ".join((f"grid factor {f}: " if len(op["threshold"]) > 1 else "")
                     + ", ".join(f"{name_of[c]} {t:.2f}" for c, t in cut.items()) for f, cut in op["threshold"].items())
    click.echo(f"mAP50 = {result['map50']:.4f} on {result['n_images']} {split} image(s), {result['n_gt']} ground-truth "
               f"box(es); at the thresholds {used}: recall of complete markers {op['recall_complete']:.4f} "
               f"({op['n_complete']}), recall {op['recall_all']:.4f}, "
               f"false positives per image {op['fp_per_image']:.4f}")
    click.echo("  threshold  recall(complete)  FP/image  false positives: " + " / ".join(op["false_positive_kinds"]))
    rows = [(f"{p['threshold']:.2f}", p) for p in result["sweep"]] + [("in use", op)]
    for label, p in rows:
        mark = " <- the thresholds above" if p is op else ""
        click.echo(f"  {label:>9}  {p['recall_complete']:16.3f}  {p['fp_per_image']:8.3f}  "
                   + " / ".join(str(n) for n in p["false_positive_kinds"].values()) + mark)
    for name, ap in result["ap50_per_class"].items():
        click.echo(f"  AP50[{name}] = {ap:.4f}")
    out = Path(out_path) if out_path else default_out(model_path, dataset, split)
    out.write_text(json.dumps({"command": "evaluate", "model": str(model_path), "dataset": str(dataset), "split": split,
                               "fast": True, "recentre_dots": det.recentre_dots, "dot_box_partner": partner,
                               "fit_dots": fit_dots,
                               "moldsim_version": __version__,
                               **result}, indent=2))
    # the re-centring in effect (the flag's, or the weights' own where none was given), as detect records it
    record_run(out, "evaluate", {"model": str(model_path), "dataset": str(dataset), "split": split, "out": str(out),
                                 "score_threshold": score_threshold, "recentre_dots": det.recentre_dots,
                                 "dot_box_partner": partner, "fit_dots": fit_dots},
                folder=False, fast=True)


def default_out(model_path, dataset, split: str):
    """Where a result goes without ``--out``: ``evaluate-<dataset name>-<split>.json`` beside the
    model (one file per dataset: a second dataset does not overwrite the first's), or in the
    current folder when the model is the shipped weights (not into the repository's assets)."""
    from pathlib import Path

    from moldsim.paths import assets_dir

    model = Path(model_path).resolve()
    name = f"evaluate-{Path(dataset).resolve().name}-{split}.json"
    return (Path.cwd() if model.is_relative_to(assets_dir().resolve()) else model.parent) / name
