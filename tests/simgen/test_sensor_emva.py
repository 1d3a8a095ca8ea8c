"""The sensor model measured as a camera is: EMVA 1288 with its reference implementation.

The `emva1288` package (the EMVA's reference code) evaluates a photon-transfer data set made
with :func:`simgen.sensor.apply_dofp_sensor` exactly as it would evaluate a camera's. With a
camera-like black level (the default) it must read back the configured K, QE, dark noise,
DSNU, PRNU and dark current; at black level 0 the clipped noise floor makes it read the dark
noise and the DSNU far too low (what the default black level is for).

Light: unpolarized and uniform, so each pixel sees ``(1 + 1/ER)/2`` of the light through its
polarizer and the EMVA QE is half of ``quantum_efficiency`` (see the schema).
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from moldsim.conventions import SONY_MOSAIC_LAYOUT
from simgen import sensor as sm
from simgen.schema import Scene, Sensor

emva_data = pytest.importorskip("emva1288.process.data")
emva_results = pytest.importorskip("emva1288.process.results")
from emva1288.process.routines import get_int_imgs  # noqa: E402

BITS = 12
SHAPE = (128, 128)   # 16384 pixels per image
SPATIAL_FRAMES = 16  # frames averaged for the spatial (DSNU, PRNU) measurement
T_NS = np.linspace(100.0, 3000.0, 25) * 1e6  # exposures, ns (the package's unit): dark current shows


def _unpolarized_efficiency(sensor: Sensor) -> float:
    return sensor.quantum_efficiency * 0.5 * (1.0 + 1.0 / sensor.extinction_ratio)


def _frames(sensor: Sensor, photons: float, t_ns: float, n: int, rng) -> list[np.ndarray]:
    """n raw frames of a uniform field of ``photons`` unpolarized photons per pixel."""
    s0 = np.full(SHAPE, sensor.quantum_efficiency * photons)  # S0 in electrons of an ideal pixel
    mean_e = sm.polarizer_mosaic(np.stack([s0, 0 * s0, 0 * s0]), SONY_MOSAIC_LAYOUT, sensor.extinction_ratio)
    s = sensor.model_copy(update={"exposure_ms": t_ns * 1e-6})
    return list(sm.apply_dofp_sensor(mean_e, s, BITS, rng, frames=n))


def _emva(sensor: Sensor, rng, monkeypatch):
    """The EMVA 1288 results of a photon-transfer series (one bright point per exposure)."""
    # emva1288 1.0.2 still calls np.asfarray, removed in numpy 2: give it back to the package.
    monkeypatch.setattr(np, "asfarray", lambda a, dtype=float: np.asarray(a, dtype=dtype), raising=False)
    sat_photons = sensor.full_well_e / _unpolarized_efficiency(sensor)
    temporal = {}
    for t in T_NS:
        temporal[t] = {}
        for p in (0.0, 1.1 * sat_photons * t / T_NS[-1]):  # dark, and a level up to past saturation
            d = get_int_imgs(_frames(sensor, p, t, 2, rng))
            temporal[t][p] = {"sum": np.sum(d["sum"]), "pvar": np.sum(d["pvar"]), "dmean": d["dmean"]}
    t_sp = T_NS[0]
    spatial = {t_sp: {p: get_int_imgs(_frames(sensor, p, t_sp, SPATIAL_FRAMES, rng))
                      for p in (0.0, 0.5 * sat_photons)}}
    data = emva_data.Data1288({"temporal": temporal, "spatial": spatial, "width": SHAPE[1], "height": SHAPE[0]},
                              loglevel=logging.WARNING)
    return emva_results.Results1288(data.data, pixel_area=3.45 ** 2, loglevel=logging.WARNING)


def test_emva1288_reference_reads_back_the_configured_sensor(rng, monkeypatch):
    sensor = Sensor()  # the defaults, with their camera-like black level
    assert sensor.black_level_dn > 0
    r = _emva(sensor, rng, monkeypatch)
    # Tolerances: a few standard errors of each estimate from 16384 pixels x 25 points
    # (K, QE: slope of 25 points each ~1 % noisy -> ~0.3 %; dark noise: intercept of 25
    # variances each ~1.1 % -> ~0.5 % in sigma; DSNU / PRNU from one spatial image of
    # 16384 px with the 16-frame temporal part removed -> ~1 %; dark current: slope of means
    # each +-0.02 e over 2.9 s -> ~0.2 %). Black level 0 moves the dark ones by 6-46 %.
    assert r.K == pytest.approx(sm.system_gain(sensor, BITS), rel=0.02)
    assert r.QE / 100 == pytest.approx(_unpolarized_efficiency(sensor), rel=0.02)  # 0.30 for QE 0.6
    assert r.sigma_d == pytest.approx(sensor.read_noise_e, rel=0.03)  # temporal dark noise at t = 0, e
    assert r.DSNU1288 == pytest.approx(sensor.dsnu_e, rel=0.05)
    assert r.PRNU1288 == pytest.approx(sensor.prnu_pct, rel=0.05)
    assert r.u_I_mean == pytest.approx(sensor.dark_current_e_per_s, rel=0.02)


def test_black_level_zero_clips_the_dark_noise_the_emva_way(rng, monkeypatch):
    """What the default black level prevents: at 0 DN the noise floor is cut in half."""
    r = _emva(Sensor(black_level_dn=0.0), rng, monkeypatch)
    assert r.sigma_d < 0.8 * Sensor().read_noise_e
    assert r.DSNU1288 < 0.8 * Sensor().dsnu_e


def test_at_most_half_a_percent_of_dark_pixels_read_zero(rng):
    """EMVA 1288 (release 4, data acquisition): the offset must keep <= 0.5 % of dark pixels at 0 DN."""
    scene = Scene()
    bits = scene.camera.sensor.bit_depth
    dark = sm.apply_dofp_sensor(np.zeros((256, 256)), scene.sensor, bits, rng, frames=2)
    assert np.mean(dark == 0) <= 0.005
    # ... which black level 0 breaks (the check can fail): about half of them read 0.
    clipped = sm.apply_dofp_sensor(np.zeros((256, 256)), scene.sensor.model_copy(update={"black_level_dn": 0.0}),
                                   bits, rng, frames=2)
    assert np.mean(clipped == 0) > 0.3


def test_dim_regions_read_unbiased_through_the_capture_reader_and_relight_noise_model(tmp_path, rng):
    """The chain at low light: sensor -> files -> read_capture (black level subtracted) gives
    means K * electrons and the variance that relight's noise model assumes."""
    import cv2

    from detector.camera import camera_from_dict
    from detector.capture import read_capture
    from detector.relight import SensorNoise

    sensor = Sensor(prnu_pct=0.0, dsnu_e=0.0, dark_current_e_per_s=0.0)  # temporal noise only
    levels = np.array([0.0, 2.0, 8.0, 40.0])  # electrons: dark to dim
    mean_e = np.repeat(levels, 64 * 64 // 4).reshape(64, 64)
    n = 8
    frames = sm.apply_dofp_sensor(mean_e, sensor, BITS, rng, frames=n)
    for k, f in enumerate(frames):
        assert cv2.imwrite(str(tmp_path / f"{k:03d}.png"), f)
    cam = camera_from_dict({"name": "t", "sensor": "IMX253MZR", "width_px": 64, "height_px": 64,
                            "pixel_pitch_mm": 0.00345, "bit_depth": BITS, "mosaic_layout": [[90, 45], [135, 0]],
                            "black_level_dn": sensor.black_level_dn})
    mosaic = read_capture(tmp_path, cam).mosaic
    K = sm.system_gain(sensor, BITS)
    noise = SensorNoise(K, sensor.read_noise_e, n_frames=n)
    for lv, block in zip(levels, np.split(mosaic, 4)):
        expect = K * lv
        var = float(noise.variance(np.array(expect)))
        se = np.sqrt(var / block.size)
        assert abs(block.mean() - expect) < 5 * se + 0.5 / n / np.sqrt(block.size)
        # the variance of a burst mean, quantisation (1/12 DN^2 per frame) included
        assert block.var() == pytest.approx(var + 1 / 12 / n, rel=5 * np.sqrt(2 / block.size))
