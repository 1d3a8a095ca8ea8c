"""The "model" refiner's two backends: the numba kernels agree with the numpy reference
code to 1e-9, and numba is optional (without it, or with ``backend="numpy"``, the numpy
path runs)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detector.refine import ModelParams, backend, cross, model, refine_cross, solve
from detector.refine.common import crop_box
from detector.refine.start import binned_crop, grids
from detector.testing.synthetic import NEGATIVE_KINDS, add_noise, draw_cross, random_cross_geometry, random_negative_crop

SIZE = 64
TOLERANCE = 1e-9

needs_numba = pytest.mark.skipif(model.kernels("auto") is None, reason="numba is not installed")


@pytest.fixture
def rng():
    return np.random.default_rng(777)


def crops(rng, count=24):
    """Crosses (bar and double_edge, both polarities, CNR 8-40, one arm missing in some),
    non-markers and pure noise: accepted and rejected fits, every path of the refiner."""
    out = []
    for k in range(count):
        double_edge = k % 6 == 5
        geometry = random_cross_geometry(rng, SIZE, width_range=(3.0, 6.0) if double_edge else (1.5, 3.5))
        box = geometry.pop("box")
        if k % 8 == 7:
            arms = [geometry["arm_length"]] * 4
            arms[k % 4] = 0.0
            geometry["arm_length"] = arms
        contrast = 60.0 if double_edge else float(rng.uniform(8.0, 40.0)) * (-1) ** k
        unit = draw_cross((SIZE, SIZE), contrast=1.0, background=0.0,
                          profile="double_edge" if double_edge else "bar", **geometry)
        out.append((add_noise(10.0 + contrast * unit, rng, 1.0), box))
    for i in range(6):
        crop = random_negative_crop(rng, NEGATIVE_KINDS[i % len(NEGATIVE_KINDS)], int(rng.integers(40, 81)))
        out.append((crop, (0, 0, crop.shape[1] - 1, crop.shape[0] - 1)))
    out.append((rng.normal(100.0, 2.0, (SIZE, SIZE)), (4, 4, 59, 59)))
    return out


def assert_same(a, b, tol=TOLERANCE):
    """Two numbers agree to ``tol``, relative to max(1, |a|); both NaN counts as agreeing."""
    a, b = float(a), float(b)
    if math.isnan(a) or math.isnan(b):
        assert math.isnan(a) and math.isnan(b), (a, b)
    elif math.isinf(a) or math.isinf(b):
        assert a == b, (a, b)
    else:
        assert abs(a - b) <= tol * max(1.0, abs(a)), (a, b)


@needs_numba
def test_compiled_model_and_jacobian_agree_with_numpy(rng):
    kern = model.kernels("numba")
    yy, xx = (a.ravel().astype(float) for a in np.mgrid[-30:30, -30:30])
    for trial in range(6):
        params = np.array([0.3, -0.2, 0.4, 2.0, 2.5, 1.1, 20.0, 100.0, 0.1, -0.05, 22.0, 21.0, 20.0, 23.0])
        params[:4] += rng.uniform(-0.5, 0.5, 4)
        params[[model.W, model.S]] = rng.uniform(1.0, 5.0), rng.uniform(0.3, 2.5)
        params[model.C] *= (-1) ** trial
        params[model.L1P:] = rng.uniform(5.0, 35.0, 4)  # tips inside and outside the grid
        for code, profile in enumerate(model.PROFILES):
            # the plain vector and the extended ones (own contrast and width, wall asymmetries)
            extended = cross.extend(params, profile)
            extended[cross.C2:cross.W2 + 1] = -0.7 * params[model.C], 0.8 * params[model.W]
            if profile == "double_edge":
                extended[cross.E1:] = rng.uniform(-0.5, 0.5, 2)
            for vec in (params, extended):
                reference, reference_jac = model.evaluate(vec, xx, yy, profile, jacobian=True)
                values, jac = kern.evaluate(vec, xx, yy, code, True)
                scale = abs(params[model.C])
                assert jac.shape == reference_jac.shape == (xx.size, vec.size)
                assert np.abs(values - reference).max() <= TOLERANCE * scale
                assert np.abs(jac - reference_jac).max() <= TOLERANCE * max(scale, np.abs(reference_jac).max())
                values_only, _ = kern.evaluate(vec, xx, yy, code, False)
                assert np.abs(values_only - reference).max() <= TOLERANCE * scale


def plain_and_extended(vec):
    """``(profile, vector)`` pairs: ``vec`` (14) and its extended vectors of each profile,
    the second bar its own contrast and width, "double_edge" with wall asymmetries."""
    for profile in model.PROFILES:
        extended = cross.extend(vec, profile)
        extended[cross.C2:cross.W2 + 1] = -15.0, 1.7
        if profile == "double_edge":
            extended[cross.E1:] = 0.3, -0.2
        yield profile, vec
        yield profile, extended


def test_the_bars_values_rebuild_the_model_bit_for_bit(rng):
    """The texture-tolerant fit builds its model, its contrast columns and each bar's signal
    from the bars' values (one evaluation where it took three): ``combine`` of them is
    ``evaluate``'s model to the bit, on both backends, and each backend's values agree."""
    yy, xx = (a.ravel().astype(float) for a in np.mgrid[-30:30, -30:30])
    vec = np.array([0.3, -0.2, 0.4, 2.0, 2.5, 1.1, 20.0, 100.0, 0.1, -0.05, 22.0, 21.0, 20.0, 23.0])
    vec[:4] += rng.uniform(-0.5, 0.5, 4)
    backends = [backend.get_backend("numpy")] + ([backend.get_backend("numba")] if model.kernels("auto") else [])
    for profile, v in plain_and_extended(vec):
        values = []
        for b in backends:
            b1, b2 = b.bar_values(v, xx, yy, profile)
            assert np.array_equal(cross.combine(v, xx, yy, b1, b2), b.evaluate(v, xx, yy, profile))
            assert (b1 > 0).any() and (b2 > 0).any() and (b1 == 0).any()  # each bar on its band only
            values.append(np.stack([b1, b2]))
        assert np.abs(values[0] - values[-1]).max() <= TOLERANCE
        if v.size > 14:  # the contrast columns: evaluate's at C1 = 1, C2 = 0 and the reverse
            for k, (c1, c2) in enumerate(((1.0, 0.0), (0.0, 1.0))):
                unit = v.copy()
                unit[[cross.A, cross.BX, cross.BY, cross.C, cross.C2]] = 0.0, 0.0, 0.0, c1, c2
                b1, b2 = values[0]
                column = (b1, b2)[k] - 0.5 * b1 * b2
                assert np.array_equal(column, cross.evaluate(unit, xx, yy, profile)[0])


@needs_numba
def test_compiled_arm_figures_agree_with_numpy_weighted_or_not(rng):
    from detector.refine.accept import arm_figures

    yy, xx = (a.ravel().astype(float) for a in np.mgrid[-30:30, -30:30])
    vec = np.array([0.3, -0.2, 0.4, 2.0, 2.5, 1.1, 20.0, 100.0, 0.1, -0.05, 22.0, 21.0, 12.0, 23.0])
    numba_backend = backend.get_backend("numba")
    for profile, v in plain_and_extended(vec):
        data = model.evaluate(v, xx, yy, profile)[0] + rng.normal(0.0, 1.0, xx.size)
        for weights in (None, rng.uniform(0.1, 1.0, xx.size)):
            reference = arm_figures(v, profile, xx, yy, data, weights, 1.5, (29.5, 29.5))
            rows = numba_backend.arm_figures(v, profile, xx, yy, data, 1.5, (29.5, 29.5), weights)
            assert len(rows) == 4
            for row, expected in zip(rows, reference):
                for a, b in zip(row, expected):
                    assert_same(a, b)
            amplitudes = [a for _, a, _ in reference]
            assert min(amplitudes) > 0.5  # the arms are there: the test compares real sums


@needs_numba
def test_compiled_normal_equations_agree_with_numpy(rng):
    kern = model.kernels("numba")
    yy, xx = (a.ravel().astype(float) for a in np.mgrid[-25:25, -25:25])
    vec = np.array([0.2, -0.4, 0.3, 1.9, 2.5, 1.2, 20.0, 100.0, 0.1, -0.05, 20.0, 21.0, 19.0, 22.0])
    data = model.evaluate(vec, xx, yy, "bar")[0] + rng.normal(0.0, 1.0, xx.size)
    for code, profile in enumerate(model.PROFILES):
        start = vec.copy()
        start[:2] += 0.3
        # plain and unweighted; extended with IRLS weights and one prior weight per arm
        weights = rng.uniform(0.2, 1.0, xx.size)
        cases = ((start, None, 1.0), (cross.extend(start, profile), weights, [1.0, 1.0, 0.5, 0.5]))
        for vector, sqrt_w, prior in cases:
            prior = np.broadcast_to(np.asarray(prior, dtype=float), (4,)).copy()
            problem = solve.Problem(xx, yy, data, profile, vector, prior, 25.0, sqrt_w)
            q = problem.to_internal(vector)
            cost, hessian, gradient, residual = problem.normal_equations(q)
            p = vector.size
            out_h, out_g, out_r, jt = np.empty((p, p)), np.empty(p), np.empty(xx.size), np.empty((p, xx.size))
            cost_k = kern.normal_equations(q, xx, yy, data, weights, sqrt_w is not None, code, problem.prior_centre,
                                           prior, True, out_r, out_h, out_g, jt)
            assert_same(cost_k, cost)
            assert np.abs(out_r - residual).max() <= TOLERANCE * 20.0
            assert np.abs(out_h - hessian).max() <= TOLERANCE * np.abs(hessian).max()
            assert np.abs(out_g - gradient).max() <= TOLERANCE * np.abs(gradient).max()


@needs_numba
def test_compiled_coarse_start_agrees_with_numpy(rng):
    numpy_backend, numba_backend = backend.get_backend("numpy"), backend.get_backend("numba")
    separation = ModelParams().min_axis_separation_deg
    for image, box in crops(rng, 12):
        crop = crop_box(image, box)
        pixels = crop.pixels
        h, w = pixels.shape
        xx, yy, bx, by = grids(h, w)
        binned = (binned_crop(pixels), bx, by)
        finite = np.isfinite(pixels)
        reference = numpy_backend.coarse_start(pixels, xx, yy, finite, binned, separation)
        compiled = numba_backend.coarse_start(pixels, xx, yy, finite, binned, separation)
        assert type(reference) is type(compiled)
        if isinstance(reference, str):
            assert compiled == reference
            continue
        assert compiled[1] == reference[1]
        for a, b in zip(compiled[0], reference[0]):
            assert_same(a, b)


@needs_numba
def test_compiled_radon_search_is_the_numpy_reference_bit_for_bit(rng):
    """The texture-tolerant fit's axis search: the compiled Radon sums equal the reference's
    bincount exactly (same products, same order), so the axes are the same numbers, on
    crops of odd and even sides (the bins' half-pixel offsets) with NaN pixels."""
    from detector.refine import start

    numpy_backend, numba_backend = backend.get_backend("numpy"), backend.get_backend("numba")
    angles = start.RADON_ANGLES
    for (image, box), side in zip(crops(rng, 8), (64, 63, 80, 41, 64, 57, 72, 64)):
        pixels = np.asarray(image, dtype=np.float64)[:side, :side].copy()
        pixels[rng.random(pixels.shape) < 0.02] = np.nan
        _, _, bx, by = grids(*pixels.shape)
        values = binned_crop(pixels)
        v = np.where(np.isfinite(values), values, 0.0)
        reach = start.radon_reach(bx, by)
        np.testing.assert_array_equal(numba_backend.kern.radon_sums(v, bx, by, np.sin(angles), np.cos(angles), reach),
                                      start.radon_sums(v, bx, by))
        assert (numba_backend.radon_directions(values, bx, by, 30.0)
                == numpy_backend.radon_directions(values, bx, by, 30.0))


@needs_numba
def test_compiled_band_mask_is_the_numpy_reference(rng):
    """``backend.band_mask`` (the texture-tolerant fit's bands) selects the same pixels
    either way, for plain and extended vectors and margins in sigmas and pixels."""
    numpy_backend, numba_backend = backend.get_backend("numpy"), backend.get_backend("numba")
    xx, yy, _, _ = grids(SIZE, SIZE)
    for k in range(20):
        vec = np.array([*rng.uniform(-3, 3, 2), *rng.uniform(0, math.pi, 2), rng.uniform(1, 4), rng.uniform(0.4, 2),
                        10.0, 0.0, 0.0, 0.0, *rng.uniform(5, 30, 4)])
        if k % 2:
            vec = cross.extend(vec, "bar")
            vec[cross.W2] = rng.uniform(1, 4)
        margins = (float(rng.uniform(0, 4)), float(rng.uniform(-1, 4)))
        np.testing.assert_array_equal(numba_backend.band_mask(vec, xx, yy, *margins),
                                      numpy_backend.band_mask(vec, xx, yy, *margins))


@needs_numba
def test_numba_and_numpy_backends_give_the_same_fits(rng):
    numba_params, numpy_params = ModelParams(backend="numba"), ModelParams(backend="numpy")
    accepted, cases, profiles = 0, crops(rng), set()
    for image, box in cases:
        fast = refine_cross(image, box, params=numba_params)
        reference = refine_cross(image, box, params=numpy_params)
        assert (fast.accepted, fast.reason, fast.profile) == (reference.accepted, reference.reason, reference.profile)
        accepted += reference.accepted
        for name in ("x", "y", "bar_width", "blur_sigma", "contrast", "noise_sigma", "residual_variance",
                     "reduced_chi2"):
            assert_same(getattr(fast, name), getattr(reference, name))
        for a, b in zip(np.ravel(fast.cov), np.ravel(reference.cov)):
            assert_same(a, b, TOLERANCE * 1e-2)  # px^2, ~1e-4: 1e-11 absolute
        for a, b in zip(fast.angles, reference.angles):
            assert_same(a, b)
        profiles.add(reference.profile)
        assert fast.quality.keys() == reference.quality.keys()
        for key in reference.quality:
            assert_same(fast.quality[key], reference.quality[key])
    # both outcomes and both profiles were compared
    assert accepted >= 10 and len(cases) - accepted >= 5 and {"bar", "double_edge"} <= profiles


def test_numpy_backend_runs_without_numba(monkeypatch, rng):
    # as if numba could not be imported: "auto" falls back to numpy, "numba" says why
    monkeypatch.setattr(backend, "_NUMBA", [None, ImportError("No module named 'numba'")])
    assert model.kernels("auto") is None and model.kernels("numpy") is None
    with pytest.raises(ImportError, match="numba"):
        model.kernels("numba")
    geometry = random_cross_geometry(rng, SIZE)
    box = geometry.pop("box")
    image = draw_cross((SIZE, SIZE), contrast=20.0, background=100.0, rng=rng, noise_sigma=1.0, **geometry)
    fit = refine_cross(image, box)
    assert fit.accepted, fit.reason
    assert np.hypot(fit.x - geometry["centre"][0], fit.y - geometry["centre"][1]) < 0.2
    with pytest.raises(ImportError):
        refine_cross(image, box, params=ModelParams(backend="numba"))


def test_backend_is_validated():
    with pytest.raises(ValueError):
        ModelParams(backend="cuda")
    assert ModelParams().backend == "auto"
