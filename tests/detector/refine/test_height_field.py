"""The projected height vector pooled over an image's markers (``detector.refine.height_field``).

Known answers: the exact ``p`` of a calibrated pinhole view (:class:`MarkerView`, which
casts rays and projects; no code shared with the field) of a flat panel, straight on and
tilted; the pooled fit's noise against the least-squares prediction variance; relief
crosses drawn by ``detector.testing.synthetic_relief.draw_relief_cross`` at the view's ``p``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from detector.refine import ModelParams, estimate_panel, refine_cross, refine_crosses
from detector.refine.height_field import (MIN_MARKERS_CONSTANT, MIN_MARKERS_FULL, FieldView, fit_height_field,
                                          fit_panel)
from detector.refine.view import MarkerDims, MarkerView
from detector.testing.synthetic_relief import draw_relief_cross

F_PX, DISTANCE = 1811.6, 550.0
K = np.array([[F_PX, 0, 511.5], [0, F_PX, 374.5], [0, 0, 1.0]])
FRAME = ((40.0, 40.0), (983.0, 709.0))  # where markers may lie, px (a half-resolution frame)


def _view(tilt_deg: float, azimuth_deg: float = 30.0, dist=None, radius=None) -> MarkerView:
    """Camera DISTANCE mm from the panel's origin, looking at it, tilted about the panel's
    axis at ``azimuth_deg``."""
    tilt, az = math.radians(tilt_deg), math.radians(azimuth_deg)
    down = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])
    r_tilt, _ = cv2.Rodrigues(np.array([math.cos(az), math.sin(az), 0.0]) * tilt)
    rot = down @ r_tilt.T
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = rot, -rot @ (r_tilt @ np.array([0.0, 0.0, DISTANCE]))
    return MarkerView(K, np.zeros(5) if dist is None else np.asarray(dist, float), w2c, radius, MarkerDims())


@pytest.mark.parametrize("tilt, dist", [(0.0, None), (25.0, None), (25.0, [-0.02, 0, 0, 0, 0])])
def test_the_field_of_seven_markers_is_the_views_p_everywhere(rng, tilt, dist):
    """Seven exact p's of a flat panel give the field to the first order in h/Z: at 50
    other places within 0.3 % of |p| (h/Z = 1.5/550) plus distortion's change of scale
    (3 k1 r^2 ~ 0.5 % at the corners) -- far below the relief fit's 0.1 px."""
    view = _view(tilt, dist=dist)
    markers = rng.uniform(*FRAME, size=(7, 2))
    field = fit_height_field(markers, [view.height_vector(*m) for m in markers])
    assert field.parameters == 5 and field.inliers == 7
    for u in rng.uniform(*FRAME, size=(50, 2)):
        p = view.height_vector(*u)
        allowed = (DIMS_RATIO + (0.006 if dist else 0.0)) * np.hypot(*p)
        assert np.hypot(*(field.height_vector(*u) - p)) <= allowed


DIMS_RATIO = MarkerDims().height_mm / DISTANCE


def test_pooled_noise_is_the_least_squares_prediction_noise_and_a_wrong_marker_does_not_pull(rng):
    """Markers' p with Gaussian noise sigma per component, one of seven 3 px off (a fit
    on the wrong wall): at the six others the field's RMS error is the least-squares
    prediction's, sigma sqrt(2 P / N) for P = 5 parameters and N = 12 components (the
    outlier dropped, least squares on the rest; 15 % allowed for the RMS estimate of 1200 squared errors and a rare outlier kept), and the wrong marker's
    field value stays near its truth, not its 3 px."""
    sigma, trials = 0.15, 100
    view = _view(20.0)
    errors, pulled = [], []
    for _ in range(trials):
        markers = rng.uniform(*FRAME, size=(7, 2))
        truth = np.array([view.height_vector(*m) for m in markers])
        measured = truth + rng.normal(0.0, sigma, truth.shape)
        wrong = rng.normal(size=2)
        measured[0] = truth[0] + 3.0 * wrong / np.linalg.norm(wrong)
        field = fit_height_field(markers, measured)
        fitted = np.array([field.height_vector(*m) for m in markers])
        errors.extend(np.sum((fitted[1:] - truth[1:]) ** 2, axis=1))
        pulled.append(np.hypot(*(fitted[0] - truth[0])))
    rms = math.sqrt(np.mean(errors))
    expected = sigma * math.sqrt(2 * 5 / 12)
    assert rms <= 1.15 * expected, (rms, expected)
    assert np.median(pulled) <= 2.0 * expected and np.quantile(pulled, 0.95) < 1.0, np.quantile(pulled, [0.5, 0.95])


