"""mAP50 of a detector trained on ``scenes/paper.yaml`` data, and its false positives on
the real captures: the figures of issue 3's "goal >= 0.95". Prints figures; asserts nothing.

Three steps, each skipped when its output already exists (so the run can be resumed):

1. ``moldsim generate scenes/paper.yaml`` into ``--dataset`` (``--count`` samples, the
   paper's conditions, optionally at ``--resolution-scale`` and ``--spp`` to fit a CPU);
2. ``moldsim train`` into ``--run`` (the arguments below; defaults are the CPU recipe
   measured in docs/results.md: MobileNetV3-FPN from scratch on DoLP, 256 px windows at the
   per-angle resolution, polarization-preserving augmentation, polarized distractor
   shapes as hard negatives, relighting, cosine schedule);
3. mAP50 on the test split (pycocotools) and detections >= ``--threshold`` on the four
   real captures (goal: none).

    .venv/bin/python benchmarks/bench_paper_map.py --count 360 --resolution-scale 0.5 --spp 8 \\
        --dataset data/paper_h360 --run runs/paper_h360 --epochs 50 --distractors 3 --relight 0.5

Step 3 prints the mAP50 without and with mirror test-time augmentation (``--tta``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MOLDSIM = [sys.executable, "-m", "moldsim.cli"]


def run(cmd: list[str]) -> float:
    print("$", " ".join(cmd), flush=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT)
    return time.perf_counter() - t0


def report_matches(coco: dict, detections: list[dict], image_ids, thresholds=(0.5, 0.7, 0.9)) -> None:
    """Print, per score threshold, the markers found and the false boxes, matched as
    COCOeval matches at IoU 0.5 (:func:`validation.matching.greedy_match`)."""
    from validation.matching import greedy_match

    gt_by_image: dict[int, list] = {}
    for a in coco["annotations"]:
        gt_by_image.setdefault(int(a["image_id"]), []).append(a)
    for thr in thresholds:
        found = total = false = 0
        for iid in image_ids:
            gts = gt_by_image.get(int(iid), [])
            for cat in {int(a["category_id"]) for a in gts} | {int(d["category_id"]) for d in detections
                                                                 if int(d["image_id"]) == int(iid)}:
                g = [a["bbox"] for a in gts if int(a["category_id"]) == cat]
                d = [x for x in detections if int(x["image_id"]) == int(iid) and int(x["category_id"]) == cat
                     and x["score"] >= thr]
                m = greedy_match([x["bbox"] for x in d], [x["score"] for x in d], g)
                found += int((m.gt_to_det >= 0).sum())
                total += len(g)
                false += int((m.det_to_gt < 0).sum())
        print(f"  score >= {thr}: {found}/{total} markers found, {false} false boxes "
              f"({false / max(1, len(image_ids)):.2f} per image)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="data/paper_h360")
    ap.add_argument("--count", type=int, default=360)
    ap.add_argument("--resolution-scale", type=float, default=0.5)
    ap.add_argument("--spp", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--run", default="runs/paper_h360")
    ap.add_argument("--arch", "--model", dest="model", default="mobilenet", choices=["mobilenet", "r50"])
    ap.add_argument("--image", "--repr", dest="representation", default="dolp")
    ap.add_argument("--augment", default="polar")
    ap.add_argument("--epochs", type=int, default=50)
    ap.add_argument("--distractors", type=int, default=3, help="hard-negative shapes per window (0 = none)")
    ap.add_argument("--relight", type=float, default=0.5, help="probability of relighting a training item (0 = never)")
    ap.add_argument("--image-size", type=int, default=1024)
    ap.add_argument("--crop-size", type=int, default=256)
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--lr", type=float, default=5e-4)
    ap.add_argument("--proposals", type=int, default=128)
    ap.add_argument("--val-every", type=int, default=5)
    ap.add_argument("--weights", default=None, help="local weights to start from (e.g. COCO-pretrained)")
    ap.add_argument("--threshold", type=float, default=0.5, help="score of a reported marker")
    args = ap.parse_args()

    dataset, run_dir = ROOT / args.dataset, ROOT / args.run
    if not (dataset / "annotations.json").is_file():
        resume = ["--resume"] if dataset.exists() else []
        dt = run([*MOLDSIM, "generate", "scenes/paper.yaml", "--count", str(args.count), "--out", str(dataset),
                  "--workers", str(args.workers), "--set", f"render.resolution_scale={args.resolution_scale}",
                  "--set", f"render.spp={args.spp}", "--no-progress", *resume])
        print(f"generate: {dt:.0f} s for {args.count} samples")
    if not (run_dir / "history.json").is_file() or \
            len(json.loads((run_dir / "history.json").read_text())) < args.epochs:
        cmd = [*MOLDSIM, "train", str(dataset), "--image", args.representation, "--augment", args.augment,
               "--arch", args.model, "--epochs", str(args.epochs), "--image-size", str(args.image_size),
               "--batch-size", str(args.batch_size), "--lr", str(args.lr), "--proposals", str(args.proposals),
               "--schedule", "cosine", "--cache", "--distractors", str(args.distractors), "--relight", str(args.relight),
               "--val-every", str(args.val_every), "--out", str(run_dir), "--no-progress"]
        if args.crop_size:
            cmd += ["--crop-size", str(args.crop_size)]
        if args.weights:
            cmd += ["--weights", args.weights]
        dt = run(cmd)
        print(f"train: {dt:.0f} s")
    history = json.loads((run_dir / "history.json").read_text())
    per_epoch = [h["train_seconds"] for h in history]
    print(f"training: {len(history)} epochs, median {sorted(per_epoch)[len(per_epoch) // 2]:.1f} s/epoch, "
          f"{sum(h['steps'] for h in history)} steps, last loss {history[-1]['loss']:.3f}")
    print("val mAP50 by epoch:", [(h["epoch"], round(h["val_map50"], 3)) for h in history
                                  if h["val_map50"] is not None])

    from detector.dataset import MoldsimDetectionDataset
    from detector.evaluate import evaluate_dataset
    from detector.model import load_checkpoint

    model, meta = load_checkpoint(run_dir / "model.pt")
    test = MoldsimDetectionDataset(dataset, "test", representation=meta["representation"],
                                   image_size=int(meta["image_size"]), demosaic=meta["demosaic"])
    t0 = time.perf_counter()
    res = evaluate_dataset(model, meta, test)
    dt = time.perf_counter() - t0
    print(f"test mAP50 {res['map50']:.3f} ({res['n_images']} images, {res['n_gt']} markers, "
          f"{dt / max(1, res['n_images']):.2f} s/image; checkpoint of epoch {meta['epoch']}; goal >= 0.95)")
    ids = [int(im["id"]) for im in test.images]
    report_matches(test.coco, res["detections"], ids)
    t0 = time.perf_counter()
    res = evaluate_dataset(model, meta, test, tta=True)
    dt = time.perf_counter() - t0
    print(f"test mAP50 with mirror TTA {res['map50']:.3f} ({dt / max(1, res['n_images']):.2f} s/image)")
    report_matches(test.coco, res["detections"], ids)
    from bench_real_captures import report_false_positives  # benchmarks/ is on sys.path when run as a script

    captures = ROOT.parent / "shared" / "real-captures"
    report_false_positives(model, meta, captures, args.threshold)
    report_false_positives(model, meta, captures, args.threshold, tta=True)


if __name__ == "__main__":
    main()
