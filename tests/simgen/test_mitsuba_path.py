"""``moldsim_path`` (simgen/mitsuba_path.py): every light sampled at the first vertices.

Against Mitsuba's own ``path`` on the markers' windows of the default scene (ring of 16
LEDs, ambient, glossy twill panel) at 1/8 scale: the same expectation in S0, S1 and S2
(a statistical test whose tolerance comes from the renders' own scatter), and less render
noise in the markers' boxes. Each estimator is rendered ``N_RENDERS`` times with
independent seeds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
SCALE = 0.125
SPP = 16
N_RENDERS = 6


@pytest.fixture(scope="module")
def window_renders(renderer):
    """``{"path": (N, 4, h, w), "moldsim_path": ...}`` of the default scenario's sample 1's
    first marker window (Stokes, one array per estimator), and the window."""
    from simgen import groundtruth
    from simgen.instance import build_instance
    from simgen.mitsuba_scene import scene_to_mitsuba, window_integrator
    from simgen.render import load_scene, marker_windows, render_stokes_windows
    from simgen.scenario import load_scenario, sample_rng

    sc = load_scenario(REPO / "scenes/default.yaml", {"render.resolution_scale": SCALE})
    scene = sc.sample(1, sc.seed)
    inst = build_instance(scene, sample_rng(sc.seed, 1, "layout"))
    d = scene_to_mitsuba(inst)
    ms = load_scene(d)
    boxes = [t.bbox for t in groundtruth.marker_truths(inst, groundtruth.RayCaster(ms))]
    windows = marker_windows(boxes, inst.camera.width, inst.camera.height, 4.0)
    assert windows
    ours = window_integrator(d, scene.render)
    assert ours is not None and ours["inner"]["type"] == "moldsim_path"
    out = {}
    for name, integrator in (("path", None), ("moldsim_path", ours)):
        seeds = [[100 * k + j for j in range(len(windows))] for k in range(N_RENDERS)]
        out[name] = np.stack([np.concatenate([c.reshape(4, -1) for c in
                                              render_stokes_windows(ms, d["sensor"], windows, SPP, s, renderer,
                                                                    integrator)], axis=1)
                              for s in seeds]).astype(np.float64)
    return out


def test_all_lights_path_has_the_expectation_of_mitsubas_path(window_renders):
    """Per pixel, ``(mean_a - mean_b)^2 - (var_a + var_b) / N`` has expectation 0 where the
    two estimators agree (a bias b adds b^2); its mean over the windows' pixels, in units of
    its own standard error, within 4. A scaled-down LED (a wrong selection weight, 1/17 or
    17x) or a double-counted ambient moves it far beyond."""
    a, b = window_renders["moldsim_path"], window_renders["path"]
    n = a.shape[0]
    for k, name in enumerate(("S0", "S1", "S2")):
        ma, mb = a[:, k].mean(0), b[:, k].mean(0)
        va, vb = a[:, k].var(0, ddof=1), b[:, k].var(0, ddof=1)
        stat = (ma - mb) ** 2 - (va + vb) / n
        z = stat.mean() / (stat.std(ddof=1) / np.sqrt(stat.size))
        assert abs(z) < 4, (name, z)
        # the totals too (Welch), which a bias of one sign everywhere moves first
        ta, tb = a[:, k].sum(1), b[:, k].sum(1)
        t = (ta.mean() - tb.mean()) / np.sqrt(ta.var(ddof=1) / n + tb.var(ddof=1) / n)
        assert abs(t) < 4, (name, t)
    # the check has power: the same statistic sees an LED-sized error (one LED of 16, ~6 %)
    scaled = a[:, 0] * 1.06
    stat = (scaled.mean(0) - b[:, 0].mean(0)) ** 2 - (scaled.var(0, ddof=1) + b[:, 0].var(0, ddof=1)) / n
    assert stat.mean() / (stat.std(ddof=1) / np.sqrt(stat.size)) > 4


def test_all_lights_path_is_less_noisy_in_the_markers_windows(window_renders):
    """The typical pixel's render noise in S0 (the median over the window's pixels of the
    per-pixel standard deviation across renders) is lower with every light sampled. The
    sum of the variances is no test: a few indirect fireflies, which both estimators share,
    dominate it. The claim is bounded by the ratio's bootstrap standard error over pixels."""
    a, b = window_renders["moldsim_path"], window_renders["path"]
    sa, sb = a[:, 0].std(0, ddof=1), b[:, 0].std(0, ddof=1)
    lit = b[:, 0].mean(0) > 0
    sa, sb = sa[lit], sb[lit]
    ratio = np.median(sa) / np.median(sb)
    rng = np.random.default_rng(0)
    idx = rng.integers(0, sa.size, (200, sa.size))
    boot = np.median(sa[idx], axis=1) / np.median(sb[idx], axis=1)
    print(f"median S0 render noise, moldsim_path / path: {ratio:.3f} (bootstrap sd {boot.std():.3f})")
    assert ratio + 4 * boot.std() < 1.0, (ratio, boot.std())


