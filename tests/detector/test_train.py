"""Training, mAP50 evaluation, detection and their CLI commands, on a tiny dataset."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from detector.dataset import MoldsimDetectionDataset, channel_stats, collate_detection
from detector.evaluate import coco_map50
from detector.model import build_model
from detector.train import proposal_kwargs


def _gt():
    return {"images": [{"id": 1, "width": 100, "height": 80}, {"id": 2, "width": 100, "height": 80}],
            "categories": [{"id": 1, "name": "cross"}, {"id": 2, "name": "dot"}],
            "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [10, 10, 20, 20]},
                            {"id": 2, "image_id": 2, "category_id": 2, "bbox": [50, 40, 10, 10]}]}


def test_map50_known_answers():
    gt = _gt()
    perfect = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": 0.9}
               for a in gt["annotations"]]
    assert coco_map50(gt, perfect, [1, 2])["map50"] == pytest.approx(1.0)
    # IoU of a 20x20 box shifted by 8 px in x and y: 12*12 / (800 - 144) = 0.22 < 0.5
    shifted = [dict(perfect[0], bbox=[18, 18, 20, 20]), perfect[1]]
    res = coco_map50(gt, shifted, [1, 2])
    assert res["ap50_per_class"] == pytest.approx({"cross": 0.0, "dot": 1.0})
    assert res["map50"] == pytest.approx(0.5)
    # a 10 x 10 box shifted by 2 px: IoU 80 / 120 = 0.67, still a hit at 0.5
    near = [perfect[0], dict(perfect[1], bbox=[52, 40, 10, 10])]
    assert coco_map50(gt, near, [1, 2])["map50"] == pytest.approx(1.0)
    assert coco_map50(gt, [], [1, 2])["map50"] == 0.0
    assert coco_map50(gt, perfect, [2])["n_gt"] == 1


def test_a_few_training_steps_reduce_the_loss(tiny_dataset):
    torch.manual_seed(0)
    ds = MoldsimDetectionDataset(tiny_dataset, "train", representation="dolp", image_size=128)
    mean, std = channel_stats(ds)
    model = build_model("mobilenet", 2, 1, mean, std, 128, **proposal_kwargs(64))
    model.train()
    images, targets = collate_detection([ds[0], ds[1]])
    targets = [{"boxes": t["boxes"], "labels": t["labels"]} for t in targets]
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(10):
        loss = sum(model(images, targets).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-3:]) < 0.7 * np.mean(losses[:3]), losses


def test_train_detect_evaluate_commands(tiny_dataset, tmp_path):
    from moldsim.commands.detect import command as detect
    from moldsim.commands.evaluate import command as evaluate
    from moldsim.commands.train import command as train

    run = tmp_path / "run"
    res = CliRunner().invoke(train, [str(tiny_dataset), "--repr", "stokes", "--augment", "polar", "--model",
                                     "mobilenet", "--epochs", "2", "--image-size", "128", "--batch-size", "2",
                                     "--lr", "1e-3", "--proposals", "64", "--out", str(run), "--no-progress"])
    assert res.exit_code == 0, res.output
    for f in ("run_args.json", "model.pt", "last.pt", "history.json"):
        assert (run / f).is_file()
    args = json.loads((run / "run_args.json").read_text())[-1]
    assert args["args"]["representation"] == "stokes" and args["args"]["augment"] == "polar"
    assert args["split_sizes"]["train"] == 5
    history = json.loads((run / "history.json").read_text())
    assert [h["epoch"] for h in history] == [1, 2] and all(h["loss"] > 0 for h in history)
    ckpt = torch.load(run / "model.pt", weights_only=True)
    assert ckpt["representation"] == "stokes" and ckpt["class_names"] == ["cross", "dot"]
    assert len(ckpt["image_mean"]) == 3 and ckpt["train_args"]["lr"] == 1e-3
    assert ckpt["detector_kwargs"]["rpn_post_nms_top_n_test"] == 64

    res = CliRunner().invoke(evaluate, [str(run / "model.pt"), str(tiny_dataset), "--split", "test"])
    assert res.exit_code == 0, res.output
    assert "mAP50 = " in res.output
    ev = json.loads((run / f"evaluate-{tiny_dataset.name}-test.json").read_text())  # beside the model
    # the test split's own ground truth, counted here from the files (a wrong split moves it)
    coco = json.loads((tiny_dataset / "annotations.json").read_text())
    test_ids = set(MoldsimDetectionDataset(tiny_dataset, "test", representation="stokes", image_size=128).splits["test"])
    n_gt_test = sum(int(a["image_id"]) in test_ids for a in coco["annotations"])
    assert ev["n_images"] == args["split_sizes"]["test"] == len(test_ids) == 2
    assert ev["n_gt"] == n_gt_test > 0
    # with ground truth present and detections at score >= 0, mAP50 is a real precision (-1 = undefined)
    assert ev["n_detections"] > 0 and 0.0 <= ev["map50"] <= 1.0
    assert ev["map50"] == pytest.approx(np.mean([v for v in ev["ap50_per_class"].values() if v >= 0]))
    res = CliRunner().invoke(evaluate, [str(run / "model.pt"), str(tiny_dataset), "--split", "test", "--tta",
                                        "--out", str(tmp_path / "ev_tta.json")])
    assert res.exit_code == 0 and "(mirror TTA)" in res.output, res.output
    ev_tta = json.loads((tmp_path / "ev_tta.json").read_text())
    assert ev_tta["tta"] is True and ev_tta["n_gt"] == n_gt_test and ev_tta["n_detections"] > 0
    assert 0.0 <= ev_tta["map50"] <= 1.0

    out = tmp_path / "dets.json"
    sample = tiny_dataset / "samples" / "000003"
    res = CliRunner().invoke(detect, [str(run / "model.pt"), str(sample), "--out", str(out),
                                      "--score-threshold", "0", "--no-refine"])
    assert res.exit_code == 0, res.output
    dets = json.loads(out.read_text())
    assert (tmp_path / "dets.run_args.json").is_file()
    assert dets  # score threshold 0: the detector's top boxes are all reported
    for d in dets:
        assert set(d) == {"image_id", "category_id", "bbox", "score", "keypoints"}
        assert d["image_id"] == 4 and d["category_id"] in (1, 2)
        x, y, w, h = d["bbox"]
        assert d["keypoints"] == pytest.approx([x + w / 2, y + h / 2, 2])
    res = CliRunner().invoke(detect, [str(run / "model.pt"), str(sample), "--out", str(tmp_path / "tta.json"),
                                      "--score-threshold", "0", "--no-refine", "--tta"])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "tta.run_args.json").read_text())[-1]["args"]["tta"] is True
    tta_dets = json.loads((tmp_path / "tta.json").read_text())
    assert tta_dets
    for d in tta_dets:  # fused boxes stay in the frame's pixels
        x, y, w, h = d["bbox"]
        assert -1 <= x and -1 <= y and x + w <= 129 and y + h <= 97 and 0 <= d["score"] <= 1
    # With the refiner (the default), a rejected box keeps its centre with v = 0.
    res = CliRunner().invoke(detect, [str(run / "model.pt"), str(sample), "--out", str(out),
                                      "--score-threshold", "0", "--image", "s0"])
    assert res.exit_code == 0, res.output
    refined = json.loads(out.read_text())
    assert len(refined) == len(dets)  # the refiner keeps every box (a rejected one with v = 0)
    for d in refined:
        x, y, w, h = d["bbox"]
        assert d["keypoints"][2] in (0, 2)
        if d["keypoints"][2] == 0:
            assert d["keypoints"][:2] == pytest.approx([x + w / 2, y + h / 2])


def test_detect_markers_centre_function_is_swappable(tiny_dataset, tmp_path):
    from detector.infer import detect_markers
    from detector.model import save_checkpoint

    torch.manual_seed(0)
    meta = {"model": "mobilenet", "representation": "dolp", "image_size": 128, "class_names": ["cross", "dot"],
            "category_ids": [1, 2], "in_channels": 1, "image_mean": [0.1], "image_std": [0.2],
            "demosaic": "superpixel"}
    model = build_model("mobilenet", 2, 1, [0.1], [0.2], 128)
    model.roi_heads.score_thresh = 0.0
    save_checkpoint(tmp_path / "m.pt", model, meta)

    def fixed(boxes, capture):
        assert capture.mosaic.shape == (192, 256)
        return np.tile([1.0, 2.0], (len(boxes), 1))

    from detector.model import load_checkpoint

    net, meta = load_checkpoint(tmp_path / "m.pt")
    net.roi_heads.score_thresh = 0.0
    dets = detect_markers((net, meta), tiny_dataset / "samples" / "000000", score_threshold=0.0, centre_fn=fixed)
    assert dets and all(d["keypoints"] == [1.0, 2.0, 2] for d in dets)


def test_cosine_schedule_warms_up_then_decays_to_zero():
    from detector.train import lr_factor

    assert lr_factor(0, 100, "constant", 10) == lr_factor(99, 100, "constant", 10) == 1.0
    warm = [lr_factor(k, 100, "cosine", 10) for k in range(10)]
    assert warm == pytest.approx([(k + 1) / 10 for k in range(10)])
    assert lr_factor(10, 100, "cosine", 10) == pytest.approx(1.0)
    assert lr_factor(55, 100, "cosine", 10) == pytest.approx(0.5)
    assert lr_factor(100, 100, "cosine", 10) == pytest.approx(0.0, abs=1e-12)
    decay = [lr_factor(k, 100, "cosine", 10) for k in range(10, 101)]
    assert all(a >= b for a, b in zip(decay, decay[1:]))


def test_train_on_windows_with_cache_cosine_and_sparse_validation(tiny_dataset, tmp_path):
    from moldsim.commands.train import command as train

    run = tmp_path / "run"
    res = CliRunner().invoke(train, [str(tiny_dataset), "--repr", "dolp", "--augment", "polar", "--model",
                                     "mobilenet", "--epochs", "3", "--batch-size", "2", "--image-size", "128",
                                     "--crop-size", "64", "--cache", "--schedule", "cosine", "--warmup-steps", "2",
                                     "--val-every", "2", "--lr", "1e-3", "--proposals", "32", "--out", str(run),
                                     "--no-progress"])
    assert res.exit_code == 0, res.output
    history = json.loads((run / "history.json").read_text())
    # validated at epoch 2 and after the last one only
    assert [h["val_map50"] is not None for h in history] == [False, True, True]
    steps = sum(h["steps"] for h in history)
    assert history[-1]["lr"] == pytest.approx(0.0, abs=1e-12) and steps == 9  # 5 train images, batch 2
    ckpt = torch.load(run / "model.pt", weights_only=True)
    assert ckpt["train_args"]["crop_size"] == 64 and ckpt["epoch"] in (2, 3)
    res = CliRunner().invoke(train, [str(tiny_dataset), "--crop-size", "16", "--out", str(tmp_path / "x")])
    assert res.exit_code == 2 and "16" in res.output