def test_too_few_markers_are_not_pooled_and_few_take_kappa_constant(rng):
    view = _view(0.0)
    markers = rng.uniform(*FRAME, size=(MIN_MARKERS_FULL, 2))
    ps = [view.height_vector(*m) for m in markers]
    assert fit_height_field(markers[:MIN_MARKERS_CONSTANT - 1], ps[:MIN_MARKERS_CONSTANT - 1]) is None
    few = fit_height_field(markers[:MIN_MARKERS_FULL - 1], ps[:MIN_MARKERS_FULL - 1])
    assert few.parameters == 3 and few.k[1:] == (0.0, 0.0)
    # straight on, kappa is constant: the three numbers are exact
    np.testing.assert_allclose(few.height_vector(*markers[-1]), ps[-1], atol=1e-9)
    with pytest.raises(ValueError, match="differ in shape"):
        fit_height_field(markers, ps[:2])


def test_a_field_view_refits_like_the_view_it_came_from(rng):
    """A relief cross of a tilted panel refined with the :class:`FieldView` of the field
    pooled from seven exact p's (and the view's bar widths) lands where the calibrated
    view's own relief fit does, within the field's first-order error bound (h/Z |p|, the
    first test; the centre follows p one to one)."""
    view = _view(25.0, azimuth_deg=200.0)
    markers = rng.uniform(*FRAME, size=(7, 2))
    field = fit_height_field(markers, [view.height_vector(*m) for m in markers])
    centre = np.array([700.0, 500.0]) + rng.uniform(-0.5, 0.5, 2)
    phis = (math.radians(-20.0), math.radians(-110.0))  # the angles (20, 110) deg, y down (Convention)
    g1, g2 = view.bar_geometry(*centre, phis)
    image = np.full((750, 1024), 1.0)
    ox, oy = int(centre[0]) - 40, int(centre[1]) - 40
    image[oy:oy + 81, ox:ox + 81] = draw_relief_cross(
        (81, 81), centre - (ox, oy), (20.0, 110.0), g1.width, 20.0 * g1.width, g1.draft,
        view.height_vector(*centre), 0.15, 1.0, (0.6, 0.4, 0.8, 0.5))
    image += rng.normal(0.0, 0.02, image.shape)
    box = (ox + 4, oy + 4, ox + 77, oy + 77)
    own = refine_cross(image, box, view=view)
    pooled = refine_cross(image, box, view=FieldView(field, ((phis[0], g1), (phis[1], g2)), view.dims))
    assert own.accepted and pooled.accepted, (own.reason, pooled.reason)
    bound = DIMS_RATIO * np.hypot(*own.height_vector)
    assert math.hypot(pooled.x - own.x, pooled.y - own.y) <= bound
    assert np.hypot(*np.subtract(pooled.height_vector, own.height_vector)) <= bound


def _marker_images(view: MarkerView, rng, count: int):
    """``count`` markers on the panel of ``view`` at random places and in-plane rotations:
    their top-face centres (px), bar directions (radians, y down) and tip-to-tip lengths
    (px), by projecting the 3-D tips (no local Jacobian: independent of fit_panel's)."""
    centres, phis, lengths = [], [], []
    for u in rng.uniform(*FRAME, size=(count, 2)):
        top, _ = view.top_point(*u)
        a = rng.uniform(0, math.pi)
        ends = []
        for e in ((math.cos(a), math.sin(a), 0.0), (-math.sin(a), math.cos(a), 0.0)):
            half = 0.5 * view.dims.size_mm * np.array(e)
            ends.append(view.project(np.stack([top + half, top - half])))
        centres.append(u)
        phis.append([math.atan2(*(q[0] - q[1])[::-1]) for q in ends])
        lengths.append([np.hypot(*(q[0] - q[1])) for q in ends])
    return np.array(centres), np.array(phis), np.array(lengths)


