"""The paper's Table 2 in simulation: mAP50 per representation x augmentation.

The detector is trained (:func:`detector.train.train`, MobileNetV3-FPN at a reduced
budget) and scored on the test split (:func:`detector.evaluate.evaluate_dataset`) for
Int3, Stokes, HSL-like, S0, DoLP x none, conventional, polar, combined; each cell is
resumable (:func:`table2`). Split from :mod:`validation.paper_tables` (Table 3 and the
documents), which re-exports these names.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

#: Paper Table 2: augmentation -> {representation: mAP50}.
PAPER_TABLE2 = {
    "none": {"int3": 0.843, "stokes": 0.79, "hsl": 0.875, "s0": 0.862, "dolp": 0.828},
    "conventional": {"int3": 0.96, "stokes": 0.925, "hsl": 0.946, "s0": 0.926, "dolp": 0.915},
    "polar": {"int3": 0.922, "stokes": 0.925, "hsl": 0.954, "s0": 0.938, "dolp": 0.924},
    "combined": {"int3": 0.94, "stokes": 0.936, "hsl": 0.939, "s0": 0.935, "dolp": 0.913},
}
TABLE2_REPRESENTATIONS = ("int3", "stokes", "hsl", "s0", "dolp")
TABLE2_AUGMENTATIONS = ("none", "conventional", "polar", "combined")
REPRESENTATION_LABELS = {"int3": "Int3 (I0, I45, I90)", "stokes": "Stokes (S0, S1, S2)", "hsl": "HSL-like",
                         "s0": "S0", "dolp": "DoLP"}
FULL_TABLE2_COMMAND = ("moldsim paper-tables --table 2 --dataset data/paper-full --out report/paper-full "
                       "--arch r50 --epochs 100 --batch-size 8 --image-size 800 --lr 1e-4 "
                       "[--weights COCO-pretrained-r50.pth]")


def number_text(v) -> str:
    """A rate or mAP to two decimals; undefined (None, NaN) as "–" (both tables' cells)."""
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.2f}"


# --- Table 2 ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Table2Budget:
    """Training budget of each Table 2 cell (defaults: the reduced CPU budget)."""

    model: str = "mobilenet"
    epochs: int = 2
    image_size: int = 320
    batch_size: int = 2
    lr: float = 1e-4
    proposals: int | None = 64
    weights: str | None = None
    seed: int = 0
    max_steps_per_epoch: int | None = None


def table2(dataset: str | Path, out: str | Path, budget: Table2Budget = Table2Budget(),
           representations=TABLE2_REPRESENTATIONS, augmentations=TABLE2_AUGMENTATIONS, progress: bool = True) -> dict:
    """Train and score every (representation, augmentation) cell; resumable (a cell whose
    ``out/table2/<repr>-<aug>/result.json`` exists for the same dataset, whose
    ``annotations.json`` it hashes, and budget is read back, not retrained). Each
    cell keeps its ``model.pt`` (best validation mAP50), ``args.json`` and
    ``history.json``; the trainer's ``last.pt`` is removed to save disk."""
    from tqdm import tqdm

    from detector.dataset import MoldsimDetectionDataset
    from detector.evaluate import evaluate_dataset
    from detector.model import load_checkpoint
    from detector.train import TrainConfig, proposal_kwargs, train

    from moldsim.dataset_format import ANNOTATIONS
    from moldsim.provenance import write_json_atomic
    from simgen.io import sha256_file

    out = Path(out) / "table2"
    cells = [(r, a) for a in augmentations for r in representations]
    # what a cell's result depends on: a result.json of another dataset or budget is retrained
    # (in its JSON form, as result.json holds it)
    settings = json.loads(json.dumps({"dataset": str(Path(dataset).resolve()), "budget": dict(budget.__dict__),
                                      "annotations_sha256": sha256_file(Path(dataset) / ANNOTATIONS)}))
    results = {}
    for rep, aug in tqdm(cells, desc="table 2", unit="model", disable=not progress):
        folder = out / f"{rep}-{aug}"
        done = folder / "result.json"
        finished = _finished_cell(done, settings)
        if finished is not None:
            results[(rep, aug)] = finished
            continue
        t0 = time.perf_counter()
        cfg = TrainConfig(dataset=str(dataset), out=str(folder), representation=rep, augment=aug, model=budget.model,
                          epochs=budget.epochs, image_size=budget.image_size, batch_size=budget.batch_size,
                          lr=budget.lr, weights=budget.weights, seed=budget.seed, progress=False,
                          max_steps_per_epoch=budget.max_steps_per_epoch,
                          detector_kwargs=proposal_kwargs(budget.proposals))
        trained = train(cfg)
        model, meta = load_checkpoint(trained["model"])
        test = MoldsimDetectionDataset(dataset, "test", representation=rep, augment="none",
                                       image_size=budget.image_size, split_seed=cfg.split_seed,
                                       split_fractions=cfg.split_fractions, demosaic=cfg.demosaic)
        scored = evaluate_dataset(model, meta, test)
        res = {"representation": rep, "augment": aug, "map50": scored["map50"], "n_test_images": scored["n_images"],
               "n_test_markers": scored["n_gt"], "best_val_map50": trained["best_val_map50"],
               "seconds": time.perf_counter() - t0, "paper_map50": PAPER_TABLE2[aug][rep], "settings": settings}
        (folder / "last.pt").unlink(missing_ok=True)  # 76 MB each for MobileNet; model.pt is the one scored
        write_json_atomic(done, res)
        results[(rep, aug)] = res
    return {"cells": [results[c] for c in cells], "budget": budget.__dict__,
            "representations": list(representations), "augmentations": list(augmentations)}


def _finished_cell(done: Path, settings: dict) -> dict | None:
    """A Table 2 cell's ``result.json`` where it was made with these ``settings`` (None: train
    it). One made before the settings were recorded is kept with a warning (delete it to
    retrain); an unreadable one is retrained with a warning."""
    import warnings

    if not done.is_file():
        return None
    try:
        res = json.loads(done.read_text())
        recorded = res.get("settings", "unrecorded")
    except (OSError, ValueError, AttributeError) as exc:
        warnings.warn(f"{done}: cannot be read ({exc}); training the cell again", stacklevel=2)
        return None
    if recorded == "unrecorded":
        warnings.warn(f"{done}: made before its dataset and budget were recorded; kept (delete it to train the "
                      "cell again)", stacklevel=2)
        return res
    return res if recorded == settings else None


def table2_markdown(t2: dict) -> str:
    """Table 2 as Markdown: rows = augmentation, columns = representation, "ours (paper)"."""
    reps = t2["representations"]
    lines = ["| augmentation | " + " | ".join(REPRESENTATION_LABELS[r] for r in reps) + " |",
             "|---|" + "---|" * len(reps)]
    by = {(c["representation"], c["augment"]): c for c in t2["cells"]}
    for aug in t2["augmentations"]:
        cells = [f"{number_text(by[(r, aug)]['map50'])} ({PAPER_TABLE2[aug][r]:g})" for r in reps]
        lines.append(f"| {aug} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table2_markdown_section(t2: dict) -> str:
    return (f"## Table 2: mAP50 on the test split, ours (paper's)\n\nBudget: {t2['budget']}\n\n"
            f"{table2_markdown(t2)}\n\nFull protocol: `{FULL_TABLE2_COMMAND}`\n")


def table2_text(t2: dict) -> str:
    return (f"\nTable 2 (mAP50 on the test split; ours (paper's)), budget {t2['budget']}:\n{table2_markdown(t2)}"
            f"\nfull protocol: {FULL_TABLE2_COMMAND}")
