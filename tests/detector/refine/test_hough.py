"""The "hough" refiner (the paper's algorithm): accuracy measured, rejection, API."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detector.refine import HoughParams, refine_cross
from detector.testing.synthetic import (NEGATIVE_KINDS, add_noise, draw_cross, random_cross_geometry,
                                random_negative_crop)

SIZE = 64


@pytest.fixture
def rng():
    return np.random.default_rng(31337)


def random_cross(rng, contrast, noise=1.0, **kw):
    geometry = random_cross_geometry(rng, SIZE)
    box = geometry.pop("box")
    geometry.update(kw)
    image = draw_cross((SIZE, SIZE), contrast=contrast, background=100.0, rng=rng, noise_sigma=noise, **geometry)
    return image, box, geometry


def test_rms_error_is_measured_on_the_model_test_images(rng):
    # Same kind of images as the "model" CRLB test (CNR 20, both polarities, blur 0.5-2
    # px): the paper's method is not sub-pixel optimal; report its error, check sanity.
    errors, rejected = [], 0
    for k in range(60):
        image, box, geometry = random_cross(rng, 20.0 * (-1) ** k)
        fit = refine_cross(image, box, method="hough")
        if not fit.accepted:
            rejected += 1
            continue
        errors.append((fit.x - geometry["centre"][0], fit.y - geometry["centre"][1]))
    rms = np.sqrt(np.mean(np.square(errors), axis=0))
    print(f"hough, CNR 20: RMS {rms} px, mean {np.mean(errors, axis=0)} px, rejected {rejected}/60")
    assert rejected <= 6
    assert np.all(rms < 1.0)


def test_angles_follow_the_convention(rng):
    image, box, geometry = random_cross(rng, 30.0, angles_deg=(20.0, 110.0))
    fit = refine_cross(image, box, method="hough")
    assert fit.accepted, fit.reason
    assert sorted(fit.angles) == pytest.approx([20.0, 110.0], abs=2.0)
    assert np.all(np.isnan(fit.cov))  # the method gives no covariance


def test_wall_line_crosses_are_filled_and_found(rng):
    # DoLP-like crosses (thin bright walls only) binarise to an outline, filled before the
    # comparison; the paper's method is coarse on them, so only most are found, to < 1.5 px.
    found = 0
    for _ in range(10):
        geometry = random_cross_geometry(rng, SIZE, width_range=(3.0, 5.0), blur_range=(0.5, 1.0))
        box = geometry.pop("box")
        image = draw_cross((SIZE, SIZE), contrast=60.0, background=10.0, rng=rng, noise_sigma=1.0,
                           profile="double_edge", line_width=1.0, **geometry)
        fit = refine_cross(image, box, method="hough")
        if fit.accepted:
            found += 1
            assert np.hypot(fit.x - geometry["centre"][0], fit.y - geometry["centre"][1]) < 1.5
    assert found >= 6


def test_rejects_a_cross_with_one_arm_missing(rng):
    for k in range(20):
        geometry = random_cross_geometry(rng, SIZE)
        arms = [geometry["arm_length"]] * 4
        arms[k % 4] = 0.0
        image, box, _ = random_cross(rng, 20.0 * (-1) ** k, arm_length=arms)
        fit = refine_cross(image, box, method="hough")
        assert not fit.accepted and math.isnan(fit.x) and fit.reason


def test_rejects_a_blurred_cross(rng):
    # Blur sigma 6 px on 2 px bars: the binary lines come out wide and ragged.
    for k in range(6):
        image, box, _ = random_cross(rng, (20.0, 60.0)[k % 2] * (-1) ** (k // 2), blur_sigma=6.0, bar_width=2.0)
        assert not refine_cross(image, box, method="hough").accepted


def test_rejects_pure_noise(rng):
    for _ in range(30):
        fit = refine_cross(rng.normal(100.0, 2.0, (SIZE, SIZE)), (4, 4, 59, 59), method="hough")
        assert not fit.accepted and math.isnan(fit.x)


def test_false_acceptance_on_300_synthetic_non_marker_crops(rng):
    crops = [random_negative_crop(rng, NEGATIVE_KINDS[i % len(NEGATIVE_KINDS)], int(rng.integers(40, 81)))
             for i in range(300)]
    accepted = sum(refine_cross(c, (0, 0, c.shape[1] - 1, c.shape[0] - 1), method="hough").accepted for c in crops)
    print(f"hough: {accepted}/300 synthetic non-marker crops accepted")
    assert accepted <= 3


def test_false_acceptance_on_200_real_capture_crops(rng, real_capture_crops):
    crops = real_capture_crops(rng, 200)
    accepted = sum(refine_cross(c, (0, 0, c.shape[1] - 1, c.shape[0] - 1), method="hough").accepted for c in crops)
    print(f"hough: {accepted}/{len(crops)} real-capture crops accepted")
    assert accepted <= 2


def test_polarity_can_be_forced(rng):
    image, box, _ = random_cross(rng, -30.0)  # dark bars
    assert refine_cross(image, box, method="hough", params=HoughParams(polarity="dark")).accepted
    assert not refine_cross(image, box, method="hough", params=HoughParams(polarity="bright")).accepted


def test_bad_arguments_raise_and_bad_content_is_rejected(rng):
    image = add_noise(np.full((50, 50), 100.0), rng, 1.0)
    with pytest.raises(ValueError):
        HoughParams(sauvola_window=16)
    with pytest.raises(ValueError):
        refine_cross(image, (0, 0, 10, 10), method="hough", params=HoughParams(polarity="grey"))
    with pytest.raises(ValueError):
        refine_cross(image[None], (0, 0, 10, 10), method="hough")
    for content, box in ((np.zeros((50, 50)), (0, 0, 49, 49)), (image, (100, 100, 140, 140)), (image, (2, 2, 6, 6))):
        fit = refine_cross(content, box, method="hough")
        assert not fit.accepted and fit.reason and math.isnan(fit.x)
