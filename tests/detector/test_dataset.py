"""The torch Dataset over a moldsim dataset folder: targets, splits, augmentation."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from detector.dataset import MoldsimDetectionDataset, channel_stats, scale_coords, split_image_ids, unscale_coords
from moldsim.errors import ConfigError


def test_split_is_deterministic_disjoint_and_65_15_20():
    ids = list(range(1, 101))
    a = split_image_ids(ids, seed=3)
    b = split_image_ids(list(reversed(ids)), seed=3)
    assert a == b
    assert (len(a["train"]), len(a["val"]), len(a["test"])) == (65, 15, 20)
    assert set(a["train"]) | set(a["val"]) | set(a["test"]) == set(ids)
    assert not (set(a["train"]) & set(a["test"])) and not (set(a["val"]) & set(a["test"]))
    assert split_image_ids(ids, seed=4)["test"] != a["test"]


def test_items_match_the_annotations_without_augmentation(tiny_dataset):
    ds = MoldsimDetectionDataset(tiny_dataset, "all", representation="int4", image_size=None)
    coco = json.loads((tiny_dataset / "annotations.json").read_text())
    assert len(ds) == 8 and ds.class_names == ["cross", "dot"]
    img, tgt = ds[0]
    assert img.shape == (4, 96, 128) and img.dtype == torch.float32
    anns = [a for a in coco["annotations"] if a["image_id"] == int(tgt["image_id"])]
    xywh = np.array([a["bbox"] for a in anns])
    np.testing.assert_allclose(tgt["boxes"].numpy(), np.c_[xywh[:, :2], xywh[:, :2] + xywh[:, 2:]], atol=1e-4)
    assert tgt["keypoints"].shape == (len(anns), 1, 3)
    np.testing.assert_allclose(tgt["keypoints"][:, 0, :2].numpy(), [a["keypoints"][:2] for a in anns], atol=1e-4)
    assert tgt["labels"].tolist() == [a["category_id"] for a in anns]
    assert tgt["boxes"].dtype == torch.float32


def test_crosses_are_visible_in_dolp_at_their_keypoints(tiny_dataset):
    ds = MoldsimDetectionDataset(tiny_dataset, "all", representation="dolp", image_size=None)
    img, tgt = ds[1]
    for x, y, _ in tgt["keypoints"][:, 0].numpy():
        assert img[0, int(round(y)), int(round(x))] > 0.3  # marker DoLP 0.5, background 0.02
    assert float(np.median(img[0].numpy())) < 0.1


def test_resize_scales_targets_with_the_image(tiny_dataset):
    full = MoldsimDetectionDataset(tiny_dataset, "all", representation="s0", image_size=None)
    half = MoldsimDetectionDataset(tiny_dataset, "all", representation="s0", image_size=64)
    (_, t_f), (img_h, t_h) = full[2], half[2]
    assert img_h.shape == (1, 48, 64) and float(t_h["scale"]) == 0.5
    expected = scale_coords(t_f["keypoints"][:, 0, :2].numpy(), 0.5)
    np.testing.assert_allclose(t_h["keypoints"][:, 0, :2].numpy(), expected, atol=1e-5)
    np.testing.assert_allclose(unscale_coords(scale_coords(np.array([3.0, 7.0]), 0.37), 0.37), [3.0, 7.0])


@pytest.mark.parametrize("mode", ["conventional", "polar", "combined"])
def test_augmented_keypoints_stay_on_the_markers(tiny_dataset, mode):
    ds = MoldsimDetectionDataset(tiny_dataset, "all", representation="s0", augment=mode, image_size=None, seed=5)
    ref = MoldsimDetectionDataset(tiny_dataset, "all", representation="s0", image_size=None)
    hits, total = 0, 0
    for epoch in range(3):
        ds.set_epoch(epoch)
        for k in range(3):
            img, tgt = ds[k]
            background = float(np.median(ref[k][0][0].numpy()))
            for x, y, _ in tgt["keypoints"][:, 0].numpy():
                # markers are 1500 or 400 DN on a 900 DN background: |S0 - bg| is large there
                hits += abs(float(img[0, int(round(y)), int(round(x))]) - background) > 0.2 * background
                total += 1
            b = tgt["boxes"].numpy()
            assert np.all(b[:, 2] > b[:, 0]) and np.all(b[:, 3] > b[:, 1])
    assert total > 10 and hits / total > 0.9


def test_augmentation_draws_depend_on_epoch_and_seed(tiny_dataset):
    ds = MoldsimDetectionDataset(tiny_dataset, "train", representation="s0", augment="combined", image_size=None)
    a = ds[0][0]
    assert torch.equal(a, ds[0][0])
    ds.set_epoch(1)
    assert not torch.equal(a, ds[0][0])


def test_channel_stats_and_errors(tiny_dataset, tmp_path):
    ds = MoldsimDetectionDataset(tiny_dataset, "train", representation="int3", image_size=None)
    mean, std = channel_stats(ds)
    assert len(mean) == len(std) == 3
    # unpolarized-ish background: each intensity ~ S0/2, so means near 0.5 of the S0 scale
    assert all(0.2 < m < 0.8 for m in mean) and all(s > 0 for s in std)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "manifest.json").write_text('{"format": "other/1"}')
    (tmp_path / "bad" / "annotations.json").write_text('{"images": [], "annotations": [], "categories": []}')
    with pytest.raises(ConfigError, match="manifest.json: format"):
        MoldsimDetectionDataset(tmp_path / "bad")


def test_cropped_items_are_windows_of_the_frame(tiny_dataset):
    full = MoldsimDetectionDataset(tiny_dataset, "all", representation="s0", image_size=None)
    crop = MoldsimDetectionDataset(tiny_dataset, "all", representation="s0", image_size=None, crop_size=48,
                                   cache=True, seed=2)
    on_marker = 0
    for k in range(4):
        (img_f, t_f), (img_c, t_c) = full[k], crop[k]
        assert img_c.shape == (1, 48, 48)
        # the window lies somewhere in the frame: find it by exact match
        h, w = img_f.shape[1:]
        hits = [(x, y) for y in range(h - 47) for x in range(w - 47)
                if torch.equal(img_f[:, y:y + 48, x:x + 48], img_c)]
        assert len(hits) >= 1
        x0, y0 = hits[0]
        kp_full = t_f["keypoints"][:, 0, :2].numpy() - [x0, y0]
        for x, y, _ in t_c["keypoints"][:, 0].numpy():
            assert np.min(np.hypot(*(kp_full - [x, y]).T)) < 1e-4
        on_marker += len(t_c["boxes"]) > 0
        assert torch.equal(crop[k][0], img_c)  # cached: the same item again
    assert on_marker >= 2
    mean_c, _ = channel_stats(crop)  # statistics are taken on whole frames
    mean_f, _ = channel_stats(full)
    assert mean_c == pytest.approx(mean_f, rel=1e-5)


def test_distractors_change_the_background_only(tiny_dataset):
    plain = MoldsimDetectionDataset(tiny_dataset, "all", representation="s0", image_size=None, seed=1)
    noisy = MoldsimDetectionDataset(tiny_dataset, "all", representation="s0", image_size=None, seed=1, distractors=4)
    changed_any = False
    for k in range(4):
        (a, ta), (b, tb) = plain[k], noisy[k]
        assert torch.equal(ta["boxes"], tb["boxes"]) and torch.equal(ta["keypoints"], tb["keypoints"])
        for x0, y0, x1, y1 in ta["boxes"].numpy():
            sl = (slice(None), slice(int(y0 + 0.5), int(y1 + 0.5)), slice(int(x0 + 0.5), int(x1 + 0.5)))
            np.testing.assert_allclose(a[sl].numpy(), b[sl].numpy(), rtol=0.35)  # only the frame's scale may move
        changed_any |= not torch.equal(a, b)
    assert changed_any
    assert channel_stats(noisy)[0] == pytest.approx(channel_stats(plain)[0])  # statistics without them
