"""The dataset format: round trip, reproducibility, resume after SIGKILL, clean errors."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from moldsim.conventions import stokes_from_intensities
from simgen.io import read_exr, sha256_file
from simgen.scenario import scenario_from_dict

pytestmark = pytest.mark.render

TINY = yaml.safe_load((Path(__file__).resolve().parents[1] / "data" / "tiny_scene.yaml").read_text())


def _hashes(out):
    return {p.parent.name: sha256_file(p) for p in sorted((out / "samples").glob("*/raw.png"))}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, renderer):
    from simgen.writer import generate_dataset

    out = tmp_path_factory.mktemp("ds") / "tiny"
    generate_dataset(scenario_from_dict(TINY), count=3, seed=5, out=out, workers=1, progress=False)
    return out


def test_format_round_trip(dataset):
    from pycocotools.coco import COCO

    manifest = json.loads((dataset / "manifest.json").read_text())
    assert manifest["format"] == "moldsim-dataset/1" and manifest["seed"] == 5 and manifest["count"] == 3
    assert {s["status"] for s in manifest["samples"]} == {"done"}
    assert "mitsuba" in manifest["versions"] and manifest["scenario"]["config"]["render"]["spp"] == 2
    coco = COCO(str(dataset / "annotations.json"))
    assert len(coco.getImgIds()) == 3 and len(coco.getAnnIds()) > 0
    for s in manifest["samples"]:
        d = dataset / s["dir"]
        meta = json.loads((d / "meta.json").read_text())
        for name, digest in meta["files"].items():
            assert sha256_file(d / name) == digest == s["sha256"][name]
        raw = cv2.imread(str(d / "raw.png"), cv2.IMREAD_UNCHANGED)
        cam = meta["camera"]
        assert raw.dtype == np.uint16 and raw.shape == (cam["height_px"], cam["width_px"])
        assert raw.max() <= 2 ** cam["bit_depth"] - 1
        assert len(list((d / "burst").glob("*.png"))) == meta["sensor"]["burst"] - 1
        st = read_exr(d / "stokes.exr")
        assert set(st) == {"S0", "S1", "S2"} and st["S0"].shape == (cam["height_px"] // 2, cam["width_px"] // 2)
    for ann in coco.loadAnns(coco.getAnnIds()):
        x, y, w, h = ann["bbox"]
        kx, ky, v = ann["keypoints"]
        assert x <= kx <= x + w and y <= ky <= y + h and v in (1, 2)
        assert coco.annToMask(ann).sum() == ann["area"] > 0


def test_noise_free_stokes_matches_the_raw_mosaic(dataset):
    """The mean of many noisy frames' Stokes approaches stokes.exr (same frame, same DN)."""
    d = dataset / "samples" / "000000"
    meta = json.loads((d / "meta.json").read_text())
    frames = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float64)
              for p in [d / "raw.png", *sorted((d / "burst").glob("*.png"))]]
    raw = np.mean(frames, 0) - meta["sensor"]["black_level_dn"]
    layout = meta["camera"]["mosaic_layout"]
    sub = {layout[r][c]: raw[r::2, c::2] for r in range(2) for c in range(2)}
    s0, _, _ = stokes_from_intensities(sub[0], sub[45], sub[90], sub[135])
    ref = read_exr(d / "stokes.exr")["S0"]
    ok = (ref > 50) & (ref < 2000)  # well exposed, far from saturation
    assert ok.sum() > 100
    ratio = np.median(s0[ok] / ref[ok])
    assert ratio == pytest.approx(1.0, abs=0.03)


def _run(args, **kw):
    return subprocess.run([sys.executable, "-m", "moldsim.cli", *args], capture_output=True, text=True, **kw)


def _write_scene(tmp_path, tree):
    p = tmp_path / "tiny.yaml"
    p.write_text(yaml.safe_dump(tree))
    return p


def test_same_seed_same_bytes_with_workers_and_after_sigkill(dataset, tmp_path):
    scene = _write_scene(tmp_path, TINY)
    out = tmp_path / "par"
    r = _run(["generate", str(scene), "--count", "3", "--seed", "5", "--out", str(out), "--workers", "2",
              "--no-progress"])
    assert r.returncode == 0, r.stderr
    assert _hashes(out) == _hashes(dataset)

    # Kill a run as soon as its first sample lands, then resume it.
    out2 = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "moldsim.cli", "generate", str(scene), "--count", "3", "--seed", "5",
                             "--out", str(out2), "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not (out2 / "samples" / "000000" / "meta.json").exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = sorted(p.name for p in (out2 / "samples").glob("[0-9]*"))
    assert "000000" in done_before and len(done_before) < 3
    first = sha256_file(out2 / "samples" / "000000" / "raw.png")
    r = _run(["generate", str(scene), "--count", "3", "--seed", "5", "--out", str(out2), "--resume", "--no-progress"])
    assert r.returncode == 0, r.stderr
    assert _hashes(out2) == _hashes(dataset)
    assert sha256_file(out2 / "samples" / "000000" / "raw.png") == first
    assert not list((out2 / "samples").glob(".*"))  # no leftovers of the killed sample
    runs = json.loads((out2 / "run_args.json").read_text())
    assert runs[-1]["args"]["resume"] is True


def test_errors_are_one_line_and_leave_nothing(tmp_path):
    bad = _write_scene(tmp_path, {"render": {"spp": 0}})
    out = tmp_path / "never"
    r = _run(["generate", str(bad), "--out", str(out)])
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0 and "render.spp" in r.stderr and str(bad) in r.stderr
    assert not out.exists()

    good = _write_scene(tmp_path, TINY)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = _run(["generate", str(good), "--out", str(blocker / "sub")])
    assert r.returncode == 2 and "Traceback" not in r.stderr and "cannot write" in r.stderr

    full = tmp_path / "full"
    full.mkdir()
    (full / "something").write_text("x")
    r = _run(["generate", str(good), "--out", str(full)])
    assert r.returncode == 2 and "--resume" in r.stderr


def test_missing_llvm_is_one_line(tmp_path):
    """With only an old libLLVM, an explicit LLVM variant is a clean error; 'auto' warns
    and falls back to the scalar variant."""
    code = ("import os, warnings; os.environ['DRJIT_LIBLLVM_PATH'] = '/nonexistent/libLLVM-15.so'\n"
            "from moldsim.errors import RendererUnavailable\n"
            "from simgen.render import select_variant\n"
            "try:\n    select_variant('llvm_ad_spectral_polarized')\nexcept RendererUnavailable as e:\n    print('ERR', e)\n"
            "with warnings.catch_warnings(record=True) as w:\n    warnings.simplefilter('always')\n"
            "    print('AUTO', select_variant('auto'), len(w))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert r.returncode == 0, r.stderr
    assert "ERR no libLLVM >= 16" in r.stdout and "apt-get install libllvm19" in r.stdout
    assert "AUTO scalar_spectral_polarized 1" in r.stdout
