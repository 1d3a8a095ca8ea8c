"""The experiment's geometry without rendering: triangulation, poses, distance errors,
the error budget's configurations, bad input. Known answers from exact projections."""

from __future__ import annotations

import math

import numpy as np

from validation.experiment import metrics, poses
from validation.experiment.run import CONFIGURATIONS, ViewData, solve
from validation.experiment.triangulate import project, triangulate

K = np.array([[3600.0, 0.0, 160.0], [0.0, 3600.0, 160.0], [0.0, 0.0, 1.0]])  # ~ the per-angle camera
DIST = np.array([-0.02, 0.0, 0.0, 0.0, 0.0])


def look_at(centre, target) -> np.ndarray:
    """Camera-to-world (OpenCV axes) at ``centre`` looking at ``target``."""
    f = np.asarray(target, float) - centre
    f /= np.linalg.norm(f)
    x = np.cross(f, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = x, np.cross(f, x), f, centre
    return M


def ring_cameras(point, n=5, distance=550.0, tilt_deg=10.0, az0=0.0, rng=None) -> np.ndarray:
    """``n`` views round the normal, azimuths evenly spread; with ``rng`` each view's tilt
    is drawn in [0.5, 1.5] x ``tilt_deg`` (an irregular ring)."""
    out = []
    for j in range(n):
        tilt = tilt_deg * (rng.uniform(0.5, 1.5) if rng is not None else 1.0)
        a, t = math.radians(az0 + 360.0 * j / n), math.radians(tilt)
        c = point + distance * np.array([math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), math.cos(t)])
        out.append(look_at(c, point))
    return np.stack(out)


def observe(point, cams) -> np.ndarray:
    return project(point, np.stack([np.linalg.inv(C) for C in cams]), K, DIST)


def test_exact_projections_give_the_point(rng):
    X = np.array([120.0, -40.0, 1.5])
    cams = ring_cameras(X, tilt_deg=8.0)
    t = triangulate(observe(X, cams), np.repeat(np.eye(2)[None] * 0.01, 5, 0), cams, K, DIST)
    assert t.ok
    np.testing.assert_allclose(t.point, X, atol=1e-9)
    assert np.abs(t.residuals_px).max() < 1e-8


def test_noisy_centres_match_the_formal_covariance(rng):
    """Mahalanobis distance of the error under the fit's covariance ~ chi2(3): mean 3,
    variance 6; over 300 trials the mean's standard error is sqrt(6/300) = 0.14."""
    X = np.array([0.0, 0.0, 1.5])
    cams = ring_cameras(X, tilt_deg=12.0)
    sig = np.array([0.05, 0.2, 0.1, 0.05, 0.3])
    covs = np.stack([np.eye(2) * s * s for s in sig])
    d2 = []
    for _ in range(300):
        xy = observe(X, cams) + rng.standard_normal((5, 2)) * sig[:, None]
        t = triangulate(xy, covs, cams, K, DIST)
        e = t.point - X
        d2.append(e @ np.linalg.solve(t.cov, e))
    assert abs(np.mean(d2) - 3.0) < 4 * math.sqrt(6 / 300)


def test_bad_geometry_is_a_status_not_a_crash():
    X = np.array([0.0, 0.0, 1.5])
    one = ring_cameras(X, n=1)
    assert triangulate(observe(X, one), np.eye(2)[None], one, K, DIST).status.startswith("fewer than two valid")
    same = np.stack([look_at(np.array([0.0, 0.0, 550.0]), X)] * 3)  # three views from one place
    t = triangulate(observe(X, same), np.repeat(np.eye(2)[None], 3, 0), same, K, DIST)
    assert t.status.startswith("singular geometry") and not np.isfinite(t.point).any()


def test_pose_errors_compose_as_documented(rng):
    X = poses.rigid([1.0, -2.0, 3.0], [0.0, -80.0, 150.0])
    C = ring_cameras(np.zeros(3))
    none = poses.measured_cameras(C, X, np.repeat(np.eye(4)[None], 5, 0), np.eye(4))
    np.testing.assert_allclose(none, C, atol=1e-12)
    D = poses.pose_error(0.0, 0.0, rng)
    np.testing.assert_allclose(D, np.eye(4), atol=0)
    # a pure translation t of the flange (measured in its frame) moves the camera by R_F t
    T = poses.rigid([0, 0, 0], [0.1, 0.2, -0.3])
    moved = poses.measured_cameras(C[:1], X, T[None], np.eye(4))[0]
    F = poses.flange_from_camera(C[0], X)
    np.testing.assert_allclose(moved[:3, 3] - C[0][:3, 3], F[:3, :3] @ [0.1, 0.2, -0.3], atol=1e-12)


def test_a_uniform_scale_gives_its_mm_per_m(rng):
    exact = rng.uniform(-1500, 1500, (8, 3))
    pairs, d, e = metrics.pair_errors_mm_per_m(exact * (1 + 2e-4), exact, 1000.0)
    assert len(pairs) and (d >= 1000).all()
    np.testing.assert_allclose(e, 0.2, rtol=1e-9)  # 2e-4 = 0.2 mm per m


