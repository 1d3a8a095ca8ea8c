"""The fast detector's polarimetry (detector.fast.prep) against the reference demosaic and
Equations 1 and 5, on mosaics built in the test."""

from __future__ import annotations

import numpy as np
import pytest

from detector.demosaic import mosaic_from_angles, split_superpixel
from detector.fast.prep import (block_intensities, crop_image, grid_factor, grid_to_per_angle, network_input,
                                stokes_dolp)
from moldsim.conventions import SONY_MOSAIC_LAYOUT, intensity_at


def _per_angle(rng, h, w):
    return {a: rng.uniform(100, 3000, (h, w)) for a in (0, 45, 90, 135)}


@pytest.mark.parametrize("factor", [1, 2, 4])
def test_block_intensities_are_the_block_means_of_each_angle(rng, factor):
    per = {a: np.round(v) for a, v in _per_angle(rng, 12 * factor + 1, 10 * factor + 3).items()}
    mosaic = mosaic_from_angles(per, SONY_MOSAIC_LAYOUT).astype(np.uint16)
    got = block_intensities(mosaic, SONY_MOSAIC_LAYOUT, factor)
    for a, img in per.items():
        h, w = img.shape[0] // factor, img.shape[1] // factor
        want = img[: h * factor, : w * factor].reshape(h, factor, w, factor).mean(axis=(1, 3))
        assert got[a].shape == (h, w) and got[a].dtype == np.float32
        # OpenCV rounds a uint16 mean to the nearest DN; exact when factor is 1
        np.testing.assert_allclose(got[a], want, atol=0.5 if factor > 1 else 0.0)


def test_float_mosaic_gives_exact_block_means(rng):
    per = _per_angle(rng, 16, 24)
    mosaic = mosaic_from_angles(per, SONY_MOSAIC_LAYOUT)
    got = block_intensities(mosaic, SONY_MOSAIC_LAYOUT, 4)
    want = per[45].reshape(4, 4, 6, 4).mean(axis=(1, 3))
    np.testing.assert_allclose(got[45], want, rtol=1e-6)


def test_stokes_dolp_recovers_a_known_polarization(rng):
    s0 = rng.uniform(200, 2000, (8, 9))
    dolp = rng.uniform(0, 1, s0.shape)
    aolp = np.deg2rad(rng.uniform(0, 180, s0.shape))
    s1, s2 = s0 * dolp * np.cos(2 * aolp), s0 * dolp * np.sin(2 * aolp)
    i = {a: (intensity_at(s0, s1, s2, a) + 50.0).astype(np.float32) for a in (0, 45, 90, 135)}  # black level 50
    got_s0, got_dolp = stokes_dolp(i[0], i[45], i[90], i[135], black_level=50.0)
    np.testing.assert_allclose(got_s0, s0, rtol=1e-5)
    np.testing.assert_allclose(got_dolp, dolp, atol=1e-4)


def test_dolp_is_zero_without_light_and_never_above_one():
    zero = np.zeros((2, 2), np.float32)
    s0, dolp = stokes_dolp(zero, zero, zero, zero)
    assert np.all(dolp == 0)
    i0 = np.array([[10.0]], np.float32)  # noise: I0 = 10, the others 0 -> S0 = 5, |S1| = 10, DoLP 2 -> 1
    assert stokes_dolp(i0, zero[:1, :1], zero[:1, :1], zero[:1, :1])[1][0, 0] == 1.0


def test_crop_image_is_the_full_frame_dolp_inside_the_box(rng):
    per = _per_angle(rng, 40, 50)
    mosaic = mosaic_from_angles(per, SONY_MOSAIC_LAYOUT).astype(np.uint16)
    ref = split_superpixel(mosaic, SONY_MOSAIC_LAYOUT)
    _, full = stokes_dolp(*(ref[a].astype(np.float32) for a in (0, 45, 90, 135)))
    crop, (ox, oy) = crop_image(mosaic, SONY_MOSAIC_LAYOUT, (10.3, 5.7, 30.2, 20.9), "dolp", margin=2)
    assert (ox, oy) == (8, 3)
    np.testing.assert_array_equal(crop, full[oy: oy + crop.shape[0], ox: ox + crop.shape[1]])
    assert crop.shape == (23 - 3 + 1, 33 - 8 + 1)
    clipped, origin = crop_image(mosaic, SONY_MOSAIC_LAYOUT, (-5, -5, 60, 60), "s0")
    assert origin == (0, 0) and clipped.shape == (40, 50)


