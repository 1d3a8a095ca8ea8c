"""Two fast detectors on the images that neither was trained on.

Comparing a new run with the shipped weights on the new run's validation split is biased
when the runs pooled different datasets: the split is drawn over the pooled images, so the
new run's validation images can be the old run's training images. This scores both models
on each DATASET's images outside *both* runs' training splits
(:func:`detector.fast.train.pooled_split`; a dataset a run did not pool has no training
images of that run), through :func:`detector.fast.evaluate.evaluate_fast` (what
``moldsim evaluate`` runs).

    PYTHONPATH=. python benchmarks/compare_fast_detectors.py MODEL_A MODEL_B DATASET...

Prints, per dataset, the number of images, mAP50 (cross,
dot), recall of complete markers and false positives per image at each model's own
thresholds. Validation data: use it to choose, and report a held-out set after.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def untrained_ids(meta: dict, dataset) -> set[int] | None:
    """Image ids of ``dataset`` outside the run's training split (None: every image)."""
    from detector.fast.train import pooled_split

    targs = meta.get("train_args", {})
    split = pooled_split(targs, dataset)
    return None if split is None else set(split["val"]) | set(split["test"])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model_a")
    ap.add_argument("model_b")
    ap.add_argument("datasets", nargs="+")
    a = ap.parse_args(argv)

    from detector.dataset import load_dataset_index
    from detector.fast.evaluate import evaluate_fast
    from detector.fast.pipeline import FastDetector
    from moldsim import dataset_format

    dets = {m: FastDetector(m, threads=1) for m in (a.model_a, a.model_b)}
    for root in a.datasets:
        manifest, coco = load_dataset_index(Path(root))
        done = dataset_format.done_dirs(manifest)
        ids = {int(im["id"]) for im in coco["images"] if str(Path(im["file_name"]).parent) in done}
        for det in dets.values():
            keep = untrained_ids(det.meta, root)
            ids &= keep if keep is not None else ids
        print(f"{root}: {len(ids)} image(s) outside both training splits")
        for name, det in dets.items():
            if not ids:
                continue
            r = evaluate_fast(det, root, sorted(ids))
            p = r["at_threshold"]
            per = ", ".join(f"{k} {v:.3f}" for k, v in r["ap50_per_class"].items())
            print(f"  {name}: mAP50 {r['map50']:.3f} ({per}), {r['n_gt']} markers; at its thresholds recall of "
                  f"complete markers {p['recall_complete']:.3f}, false positives per image {p['fp_per_image']:.3f}")


if __name__ == "__main__":
    main()
