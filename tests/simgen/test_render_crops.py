"""The markers' windows rendered again with the film's crop (``render.marker_spp``).

1. ``marker_windows``: known boxes give the hand-computed windows (even, clipped).
2. Rays: a crop's pixel sees the full sensor's ray through the same pixel, through
   ``sample_ray`` (distortion, thin lens) and end to end through ``mi.render`` (an AOV of
   the surface point hit by each pixel's centre ray), to < 1e-6 px.
3. Seam: a merged render (frame + windows at the same spp, other seeds) has, pixel for
   pixel, the distribution of a whole-frame render: on the windows' border bands (inside
   and outside) and over the windows, the cross difference to an independent frame has the
   mean square that two independent renders have (a z-test, the standard error from the
   per-pixel spread); a window pasted one pixel off fails the same test.
4. Same seed -> the same bytes; another seed -> another image.
5. Repair: a pixel the render left not finite (Mitsuba's rare NaN sample) is rendered
   again by itself: only those pixels, as often as it takes (up to ``REPAIR_RENDERS``),
   and the re-rendered pixels have the expectation of the render's own (the same z-test).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
SCENARIO = "scenes/default.yaml"
SCALE = 0.125  # 512 x 376 px: the default scene, small enough for a few renders in seconds
SPP = 4  # a power of 4 (multijitter; see render.marker_spp)
# A matte panel under a uniform sky: little Monte Carlo noise beside the markers' edges, so
# that a window pasted one pixel off stands out (the glossy panel's fireflies would hide it).
LOW_NOISE = {"panel.reference_albedo": 0.5, "lighting.ring.enabled": False,
             "lighting.ambient.illuminance_lux": 2000, "lighting.ambient.spectrum": "flat"}


def test_marker_windows_known_boxes():
    from simgen.render import marker_windows

    # per-angle edge e -> mosaic edge 2e + 0.5; pixel k spans [k - 0.5, k + 0.5)
    # x: [10.2 - 1, 10.2 + 3.1 + 1] -> mosaic [18.9, 29.1]: pixels 19..29 -> even [18, 30)
    # y: [5 - 1, 5 + 4 + 1] -> mosaic [8.5, 20.5]: pixels 9..20 (20.5 starts pixel 21) -> [8, 22)
    assert marker_windows([(10.2, 5.0, 3.1, 4.0)], 64, 64, 1.0) == [(18, 8, 12, 14)]
    # clipped to the sensor; a None box (marker out of view) has no window
    assert marker_windows([None, (-0.5, 28.0, 2.0, 3.0)], 64, 60, 2.0) == [(0, 52, 8, 8)]
    assert marker_windows([(40.0, 40.0, 2.0, 2.0)], 64, 64, 0.0) == []  # off the sensor


def test_marker_spp_is_a_power_of_4_with_multijitter():
    from pydantic import ValidationError

    from simgen.schema import Render

    assert Render(marker_spp=1024).marker_spp == 1024 and Render(marker_spp=None).marker_spp is None
    for bad in (32, 36, 512):  # 32 -> Mitsuba's 35; 36 measured noisier than 16
        with pytest.raises(ValidationError, match="power of 4"):
            Render(marker_spp=bad)
    assert Render(marker_spp=36, sampler="independent").marker_spp == 36


def test_merge_windows_pastes_in_place():
    from simgen.render import merge_windows

    frame = np.zeros((4, 6, 8), np.float32)
    crop = np.arange(4 * 2 * 4, dtype=np.float32).reshape(4, 2, 4)
    out = merge_windows(frame, [(2, 4, 4, 2)], [crop])
    np.testing.assert_array_equal(out[:, 4:6, 2:6], crop)
    assert out.sum() == crop.sum() and frame.sum() == 0  # nothing else changed, input kept


def _camera_dict(crop=None, width=1024, height=512):
    import mitsuba as mi

    from simgen import spectra
    from simgen.mitsuba_plugins import register, response_properties

    register()
    M = np.eye(4)
    M[:3, :3] = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]]) @ _rot_x(12.0)
    M[:3, 3] = [20.0, -10.0, 400.0]
    film = {"type": "hdrfilm", "width": width, "height": height, "rfilter": {"type": "box"}}
    if crop is not None:
        film.update(crop_offset_x=crop[0], crop_offset_y=crop[1], crop_width=crop[2], crop_height=crop[3])
    return {"type": "moldsim_camera", "to_world": mi.ScalarTransform4f(M.tolist()),
            "fx": 1800.0, "fy": 1800.0, "cx": 530.3, "cy": 250.7, "k1": -0.1, "k2": 0.02, "p1": 1e-3, "p2": -5e-4,
            "aperture_radius": 1.5, "focus_distance": 400.0, "film": film,
            "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
            **response_properties(*spectra.camera_response())}


def _rot_x(deg):
    a = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def test_crop_sample_ray_is_the_full_sensors_ray(renderer, rng):
    """Position samples over a crop (Mitsuba's convention: [0, 1)^2 over the crop) give the
    rays of the full sensor's position samples at the same pixels. Pixel positions are
    dyadic, so both position samples are exact in float32 and the rays must agree to
    rounding: < 1e-6 px in the image (the direction error times the focal length)."""
    import drjit as dr
    import mitsuba as mi

    x0, y0, cw, ch = 512, 256, 64, 32
    full, crop = mi.load_dict(_camera_dict()), mi.load_dict(_camera_dict((x0, y0, cw, ch)))
    n = 2000
    p = np.stack([x0 + rng.integers(0, cw * 64, n) / 64, y0 + rng.integers(0, ch * 64, n) / 64], 1)  # film coords
    ap = mi.Point2f(*(rng.integers(0, 256, (2, n)) / 256))
    wl = mi.Float(rng.integers(0, 256, n) / 256)
    rays = []
    for sensor, u in ((full, p / [1024, 512]), (crop, (p - [x0, y0]) / [cw, ch])):
        ray, _ = sensor.sample_ray(0.0, wl, mi.Point2f(*u.T), ap)
        dr.eval(ray)
        rays.append((np.array(ray.o), np.array(ray.d)))
    (o_f, d_f), (o_c, d_c) = rays
    assert np.abs(o_f - o_c).max() * 1800.0 / 400.0 < 1e-6  # an origin error over the focus distance, in px
    assert np.abs(d_f - d_c).max() * 1800.0 < 1e-6
    # and the crop is not read as the whole film (what the camera did before crops were handled)
    ray, _ = crop.sample_ray(0.0, wl, mi.Point2f(*(p / [1024, 512]).T), ap)
    assert np.abs(np.array(ray.d) - d_f).max() * 1800.0 > 1.0


def test_crop_pixels_see_the_full_sensors_rays_end_to_end(renderer):
    """Through ``mi.render``: each pixel's centre ray (stratified sampler, no jitter, 1 spp)
    hits a tilted plane; the crop's AOV of the hit point equals the full frame's at the same
    pixels (< 1e-6 px of the plane's footprint), and is not the full frame's one pixel off."""
    import mitsuba as mi

    x0, y0, cw, ch = 600, 130, 40, 24

    def hit_points(crop):
        plane = {"type": "rectangle", "to_world": mi.ScalarTransform4f().rotate([1, 0.3, 0], 25).scale(1000.0)}
        scene = mi.load_dict({"type": "scene", "integrator": {"type": "aov", "aovs": "p:position"},
                              "sensor": _camera_dict(crop), "plane": plane})
        return np.asarray(mi.render(scene, spp=1, seed=0), dtype=np.float64)[..., -3:]

    full, crop = hit_points(None), hit_points((x0, y0, cw, ch))
    mm_per_px = 400.0 / 1800.0
    window = full[y0:y0 + ch, x0:x0 + cw]
    assert crop.shape == window.shape
    assert np.abs(crop - window).max() / mm_per_px < 1e-6
    assert np.linalg.norm(crop - full[y0:y0 + ch, x0 + 1:x0 + cw + 1], axis=-1).min() / mm_per_px > 0.5


@pytest.fixture(scope="module")
def small_scene(renderer):
    """The default scenario's sample 1 at scale 1/8 (LOW_NOISE lighting): the scene, its dict,
    the loaded scene and the markers' boxes."""
    from simgen import groundtruth
    from simgen.instance import build_instance
    from simgen.mitsuba_scene import scene_to_mitsuba
    from simgen.render import load_scene
    from simgen.scenario import load_scenario, sample_rng

    sc = load_scenario(REPO / SCENARIO, {"render.resolution_scale": SCALE, "render.spp": SPP,
                                         "render.marker_spp": SPP, "render.marker_margin_px": 0.0, **LOW_NOISE})
    scene = sc.sample(1, sc.seed)
    inst = build_instance(scene, sample_rng(sc.seed, 1, "layout"))
    d = scene_to_mitsuba(inst)
    ms = load_scene(d)
    boxes = [t.bbox for t in groundtruth.marker_truths(inst, groundtruth.RayCaster(ms))]
    return scene, d, ms, boxes


def _z(d):
    return d.mean() / (d.std(ddof=1) / np.sqrt(d.size))


def test_merged_render_has_no_seam(small_scene, renderer):
    from simgen.pipeline import render_marker_refined
    from simgen.render import marker_windows, render_stokes

    scene, d, ms, boxes = small_scene
    m1, m2 = (render_marker_refined(ms, d, scene, boxes, 0, i, renderer)[0].astype(np.float64)
              for i in (1, 2))
    f1, f2 = (render_stokes(ms, SPP, s, renderer).stokes[0].astype(np.float64) for s in (11, 12))
    h, w = f1.shape
    windows = marker_windows(boxes, w, h, 0.0)
    assert len(windows) >= 2
    inside, band_in, band_out = (np.zeros((h, w), bool) for _ in range(3))
    for x0, y0, ww, hh in windows:
        inside[y0:y0 + hh, x0:x0 + ww] = True
        band_in[y0:y0 + hh, x0:x0 + ww] = True
        band_in[y0 + 2:y0 + hh - 2, x0 + 2:x0 + ww - 2] = False
        band_out[max(y0 - 2, 0):y0 + hh + 2, max(x0 - 2, 0):x0 + ww + 2] = True
    band_out &= ~inside
    # per pixel: (m1 - f1)^2 has the expectation of ((m1 - m2)^2 + (f1 - f2)^2) / 2 (twice
    # the render's variance) iff m1 and f1 have the same expectation there: no step
    cross = lambda m: (m - f1) ** 2 - ((m1 - m2) ** 2 + (f1 - f2) ** 2) / 2  # noqa: E731
    d0 = cross(m1)
    scale = np.sqrt(((m1 - m2) ** 2 + (f1 - f2) ** 2)[inside].mean() / 4)  # one render's rms noise
    for name, mask in (("inside band", band_in), ("outside band", band_out), ("windows", inside)):
        assert abs(_z(d0[mask])) < 4, (name, _z(d0[mask]), mask.sum())
    # the same windows pasted one pixel to the right: the test sees the step
    shifted = m1.copy()
    for x0, y0, ww, hh in windows:
        shifted[y0:y0 + hh, x0 + 1:x0 + ww + 1] = m1[y0:y0 + hh, x0:x0 + ww]
    assert _z(cross(shifted)[inside]) > 4, (_z(cross(shifted)[inside]), scale)


def test_same_seed_same_bytes(small_scene, renderer):
    from simgen.pipeline import render_marker_refined

    scene, d, ms, boxes = small_scene
    a, b, c = (render_marker_refined(ms, d, scene, boxes, seed, 1, renderer) for seed in (5, 5, 6))
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()


def test_repair_non_finite_renders_only_the_bad_pixels_again():
    from simgen.render import repair_non_finite

    stokes = np.ones((4, 5, 6), np.float32)
    stokes[:, 1, 2] = np.nan
    stokes[3, 4, 0] = np.inf
    calls = []

    def render_pixel(x, y, attempt):
        calls.append((x, y, attempt))
        return np.full(4, np.nan if (x, y, attempt) == (2, 1, 0) else 10.0 * x + y)

    out, repairs = repair_non_finite(stokes, render_pixel)
    assert calls == [(2, 1, 0), (2, 1, 1), (0, 4, 0)]
    assert repairs == [{"x": 2, "y": 1, "renders": 2}, {"x": 0, "y": 4, "renders": 1}]
    assert np.all(out[:, 1, 2] == 21.0) and np.all(out[:, 4, 0] == 4.0)
    kept = np.ones((5, 6), bool)
    kept[1, 2] = kept[4, 0] = False
    assert np.all(out[:, kept] == 1.0)
    assert np.isnan(stokes[0, 1, 2])  # the input is left as it was
    clean = np.ones((4, 3, 3), np.float32)
    same, none = repair_non_finite(clean, lambda *a: pytest.fail("a finite render rendered again"))
    assert same is clean and none == []


def test_repair_non_finite_fails_on_a_pixel_that_is_never_finite():
    from moldsim.errors import MoldsimError
    from simgen.render import REPAIR_RENDERS, repair_non_finite

    stokes = np.zeros((4, 2, 2), np.float32)
    stokes[:, 0, 1] = np.nan
    calls = []
    with pytest.raises(MoldsimError, match=r"pixel \(x 1, y 0\) is not finite"):
        repair_non_finite(stokes, lambda x, y, a: calls.append(a) or np.full(4, np.nan))
    assert calls == list(range(REPAIR_RENDERS))


def test_repaired_pixels_have_the_renders_expectation(small_scene, renderer):
    from simgen.pipeline import render_marker_refined, repair_render
    from simgen.render import marker_windows

    scene, d, ms, boxes = small_scene
    m1, m2 = (render_marker_refined(ms, d, scene, boxes, 0, i, renderer) for i in (1, 2))
    h, w = m1.shape[1:]
    x0, y0, ww, hh = marker_windows(boxes, w, h, 0.0)[0]
    cx, cy = x0 + ww // 2, y0 + hh // 2  # the marker's centre: its walls' edges, where a
    holes = np.zeros((h, w), bool)  # pixel put in the wrong place would read another value
    holes[cy - 2:cy + 2, cx - 2:cx + 2] = True
    holes[4:6, 4:6] = True  # and some of the frame outside every window
    broken = m1.copy()
    broken[:, holes] = np.nan
    repaired, repairs = repair_render(ms, d, scene, broken, boxes, 0, 1, renderer)
    assert len(repairs) == holes.sum() and np.all(np.isfinite(repaired))
    assert np.array_equal(repaired[:, ~holes], m1[:, ~holes])
    a, b, c = (x[0].astype(np.float64)[holes] for x in (repaired, m1, m2))
    # (repaired - m1)^2 against (m1 - m2)^2: the same expectation iff the re-rendered pixels
    # are independent renders of the same pixels
    assert abs(_z((a - b) ** 2 - (b - c) ** 2)) < 4
    assert not np.any(a == b)  # rendered again, not copied back


def test_pass_plan_known_answers():
    from simgen.render import MAX_PASS_SAMPLES, pass_plan, pass_seed

    assert pass_plan(1000, 64, 10 ** 6) == (1, 64)  # within the budget: one pass
    # the OOM case: ~24 000 window pixels at 4096 spp = 9.8e7 samples; 2048 is no power of 4
    assert MAX_PASS_SAMPLES == 2 ** 25 and pass_plan(24_000, 4096) == (4, 1024)
    assert pass_plan(100, 36, 1000) == (4, 9)  # not a power of 4 (independent sampler): any divisor
    assert pass_plan(10 ** 9, 16, 10) == (16, 1)  # never below one sample a pass
    seeds = [pass_seed(5, k) for k in range(8)]
    assert seeds[0] == 5 and len(set(seeds)) == 8 and all(0 <= s < 2 ** 31 for s in seeds)


def test_a_window_over_the_budget_is_the_mean_of_its_passes(small_scene, renderer, monkeypatch):
    """Each window 16 spp with the budget set so that it takes 4 passes of 4 spp: against two
    one-pass 16-spp renders, the cross difference has the mean square of two independent
    renders (the seam test's z-test: the same expectation), where a 5 % bias fails it (z 11
    when written); the passes are independent: their variance is 2.4x the one stratified
    pass's (multijitter's strata do not span passes; measured when written), against 10x with
    one seed for every pass, so the test's bound is the two's geometric mean, 5. Within the
    budget the window is the one-pass render's bytes."""
    import mitsuba as mi

    from simgen import render as rd

    scene, d, ms, boxes = small_scene
    h, w = d["sensor"]["film"]["height"], d["sensor"]["film"]["width"]
    windows = rd.marker_windows(boxes, w, h, 0.0)
    sizes = [ww * hh for _, _, ww, hh in windows]
    budget = 4 * max(sizes)
    assert 16 * min(sizes) > budget  # every window takes exactly 4 passes
    assert all(rd.pass_plan(n, 16, budget) == (4, 4) for n in sizes)

    def stack(seed):
        crops = rd.render_stokes_windows(ms, d["sensor"], windows, 16, [seed + j for j in range(len(windows))],
                                         renderer)
        return np.concatenate([c[0].ravel() for c in crops]).astype(np.float64)

    s1, s2 = stack(101), stack(202)
    one = rd.render_stokes_windows(ms, d["sensor"], windows[:1], 16, [101], renderer)[0]
    monkeypatch.setattr(rd, "MAX_PASS_SAMPLES", budget)
    p1, p2 = stack(303), stack(404)
    noise = ((p1 - p2) ** 2 + (s1 - s2) ** 2) / 2
    assert abs(_z((p1 - s1) ** 2 - noise)) < 4, _z((p1 - s1) ** 2 - noise)
    assert _z((1.05 * p1 - s1) ** 2 - noise) > 4  # a 5 % bias: caught
    assert np.mean((p1 - p2) ** 2) / np.mean((s1 - s2) ** 2) < 5.0
    # within the budget (the default's, as `one` was rendered): one pass, the bytes of the window's own seed
    x0, y0, ww, hh = windows[0]
    crop_sensor = mi.load_dict({**d["sensor"], "film": {**d["sensor"]["film"], "crop_offset_x": x0,
                                                        "crop_offset_y": y0, "crop_width": ww, "crop_height": hh}})
    assert one.tobytes() == rd.render_stokes(ms, 16, 101, renderer, sensor=crop_sensor).stokes.tobytes()
