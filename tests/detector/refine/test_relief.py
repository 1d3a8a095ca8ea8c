"""The relief refiner (``detector.refine.relief``) and the marker's view (``detector.refine.view``).

Analytic cases: a pinhole camera looking straight down at a flat panel, whose projected
height vector and bar widths follow from similar triangles; relief crosses drawn by
``detector.testing.synthetic_relief.draw_relief_cross`` (polygons of the top face and the walls
rasterised and blurred, no code shared with the model), whose top-face centre is known
exactly. The slow test renders the clean scene of ``scenes/checks/relief_clean.yaml``.
"""

from __future__ import annotations

import json
import copy
import math
import subprocess
import sys

import numpy as np
import pytest

from detector.refine import ModelParams, refine_cross, refine_crosses
from detector.refine.view import LocalView, MarkerDims, MarkerView, view_for_capture, view_from_sample_meta
from detector.testing.synthetic_relief import draw_relief_cross, random_relief_case
from moldsim.errors import ConfigError

F_PX, DISTANCE, CX, CY = 1811.6, 550.0, 511.5, 374.5
DIMS = MarkerDims()
K_SCALE = 3.29  # px per mm: the default scene at half resolution


def _down_view(dims=DIMS) -> MarkerView:
    """Pinhole camera DISTANCE mm above a flat panel (world z = 0), looking down -z."""
    K = np.array([[F_PX, 0, CX], [0, F_PX, CY], [0, 0, 1.0]])
    w2c = np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, DISTANCE], [0, 0, 0, 1]])
    return MarkerView(K, np.zeros(5), w2c, None, dims)


@pytest.mark.parametrize("u, v", [(CX, CY), (900.0, 100.0), (120.0, 650.0)])
def test_height_vector_of_a_downward_view_is_the_similar_triangles_value(u, v):
    # top face at depth D - h seen at u: X = (u - cx)(D - h)/f; base at depth D: p = (u - cx) h / D
    p = _down_view().height_vector(u, v)
    expected = np.array([u - CX, v - CY]) * DIMS.height_mm / DISTANCE
    np.testing.assert_allclose(p, expected, atol=1e-9)


def test_bar_geometry_of_a_downward_view_is_the_scaled_cad():
    (g,) = _down_view().bar_geometry(CX, CY, [0.3])
    top = F_PX * DIMS.bar_width_mm / (DISTANCE - DIMS.height_mm)
    base = F_PX * (DIMS.bar_width_mm + 2 * DIMS.draft_extension_mm) / DISTANCE
    assert g.width == pytest.approx(top, rel=1e-6)
    assert g.draft == pytest.approx((base - top) / 2, rel=1e-6)
    assert g.offset == pytest.approx(0.0, abs=1e-9)


def test_view_from_sample_meta_names_the_missing_field():
    with pytest.raises(ConfigError, match=r"^s/meta.json: camera: missing"):
        view_from_sample_meta({}, "s/meta.json")


def _meta_of(view: MarkerView) -> dict:
    d = dict(zip(("k1", "k2", "p1", "p2", "k3"), view.dist.tolist()))
    g = view.dims
    camera = {"K_per_angle": view.K.tolist(), "distortion": d, "world_to_camera": view.world_to_camera.tolist()}
    return {"camera": camera,
            "scene": {"panel": {"curvature_radius_mm": None}, "markers": {"geometry": {
                "size_mm": g.size_mm, "bar_width_mm": g.bar_width_mm, "height_mm": g.height_mm,
                "draft_deg": g.draft_deg}}}}


def test_view_for_capture_reads_a_view_file_and_follows_a_crop(tmp_path):
    """A YAML view file gives the same p as the view it describes; a crop at sensor
    (x0, y0) sees the marker at per-angle (u - x0/2, v - y0/2) with the same p; a sample
    folder whose meta.json has no camera pose carries no view; a broken file is one line."""
    import yaml

    view = _down_view()
    (tmp_path / "view.yaml").write_text(yaml.safe_dump(_meta_of(view)))
    read = view_for_capture("ignored.png", tmp_path / "view.yaml")
    np.testing.assert_allclose(read.height_vector(900.0, 100.0), view.height_vector(900.0, 100.0), atol=1e-12)
    cropped = view_for_capture("ignored.png", tmp_path / "view.yaml", crop_origin=(600, 40))
    np.testing.assert_allclose(cropped.height_vector(600.0, 80.0), view.height_vector(900.0, 100.0), atol=1e-9)
    sample = tmp_path / "s"
    sample.mkdir()
    (sample / "meta.json").write_text(json.dumps({"camera": {"width_px": 2448}}))
    assert view_for_capture(sample) is None and view_for_capture(sample / "raw.png") is None
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ConfigError, match=r"bad.json: cannot read the view"):
        view_for_capture(sample, tmp_path / "bad.json")


