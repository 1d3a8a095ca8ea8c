"""Camera descriptions for reading DoFP captures: a small YAML file per camera model.

Fields (all required, unknown keys rejected)::

    name            str   camera model, e.g. "FLIR BFS-U3-51S5P-C"
    sensor          str   sensor, e.g. "Sony IMX250MZR"
    width_px        int   mosaic width in sensor pixels (even)
    height_px       int   mosaic height in sensor pixels (even)
    pixel_pitch_mm  float sensor pixel pitch in millimetres (3.45 um = 0.00345)
    bit_depth       int   bits per sample as stored in the file (8..16)
    mosaic_layout   2x2   polarizer angles in degrees, layout[row][col] (see conventions)
    black_level_dn  float black level in DN of the stored file, subtracted on reading

Convention: mosaic layout
    ``mosaic_layout`` follows :mod:`moldsim.conventions` ("mosaic layout" and "Stokes"):
    the angle of each pixel's polarizer is measured counter-clockwise as seen by the
    viewer of the image, and the superpixel whose top-left pixel is ``(0, 0)`` is
    described. A crop keeps its layout only if it starts on an even pixel; an odd crop
    origin would swap rows or columns, so :mod:`detector.capture` refuses odd origins.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from moldsim.conventions import check_layout
from moldsim.errors import ConfigError
from moldsim.yamlio import read_yaml

#: Folder of the camera descriptions shipped with moldsim.
CAMERAS_DIR = Path(__file__).resolve().parents[1] / "assets" / "cameras"


class CameraModel(BaseModel):
    """A DoFP camera as the capture reader needs it (see module docstring for fields)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    sensor: str
    width_px: int = Field(gt=0)
    height_px: int = Field(gt=0)
    pixel_pitch_mm: float = Field(gt=0)
    bit_depth: int = Field(ge=8, le=16)
    mosaic_layout: tuple[tuple[int, int], tuple[int, int]]
    black_level_dn: float = Field(ge=0)

    @field_validator("width_px", "height_px")
    @classmethod
    def _even(cls, v: int) -> int:
        if v % 2:
            raise ValueError(f"must be even (2x2 superpixels), got {v}")
        return v

    @field_validator("black_level_dn")
    @classmethod
    def _below_full_scale(cls, v: float, info) -> float:
        bits = info.data.get("bit_depth")
        if bits is not None and v >= (1 << bits) - 1:
            raise ValueError(f"{v:g} leaves no signal range below the {bits}-bit full scale {(1 << bits) - 1}")
        return v

    @field_validator("mosaic_layout", mode="before")
    @classmethod
    def _layout(cls, v: Any):
        return check_layout(v)

    @property
    def max_dn(self) -> int:
        """Largest value a sample can take in the stored file (``2**bit_depth - 1``)."""
        return (1 << self.bit_depth) - 1


def _format_error(source: str, exc: ValidationError) -> str:
    """One line naming the file and the first offending key."""
    err = exc.errors()[0]
    key = ".".join(str(p) for p in err["loc"]) or "(top level)"
    if err["type"] == "extra_forbidden":
        return f"{source}: {key}: unknown key"
    return f"{source}: {key}: {err['msg']}"


def camera_from_dict(data: dict, source: str = "<camera>") -> CameraModel:
    """Validate a camera description given as a mapping (unknown keys rejected).

    Raises :class:`moldsim.errors.ConfigError` with one line naming ``source`` and the key.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of camera fields, got {type(data).__name__}")
    try:
        return CameraModel(**data)
    except ValidationError as exc:
        raise ConfigError(_format_error(source, exc)) from None


def load_camera(path: str | Path) -> CameraModel:
    """Read a camera YAML file (see module docstring).

    ``path`` may also be the bare name of a shipped camera (``"bfs-u3-51s5p-c"``).
    """
    p = Path(path)
    if not p.exists() and not p.suffix and (CAMERAS_DIR / f"{p.name}.yaml").exists():
        p = CAMERAS_DIR / f"{p.name}.yaml"
    return camera_from_dict(read_yaml(p, "camera file"), str(p))


def camera_from_sample_meta(meta: dict, source: str) -> CameraModel:
    """Camera of a synthetic sample, from its ``meta.json`` ("camera" and "sensor" objects).

    The meta file carries more (intrinsics, pose, ...) than the reader needs; only the
    reader's fields are taken, so extra keys there are expected and ignored.
    """
    cam = meta.get("camera")
    sensor = meta.get("sensor")
    if not isinstance(cam, dict):
        raise ConfigError(f"{source}: camera: missing object")
    if not isinstance(sensor, dict):
        raise ConfigError(f"{source}: sensor: missing object")
    fields = {}
    for key in ("width_px", "height_px", "bit_depth", "mosaic_layout", "pixel_pitch_mm"):
        if key not in cam:
            raise ConfigError(f"{source}: camera.{key}: missing")
        fields[key] = cam[key]
    if "black_level_dn" not in sensor:
        raise ConfigError(f"{source}: sensor.black_level_dn: missing")
    fields["black_level_dn"] = sensor["black_level_dn"]
    fields["name"] = str(cam.get("name") or cam.get("model") or "synthetic")
    fields["sensor"] = str(cam.get("sensor", "synthetic"))
    try:
        return CameraModel(**fields)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err["loc"])
        group = "sensor" if key == "black_level_dn" else "camera"
        raise ConfigError(f"{source}: {group}.{key}: {err['msg']}") from None


def shipped_cameras() -> dict[str, CameraModel]:
    """All camera descriptions in ``assets/cameras``, by file stem."""
    return {p.stem: load_camera(p) for p in sorted(CAMERAS_DIR.glob("*.yaml"))}


def camera_for_size(width: int, height: int, source: str) -> CameraModel:
    """The one shipped camera whose sensor is ``width x height``; error if none or several."""
    matches = [c for c in shipped_cameras().values() if (c.width_px, c.height_px) == (width, height)]
    if len(matches) != 1:
        raise ConfigError(
            f"{source}: no camera given and {len(matches)} shipped cameras are {width}x{height}; "
            "pass a camera description (--camera CAMERA.yaml)"
        )
    return matches[0]
