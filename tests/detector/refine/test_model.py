"""The "model" refiner: error against the Cramer-Rao bound, bias, rejection, API."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detector.crlb import cross_crlb
from detector.refine import ModelParams, refine_cross, refine_crosses
from detector.refine.model import evaluate
from detector.testing.synthetic import (NEGATIVE_KINDS, add_noise, draw_cross, random_cross_geometry,
                                random_negative_crop)

SIZE = 64
BACKGROUND = 400.0  # counts: Poisson noise sigma 20 on the background


@pytest.fixture
def rng():
    return np.random.default_rng(20251)


@pytest.fixture(scope="module")
def unit_crosses():
    """200 noise-free crosses of contrast 1 on 0 with random geometry, and a random
    polarity to apply (the noise and the scale are added per test, so the costly
    area-sampled drawing is done once)."""
    generator = np.random.default_rng(4242)
    cases = []
    for _ in range(200):
        geometry = random_cross_geometry(generator, SIZE)
        box = geometry.pop("box")
        sign = float(generator.choice([-1.0, 1.0]))
        cases.append((draw_cross((SIZE, SIZE), contrast=1.0, background=0.0, **geometry), box, sign, geometry))
    return cases


def crlb_of(geometry, contrast, noise_sigma, poisson=False):
    return cross_crlb(contrast=contrast, noise_sigma=noise_sigma, blur_sigma=geometry["blur_sigma"],
                      bar_width=geometry["bar_width"], arm_length=geometry["arm_length"],
                      angles_deg=geometry["angles_deg"], centre=geometry["centre"], shape=(SIZE, SIZE),
                      background=BACKGROUND, poisson=poisson)


def errors_and_bounds(cases, rng, cnr, poisson):
    """Centre errors of accepted fits, their CRLBs, and the count of rejections."""
    errors, bounds, rejected = [], [], 0
    noise = math.sqrt(BACKGROUND) if poisson else 1.0
    for unit, box, sign, geometry in cases:
        contrast = sign * cnr * noise
        expected = BACKGROUND + contrast * unit
        image = add_noise(expected, rng, poisson=True) if poisson else add_noise(expected, rng, noise)
        fit = refine_cross(image, box, method="model")
        if not fit.accepted:
            rejected += 1
            continue
        errors.append((fit.x - geometry["centre"][0], fit.y - geometry["centre"][1]))
        bounds.append(np.diag(crlb_of(geometry, contrast, 0.0 if poisson else noise, poisson)))
    return np.array(errors), np.array(bounds), rejected


def rms_against_bound(errors, bounds):
    """Per axis: the RMS error, the RMS bound, and the RMS of each error in units of its own
    crop's bound (less noisy, as the crops' bounds differ)."""
    return (np.sqrt((errors**2).mean(axis=0)), np.sqrt(bounds.mean(axis=0)),
            np.sqrt((errors**2 / bounds).mean(axis=0)))


@pytest.mark.parametrize("poisson", [False, True], ids=["gaussian", "poisson"])
def test_rms_error_is_within_1_5_crlb_at_cnr_20(unit_crosses, rng, poisson):
    errors, bounds, rejected = errors_and_bounds(unit_crosses[:100], rng, 20.0, poisson)
    rms, bound, normalised = rms_against_bound(errors, bounds)
    print(f"model, CNR 20, {'Poisson' if poisson else 'Gaussian'}: RMS {rms} px, CRLB {bound} px, "
          f"ratio {rms / bound}, RMS of error / own CRLB {normalised}, rejected {rejected}/100")
    assert rejected <= 2
    assert np.all(rms <= 1.5 * bound)
    assert np.all(normalised <= 1.5)


def test_faint_blurred_complete_crosses_are_kept_at_the_bound(rng):
    """Contrast-to-noise 5 with blur sigma 2 px (bars 3.3 px, arms 24 px): the blurred peak
    is ~2.8 noise sigmas, yet the centre is determined to ~0.09 px. Acceptance follows the
    information (each arm's SNR, the centre's sigma <= 0.1 px), not a fixed contrast: at
    least 90 % of 60 are kept and their RMS error is within 1.5x the CRLB (the RMS over
    ~58 draws has a ~10 % sampling error)."""
    errors, bounds, rejected = [], [], 0
    for k in range(60):
        centre = np.array([32.0, 32.0]) + rng.uniform(-2, 2, 2)
        theta = rng.uniform(0, 180)
        angles = (theta, theta + 90 + rng.uniform(-20, 20))
        contrast = 5.0 * (-1) ** k
        geometry = dict(bar_width=3.3, arm_length=24.0, blur_sigma=2.0, angles_deg=angles, centre=centre)
        image = draw_cross((SIZE, SIZE), contrast=contrast, background=BACKGROUND, rng=rng, noise_sigma=1.0,
                           **geometry)
        fit = refine_cross(image, (4, 4, 59, 59))
        if not fit.accepted:
            rejected += 1
            continue
        errors.append((fit.x - centre[0], fit.y - centre[1]))
        bounds.append(np.diag(crlb_of(geometry, contrast, 1.0)))
    errors, bounds = np.array(errors), np.array(bounds)
    rms, bound = np.sqrt((errors**2).mean(axis=0)), np.sqrt(bounds.mean(axis=0))
    print(f"model, CNR 5, blur 2 px: rejected {rejected}/60, RMS {rms} px, CRLB {bound} px")
    assert rejected <= 6
    assert np.all(rms <= 1.5 * bound)


def test_mean_error_over_200_sub_pixel_offsets_is_below_0_01_px(unit_crosses, rng):
    # CNR 400: the CRLB is ~1e-3 px, so the standard error of a 200-sample mean is ~7e-5
    # px and a bias of 0.01 px would stand out by > 100 standard errors.
    errors, bounds, rejected = errors_and_bounds(unit_crosses, rng, 400.0, False)
    mean = errors.mean(axis=0)
    standard_error = errors.std(axis=0) / math.sqrt(len(errors))
    rms, bound = np.sqrt((errors**2).mean(axis=0)), np.sqrt(bounds.mean(axis=0))
    print(f"model, CNR 400, 200 offsets: mean {mean} px (s.e. {standard_error}), RMS / CRLB {rms / bound}")
    assert rejected == 0
    assert np.all(standard_error < 0.002)
    assert np.all(np.abs(mean) <= 0.01)
    assert np.all(rms <= 1.5 * bound)  # no sub-pixel (pixel-locking) error either


def test_reported_covariance_matches_the_scatter_of_repeated_fits(unit_crosses, rng):
    """The covariance a fit reports against the scatter of the same cross fitted under
    independent noise (not against the CRLB, which comes from the same Jacobian). Over
    4 crosses x 60 noise draws at CNR 20, the errors normalised by each fit's own covariance
    must have unit variance per axis (sampling s.e. sqrt(2/240) = 0.09) and a squared
    Mahalanobis distance of mean 2 (chi-square, 2 dof: s.e. sqrt(4/240) = 0.13): a
    covariance off by a factor 1.5 would move either by > 3 s.e."""
    z, maha = [], []
    for unit, box, sign, geometry in unit_crosses[100:104]:
        for _ in range(60):
            fit = refine_cross(add_noise(BACKGROUND + 20.0 * sign * unit, rng, 1.0), box)
            assert fit.accepted, fit.reason
            e = np.array([fit.x - geometry["centre"][0], fit.y - geometry["centre"][1]])
            cov = np.asarray(fit.cov, dtype=float)
            z.append(e / np.sqrt(np.diag(cov)))
            maha.append(float(e @ np.linalg.solve(cov, e)))
    z, maha = np.array(z), np.array(maha)
    n = len(maha)
    print(f"covariance vs scatter: var(z) {z.var(axis=0)}, mean Mahalanobis^2 {maha.mean():.3f} over {n} fits")
    assert np.all(np.abs(z.var(axis=0) - 1.0) < 3 * math.sqrt(2 / n))
    assert abs(maha.mean() - 2.0) < 3 * math.sqrt(4 / n)


def test_fit_reports_the_axes_width_and_polarity(unit_crosses, rng):
    for unit, box, sign, geometry in unit_crosses[140:160]:
        fit = refine_cross(add_noise(BACKGROUND + 30.0 * sign * unit, rng, 1.0), box)
        assert fit.accepted and fit.reason == "" and fit.profile == "bar"
        assert np.sign(fit.contrast) == sign
        truth = sorted(a % 180 for a in geometry["angles_deg"])
        found = sorted(fit.angles)
        assert all(0 <= a < 180 for a in found)
        assert all(abs((f - t + 90) % 180 - 90) < 0.5 for f, t in zip(found, truth))
        # a bar narrower than its blur shows only its contrast x width; a wider one, both
        assert fit.contrast * fit.bar_width == pytest.approx(30.0 * sign * geometry["bar_width"], rel=0.05)
        if geometry["bar_width"] > 2.5 * geometry["blur_sigma"]:
            assert fit.bar_width == pytest.approx(geometry["bar_width"], abs=0.2)


def test_double_edge_crosses_are_found(rng):
    errors = []
    for _ in range(20):
        geometry = random_cross_geometry(rng, SIZE, width_range=(3.0, 6.0))
        box = geometry.pop("box")
        image = draw_cross((SIZE, SIZE), contrast=60.0, background=10.0, rng=rng, noise_sigma=1.0,
                           profile="double_edge", **geometry)
        fit = refine_cross(image, box)
        assert fit.accepted, fit.reason
        errors.append(np.hypot(fit.x - geometry["centre"][0], fit.y - geometry["centre"][1]))
    assert np.sqrt(np.mean(np.square(errors))) < 0.05


@pytest.fixture(scope="module")
def unit_wall_lines():
    """100 noise-free DoLP-like crosses of contrast 1 on 0: only the outline's wall lines
    (``profile="double_edge"``, lines 0.6 px wide), random geometry (walls 3-6 px apart)."""
    generator = np.random.default_rng(4343)
    cases = []
    for _ in range(100):
        geometry = random_cross_geometry(generator, SIZE, width_range=(3.0, 6.0))
        box = geometry.pop("box")
        cases.append((draw_cross((SIZE, SIZE), contrast=1.0, background=0.0, profile="double_edge",
                                 line_width=WALL_LINE_PX, **geometry), box, geometry))
    return cases


WALL_LINE_PX = 0.6


def wall_line_crlb(geometry, contrast, noise_sigma):
    """The bound of the model the fit uses ("double_edge": Gaussian lines), at the drawn
    lines' equivalent: a box line ``lw`` wide adds ``lw^2 / 12`` to the blur's variance,
    and its integral across, ``contrast * lw``, is the model line's ``C s sqrt(2 pi)``."""
    blur = math.sqrt(geometry["blur_sigma"] ** 2 + WALL_LINE_PX**2 / 12)
    s = math.sqrt(blur**2 + 1 / 12)
    return cross_crlb(contrast=contrast * WALL_LINE_PX / (s * math.sqrt(2 * math.pi)), noise_sigma=noise_sigma,
                      blur_sigma=blur, bar_width=geometry["bar_width"], arm_length=geometry["arm_length"],
                      angles_deg=geometry["angles_deg"], centre=geometry["centre"], shape=(SIZE, SIZE),
                      profile="double_edge")


