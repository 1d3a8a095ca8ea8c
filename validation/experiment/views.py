"""The views of the experiment: where the robot puts the camera, the simgen scene of each
view, its render (cached like a dataset sample) and its measured marker centre.

Each view renders a patch of the part (``view_panel_mm``, clipped to the part) with the
markers on it, in a *local* frame: the patch's centre is the local origin, axes parallel
to the part's (a flat part: local = part frame shifted by the patch centre, an exact
rigid transform). The reduced resolution of ``render.resolution_scale`` keeps the
pinhole geometry exact: simgen scales the intrinsics with the pixel count (the pitch
grows, the field of view stays), the renderer's camera and the ground truth use the same
camera model, so only the sampling of the image is coarser (a centre error of e px is
then e / scale px of the full sensor).

Cache: ``OUT/views/NNNN/`` holds ``mean_e.npy`` (the noise-free expected electrons behind
each polarizer, mosaic frame, float32) and ``view.json`` (camera, scene, ground truth,
the configuration's key, ``mean_e.npy``'s sha256); a folder appears only complete (written
under a temporary name and renamed), so a killed run resumes by rendering only the views
that are missing; a cached ``mean_e.npy`` that no longer matches its sha256 is rendered
again, never measured.
Sensor noise is drawn at measurement time from its own stream per (repeat, view), so
repeats get new noise from the same renders. A folder is reused when its ``render_key``
(the scene without the sensor's noise-only fields and null options) matches: a change of
the noise model (e.g. simgen's default black level) refreshes ``view.json``, not the render.

Convention: pixels
    Centres and boxes in the per-angle frame of :mod:`moldsim.conventions`.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from moldsim import conventions  # noqa: F401  (the pixel convention cited above)
from moldsim.errors import ConfigError, MoldsimError
from moldsim.fsio import published_folder
from moldsim.provenance import write_json_atomic
from simgen.io import sha256_file
from simgen.scenario import _validate, sample_rng

VIEW_FORMAT = "moldsim-experiment-view/1"


@dataclass(frozen=True)
class ViewPlan:
    """Where one view is taken from (local frame of its patch)."""

    index: int
    marker: int  #: the part marker it aims at
    patch_centre_mm: tuple[float, float]  #: local origin on the part
    pose: dict  #: simgen ``pose`` (distance, tilt, azimuth, roll, look_at)
    local_markers: tuple[int, ...]  #: part marker of each local marker id (the target first)

    @property
    def local_to_world(self) -> np.ndarray:
        T = np.eye(4)
        T[:2, 3] = self.patch_centre_mm
        return T


def plan_views(exp) -> list[ViewPlan]:
    """Every view of the experiment, deterministic in ``exp.seed`` (stream "views" per marker)."""
    v, part = exp.views, exp.part
    W, H = part.size_mm
    pw, ph = exp.view_panel_mm
    size = exp.view_scene.get("markers", {}).get("geometry", {}).get("size_mm", 20.0)
    out = []
    for k, m in enumerate(part.markers):
        x, y = m.position_mm
        x0, x1 = max(x - pw / 2, -W / 2), min(x + pw / 2, W / 2)
        y0, y1 = max(y - ph / 2, -H / 2), min(y + ph / 2, H / 2)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        half_w, half_h = (x1 - x0) / 2 - size / 2, (y1 - y0) / 2 - size / 2
        others = [j for j, o in enumerate(part.markers) if j != k
                  and abs(o.position_mm[0] - cx) <= half_w and abs(o.position_mm[1] - cy) <= half_h]
        rng = sample_rng(exp.seed, k, "views")
        az0 = float(rng.uniform(0.0, 360.0))
        for j in range(v.per_marker):
            r = v.look_at_offset_mm * math.sqrt(float(rng.uniform()))
            a = float(rng.uniform(0.0, 2 * math.pi))
            pose = {"distance_mm": float(rng.uniform(*v.distance_mm)), "tilt_deg": float(rng.uniform(*v.tilt_deg)),
                    "tilt_azimuth_deg": (az0 + 360.0 * j / v.per_marker) % 360.0,
                    "roll_deg": float(rng.uniform(*v.roll_deg)),
                    "look_at_mm": (x - cx + r * math.cos(a), y - cy + r * math.sin(a), 0.0)}
            out.append(ViewPlan(index=len(out), marker=k, patch_centre_mm=(cx, cy), pose=pose,
                                local_markers=(k, *others)))
    return out


def view_scene(exp, plan: ViewPlan, source: str = "experiment"):
    """The concrete simgen :class:`~simgen.schema.Scene` of one view."""
    tree = copy.deepcopy(exp.view_scene)
    W, H = exp.part.size_mm
    pw, ph = exp.view_panel_mm
    cx, cy = plan.patch_centre_mm
    k = plan.marker
    x, y = exp.part.markers[k].position_mm
    size = (min(x + pw / 2, W / 2) - max(x - pw / 2, -W / 2), min(y + ph / 2, H / 2) - max(y - ph / 2, -H / 2))
    tree.setdefault("panel", {})
    tree["panel"]["size_mm"] = [float(size[0]), float(size[1])]
    tree["panel"]["curvature_radius_mm"] = None
    tree.setdefault("markers", {})
    tree["markers"]["layout"] = "explicit"
    tree["markers"]["explicit"] = [
        {"shape": "cross", "position_mm": [exp.part.markers[j].position_mm[0] - cx,
                                           exp.part.markers[j].position_mm[1] - cy],
         "rotation_deg": exp.part.markers[j].rotation_deg} for j in plan.local_markers]
    tree["pose"] = copy.deepcopy(plan.pose)
    tree["pose"]["look_at_mm"] = list(plan.pose["look_at_mm"])
    # a view is rendered whole at render.spp (it is already a window of the sensor): no
    # markers' windows at render.marker_spp
    tree.setdefault("render", {})["marker_spp"] = None
    full = _validate(tree, source, note=f" (view {plan.index})")
    if exp.crop_px is None:
        return full
    return _validate(_crop_tree(tree, full, exp.crop_px, source, plan.index), source, note=f" (view {plan.index})")


def _crop_tree(tree: dict, full, crop_px, source: str, index: int) -> dict:
    """The scene tree of a window of the sensor round the target marker (local marker 0).

    A window of the sensor is a smaller sensor of the same pitch whose principal point is
    the full one's minus the window's origin: the same pinhole and the same distortion
    (normalised coordinates), hence the same pixel-to-ray mapping for every pixel of the
    window. The origin is even (the mosaic layout stays the same) and the window stays on
    the sensor.
    """
    from simgen.camera import camera_model
    from simgen.instance import surface_frame

    cam = camera_model(full)
    m = full.markers.explicit[0]
    top = surface_frame(full, *m.position_mm, m.rotation_deg)[:3, 3] + full.markers.geometry.height_mm * np.array(
        [0.0, 0.0, 1.0])
    xy, _ = cam.project(top[None])
    u, v = (float(c) for c in xy[0])
    s = full.render.resolution_scale
    cw, ch = (int(c) for c in crop_px)
    wc, hc = max(2, 2 * int(round(cw * s / 2))), max(2, 2 * int(round(ch * s / 2)))
    if wc > cam.width or hc > cam.height:
        raise ConfigError(f"{source}: crop_px: {cw} x {ch} is larger than the sensor")
    if not (np.isfinite(u) and np.isfinite(v)):
        u, v = cam.width / 2, cam.height / 2
    x0 = int(np.clip(2 * round((u - wc / 2) / 2), 0, cam.width - wc))
    y0 = int(np.clip(2 * round((v - hc / 2) / 2), 0, cam.height - hc))
    scale = wc / cw
    tree = copy.deepcopy(tree)
    cam_tree = tree.setdefault("camera", {})
    cam_tree.setdefault("sensor", {}).update(width_px=cw, height_px=ch)
    cam_tree.setdefault("lens", {})["principal_point_offset_px"] = [
        (cam.K[0, 2] - x0 - (wc - 1) / 2.0) / scale, (cam.K[1, 2] - y0 - (hc - 1) / 2.0) / scale]
    fx_crop = full.camera.lens.focal_length_mm / (full.camera.sensor.pixel_pitch_mm * cw / wc)
    if abs(fx_crop - cam.K[0, 0]) > 1e-9 * cam.K[0, 0]:
        raise ConfigError(f"{source}: crop_px: {cw} x {ch} at render.resolution_scale {s:g} is not a whole number of "
                          "scaled pixels (the window's focal length in pixels would differ); choose multiples of "
                          f"{2 / s:g}")
    return tree


def check_view_scene(exp, source: str) -> None:
    """Validate the first view's scene (one line naming ``source`` and the key if wrong)."""
    plans = plan_views(exp)
    view_scene(exp, plans[0], source)


