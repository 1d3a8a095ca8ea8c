"""Augmentations of polarizer-intensity stacks, moving keypoints and boxes with them.

Inputs are per-angle intensity stacks ``(C, H, W)``: C = 4 (I0, I45, I90, I135) or C = 3
(I0, I45, I90, the paper's three-channel version). Modes (paper §3.3 and §4.2):

``none``          identity.
``conventional``  random horizontal flip (p = 0.5), vertical flip (p = 0.5), rotation by
                  an angle uniform in [-max_rotation_deg, max_rotation_deg]; pixel values
                  untouched (the polarization is wrong afterwards).
``polar``         the same geometric draws, preceded by the physically consistent change
                  of the intensities: an odd number of flips swaps I45/I135 (Eq. 7) and a
                  rotation by phi rotates every AoLP with the content (Eq. 6).
``combined``      geometric draws as above and independent polarization draws (its own
                  flips, its own angle), so the polarization angle and the image angle
                  differ, and polarization may flip while the image does not (and v.v.).

Geometry: flips first, then a rotation about the image centre ``((W-1)/2, (H-1)/2)`` on
the same canvas (corners fill with 0 = no light, not with a mirrored border, which would
invent mirrored polarization). Keypoints move exactly. Boxes: exact for flips (and kept
as given without a rotation); for rotations, if per-instance ``masks`` are given the box
is the warped mask's extent (exact), else the box centre is rotated and its size kept (the hull of the rotated
corners would inflate a cross's box by up to sqrt(2), keeping the size errs less).
Instances whose keypoint leaves the image are dropped; boxes are clipped to the image.

Convention: pixels, Stokes
    Coordinates follow :mod:`moldsim.conventions` (integer = pixel centre; a box edge is
    at a half-integer), and angles are counter-clockwise as seen by the viewer of the
    image, which is also OpenCV's sign for ``getRotationMatrix2D`` in y-down images.

Sign of the polarization rotation (:data:`POLARIZATION_ROTATION_SIGN`)
    A camera rolled by +alpha counter-clockwise (seen from behind the camera, i.e. as
    the viewer of its image sees it) sees the scene's content rotated by phi = -alpha;
    a polarization direction fixed in the scene at image angle theta appears at
    theta - alpha = theta + phi (Eq. 6: AoLP' = AoLP - alpha). So rotating the image
    content by phi rotates every AoLP by +phi: the sign is +1. ``rotate_polarization``
    takes phi, the *content* rotation; the sensor roll is -phi.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from detector.names import AUGMENT_MODES
from moldsim.conventions import rotate_stokes, stokes_from_intensities

#: AoLP' = AoLP + POLARIZATION_ROTATION_SIGN * phi when the image content rotates by phi
#: (counter-clockwise as seen by the viewer). Derived in the module docstring; to be
#: checked against a physically rolled render.
POLARIZATION_ROTATION_SIGN = +1

MODES = AUGMENT_MODES
_ANGLES = {3: (0.0, 45.0, 90.0), 4: (0.0, 45.0, 90.0, 135.0)}
# Stokes (S0, S1, S2) from the intensities, Eq. 1; for three channels Eq. 3 gives
# I135 = I0 + I90 - I45, hence S2 = 2 I45 - I0 - I90.
_TO_STOKES = {4: np.array([[0.5, 0.5, 0.5, 0.5], [1, 0, -1, 0], [0, 1, 0, -1]], dtype=np.float64),
              3: np.array([[1, 0, 1], [1, 0, -1], [-1, 2, -1]], dtype=np.float64)}


def _check_stack(intensities) -> np.ndarray:
    x = np.asarray(intensities)
    if x.ndim != 3 or x.shape[0] not in (3, 4):
        raise ValueError(f"intensities must be (3 or 4, H, W), got shape {x.shape}")
    return x


def intensity_rotation_matrix(phi_deg: float, channels: int = 4) -> np.ndarray:
    """Matrix M with ``I' = M I`` per pixel for a content rotation by ``phi_deg`` (Eq. 6).

    Built as (intensities <- Stokes, Eq. 2) x (Stokes rotation, Eq. 6) x (Stokes <-
    intensities, Eq. 1). The 4x4 matrix is singular (the four intensities obey Eq. 3);
    the 3x3 one is not.

    Returns
    -------
    (channels, channels) float64.
    """
    if channels not in _TO_STOKES:
        raise ValueError(f"channels must be 3 or 4, got {channels}")
    # Eq. 6 with sensor roll alpha gives AoLP - alpha; a content rotation phi is a roll -phi.
    alpha = -POLARIZATION_ROTATION_SIGN * float(phi_deg)
    rot = np.eye(3)
    rot[1, 1], rot[2, 1] = rotate_stokes(1.0, 0.0, alpha)
    rot[1, 2], rot[2, 2] = rotate_stokes(0.0, 1.0, alpha)
    t = np.deg2rad(np.array(_ANGLES[channels]))
    from_stokes = 0.5 * np.stack([np.ones_like(t), np.cos(2 * t), np.sin(2 * t)], axis=1)
    return from_stokes @ rot @ _TO_STOKES[channels]


def rotate_polarization(intensities, phi_deg: float) -> np.ndarray:
    """Per-pixel intensity change of a content rotation by ``phi_deg`` (no geometric move).

    Parameters
    ----------
    intensities : (C, H, W), C = 3 (I0, I45, I90) or 4 (I0, I45, I90, I135).

    Returns
    -------
    (C, H, W) float64: AoLP rotated by ``POLARIZATION_ROTATION_SIGN * phi_deg``.
    """
    x = _check_stack(intensities)
    m = intensity_rotation_matrix(phi_deg, x.shape[0])
    return np.einsum("ij,jhw->ihw", m, x.astype(np.float64))


def flip_polarization(intensities) -> np.ndarray:
    """Per-pixel intensity change of a horizontal or vertical flip (AoLP -> -AoLP, Eq. 7).

    C = 4: swap I45 and I135. C = 3: I45' = I135 = I0 + I90 - I45 (Eq. 3).
    Returns (C, H, W) float64.
    """
    x = _check_stack(intensities).astype(np.float64)
    out = x.copy()
    if x.shape[0] == 4:
        out[1], out[3] = x[3], x[1]
    else:
        out[1] = x[0] + x[2] - x[1]
    return out


def _geometry_matrix(width: int, height: int, flip_h: bool, flip_v: bool, angle_deg: float) -> np.ndarray:
    """2x3 affine (our pixel coordinates): flips, then rotation about the image centre."""
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    flip = np.array([[-1.0 if flip_h else 1.0, 0, 0], [0, -1.0 if flip_v else 1.0, 0], [0, 0, 1]])
    flip[0, 2] = (width - 1) if flip_h else 0.0
    flip[1, 2] = (height - 1) if flip_v else 0.0
    rot = np.vstack([cv2.getRotationMatrix2D((cx, cy), float(angle_deg), 1.0), [0, 0, 1]])
    return (rot @ flip)[:2]


def _warp(img: np.ndarray, m: np.ndarray, interpolation: int) -> np.ndarray:
    """Warp an (H, W) or (H, W, C) image with the 2x3 affine ``m`` onto the same canvas."""
    h, w = img.shape[:2]
    return cv2.warpAffine(img, m, (w, h), flags=interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


@dataclass
class Augmented:
    """Result of :func:`augment`; ``keep`` indexes the input instances that survived."""

    intensities: np.ndarray
    keypoints: np.ndarray
    boxes: np.ndarray
    keep: np.ndarray
    masks: np.ndarray | None = None
    params: dict = field(default_factory=dict)


def apply_geometry(intensities, keypoints, boxes, flip_h: bool, flip_v: bool, angle_deg: float,
                   masks=None) -> Augmented:
    """Flip(s) then rotate by ``angle_deg`` (content, counter-clockwise as seen), moving
    keypoints and boxes; pixel values are not changed (see :func:`augment` for that).

    Parameters
    ----------
    intensities : (C, H, W).
    keypoints : (N, 2) ``(x, y)`` per-angle px.
    boxes : (N, 4) ``(x0, y0, x1, y1)``.
    masks : optional (N, H, W) bool instance masks (then rotated boxes are exact).

    Returns
    -------
    :class:`Augmented` (intensities float32).
    """
    x = _check_stack(intensities)
    c, h, w = x.shape
    kp = np.asarray(keypoints, dtype=np.float64).reshape(-1, 2)
    bx = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if len(kp) != len(bx):
        raise ValueError(f"{len(kp)} keypoints but {len(bx)} boxes")
    m = _geometry_matrix(w, h, flip_h, flip_v, angle_deg)
    img = _warp(np.ascontiguousarray(np.moveaxis(x.astype(np.float32), 0, -1)), m, cv2.INTER_LINEAR)
    img = np.moveaxis(img.reshape(h, w, c), -1, 0)
    kp_new = kp @ m[:, :2].T + m[:, 2]
    rotated = angle_deg % 360 != 0
    warped = None
    if masks is not None:
        mk = np.asarray(masks, dtype=bool)
        if mk.shape != (len(kp), h, w):
            raise ValueError(f"masks must be (N, H, W) = {(len(kp), h, w)}, got {mk.shape}")
        warped = np.stack([_warp(mi.astype(np.uint8), m, cv2.INTER_NEAREST) > 0 for mi in mk]) \
            if len(mk) else np.zeros((0, h, w), bool)
    if warped is not None and rotated:
        bx_new = np.zeros_like(bx)
        has = warped.any(axis=(1, 2))
        for k in np.flatnonzero(has):
            ys, xs = np.nonzero(warped[k])
            bx_new[k] = (xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5)
    else:
        has = np.ones(len(kp), bool)
        centre = np.stack([(bx[:, 0] + bx[:, 2]) / 2, (bx[:, 1] + bx[:, 3]) / 2], axis=1)
        half = np.stack([(bx[:, 2] - bx[:, 0]) / 2, (bx[:, 3] - bx[:, 1]) / 2], axis=1)
        if not rotated:  # flips alone map boxes exactly
            corners = np.stack([bx[:, :2], bx[:, 2:]], axis=1) @ m[:, :2].T + m[:, 2]
            bx_new = np.concatenate([corners.min(axis=1), corners.max(axis=1)], axis=1)
        else:
            c_new = centre @ m[:, :2].T + m[:, 2]
            bx_new = np.concatenate([c_new - half, c_new + half], axis=1)
    inside = (kp_new[:, 0] >= -0.5) & (kp_new[:, 0] < w - 0.5) & (kp_new[:, 1] >= -0.5) & (kp_new[:, 1] < h - 0.5)
    bx_new[:, [0, 2]] = np.clip(bx_new[:, [0, 2]], -0.5, w - 0.5)
    bx_new[:, [1, 3]] = np.clip(bx_new[:, [1, 3]], -0.5, h - 0.5)
    proper = (bx_new[:, 2] > bx_new[:, 0]) & (bx_new[:, 3] > bx_new[:, 1])
    keep = np.flatnonzero(inside & has & proper)
    bx_new = bx_new[keep]
    return Augmented(img.astype(np.float32), kp_new[keep], bx_new, keep,
                     None if warped is None else warped[keep],
                     {"flip_h": bool(flip_h), "flip_v": bool(flip_v), "image_angle_deg": float(angle_deg)})


def draw_params(mode: str, rng: np.random.Generator, max_rotation_deg: float = 180.0) -> dict:
    """Random parameters of one augmentation in ``mode`` (see module docstring)."""
    if mode not in MODES:
        raise ValueError(f"augmentation mode must be one of {MODES}, got {mode!r}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    if mode == "none":
        return {"flip_h": False, "flip_v": False, "image_angle_deg": 0.0, "pol_flip": False, "pol_angle_deg": 0.0}
    flip_h, flip_v = bool(rng.random() < 0.5), bool(rng.random() < 0.5)
    angle = float(rng.uniform(-max_rotation_deg, max_rotation_deg))
    if mode == "conventional":
        pol_flip, pol_angle = False, 0.0
    elif mode == "polar":
        pol_flip, pol_angle = flip_h != flip_v, angle
    else:  # combined: polarization drawn independently of the geometry
        pol_flip = bool(rng.random() < 0.5) != bool(rng.random() < 0.5)
        pol_angle = float(rng.uniform(-max_rotation_deg, max_rotation_deg))
    return {"flip_h": flip_h, "flip_v": flip_v, "image_angle_deg": angle, "pol_flip": pol_flip,
            "pol_angle_deg": pol_angle}


def apply_params(intensities, keypoints, boxes, params: dict, masks=None) -> Augmented:
    """Polarization change (flip, then rotation) followed by the geometric transform."""
    x = _check_stack(intensities)
    if params.get("pol_flip"):
        x = flip_polarization(x)
    if params.get("pol_angle_deg", 0.0):
        x = rotate_polarization(x, params["pol_angle_deg"])
    out = apply_geometry(x, keypoints, boxes, params["flip_h"], params["flip_v"], params["image_angle_deg"], masks)
    out.params = dict(params)
    return out


def augment(intensities, keypoints, boxes, mode: str, rng: np.random.Generator, masks=None,
            max_rotation_deg: float = 180.0) -> Augmented:
    """Draw and apply one augmentation of ``mode`` (module docstring) with ``rng``.

    Parameters
    ----------
    intensities : (C, H, W), C = 3 or 4 (I0, I45, I90[, I135]) per-angle images.
    keypoints : (N, 2); boxes : (N, 4) xyxy; masks : optional (N, H, W) bool.
    mode : one of ``MODES``; rng : ``numpy.random.Generator`` (required, no default).

    Returns
    -------
    :class:`Augmented` with the drawn ``params``.
    """
    params = draw_params(mode, rng, max_rotation_deg)
    return apply_params(intensities, keypoints, boxes, params, masks)


def random_crop(aug: Augmented, size: int, rng: np.random.Generator, positive_fraction: float = 0.8,
                min_visible: float = 0.5) -> Augmented:
    """A ``size`` x ``size`` window of an augmented item, moving keypoints, boxes and masks.

    Training on windows instead of whole frames keeps the markers at their full resolution
    while each step costs a fraction of a frame (the network is convolutional, so it is
    then run on whole frames). With probability ``positive_fraction`` the window is placed
    to contain one randomly chosen instance's box whole (where it fits), else anywhere.

    Parameters
    ----------
    aug : :class:`Augmented` with (C, H, W) intensities.
    size : window side, px (clamped to the image's sides).
    rng : ``numpy.random.Generator``.
    min_visible : an instance is kept if its keypoint lies in the window and at least this
        fraction of its mask pixels (or, without masks, of its box area) does.

    Returns
    -------
    :class:`Augmented` of the window; ``keep`` indexes the *original* instances and
    ``params["crop_xy"]`` holds the window's top-left pixel.

    Convention: pixels
        Integer window origin ``(x0, y0)``: a point ``(x, y)`` moves to ``(x - x0, y - y0)``.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    c, h, w = aug.intensities.shape
    cw, ch = min(int(size), w), min(int(size), h)
    n = len(aug.keep)
    x0 = y0 = None
    if n and rng.random() < positive_fraction:
        b = aug.boxes[int(rng.integers(n))]
        lo_x, hi_x = int(np.ceil(b[2] + 0.5 - cw)), int(np.floor(b[0] + 0.5))
        lo_y, hi_y = int(np.ceil(b[3] + 0.5 - ch)), int(np.floor(b[1] + 0.5))
        lo_x, hi_x = max(lo_x, 0), min(hi_x, w - cw)
        lo_y, hi_y = max(lo_y, 0), min(hi_y, h - ch)
        if lo_x <= hi_x and lo_y <= hi_y:
            x0, y0 = int(rng.integers(lo_x, hi_x + 1)), int(rng.integers(lo_y, hi_y + 1))
    if x0 is None:
        x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
    img = aug.intensities[:, y0:y0 + ch, x0:x0 + cw]
    kp = aug.keypoints - np.array([x0, y0], dtype=np.float64)
    bx = aug.boxes - np.array([x0, y0, x0, y0], dtype=np.float64)
    inside = (kp[:, 0] >= -0.5) & (kp[:, 0] < cw - 0.5) & (kp[:, 1] >= -0.5) & (kp[:, 1] < ch - 0.5)
    masks = None
    if aug.masks is not None:
        masks = aug.masks[:, y0:y0 + ch, x0:x0 + cw]
        total = aug.masks.reshape(n, h * w).sum(1)
        seen = masks.reshape(n, ch * cw).sum(1)
        visible = np.where(total > 0, seen / np.maximum(total, 1), 0.0)
        for k in np.flatnonzero(seen > 0):  # the box of the visible part, exact
            ys, xs = np.nonzero(masks[k])
            bx[k] = (xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5)
    else:
        area = (bx[:, 2] - bx[:, 0]) * (bx[:, 3] - bx[:, 1])
        bx[:, [0, 2]] = np.clip(bx[:, [0, 2]], -0.5, cw - 0.5)
        bx[:, [1, 3]] = np.clip(bx[:, [1, 3]], -0.5, ch - 0.5)
        visible = (bx[:, 2] - bx[:, 0]).clip(0) * (bx[:, 3] - bx[:, 1]).clip(0) / np.maximum(area, 1e-12)
    sel = np.flatnonzero(inside & (visible >= min_visible))
    return Augmented(np.ascontiguousarray(img), kp[sel], bx[sel], aug.keep[sel],
                     None if masks is None else masks[sel], {**aug.params, "crop_xy": (x0, y0)})


DISTRACTOR_SHAPES = ("ellipse", "blob", "bar", "ring")


def _distractor_mask(shape: str, rng: np.random.Generator, max_size: int) -> np.ndarray:
    """A soft (h, w) float32 mask in [0, 1] of one random distractor shape."""
    r = int(rng.integers(6, max(7, max_size // 2)))
    size = 2 * r + 5
    m = np.zeros((size, size), np.uint8)
    c = (size // 2, size // 2)
    angle = float(rng.uniform(0, 180))
    if shape == "ellipse":
        cv2.ellipse(m, c, (r, max(2, int(r * rng.uniform(0.2, 1.0)))), angle, 0, 360, 255, -1)
    elif shape == "ring":
        cv2.ellipse(m, c, (r, max(3, int(r * rng.uniform(0.5, 1.0)))), angle, 0, 360, 255,
                    int(rng.integers(1, max(2, r // 3))))
    elif shape == "bar":  # a single straight bar: one arm of a cross is not a cross
        t = np.deg2rad(angle)
        d = np.array([np.cos(t), np.sin(t)]) * r
        p0, p1 = np.round(np.array(c) - d).astype(int), np.round(np.array(c) + d).astype(int)
        cv2.line(m, tuple(int(v) for v in p0), tuple(int(v) for v in p1), 255, int(rng.integers(1, 4)))
    else:  # blob: smoothed noise inside a disc, irregular like a highlight on a rough surface
        noise = cv2.GaussianBlur(rng.standard_normal((size, size)).astype(np.float32), (0, 0), max(1.0, r / 4))
        disc = np.zeros_like(m)
        cv2.circle(disc, c, r, 255, -1)
        m = ((noise > np.percentile(noise, 40)) & (disc > 0)).astype(np.uint8) * 255
    return cv2.GaussianBlur(m.astype(np.float32) / 255.0, (0, 0), 0.7)


def paste_distractors(intensities, rng: np.random.Generator, count: int, avoid_boxes=None,
                      max_size: int = 120, angles_deg=(0.0, 45.0, 90.0, 135.0)) -> np.ndarray:
    """Paste ``count`` random polarized non-marker shapes into a per-angle intensity stack.

    Hard negatives for the detector: a frame of CFRP holds no bright, strongly polarized
    blobs, bars or rings that are *not* markers, so a detector trained on it alone learns
    "polarized = marker" and fires on a fruit's highlight (measured on the real captures).
    Each shape (:data:`DISTRACTOR_SHAPES`) gets an S0 drawn from the frame's own range,
    a DoLP in [0.1, 0.9] and either one AoLP or an AoLP perpendicular to its radius (as a
    highlight on a convex body); its four intensities follow Eq. 2 and are blended in with
    a soft mask. Shapes never overlap ``avoid_boxes`` (the markers' boxes, grown by 8 px),
    so the labels stay true.

    Parameters
    ----------
    intensities : (C, H, W) per-angle stack at ``angles_deg`` (C = 3 or 4).
    rng : ``numpy.random.Generator``.
    count : number of shapes to try to place.
    avoid_boxes : (N, 4) xyxy boxes to keep clear, or None.
    max_size : largest shape extent, px.

    Returns
    -------
    (C, H, W) float32 copy with the shapes pasted.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    x = _check_stack(intensities).astype(np.float32, copy=True)
    c, h, w = x.shape
    t = np.deg2rad(np.asarray(angles_deg[:c], dtype=np.float64))
    s0_frame = stokes_from_intensities(*x)[0] if c == 4 else x[0] + x[2]
    finite = s0_frame[np.isfinite(s0_frame)]
    lo, hi = (np.percentile(finite, [5, 99.5]) if finite.size else (0.0, 1.0))
    avoid = np.zeros((0, 4)) if avoid_boxes is None else np.asarray(avoid_boxes, dtype=np.float64).reshape(-1, 4)
    for _ in range(int(count)):
        mask = _distractor_mask(DISTRACTOR_SHAPES[int(rng.integers(len(DISTRACTOR_SHAPES)))], rng, max_size)
        mh, mw = mask.shape
        if mh >= h or mw >= w:
            continue
        for _try in range(10):
            x0, y0 = int(rng.integers(0, w - mw)), int(rng.integers(0, h - mh))
            clear = ~((avoid[:, 0] - 8 < x0 + mw) & (avoid[:, 2] + 8 > x0) & (avoid[:, 1] - 8 < y0 + mh)
                      & (avoid[:, 3] + 8 > y0))
            if clear.all():
                break
        else:
            continue
        s0 = float(rng.uniform(lo, hi)) * float(rng.uniform(0.5, 2.0)) + 1e-6
        d = float(rng.uniform(0.1, 0.9))
        if rng.random() < 0.5:
            aolp = np.full(mask.shape, np.deg2rad(rng.uniform(0, 180)))
        else:
            yy, xx = np.mgrid[0:mh, 0:mw]
            aolp = np.arctan2(-(yy - (mh - 1) / 2), xx - (mw - 1) / 2) + np.pi / 2  # viewer-CCW, y down
        def texture(strength):  # smooth relative variation at a random grain
            grain = float(rng.uniform(0.7, 4.0))
            return 1.0 + strength * cv2.GaussianBlur(rng.standard_normal(mask.shape).astype(np.float32), (0, 0), grain)

        s0_map = s0 * np.clip(texture(float(rng.uniform(0.1, 0.6))), 0.1, None)
        d_map = np.clip(d * texture(float(rng.uniform(0.1, 0.6))), 0.0, 1.0)
        s1, s2 = s0_map * d_map * np.cos(2 * aolp), s0_map * d_map * np.sin(2 * aolp)
        noise = float(rng.uniform(0.0, 0.1))  # per-channel grain, as a sensor's noise would be
        patch = x[:, y0:y0 + mh, x0:x0 + mw]
        for k in range(c):
            shape_i = 0.5 * (s0_map + s1 * np.cos(2 * t[k]) + s2 * np.sin(2 * t[k]))
            shape_i = shape_i * (1.0 + noise * rng.standard_normal(mask.shape))
            patch[k] = patch[k] * (1 - mask) + np.clip(shape_i, 0, None).astype(np.float32) * mask
    return x
