"""The view of a relief marker: what a known camera and panel pose predict for its image.

A molded cross is a 3-D relief: its top face stands ``h`` above the panel. A camera ray
meets the top face and the base at points that project apart by the **projected height
vector** ``p = pi(X) - pi(X - h n)`` (``X`` the top-face point, ``n`` the panel normal,
``pi`` the full camera projection, distortion included). ``p`` is the same 2-D vector for
both bars of a cross, and it changes slowly across the image (by ~h/Z per pixel), so the
detected box is a good enough place to evaluate it: an error of a few pixels in where the
marker is moves ``p`` by thousandths of a pixel.

:class:`MarkerView` holds the camera (per-angle intrinsics, distortion, world-to-camera
pose), the panel's top surface (a plane ``z = 0`` or a cylinder about the world y axis,
as ``simgen`` builds panels) and the marker's CAD dimensions; :meth:`MarkerView.bar_geometry`
turns them into the across-bar positions the relief model of :mod:`detector.refine.relief`
needs, in pixels. Build one from a sample's ``meta.json`` with :func:`view_from_sample_meta`.

Convention: pixels
    From :mod:`moldsim.conventions`: per-angle pixel coordinates, x right, y down,
    integer = pixel centre; camera axes OpenCV (x right, y down, z forward), mm.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from moldsim import conventions  # noqa: F401  (the pixel convention cited above)
from moldsim import dataset_format
from moldsim.errors import ConfigError


@dataclass(frozen=True)
class MarkerDims:
    """The marker's CAD dimensions (mm, degrees), as the mold makes it."""

    size_mm: float = 20.0
    bar_width_mm: float = 0.5
    height_mm: float = 1.5
    draft_deg: float = 5.0
    fillet_mm: float = 0.05
    dot_diameter_mm: float = 3.0  #: a dot marker's top-face diameter

    @property
    def draft_extension_mm(self) -> float:
        """How far the base outline reaches beyond the top face's on each side."""
        return self.height_mm * math.tan(math.radians(self.draft_deg))


@dataclass(frozen=True)
class BarGeometry:
    """Across one bar, in image pixels, relative to the bar's top-face axis.

    ``width``: the top face's width; ``draft``: how much wider the base is on each side
    (its half-width minus the top's); ``offset``: the base axis's signed distance from the
    top axis along the bar's normal ``n = (-sin phi, cos phi)`` (``-p . n``).
    """

    width: float
    draft: float
    offset: float


def view_arm_lengths(geometry, dims: MarkerDims) -> tuple[float, float]:
    """Each bar's arm length (px, centre to tip) that the marker's CAD gives at the scale of
    ``geometry`` (the two bars' :class:`BarGeometry`): half of ``dims.size_mm``, scaled along
    bar ``j`` by the other bar's top-face width over ``dims.bar_width_mm``."""
    return tuple(0.5 * dims.size_mm * geometry[1 - j].width / dims.bar_width_mm for j in range(2))


