"""Fingerprint of the "model" refiner, for refactors that must not change what it finds.

Fits ~200 crops — 40 analytic crosses (CNR 3-60) x 3 profiles, 10 non-marker crops, 8
analytic relief crosses with a view and from the image alone, 56 rendered development
crops of ``tests/data/rendered_crosses.npz`` — and writes each fit's centre, decision,
reason and covariance to JSON; ``--compare A.json B.json`` prints how many decisions differ
and the largest centre difference (0 when a change is a pure refactor).

Usage: ``python benchmarks/fingerprint_refiner.py OUT.json [--backend auto|numba|numpy]``
then, on the other code, again, and ``python benchmarks/fingerprint_refiner.py --compare
OLD.json NEW.json`` (how the refiner rebuild of 373f500 was checked: 0.0 px, no decision
changed, both backends).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def fingerprint(out: Path, backend: str) -> None:
    from detector.refine import ModelParams, refine_cross
    from detector.refine.view import LocalView, MarkerDims
    from detector.testing.synthetic import random_cross_case, random_negative_crop
    from detector.testing.synthetic_relief import draw_relief_cross

    rows = []

    def rec(tag, fit):
        rows.append(dict(tag=tag, x=fit.x, y=fit.y, reason=fit.reason, accepted=bool(fit.accepted),
                         cov=np.asarray(fit.cov, float).tolist()))

    rng = np.random.default_rng(7)
    t0 = time.perf_counter()
    params = ModelParams(backend=backend)
    for i in range(40):
        case = random_cross_case(rng, cnr=[3, 5, 20, 60][i % 4])
        for prof in ("bar", "double_edge", "auto"):
            rec(f"an{i}-{prof}", refine_cross(case.image, case.box, params=ModelParams(profile=prof, backend=backend)))
    for i in range(10):
        img = random_negative_crop(rng, ["weave", "edge", "corner", "line", "noise"][i % 5], 64)
        rec(f"neg{i}", refine_cross(img, (4, 4, 60, 60), params=params))
    k = 3.29  # px per mm: the default scene at half resolution
    for i in range(8):
        c = np.array([40.0, 40.0]) + rng.uniform(-0.5, 0.5, 2)
        th = rng.uniform(0, 90)
        p = rng.uniform(-1.5, 1.5, 2)
        walls = rng.uniform(0.3, 1.0, 4) * rng.choice([-1, 1])
        img = draw_relief_cross((81, 81), c, (th, th + 90), 0.5 * k, 10 * k, MarkerDims().draft_extension_mm * k, p,
                                0.15, 1.0, walls) + rng.normal(0, 0.03, (81, 81))
        box = (c[0] - 36, c[1] - 36, c[0] + 36, c[1] + 36)
        rec(f"rel{i}-view", refine_cross(img, box, view=LocalView(tuple(p), k), params=params))
        rec(f"rel{i}-image", refine_cross(img, box, params=ModelParams(relief="image", backend=backend)))
    d = np.load(REPO / "tests" / "data" / "rendered_crosses.npz")
    for key in ("s0_clean", "dolp_single", "s0_avg10", "dolp_avg10"):
        for j in range(0, 42, 3):
            img = d[key][j].astype(np.float64)
            if key == "s0_avg10":
                img[d["sat_avg10"][j]] = np.nan
            rec(f"{key}{j}", refine_cross(img, tuple(d["box"][j]), params=params))
    out.write_text(json.dumps(dict(rows=rows, seconds=time.perf_counter() - t0)))
    print(f"{len(rows)} fits, {sum(r['accepted'] for r in rows)} accepted, {time.perf_counter() - t0:.0f} s -> {out}")


def compare(a_path: Path, b_path: Path) -> None:
    a, b = (json.loads(p.read_text())["rows"] for p in (a_path, b_path))
    worst, changed = 0.0, 0
    for r, s in zip(a, b):
        if r["tag"] != s["tag"]:
            raise SystemExit(f"{b_path}: not the same crops ({r['tag']} vs {s['tag']})")
        if r["accepted"] != s["accepted"] or (not r["accepted"] and r["reason"] != s["reason"]):
            changed += 1
            print(f"changed {r['tag']}: {r['accepted']} {r['reason'][:70]!r} -> {s['accepted']} {s['reason'][:70]!r}")
        elif r["accepted"]:
            worst = max(worst, math.hypot(r["x"] - s["x"], r["y"] - s["y"]))
    print(f"{len(a)} fits: {changed} decisions or reasons changed; largest centre difference {worst:.3g} px")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, nargs="?", help="JSON file to write")
    ap.add_argument("--backend", choices=("auto", "numba", "numpy"), default="auto")
    ap.add_argument("--compare", type=Path, nargs=2, metavar=("OLD", "NEW"), help="compare two fingerprints")
    args = ap.parse_args()
    if args.compare:
        compare(*args.compare)
    elif args.out:
        fingerprint(args.out, args.backend)
    else:
        ap.error("give OUT.json or --compare OLD NEW")


if __name__ == "__main__":
    main()
