"""The relief fit on a DoFP mosaic's own pixels (detector.refine.mosaic) on analytic crosses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detector.refine import refine_cross
from detector.refine.mosaic import per_angle_images, refine_cross_mosaic, stokes_factors
from detector.refine.mosaic_band import prepare_start
from detector.refine.view import LocalView
from detector.testing.synthetic_mosaic import K_SCALE, LAYOUT, mosaic_cross_case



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
        mosaic, box, c, p = mosaic_cross_case(rng)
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
    mosaic0, box, c, p = mosaic_cross_case(base, noise_dn=0.0)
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


def _twill_case(rng, theta: float, weave_angle: float):
    """A cross on a two-level 2/2 twill (tows 10 per-angle px, S0 +-400 DN about 2000, its
    polarization 2 %; the walls 300-700 DN dark) with 0.3 % of the raw pixels fireflies
    (+3000 DN): the weave's tows are in every raw pixel of the band and not in the relief
    model."""
    mosaic, box, c, p = mosaic_cross_case(rng, weave=True, theta=theta, weave_angle=weave_angle)
    return mosaic + 3000.0 * (rng.random(mosaic.shape) < 0.003), box, c, p


@pytest.mark.slow
def test_mosaic_fit_on_a_twill_keeps_no_centre_off_the_cross(rng):
    """Crosses whose bars cross the weave's tows obliquely (25-65 degrees from its axes):
    whatever the fit keeps is within 0.5 px of the top-face centre (measured: 6 of 6 such
    crosses rejected, their per-angle start fits all off the cross; a fit whose second bar
    followed a weave's edge is refused by MAX_SKEW_DEG). ~2 min."""
    for _ in range(3):
        weave_angle = rng.uniform(-10, 10)
        mosaic, box, c, p = _twill_case(rng, weave_angle + rng.uniform(25, 65), weave_angle)
        fit = refine_cross_mosaic(mosaic, LAYOUT, box, LocalView(tuple(p), K_SCALE))
        if fit.accepted:
            assert math.hypot(fit.x - c[0], fit.y - c[1]) <= 0.5, fit


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="known: a bar along a weave's edge is fitted onto the edge (issue 10 note)")
def test_mosaic_fit_on_a_twill_along_the_cross_keeps_no_centre_off_it():
    """A cross whose bars run along the weave's axes (within 3 degrees): measured, the fit
    puts one bar on a tow's edge beside it and keeps a centre 3.4 px off (every accepted
    start there; the two starts near the centre rank lower). ~1 min."""
    rng = np.random.default_rng(5)
    for _ in range(3):  # the third draw of this seed: theta 4.6 degrees, the weave's within 3
        mosaic, box, c, p = _twill_case(rng, None, None)
    fit = refine_cross_mosaic(mosaic, LAYOUT, box, LocalView(tuple(p), K_SCALE))
    assert not fit.accepted or math.hypot(fit.x - c[0], fit.y - c[1]) <= 0.5, fit


def test_hops_across_the_bars_bring_a_top_face_put_on_a_wall_back(rng, monkeypatch):
    """Started 2 px across bar 1 (its top face on the wall beside it), the least squares
    stay in that local minimum, 1.9 px off, and pass every acceptance test (measured); the
    hops (the cost scanned across each bar, ``detector.refine.relief.hop_costs``) find the
    top face and the fit lands within 0.01 px of it."""
    from types import SimpleNamespace

    from detector.refine import mosaic as mosaic_module
    from detector.refine.model import ModelParams

    mosaic, box, c, p, phis = mosaic_cross_case(rng, with_axes=True)
    view = LocalView(tuple(p), K_SCALE)
    origin = (round(c[0]), round(c[1]))
    across = 2.0 * np.array([-math.sin(phis[0]), math.cos(phis[0])])
    start = SimpleNamespace(centre=np.subtract(c, origin) + across, phis=phis, arms=(32.9,) * 4, s=0.8)
    errors = {}
    for hops in (0, mosaic_module.MOSAIC_HOPS):
        monkeypatch.setattr(mosaic_module, "MOSAIC_HOPS", hops)
        # the texture-tolerant fit (cells, reweighting; no texture column: the panel is plain)
        prepared = prepare_start(mosaic, LAYOUT, None, box, view, start, origin, np.zeros(2), tolerant=True,
                                 project_cells=mosaic_module.PROJECT_CELLS)
        fit = mosaic_module._fit_from(prepared, box, view, ModelParams())
        errors[hops] = math.hypot(fit.x - c[0], fit.y - c[1]) if not isinstance(fit, str) else fit
    assert errors[mosaic_module.MOSAIC_HOPS] <= 0.01, errors
    assert not isinstance(errors[0], str) and errors[0] > 1.0, errors  # the minimum the hops leave


