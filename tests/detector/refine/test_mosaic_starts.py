"""Where the mosaic fit starts when the per-angle fits give it no start near the cross
(detector.refine.mosaic): a box mostly saturated, and starts that all ended far off."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detector.refine import mosaic as mosaic_module
from detector.refine.mosaic import refine_cross_mosaic
from detector.refine.relief_start import box_centre_start
from detector.refine.view import LocalView
from detector.testing.synthetic_relief import draw_relief_cross
from detector.testing.synthetic_mosaic import K_SCALE, LAYOUT, mosaic_cross_case


def _saturate_panel(mosaic):
    """The mosaic clipped at 95 % of its median (the panel's level): the panel and the top
    face saturated, the darker walls not, as under the ring light's reflection in
    ``scenes/paper.yaml``; the clipped values and the saturated mask."""
    level = 0.95 * float(np.median(mosaic))
    return np.minimum(mosaic, level), mosaic >= level


@pytest.mark.parametrize("theta", [10.0, 37.0, 71.0])
def test_a_box_saturated_but_for_the_walls_is_fitted_from_its_clipped_images(rng, monkeypatch, theta):
    """With the panel and the top face clipped (most of the box), the NaN-masked start
    images leave too few pixels for a start (rejected: no relief fit to start from); started
    from the clipped images, the mosaic's fit of the walls' unclipped pixels lands on the top
    face's centre (within 0.1 px: the clean case's accuracy, test_mosaic.py)."""
    mosaic, box, c, p = mosaic_cross_case(rng, theta=theta)
    clipped, mask = _saturate_panel(mosaic)
    assert mask.mean() > 0.5
    view = LocalView(tuple(p), K_SCALE)
    fit = refine_cross_mosaic(clipped, LAYOUT, box, view, saturated=mask)
    assert fit.accepted, fit.reason
    assert math.hypot(fit.x - c[0], fit.y - c[1]) <= 0.1
    monkeypatch.setattr(mosaic_module, "CLIPPED_STARTS", False)
    before = refine_cross_mosaic(clipped, LAYOUT, box, view, saturated=mask)
    assert not before.accepted and before.reason.startswith("no relief fit to start from"), before.reason


def test_in_a_box_saturated_but_for_the_walls_the_arms_are_judged_against_the_pixels_noise(rng, monkeypatch):
    """Where a box is saturated but for its walls, the raw pixels' first differences
    (:func:`mosaic_noise_sigma`) read the walls' edges as noise (1.5-2x the drawn noise
    here); the arms' signal-to-noise test uses the fit's residuals' sigma per degree of
    freedom instead, which is the drawn noise (1.05-1.11x measured on these cases; bounds
    0.85-1.2), and the crosses are kept, within 0.1 px; the differences' estimate rejects
    some as "an arm is too faint" (two of the three when this was written; checked)."""
    from detector.refine.mosaic_images import mosaic_noise_sigma

    noise_dn, rejected_before = 20.0, 0
    for _ in range(3):
        clean, box, c, p = mosaic_cross_case(rng, noise_dn=0.0, theta=30.0)
        panel = float(np.median(clean))  # walls at half the contrast, then the noise
        clipped, mask = _saturate_panel(panel + 0.5 * (clean - panel) + rng.normal(0.0, noise_dn, clean.shape))
        assert mask.mean() > 0.9
        rows, cols = slice(int(2 * box[1]), int(2 * box[3])), slice(int(2 * box[0]), int(2 * box[2]))
        assert mosaic_noise_sigma(np.where(mask, np.nan, clipped)[rows, cols]) > 1.4 * noise_dn
        view = LocalView(tuple(p), K_SCALE)
        monkeypatch.setattr(mosaic_module, "ARM_NOISE_FROM_RESIDUALS", True)
        fit = refine_cross_mosaic(clipped, LAYOUT, box, view, saturated=mask)
        assert fit.accepted, fit.reason
        assert math.hypot(fit.x - c[0], fit.y - c[1]) <= 0.1
        assert 0.85 * noise_dn <= fit.quality["mosaic_arm_noise"] <= 1.2 * noise_dn
        monkeypatch.setattr(mosaic_module, "ARM_NOISE_FROM_RESIDUALS", False)
        before = refine_cross_mosaic(clipped, LAYOUT, box, view, saturated=mask)
        rejected_before += (not before.accepted) and before.reason.endswith("an arm is too faint")
    assert rejected_before >= 1


def test_in_a_box_saturated_but_for_the_walls_a_cross_with_an_arm_erased_is_rejected(rng, monkeypatch):
    """The same box (panel and top face clipped, walls at half contrast, noise 20 DN) with one
    arm erased beyond 6 px of the centre (its place as bright as the panel, so clipped): the
    clipped pixels are left out of the fit and cannot refute the arm, which the fit runs on
    across the crop, accepted (checked, with ARMS_SEEN off); the test that an arm's walls be
    seen in unclipped pixels (1 % of them here, 23-35 % on the renders' saturated markers)
    rejects it."""
    clean, box, c, p = mosaic_cross_case(rng, noise_dn=0.0, theta=30.0)
    panel = float(np.median(clean))
    image = panel + 0.5 * (clean - panel)
    rows, cols = np.mgrid[:image.shape[0], :image.shape[1]]
    x, y = (cols - 0.5) / 2.0 - c[0], (rows - 0.5) / 2.0 - c[1]  # per-angle px from the centre
    u = (math.cos(math.radians(30.0)), -math.sin(math.radians(30.0)))  # the first bar's arm, y down
    along, across = x * u[0] + y * u[1], -x * u[1] + y * u[0]
    image = np.where((along > 6.0) & (np.abs(across) < 8.0), panel, image)
    clipped, mask = _saturate_panel(image + rng.normal(0.0, 20.0, image.shape))
    view = LocalView(tuple(p), K_SCALE)
    fit = refine_cross_mosaic(clipped, LAYOUT, box, view, saturated=mask)
    assert not fit.accepted, (fit.x - c[0], fit.y - c[1])
    monkeypatch.setattr(mosaic_module, "ARMS_SEEN", False)
    without = refine_cross_mosaic(clipped, LAYOUT, box, view, saturated=mask)
    assert without.accepted, without.reason


def test_the_box_centre_start_finds_the_bars_directions(rng):
    """On a drawn cross (DoLP-like: bright walls on a dark panel, off-axis p) at a known
    angle, the box's start has its centre at the box's centre and its axes within 1 degree
    of the bars' (the scan's step is 0.5)."""
    for theta in rng.uniform(0.0, 180.0, 5):
        c = np.array([40.0, 40.0]) + rng.uniform(-0.5, 0.5, 2)
        p = rng.uniform(-1.5, 1.5, 2)
        image = draw_relief_cross(shape=(81, 81), centre=c, angles_deg=(theta, theta + 90), bar_width=0.5 * K_SCALE,
                                  arm_length=10 * K_SCALE, draft=0.13 * K_SCALE, height_vector=p, blur_sigma=0.6,
                                  background=0.02, wall_levels=rng.uniform(0.2, 0.4, 4), top_level=0.02)
        image = image + rng.normal(0.0, 0.02, image.shape)
        box = (c[0] - 36, c[1] - 36, c[0] + 36, c[1] + 36)
        start = box_centre_start(image, box, LocalView(tuple(p), K_SCALE))
        np.testing.assert_allclose(np.add(start.origin, start.centre), c, atol=1e-9)
        # draw_relief_cross's angles are counter-clockwise as seen (y up); the start's are y down
        found = sorted(math.degrees(-phi) % 180.0 for phi in start.phis)
        wanted = sorted(a % 180.0 for a in (theta, theta + 90))
        for f, w in zip(found, wanted):
            assert min(abs(f - w), 180.0 - abs(f - w)) <= 1.0, (found, wanted)


@pytest.mark.parametrize("theta", [15.0, 52.0])
def test_where_every_start_ended_far_off_the_box_centre_start_finds_the_cross(rng, monkeypatch, theta):
    """BOX_START "far" (not the default: measured, not adopted, docs/validation.md): where
    every per-angle fit ended far from the box's centre (on a weave's edge, in the renders;
    made so here by calling every start far), the fit from the box's own start lands on the
    top face's centre (within 0.1 px); without it (the default) the cross is rejected."""
    mosaic, box, c, p = mosaic_cross_case(rng, theta=theta)
    view = LocalView(tuple(p), K_SCALE)
    monkeypatch.setattr(mosaic_module, "_far_from_box_centre", lambda centre, box: True)
    monkeypatch.setattr(mosaic_module, "BOX_START", "far")
    fit = refine_cross_mosaic(mosaic, LAYOUT, box, view)
    assert fit.accepted, fit.reason
    assert fit.quality["mosaic_start"] == len(mosaic_module.START_IMAGES)  # the box's start
    assert math.hypot(fit.x - c[0], fit.y - c[1]) <= 0.1
    monkeypatch.setattr(mosaic_module, "BOX_START", "off")
    before = refine_cross_mosaic(mosaic, LAYOUT, box, view)
    assert not before.accepted and before.reason.startswith("no start within"), before.reason


