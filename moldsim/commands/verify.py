"""``moldsim verify``: check a dataset against its manifest without generating anything."""

from __future__ import annotations

import sys
from pathlib import Path

import click


@click.command("verify")
@click.argument("dataset", type=click.Path(exists=True, file_okay=False, path_type=Path))
def command(dataset):
    """Check every sample of DATASET against manifest.json: each file's sha256, each
    meta.json against the scenario and seed, and annotations.json against the samples.

    Prints one line per bad sample and exits with status 1 when any is bad (`moldsim
    generate ... --resume` redoes them); status 2 when the manifest cannot be read.
    """
    from moldsim.fsio import check_unlocked
    from simgen.verify import verify_dataset

    check_unlocked(dataset)
    problems = verify_dataset(dataset)
    for line in problems:
        click.echo(line)
    if problems:
        click.echo(f"moldsim: verify: {dataset}: {len(problems)} problem(s)", err=True)
        sys.exit(1)
    click.echo(f"{dataset}: every sample verified")