def _relief_case(rng, p=None):
    centre = np.array([40.0, 40.0]) + rng.uniform(-0.5, 0.5, 2)
    theta = rng.uniform(0, 90)
    p = rng.uniform(-1.5, 1.5, 2) if p is None else np.asarray(p)
    walls = rng.uniform(0.3, 1.0, 4) * rng.choice([-1, 1])
    kwargs = dict(shape=(81, 81), centre=centre, angles_deg=(theta, theta + 90), bar_width=0.5 * K_SCALE,
                  arm_length=10 * K_SCALE, draft=DIMS.draft_extension_mm * K_SCALE, height_vector=p,
                  blur_sigma=0.15, background=1.0, wall_levels=walls)
    box = (centre[0] - 36, centre[1] - 36, centre[0] + 36, centre[1] + 36)
    return kwargs, box, p


def test_relief_fit_with_the_view_finds_the_top_face_centre_where_the_2d_fit_lands_on_the_wall(rng):
    for _ in range(6):
        kwargs, box, p = _relief_case(rng)
        image = draw_relief_cross(**kwargs)
        plain = refine_cross(image, box, params=ModelParams(relief="off"))
        fit = refine_cross(image, box, view=LocalView(tuple(p), K_SCALE))
        centre = kwargs["centre"]
        assert fit.accepted, fit.reason
        assert fit.view
        # the issue's figure for renders: 0.1 px; the 2-D cross sits on the visible wall, > 1 px away
        assert math.hypot(fit.x - centre[0], fit.y - centre[1]) <= 0.1
        assert math.hypot(plain.x - centre[0], plain.y - centre[1]) > 1.0
        np.testing.assert_allclose(fit.height_vector, p, atol=1e-12)
        np.testing.assert_allclose(fit.base_centre, (fit.x - p[0], fit.y - p[1]), atol=1e-12)


def _crosses_the_2d_fit_rejects():
    """Relief crosses (walls at 6-20 noise sigmas, blur 0.5 px), every third with a bright
    wall on one bar and a dark one on the other (a tilted view under a ring light), that
    the 2-D fit rejects: ``(kwargs, box, p, image)`` each (seeded: a draw with several
    2-D rejections among 16)."""
    rng = np.random.default_rng(3)
    for k in range(16):
        kwargs, box, p = _relief_case(rng)
        kwargs["blur_sigma"] = 0.5
        if k % 3 == 0:
            kwargs["wall_levels"] = np.array([1.0, 0.8, -0.9, -0.7])
        image = draw_relief_cross(**kwargs) + rng.normal(0.0, 0.05, kwargs["shape"])
        if not refine_cross(image, box, params=ModelParams(relief="off")).accepted:
            yield kwargs, box, p, image


def test_a_relief_the_2d_cross_rejects_is_kept_with_the_view():
    """Where the 2-D fit rejects a relief cross (reduced chi^2: a wall beside the top face
    is not a bar; or its axes collapse), the relief fit with the view, judged on its own,
    keeps every one, on the top face: within a quarter of its width of the top-face
    centre, where the 2-D cross sits on the wall, more than half a width away."""
    rescued = 0
    for kwargs, box, p, image in _crosses_the_2d_fit_rejects():
        fit = refine_cross(image, box, view=LocalView(tuple(p), K_SCALE))
        assert fit.accepted and fit.quality["relief_rescued"] == 1.0, fit.reason
        assert math.hypot(fit.x - kwargs["centre"][0], fit.y - kwargs["centre"][1]) <= kwargs["bar_width"] / 4
        rescued += 1
    assert rescued >= 3  # the case exists


def test_a_rescued_fit_far_from_its_box_centre_is_refused():
    """A rescued relief fit (its 2-D fit rejected) is placed only by the rescue's coarse
    starts, which on a weave can find a crossing of tows instead of the marker: it must lie
    within RESCUE_BOX_FRACTION of its box's size from the box's centre. The crosses the
    rescue keeps above, with their boxes moved by 0.3 of their size, are refused for it;
    moved so that the box meets the image's border, where the box is not the cross's
    extent, the rule does not apply and they are kept."""
    from detector.refine.model import RESCUE_BOX_FRACTION

    panel_noise = np.random.default_rng(4)
    refused = kept = 0
    for kwargs, box, p, image in _crosses_the_2d_fit_rejects():
        shift = 0.3 * (box[3] - box[1])
        moved = (box[0], box[1] + shift, box[2], box[3] + shift)
        for extra, counted in ((30, "refused"), (0, "kept")):  # rows below the moved box: 0 = it meets the border
            rows = int(math.ceil(moved[3])) + extra - image.shape[0]
            wide = np.vstack([image, 1.0 + panel_noise.normal(0.0, 0.05, (rows, image.shape[1]))])  # more panel below
            fit = refine_cross(wide, moved, view=LocalView(tuple(p), K_SCALE))
            if counted == "refused":
                refused += not fit.accepted and f"more than {RESCUE_BOX_FRACTION:g} of the box" in fit.reason
            else:
                kept += fit.accepted and math.hypot(fit.x - kwargs["centre"][0], fit.y - kwargs["centre"][1]) <= 0.5
    assert refused >= 3 and kept >= 3, (refused, kept)


