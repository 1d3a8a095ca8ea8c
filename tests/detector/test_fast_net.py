"""The fast detector's network, decoder, checkpoints and metrics on inputs built in the test."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from detector.fast.metrics import choose_class_thresholds, choose_threshold, iou_xywh, operating_point  # noqa: E402
from detector.fast.net import STRIDE, build_net, decode, is_fast_checkpoint, load_fast, save_fast  # noqa: E402
from detector.fast.train import targets  # noqa: E402
from moldsim.errors import ConfigError  # noqa: E402


@pytest.mark.parametrize("stride", [STRIDE, 2])
def test_decode_inverts_the_training_targets(stride):
    boxes = np.array([[10.0, 20.0, 34.0, 40.0], [60.5, 8.25, 66.5, 14.25]])
    labels = np.array([1, 2])
    heat, reg, mask = targets(boxes, labels, (64, 96), 2, stride)
    assert heat.shape == (2, 64 // stride, 96 // stride) and mask.sum() == 2
    logit = torch.from_numpy(np.log(np.clip(heat, 1e-6, 1 - 1e-6) / (1 - np.clip(heat, 1e-6, 1 - 1e-6))))
    got, scores, got_labels = decode(logit, torch.from_numpy(reg), 0.5, stride=stride)
    order = np.argsort(got_labels)
    np.testing.assert_allclose(got[order], boxes, atol=1e-4)
    assert got_labels[order].tolist() == [1, 2] and np.all(scores > 0.99)


def test_decode_keeps_one_peak_per_blob_above_the_threshold():
    heat = torch.full((1, 10, 10), -10.0)
    heat[0, 4, 4], heat[0, 4, 5], heat[0, 8, 1] = 3.0, 2.0, -0.5  # p = 0.95, 0.88 (beside it), 0.38
    box = torch.zeros(4, 10, 10)
    got, scores, _ = decode(heat, box, 0.3)
    assert len(got) == 2 and scores[0] == pytest.approx(1 / (1 + np.exp(-3.0)))
    # a box of exp(0) = 1 px round the cell centre S (u + 0.5) - 0.5
    np.testing.assert_allclose(got[0], [4 * STRIDE + 1.5 - 0.5, 4 * STRIDE + 1.5 - 0.5,
                                        4 * STRIDE + 1.5 + 0.5, 4 * STRIDE + 1.5 + 0.5])


@pytest.mark.parametrize("stride", [STRIDE, 2])
def test_checkpoint_round_trip(tmp_path, stride):
    torch.manual_seed(0)
    net = build_net(2, 2, 8, stride).eval()
    x = torch.rand(1, 2, 64, 80)
    heat, box = net(x)
    assert heat.shape == (1, 2, 64 // stride, 80 // stride) and box.shape == (1, 4, 64 // stride, 80 // stride)
    p = tmp_path / "w.pt"
    save_fast(p, net, {"class_names": ["cross", "dot"], "category_ids": [1, 2], "width": 8, "score_threshold": 0.4})
    net2, meta = load_fast(p)
    with torch.no_grad():
        for a, b in zip(net(x), net2(x)):
            torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert meta["score_threshold"] == 0.4 and meta["stride"] == stride == net2.stride and is_fast_checkpoint(p)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    assert not is_fast_checkpoint(junk)
    with pytest.raises(ConfigError, match="junk.pt"):
        load_fast(junk)


def test_iou_of_known_boxes():
    np.testing.assert_allclose(iou_xywh([[0, 0, 2, 2]], [[1, 0, 2, 2], [5, 5, 1, 1], [0, 0, 2, 2]]),
                               [[1 / 3, 0.0, 1.0]])


def _coco():
    anns = [{"image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "visible_fraction": 1.0},
            {"image_id": 1, "category_id": 2, "bbox": [20, 20, 4, 4], "visible_fraction": 1.0},
            {"image_id": 2, "category_id": 1, "bbox": [0, 0, 10, 10], "visible_fraction": 0.5}]
    return {"annotations": anns}


def test_operating_point_counts_matches_misses_and_false_positives():
    dets = [{"image_id": 1, "category_id": 1, "bbox": [1, 1, 10, 10], "score": 0.9},  # IoU 0.68: match
            {"image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "score": 0.8},  # duplicate: FP
            {"image_id": 1, "category_id": 1, "bbox": [20, 20, 4, 4], "score": 0.7},  # wrong class: FP
            {"image_id": 2, "category_id": 1, "bbox": [0, 0, 10, 10], "score": 0.3}]  # partial marker: match
    p = operating_point(_coco(), dets, [1, 2], 0.2)
    assert p["false_positives"] == 2 and p["fp_per_image"] == 1.0
    assert p["n_complete"] == 2 and p["recall_complete"] == 0.5 and p["recall_all"] == pytest.approx(2 / 3)
    q = operating_point(_coco(), dets, [1, 2], 0.85)
    assert q["false_positives"] == 0 and q["recall_all"] == pytest.approx(1 / 3)


def test_operating_point_tells_the_kinds_of_false_positive_apart():
    dets = [{"image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "score": 0.9},    # match
            {"image_id": 1, "category_id": 1, "bbox": [1, 0, 10, 10], "score": 0.8},    # IoU 0.82 with it: duplicate
            {"image_id": 1, "category_id": 2, "bbox": [22, 21, 4, 4], "score": 0.7},    # dot IoU 0.23: localization
            {"image_id": 1, "category_id": 1, "bbox": [20, 20, 4, 4], "score": 0.6},    # a cross on the dot: class
            {"image_id": 1, "category_id": 2, "bbox": [60, 60, 4, 4], "score": 0.5}]    # nothing there: background
    p = operating_point(_coco(), dets, [1], 0.1)
    assert p["false_positives"] == 4
    assert p["false_positive_kinds"] == {"duplicate": 1, "localization": 1, "class": 1, "background": 1}
    assert p["false_positives_by_class"] == {"1": 2, "2": 2}
    # the dot found (IoU >= 0.5) makes the cross on it a class error still, not a duplicate
    dets.append({"image_id": 1, "category_id": 2, "bbox": [20, 20, 4, 4], "score": 0.95})
    q = operating_point(_coco(), dets, [1], 0.1)
    assert q["false_positive_kinds"] == {"duplicate": 1, "localization": 1, "class": 1, "background": 1}


def test_threshold_is_the_middle_of_the_best_interval():
    dets = [{"image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "score": 0.9},
            {"image_id": 1, "category_id": 2, "bbox": [20, 20, 4, 4], "score": 0.6},
            {"image_id": 1, "category_id": 1, "bbox": [50, 50, 5, 5], "score": 0.2}]  # FP below 0.2
    thr, sweep = choose_threshold(_coco(), dets, [1])
    # full recall with no FP for 0.21 <= t <= 0.60: the middle of that grid interval
    ok = [p["threshold"] for p in sweep if p["recall_complete"] == 1.0 and p["fp_per_image"] == 0]
    assert ok[0] == pytest.approx(0.21) and ok[-1] == pytest.approx(0.6)
    assert thr == pytest.approx(ok[len(ok) // 2])


def test_class_thresholds_keep_the_dots_poor_boxes_from_setting_the_crosses_threshold():
    # 10 images, each a cross and a dot; the crosses are found at 0.6, the dots at 0.9, and
    # each image also has a dot box 0.85 beside its dot (IoU < 0.5: a localization error)
    anns, dets = [], []
    for i in range(1, 11):
        anns += [{"image_id": i, "category_id": 1, "bbox": [0, 0, 20, 20]},
                 {"image_id": i, "category_id": 2, "bbox": [50, 50, 4, 4]}]
        dets += [{"image_id": i, "category_id": 1, "bbox": [0, 0, 20, 20], "score": 0.6},
                 {"image_id": i, "category_id": 2, "bbox": [50, 50, 4, 4], "score": 0.9},
                 {"image_id": i, "category_id": 2, "bbox": [52, 52, 4, 4], "score": 0.85}]
    coco, ids = {"annotations": anns}, list(range(1, 11))
    single, _ = choose_threshold(coco, dets, ids)
    per, sweeps = choose_class_thresholds(coco, dets, ids, [1, 2])
    assert 0.85 < single <= 0.9  # one threshold must pass over the dots' 0.85 boxes, and loses every cross
    assert per[1] <= 0.6 and 0.85 < per[2] <= 0.9 and set(sweeps) == {1, 2}
    p = operating_point(coco, dets, ids, per)
    assert p["recall_complete"] == 1.0 and p["false_positives"] == 0 and p["threshold"] == {"1": per[1], "2": per[2]}
    assert operating_point(coco, dets, ids, single)["recall_complete"] == 0.5


def test_without_counting_localization_the_dots_misplaced_boxes_do_not_set_their_threshold():
    # as above: each image's dot found at 0.9 with a misplaced dot box at 0.85 beside it, and
    # now also a background dot box at 0.3 in one image of ten (0.1 per image: over budget)
    anns, dets = [], []
    for i in range(1, 11):
        anns += [{"image_id": i, "category_id": 2, "bbox": [50, 50, 4, 4]}]
        dets += [{"image_id": i, "category_id": 2, "bbox": [50, 50, 4, 4], "score": 0.9},
                 {"image_id": i, "category_id": 2, "bbox": [52, 52, 4, 4], "score": 0.85}]
    dets.append({"image_id": 3, "category_id": 2, "bbox": [5, 5, 4, 4], "score": 0.3})
    coco, ids = {"annotations": anns}, list(range(1, 11))
    counted, _ = choose_class_thresholds(coco, dets, ids, [2])
    assert 0.85 < counted[2] <= 0.9  # counted, the misplaced boxes must be cut off
    loose, sweeps = choose_class_thresholds(coco, dets, ids, [2], count_localization=False)
    # not counted: every threshold above the background box keeps full recall; the middle of 0.31..0.90
    assert loose[2] == pytest.approx(0.6, abs=0.011)
    p = operating_point(coco, dets, ids, loose)
    assert p["recall_complete"] == 1.0 and p["false_positive_kinds"]["localization"] == 10  # still reported
    assert p["false_positive_kinds"]["background"] == 0
    single, _ = choose_threshold(coco, dets, ids, count_localization=False)
    assert single == pytest.approx(loose[2])


def test_the_detector_cuts_each_class_at_its_own_threshold(tmp_path):
    from detector.fast.pipeline import FastDetector

    net = build_net(2, 2, 8).eval()
    with torch.no_grad():  # constant outputs: cross score 0.7, dot 0.6 in every cell, boxes of 1 px
        net.head[-1].weight.zero_()
        net.head[-1].bias.copy_(torch.tensor([np.log(0.7 / 0.3), np.log(0.6 / 0.4), 0, 0, 0, 0]))
    meta = {"class_names": ["cross", "dot"], "category_ids": [1, 2], "width": 8, "score_threshold": 0.5}
    x = np.zeros((2, 32, 32), np.float32)
    for per, kept in (({"cross": 0.65, "dot": 0.65}, {1}), ({"cross": 0.75, "dot": 0.55}, {2}),
                      ({"cross": 0.5, "dot": 0.5}, {1, 2})):
        save_fast(tmp_path / "w.pt", net, {**meta, "class_score_thresholds": per})
        det = FastDetector(tmp_path / "w.pt")
        _, scores, labels = det.boxes(x)
        assert set(labels.tolist()) == kept and det.score_threshold == min(per.values())
        assert set(FastDetector(tmp_path / "w.pt", score_threshold=0.55).boxes(x)[2].tolist()) == {1, 2}
    save_fast(tmp_path / "old.pt", net, meta)  # weights without per-class thresholds: the single one
    assert FastDetector(tmp_path / "old.pt").thresholds == {"cross": 0.5, "dot": 0.5}


def test_the_weights_choose_whether_dots_are_recentred_unless_told(tmp_path):
    from detector.fast.pipeline import FastDetector

    net = build_net(2, 2, 8).eval()
    meta = {"class_names": ["cross", "dot"], "category_ids": [1, 2], "width": 8, "score_threshold": 0.5}
    save_fast(tmp_path / "old.pt", net, meta)  # weights from before the choice was stored: re-centred
    save_fast(tmp_path / "off.pt", net, {**meta, "recentre_dots": False})
    save_fast(tmp_path / "on.pt", net, {**meta, "recentre_dots": True})
    assert [FastDetector(tmp_path / f).recentre_dots for f in ("old.pt", "off.pt", "on.pt")] == [True, False, True]
    assert FastDetector(tmp_path / "off.pt", recentre_dots=True).recentre_dots is True
    assert FastDetector(tmp_path / "on.pt", recentre_dots=False).recentre_dots is False


def test_each_grid_factor_gets_thresholds_chosen_on_its_own_validation_images():
    """``choose_operating_point`` with the images' grid factors: 12 quarter-resolution images
    (f = 1) whose crosses score 0.9 beside background boxes at 0.7, 12 full-resolution ones
    (f = 4) whose crosses score 0.6 beside boxes at 0.3, and 4 half-resolution ones (f = 2,
    fewer than MIN_GRID_IMAGES). Pooled, no cross threshold keeps both resolutions' crosses
    within the false-positive budget; per grid factor each gets its own (f = 4 between 0.3 and
    0.6, f = 1 between 0.7 and 0.9), f = 2 none (the pooled one applies), and the validation
    point at them finds every cross with no false positive."""
    from detector.fast.metrics import operating_point_per_grid
    from detector.fast.train import MIN_GRID_IMAGES, choose_operating_point

    anns, dets, factors = [], [], {}
    for i, (f, hit, miss) in enumerate([(1, 0.9, 0.7)] * 12 + [(4, 0.6, 0.3)] * 12 + [(2, 0.8, 0.1)] * 4, start=1):
        factors[i] = f
        anns.append({"image_id": i, "category_id": 1, "bbox": [0, 0, 20, 20]})
        dets += [{"image_id": i, "category_id": 1, "bbox": [0, 0, 20, 20], "score": hit},
                 {"image_id": i, "category_id": 1, "bbox": [60, 60, 20, 20], "score": miss}]
    coco, ids = {"annotations": anns}, sorted(factors)
    assert 4 < MIN_GRID_IMAGES <= 12
    meta, sweeps, point = choose_operating_point(coco, dets, ids, ["cross", "dot"], [1, 2], factors)
    by_grid = meta["class_score_thresholds_by_grid"]
    assert sorted(by_grid) == ["1", "4"] and set(sweeps["by_grid"]) == {"1", "4"}
    assert 0.3 < by_grid["4"]["cross"] <= 0.6 and 0.7 < by_grid["1"]["cross"] <= 0.9
    pooled = meta["class_score_thresholds"]["cross"]
    assert operating_point(coco, dets, ids, {1: pooled, 2: 1.0})["recall_complete"] < 1.0  # one cut loses some
    assert point["recall_complete"] == 1.0 and point["false_positives"] == 0
    assert point["threshold"]["2"]["1"] == pooled  # f = 2: too few images of its own
    again = operating_point_per_grid(coco, dets, ids, factors,
                                     lambda f: {1: by_grid.get(str(f), {"cross": pooled})["cross"]})
    assert again["recall_complete"] == 1.0
    # without the factors: the per-class thresholds alone, as before
    meta_plain, _, _ = choose_operating_point(coco, dets, ids, ["cross", "dot"], [1, 2])
    assert "class_score_thresholds_by_grid" not in meta_plain


def test_the_detector_cuts_a_frame_at_its_grid_factors_thresholds(tmp_path):
    from detector.fast.pipeline import FastDetector

    net = build_net(2, 2, 8).eval()
    with torch.no_grad():  # constant outputs: cross score 0.7, dot 0.6 in every cell
        net.head[-1].weight.zero_()
        net.head[-1].bias.copy_(torch.tensor([np.log(0.7 / 0.3), np.log(0.6 / 0.4), 0, 0, 0, 0]))
    meta = {"class_names": ["cross", "dot"], "category_ids": [1, 2], "width": 8, "score_threshold": 0.5,
            "class_score_thresholds": {"cross": 0.75, "dot": 0.75},
            "class_score_thresholds_by_grid": {"4": {"cross": 0.65, "dot": 0.55}}}
    save_fast(tmp_path / "w.pt", net, meta)
    det = FastDetector(tmp_path / "w.pt")
    x = np.zeros((2, 32, 32), np.float32)
    assert set(det.boxes(x, grid_factor=4)[2].tolist()) == {1, 2}  # its own: both pass
    assert det.boxes(x, grid_factor=2)[2].size == 0 and det.boxes(x)[2].size == 0  # the per-class ones
    assert det.thresholds_by_category(4) == {1: 0.65, 2: 0.55} and det.score_threshold == 0.55
    assert FastDetector(tmp_path / "w.pt", score_threshold=0.68).thresholds_by_grid == {}  # one for all


def test_the_shipped_weights_are_the_files_their_provenance_names():
    import hashlib
    import json

    from detector.fast.pipeline import SHIPPED_WEIGHTS, FastDetector

    det = FastDetector(SHIPPED_WEIGHTS)
    files = [SHIPPED_WEIGHTS] + ([det.partner_path] if det.partner_path is not None else [])
    for f in files:
        prov = json.loads(f.with_name(f.stem + ".provenance.json").read_text())
        assert prov["file"] == f.name and prov["sha256"] == hashlib.sha256(f.read_bytes()).hexdigest(), f
    assert det.partner is not None and det.partner_path.parent == SHIPPED_WEIGHTS.parent  # shipped beside them
