"""What the fast detector's dots cost: the dot-box partner and the dot fit, per frame and per dot.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_dots.py data/fast_train_full_dots --frames 10

On each frame of a dataset (samples with a view, e.g. ``fast_heldout.yaml`` /
``fast_train.yaml`` renders), one torch thread: the ``network`` and ``dots`` stages of
``FastDetector.detect_mosaic`` with the shipped weights' partner and without it (alternated
frame by frame), and the dot fit (``FastDetector._refine_dot``: the DoLP crop and
``detector.refine.dot.refine_dot``) of every dot the detector reports, with the sample's
view. Prints medians and their ratio to the network's time in the same run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--frames", type=int, default=10, help="samples timed (the first N)")
    a = ap.parse_args()

    import torch

    from detector.capture import read_capture
    from detector.fast.pipeline import FastDetector
    from detector.refine import view_for_capture

    torch.set_num_threads(1)
    with_partner, without = FastDetector(threads=1), FastDetector(threads=1, dot_box_partner=False)
    stages = {"with": {"network": [], "dots": []}, "without": {"network": [], "dots": []}}
    per_dot, n_dots = [], 0
    for folder in sorted((a.dataset / "samples").iterdir())[:a.frames]:
        cap, view = read_capture(folder), view_for_capture(folder)
        cam = cap.camera
        for name, det in (("with", with_partner), ("without", without)):
            tm = {}
            dets = det.detect_mosaic(cap.mosaic, cam.mosaic_layout, cam.pixel_pitch_mm, refine=False, timings=tm)
            for k in stages[name]:
                stages[name][k].append(tm[k])
        for d in dets:
            if d["category_id"] != with_partner.category_ids[with_partner.class_names.index("dot")]:
                continue
            x, y, w, h = d["bbox"]
            t0 = time.perf_counter()
            FastDetector._refine_dot(cap.mosaic, cam.mosaic_layout, np.array([x, y, x + w, y + h]), 0.0, "dolp",
                                     view, np.array([x + w / 2, y + h / 2]), cap.saturated)
            per_dot.append(time.perf_counter() - t0)
            n_dots += 1
    net = np.median(stages["with"]["network"])
    for name in ("with", "without"):
        s = stages[name]
        print(f"{name:>7} partner: network {1e3 * np.median(s['network']):6.1f} ms, dots stage "
              f"{1e3 * np.median(s['dots']):5.1f} ms a frame (median of {len(s['dots'])})")
    extra = np.median(stages["with"]["dots"]) - np.median(stages["without"]["dots"])
    print(f"the partner: +{1e3 * extra:.1f} ms a frame, {extra / net:.2f}x the network's time")
    if per_dot:
        p90 = 1e3 * np.percentile(per_dot, 90)
        print(f"dot fit: {1e3 * np.median(per_dot):.1f} ms a dot (median; p90 {p90:.1f} ms; {n_dots} dots), "
              f"{np.median(per_dot) / net:.2f}x the network's time per frame")


if __name__ == "__main__":
    main()