def test_relief_fit_reports_the_scatter_of_its_centre(rng):
    """The covariance says how far the centre scatters over noise draws: the empirical
    standard deviation of 24 draws is within its own sampling error (~15 %, 3 sigma ~ 45 %)
    of the mean reported sigma."""
    base_rng = np.random.default_rng(7)
    kwargs, box, p = _relief_case(base_rng, p=(1.0, -0.7))
    clean = draw_relief_cross(**kwargs)
    view = LocalView(tuple(p), K_SCALE)
    xs, ys, sx, sy = [], [], [], []
    for _ in range(24):
        fit = refine_cross(clean + rng.normal(0.0, 0.05, clean.shape), box, view=view)
        assert fit.accepted, fit.reason
        xs.append(fit.x)
        ys.append(fit.y)
        sx.append(math.sqrt(fit.cov[0, 0]))
        sy.append(math.sqrt(fit.cov[1, 1]))
    for values, sigmas in ((xs, sx), (ys, sy)):
        ratio = np.std(values, ddof=1) / np.mean(sigmas)
        assert 0.55 <= ratio <= 1.45, ratio


def test_relief_without_a_view_keeps_the_2d_fit_by_default(rng):
    kwargs, box, _ = _relief_case(rng)
    image = draw_relief_cross(**kwargs)
    default = refine_cross(image, box)
    plain = refine_cross(image, box, params=ModelParams(relief="off"))
    assert (default.x, default.y) == (plain.x, plain.y)
    assert not default.view and math.isnan(default.height_vector[0])
    with pytest.raises(ValueError, match="relief must be one of"):
        ModelParams(relief="maybe")


@pytest.mark.slow
@pytest.mark.render
def test_relief_fit_on_the_clean_render_removes_most_of_the_wall_bias(clean_render_errors):
    """``scenes/checks/relief_clean.yaml`` (textureless panel, seven crosses to the corners,
    no tilt), noise-free S0 and DoLP of ``stokes.exr``, ground-truth boxes, with the view.

    Measured (docs/refiner.md, a development figure: this scene chose the model's halo,
    mirror strip and rescue): median error to the top-face centre 0.08 px (S0, 7/7 kept),
    0.18 px (DoLP, 5/7) with the view, against 2.0 and 2.3 px for the 2-D fit on the same
    markers. The issue's goal is not reached in DoLP (the xfail test below); this test
    holds the part that is: the view's relief fit at least 5x closer than the 2-D fit,
    and at least as many markers kept.
    """
    errors = clean_render_errors
    for image in ("s0", "dolp"):
        relief, plain = errors[image]
        both = np.isfinite(relief) & np.isfinite(plain)
        assert both.sum() >= 4 and np.isfinite(relief).sum() >= np.isfinite(plain).sum()
        assert np.median(plain[both]) > 5 * np.median(relief[both]), (image, plain, relief)


@pytest.mark.slow
@pytest.mark.render
@pytest.mark.xfail(reason="issue 10's goal (median <= 0.1 px, max <= 0.3 px, <= 1 of 7 rejected) not reached: "
                          "measured S0 median 0.08 px but max 0.86 px (7/7 kept), DoLP median 0.18 px, max 0.97 px, "
                          "5/7 kept", strict=False)
def test_relief_fit_on_the_clean_render_meets_the_issue_goal(clean_render_errors):
    errors = clean_render_errors
    for image in ("s0", "dolp"):
        relief, _ = errors[image]
        kept = relief[np.isfinite(relief)]
        assert kept.size >= 6
        assert np.median(kept) <= 0.1 and np.max(kept) <= 0.3


@pytest.mark.slow
@pytest.mark.render
@pytest.mark.parametrize("intrinsics", [
    pytest.param(False, id="image-alone", marks=pytest.mark.xfail(
        reason="issue 10: p from the image alone is not within 0.3 px robustly -- it passed on the render of the "
               "machine it was developed on; on another machine's render of the same scene and seed (renders are "
               "not byte-identical across CPUs, 2026-12-24) the median reads 0.38 px, 7 kept (at 63ad0c9 too: "
               "0.39 px); held-out renders 0.24-1.67 px (docs/refiner.md)", strict=False)),
    pytest.param(True, id="intrinsics")])