def test_summary_of_normal_errors(rng):
    """Signed errors N(0, s): median |e| -> 0.6745 s, U95 -> 2 s; with 20000 errors the
    median's standard error is ~ 1.25 s / (2 sqrt(n) phi(0.6745)) ~ 0.0074 s."""
    s = 0.25
    e = rng.normal(0, s, 20000)
    out = metrics.summarise(e, rng, resamples=200)
    assert abs(out["median"] - 0.6745 * s) < 4 * 0.0074 * s
    assert abs(out["u95"] - 2 * s) < 4 * 2 * s / math.sqrt(2 * len(e))
    assert out["ci"]["median"][0] < out["median"] < out["ci"]["median"][1]
    empty = metrics.summarise(np.array([np.nan]), rng)
    assert empty["n"] == 0 and math.isnan(empty["median"])


class _Exp:
    """The parts of an Experiment that :func:`solve` reads."""

    def __init__(self, n_markers, tracker=(0.045, 0.01), eye_hand=(0.03, 0.005)):
        from validation.experiment.config import Measurement, PoseError, Results, Robot

        self.n_markers = n_markers
        self.measurement = Measurement()
        self.results = Results()
        self.robot = Robot(tracker=PoseError(position_sigma_mm=tracker[0], rotation_sigma_deg=tracker[1]),
                           eye_hand_error=PoseError(position_sigma_mm=eye_hand[0], rotation_sigma_deg=eye_hand[1]))


def synthetic_views(points, skip=(), rng=None):
    views = []
    for k, X in enumerate(points):
        if k in skip:
            continue
        for C in ring_cameras(X, tilt_deg=10.0, az0=37.0 * k, rng=rng):
            views.append(ViewData(index=len(views), marker=k, camera_true=C, K=K, dist=DIST,
                                  truth_xy=observe(X, C[None])[0], exact_world=X))
    return views


def rows_of(views, rng, sigma):
    return [{"view": v.index, "visible": 1.0, "valid": True, "reason": "", "truth": v.truth_xy.tolist(),
             "xy": (v.truth_xy + sigma * rng.standard_normal(2)).tolist(), "cov": (np.eye(2) * sigma ** 2).tolist()}
            for v in views]


def test_budget_configurations_switch_their_sources(rng):
    pts = np.array([[-1500.0, -500, 1.5], [0, 500, 1.5], [1500, -500, 1.5], [700, 0, 1.5]])
    views = synthetic_views(pts, rng=rng)
    exp = _Exp(len(pts))
    rows = rows_of(views, rng, 0.1)
    D = np.stack([poses.pose_error(0.045, 0.01, rng) for _ in views])
    E = poses.pose_error(0.03, 0.005, rng)
    err = {}
    for c in CONFIGURATIONS:
        o = solve(exp, views, rows, D, E, c)
        assert o.status == ["ok"] * len(pts)
        err[c] = metrics.pair_errors_mm_per_m(o.points, pts, 1000.0)[2]
    assert np.abs(err["both"]).max() < 1e-9  # exact centres, exact poses: numerical precision
    for c in ("full", "perfect_centres", "perfect_poses", "tracker_only", "eye_hand_only"):
        assert np.abs(err[c]).max() > 1e-6, c
    # exact centres and poses with only the eye-hand error: the measured centres play no part
    o1 = solve(exp, views, rows, D, E, "eye_hand_only")
    o2 = solve(exp, views, rows_of(views, rng, 0.3), D, E, "eye_hand_only")
    np.testing.assert_allclose(o1.points, o2.points, atol=0)


def test_an_even_ring_of_views_cancels_the_eye_hand_error(rng):
    """Five views evenly spread round each marker at one tilt: the eye-hand error moves
    every marker by the same vector (its effect is a low harmonic of the azimuth, which
    five even azimuths average to the same value whatever the ring's start), so the
    distances stay exact; an irregular ring does not."""
    pts = np.array([[-1500.0, -500, 1.5], [0, 500, 1.5], [1500, -500, 1.5]])
    E = poses.pose_error(0.03, 0.005, rng)
    ident = None
    for irregular, expect_exact in ((None, True), (rng, False)):
        views = synthetic_views(pts, rng=irregular)
        ident = np.repeat(np.eye(4)[None], len(views), 0)
        o = solve(_Exp(len(pts)), views, None, ident, E, "eye_hand_only")
        e = np.abs(metrics.pair_errors_mm_per_m(o.points, pts, 1000.0)[2]).max()
        assert (e < 1e-8) == expect_exact, e
        shift = np.linalg.norm(o.points - pts, axis=1)
        assert shift.min() > 1e-3  # the points did move (by ~ 550 mm x 0.005 deg)


def test_markers_that_cannot_be_triangulated_are_listed(rng):
    pts = np.array([[-1500.0, -500, 1.5], [0, 500, 1.5], [1500, -500, 1.5]])
    views = synthetic_views(pts, skip=(2,))  # marker 2: no view aims at it
    rows = rows_of(views, rng, 0.1)
    for r in rows[5:9]:  # marker 1: four of its five fits rejected
        r.update(valid=False, reason="refiner rejected the fit (test)")
    o = solve(_Exp(len(pts)), views, rows, np.repeat(np.eye(4)[None], len(views), 0), np.eye(4), "full")
    assert o.status[0] == "ok"
    assert o.status[1].startswith("fewer than two valid views (1)") and "4 x refiner rejected" in o.status[1]
    assert o.status[2].startswith("marker never in view")
    assert np.isnan(o.points[1:]).all()
    _, _, e = metrics.pair_errors_mm_per_m(o.points, pts, 1000.0)
    assert len(e) == 3 and np.isnan(e).sum() == 3  # pairs with a missing marker: NaN, not dropped
