"""``refine_dataset`` on a dataset with dots: a dot's box goes to the dot refiner, with the view."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def dots_dataset(tmp_path_factory, renderer):
    from simgen.scenario import load_scenario
    from simgen.writer import generate_dataset

    out = tmp_path_factory.mktemp("dots") / "ds"
    sc = load_scenario(REPO / "scenes" / "default.yaml", {
        "render.resolution_scale": 0.125, "render.spp": 2, "render.marker_spp": 4, "markers.random.count": 4,
        "markers.random.shapes": ["dot", "cross"], "sensor.burst": 2, "markers.random.region_mm": [120, 90],
        "pose.tilt_deg": 0, "sensor.exposure_ms": 10.0})
    generate_dataset(sc, count=1, seed=3, out=out, progress=False)
    return out


@pytest.mark.render
def test_dots_go_to_the_dot_refiner_with_the_view_and_crosses_to_the_cross_refiner(dots_dataset, monkeypatch):
    import json

    import detector.refine.dot as dot_module
    from validation import refine_dataset as module

    coco = json.loads((dots_dataset / "annotations.json").read_text())
    dot_id = next(c["id"] for c in coco["categories"] if c["name"] == "dot")
    n_dots = sum(a["category_id"] == dot_id for a in coco["annotations"])
    assert 0 < n_dots < len(coco["annotations"])  # both kinds drawn
    seen, real = [], dot_module.refine_dot

    def spy(image, box, view):
        seen.append(view)
        return real(image, box, view)

    monkeypatch.setattr(dot_module, "refine_dot", spy)
    dets = module.refine_dataset(dots_dataset, ("dolp", "mosaic"), ("model", "hough"), (None,), progress=False)
    dots = [d for d in dets if d["category_id"] == dot_id]
    assert len(seen) == 2 * n_dots and all(hasattr(v, "local_frames") for v in seen)  # dolp and mosaic, model only
    assert all(d["crlb_cov"] is None for d in dots if d["method"] == "model")
    assert all(d["accepted"] or d["reason"] for d in dets)
    seen.clear()
    blind = module.refine_dataset(dots_dataset, ("dolp",), ("model",), (None,), progress=False, use_view=False)
    assert not seen and len(blind) == len(coco["annotations"])  # without a view: the cross refiner, as before
