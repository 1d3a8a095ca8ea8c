"""A sample's Stokes images from a chosen number of its burst frames.

``detector.capture.read_capture`` averages *all* frames of a sample folder; Table 3
needs one frame as well as the 10-frame average, so this module reads the first
``n_frames`` frames (``raw.png`` is frame 0, ``burst/000.png`` frame 1, ...) one file at
a time with ``read_capture`` (which checks each file against the sample's camera and
subtracts the black level), averages the mosaics, and demosaics them exactly as the
detector does (:meth:`detector.capture.Capture.stokes`).

Convention: frames
    The returned images are in the per-angle frame of :mod:`moldsim.conventions`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from moldsim import conventions  # noqa: F401  (the frame convention cited above)
from moldsim import dataset_format
from moldsim.errors import MoldsimError


@dataclass(frozen=True)
class SampleImages:
    """Per-angle Stokes images of one sample, averaged over ``n_frames`` frames.

    Attributes
    ----------
    s0, s1, s2 : (H, W) float64, DN, black level removed.
    saturated : (H, W) bool, any of a superpixel's pixels saturated in any frame used.
    n_frames : frames averaged.
    meta : the sample's parsed meta.json.
    mosaic : (2H, 2W) float64 the frames' mean raw mosaic (DN, black level removed), or None.
    mosaic_saturated : (2H, 2W) bool, its pixels saturated in any frame used, or None.
    layout : the camera's 2 x 2 mosaic layout (degrees), or None.
    """

    s0: np.ndarray
    s1: np.ndarray
    s2: np.ndarray
    saturated: np.ndarray
    n_frames: int
    meta: dict
    mosaic: np.ndarray | None = None
    mosaic_saturated: np.ndarray | None = None
    layout: tuple | None = None

    def image(self, name: str, saturated_as_nan: bool = False) -> np.ndarray:
        """One polarimetric image by name (``detector.polarimetry.image_by_name``),
        with saturated superpixels flagged invalid (DoLP/AoLP 0 there), or set to NaN
        with ``saturated_as_nan`` (the refiners treat NaN pixels as missing)."""
        from detector.polarimetry import image_by_name

        img = image_by_name(self.s0, self.s1, self.s2, name, invalid=self._invalid())
        if saturated_as_nan:
            img = np.where(self.saturated, np.nan, img)
        return img

    def _invalid(self):
        from detector.polarimetry import invalid_mask

        return invalid_mask(self.s0, self.s1, self.s2, saturated=self.saturated)


def frame_files(sample_dir: str | Path) -> list[Path]:
    """``[raw.png, burst/000.png, burst/001.png, ...]`` of a sample folder."""
    return list(dataset_format.read_sample(sample_dir, require_meta=False).frames)


def load_sample(sample_dir: str | Path, n_frames: int | None = None, demosaic: str = "bilinear") -> SampleImages:
    """Stokes images of a sample from its first ``n_frames`` frames (None: all).

    Parameters
    ----------
    sample_dir : ``DATASET/samples/NNNNNN``.
    n_frames : frames to average, >= 1; more than the sample has is an error.
    demosaic : "bilinear" (default: all four angles on the superpixel centres, which
        avoids the superpixel split's false DoLP on the weave's S0 edges) or "superpixel".

    Returns
    -------
    :class:`SampleImages`.
    """
    from detector.camera import camera_from_sample_meta
    from detector.capture import Capture, read_capture

    sample_dir = Path(sample_dir)
    sample = dataset_format.read_sample(sample_dir)
    files, meta, meta_path = list(sample.frames), sample.meta, sample.meta_path
    n = len(files) if n_frames is None else int(n_frames)
    if not 1 <= n <= len(files):
        raise MoldsimError(f"{sample_dir}: asked for {n} frame(s), the sample has {len(files)} (raw.png + burst/)")
    if n == len(files):
        capture = read_capture(sample_dir)
    else:
        camera = camera_from_sample_meta(meta, str(meta_path))
        total, saturated = None, None
        for path in files[:n]:
            frame = read_capture(path, camera)
            total = frame.mosaic.copy() if total is None else total + frame.mosaic
            saturated = frame.saturated.copy() if saturated is None else saturated | frame.saturated
        capture = Capture(total / n, camera, n, saturated, sample_dir, (0, 0), tuple(files[:n]))
    s0, s1, s2 = capture.stokes(demosaic)
    return SampleImages(s0, s1, s2, capture.saturated_per_angle(), capture.n_frames, meta, capture.mosaic,
                        capture.saturated, capture.layout)


def instance_mask(sample_dir: str | Path, marker_id: int) -> np.ndarray | None:
    """Per-angle bool mask of one marker from ``instances.png`` (label = marker_id + 1),
    or None when the file is missing."""
    import cv2

    path = Path(sample_dir) / dataset_format.INSTANCES
    if not path.is_file():
        return None
    labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return None if labels is None else labels == int(marker_id) + 1


def temporal_noise(sample_dir: str | Path, image_types, boxes, demosaic: str = "superpixel") -> dict:
    """Temporal (sensor) noise of one frame of each image inside each box, from the
    spread of the sample's burst frames.

    Every frame is turned into each image (``image_by_name``); per pixel the standard
    deviation over the frames is taken, and per box its median over the box's pixels.
    This is the noise that averaging removes; the scene's own texture and the
    renderer's Monte Carlo noise are the same in every frame of a burst and are not in it.

    Parameters
    ----------
    sample_dir : a sample folder with at least two frames.
    image_types : names of ``detector.polarimetry.SINGLE_IMAGES``.
    boxes : ``[(x0, y0, x1, y1), ...]`` per-angle px.

    Returns
    -------
    ``{image_type: [sigma per box]}`` of a single frame (image units); NaN for a box with
    no pixel, or with none that is unsaturated in every frame (saturated pixels, and their
    neighbours, which the demosaic mixes with them, are left out: they read the same in
    every frame); empty dict when the sample has one frame.
    """
    from detector.camera import camera_from_sample_meta
    from detector.capture import Capture, read_capture
    from detector.polarimetry import image_by_name
    from detector.refine.common import crop_box

    sample_dir = Path(sample_dir)
    files = frame_files(sample_dir)
    if len(files) < 2:
        return {}
    meta_path = sample_dir / dataset_format.META
    camera = camera_from_sample_meta(json.loads(meta_path.read_text()), str(meta_path))
    sums: dict = {}
    clipped = False  # the pixels saturated in any frame (or next to one: the demosaic spreads it)
    for path in files:
        frame = read_capture(path, camera)
        s0, s1, s2 = Capture(frame.mosaic, camera, 1, frame.saturated, path).stokes(demosaic)
        clipped = clipped | ndimage.binary_dilation(frame.saturated_per_angle(), np.ones((3, 3), bool))
        for name in image_types:
            img = image_by_name(s0, s1, s2, name)
            for k, box in enumerate(boxes):
                crop = crop_box(img, box)
                if crop is None:
                    continue
                acc = sums.setdefault((name, k), [0.0, 0.0])
                acc[0] = acc[0] + crop.pixels
                acc[1] = acc[1] + crop.pixels ** 2
    n = len(files)
    out = {name: [np.nan] * len(boxes) for name in image_types}
    for (name, k), (s, ss) in sums.items():
        var = np.clip((ss - s * s / n) / (n - 1), 0.0, None)
        keep = ~crop_box(clipped, boxes[k]).pixels  # the same pixels as the image's crop
        if keep.any():  # a saturated pixel reads the same in every frame: no noise to see
            out[name][k] = float(np.median(np.sqrt(var[keep])))
    return out
