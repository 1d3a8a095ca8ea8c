"""``moldsim paper-tables --table 3`` on a tiny rendered dataset, and Table 3's checks."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from moldsim.cli import main
from validation import paper_tables as pt

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory, renderer):
    from simgen.scenario import load_scenario
    from simgen.writer import generate_dataset

    out = tmp_path_factory.mktemp("tiny") / "ds"
    sc = load_scenario(REPO / "scenes" / "default.yaml", {
        "render.resolution_scale": 0.0625, "render.spp": 2, "render.marker_spp": 4, "markers.random.count": 2, "sensor.burst": 3,
        "markers.random.region_mm": [120, 90], "pose.tilt_deg": 0, "sensor.exposure_ms": 10.0})
    generate_dataset(sc, count=2, seed=5, out=out, progress=False)
    return out


@pytest.mark.render
def test_table3_command_writes_both_methods_beside_the_paper(tmp_path, tiny_dataset):
    out = tmp_path / "paper"
    res = CliRunner().invoke(main, ["paper-tables", "--table", "3", "--dataset", str(tiny_dataset), "--out", str(out),
                                    "--no-progress", "--no-crlb"])
    assert res.exit_code == 0, res.output
    table = json.loads((out / "table3.json").read_text())
    coco = json.loads((tiny_dataset / "annotations.json").read_text())
    assert table["average_frames"] == 3  # the burst is shorter than 10: all frames are averaged
    assert table["n_markers"] == len(coco["annotations"]) > 0
    # the paper's nine images for both methods, then the model's fit on the raw mosaic
    assert [(r["image_type"], r["method"]) for r in table["rows"]] == \
        [(i, m) for m in ("hough", "model") for i in pt.TABLE3_IMAGES] + [("mosaic", "model")]
    for r in table["rows"]:
        assert (r["paper_average"], r["paper_single"]) == pt.PAPER_TABLE3.get(r["image_type"], (None, None))
        for col in ("average", "single"):
            assert 0.0 <= r[f"detection_rate_{col}"] <= r[f"accepted_rate_{col}"] <= 1.0
    dets = json.loads((out / "table3_detections.json").read_text())
    # markers x (images x methods + the mosaic) x frame settings
    assert len(dets) == len(coco["annotations"]) * (9 * 2 + 1) * 2
    assert {d["n_frames"] for d in dets} == {1, 3}
    text = (out / "paper_tables.md").read_text()
    assert "| DoLP | 0.86 | 0.79 |" in text and "Full protocol" in text and "DoLP beats S0" in text
    assert "| raw mosaic (model only) | – | – | – | – | – |" in text  # no paper figure, no hough fit
    assert (out / "table3_score" / "report.html").is_file() and (out / "index.html").is_file()


def test_ordering_checks_see_the_paper_pattern():
    """Rows built to follow the paper (DoLP > S0 far from the light, averaging helps)
    are reported as reproduced; the same rows with S0 and DoLP swapped are not."""

    def row(image, frames, accurate, radial):
        return {"image_type": image, "method": "model", "frames": frames, "accurate": accurate, "accepted": accurate,
                "radial_position_mm": radial, "image_id": 1, "annotation_id": int(radial)}

    markers = []
    for image in pt.TABLE3_IMAGES:
        for k in range(10):
            radial = 10.0 * k
            good = image == "dolp" or (image == "s0" and radial < 50)
            markers += [row(image, "10", good or k == 0, radial), row(image, "1", good and k % 2 == 0, radial)]
    checks = pt.ordering_checks(markers, ("model",), 10)
    assert [c["holds"] for c in checks] == [True, True, True]
    swapped = [dict(m, image_type={"dolp": "s0", "s0": "dolp"}.get(m["image_type"], m["image_type"])) for m in markers]
    assert [c["holds"] for c in pt.ordering_checks(swapped, ("model",), 10)][:2] == [False, False]
    lines = pt.checks_text(checks)
    assert lines[0].startswith("REPRODUCED: DoLP beats S0")


@pytest.mark.render
def test_frames_and_crlb_of_a_rendered_sample(tiny_dataset):
    import numpy as np

    from detector.capture import read_capture
    from moldsim.errors import MoldsimError
    from validation.frames import load_sample
    from validation.refine_dataset import refine_dataset

    sample = tiny_dataset / "samples" / "000000"
    one, every = load_sample(sample, 1), load_sample(sample)
    assert (one.n_frames, every.n_frames) == (1, 3)
    np.testing.assert_allclose(one.s0, read_capture(sample / "raw.png", read_capture(sample).camera).stokes("bilinear")[0])
    np.testing.assert_allclose(every.s0, read_capture(sample).stokes("bilinear")[0])
    with pytest.raises(MoldsimError, match="asked for 4 frame"):
        load_sample(sample, 4)
    dets = refine_dataset(tiny_dataset, ("s0",), ("hough",), (None, 1), progress=False)
    by_frames = {d["n_frames"]: d for d in dets if d["image_id"] == 0}
    for d in by_frames.values():
        cov = np.array(d["crlb_cov"], dtype=float)
        assert d["crlb_inputs"]["noise_source"] == "burst"
        assert np.all(np.linalg.eigvalsh(cov) > 0)  # a covariance bound
    # the bound's noise is the burst's temporal noise over sqrt(frames averaged)
    ratio = by_frames[3]["crlb_inputs"]["noise_sigma"] / by_frames[1]["crlb_inputs"]["noise_sigma"]
    assert ratio == pytest.approx(1 / np.sqrt(3), rel=1e-9)


def test_refining_the_mosaic_runs_the_model_on_the_samples_raw_pixels(tiny_dataset, monkeypatch):
    """``image_types=("mosaic",)``: the relief fit on the frames' mean raw mosaic, with the
    sample's view, for the model method only (hough is not run on it), no CRLB; without a
    view every fit is rejected saying why."""
    import numpy as np

    from detector.capture import read_capture
    from detector.refine import mosaic as mosaic_module
    from validation import refine_dataset as module

    sample = tiny_dataset / "samples" / "000000"
    seen, real = [], mosaic_module.refine_cross_mosaic

    def spy(mosaic, layout, box, view, **kwargs):
        seen.append((mosaic, layout, view))
        return real(mosaic, layout, box, view, **kwargs)

    monkeypatch.setattr(mosaic_module, "refine_cross_mosaic", spy)
    dets = module.refine_dataset(tiny_dataset, ("mosaic",), ("model", "hough"), (None,), progress=False)
    assert dets and {(d["image_type"], d["method"]) for d in dets} == {("mosaic", "model")}
    assert all(d["crlb_cov"] is None for d in dets)
    assert all(d["accepted"] or d["reason"] for d in dets)
    capture = read_capture(sample)
    first = next(m for m, _, _ in seen)
    np.testing.assert_array_equal(first, capture.mosaic)  # the mean of every frame, as read_capture reads it
    assert all(layout == capture.layout and view is not None for _, layout, view in seen)
    blind = module.refine_dataset(tiny_dataset, ("mosaic",), ("model",), (None,), progress=False, use_view=False)
    assert blind and all(not d["accepted"] and "needs the view" in d["reason"] for d in blind)


@pytest.mark.render
def test_refining_on_two_workers_gives_the_same_results_in_the_same_order(tiny_dataset):
    """``refine_dataset(..., workers=2)`` (each sample in its own process) returns what one
    process returns, detection for detection; a sample that fails makes it raise, as one
    process would. The boxes: the first sample's markers, on both samples (so that there
    are two samples to share out)."""
    from validation.refine_dataset import refine_dataset

    coco = json.loads((tiny_dataset / "annotations.json").read_text())
    boxes = [{"image_id": int(im["id"]), "category_id": a["category_id"], "bbox": a["bbox"], "score": 1.0}
             for im in coco["images"] for a in coco["annotations"] if a["image_id"] == coco["images"][0]["id"]]
    assert len({b["image_id"] for b in boxes}) == 2
    args = (tiny_dataset, ("s0", "dolp", "mosaic"), ("model", "hough"), (None, 1), boxes)
    one, two = (refine_dataset(*args, progress=False, workers=w) for w in (1, 2))
    assert len(one) > 0 and json.dumps(one) == json.dumps(two)
    broken = tiny_dataset.parent / "broken"
    shutil.copytree(tiny_dataset, broken)
    (broken / "samples" / "000001" / "meta.json").write_text("{")
    with pytest.raises(Exception, match="meta.json"):
        refine_dataset(broken, ("s0",), ("hough",), (None,), boxes, progress=False, workers=2)


@pytest.mark.render
def test_temporal_noise_leaves_out_saturated_pixels(tiny_dataset, tmp_path):
    """A box whose every pixel is saturated in every frame has no temporal noise to measure
    (NaN, not 0); with its left half saturated, the noise is exactly that of its pixels
    neither saturated nor next to a saturated one (the demosaic mixes those in): the box's
    columns from the second one right of the saturated ones. (Compared before with a box
    2 px right of the middle, within 10 %: that box left out a column the first keeps, and on
    another machine's render of the same sample the column sat on the marker's bar, 17 %.)"""
    import shutil

    import cv2
    import numpy as np

    from detector.camera import camera_from_sample_meta
    from validation.frames import frame_files, temporal_noise

    sample = tmp_path / "sample"
    shutil.copytree(tiny_dataset / "samples" / "000000", sample)
    meta = json.loads((sample / "meta.json").read_text())
    top = camera_from_sample_meta(meta, "meta.json").max_dn
    m = next(m for m in meta["markers"] if m.get("bbox"))
    x, y, w, h = m["bbox"]
    box = (x, y, x + w, y + h)
    (before,) = temporal_noise(sample, ["s0"], [box])["s0"]
    assert np.isfinite(before) and before > 0
    x0, x1, y0, y1 = int(2 * x) - 4, int(2 * (x + w)) + 6, int(2 * y) - 4, int(2 * (y + h)) + 6
    xm = int(2 * (x + w / 2)) // 2 * 2
    half = tmp_path / "half"
    shutil.copytree(sample, half)
    for folder, right in ((sample, x1), (half, xm)):
        for path in frame_files(folder):
            raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            raw[y0:y1, x0:right] = top
            cv2.imwrite(str(path), raw)
    assert np.isnan(temporal_noise(sample, ["s0"], [box])["s0"][0])
    # sensor columns x0 .. xm - 1 saturated: per-angle columns up to xm / 2 - 1, their
    # neighbours up to xm / 2; kept from xm / 2 + 1 (a pixel is in a box when its centre is)
    kept = temporal_noise(half, ["s0"], [(xm / 2 + 0.5, y, x + w, y + h)])["s0"][0]
    with_neighbours = temporal_noise(half, ["s0"], [(xm / 2 - 0.5, y, x + w, y + h)])["s0"][0]
    both = temporal_noise(half, ["s0"], [box])["s0"][0]
    print(f"left half saturated: {both:.3f}, unsaturated part alone: {kept:.3f}, before: {before:.3f}")
    assert np.isfinite(both) and both == kept == with_neighbours


@pytest.fixture(scope="module")
def analytic_table3(tmp_path_factory):
    """Table 3 (model and hough refiners, no view: the crosses are flat) on the analytic dataset."""
    import numpy as np

    from analytic_dataset import write_analytic_dataset

    root = write_analytic_dataset(tmp_path_factory.mktemp("analytic") / "ds", np.random.default_rng(20261214))
    return root, *pt.table3(root, with_crlb=False, progress=False, use_view=False)


def test_table3_rates_on_a_dataset_whose_answer_is_known(analytic_table3):
    """Every flat, clean cross is accepted; exactly the ones whose keypoint was moved 1 px are
    not accurate at 0.5 px (analytic_dataset's docstring): the rates and intervals are known."""
    import analytic_dataset as ad

    from validation import stats

    root, table, result, dets = analytic_table3
    assert table["average_frames"] == ad.BURST and table["n_markers"] == ad.N_MARKERS
    k, n = ad.N_ACCURATE, ad.N_MARKERS
    rate, low, high = stats.wilson_interval(k, n)
    showing = [img for img in pt.TABLE3_IMAGES if img != "aolp"]  # AoLP of an unpolarized background is noise
    rows = {(r["image_type"], r["method"]): r for r in table["rows"]}
    for img in showing:
        r = rows[(img, "model")]
        for col in ("average", "single"):
            assert r[f"accepted_rate_{col}"] == 1.0, (img, col)
            assert r[f"detection_rate_{col}"] == rate == ad.ACCURATE, (img, col)
            assert r[f"detection_rate_ci_{col}"] == pytest.approx([low, high]), (img, col)
    # a clean burst cannot make averaging change an accurate-centre rate
    averaging = next(c for c in table["checks"] if c["check"].startswith("averaging") and "(model)" in c["check"])
    assert averaging["counts"] == [0, len(pt.TABLE3_IMAGES), 0] and averaging["holds"] is False
    # DoLP and S0 agree marker by marker: no discordant pair, nothing to test
    dolp_vs_s0 = next(c for c in table["checks"] if c["check"].startswith("DoLP beats S0 for poorly lit markers "
                                                                         "(accurate-centre rate, model"))
    assert dolp_vs_s0["discordant"] == [0, 0] and dolp_vs_s0["holds"] is False
    # the displaced keypoints lie 1 px off: a 1.5 px tolerance counts every model centre accurate
    from validation.groundtruth import load_annotations
    from validation.score import ScoreConfig, score

    loose = score(load_annotations(root), dets, ScoreConfig(tolerance_px=1.5))
    for m in loose.markers:
        if m["method"] == "model" and m["image_type"] in showing:
            assert m["accurate"], m