def wall_line_errors(cases, rng, cnr):
    """Centre errors of the accepted "double_edge" fits, their bounds, and the rejections."""
    errors, bounds, rejected = [], [], 0
    for unit, box, geometry in cases:
        image = add_noise(10.0 + cnr * unit, rng, 1.0)
        fit = refine_cross(image, box, params=ModelParams(profile="double_edge"))
        if not fit.accepted:
            rejected += 1
            continue
        errors.append((fit.x - geometry["centre"][0], fit.y - geometry["centre"][1]))
        bounds.append(np.diag(wall_line_crlb(geometry, cnr, 1.0)))
    return np.array(errors), np.array(bounds), rejected


def test_wall_line_crosses_at_cnr_20_are_within_1_5_crlb(unit_wall_lines, rng):
    """The DoLP signature (issue 10, item 4): wall lines of contrast-to-noise 20 (the drawn
    line's intensity over the noise sigma; its blurred peak is ~5 sigmas). RMS within
    1.5x the bound of the "double_edge" model (measured 0.90-0.96x over 95 accepted: the
    RMS of ~95 draws has a ~7 % sampling error); a few at sigma ~0.1 px are rejected by
    the information test (measured 5/100)."""
    errors, bounds, rejected = wall_line_errors(unit_wall_lines, rng, 20.0)
    rms, bound, normalised = rms_against_bound(errors, bounds)
    print(f"double_edge, CNR 20: RMS {rms} px, CRLB {bound} px, ratio {rms / bound}, own {normalised}, "
          f"rejected {rejected}/100")
    assert rejected <= 10
    assert np.all(rms <= 1.5 * bound)
    assert np.all(normalised <= 1.5)


