"""The experiment file (``scenes/experiment_3d.yaml``): a pydantic schema.

The paper's 3-D experiment (§4.4): a large CFRP part with molded crosses at known
positions, a polarimetric camera on a robot flange moved to each marker for a few views,
the flange's pose measured by a tracker, an eye-hand transform (camera in the flange's
frame) known from a calibration. Every view is rendered by ``simgen`` from
``view_scene``: a simgen scene (every value fixed, no samplers) of which this module
sets, per view, ``panel.size_mm`` (``view_panel_mm``: only the part of the panel in view is
in the Mitsuba scene), ``markers`` (the part's markers on that patch) and ``pose``.

Units: millimetres and degrees everywhere; pixel values are per-angle pixels.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from moldsim.errors import ConfigError
from moldsim.yamlio import read_yaml


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PartMarker(_Model):
    position_mm: tuple[float, float] = Field(description="(x, y) on the part's top face, part centred at (0, 0)")
    rotation_deg: float = Field(0.0, ge=-360, le=360)


class Part(_Model):
    """The part: a flat CFRP plate, top face z = 0 of the part (world) frame."""

    size_mm: tuple[float, float] = (3600.0, 1300.0)
    markers: tuple[PartMarker, ...] = Field(min_length=1)

    @model_validator(mode="after")
    def _check(self):
        w, h = self.size_mm
        if min(w, h) <= 0:
            raise ValueError("size_mm: must be two positive lengths")
        for k, m in enumerate(self.markers):
            x, y = m.position_mm
            if abs(x) > w / 2 or abs(y) > h / 2:
                raise ValueError(f"markers.{k}.position_mm: ({x:g}, {y:g}) is off the {w:g} x {h:g} mm part")
        return self


class Views(_Model):
    """How the robot places the camera for each marker: ``per_marker`` views around the
    marker's normal, azimuths evenly spread (a random start per marker), each view's
    distance, tilt and roll drawn uniformly from its range, and the marker off the image
    centre by up to ``look_at_offset_mm`` (uniform in a disc)."""

    per_marker: int = Field(5, ge=1, le=50)
    distance_mm: tuple[float, float] = (500.0, 600.0)
    tilt_deg: tuple[float, float] = (5.0, 12.0)
    roll_deg: tuple[float, float] = (-30.0, 30.0)
    look_at_offset_mm: float = Field(20.0, ge=0, le=500)

    @model_validator(mode="after")
    def _check(self):
        for name, (lo, hi), (a, b) in (("distance_mm", self.distance_mm, (300, 1500)),
                                        ("tilt_deg", self.tilt_deg, (0, 75)), ("roll_deg", self.roll_deg, (-360, 360))):
            if not (a <= lo <= hi <= b):
                raise ValueError(f"{name}: [{lo:g}, {hi:g}] must be low <= high within [{a}, {b}]")
        return self


class PoseError(_Model):
    """Gaussian error of a rigid transform: per-axis translation and rotation (rotation
    vector components), 1 sigma."""

    position_sigma_mm: float = Field(ge=0, le=100)
    rotation_sigma_deg: float = Field(ge=0, le=10)


class Robot(_Model):
    """The camera on the flange (true eye-hand transform), the tracker's error on each
    measured flange pose, and the eye-hand calibration's error (one draw per repeat)."""

    eye_hand_translation_mm: tuple[float, float, float] = Field(
        (0.0, -80.0, 150.0), description="camera centre in the flange frame")
    eye_hand_rotation_deg: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="camera axes in the flange frame, rotation vector (deg)")
    tracker: PoseError = PoseError(position_sigma_mm=0.045, rotation_sigma_deg=0.01)
    eye_hand_error: PoseError = PoseError(position_sigma_mm=0.03, rotation_sigma_deg=0.005)


class Measurement(_Model):
    boxes: Literal["truth", "detector"] = Field(
        "truth", description="boxes to refine: the ground truth's, or the shipped fast detector's on each view's "
        "noisy capture (validation/experiment/boxes.py)")
    method: Literal["model", "hough"] = "model"
    image: Literal["dolp", "s0"] = "dolp"
    use_view: bool = Field(True, description="give the model refiner the view (its relief fit's p prior)")
    frames: int = Field(1, ge=1, le=100, description="noisy frames averaged per view")
    box_margin_px: float = Field(2.0, ge=0, le=100)
    exposure_fill: float | None = Field(
        None, gt=0, le=1, description="auto-exposure: shorten a view's exposure so that its brightest 0.1 % of "
        "pixels expect this fraction of the full well; null = the scene's exposure for every view")
    min_visible: float = Field(0.5, ge=0, le=1, description="views where less of the top face is seen are skipped")
    perfect_sigma_px: float = Field(0.01, gt=0, description="per-observation sigma given to exact centres")
    fallback_sigma_px: float = Field(0.25, gt=0, description="per-axis sigma of fits without a covariance (hough)")
    max_sigma_px: float = Field(2.0, gt=0, description="fits claiming more than this are dropped as invalid")


class Results(_Model):
    min_distance_mm: float = Field(1000.0, ge=0, description="marker pairs at least this far apart are scored")
    bootstrap: int = Field(2000, ge=100, le=100000, description="bootstrap resamples for the intervals")
    min_ray_angle_deg: float = Field(2.0, gt=0, le=90, description="views spanning less are a singular geometry")


class Experiment(_Model):
    name: str = "experiment_3d"
    description: str = ""
    seed: int = Field(0, ge=0)
    repeats: int = Field(4, ge=1, le=100)
    part: Part
    view_panel_mm: tuple[float, float] = Field((500.0, 500.0), description="the patch of panel rendered per view")
    crop_px: tuple[int, int] | None = Field(
        (640, 640), description="render only this window of the sensor (sensor px, even) round the marker; "
        "null = the whole sensor")
    views: Views = Views()
    robot: Robot = Robot()
    measurement: Measurement = Measurement()
    results: Results = Results()
    view_scene: dict = Field(default_factory=dict, description="a simgen scene: camera, lighting, sensor, render, "
                             "panel material, marker geometry")

    @model_validator(mode="after")
    def _check(self):
        if min(self.view_panel_mm) <= 0:
            raise ValueError("view_panel_mm: must be two positive lengths")
        if self.crop_px is not None and (min(self.crop_px) < 16 or any(c % 2 for c in self.crop_px)):
            raise ValueError("crop_px: must be two even sizes >= 16 (sensor px), or null")
        for key in ("pose",):
            if key in self.view_scene:
                raise ValueError(f"view_scene.{key}: set per view by the experiment; remove it")
        return self

    @property
    def n_markers(self) -> int:
        return len(self.part.markers)


def load_experiment(path: str | Path, overrides: dict | None = None) -> Experiment:
    """Load and validate an experiment file (``overrides``: ``{"dotted.key": value}``).

    Raises
    ------
    ConfigError : one line naming the file and the key, for any unreadable file, unknown
        key or impossible value (``view_scene`` included: it is checked as a simgen scene).
    """
    from simgen.scenario import _override

    raw = read_yaml(Path(path), "experiment file")
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: an experiment file must be a mapping of keys")
    for key, value in (overrides or {}).items():
        _override(raw, key, value)
    try:
        exp = Experiment.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"]) or "<root>"
        msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"].removeprefix("Value error, ")
        raise ConfigError(f"{path}: {loc}: {msg}") from None
    from validation.experiment.views import check_view_scene

    check_view_scene(exp, str(path))
    return exp