def test_where_every_fit_was_rejected_the_box_centre_start_is_tried(rng, monkeypatch):
    """BOX_START "rejected": where the per-angle starts lie near the box's centre but every
    fit from them is rejected (made so here: one start 5 px off the centre between two arms,
    its axes 20 degrees off, whose fit the "far" rule keeps and rejects), the box's own start
    is fitted too and lands on the top face's centre (within 0.1 px)."""
    from detector.refine.relief import ReliefFit

    mosaic, box, c, p, phis = mosaic_cross_case(rng, theta=30.0, with_axes=True)
    view = LocalView(tuple(p), K_SCALE)
    wrong = tuple(phi + math.radians(20.0) for phi in phis)
    off = c + 5.0 * np.array([math.cos(phis[0] + math.pi / 4), math.sin(phis[0] + math.pi / 4)])
    start = ReliefFit(centre=off, p=np.zeros(2), cov=np.zeros((4, 4)), phis=wrong, s=0.8, arms=(30.0,) * 4,
                      geometry=[], amplitudes={}, residual_variance=1.0, n_pixels=0, success=True, view=True)
    monkeypatch.setattr(mosaic_module, "_start_fits", lambda *args: ([("s0", start, (0.0, 0.0))], [], None))
    monkeypatch.setattr(mosaic_module, "VIEW_ARMS_RETRY", False)
    monkeypatch.setattr(mosaic_module, "BOX_START", "far")
    far = refine_cross_mosaic(mosaic, LAYOUT, box, view)
    assert not far.accepted, (far.x - c[0], far.y - c[1])
    monkeypatch.setattr(mosaic_module, "BOX_START", "rejected")
    fit = refine_cross_mosaic(mosaic, LAYOUT, box, view)
    assert fit.accepted, fit.reason
    assert fit.quality["mosaic_start"] == len(mosaic_module.START_IMAGES)
    assert math.hypot(fit.x - c[0], fit.y - c[1]) <= 0.1


