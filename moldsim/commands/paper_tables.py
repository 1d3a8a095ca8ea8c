"""``moldsim paper-tables``: the paper's Tables 2 and 3 reproduced in simulation."""

from __future__ import annotations

from pathlib import Path

import click

from detector.names import ARCHITECTURES
from moldsim.commands import options


def _ensure_dataset(out: Path, count: int, overrides: tuple[str, ...], workers: int, progress: bool) -> Path:
    """Generate (or complete) the reduced scenes/paper.yaml dataset in OUT/dataset."""
    from moldsim.paths import scenes_dir
    from simgen.scenario import load_scenario, parse_overrides
    from simgen.writer import generate_dataset
    from validation.paper_tables import REDUCED_OVERRIDES

    sets = {**REDUCED_OVERRIDES, **parse_overrides(overrides)}
    scenario = load_scenario(scenes_dir() / "paper.yaml", sets)
    dataset = out / "dataset"
    click.echo(f"generating {count} sample(s) of scenes/paper.yaml into {dataset} with "
               + " ".join(f"--set {k}={v}" for k, v in sets.items()))
    generate_dataset(scenario, count=count, seed=scenario.seed, out=dataset, workers=workers, resume=True,
                     progress=progress)
    return dataset


@click.command("paper-tables")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Output folder: table3.{json,csv}, table3_detections.json, table3_score/ (full report), "
                   "table2.json, table2/<repr>-<aug>/, paper_tables.md, index.html.")
@click.option("--table", "which", type=click.Choice(["2", "3", "both"]), default="both", show_default=True,
              help="Which table(s). At the reduced budget on a shared 2-core CPU: Table 3 about 20 min after the "
                   "dataset (about 9 min to generate) and up to ~1.5 h more for its raw-mosaic row (see "
                   "--no-mosaic), Table 2 about 2 min per model, 20 models.")
@click.option("--dataset", type=click.Path(exists=True, file_okay=False, path_type=Path), default=None,
              help="A dataset of scenes/paper.yaml; default: generate OUT/dataset at the reduced budget "
                   "(--count samples, render.resolution_scale=0.5).")
@click.option("--count", type=click.IntRange(min=1), default=12, show_default=True,
              help="Samples to generate when no --dataset is given.")
@options.overrides(note="Here a field of scenes/paper.yaml for the generated dataset (on top of "
                         "render.resolution_scale=0.5).")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Render workers for the generated dataset, and Table 3's samples refined at once (each in its "
                   "own process; the same results whatever the number).")
@options.method(multiple=True, param="methods", note="For Table 3; repeatable; default: both.")
@options.tolerance()
@options.box_margin()
@options.no_crlb()
@click.option("--no-mosaic", is_flag=True,
              help="Table 3 without its extra row, the model refiner's relief fit on the raw mosaic's own pixels "
                   "(not in the paper; 10-60 s per marker and frame setting on one core).")
@options.arch(default="mobilenet", note="Table 2's (the paper: r50).")
@options.deprecated_alias("--model", "--arch", "arch", type=click.Choice(list(ARCHITECTURES)))
@click.option("--epochs", type=click.IntRange(min=1), default=2, show_default=True, help="Table 2 epochs per model.")
@click.option("--image-size", type=click.IntRange(min=32), default=320, show_default=True,
              help="Table 2 network input, longer side in px.")
@click.option("--batch-size", type=click.IntRange(min=1), default=2, show_default=True)
@click.option("--lr", type=click.FloatRange(min=0, min_open=True), default=1e-4, show_default=True,
              help="Table 2 Adam learning rate.")
@click.option("--proposals", type=click.IntRange(min=1), default=64, show_default=True,
              help="Table 2 RPN proposals per image (fewer is faster on a CPU).")
@click.option("--weights", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Local weights to start Table 2 models from (the paper fine-tuned COCO weights).")
@options.no_progress()
def command(out, which, dataset, count, overrides, workers, methods, tolerance, box_margin, no_crlb, no_mosaic, arch,
            epochs, image_size, batch_size, lr, proposals, weights, no_progress):
    """Reproduce the paper's Table 3 (accurate-centre rate per image, ground-truth boxes)
    and/or Table 2 (mAP50 per representation x augmentation) in simulation, and print
    them beside the paper's numbers.

    The default is a reduced budget that runs on a 2-core CPU (12 samples at half
    resolution; MobileNet, 320 px, 2 epochs); the command of the full protocol is printed.
    Pixels are per-angle px of the dataset's images.
    """
    import json

    from moldsim.provenance import record_run, write_json_atomic
    from validation import paper_tables as pt
    from validation.report import jsonable, write_csv, write_report

    out.mkdir(parents=True, exist_ok=True)
    progress = not no_progress
    if dataset is None:
        dataset = _ensure_dataset(out, count, overrides, workers, progress)
    if which in ("3", "both"):
        table, result, dets = pt.table3(dataset, methods or ("hough", "model"), tolerance, box_margin,
                                        with_crlb=not no_crlb, progress=progress, mosaic=not no_mosaic,
                                        workers=workers)
        table["dataset"] = str(dataset)
        (out / "table3_detections.json").write_text(json.dumps(dets))
        write_json_atomic(out / "table3.json", jsonable(table))
        write_csv(table["rows"], out / "table3.csv")
        write_report(result, out / "table3_score", title="Table 3 runs: every image x method x frames",
                     intro_html=pt.table3_html(table))
        click.echo(pt.table3_text(table))
    if which in ("2", "both"):
        budget = pt.Table2Budget(model=arch, epochs=epochs, image_size=image_size, batch_size=batch_size, lr=lr,
                                 proposals=proposals, weights=weights)
        t2 = pt.table2(dataset, out, budget, progress=progress)
        t2["dataset"] = str(dataset)
        write_json_atomic(out / "table2.json", jsonable(t2))
        click.echo(pt.table2_text(t2))
    md, page = pt.write_documents(out)  # both tables that OUT holds, whichever this run made
    record_run(out, "paper-tables", {"table": which, "dataset": str(dataset), "count": count,
                                     "set": list(overrides), "methods": list(methods), "tolerance_px": tolerance,
                                     "box_margin_px": box_margin, "crlb": not no_crlb, "mosaic": not no_mosaic,
                                     "model": arch, "epochs": epochs, "image_size": image_size, "batch_size": batch_size,
                                     "lr": lr, "proposals": proposals, "weights": weights})
    click.echo(f"\nwritten: {md}, {page}")
