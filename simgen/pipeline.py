"""One sample, end to end: scene -> render -> sensor -> ground truth -> sample folder.

A sample folder is written under a temporary name and renamed into place only when
complete, so a killed run never leaves a half-written sample behind.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from moldsim import dataset_format as fmt
from moldsim.dataset_format import LAYOUTS, SAMPLE_FORMAT
from moldsim.fsio import published_folder
from moldsim.provenance import package_versions, write_json_atomic
from simgen import groundtruth, io, sensor as sensor_model, storage
from simgen.instance import SceneInstance, build_instance
from simgen.mitsuba_scene import scene_to_mitsuba, window_integrator
from simgen.render import (JIT_VARIANT, load_scene, marker_windows, merge_windows, render_stokes,
                           render_stokes_windows, repair_non_finite, select_variant)
from simgen.scenario import Scenario, sample_rng
from simgen.schema import Scene


@dataclass
class SampleResult:
    """What rendering one sample produced (arrays in memory; see :func:`write_sample`)."""

    index: int
    seed: int
    scene: Scene
    instance: SceneInstance
    frames: np.ndarray  #: (burst, H, W) uint16 raw mosaics
    mean_e: np.ndarray  #: (H, W) float32 expected electrons behind each polarizer (the noise's input)
    stokes_dn: np.ndarray  #: (3, H/2, W/2) float32 noise-free S0, S1, S2 (DN, per-angle)
    labels: np.ndarray  #: (H/2, W/2) uint16 instance labels
    truths: list
    variant: str
    timings: dict
    #: pixels whose render was not finite, rendered again (:func:`simgen.render.repair_non_finite`)
    repairs: list = field(default_factory=list)


#: Peak memory of one sample: a fixed part (Mitsuba, Dr.Jit's LLVM, the scene, Python) and
#: bytes per sensor pixel (the film's Stokes channels, the sensor's float arrays) plus 2 per
#: pixel and burst frame. Fitted to peaks measured here (VmHWM; see docs/scale_out.md):
#: scenes/paper.yaml (12.3 Mpx, 10 frames) 2.45 GB; scenes/default.yaml (3.1 Mpx, 2 frames).
MEMORY_FIXED_BYTES = 400 * 1024 ** 2
MEMORY_BYTES_PER_PIXEL = 170


def sample_memory_bytes(scene: Scene) -> int:
    """Peak memory of rendering and writing one sample of ``scene`` (bytes), with a 25 %
    margin: what a Ray task declares so that Ray packs workers by memory."""
    from simgen.camera import scaled_sensor_size

    w, h, _ = scaled_sensor_size(scene)
    per_px = MEMORY_BYTES_PER_PIXEL + 2 * scene.sensor.burst
    return int(1.25 * (MEMORY_FIXED_BYTES + per_px * w * h))


def render_marker_refined(mi_scene, scene_dict: dict, scene: Scene, boxes, seed: int, index: int,
                          variant: str) -> np.ndarray:
    """The sample's (4, H, W) Stokes render: the whole frame at ``render.spp`` (stream
    "render"), and, unless ``render.marker_spp`` is null, the windows round the markers'
    ``boxes`` (per-angle xywh; :func:`simgen.render.marker_windows`) rendered again at
    ``render.marker_spp`` (stream "marker-render", one seed per window) with
    :func:`simgen.mitsuba_scene.window_integrator` and pasted in."""
    render_seed = int(sample_rng(seed, index, "render").integers(0, 2**31 - 1))
    stokes = render_stokes(mi_scene, scene.render.spp, render_seed, variant).stokes
    if scene.render.marker_spp is None:
        return stokes
    h, w = stokes.shape[1:]
    windows = marker_windows(boxes, w, h, scene.render.marker_margin_px)
    if not windows:
        return stokes
    seeds = sample_rng(seed, index, "marker-render").integers(0, 2**31 - 1, size=len(windows))
    crops = render_stokes_windows(mi_scene, scene_dict["sensor"], windows, scene.render.marker_spp, seeds, variant,
                                  window_integrator(scene_dict, scene.render))
    return merge_windows(stokes, windows, crops)


def repair_render(mi_scene, scene_dict: dict, scene: Scene, stokes: np.ndarray, boxes, seed: int, index: int,
                  variant: str) -> tuple[np.ndarray, list]:
    """:func:`simgen.render.repair_non_finite` on a :func:`render_marker_refined` render: a
    pixel is rendered again as it was first (in a marker's window at ``render.marker_spp``
    with the windows' integrator, elsewhere at ``render.spp``), each time with a seed of
    stream "repair"."""
    h, w = stokes.shape[1:]
    windows = [] if scene.render.marker_spp is None else marker_windows(boxes, w, h, scene.render.marker_margin_px)
    integrator = window_integrator(scene_dict, scene.render) if windows else None
    rng = sample_rng(seed, index, "repair")

    def render_pixel(x: int, y: int, attempt: int) -> np.ndarray:
        in_window = any(x0 <= x < x0 + ww and y0 <= y < y0 + hh for x0, y0, ww, hh in windows)
        spp, integ = (scene.render.marker_spp, integrator) if in_window else (scene.render.spp, None)
        crop = render_stokes_windows(mi_scene, scene_dict["sensor"], [(x, y, 1, 1)], spp,
                                     [int(rng.integers(0, 2**31 - 1))], variant, integ)[0]
        return crop[:, 0, 0]

    return repair_non_finite(stokes, render_pixel)


def render_sample(scenario: Scenario, index: int, seed: int) -> SampleResult:
    """Render and annotate sample ``index`` of ``scenario`` with scenario seed ``seed``."""
    t0 = time.perf_counter()
    scene = scenario.sample(index, seed)
    inst = build_instance(scene, sample_rng(seed, index, "layout"))
    variant = select_variant(scene.render.variant)
    t1 = time.perf_counter()
    scene_dict = scene_to_mitsuba(inst, use_python_plugins=(variant == JIT_VARIANT))
    mi_scene = load_scene(scene_dict)
    t2 = time.perf_counter()
    caster = groundtruth.RayCaster(mi_scene)
    truths = groundtruth.marker_truths(inst, caster)  # ray casts only: independent of the render
    t3 = time.perf_counter()
    boxes = [t.bbox for t in truths]
    stokes = render_marker_refined(mi_scene, scene_dict, scene, boxes, seed, index, variant)
    stokes, repairs = repair_render(mi_scene, scene_dict, scene, stokes, boxes, seed, index, variant)
    t4 = time.perf_counter()
    cam = inst.camera
    stokes_e = sensor_model.irradiance_stokes_electrons(stokes, cam, scene.sensor, scene.camera.lens.diffraction)
    # float32: the compact layout stores this array and regenerates the burst from it, so the
    # noise is drawn from exactly what is stored (float32's 6e-8 is far below any noise).
    mean_e = sensor_model.polarizer_mosaic(stokes_e, cam.mosaic_layout, scene.sensor.extinction_ratio)
    mean_e = mean_e.astype(np.float32)
    frames = sensor_model.apply_dofp_sensor(mean_e, scene.sensor, cam.bit_depth, sample_rng(seed, index, "noise"),
                                            frames=scene.sensor.burst)
    K = sensor_model.system_gain(scene.sensor, cam.bit_depth)
    stokes_dn = (sensor_model.per_angle_stokes(stokes_e) * K).astype(np.float32)
    t5 = time.perf_counter()
    labels = groundtruth.instance_mask(inst, caster, truths)
    t6 = time.perf_counter()
    timings = {"scene_s": t1 - t0, "load_s": t2 - t1, "render_s": t4 - t3, "sensor_s": t5 - t4,
               "truth_s": (t3 - t2) + (t6 - t5)}
    return SampleResult(index=index, seed=seed, scene=scene, instance=inst, frames=frames, mean_e=mean_e, stokes_dn=stokes_dn,
                        labels=labels, truths=truths, variant=variant, timings=timings, repairs=repairs)


def sample_meta(res: SampleResult, scenario: Scenario) -> dict:
    """The ``meta.json`` of a sample (without its ``files`` hashes)."""
    from pycocotools import mask as mask_utils

    inst, scene = res.instance, res.scene
    cam = inst.camera
    markers = []
    for t in res.truths:
        m = t.to_json()
        binary = np.asfortranarray((res.labels == t.marker_id + 1).astype(np.uint8))
        m["mask_area"] = float(binary.sum())
        rle = mask_utils.encode(binary)
        m["segmentation"] = {"size": [int(s) for s in rle["size"]], "counts": rle["counts"].decode("ascii")}
        markers.append(m)
    s = scene.sensor
    return {
        "format": SAMPLE_FORMAT,
        "index": res.index,
        "seed": res.seed,
        "random_streams": f"numpy SeedSequence([seed={res.seed}, index={res.index}, *stream name bytes])",
        "scenario": scenario.name,
        "camera": {
            "model": scene.camera.model,
            "width_px": cam.width, "height_px": cam.height,
            "per_angle_width_px": cam.width // 2, "per_angle_height_px": cam.height // 2,
            "pixel_pitch_mm": cam.pixel_pitch_mm, "bit_depth": cam.bit_depth,
            "mosaic_layout": [list(r) for r in cam.mosaic_layout],
            "focal_length_mm": cam.focal_length_mm, "f_number": cam.f_number,
            "focus_distance_mm": cam.focus_distance_mm, "thin_lens": cam.thin_lens,
            "K_mosaic": cam.K.tolist(), "K_per_angle": cam.K_per_angle.tolist(),
            "distortion": {"k1": cam.dist[0], "k2": cam.dist[1], "p1": cam.dist[2], "p2": cam.dist[3],
                           "k3": cam.dist[4], "model": "OpenCV Brown-Conrady, normalised coordinates"},
            "camera_to_world": cam.camera_to_world.tolist(), "world_to_camera": cam.world_to_camera.tolist(),
            "axes": "OpenCV: x right, y down, z forward; mm",
            "pixel_convention": "integer = pixel centre; per-angle (i, j) is centred at mosaic (2i+0.5, 2j+0.5)",
        },
        "sensor": {**s.model_dump(), "gain_dn_per_e": sensor_model.system_gain(s, cam.bit_depth),
                   "electrons_per_render_unit": sensor_model.electrons_per_unit(cam, s),
                   "diffraction_sigma_px": sensor_model.diffraction_sigma_px(cam) if scene.camera.lens.diffraction else 0.0},
        "lights": {
            "ring_leds_world_mm": [led.position.tolist() for led in inst.leds],
            "ring_direction_world": inst.leds[0].direction.tolist() if inst.leds else None,
            "ring_axis_point_mm": inst.ring_axis_point.tolist(),
            "ambient_lux": scene.lighting.ambient.illuminance_lux,
            "overhead": [o.model_dump() for o in scene.lighting.overhead],
        },
        "scene": scene.model_dump(mode="json"),
        "markers": markers,
        "stokes_exr": "noise-free S0, S1, S2 in DN (black level removed, before the polarizer, "
                      "ideal polarizer pixel = (S0 + S1 cos 2t + S2 sin 2t) / 2), per-angle frame",
        # no timings here: meta.json is reproducible byte for byte (they go to run_args.json)
        "render": {"variant": res.variant, "spp": scene.render.spp, "max_depth": scene.render.max_depth,
                   "marker_spp": scene.render.marker_spp, "marker_margin_px": scene.render.marker_margin_px,
                   # only where some were: a render with none writes the meta.json it always did
                   **({"repaired_pixels": res.repairs} if res.repairs else {})},
        "versions": package_versions(),
    }


def write_sample(res: SampleResult, scenario: Scenario, samples_dir: Path, layout: str = "full") -> dict:
    """Write one sample folder atomically; returns its meta (with file hashes).

    ``layout``: "full" (every burst frame a PNG, float32 Stokes) or "compact" (raw.png,
    the noise-free ``mean_e.exr`` from which :func:`simgen.storage.read_frames` regenerates
    the burst byte for byte, float16 Stokes); see :mod:`simgen.storage`."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    with published_folder(samples_dir / fmt.sample_name(res.index)) as tmp:
        pngs = [(tmp / fmt.RAW, res.frames[0]), (tmp / fmt.INSTANCES, res.labels)]
        if len(res.frames) > 1 and layout == "full":
            (tmp / fmt.BURST_DIR).mkdir()
            pngs += [(tmp / fmt.burst_frame(k), f) for k, f in enumerate(res.frames[1:])]
        # PNG encoding releases the GIL: the files are written in parallel.
        with ThreadPoolExecutor(max_workers=min(len(pngs), os.cpu_count() or 1)) as pool:
            done = [pool.submit(io.write_png16, p, img) for p, img in pngs]
            scaled = 0
            if layout == "full":
                io.write_exr(tmp / fmt.STOKES, {f"S{k}": res.stokes_dn[k] for k in range(3)}, np.float32)
            else:  # float16: a glint beyond its range is scaled, not made inf
                stokes, scaled = storage.stokes_for_float16(res.stokes_dn[:3])
                io.write_exr(tmp / fmt.STOKES, {f"S{k}": stokes[k] for k in range(3)}, np.float16)
                io.write_exr(tmp / fmt.MEAN_E, {"E": res.mean_e})
            for d in done:
                d.result()
        meta = sample_meta(res, scenario)
        if layout == "compact":
            meta["layout"] = {"name": "compact", "burst": "frames 1.. regenerated from mean_e.exr and the "
                              "sample's noise stream by simgen.storage.read_frames", "stokes_exr": "float16"}
            if scaled:
                meta["layout"]["stokes_scaled_pixels"] = scaled  # simgen.storage.stokes_for_float16
        files = sorted(p for p in tmp.rglob("*") if p.is_file())
        meta["files"] = {str(p.relative_to(tmp)): io.sha256_file(p) for p in files}
        write_json_atomic(tmp / fmt.META, meta)
    return meta
