"""The fast detector against the paper's replica, in one run: a full-resolution 4096 x 3000
mosaic in memory -> refined centres of its 4 crosses. Prints figures; asserts nothing.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_fast_detect.py [--repeats 10] [--threads 2]
        [--model assets/detector/fast_centrenet.pt] [--replica-repeats 3] [--refine-threads 2] [--view]

The frame is ``data/bench_fast/samples/000000`` (generated first if missing:
``moldsim generate scenes/detector/fast_bench.yaml --count 1 --out data/bench_fast``).

* **fast**: :meth:`detector.fast.pipeline.FastDetector.detect_mosaic` on the uint16 mosaic
  as a camera SDK delivers it; stages ``polarimetry`` (network input), ``network``,
  ``refine`` (model refiner on the full-resolution DoLP inside each box; the clipped pixels,
  ``mosaic >= max_dn``, left out, their mask made in the timed call).
* **replica** (the paper's stack): :func:`detector.capture.Capture` of the same mosaic
  (float64), Stokes + DoLP at full per-angle resolution in float64, Faster R-CNN
  ResNet-50-FPN at 1024 px (untrained weights: the timing is the architecture's), then the
  Hough refiner on each of the 4 ground-truth boxes (its detections are meaningless).
* separately: reading the PNG file (``cv2.imread``, and the whole ``read_capture``).
* ``--view``: the refine stage on the 4 ground-truth boxes again with the frame's view (its
  ``meta.json``: camera and panel pose), which makes the model refiner fit the relief for
  the top-face centre (the 2-D fit's centre without a view is 4-5 px off it at full
  resolution), on the DoLP and on the raw mosaic (``moldsim detect``'s default with a view,
  ``--image auto``); timed and scored as the plain one.

Times are medians of ``--repeats`` after one warm-up (min beside). The ratio is
replica / fast, both measured here, in this process, on the same cores.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "bench_fast" / "samples" / "000000"


def _frame():
    if not (SAMPLE / "raw.png").is_file():
        print("generating the benchmark frame (one full-resolution render) ...", flush=True)
        subprocess.run([sys.executable, "-m", "moldsim", "generate", str(ROOT / "scenes/detector/fast_bench.yaml"),
                        "--count", "1", "--out", str(SAMPLE.parents[1]), "--no-progress"], check=True, cwd=ROOT)
    import cv2

    mosaic = cv2.imread(str(SAMPLE / "raw.png"), cv2.IMREAD_UNCHANGED)
    coco = json.loads((SAMPLE.parents[1] / "annotations.json").read_text())
    anns = [a for a in coco["annotations"] if a["image_id"] == coco["images"][0]["id"]]
    return mosaic, anns


def _stats(times):
    t = sorted(times)
    return t[len(t) // 2], t[0]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--replica-repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--model", default=None, help="fast detector weights (default: the shipped ones)")
    ap.add_argument("--refine-threads", type=int, default=1,
                    help="crosses refined at once (FastDetector.refine_threads); the 4 ground-truth boxes are "
                         "timed both on one thread and on this many")
    ap.add_argument("--view", action="store_true",
                    help="also refine the 4 ground-truth boxes with the frame's view (the relief fit)")
    a = ap.parse_args(argv)

    import cv2
    import torch

    from detector.capture import read_capture
    from detector.fast.pipeline import FastDetector

    torch.set_num_threads(a.threads)
    cv2.setNumThreads(a.threads)
    mosaic, anns = _frame()
    # the frame's own camera (its meta.json): its black level, 16 DN (the shipped camera file
    # says 0, a camera that subtracts it itself; until session 16 the benchmark used that)
    cam = read_capture(SAMPLE).camera
    assert mosaic.shape == (3000, 4096) and mosaic.dtype == np.uint16, (mosaic.shape, mosaic.dtype)
    load = os.getloadavg()[0]
    print(f"frame {SAMPLE} ({mosaic.shape[1]}x{mosaic.shape[0]} uint16, {len(anns)} markers); torch "
          f"{a.threads} thread(s); load average {load:.1f} on {os.cpu_count()} cores at start")

    # --- reading a file (apart from the in-memory pipeline)
    read_png, read_cap = [], []
    for _ in range(3):
        t0 = time.perf_counter()
        cv2.imread(str(SAMPLE / "raw.png"), cv2.IMREAD_UNCHANGED)
        read_png.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        read_capture(SAMPLE / "raw.png", cam)
        read_cap.append(time.perf_counter() - t0)

    # --- fast
    det = FastDetector(a.model, refine_threads=a.refine_threads)
    args = (mosaic, cam.mosaic_layout, cam.pixel_pitch_mm, cam.black_level_dn)
    det.detect_mosaic(*args, saturated=mosaic >= cam.max_dn)  # warm-up (the refiner's kernels, torch's first call)
    fast, stages = [], {"polarimetry": [], "network": [], "dots": [], "refine": []}
    for _ in range(a.repeats):
        tm = {}
        t0 = time.perf_counter()
        found = det.detect_mosaic(*args, timings=tm, saturated=mosaic >= cam.max_dn)  # the mask: timed too
        fast.append(time.perf_counter() - t0)
        for k in stages:
            stages[k].append(tm[k])

    # the refine stage on exactly the 4 ground-truth boxes (the cost of 4 markers, whatever was detected)
    gt4 = [(b[0], b[1], b[0] + b[2], b[1] + b[3]) for b in (x["bbox"] for x in anns)]
    boxes4 = np.array(gt4, dtype=np.float64)
    refine4, refine4_threads, fits4 = _time_refine(det, mosaic, cam, boxes4, None, a)
    with_view = {}
    if a.view:
        from detector.refine import view_from_sample_meta

        view = view_from_sample_meta(json.loads((SAMPLE / "meta.json").read_text()), str(SAMPLE / "meta.json"))
        with_view = {image: _time_refine(det, mosaic, cam, boxes4, view, a, image) for image in ("dolp", "mosaic")}

    # --- the paper's replica
    from detector.model import build_model
    from detector.polarimetry import representation, safe_dolp
    from detector.refine import refine_cross

    torch.manual_seed(0)
    r50 = build_model("r50", 2, 1, [0.5], [0.25], 1024).eval()
    gt_boxes = [(b[0], b[1], b[0] + b[2], b[1] + b[3]) for b in (x["bbox"] for x in anns)]
    rep, rep_stages = [], {"capture+stokes float64": [], "faster r-cnn r50 1024 px": [], "hough x4": []}

    def replica():
        from detector.capture import Capture

        t0 = time.perf_counter()
        cap = Capture(mosaic.astype(np.float64) - cam.black_level_dn, cam, 1, mosaic >= cam.max_dn, SAMPLE)
        s0, s1, s2 = cap.stokes()
        dolp = safe_dolp(s0, s1, s2)
        small = cv2.resize(dolp, (1024, int(round(1024 * s0.shape[0] / s0.shape[1]))), interpolation=cv2.INTER_AREA)
        x = torch.from_numpy(representation("dolp", small, np.zeros_like(small), np.zeros_like(small)))
        t1 = time.perf_counter()
        with torch.no_grad():
            r50([x])
        t2 = time.perf_counter()
        for b in gt_boxes:
            refine_cross(dolp, b, method="hough")
        t3 = time.perf_counter()
        return t1 - t0, t2 - t1, t3 - t2

    replica()
    for _ in range(a.replica_repeats):
        parts = replica()
        rep.append(sum(parts))
        for k, v in zip(rep_stages, parts):
            rep_stages[k].append(v)

    print(f"\nreading the file (not in the in-memory figures): cv2.imread {_stats(read_png)[0] * 1e3:.0f} ms, "
          f"read_capture {_stats(read_cap)[0] * 1e3:.0f} ms (median of 3)")
    med, mn = _stats(fast)
    print(f"\nfast detector, mosaic in memory -> refined centres: median {med * 1e3:.1f} ms (min {mn * 1e3:.1f}) "
          f"over {a.repeats} runs")
    for k, v in stages.items():
        print(f"  {k:12s} median {_stats(v)[0] * 1e3:6.1f} ms  min {_stats(v)[1] * 1e3:6.1f} ms")
    print(f"  refine of the {len(gt4)} ground-truth boxes (crop DoLP + model refiner): median "
          f"{_stats(refine4)[0] * 1e3:.1f} ms on one thread, {_stats(refine4_threads)[0] * 1e3:.1f} ms on "
          f"{a.refine_threads}; fast total with it in place of 'refine': "
          f"{(_stats(stages['polarimetry'])[0] + _stats(stages['network'])[0] + _stats(refine4)[0]) * 1e3:.1f} ms "
          f"(one thread), "
          f"{(_stats(stages['polarimetry'])[0] + _stats(stages['network'])[0] + _stats(refine4_threads)[0]) * 1e3:.1f}"
          f" ms ({a.refine_threads})")
    kp4 = np.array([x["keypoints"][:2] for x in anns])
    errs = [float(np.hypot(*(c - k))) for (c, ok, _), k in zip(fits4, kp4) if ok]
    print(f"  those fits: {sum(ok for _, ok, _ in fits4)}/{len(fits4)} accepted, distance to the top-face centre "
          f"{np.round(errs, 2).tolist()} px (no view given)")
    for image, (times1, times_n, fits_v) in with_view.items():
        errs = [float(np.hypot(*(c - k))) for (c, ok, _), k in zip(fits_v, kp4) if ok]
        print(f"  with the frame's view (relief fit on {image}): median {_stats(times1)[0] * 1e3:.1f} ms on one "
              f"thread, "
              f"{_stats(times_n)[0] * 1e3:.1f} ms on {a.refine_threads}; fast total with it: "
              f"{(_stats(stages['polarimetry'])[0] + _stats(stages['network'])[0] + _stats(times_n)[0]) * 1e3:.1f}"
              f" ms ({a.refine_threads}); {sum(ok for _, ok, _ in fits_v)}/{len(fits_v)} accepted, distance to the "
              f"top-face centre {np.round(errs, 2).tolist()} px")
    rmed, rmn = _stats(rep)
    print(f"paper's replica: median {rmed * 1e3:.0f} ms (min {rmn * 1e3:.0f}) over {a.replica_repeats} runs")
    for k, v in rep_stages.items():
        print(f"  {k:26s} median {_stats(v)[0] * 1e3:7.1f} ms")
    print(f"ratio replica / fast (medians): {rmed / med:.1f}x; goal <= 100 ms: {'met' if med <= 0.1 else 'NOT met'}")

    # what the fast detector found on this frame
    kp = np.array([a_["keypoints"][:2] for a_ in anns])
    print(f"\nfound {len(found)} marker(s) of {len(anns)} (threshold {det.score_threshold:.2f}):")
    for d in found:
        c = np.array(d["keypoints"][:2])
        err = np.linalg.norm(kp - c, axis=1).min() if len(kp) else float("nan")
        print(f"  score {d['score']:.2f} centre ({c[0]:.2f}, {c[1]:.2f}) v={d['keypoints'][2]}  "
              f"nearest ground-truth top-face centre {err:.2f} px")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


def _time_refine(det, mosaic, cam, boxes, view, a, image="dolp"):
    """(times on one thread, times on ``a.refine_threads``, fits) of the refine stage on
    ``boxes`` (the model refiner on ``image``, with ``view`` or None), ``a.repeats`` runs of
    each after one untimed run (the view's relief kernels loaded)."""
    which, no_centres = range(len(boxes)), [(np.array([np.nan, np.nan]), False, "")] * len(boxes)
    saturated = mosaic >= cam.max_dn

    def run():  # the ground-truth boxes are the frame's crosses; (centre, accepted, reason) of each
        fits = det._refine_all(mosaic, cam.mosaic_layout, boxes, which, ["cross"] * len(boxes), cam.black_level_dn,
                               image, "model", view, no_centres, saturated)
        return [fit[:3] for fit in fits]

    run()
    times1, times_n, fits = [], [], []
    for _ in range(a.repeats):
        for threads, times in ((1, times1), (a.refine_threads, times_n)):
            det.refine_threads = threads
            t0 = time.perf_counter()
            fits = run()
            times.append(time.perf_counter() - t0)
    det.refine_threads = a.refine_threads
    return times1, times_n, fits


if __name__ == "__main__":
    main()