def test_height_vector_from_the_image_alone_agrees_with_the_view(clean_render, intrinsics):
    """The relief fit with p free (``relief="image"``) on the clean render's noise-free S0,
    its markers pooled by ``refine_crosses`` (``detector.refine.height_field``: one p field
    over the image, or, with the camera's intrinsics, the panel's pose from the markers'
    sizes): its p against the view's at the true top-face centre, median over the accepted
    markers (at least 5 of 7), within issue 10's 0.3 px. A development render (the
    pooling was chosen on this scene); on the held-out renders the field from the image
    alone reads 0.24-1.67 px and the panel 0.08-0.51 px (docs/refiner.md)."""
    sample, meta = clean_render
    from simgen.io import read_exr

    stokes = read_exr(sample / "stokes.exr")
    s0 = stokes["S0"].astype(np.float64)
    view = view_from_sample_meta(meta)
    boxes = [(x, y, x + w, y + h) for x, y, w, h in (m["bbox"] for m in meta["markers"])]
    fits = refine_crosses(s0, boxes, params=ModelParams(relief="image"),
                          intrinsics=(view.K, view.dist) if intrinsics else None)
    gaps = [float(np.hypot(*(np.asarray(fit.height_vector) - view.height_vector(*m["top"]))))
            for fit, m in zip(fits, meta["markers"]) if fit.accepted]
    assert all(fit.quality.get("pooled_markers", 0) >= 5 for fit in fits if fit.accepted)
    assert len(gaps) >= 5 and np.median(gaps) <= 0.3, gaps


@pytest.fixture(scope="module")
def clean_render(renderer, tmp_path_factory):
    """The clean scene rendered once for this module's tests (no burst): its sample folder
    and parsed meta.json (the session's ``renderer`` gate runs first)."""
    out = tmp_path_factory.mktemp("relief") / "clean"
    subprocess.run([sys.executable, "-m", "moldsim.cli", "generate", "scenes/checks/relief_clean.yaml", "--count",
                    "1", "--seed", "0", "--out", str(out), "--set", "sensor.burst=1", "--no-progress"], check=True)
    sample = out / "samples" / "000000"
    return sample, json.loads((sample / "meta.json").read_text())


@pytest.fixture(scope="module")
def clean_render_errors(clean_render):
    """Per marker of the clean render, the distance to the top-face centre of the relief
    fit with the view and of the 2-D fit (NaN where rejected), S0 and DoLP."""
    from simgen.io import read_exr

    from detector.polarimetry import image_by_name

    sample, meta = clean_render
    stokes = read_exr(sample / "stokes.exr")
    s0, s1, s2 = (stokes[k].astype(np.float64) for k in ("S0", "S1", "S2"))
    view = view_from_sample_meta(meta)
    errors = {}
    for name in ("s0", "dolp"):
        img = image_by_name(s0, s1, s2, name)
        relief, plain = [], []
        for m in meta["markers"]:
            x, y, w, h = m["bbox"]
            box = (x, y, x + w, y + h)
            for fit, out_list in ((refine_cross(img, box, view=view), relief),
                                  (refine_cross(img, box, params=ModelParams(relief="off")), plain)):
                out_list.append(math.hypot(fit.x - m["top"][0], fit.y - m["top"][1]) if fit.accepted else math.nan)
        errors[name] = (np.array(relief), np.array(plain))
    return errors


@pytest.mark.slow
def test_false_acceptance_with_a_view_on_500_non_marker_crops(real_capture_crops):
    """With a view the relief fit also rescues 2-D rejections, so it is a new way to accept
    a non-marker: on the 300 synthetic and 200 real-capture crops of refine/test_model.py,
    at most 1 % accepted (measured 1 of 500; without the relief fit's 0.1 px sigma test,
    1 + 5 of 500: these crops chose that threshold). ~10-20 min: the rescue tries several
    starts per crop."""
    from detector.testing.synthetic import NEGATIVE_KINDS, random_negative_crop

    rng = np.random.default_rng(20251)
    view = LocalView((1.0, -0.6), K_SCALE)
    crops = [random_negative_crop(rng, NEGATIVE_KINDS[i % len(NEGATIVE_KINDS)], int(rng.integers(40, 81)))
             for i in range(300)]
    crops += real_capture_crops(rng, 200)
    accepted = sum(refine_cross(c, (0, 0, c.shape[1] - 1, c.shape[0] - 1), view=view).accepted for c in crops)
    print(f"model with a view: {accepted}/{len(crops)} non-marker crops accepted")
    assert accepted <= 5