@pytest.mark.parametrize("arms", [(30.0, 31.0, 2.0, 2.0), (2.0, 29.0, 1e7, 30.0)])
def test_a_start_whose_arms_ran_off_is_fitted_again_with_the_views_arms(rng, monkeypatch, arms):
    """A per-angle start at the right place and axes whose arms ran off (one bar's at the
    2 px bound, or one of 1e7 px and one of 2: seen in the renders) lays the mosaic's band
    along those arms, and its fit is rejected (made so here; checked); where every fit is
    rejected the near starts are fitted again with the view's arms (VIEW_ARMS_RETRY), which
    lands on the top face's centre (within 0.1 px)."""
    from detector.refine.relief import ReliefFit

    mosaic, box, c, p, phis = mosaic_cross_case(rng, theta=25.0, with_axes=True, weave=True)
    view = LocalView(tuple(p), K_SCALE)
    start = ReliefFit(centre=c + 0.3, p=np.zeros(2), cov=np.zeros((4, 4)), phis=phis, s=0.8, arms=arms,
                      geometry=[], amplitudes={}, residual_variance=1.0, n_pixels=0, success=True, view=True)
    monkeypatch.setattr(mosaic_module, "_start_fits", lambda *args: ([("dolp", start, (0.0, 0.0))], [], None))
    monkeypatch.setattr(mosaic_module, "VIEW_ARMS_RETRY", False)
    before = refine_cross_mosaic(mosaic, LAYOUT, box, view)
    assert not before.accepted, (before.x - c[0], before.y - c[1])
    monkeypatch.setattr(mosaic_module, "VIEW_ARMS_RETRY", True)
    fit = refine_cross_mosaic(mosaic, LAYOUT, box, view)
    assert fit.accepted, fit.reason
    assert math.hypot(fit.x - c[0], fit.y - c[1]) <= 0.1
