"""Triangulation of one marker from its views: a linear (DLT) start refined by weighted
non-linear least squares (SciPy ``least_squares``) on the reprojection residuals.

OpenCV's ``triangulatePoints`` takes exactly two views and no weights, so the N-view
DLT (an SVD of a 2N x 4 system, a few lines of numpy) gives the start, and SciPy does
the refinement; each observation's residual is whitened by its own 2 x 2 covariance
(the refiner's), so the fit is the maximum-likelihood point for Gaussian centre errors
with the camera poses taken as exact.

Convention: pixels
    Observations and intrinsics in one pixel frame (the per-angle frame of
    :mod:`moldsim.conventions`, integer = pixel centre); camera poses camera-to-world
    (4, 4), OpenCV camera axes, mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares

from moldsim import conventions  # noqa: F401  (the pixel convention cited above)


@dataclass
class Triangulation:
    """One marker's 3-D point. ``status`` is "ok" or a one-line reason it failed (then
    ``point`` is NaN)."""

    status: str
    point: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  #: (3,) world mm
    cov: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))  #: (3, 3) mm^2, from the centres
    residuals_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  #: (N, 2) reprojection residuals
    n_views: int = 0
    ray_angle_deg: float = math.nan  #: largest angle between two views' rays at the point

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def _normalised(xy: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    return cv2.undistortPoints(np.asarray(xy, dtype=np.float64).reshape(-1, 1, 2), K, dist, None, None, None,
                               (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-14)).reshape(-1, 2)


def dlt_point(normalised: np.ndarray, world_to_camera: np.ndarray) -> np.ndarray:
    """Linear N-view triangulation (homogeneous DLT, Hartley & Zisserman §12.2).

    Parameters
    ----------
    normalised : (N, 2) undistorted normalised image coordinates.
    world_to_camera : (N, 4, 4).

    Returns
    -------
    (3,) world point (NaN for a point at infinity).
    """
    rows = []
    for (u, v), T in zip(normalised, world_to_camera):
        P = T[:3, :4]
        rows += [u * P[2] - P[0], v * P[2] - P[1]]
    A = np.asarray(rows)
    A = A / np.linalg.norm(A, axis=1, keepdims=True)
    _, _, vt = np.linalg.svd(A)
    X = vt[-1]
    if abs(X[3]) < 1e-12 * np.abs(X[:3]).max():
        return np.full(3, np.nan)
    return X[:3] / X[3]


def project(point: np.ndarray, world_to_camera: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(3,) world point -> (N, 2) pixels in each of N cameras ((N, 4, 4) poses)."""
    out = np.empty((len(world_to_camera), 2))
    for i, T in enumerate(world_to_camera):
        rvec, _ = cv2.Rodrigues(T[:3, :3])
        out[i] = cv2.projectPoints(point.reshape(1, 1, 3), rvec, T[:3, 3], K, dist)[0].reshape(2)
    return out


def max_ray_angle_deg(point: np.ndarray, centres: np.ndarray) -> float:
    """Largest angle (degrees) between the rays from ``centres`` ((N, 3)) to ``point``."""
    d = centres - point
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    c = np.clip(d @ d.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(c.min())))


def triangulate(xy: np.ndarray, covs: np.ndarray, camera_to_world: np.ndarray, K: np.ndarray, dist: np.ndarray,
                min_ray_angle_deg: float = 2.0) -> Triangulation:
    """Triangulate one marker from N observations.

    Parameters
    ----------
    xy : (N, 2) observed centres, px.
    covs : (N, 2, 2) their covariances, px^2 (positive definite).
    camera_to_world : (N, 4, 4) the camera poses used (measured ones, in an experiment).
    K : (3, 3) intrinsics of the pixel frame of ``xy``; dist : (5,) OpenCV k1 k2 p1 p2 k3.
    min_ray_angle_deg : views whose rays span less are a singular geometry.

    Returns
    -------
    :class:`Triangulation` (never raises for bad geometry: the status says why).
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    n = len(xy)
    if n < 2:
        return Triangulation(status=f"fewer than two valid views ({n})", n_views=n)
    w2c = np.stack([np.linalg.inv(C) for C in camera_to_world])
    centres = np.asarray(camera_to_world)[:, :3, 3]
    X0 = dlt_point(_normalised(xy, K, dist), w2c)
    if not np.isfinite(X0).all():
        return Triangulation(status="singular geometry (the rays meet at infinity)", n_views=n)
    angle = max_ray_angle_deg(X0, centres)
    if angle < min_ray_angle_deg:
        return Triangulation(status=f"singular geometry (rays span {angle:.2f} deg < {min_ray_angle_deg:g} deg)",
                             n_views=n, ray_angle_deg=angle)
    depth = np.einsum("nij,j->ni", w2c[:, :3, :3], X0) + w2c[:, :3, 3]
    if (depth[:, 2] <= 0).any():
        return Triangulation(status="singular geometry (the point lies behind a camera)", n_views=n,
                             ray_angle_deg=angle)
    # whitening: r_i = L_i^-1 (pi_i(X) - x_i) with cov_i = L_i L_i^T
    Linv = np.stack([np.linalg.inv(np.linalg.cholesky(c)) for c in np.asarray(covs, dtype=np.float64)])

    def residuals(X):
        return np.einsum("nij,nj->ni", Linv, project(X, w2c, K, dist) - xy).ravel()

    scale = max(1.0, float(np.abs(X0).max()))
    sol = least_squares(residuals, X0, method="lm", x_scale=scale, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    X = sol.x
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac)
    except np.linalg.LinAlgError:
        return Triangulation(status="singular geometry (normal equations not invertible)", n_views=n,
                             ray_angle_deg=angle)
    return Triangulation(status="ok", point=X, cov=cov, residuals_px=project(X, w2c, K, dist) - xy, n_views=n,
                         ray_angle_deg=max_ray_angle_deg(X, centres))
