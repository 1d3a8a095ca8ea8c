"""``moldsim fast-thresholds``: a fast detector's score thresholds chosen again on its own
validation images, through the inference path (docs/fast_detector.md)."""

from __future__ import annotations

import click

from moldsim.commands import options


@click.command("fast-thresholds")
@click.argument("model_path", metavar="MODEL", type=click.Path(exists=True, dir_okay=False))
@click.argument("datasets", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False))
@click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True,
              help="Weights file to write (e.g. new.pt): MODEL's network with the new thresholds, the dot-box "
                   "partner and the rule in its meta; beside it new.threshold_sweep.json and new.run_args.json.")
@options.dot_box_partner()
@click.option("--count-localization/--no-count-localization", default=True, show_default=True,
              help="Whether a box on a marker of its class but too far off for IoU 0.5 counts against the "
                   "false-positive budget (0.05 per image, shared by the classes) when the thresholds are chosen. "
                   "It is a false positive in every figure either way.")
@options.no_progress()
def command(model_path, datasets, out_path, dot_box_partner, no_dot_box_partner, count_localization, no_progress):
    """Choose MODEL's per-class score thresholds again on its validation images of DATASETS
    (each one of the datasets MODEL was trained on; the images of its own train/val split),
    each image run through the detector as `moldsim detect` runs it, and write OUT.

    The thresholds of `moldsim train-fast` come from the network's boxes alone; where
    inference moves boxes (a dot-box partner), this chooses them on what inference reports.
    """
    import json
    from pathlib import Path

    from detector.fast.thresholds import rethreshold
    from moldsim.errors import ConfigError
    from moldsim.fsio import check_out_file
    from moldsim.provenance import git_commit, record_run

    partner = options.partner_choice(dot_box_partner, no_dot_box_partner)
    out = Path(out_path)
    if out.resolve() == Path(model_path).resolve():
        raise ConfigError(f"--out: {out} is MODEL itself; write a new file")
    check_out_file(out)
    result = rethreshold(model_path, datasets, out, partner, count_localization, progress=not no_progress)
    sweep_path = out.with_suffix(".threshold_sweep.json")
    sweep_path.write_text(json.dumps(result["sweeps"], indent=1))
    record_run(out, "fast-thresholds", {"model": str(model_path), "datasets": list(map(str, datasets)),
                                        "out": str(out), "dot_box_partner": result["dot_box_partner"],
                                        "count_localization": count_localization},
               folder=False, commit=git_commit())
    point = result["point"]
    per = ", ".join(f"{n} {t:.2f}" for n, t in result["meta"]["class_score_thresholds"].items())
    kinds = " / ".join(f"{k} {v}" for k, v in point["false_positive_kinds"].items())
    click.echo(f"{out}: thresholds {per} (partner: {result['dot_box_partner'] or 'none'}); validation, "
               f"{point['n_images']} images: recall of complete markers {point['recall_complete']:.3f} "
               f"({point['n_complete']}), false positives per image {point['fp_per_image']:.3f} ({kinds})")