def _fit_started(mosaic, box, view, c, phis, across_px: float, arms: float, monkeypatch, tolerant: bool = False):
    """The mosaic fit (plain or texture-tolerant, no hops) started ``across_px`` across bar 1
    from the top face: ``(CrossFit or reason, MosaicStart, ReliefFit)``."""
    from types import SimpleNamespace

    from detector.refine import mosaic as mosaic_module
    from detector.refine.model import ModelParams

    monkeypatch.setattr(mosaic_module, "MOSAIC_HOPS", 0)
    origin = (round(c[0]), round(c[1]))
    across = across_px * np.array([-math.sin(phis[0]), math.cos(phis[0])])
    start = SimpleNamespace(centre=np.subtract(c, origin) + across, phis=phis, arms=(arms,) * 4, s=0.8)
    prepared = prepare_start(mosaic, LAYOUT, None, box, view, start, origin, np.zeros(2), tolerant,
                             project_cells=mosaic_module.PROJECT_CELLS)
    outcome, relief = mosaic_module._fit_and_judge(prepared, box, view, ModelParams())
    return outcome, prepared, relief


def test_relief_residuals_are_the_fits_own_and_least_at_the_fit(rng, monkeypatch):
    """``relief_residuals`` on the fit's own band, at its parameters, give its residual sum of
    squares (the residual variance times the degrees of freedom, which differ by the fit's
    ~50 parameters in ~9600 pixels: 1 %), and moving the centre 0.05 px any way raises it."""
    from dataclasses import replace

    from detector.refine.relief import relief_residuals

    mosaic, box, c, p, phis = mosaic_cross_case(rng, with_axes=True)
    view = LocalView(tuple(p), K_SCALE)
    _, prepared, relief = _fit_started(mosaic, box, view, c, phis, 0.0, 32.9, monkeypatch)

    def cost(fit):
        r = relief_residuals(prepared.pixels, prepared.use, prepared.xx, prepared.yy, fit, view.dims,
                             prepared.geometry, stokes_factors=prepared.factors)
        return float(r @ r)

    at_fit = cost(relief)
    assert at_fit == pytest.approx(relief.residual_variance * relief.n_pixels, rel=0.01)
    for step in ((0.05, 0.0), (-0.05, 0.0), (0.0, 0.05), (0.0, -0.05)):
        assert cost(replace(relief, centre=relief.centre + np.array(step))) > at_fit


@pytest.mark.parametrize("tolerant", [False, True])
def test_of_two_accepted_fits_the_one_explaining_their_common_band_is_kept(rng, monkeypatch, tolerant):
    """Two starts, one on the top face and one 2 px across bar 1, whose fit stays on the wall
    side of it (0.9 px off) and passes every test. The fits' own residuals are over their own
    bands; where the wrong one's reads lower (as on a textured panel, where a larger band
    round a start on a weave's edge holds more plain panel: found on a held-out render), the
    one kept is still the one whose model explains the union of the two bands better: by
    least squares, or for the texture-tolerant (Cauchy-reweighted) fits by the Cauchy loss."""
    from dataclasses import replace

    from detector.refine import mosaic as mosaic_module
    from detector.refine.model import ModelParams

    mosaic, box, c, p, phis = mosaic_cross_case(rng, with_axes=True)
    view = LocalView(tuple(p), K_SCALE)
    right = _fit_started(mosaic, box, view, c, phis, 0.0, 32.9, monkeypatch, tolerant)
    wrong = _fit_started(mosaic, box, view, c, phis, 2.0, 32.9, monkeypatch, tolerant)
    assert not isinstance(wrong[0], str) and math.hypot(wrong[0].x - c[0], wrong[0].y - c[1]) > 0.5
    wrong = (replace(wrong[0], residual_variance=0.5 * right[0].residual_variance), *wrong[1:])  # its own figure
    for order in ([wrong, right], [right, wrong]):
        assert mosaic_module._best_fit(order, view, ModelParams()) is right[0]


