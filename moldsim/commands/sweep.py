"""``moldsim sweep``: vary scene fields, generate, refine, score and plot each metric."""

from __future__ import annotations

from pathlib import Path

import click

from moldsim.commands import options


@click.command("sweep")
@click.argument("sweep_file", metavar="SWEEP.yaml", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Sweep folder: datasets/, points/NNN/, sweep.json, sweep.csv, plots/, index.html.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Render worker processes per point, and its samples refined at once (local processes; the "
                   "same results whatever the number).")
@options.executor()
@options.address()
@options.no_progress()
def command(sweep_file, out, workers, executor, address, no_progress):
    """Run the sweep in SWEEP.yaml (format: docs/validation.md, e.g. scenes/sweeps/distance.yaml).

    Each point's dataset and score are kept, so rerunning the command skips finished
    points. Errors are in per-angle px (integer = pixel centre); scene values in mm,
    degrees, ms; intervals 95 % (rates Wilson, bias t, RMS/median bootstrap).
    """
    from moldsim.executor import ExecutorConfig, check_executor, session
    from moldsim.provenance import record_run
    from validation.sweep import copy_sweep_file, load_sweep, run_sweep

    exe = ExecutorConfig(kind=executor, workers=workers, address=address)
    check_executor(exe)
    sweep = load_sweep(sweep_file)
    with session(exe):  # joins the cluster (or starts Ray) before anything is written
        copy_sweep_file(sweep, out)
        rows = run_sweep(sweep, out, workers=workers, progress=not no_progress, executor=exe)
    record_run(out, "sweep", {"sweep": str(sweep_file), "out": str(out), "workers": workers,
                              "executor": executor, "address": address})
    keys = [k for k, _ in sweep.parameters]
    for r in rows:
        values = ", ".join(f"{k}={r[k]}" for k in keys)
        rate = r["detection_rate"]
        rms = r["rms"]
        click.echo(f"{values}: {r['n_markers']} marker(s), accurate-centre rate "
                   f"{'n/a' if rate is None else f'{rate:.2f}'}, RMS {'n/a' if rms is None else f'{rms:.3f}'} px")
    click.echo(f"results: {out / 'sweep.csv'}, {out / 'index.html'}")
