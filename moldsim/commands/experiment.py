"""``moldsim experiment``: the paper's 3-D photogrammetric experiment in simulation."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from moldsim.commands import options

#: Exit status when the report was written but some markers could not be triangulated.
EXIT_NOT_TRIANGULATED = 3


@click.command("experiment")
@click.argument("config", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Output folder: report.html, summary.json, histogram.png; views/ and measure/ are its cache "
                   "(a killed run resumes from them).")
@click.option("--repeats", type=click.IntRange(1, 100), default=None,
              help="Independent runs (new sensor noise, tracker errors, eye-hand error; same part and renders). "
                   "Default: the file's 'repeats'.")
@click.option("--perfect-centres", is_flag=True,
              help="Headline with the exact top-face centres (ground truth) instead of the refined ones.")
@click.option("--perfect-poses", is_flag=True,
              help="Headline with the exact camera poses (no tracker or eye-hand error).")
@options.method(default=None, note="Default: the file's measurement.method.")
@options.image(choices=("dolp", "s0"), default=None, note="Here dolp or s0; default: the file's measurement.image.")
@options.view(default=None, note="Default: the file's measurement.use_view.")
@click.option("--box-source", "boxes", metavar="detector|truth", default=None,
              help="Boxes refined: 'detector' (the shipped fast detector on each view's noisy capture; a marker it "
                   "misses is an invalid view, listed) or 'truth' (the ground-truth boxes). Default: the file's "
                   "measurement.boxes.")
@click.option("--compare-refiners", is_flag=True,
              help="Also measure with model and hough on DoLP and S0 and tabulate their share (4x the refining).")
@options.overrides(note="Here a key of CONFIG, e.g. views.per_marker=3.")
@options.no_progress()
def command(config, out, repeats, perfect_centres, perfect_poses, method, image, use_view, boxes, compare_refiners,
            overrides, no_progress):
    """Render, measure and triangulate the markers of the experiment in CONFIG (YAML, see
    scenes/experiment_3d.yaml and docs/experiment.md); score the distances between marker
    pairs more than results.min_distance_mm (mm) apart in mm/m against the exact ones,
    with the error budget (centres, tracker, eye-hand).

    Exit status: 0; 2 for bad input (one line); 3 when the report was written but some
    markers could not be triangulated (listed in the report and on stderr).
    """
    from moldsim.fsio import FolderLock, check_out_folder, staged_folder
    from moldsim.provenance import record_run
    from simgen.scenario import parse_overrides
    from validation.experiment.config import load_experiment
    from validation.experiment.driver import run_experiment
    from validation.experiment.report import headline, write_report

    from moldsim.errors import ConfigError

    if boxes is not None and boxes not in ("detector", "truth"):
        raise ConfigError(f"--box-source: {boxes!r} is not one of: detector, truth")
    sets = parse_overrides(overrides)
    if boxes is not None:
        sets["measurement.boxes"] = boxes
    if repeats is not None:
        sets["repeats"] = repeats
    if method is not None:
        sets["measurement.method"] = method
    if image is not None:
        sets["measurement.image"] = image
    if use_view is not None:
        sets["measurement.use_view"] = use_view
    exp = load_experiment(config, sets)
    check_out_folder(out)
    out.mkdir(parents=True, exist_ok=True)
    compare = [(m, i) for m in ("model", "hough") for i in ("dolp", "s0")] if compare_refiners else []
    with FolderLock(out, "experiment"):
        summary = run_experiment(exp, out, perfect_centres, perfect_poses, progress=not no_progress, compare=compare)
        summary["config"] = exp.model_dump(mode="json")
        with staged_folder(out) as stage:
            write_report(summary, stage, command="moldsim experiment " + " ".join(sys.argv[2:]))
        record_run(out, "experiment", {"config": str(config), "repeats": exp.repeats,
                                       "perfect_centres": perfect_centres, "perfect_poses": perfect_poses,
                                       "method": exp.measurement.method, "image": exp.measurement.image,
                                       "view": exp.measurement.use_view, "boxes": exp.measurement.boxes,
                                       "compare_refiners": compare_refiners,
                                       "set": list(overrides)})
    click.echo(headline(summary))
    click.echo(f"report: {out / 'report.html'}  (summary: {out / 'summary.json'})")
    if summary["failures"]:
        for f in summary["failures"]:
            click.echo(f"moldsim: marker {f['marker']} (repeat {f['repeat']}) not triangulated: {f['reason']}",
                       err=True)
        sys.exit(EXIT_NOT_TRIANGULATED)
