"""A torch Dataset over a moldsim dataset folder (the on-disk format: docs/dataset-format.md).

Each item is ``(image, target)``: ``image`` is the ``(C, H, W)`` float32 representation
(:mod:`detector.polarimetry`) of the sample's per-angle intensities, resized so that its
longer side is ``image_size`` and augmented (:mod:`detector.augment`); ``target`` holds
``boxes`` (N, 4) xyxy float32, ``labels`` (N,) int64 (1-based class index),
``keypoints`` (N, 1, 3) float32 ``(x, y, visibility)``, ``image_id`` int64, ``area``,
``iscrowd`` and ``scale`` (resized px per per-angle px).

Splits are deterministic: the image ids are sorted, permuted by
``numpy.random.default_rng(split_seed)`` and cut 65/15/20 (train/val/test) by default.
Augmentation draws come from ``default_rng([seed, epoch, index])``, so they do not depend
on DataLoader worker scheduling; call :meth:`MoldsimDetectionDataset.set_epoch`.

Convention: pixels, frames
    Boxes and keypoints are in the per-angle frame of :mod:`moldsim.conventions`
    (integer = pixel centre), scaled with the image: ``x' = (x + 0.5) s - 0.5``. The
    network sees images already at ``image_size`` (its own resize is then the
    identity), so torchvision's edge-based box scaling never mixes conventions.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import torch

from detector.augment import MODES, augment, paste_distractors, random_crop
from detector.capture import read_capture
from detector.polarimetry import canonical_name, default_intensity_scale, representation
from detector.relight import SensorNoise, draw_relight, relight
from moldsim import dataset_format as fmt
from moldsim.conventions import POLARIZER_ANGLES, stokes_from_intensities
from moldsim.errors import CaptureError, ConfigError

DATASET_FORMAT = fmt.DATASET_FORMAT
DEFAULT_SPLIT = (0.65, 0.15, 0.20)
SPLITS = ("train", "val", "test", "all")


def split_image_ids(image_ids, fractions=DEFAULT_SPLIT, seed: int = 0) -> dict[str, list[int]]:
    """Deterministic train/val/test partition of ``image_ids`` (rounded counts, rest = test)."""
    f = np.asarray(fractions, dtype=np.float64)
    if f.shape != (3,) or np.any(f < 0) or not np.isclose(f.sum(), 1.0):
        raise ValueError(f"split fractions must be three non-negative numbers summing to 1, got {fractions}")
    ids = np.array(sorted(int(i) for i in image_ids), dtype=np.int64)
    perm = ids[np.random.default_rng(seed).permutation(len(ids))]
    n_train = int(round(f[0] * len(ids)))
    n_val = min(int(round(f[1] * len(ids))), len(ids) - n_train)
    return {"train": sorted(perm[:n_train].tolist()), "val": sorted(perm[n_train:n_train + n_val].tolist()),
            "test": sorted(perm[n_train + n_val:].tolist()), "all": sorted(ids.tolist())}


def resize_scale(width: int, height: int, image_size: int | None) -> float:
    """Scale that makes the longer side ``image_size`` (1.0 when ``image_size`` is None)."""
    return 1.0 if image_size is None else float(image_size) / float(max(width, height))


def resize_stack(stack: np.ndarray, scale: float, interpolation=cv2.INTER_AREA) -> np.ndarray:
    """Resize a (C, H, W) stack by ``scale`` (area averaging when shrinking)."""
    c, h, w = stack.shape
    if scale == 1.0:
        return stack
    size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
    out = [cv2.resize(np.ascontiguousarray(ch), size, interpolation=interpolation) for ch in stack]
    return np.stack(out)


def scale_coords(xy: np.ndarray, scale: float) -> np.ndarray:
    """Pixel-centre coordinates under a resize by ``scale``: ``(x + 0.5) s - 0.5``."""
    return (np.asarray(xy, dtype=np.float64) + 0.5) * scale - 0.5


def unscale_coords(xy: np.ndarray, scale: float) -> np.ndarray:
    """Inverse of :func:`scale_coords`."""
    return (np.asarray(xy, dtype=np.float64) + 0.5) / scale - 0.5


def load_dataset_index(root: Path) -> tuple[dict, dict]:
    """``(manifest, annotations)`` of a dataset folder, checked
    (:func:`moldsim.dataset_format.read_index`); ConfigError naming the file."""
    return fmt.read_index(root)


class MoldsimDetectionDataset(torch.utils.data.Dataset):
    """Detection items of one split of a moldsim dataset (see module docstring).

    Parameters
    ----------
    root : dataset folder.
    split : "train", "val", "test" or "all".
    representation : network input name (:data:`detector.polarimetry.REPRESENTATIONS`).
    augment : augmentation mode (:data:`detector.augment.MODES`).
    image_size : longer side of the network input, px (None = per-angle resolution).
    seed : augmentation seed; split_seed, split_fractions : the split.
    demosaic : "superpixel" or "bilinear".
    crop_size : if given, each item is a random ``crop_size`` px square window of the
        resized, augmented image (:func:`detector.augment.random_crop`, mostly placed on a
        marker); for training at full marker resolution at a fraction of a frame's cost.
    distractors : if > 0, paste 0..``distractors`` random polarized non-marker shapes into
        each item after augmenting and cropping (:func:`detector.augment.paste_distractors`):
        hard negatives, clear of the markers' boxes.
    cache : keep each resized image and its targets in memory after the first read (the
        augmentation is still drawn per epoch); about C x H x W x 4 bytes per image.
    relight : probability that an item is relit (:func:`detector.relight.relight`): its
        light scaled by a factor log-uniform in [0.05, 1], unpolarized ambient up to 0.3 times the
        frame's mean intensity added, with the matching shot and read noise (from the
        sample's ``meta.json`` sensor block): poorly lit markers made from well-lit ones.
    """

    def __init__(self, root, split: str = "train", representation: str = "dolp", augment: str = "none",
                 image_size: int | None = 800, seed: int = 0, split_seed: int = 0,
                 split_fractions=DEFAULT_SPLIT, demosaic: str = "superpixel", max_rotation_deg: float = 180.0,
                 use_masks: bool = True, crop_size: int | None = None, cache: bool = False,
                 distractors: int = 0, relight: float = 0.0):
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        if augment not in MODES:
            raise ValueError(f"augment must be one of {MODES}, got {augment!r}")
        self.root = Path(root)
        self.representation = canonical_name(representation)
        self.augment_mode, self.image_size, self.seed = augment, image_size, int(seed)
        self.demosaic, self.max_rotation_deg, self.use_masks = demosaic, float(max_rotation_deg), use_masks
        self.epoch = 0
        if crop_size is not None and int(crop_size) < 32:
            raise ValueError(f"crop_size must be >= 32 px, got {crop_size}")
        self.crop_size = None if crop_size is None else int(crop_size)
        if int(distractors) < 0:
            raise ValueError(f"distractors must be >= 0, got {distractors}")
        self.distractors = int(distractors)
        if not 0.0 <= float(relight) <= 1.0:
            raise ValueError(f"relight must be a probability in [0, 1], got {relight}")
        self.relight = float(relight)
        self._needs_noise = self.relight > 0  # fixed here: channel_stats turns relighting off for a while
        self._cache: dict[int, tuple] | None = {} if cache else None
        self.manifest, self.coco = load_dataset_index(self.root)
        cats = sorted(self.coco["categories"], key=lambda c: c["id"])
        self.category_ids = [int(c["id"]) for c in cats]
        self.class_names = [str(c["name"]) for c in cats]
        self._label_of = {cid: k + 1 for k, cid in enumerate(self.category_ids)}
        done_dirs = fmt.done_dirs(self.manifest)
        images = [im for im in self.coco["images"]
                  if not done_dirs or str(Path(im["file_name"]).parent) in done_dirs]
        self.splits = split_image_ids([im["id"] for im in images], split_fractions, split_seed)
        by_id = {int(im["id"]): im for im in images}
        self.images = [by_id[i] for i in self.splits[split]]
        self._anns: dict[int, list[dict]] = {i: [] for i in by_id}
        for ann in self.coco["annotations"]:
            if int(ann["image_id"]) in self._anns and not ann.get("iscrowd", 0):
                self._anns[int(ann["image_id"])].append(ann)

    def __len__(self) -> int:
        return len(self.images)

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation draws of ``epoch``."""
        self.epoch = int(epoch)

    def capture_path(self, image: dict) -> Path:
        """The sample folder of an image record (or its raw file if not in a sample folder)."""
        raw = self.root / image["file_name"]
        return raw.parent if (raw.parent / fmt.META).is_file() else raw

    def load_intensities(self, image: dict) -> np.ndarray:
        """(4, h, w) float64 per-angle intensities of an image record, checked against it."""
        return self._load(image)[0]

    def _load(self, image: dict) -> tuple[np.ndarray, int]:
        """Per-angle intensities (4, h, w) and the number of frames averaged."""
        cap = read_capture(self.capture_path(image))
        per = cap.per_angle(self.demosaic)
        stack = np.stack([per[a] for a in POLARIZER_ANGLES])
        if (stack.shape[2], stack.shape[1]) != (int(image["width"]), int(image["height"])):
            raise CaptureError(f"{self.root / image['file_name']}: per-angle size {stack.shape[2]}x{stack.shape[1]} "
                               f"!= {fmt.ANNOTATIONS} width/height {image['width']}x{image['height']}")
        return stack, int(cap.n_frames)

    def _sensor_noise(self, image: dict, n_frames: int, scale: float):
        """The sample's :class:`detector.relight.SensorNoise` (needed only to relight)."""
        meta_path = self.capture_path(image) / fmt.META
        try:
            return SensorNoise.from_meta(json.loads(meta_path.read_text()), n_frames, 1.0 / (scale * scale))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CaptureError(f"{meta_path}: relight needs the sensor's gain_dn_per_e and read_noise_e "
                               f"({type(exc).__name__}: {exc})") from None

    def _targets(self, image: dict):
        anns = self._anns[int(image["id"])]
        boxes = np.array([[a["bbox"][0], a["bbox"][1], a["bbox"][0] + a["bbox"][2], a["bbox"][1] + a["bbox"][3]]
                          for a in anns], dtype=np.float64).reshape(-1, 4)
        kps = np.array([a["keypoints"][:2] if a.get("keypoints") else
                        [a["bbox"][0] + a["bbox"][2] / 2, a["bbox"][1] + a["bbox"][3] / 2]
                        for a in anns], dtype=np.float64).reshape(-1, 2)
        labels = np.array([self._label_of[int(a["category_id"])] for a in anns], dtype=np.int64)
        masks = None
        if self.use_masks and anns and all(isinstance(a.get("segmentation"), dict) for a in anns):
            import warnings

            from pycocotools import mask as mask_utils

            with warnings.catch_warnings():  # pycocotools 2.0.x vs numpy 2 "copy keyword" notice
                warnings.simplefilter("ignore", DeprecationWarning)
                masks = np.moveaxis(mask_utils.decode([a["segmentation"] for a in anns]), -1, 0).astype(bool)
        return boxes, kps, labels, masks

    def _resized(self, index: int):
        """(stack float32 (4, H', W'), boxes, keypoints, labels, masks, scale, noise) at image_size
        (``noise``: the sample's sensor noise when relighting, else None)."""
        if self._cache is not None and index in self._cache:
            return self._cache[index]
        image = self.images[index]
        stack, n_frames = self._load(image)
        boxes, kps, labels, masks = self._targets(image)
        scale = resize_scale(stack.shape[2], stack.shape[1], self.image_size)
        noise = self._sensor_noise(image, n_frames, scale) if self._needs_noise else None
        stack = resize_stack(stack, scale).astype(np.float32)
        boxes, kps = scale_coords(boxes, scale), scale_coords(kps, scale)
        if masks is not None:
            # area-resize then "any coverage": thin bars survive a strong reduction
            masks = resize_stack(masks.astype(np.float32), scale) > 0 if len(masks) else \
                np.zeros((0, *stack.shape[1:]), bool)
        item = (stack, boxes, kps, labels, masks, scale, noise)
        if self._cache is not None:
            self._cache[index] = item
        return item

    def frame_stokes(self, index: int):
        """``(s0, s1, s2, intensity_scale, scale)`` of an item's whole, unaugmented frame at
        the image size (for test-time augmentation, :mod:`detector.tta`)."""
        stack, *_, scale, _ = self._resized(index)
        s0, s1, s2 = stokes_from_intensities(*stack.astype(np.float64))
        return s0, s1, s2, default_intensity_scale(s0), scale

    def __getitem__(self, index: int):
        image = self.images[index]
        stack, boxes, kps, labels, masks, scale, noise = self._resized(index)
        rng = np.random.default_rng([self.seed, self.epoch, index])
        aug = augment(stack, kps, boxes, self.augment_mode, rng, masks=masks, max_rotation_deg=self.max_rotation_deg)
        s0, s1, s2 = stokes_from_intensities(*aug.intensities)
        # the intensity scale is the whole frame's, so that a window reads as it would in the frame
        intensity_scale = default_intensity_scale(s0)
        if self.crop_size is not None:
            aug = random_crop(aug, self.crop_size, rng)
        if self.distractors:  # into the window (or frame) itself, so that every item can hold some
            aug.intensities = paste_distractors(aug.intensities, rng, int(rng.integers(0, self.distractors + 1)),
                                                aug.boxes, max_size=min(120, *aug.intensities.shape[1:]) - 6)
        relit = self.relight > 0 and rng.random() < self.relight
        if relit:  # after the distractors, so that they are lit (and noisy) like the markers
            factor, ambient = draw_relight(rng, float(stack.mean()))
            aug.intensities = relight(aug.intensities, factor, ambient, noise, rng)
            intensity_scale = factor * intensity_scale + 2.0 * ambient  # the scale is a quantile of S0
        if self.crop_size is not None or self.distractors or relit:
            s0, s1, s2 = stokes_from_intensities(*aug.intensities)
        img = representation(self.representation, s0, s1, s2, intensity_scale=intensity_scale)
        n = len(aug.keep)
        kp3 = np.concatenate([aug.keypoints, np.full((n, 1), 2.0)], axis=1).reshape(n, 1, 3)
        b = aug.boxes
        target = {
            "boxes": torch.as_tensor(b, dtype=torch.float32).reshape(-1, 4),
            "labels": torch.as_tensor(labels[aug.keep], dtype=torch.int64),
            "keypoints": torch.as_tensor(kp3, dtype=torch.float32),
            "image_id": torch.tensor(int(image["id"]), dtype=torch.int64),
            "area": torch.as_tensor((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]), dtype=torch.float32),
            "iscrowd": torch.zeros(n, dtype=torch.int64),
            "scale": torch.tensor(scale, dtype=torch.float64),
        }
        return torch.from_numpy(img), target


