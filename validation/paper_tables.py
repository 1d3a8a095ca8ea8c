"""The paper's Tables 2 and 3 reproduced in simulation, beside the paper's numbers.

Table 3 (accurate centre detection rate per image, 10-frame average and single frame):
the refiner runs on every ground-truth box of a ``scenes/paper.yaml`` dataset (the
paper's approximate stage found every marker, so its boxes are stood in for by the
exact ones), on each of I0, I45, I90, I135, S0, S1, S2, AoLP, DoLP, with the first 10
frames averaged and with frame 0 alone, for both refiner methods; the rate is
:mod:`validation.score`'s detection rate (accepted and within the tolerance of the
top-face centre). The paper could not check accuracy (it had no ground truth), so its
rate is a *retained* rate; the accepted rate is printed beside ours for that reason.

Table 2 (mAP50 per representation x augmentation) is :mod:`validation.paper_table2`,
re-exported here; :func:`write_documents` writes both tables' documents.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from validation.paper_table2 import (  # noqa: F401  (Table 2's names, re-exported for callers)
    FULL_TABLE2_COMMAND, PAPER_TABLE2, REPRESENTATION_LABELS, TABLE2_AUGMENTATIONS, TABLE2_REPRESENTATIONS,
    Table2Budget, table2, table2_markdown, table2_markdown_section, table2_text)
from validation.paper_table2 import number_text as _num
from validation.refine_dataset import MOSAIC, TABLE3_IMAGES

#: Paper Table 3, rows in the order its text implies (compared in docs/validation.md):
#: image -> (10-frame average, single frame).
PAPER_TABLE3 = {"i0": (0.10, 0.06), "i45": (0.59, 0.56), "i90": (0.36, 0.33), "i135": (0.59, 0.57),
                "s0": (0.48, 0.47), "s1": (0.15, 0.13), "s2": (0.01, 0.006), "aolp": (0.09, 0.03),
                "dolp": (0.86, 0.79)}
IMAGE_LABELS = {"i0": "I0", "i45": "I45", "i90": "I90", "i135": "I135", "s0": "S0", "s1": "S1", "s2": "S2",
                "aolp": "AoLP", "dolp": "DoLP", MOSAIC: "raw mosaic (model only)"}


#: Reduced default budget of `moldsim paper-tables` (documented in docs/validation.md).
REDUCED_COUNT = 12
REDUCED_OVERRIDES = {"render.resolution_scale": 0.5}
FULL_TABLE3_COMMAND = ("moldsim generate scenes/paper.yaml --count 196 --out data/paper-full --workers 2 && "
                       "moldsim paper-tables --table 3 --dataset data/paper-full --out report/paper-full")


# --- Table 3 ------------------------------------------------------------------------------

def average_frames(coco: dict, wanted: int = 10) -> int | None:
    """Frames for the "average" column: ``wanted``, or all of them (None) when a sample
    has fewer (its burst is shorter than the paper's 10)."""
    bursts = [int(im.get("burst", 1)) for im in coco["images"]]
    return wanted if bursts and min(bursts) >= wanted else None


def table3(dataset: str | Path, methods=("hough", "model"), tolerance_px: float = 0.5, box_margin_px: float = 0.0,
           with_crlb: bool = True, progress: bool = True, average: int = 10, use_view: bool = True,
           mosaic: bool = True, workers: int = 1):
    """Run Table 3 on a dataset; returns ``(table, result, detections)``.

    ``table`` is a dict with ``rows`` (one per image and method: our detection rate and
    accepted rate with Wilson intervals for the average and the single frame, the
    paper's two numbers), ``checks`` (:func:`ordering_checks`, :func:`crlb_checks`) and the settings;
    ``result`` is the :class:`validation.score.ScoreResult` of all runs (rejected fits'
    candidates scored too, as the diagnostic ``within_tolerance_rate``). ``use_view``: see
    :func:`validation.refine_dataset.refine_dataset`. ``mosaic``: one more row, the "model"
    refiner's relief fit on the raw mosaic's own pixels (:mod:`detector.refine.mosaic`;
    not in the paper, which refined demosaiced images only; it needs the view, so only
    with ``use_view``, and "model" in ``methods``; 10-60 s per marker and frame setting).
    ``workers``: samples refined at once (:func:`~validation.refine_dataset.refine_dataset`).
    """
    from validation.groundtruth import load_annotations
    from validation.refine_dataset import refine_dataset
    from validation.score import ScoreConfig, score

    coco = load_annotations(dataset)
    n_avg = average_frames(coco, average)
    t0 = time.perf_counter()
    single_frame_only = min(int(im.get("burst", 1)) for im in coco["images"]) < 2 if coco["images"] else True
    settings = (1,) if single_frame_only else (n_avg, 1)  # a 1-frame burst has no average column
    images = TABLE3_IMAGES + ((MOSAIC,) if mosaic and use_view and "model" in methods else ())
    dets = refine_dataset(dataset, images, methods, settings, box_margin_px=box_margin_px,
                          with_crlb=with_crlb, progress=progress, use_view=use_view, workers=workers)
    seconds = time.perf_counter() - t0
    result = score(coco, dets, ScoreConfig(tolerance_px=tolerance_px, score_rejected=True))
    by_run = {r["bin"]: r for r in result.breakdowns["run"]}
    avg_frames = sorted({d["n_frames"] for d in dets if d["n_frames"] != 1}) or [1]
    rows = []
    for method in methods:
        for image in images:
            if image == MOSAIC and method != "model":
                continue
            avg = by_run.get(f"{image}/{method}/{max(avg_frames)}f", {})
            single = by_run.get(f"{image}/{method}/1f", {})
            paper = PAPER_TABLE3.get(image, (None, None))  # the mosaic row: not in the paper
            rows.append({"image": IMAGE_LABELS[image], "image_type": image, "method": method,
                         "paper_average": paper[0], "paper_single": paper[1],
                         **{f"{k}_{col}": row.get(k) for col, row in (("average", avg), ("single", single))
                            for k in ("detection_rate", "detection_rate_ci", "accepted_rate", "accepted_rate_ci",
                                      "within_tolerance_rate", "median", "n_markers", "crlb_rms", "crlb_median")}})
    table = {"rows": rows, "methods": list(methods), "tolerance_px": tolerance_px, "average_frames": max(avg_frames),
             "n_images": len(coco["images"]), "n_markers": rows[0]["n_markers_average"] if rows else 0,
             "refine_seconds": seconds, "checks": ordering_checks(result.markers, methods, max(avg_frames))
             + (crlb_checks(dets, coco, max(avg_frames)) if with_crlb else [])}
    return table, result, dets


def _rate(markers, key="accurate") -> tuple[int, int]:
    return sum(bool(m[key]) for m in markers), len(markers)


def mcnemar_greater(a: list[bool], b: list[bool]) -> tuple[int, int, float]:
    """Exact one-sided McNemar test of "a succeeds more often than b" on paired outcomes.

    Parameters
    ----------
    a, b : the two outcomes of the same items, in the same order.

    Returns
    -------
    (only_a, only_b, p): the discordant pairs (a right and b wrong, the reverse) and the
    p-value. Only discordant pairs carry information; under the null each is equally
    likely either way, so ``only_a ~ Binomial(only_a + only_b, 1/2)`` (scipy's exact
    binomial test; the chi-square form needs many discordant pairs). NaN when none.
    """
    from scipy.stats import binomtest

    if len(a) != len(b):
        raise ValueError(f"paired outcomes need equal lengths, got {len(a)} and {len(b)}")
    only_a = sum(bool(x) and not bool(y) for x, y in zip(a, b))
    only_b = sum(bool(y) and not bool(x) for x, y in zip(a, b))
    n = only_a + only_b
    return only_a, only_b, (float(binomtest(only_a, n, 0.5, alternative="greater").pvalue) if n else math.nan)


def ordering_checks(markers: list[dict], methods, avg_frames: int) -> list[dict]:
    """The physics' predictions, tested on the marker rows of :func:`table3`:

    1. DoLP beats S0 for poorly lit markers (radial position under the ring light at or
       beyond the dataset's median), in the averaged image; "holds" is the ordering of
       the rates, ``p_value`` a one-sided exact McNemar test of it on the markers seen in
       both images (the same markers: paired outcomes; reproduced = p < 0.05);
    2. averaging helps: for each image, the averaged rate >= the single-frame rate.

    Each check reports the numbers and ``holds`` (True/False; None when there is no
    marker to compare).
    """
    from validation import stats

    radial = np.array([m["radial_position_mm"] for m in markers], dtype=float)
    cut = float(np.nanmedian(radial)) if np.isfinite(radial).any() else math.nan
    checks = []
    for method in methods:
        for key, what in (("accurate", "accurate-centre rate"), ("accepted", "accepted rate")):
            sel = {img: [m for m in markers if m["image_type"] == img and m["method"] == method
                         and m["frames"] == str(avg_frames) and m["radial_position_mm"] >= cut]
                   for img in ("dolp", "s0")}
            (kd, nd), (ks, ns) = _rate(sel["dolp"], key), _rate(sel["s0"], key)
            holds = None if not nd or not ns else (kd / nd > ks / ns)
            # paired: each marker's DoLP outcome against its own S0 outcome
            s0_of = {(m["image_id"], m["annotation_id"]): bool(m[key]) for m in sel["s0"]}
            pairs = [(bool(m[key]), s0_of[k]) for m in sel["dolp"]
                     if (k := (m["image_id"], m["annotation_id"])) in s0_of]
            only_d, only_s, p_value = mcnemar_greater([d for d, _ in pairs], [s for _, s in pairs])
            checks.append({"check": f"DoLP beats S0 for poorly lit markers ({what}, {method}, {avg_frames} frames, "
                                    f"radial position >= {cut:.0f} mm)",
                           "dolp": stats.wilson_interval(kd, nd), "s0": stats.wilson_interval(ks, ns), "holds": holds,
                           "discordant": [only_d, only_s], "p_value": p_value})
        better = []
        for img in TABLE3_IMAGES:
            a = _rate([m for m in markers if m["image_type"] == img and m["method"] == method
                       and m["frames"] == str(avg_frames)])
            s = _rate([m for m in markers if m["image_type"] == img and m["method"] == method and m["frames"] == "1"])
            if a[1] and s[1]:
                better.append((img, a[0] / a[1], s[0] / s[1]))
        n_up = sum(a > s for _, a, s in better)
        n_eq = sum(a == s for _, a, s in better)
        checks.append({"check": f"averaging {avg_frames} frames helps ({method}): images where the averaged "
                                f"accurate-centre rate is higher / equal / lower than one frame's",
                       "counts": [n_up, n_eq, len(better) - n_up - n_eq],
                       "holds": None if not better else (n_up > 0 and n_up + n_eq == len(better))})
    return checks


def crlb_checks(detections: list[dict], coco: dict, avg_frames: int) -> list[dict]:
    """The same two predictions tested on the Cramer-Rao bound of each marker (the noise
    floor of any unbiased centre estimator, whatever the refiner does): per marker,
    DoLP's bound below S0's (poorly lit markers, averaged frames), and the averaged
    frames' bound below one frame's (every marker and image). One-sided sign tests
    (``scipy.stats.binomtest``) of the paired comparisons."""
    from scipy.stats import binomtest

    radial = {(int(a["image_id"]), tuple(round(v, 3) for v in a["bbox"])): float(a.get("radial_position_mm", math.nan))
              for a in coco["annotations"]}
    bound = {}
    for d in detections:
        cov = d.get("crlb_cov")
        if cov is None or cov[0][0] is None or cov[1][1] is None:
            continue
        key = (int(d["image_id"]), tuple(round(v, 3) for v in d["bbox"]))
        bound[(key, d["image_type"], int(d["n_frames"]))] = math.sqrt(cov[0][0] + cov[1][1])
    keys = sorted({k for k, _, _ in bound})
    values = np.array([radial.get(k, math.nan) for k in keys])
    cut = float(np.nanmedian(values)) if np.isfinite(values).any() else math.nan
    pairs = [(bound[(k, "dolp", avg_frames)], bound[(k, "s0", avg_frames)]) for k in keys
             if radial.get(k, math.nan) >= cut and (k, "dolp", avg_frames) in bound and (k, "s0", avg_frames) in bound]
    out = []
    k = sum(a < b for a, b in pairs)
    out.append({"check": f"Cramér-Rao bound: DoLP below S0 for poorly lit markers ({avg_frames} frames, radial "
                         f"position >= {cut:.0f} mm)", "counts": [k, len(pairs)],
                "median_ratio": float(np.median([a / b for a, b in pairs])) if pairs else math.nan,
                "p_value": float(binomtest(k, len(pairs), alternative="greater").pvalue) if pairs else math.nan})
    pairs = [(bound[(k, img, avg_frames)], bound[(k, img, 1)]) for k in keys for img in TABLE3_IMAGES
             if (k, img, avg_frames) in bound and (k, img, 1) in bound]
    k = sum(a < b for a, b in pairs)
    out.append({"check": f"Cramér-Rao bound: averaging {avg_frames} frames lowers it (every marker and image; a "
                         "sanity check: the bound's noise is the burst's temporal noise over sqrt(frames))",
                "counts": [k, len(pairs)],
                "median_ratio": float(np.median([a / b for a, b in pairs])) if pairs else math.nan,
                "expected_ratio": 1 / math.sqrt(avg_frames),
                "p_value": float(binomtest(k, len(pairs), alternative="greater").pvalue) if pairs else math.nan})
    for c in out:
        c["holds"] = None if not c["counts"][1] else bool(c["p_value"] < 0.05)
    return out


def table3_markdown(table: dict) -> str:
    """Table 3 as Markdown: ours (both methods) beside the paper's numbers."""
    n = table["average_frames"]
    head = ["image", "paper avg of 10", "paper single"]
    for method in table["methods"]:
        head += [f"{method}: avg of {n}", f"{method}: single", f"{method}: accepted avg / single"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for image in _table3_images(table):
        paper = PAPER_TABLE3.get(image)
        cells = [IMAGE_LABELS[image], *((f"{v:g}" for v in paper) if paper else ("–", "–"))]
        for method in table["methods"]:
            r = _table3_row(table, image, method)
            cells += ["–", "–", "–"] if r is None else [
                _rate_cell(r, "detection_rate", "average"), _rate_cell(r, "detection_rate", "single"),
                f"{_num(r['accepted_rate_average'])} / {_num(r['accepted_rate_single'])}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table3_diagnostics_markdown(table: dict) -> str:
    """Why the rates are what they are, per image and method (averaged frames): how often
    the refiner accepted, how often *any* estimate (accepted or the rejected fit's
    candidate) was within the tolerance, the median error of all estimates, and the
    median Cramer-Rao bound (sqrt of the trace) of the same markers: the sensor-noise
    floor of any unbiased estimator (meaningless for AoLP, an angle that wraps)."""
    head = ["image"]
    for method in table["methods"]:
        head += [f"{method}: accepted", f"{method}: any estimate within τ", f"{method}: median error px"]
    head += ["Cramér-Rao bound, median px"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for image in _table3_images(table):
        rows = [_table3_row(table, image, m) for m in table["methods"]]
        cells = [IMAGE_LABELS[image]]
        for r in rows:
            cells += ["–", "–", "–"] if r is None else [
                _num(r["accepted_rate_average"]), _num(r["within_tolerance_rate_average"]), _num(r["median_average"])]
        crlb = [r.get("crlb_median_average") for r in rows if r and r.get("crlb_median_average") is not None]
        cells.append(f"{crlb[0]:.3f}" if crlb and math.isfinite(crlb[0]) else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _table3_images(table: dict) -> list[str]:
    """The table's images in row order: the paper's, then the raw mosaic where it was run."""
    present = {r["image_type"] for r in table["rows"]}
    return [image for image in (*TABLE3_IMAGES, MOSAIC) if image in present]


def _table3_row(table: dict, image: str, method: str) -> dict | None:
    """The table's row of ``image`` and ``method``, or None (hough on the raw mosaic)."""
    return next((r for r in table["rows"] if r["image_type"] == image and r["method"] == method), None)


def _p(v) -> str:
    """A p-value; undefined (no discordant pair, no pair: NaN, or None after JSON) as "–"."""
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.2g}"


def _rate_cell(row: dict, key: str, col: str) -> str:
    v, ci = row.get(f"{key}_{col}"), row.get(f"{key}_ci_{col}")
    if v is None or not math.isfinite(v):
        return "–"
    finite = ci and all(c is not None and math.isfinite(c) for c in ci)
    return f"{v:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]" if finite else f"{v:.2f}"


def checks_text(checks: list[dict]) -> list[str]:
    """One line per ordering check, saying plainly whether the simulation reproduces it."""
    lines = []
    for c in checks:
        verdict = {True: "REPRODUCED", False: "NOT reproduced", None: "cannot tell (no markers)"}[c["holds"]]
        if c["holds"] is False and "dolp" in c and c["dolp"][0] == 0 and c["s0"][0] == 0:
            verdict = "NOT reproduced (neither image gives a single one)"
        if "median_ratio" in c:
            k, n = c["counts"]
            expected = f" (expected {c['expected_ratio']:.2f})" if "expected_ratio" in c else ""
            lines.append(f"{verdict}: {c['check']}: {k} of {n} markers, median ratio {_num(c['median_ratio'])}"
                         f"{expected}, one-sided sign test p = {_p(c['p_value'])}")
        elif "counts" in c:
            up, eq, down = c["counts"]
            lines.append(f"{verdict}: {c['check']}: {up} / {eq} / {down}")
        else:
            d, s = c["dolp"], c["s0"]
            if c["holds"] and not (c["p_value"] is not None and c["p_value"] < 0.05):
                verdict = "ordering seen but NOT significant"
            lines.append(f"{verdict}: {c['check']}: DoLP {_num(d[0])} [{_num(d[1])}, {_num(d[2])}] vs "
                         f"S0 {_num(s[0])} [{_num(s[1])}, {_num(s[2])}], "
                         + (f"markers right only in DoLP / only in S0 {c['discordant'][0]} / {c['discordant'][1]}, "
                            f"one-sided McNemar p = {_p(c['p_value'])}" if "discordant" in c
                            else f"one-sided Fisher p = {_p(c['p_value'])} (unpaired: a table3.json from before "
                                 "the paired test)"))
    return lines


# --- documents ----------------------------------------------------------------------------

def html_table(markdown: str) -> str:
    """A Markdown pipe table as an HTML table."""
    import html

    rows = [r.strip().strip("|").split("|") for r in markdown.strip().splitlines()]
    head, body = rows[0], rows[2:]
    th = "".join(f"<th>{html.escape(c.strip())}</th>" for c in head)
    trs = "".join("<tr>" + "".join(f"<td>{html.escape(c.strip())}</td>" for c in r) + "</tr>" for r in body)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>"


def table3_markdown_section(table: dict) -> str:
    """Table 3, its checks and diagnostics, as a Markdown section."""
    checks = "\n".join(f"- {c}" for c in checks_text(table["checks"]))
    return (f"## Table 3: accurate centre detection rate (|e| <= {table['tolerance_px']:g} px of the top-face centre, "
            f"ground-truth boxes, {table['n_images']} images, {table['n_markers']} markers)\n\n"
            f"{table3_markdown(table)}\n\nRates with 95 % Wilson intervals; 'accepted' = the refiner kept the marker "
            f"(what the paper could measure without ground truth).\n\n{checks}\n\n"
            f"Diagnostics ({table['average_frames']} frames averaged; 'any estimate' includes the candidate centres "
            f"of rejected fits):\n\n{table3_diagnostics_markdown(table)}\n\nFull protocol: `{FULL_TABLE3_COMMAND}`\n")


def table3_html(table: dict) -> str:
    checks = "".join(f"<li>{c}</li>" for c in checks_text(table["checks"]))
    return (f"<h2>Table 3 in simulation (|e| ≤ {table['tolerance_px']:g} px)</h2>{html_table(table3_markdown(table))}"
            f"<ul>{checks}</ul><h3>Diagnostics ({table['average_frames']} frames averaged)</h3>"
            f"{html_table(table3_diagnostics_markdown(table))}<p>Full protocol: <code>{FULL_TABLE3_COMMAND}</code></p>")


def table3_text(table: dict) -> str:
    """What `moldsim paper-tables` prints for Table 3."""
    return (f"\nTable 3 (ours beside the paper's; tolerance {table['tolerance_px']:g} px, "
            f"{table['n_markers']} markers):\n"
            + table3_markdown(table) + "\n" + "\n".join(f"  {c}" for c in checks_text(table["checks"]))
            + f"\n\nDiagnostics ({table['average_frames']} frames averaged):\n{table3_diagnostics_markdown(table)}"
            + f"\nfull protocol: {FULL_TABLE3_COMMAND}")


def write_documents(out: str | Path) -> tuple[Path, Path]:
    """``paper_tables.md`` and a self-contained ``index.html`` from the tables that
    ``out`` holds (``table3.json``, ``table2.json``), so running one table keeps the other."""
    from validation.report import CSS

    out = Path(out)
    md, html_parts = ["# The paper's tables in simulation\n"], []
    for name, section, to_html in (("table3.json", table3_markdown_section, table3_html),
                                   ("table2.json", table2_markdown_section, None)):
        path = out / name
        if not path.is_file():
            continue
        t = json.loads(path.read_text())
        md += [f"Dataset: `{t.get('dataset', '?')}`\n", section(t)]
        if to_html is not None:
            html_parts.append(to_html(t) + "<p>Every run's breakdowns and figures: table3_score/report.html</p>")
        else:
            html_parts.append(f"<h2>Table 2: mAP50 on the test split, ours (paper's)</h2><p>Budget: {t['budget']}</p>"
                              f"{html_table(table2_markdown(t))}"
                              f"<p>Full protocol: <code>{FULL_TABLE2_COMMAND}</code></p>")
    (out / "paper_tables.md").write_text("\n".join(md))
    (out / "index.html").write_text(f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>paper tables</title>"
                                    f"<style>{CSS}</style></head><body><h1>The paper's tables in simulation</h1>"
                                    f"{''.join(html_parts)}</body></html>")
    return out / "paper_tables.md", out / "index.html"
