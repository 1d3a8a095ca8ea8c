"""Polarimetric images and the network input representations (paper Table 1).

Single images (:func:`image_by_name`, physical units): ``s0, s1, s2`` (DN), ``dolp``
(fraction, [0, 1]), ``aolp`` (degrees, [0, 180)), ``i0, i45, i90, i135`` (DN, Eq. 2).

Representations (:func:`representation`, ``(C, H, W)`` float32 for a network; intensities
are divided by one per-image ``intensity_scale``, by default the 99.5th percentile of S0):

=========  ==  ==============================================================
name       C   channels
=========  ==  ==============================================================
int3       3   I0, I45, I90
int4       4   I0, I45, I90, I135
stokes     3   S0, S1, S2
hsl        3   RGB of HSL with hue = 2 AoLP, saturation = DoLP, lightness = S0
pauli      3   |I0 - I90|, |I45 - I135|, I0 + I90                      (ours)
poincare   3   S0, S1/S0, S2/S0 = DoLP cos 2AoLP, DoLP sin 2AoLP       (ours)
<single>   1   any name of :func:`image_by_name`; dolp as is, aolp / 180
=========  ==  ==============================================================

``hsl``: the HSL-like coding of Kalra et al. (CVPR 2020, ref. [28] of the paper) puts
AoLP in the hue; we use hue = 2 AoLP so that AoLP's 180-degree period covers the hue
circle once and the coding has no seam at 0/180.

``pauli`` is ours: the Pauli-RGB colour coding of polarimetric SAR (Cloude & Pottier,
IEEE TGRS 34(2), 1996; Lee & Pottier, *Polarimetric Radar Imaging*, 2009, §6.4:
R = |HH - VV|, G = |HV|, B = |HH + VV|) transposed to polarizer intensities by the
analogy HH <-> I0, VV <-> I90 and cross term <-> the 45/135 pair; by Eq. 3 the blue
channel is S0.

``poincare`` is ours: the point of the normalised Stokes vector on the Poincaré sphere
(Born & Wolf, *Principles of Optics*, §1.4.2; Goldstein, *Polarized Light*, 3rd ed.,
ch. 4) projected on its equatorial plane (a DoFP camera has no S3), plus S0. Unlike AoLP
it is continuous where AoLP wraps and where DoLP -> 0.

Safety: where S0 <= ``min_s0`` or a pixel is flagged invalid (e.g. saturated), DoLP,
AoLP and the normalised Stokes channels are 0 (no polarization information) rather
than NaN/inf; DoLP above 1 (noise) is clipped to 1. :func:`invalid_mask` reports them.

Convention: Stokes
    Equations 1-5 of :mod:`moldsim.conventions` (AoLP counter-clockwise as seen by the
    viewer, [0, 180) degrees); this module calls its functions rather than restating them.
"""

from __future__ import annotations

import numpy as np

from detector.names import REPRESENTATIONS, SINGLE_IMAGES  # noqa: F401  (SINGLE_IMAGES: re-exported)
from moldsim.conventions import aolp_deg, intensity_at

_ALIASES = {"hsl-like": "hsl", "hsl_like": "hsl", "poincaré": "poincare", "intensities3": "int3",
            "intensities4": "int4"}
DEFAULT_MIN_S0 = 1e-6


def canonical_name(name: str) -> str:
    """Lower-case representation name with aliases resolved; ValueError if unknown."""
    key = _ALIASES.get(str(name).lower(), str(name).lower())
    if key not in REPRESENTATIONS:
        raise ValueError(f"unknown representation {name!r}; known: {', '.join(REPRESENTATIONS)}")
    return key


def n_channels(name: str) -> int:
    """Number of channels of representation ``name``."""
    return REPRESENTATIONS[canonical_name(name)]


def _check(s0, s1, s2):
    s0, s1, s2 = (np.asarray(a, dtype=np.float64) for a in (s0, s1, s2))
    if s0.ndim != 2 or s0.shape != s1.shape or s0.shape != s2.shape:
        raise ValueError(f"S0, S1, S2 must be 2-D of one shape, got {s0.shape}, {s1.shape}, {s2.shape}")
    return s0, s1, s2


def invalid_mask(s0, s1, s2, saturated=None, min_s0: float = DEFAULT_MIN_S0) -> np.ndarray:
    """Pixels whose polarization cannot be trusted: S0 <= min_s0, non-finite values, or
    ``saturated`` (an (H, W) bool mask, e.g. ``Capture.saturated_per_angle()``).

    Returns
    -------
    (H, W) bool.
    """
    s0, s1, s2 = _check(s0, s1, s2)
    bad = ~(np.isfinite(s0) & np.isfinite(s1) & np.isfinite(s2)) | ~(s0 > min_s0)
    if saturated is not None:
        sat = np.asarray(saturated, dtype=bool)
        if sat.shape != s0.shape:
            raise ValueError(f"saturated mask shape {sat.shape} != image shape {s0.shape}")
        bad |= sat
    return bad


