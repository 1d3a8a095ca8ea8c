"""The analytic test images: area sampling, exact blur (mass), symmetry, outline, noise."""

from __future__ import annotations

import numpy as np
import pytest

from detector.testing.synthetic import (NEGATIVE_KINDS, add_noise, cross_outline_segments, direction, draw_corner, draw_cross,
                                draw_edge, draw_line, draw_texture, random_crops, random_negative_crop)


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def cross_area(width, arm, angles_deg):
    u1, u2 = direction(angles_deg[0]), direction(angles_deg[1])
    sin_delta = abs(u1[0] * u2[1] - u1[1] * u2[0])
    return 2 * (2 * arm * width) - width * width / sin_delta


@pytest.mark.parametrize("angles", [(0.0, 90.0), (23.0, 118.0), (71.0, 152.0)])
@pytest.mark.parametrize("blur", [0.5, 1.7])
def test_blurred_cross_conserves_mass(angles, blur):
    # Blur moves intensity but keeps its integral: the image sums to contrast x area,
    # the overlap of skewed bars (a parallelogram, by quadrature) included.
    image = draw_cross((80, 80), (39.3, 40.2), angles, 2.6, 24.0, blur, 3.0, 10.0)
    assert (image - 10.0).sum() == pytest.approx(3.0 * cross_area(2.6, 24.0, angles), rel=1e-9)


def test_cross_is_point_symmetric_about_its_centre():
    centre = (31.37, 30.81)
    image = draw_cross((64, 64), centre, (17.0, 101.0), 3.0, 20.0, 1.2, 1.0, 0.0)
    yy, xx = np.mgrid[0:64, 0:64]
    mass = image.sum()
    assert (image * xx).sum() / mass == pytest.approx(centre[0], abs=1e-9)
    assert (image * yy).sum() / mass == pytest.approx(centre[1], abs=1e-9)


def test_area_sampling_is_exact_for_pixel_aligned_sharp_bars():
    # A sharp bar whose edges fall on pixel boundaries fills whole pixels; one whose edge
    # cuts pixels in half gives them half the contrast.
    aligned = draw_cross((40, 40), (19.5, 19.5), (0.0, 90.0), 4.0, 15.0, 0.0, 1.0, 0.0)
    assert set(np.unique(aligned)) <= {0.0, 1.0}
    halved = draw_cross((40, 40), (20.0, 19.5), (0.0, 90.0), 4.0, 15.0, 0.0, 1.0, 0.0)
    assert np.isclose(halved[5, 18], 0.5) and np.isclose(halved[5, 22], 0.5) and halved[5, 20] == 1.0


def test_supersampling_has_converged_at_8x8():
    args = ((48, 48), (23.3, 24.1), (12.0, 99.0), 2.0, 18.0, 0.5, 1.0, 0.0)
    coarse = draw_cross(*args, supersample=8)
    fine = draw_cross(*args, supersample=24)
    assert np.abs(coarse - fine).max() < 2e-3


def test_zero_arm_length_draws_a_missing_arm():
    full = draw_cross((70, 70), (34.6, 34.2), (0.0, 90.0), 3.0, 25.0, 1.0, 1.0, 0.0)
    missing = draw_cross((70, 70), (34.6, 34.2), (0.0, 90.0), 3.0, (25.0, 25.0, 0.0, 25.0), 1.0, 1.0, 0.0)
    # the +axis2 arm beyond the overlap (25 - 1.5 px long, 3 px wide) is gone
    assert full.sum() - missing.sum() == pytest.approx((25.0 - 1.5) * 3.0, rel=1e-9)
    up = direction(90.0)  # +axis2 points up (y decreases)
    assert up[1] < 0 and missing[:20, 30:40].max() < 1e-6 < full[:20, 30:40].max()


def test_outline_of_an_orthogonal_cross_has_twelve_walls_of_perimeter_8L():
    segments = cross_outline_segments((0.0, 0.0), (30.0, 120.0), 3.0, 20.0)
    lengths = [np.hypot(*(q - p)) for p, q in segments]
    assert len(segments) == 12
    assert sum(lengths) == pytest.approx(8 * 20.0, rel=1e-9)


def test_double_edge_profile_is_bright_on_the_walls_and_dark_inside():
    image = draw_cross((64, 64), (31.0, 31.0), (0.0, 90.0), 6.0, 24.0, 0.5, 1.0, 0.0, profile="double_edge",
                       line_width=1.0)
    row = image[31 + 12]  # across the vertical bar, 12 px below the centre
    assert row[31] < 0.01 * row.max()  # the bar's middle is dark
    assert (int(np.argmax(row[:31])), int(np.argmax(row[32:])) + 32) == (28, 34)  # walls at 31 -+ 3


def test_noise_needs_an_explicit_generator_and_is_reproducible():
    with pytest.raises(ValueError):
        draw_cross((20, 20), (10, 10), (0, 90), 2, 6, 1, 1, 0, noise_sigma=1.0)
    a = draw_cross((20, 20), (10, 10), (0, 90), 2, 6, 1, 1, 0, np.random.default_rng(3), noise_sigma=1.0)
    b = draw_cross((20, 20), (10, 10), (0, 90), 2, 6, 1, 1, 0, np.random.default_rng(3), noise_sigma=1.0)
    assert np.array_equal(a, b)


def test_poisson_noise_has_the_expected_variance(rng):
    counts = add_noise(np.full((200, 200), 50.0), rng, poisson=True)
    assert counts.mean() == pytest.approx(50.0, rel=0.01)
    assert counts.var() == pytest.approx(50.0, rel=0.05)
    with pytest.raises(ValueError):
        add_noise(np.full((4, 4), -1.0), rng, poisson=True)


def test_edge_corner_line_and_texture_images(rng):
    edge = draw_edge((40, 40), (19.5, 19.5), 0.0, 0.0, 10.0, 1.0)  # horizontal: bright above
    assert edge[5, 20] == pytest.approx(11.0) and edge[35, 20] == pytest.approx(1.0)
    corner = draw_corner((40, 40), (10.0, 30.0), (0.0, 90.0), 0.0, 1.0, 0.0)  # wedge right of / above the apex
    assert corner[20, 20] == 1.0 and corner[35, 20] == 0.0 and corner[20, 5] == 0.0
    line = draw_line((40, 40), (19.5, 19.5), 90.0, 3.0, 0.0, 2.0, 0.0)
    # [18, 21] covers pixels 19 and 20, and half of 18 and 21
    assert np.allclose(line[:, 19:21], 2.0) and np.allclose(line[:, [18, 21]], 1.0) and line[:, :18].max() == 0.0
    texture = draw_texture((64, 64), rng, "smooth", 3.0, 5.0, 100.0)
    assert texture.std() == pytest.approx(5.0, rel=1e-6) and texture.mean() == pytest.approx(100.0, abs=5.0)
    for kind in NEGATIVE_KINDS:
        crop = random_negative_crop(rng, kind, 48)
        assert crop.shape == (48, 48) and np.all(np.isfinite(crop))


def test_random_crops_lie_inside_the_image(rng):
    image = np.arange(100 * 120, dtype=float).reshape(100, 120)
    for crop in random_crops(image, rng, 20, (10, 30)):
        side = crop.shape[0]
        assert crop.shape == (side, side) and 10 <= side <= 30
        r0, c0 = divmod(int(crop[0, 0]), 120)
        assert np.array_equal(crop, image[r0 : r0 + side, c0 : c0 + side])
