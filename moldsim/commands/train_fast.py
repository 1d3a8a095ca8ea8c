"""``moldsim train-fast``: train the fast detector (docs/fast_detector.md) on a moldsim dataset."""

from __future__ import annotations

import click

from moldsim.commands import options


@click.command("train-fast")
@click.argument("datasets", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
              help="Run folder: run_args.json, model.pt (best validation mAP50, with the recommended score threshold), "
                   "history.json, threshold_sweep.json, provenance.json.")
@click.option("--steps", type=click.IntRange(min=1), default=3000, show_default=True, help="Optimiser steps.")
@click.option("--batch-size", type=click.IntRange(min=1), default=16, show_default=True)
@click.option("--crop", type=click.IntRange(min=32), default=128, show_default=True,
              help="Side of the training windows, px of the network input grid (8 sensor pixels of 3.45 um "
                   "each); a multiple of 16.")
@click.option("--lr", type=click.FloatRange(min=0, min_open=True), default=2e-3, show_default=True,
              help="Peak AdamW learning rate (one-cycle schedule).")
@click.option("--width", type=click.IntRange(min=4), default=16, show_default=True,
              help="Channels of the network at output stride 4 (2x at 8, 3x at 16).")
@click.option("--stride", type=click.Choice(["4", "2"]), default="4", show_default=True,
              help="Output stride of the heat maps, px of the input grid: 2 adds a finer FPN level "
                   "(dots are 4-6 grid px wide; ~30 % more FLOPs).")
@click.option("--val-fraction", type=click.FloatRange(0.0, 0.9), default=0.15, show_default=True,
              help="Fraction of the images held out for validation (model selection and the threshold).")
@click.option("--val-every", type=click.IntRange(min=1), default=250, show_default=True,
              help="Validate every N steps (and after the last).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the initialisation and the crops.")
@click.option("--split-seed", type=int, default=0, show_default=True, help="Seed of the train/val split.")
@click.option("--distractors", type=click.FloatRange(0.0, 1.0), default=0.5, show_default=True,
              help="Probability of pasting 1-3 polarized non-marker shapes (blobs, bars, rings) into a training "
                   "crop, clear of the markers: hard negatives against false detections.")
@click.option("--init", "init", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Start from these fast-detector weights (continue a run; the schedule starts afresh).")
@click.option("--thresholds-per-resolution", is_flag=True,
              help="Also choose each class's score threshold for each resolution (grid factor) with >= 10 "
                   "validation images, on those alone (stored in the weights; detect cuts a frame at its own). "
                   "Off by default: with ~25 validation images of a resolution they came out noisier than the "
                   "pooled ones (docs/fast_detector.md).")
@click.option("--recentre-dots/--no-recentre-dots", default=True, show_default=True,
              help="Whether detect and evaluate move these weights' dot boxes onto the dot's top face at full "
                   "resolution by default (stored in the weights; choose it on validation: `moldsim evaluate "
                   "MODEL DATASET --split val [--no-recentre-dots]`). The training itself does not depend on it.")
@click.option("--threads", type=click.IntRange(min=1), default=2, show_default=True, help="torch CPU threads.")
@options.no_progress()
def command(datasets, out_dir, steps, batch_size, crop, lr, width, stride, val_fraction, val_every, seed, split_seed,
            distractors, init, thresholds_per_resolution, recentre_dots, threads, no_progress):
    """Train the fast CenterNet-style detector on DATASETS (one or more dataset folders, e.g.
    renders at two resolution scales: their images are pooled, then split train/val).

    The shipped weights (assets/detector/fast_centrenet.pt) came from this command; their
    provenance.json gives the exact call, dataset and commit.
    """
    import json
    import sys
    from pathlib import Path

    from detector.fast.train import FastTrainConfig, train_fast
    from moldsim.dataset_format import MANIFEST, read_json
    from moldsim.errors import ConfigError
    from moldsim.fsio import check_out_folder
    from moldsim.provenance import git_commit, package_versions

    if crop % 16:
        raise ConfigError(f"--crop: must be a multiple of 16, got {crop}")
    check_out_folder(out_dir)
    dataset_arg = str(datasets[0]) if len(datasets) == 1 else tuple(map(str, datasets))
    cfg = FastTrainConfig(dataset=dataset_arg, out=str(out_dir), steps=steps, batch_size=batch_size, crop=crop, lr=lr,
                          width=width, stride=int(stride), seed=seed, split_seed=split_seed,
                          split_fractions=(1.0 - val_fraction, val_fraction, 0.0), val_every=val_every, init=init,
                          distractors=distractors, thresholds_per_grid=thresholds_per_resolution,
                          recentre_dots=recentre_dots, threads=threads, progress=not no_progress)
    result = train_fast(cfg)
    commit = git_commit()
    described = []
    for dataset in datasets:
        manifest = read_json(Path(dataset) / MANIFEST)
        scenario = manifest.get("scenario")
        scenario = scenario if isinstance(scenario, dict) else {"source": scenario, "name": scenario}
        described.append({"path": str(dataset), "scenario": scenario.get("source"),
                          "scenario_name": scenario.get("name"), "seed": manifest.get("seed"),
                          "samples_done": sum(s.get("status") == "done" for s in manifest.get("samples", []))})
    prov = {"command": "moldsim train-fast " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["train-fast"] else None,
            "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()},
            "dataset": described[0] if len(described) == 1 else described,
            "commit": commit, "seconds": round(result["seconds"], 1), "best_val_map50": result["best_val_map50"],
            "score_threshold": result["score_threshold"], "class_score_thresholds": result["class_score_thresholds"],
            "class_score_thresholds_by_grid": result["class_score_thresholds_by_grid"],
            "val_at_threshold": {k: v for k, v in result["val_at_threshold"].items() if k != "missed_complete"},
            "versions": package_versions()}
    (Path(out_dir) / "provenance.json").write_text(json.dumps(prov, indent=2, default=str))
    per = ", ".join(f"{n} {t:.2f}" for n, t in result["class_score_thresholds"].items())
    per += "".join(f"; at grid factor {f}: " + ", ".join(f"{n} {t:.2f}" for n, t in cut.items())
                   for f, cut in result["class_score_thresholds_by_grid"].items())
    click.echo(f"model: {result['model']} (best val mAP50 {result['best_val_map50']:.3f}, score thresholds "
               f"{per}, {result['seconds'] / 60:.1f} min)")