def _relief_model(rng, geometry_from_view: bool, free_top: bool = False):
    """A noisy relief crop, its fitting model (:class:`detector.refine.relief_model._Relief`) on
    the pixels within 38 px of the centre, and parameters near (not at) the truth."""
    from detector.refine.relief_model import _Relief
    from detector.refine.view import BarGeometry

    kwargs, _, p = _relief_case(rng)
    image = draw_relief_cross(**kwargs) + rng.normal(0.0, 0.03, kwargs["shape"])
    yy, xx = np.mgrid[:81, :81].astype(np.float64)
    (cx, cy), phi = kwargs["centre"], math.radians(kwargs["angles_deg"][0])
    use = (np.hypot(xx - cx, yy - cy) < 38.0).ravel()
    bx, by, data = xx.ravel()[use], yy.ravel()[use], image.ravel()[use]
    phis = (phi + 0.01, phi + math.pi / 2 - 0.02)
    start = [cx + 0.3, cy - 0.2, *phis, 0.7]
    if geometry_from_view:
        geometry = [BarGeometry(kwargs["bar_width"], kwargs["draft"], float(-p @ [-math.sin(f), math.cos(f)]))
                    for f in phis]
        return _Relief(bx, by, data, DIMS, geometry, p, free_top), np.array([*start, 33.0, 32.0, 34.0, 31.0])
    return _Relief(bx, by, data, DIMS, None, None, free_top), np.array([*start, 33.0, 32.0, p[0] + 0.2, p[1] - 0.1])


def _central_differences(f, q, rel_step=1e-6):
    """(n, len(q)) central differences of ``f`` at ``q``, steps ``rel_step * max(|q_k|, 1)``."""
    columns = []
    for k in range(q.size):
        h = rel_step * max(abs(q[k]), 1.0)
        up, down = q.copy(), q.copy()
        up[k] += h
        down[k] -= h
        columns.append((f(up) - f(down)) / (up[k] - down[k]))
    return np.stack(columns, axis=1)


def _mosaic_factors(n: int, rng) -> np.ndarray:
    """(n, 3) Stokes factors (1, cos 2t, sin 2t) / 2 of pixels behind polarizers at
    random angles of 0, 45, 90 and 135 degrees (a DoFP mosaic's pixels)."""
    t = np.deg2rad(rng.choice([0.0, 45.0, 90.0, 135.0], n))
    return 0.5 * np.stack([np.ones(n), np.cos(2 * t), np.sin(2 * t)], axis=1)


def _of_a_mosaic(model, rng, mosaic):
    """``model`` with the Stokes factors of a mosaic's pixels (when ``mosaic``); with
    ``mosaic == "mapped"`` also each run of four pixels a group whose mean is projected out,
    random weights (as a robust fit's) and a fixed column (as a texture image)."""
    if not mosaic:
        return model
    extra = {}
    if mosaic == "mapped":
        n = model.xx.size
        extra = dict(cells=np.arange(n) // 4, weights=rng.uniform(0.2, 1.0, n),
                     fixed_columns=np.sin(0.3 * model.xx) + 0.1 * model.yy)
    return type(model)(model.xx, model.yy, model.data, DIMS, model.geometry, model.view_p, model.free_top,
                       kernel=model.kernel, stokes_factors=_mosaic_factors(model.xx.size, rng), **extra)


@pytest.mark.parametrize("geometry_from_view, free_top, mosaic",
                         [(True, False, False), (False, False, False), (False, True, False), (True, False, True),
                          (False, False, True), (False, True, True), (True, False, "mapped"), (True, True, "mapped")])
def test_relief_jacobian_is_the_derivative_of_the_residual(rng, geometry_from_view, free_top, mosaic):
    """The analytic variable-projection Jacobian (amplitudes re-solved, ridge included)
    against central differences of the residual: per parameter, the largest difference is
    below 1e-6 of the column's largest entry (the differences' own error, at steps of 1e-6
    of the parameter, is ~1e-9 relative); also of a mosaic's pixels (an S0, an S1 and an S2
    amplitude per strip)."""
    model, q = _relief_model(rng, geometry_from_view, free_top)
    model = _of_a_mosaic(model, rng, mosaic)
    analytic = model.jacobian(q)
    numeric = _central_differences(model.residual, q)
    scale = np.abs(numeric).max(axis=0)
    assert np.all(scale > 0)
    np.testing.assert_array_less(np.abs(analytic - numeric).max(axis=0), 1e-6 * scale)


