"""``run_experiment``: every repeat, every configuration, the summary (``summary.json``).

Main configuration: "full", or the one the flags ask for (perfect centres and/or poses).
The error budget runs every configuration of :data:`~validation.experiment.run.CONFIGURATIONS`
on the same measurements (the refined centres are computed once per repeat), so its rows
differ only in which error sources are on.
"""

from __future__ import annotations

import math

import numpy as np

from moldsim.errors import MoldsimError
from simgen.scenario import sample_rng
from validation.experiment import metrics
from validation.experiment.run import (CONFIGURATIONS, draw_errors, exact_points, measure_all, render_all, solve,
                                       view_data)
from validation.experiment.views import load_view


def main_configuration(perfect_centres: bool, perfect_poses: bool) -> str:
    return {(False, False): "full", (True, False): "perfect_centres_all_views", (False, True): "perfect_poses",
            (True, True): "both_all_views"}[(perfect_centres, perfect_poses)]


def run_experiment(exp, out, perfect_centres: bool = False, perfect_poses: bool = False, progress: bool = True,
                   compare: tuple = ()) -> dict:
    """Run the experiment into ``out`` (views and measurements cached there).

    Parameters
    ----------
    exp : :class:`~validation.experiment.config.Experiment`.
    out : the output folder (``views/``, ``measure/``).
    perfect_centres, perfect_poses : which configuration is the headline.
    compare : ``[(method, image), ...]`` refiner settings whose centres' share (perfect
        poses) and full result are added to ``summary["refiners"]``.

    Returns
    -------
    The summary (JSON-ready, see docs/experiment.md).
    """
    folders = render_all(exp, out, progress)
    metas = [load_view(f)[0] for f in folders]
    views = [view_data(m) for m in metas]
    exact = exact_points(exp)
    drift = max((float(np.abs(v.exact_world - exact[v.marker]).max()) for v in views), default=0.0)
    if drift > 1e-6:  # the renders' ground truth and the part's markers must be one point
        raise MoldsimError(f"{out / 'views'}: the cached views' markers are {drift:.3g} mm off the part's; "
                           "use another --out")
    main = main_configuration(perfect_centres, perfect_poses)
    per_conf = {c: [] for c in CONFIGURATIONS}
    repeats, failures, view_rows = [], [], []
    for r in range(exp.repeats):
        rows = measure_all(exp, out, folders, r, progress)  # the budget needs them whatever the headline
        D, E = draw_errors(exp, len(views), r)
        view_rows.append(rows)
        for c in CONFIGURATIONS:
            o = solve(exp, views, rows, D, E, c)
            pairs, d_true, err = metrics.pair_errors_mm_per_m(o.points, exact, exp.results.min_distance_mm)
            per_conf[c].append((o, err))
            if c == main:
                repeats.append(_repeat_summary(r, o, exact, pairs, d_true, err))
                failures += [{"repeat": r, "marker": k, "reason": s} for k, s in enumerate(o.status) if s != "ok"]
    boot = sample_rng(exp.seed, 0, "bootstrap")
    budget = {}
    for c, runs in per_conf.items():
        pooled = np.concatenate([e for _, e in runs])
        s = metrics.summarise(pooled, boot, exp.results.bootstrap)
        s["markers_triangulated"] = [int(sum(st == "ok" for st in o.status)) for o, _ in runs]
        e3 = np.concatenate([np.linalg.norm(o.points - exact, axis=1) for o, _ in runs])
        e3 = e3[np.isfinite(e3)]
        s["marker_error_mm"] = {"median": float(np.median(e3)) if len(e3) else math.nan,
                                "rms": float(np.sqrt(np.mean(e3 ** 2))) if len(e3) else math.nan}
        budget[c] = s
    shares = _shares(budget)
    main_pooled = np.concatenate([e for _, e in per_conf[main]])
    summary = {
        "experiment": exp.name, "configuration": main, "repeats": exp.repeats, "markers": exp.n_markers,
        "views": len(views), "pairs_scored_per_repeat": len(repeats[0]["pairs"]) if repeats else 0,
        "min_distance_mm": exp.results.min_distance_mm,
        "result": metrics.summarise(main_pooled, sample_rng(exp.seed, 1, "bootstrap"), exp.results.bootstrap),
        "paper": metrics.PAPER,
        "budget": budget, "shares": shares,
        "budget_errors_mm_per_m": {c: [None if not math.isfinite(v) else float(v)
                                       for _, e in runs for v in e] for c, runs in per_conf.items()},
        "centres_2d": _centre_errors(views, view_rows),
        "per_marker": _per_marker(per_conf[main], exact),
        "reprojection_rms_px": _reprojection(per_conf[main]),
        "repeat_results": repeats,
        "failures": failures,
        "measurement": exp.measurement.model_dump(),
        "refiners": {},
    }
    if exp.measurement.boxes == "detector":  # the truth's summary stays as it was (same bytes)
        from validation.experiment.boxes import detector_record, load_detector, summarise

        summary["detector"] = summarise(view_rows, detector_record(load_detector()))
    for method, image in compare:
        sub = exp.model_copy(update={"measurement": exp.measurement.model_copy(update={"method": method,
                                                                                       "image": image})})
        rows_by_r = [measure_all(sub, out, folders, r, progress) for r in range(exp.repeats)]
        entry = {}
        for c in ("full", "perfect_poses"):
            errs = []
            for r, rows in enumerate(rows_by_r):
                D, E = draw_errors(exp, len(views), r)
                o = solve(sub, views, rows, D, E, c)
                errs.append(metrics.pair_errors_mm_per_m(o.points, exact, exp.results.min_distance_mm)[2])
            entry[c] = metrics.summarise(np.concatenate(errs), sample_rng(exp.seed, 2, "bootstrap"),
                                         exp.results.bootstrap)
        entry["centres_2d"] = _centre_errors(views, rows_by_r)
        summary["refiners"][f"{method}/{image}"] = entry
    return summary


