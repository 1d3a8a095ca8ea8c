"""``moldsim experiment`` end to end on the tiny CI configuration (one render per view at
1/8 resolution, 2 spp): report files, the error budget's exact row, markers that cannot
be triangulated listed with the exit status, resume after a lost view, bad input."""

from __future__ import annotations

import html
import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from moldsim.cli import main

TINY = Path(__file__).resolve().parents[1] / "data" / "experiment_tiny.yaml"


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, renderer):
    out = tmp_path_factory.mktemp("exp") / "report"
    res = CliRunner().invoke(main, ["experiment", str(TINY), "--out", str(out), "--no-progress"])
    return out, res


def test_report_and_exact_budget_row(tiny_run):
    out, res = tiny_run
    assert res.exit_code in (0, 3), res.output
    s = json.loads((out / "summary.json").read_text())
    n_pairs = 3  # the three markers are >= 500 mm apart pairwise
    assert s["pairs_scored_per_repeat"] == n_pairs
    both = s["budget"]["both_all_views"]
    assert both["n"] == 2 * n_pairs and both["max_abs"] < 1e-9  # exact centres and poses: numerical precision
    tracker = s["budget"]["perfect_centres_all_views"]
    assert tracker["n"] == 2 * n_pairs and tracker["max_abs"] > 1e-4
    for name in ("report.html", "histogram.png", "run_args.json"):
        assert (out / name).is_file()
    page = (out / "report.html").read_text()
    assert "Error budget" in page and "0.17" in page


def test_failures_are_listed_and_set_the_exit_status(tiny_run):
    out, res = tiny_run
    s = json.loads((out / "summary.json").read_text())
    not_ok = [(r["repeat"], k) for r in s["repeat_results"] for k, st in enumerate(r["status"]) if st != "ok"]
    assert sorted((f["repeat"], f["marker"]) for f in s["failures"]) == sorted(not_ok)
    assert (res.exit_code == 3) == bool(not_ok)
    for f in s["failures"]:
        assert f"marker {f['marker']} (repeat {f['repeat']}) not triangulated" in res.output
        assert html.escape(f["reason"]) in (out / "report.html").read_text()
    # every marker of every repeat has a row (listed, not dropped)
    assert all(len(r["status"]) == 3 for r in s["repeat_results"]) and len(s["per_marker"]) == 3


def test_a_lost_view_is_rendered_again_and_the_summary_is_the_same(tiny_run):
    out, _ = tiny_run
    before = (out / "summary.json").read_bytes()
    kept = out / "views" / "0001" / "mean_e.npy"
    stamp = kept.stat().st_mtime_ns
    shutil.rmtree(out / "views" / "0004")
    (out / "measure" / "r00_model_dolp_view_f1.json").unlink()
    res = CliRunner().invoke(main, ["experiment", str(TINY), "--out", str(out), "--no-progress"])
    assert res.exit_code in (0, 3), res.output
    assert (out / "views" / "0004" / "mean_e.npy").is_file()
    assert kept.stat().st_mtime_ns == stamp  # the other views came from the cache
    assert (out / "summary.json").read_bytes() == before  # same seed, same bytes


@pytest.mark.parametrize("setting, message", [
    ("crop_px=[101, 64]", "crop_px: must be two even sizes"),
    ("part.markers.0.position_mm=[900, 0]", "part: markers.0.position_mm: (900, 0) is off the"),
    ("views.spread=3", "views.spread: unknown key"),
    ("view_scene.render.spp=0", "render.spp"),
])
def test_bad_input_is_one_line_and_status_2(tmp_path, setting, message):
    out = tmp_path / "r"
    res = CliRunner().invoke(main, ["experiment", str(TINY), "--out", str(out), "--set", setting])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and message in lines[0] and str(TINY) in lines[0], res.output
    assert not out.exists()


def test_a_bad_boxes_value_is_one_line_and_status_2(tmp_path):
    out = tmp_path / "r"
    res = CliRunner().invoke(main, ["experiment", str(TINY), "--out", str(out), "--box-source", "guess"])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--box-source: 'guess' is not one of: detector, truth" in lines[0], res.output
    assert not out.exists()


def _run_on_the_same_views(tiny_run, tmp_path, *args):
    """The experiment again on a copy of the fixture's renders (measurements redone)."""
    out = tmp_path / "again"
    out.mkdir()
    shutil.copytree(tiny_run[0] / "views", out / "views")
    res = CliRunner().invoke(main, ["experiment", str(TINY), "--out", str(out), "--no-progress", *args])
    assert res.exit_code in (0, 3), res.output
    return out, res


def test_truth_boxes_give_the_files_default_byte_for_byte(tiny_run, tmp_path):
    out, _ = _run_on_the_same_views(tiny_run, tmp_path, "--box-source", "truth")
    assert (out / "summary.json").read_bytes() == (tiny_run[0] / "summary.json").read_bytes()