def safe_dolp(s0, s1, s2, invalid=None, min_s0: float = DEFAULT_MIN_S0) -> np.ndarray:
    """Equation 5, finite everywhere: 0 where invalid, clipped to [0, 1].

    Returns
    -------
    (H, W) float64.
    """
    s0, s1, s2 = _check(s0, s1, s2)
    bad = invalid_mask(s0, s1, s2, min_s0=min_s0) if invalid is None else np.asarray(invalid, bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.hypot(s1, s2) / s0
    return np.where(bad, 0.0, np.clip(np.nan_to_num(d), 0.0, 1.0))


def safe_aolp(s0, s1, s2, invalid=None, min_s0: float = DEFAULT_MIN_S0) -> np.ndarray:
    """Equation 4 in degrees, [0, 180), 0 where invalid. Returns (H, W) float64."""
    s0, s1, s2 = _check(s0, s1, s2)
    bad = invalid_mask(s0, s1, s2, min_s0=min_s0) if invalid is None else np.asarray(invalid, bool)
    return np.where(bad, 0.0, aolp_deg(np.nan_to_num(s1), np.nan_to_num(s2)))


def image_by_name(s0, s1, s2, name: str, invalid=None) -> np.ndarray:
    """One polarimetric image in physical units (see module docstring).

    Parameters
    ----------
    s0, s1, s2 : (H, W) Stokes images (DN).
    name : one of ``SINGLE_IMAGES``.
    invalid : optional (H, W) bool mask of untrusted pixels (DoLP/AoLP set to 0 there).

    Returns
    -------
    (H, W) float64.
    """
    s0, s1, s2 = _check(s0, s1, s2)
    key = canonical_name(name)
    if key == "s0":
        return s0.copy()
    if key == "s1":
        return s1.copy()
    if key == "s2":
        return s2.copy()
    if key == "dolp":
        return safe_dolp(s0, s1, s2, invalid)
    if key == "aolp":
        return safe_aolp(s0, s1, s2, invalid)
    if key in ("i0", "i45", "i90", "i135"):
        return intensity_at(s0, s1, s2, float(key[1:]))
    raise ValueError(f"{name!r} is a multi-channel representation, not a single image; use representation()")


def default_intensity_scale(s0) -> float:
    """Per-image intensity scale: the 99.5th percentile of the finite S0 (>= tiny)."""
    s0 = np.asarray(s0, dtype=np.float64)
    finite = s0[np.isfinite(s0)]
    if finite.size == 0:
        return 1.0
    return float(max(np.percentile(finite, 99.5), 1e-12))


def hsl_to_rgb(h_deg, s, l) -> np.ndarray:
    """Vectorised HSL -> RGB (hand-written: skimage has HSV but no HSL, colorsys is scalar).

    Parameters
    ----------
    h_deg : hue in degrees (any real, taken mod 360); s, l : in [0, 1]; same shapes.

    Returns
    -------
    (3, ...) float64 RGB in [0, 1].
    """
    h = np.mod(np.asarray(h_deg, dtype=np.float64), 360.0) / 30.0  # in twelfths of a turn
    s = np.clip(np.asarray(s, dtype=np.float64), 0, 1)
    l = np.clip(np.asarray(l, dtype=np.float64), 0, 1)
    a = s * np.minimum(l, 1 - l)
    out = []
    for n in (0, 8, 4):  # standard closed form: f(n) = l - a max(-1, min(k-3, 9-k, 1))
        k = np.mod(n + h, 12.0)
        out.append(l - a * np.clip(np.minimum(k - 3, 9 - k), -1, 1))
    return np.stack(out)


def representation(name: str, s0, s1, s2, intensity_scale: float | None = None, invalid=None) -> np.ndarray:
    """Network input ``(C, H, W)`` float32 for representation ``name`` (module docstring).

    Parameters
    ----------
    name : a key of ``REPRESENTATIONS`` (or alias).
    s0, s1, s2 : (H, W) Stokes images (DN).
    intensity_scale : DN mapped to 1 for intensity channels; default
        :func:`default_intensity_scale` of S0.
    invalid : optional (H, W) bool mask; polarization channels are 0 there.

    Returns
    -------
    (C, H, W) float32, finite.
    """
    s0, s1, s2 = _check(s0, s1, s2)
    key = canonical_name(name)
    bad = invalid_mask(s0, s1, s2, saturated=invalid)
    scale = default_intensity_scale(s0) if intensity_scale is None else float(intensity_scale)
    if not scale > 0:
        raise ValueError(f"intensity_scale must be > 0, got {intensity_scale}")
    s0n, s1n, s2n = (np.nan_to_num(a) / scale for a in (s0, s1, s2))

    def inten(theta):
        return intensity_at(s0n, s1n, s2n, theta)

    if key == "int3":
        ch = [inten(0), inten(45), inten(90)]
    elif key == "int4":
        ch = [inten(0), inten(45), inten(90), inten(135)]
    elif key == "stokes":
        ch = [s0n, s1n, s2n]
    elif key == "hsl":
        ch = list(hsl_to_rgb(2.0 * safe_aolp(s0, s1, s2, bad), safe_dolp(s0, s1, s2, bad), s0n))
    elif key == "pauli":
        ch = [np.abs(s1n), np.abs(s2n), s0n]
    elif key == "poincare":
        with np.errstate(divide="ignore", invalid="ignore"):
            p1 = np.where(bad, 0.0, np.clip(s1 / s0, -1, 1))
            p2 = np.where(bad, 0.0, np.clip(s2 / s0, -1, 1))
        ch = [s0n, np.nan_to_num(p1), np.nan_to_num(p2)]
    elif key == "dolp":
        ch = [safe_dolp(s0, s1, s2, bad)]
    elif key == "aolp":
        ch = [safe_aolp(s0, s1, s2, bad) / 180.0]
    elif key in ("s0", "s1", "s2"):
        ch = [{"s0": s0n, "s1": s1n, "s2": s2n}[key]]
    else:  # i0 .. i135
        ch = [inten(float(key[1:]))]
    return np.ascontiguousarray(np.stack(ch).astype(np.float32))
