"""How much of a rendered burst's DoLP noise is the renderer's, not the sensor's.

A burst's frames share one render: its Monte Carlo noise is the same in every frame and
does not average away, while the sensor's does. For each marker of a sample this prints,
in a 12 x 12 px patch at the top-left corner inside its box (no bar there: the arms run
through the centre; inside the markers' windows where ``render.marker_spp`` is set) and in
a 30 px wide strip 40 px left of the box (the frame at ``render.spp``):

- the pixel-to-pixel variation of the noise-free S0 (``stokes.exr``), % of its mean: on a
  textureless panel it is the render's noise (the panel's radiance is smooth);
- the DoLP of the noise-free Stokes and of the burst (superpixel demosaic), mean +- std:
  a burst DoLP noisier, and biased higher, than the sensor's noise explains is the render's.

Usage: ``python benchmarks/bench_burst_noise.py SAMPLE_DIR [SAMPLE_DIR ...]`` (a simgen
sample folder, e.g. ``/tmp/relief/work/relief_clean-straight/samples/000000`` from
``bench_relief.py --work /tmp/relief/work``). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def patches(meta: dict):
    """``(marker index, label, (rows, cols))`` of the two patches of every fully framed marker."""
    for i, m in enumerate(meta["markers"]):
        if m.get("bbox") is None or m.get("in_frame_fraction", 1.0) < 1.0:
            continue
        x, y, w, h = (int(round(v)) for v in m["bbox"])
        yield i, "box corner", (slice(y + 2, y + 14), slice(x + 2, x + 14))
        if x >= 40:
            yield i, "background", (slice(y, y + h), slice(x - 40, x - 10))


def main() -> None:
    from detector.capture import read_capture
    from detector.polarimetry import image_by_name
    from simgen.io import read_exr

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("samples", nargs="+", type=Path, help="simgen sample folders (with stokes.exr and a burst)")
    args = ap.parse_args()
    for sample in args.samples:
        meta = json.loads((sample / "meta.json").read_text())
        stokes = read_exr(sample / "stokes.exr")
        noise_free = [stokes[k].astype(np.float64) for k in ("S0", "S1", "S2")]
        capture = read_capture(sample)
        dolp_nf = image_by_name(*noise_free, "dolp")
        dolp_burst = image_by_name(*capture.stokes("superpixel"), "dolp")
        render = meta.get("render", {})
        print(f"{sample}: spp {render.get('spp')}, marker_spp {render.get('marker_spp')}, "
              f"{capture.n_frames} frames")
        print("| marker | patch | S0 | S0 pixel-to-pixel % | DoLP noise-free | DoLP burst mean +- std |")
        print("| --- | --- | --- | --- | --- | --- |")
        for i, label, (rows, cols) in patches(meta):
            s0 = noise_free[0][rows, cols]
            step = np.diff(s0, axis=1).std() / np.sqrt(2)  # of one pixel: a difference has twice its variance
            b = dolp_burst[rows, cols]
            print(f"| {i} | {label} | {s0.mean():.0f} | {100 * step / s0.mean():.2f} | "
                  f"{dolp_nf[rows, cols].mean():.3f} | {b.mean():.3f} +- {b.std():.3f} |")


if __name__ == "__main__":
    main()