@dataclass(frozen=True)
class MarkerView:
    """A calibrated view of a panel with relief markers (see module docstring).

    K : (3, 3) per-angle intrinsics; dist : (5,) OpenCV k1 k2 p1 p2 k3 (normalised);
    world_to_camera : (4, 4), mm; curvature_radius_mm : None (flat panel, top surface
    ``z = 0``) or the radius of a cylindrical panel bent about the world y axis (top
    surface ``x^2 + (z + r)^2 = r^2``); dims : the marker's dimensions.
    """

    K: np.ndarray
    dist: np.ndarray
    world_to_camera: np.ndarray
    curvature_radius_mm: float | None
    dims: MarkerDims

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) world mm -> (N, 2) per-angle px, distortion included."""
        pw = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        rot, tvec = self.world_to_camera[:3, :3], self.world_to_camera[:3, 3]
        rvec, _ = cv2.Rodrigues(rot)
        xy, _ = cv2.projectPoints(pw, rvec, tvec, self.K, self.dist)
        return xy.reshape(-1, 2)

    def _surface(self, origin: np.ndarray, direction: np.ndarray, lift: float):
        """First hit of the ray with the top surface lifted by ``lift`` along its normal:
        (point, unit normal), or None."""
        r = self.curvature_radius_mm
        if not r:
            if abs(direction[2]) < 1e-12:
                return None
            t = (lift - origin[2]) / direction[2]
            return (origin + t * direction, np.array([0.0, 0.0, 1.0])) if t > 0 else None
        centre = np.array([0.0, origin[1], -r])  # the cylinder's axis is world y through (0, ., -r)
        o = origin - centre
        a = direction[0] ** 2 + direction[2] ** 2
        b = 2.0 * (o[0] * direction[0] + o[2] * direction[2])
        c = o[0] ** 2 + o[2] ** 2 - (r + lift) ** 2
        disc = b * b - 4 * a * c
        if a < 1e-12 or disc < 0:
            return None
        roots = sorted(((-b - math.sqrt(disc)) / (2 * a), (-b + math.sqrt(disc)) / (2 * a)))
        t = next((t for t in roots if t > 0), None)
        if t is None:
            return None
        point = origin + t * direction
        normal = np.array([point[0], 0.0, point[2] + r])
        return point, normal / np.linalg.norm(normal)

    def top_point(self, x: float, y: float):
        """The top-face point seen at per-angle pixel ``(x, y)`` and the panel normal there:
        ``(X (3,), n (3,))`` in world mm, or None when the ray misses the panel."""
        ray = cv2.undistortPoints(np.array([[[x, y]]], dtype=np.float64), self.K, self.dist).reshape(2)
        cam_to_world = np.linalg.inv(self.world_to_camera)
        origin = cam_to_world[:3, 3]
        direction = cam_to_world[:3, :3] @ np.array([ray[0], ray[1], 1.0])
        return self._surface(origin, direction / np.linalg.norm(direction), self.dims.height_mm)

    def height_vector(self, x: float, y: float) -> np.ndarray:
        """Projected height vector ``p`` (2,), px, of a marker whose top face is seen at
        ``(x, y)`` (NaN when the ray misses the panel)."""
        hit = self.top_point(x, y)
        if hit is None:
            return np.full(2, np.nan)
        X, n = hit
        top, base = self.project(np.stack([X, X - self.dims.height_mm * n]))
        return top - base

    def _local_projection(self, point, n):
        """``(q (2,), jac (2, 2))``: the projection of the world ``point`` on a surface of
        normal ``n``, and its px per mm along the surface's in-plane axes (central
        differences over +-1 mm)."""
        e1 = np.cross([0.0, 1.0, 0.0], n)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        q = self.project(np.stack([point, point + e1, point - e1, point + e2, point - e2]))
        return q[0], np.stack([(q[1] - q[2]) / 2.0, (q[3] - q[4]) / 2.0], axis=1)

    def local_frames(self, x: float, y: float):
        """``(p (2,), jac_top (2, 2), jac_base (2, 2))`` for a marker whose top face is seen at
        ``(x, y)``: the projected height vector (px) and the px per mm along the panel's in-plane
        axes on the top face and on the base plane; None when the ray misses the panel."""
        hit = self.top_point(x, y)
        if hit is None:
            return None
        X, n = hit
        top_px, a_top = self._local_projection(X, n)
        base_px, a_base = self._local_projection(X - self.dims.height_mm * n, n)
        return top_px - base_px, a_top, a_base

    def perpendicular(self, x: float, y: float, phi: float) -> float | None:
        """Image direction (radians, y down) of the bar perpendicular, on the panel, to the
        bar whose image direction is ``phi``, for a marker seen at ``(x, y)``; None when
        the ray misses the panel. A cross's bars are perpendicular on the panel, so one
        bar's direction and the view give the other's."""
        hit = self.top_point(x, y)
        if hit is None:
            return None
        _, jac = self._local_projection(*hit)
        v = np.linalg.solve(jac, [math.cos(phi), math.sin(phi)])
        w = jac @ np.array([-v[1], v[0]])
        return math.atan2(w[1], w[0])

    def bar_geometry(self, x: float, y: float, phis) -> list[BarGeometry] | None:
        """Across-bar geometry (:class:`BarGeometry`) of each bar whose image direction is
        ``(cos phi, sin phi)`` (radians, y down), for a marker seen at ``(x, y)``; None
        when the ray misses the panel.

        Each bar's top-face and base strips are mapped through the local projection
        (finite differences of :meth:`project` over +-1 mm on the top face and on the
        base plane), so foreshortening and the depth difference of top and base are kept.
        """
        frames = self.local_frames(x, y)
        if frames is None:
            return None
        p, a_top, a_base = frames
        result = []
        half_top = self.dims.bar_width_mm / 2.0
        half_base = half_top + self.dims.draft_extension_mm
        for phi in phis:
            u = np.array([math.cos(phi), math.sin(phi)])
            nrm = np.array([-u[1], u[0]])
            widths = []
            for jac, half in ((a_top, half_top), (a_base, half_base)):
                v = np.linalg.solve(jac, u)  # the bar's direction on the panel, mm
                v /= np.linalg.norm(v)
                # the strip {s v + r v_perp : |r| <= half} seen across its image direction
                widths.append(2.0 * half * abs(np.linalg.det(jac)) / np.linalg.norm(jac @ v))
            result.append(BarGeometry(width=widths[0], draft=(widths[1] - widths[0]) / 2.0,
                                      offset=float(-p @ nrm)))
        return result


@dataclass(frozen=True)
class CameraIntrinsics:
    """A calibrated camera whose pose (and the panel's) is not known: per-angle ``K``
    (3, 3), OpenCV ``dist`` (5,) and the markers' ``dims``. The refiner fits the panel's
    pose to the markers' sizes (:func:`detector.refine.height_field.resolve_view`)."""

    K: np.ndarray
    dist: np.ndarray
    dims: MarkerDims


def view_from_sample_meta(meta: dict, source: str = dataset_format.META, pose: bool = True):
    """The :class:`MarkerView` of a simgen sample (its ``meta.json``, parsed).

    Uses ``camera.K_per_angle``, ``camera.distortion``, ``camera.world_to_camera``,
    ``scene.panel.curvature_radius_mm`` and ``scene.markers.geometry``. With ``pose=False``
    and no ``camera.world_to_camera``, the :class:`CameraIntrinsics` alone.

    Raises
    ------
    ConfigError : one line naming ``source`` and the missing or malformed field.
    """
    try:
        cam = meta["camera"]
        K = np.asarray(cam["K_per_angle"], dtype=np.float64)
        d = cam["distortion"]
        dist = np.array([d["k1"], d["k2"], d["p1"], d["p2"], d["k3"]], dtype=np.float64)
        w2c = np.asarray(cam["world_to_camera"], dtype=np.float64) if pose or "world_to_camera" in cam else None
        scene = meta["scene"]
        panel = scene["panel"]
        geom = scene["markers"]["geometry"]
        dims = MarkerDims(size_mm=float(geom["size_mm"]), bar_width_mm=float(geom["bar_width_mm"]),
                          height_mm=float(geom["height_mm"]), draft_deg=float(geom["draft_deg"]),
                          fillet_mm=float(geom.get("fillet_mm", 0.0)),
                          dot_diameter_mm=float(geom.get("dot_diameter_mm", MarkerDims.dot_diameter_mm)))
        radius = panel.get("curvature_radius_mm")
    except KeyError as exc:
        raise ConfigError(f"{source}: {exc.args[0]}: missing (needed for the marker's view)") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: camera/scene: malformed ({exc})") from None
    if K.shape != (3, 3) or (w2c is not None and w2c.shape != (4, 4)):
        raise ConfigError(f"{source}: camera.K_per_angle / world_to_camera: wrong shape")
    if w2c is None:
        return CameraIntrinsics(K, dist, dims)
    return MarkerView(K, dist, w2c, float(radius) if radius else None, dims)


def resolve_refine_image(refine_image: str, method: str, view) -> str:
    """The image the crosses are refined on: ``refine_image`` itself, or for ``"auto"`` the
    raw mosaic (:func:`detector.refine.mosaic.refine_cross_mosaic`) where the model refiner
    has a capture's full view (camera and panel pose: a sample's meta.json or a view file
    with ``world_to_camera``), else DoLP (no view, the pose unknown, or ``hough``). Chosen on
    development data (``make demo``'s samples and three held-out detector sets, seen for it:
    with the view the mosaic fit puts 2.6x more crosses within 0.5 px of the top face;
    docs/fast_detector.md "Refined on the raw mosaic"). ``moldsim detect`` and ``moldsim
    refine`` resolve their ``--image auto`` with it."""
    if refine_image != "auto":
        return refine_image
    return "mosaic" if method == "model" and hasattr(view, "world_to_camera") else "dolp"


def view_for_capture(capture, view_file=None, crop_origin: tuple[int, int] = (0, 0)):
    """The view a capture carries (:class:`MarkerView`), or None.

    ``view_file`` (a JSON or YAML file with a sample meta.json's ``camera`` and ``scene``
    fields, see :func:`view_from_sample_meta`: how a real capture's calibrated camera and
    panel pose are given; without ``camera.world_to_camera`` it gives the
    :class:`CameraIntrinsics` alone, a calibrated camera whose pose is unknown) wins; else a simgen sample folder's ``meta.json`` (``capture``
    the folder, or a frame inside it) when it records the camera pose; else None.
    ``crop_origin`` (sensor pixels, even) shifts the principal point for a cropped file.

    Raises
    ------
    ConfigError : one line naming the file that cannot be read or the field that is wrong.
    """
    import json
    from pathlib import Path

    if view_file is not None:
        source = Path(view_file)
    else:
        path = Path(capture)
        folder = path if path.is_dir() else path.parent
        source = folder / dataset_format.META
        if not source.is_file():
            return None
    if source.suffix.lower() in (".yaml", ".yml"):
        from moldsim.yamlio import read_yaml

        meta = read_yaml(source, "view")
    else:
        try:
            meta = json.loads(source.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise ConfigError(f"{source}: cannot read the view ({exc})") from None
    if not isinstance(meta, dict):
        raise ConfigError(f"{source}: must hold a mapping with camera and scene fields")
    camera = meta.get("camera")
    if view_file is None and not (isinstance(camera, dict) and "world_to_camera" in camera):
        return None  # a sample folder whose meta.json records no camera pose carries no view
    view = view_from_sample_meta(meta, str(source), pose=view_file is None)
    x0, y0 = crop_origin
    return shifted_view(view, x0 / 2.0, y0 / 2.0)  # per-angle pixels are half the sensor's


def shifted_view(view, ox: float, oy: float):
    """The view of a crop whose per-angle pixel ``(0, 0)`` is the image's ``(ox, oy)``: a
    :class:`MarkerView` or :class:`CameraIntrinsics` with its principal point moved by
    ``-(ox, oy)``; any other view (None, :class:`LocalView`, the same everywhere) as it is."""
    if (ox == 0 and oy == 0) or not isinstance(view, (MarkerView, CameraIntrinsics)):
        return view
    K = view.K.copy()
    K[0, 2] -= ox
    K[1, 2] -= oy
    return dataclasses.replace(view, K=K)


@dataclass(frozen=True)
class LocalView:
    """A view known locally: the projected height vector ``p`` (px) and the image scale
    (px per mm, the same in every direction: a fronto-parallel affine view) at the
    marker. For a capture whose camera pose is not modelled but whose ``p`` is known
    (e.g. from a previous fit), and for tests."""

    p: tuple[float, float]
    px_per_mm: float
    dims: MarkerDims = MarkerDims()

    def height_vector(self, x: float, y: float) -> np.ndarray:
        return np.asarray(self.p, dtype=np.float64)

    def perpendicular(self, x: float, y: float, phi: float) -> float:
        return phi + 0.5 * math.pi

    def local_frames(self, x: float, y: float):
        jac = self.px_per_mm * np.eye(2)
        return np.asarray(self.p, dtype=np.float64), jac, jac.copy()

    def bar_geometry(self, x: float, y: float, phis) -> list[BarGeometry]:
        k = self.px_per_mm
        p = np.asarray(self.p, dtype=np.float64)
        return [BarGeometry(width=self.dims.bar_width_mm * k, draft=self.dims.draft_extension_mm * k,
                            offset=float(-p @ np.array([-math.sin(phi), math.cos(phi)]))) for phi in phis]
