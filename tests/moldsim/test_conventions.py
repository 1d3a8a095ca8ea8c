import numpy as np
import pytest

from moldsim import conventions as cv


def test_stokes_round_trip_through_intensities(rng):
    s0 = rng.uniform(1, 10, 100)
    dop = rng.uniform(0, 1, 100)
    psi = rng.uniform(0, 180, 100)
    s1 = s0 * dop * np.cos(np.deg2rad(2 * psi))
    s2 = s0 * dop * np.sin(np.deg2rad(2 * psi))
    i = {a: cv.intensity_at(s0, s1, s2, a) for a in cv.POLARIZER_ANGLES}
    r0, r1, r2 = cv.stokes_from_intensities(i[0], i[45], i[90], i[135])
    np.testing.assert_allclose([r0, r1, r2], [s0, s1, s2], rtol=1e-12, atol=1e-12)
    # Eq. 3: opposite polarizers sum to S0.
    np.testing.assert_allclose(i[0] + i[90], s0)
    np.testing.assert_allclose(i[45] + i[135], s0)
    np.testing.assert_allclose(cv.aolp_deg(s1, s2), psi, atol=1e-9)
    np.testing.assert_allclose(cv.dolp(s0, s1, s2), dop, atol=1e-12)


def test_aolp_range_and_dolp_safe_at_zero():
    a = cv.aolp_deg(np.array([1.0, -1.0, 0.0, 1e-300]), np.array([-1e-12, 1e-12, -1.0, -1e-300]))
    assert np.all((a >= 0) & (a < 180))
    assert np.isnan(cv.dolp(0.0, 0.0, 0.0))


def test_rotation_subtracts_alpha_from_aolp(rng):
    s1, s2 = rng.normal(size=(2, 50))
    for alpha in (15.0, 30.0, 90.0, -40.0):
        r1, r2 = cv.rotate_stokes(s1, s2, alpha)
        diff = np.mod(cv.aolp_deg(s1, s2) - alpha - cv.aolp_deg(r1, r2) + 90, 180) - 90
        np.testing.assert_allclose(diff, 0, atol=1e-9)
        np.testing.assert_allclose(np.hypot(r1, r2), np.hypot(s1, s2))


def test_flip_swaps_45_and_135():
    # A horizontal flip maps AoLP -> -AoLP, i.e. S2 -> -S2, i.e. I45 <-> I135.
    s0, s1, s2 = 2.0, 0.3, 0.5
    i45, i135 = cv.intensity_at(s0, s1, s2, 45), cv.intensity_at(s0, s1, s2, 135)
    assert cv.intensity_at(s0, s1, -s2, 45) == pytest.approx(i135)
    assert cv.intensity_at(s0, s1, -s2, 135) == pytest.approx(i45)


def test_polarization_direction_is_counter_clockwise_as_seen():
    dx, dy = cv.polarization_direction(90.0)
    assert dx == pytest.approx(0, abs=1e-12) and dy == pytest.approx(-1)  # 90 deg points up (y down)
    dx, dy = cv.polarization_direction(45.0)
    assert dx > 0 and dy < 0


def test_mosaic_layout_and_frames():
    m = cv.polarizer_angle_map(cv.SONY_MOSAIC_LAYOUT, 4, 6)
    assert m[0, 0] == 90 and m[0, 1] == 45 and m[1, 0] == 135 and m[1, 1] == 0
    assert m[2, 4] == 90 and m[3, 5] == 0
    assert cv.angle_offset_per_angle(cv.SONY_MOSAIC_LAYOUT, 0) == (0.25, 0.25)
    assert cv.angle_offset_per_angle(cv.SONY_MOSAIC_LAYOUT, 90) == (-0.25, -0.25)
    x, y = cv.per_angle_to_mosaic(3, 5)
    assert (x, y) == (6.5, 10.5)
    np.testing.assert_allclose(cv.mosaic_to_per_angle(x, y), (3, 5))
    with pytest.raises(ValueError):
        cv.check_layout([[0, 45], [90, 90]])


def test_facing_source_aolp_is_the_mirror_image_angle(rng):
    # a polarization line at image angle theta, seen from the far side of the image plane
    # (facing the source): the observer's x axis is the image's -x, y still points down.
    theta = rng.uniform(0, 180, 50)
    dx, dy = cv.polarization_direction(theta)
    seen = np.mod(np.rad2deg(np.arctan2(-dy, -dx)), 180.0)  # counter-clockwise as that observer sees it
    diff = np.mod(cv.aolp_facing_source_deg(theta) - seen + 90, 180) - 90
    np.testing.assert_allclose(diff, 0, atol=1e-9)
    out = cv.aolp_facing_source_deg(np.array([0.0, 30.0, 90.0, 179.999]))
    np.testing.assert_allclose(out, [0.0, 150.0, 90.0, 0.001], atol=1e-9)
    assert np.all((out >= 0) & (out < 180))
