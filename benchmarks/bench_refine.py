"""Cross-centre refiners, one CPU core: milliseconds per marker of "model" (numba
kernels, and its numpy reference path) and "hough" on the same synthetic crops, their
ratios, and their accuracy (model RMS / CRLB, hough RMS). Prints figures measured in
this one run; asserts nothing (the machines are shared: only figures measured side by
side mean anything).

    .venv/bin/python benchmarks/bench_refine.py [--count 100] [--repeats 3] [--cnr 20] [--seed 0]

Crops: 64 x 64 px, box ~46-58 px, area-sampled crosses (bars 1.5-3.5 px, arms 20-26 px,
blur 0.5-2 px, random rotation, skew +-8 deg, bright or dark), Gaussian noise at the
given contrast-to-noise. Times: each crop is refined ``repeats`` times by every method,
the methods interleaved (so that they see the same load); "best" is the mean over crops
of each crop's fastest wall-clock run (robust to other load), "mean" the mean of all
runs, "cpu" the same as "best" in process CPU time (not counting the time the process
waits for a core on a loaded machine). The one-off cost of the numba kernels (importing
numba, compiling them or loading them from numba's cache) is measured before and
reported apart; it is not in the per-marker times.
``--relief``: the relief fit (with a view, and from the image alone) on drawn relief
crosses, by the analytic Jacobian with the numba kernel (the default), the same with the
relief fit's own Levenberg-Marquardt instead of scipy's least_squares "trf" (``solver="lm"``;
with its secant term, and without it),
the same without the centre-settled stop (scipy's tolerances alone),
the numpy path, and 2-point finite differences (the first implementation).
Goal: model <= 2 ms per marker (the paper's implementation took ~40 ms per marker).

``--rendered`` times the same methods instead on the rendered crosses of
``tests/data/rendered_crosses.npz`` (84 x 84 px crops, boxes 44-75 px; S0 and DoLP,
noise-free, one frame and the 10-frame mean; saturated pixels NaN), where most crops
go through the texture-tolerant second fit; it reports ms per marker and acceptance
per image, and nothing about the CRLB (the crops have none).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"  # one core: set before numpy / numba are imported

import argparse  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402


def warm_up_kernels() -> str:
    """Import and compile (or load from cache) the numba kernels; a line saying how long
    it took, or that numba is missing."""
    from detector.refine import model

    start = time.perf_counter()
    kern = model.kernels("auto")
    if kern is None:
        return "numba: not installed (model runs its numpy path only)"
    imported = time.perf_counter()
    kern.compile_all()
    done = time.perf_counter()
    hits = sum(sum(d.stats.cache_hits.values()) for d in kern.dispatchers())
    misses = sum(sum(d.stats.cache_misses.values()) for d in kern.dispatchers())
    how = "loaded from numba's cache" if misses == 0 else f"compiled ({misses} signatures; {hits} from the cache)"
    return (f"numba kernels, one-off (not in the times below): import {imported - start:.2f} s, "
            f"{how} in {done - imported:.2f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100, help="number of synthetic crops")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per crop and method")
    parser.add_argument("--cnr", type=float, default=20.0, help="contrast-to-noise of the crosses")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rendered", action="store_true",
                        help="time the rendered crosses of tests/data/rendered_crosses.npz instead")
    parser.add_argument("--relief", action="store_true",
                        help="time the relief fit on analytic relief crosses (with a view and image-only)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    if args.rendered:
        rendered(args)
        return
    if args.relief:
        relief(args)
        return

    from detector.crlb import cross_crlb
    from detector.refine import ModelParams, refine_cross
    from detector.refine.model import kernels
    from detector.testing.synthetic import random_cross_case

    load_before = os.getloadavg()
    print(warm_up_kernels())
    rng = np.random.default_rng(args.seed)
    cases = [random_cross_case(rng, cnr=args.cnr, contrast_sign=float(rng.choice([-1, 1])))
             for _ in range(args.count)]
    bounds = np.array([np.diag(cross_crlb(contrast=c.contrast, noise_sigma=c.noise_sigma, blur_sigma=c.blur_sigma,
                                          bar_width=c.bar_width, arm_length=c.arm_length, angles_deg=c.angles_deg,
                                          centre=c.centre, shape=c.image.shape)) for c in cases])
    box_side = np.mean([c.box[2] - c.box[0] for c in cases])
    print(f"{args.count} crops {cases[0].image.shape[1]}x{cases[0].image.shape[0]} px, mean box side "
          f"{box_side:.0f} px, CNR {args.cnr:g}, seed {args.seed}, one thread, {args.repeats} runs per crop")
    methods = {"model": ("model", ModelParams(backend="auto")), "hough": ("hough", None)}
    if kernels("auto") is not None:
        methods = {"model": ("model", ModelParams(backend="numba")),
                   "model/numpy": ("model", ModelParams(backend="numpy")), "hough": ("hough", None)}
    for method, params in methods.values():
        refine_cross(cases[0].image, cases[0].box, method=method, params=params)  # warm-up (imports, caches)
    times = {name: np.zeros((len(cases), args.repeats)) for name in methods}
    cpu_times = {name: np.zeros((len(cases), args.repeats)) for name in methods}
    errors = {name: np.full((len(cases), 2), np.nan) for name in methods}
    for i, case in enumerate(cases):
        for r in range(args.repeats):
            for name, (method, params) in methods.items():
                start, start_cpu = time.perf_counter(), time.process_time()
                fit = refine_cross(case.image, case.box, method=method, params=params)
                times[name][i, r] = time.perf_counter() - start
                cpu_times[name][i, r] = time.process_time() - start_cpu
                if fit.accepted:
                    errors[name][i] = (fit.x - case.centre[0], fit.y - case.centre[1])
    load_after = os.getloadavg()

    print(f"load average (1, 5, 15 min) before: {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f}, "
          f"after: {load_after[0]:.2f} {load_after[1]:.2f} {load_after[2]:.2f} (this machine has "
          f"{os.cpu_count()} cores)")
    print(f"{'method':12} {'best ms':>8} {'mean ms':>8} {'cpu ms':>8} {'accepted':>9} {'RMS x, y (px)':>18}")
    best = {}
    for name in methods:
        best[name] = 1e3 * times[name].min(axis=1).mean()
        mean, cpu = 1e3 * times[name].mean(), 1e3 * cpu_times[name].min(axis=1).mean()
        ok = np.all(np.isfinite(errors[name]), axis=1)
        rms = np.sqrt(np.mean(errors[name][ok] ** 2, axis=0))
        print(f"{name:12} {best[name]:8.2f} {mean:8.2f} {cpu:8.2f} {ok.sum():5d}/{len(cases):<3d} {rms[0]:9.4f} "
              f"{rms[1]:8.4f}")
    for name in methods:
        if not name.startswith("model"):
            continue
        ok = np.all(np.isfinite(errors[name]), axis=1)
        crlb = np.sqrt(bounds[ok].mean(axis=0))
        ratio = np.sqrt(np.mean(errors[name][ok] ** 2, axis=0)) / crlb
        normalised = np.sqrt(np.mean(errors[name][ok] ** 2 / bounds[ok], axis=0))
        print(f"{name}: CRLB x, y {crlb[0]:.4f} {crlb[1]:.4f} px; RMS / CRLB {ratio[0]:.2f} {ratio[1]:.2f}; "
              f"RMS of error / own CRLB {normalised[0]:.2f} {normalised[1]:.2f}")
    if "model/numpy" in methods:
        both = np.all(np.isfinite(errors["model"]) & np.isfinite(errors["model/numpy"]), axis=1)
        gap = np.abs(errors["model"][both] - errors["model/numpy"][both]).max() if both.any() else np.nan
        print(f"model (numba) vs model/numpy: largest centre difference {gap:.1e} px")
        print(f"time ratio model/numpy / model: {best['model/numpy'] / best['model']:.2f} (best)")
    print(f"time ratio hough / model: {best['hough'] / best['model']:.2f} (best); model goal <= 2 ms, paper ~40 ms")


def rendered(args) -> None:
    """Milliseconds per marker and acceptance on the rendered fixture (see module docstring)."""
    from pathlib import Path

    from detector.refine import ModelParams, refine_cross
    from detector.refine.model import kernels

    path = Path(__file__).resolve().parents[1] / "tests" / "data" / "rendered_crosses.npz"
    data = dict(np.load(path))
    print(warm_up_kernels())
    cases = []
    for image in ("s0", "dolp"):
        for setting in ("clean", "single", "avg10"):
            for i in np.flatnonzero(data["visible_fraction"] >= 0.99):
                pixels = data[f"{image}_{setting}"][i].astype(np.float64)
                if setting != "clean":
                    pixels = np.where(data[f"sat_{setting}"][i], np.nan, pixels)
                cases.append((f"{image}/{setting}", pixels, tuple(data["box"][i])))
    methods = {"model": ("model", ModelParams(backend="auto")), "hough": ("hough", None)}
    if kernels("auto") is not None:
        methods = {"model": ("model", ModelParams(backend="numba")),
                   "model/numpy": ("model", ModelParams(backend="numpy")), "hough": ("hough", None)}
    for method, params in methods.values():
        refine_cross(cases[0][1], cases[0][2], method=method, params=params)
    load_before = os.getloadavg()
    times = {name: np.zeros((len(cases), args.repeats)) for name in methods}
    accepted = {name: np.zeros(len(cases), bool) for name in methods}
    for i, (_, pixels, box) in enumerate(cases):
        for r in range(args.repeats):
            for name, (method, params) in methods.items():
                start = time.perf_counter()
                fit = refine_cross(pixels, box, method=method, params=params)
                times[name][i, r] = time.perf_counter() - start
                accepted[name][i] = fit.accepted
    load_after = os.getloadavg()
    print(f"{len(cases)} rendered crops (41 markers x S0, DoLP x noise-free, 1 frame, 10 frames), one thread, "
          f"{args.repeats} runs per crop; load average before {load_before[0]:.2f}, after {load_after[0]:.2f}")
    labels = sorted({c[0] for c in cases})
    print(f"{'method':12} {'best ms':>8} {'mean ms':>8}  accepted per image/frames")
    for name in methods:
        best, mean = 1e3 * times[name].min(axis=1).mean(), 1e3 * times[name].mean()
        per = " ".join(f"{label} {sum(accepted[name][i] for i, c in enumerate(cases) if c[0] == label)}"
                       for label in labels)
        print(f"{name:12} {best:8.2f} {mean:8.2f}  {per}")


def _forced(function, forced: dict):
    """``function`` with the keyword arguments ``forced`` over the caller's (a
    functools.partial's would yield to the caller's own ``backend=``)."""
    return lambda *args, **kwargs: function(*args, **{**kwargs, **forced})


#: the relief rows whose own Levenberg-Marquardt runs without its secant term
PLAIN_LM = {"own LM, no secant"}


def _relief_fit_of(name: str, forced: dict):
    """``fit_relief`` as row ``name`` runs it: ``forced`` keywords, and for :data:`PLAIN_LM`
    rows the own LM's secant term off."""
    from functools import partial
    from unittest import mock

    import detector.refine.relief as relief_module
    from detector.refine.relief_solver import levenberg_marquardt

    fit = _forced(relief_module.fit_relief, forced)
    if name not in PLAIN_LM:
        return fit

    def plain(*args, **kwargs):
        with mock.patch.object(relief_module, "levenberg_marquardt", partial(levenberg_marquardt, secant=False)):
            return fit(*args, **kwargs)
    return plain


