"""Reading DoFP captures: a raw mosaic file, a burst folder, or a synthetic sample folder.

``read_capture(path, camera=None)`` accepts

* a raw mosaic file: PNG (8/16-bit, via OpenCV) or TIFF (via tifffile), one value per
  sensor pixel; a camera with bit depth ``b`` stores values ``0 .. 2**b - 1`` (a 12-bit
  camera file holds 0..4095 in uint16);
* a burst folder of such files (``*.png``, ``*.tif``, ``*.tiff``, sorted by name): the
  frames are averaged (a running mean, frame by frame);
* a sample folder written by ``simgen`` (``raw.png`` + optional ``burst/*.png`` +
  ``meta.json``): the frames are ``raw.png`` then ``burst/*.png``, and ``meta.json``'s
  "camera" and "sensor" objects are the camera description.

``camera`` is a :class:`~detector.camera.CameraModel`, a camera YAML path, or ``None``
(then the sample's meta.json, or else the one shipped camera of the file's size).

Every problem with a file raises :class:`moldsim.errors.CaptureError` naming it.

Convention: frames, mosaic layout
    ``Capture.mosaic`` is in the mosaic frame; ``per_angle`` and ``stokes`` return the
    per-angle frame of :mod:`moldsim.conventions`. A crop (``crop_origin``) must start on
    an even sensor pixel so that the camera's ``mosaic_layout`` still describes it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from detector.camera import CameraModel, camera_for_size, camera_from_sample_meta, load_camera
from detector.demosaic import any_in_superpixel, demosaic
from moldsim import dataset_format
from moldsim.conventions import stokes_from_intensities
from moldsim.errors import CaptureError, ConfigError

FRAME_SUFFIXES = (".png", ".tif", ".tiff")


@dataclass(frozen=True)
class Capture:
    """A mosaic (averaged over its frames) with its camera.

    Attributes
    ----------
    mosaic : (H, W) float64, DN with the black level subtracted (not clipped, so that
        averaging noise stays unbiased).
    camera : the camera description used to read it.
    n_frames : number of frames averaged.
    saturated : (H, W) bool, True where any frame reached the camera's maximum DN.
    source : the path read.
    crop_origin : (x0, y0) of ``mosaic`` on the sensor, both even.
    """

    mosaic: np.ndarray
    camera: CameraModel
    n_frames: int
    saturated: np.ndarray
    source: Path
    crop_origin: tuple[int, int] = (0, 0)
    frame_files: tuple[Path, ...] = field(default=(), repr=False)

    @property
    def layout(self):
        """The mosaic layout of this capture (the camera's)."""
        return self.camera.mosaic_layout

    def per_angle(self, method: str = "superpixel") -> dict[int, np.ndarray]:
        """``{0: I0, 45: I45, 90: I90, 135: I135}``, each (H/2, W/2) float64 DN."""
        return demosaic(self.mosaic, self.layout, method)

    def stokes(self, method: str = "superpixel", saturated_as_nan: bool = False
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(S0, S1, S2)`` in the per-angle frame (Equation 1), each (H/2, W/2) float64;
        with ``saturated_as_nan`` NaN where :meth:`saturated_per_angle` (the refiners treat
        NaN pixels as missing: a clipped pixel is not a measurement)."""
        i = self.per_angle(method)
        s = stokes_from_intensities(i[0], i[45], i[90], i[135])
        if not saturated_as_nan:
            return s
        bad = self.saturated_per_angle()
        return tuple(np.where(bad, np.nan, v) for v in s)

    def saturated_per_angle(self) -> np.ndarray:
        """(H/2, W/2) bool: True where any of the superpixel's four pixels saturated."""
        return any_in_superpixel(self.saturated)

    def crop(self, x0: int, y0: int, width: int, height: int) -> "Capture":
        """A sub-mosaic; ``x0, y0, width, height`` in sensor pixels, all even."""
        if any(v % 2 for v in (x0, y0, width, height)):
            raise ValueError("crop origin and size must be even to keep the mosaic layout, "
                             f"got {(x0, y0, width, height)}")
        h, w = self.mosaic.shape
        if x0 < 0 or y0 < 0 or width <= 0 or height <= 0 or x0 + width > w or y0 + height > h:
            raise ValueError(f"crop {(x0, y0, width, height)} outside the {w}x{h} mosaic")
        sl = (slice(y0, y0 + height), slice(x0, x0 + width))
        ox, oy = self.crop_origin
        return Capture(self.mosaic[sl], self.camera, self.n_frames, self.saturated[sl], self.source,
                       (ox + x0, oy + y0), self.frame_files)


def _read_frame(path: Path) -> np.ndarray:
    """One raw file as a 2-D integer array (no checks against a camera yet)."""
    suffix = path.suffix.lower()
    if suffix == ".png":
        # IMREAD_UNCHANGED keeps 16-bit samples and any colour channels (checked below).
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise CaptureError(f"{path}: cannot decode PNG (truncated or not a PNG file)")
    elif suffix in (".tif", ".tiff"):
        import tifffile

        try:
            img = tifffile.imread(str(path))
        except Exception as exc:  # tifffile raises many types for corrupt files
            first = (str(exc).strip().splitlines() or [""])[0]
            raise CaptureError(f"{path}: cannot decode TIFF ({type(exc).__name__}: {first})") from None
    else:
        raise CaptureError(f"{path}: unsupported file type {suffix!r} (expected .png, .tif or .tiff)")
    img = np.asarray(img)
    if img.ndim != 2:
        raise CaptureError(f"{path}: not a raw mosaic: expected one channel (H, W), got shape {img.shape}")
    if img.dtype not in (np.uint8, np.uint16):
        raise CaptureError(f"{path}: unsupported sample type {img.dtype} (expected uint8 or uint16)")
    return img


def _check_frame(img: np.ndarray, path: Path, camera: CameraModel, crop_origin) -> None:
    h, w = img.shape
    if h % 2 or w % 2:
        raise CaptureError(f"{path}: odd mosaic size {w}x{h}: a DoFP mosaic has whole 2x2 superpixels")
    x0, y0 = crop_origin
    if crop_origin == (0, 0):
        if (w, h) != (camera.width_px, camera.height_px):
            raise CaptureError(
                f"{path}: size {w}x{h} does not match camera {camera.name!r} "
                f"({camera.width_px}x{camera.height_px}); for a crop pass crop_origin")
    elif x0 + w > camera.width_px or y0 + h > camera.height_px:
        raise CaptureError(f"{path}: crop at {crop_origin} of size {w}x{h} exceeds the "
                           f"{camera.width_px}x{camera.height_px} sensor")
    if img.dtype == np.uint8 and camera.bit_depth != 8:
        raise CaptureError(f"{path}: 8-bit file but camera {camera.name!r} is {camera.bit_depth}-bit")
    peak = int(img.max())
    if peak > camera.max_dn:
        raise CaptureError(f"{path}: value {peak} exceeds {camera.max_dn}, the maximum of a "
                           f"{camera.bit_depth}-bit camera ({camera.name!r})")


def _frames_of(path: Path) -> tuple[list[Path], dict | None]:
    """The frame files of ``path`` and, for a sample folder, its parsed meta.json."""
    if path.is_file():
        return [path], None
    if not path.is_dir():
        raise CaptureError(f"{path}: no such file or folder")
    if dataset_format.is_sample_folder(path):
        try:
            sample = dataset_format.read_sample(path, require_meta=False, burst_suffixes=FRAME_SUFFIXES)
        except dataset_format.DatasetFormatError as exc:
            raise CaptureError(str(exc)) from None
        return list(sample.frames), sample.meta
    frames = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in FRAME_SUFFIXES)
    if not frames:
        raise CaptureError(f"{path}: empty burst folder (no .png/.tif/.tiff frames)")
    return frames, None


def _resolve_camera(camera, meta, frames: list[Path], path: Path) -> CameraModel:
    if isinstance(camera, CameraModel):
        return camera
    if camera is not None:
        return load_camera(camera)
    if meta is not None:
        return camera_from_sample_meta(meta, str(path / dataset_format.META))
    first = _read_frame(frames[0])
    try:
        return camera_for_size(first.shape[1], first.shape[0], str(frames[0]))
    except ConfigError as exc:
        raise CaptureError(str(exc)) from None


def read_capture(path: str | Path, camera: CameraModel | str | Path | None = None,
                 crop_origin: tuple[int, int] = (0, 0)) -> Capture:
    """Read a raw mosaic file, a burst folder or a sample folder (see module docstring).

    Parameters
    ----------
    path : file or folder.
    camera : camera description, YAML path, or None (sample meta.json / shipped camera).
    crop_origin : (x0, y0) sensor position of the file's top-left pixel, both even; with
        the default (0, 0) the file must be the full sensor size.

    Returns
    -------
    :class:`Capture` with ``mosaic`` (H, W) float64 DN, black level subtracted, averaged
    over all frames.
    """
    path = Path(path)
    x0, y0 = (int(v) for v in crop_origin)
    if x0 % 2 or y0 % 2 or x0 < 0 or y0 < 0:
        raise CaptureError(f"{path}: crop origin {crop_origin} must be even and >= 0 to keep the mosaic layout")
    frames, meta = _frames_of(path)
    cam = _resolve_camera(camera, meta, frames, path)
    total = None
    saturated = None
    for k, frame_path in enumerate(frames):
        img = _read_frame(frame_path)
        _check_frame(img, frame_path, cam, (x0, y0))
        if total is None:
            total = np.zeros(img.shape, dtype=np.float64)
            saturated = np.zeros(img.shape, dtype=bool)
            dtype0 = img.dtype
        elif img.shape != total.shape or img.dtype != dtype0:
            raise CaptureError(f"{frame_path}: frame {k} is {img.shape[1]}x{img.shape[0]} {img.dtype}, "
                               f"frame 0 ({frames[0].name}) is {total.shape[1]}x{total.shape[0]} {dtype0}")
        total += img
        saturated |= img >= cam.max_dn
    if meta is not None:
        expected = (meta.get("sensor") or {}).get("burst")
        # "burst" may count all frames or only the extra ones in burst/: accept both.
        if isinstance(expected, int) and expected not in (len(frames), len(frames) - 1):
            raise CaptureError(f"{path / dataset_format.META}: sensor.burst says {expected} frames, "
                               f"found {len(frames)} (raw.png + burst/)")
    mosaic = total / len(frames) - cam.black_level_dn
    return Capture(mosaic, cam, len(frames), saturated, path, (x0, y0), tuple(frames))
