"""Absolute radiometry: from the ambient light's lux to electrons per pixel, from physics.

A Lambertian reference panel (albedo rho, spectrally flat) fills the frame under the
uniform ambient sky of illuminance E_v (lux, spectrally flat), imaged fronto-parallel
at f-number N, exposure t. The expected photo-electrons of an ideal (no polarizer) pixel
at field angle theta are derived here from textbook radiometry, not from the code's
constants:

- a flat spectrum of E_v lux has spectral irradiance E(l) = E_v / (683 lm/W * int V dl)
  (V: CIE 1931 photopic curve, the asset table);
- the panel's radiance is L(l) = rho E(l) / pi (Lambertian);
- a thin lens focused at the panel (magnification m = f / (D - f)) gives image-plane
  irradiance pi L / (4 N^2 (1 + m)^2) cos^4(theta) (working f-number N (1 + m));
- electrons = int QE(l) * irradiance * A * t * l / (h c) dl, with A the native pixel's
  area and QE(l) = quantum_efficiency * the sensor's relative QE curve (asset table).

Checked: the noise-free electrons of the dataset pipeline (S0) at the centre and at the
four corners (where cos^4 has fallen by ~10 %), within 2 %; and the raw frames' mean
(black level subtracted, / K) at the centre: the polarizer passes (1 + 1/ER) / 2 of
unpolarized light.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import constants

pytestmark = pytest.mark.render

LUX, ALBEDO, N, EXPOSURE_MS, DISTANCE = 800.0, 0.6, 5.6, 40.0, 550.0
SCALE = 0.125


def _table(name):
    from moldsim.paths import assets_dir

    d = np.loadtxt(assets_dir() / "spectra" / name, delimiter=",", skiprows=1)
    return d[:, 0], d[:, 1]


def expected_electrons(tan2_theta, scene) -> np.ndarray:
    """Photo-electrons of an ideal pixel (textbook radiometry, module docstring)."""
    wl = np.arange(360.0, 830.5, 0.5)  # nm: the renderer's visible range
    vwl, v = _table("cie1931_y.csv")
    qwl, qe_rel = _table("imx253_qe.csv")
    e_spectral = LUX / (683.0 * np.trapezoid(np.interp(wl, vwl, v), wl)) * 1e-6  # W / (mm^2 nm)
    radiance = ALBEDO * e_spectral / math.pi  # W / (mm^2 sr nm)
    f = scene.camera.lens.focal_length_mm
    m = f / (DISTANCE - f)
    image_irradiance = math.pi * radiance / (4 * N**2 * (1 + m) ** 2)  # W / (mm^2 nm), on axis
    area = scene.camera.sensor.pixel_pitch_mm ** 2  # the native pixel
    photons_per_j = wl * 1e-9 / (constants.h * constants.c)
    qe = scene.sensor.quantum_efficiency * np.interp(wl, qwl, qe_rel)
    on_axis = np.trapezoid(qe * image_irradiance * photons_per_j, wl) * area * EXPOSURE_MS * 1e-3
    return on_axis / (1.0 + np.asarray(tan2_theta)) ** 2  # cos^4


def test_reference_panel_under_ambient_light_gives_the_electrons_physics_predicts(renderer):
    from simgen.pipeline import render_sample
    from simgen.scenario import scenario_from_dict
    from simgen.schema import Scene
    from simgen.sensor import system_gain

    tree = {"panel": {"reference_albedo": ALBEDO, "size_mm": [800, 600]},
            # one marker, out of the frame (a scene needs one)
            "markers": {"layout": "explicit", "explicit": [{"shape": "cross", "position_mm": [380, 280]}]},
            "camera": {"lens": {"f_number": N, "distortion": {"k1": 0.0}, "thin_lens": True, "diffraction": False}},
            "lighting": {"ring": {"enabled": False}, "ambient": {"illuminance_lux": LUX, "spectrum": "flat"}},
            "pose": {"distance_mm": DISTANCE}, "sensor": {"exposure_ms": EXPOSURE_MS, "burst": 4},
            "render": {"resolution_scale": SCALE, "spp": 16}}
    scene = Scene.model_validate(tree)
    res = render_sample(scenario_from_dict(tree), 0, 0)
    K = system_gain(scene.sensor, scene.camera.sensor.bit_depth)
    s0_e = res.stokes_dn[0].astype(np.float64) / K  # per-angle S0, electrons
    h, w = s0_e.shape
    f_px = scene.camera.lens.focal_length_mm / (scene.camera.sensor.pixel_pitch_mm / SCALE) / 2  # per-angle px
    c = 12  # half-size of the patches
    patches = {"centre": ((h - 1) / 2, (w - 1) / 2)}
    for name, (y, x) in {"top-left": (c, c), "top-right": (c, w - 1 - c), "bottom-left": (h - 1 - c, c),
                         "bottom-right": (h - 1 - c, w - 1 - c)}.items():
        patches[name] = (y, x)
    ys, xs = np.mgrid[0:h, 0:w]
    tan2 = ((xs - (w - 1) / 2) ** 2 + (ys - (h - 1) / 2) ** 2) / f_px**2
    expect_map = expected_electrons(tan2, scene)
    lines = []
    for name, (y, x) in patches.items():
        sl = (slice(int(round(y)) - c, int(round(y)) + c + 1), slice(int(round(x)) - c, int(round(x)) + c + 1))
        got, want = s0_e[sl].mean(), expect_map[sl].mean()
        lines.append(f"{name}: {got:.1f} e vs {want:.1f} e (ratio {got / want:.4f})")
        assert got == pytest.approx(want, rel=0.02), name
    print("\n" + "; ".join(lines))
    corner_falloff = expect_map[0, 0] / expect_map[h // 2, w // 2]
    assert corner_falloff < 0.93  # the corners test cos^4, not a constant
    # The raw frames: black level subtracted and divided by K, each polarizer pixel reads
    # (1 + 1/ER)/2 of S0 (unpolarized light); 4 frames x 2500 px: shot noise s.e. ~0.01 %.
    raw = res.frames.astype(np.float64).mean(axis=0) - scene.sensor.black_level_dn
    yc, xc = 2 * h // 2, 2 * w // 2
    mosaic_patch = raw[yc - 2 * c:yc + 2 * c, xc - 2 * c:xc + 2 * c] / K
    er = scene.sensor.extinction_ratio
    want = 0.5 * (1 + 1 / er) * expected_electrons(0.0, scene)
    print(f"raw centre: {mosaic_patch.mean():.1f} e per polarizer pixel vs {want:.1f} e")
    assert mosaic_patch.mean() == pytest.approx(want, rel=0.02)
