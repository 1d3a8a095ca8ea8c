"""Polarimetric images and representations; the ``moldsim polar`` command."""

from __future__ import annotations

import colorsys
import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from detector.polarimetry import (REPRESENTATIONS, SINGLE_IMAGES, hsl_to_rgb, image_by_name, invalid_mask,
                                  representation)
from moldsim.conventions import SONY_MOSAIC_LAYOUT, intensity_at


def _field(rng, h=6, w=7):
    s0 = rng.uniform(100, 4000, (h, w))
    dolp = rng.uniform(0, 1, (h, w))
    aolp = rng.uniform(0, 180, (h, w))
    s1 = s0 * dolp * np.cos(np.deg2rad(2 * aolp))
    s2 = s0 * dolp * np.sin(np.deg2rad(2 * aolp))
    return s0, s1, s2, dolp, aolp


def test_dolp_aolp_and_intensities_recover_known_answers(rng):
    s0, s1, s2, dolp, aolp = _field(rng)
    np.testing.assert_allclose(image_by_name(s0, s1, s2, "dolp"), dolp, atol=1e-12)
    got = image_by_name(s0, s1, s2, "aolp")
    assert got.min() >= 0 and got.max() < 180
    np.testing.assert_allclose(np.cos(np.deg2rad(2 * (got - aolp))), 1.0, atol=1e-9)
    for theta in (0, 45, 90, 135):
        expected = 0.5 * s0 * (1 + dolp * np.cos(np.deg2rad(2 * (aolp - theta))))  # Malus' law
        np.testing.assert_allclose(image_by_name(s0, s1, s2, f"i{theta}"), expected)


def test_safe_where_s0_is_zero_or_saturated():
    s0 = np.array([[0.0, 100.0, 100.0]])
    s1 = np.array([[5.0, 150.0, 50.0]])  # second pixel: DoLP 1.5 (noise) -> clipped
    s2 = np.zeros((1, 3))
    sat = np.array([[False, False, True]])
    d = image_by_name(s0, s1, s2, "dolp")
    np.testing.assert_allclose(d, [[0.0, 1.0, 0.5]])
    assert invalid_mask(s0, s1, s2, saturated=sat).tolist() == [[True, False, True]]
    for name in REPRESENTATIONS:
        rep = representation(name, s0, s1, s2, invalid=sat)
        assert rep.dtype == np.float32 and np.isfinite(rep).all() and rep.shape == (REPRESENTATIONS[name], 1, 3)
    assert representation("dolp", s0, s1, s2, invalid=sat)[0, 0, 2] == 0.0


def test_representation_channels(rng):
    s0, s1, s2, dolp, aolp = _field(rng)
    scale = 2000.0
    int4 = representation("int4", s0, s1, s2, intensity_scale=scale)
    np.testing.assert_allclose(int4[0] + int4[2], int4[1] + int4[3], rtol=1e-5)  # Eq. 3
    np.testing.assert_allclose(int4[0] + int4[2], s0 / scale, rtol=1e-5)
    np.testing.assert_allclose(representation("int3", s0, s1, s2, intensity_scale=scale), int4[:3])
    np.testing.assert_allclose(representation("stokes", s0, s1, s2, intensity_scale=scale),
                               np.stack([s0, s1, s2]) / scale, rtol=1e-5)
    poin = representation("poincare", s0, s1, s2, intensity_scale=scale)
    np.testing.assert_allclose(poin[1], dolp * np.cos(np.deg2rad(2 * aolp)), atol=1e-6)
    np.testing.assert_allclose(poin[2], dolp * np.sin(np.deg2rad(2 * aolp)), atol=1e-6)
    pauli = representation("pauli", s0, s1, s2, intensity_scale=scale)
    np.testing.assert_allclose(pauli, np.stack([abs(s1), abs(s2), s0]) / scale, rtol=1e-5)
    np.testing.assert_allclose(representation("aolp", s0, s1, s2)[0] * 180, image_by_name(s0, s1, s2, "aolp"),
                               atol=1e-4)
    # default scale maps the 99.5th percentile of S0 to 1
    assert abs(np.percentile(representation("s0", s0, s1, s2)[0], 99.5) - 1.0) < 1e-5
    for name in SINGLE_IMAGES:
        assert representation(name, s0, s1, s2).shape == (1, *s0.shape)


