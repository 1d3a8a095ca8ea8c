"""The robot cell's rigid transforms: the true and measured camera poses of every view.

Convention: transforms are (4, 4) numpy arrays in mm, ``A_to_B`` maps A coordinates to
B. The camera frame is OpenCV's (x right, y down, z forward), as :mod:`simgen.camera`.
The world frame is the part's: top face z = 0, normal +z. The eye-hand transform ``X``
is the camera in the flange frame, so a camera pose is ``C = F @ X`` (``F`` the flange
in the world). The tracker measures ``F`` with an error ``F_hat = F @ D`` (``D`` a small
rigid motion in the flange frame); the calibration gives ``X_hat = X @ E``; the
experiment then uses ``C_hat = F_hat @ X_hat``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def rigid(rotvec_deg, translation_mm) -> np.ndarray:
    """(4, 4) transform from a rotation vector (degrees) and a translation (mm)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(rotvec_deg, dtype=np.float64), degrees=True).as_matrix()
    T[:3, 3] = np.asarray(translation_mm, dtype=np.float64)
    return T


def inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def pose_error(position_sigma_mm: float, rotation_sigma_deg: float, rng: np.random.Generator) -> np.ndarray:
    """A random small rigid motion: each rotation-vector component ~ N(0, rotation sigma),
    each translation component ~ N(0, position sigma). Draws 6 normals from ``rng``
    (also when the sigmas are 0, so that the streams stay aligned)."""
    z = rng.standard_normal(6)
    return rigid(z[:3] * rotation_sigma_deg, z[3:] * position_sigma_mm)


def flange_from_camera(camera_to_world: np.ndarray, eye_hand: np.ndarray) -> np.ndarray:
    """The flange pose ``F = C @ X^-1`` that puts the camera at ``camera_to_world``."""
    return camera_to_world @ inverse(eye_hand)


def measured_cameras(cameras_true: np.ndarray, eye_hand: np.ndarray, tracker_errors: np.ndarray,
                     eye_hand_error: np.ndarray) -> np.ndarray:
    """The camera poses the experiment uses, ``C_hat = (F @ D) @ (X @ E)``.

    Parameters
    ----------
    cameras_true : (N, 4, 4) true camera-to-world poses.
    eye_hand : (4, 4) true camera-in-flange transform ``X``.
    tracker_errors : (N, 4, 4) the tracker's error ``D`` of each view.
    eye_hand_error : (4, 4) the calibration's error ``E``.

    Returns
    -------
    (N, 4, 4) measured camera-to-world poses.
    """
    X_hat = eye_hand @ eye_hand_error
    return np.stack([flange_from_camera(C, eye_hand) @ D @ X_hat for C, D in zip(cameras_true, tracker_errors)])
