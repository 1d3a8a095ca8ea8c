"""The experiment's views without rendering: the robot's placements, and the sensor
window that is rendered instead of the full sensor (same rays, pixel for pixel)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from moldsim.errors import ConfigError
from simgen.camera import camera_model
from validation.experiment.config import load_experiment
from validation.experiment.views import plan_views, view_scene

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "scenes" / "experiment_3d.yaml"
TINY = REPO / "tests" / "data" / "experiment_tiny.yaml"


def test_shipped_file_is_the_papers_cell():
    exp = load_experiment(SHIPPED)
    assert exp.n_markers == 17 and exp.part.size_mm == (3600.0, 1300.0)
    plans = plan_views(exp)
    assert len(plans) == 17 * 5
    assert all(p.pose["distance_mm"] >= 500 for p in plans)  # paper: at least 500 mm
    for k in range(17):
        az = sorted(p.pose["tilt_azimuth_deg"] for p in plans if p.marker == k)
        gaps = np.diff(az + [az[0] + 360.0])
        np.testing.assert_allclose(gaps, 72.0, atol=1e-9)  # evenly spread round the normal


def test_plans_are_deterministic_in_the_seed():
    a, b = load_experiment(TINY), load_experiment(TINY, {"seed": 8})
    assert [p.pose for p in plan_views(a)] == [p.pose for p in plan_views(load_experiment(TINY))]
    assert [p.pose for p in plan_views(a)] != [p.pose for p in plan_views(b)]


@pytest.mark.parametrize("scale, crop", [(1.0, (640, 640)), (0.125, (1024, 1024)), (0.5, (300, 200))])
def test_the_window_maps_every_pixel_to_the_full_sensors_ray(scale, crop):
    """Project world points with the full sensor's camera and with the window's: the
    pixels differ by the window's origin (even integers), to floating-point precision."""
    exp = load_experiment(TINY, {"view_scene.render.resolution_scale": scale, "crop_px": list(crop)})
    plan = plan_views(exp)[1]
    window = camera_model(view_scene(exp, plan))
    full = camera_model(view_scene(exp.model_copy(update={"crop_px": None}), plan))
    assert window.width == 2 * round(crop[0] * scale / 2) and window.height == 2 * round(crop[1] * scale / 2)
    np.testing.assert_allclose(window.camera_to_world, full.camera_to_world, atol=0)
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(-30, 30, (50, 2)) + plan.pose["look_at_mm"][:2], rng.uniform(0, 2, 50)]
    d = full.project(pts)[0] - window.project(pts)[0]
    origin = d[0]
    np.testing.assert_allclose(d, np.broadcast_to(origin, d.shape), atol=1e-9)
    assert all(abs(o - 2 * round(o / 2)) < 1e-9 for o in origin)  # an even origin keeps the mosaic layout
    # the marker is inside the window
    x, y = window.project(np.array([[*(np.array(exp.part.markers[plan.marker].position_mm)
                                        - plan.patch_centre_mm), 1.5]]))[0][0]
    assert 0 <= x < window.width and 0 <= y < window.height


def test_a_window_of_fractional_scaled_pixels_is_refused():
    with pytest.raises(ConfigError, match="crop_px: 1000 x 1000 at render.resolution_scale 0.125"):
        load_experiment(TINY, {"crop_px": [1000, 1000]})


def test_view_scene_holds_the_patch_and_its_markers():
    exp = load_experiment(SHIPPED)
    for plan in plan_views(exp)[::17]:
        s = view_scene(exp, plan)
        w, h = s.panel.size_mm
        assert w <= 500 and h <= 500 and s.markers.layout == "explicit"
        x, y = s.markers.explicit[0].position_mm
        k = exp.part.markers[plan.marker]
        assert math.isclose(x + plan.patch_centre_mm[0], k.position_mm[0])
        assert math.isclose(y + plan.patch_centre_mm[1], k.position_mm[1])
        # the patch stays on the part
        cx, cy = plan.patch_centre_mm
        assert abs(cx) + w / 2 <= 1800 + 1e-9 and abs(cy) + h / 2 <= 650 + 1e-9


def test_auto_exposure_keeps_a_bright_window_below_full_well(rng):
    """A window expecting 10x the full well: with the scene's exposure every pixel
    saturates (NaN); auto-exposure at 0.8 of the full well leaves none saturated."""
    from simgen.schema import Sensor
    from validation.experiment.views import exposure_factor, noisy_image

    sensor = Sensor(exposure_ms=60.0, prnu_pct=0.0)
    meta = {"camera": {"width_px": 64, "height_px": 64, "bit_depth": 12, "pixel_pitch_mm": 0.00345,
                       "mosaic_layout": [[90, 45], [135, 0]]}, "sensor": sensor.model_dump()}
    mean_e = np.full((64, 64), 10.0 * sensor.full_well_e, dtype=np.float32)
    assert np.isnan(noisy_image(meta, mean_e, "s0", 1, rng)).all()
    assert math.isclose(exposure_factor(mean_e, sensor.full_well_e, 0.8), 0.08)
    img = noisy_image(meta, mean_e, "s0", 1, rng, exposure_fill=0.8)
    assert not np.isnan(img).any()
    assert exposure_factor(mean_e / 100, sensor.full_well_e, 0.8) == 1.0  # never longer than the scene's


def test_views_render_whole_and_keep_the_render_key_of_views_made_before_marker_windows():
    """A view is already a window of the sensor and is rendered whole at render.spp: its
    scene has no markers' windows (render.marker_spp null), so its render key -- what a
    cached view is reused by -- is the key of the same scene written before the
    render.marker_spp / marker_margin_px fields (and the windows' light-sampling fields)
    existed; windows on would change it."""
    import json

    from validation.experiment.views import render_key

    exp = load_experiment(SHIPPED)
    plan = plan_views(exp)[0]
    scene = json.loads(view_scene(exp, plan).model_dump_json())
    assert scene["render"]["marker_spp"] is None
    older = json.loads(json.dumps(scene))
    for k in ("marker_spp", "marker_margin_px", "marker_light_sampling", "all_lights_depth", "first_vertex_splits"):
        older["render"].pop(k)
    assert render_key(scene, exp.seed, plan.index) == render_key(older, exp.seed, plan.index)
    windows = json.loads(json.dumps(scene))
    windows["render"]["marker_spp"] = 256
    assert render_key(windows, exp.seed, plan.index) != render_key(older, exp.seed, plan.index)