def test_relief_fit_stops_once_its_centre_has_settled(rng):
    """The stopping rule (``centre_tol``, :class:`detector.refine.relief._CentreSettled`):
    on drawn relief crosses (not the model's own images: a linear convergence), with the
    view and from the image alone, the fit ends with fewer evaluations than scipy's
    tolerances alone take and its centre within ``CENTRE_TOL_SIGMA`` of its own standard
    deviation of theirs (fits that end at the evaluation budget either way left out: not
    converged)."""
    from functools import partial
    from unittest import mock

    from detector.refine import model
    from detector.refine.relief import CENTRE_TOL_SIGMA, fit_relief

    scale, checked, saved = 3.29, 0, []
    for k in range(10):
        image, _, p, box = random_relief_case(rng, scale, DIMS.draft_extension_mm)
        how = dict(view=LocalView(tuple(p), scale)) if k < 6 else dict(params=ModelParams(relief="image"))
        fits = []
        for tol in (None, CENTRE_TOL_SIGMA):
            with mock.patch.object(model, "fit_relief", partial(fit_relief, centre_tol=tol)):
                fits.append(refine_cross(image, box, **how))
        full, settled = fits
        assert full.accepted == settled.accepted
        if not full.accepted or max(full.quality["relief_nfev"], settled.quality["relief_nfev"]) >= 60:
            continue
        checked += 1
        sigma = math.sqrt(np.trace(full.cov))
        assert math.hypot(settled.x - full.x, settled.y - full.y) <= CENTRE_TOL_SIGMA * sigma
        saved.append(full.quality["relief_nfev"] - settled.quality["relief_nfev"])
    assert checked >= 6 and min(saved) >= 0 and np.median(saved) >= 3


def test_relief_fit_stops_when_an_arm_runs_out_of_the_pixels(rng):
    """The stopping rule where a parameter is unseen: an arm whose end lies beyond the
    fitted pixels (a full-resolution crop cut by its box) has a Jacobian column of zeros, so
    ``J^T J`` is singular. The rule must still bound the centre (by the pseudo-inverse, as
    the reported covariance is); an inverse that failed there let every such fit run on to
    scipy's ``ftol`` (measured: the full-resolution benchmark frame's DoLP fits 22 and 34
    evaluations either way). Drawn crosses with the view, pixels within 26 px of the centre
    (the arm ends 33 px out left out): fewer evaluations than scipy's tolerances alone, the
    centre within ``CENTRE_TOL_SIGMA`` standard deviations of theirs."""
    from detector.refine.relief import CENTRE_TOL_SIGMA, ReliefStart, fit_relief
    from detector.refine.view import BarGeometry

    yy, xx = np.mgrid[:81, :81].astype(np.float64)
    saved = []
    for _ in range(6):
        kwargs, _, p = _relief_case(rng)
        image = draw_relief_cross(**kwargs) + rng.normal(0.0, 0.03, kwargs["shape"])
        (cx, cy), phi = kwargs["centre"], math.radians(kwargs["angles_deg"][0])
        use = np.hypot(xx - cx, yy - cy) < 26.0
        phis = (phi + 0.01, phi + math.pi / 2 - 0.02)
        geometry = [BarGeometry(kwargs["bar_width"], kwargs["draft"], float(-p @ [-math.sin(f), math.cos(f)]))
                    for f in phis]
        start = ReliefStart(cx + 0.3, cy - 0.2, *phis, 0.7, (33.0, 32.0, 34.0, 31.0))
        full, settled = (fit_relief(image, use, xx.ravel(), yy.ravel(), start, DIMS, geometry, centre_tol=tol)
                         for tol in (None, CENTRE_TOL_SIGMA))
        assert max(full.quality["relief_nfev"], settled.quality["relief_nfev"]) < 60  # both converged
        sigma = math.sqrt(np.trace(full.cov[:2, :2]))
        assert math.hypot(*(settled.centre - full.centre)) <= CENTRE_TOL_SIGMA * sigma
        saved.append(full.quality["relief_nfev"] - settled.quality["relief_nfev"])
    assert min(saved) >= 0 and np.median(saved) >= 3, saved