def test_wall_line_mean_error_is_below_0_01_px(unit_wall_lines, rng):
    """At CNR 400 the bound is ~3e-3 px, so the standard error of the mean of ~100 fits is
    ~5e-4 px: a bias of 0.01 px would stand out by ~20 standard errors. (Here the model's
    lines, which run through the centre and have no end caps, differ from the drawn
    outline: RMS 1.6-1.8x the bound at this CNR, measured; at CNR 20 it does not show.)"""
    errors, _, rejected = wall_line_errors(unit_wall_lines, rng, 400.0)
    mean = errors.mean(axis=0)
    standard_error = errors.std(axis=0) / math.sqrt(len(errors))
    print(f"double_edge, CNR 400: mean {mean} px (s.e. {standard_error}), rejected {rejected}/100")
    assert rejected <= 5
    assert np.all(standard_error < 0.002)
    assert np.all(np.abs(mean) <= 0.01)


def test_rejects_a_cross_with_one_arm_missing(rng):
    for k in range(20):
        geometry = random_cross_geometry(rng, SIZE)
        box = geometry.pop("box")
        arms = [geometry["arm_length"]] * 4
        arms[k % 4] = 0.0
        geometry["arm_length"] = arms
        image = draw_cross((SIZE, SIZE), contrast=20.0 * (-1) ** k, background=100.0, rng=rng, noise_sigma=1.0,
                           **geometry)
        fit = refine_cross(image, box)
        assert not fit.accepted and math.isnan(fit.x) and fit.reason


