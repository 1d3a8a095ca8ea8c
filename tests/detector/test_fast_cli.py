"""``moldsim train-fast`` and ``moldsim detect`` with the fast detector, on the tiny
analytic dataset of conftest.py (a smoke run: the weights learn nothing in 4 steps)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

pytest.importorskip("torch")


def test_train_fast_then_detect(tiny_dataset, tmp_path):
    from moldsim.cli import main

    run = tmp_path / "run"
    res = CliRunner().invoke(main, ["train-fast", str(tiny_dataset), "--out", str(run), "--steps", "4",
                                    "--batch-size", "2", "--crop", "32", "--val-every", "2", "--threads", "1",
                                    "--no-progress"])
    assert res.exit_code == 0, res.output
    for f in ("run_args.json", "model.pt", "history.json", "threshold_sweep.json", "provenance.json"):
        assert (run / f).is_file(), f
    prov = json.loads((run / "provenance.json").read_text())
    assert prov["config"]["steps"] == 4 and prov["dataset"]["samples_done"] == 8
    assert 0.05 <= prov["score_threshold"] <= 0.95
    # the validation point is the one at the per-class thresholds the weights carry
    from detector.fast.net import load_fast

    meta = load_fast(run / "model.pt")[1]
    per = meta["class_score_thresholds"]
    assert sorted(per) == ["cross", "dot"] and prov["class_score_thresholds"] == per
    assert prov["val_at_threshold"]["threshold"] == {"1": per["cross"], "2": per["dot"]}
    assert meta["val_at_threshold"]["threshold"] == prov["val_at_threshold"]["threshold"]
    assert [h["step"] for h in json.loads((run / "history.json").read_text())] == [2, 4]
    assert meta["recentre_dots"] is True  # the default, stored
    again = tmp_path / "again"  # continuing from those weights
    res = CliRunner().invoke(main, ["train-fast", str(tiny_dataset), "--out", str(again), "--steps", "2",
                                    "--batch-size", "2", "--crop", "32", "--init", str(run / "model.pt"),
                                    "--threads", "1", "--no-recentre-dots", "--no-progress"])
    assert res.exit_code == 0 and json.loads((again / "provenance.json").read_text())["config"]["init"], res.output
    assert load_fast(again / "model.pt")[1]["recentre_dots"] is False  # the run's choice, in its weights
    res = CliRunner().invoke(main, ["train-fast", str(tiny_dataset), "--out", str(tmp_path / "bad"), "--steps", "2",
                                    "--width", "8", "--init", str(run / "model.pt"), "--no-progress"])
    assert res.exit_code == 2 and "model.pt" in res.output and "width" in res.output
    res = CliRunner().invoke(main, ["train-fast", str(tiny_dataset), "--out", str(tmp_path / "bad2"), "--steps", "2",
                                    "--stride", "2", "--init", str(run / "model.pt"), "--no-progress"])
    assert res.exit_code == 2 and "stride" in res.output
    fine = tmp_path / "fine"  # the stride-2 network trains, is saved as such, and detects
    res = CliRunner().invoke(main, ["train-fast", str(tiny_dataset), "--out", str(fine), "--steps", "2",
                                    "--batch-size", "2", "--crop", "32", "--stride", "2", "--threads", "1",
                                    "--no-progress"])
    assert res.exit_code == 0 and load_fast(fine / "model.pt")[0].stride == 2, res.output
    res = CliRunner().invoke(main, ["detect", str(tiny_dataset / "samples" / "000003"), "--model",
                                    str(fine / "model.pt"), "--out", str(tmp_path / "fine.json"),
                                    "--score-threshold", "0", "--no-view"])
    assert res.exit_code == 0 and json.loads((tmp_path / "fine.json").read_text()), res.output

    for threshold in ("0.01", "1"):  # the operating point at a threshold of one's own, not the model's
        ev = tmp_path / f"eval{threshold}.json"
        res = CliRunner().invoke(main, ["evaluate", str(run / "model.pt"), str(tiny_dataset), "--out", str(ev),
                                        "--score-threshold", threshold, "--no-progress"])
        assert res.exit_code == 0, res.output
        result = json.loads(ev.read_text())
        point = result["at_threshold"]
        (cut,) = point["threshold"].values()  # one grid factor in the dataset: its per-class thresholds
        assert sorted(cut) == ["1", "2"] and set(cut.values()) == {float(threshold)}
        # the table: the SWEEP thresholds in order; a higher threshold keeps a subset of the
        # detections, so recall and false positives can only fall, and the given threshold's
        # point lies beyond the table's end (0.01 below 0.1, 1 above 0.9)
        sweep = result["sweep"]
        assert [p["threshold"] for p in sweep] == [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
        for a, b in zip([point] + sweep if threshold == "0.01" else sweep + [point],
                        sweep if threshold == "0.01" else sweep[1:] + [point]):
            assert a["recall_all"] >= b["recall_all"] and a["false_positives"] >= b["false_positives"]
        assert "<- the thresholds above" in res.output
        if threshold == "1":  # no score reaches 1: nothing matched, nothing false
            assert point["recall_all"] == 0.0 and point["false_positives"] == 0

    out = tmp_path / "dets.json"
    sample = tiny_dataset / "samples" / "000003"
    res = CliRunner().invoke(main, ["detect", str(sample), "--model", str(run / "model.pt"), "--out", str(out),
                                    "--score-threshold", "0", "--no-view", "--no-recentre-dots",
                                    "--refine-threads", "2"])
    assert res.exit_code == 0, res.output
    dets = json.loads(out.read_text())
    run = json.loads(out.with_suffix(".run_args.json").read_text())[-1]
    assert run["fast"] is True and run["args"]["score_threshold"] == 0.0 and run["args"]["recentre_dots"] is False
    assert run["args"]["refine_threads"] == 2
    assert run["args"]["refine_image"] == "auto" and run["per_capture"][0]["refine_image"] == "dolp"  # no view
    assert dets and all(d["image_id"] == 4 and len(d["bbox"]) == 4 and d["keypoints"][2] in (0, 2) for d in dets)


def test_evaluating_the_shipped_weights_writes_into_the_current_folder_not_the_assets(tiny_dataset, tmp_path,
                                                                                       monkeypatch):
    from detector.fast.pipeline import SHIPPED_WEIGHTS
    from moldsim.cli import main

    before = sorted(p.name for p in SHIPPED_WEIGHTS.parent.iterdir())
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(main, ["evaluate", str(SHIPPED_WEIGHTS), str(tiny_dataset), "--no-progress"])
    assert res.exit_code == 0, res.output
    out = tmp_path / f"evaluate-{tiny_dataset.name}-all.json"
    assert json.loads(out.read_text())["model"] == str(SHIPPED_WEIGHTS)
    run = json.loads(out.with_suffix(".run_args.json").read_text())[-1]
    assert run["args"]["recentre_dots"] is False  # the shipped weights' own choice, recorded as in effect
    assert sorted(p.name for p in SHIPPED_WEIGHTS.parent.iterdir()) == before


def test_detect_refuses_tta_with_the_fast_detector(tiny_dataset, tmp_path):
    from moldsim.cli import main

    res = CliRunner().invoke(main, ["detect", str(tiny_dataset / "samples" / "000000"), "--out",
                                    str(tmp_path / "d.json"), "--tta"])
    assert res.exit_code == 2 and "--tta" in res.output and not (tmp_path / "d.json").exists()


def test_detect_refuses_the_mosaic_without_the_model_or_the_view(tiny_dataset, tmp_path):
    from moldsim.cli import main

    sample = str(tiny_dataset / "samples" / "000000")
    for extra in (["--method", "hough"], ["--no-view"]):
        res = CliRunner().invoke(main, ["detect", sample, "--out", str(tmp_path / "d.json"), "--image", "mosaic",
                                        *extra])
        assert res.exit_code == 2 and "--image mosaic" in res.output and not (tmp_path / "d.json").exists()



def test_fast_thresholds_chooses_again_on_the_validation_images_through_the_partner(tiny_dataset, make_tiny,
                                                                                     tmp_path):
    from detector.fast.net import load_fast
    from detector.fast.pipeline import FastDetector
    from detector.fast.train import pooled_split
    from moldsim.cli import main

    runs = {}
    for name, stride in (("main", "4"), ("partner", "2")):
        runs[name] = tmp_path / name
        res = CliRunner().invoke(main, ["train-fast", str(tiny_dataset), "--out", str(runs[name]), "--steps", "2",
                                        "--batch-size", "2", "--crop", "32", "--stride", stride, "--threads", "1",
                                        "--val-fraction", "0.25", "--no-progress"])
        assert res.exit_code == 0, res.output
    model, partner, out = runs["main"] / "model.pt", runs["partner"] / "model.pt", tmp_path / "w" / "again.pt"
    res = CliRunner().invoke(main, ["fast-thresholds", str(model), str(tiny_dataset), "--out", str(out),
                                    "--dot-box-partner", str(partner), "--no-count-localization", "--no-progress"])
    assert res.exit_code == 0, res.output
    net, meta = load_fast(out)
    before = load_fast(model)
    assert all((a == b).all() for a, b in zip(net.state_dict().values(), before[0].state_dict().values()))
    assert meta["dot_box_partner"] == "../partner/model.pt" and meta["threshold_rule"]["count_localization"] is False
    det = FastDetector(out)
    assert det.partner_path.resolve() == partner.resolve()
    assert det.thresholds == meta["class_score_thresholds"] and meta["train_args"] == before[1]["train_args"]
    n_val = len(pooled_split(before[1]["train_args"], tiny_dataset)["val"])
    assert meta["val_at_threshold"]["n_images"] == n_val == 2  # the validation images only
    assert out.with_name("again.threshold_sweep.json").is_file()
    assert json.loads(out.with_name("again.run_args.json").read_text())[-1]["command"] == "fast-thresholds"
    dets = tmp_path / "dets.json"  # detect follows the weights' partner, and records it
    res = CliRunner().invoke(main, ["detect", str(tiny_dataset / "samples" / "000003"), "--model", str(out),
                                    "--out", str(dets), "--no-refine"])
    assert res.exit_code == 0, res.output
    record = json.loads(dets.with_suffix(".run_args.json").read_text())[-1]["args"]
    assert Path(record["dot_box_partner"]).resolve() == partner.resolve()
    res = CliRunner().invoke(main, ["detect", str(tiny_dataset / "samples" / "000003"), "--model", str(out),
                                    "--out", str(dets), "--no-refine", "--no-dot-box-partner"])
    assert res.exit_code == 0 and json.loads(dets.with_suffix(".run_args.json").read_text())[-1]["args"][
        "dot_box_partner"] is None, res.output
    ev = tmp_path / "ev.json"  # evaluate as detect reports with a view (the tiny samples carry none: no fit)
    res = CliRunner().invoke(main, ["evaluate", str(out), str(tiny_dataset), "--fit-dots", "--out", str(ev),
                                    "--no-progress"])
    assert res.exit_code == 0 and json.loads(ev.read_text())["fit_dots"] is True, res.output
    other = make_tiny("other", 4)  # not a dataset the model was trained on
    res = CliRunner().invoke(main, ["fast-thresholds", str(model), str(other), "--out", str(tmp_path / "x.pt"),
                                    "--no-progress"])
    assert res.exit_code == 2 and "other" in res.output and "not one of the datasets" in res.output
    res = CliRunner().invoke(main, ["fast-thresholds", str(model), str(tiny_dataset), "--out", str(model)])
    assert res.exit_code == 2 and "MODEL itself" in res.output
