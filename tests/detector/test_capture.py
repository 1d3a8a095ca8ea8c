"""Capture reading: files, bursts, sample folders, camera descriptions, and bad inputs."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import tifffile

from detector.camera import CAMERAS_DIR, camera_from_dict, load_camera, shipped_cameras
from detector.capture import read_capture
from moldsim.errors import CaptureError, ConfigError

CAM12 = {"name": "test12", "sensor": "IMX253MZR", "width_px": 8, "height_px": 6, "pixel_pitch_mm": 0.00345,
         "bit_depth": 12, "mosaic_layout": [[90, 45], [135, 0]], "black_level_dn": 10.0}


def cam(**kw):
    return camera_from_dict({**CAM12, **kw})


def test_shipped_cameras_load_with_documented_fields():
    cams = shipped_cameras()
    assert set(cams) == {"bfs-pge-123s6p-c", "bfs-u3-51s5p-c"}
    pge, u3 = cams["bfs-pge-123s6p-c"], cams["bfs-u3-51s5p-c"]
    assert (pge.width_px, pge.height_px, pge.bit_depth, pge.max_dn) == (4096, 3000, 12, 4095)
    assert (u3.width_px, u3.height_px, u3.bit_depth) == (2448, 2048, 8)
    assert pge.pixel_pitch_mm == u3.pixel_pitch_mm == 0.00345
    assert u3.mosaic_layout == ((90, 45), (135, 0))


def test_unknown_key_is_one_line_error_naming_file_and_key(tmp_path):
    text = (CAMERAS_DIR / "bfs-u3-51s5p-c.yaml").read_text() + "gain_db: 3\n"
    p = tmp_path / "cam.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_camera(p)
    msg = str(err.value)
    assert str(p) in msg and "gain_db" in msg and "\n" not in msg


@pytest.mark.parametrize("key,value", [("mosaic_layout", [[0, 0], [90, 135]]), ("width_px", 7), ("bit_depth", 20)])
def test_invalid_camera_fields_are_rejected(key, value):
    with pytest.raises(ConfigError, match=key):
        camera_from_dict({**CAM12, key: value}, "x.yaml")


def test_12bit_png_black_level_subtracted_and_saturation_flagged(tmp_path, rng):
    raw = rng.integers(0, 4000, size=(6, 8)).astype(np.uint16)
    raw[2, 3] = 4095
    p = tmp_path / "raw.png"
    cv2.imwrite(str(p), raw)
    c = read_capture(p, cam())
    np.testing.assert_array_equal(c.mosaic, raw.astype(np.float64) - 10.0)
    assert c.n_frames == 1 and c.mosaic.dtype == np.float64
    assert c.saturated.sum() == 1 and c.saturated[2, 3]
    assert c.saturated_per_angle()[1, 1] and c.saturated_per_angle().sum() == 1
    # for the refiners a clipped superpixel is missing, every other one as it was
    plain, missing = c.stokes("bilinear"), c.stokes("bilinear", saturated_as_nan=True)
    for a, b in zip(plain, missing):
        assert np.isnan(b[1, 1]) and np.isfinite(a).all() and np.isnan(b).sum() == 1
        np.testing.assert_array_equal(np.where(np.isnan(b), a, b), a)


def test_tiff_and_burst_folder_average_frame_by_frame(tmp_path, rng):
    frames = [rng.integers(0, 4096, size=(6, 8)).astype(np.uint16) for _ in range(3)]
    burst = tmp_path / "burst"
    burst.mkdir()
    for k, f in enumerate(frames):
        tifffile.imwrite(burst / f"{k:03d}.tiff", f)
    c = read_capture(burst, cam(black_level_dn=0.0))
    assert c.n_frames == 3
    np.testing.assert_allclose(c.mosaic, np.mean(np.stack(frames).astype(np.float64), axis=0))


def test_sample_folder_uses_meta_camera_and_all_burst_frames(tiny_dataset):
    sample = tiny_dataset / "samples" / "000000"
    c = read_capture(sample)
    frames = [cv2.imread(str(sample / "raw.png"), cv2.IMREAD_UNCHANGED)]
    frames += [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted((sample / "burst").glob("*.png"))]
    meta = json.loads((sample / "meta.json").read_text())
    assert c.n_frames == len(frames) == meta["sensor"]["burst"]
    assert c.camera.bit_depth == 12 and c.camera.black_level_dn == meta["sensor"]["black_level_dn"]
    np.testing.assert_allclose(c.mosaic, np.mean(frames, axis=0) - meta["sensor"]["black_level_dn"])
    # the same reader on the raw file alone, with the same camera, gives frame 0
    c0 = read_capture(sample / "raw.png", c.camera)
    np.testing.assert_allclose(c0.mosaic, frames[0] - meta["sensor"]["black_level_dn"])


def test_stokes_of_uniform_polarized_mosaic(tmp_path):
    # I(theta) = (S0 + S1 cos 2t + S2 sin 2t)/2 with S0=2000, S1=600, S2=-400, layout [[90,45],[135,0]]
    vals = {0: 1300, 45: 800, 90: 700, 135: 1200}
    raw = np.tile(np.array([[vals[90], vals[45]], [vals[135], vals[0]]], np.uint16), (3, 4))
    p = tmp_path / "u.png"
    cv2.imwrite(str(p), raw)
    s0, s1, s2 = read_capture(p, cam(black_level_dn=0.0)).stokes()
    assert s0.shape == (3, 4)
    np.testing.assert_allclose([s0.mean(), s1.mean(), s2.mean()], [2000, 600, -400])


def test_crop_keeps_even_origin(tmp_path, rng):
    raw = rng.integers(0, 4096, size=(6, 8)).astype(np.uint16)
    p = tmp_path / "r.png"
    cv2.imwrite(str(p), raw)
    c = read_capture(p, cam())
    sub = c.crop(2, 2, 4, 2)
    np.testing.assert_array_equal(sub.mosaic, c.mosaic[2:4, 2:6])
    assert sub.crop_origin == (2, 2) and sub.layout == c.layout
    with pytest.raises(ValueError, match="even"):
        c.crop(1, 0, 4, 2)
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), raw[:4, :4])
    assert read_capture(small, cam(), crop_origin=(4, 2)).crop_origin == (4, 2)
    with pytest.raises(CaptureError, match="even"):
        read_capture(small, cam(), crop_origin=(1, 2))


def _bad(tmp_path, name, kind, rng):
    p = tmp_path / name
    if kind == "truncated":
        cv2.imwrite(str(p), rng.integers(0, 4096, size=(6, 8)).astype(np.uint16))
        p.write_bytes(p.read_bytes()[:40])
    elif kind == "odd":
        cv2.imwrite(str(p), np.zeros((5, 8), np.uint16))
    elif kind == "wrong_size":
        cv2.imwrite(str(p), np.zeros((6, 10), np.uint16))
    elif kind == "rgb":
        cv2.imwrite(str(p), np.zeros((6, 8, 3), np.uint8))
    elif kind == "float":
        tifffile.imwrite(p, np.zeros((6, 8), np.float32))
    elif kind == "uint8_for_12bit":
        cv2.imwrite(str(p), np.zeros((6, 8), np.uint8))
    elif kind == "over_range":
        cv2.imwrite(str(p), np.full((6, 8), 5000, np.uint16))
    elif kind == "empty_burst":
        p.mkdir()
    return p


@pytest.mark.parametrize("name,kind,needle", [
    ("t.png", "truncated", "cannot decode"), ("o.png", "odd", "odd"), ("w.png", "wrong_size", "does not match"),
    ("c.png", "rgb", "not a raw mosaic"), ("f.tiff", "float", "float32"), ("u8.png", "uint8_for_12bit", "8-bit"),
    ("big.png", "over_range", "exceeds 4095"), ("burst", "empty_burst", "empty burst"),
])
def test_bad_files_raise_capture_error_naming_the_file(tmp_path, rng, name, kind, needle):
    p = _bad(tmp_path, name, kind, rng)
    with pytest.raises(CaptureError) as err:
        read_capture(p, cam())
    assert str(p) in str(err.value) and needle in str(err.value) and "\n" not in str(err.value)


def test_burst_with_mismatched_frames_is_refused(tmp_path):
    d = tmp_path / "b"
    d.mkdir()
    cv2.imwrite(str(d / "000.png"), np.zeros((6, 8), np.uint16))
    cv2.imwrite(str(d / "001.png"), np.zeros((4, 8), np.uint16))
    with pytest.raises(CaptureError, match="001.png"):
        read_capture(d, cam(), crop_origin=(0, 0))


def test_no_camera_picks_the_shipped_camera_of_that_size(tmp_path):
    p = tmp_path / "full.png"
    cv2.imwrite(str(p), np.full((2048, 2448), 7, np.uint8))
    c = read_capture(p)
    assert c.camera.sensor == "Sony IMX250MZR" and c.mosaic.shape == (2048, 2448)
    q = tmp_path / "odd_size.png"
    cv2.imwrite(str(q), np.zeros((6, 8), np.uint16))
    with pytest.raises(CaptureError, match="no camera given"):
        read_capture(q)
