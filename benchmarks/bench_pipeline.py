"""Benchmark of the generation pipeline on a scenario (default: scenes/default.yaml).

Prints, measured in this one run (the machines are shared and noisy, so only ratios
measured side by side mean anything):

(a) the whole pipeline's time per sample (scene sampling, geometry, dict, load, render,
    sensor, ground truth, writing) divided by the bare ``mitsuba.load_dict`` +
    ``mitsuba.render`` time of the same scene dict (goal <= 1.10);
(b) the render's Monte Carlo noise relative to the sensor's shot noise at nominal
    exposure, per pixel (goal <= 0.3): ``--noise-renders N`` (default 8) independent
    renders of one scene (different seeds) give each pixel's unbiased sample variance
    (ddof 1) of one render, the MC variance; the shot-noise variance is the expected
    electron count behind each pixel's polarizer (the renders' mean). A single pair's
    ``(a - b)^2 / 2`` has one degree of freedom: its median reads ~0.45x the variance
    (0.67x in the noise ratio) and its p90 ~2.7x (1.6x); with N renders the per-pixel
    estimate has N - 1 degrees of freedom (N = 8: median 0.91x, p90 1.7x in variance);
    the summed ratios (sqrt of summed variances) are unbiased for any N. Each frame is
    measured alone and with the markers' windows rendered again at ``render.marker_spp``
    (``--set render.marker_spp=null``: frame only), with the time the windows add;
    ``--boxes-only`` takes the frame's box pixels from windows rendered at ``render.spp``
    (the same rays and statistics; see tests/simgen/test_render_crops.py) and renders the
    whole frame only to time it. ``--direct-too`` renders the windows again with direct
    light only (``max_depth`` 2) to say where the noise that is left comes from.

Usage: ``python benchmarks/bench_pipeline.py [SCENARIO] [--samples N] [--set KEY=VALUE ...]``
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", nargs="?", default=str(Path(__file__).resolve().parents[1] / "scenes/default.yaml"))
    ap.add_argument("--samples", type=int, default=4, help="timed samples (after one warm-up)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--noise-only", action="store_true", help="skip (a), measure (b) only")
    ap.add_argument("--noise-renders", type=int, default=8, help="independent renders for (b) (>= 2)")
    ap.add_argument("--boxes-only", action="store_true", help="(b) in the markers' boxes only: the frame's box pixels "
                    "from windows rendered at render.spp (cheap), the whole frame rendered only --frame-timings times")
    ap.add_argument("--frame-timings", type=int, default=2, help="whole frames timed with --boxes-only")
    ap.add_argument("--direct-too", action="store_true", help="(b) also renders the windows with direct light only "
                    "(max_depth 2, the same seeds) and reports, in the noisiest tenth of the box pixels, the share of "
                    "their light that is indirect and how far their noise is one render's outlier")
    args = ap.parse_args()

    import mitsuba as mi

    from simgen import sensor as sm
    from simgen.instance import build_instance
    from simgen.mitsuba_scene import scene_to_mitsuba
    from simgen.pipeline import render_sample, write_sample
    from simgen.render import JIT_VARIANT, select_variant
    from simgen.scenario import load_scenario, parse_overrides, sample_rng

    sc = load_scenario(args.scenario, parse_overrides(args.overrides))
    variant = select_variant(sc.fixed().render.variant)
    tmp = Path(tempfile.mkdtemp(prefix="moldsim-bench-"))
    seed = sc.seed
    print(f"scenario {sc.name} ({args.scenario}), variant {variant}")

    def bare(i):
        scene = sc.sample(i, seed)
        d = scene_to_mitsuba(build_instance(scene, sample_rng(seed, i, "layout")), variant == JIT_VARIANT)
        t0 = time.perf_counter()
        img = mi.render(mi.load_dict(d, optimize=False), spp=scene.render.spp, seed=1)
        np.asarray(img)
        return time.perf_counter() - t0

    def pipeline(i):
        t0 = time.perf_counter()
        write_sample(render_sample(sc, i, seed), sc, tmp)
        return time.perf_counter() - t0

    tp, tb = [], []
    if not args.noise_only:
        pipeline(0), bare(0)  # warm-up: JIT compilation, mesh cache
    for i in range(1, 0 if args.noise_only else args.samples + 1):
        # Alternate the order so drift in machine load hits both alike.
        if i % 2:
            tp.append(pipeline(i))
            tb.append(bare(i))
        else:
            tb.append(bare(i))
            tp.append(pipeline(i))
    if tp:
        ratio = sum(tp) / sum(tb)
        print(f"(a) pipeline / bare render: {ratio:.3f}  (pipeline {np.mean(tp):.2f} s/sample, "
              f"bare load+render {np.mean(tb):.2f} s/sample, {args.samples} samples; goal <= 1.10)")

    # (b) Monte Carlo noise vs shot noise at nominal exposure, without and with the markers'
    # windows rendered again at render.marker_spp (the same frames: "before" is the frame alone).
    from simgen.groundtruth import RayCaster, marker_truths
    from simgen.mitsuba_scene import window_integrator
    from simgen.render import load_scene, marker_windows, merge_windows, render_stokes, render_stokes_windows

    scene = sc.sample(1, seed)
    inst = build_instance(scene, sample_rng(seed, 1, "layout"))
    d = scene_to_mitsuba(inst, variant == JIT_VARIANT)
    ms = load_scene(d)
    cam = inst.camera
    caster = RayCaster(ms)  # the markers' truths, and with --direct-too what each box pixel sees
    truths = marker_truths(inst, caster)
    marker_spp = scene.render.marker_spp
    windows = marker_windows([t.bbox for t in truths], cam.width, cam.height, scene.render.marker_margin_px)

    def mosaic(st):
        e = sm.irradiance_stokes_electrons(st, cam, scene.sensor, scene.camera.lens.diffraction)
        return sm.polarizer_mosaic(e, cam.mosaic_layout, scene.sensor.extinction_ratio).astype(np.float32)

    render_stokes(ms, 1, 0, variant)  # warm-up: the kernels' JIT compilation stays out of the timings
    ours = window_integrator(d, scene.render)  # the windows' integrator (None: the frame's)
    render_stokes_windows(ms, d["sensor"], windows, 1, [0] * len(windows), variant)
    render_stokes_windows(ms, d["sensor"], windows, 1, [0] * len(windows), variant, ours)
    before, after, direct, t_frame, t_windows = [], [], [], [], []
    direct_only = None
    if args.direct_too and marker_spp is not None and windows:
        if ours is None:
            raise SystemExit("--direct-too needs the windows' own integrator (render.marker_light_sampling: all)")
        direct_only = {**ours, "inner": {**ours["inner"], "max_depth": 2, "all_lights_depth": 1}}
    zero = np.zeros((4, cam.height, cam.width), np.float32)
    n_renders = max(args.noise_renders, 2)
    # with --boxes-only, the frames timed are spread over the run (load drift hits both alike)
    timed = set(np.linspace(0, n_renders - 1, max(args.frame_timings, 1)).round().astype(int).tolist())
    for k, s in enumerate(range(11, 11 + n_renders)):
        st = zero
        if not args.boxes_only or k in timed:
            t0 = time.perf_counter()
            st = render_stokes(ms, scene.render.spp, s, variant).stokes
            t_frame.append(time.perf_counter() - t0)
        if args.boxes_only:  # the frame's box pixels: the windows at render.spp (same rays, same statistics)
            lo = render_stokes_windows(ms, d["sensor"], windows, scene.render.spp,
                                       [1000 * s + 500 + j for j in range(len(windows))], variant)
            before.append(mosaic(merge_windows(zero, windows, lo)))
        else:
            before.append(mosaic(st))
        if marker_spp is not None and windows:
            t0 = time.perf_counter()
            crops = render_stokes_windows(ms, d["sensor"], windows, marker_spp, [1000 * s + j for j in range(len(windows))],
                                          variant, ours)
            t_windows.append(time.perf_counter() - t0)
            after.append(mosaic(merge_windows(zero if args.boxes_only else st, windows, crops)))
            if direct_only is not None:
                crops = render_stokes_windows(ms, d["sensor"], windows, marker_spp,
                                              [1000 * s + j for j in range(len(windows))], variant, direct_only)
                direct.append(mosaic(merge_windows(zero, windows, crops)))
    # Marker regions: the mosaic pixels inside the markers' boxes (per-angle boxes x 2).
    on_marker = np.zeros(before[0].shape, dtype=bool)
    for t in truths:
        if t.bbox is not None:
            x, y, w, h = t.bbox
            on_marker[max(int(2 * y), 0):int(2 * (y + h)) + 2, max(int(2 * x), 0):int(2 * (x + w)) + 2] = True
    n = len(before)
    area = sum(w * h for _, _, w, h in windows) / (cam.width * cam.height)
    print(f"(b) MC noise / shot noise at {scene.sensor.exposure_ms:g} ms, {scene.render.sampler} sampler, {n} renders "
          f"(goal <= 0.3); frame {scene.render.spp} spp: {np.median(t_frame):.1f} s (median)")
    if args.boxes_only:
        print(f"  --boxes-only: the box pixels from the windows alone ({n} at {scene.render.spp} spp = the frame's, "
              f"{n} at {marker_spp} spp); {len(t_frame)} whole frames timed")
    _noise_report(f"frame alone, {scene.render.spp} spp", np.stack(before), on_marker, scene.sensor.full_well_e,
                  pair=True, whole=not args.boxes_only)
    if after:
        how = ("the frame's integrator" if ours is None else
               f"every light sampled at the first {ours['inner']['all_lights_depth']} vertices, "
               f"{ours['inner']['first_vertex_splits']} BSDF sample(s) from the first")
        _noise_report(f"with {len(windows)} marker windows ({area:.2%} of the frame, margin "
                      f"{scene.render.marker_margin_px:g} per-angle px) at {marker_spp} spp, {how}", np.stack(after), on_marker,
                      scene.sensor.full_well_e, whole=not args.boxes_only)
        if direct:
            surface = _seen_surface(inst, caster, on_marker)
            _indirect_report(np.stack(after), np.stack(direct), on_marker, scene.sensor.full_well_e, surface)
        tf, tw = np.mean(t_frame), np.mean(t_windows)
        print(f"    time: frame + windows / frame alone = {(tf + tw) / tf:.3f} (frame {tf:.1f} s, windows {tw:.1f} s, "
              f"means over {len(t_frame)} and {len(t_windows)} renders)")
    shutil.rmtree(tmp, ignore_errors=True)


def _noise_report(label, stack, on_marker, full_well_e, pair=False, whole=True):
    """Print the per-pixel MC noise / shot noise of ``stack`` (N, H, W) of expected electrons."""
    mean = stack.mean(axis=0, dtype=np.float64)
    mc_var = stack.var(axis=0, ddof=1, dtype=np.float64)  # unbiased: the MC variance of one render
    pair_var = (stack[0].astype(np.float64) - stack[1]) ** 2 / 2  # the old one-pair estimate, for comparison
    shot_var = np.maximum(mean, 1e-9)
    ok = (mean > 10) & (mean < full_well_e)  # exposed, not saturated
    ratio_px = np.sqrt(mc_var[ok] / shot_var[ok])
    power = float(np.sqrt(mc_var[ok].sum() / shot_var[ok].sum()))
    print(f"  {label}:")
    if whole:
        print(f"    {ok.sum()} exposed pixels: median {np.median(ratio_px):.3f}, p90 {np.percentile(ratio_px, 90):.3f}, "
              f"share of pixels above 0.3: {np.mean(ratio_px > 0.3):.1%}; whole image (sqrt of summed variances): "
              f"{power:.3f}")
    m = ok & on_marker
    if m.any():
        rm = np.sqrt(mc_var[m] / shot_var[m])
        print(f"    in the markers' boxes ({m.sum()} px): median {np.median(rm):.3f}, p90 {np.percentile(rm, 90):.3f}, "
              f"above 0.3: {np.mean(rm > 0.3):.1%}, summed {np.sqrt(mc_var[m].sum() / shot_var[m].sum()):.3f}")
        if pair:
            rp = np.sqrt(pair_var[m] / shot_var[m])
            print(f"    (one pair, (a - b)^2 / 2, same boxes: median {np.median(rp):.3f}, p90 {np.percentile(rp, 90):.3f})")


def _seen_surface(inst, caster, on_marker):
    """(H, W) what each box pixel's central ray meets: 1 a marker's top face (within 0.05 mm
    of its height, in the marker's own frame), 2 the rest of a marker (its walls, the
    fillet's foot), 0 anything else (the panel), -1 outside the boxes."""
    ys, xs = np.nonzero(on_marker)
    origins, directions = inst.camera.pixel_rays(np.stack([xs, ys], axis=1).astype(np.float64))
    t, ids = caster.cast(origins, directions)
    hits = origins + directions * np.where(np.isfinite(t), t, 0.0)[:, None]
    kind = np.zeros(len(ys), dtype=np.int8)
    for m in inst.markers:
        mine = ids == m.marker_id
        local = (hits[mine] - m.to_world[:3, 3]) @ m.to_world[:3, :3]  # rows: world -> marker local (rotation)
        kind[mine] = np.where(local[:, 2] >= m.height_mm - 0.05, 1, 2)
    out = np.full(on_marker.shape, -1, dtype=np.int8)
    out[ys, xs] = kind
    return out


def _indirect_report(full, direct, on_marker, full_well_e, surface):
    """Where the windows' render noise is (``full``, ``direct``: (N, H, W) expected electrons
    of the same windows and seeds with every bounce and with direct light only): in the
    noisiest tenth of the exposed box pixels, the share of their light that is indirect, the
    noise ratio there with direct light only, and the share of each pixel's summed squared
    deviation that its single largest render holds (beside the same share in the noisiest
    tenth of simulated Gaussian pixels; near 1 where one rare sample -- a firefly -- makes
    the noise)."""
    mean, mean_d = full.mean(axis=0, dtype=np.float64), direct.mean(axis=0, dtype=np.float64)
    ratio = np.sqrt(full.var(axis=0, ddof=1, dtype=np.float64) / np.maximum(mean, 1e-9))
    ratio_d = np.sqrt(direct.var(axis=0, ddof=1, dtype=np.float64) / np.maximum(mean_d, 1e-9))
    ok = on_marker & (mean > 10) & (mean < full_well_e)
    ok_d = ok & (mean_d > 10)  # the noise ratio of direct light only where it lights the pixel
    hot = ok & (ratio >= np.percentile(ratio[ok], 90))
    dev = (full[:, hot] - mean[hot]) ** 2
    largest = dev.max(axis=0) / np.maximum(dev.sum(axis=0), 1e-30)
    gauss = np.random.default_rng(0).normal(size=(full.shape[0], 100000))
    gauss_dev = (gauss - gauss.mean(axis=0)) ** 2
    gauss_noisy = gauss_dev.sum(axis=0) >= np.percentile(gauss_dev.sum(axis=0), 90)  # chosen the same way
    gauss_largest = np.median(gauss_dev.max(axis=0)[gauss_noisy] / gauss_dev.sum(axis=0)[gauss_noisy])
    print(f"  where the noise is: the noisiest tenth of the box pixels ({hot.sum()} px, ratio >= "
          f"{ratio[hot].min():.3f}): indirect light {1 - mean_d[hot].sum() / mean[hot].sum():.1%} of their light "
          f"(all box pixels: {1 - mean_d[ok].sum() / mean[ok].sum():.1%}); their noise ratio median "
          f"{np.median(ratio[hot]):.3f}, with direct light only {np.median(ratio_d[hot & ok_d]):.3f}; the largest of "
          f"{full.shape[0]} renders holds a median {np.median(largest):.0%} of a pixel's squared deviations "
          f"({gauss_largest:.0%} in the noisiest tenth of Gaussian pixels)")
    print(f"    direct light only (max_depth 2) in the box pixels it lights (> 10 e-): median "
          f"{np.median(ratio_d[ok_d]):.3f}, p90 {np.percentile(ratio_d[ok_d], 90):.3f}")
    for code, name in ((1, "markers' top faces"), (2, "markers' walls"), (0, "the panel")):
        k = ok & (surface == code)
        if k.any():
            kd = k & ok_d
            print(f"    {name}: {k.sum()} px, {np.mean(hot[k]):.0%} of them in the noisiest tenth; indirect light "
                  f"{1 - mean_d[k].sum() / mean[k].sum():.1%}; noise ratio median {np.median(ratio[k]):.2f}, p90 "
                  f"{np.percentile(ratio[k], 90):.2f} (direct light only, {kd.sum()} px it lights: "
                  f"{np.median(ratio_d[kd]):.2f}, {np.percentile(ratio_d[kd], 90):.2f})")


if __name__ == "__main__":
    main()