def test_the_fast_detectors_mosaic_refine_is_the_mosaic_fit_on_the_boxs_raw_pixels(rng):
    """``moldsim detect --image mosaic`` (the fast detector's per-box refine): the mosaic fit
    on the box's raw superpixels (cut with a margin, black level subtracted) lands where
    the fit on the whole mosaic does (the crop's bilinear starts differ at its border only,
    so the optimum is the same to the optimiser's tolerance)."""
    from detector.fast.pipeline import FastDetector

    mosaic, box, c, p = mosaic_cross_case(rng)
    view = LocalView(tuple(p), K_SCALE)
    whole = refine_cross_mosaic(mosaic, LAYOUT, box, view)
    centre, ok, reason = FastDetector._refine(mosaic + 64.0, LAYOUT, np.array(box), 64.0, "mosaic", "model", view,
                                      np.array([np.nan, np.nan]))
    assert whole.accepted and ok and reason == ""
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


def test_the_mosaic_fits_on_two_threads_are_those_made_one_by_one(rng, monkeypatch):
    """On a twill (plain fits rejected, then the texture-tolerant ones from several starts)
    and on a plain panel: the fit with ``MOSAIC_FIT_THREADS`` 2 is the one-by-one loop's,
    every field to the bit, rejection reasons included."""
    from dataclasses import asdict

    from detector.refine import mosaic as mosaic_module

    for mosaic, box, c, p in (_twill_case(rng, 40.0, 5.0), mosaic_cross_case(rng)):
        fits = []
        for threads in (1, 2):
            monkeypatch.setattr(mosaic_module, "MOSAIC_FIT_THREADS", threads)
            fits.append(asdict(refine_cross_mosaic(mosaic, LAYOUT, box, LocalView(tuple(p), K_SCALE))))
        np.testing.assert_equal(fits[0], fits[1])  # dicts, arrays and NaN alike, exactly


def test_the_speculative_fits_beside_the_needed_ones_change_nothing(rng, monkeypatch):
    """Where fewer fits are needed than there are threads, the next-ranked starts are fitted
    beside them and used only in rank order: over every accept/reject pattern of a twill's
    six starts (the fits stood in by the pattern), the starts kept and the reason are the
    one-by-one loop's, and some patterns do make fits that are then not used."""
    from detector.refine import mosaic as mosaic_module
    from detector.refine.common import rejected
    from detector.refine.model import ModelParams

    mosaic, box, c, p = _twill_case(rng, 40.0, 5.0)
    view, params = LocalView(tuple(p), K_SCALE), ModelParams()
    starts, _, _ = mosaic_module._start_fits(mosaic_module.per_angle_images(mosaic, LAYOUT, None), box, params, view)
    keys, calls = [], []

    def stand_in(prepared, box, view, params):
        key = tuple(np.round(prepared.centre, 9))
        keys.append(key) if key not in keys else None
        calls.append(key)
        ok = pattern >> keys.index(key) & 1
        return (rejected("stand-in", box, "model"), None) if ok else (f"rejected {keys.index(key)}", None)

    monkeypatch.setattr(mosaic_module, "_fit_and_judge", stand_in)
    monkeypatch.setattr(mosaic_module, "_best_fit", lambda accepted, view, params: [a[1].centre for a in accepted])
    extra = 0
    for pattern in range(64):
        out = []
        for threads in (1, 2):
            monkeypatch.setattr(mosaic_module, "MOSAIC_FIT_THREADS", threads)
            calls.clear()
            out.append((mosaic_module._fit_starts(mosaic, LAYOUT, None, box, view, params, starts, tolerant=False),
                        len(calls)))
        assert out[0][0] == out[1][0], pattern
        extra += out[1][1] - out[0][1]
    assert len(keys) == 6 and extra > 0


