"""Augmentations: polarization-preserving flip/rotation and geometry of keypoints/boxes."""

from __future__ import annotations

import numpy as np
import pytest

from detector.augment import (POLARIZATION_ROTATION_SIGN, apply_geometry, apply_params, augment, draw_params,
                              flip_polarization, intensity_rotation_matrix, rotate_polarization)
from moldsim.conventions import aolp_deg, dolp, intensity_at, rotate_stokes, stokes_from_intensities


def _stack(s0, s1, s2, channels=4):
    angles = (0, 45, 90, 135)[:channels]
    return np.stack([intensity_at(s0, s1, s2, a) for a in angles])


def _stokes(stack):
    if stack.shape[0] == 4:
        return stokes_from_intensities(*stack)
    i0, i45, i90 = stack
    return i0 + i90, i0 - i90, 2 * i45 - i0 - i90


def _angle_diff(a, b):
    """Signed difference of two AoLPs in degrees, in [-90, 90)."""
    return (np.asarray(a) - np.asarray(b) + 90) % 180 - 90


@pytest.fixture
def field(rng):
    s0 = rng.uniform(100, 1000, (5, 6))
    d = rng.uniform(0.1, 1, (5, 6))
    a = np.deg2rad(rng.uniform(0, 180, (5, 6)))
    return s0, s0 * d * np.cos(2 * a), s0 * d * np.sin(2 * a)


@pytest.mark.parametrize("channels", [3, 4])
def test_flip_maps_aolp_to_minus_aolp(field, channels):
    s0, s1, s2 = field
    out = _stokes(flip_polarization(_stack(s0, s1, s2, channels)))
    np.testing.assert_allclose(out[0], s0)
    np.testing.assert_allclose(_angle_diff(aolp_deg(out[1], out[2]), -aolp_deg(s1, s2)), 0, atol=1e-9)
    np.testing.assert_allclose(dolp(*out), dolp(s0, s1, s2))


@pytest.mark.parametrize("channels", [3, 4])
@pytest.mark.parametrize("phi", [-130.0, 17.0, 90.0])
def test_rotation_rotates_aolp_with_the_content(field, channels, phi):
    s0, s1, s2 = field
    out = _stokes(rotate_polarization(_stack(s0, s1, s2, channels), phi))
    np.testing.assert_allclose(out[0], s0)
    np.testing.assert_allclose(dolp(*out), dolp(s0, s1, s2), rtol=1e-9)
    np.testing.assert_allclose(_angle_diff(aolp_deg(out[1], out[2]), aolp_deg(s1, s2) + phi), 0, atol=1e-9)


def test_rotation_sign_follows_eq6_for_a_rolled_camera(field):
    # a camera rolled by +alpha sees AoLP - alpha (Eq. 6, conventions.rotate_stokes) and the
    # content rotated by -alpha: both must agree.
    s0, s1, s2 = field
    alpha = 25.0
    r1, r2 = rotate_stokes(s1, s2, alpha)
    ours = _stokes(rotate_polarization(_stack(s0, s1, s2), -alpha))
    np.testing.assert_allclose(ours[1], r1, atol=1e-9)
    np.testing.assert_allclose(ours[2], r2, atol=1e-9)
    assert POLARIZATION_ROTATION_SIGN == 1


def test_rotation_matrices_compose_and_4x4_is_singular():
    m3 = [intensity_rotation_matrix(p, 3) for p in (20.0, 35.0, 55.0)]
    np.testing.assert_allclose(m3[0] @ m3[1], m3[2], atol=1e-12)
    assert abs(np.linalg.det(intensity_rotation_matrix(33.0, 4))) < 1e-12
    assert abs(np.linalg.det(m3[0])) > 0.1
    # a half turn changes no polarization; on intensities obeying Eq. 3 the 4x4 map is identity
    np.testing.assert_allclose(intensity_rotation_matrix(180.0, 4), intensity_rotation_matrix(0.0, 4), atol=1e-12)
    consistent = np.array([700.0, 450.0, 300.0, 550.0])  # I0 + I90 = I45 + I135
    np.testing.assert_allclose(intensity_rotation_matrix(0.0, 4) @ consistent, consistent)


