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


#: two points (S0, DoLP) on one dataset: the resume tests' sweep
TWO_POINTS = TINY.replace("  - key: pose.distance_mm\n    values: [500, 600]\n", "")


def _sweep(spec, out):
    return CliRunner().invoke(main, ["sweep", str(spec), "--out", str(out), "--no-progress"])


@pytest.mark.render
def test_an_unreadable_point_is_redone_with_a_warning(tmp_path, renderer):
    """A point whose summary.json was half written (or whose point.json is garbage) is redone,
    with one warning naming its folder, not a traceback; the rows are the first run's."""
    spec = tmp_path / "two.yaml"
    spec.write_text(TWO_POINTS)
    out = tmp_path / "sweep"
    assert _sweep(spec, out).exit_code == 0
    rows = json.loads((out / "sweep.json").read_text())["points"]
    s0 = out / "points" / "000" / "summary.json"
    s0.write_text(s0.read_text()[:40])
    (out / "points" / "001" / "point.json").write_text("[1, 2")
    res = _sweep(spec, out)
    assert res.exit_code == 0, res.output
    for k in ("000", "001"):
        assert f"{out / 'points' / k}: cannot read its point.json / summary.json" in res.output, res.output
    assert "Traceback" not in res.output
    assert json.loads((out / "sweep.json").read_text())["points"] == rows


@pytest.mark.render
def test_a_point_redone_for_new_settings_never_keeps_the_old_summary(tmp_path, renderer, monkeypatch):
    """The sweep file changed (a tolerance), and the run that redoes its points dies as it writes
    a point's summary.json: the point's old summary is gone, so the next run redoes the point
    instead of taking the old settings' summary beside the new point.json."""
    import validation.sweep as sweep_mod

    spec = tmp_path / "two.yaml"
    spec.write_text(TWO_POINTS)
    out = tmp_path / "sweep"
    assert _sweep(spec, out).exit_code == 0
    spec.write_text(TWO_POINTS.replace("frames: all}", "frames: all, tolerance_px: 0.25}"))
    real = sweep_mod.write_json_atomic

    def dies_on_the_summary(path, obj, indent=1):
        if path.name == "summary.json":
            raise KeyboardInterrupt  # as a Ctrl-C (or a SIGKILL) there would
        real(path, obj, indent)

    monkeypatch.setattr(sweep_mod, "write_json_atomic", dies_on_the_summary)
    assert _sweep(spec, out).exit_code == 130
    point = out / "points" / "000"
    assert json.loads((point / "point.json").read_text())["settings"]["analysis"]["tolerance_px"] == 0.25
    assert not (point / "summary.json").exists()  # the 0.5-px summary was dropped before the redo began
    monkeypatch.setattr(sweep_mod, "write_json_atomic", real)
    assert _sweep(spec, out).exit_code == 0
    assert all(json.loads((out / "points" / k / "summary.json").read_text())["tolerance_px"] == 0.25
               for k in ("000", "001"))
