"""False polarization in a burst's DoLP: what the DoFP mosaic does at the weave's and the walls' edges.

A division-of-focal-plane camera samples each polarizer angle at its own pixel of a 2x2
superpixel, so at an intensity edge sharper than the optics' blur the four angles see
different radiance and the DoLP computed from them reads polarization that is not there.
For the markers' boxes of a dataset's samples this prints, per demosaic method, the
burst's DoLP minus the noise-free DoLP of ``stokes.exr`` (which has every angle at every
pixel, so no mosaic):

- its standard deviation and its robust (1.4826 MAD) sigma: the sensor's noise gives the
  second; a first far above it is a heavy tail, not noise;
- the share of box pixels more than 0.1 off, and the share of those on an S0 edge (the
  noise-free S0's gradient above 10x its median in the box: the weave's tow steps and
  the walls; the smooth tows' and the top faces' gradient is the median's).

The relief refiner fits DoLP with a least-squares model: where false DoLP dominates the
residual it inflates the centre's sigma (the demo's bursts: ``docs/refiner.md``).

Usage: ``python benchmarks/bench_false_dolp.py DATASET [--method bilinear --method superpixel]``
(a ``moldsim generate`` folder, e.g. ``data/demo``). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def box_figures(dolp: np.ndarray, reference: np.ndarray, s0: np.ndarray) -> tuple[float, ...]:
    """``(std, robust sigma, share > 0.1, share of those on an edge, share of edge pixels)`` of ``dolp - reference``
    in one box (all (h, w)); an edge pixel: ``|grad s0|`` above 10x its median in the box."""
    d = dolp - reference
    gy, gx = np.gradient(s0)
    grad = np.hypot(gx, gy)
    edge = grad > 10.0 * np.median(grad)
    big = np.abs(d) > 0.1
    robust = 1.4826 * np.median(np.abs(d - np.median(d)))
    return (float(d.std()), float(robust), float(big.mean()), float((big & edge).sum() / max(big.sum(), 1)),
            float(edge.mean()))


def main() -> None:
    from detector.capture import read_capture
    from detector.polarimetry import image_by_name
    from simgen.io import read_exr

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--method", action="append", choices=["bilinear", "superpixel"],
                    help="demosaic methods (default both)")
    args = ap.parse_args()
    methods = args.method or ["bilinear", "superpixel"]
    samples = sorted(p for p in (args.dataset / "samples").iterdir() if (p / "meta.json").is_file())
    if not samples:
        raise SystemExit(f"{args.dataset}: no samples")
    rows = {m: [] for m in methods}
    frames = set()
    for sample in samples:
        meta = json.loads((sample / "meta.json").read_text())
        st = read_exr(sample / "stokes.exr")
        nf = tuple(st[k].astype(np.float64) for k in ("S0", "S1", "S2"))
        reference = image_by_name(*nf, "dolp")
        capture = read_capture(sample)
        frames.add(capture.n_frames)
        for method in methods:
            dolp = image_by_name(*capture.stokes(method), "dolp")
            for m in meta["markers"]:
                if m.get("bbox") is None or m.get("in_frame_fraction", 1.0) < 1.0:
                    continue
                x, y, w, h = (int(round(v)) for v in m["bbox"])
                box = (slice(y, y + h), slice(x, x + w))
                rows[method].append(box_figures(dolp[box], reference[box], nf[0][box]))
    print(f"{args.dataset}: {len(samples)} samples, bursts of {sorted(frames)} frames; per marker box, medians:")
    print("| demosaic | boxes | std(DoLP - noise-free) | robust sigma | share > 0.1 | of those on S0 edges | "
          "S0 edges' share of the box |")
    print("|---|---|---|---|---|---|---|")
    for method, r in rows.items():
        a = np.array(r)
        med = np.median(a, axis=0)
        print(f"| {method} | {len(a)} | {med[0]:.4f} | {med[1]:.4f} | {med[2]:.1%} | {med[3]:.1%} | {med[4]:.1%} |")


if __name__ == "__main__":
    main()
