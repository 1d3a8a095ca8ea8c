"""Relighting augmentation: a capture as it would read under dimmer light plus ambient light.

The detector's hard cases are poorly lit markers (far from the ring light's axis), whose
DoLP is noisy and whose polarized contrast is low. :func:`relight` turns a well-lit
training item into such a case *physically*: it scales the scene's light by ``factor``,
adds an unpolarized ambient of ``ambient`` DN per polarizer pixel (which lowers every
DoLP), and adds exactly the extra shot and read noise a burst-averaged capture of that
scene would carry beyond the noise already in the item. Nothing here knows the renderer:
the sensor's gain, read noise and frame count come from the sample's ``meta.json`` (or
the caller).

Noise model (per polarizer pixel, burst mean of ``n_frames`` frames, Gaussian
approximation of shot noise; PRNU/DSNU and quantisation are left as they are):
``var_DN(I) = (gain * I + gain**2 * read**2) / (n_frames * pixels_averaged)``.
The item already carries ``factor**2 * var_DN(I)`` after scaling; the added Gaussian
noise makes up the difference to ``var_DN(factor * I + ambient)``, which is never
negative for ``0 < factor <= 1`` and ``ambient >= 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SensorNoise:
    """What the noise of a capture depends on.

    gain_dn_per_e : DN per electron. read_noise_e : read noise per frame, electrons.
    n_frames : frames averaged. pixels_averaged : sensor pixels averaged into one pixel of
    the item (1 at the per-angle resolution; 1/scale**2 after an area resize by ``scale``).
    """

    gain_dn_per_e: float
    read_noise_e: float
    n_frames: int = 1
    pixels_averaged: float = 1.0

    def __post_init__(self):
        if not (self.gain_dn_per_e > 0 and self.read_noise_e >= 0 and self.n_frames >= 1
                and self.pixels_averaged > 0):
            raise ValueError(f"SensorNoise: gain > 0, read noise >= 0, n_frames >= 1, pixels_averaged > 0 "
                             f"needed, got {self}")

    @classmethod
    def from_meta(cls, meta: dict, n_frames: int, pixels_averaged: float = 1.0) -> "SensorNoise":
        """From a simgen sample's ``meta.json`` (its ``sensor`` block)."""
        s = meta["sensor"]
        return cls(float(s["gain_dn_per_e"]), float(s["read_noise_e"]), int(n_frames), float(pixels_averaged))

    def variance(self, intensity_dn: np.ndarray) -> np.ndarray:
        """Variance (DN^2) of a burst-mean pixel reading ``intensity_dn``."""
        g, r = self.gain_dn_per_e, self.read_noise_e
        return (g * np.clip(intensity_dn, 0, None) + g * g * r * r) / (self.n_frames * self.pixels_averaged)


def relight(intensities: np.ndarray, factor: float, ambient_dn: float, noise: SensorNoise,
            rng: np.random.Generator) -> np.ndarray:
    """Intensities of the same scene under ``factor`` times the light plus ambient light.

    Parameters
    ----------
    intensities : (C, H, W) polarizer intensities, DN (burst mean), any float dtype.
    factor : scale of the scene's light, 0 < factor <= 1.
    ambient_dn : unpolarized ambient added to every polarizer pixel, DN, >= 0 (each
        polarizer passes half of unpolarized light; this is what it reads).
    noise : the capture's :class:`SensorNoise`.
    rng : ``numpy.random.Generator``.

    Returns
    -------
    (C, H, W) array of the input's dtype: ``factor * I + ambient_dn`` plus the missing noise.

    Convention: Stokes
        Ambient light is unpolarized, so S1 and S2 scale by ``factor`` while S0 becomes
        ``factor * S0 + 2 * ambient_dn``: DoLP falls by ``factor * S0 / (factor * S0 + 2 * ambient)``.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    img = np.asarray(intensities)
    if img.ndim != 3:
        raise ValueError(f"intensities must be (C, H, W), got shape {img.shape}")
    if not (0 < factor <= 1) or ambient_dn < 0:
        raise ValueError(f"relight needs 0 < factor <= 1 and ambient_dn >= 0, got {factor}, {ambient_dn}")
    x = img.astype(np.float64)
    target = factor * x + ambient_dn
    extra = np.clip(noise.variance(target) - factor * factor * noise.variance(x), 0, None)
    out = target + np.sqrt(extra) * rng.standard_normal(x.shape)
    return out.astype(img.dtype, copy=False)


def draw_relight(rng: np.random.Generator, mean_intensity_dn: float, min_factor: float = 0.05,
                 max_ambient: float = 0.3) -> tuple[float, float]:
    """Random ``(factor, ambient_dn)``: factor log-uniform in [min_factor, 1], ambient
    uniform in [0, max_ambient] times the frame's mean polarizer intensity (DN)."""
    factor = float(np.exp(rng.uniform(np.log(min_factor), 0.0)))
    return factor, float(rng.uniform(0.0, max_ambient) * max(mean_intensity_dn, 0.0))
