"""The experiment's report: ``summary.json``, ``histogram.png`` (the paper's Figure 9) and
``report.html``. Units: mm/m for distance errors, mm for 3-D errors, per-angle px for 2-D
centres and reprojection residuals."""

from __future__ import annotations

import html
import math
from pathlib import Path

from moldsim.provenance import write_json_atomic

BUDGET_ROWS = (("full", "all error sources"), ("perfect_centres", "exact centres (tracker + eye-hand)"),
               ("perfect_poses", "exact poses (centres only)"), ("tracker_only", "tracker only"),
               ("eye_hand_only", "eye-hand only"), ("both", "exact centres and poses"),
               ("perfect_centres_all_views", "exact centres, every view (tracker + eye-hand)"),
               ("both_all_views", "exact centres and poses, every view"))


def _f(v, digits=3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{digits}g}" if abs(v) < 1e-3 and v != 0 else f"{v:.{digits}f}"


def headline(summary: dict) -> str:
    r = summary["result"]
    p = summary["paper"]
    fails = len(summary["failures"])
    return (f"{summary['configuration']}: {r['n']} distance(s) >= {summary['min_distance_mm']:g} mm over "
            f"{summary['repeats']} repeat(s): median {_f(r['median'])} mm/m (IQR {_f(r['iqr_low'])}-"
            f"{_f(r['iqr_high'])}), U95 {_f(r['u95'])} mm/m; paper: median {p['median']} (IQR {p['iqr_low']}-"
            f"{p['iqr_high']}), U95 {p['u95']}; {fails} marker(s) x repeat(s) not triangulated")