def _key(scene, seed: int, index: int) -> str:
    h = hashlib.sha256(scene.model_dump_json().encode())
    h.update(f"{seed}/{index}".encode())
    return h.hexdigest()


#: Sensor fields applied only when the noise is drawn (``simgen.sensor.apply_dofp_sensor``,
#: auto-exposure's full well), not in the expected electrons ``mean_e``: QE, exposure and
#: the extinction ratio are in it, these are not.
NOISE_ONLY_SENSOR_FIELDS = ("full_well_e", "read_noise_e", "dark_current_e_per_s", "gain_dn_per_e", "black_level_dn",
                            "prnu_pct", "dsnu_e", "burst", "fixed_pattern_seed")


def _drop_none(tree):
    if isinstance(tree, dict):
        return {k: _drop_none(v) for k, v in tree.items() if v is not None}
    if isinstance(tree, list):
        return [_drop_none(v) for v in tree]
    return tree


#: render fields that only the markers' windows use (meaningless with ``marker_spp`` null)
WINDOW_ONLY_RENDER_FIELDS = ("marker_margin_px", "marker_light_sampling", "all_lights_depth", "first_vertex_splits")


def render_key(scene_json: dict, seed: int, index: int) -> str:
    """The key of what a view's render (``mean_e``) depends on: the scene (JSON form) without
    the sensor's noise-only fields and without null values (a null optional field is its
    default: an option added to the schema later, off by default, keeps old renders valid)."""
    tree = copy.deepcopy(scene_json)
    for k in NOISE_ONLY_SENSOR_FIELDS:
        tree.get("sensor", {}).pop(k, None)
    if tree.get("render", {}).get("marker_spp") is None:  # no markers' windows: their settings mean nothing
        for k in WINDOW_ONLY_RENDER_FIELDS:
            tree.get("render", {}).pop(k, None)
    h = hashlib.sha256(json.dumps(_drop_none(tree), sort_keys=True).encode())
    h.update(f"{seed}/{index}".encode())
    return h.hexdigest()


