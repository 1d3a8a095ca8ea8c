"""A scene instance: a concrete scene with its markers placed, its camera and its lights
resolved into world coordinates (mm). Still renderer-free.

World frame: the panel's top face passes through the origin with normal +z (a curved
panel is bent about the y axis, centre of curvature at ``(0, 0, -R)``); marker
positions are surface coordinates ``(s, y)``: ``s`` is the arc length along x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from simgen.camera import CameraModel, camera_model
from simgen.schema import PlacedMarker, Scene


@dataclass(frozen=True)
class MarkerInstance:
    marker_id: int
    shape: str
    position_mm: tuple[float, float]  #: surface coordinates (s, y)
    rotation_deg: float
    to_world: np.ndarray  #: (4, 4) marker local -> world; local z = surface normal
    height_mm: float

    @property
    def base_centre(self) -> np.ndarray:
        return self.to_world[:3, 3].copy()

    @property
    def normal(self) -> np.ndarray:
        return self.to_world[:3, 2].copy()

    @property
    def top_centre(self) -> np.ndarray:
        """Intersection of the two bar axes on the top face (world, mm)."""
        return self.base_centre + self.height_mm * self.normal

    def local_to_world(self, pts: np.ndarray) -> np.ndarray:
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        return pts @ self.to_world[:3, :3].T + self.to_world[:3, 3]


@dataclass(frozen=True)
class LedInstance:
    position: np.ndarray  #: (3,) world mm
    direction: np.ndarray  #: (3,) unit, world


@dataclass(frozen=True)
class SceneInstance:
    scene: Scene
    camera: CameraModel
    markers: tuple[MarkerInstance, ...]
    leds: tuple[LedInstance, ...] = field(default=())

    @property
    def ring_axis_point(self) -> np.ndarray:
        """Where the ring light's axis meets the panel plane z = 0 (the light's centre)."""
        c = self.camera.centre_world
        ox, oy = self.scene.lighting.ring.offset_mm
        R = self.camera.camera_to_world[:3, :3]
        origin = c + R @ np.array([ox, oy, 0.0])
        d = self.camera.optical_axis_world
        if abs(d[2]) < 1e-9:
            return origin
        return origin + d * (-origin[2] / d[2])


def surface_frame(scene: Scene, s: float, y: float, rotation_deg: float) -> np.ndarray:
    """Frame (4, 4) at surface coordinates ``(s, y)``: z = outward normal, x turned by
    ``rotation_deg`` counter-clockwise (seen from above) from the panel's x direction."""
    R = scene.panel.curvature_radius_mm
    if R:
        psi = s / R
        origin = np.array([R * math.sin(psi), y, R * math.cos(psi) - R])
        n = np.array([math.sin(psi), 0.0, math.cos(psi)])
        tx = np.array([math.cos(psi), 0.0, -math.sin(psi)])
    else:
        origin = np.array([s, y, 0.0])
        n = np.array([0.0, 0.0, 1.0])
        tx = np.array([1.0, 0.0, 0.0])
    ty = np.cross(n, tx)
    r = math.radians(rotation_deg)
    x = math.cos(r) * tx + math.sin(r) * ty
    yy = np.cross(n, x)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = x, yy, n, origin
    return M


def random_layout(scene: Scene, rng: np.random.Generator) -> list[PlacedMarker]:
    """Markers at random positions with a minimum spacing (dart throwing).

    Raises ``ValueError`` if the requested count does not fit.
    """
    lay = scene.markers.random
    half_w, half_h = lay.placement_half_extent(scene.panel.size_mm)
    if half_w <= 0 or half_h <= 0:
        raise ValueError("markers.random.margin_mm leaves no room on the panel")
    placed: list[PlacedMarker] = []
    tries = 0
    while len(placed) < lay.count:
        tries += 1
        if tries > 2000 * lay.count:
            raise ValueError(f"cannot place {lay.count} markers {lay.min_spacing_mm} mm apart on the panel")
        p = (float(rng.uniform(-half_w, half_w)), float(rng.uniform(-half_h, half_h)))
        if any(math.dist(p, q.position_mm) < lay.min_spacing_mm for q in placed):
            continue
        shape = lay.shapes[int(rng.integers(len(lay.shapes)))]
        rot = float(rng.uniform(*lay.rotation_deg))
        placed.append(PlacedMarker(shape=shape, position_mm=p, rotation_deg=rot))
    return placed


def ring_leds(scene: Scene, cam: CameraModel) -> tuple[LedInstance, ...]:
    ring = scene.lighting.ring
    if not ring.enabled or ring.power_w <= 0:
        return ()
    R = cam.camera_to_world[:3, :3]
    c = cam.centre_world
    ox, oy = ring.offset_mm
    out = []
    for k in range(ring.led_count):
        a = 2 * math.pi * k / ring.led_count
        local = np.array([ox + ring.radius_mm * math.cos(a), oy + ring.radius_mm * math.sin(a), 0.0])
        out.append(LedInstance(position=c + R @ local, direction=cam.optical_axis_world))
    return tuple(out)


def build_instance(scene: Scene, layout_rng: np.random.Generator) -> SceneInstance:
    """Place the markers (random layouts draw from ``layout_rng``) and resolve the camera."""
    placed = random_layout(scene, layout_rng) if scene.markers.layout == "random" else list(scene.markers.explicit)
    markers = tuple(
        MarkerInstance(marker_id=i, shape=m.shape, position_mm=tuple(m.position_mm), rotation_deg=m.rotation_deg,
                       to_world=surface_frame(scene, m.position_mm[0], m.position_mm[1], m.rotation_deg),
                       height_mm=scene.markers.geometry.height_mm)
        for i, m in enumerate(placed))
    cam = camera_model(scene)
    return SceneInstance(scene=scene, camera=cam, markers=markers, leds=ring_leds(scene, cam))
