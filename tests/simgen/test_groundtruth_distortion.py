"""The ground truth under the camera model datasets use: lens distortion, a thin lens, tilt.

The shipped scenes use ``k1 = -0.02`` and a thin lens; these tests use a stronger
``k1 = -0.1`` with markers out to the frame's corners, and check the ground truth against
what the renderer does (its film, its camera rays), not against the code's own ``K``:

1. rendered twice, without and with distortion, each marker's silhouette moves by the
   ground truth's shift of its top-face centre (<= 0.1 px);
2. tilted 30 deg, each marker's ground-truth top-face and base centres lie on the
   renderer's chief rays through those pixels (the marker's top-face centre, and the
   panel point below it, are imaged there);
3. the image scale of a fronto-parallel plane is focal length / pixel pitch x resolution
   scale (pixels per mm in the focal plane), from the schema's physical numbers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytestmark = pytest.mark.render

SCALE = 0.25
DISTANCE = 400.0
# Image positions (fractions of the frame) of the markers: centre, edges, corners.
SHIFT_SPP = 64  # a silhouette's centroid carries a few 0.01 px of Monte Carlo noise at 16 spp
FRACTIONS = [(fx, fy) for fy in (0.08, 0.5, 0.92) for fx in (0.07, 0.5, 0.93)]


def _scene(k1: float, positions=None, tilt: float = 0.0):
    from simgen.schema import Scene

    markers = [{"shape": "cross", "position_mm": list(p), "rotation_deg": 17.0 * k} for k, p in enumerate(positions)]
    return Scene.model_validate({
        "panel": {"size_mm": [600, 500]},
        # 8 mm crosses (36 px across at scale 0.25): whole inside the centroid's 30 px window
        "markers": {"layout": "explicit", "explicit": markers, "geometry": {"size_mm": 8.0, "bar_width_mm": 1.0}},
        "camera": {"lens": {"distortion": {"k1": k1}, "thin_lens": True}},
        "lighting": {"ring": {"enabled": False}, "ambient": {"illuminance_lux": 1000, "spectrum": "flat"}},
        "pose": {"distance_mm": DISTANCE, "tilt_deg": tilt, "tilt_azimuth_deg": 30.0},
        "render": {"resolution_scale": SCALE, "spp": 16}})


def _positions_to_the_corners():
    """Panel points (mm) imaged at FRACTIONS of the frame by the undistorted camera."""
    from simgen.camera import camera_model

    cam = camera_model(_scene(0.0, [(0.0, 0.0)]))
    px = np.array([[f * (cam.width - 1), g * (cam.height - 1)] for f, g in FRACTIONS])
    o, d = cam.pixel_rays(px)
    t = -o[:, 2] / d[:, 2]  # the panel's top face: z = 0
    return [tuple(v) for v in (o + t[:, None] * d)[:, :2]]


def _markers_alone(scene):
    """The markers alone (no panel), white and diffuse under a uniform sky; and their truths."""
    from simgen.groundtruth import RayCaster, marker_truths
    from simgen.instance import build_instance
    from simgen.mitsuba_scene import scene_to_mitsuba
    from simgen.render import load_scene
    from simgen.scenario import sample_rng

    inst = build_instance(scene, sample_rng(0, 0, "layout"))
    d = scene_to_mitsuba(inst)
    del d["panel"]
    for key in d:
        if key.startswith("marker_"):
            d[key]["bsdf"] = {"type": "diffuse", "reflectance": 0.8}
    d["integrator"]["inner"]["hide_emitters"] = True
    mi_scene = load_scene(d)
    return inst, mi_scene, marker_truths(inst, RayCaster(mi_scene))


def _centroid(img, centre, radius):
    ys, xs = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    w = img * (np.hypot(xs - centre[0], ys - centre[1]) < radius)
    return np.array([(w * xs).sum(), (w * ys).sum()]) / w.sum()


@pytest.mark.slow  # two 64-spp renders: ~45 s of CPU
def test_rendered_markers_move_by_the_ground_truth_shift_under_distortion(renderer):
    from simgen.render import render_stokes

    positions = _positions_to_the_corners()
    shots = {}
    for k1 in (0.0, -0.1):
        inst, mi_scene, truths = _markers_alone(_scene(k1, positions))
        s0 = render_stokes(mi_scene, SHIFT_SPP, 5, renderer).stokes[0].astype(np.float64)
        shots[k1] = (np.array([t.top_mosaic for t in truths]),
                     np.array([_centroid(s0, t.top_mosaic, 30.0) for t in truths]))
    (t0, c0), (t1, c1) = shots[0.0], shots[-0.1]
    truth_shift, render_shift = t1 - t0, c1 - c0
    print("ground-truth shift (px):", np.round(truth_shift, 2).tolist())
    print("render - truth shift (px):", np.round(render_shift - truth_shift, 3).tolist())
    assert np.max(np.hypot(*truth_shift.T)) > 4  # k1 = -0.1 moves the corner markers by ~5 px (at scale 0.25)
    np.testing.assert_array_less(np.hypot(*(render_shift - truth_shift).T), 0.1)


def _chief_ray(mi_scene, xy_mosaic, width, height):
    """The renderer's ray through the lens centre for mosaic pixel coordinates (x, y)."""
    import mitsuba as mi

    sensor = mi_scene.sensors()[0]
    uv = mi.Point2f((xy_mosaic[0] + 0.5) / width, (xy_mosaic[1] + 0.5) / height)  # integer = pixel centre
    ray, _ = sensor.sample_ray(0.0, 0.5, uv, mi.Point2f(0.5, 0.5))  # aperture sample 0.5: the lens centre
    o = np.array([ray.o.x, ray.o.y, ray.o.z], dtype=np.float64).ravel()
    d = np.array([ray.d.x, ray.d.y, ray.d.z], dtype=np.float64).ravel()
    return o, d / np.linalg.norm(d)


