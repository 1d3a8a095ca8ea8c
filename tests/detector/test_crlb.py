"""The Cramer-Rao bound of the cross model: scaling laws, a closed form, sampling, noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detector.crlb import cross_crlb

BASE = dict(contrast=20.0, noise_sigma=1.0, blur_sigma=1.0, bar_width=3.0, arm_length=20.0)


def test_bound_scales_as_noise_over_contrast_squared():
    # Every geometric column of the Jacobian scales with the contrast and the linear ones
    # do not, so the (x, y) block of the inverse Fisher matrix scales exactly as (sigma/C)^2.
    base = cross_crlb(**BASE)
    assert np.allclose(cross_crlb(**dict(BASE, contrast=40.0)), base / 4, rtol=1e-6)
    assert np.allclose(cross_crlb(**dict(BASE, noise_sigma=3.0)), base * 9, rtol=1e-6)
    assert np.allclose(cross_crlb(**dict(BASE, contrast=-20.0)), base, rtol=1e-6)  # dark bars


@pytest.mark.parametrize("blur, width", [(0.7, 2.0), (1.0, 3.0), (1.5, 4.0)])
def test_bound_matches_the_closed_form_of_long_bars(blur, width):
    # x is measured by the two long edges of the vertical bar (its tips only tell the arm
    # lengths, which are free): Fisher = (C/sigma)^2 (2L - w) int (dA/dd)^2, and for a box
    # of width w blurred by s, int (dA/dd)^2 = (1 - exp(-w^2 / 4 s^2)) / (sqrt(pi) s).
    length = 30.0
    bound = cross_crlb(contrast=20.0, noise_sigma=1.0, blur_sigma=blur, bar_width=width, arm_length=length)
    s = math.sqrt(blur**2 + 1 / 12)
    fisher = 400.0 * (2 * length - width) * (1 - math.exp(-(width**2) / (4 * s * s))) / (math.sqrt(math.pi) * s)
    assert bound[0, 0] == pytest.approx(1 / fisher, rel=0.1)
    assert bound[1, 1] == pytest.approx(bound[0, 0], rel=1e-6)
    assert abs(bound[0, 1]) < 1e-9 * bound[0, 0]


def test_bound_does_not_depend_on_rotation_or_sub_pixel_position():
    base = np.trace(cross_crlb(**BASE))
    for angles, centre in (((30.0, 120.0), None), ((12.0, 101.0), (27.3, 26.8))):
        kw = dict(BASE, angles_deg=angles, shape=(55, 55))
        if centre:
            kw["centre"] = centre
        assert np.trace(cross_crlb(**kw)) == pytest.approx(base, rel=0.03)


def test_supersampled_pixels_agree_with_the_model_pixel_area_approximation():
    model = cross_crlb(**BASE)
    exact = cross_crlb(**BASE, supersample=6)
    assert np.allclose(np.diag(exact), np.diag(model), rtol=0.02)


def test_poisson_bound_lies_between_the_background_and_the_bar_variances():
    poisson = cross_crlb(**dict(BASE, noise_sigma=0.0), poisson=True, background=400.0)
    low = cross_crlb(**dict(BASE, noise_sigma=20.0))  # variance of the background everywhere
    high = cross_crlb(**dict(BASE, noise_sigma=math.sqrt(420.0)))  # variance of the bars everywhere
    assert np.all(np.diag(low) < np.diag(poisson)) and np.all(np.diag(poisson) < np.diag(high))


def test_double_edge_bound_is_finite_and_positive():
    bound = cross_crlb(**dict(BASE, bar_width=5.0, blur_sigma=0.8), profile="double_edge")
    assert np.all(np.linalg.eigvalsh(bound) > 0)


def test_zero_variance_is_refused():
    with pytest.raises(ValueError):
        cross_crlb(**dict(BASE, noise_sigma=0.0))


def _relief_model_image(shape, centre, angles_deg, p, walls, blur, arm, width, draft):
    """The relief model's own image (walls, caps at the level of their direction, no
    halo or mirror) at the true parameters: the case where the fit can reach the bound."""
    from detector.crlb import relief_amplitudes
    from detector.refine.relief import _Relief
    from detector.refine.view import BarGeometry, MarkerDims

    phis = [-math.radians(a) for a in angles_deg]
    normals = [np.array([-math.sin(f), math.cos(f)]) for f in phis]
    geometry = [BarGeometry(width, draft, float(-np.asarray(p) @ n)) for n in normals]
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    relief = _Relief(xx.ravel(), yy.ravel(), np.zeros(xx.size), MarkerDims(), geometry, np.asarray(p), False)
    design, _ = relief.design(np.array([*centre, *phis, math.sqrt(blur**2 + 1 / 12), arm, arm, arm, arm]))
    return (design @ relief_amplitudes(phis, walls, 1.0)).reshape(shape)


def test_relief_fit_with_a_view_reaches_the_relief_bound(rng):
    """On images of the relief model itself (seen off-axis, |p| up to 1.5 px, walls at 6 to
    20 noise sigmas), the relief fit with the view is efficient: its RMS centre error over
    30 noise draws is within 1.5x the bound of :func:`relief_crlb` with p known (the RMS of
    30 draws has a ~13 % sampling error), and knowing p never loosens the bound."""
    from detector.crlb import relief_crlb
    from detector.refine import refine_cross
    from detector.refine.view import LocalView, MarkerDims

    scale, dims, noise, blur = 3.29, MarkerDims(), 0.05, 0.5  # px per mm: the default scene at half resolution
    width, arm, draft = dims.bar_width_mm * scale, dims.size_mm / 2 * scale, dims.draft_extension_mm * scale
    for _ in range(2):
        centre = np.array([40.0, 40.0]) + rng.uniform(-0.5, 0.5, 2)
        theta, p = rng.uniform(0, 90), rng.uniform(-1.5, 1.5, 2)
        walls = rng.uniform(0.3, 1.0, 4) * rng.choice([-1, 1])
        angles = (theta, theta + 90)
        clean = _relief_model_image((81, 81), centre, angles, p, walls, blur, arm, width, draft)
        kwargs = dict(noise_sigma=noise, blur_sigma=blur, bar_width=width, arm_length=arm, draft=draft,
                      height_vector=p, wall_levels=walls, angles_deg=angles, centre=centre, shape=(81, 81),
                      background=1.0)
        known, free = relief_crlb(p_free=False, **kwargs), relief_crlb(p_free=True, **kwargs)
        assert np.all(np.diag(known)[:2] <= np.diag(free)[:2]) and np.all(np.diag(free) > 0)
        box = (centre[0] - 36, centre[1] - 36, centre[0] + 36, centre[1] + 36)
        errors = []
        for _ in range(30):
            fit = refine_cross(clean + rng.normal(0.0, noise, clean.shape), box, view=LocalView(tuple(p), scale))
            assert fit.accepted, fit.reason
            errors.append((fit.x - centre[0], fit.y - centre[1]))
        rms = np.sqrt(np.mean(np.square(errors), axis=0))
        print(f"relief, view: RMS {rms} px, bound {np.sqrt(np.diag(known)[:2])} px")
        assert np.all(rms <= 1.5 * np.sqrt(np.diag(known)[:2]))
