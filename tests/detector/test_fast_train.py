"""Pooling several datasets for ``moldsim train-fast`` (detector.fast.train.load_datasets)."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("torch")


def test_pooled_datasets_keep_every_image_and_its_own_annotations(make_tiny):
    from detector.fast.train import POOLED_ID_STRIDE, load_datasets, load_items

    a = make_tiny("a", 3)
    b = make_tiny("b", 2)
    items, (coco, names, cat_ids) = load_datasets([a, b])
    one_a, (coco_a, _, _) = load_items(a)
    one_b, (coco_b, _, _) = load_items(b)
    assert [it.image_id for it in items] == [it.image_id for it in one_a] + [
        it.image_id + POOLED_ID_STRIDE for it in one_b]
    assert len(coco["images"]) == 5 and len({im["id"] for im in coco["images"]}) == 5
    assert len({a["id"] for a in coco["annotations"]}) == len(coco_a["annotations"]) + len(coco_b["annotations"])
    # each item's boxes are its own dataset's annotations of that image (b's second image)
    it = items[-1]
    anns = [x for x in coco["annotations"] if x["image_id"] == it.image_id]
    assert len(anns) == len(it.boxes) == len([x for x in coco_b["annotations"]
                                               if x["image_id"] == it.image_id - POOLED_ID_STRIDE])
    assert (it.intensities == one_b[-1].intensities).all()


def test_pooling_datasets_of_other_categories_is_refused(make_tiny):
    from detector.fast.train import load_datasets
    from moldsim.errors import ConfigError

    a = make_tiny("a", 2)
    b = make_tiny("b", 2)
    ann = b / "annotations.json"
    coco = json.loads(ann.read_text())
    for c in coco["categories"]:
        c["name"] = c["name"] + "_other"
    ann.write_text(json.dumps(coco))
    with pytest.raises(ConfigError, match="categories"):
        load_datasets([a, b])


def test_train_fast_on_two_datasets_records_both(make_tiny, tmp_path):
    from click.testing import CliRunner

    from moldsim.cli import main

    a, b = make_tiny("a", 3), make_tiny("b", 3)
    run = tmp_path / "run"
    res = CliRunner().invoke(main, ["train-fast", str(a), str(b), "--out", str(run), "--steps", "2", "--batch-size",
                                    "2", "--crop", "32", "--val-fraction", "0.34", "--threads", "1", "--no-progress"])
    assert res.exit_code == 0, res.output
    prov = json.loads((run / "provenance.json").read_text())
    assert [d["path"] for d in prov["dataset"]] == [str(a), str(b)]
    assert [d["samples_done"] for d in prov["dataset"]] == [3, 3]
    assert json.loads((run / "run_args.json").read_text())[-1]["args"]["dataset"] == [str(a), str(b)]
    # `moldsim evaluate --split val` of a pooled run scores exactly the run's validation images
    # of that dataset: the two datasets' shares partition the split the trainer made
    from detector.dataset import split_image_ids
    from detector.fast.net import load_fast
    from detector.fast.train import POOLED_ID_STRIDE, load_datasets, pooled_split

    targs = load_fast(run / "model.pt")[1]["train_args"]
    items, _ = load_datasets([a, b])
    made = split_image_ids([it.image_id for it in items], (0.66, 0.34, 0.0), 0)
    shares = [pooled_split(targs, d) for d in (a, b)]
    for name in ("train", "val"):
        assert sorted(shares[0][name] + [i + POOLED_ID_STRIDE for i in shares[1][name]]) == made[name]
    assert len(shares[0]["val"]) + len(shares[1]["val"]) == 2  # 34 % of 6 images
    assert pooled_split(targs, tmp_path) is None  # not one of the run's datasets
    res = CliRunner().invoke(main, ["evaluate", str(run / "model.pt"), str(b), "--split", "val", "--out",
                                    str(tmp_path / "ev.json"), "--no-progress"])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "ev.json").read_text())["n_images"] == len(shares[1]["val"])


@pytest.mark.parametrize("per_resolution", [False, True])
def test_thresholds_per_resolution_only_when_asked(make_tiny, tmp_path, monkeypatch, per_resolution):
    """``train-fast --thresholds-per-resolution`` stores per-grid-factor thresholds in the
    weights (here with the minimum number of images per factor lowered to 1: the tiny
    dataset's two validation images); without the flag the weights carry none."""
    from click.testing import CliRunner

    from detector.fast import train
    from detector.fast.net import load_fast
    from moldsim.cli import main

    monkeypatch.setattr(train, "MIN_GRID_IMAGES", 1)
    a = make_tiny("a", 6)
    run = tmp_path / "run"
    flags = ["--thresholds-per-resolution"] if per_resolution else []
    res = CliRunner().invoke(main, ["train-fast", str(a), "--out", str(run), "--steps", "2", "--batch-size", "2",
                                    "--crop", "32", "--val-fraction", "0.34", "--threads", "1", "--no-progress",
                                    *flags])
    assert res.exit_code == 0, res.output
    meta = load_fast(run / "model.pt")[1]
    prov = json.loads((run / "provenance.json").read_text())
    if per_resolution:
        (cut,) = meta["class_score_thresholds_by_grid"].values()  # the tiny renders' one grid factor
        assert sorted(cut) == ["cross", "dot"] and prov["class_score_thresholds_by_grid"] == meta[
            "class_score_thresholds_by_grid"]
    else:
        assert "class_score_thresholds_by_grid" not in meta and prov["class_score_thresholds_by_grid"] == {}