def render_view(exp, plan: ViewPlan, views_dir: Path, counts: dict | None = None) -> Path:
    """Render one view into ``views_dir/NNNN`` unless a complete copy of it exists (a copy
    whose render key matches but whose sensor noise model is older gets its ``view.json``
    brought up to date). ``counts``: ``{"cached", "updated", "rendered": int}`` incremented.

    Raises
    ------
    MoldsimError : the folder holds a view of another configuration (one line).
    """
    scene = view_scene(exp, plan)
    key = _key(scene, exp.seed, plan.index)
    final = views_dir / f"{plan.index:04d}"
    if (final / "view.json").is_file() and (final / "mean_e.npy").is_file():
        try:
            meta = json.loads((final / "view.json").read_text())
            old = meta.get("key")
        except (OSError, ValueError):
            meta, old = None, None
        if old is not None and old != key:
            # the same render where only the sensor's noise model (or a null option) differs:
            # the measurement takes the noise model from view.json, which is brought up to date
            scene_json = json.loads(scene.model_dump_json())
            if not (isinstance(meta.get("scene"), dict) and render_key(meta["scene"], exp.seed, plan.index)
                    == render_key(scene_json, exp.seed, plan.index)):
                raise MoldsimError(f"{final}: rendered from another configuration; use another --out (or delete it)")
        if old is not None:
            digest, recorded = sha256_file(final / "mean_e.npy"), meta.get("mean_e_sha256")
            if recorded in (None, digest):  # None: a view cached before its hash was kept, adopted
                if old != key:
                    meta.update(key=key, scene=scene_json, sensor=scene.sensor.model_dump())
                if old != key or recorded is None:
                    meta["mean_e_sha256"] = digest
                    write_json_atomic(final / "view.json", meta)
                _tally(counts, "updated" if old != key else "cached")
                return final
            # never measure a damaged render: the same seed renders the same bytes again
            warnings.warn(f"{final / 'mean_e.npy'}: does not match the sha256 in view.json (truncated or altered); "
                          "rendering the view again", stacklevel=2)
        shutil.rmtree(final)  # an unreadable view.json or a damaged render: render it again
    from simgen import groundtruth, sensor as sensor_model
    from simgen.instance import build_instance
    from simgen.mitsuba_scene import scene_to_mitsuba
    from simgen.render import JIT_VARIANT, load_scene, render_stokes, select_variant

    inst = build_instance(scene, sample_rng(exp.seed, plan.index, "layout"))
    variant = select_variant(scene.render.variant)
    mi_scene = load_scene(scene_to_mitsuba(inst, use_python_plugins=(variant == JIT_VARIANT)))
    seed = int(sample_rng(exp.seed, plan.index, "render").integers(0, 2**31 - 1))
    r = render_stokes(mi_scene, scene.render.spp, seed, variant)
    cam = inst.camera
    stokes_e = sensor_model.irradiance_stokes_electrons(r.stokes, cam, scene.sensor, scene.camera.lens.diffraction)
    mean_e = sensor_model.polarizer_mosaic(stokes_e, cam.mosaic_layout, scene.sensor.extinction_ratio)
    truths = groundtruth.marker_truths(inst, groundtruth.RayCaster(mi_scene))
    meta = {
        "format": VIEW_FORMAT, "key": key, "index": plan.index, "marker": plan.marker,
        "local_markers": list(plan.local_markers), "local_to_world": plan.local_to_world.tolist(),
        "camera": {"model": scene.camera.model, "width_px": cam.width, "height_px": cam.height,
                   "pixel_pitch_mm": cam.pixel_pitch_mm, "bit_depth": cam.bit_depth,
                   "mosaic_layout": [list(v) for v in cam.mosaic_layout], "K_mosaic": cam.K.tolist(),
                   "K_per_angle": cam.K_per_angle.tolist(),
                   "distortion": dict(zip(("k1", "k2", "p1", "p2", "k3"), (float(v) for v in cam.dist))),
                   "camera_to_world": cam.camera_to_world.tolist(), "world_to_camera": cam.world_to_camera.tolist(),
                   "axes": "OpenCV, local frame of the view's patch (see local_to_world), mm"},
        "sensor": {**scene.sensor.model_dump()},
        "scene": scene.model_dump(mode="json"),
        "markers": [t.to_json() for t in truths],
        "render": {"variant": variant, "spp": scene.render.spp, "seed": seed, "seconds": r.seconds},
    }
    with published_folder(final) as tmp:
        np.save(tmp / "mean_e.npy", mean_e.astype(np.float32))
        meta["mean_e_sha256"] = sha256_file(tmp / "mean_e.npy")  # checked whenever the view is reused
        write_json_atomic(tmp / "view.json", meta)
    _tally(counts, "rendered")
    return final


