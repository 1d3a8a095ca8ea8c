"""The relief refiner on clean renders: error to the top-face centre with the view, from
the image alone, and for the 2-D cross fit, on the same markers (issue 10's check).

Renders ``scenes/checks/relief_clean.yaml`` (textureless resin panel, ring + 3000 lux
ambient light, seven crosses from the principal point to the frame's corners, 64 spp,
half resolution) straight on and with the camera tilted 25 degrees, refines the noise-free
S0 and DoLP of ``stokes.exr`` in the ground-truth boxes with ``method="model"`` three ways
(``relief="off"``: the 2-D cross; ``view=``: the relief fit with the sample's view;
``relief="image"``: the relief fit with p estimated from the image) and prints, per image
and way, the markers accepted, the median and the largest distance to the top-face centre,
and the mean time per marker.

Usage: ``python benchmarks/bench_relief.py [--work DIR]`` (``--work`` keeps and reuses the
renders; ~1.5 min of rendering on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SCENE = REPO / "scenes" / "checks" / "relief_clean.yaml"
VIEWS = {"straight": [], "tilt25": ["--set", "pose.tilt_deg=25"]}


def render(work: Path, name: str, extra: list[str]) -> Path:
    out = work / name
    if not (out / "samples" / "000000" / "meta.json").exists():
        subprocess.run([sys.executable, "-m", "moldsim.cli", "generate", str(SCENE), "--count", "1", "--seed", "0",
                        "--out", str(out), "--set", "sensor.burst=1", "--no-progress", *extra], check=True, cwd=REPO)
    return out / "samples" / "000000"


def measure(sample: Path) -> list[tuple]:
    from detector.polarimetry import image_by_name
    from detector.refine import ModelParams, refine_cross, view_from_sample_meta
    from simgen.io import read_exr

    meta = json.loads((sample / "meta.json").read_text())
    stokes = read_exr(sample / "stokes.exr")
    s0, s1, s2 = (stokes[k].astype(np.float64) for k in ("S0", "S1", "S2"))
    view = view_from_sample_meta(meta, str(sample / "meta.json"))
    ways = {"2-D cross": dict(params=ModelParams(relief="off")), "relief, view": dict(view=view),
            "relief, image": dict(params=ModelParams(relief="image"))}
    rows = []
    for name in ("s0", "dolp"):
        img = image_by_name(s0, s1, s2, name)
        for way, kwargs in ways.items():
            errors, times = [], []
            for m in meta["markers"]:
                x, y, w, h = m["bbox"]
                t0 = time.perf_counter()
                fit = refine_cross(img, (x, y, x + w, y + h), **kwargs)
                times.append(time.perf_counter() - t0)
                errors.append(math.hypot(fit.x - m["top"][0], fit.y - m["top"][1]) if fit.accepted else math.nan)
            e = np.array(errors)
            ok = e[np.isfinite(e)]
            rows.append((name, way, ok.size, e.size, np.median(ok) if ok.size else math.nan,
                         ok.max() if ok.size else math.nan, 1e3 * np.mean(times)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=None, help="folder for the renders (kept; default: temporary)")
    args = ap.parse_args()
    tmp = None if args.work else tempfile.TemporaryDirectory()
    work = args.work or Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    measure(render(work, "straight", VIEWS["straight"]))  # warm-up: numba kernels, imports
    print("| view | image | refiner | accepted | median px | max px | ms per marker |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for view_name, extra in VIEWS.items():
        for image, way, n_ok, n, median, largest, ms in measure(render(work, view_name, extra)):
            print(f"| {view_name} | {image} | {way} | {n_ok}/{n} | {median:.2f} | {largest:.2f} | {ms:.0f} |")
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