def collate_detection(batch):
    """DataLoader collate for detection: ``(list of images, list of targets)``."""
    images, targets = zip(*batch)
    return list(images), list(targets)


def channel_stats(dataset: MoldsimDetectionDataset, max_images: int = 32) -> tuple[list[float], list[float]]:
    """Per-channel mean and std of the representation over up to ``max_images`` items
    (whole frames, without augmentation), for the network's input normalisation."""
    mode, dataset.augment_mode = dataset.augment_mode, "none"
    crop, dataset.crop_size = dataset.crop_size, None
    distractors, dataset.distractors = dataset.distractors, 0
    relit, dataset.relight = dataset.relight, 0.0
    try:
        total, total_sq, count = None, None, 0
        for k in range(min(len(dataset), max_images)):
            img = dataset[k][0].double()
            flat = img.reshape(img.shape[0], -1)
            total = flat.sum(1) if total is None else total + flat.sum(1)
            total_sq = (flat ** 2).sum(1) if total_sq is None else total_sq + (flat ** 2).sum(1)
            count += flat.shape[1]
    finally:
        dataset.augment_mode, dataset.crop_size, dataset.distractors = mode, crop, distractors
        dataset.relight = relit
    if not count:
        raise ConfigError(f"{dataset.root}: no images in the split to compute channel statistics")
    mean = total / count
    std = torch.sqrt(torch.clamp(total_sq / count - mean ** 2, min=1e-12))
    return [float(v) for v in mean], [float(max(v, 1e-6)) for v in std]
