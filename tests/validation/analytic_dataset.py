"""A small moldsim-format dataset drawn analytically (no renderer), whose Table 3 rates
are known from its construction.

Every image holds four flat crosses drawn at mosaic resolution (each polarizer pixel sees
the cross at its own position, as on the sensor), bright and linearly polarized (DoLP 0.5,
AoLP 30 deg) on an unpolarized background, with Gaussian read noise far below the
contrast (CNR ~ 250 per mosaic pixel). A working refiner finds each drawn centre within
a few hundredths of a pixel. In ``DISPLACED`` of every image's crosses the annotation's
keypoint is moved ``SHIFT_PX`` = 1 px away from the drawn centre: scored at the 0.5 px
tolerance, those are accepted but not accurate. So every refiner that works must give:
accepted rate 1, accurate rate ``ACCURATE`` (``N_ACCURATE`` of ``N_MARKERS``), on every
image that shows the cross (I0...I135, S0, S1, S2, DoLP), for both methods, averaged
and single-frame. A change that breaks the refiner (a bias of 0.5 px) or the scoring
(tolerance, reference centre, matching) moves these rates.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from detector.testing.synthetic import draw_cross
from moldsim.conventions import SONY_MOSAIC_LAYOUT, polarizer_angle_map

W, H = 160, 120  # per-angle px
N_IMAGES = 5
BURST = 3
SHIFT_PX = 1.0
DISPLACED = (1, 3)  # which of an image's four crosses carry a displaced keypoint
N_MARKERS = 4 * N_IMAGES
N_ACCURATE = (4 - len(DISPLACED)) * N_IMAGES
ACCURATE = N_ACCURATE / N_MARKERS
BLACK_LEVEL = 16.0
FX = 1500.0  # per-angle px; 500 mm away: a 1 mm bar is 3 px wide, a 10 mm cross 30 px across
DISTANCE_MM = 500.0


def _meta() -> dict:
    w2c = [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, DISTANCE_MM], [0, 0, 0, 1]]  # looking down at the panel
    return {"camera": {"name": "analytic", "sensor": "IMX253MZR", "width_px": 2 * W, "height_px": 2 * H,
                       "bit_depth": 12, "mosaic_layout": [list(r) for r in SONY_MOSAIC_LAYOUT],
                       "pixel_pitch_mm": 0.00345, "K_per_angle": [[FX, 0, (W - 1) / 2], [0, FX, (H - 1) / 2], [0, 0, 1]],
                       "distortion": {"k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "k3": 0.0}, "world_to_camera": w2c},
            "sensor": {"black_level_dn": BLACK_LEVEL, "burst": BURST, "exposure_ms": 60.0, "gain_dn_per_e": 0.39,
                       "read_noise_e": 2.3},
            # a flat cross: 1 micrometre high, so its view predicts no relief
            "scene": {"panel": {"curvature_radius_mm": None}, "pose": {"distance_mm": DISTANCE_MM},
                      "markers": {"geometry": {"size_mm": 10.0, "bar_width_mm": 1.0, "height_mm": 0.001,
                                               "draft_deg": 10.0}}},
            "markers": []}


def write_analytic_dataset(root: Path, rng: np.random.Generator) -> Path:
    """Write the dataset (module docstring) under ``root``; returns ``root``."""
    root = Path(root)
    theta = np.deg2rad(polarizer_angle_map(SONY_MOSAIC_LAYOUT, 2 * H, 2 * W))
    background, contrast, dolp, aolp = 600.0, 800.0, 0.5, np.deg2rad(30.0)
    arm, bar, blur = 15.0, 3.0, 0.7  # per-angle px
    images, annotations, samples = [], [], []
    for i in range(N_IMAGES):
        centres = [(40.0 + 80.0 * (k % 2) + rng.uniform(-3, 3), 30.0 + 60.0 * (k // 2) + rng.uniform(-3, 3))
                   for k in range(4)]
        profile = np.zeros((2 * H, 2 * W))
        for (x, y) in centres:  # mosaic resolution: per-angle (x, y) is mosaic (2x + 0.5, 2y + 0.5)
            rot = float(rng.uniform(0, 90))
            profile += draw_cross((2 * H, 2 * W), (2 * x + 0.5, 2 * y + 0.5), (rot, rot + 90.0), 2 * bar, 2 * arm,
                                  2 * blur, 1.0, 0.0, supersample=4)
        s0 = background + contrast * profile
        pol = dolp * (background + contrast) * profile
        expected = 0.5 * (s0 + pol * (np.cos(2 * aolp) * np.cos(2 * theta) + np.sin(2 * aolp) * np.sin(2 * theta)))
        d = root / "samples" / f"{i:06d}"
        (d / "burst").mkdir(parents=True)
        for f in range(BURST):
            frame = np.clip(np.rint(expected + BLACK_LEVEL + rng.normal(0.0, 3.0, expected.shape)), 0, 4095)
            path = d / "raw.png" if f == 0 else d / "burst" / f"{f - 1:03d}.png"
            assert cv2.imwrite(str(path), frame.astype(np.uint16))
        (d / "meta.json").write_text(json.dumps(_meta()))
        images.append({"id": i + 1, "file_name": f"samples/{i:06d}/raw.png", "width": W, "height": H,
                       "burst": BURST, "distance_mm": DISTANCE_MM})
        for k, (x, y) in enumerate(centres):
            kx, ky = (x + SHIFT_PX, y) if k in DISPLACED else (x, y)
            half = arm + 4.0
            annotations.append({"id": len(annotations) + 1, "image_id": i + 1, "category_id": 1,
                                "bbox": [x - half, y - half, 2 * half, 2 * half], "area": 4 * half * half,
                                "iscrowd": 0, "num_keypoints": 1, "keypoints": [kx, ky, 2], "centre_base": [kx, ky],
                                "marker_id": k, "visible_fraction": 1.0, "radial_position_mm": 10.0 * k,
                                "distance_mm": DISTANCE_MM})
        samples.append({"index": i, "status": "done", "dir": f"samples/{i:06d}", "sha256": {}})
    coco = {"images": images, "annotations": annotations,
            "categories": [{"id": 1, "name": "cross", "keypoints": ["centre"], "skeleton": []},
                           {"id": 2, "name": "dot", "keypoints": ["centre"], "skeleton": []}]}
    (root / "annotations.json").write_text(json.dumps(coco))
    (root / "manifest.json").write_text(json.dumps({"format": "moldsim-dataset/1", "scenario": "analytic", "seed": 0,
                                                   "count": N_IMAGES, "versions": {}, "samples": samples}))
    return root