def _toy_scene(integrator: dict) -> dict:
    """A glossy plane under two spot lights and a uniform sky, a box floating above it
    casting shadows into the view: every term of the estimator matters (the spots' shadow
    rays, the sky's multiple importance sampling on a glossy surface, an indirect bounce
    off the box)."""
    import mitsuba as mi

    T = mi.ScalarTransform4f
    return {
        "type": "scene", "integrator": integrator,
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, 0, 6], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
                   "sampler": {"type": "multijitter", "sample_count": 64}},
        "plane": {"type": "rectangle", "to_world": T().scale(3.0),
                  "bsdf": {"type": "roughplastic", "alpha": 0.08, "diffuse_reflectance": {"type": "rgb", "value": 0.3}}},
        "box": {"type": "cube", "to_world": T().translate([0.3, -0.2, 0.9]).scale(0.45),
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.7}}},
        "spot_a": {"type": "spot", "cutoff_angle": 40, "intensity": {"type": "spectrum", "value": 60.0},
                   "to_world": T().look_at(origin=[1.5, 1.0, 4.0], target=[0, 0, 0], up=[0, 1, 0])},
        "spot_b": {"type": "spot", "cutoff_angle": 40, "intensity": {"type": "spectrum", "value": 40.0},
                   "to_world": T().look_at(origin=[-2.0, -0.5, 3.0], target=[0, 0, 0], up=[0, 1, 0])},
        "sky": {"type": "constant", "radiance": {"type": "spectrum", "value": 0.5}},
    }


def test_all_lights_path_matches_path_on_a_toy_scene_pixel_by_pixel(renderer):
    """Per pixel of the toy scene, the two estimators' means over 8 renders each differ by
    less than 5 standard errors (their own scatter) in all but a Bonferroni-sized handful
    of the 1024 pixels, for max_depth 2 (direct light) and 3 (one indirect bounce)."""
    import mitsuba as mi

    from simgen.mitsuba_plugins import register

    register()
    for depth in (2, 3):
        means, sems = [], []
        for inner in ({"type": "path", "max_depth": depth},
                      {"type": "moldsim_path", "max_depth": depth, "all_lights_depth": depth,
                       "first_vertex_splits": 2}):
            scene = mi.load_dict(_toy_scene(inner))
            stack = np.stack([np.asarray(mi.render(scene, seed=s), dtype=np.float64)[..., 0] for s in range(8)])
            means.append(stack.mean(0))
            sems.append(stack.std(0, ddof=1) / np.sqrt(stack.shape[0]))
        z = (means[1] - means[0]) / np.sqrt(sems[0] ** 2 + sems[1] ** 2 + 1e-12)
        assert means[0].max() > 0 and np.mean(np.abs(z) > 5) < 0.01, (depth, np.sort(np.abs(z).ravel())[-10:])


def test_window_integrator_falls_back_to_the_scenes_own_where_it_cannot_hold():
    """The windows' integrator: ``moldsim_path`` round the frame's ``moldsim_stokes`` with the
    frame's depth; the scene's own (None) with ``one``, with the stock ``stokes`` (no Python
    plugins) and with a path longer than the unrolled loop."""
    from simgen.mitsuba_path import MAX_UNROLLED_DEPTH
    from simgen.mitsuba_scene import window_integrator
    from simgen.schema import Render

    ours = {"type": "moldsim_stokes", "inner": {"type": "path", "max_depth": 4}, "response": "1,1"}
    got = window_integrator({"integrator": ours}, Render(max_depth=3, all_lights_depth=5))
    assert got == {"type": "moldsim_stokes", "response": "1,1",
                   "inner": {"type": "moldsim_path", "max_depth": 3, "all_lights_depth": 3, "first_vertex_splits": 1}}
    assert window_integrator({"integrator": ours}, Render(marker_light_sampling="one")) is None
    assert window_integrator({"integrator": {"type": "stokes", "inner": {"type": "path"}}}, Render()) is None
    assert window_integrator({"integrator": ours}, Render(max_depth=MAX_UNROLLED_DEPTH + 1)) is None
