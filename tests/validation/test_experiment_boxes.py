"""The experiment's boxes and view cache without rendering: matching a detection to the
view's target marker, and a cached view reused when only the sensor's noise model changed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from moldsim.errors import MoldsimError
from validation.experiment.boxes import grid_ratio, iou, match
from validation.experiment.config import load_experiment
from validation.experiment.views import plan_views, render_view, view_scene

TINY = Path(__file__).resolve().parents[1] / "data" / "experiment_tiny.yaml"


def test_iou_of_known_boxes():
    assert iou([0, 0, 10, 10], [0, 0, 10, 10]) == 1.0
    assert iou([0, 0, 10, 10], [5, 0, 10, 10]) == pytest.approx(50 / 150)
    assert iou([0, 0, 10, 10], [20, 20, 5, 5]) == 0.0


def test_the_targets_box_is_the_nearest_cross_box_containing_its_centre():
    dets = [{"class": "cross", "bbox": [0, 0, 40, 40], "score": 0.9},     # contains (30, 30), centre 14 px off
            {"class": "cross", "bbox": [20, 20, 20, 20], "score": 0.3},   # contains it, centre 0 px off
            {"class": "dot", "bbox": [28, 28, 4, 4], "score": 0.99},      # a dot: never the cross's box
            {"class": "cross", "bbox": [100, 100, 30, 30], "score": 0.95}]
    assert match(dets, (30, 30), 0.0)["bbox"] == [20, 20, 20, 20]
    assert match(dets, (45, 30), 0.0) is None  # outside every cross box
    assert match(dets, (45, 30), 5.0)["bbox"] == [20, 20, 20, 20]  # inside once grown by the margin
    assert match([d for d in dets if d["class"] == "dot"], (30, 30), 0.0) is None


def test_grid_ratio_of_the_cameras():
    assert grid_ratio(0.00345) == pytest.approx(4.0)  # a full-resolution IMX253: 4 per-angle px per grid px
    assert grid_ratio(0.00345 * 8) == pytest.approx(0.5)  # the tiny CI render (1/8 scale): upsampled 2x


def _fake_cached_view(tmp_path, edit) -> tuple:
    """A cached view folder whose view.json holds the current scene after ``edit``."""
    exp = load_experiment(TINY)
    plan = plan_views(exp)[0]
    scene = json.loads(view_scene(exp, plan).model_dump_json())
    edit(scene)
    folder = tmp_path / "views" / f"{plan.index:04d}"
    folder.mkdir(parents=True)
    np.save(folder / "mean_e.npy", np.ones((4, 4), dtype=np.float32))
    (folder / "view.json").write_text(json.dumps({"key": "older", "scene": scene, "sensor": scene["sensor"]}))
    return exp, plan, folder


def test_a_view_differing_only_in_noise_model_and_null_options_is_reused(tmp_path):
    def older(scene):  # a black level of 0 DN, and no panel.reference_albedo field (added to the schema later)
        scene["sensor"]["black_level_dn"] = 0.0
        scene["panel"].pop("reference_albedo", None)

    exp, plan, folder = _fake_cached_view(tmp_path, older)
    counts = {}
    assert render_view(exp, plan, tmp_path / "views", counts) == folder
    assert counts == {"updated": 1}
    meta = json.loads((folder / "view.json").read_text())
    current = view_scene(exp, plan).sensor.black_level_dn
    assert meta["sensor"]["black_level_dn"] == current != 0.0  # the measurement now draws today's noise model
    assert render_view(exp, plan, tmp_path / "views", counts) == folder and counts == {"updated": 1, "cached": 1}


def test_a_view_with_another_render_is_refused(tmp_path):
    def brighter(scene):  # the exposure is in the expected electrons: another render
        scene["sensor"]["exposure_ms"] *= 2

    exp, plan, _ = _fake_cached_view(tmp_path, brighter)
    with pytest.raises(MoldsimError, match="rendered from another configuration"):
        render_view(exp, plan, tmp_path / "views")