def _tally(counts: dict | None, what: str) -> None:
    if counts is not None:
        counts[what] = counts.get(what, 0) + 1


def load_view(folder: Path) -> tuple[dict, np.ndarray]:
    """``(view.json parsed, mean_e)`` of a cached view."""
    try:
        meta = json.loads((folder / "view.json").read_text())
        mean_e = np.load(folder / "mean_e.npy")
    except (OSError, ValueError) as exc:
        raise MoldsimError(f"{folder}: cannot read the cached view ({exc}); delete it to render it again") from None
    return meta, mean_e


def exposure_factor(mean_e: np.ndarray, full_well_e: float, fill: float | None, quantile: float = 0.999) -> float:
    """Auto-exposure: the factor (<= 1) on the exposure that puts the ``quantile`` of the
    window's expected electrons at ``fill`` x full well; 1 when ``fill`` is None or the
    window is not that bright. Photo-electrons are linear in the exposure time, so the
    render's ``mean_e`` scaled by it is the render at the shorter exposure."""
    if fill is None:
        return 1.0
    level = float(np.quantile(mean_e, quantile))
    return min(1.0, fill * full_well_e / level) if level > 0 else 1.0


def noisy_capture(meta: dict, mean_e: np.ndarray, frames: int, rng: np.random.Generator,
                  exposure_fill: float | None = None):
    """One noisy capture of a view (:class:`detector.capture.Capture`, black level
    subtracted): the sensor's noise drawn from ``rng`` on ``frames`` frames, averaged.
    ``exposure_fill``: auto-exposure (:func:`exposure_factor`)."""
    from detector.camera import camera_from_sample_meta
    from detector.capture import Capture
    from simgen import sensor as sensor_model
    from simgen.schema import Sensor

    sensor = Sensor.model_validate(meta["sensor"])
    k = exposure_factor(mean_e, sensor.full_well_e, exposure_fill)
    if k < 1.0:
        mean_e = mean_e * np.float32(k)
        sensor = sensor.model_copy(update={"exposure_ms": sensor.exposure_ms * k})  # dark current follows
    bits = int(meta["camera"]["bit_depth"])
    raw = sensor_model.apply_dofp_sensor(mean_e.astype(np.float64), sensor, bits, rng, frames=frames)
    camera = camera_from_sample_meta(meta, "view.json")
    mosaic = raw.astype(np.float64).mean(axis=0) - sensor.black_level_dn
    saturated = (raw >= (1 << bits) - 1).any(axis=0)
    return Capture(mosaic, camera, frames, saturated, Path("view"))


