"""``moldsim sweep`` end to end on a tiny rendered dataset, and sweep-file checking."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from moldsim.cli import main
from moldsim.errors import ConfigError
from validation.sweep import load_sweep

REPO = Path(__file__).resolve().parents[2]

TINY = f"""
name: tiny
base: {REPO / 'scenes' / 'default.yaml'}
set:
  render.resolution_scale: 0.0625
  render.spp: 2
  render.marker_spp: 4
  markers.random.count: 2
  markers.random.region_mm: [120, 90]
  pose.tilt_deg: 0
  sensor.burst: 2
parameters:
  - key: pose.distance_mm
    values: [500, 600]
  - key: analysis.image
    values: [s0, dolp]
combine: grid
samples: 1
seed: 3
analysis: {{method: model, frames: all}}
"""


@pytest.mark.render
def test_sweep_generates_scores_plots_and_resumes(tmp_path, renderer):
    spec = tmp_path / "tiny.yaml"
    spec.write_text(TINY)
    out = tmp_path / "sweep"
    res = CliRunner().invoke(main, ["sweep", str(spec), "--out", str(out), "--no-progress"])
    assert res.exit_code == 0, res.output
    rows = json.loads((out / "sweep.json").read_text())["points"]
    assert [(r["pose.distance_mm"], r["analysis.image"]) for r in rows] == [(500, "s0"), (500, "dolp"),
                                                                            (600, "s0"), (600, "dolp")]
    assert len(list((out / "datasets").iterdir())) == 2  # the analysis parameter shares a scene's dataset
    for r in rows:
        assert r["n_markers"] >= 1 and r["image"] == r["analysis.image"]
        assert 0.0 <= r["detection_rate"] <= 1.0
    coco = json.loads(next((out / "datasets").iterdir()).joinpath("annotations.json").read_text())
    assert {im["distance_mm"] for im in coco["images"]} <= {500, 600}
    for name in ("sweep.csv", "index.html", "plots/detection_rate.png", "plots/rms.png", "run_args.json"):
        assert (out / name).is_file(), name
    kept = [out / "points" / "001" / "summary.json", out / "points" / "001" / "detections.json",
            *sorted((out / "datasets").glob("*/samples/*/raw.png"))]
    stamps = [p.stat().st_mtime_ns for p in kept]
    res = CliRunner().invoke(main, ["sweep", str(spec), "--out", str(out), "--no-progress"])
    assert res.exit_code == 0, res.output
    assert [p.stat().st_mtime_ns for p in kept] == stamps  # finished points and samples are not redone
    assert (out / "sweep.json").read_text().count('"n_markers"') == 4


def test_bad_sweep_file_is_one_line_naming_the_field(tmp_path):
    spec = tmp_path / "bad.yaml"
    spec.write_text(TINY.replace("values: [500, 600]", "values: [500, 5000]"))
    with pytest.raises(ConfigError, match=r"bad.yaml: point .*pose.distance_mm"):
        load_sweep(spec)
    spec.write_text(TINY.replace("analysis: {method: model, frames: all}", "analysis: {method: magic}"))
    with pytest.raises(ConfigError, match=r"bad.yaml: analysis.method"):
        load_sweep(spec)
    spec.write_text(TINY.replace("combine: grid", "combine: zipp"))
    res = CliRunner().invoke(main, ["sweep", str(spec), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "combine" in res.output and res.output.count("\n") == 1


KNOWN = f"""
name: known
base: {REPO / 'scenes' / 'default.yaml'}
parameters:
  - key: analysis.tolerance_px
    values: [0.5, 1.5]
  - key: analysis.image
    values: [s0, dolp]
combine: zip
samples: 5
seed: 7
analysis: {{method: model, frames: all, view: false}}
"""


def test_sweep_rates_on_a_dataset_whose_answer_is_known(tmp_path, monkeypatch):
    """The sweep's refine + score on the analytic dataset (tests/validation/analytic_dataset.py)
    in place of a rendered one: its rates follow from the construction (half the keypoints
    moved 1 px: rate 0.5 at a 0.5 px tolerance, 1 at 1.5 px; every cross accepted)."""
    import numpy as np

    import analytic_dataset as ad
    import simgen.writer
    from validation import stats

    made = []

    def analytic(scenario, count, seed, out, **_):
        if not Path(out).is_dir():
            ad.write_analytic_dataset(Path(out), np.random.default_rng(seed))
        made.append(Path(out))

    monkeypatch.setattr(simgen.writer, "generate_dataset", analytic)
    spec = tmp_path / "known.yaml"
    spec.write_text(KNOWN)
    res = CliRunner().invoke(main, ["sweep", str(spec), "--out", str(tmp_path / "sweep"), "--no-progress"])
    assert res.exit_code == 0, res.output
    rows = json.loads((tmp_path / "sweep" / "sweep.json").read_text())["points"]
    assert len(set(made)) == 1  # the analysis parameters share one dataset
    for r in rows:
        k = ad.N_ACCURATE if r["analysis.tolerance_px"] == 0.5 else ad.N_MARKERS
        rate, low, high = stats.wilson_interval(k, ad.N_MARKERS)
        assert r["n_markers"] == ad.N_MARKERS and r["accepted_rate"] == 1.0, r
        assert r["detection_rate"] == rate and r["detection_rate_ci"] == pytest.approx([low, high]), r
        assert r["image"] == r["analysis.image"] and r["method"] == "model"