def test_the_mosaic_fit_runs_blas_on_one_thread_and_gives_it_back(rng, monkeypatch):
    """BLAS's threads do not pay on the relief fit's small problems (measured 2.6x the wall
    time with two): inside the fit BLAS has one thread, afterwards what it had before."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from detector.refine import mosaic as mosaic_module

    def blas_threads():
        return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]

    seen = []
    fit_relief = mosaic_module.fit_relief

    def spy(*args, **kwargs):
        seen.append(blas_threads())
        return fit_relief(*args, **kwargs)

    monkeypatch.setattr(mosaic_module, "fit_relief", spy)
    mosaic, box, c, p = mosaic_cross_case(rng)
    with threadpool_limits(limits=2, user_api="blas"):  # as on a 2-core machine by default
        before = blas_threads()
        fit = refine_cross_mosaic(mosaic, LAYOUT, box, LocalView(tuple(p), K_SCALE))
        after = blas_threads()
    assert fit.accepted and seen
    assert before and all(n == 2 for n in before), before
    assert all(n == 1 for threads in seen for n in threads), seen
    assert after == before


def _clip_corner(mosaic, box, level: float):
    """``mosaic`` with the raw pixels of the box's lower-right corner beyond 14 per-angle px
    from its centre on both axes (between two arms, ~16 % of the box) set to ``level``, as a
    glint saturating the sensor there, and that region's mask."""
    cx, cy = 0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3])
    rows, cols = np.mgrid[:mosaic.shape[0], :mosaic.shape[1]]
    x, y = (cols - 0.5) / 2.0, (rows - 0.5) / 2.0  # per-angle places (moldsim.conventions)
    mask = (x > cx + 14) & (y > cy + 14) & (x <= box[2]) & (y <= box[3])
    return np.where(mask, level, mosaic), mask


def test_saturated_pixels_are_left_out_of_the_noise_estimate_too(rng):
    """A glint saturating a corner of the box (flagged): the fit leaves those pixels out of
    its noise estimate as of its fit -- a clipped region's differences are zeros, which had
    pulled the median absolute difference down (to 0 where most of a box is clipped: a
    reduced chi^2 of inf rejected every such cross of the detector's full-resolution set
    1491) -- so the noise it reports is the one without the glint."""
    mosaic, box, c, p = mosaic_cross_case(rng)
    view = LocalView(tuple(p), K_SCALE)
    clean = refine_cross_mosaic(mosaic, LAYOUT, box, view)
    clipped, mask = _clip_corner(mosaic, box, 4000.0)
    fit = refine_cross_mosaic(clipped, LAYOUT, box, view, saturated=mask)
    assert clean.accepted and fit.accepted, (clean.reason, fit.reason)
    # the estimates' own scatter: ~1.2 / sqrt(n/4) relative for a MAD of n/4 differences per lattice
    rows, cols = slice(int(2 * box[1]), int(2 * box[3])), slice(int(2 * box[0]), int(2 * box[2]))
    n = int((~mask[rows, cols]).sum())
    tol = 3 * 1.2 / math.sqrt(n / 4)
    assert abs(fit.noise_sigma / clean.noise_sigma - 1.0) <= tol, (fit.noise_sigma, clean.noise_sigma, tol)
    assert math.hypot(fit.x - c[0], fit.y - c[1]) <= 0.1


