"""Relighting augmentation: the mean, the noise and the DoLP of a capture under dimmer and
ambient light, and its use in the training dataset."""

import json

import numpy as np
import pytest
import torch

from detector.dataset import MoldsimDetectionDataset, channel_stats
from detector.relight import SensorNoise, draw_relight, relight
from moldsim.conventions import stokes_from_intensities
from moldsim.errors import CaptureError

NOISE = SensorNoise(gain_dn_per_e=0.39, read_noise_e=2.3, n_frames=10)


def noisy_flat(rng, level_dn, shape=(4, 200, 200), noise=NOISE):
    """A flat field at ``level_dn`` carrying exactly the capture's noise."""
    return level_dn + np.sqrt(noise.variance(np.full(shape, level_dn))) * rng.standard_normal(shape)


@pytest.mark.parametrize("factor, ambient", [(0.25, 0.0), (0.05, 0.0), (0.5, 40.0), (1.0, 100.0)])
def test_relit_flat_field_has_the_mean_and_noise_of_the_dimmer_capture(rng, factor, ambient):
    level = 600.0
    out = relight(noisy_flat(rng, level), factor, ambient, NOISE, rng)
    n = out.size
    want_mean, want_var = factor * level + ambient, float(NOISE.variance(np.array(factor * level + ambient)))
    assert abs(out.mean() - want_mean) < 5 * np.sqrt(want_var / n)
    # sample variance of n Gaussian values: relative standard error sqrt(2 / (n - 1))
    assert out.var(ddof=1) == pytest.approx(want_var, rel=5 * np.sqrt(2 / (n - 1)))


def test_ambient_light_lowers_dolp_as_unpolarized_light_does(rng):
    # Malus: I_theta = S0/2 (1 + p cos 2(theta - psi)); noise made negligible (many frames)
    quiet = SensorNoise(0.39, 0.0, n_frames=10**9)
    s0, p, psi = 800.0, 0.3, np.deg2rad(20.0)
    theta = np.deg2rad([0.0, 45.0, 90.0, 135.0])
    stack = (s0 / 2 * (1 + p * np.cos(2 * (theta - psi))))[:, None, None] * np.ones((4, 3, 3))
    factor, ambient = 0.4, 150.0
    s0r, s1r, s2r = stokes_from_intensities(*relight(stack, factor, ambient, quiet, rng))
    want = p * factor * s0 / (factor * s0 + 2 * ambient)
    np.testing.assert_allclose(np.hypot(s1r, s2r) / s0r, want, rtol=1e-4)
    np.testing.assert_allclose(0.5 * np.degrees(np.arctan2(s2r, s1r)), 20.0, atol=1e-3)  # AoLP unchanged


def test_bad_relight_inputs_raise(rng):
    img = np.ones((4, 5, 5))
    for factor, ambient in [(0.0, 0.0), (1.5, 0.0), (0.5, -1.0)]:
        with pytest.raises(ValueError):
            relight(img, factor, ambient, NOISE, rng)
    with pytest.raises(ValueError):
        relight(np.ones((5, 5)), 0.5, 0.0, NOISE, rng)
    with pytest.raises(TypeError):
        relight(img, 0.5, 0.0, NOISE, 0)
    with pytest.raises(ValueError):
        SensorNoise(0.0, 2.0)
    assert SensorNoise.from_meta({"sensor": {"gain_dn_per_e": 0.5, "read_noise_e": 3}}, 4, 2.0) == \
        SensorNoise(0.5, 3.0, 4, 2.0)


def test_draw_relight_stays_in_its_ranges(rng):
    draws = np.array([draw_relight(rng, 200.0) for _ in range(2000)])
    assert draws[:, 0].min() >= 0.05 and draws[:, 0].max() <= 1.0
    assert draws[:, 1].min() >= 0.0 and draws[:, 1].max() <= 0.3 * 200.0
    # log-uniform: the median factor is the geometric mean of the bounds
    assert np.median(draws[:, 0]) == pytest.approx(np.sqrt(0.05), rel=0.1)


def test_relit_items_keep_their_targets_and_are_reproducible(tiny_dataset):
    plain = MoldsimDetectionDataset(tiny_dataset, "all", representation="s0", image_size=None, seed=3)
    relit = MoldsimDetectionDataset(tiny_dataset, "all", representation="s0", image_size=None, seed=3, relight=1.0)
    again = MoldsimDetectionDataset(tiny_dataset, "all", representation="s0", image_size=None, seed=3, relight=1.0)
    for k in range(3):
        (a, ta), (b, tb), (c, _) = plain[k], relit[k], again[k]
        assert torch.equal(ta["boxes"], tb["boxes"]) and torch.equal(ta["keypoints"], tb["keypoints"])
        assert not torch.equal(a, b) and torch.equal(b, c)
    assert channel_stats(relit)[0] == pytest.approx(channel_stats(plain)[0])  # statistics of unrelit frames


def test_relight_without_sensor_metadata_names_the_file(tiny_dataset):
    meta_path = tiny_dataset / "samples" / "000000" / "meta.json"
    meta = json.loads(meta_path.read_text())
    del meta["sensor"]["gain_dn_per_e"]
    meta_path.write_text(json.dumps(meta))
    ds = MoldsimDetectionDataset(tiny_dataset, "all", representation="dolp", image_size=None, relight=0.5)
    k = [int(im["id"]) for im in ds.images].index(1)
    with pytest.raises(CaptureError, match="meta.json.*gain_dn_per_e"):
        ds[k]
    with pytest.raises(ValueError):
        MoldsimDetectionDataset(tiny_dataset, "all", relight=1.5)
