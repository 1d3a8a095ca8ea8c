import numpy as np
import pytest

from moldsim.conventions import SONY_MOSAIC_LAYOUT, polarizer_angle_map
from simgen import sensor as sm
from simgen.schema import Sensor


def test_malus_law_per_mosaic_pixel_with_extinction_floor():
    h, w = 8, 8
    theta = polarizer_angle_map(SONY_MOSAIC_LAYOUT, h, w)
    for psi in (0.0, 20.0, 45.0, 100.0, 135.0):
        for er in (np.inf, 300.0, 20.0):
            s0 = np.full((h, w), 1000.0)
            s1 = s0 * np.cos(np.deg2rad(2 * psi))
            s2 = s0 * np.sin(np.deg2rad(2 * psi))
            i = sm.polarizer_mosaic(np.stack([s0, s1, s2]), SONY_MOSAIC_LAYOUT, er)
            t_min = 0.0 if np.isinf(er) else 1 / er
            expect = 1000.0 * ((1 - t_min) * np.cos(np.deg2rad(theta - psi)) ** 2 + t_min)
            np.testing.assert_allclose(i, expect, rtol=1e-12, atol=1e-9)
            assert i.min() >= 1000.0 * t_min - 1e-9  # the floor of a real polarizer


def test_photon_transfer_slope_is_the_gain(rng):
    """EMVA 1288 photon transfer: var(yA - yB)/2 against mean - dark mean has slope K."""
    sensor = Sensor(exposure_ms=10, full_well_e=20000, read_noise_e=3, dark_current_e_per_s=100,
                    prnu_pct=1.0, dsnu_e=2.0, black_level_dn=50, gain_dn_per_e=0.2)
    shape = (200, 200)
    dark = sm.apply_dofp_sensor(np.zeros(shape), sensor, 12, rng, frames=2).astype(np.float64)
    dark_mean = dark.mean()
    means, variances = [], []
    for level in np.linspace(500, 14000, 8):
        a, b = sm.apply_dofp_sensor(np.full(shape, level), sensor, 12, rng, frames=2).astype(np.float64)
        means.append(0.5 * (a.mean() + b.mean()) - dark_mean)
        variances.append(np.var(a - b) / 2 - np.var(dark[0] - dark[1]) / 2)
    slope = np.polyfit(means, variances, 1)[0]
    assert slope == pytest.approx(0.2, rel=0.05)


def test_saturation_and_quantisation(rng):
    sensor = Sensor(full_well_e=10000, gain_dn_per_e=0.4, black_level_dn=0, read_noise_e=0, dsnu_e=0, prnu_pct=0,
                    dark_current_e_per_s=0)
    frames = sm.apply_dofp_sensor(np.full((10, 10), 5e6), sensor, 12, rng)
    assert frames.dtype == np.uint16 and (frames == 4000).all()  # full well * K, below the ADC's 4095
    sensor2 = sensor.model_copy(update={"gain_dn_per_e": 1.0})
    assert (sm.apply_dofp_sensor(np.full((4, 4), 5e6), sensor2, 12, rng) == 4095).all()  # ADC clip
    dark = sm.apply_dofp_sensor(np.zeros((4, 4)), sensor, 12, rng)
    assert (dark == 0).all()


def test_default_gain_maps_full_well_to_full_scale():
    """Full well lands on the ADC's top: black level + K * full well = 2**bits - 1."""
    assert sm.system_gain(Sensor(full_well_e=4095.0, black_level_dn=0.0), 12) == pytest.approx(1.0)
    assert sm.system_gain(Sensor(full_well_e=4079.0, black_level_dn=16.0), 12) == pytest.approx(1.0)


def test_fixed_pattern_is_fixed_and_burst_frames_are_independent(rng):
    sensor = Sensor(prnu_pct=5.0, dsnu_e=0, read_noise_e=0, dark_current_e_per_s=0)
    mean = np.full((64, 64), 2000.0)
    burst = sm.apply_dofp_sensor(mean, sensor, 12, rng, frames=8).astype(np.float64)
    # PRNU is the same in every frame: the burst mean keeps it...
    pattern = burst.mean(0)
    other = sm.apply_dofp_sensor(mean, sensor, 12, np.random.default_rng(1), frames=8).astype(np.float64).mean(0)
    assert np.corrcoef(pattern.ravel(), other.ravel())[0, 1] > 0.7
    # ...while the shot noise of two frames is uncorrelated.
    d0, d1 = burst[0] - pattern, burst[1] - pattern
    assert abs(np.corrcoef(d0.ravel(), d1.ravel())[0, 1]) < 0.25


def test_per_angle_stokes_box_average():
    a = np.arange(2 * 4 * 6, dtype=np.float64).reshape(2, 4, 6)
    pa = sm.per_angle_stokes(a)
    assert pa.shape == (2, 2, 3)
    assert pa[0, 0, 0] == pytest.approx(np.mean([0, 1, 6, 7]))


def test_electrons_scale_with_exposure_and_f_number():
    from simgen.camera import camera_model
    from simgen.schema import Scene

    cam = camera_model(Scene())
    e1 = sm.electrons_per_unit(cam, Sensor(exposure_ms=10))
    assert sm.electrons_per_unit(cam, Sensor(exposure_ms=20)) == pytest.approx(2 * e1)
    cam4 = camera_model(Scene.model_validate({"camera": {"lens": {"f_number": 4}}}))
    assert sm.electrons_per_unit(cam4, Sensor(exposure_ms=10)) == pytest.approx(4 * e1, rel=1e-9)


def test_noise_does_not_depend_on_the_thread_count(monkeypatch):
    sensor = Sensor()
    mean = np.random.default_rng(3).uniform(0, 5000, (300, 40))
    frames = {}
    for threads in ("1", "3"):
        monkeypatch.setenv("MOLDSIM_SENSOR_THREADS", threads)
        frames[threads] = sm.apply_dofp_sensor(mean, sensor, 12, np.random.default_rng(9), frames=3)
    assert np.array_equal(frames["1"], frames["3"])
    assert not np.array_equal(frames["1"][0], frames["1"][1])
