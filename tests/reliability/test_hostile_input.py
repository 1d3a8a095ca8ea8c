"""Hostile or impossible input: one line naming the file and the field, exit status 2,
no traceback, nothing written; refused at load time, quickly."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import yaml
from reliability_helpers import TINY, one_error_line, run_cli

BOMB = "\n".join(["a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
                 + [f"{c}: &{c} [{', '.join([f'*{p}'] * 9)}]" for p, c in zip("abcdefgh", "bcdefghi")])


def _scene(tmp_path, tree, name="scene.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(tree))
    return p


def _generate_refused(tmp_path, scene, *needles, extra=()):
    out = tmp_path / "never"
    line = one_error_line(run_cli("generate", scene, "--out", out, "--count", 1, *extra), *needles)
    assert not out.exists()  # no manifest, no annotations, no empty samples/
    return line


def test_non_utf8_scene_and_camera_files(tmp_path):
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes("name: caf\xe9\n".encode("latin-1"))
    _generate_refused(tmp_path, bad, str(bad), "not UTF-8")
    raw = tmp_path / "raw.png"
    import cv2

    cv2.imwrite(str(raw), np.zeros((48, 64), np.uint16))
    one_error_line(run_cli("polar", raw, "--camera", bad, "--out", tmp_path / "p"), str(bad), "not UTF-8")
    assert not (tmp_path / "p").exists()


@pytest.mark.parametrize("item, needle", [("render.spp.x=3", "render.spp"), ("panel.size_mm.5=3", "panel.size_mm"),
                                          ("panel.size_mm.x=3", "panel.size_mm")])
def test_set_through_a_value_or_past_a_list(item, needle, tmp_path):
    scene = _scene(tmp_path, {**TINY, "panel": {"size_mm": [400, 300]}})
    _generate_refused(tmp_path, scene, f"--set {item.split('=')[0]}", needle, extra=("--set", item))


@pytest.mark.parametrize("tree, needle", [
    ({"markers": {"random": {"count": 50, "min_spacing_mm": 100}}}, "markers.random.count"),
    ({"markers": {"random": {"margin_mm": 200}}}, "markers.random.margin_mm"),
    ({"markers": {"geometry": {"size_mm": 199, "bar_width_mm": 2}}, "panel": {"size_mm": [150, 150]}},
     "markers.geometry.size_mm"),
    ({"markers": {"layout": "explicit", "explicit": [{"position_mm": [300, 0]}]}}, "markers.explicit.0.position_mm"),
    ({"sensor": {"black_level_dn": 5000}}, "sensor.black_level_dn"),
    ({"camera": {"sensor": {"bit_depth": 8}}, "sensor": {"black_level_dn": 255}}, "sensor.black_level_dn"),
])
def test_impossible_scene_is_refused_at_load(tree, needle, tmp_path):
    line = _generate_refused(tmp_path, _scene(tmp_path, tree), needle)
    assert "<root>" not in line


def test_the_layout_limit_is_one_random_placement_reaches():
    """At the refused count's limit, dart throwing places every marker (10 layouts), so
    the load-time check refuses only what cannot be placed reliably."""
    from simgen.instance import random_layout
    from simgen.schema import Scene

    tree = {"markers": {"random": {"count": 1, "min_spacing_mm": 60, "margin_mm": 10}}}
    most = Scene.model_validate(tree).markers.random.max_count((400.0, 300.0))
    tree["markers"]["random"]["count"] = most
    scene = Scene.model_validate(tree)
    for seed in range(10):
        assert len(random_layout(scene, np.random.default_rng(seed))) == most
    tree["markers"]["random"]["count"] = most + 1
    with pytest.raises(ValueError, match="do not fit"):
        Scene.model_validate(tree)


def test_black_level_above_the_camera_range(tmp_path):
    cam = {"name": "c", "sensor": "s", "width_px": 64, "height_px": 48, "pixel_pitch_mm": 0.00345, "bit_depth": 8,
           "mosaic_layout": [[90, 45], [135, 0]], "black_level_dn": 300}
    (tmp_path / "cam.yaml").write_text(yaml.safe_dump(cam))
    import cv2

    cv2.imwrite(str(tmp_path / "raw.png"), np.zeros((48, 64), np.uint8))
    one_error_line(run_cli("polar", tmp_path / "raw.png", "--camera", tmp_path / "cam.yaml", "--out", tmp_path / "p"),
                   "cam.yaml", "black_level_dn")


def test_empty_scene_says_every_field_is_a_default(tmp_path):
    from simgen.scenario import load_scenario

    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.warns(UserWarning, match="every field"):
        load_scenario(empty)
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "x").write_text("x")  # so that generate stops (one line) before rendering 66 s of defaults
    r = run_cli("generate", empty, "--out", busy)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert any(ln.startswith("moldsim: warning: ") and "every field" in ln and str(empty) in ln
               for ln in r.stderr.splitlines()), r.stderr


@pytest.mark.parametrize("text", [BOMB, "a: &a [*a]"], ids=["billion laughs", "recursive alias"])
def test_yaml_bomb_is_refused_quickly(text, tmp_path):
    from moldsim.errors import ConfigError
    from simgen.scenario import load_scenario, parse_overrides

    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(text)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match="refused"):
        load_scenario(bomb)
    with pytest.raises(ConfigError, match="refused"):
        parse_overrides([f"render={{{text.replace(chr(10), ', ')}}}"])
    assert time.perf_counter() - t0 < 2.0
    _generate_refused(tmp_path, bomb, str(bomb), "refused")


def _score(tmp_path, coco, dets):
    ds = tmp_path / "ds"
    ds.mkdir(exist_ok=True)
    (ds / "annotations.json").write_text(json.dumps(coco))
    (tmp_path / "dets.json").write_text(json.dumps(dets))
    out = tmp_path / "report"
    r = run_cli("score", ds, tmp_path / "dets.json", "--out", out)
    return r, out


def _coco(**ann):
    a = {"id": 1, "image_id": 0, "category_id": 1, "bbox": [4, 4, 16, 12], "area": 192, "iscrowd": 0,
         "keypoints": [12, 10, 2], "num_keypoints": 1, "visible_fraction": 1.0, **ann}
    return {"images": [{"id": 0, "file_name": "samples/000000/raw.png", "width": 32, "height": 24}],
            "annotations": [a], "categories": [{"id": 1, "name": "cross", "keypoints": ["centre"], "skeleton": []}]}


DET = {"image_id": 0, "category_id": 1, "bbox": [4, 4, 16, 12], "score": 0.9, "keypoints": [12.1, 10, 2]}


@pytest.mark.parametrize("coco, dets, needles", [
    (_coco(image_id="0"), [DET], ("annotations.json", "annotations[0].image_id")),
    (_coco(keypoints=[1e308, 10, 2]), [DET], ("annotations.json", "annotations[0].keypoints")),
    (_coco(), [{**DET, "image_id": "0"}], ("dets.json", "[0].image_id")),
    (_coco(), [{**DET, "keypoints": [1e308, 10, 2]}], ("dets.json", "[0].keypoints")),
], ids=["string image_id", "keypoint 1e308", "detection string image_id", "detection keypoint 1e308"])
def test_score_validates_its_inputs_before_writing(coco, dets, needles, tmp_path):
    r, out = _score(tmp_path, coco, dets)
    one_error_line(r, *needles)
    assert not out.exists()


def test_score_of_valid_input_still_works(tmp_path):
    """The checks above refuse only bad input: the same files, well formed, are scored."""
    r, out = _score(tmp_path, _coco(), [DET])
    assert r.returncode == 0, r.stderr
    assert (out / "summary.json").is_file() and (out / "report.html").is_file()
    assert not list(out.glob(".staging-*"))