def test_rejects_pure_noise(rng):
    for _ in range(30):
        fit = refine_cross(rng.normal(100.0, 2.0, (SIZE, SIZE)), (4, 4, 59, 59))
        assert not fit.accepted and math.isnan(fit.x) and math.isnan(fit.y)


def test_false_acceptance_on_300_synthetic_non_marker_crops(rng):
    crops = [random_negative_crop(rng, NEGATIVE_KINDS[i % len(NEGATIVE_KINDS)], int(rng.integers(40, 81)))
             for i in range(300)]
    accepted = sum(refine_cross(c, (0, 0, c.shape[1] - 1, c.shape[0] - 1)).accepted for c in crops)
    print(f"model: {accepted}/300 synthetic non-marker crops accepted")
    assert accepted <= 3


def test_false_acceptance_on_200_real_capture_crops(rng, real_capture_crops):
    crops = real_capture_crops(rng, 200)
    accepted = sum(refine_cross(c, (0, 0, c.shape[1] - 1, c.shape[0] - 1)).accepted for c in crops)
    print(f"model: {accepted}/{len(crops)} real-capture crops accepted")
    assert accepted <= 2


def test_analytic_jacobian_matches_finite_differences(rng):
    yy, xx = (a.ravel().astype(float) for a in np.mgrid[-30:30, -30:30])
    for profile in ("bar", "double_edge"):
        params = np.array([0.3, -0.2, 0.4, 2.0, 2.5, 1.1, 20.0, 100.0, 0.1, -0.05, 22.0, 21.0, 20.0, 23.0])
        params[:2] += rng.uniform(-0.5, 0.5, 2)
        _, jac = evaluate(params, xx, yy, profile, jacobian=True)
        for i in range(14):
            step = np.zeros(14)
            step[i] = 1e-6 * max(1.0, abs(params[i]))
            numeric = (evaluate(params + step, xx, yy, profile)[0] - evaluate(params - step, xx, yy, profile)[0])
            numeric /= 2 * step[i]
            assert np.abs(jac[:, i] - numeric).max() <= 1e-6 * max(np.abs(numeric).max(), 1.0), (profile, i)


def test_our_levenberg_marquardt_agrees_with_scipy(unit_crosses, rng):
    for unit, box, sign, _ in unit_crosses[160:166]:
        image = add_noise(BACKGROUND + 20.0 * sign * unit, rng, 1.0)
        ours = refine_cross(image, box)
        reference = refine_cross(image, box, params=ModelParams(solver="scipy", max_iterations=50))
        assert ours.accepted and reference.accepted
        assert abs(ours.x - reference.x) < 2e-3 and abs(ours.y - reference.y) < 2e-3


def test_bad_arguments_raise_and_bad_content_is_rejected(rng):
    image = rng.normal(100.0, 1.0, (50, 50))
    for bad_image in (image[0], image[None], image.astype(complex), image > 0, [[1.0, 2.0]]):
        with pytest.raises(ValueError):
            refine_cross(bad_image, (0, 0, 10, 10))
    for bad_box in ((0, 0, 10), (5, 5, 1, 9), (0, 0, np.nan, 9), "abcd"):
        with pytest.raises(ValueError):
            refine_cross(image, bad_box)
    with pytest.raises(ValueError):
        refine_cross(image, (0, 0, 10, 10), method="ellipse")
    with pytest.raises(ValueError):
        refine_cross(image, (0, 0, 10, 10), params=object())
    with pytest.raises(ValueError):
        ModelParams(profile="triple")
    nan_image = image.copy()
    nan_image[10:40, 10:40] = np.nan
    for content, box in ((nan_image, (5, 5, 45, 45)), (image, (200, 200, 260, 260)), (image, (3, 3, 8, 8)),
                         (np.zeros((50, 50), np.uint8), (0, 0, 49, 49))):
        fit = refine_cross(content, box)
        assert not fit.accepted and fit.reason and math.isnan(fit.x) and np.all(np.isnan(fit.cov))


