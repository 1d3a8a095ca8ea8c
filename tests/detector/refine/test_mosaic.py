"""The relief fit on a DoFP mosaic's own pixels (detector.refine.mosaic) on analytic crosses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detector.refine import refine_cross
from detector.refine.mosaic import per_angle_images, refine_cross_mosaic, stokes_factors
from detector.refine.view import LocalView, MarkerDims
from detector.testing.synthetic import draw_relief_cross

DIMS = MarkerDims()
K_SCALE = 3.29  # per-angle px per mm (the default scene at half resolution)
LAYOUT = ((90, 45), (135, 0))


def _mosaic_case(rng, noise_dn: float = 4.0):
    """A molded cross drawn on the mosaic's own grid (each pixel at its own place, twice the
    per-angle resolution): S0 with dark walls, S1 and S2 with walls polarized across their
    direction, mixed per pixel by its polarizer, plus Gaussian noise. Returns the mosaic,
    the per-angle box, the per-angle top-face centre and p."""
    c = np.array([40.0, 40.0]) + rng.uniform(-0.5, 0.5, 2)  # per-angle px
    theta = rng.uniform(0, 90)
    p = rng.uniform(-1.5, 1.5, 2)
    # each wall (facing +n1, -n1, +n2, -n2) polarized along its own direction in the image
    normals = [theta + 90, theta - 90, theta + 180, theta]
    strength = rng.uniform(150.0, 300.0, 4)
    s1_walls = strength * np.cos(np.deg2rad(2 * np.array(normals)))
    s2_walls = strength * np.sin(np.deg2rad(2 * np.array(normals)))
    common = dict(shape=(162, 162), centre=2 * c + 0.5, angles_deg=(theta, theta + 90), bar_width=2 * 0.5 * K_SCALE,
                  arm_length=2 * 10 * K_SCALE, draft=2 * DIMS.draft_extension_mm * K_SCALE, height_vector=2 * p,
                  blur_sigma=0.3)
    s0 = draw_relief_cross(background=2000.0, wall_levels=-rng.uniform(300.0, 700.0, 4), **common)
    s1 = draw_relief_cross(background=30.0, wall_levels=s1_walls, **common)
    s2 = draw_relief_cross(background=-10.0, wall_levels=s2_walls, **common)
    rows, cols = np.mgrid[:162, :162]
    f = stokes_factors(LAYOUT, rows.ravel(), cols.ravel()).reshape(162, 162, 3)
    mosaic = f[..., 0] * s0 + f[..., 1] * s1 + f[..., 2] * s2 + rng.normal(0.0, noise_dn, (162, 162))
    box = (c[0] - 36, c[1] - 36, c[0] + 36, c[1] + 36)
    return mosaic, box, c, p


def test_stokes_factors_give_malus_law():
    """A pixel behind a polarizer at t sees (S0 + S1 cos 2t + S2 sin 2t) / 2: fully polarized
    light at angle a gives S0 cos^2(t - a) (Malus), for every cell of the layout."""
    rows, cols = np.array([0, 0, 1, 1]), np.array([0, 1, 0, 1])
    f = stokes_factors(LAYOUT, rows, cols)
    for a in (0.0, 30.0, 100.0):
        s = np.array([1.0, math.cos(math.radians(2 * a)), math.sin(math.radians(2 * a))])
        t = np.deg2rad([LAYOUT[0][0], LAYOUT[0][1], LAYOUT[1][0], LAYOUT[1][1]])
        np.testing.assert_allclose(f @ s, np.cos(t - math.radians(a)) ** 2, atol=1e-12)


def test_mosaic_fit_finds_the_top_face_centre_better_than_the_demosaiced_dolp(rng):
    """On crosses drawn on the mosaic's grid (edges sharper than a superpixel, as at half
    resolution), the fit on the raw pixels lands within 0.1 px of the top-face centre (the
    issue's figure), and closer than the relief fit on the bilinear-demosaiced DoLP of the
    same mosaic (whose false polarization at the walls it fits)."""
    errors, dolp_errors = [], []
    for _ in range(2):  # ~5 s each on one core
        mosaic, box, c, p = _mosaic_case(rng)
        view = LocalView(tuple(p), K_SCALE)
        fit = refine_cross_mosaic(mosaic, LAYOUT, box, view)
        assert fit.accepted, fit.reason
        assert fit.profile == "mosaic" and fit.view
        errors.append(math.hypot(fit.x - c[0], fit.y - c[1]))
        dolp = refine_cross(per_angle_images(mosaic, LAYOUT, None)["dolp"], box, view=view)
        dolp_errors.append(math.hypot(dolp.x - c[0], dolp.y - c[1]) if dolp.accepted else math.inf)
        np.testing.assert_allclose(fit.base_centre, (fit.x - p[0], fit.y - p[1]), atol=1e-9)
    assert max(errors) <= 0.1, errors
    assert sum(errors) < sum(dolp_errors), (errors, dolp_errors)  # measured 0.01-0.04 against 0.23-0.33 px


@pytest.mark.slow
def test_mosaic_fit_reports_the_scatter_of_its_centre(rng):
    """The same cross under 12 noise draws: the centres' scatter is what the fit's covariance
    says (the RMS of the standardised errors about their mean, 22 degrees of freedom, within
    0.55-1.5: outside it with probability 1.4e-3 for a right covariance: 6.8e-4 each side). ~40 s."""
    base = np.random.default_rng(11)
    mosaic0, box, c, p = _mosaic_case(base, noise_dn=0.0)
    view = LocalView(tuple(p), K_SCALE)
    centres, sigmas = [], []
    for _ in range(12):
        mosaic = mosaic0 + rng.normal(0.0, 12.0, mosaic0.shape)
        fit = refine_cross_mosaic(mosaic, LAYOUT, box, view)
        assert fit.accepted, fit.reason
        centres.append((fit.x, fit.y))
        sigmas.append(np.sqrt(np.diag(fit.cov)))
    centres, sigmas = np.array(centres), np.array(sigmas)
    z = (centres - centres.mean(axis=0)) / sigmas
    rms = float(np.sqrt(np.sum(z ** 2) / (z.size - 2)))
    assert 0.55 <= rms <= 1.5, rms


def test_the_fast_detectors_mosaic_refine_is_the_mosaic_fit_on_the_boxs_raw_pixels(rng):
    """``moldsim detect --image mosaic`` (the fast detector's per-box refine): the mosaic fit
    on the box's raw superpixels (cut with a margin, black level subtracted) lands where
    the fit on the whole mosaic does (the crop's bilinear starts differ at its border only,
    so the optimum is the same to the optimiser's tolerance)."""
    from detector.fast.pipeline import FastDetector

    mosaic, box, c, p = _mosaic_case(rng)
    view = LocalView(tuple(p), K_SCALE)
    whole = refine_cross_mosaic(mosaic, LAYOUT, box, view)
    centre, ok = FastDetector._refine(mosaic + 64.0, LAYOUT, np.array(box), 64.0, "mosaic", "model", view,
                                      np.array([np.nan, np.nan]))
    assert whole.accepted and ok
    np.testing.assert_allclose(centre, (whole.x, whole.y), atol=1e-3)


def test_a_box_without_a_cross_is_rejected_with_a_reason(rng):
    mosaic = 1000.0 + rng.normal(0.0, 5.0, (162, 162))
    fit = refine_cross_mosaic(mosaic, LAYOUT, (4, 4, 76, 76), LocalView((0.5, 0.3), K_SCALE))
    assert not fit.accepted and fit.reason
    assert math.isnan(fit.x)


def test_bad_mosaic_input_is_a_value_error():
    with pytest.raises(ValueError, match="even sides"):
        refine_cross_mosaic(np.zeros((11, 12)), LAYOUT, (1, 1, 5, 5), LocalView((0.0, 0.0), K_SCALE))
    with pytest.raises(ValueError, match="saturated"):
        refine_cross_mosaic(np.zeros((12, 12)), LAYOUT, (1, 1, 5, 5), LocalView((0.0, 0.0), K_SCALE),
                            saturated=np.zeros((6, 6), bool))


@pytest.mark.slow
@pytest.mark.render
def test_mosaic_fit_on_the_clean_renders_burst_meets_the_issue_goal(renderer, tmp_path):
    """Issue 10's goal on ``scenes/checks/relief_clean.yaml`` as it is (textureless panel,
    seven crosses to the frame's corners, 10-frame burst) through ``moldsim score --image
    mosaic``: at most one of seven rejected, median distance to the top-face centre
    <= 0.1 px, max <= 0.3 px. Measured (a development figure: this scene chose the residual
    test) 6/7, 0.053 / 0.129 px; the relief fit on the same burst's DoLP 3/7, 0.244 /
    3.754 px (docs/refiner.md). ~4 min."""
    import csv
    import subprocess
    import sys

    data, report = tmp_path / "clean", tmp_path / "score"
    subprocess.run([sys.executable, "-m", "moldsim.cli", "generate", "scenes/checks/relief_clean.yaml", "--count",
                    "1", "--seed", "0", "--out", str(data), "--no-progress"],
                   check=True)
    subprocess.run([sys.executable, "-m", "moldsim.cli", "score", str(data), "--image", "mosaic", "--out", str(report),
                    "--no-progress"], check=True)
    rows = list(csv.DictReader((report / "markers.csv").open()))
    assert len(rows) == 7 and {r["run"] for r in rows} == {"mosaic/model/10f"}
    errors = np.array([float(r["err"]) for r in rows if r["accepted"] == "True"])
    assert errors.size >= 6, [r["reason"] for r in rows]
    assert np.median(errors) <= 0.1 and errors.max() <= 0.3, errors
