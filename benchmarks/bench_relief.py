"""The relief refiner on clean renders: error to the top-face centre with the view, from
the image alone, and for the 2-D cross fit, on the same markers (issue 10's check).

Two sets of renders, each straight on and tilted:

- **development** (the relief model's halo, mirror strip, rescue and thresholds were chosen
  on it): ``scenes/checks/relief_clean.yaml`` (textureless resin panel, ring + 3000 lux
  ambient light, seven crosses from the principal point to the frame's corners, 550 mm),
  straight and tilted 25 degrees;
- **held-out** (nothing tuned on it): ``scenes/checks/relief_heldout.yaml`` (other marker
  places and rotations, 620 mm), straight, and tilted 20 degrees on a cylindrical panel of
  radius 1500 mm.

Each is refined on the noise-free S0 and DoLP of ``stokes.exr`` and on the S0 and DoLP of
its 10-frame burst (``raw.png`` + ``burst/``, read as ``moldsim score`` reads it), in the
ground-truth boxes, with ``method="model"`` three ways (``relief="off"``: the 2-D cross;
``view=``: the relief fit with the sample's view; ``relief="image"``: the relief fit with
p estimated from the image, marker by marker, pooled over the image's markers by
``refine_crosses``, and from the panel's pose fitted to the markers' sizes with the
camera's intrinsics known: :mod:`detector.refine.height_field`); it prints, per render, image and way, the markers accepted,
the median and the largest distance to the top-face centre, the mean time per marker, and,
for the fits from the image alone, the median and largest |p - p_view| of its accepted
markers (the estimated projected height vector against the view's at the true top-face
centre; issue 10's goal: <= 0.3 px).

Usage: ``python benchmarks/bench_relief.py [--work DIR] [--set development|held-out]
[--no-image-only] [--render KEY=VALUE ...]`` (``--work`` keeps and reuses the renders; ~1 min
of rendering each on 2 cores; ``--render render.marker_spp=4096`` renders the markers'
windows at 4096 spp, into folders of their own).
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
CHECKS = REPO / "scenes" / "checks"
SETS = {
    "development": (CHECKS / "relief_clean.yaml", {"straight": [], "tilt25": ["--set", "pose.tilt_deg=25"]}),
    "held-out": (CHECKS / "relief_heldout.yaml", {"straight": [], "tilt20-curved": [
        "--set", "pose.tilt_deg=20", "--set", "panel.curvature_radius_mm=1500"]}),
}


def render(work: Path, scene: Path, name: str, extra: list[str], overrides: list[str] = ()) -> Path:
    tag = "".join(f"-{o.split('.')[-1].replace('=', '')}" for o in overrides)  # e.g. -marker_spp4096
    out = work / f"{scene.stem}-{name}{tag}"
    extra = [*extra, *(a for o in overrides for a in ("--set", o))]
    if not (out / "samples" / "000000" / "meta.json").exists():
        subprocess.run([sys.executable, "-m", "moldsim.cli", "generate", str(scene), "--count", "1", "--seed", "0",
                        "--out", str(out), "--no-progress", *extra], check=True, cwd=REPO)
    return out / "samples" / "000000"


def measure(sample: Path, image_only: bool = True) -> list[tuple]:
    from detector.capture import read_capture
    from detector.polarimetry import image_by_name
    from detector.refine import ModelParams, estimate_panel, refine_cross, refine_crosses, view_from_sample_meta
    from simgen.io import read_exr

    meta = json.loads((sample / "meta.json").read_text())
    stokes = read_exr(sample / "stokes.exr")
    noise_free = tuple(stokes[k].astype(np.float64) for k in ("S0", "S1", "S2"))
    burst = read_capture(sample)
    view = view_from_sample_meta(meta, str(sample / "meta.json"))
    ways = {"2-D cross": dict(params=ModelParams(relief="off")), "relief, view": dict(view=view)}
    if image_only:
        ways["relief, image"] = dict(params=ModelParams(relief="image"))
        ways["relief, image, pooled"] = dict(params=ModelParams(relief="image"), pooled=True)
        ways["relief, image + K, panel"] = dict(params=ModelParams(relief="image"), pooled=True,
                                                intrinsics=(view.K, view.dist))
    images = [(f"{name}, {source}", image_by_name(s0, s1, s2, name), s0)
              for source, (s0, s1, s2) in (("noise-free", noise_free), (f"{burst.n_frames} frames", burst.stokes("bilinear")))
              for name in ("s0", "dolp")]
    boxes = [(x, y, x + w, y + h) for x, y, w, h in (m["bbox"] for m in meta["markers"])]
    if image_only:  # the panel's pose from the same capture's S0 (sizes measured best there), for any image
        ways["relief, panel from S0 + K"] = dict(panel_from_s0=True)
    rows = []
    for label, img, s0 in images:
        for way, kwargs in ways.items():
            kwargs = dict(kwargs)
            t0 = time.perf_counter()
            if kwargs.pop("panel_from_s0", False):
                panel = estimate_panel(s0, boxes, (view.K, view.dist))
                fits = refine_crosses(img, boxes, view=panel.view) if panel else []
            elif kwargs.pop("pooled", False):  # every box of the image at once: p pooled over them
                fits = refine_crosses(img, boxes, **kwargs)
            else:
                fits = [refine_cross(img, box, **kwargs) for box in boxes]
            ms = 1e3 * (time.perf_counter() - t0) / len(boxes)
            errors, p_errors = [math.nan] * (len(boxes) - len(fits)), []  # no panel: every marker lost
            for fit, m in zip(fits, meta["markers"]):
                errors.append(math.hypot(fit.x - m["top"][0], fit.y - m["top"][1]) if fit.accepted else math.nan)
                if fit.accepted and (way.startswith("relief, image") or "panel" in way):
                    p_view = view.height_vector(*m["top"])
                    p_errors.append(math.hypot(fit.height_vector[0] - p_view[0], fit.height_vector[1] - p_view[1]))
            e = np.array(errors)
            ok = e[np.isfinite(e)]
            rows.append((label, way, ok.size, e.size, np.median(ok) if ok.size else math.nan,
                         ok.max() if ok.size else math.nan, ms,
                         (np.median(p_errors), np.max(p_errors)) if p_errors else (math.nan, math.nan)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=None, help="folder for the renders (kept; default: temporary)")
    ap.add_argument("--set", dest="sets", action="append", choices=sorted(SETS), default=None,
                    help="which set of renders (repeatable; default: both)")
    ap.add_argument("--render", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="a scenario override for every render (moldsim generate --set), e.g. render.marker_spp=4096")
    ap.add_argument("--no-image-only", dest="image_only", action="store_false",
                    help="skip the relief fit from the image alone (the slowest way)")
    args = ap.parse_args()
    tmp = None if args.work else tempfile.TemporaryDirectory()
    work = args.work or Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    print("| set | render | image | refiner | accepted | median px | max px | ms per marker "
          "| |p - p_view| median / max px |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    warm = False
    for set_name in args.sets or list(SETS):
        scene, views = SETS[set_name]
        for view_name, extra in views.items():
            sample = render(work, scene, view_name, extra, args.overrides)
            if not warm:  # numba kernels, imports
                measure(sample, image_only=False)
                warm = True
            for image, way, n_ok, n, median, largest, ms, (p_median, p_max) in measure(sample, args.image_only):
                p_cell = f"{p_median:.2f} / {p_max:.2f}" if math.isfinite(p_median) else "-"
                print(f"| {set_name} | {view_name} | {image} | {way} | {n_ok}/{n} | {median:.2f} | {largest:.2f} "
                      f"| {ms:.0f} | {p_cell} |", flush=True)
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
