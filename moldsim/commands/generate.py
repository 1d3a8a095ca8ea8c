"""``moldsim generate``: render a labelled dataset from a scenario."""

from __future__ import annotations

from pathlib import Path

import click

from moldsim.commands import options


@click.command("generate")
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--count", type=click.IntRange(min=1), default=10, show_default=True,
              help="Number of samples.")
@click.option("--seed", type=click.IntRange(min=0), default=None,
              help="Scenario seed (default: the file's 'seed', else 0). Sample i is drawn from (seed, i) only.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True, help="Dataset folder.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Samples rendered at once: local worker processes (render threads are split between "
                   "them), or Ray tasks in flight (on a cluster: as many as it runs at once).")
@options.executor()
@options.address()
@click.option("--task-cpus", type=click.IntRange(min=1), default=None,
              help="Render threads (cores) per sample; default: this machine's cores / --workers.")
@options.layout()
@click.option("--resume", is_flag=True, help="Complete an interrupted run in --out (same scenario and seed; "
              "any executor).")
@options.overrides(note="Here a scenario field, e.g. --set pose.distance_mm='{range: [500, 900]}'.")
@options.no_progress()
def command(scenario, count, seed, out, workers, executor, address, task_cpus, layout, resume, overrides,
            no_progress):
    """Generate COUNT samples of SCENARIO (a YAML file in scenes/) into --out.

    Units: mm and degrees in the scenario; exposure in ms. Output: raw 12-bit DoFP
    mosaics, noise-free Stokes EXRs, COCO annotations (per-angle pixels, integer =
    pixel centre) and a manifest; see docs/dataset-format.md.
    """
    from moldsim.executor import ExecutorConfig, check_executor, session
    from simgen.scenario import load_scenario, parse_overrides
    from simgen.writer import generate_dataset

    exe = ExecutorConfig(kind=executor, workers=workers, address=address)
    check_executor(exe)
    sc = load_scenario(scenario, parse_overrides(overrides))
    seed = sc.seed if seed is None else seed
    from simgen.render import select_variant

    select_variant(sc.fixed().render.variant)  # fail fast (one line) before any work
    run_args = {"scenario": str(scenario), "count": count, "seed": seed, "out": str(out), "workers": workers,
                "executor": executor, "address": address, "task_cpus": task_cpus, "layout": layout,
                "resume": resume, "set": list(overrides)}
    with session(exe):  # joins the cluster (or starts Ray) before anything is written
        manifest = generate_dataset(sc, count=count, seed=seed, out=out, workers=workers, resume=resume,
                                    progress=not no_progress, run_args=run_args, executor=exe, layout=layout,
                                    task_cpus=task_cpus)
    done = sum(s["status"] == "done" for s in manifest["samples"])
    click.echo(f"{done}/{manifest['count']} samples in {out}  (annotations: {out / 'annotations.json'})")