def _repeat_summary(r, o, exact, pairs, d_true, err) -> dict:
    e3 = np.linalg.norm(o.points - exact, axis=1)
    return {"repeat": r, "pairs": pairs.tolist(), "exact_mm": d_true.tolist(),
            "errors_mm_per_m": [None if not math.isfinite(v) else float(v) for v in err],
            "median_abs_mm_per_m": float(np.nanmedian(np.abs(err))) if np.isfinite(err).any() else None,
            "marker_error_mm": [None if not math.isfinite(v) else float(v) for v in e3],
            "status": o.status, "points_mm": [[None if not math.isfinite(c) else float(c) for c in p]
                                              for p in o.points]}


def _shares(budget: dict) -> dict:
    """Each source's share of the full mean squared error (sources independent: their
    mean squares add; ``sum`` says how well the sum matches the full one)."""
    ms = {k: budget[k]["rms"] ** 2 for k in ("perfect_poses", "tracker_only", "eye_hand_only", "full")}
    full = ms["full"]
    out = {"centres": ms["perfect_poses"], "tracker": ms["tracker_only"], "eye_hand": ms["eye_hand_only"]}
    total = sum(out.values())
    return {"mean_square_mm2_per_m2": out, "fraction_of_sum": {k: (v / total if total > 0 else math.nan)
                                                               for k, v in out.items()},
            "sum_over_full": total / full if full > 0 else math.nan}


def _centre_errors(views, rows_by_repeat) -> dict:
    """2-D errors of the refined centres against the exact top-face centres, per-angle px."""
    e = []
    for rows in rows_by_repeat:
        if rows is None:
            continue
        for v, row in zip(views, rows):
            if row["valid"]:
                e.append(np.asarray(row["xy"]) - v.truth_xy)
    n_all = sum(len(r) for r in rows_by_repeat if r is not None)
    if not e:
        return {"n": 0, "n_views": n_all, "accepted_fraction": 0.0}
    e = np.asarray(e)
    r = np.linalg.norm(e, axis=1)
    return {"n": len(e), "n_views": n_all, "accepted_fraction": len(e) / max(n_all, 1),
            "bias_px": e.mean(0).tolist(), "rms_px": float(np.sqrt(np.mean(r ** 2))), "median_px": float(np.median(r)),
            "p95_px": float(np.quantile(r, 0.95))}


def _per_marker(runs, exact) -> list[dict]:
    out = []
    errs = np.stack([np.linalg.norm(o.points - exact, axis=1) for o, _ in runs])
    vecs = np.stack([o.points - exact for o, _ in runs])
    for k in range(len(exact)):
        ok = np.isfinite(errs[:, k])
        out.append({"marker": k, "exact_mm": exact[k].tolist(), "triangulated": int(ok.sum()),
                    "error_mm_mean": float(errs[ok, k].mean()) if ok.any() else None,
                    "error_xyz_mm_mean": vecs[ok, k].mean(0).tolist() if ok.any() else None,
                    "sigma_mm_formal": [float(math.sqrt(max(np.trace(o.cov[k]), 0))) if o.cov[k] is not None
                                        else None for o, _ in runs]})
    return out


def _reprojection(runs) -> float | None:
    r = [res for o, _ in runs for res, st in zip(o.residuals, o.status) if st == "ok" and len(res)]
    if not r:
        return None
    r = np.concatenate(r)
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