def test_hsl_coding():
    # unpolarized -> grey = lightness; fully polarized at AoLP 0 -> red hue; 90 -> cyan (hue 180)
    s0 = np.full((1, 3), 1.0)
    s1 = np.array([[0.0, 1.0, -1.0]])
    s2 = np.zeros((1, 3))
    rgb = representation("hsl", s0 * 0.5, s1 * 0.5, s2, intensity_scale=1.0)
    np.testing.assert_allclose(rgb[:, 0, 0], [0.5, 0.5, 0.5], atol=1e-6)
    np.testing.assert_allclose(rgb[:, 0, 1], [1.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(rgb[:, 0, 2], [0.0, 1.0, 1.0], atol=1e-6)


def test_hsl_to_rgb_matches_colorsys(rng):
    h, s, l = rng.uniform(0, 360, 50), rng.uniform(0, 1, 50), rng.uniform(0, 1, 50)
    ours = hsl_to_rgb(h, s, l)
    ref = np.array([colorsys.hls_to_rgb(hh / 360, ll, ss) for hh, ss, ll in zip(h, s, l)]).T
    np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_unknown_names_and_shapes_are_refused():
    z = np.ones((2, 2))
    with pytest.raises(ValueError, match="unknown representation"):
        representation("rgb", z, z, z)
    with pytest.raises(ValueError, match="single image"):
        image_by_name(z, z, z, "int3")
    with pytest.raises(ValueError, match="one shape"):
        image_by_name(z, z, np.ones((3, 2)), "dolp")


def test_polar_command_writes_float_images_previews_and_args(tmp_path):
    import OpenEXR

    from detector.demosaic import mosaic_from_angles
    from moldsim.commands.polar import command

    h, w = 6, 8
    s0, s1, s2 = np.full((h, w), 1000.0), np.full((h, w), -300.0), np.full((h, w), 400.0)  # DoLP 0.5
    per = {a: intensity_at(s0, s1, s2, a) for a in (0, 45, 90, 135)}
    raw = tmp_path / "raw.png"
    cv2.imwrite(str(raw), np.round(mosaic_from_angles(per, SONY_MOSAIC_LAYOUT)).astype(np.uint16))
    cam = tmp_path / "cam.yaml"
    cam.write_text("name: t\nsensor: s\nwidth_px: 16\nheight_px: 12\npixel_pitch_mm: 0.00345\nbit_depth: 12\n"
                   "mosaic_layout: [[90, 45], [135, 0]]\nblack_level_dn: 0\n")
    out = tmp_path / "out"
    res = CliRunner().invoke(command, [str(raw), "--camera", str(cam), "--out", str(out)])
    assert res.exit_code == 0, res.output
    exr = {n: OpenEXR.File(str(out / f"{n}.exr")).channels()["Y"].pixels for n in ("s0", "s1", "s2", "dolp", "aolp")}
    assert all(v.dtype == np.float32 and v.shape == (h, w) for v in exr.values())
    np.testing.assert_allclose(exr["dolp"], 0.5, atol=1e-3)
    expected_aolp = np.rad2deg(0.5 * np.arctan2(400.0, -300.0)) % 180
    np.testing.assert_allclose(exr["aolp"], expected_aolp, atol=0.1)
    for png in ("s0.png", "dolp.png", "aolp.png", "aolp_dolp_hsv.png"):
        assert cv2.imread(str(out / png)).shape[:2] == (h, w)
    args = json.loads((out / "run_args.json").read_text())[-1]["args"]
    assert args["camera"] == str(cam) and args["demosaic"] == "superpixel"
    res = CliRunner().invoke(command, [str(raw), "--camera", str(cam), "--out", str(tmp_path / "t"),
                                       "--format", "tiff"])
    assert res.exit_code == 0 and (tmp_path / "t" / "aolp.tiff").is_file()
    res = CliRunner().invoke(command, [str(raw), "--camera", str(cam), "--out", str(tmp_path / "f"),
                                       "--aolp-convention", "facing-source"])
    assert res.exit_code == 0, res.output
    facing = OpenEXR.File(str(tmp_path / "f" / "aolp.exr")).channels()["Y"].pixels
    np.testing.assert_allclose(facing, 180.0 - expected_aolp, atol=0.1)  # 63.4 deg -> 116.6 deg
    assert json.loads((tmp_path / "f" / "run_args.json").read_text())[-1]["args"]["aolp_convention"] == "facing-source"
