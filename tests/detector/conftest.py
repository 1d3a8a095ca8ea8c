"""Shared fixtures for the detector tests: a seeded rng and a tiny moldsim dataset drawn
analytically (no simgen): crosses (bright or dark in S0, polarized in DoLP) and dots on
a noisy, weakly polarized background, mosaicked in the documented layout, 12-bit."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from detector.demosaic import mosaic_from_angles
from moldsim.conventions import SONY_MOSAIC_LAYOUT, intensity_at

BIT_DEPTH = 12
BLACK_LEVEL = 64.0


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def draw_scene(rng, width, height, n_markers=2, arm=10, thickness=3):
    """Noise-free per-angle Stokes (S0, S1, S2) and the markers drawn.

    Returns (s0, s1, s2, markers) with markers = [dict(kind, centre (x, y), mask)].
    """
    s0 = np.full((height, width), 900.0)
    # a weak, smooth background polarization (DoLP ~ 0.02)
    s1 = np.full_like(s0, 18.0)
    s2 = np.zeros_like(s0)
    markers = []
    for k in range(n_markers):
        for _ in range(100):  # keep markers apart and inside
            cx = float(rng.uniform(arm + 4, width - arm - 5))
            cy = float(rng.uniform(arm + 4, height - arm - 5))
            if all(np.hypot(cx - m["centre"][0], cy - m["centre"][1]) > 3 * arm for m in markers):
                break
        kind = "cross" if k % 2 == 0 else "dot"
        mask = np.zeros((height, width), np.uint8)
        shift = 4  # cv2 fixed-point: sub-pixel centres
        c = (int(round(cx * 16)), int(round(cy * 16)))
        if kind == "cross":
            cv2.line(mask, (c[0] - arm * 16, c[1]), (c[0] + arm * 16, c[1]), 1, thickness, cv2.LINE_8, shift)
            cv2.line(mask, (c[0], c[1] - arm * 16), (c[0], c[1] + arm * 16), 1, thickness, cv2.LINE_8, shift)
        else:
            cv2.circle(mask, c, 5 * 16, 1, -1, cv2.LINE_8, shift)
        m = mask.astype(bool)
        bright = bool(rng.random() < 0.5)
        s0[m] = 1500.0 if bright else 400.0
        aolp = np.deg2rad(rng.uniform(0, 180))
        dolp = 0.5
        s1[m] = s0[m] * dolp * np.cos(2 * aolp)
        s2[m] = s0[m] * dolp * np.sin(2 * aolp)
        markers.append({"kind": kind, "centre": (cx, cy), "mask": m})
    return s0, s1, s2, markers


def mosaic_frame(rng, s0, s1, s2, layout=SONY_MOSAIC_LAYOUT, noise_dn=8.0, black_level=BLACK_LEVEL):
    """A noisy 12-bit uint16 mosaic of the Stokes images (superpixel sampling)."""
    per = {a: intensity_at(s0, s1, s2, a) for a in (0, 45, 90, 135)}
    mosaic = mosaic_from_angles(per, layout) + black_level
    mosaic = mosaic + rng.normal(0.0, noise_dn, mosaic.shape)
    return np.clip(np.round(mosaic), 0, 2 ** BIT_DEPTH - 1).astype(np.uint16)


def make_tiny_dataset(root: Path, rng, n_images=8, width=128, height=96, burst=2):
    """Write a dataset in the moldsim format (docs/dataset-format.md) under ``root``; return root."""
    from pycocotools import mask as mask_utils

    root = Path(root)
    images, annotations, samples = [], [], []
    for i in range(n_images):
        s0, s1, s2, markers = draw_scene(rng, width, height)
        d = root / "samples" / f"{i:06d}"
        (d / "burst").mkdir(parents=True)
        cv2.imwrite(str(d / "raw.png"), mosaic_frame(rng, s0, s1, s2))
        for b in range(burst - 1):
            cv2.imwrite(str(d / "burst" / f"{b:03d}.png"), mosaic_frame(rng, s0, s1, s2))
        meta = {"camera": {"name": "tiny", "width_px": 2 * width, "height_px": 2 * height, "bit_depth": BIT_DEPTH,
                           "mosaic_layout": [list(r) for r in SONY_MOSAIC_LAYOUT], "pixel_pitch_mm": 0.00345,
                           "K_per_angle": [[100.0, 0, width / 2], [0, 100.0, height / 2], [0, 0, 1]]},
                "sensor": {"black_level_dn": BLACK_LEVEL, "burst": burst, "exposure_ms": 60.0, "gain_dn_per_e": 0.39,
                           "read_noise_e": 2.3}, "markers": []}
        (d / "meta.json").write_text(json.dumps(meta))
        images.append({"id": i + 1, "file_name": f"samples/{i:06d}/raw.png", "width": width, "height": height})
        for m in markers:
            ys, xs = np.nonzero(m["mask"])
            bbox = [float(xs.min() - 0.5), float(ys.min() - 0.5), float(xs.max() - xs.min() + 1),
                    float(ys.max() - ys.min() + 1)]
            rle = mask_utils.encode(np.asfortranarray(m["mask"].astype(np.uint8)))
            rle["counts"] = rle["counts"].decode()
            annotations.append({"id": len(annotations) + 1, "image_id": i + 1,
                                "category_id": 1 if m["kind"] == "cross" else 2, "bbox": bbox,
                                "area": float(m["mask"].sum()), "iscrowd": 0, "segmentation": rle,
                                "num_keypoints": 1, "keypoints": [m["centre"][0], m["centre"][1], 2],
                                "centre_base": list(m["centre"]), "marker_id": len(annotations)})
        samples.append({"index": i, "status": "done", "dir": f"samples/{i:06d}", "sha256": {}})
    coco = {"images": images, "annotations": annotations,
            "categories": [{"id": 1, "name": "cross", "keypoints": ["centre"], "skeleton": []},
                           {"id": 2, "name": "dot", "keypoints": ["centre"], "skeleton": []}]}
    (root / "annotations.json").write_text(json.dumps(coco))
    (root / "manifest.json").write_text(json.dumps({"format": "moldsim-dataset/1", "scenario": "tiny", "seed": 0,
                                                   "count": n_images, "versions": {}, "samples": samples}))
    return root


@pytest.fixture
def tiny_dataset(tmp_path, rng):
    return make_tiny_dataset(tmp_path / "ds", rng)


@pytest.fixture
def make_tiny(tmp_path, rng):
    """``make_tiny(name, n_images)``: another tiny dataset under ``tmp_path / name``."""
    return lambda name, n_images=8: make_tiny_dataset(tmp_path / name, rng, n_images=n_images)


@pytest.fixture
def real_capture_crops(real_captures):
    """``crops(rng, count)``: random 40-80 px crops of the real DoFP captures (one polarizer
    channel, or the 2x2 superpixel mean, alternately); the test skips without captures."""
    from detector.testing.synthetic import random_crops

    files = sorted(real_captures.glob("*.png"))

    def crops(rng, count):
        out = []
        for path in files:
            raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float64)
            h, w = raw.shape[0] // 2 * 2, raw.shape[1] // 2 * 2
            superpixel = raw[:h, :w].reshape(h // 2, 2, w // 2, 2).mean(axis=(1, 3))
            for image in (raw[1::2, 1::2], superpixel):
                out += random_crops(image, rng, count // (2 * len(files)) + 1)
        return out[:count]

    return crops