def _radial_scene(h, w):
    """A scene whose polarization is radial about the image centre (like diffuse
    polarization of a sphere): physically unchanged by any rotation about the centre
    or flip through it."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    cx, cy = (w - 1) / 2, (h - 1) / 2
    theta = np.arctan2(-(y - cy), x - cx)  # counter-clockwise as seen by the viewer
    s0 = np.full((h, w), 1000.0)
    return s0, 300 * np.cos(2 * theta), 300 * np.sin(2 * theta), np.hypot(x - cx, y - cy)


@pytest.mark.parametrize("phi,flip_h", [(30.0, False), (-70.0, False), (0.0, True), (40.0, True)])
def test_polar_transform_reproduces_the_physically_transformed_scene(phi, flip_h):
    h = w = 41
    s0, s1, s2, r = _radial_scene(h, w)
    truth = aolp_deg(s1, s2)
    ring = (r > 5) & (r < 18)
    stack = _stack(s0, s1, s2)
    params = {"flip_h": flip_h, "flip_v": False, "image_angle_deg": phi, "pol_flip": flip_h, "pol_angle_deg": phi}
    polar = apply_params(stack, np.zeros((0, 2)), np.zeros((0, 4)), params).intensities
    conventional = apply_geometry(stack, np.zeros((0, 2)), np.zeros((0, 4)), flip_h, False, phi).intensities
    err_polar = np.abs(_angle_diff(aolp_deg(*_stokes(polar)[1:]), truth))[ring]
    err_conv = np.abs(_angle_diff(aolp_deg(*_stokes(conventional)[1:]), truth))[ring]
    assert np.median(err_polar) < 2.0
    # conventional: a rotation leaves every AoLP behind by phi; after a flip the error
    # 2 theta - phi varies with the position angle theta, uniform, so its median |.| is 45
    expected = 45.0 if flip_h else abs(_angle_diff(phi, 0))
    assert np.median(err_conv) == pytest.approx(expected, abs=3.0)


def test_geometry_moves_keypoints_with_the_content():
    h, w = 40, 50
    img = np.zeros((4, h, w))
    kp = np.array([[12.0, 9.0], [30.0, 25.0]])
    for x, y in kp.astype(int):
        img[:, y, x] = 100.0
    boxes = np.concatenate([kp - 3.5, kp + 3.5], axis=1)
    for flip_h, flip_v, angle in [(True, False, 0.0), (False, True, 0.0), (False, False, 90.0), (True, True, 37.0)]:
        out = apply_geometry(img, kp, boxes, flip_h, flip_v, angle)
        for x, y in out.keypoints:
            patch = out.intensities[0, int(round(y)) - 1:int(round(y)) + 2, int(round(x)) - 1:int(round(x)) + 2]
            assert patch.sum() > 90.0  # the bright pixel moved to the transformed keypoint
        centres = (out.boxes[:, :2] + out.boxes[:, 2:]) / 2
        np.testing.assert_allclose(centres, out.keypoints, atol=1e-9)


def test_rotation_by_90_moves_right_of_centre_to_above_centre():
    h = w = 11
    out = apply_geometry(np.zeros((4, h, w)), np.array([[8.0, 5.0]]), np.array([[7.5, 4.5, 8.5, 5.5]]),
                         False, False, 90.0)
    np.testing.assert_allclose(out.keypoints, [[5.0, 2.0]], atol=1e-9)


def test_masks_give_exact_rotated_boxes(rng):
    h, w = 60, 60
    mask = np.zeros((1, h, w), bool)
    mask[0, 20:23, 15:45] = True  # a horizontal bar
    box = np.array([[14.5, 19.5, 44.5, 22.5]])
    kp = np.array([[29.5, 21.0]])
    out = apply_geometry(np.ones((4, h, w)), kp, box, False, False, 90.0, masks=mask)
    ys, xs = np.nonzero(out.masks[0])
    np.testing.assert_allclose(out.boxes[0], [xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5])
    assert out.boxes[0, 2] - out.boxes[0, 0] < 5 and out.boxes[0, 3] - out.boxes[0, 1] > 28  # now vertical


def test_instances_leaving_the_image_are_dropped():
    h, w = 20, 20
    kp = np.array([[1.0, 1.0], [10.0, 10.0]])
    boxes = np.concatenate([kp - 1, kp + 1], axis=1)
    out = apply_geometry(np.ones((4, h, w)), kp, boxes, False, False, 45.0)  # corner leaves the canvas
    assert out.keep.tolist() == [1]


def test_modes_draw_the_documented_parameters():
    seeds = range(200)
    polar = [draw_params("polar", np.random.default_rng(s)) for s in seeds]
    assert all(p["pol_angle_deg"] == p["image_angle_deg"] and p["pol_flip"] == (p["flip_h"] != p["flip_v"])
               for p in polar)
    conv = [draw_params("conventional", np.random.default_rng(s)) for s in seeds]
    assert all(p["pol_angle_deg"] == 0 and not p["pol_flip"] for p in conv)
    comb = [draw_params("combined", np.random.default_rng(s)) for s in seeds]
    assert np.mean([p["pol_angle_deg"] != p["image_angle_deg"] for p in comb]) == 1.0
    assert 0.35 < np.mean([p["pol_flip"] != (p["flip_h"] != p["flip_v"]) for p in comb]) < 0.65
    assert 0.4 < np.mean([p["flip_h"] for p in conv]) < 0.6
    assert draw_params("none", np.random.default_rng(0))["image_angle_deg"] == 0
    with pytest.raises(TypeError):
        draw_params("polar", 0)


def test_augment_is_deterministic_for_a_seed(rng):
    img = rng.uniform(0, 1, (4, 16, 16))
    kp = np.array([[8.0, 8.0]])
    box = np.array([[5.5, 5.5, 10.5, 10.5]])
    a = augment(img, kp, box, "combined", np.random.default_rng(7))
    b = augment(img, kp, box, "combined", np.random.default_rng(7))
    np.testing.assert_array_equal(a.intensities, b.intensities)
    assert a.params == b.params
    none = augment(img, kp, box, "none", np.random.default_rng(7))
    np.testing.assert_allclose(none.intensities, img, atol=1e-6)
    np.testing.assert_allclose(none.keypoints, kp)


def _crop_input(rng, with_masks):
    from detector.augment import Augmented

    h, w = 60, 80
    img = rng.uniform(0, 1, (4, h, w)).astype(np.float32)
    boxes = np.array([[9.5, 9.5, 19.5, 21.5], [49.5, 29.5, 69.5, 49.5]])
    masks = np.zeros((2, h, w), bool)
    for k, (x0, y0, x1, y1) in enumerate(boxes):
        masks[k, int(y0 + 0.5):int(y1 + 0.5), int(x0 + 0.5):int(x1 + 0.5)] = True
    kp = np.c_[(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2]
    return Augmented(img, kp, boxes, np.array([0, 1]), masks if with_masks else None)


@pytest.mark.parametrize("with_masks", [True, False])
def test_random_crop_moves_targets_with_the_window(rng, with_masks):
    from detector.augment import random_crop

    src = _crop_input(rng, with_masks)
    positives = 0
    for _ in range(40):
        out = random_crop(src, 32, rng)
        x0, y0 = out.params["crop_xy"]
        assert out.intensities.shape == (4, 32, 32)
        np.testing.assert_array_equal(out.intensities, src.intensities[:, y0:y0 + 32, x0:x0 + 32])
        np.testing.assert_allclose(out.keypoints, src.keypoints[out.keep] - [x0, y0])
        for k, orig in enumerate(out.keep):
            b = src.boxes[orig] - [x0, y0, x0, y0]
            expected = np.r_[np.clip(b[[0, 1]], -0.5, 31.5), np.clip(b[[2, 3]], -0.5, 31.5)]
            np.testing.assert_allclose(out.boxes[k], expected)  # the visible part's box
            if with_masks:
                np.testing.assert_array_equal(out.masks[k], src.masks[orig][y0:y0 + 32, x0:x0 + 32])
        positives += len(out.keep) > 0
    assert positives >= 25  # mostly placed on an instance (positive_fraction 0.8)


def test_random_crop_keeps_only_mostly_visible_instances(rng):
    from detector.augment import random_crop

    src = _crop_input(rng, True)
    for _ in range(60):
        out = random_crop(src, 24, rng, positive_fraction=0.0)
        x0, y0 = out.params["crop_xy"]
        for orig in range(2):
            seen = src.masks[orig][y0:y0 + 24, x0:x0 + 24].sum() / src.masks[orig].sum()
            kx, ky = src.keypoints[orig] - [x0, y0]
            centre_in = -0.5 <= kx < 23.5 and -0.5 <= ky < 23.5
            assert (orig in out.keep) == (centre_in and seen >= 0.5)
    # a window larger than the image is clamped to it
    assert random_crop(src, 500, rng).intensities.shape == (4, 60, 80)
    # no instance left (e.g. all rotated out): a plain window
    from detector.augment import Augmented

    empty = Augmented(src.intensities, np.zeros((0, 2)), np.zeros((0, 4)), np.zeros(0, int), np.zeros((0, 60, 80), bool))
    out = random_crop(empty, 32, rng)
    assert out.intensities.shape == (4, 32, 32) and len(out.keep) == 0 and out.masks.shape == (0, 32, 32)


def test_distractors_keep_clear_of_markers_and_are_reproducible(rng):
    from detector.augment import paste_distractors

    h, w = 120, 160
    s0 = np.full((h, w), 400.0) + rng.normal(0, 5, (h, w))
    stack = _stack(s0, 0.02 * s0, 0.0 * s0).astype(np.float32)
    avoid = np.array([[30.5, 20.5, 70.5, 60.5]])
    out = paste_distractors(stack, np.random.default_rng(3), 6, avoid, max_size=40)
    again = paste_distractors(stack, np.random.default_rng(3), 6, avoid, max_size=40)
    np.testing.assert_array_equal(out, again)
    assert out.dtype == np.float32 and out.shape == stack.shape
    # the markers' boxes, grown by 8 px, are untouched; elsewhere something was pasted
    np.testing.assert_array_equal(out[:, 13:69, 23:79], stack[:, 13:69, 23:79])
    changed = np.abs(out - stack).max(axis=0) > 20  # > 10 % of a channel: inside a shape
    assert changed.mean() > 0.01
    o0, o1, o2 = stokes_from_intensities(*out.astype(np.float64))
    d = dolp(o0, o1, o2)[changed]
    assert np.median(d) > 0.08  # polarized shapes on a weakly polarized (0.02) background
    np.testing.assert_array_equal(paste_distractors(stack, rng, 0, avoid), stack)
    with pytest.raises(TypeError):
        paste_distractors(stack, 3, 1)