def test_relief_fit_with_the_analytic_jacobian_finds_what_finite_differences_find(rng):
    """The same fit (centre, p, covariance) whichever Jacobian the optimiser is given: both
    converge to the one least-squares minimum, to within the optimiser's tolerance (ftol
    1e-10 of a cost of ~dof/2 noise variances leaves ~sqrt(2e-10 dof) ~ 1e-3 of a standard
    deviation); the covariance is that of the same model: at the fit's parameters, the
    covariance from central differences of the residual to 1e-6, and the one the
    finite-difference fit reports to the error of its one-sided differences (~1e-4)."""
    from detector.refine.relief import ReliefStart, fit_relief

    model, q = _relief_model(rng, geometry_from_view=False)
    image = np.full(81 * 81, np.nan)
    yy, xx = np.mgrid[:81, :81].astype(np.float64)
    use = np.zeros(81 * 81, bool)
    flat = (np.round(model.yy) * 81 + np.round(model.xx)).astype(int)
    image[flat], use[flat] = model.data, True
    start = ReliefStart(q[0], q[1], q[2], q[3], q[4], (q[5], q[5], q[6], q[6]))
    # centre_tol None: the analytic fit runs to scipy's tolerances, as the 2-point one does
    fits = [fit_relief(image, use, xx.ravel(), yy.ravel(), start, DIMS, jacobian=j, centre_tol=None)
            for j in ("analytic", "2-point")]
    sigma = np.sqrt(np.diag(fits[1].cov))
    np.testing.assert_array_less(np.abs(np.r_[fits[0].centre - fits[1].centre, fits[0].p - fits[1].p]), 2e-3 * sigma)
    np.testing.assert_allclose(np.sqrt(np.diag(fits[0].cov)), np.sqrt(np.diag(fits[1].cov)), rtol=1e-3)
    fit = fits[0]
    q_fit = np.array([*fit.centre, *fit.phis, fit.s, fit.arms[0], fit.arms[2], *fit.p])
    numeric = _central_differences(model.residual, q_fit)
    cov = fit.residual_variance * np.linalg.pinv(numeric.T @ numeric, rcond=1e-12, hermitian=True)
    np.testing.assert_allclose(fit.cov[:2, :2], cov[:2, :2], rtol=1e-6)
    np.testing.assert_allclose(fit.cov[2:, 2:], cov[7:, 7:], rtol=1e-6)


@pytest.mark.parametrize("geometry_from_view, free_top, mosaic",
                         [(True, False, False), (False, False, False), (True, True, False), (True, False, True),
                          (False, False, True), (True, False, "mapped")])
def test_relief_kernel_agrees_with_the_numpy_model(rng, geometry_from_view, free_top, mosaic):
    """The compiled kernel (``detector.refine._numba.relief``) against its numpy reference
    (duals on arrays): the same design matrix, residual and variable-projection Jacobian
    to 1e-9, at a point near the truth and at one 0.2 further (other walls shown); also
    on a mosaic's pixels."""
    pytest.importorskip("numba")
    from detector.refine._numba import relief as _relief_numba

    reference, q = _relief_model(rng, geometry_from_view, free_top)
    reference = _of_a_mosaic(reference, rng, mosaic)
    compiled = copy.copy(reference)
    compiled.kernel, compiled._last, compiled._edges = _relief_numba, None, None
    for step in (np.zeros(q.size), rng.normal(0.0, 0.2, q.size)):  # two points: other walls shown
        at = q + step
        m_ref, geometry_ref = reference.design(at)
        m, geometry = compiled.design(at)
        np.testing.assert_allclose(m, m_ref, rtol=0, atol=1e-9)
        assert geometry == geometry_ref
        np.testing.assert_allclose(compiled.residual(at), reference.residual(at), rtol=0, atol=1e-9)
        jac_ref = reference.jacobian(at)
        np.testing.assert_allclose(compiled.jacobian(at), jac_ref, rtol=0, atol=1e-9 * np.abs(jac_ref).max())
        compiled._last = None  # the Jacobian without the residual's cached amplitudes
        np.testing.assert_allclose(compiled.jacobian(at), jac_ref, rtol=0, atol=1e-9 * np.abs(jac_ref).max())


def test_relief_fit_is_the_same_with_either_backend(rng):
    """The whole fit (start grid, optimiser, covariance) by the kernel and by numpy: the
    same centre to 1e-7 px (rounding of 1e-15 in the Jacobian may change the optimiser's
    last steps, which are below its tolerance, 1e-3 of the centre's sigma, ~1e-5 px)."""
    pytest.importorskip("numba")
    from detector.refine.relief import ReliefStart, fit_relief

    model, q = _relief_model(rng, geometry_from_view=True)
    yy, xx = np.mgrid[:81, :81].astype(np.float64)
    image, use = np.full(81 * 81, np.nan), np.zeros(81 * 81, bool)
    flat = (np.round(model.yy) * 81 + np.round(model.xx)).astype(int)
    image[flat], use[flat] = model.data, True
    start = ReliefStart(*q[:5], tuple(q[5:9]))
    fits = [fit_relief(image, use, xx.ravel(), yy.ravel(), start, DIMS, model.geometry, backend=b)
            for b in ("numba", "numpy")]
    np.testing.assert_allclose(fits[0].centre, fits[1].centre, rtol=0, atol=1e-7)
    np.testing.assert_allclose(fits[0].cov, fits[1].cov, rtol=1e-6, atol=0)