def test_crop_image_bilinear_is_the_full_frame_bilinear_dolp_inside_the_box(rng):
    """The refiner's crop (``demosaic="bilinear"``) is the full frame's bilinear DoLP
    inside the box, away from the crop's own border row (whose quarter-pixel shift
    replicates the crop's edge, not the frame's)."""
    from detector.demosaic import bilinear

    per = _per_angle(rng, 40, 50)
    mosaic = mosaic_from_angles(per, SONY_MOSAIC_LAYOUT).astype(np.uint16)
    ref = bilinear(mosaic, SONY_MOSAIC_LAYOUT)
    _, full = stokes_dolp(*(ref[a].astype(np.float32) for a in (0, 45, 90, 135)))
    crop, (ox, oy) = crop_image(mosaic, SONY_MOSAIC_LAYOUT, (10.3, 5.7, 30.2, 20.9), "dolp", margin=2,
                                demosaic="bilinear")
    h, w = crop.shape
    np.testing.assert_allclose(crop[1:-1, 1:-1], full[oy + 1: oy + h - 1, ox + 1: ox + w - 1], rtol=1e-5, atol=1e-6)
    split, _ = crop_image(mosaic, SONY_MOSAIC_LAYOUT, (10.3, 5.7, 30.2, 20.9), "dolp", margin=2)
    assert np.abs(split - crop).max() > 1e-3  # the two demosaics differ on this random scene


def test_crop_mosaic_keeps_the_layout_and_the_crop_images_origin(rng):
    """The raw superpixels of a box: cut at even rows and columns (its superpixel split is
    the frame's inside the box) and at the origin ``crop_image`` reports."""
    from detector.fast.prep import crop_mosaic

    per = _per_angle(rng, 40, 50)
    mosaic = mosaic_from_angles(per, SONY_MOSAIC_LAYOUT).astype(np.uint16)
    sub, (ox, oy) = crop_mosaic(mosaic, (10.3, 5.7, 30.2, 20.9), margin=2)
    assert (ox, oy) == crop_image(mosaic, SONY_MOSAIC_LAYOUT, (10.3, 5.7, 30.2, 20.9), "dolp", margin=2)[1]
    split = split_superpixel(sub, SONY_MOSAIC_LAYOUT)
    for a in (0, 45, 90, 135):
        h, w = split[a].shape
        np.testing.assert_array_equal(split[a], per[a][oy: oy + h, ox: ox + w].astype(np.uint16))


def test_grid_pixel_centres_map_to_their_blocks_centres():
    # grid pixel u averages per-angle pixels 4u .. 4u + 3: its centre is per-angle 4u + 1.5
    np.testing.assert_allclose(grid_to_per_angle([[0, 0], [2, 5]], 4), [[1.5, 1.5], [9.5, 21.5]])
    np.testing.assert_allclose(grid_to_per_angle([[3.25, 7]], 1), [[3.25, 7]])
    assert grid_factor(0.00345) == 4 and grid_factor(0.0069) == 2 and grid_factor(0.0138) == 1
    assert grid_factor(0.05) == 1


def test_network_input_channels(rng):
    s0 = np.full((32, 48), 1000.0)
    s1, s2 = 0.3 * s0, np.zeros_like(s0)
    per = {a: intensity_at(s0, s1, s2, a) for a in (0, 45, 90, 135)}
    mosaic = mosaic_from_angles(per, SONY_MOSAIC_LAYOUT).astype(np.uint16)
    x = network_input(mosaic, SONY_MOSAIC_LAYOUT, 2)
    assert x.shape == (2, 16, 24) and x.dtype == np.float32
    np.testing.assert_allclose(x[0], 1.0, rtol=1e-6)  # a uniform S0 is its own 99th percentile
    np.testing.assert_allclose(x[1], 0.3, atol=1e-3)