def histogram(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = [abs(v) for rep in summary["repeat_results"] for v in rep["errors_mm_per_m"] if v is not None]
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
    if e:
        ax.hist(e, bins=min(30, max(5, len(e) // 3)), color="#4a7ab5", edgecolor="white")
    for key, colour in (("perfect_poses", "#27ae60"), ("perfect_centres", "#8e44ad")):
        if key == summary["configuration"]:
            continue
        b = [abs(v) for v in summary.get("budget_errors_mm_per_m", {}).get(key, []) if v is not None]
        if b:
            ax.hist(b, bins=min(30, max(5, len(b) // 3)), histtype="step", color=colour, lw=1.5,
                    label=key.replace("_", " "))
    ax.axvline(summary["paper"]["median"], color="#c0392b", ls="--", label="paper median 0.17 mm/m")
    if summary["result"]["n"]:
        ax.axvline(summary["result"]["median"], color="#222", ls="-", label="simulation median")
    ax.set_xlabel("|distance error| (mm/m)")
    ax.set_ylabel("marker pairs x repeats")
    ax.set_title(f"Distance errors, pairs >= {summary['min_distance_mm']:g} mm ({summary['configuration']})")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _table(head, rows) -> str:
    h = "".join(f"<th>{html.escape(str(c))}</th>" for c in head)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{b}</table>"


def _ci(s, k) -> str:
    lo, hi = s["ci"][k]
    return f"{_f(s[k])} [{_f(lo)}, {_f(hi)}]"


def _boxes_section(summary: dict) -> str:
    """Which boxes were refined; with the detector, its recall on the views and the missed views."""
    d = summary.get("detector")
    if summary["measurement"].get("boxes", "truth") == "truth" or d is None:
        return "<h2>Boxes</h2><p>Ground-truth boxes of the target marker (measurement.boxes: truth).</p>"
    head = (f"<h2>Boxes</h2><p>The fast detector's ({html.escape(d['weights'])}, sha256 {d['sha256'][:12]}, score "
            f"threshold {_f(d['score_threshold'])}) on each view's noisy capture; the target marker's box is the "
            "cross box containing its projected centre (validation/experiment/boxes.py).</p>")
    table = _table(["views tried", "target found", "recall", f"recall at {_f(d['weights_recommended_threshold'])}",
                    "box IoU vs truth: median / min",
                    f"detections >= {_f(d['weights_recommended_threshold'])} matching no marker"],
                   [[d["views_tried"], d["views_found"], _f(d["recall"]), _f(d["recall_at_recommended_threshold"]),
                     f"{_f(d['box_iou_median'])} / {_f(d['box_iou_min'])}",
                     d["false_positives_at_recommended_threshold"]]])
    missed = ""
    if d["missed"]:
        missed = "<p>Missed views (invalid observations):</p>" + _table(
            ["repeat", "view", "why"], [[m["repeat"], m["view"], m["reason"]] for m in d["missed"]])
    return head + table + missed


def write_report(summary: dict, folder: Path, command: str = "") -> Path:
    """Write ``summary.json``, ``histogram.png`` and ``report.html`` into ``folder``."""
    folder = Path(folder)
    write_json_atomic(folder / "summary.json", summary)
    histogram(summary, folder / "histogram.png")
    r, p = summary["result"], summary["paper"]
    parts = [f"<h1>3-D photogrammetric experiment — {html.escape(summary['experiment'])}</h1>",
             f"<p class=cmd>{html.escape(command)}</p>",
             f"<p><b>{html.escape(headline(summary))}</b></p>",
             _table(["", "n distances", "median |e| (mm/m)", "IQR low", "IQR high", "U95 k=2 (mm/m)"],
                    [["simulation (95 % bootstrap interval)", r["n"], _ci(r, "median"), _ci(r, "iqr_low"),
                      _ci(r, "iqr_high"), _ci(r, "u95")],
                     [f"paper §5.3 ({p['repeats']} repeats)", p["n_distances"], p["median"], p["iqr_low"],
                      p["iqr_high"], p["u95"]]]),
             "<img src='histogram.png' alt='histogram of distance errors'>",
             "<h2>Error budget</h2><p>Same renders, measurements and views (those whose refined fit was "
             "accepted; the last two rows: every view); only the error sources switched on differ. Shares: "
             "each source's mean square over the sum of the three (independent sources add in mean square).</p>"]
    sh = summary["shares"]
    share_of = {"perfect_poses": "centres", "tracker_only": "tracker", "eye_hand_only": "eye_hand"}
    rows = []
    for key, label in BUDGET_ROWS:
        s = summary["budget"][key]
        frac = sh["fraction_of_sum"].get(share_of.get(key, ""), None)
        share = "" if frac is None else ("n/a" if not math.isfinite(frac) else f"{100 * frac:.0f} %")
        rows.append([label, s["n"], _ci(s, "median"), _f(s["rms"]), _ci(s, "u95"), _f(s["marker_error_mm"]["median"]),
                     share, "/".join(map(str, s["markers_triangulated"]))])
    parts.append(_table(["configuration", "n", "median |e| (mm/m)", "RMS (mm/m)", "U95 (mm/m)",
                         "median 3-D marker error (mm)", "share",
                         "markers triangulated per repeat"], rows))
    parts.append(f"<p>Sum of the three mean squares / the full one: {_f(sh['sum_over_full'])}.</p>")
    c2 = summary["centres_2d"]
    parts.append("<h2>2-D centres</h2>" + _table(
        ["refiner", "views accepted", "bias (px)", "RMS (px)", "median (px)", "p95 (px)"],
        [[f"{summary['measurement']['method']}/{summary['measurement']['image']}"
          f"{' + view' if summary['measurement']['use_view'] else ''}",
          f"{c2['n']}/{c2['n_views']}", ", ".join(_f(v) for v in c2.get("bias_px", [])), _f(c2.get("rms_px")),
          _f(c2.get("median_px")), _f(c2.get("p95_px"))]]))
    parts.append(_boxes_section(summary))
    if summary["refiners"]:
        rows = []
        for name, e in summary["refiners"].items():
            c = e["centres_2d"]
            rows.append([name, f"{c['n']}/{c['n_views']}", _f(c.get("rms_px")), _ci(e["perfect_poses"], "median"),
                         _ci(e["full"], "median"), _f(e["full"]["u95"])])
        parts.append("<h2>Refiners compared</h2>" + _table(
            ["method/image", "views accepted", "2-D RMS (px)", "centres only: median (mm/m)", "full: median (mm/m)",
             "full: U95 (mm/m)"], rows))
    parts.append(f"<h2>Markers</h2><p>Reprojection RMS: {_f(summary['reprojection_rms_px'])} px.</p>")
    parts.append(_table(["marker", "exact (mm)", "triangulated (repeats)", "mean 3-D error (mm)",
                         "formal sigma (mm)"],
                        [[m["marker"], ", ".join(f"{v:.1f}" for v in m["exact_mm"]), m["triangulated"],
                          _f(m["error_mm_mean"]), ", ".join(_f(v) for v in m["sigma_mm_formal"])]
                         for m in summary["per_marker"]]))
    if summary["failures"]:
        parts.append("<h2>Not triangulated</h2>" + _table(
            ["repeat", "marker", "why"], [[f["repeat"], f["marker"], f["reason"]] for f in summary["failures"]]))
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse;"
             "margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;font-size:13px}.cmd{font-family:monospace}")
    page = folder / "report.html"
    page.write_text(f"<!doctype html><html><head><meta charset='utf-8'><title>moldsim experiment</title>"
                    f"<style>{style}</style></head><body>{''.join(parts)}</body></html>")
    return page