def relief(args) -> None:
    """Milliseconds per marker of the relief fit, three implementations (see module docstring)."""
    from unittest import mock

    from detector.refine import ModelParams, model, refine_cross
    from detector.refine.relief import relief_kernel
    from detector.refine.view import LocalView, MarkerDims
    from detector.testing.synthetic_relief import draw_relief_cross

    print(warm_up_kernels())
    rng = np.random.default_rng(args.seed)
    scale, dims = 3.29, MarkerDims()  # px per mm: the default scene at half resolution
    cases = []
    for _ in range(args.count):
        c = np.array([40.0, 40.0]) + rng.uniform(-0.5, 0.5, 2)
        theta = rng.uniform(0, 90)
        p = rng.uniform(-1.5, 1.5, 2)
        walls = rng.uniform(0.3, 1.0, 4) * rng.choice([-1, 1])
        image = draw_relief_cross((81, 81), c, (theta, theta + 90), 0.5 * scale, 10 * scale,
                                  dims.draft_extension_mm * scale, p, 0.15, 1.0, walls) + rng.normal(0, 0.03, (81, 81))
        cases.append((image, (c[0] - 36, c[1] - 36, c[0] + 36, c[1] + 36), LocalView(tuple(p), scale)))
    # "scipy tolerances": without the centre-settled stop (fit_relief's centre_tol None)
    implementations = {"analytic+numba": dict(backend="auto"),
                       "numba, own LM": dict(backend="auto", solver="lm"),
                       "own LM, no secant": dict(backend="auto", solver="lm"),
                       "numba, scipy tol": dict(backend="auto", centre_tol=None),
                       "analytic/numpy": dict(backend="numpy"),
                       "2-point/numpy": dict(backend="numpy", jacobian="2-point")}
    if relief_kernel("auto") is None:
        for name in ("analytic+numba", "numba, own LM", "own LM, no secant", "numba, scipy tol"):
            del implementations[name]
    modes = {"view": lambda c: dict(view=c[2]), "image": lambda c: dict(params=ModelParams(relief="image"))}
    for how in modes.values():  # warm-up: the relief kernel compiled or loaded from numba's cache
        for name, kwargs in implementations.items():
            with mock.patch.object(model, "fit_relief", _relief_fit_of(name, kwargs)):
                refine_cross(cases[0][0], cases[0][1], **how(cases[0]))
    times = {(m, i): np.zeros((len(cases), args.repeats)) for m in modes for i in implementations}
    centres = {(m, i): np.full((len(cases), 2), np.nan) for m in modes for i in implementations}
    load_before = os.getloadavg()
    for k, case in enumerate(cases):
        for r in range(args.repeats):
            for mode, how in modes.items():
                for name, kwargs in implementations.items():
                    with mock.patch.object(model, "fit_relief", _relief_fit_of(name, kwargs)):
                        t0 = time.perf_counter()
                        fit = refine_cross(case[0], case[1], **how(case))
                        times[mode, name][k, r] = time.perf_counter() - t0
                    centres[mode, name][k] = (fit.x, fit.y) if fit.accepted else (np.nan, np.nan)
    load_after = os.getloadavg()
    print(f"{len(cases)} relief crosses 81x81 px, one thread, {args.repeats} runs per crop and implementation "
          f"(interleaved); load average before {load_before[0]:.2f}, after {load_after[0]:.2f} "
          f"({os.cpu_count()} cores); times: refine_cross per marker (2-D fit + relief fit)")
    print(f"{'mode':6} {'implementation':16} {'best ms':>8} {'mean ms':>8} {'accepted':>9} "
          f"{'max |centre diff| px':>21}")
    reference = "2-point/numpy"
    for mode in modes:
        for name in implementations:
            best, mean = 1e3 * times[mode, name].min(axis=1).mean(), 1e3 * times[mode, name].mean()
            ok = np.isfinite(centres[mode, name][:, 0])
            gap = np.nanmax(np.abs(centres[mode, name] - centres[mode, reference]))
            print(f"{mode:6} {name:16} {best:8.1f} {mean:8.1f} {ok.sum():5d}/{len(cases):<3d} {gap:21.1e}")
        base = times[mode, reference].min(axis=1).mean()
        ratios = ", ".join(f"{name} {base / times[mode, name].min(axis=1).mean():.1f}x"
                           for name in implementations if name != reference)
        print(f"{mode}: speed-up over {reference} (best): {ratios}")


if __name__ == "__main__":
    main()
