"""``moldsim preview``: a quick low-spp render with the ground-truth centres drawn."""

from __future__ import annotations

from pathlib import Path

import click

from moldsim.commands import options


@click.command("preview")
@click.argument("scenario", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=Path("preview.png"),
              show_default=True, help="PNG file to write; the arguments go to OUT with the suffix .run_args.json.")
@click.option("--index", type=click.IntRange(min=0), default=0, show_default=True, help="Which sample to draw.")
@click.option("--seed", type=click.IntRange(min=0), default=None, help="Scenario seed (default: the file's).")
@click.option("--spp", type=click.IntRange(min=1), default=4, show_default=True, help="Samples per pixel.")
@click.option("--scale", type=click.FloatRange(0.01, 1.0), default=0.25, show_default=True,
              help="Resolution scale of the sensor for the preview.")
@options.overrides(note="Here a scenario field.")
def command(scenario, out, index, seed, spp, scale, overrides):
    """Render sample INDEX of SCENARIO quickly (S0, DoLP, AoLP) with the ground-truth
    top-face centres and boxes drawn, and write it to --out."""
    from simgen.preview import render_preview
    from simgen.scenario import load_scenario, parse_overrides

    ov = parse_overrides(overrides)
    ov.setdefault("render.spp", spp)
    ov.setdefault("render.resolution_scale", scale)
    sc = load_scenario(scenario, ov)
    from moldsim.provenance import record_run

    seed = sc.seed if seed is None else seed
    path = render_preview(sc, index=index, seed=seed, out=out)
    record_run(out, "preview", {"scenario": str(scenario), "out": str(out), "index": index, "seed": seed, "spp": spp,
                                "scale": scale, "set": list(overrides)}, folder=False)
    click.echo(f"preview: {path}")