@pytest.mark.parametrize("tilt", [0.0, 25.0])
def test_the_panel_pose_from_its_markers_sizes_gives_the_views_p(rng, tilt):
    """With the intrinsics known, seven markers' projected arm lengths give the panel's
    pose and so every marker's p: to 0.3 % of |p| (the tips' perspective beyond the local
    Jacobian is second order) and the tilt to 0.05 deg; one marker measured 30 % short (a
    fit on the wrong wall) is left out and changes neither."""
    view = _view(tilt, azimuth_deg=200.0)
    centres, phis, lengths = _marker_images(view, rng, 7)
    true_tilt = math.degrees(math.acos(abs(view.world_to_camera[2, 2])))
    for wrong in (False, True):
        measured = lengths.copy()
        if wrong:
            measured[3] *= 0.7
        panel = fit_panel(centres, phis, measured, view.K, view.dist, view.dims)
        assert panel.inliers == 7 - wrong
        assert panel.tilt_deg == pytest.approx(true_tilt, abs=0.05)
        for u in rng.uniform(*FRAME, size=(20, 2)):
            p = view.height_vector(*u)
            assert np.hypot(*(panel.view.height_vector(*u) - p)) <= DIMS_RATIO * np.hypot(*p) + 1e-3


def test_refine_crosses_with_intrinsics_finds_the_top_face_centres_without_a_pose(rng):
    """Five relief crosses of a panel facing the camera (its image a scaled copy: one arm
    length, right angles), drawn at the view's p (0-2 px, radial), widths and draft, with
    noise. From the image alone the relief fit's p is ambiguous (a wall strip with the top
    face the colour of the panel reads the same from either side); given the intrinsics,
    the panel's pose fitted to the markers' sizes gives each p, and the centres meet issue
    10's goal for renders (median <= 0.1 px, max <= 0.3 px to the top-face centres; the
    panel's tilt is ~1-2 deg off from arm lengths measured to ~1 %); the fits say the p
    came from the pooled markers, not a view."""
    view = _view(0.0)
    image = np.full((750, 1024), 1.0)
    truth, boxes = [], []
    for k, (u, v) in enumerate([(110.0, 100.0), (900.0, 120.0), (520.0, 380.0), (130.0, 640.0), (880.0, 650.0)]):
        centre = np.array([u, v]) + rng.uniform(-0.5, 0.5, 2)
        phi = math.radians(15.0 + 13 * k)
        (g, _) = view.bar_geometry(*centre, [-phi, -phi - 0.5 * math.pi])
        ox, oy = int(centre[0]) - 40, int(centre[1]) - 40
        scale = g.width / view.dims.bar_width_mm
        image[oy:oy + 81, ox:ox + 81] = draw_relief_cross(
            (81, 81), centre - (ox, oy), (math.degrees(phi), math.degrees(phi) + 90.0), g.width,
            0.5 * view.dims.size_mm * scale, g.draft, view.height_vector(*centre), 0.15, 1.0,
            rng.uniform(0.4, 1.0, 4), mirror_levels=None)
        truth.append(centre)
        boxes.append((ox + 3, oy + 3, ox + 78, oy + 78))
    image += rng.normal(0.0, 0.02, image.shape)
    fits = refine_crosses(image, boxes, params=ModelParams(relief="image"), intrinsics=(view.K, view.dist))
    for fit in fits:
        assert fit.accepted, fit.reason
        assert not fit.view and fit.quality["pooled_markers"] >= MIN_MARKERS_CONSTANT and "panel_tilt_deg" in fit.quality
    errors = [math.hypot(fit.x - centre[0], fit.y - centre[1]) for fit, centre in zip(fits, truth)]
    assert np.median(errors) <= 0.1 and max(errors) <= 0.3, errors
    # the same pose as a view of its own, for another image of the capture (e.g. its DoLP)
    panel = estimate_panel(image, boxes, (view.K, view.dist))
    again = refine_crosses(image, boxes, view=panel.view)
    assert panel.inliers == 5 and [(f.x, f.y) for f in again] == [(f.x, f.y) for f in fits]
    assert estimate_panel(image, boxes[:MIN_MARKERS_CONSTANT - 1], (view.K, view.dist)) is None
