"""The fast detector's pipeline (:class:`detector.fast.pipeline.FastDetector`) around its
network: the crosses refined on several threads give what one thread gives."""

from __future__ import annotations

import numpy as np
import pytest

from detector.testing.synthetic import draw_cross

LAYOUT = [[90, 45], [135, 0]]


def _polarized_mosaic(dolp: np.ndarray, s0: float = 2000.0) -> np.ndarray:
    """The raw mosaic (uint16) of a per-angle DoLP image, AoLP 0, unpolarized S0 ``s0``:
    each polarizer angle's pixel ``s0 / 2 (1 + dolp cos 2 theta)`` (Malus)."""
    h, w = dolp.shape
    mosaic = np.empty((2 * h, 2 * w))
    for r in range(2):
        for c in range(2):
            mosaic[r::2, c::2] = 0.5 * s0 * (1.0 + dolp * np.cos(2.0 * np.radians(LAYOUT[r][c])))
    return np.rint(mosaic).astype(np.uint16)


def test_crosses_refined_on_two_threads_are_those_of_one(monkeypatch):
    """Three drawn crosses (per-angle DoLP of bars at 0.35 on 0.05), the network replaced by
    their boxes: ``refine_threads=2`` returns the same detections, to the bit, as 1, and
    each refined centre is the drawn one (no relief: the 2-D fit's own case)."""
    pytest.importorskip("torch")
    from detector.fast import pipeline

    shape, centres = (120, 360), np.array([[60.3, 59.6], [180.7, 61.2], [299.4, 58.9]])
    dolp = np.full(shape, 0.05)
    for k, c in enumerate(centres):
        dolp += draw_cross(shape, c, (15.0 * k + 5.0, 15.0 * k + 95.0), 3.0, 30.0, 0.8, 0.3, 0.0)
    mosaic = _polarized_mosaic(dolp)
    f = 4  # 3.45 um pixels: the grid is 4 per-angle px
    half = 36.0
    boxes = ((np.c_[centres - half, centres + half] + 0.5) / f - 0.5)
    results = []
    for threads in (1, 2):
        det = pipeline.FastDetector(threads=1, refine_threads=threads)
        monkeypatch.setattr(det, "boxes",
                            lambda x, thr=None, grid_factor=None: (boxes, np.full(3, 0.9), np.ones(3, dtype=np.int64)))
        results.append(det.detect_mosaic(mosaic, LAYOUT, 0.00345))
    assert results[0] == results[1]
    assert det.detect_mosaic(mosaic, LAYOUT, 0.00345, refine_image="auto") == results[0]  # no view: DoLP
    found = np.array([d["keypoints"] for d in results[0]])
    assert (found[:, 2] == 2).all()
    np.testing.assert_allclose(found[:, :2], centres, atol=0.05)
    assert not any("reason" in d for d in results[0])


def test_a_rejected_cross_keeps_its_box_centre_and_says_why(monkeypatch, rng):
    """A cross box on a markerless noisy DoLP: the refiner rejects it, so the detection keeps
    the box centre with v = 0 and carries the refiner's reason (``moldsim score`` tallies it)."""
    pytest.importorskip("torch")
    from detector.fast import pipeline

    mosaic = _polarized_mosaic(0.05 + rng.normal(0.0, 0.01, (120, 120)))
    box = ((np.array([[24.0, 24.0, 96.0, 96.0]]) + 0.5) / 4 - 0.5)
    det = pipeline.FastDetector(threads=1)
    monkeypatch.setattr(det, "boxes", lambda x, thr=None, grid_factor=None: (box, np.array([0.9]), np.array([1])))
    (found,) = det.detect_mosaic(mosaic, LAYOUT, 0.00345)
    assert det.class_names[0] == "cross"
    assert found["keypoints"] == pytest.approx([60.0, 60.0, 0])
    assert isinstance(found["reason"], str) and found["reason"]


def test_refine_threads_must_be_positive():
    pytest.importorskip("torch")
    from detector.fast.pipeline import FastDetector

    with pytest.raises(ValueError, match="refine_threads"):
        FastDetector(refine_threads=0)