@pytest.mark.parametrize("image", ["mosaic", "dolp"])
def test_the_fast_detector_leaves_saturated_pixels_out_as_score_does(rng, image):
    """``moldsim detect`` (the fast detector's per-box refine) is given the capture's
    saturated pixels and leaves them out, as ``moldsim score`` does: the mosaic fit its raw
    pixels, the DoLP fit their superpixels (NaN). Before, it refined the clipped values: a
    saturated corner's DoLP of 0 beside the panel's, and a mosaic crop's noise read from
    clipped zeros. Its centre is the one of the refiner given the same mask directly."""
    from detector.demosaic import any_in_superpixel
    from detector.fast.pipeline import FastDetector

    mosaic, box, c, p = mosaic_cross_case(rng)
    view = LocalView(tuple(p), K_SCALE)
    clipped, mask = _clip_corner(mosaic, box, 4000.0)
    centre, ok, reason = FastDetector._refine(clipped + 64.0, LAYOUT, np.array(box), 64.0, image, "model", view,
                                              np.array([np.nan, np.nan]), saturated=mask)
    if image == "mosaic":
        direct = refine_cross_mosaic(clipped, LAYOUT, box, view, saturated=mask)
        tol = 1e-3  # the crop's bilinear starts differ at its border only (the test above)
    else:
        dolp = np.where(any_in_superpixel(mask), np.nan, per_angle_images(clipped, LAYOUT, None)["dolp"])
        direct = refine_cross(dolp, box, view=view)
        tol = 1e-6
    assert ok and direct.accepted, (reason, direct.reason)
    np.testing.assert_allclose(centre, (direct.x, direct.y), atol=tol)
    if image == "mosaic":  # the clipped corner unflagged: rejected in 3 of 3 one-off draws (no start near the centre,
        # a skewed fit); flagged, within 0.02 px
        assert math.hypot(centre[0] - c[0], centre[1] - c[1]) <= 0.1


def test_the_mosaic_fit_is_the_texture_tolerant_one_on_a_plain_panel_too(rng, monkeypatch):
    """Since session 16 the texture-tolerant fit is the mosaic fit everywhere (no plain fit
    first: on lightly textured renders the plain one passed its residual test 0.2-0.8 px off,
    docs/fast_detector.md); on a textureless drawn cross it is within 0.1 px of the top face,
    as the plain fit (MOSAIC_PLAIN_FIRST) is."""
    import detector.refine.mosaic as mosaic_module

    mosaic, box, c, p = mosaic_cross_case(rng)
    view = LocalView(tuple(p), K_SCALE)
    tolerant = refine_cross_mosaic(mosaic, LAYOUT, box, view)
    monkeypatch.setattr(mosaic_module, "MOSAIC_PLAIN_FIRST", True)
    plain = refine_cross_mosaic(mosaic, LAYOUT, box, view)
    assert tolerant.accepted and plain.accepted, (tolerant.reason, plain.reason)
    assert tolerant.quality["mosaic_texture_tolerant"] == 1.0 and plain.quality["mosaic_texture_tolerant"] == 0.0
    for fit in (tolerant, plain):  # measured 0.01-0.04 px each (the drawn cross is not exactly either model)
        assert math.hypot(fit.x - c[0], fit.y - c[1]) <= 0.1


def test_an_optimiser_raising_on_a_fits_numbers_rejects_that_fit_not_the_run(rng, monkeypatch):
    """scipy's trf raised "`x` is not within the trust region" out of ``moldsim score`` (a
    textured render's crop, four reweighting rounds; session 24): a ValueError from the
    optimiser now rejects that relief fit with a reason, so the mosaic fit, and the per-angle
    fit, come back rejected saying so instead of raising."""
    from detector.refine import relief as relief_module

    def failing(*args, **kwargs):
        raise ValueError("`x` is not within the trust region.")

    mosaic, box, c, p = mosaic_cross_case(rng)
    view = LocalView(tuple(p), K_SCALE)
    monkeypatch.setattr(relief_module, "least_squares", failing)
    fit = refine_cross_mosaic(mosaic, LAYOUT, box, view)
    assert not fit.accepted and relief_module.OPTIMISER_REASON in fit.reason, fit.reason
    dolp = per_angle_images(mosaic, LAYOUT, None)["dolp"]
    per_angle = refine_cross(dolp, box, view=view)
    assert not per_angle.accepted and relief_module.OPTIMISER_REASON in per_angle.reason, per_angle.reason