def capture_image(cap, meta: dict, image: str) -> np.ndarray:
    """One polarimetric image (per-angle frame) of a capture, demosaicked as the detector
    does; saturated superpixels are NaN."""
    from validation.frames import SampleImages

    s0, s1, s2 = cap.stokes("bilinear")
    return SampleImages(s0, s1, s2, cap.saturated_per_angle(), cap.n_frames, meta).image(image, saturated_as_nan=True)


def noisy_image(meta: dict, mean_e: np.ndarray, image: str, frames: int, rng: np.random.Generator,
                exposure_fill: float | None = None) -> np.ndarray:
    """:func:`capture_image` of :func:`noisy_capture`."""
    return capture_image(noisy_capture(meta, mean_e, frames, rng, exposure_fill), meta, image)


def measure_view(meta: dict, mean_e: np.ndarray, measurement, rng: np.random.Generator, detector=None) -> dict:
    """Refine the target marker's centre in one noisy realisation of a view, in its
    ground-truth box (``measurement.boxes: truth``) or in the box the fast detector found
    on the same noisy capture (``detector``: :func:`validation.experiment.boxes.load_detector`,
    needed then; matching in :mod:`validation.experiment.boxes`).

    Returns
    -------
    dict: ``valid`` (bool), ``reason`` (why not), ``xy`` (per-angle px), ``cov`` (2x2 px^2),
    ``truth`` (the exact top-face centre, per-angle px), ``visible``; with the detector
    also ``detections``, ``false_positives``, ``box`` ([x, y, w, h] or None: a missed
    view), ``box_score``, ``box_iou``.
    """
    from detector.refine import refine_cross, view_from_sample_meta

    t = meta["markers"][0]
    out = {"view": meta["index"], "truth": list(t["top"]), "visible": t["visible_fraction"], "valid": False,
           "reason": "", "xy": [math.nan, math.nan], "cov": None}
    if t["visible_fraction"] < measurement.min_visible or t["bbox"] is None:
        out["reason"] = f"marker not in view (visible fraction {t['visible_fraction']:.2f})"
        return out
    cap = noisy_capture(meta, mean_e, measurement.frames, rng, measurement.exposure_fill)
    m = measurement.box_margin_px
    x, y, w, h = t["bbox"]
    if measurement.boxes == "detector":
        from validation.experiment import boxes

        dets = boxes.detect(detector, cap.mosaic, cap.layout, cap.camera.pixel_pitch_mm, boxes.GATED_SCORE_THRESHOLD)
        chosen = boxes.match(dets, t["top"], m)
        recommended = boxes.recommended_thresholds(detector, cap.camera.pixel_pitch_mm)
        out.update(boxes.box_record(dets, chosen, meta, recommended))
        if chosen is None:
            out["reason"] = f"detector found no box at the marker ({len(dets)} detection(s) in the view)"
            return out
        x, y, w, h = chosen["bbox"]
    img = capture_image(cap, meta, measurement.image)
    view = view_from_sample_meta(meta, "view.json") if measurement.use_view else None
    fit = refine_cross(img, (x - m, y - m, x + w + m, y + h + m), method=measurement.method, view=view)
    cov = np.asarray(fit.cov, dtype=np.float64) if fit.cov is not None else np.full((2, 2), np.nan)
    out["xy"] = [float(fit.x), float(fit.y)]
    if not fit.accepted:
        out["reason"] = f"refiner rejected the fit ({fit.reason})"
        return out
    if not np.isfinite(cov).all() or np.linalg.eigvalsh(cov).min() <= 0:
        # a method without a covariance (hough): a fixed per-axis sigma
        cov = np.eye(2) * measurement.fallback_sigma_px ** 2
    elif math.sqrt(float(np.trace(cov))) > measurement.max_sigma_px:
        out["reason"] = f"refiner's sigma {math.sqrt(float(np.trace(cov))):.2f} px > max_sigma_px"
        return out
    out.update(valid=True, cov=cov.tolist())
    return out