def test_detector_boxes_run_end_to_end_and_are_recorded(tiny_run, tmp_path):
    import hashlib

    from detector.fast.pipeline import SHIPPED_WEIGHTS

    out, res = _run_on_the_same_views(tiny_run, tmp_path, "--box-source", "detector")
    s = json.loads((out / "summary.json").read_text())
    assert s["measurement"]["boxes"] == "detector" and s["markers"] == 3 and len(s["per_marker"]) == 3
    d = s["detector"]
    assert d["sha256"] == hashlib.sha256(SHIPPED_WEIGHTS.read_bytes()).hexdigest()
    # the views tried are those the truth run measured (visible enough), every repeat
    truth = [json.loads(p.read_text())["views"] for p in sorted((tiny_run[0] / "measure").glob("r*.json"))]
    tried = sum(1 for rows in truth for r in rows if not r["reason"].startswith("marker not in view"))
    assert d["views_tried"] == tried and d["views_found"] + len(d["missed"]) == tried
    assert s["centres_2d"]["n"] <= d["views_found"]  # a fit needs a box
    for m in d["missed"]:  # a missed view is an invalid observation with its reason, in the report
        assert m["reason"].startswith("detector found no box at the marker")
    page = (out / "report.html").read_text()
    assert d["sha256"][:12] in page and all(html.escape(m["reason"]) in page for m in d["missed"])
    assert json.loads((out / "run_args.json").read_text())[-1]["args"]["boxes"] == "detector"
    assert (res.exit_code == 3) == bool(s["failures"])


@pytest.mark.parametrize("damage", ["a flipped byte", "truncated"])
def test_a_damaged_render_is_rendered_again_not_measured(damage, tiny_run, tmp_path):
    """A cached view whose mean_e.npy no longer matches the sha256 its view.json recorded
    is rendered again (one warning naming it), never measured: the same seed renders the
    same bytes, so the summary is the undamaged run's, byte for byte."""
    out = tmp_path / "again"
    out.mkdir()
    shutil.copytree(tiny_run[0] / "views", out / "views")
    f = out / "views" / "0002" / "mean_e.npy"
    good = f.read_bytes()
    data = bytearray(good)
    if damage == "truncated":
        del data[len(data) // 2:]
    else:
        data[len(data) // 2] ^= 0x10  # a pixel's value: np.load reads it without complaint
    f.write_bytes(bytes(data))
    res = CliRunner().invoke(main, ["experiment", str(TINY), "--out", str(out), "--no-progress"])
    assert res.exit_code in (0, 3), res.output
    assert f"{f}: does not match the sha256 in view.json (truncated or altered); rendering the view again" \
        in res.output, res.output
    assert f.read_bytes() == good
    assert (out / "summary.json").read_bytes() == (tiny_run[0] / "summary.json").read_bytes()


def test_a_view_cached_before_its_hash_was_kept_is_adopted(tiny_run, tmp_path):
    """A view.json without mean_e_sha256 (views rendered before it was recorded): the render
    is kept, not redone, and its hash is recorded from then on."""
    import hashlib

    out = tmp_path / "again"
    out.mkdir()
    shutil.copytree(tiny_run[0] / "views", out / "views")
    view = out / "views" / "0003" / "view.json"
    meta = json.loads(view.read_text())
    recorded = meta.pop("mean_e_sha256")
    view.write_text(json.dumps(meta))
    f = out / "views" / "0003" / "mean_e.npy"
    stamp = f.stat().st_mtime_ns
    res = CliRunner().invoke(main, ["experiment", str(TINY), "--out", str(out), "--no-progress"])
    assert res.exit_code in (0, 3), res.output
    assert f.stat().st_mtime_ns == stamp and "rendering the view again" not in res.output
    assert json.loads(view.read_text())["mean_e_sha256"] == recorded == hashlib.sha256(f.read_bytes()).hexdigest()
    assert (out / "summary.json").read_bytes() == (tiny_run[0] / "summary.json").read_bytes()


def test_a_killed_runs_half_written_view_is_removed_and_a_live_ones_kept(tiny_run, tmp_path):
    """The hidden folder a view is written in (``.NNNN.tmp-PID``) stays when its run is
    killed: the next run removes it where no process PID exists, and keeps it where one
    does (another run may be writing it: no lock guards an experiment's folder)."""
    import os
    import subprocess
    import sys

    out = tmp_path / "again"
    out.mkdir()
    shutil.copytree(tiny_run[0] / "views", out / "views")
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = out / "views" / f".0002.tmp-{int(gone.stdout)}"  # a process that has ended
    live = out / "views" / f".0003.tmp-{os.getpid()}"
    for d in (dead, live):
        d.mkdir()
        (d / "mean_e.npy").write_bytes(b"half a render")
    res = CliRunner().invoke(main, ["experiment", str(TINY), "--out", str(out), "--no-progress"])
    assert res.exit_code in (0, 3), res.output
    assert not dead.exists() and (live / "mean_e.npy").read_bytes() == b"half a render"
    assert (out / "summary.json").read_bytes() == (tiny_run[0] / "summary.json").read_bytes()