def _miss_px(point, o, d, fx):
    """Distance (px, at the point's depth) between a world point and a ray."""
    v = np.asarray(point) - o
    depth = v @ d
    return float(np.linalg.norm(v - depth * d)) * fx / depth


def test_tilted_ground_truth_lies_on_the_renderers_rays(renderer):
    positions = _positions_to_the_corners()
    inst, mi_scene, truths = _markers_alone(_scene(-0.1, positions, tilt=30.0))
    cam = inst.camera
    fx = cam.K[0, 0]
    misses = []
    for t in truths:
        if t.in_frame_fraction < 1.0:
            continue
        misses.append((_miss_px(t.world_xyz, *_chief_ray(mi_scene, t.top_mosaic, cam.width, cam.height), fx),
                       _miss_px(t.world_base_xyz, *_chief_ray(mi_scene, t.base_mosaic, cam.width, cam.height), fx)))
    misses = np.array(misses)
    print(f"{len(misses)} markers in frame; top / base miss (px) max {misses.max(axis=0)}")
    assert len(misses) >= 6
    # top-face and base centres are apart by the projected height vector (~1 px here)
    assert max(math.dist(t.top_mosaic, t.base_mosaic) for t in truths) > 1.0
    np.testing.assert_array_less(misses, 0.1)


def test_focal_length_in_pixels_is_focal_over_pitch_times_scale(renderer):
    """Two small flat white squares on a fronto-parallel plane at the focus distance,
    2 X apart: their rendered centroids are 2 X f / (p / s) / D apart (p the sensor's
    pixel pitch, s the resolution scale, D the distance), the pinhole scale at the focal length."""
    import mitsuba as mi

    from simgen.instance import build_instance
    from simgen.mitsuba_scene import scene_to_mitsuba
    from simgen.render import load_scene, render_stokes
    from simgen.scenario import sample_rng

    scene = _scene(0.0, [(0.0, 0.0)])
    inst = build_instance(scene, sample_rng(0, 0, "layout"))
    d = scene_to_mitsuba(inst)
    for key in [k for k in d if k.startswith("marker_") or k == "panel"]:
        del d[key]
    X, half = 60.0, 2.0
    for k, x in enumerate((-X, X)):
        d[f"square_{k}"] = {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": 0.8},
                            "to_world": mi.ScalarTransform4f().translate([x, 0.0, 0.0]).scale([half, half, 1.0])}
    d["integrator"]["inner"]["hide_emitters"] = True
    s0 = render_stokes(load_scene(d), 16, 7, renderer).stokes[0].astype(np.float64)
    sensor = scene.camera.sensor
    f_px = scene.camera.lens.focal_length_mm / (sensor.pixel_pitch_mm / SCALE)  # physics, not the code's K
    expected = 2 * X * f_px / DISTANCE
    w, h = s0.shape[1], s0.shape[0]
    cx, cy = (w - 1) / 2, (h - 1) / 2
    left = _centroid(s0, (cx - expected / 2, cy), 20.0)
    right = _centroid(s0, (cx + expected / 2, cy), 20.0)
    measured = right[0] - left[0]
    print(f"separation {measured:.3f} px, focal / pitch x scale predicts {expected:.3f} px "
          f"(ratio {measured / expected:.5f}); film {w} px = {sensor.width_px * SCALE:g} scaled")
    assert w == round(sensor.width_px * SCALE)  # the film is the scaled sensor (no rounding here)
    assert measured == pytest.approx(expected, rel=1e-3)  # 0.2 px of ~390 px
