"""The report files and the ``moldsim score`` command on a synthetic ground truth."""

from __future__ import annotations

import json
import re

from click.testing import CliRunner

from moldsim.cli import main
from validation.report import write_report
from validation.score import score

REQUIRED_SUMMARY_KEYS = ("bias_x", "bias_y", "rms", "median", "p95", "detection_rate", "map50",
                         "false_positives_per_image", "n_markers", "tolerance_px")


def test_report_is_complete_and_self_contained(tmp_path, ground_truth, detections, rng):
    for d in detections:
        d["keypoints"][0] += rng.normal(0.1, 0.2)
        d["keypoints"][1] += rng.normal(0.0, 0.2)
    page = write_report(score(ground_truth, detections), tmp_path / "report")
    folder = page.parent
    summary = json.loads((folder / "summary.json").read_text())
    assert all(k in summary for k in REQUIRED_SUMMARY_KEYS)
    for name in ("markers.csv", "false_positives.csv", "breakdowns.json", "breakdown_distance_mm.csv",
                 "plots/error_scatter.png", "plots/bias_quiver.png", "plots/error_vs_distance_mm.png"):
        assert (folder / name).stat().st_size > 0, name
    html = page.read_text()
    images = re.findall(r"<img [^>]*src='([^']*)'", html)
    assert len(images) >= 5 and all(src.startswith("data:image/png;base64,") for src in images)
    assert not re.search(r"(src|href)=['\"](?!data:)", html)  # nothing outside the page
    assert (folder / "markers.csv").read_text().count("\n") == len(ground_truth["annotations"]) + 1


def test_score_command_writes_the_summary_and_its_arguments(tmp_path, dataset_dir, detections):
    dets = tmp_path / "dets.json"
    dets.write_text(json.dumps(detections))
    out = tmp_path / "report"
    res = CliRunner().invoke(main, ["score", str(dataset_dir), str(dets), "--out", str(out), "--tolerance", "0.25"])
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["detection_rate"] == 1.0 and summary["tolerance_px"] == 0.25
    runs = json.loads((out / "run_args.json").read_text())
    assert runs[-1]["command"] == "score" and runs[-1]["args"]["tolerance_px"] == 0.25
    assert "accurate-centre rate 1.000" in res.output


def test_score_command_bad_detections_is_one_line_naming_the_field(tmp_path, dataset_dir, detections):
    detections[2]["bbox"] = [1, 2, 3]
    dets = tmp_path / "dets.json"
    dets.write_text(json.dumps(detections))
    res = CliRunner().invoke(main, ["score", str(dataset_dir), str(dets), "--out", str(tmp_path / "r")])
    assert res.exit_code == 2
    assert res.output.strip().count("\n") == 0 and f"{dets}: [2].bbox:" in res.output
    res = CliRunner().invoke(main, ["score", str(dataset_dir), "--out", str(tmp_path / "r")])
    assert res.exit_code == 2 and "--image IMAGE" in res.output