def test_a_flat_marker_in_a_view_keeps_the_2d_fit(rng):
    """A view of a flat (printed, 1 um high) cross predicts p and the draft ~0: the 2-D cross
    is then the relief model, and the fit with the view is the fit without it (the relief
    model's top face reads as the panel: it cannot represent a flat cross). The same cross
    seen with the CAD's 1.5 mm height does get the relief fit."""
    from dataclasses import replace

    from detector.testing.synthetic import draw_cross

    flat = _down_view(replace(DIMS, height_mm=0.001))
    for _ in range(3):
        centre = np.array([700.0, 200.0]) + rng.uniform(-0.5, 0.5, 2)
        theta = rng.uniform(0, 90)
        image = draw_cross((120, 120), (60.0, 60.0) + (centre - centre.round()), (theta, theta + 90), 1.6, 30.0,
                           0.6, 20.0, 100.0, rng, noise_sigma=1.0)
        # the crop sits at the image position `centre` of the view (a crop's origin shifts it)
        offset = centre.round() - 60.0
        K = flat.K.copy()
        K[0, 2] -= offset[0]
        K[1, 2] -= offset[1]
        view = MarkerView(K, flat.dist, flat.world_to_camera, None, flat.dims)
        tall = MarkerView(K, flat.dist, flat.world_to_camera, None, DIMS)
        box = (20.0, 20.0, 100.0, 100.0)
        plain, with_view = refine_cross(image, box), refine_cross(image, box, view=view)
        assert plain.accepted and with_view.accepted, (plain.reason, with_view.reason)
        assert (with_view.x, with_view.y) == (plain.x, plain.y)
        assert with_view.quality.get("relief_negligible") == 1.0
        relief = refine_cross(image, box, view=tall)  # a flat cross is no relief: accepted or not, it was tried
        assert "relief_negligible" not in relief.quality
        assert "relief_shift_px" in relief.quality or "relief fit" in relief.reason


def test_the_shift_limit_is_a_length_on_the_panel(rng):
    """At full resolution (6.58 px/mm) a relief seen obliquely (|p| = 4.6 px) puts the 2-D
    fit ~5 px from the top-face centre: beyond the 4 px set at half resolution (3.29 px/mm),
    within ``max_relief_shift_mm`` = 1.2 mm at the marker's scale. The relief fit is kept and
    lands on the top face; with the limit in pixels alone it is rejected for the move."""
    scale = 2 * K_SCALE
    kept = []
    for _ in range(3):
        image, c, p, box = random_relief_case(rng, scale, DIMS.draft_extension_mm, p_size=4.6, blur_sigma=0.3)
        view = LocalView(tuple(p), scale)
        fit = refine_cross(image, box, view=view)
        pixels_only = refine_cross(image, box, view=view, params=ModelParams(max_relief_shift_mm=0.0))
        assert fit.accepted and fit.quality["relief_shift_px"] > 4.0
        assert not pixels_only.accepted and "centre moved" in pixels_only.reason
        kept.append(math.hypot(fit.x - c[0], fit.y - c[1]))
    assert max(kept) < 0.3


def test_the_shift_limit_at_half_resolution_stays_four_pixels():
    from types import SimpleNamespace

    from detector.refine.accept import max_relief_shift
    from detector.refine.view import BarGeometry

    def fit_at(px_per_mm):
        width = DIMS.bar_width_mm * px_per_mm
        return SimpleNamespace(geometry=[BarGeometry(width, 0.3, 0.0), BarGeometry(width, 0.3, 0.0)])

    params = ModelParams()
    assert max_relief_shift(fit_at(K_SCALE), DIMS, params) == 4.0  # 1.2 mm x 3.29 = 3.95 px < 4
    assert max_relief_shift(fit_at(2 * K_SCALE), DIMS, params) == pytest.approx(1.2 * 2 * K_SCALE)
    assert max_relief_shift(fit_at(1.0), DIMS, params) == 4.0


def test_relief_fit_says_why_where_its_pixels_cannot_determine_the_model(rng):
    """Pixels that cannot determine the model's linear part (here 60 of them at one place,
    so the background plane's slopes are the constant's multiples; in the renders, a box
    all but clipped by the ring light's reflection) give a reason, not a LinAlgError from
    the singular normal equations: a failed fit returns a reason, it does not raise."""
    from detector.refine.relief import SINGULAR_REASON, ReliefStart, fit_relief
    from detector.refine.view import BarGeometry

    n = 60
    xx, yy = np.full(n, 40.0), np.full(n, 40.0)
    pixels = 1.0 + rng.normal(0.0, 0.01, n)
    geometry = [BarGeometry(1.6, 0.4, 0.5), BarGeometry(1.6, 0.4, -0.3)]
    start = ReliefStart(40.2, 39.9, 0.3, 0.3 + math.pi / 2, 0.7, (30.0, 30.0, 30.0, 30.0))
    assert fit_relief(pixels, np.ones(n, bool), xx, yy, start, DIMS, geometry) == SINGULAR_REASON