def test_tiny_textured_crosses_never_raise(rng):
    """Image content never raises: tiny crosses (12-19 px crops, arms 3-6 px, 10 % of the
    pixels speckled so the texture-tolerant fit runs) came back from refine_cross as a
    ValueError in some draws (the texture-tolerant fit's arm profile shorter than its
    smoothing kernel, which np.convolve's "same" returns longer; found on a
    quarter-resolution crop of the detector set 1493), and now as fits, each accepted or
    with a reason."""
    from detector.refine import cross, texture
    from detector.testing.synthetic_relief import draw_relief_cross

    # the arm re-estimate itself on a 7 x 7 crop: each bar's profile is shorter than the kernel
    vec = np.zeros(18)
    vec[[cross.PHI1, cross.PHI2, cross.W, cross.W2, cross.C, cross.C2]] = [0.2, 0.2 + math.pi / 2, 1.5, 1.5, 1, 1]
    vec[[cross.L1P, cross.L1M, cross.L2P, cross.L2M]] = 3.0
    yy, xx = (v.ravel() - 3.0 for v in np.mgrid[:7, :7].astype(float))
    before = vec.copy()
    texture.robust_arm_lengths(vec, xx, yy, rng.normal(size=49), np.ones(49, bool))
    np.testing.assert_array_equal(vec, before)  # nothing to re-estimate on such a bar
    for _ in range(80):
        n = int(rng.integers(12, 20))
        c = np.array([n / 2, n / 2]) + rng.uniform(-1, 1, 2)
        theta = rng.uniform(0, 90)
        image = draw_relief_cross((n, n), c, (theta, theta + 90), 1.5, rng.uniform(3, 6), 0.3,
                                  rng.uniform(-0.5, 0.5, 2), 0.6, 1.0, rng.uniform(-1, 1, 4))
        image = image + rng.normal(0, 0.3, image.shape) + rng.choice([0.0, 2.0], image.shape, p=[0.9, 0.1])
        fit = refine_cross(image, (0.5, 0.5, n - 1.5, n - 1.5))
        assert fit.accepted or fit.reason


def test_refine_crosses_keeps_the_order_of_the_boxes(unit_crosses, rng):
    big = np.full((SIZE, 3 * SIZE), BACKGROUND)
    boxes = []
    for k, (unit, box, sign, _) in enumerate(unit_crosses[170:173]):
        big[:, k * SIZE : (k + 1) * SIZE] += 20.0 * sign * unit
        boxes.append((box[0] + k * SIZE, box[1], box[2] + k * SIZE, box[3]))
    big = add_noise(big, rng, 1.0)
    fits = refine_crosses(big, np.array(boxes))
    assert [f.accepted for f in fits] == [True] * 3
    assert all(b[0] < f.x < b[2] for f, b in zip(fits, boxes))
    assert refine_crosses(big, np.zeros((0, 4))) == []
    assert fits[0].to_dict()["x"] == pytest.approx(fits[0].x)


@pytest.mark.parametrize("method", ["model", "hough"])
def test_refine_cross_runs_blas_on_one_thread_and_gives_it_back(rng, monkeypatch, method):
    """BLAS's threads do not pay on a refiner's small problems (measured: 12x the wall time
    with two on a busy 2-core machine): inside the refiner BLAS has one thread, after it
    what it had before."""
    from threadpoolctl import threadpool_info, threadpool_limits

    import detector.refine as refine_module

    def blas_threads():
        return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]

    seen = []
    function, params_type = refine_module.METHODS[method]

    def spy(*args, **kwargs):
        seen.append(blas_threads())
        return function(*args, **kwargs)

    monkeypatch.setitem(refine_module.METHODS, method, (spy, params_type))
    image = draw_cross((64, 64), (31.3, 32.6), (10.0, 100.0), 3.0, 22.0, 1.0, 100.0, 20.0, rng, noise_sigma=2.0)
    with threadpool_limits(limits=2, user_api="blas"):
        before = blas_threads()
        refine_cross(image, (8, 8, 56, 56), method=method)
        after = blas_threads()
    assert before and all(n == 2 for n in before), before
    assert seen and all(n == 1 for threads in seen for n in threads), seen
    assert after == before
