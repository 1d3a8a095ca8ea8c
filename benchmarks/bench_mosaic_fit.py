"""The relief fit on the mosaic's own pixels against the fits on the demosaiced images.

For every complete cross of each sample folder given (``moldsim generate`` output, with a
``meta.json`` that records the camera and panel pose), on the sample's whole burst (its
mean mosaic, as ``moldsim score`` reads it), the top-face centre by:

- ``refine_cross`` (``method="model"``, the sample's view) on the burst's DoLP and S0
  (bilinear demosaic; saturated superpixels NaN), as ``moldsim score`` runs it;
- :func:`detector.refine.mosaic.refine_cross_mosaic` (the sample's view) on the raw mosaic
  (started from those fits, accepted or not);

and prints per way: markers kept, those within 0.5 px (the accurate-centre tau), the median
and the largest distance to the true top-face centre (``meta.json``'s ``top``), and the
mean time per marker (one thread; this machine, as loaded as it is). With ``-v`` every marker's line.
``--without tolerant|cells|texture|robust|hops`` (repeatable) turns the texture-tolerant mosaic
fit, or one of its ways with a textured panel, off (:mod:`detector.refine.mosaic`), ``--mosaic-only``
skips the per-angle rows, ``--no-mosaic`` the mosaic's; ``--param NAME=VALUE`` (repeatable) sets a
:class:`~detector.refine.ModelParams` field for every fit (e.g. ``--param max_relief_shift_mm=0``).
``--plain-first`` runs the plain mosaic fit first and the texture-tolerant one only where it is
rejected (``MOSAIC_PLAIN_FIRST``, the default until session 16).
``--from-truth`` (with ``-v``) also fits the mosaic, texture-tolerant, from its start fits
moved onto the true top-face centre (their axes as they are) and prints each one's distance
and weighted residual variance beside the kept fit's: a kept fit off the truth whose
residual is lower than those is the model's doing (the cost prefers it), one whose residual
is higher is the search's.

Usage: ``python benchmarks/bench_mosaic_fit.py SAMPLE_DIR [SAMPLE_DIR ...] [-v] [--without NAME] [--mosaic-only]
[--from-truth] [--plain-first]``
(e.g. ``data/demo/samples/*``, or renders of ``scenes/checks/relief_heldout.yaml``).
Prints figures; asserts nothing.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, as benchmarks/bench_refine.py: set before numpy is imported

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402


#: ``--without`` names: the module constant of detector.refine.mosaic set to 0 / False
_WITHOUT = {"tolerant": "_TEXTURE_TOLERANT", "cells": "PROJECT_CELLS", "texture": "TEXTURE_PX",
            "robust": "MOSAIC_ROBUST_ROUNDS", "hops": "MOSAIC_HOPS"}


def main() -> None:
    from detector.capture import read_capture
    from detector.refine import refine_cross, view_from_sample_meta
    from detector.refine.mosaic import per_angle_images, refine_cross_mosaic
    from validation.frames import load_sample

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("samples", type=Path, nargs="+")
    ap.add_argument("-v", "--verbose", action="store_true")
    ap.add_argument("--without", action="append", default=[], choices=sorted(_WITHOUT))
    ap.add_argument("--mosaic-only", action="store_true")
    ap.add_argument("--no-mosaic", action="store_true")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--from-truth", action="store_true")
    ap.add_argument("--plain-first", action="store_true")
    args = ap.parse_args()
    from detector.refine import mosaic, mosaic_images

    if args.plain_first:
        mosaic.MOSAIC_PLAIN_FIRST = True
        print("plain fit first: mosaic.MOSAIC_PLAIN_FIRST = True")

    for name in args.without:
        module = mosaic_images if name == "texture" else mosaic  # where the setting is read
        setattr(module, _WITHOUT[name], type(getattr(module, _WITHOUT[name]))(0))
        print(f"without {name}: {module.__name__}.{_WITHOUT[name]} = {getattr(module, _WITHOUT[name])}")
    ways = ("mosaic",) if args.mosaic_only else ("dolp", "s0") if args.no_mosaic else ("dolp", "s0", "mosaic")
    params = _model_params(args.param)
    errors = {k: [] for k in ways}
    times = {k: [] for k in ways}
    frames = set()
    for sample_dir in args.samples:
        sample = load_sample(sample_dir)
        frames.add(sample.n_frames)
        view = view_from_sample_meta(sample.meta, str(sample_dir / "meta.json"))
        capture = read_capture(sample_dir)
        per_angle = per_angle_images(capture.mosaic, capture.layout, capture.saturated)
        images = {k: sample.image(k, saturated_as_nan=True) for k in ("dolp", "s0")}
        for m in sample.meta["markers"]:
            if m["shape"] != "cross" or m.get("in_frame_fraction", 1.0) < 1.0 or m.get("bbox") is None:
                continue
            x, y, w, h = m["bbox"]
            box = (x, y, x + w, y + h)
            line = []
            for way in ways:
                t0 = time.perf_counter()
                if way == "mosaic":
                    fit = refine_cross_mosaic(capture.mosaic, capture.layout, box, view, params,
                                              saturated=capture.saturated, per_angle=per_angle)
                else:
                    fit = refine_cross(images[way], box, view=view, params=params)
                times[way].append(time.perf_counter() - t0)
                error = math.hypot(fit.x - m["top"][0], fit.y - m["top"][1]) if fit.accepted else math.nan
                errors[way].append(error)
                line.append(f"{way} {error:.3f}" + ("" if fit.accepted else f" ({fit.reason[:60]})"))
                if way == "mosaic" and args.from_truth:
                    line.append(f"kept residual {fit.residual_variance:.4g}; from the truth: "
                                + _from_truth(capture, per_angle, box, view, m["top"]))
            if args.verbose:
                print(f"{sample_dir.name} marker {m['marker_id']}: " + " | ".join(line))
    print(f"{len(args.samples)} sample(s), bursts of {sorted(frames)} frames; distance to the top-face centre, px:")
    print("| fit | kept | within 0.5 px | median | max | ms per marker |")
    print("|---|---|---|---|---|---|")
    for way in ways:
        e = np.array(errors[way])
        ok = np.isfinite(e)
        med, top = (f"{np.median(e[ok]):.3f}", f"{np.max(e[ok]):.3f}") if ok.any() else ("-", "-")
        name = {"dolp": "relief, DoLP (bilinear)", "s0": "relief, S0 (bilinear)", "mosaic": "relief, mosaic"}[way]
        print(f"| {name} | {ok.sum()}/{e.size} | {(e[ok] < 0.5).sum()} | {med} | {top} | "
              f"{1e3 * np.mean(times[way]):.0f} |")


def _model_params(settings):
    """:class:`~detector.refine.ModelParams` with ``NAME=VALUE`` settings (floats, ints, or
    true/false); an unknown name or a bad value ends the run with one line."""
    import dataclasses

    from detector.refine import ModelParams

    fields = {f.name: f for f in dataclasses.fields(ModelParams)}
    values = {}
    for item in settings:
        name, _, text = item.partition("=")
        if name not in fields or not text:
            raise SystemExit(f"--param {item}: expected NAME=VALUE with NAME a ModelParams field")
        default = getattr(ModelParams(), name)
        try:
            values[name] = (text.lower() == "true") if isinstance(default, bool) else type(default)(text)
        except (TypeError, ValueError):
            raise SystemExit(f"--param {item}: not a {type(default).__name__}") from None
    return ModelParams(**values)


def _from_truth(capture, per_angle, box, view, top) -> str:
    """The texture-tolerant mosaic fits from the box's start fits (those within the start
    radius) moved onto ``top``: "distance px / residual" each, or the rejection."""
    from detector.refine import mosaic
    from detector.refine.model import ModelParams
    from detector.refine.mosaic_band import prepare_start

    params, out = ModelParams(), []
    texture = mosaic.texture_background(per_angle["s0"], box)
    for name, start_fit, origin in mosaic._start_fits(per_angle, box, params, view)[0]:
        start = np.add(origin, start_fit.centre)
        if mosaic._far_from_box_centre(start, box):
            continue
        prepared = prepare_start(capture.mosaic, capture.layout, capture.saturated, box, view, start_fit, origin,
                                np.subtract(top, start), True, texture, project_cells=mosaic.PROJECT_CELLS)
        fit = prepared if isinstance(prepared, str) else mosaic._fit_from(prepared, box, view, params)
        out.append(f"{name} {fit[:40]}" if isinstance(fit, str) else
                   f"{name} {math.hypot(fit.x - top[0], fit.y - top[1]):.3f} / {fit.residual_variance:.4g}")
    return "; ".join(out) or "no start"


if __name__ == "__main__":
    main()
