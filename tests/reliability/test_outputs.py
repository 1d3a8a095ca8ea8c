"""detect, refine, score, polar: an unusable --out is refused before any work, and a
failed write (a full disk) leaves nothing half-written."""

from __future__ import annotations

import errno
import json
import os
import pathlib

import cv2
import numpy as np
import pytest
import yaml
from reliability_helpers import one_error_line, run_cli

CAMERA = {"name": "tiny", "sensor": "test", "width_px": 64, "height_px": 48, "pixel_pitch_mm": 0.00345,
          "bit_depth": 12, "mosaic_layout": [[90, 45], [135, 0]], "black_level_dn": 0}
POLAR_FILES = {"s0.exr", "s1.exr", "s2.exr", "dolp.exr", "aolp.exr", "s0.png", "dolp.png", "aolp.png",
               "aolp_dolp_hsv.png", "run_args.json"}


@pytest.fixture
def inputs(tmp_path):
    """A 64x48 12-bit capture with its camera, a boxes file, a model file (never loaded),
    a tiny ground truth and its detections."""
    d = tmp_path / "in"
    d.mkdir()
    raw = np.random.default_rng(1).integers(100, 4000, (48, 64)).astype(np.uint16)
    cv2.imwrite(str(d / "raw.png"), raw)
    (d / "camera.yaml").write_text(yaml.safe_dump(CAMERA))
    (d / "boxes.json").write_text(json.dumps([[4, 4, 20, 16]]))
    (d / "model.pt").write_bytes(b"not a checkpoint")
    ds = d / "dataset"
    ds.mkdir()
    ann = {"id": 1, "image_id": 0, "category_id": 1, "bbox": [4, 4, 16, 12], "area": 192, "iscrowd": 0,
           "keypoints": [12, 10, 2], "num_keypoints": 1, "visible_fraction": 1.0}
    coco = {"images": [{"id": 0, "file_name": "samples/000000/raw.png", "width": 32, "height": 24}],
            "annotations": [ann], "categories": [{"id": 1, "name": "cross", "keypoints": ["centre"], "skeleton": []}]}
    (ds / "annotations.json").write_text(json.dumps(coco))
    (d / "dets.json").write_text(json.dumps([{"image_id": 0, "category_id": 1, "bbox": [4, 4, 16, 12], "score": 0.9,
                                              "keypoints": [12.1, 10, 2]}]))
    return d


def _commands(d, out):
    return {
        "detect": ["detect", d / "model.pt", d / "raw.png", "--out", out / "dets.json"],
        "refine": ["refine", d / "raw.png", "--boxes", d / "boxes.json", "--camera", d / "camera.yaml",
                   "--out", out / "fits.json"],
        "score": ["score", d / "dataset", d / "dets.json", "--out", out],
        "polar": ["polar", d / "raw.png", "--camera", d / "camera.yaml", "--out", out],
    }


def _tree(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


@pytest.mark.parametrize("cmd", ["detect", "refine", "score", "polar"])
def test_out_under_a_file_is_refused_before_any_work(cmd, inputs, tmp_path):
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    before = _tree(tmp_path)
    one_error_line(run_cli(*_commands(inputs, blocker / "sub")[cmd]), "cannot write", str(blocker))
    assert _tree(tmp_path) == before  # nothing created, and the model was never loaded (its error would show)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
@pytest.mark.parametrize("cmd", ["detect", "refine", "score", "polar"])
def test_read_only_out_is_refused(cmd, inputs, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        one_error_line(run_cli(*_commands(inputs, ro / "sub")[cmd]), "cannot write")
        assert not any(ro.iterdir())
    finally:
        ro.chmod(0o700)


def _invoke(args):
    from click.testing import CliRunner

    from moldsim.cli import main

    return CliRunner().invoke(main, [str(a) for a in args])


def _one_line(r, *needles):
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.output, r.output
    for n in needles:
        assert n in lines[0], (n, lines[0])


def _enospc(path):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))


def test_polar_writes_all_or_nothing(inputs, tmp_path, monkeypatch):
    import moldsim.commands.polar as polar

    out = tmp_path / "polar"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    real, calls = polar.write_float_image, []

    def full_disk_on_third(path, image, fmt):
        calls.append(path)
        if len(calls) == 3:
            pathlib.Path(path).write_bytes(b"half an EXR")
            _enospc(path)
        real(path, image, fmt)

    monkeypatch.setattr(polar, "write_float_image", full_disk_on_third)
    _one_line(_invoke(_commands(inputs, out)["polar"]), str(out), "No space left on device")
    assert _tree(out) == ["keep.txt"]  # no s0.exr, no half s2.exr, no staging folder
    monkeypatch.setattr(polar, "write_float_image", real)
    r = _invoke(_commands(inputs, out)["polar"])
    assert r.exit_code == 0, r.output
    assert set(_tree(out)) == POLAR_FILES | {"keep.txt"}


def test_score_report_on_a_full_disk_leaves_no_report(inputs, tmp_path, monkeypatch):
    import validation.report as report

    def full_disk(rows, path, columns=None):
        pathlib.Path(path).write_text("run,image_id\n1,")
        _enospc(path)

    monkeypatch.setattr(report, "write_csv", full_disk)
    out = tmp_path / "report"
    _one_line(_invoke(_commands(inputs, out)["score"]), str(out), "No space left on device")
    assert not out.exists()


def test_refine_output_on_a_full_disk_is_not_half_written(inputs, tmp_path, monkeypatch):
    real = pathlib.Path.write_text

    def half_then_full(self, text, *a, **kw):
        real(self, text[: len(text) // 2], *a, **kw)
        _enospc(self)

    out = tmp_path / "fits"
    out.mkdir()
    monkeypatch.setattr(pathlib.Path, "write_text", half_then_full)
    _one_line(_invoke(_commands(inputs, out)["refine"]), "fits.json", "No space left on device")
    monkeypatch.setattr(pathlib.Path, "write_text", real)
    assert _tree(out) == []  # neither fits.json nor its temporary file
