"""A dataset under faults: killed, truncated, bit-flipped, deleted, corrupt JSON, two
writers, a full disk. After each, the dataset on disk is either complete and verified
(equal, byte for byte, to an uninterrupted run of the same seed) or untouched."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from reliability_helpers import COUNT, REPO, SEED, dataset_digests, generate, one_error_line, run_cli

pytestmark = pytest.mark.render


def _truncate(p):
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _flip(p, at=None):
    data = bytearray(p.read_bytes())
    k = len(data) // 2 if at is None else at
    data[k] ^= 0x01
    p.write_bytes(bytes(data))


DAMAGE = {  # name: (what to do to sample 1, the file the report must name)
    "truncate raw.png": (lambda d: _truncate(d / "raw.png"), "raw.png"),
    "flip a byte of stokes.exr": (lambda d: _flip(d / "stokes.exr"), "stokes.exr"),
    "delete burst/000.png": (lambda d: (d / "burst" / "000.png").unlink(), "burst/000.png"),
    "flip a byte of meta.json": (lambda d: _flip(d / "meta.json", at=(d / "meta.json").read_text().index('"top"') + 9),
                                 "meta.json"),
    "garbage meta.json": (lambda d: (d / "meta.json").write_text("{not json"), "meta.json"),
    "empty-object meta.json": (lambda d: (d / "meta.json").write_text("{}"), "meta.json"),
    "an extra file": (lambda d: (d / "extra.png").write_bytes(b"x"), "extra.png"),
}


def test_reference_is_reproducible_and_verified(reference, scene_file, tmp_path):
    """Two uninterrupted runs give the same bytes; verify accepts it (exit 0)."""
    again = tmp_path / "again"
    assert generate(scene_file, again).returncode == 0
    assert dataset_digests(again) == dataset_digests(reference)
    r = run_cli("verify", reference)
    assert r.returncode == 0 and "every sample verified" in r.stdout, r.stdout + r.stderr


def test_sigkill_then_resume_equals_an_uninterrupted_run(reference, scene_file, tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "moldsim", "generate", str(scene_file), "--count", str(COUNT),
                             "--seed", str(SEED), "--out", str(out), "--no-progress"],
                            env={**os.environ, "PYTHONPATH": str(REPO)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not (out / "samples" / "000000" / "meta.json").exists() and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert len(list((out / "samples").glob("[0-9]*"))) < COUNT  # really interrupted
    assert run_cli("verify", out).returncode == 1  # incomplete: pending samples are reported
    r = generate(scene_file, out, "--resume")  # the killed process's lock is gone with it
    assert r.returncode == 0, r.stderr
    assert dataset_digests(out) == dataset_digests(reference)
    assert run_cli("verify", out).returncode == 0


@pytest.mark.parametrize("name", ["manifest.json", "annotations.json", "run_args.json"])
def test_a_json_half_written_when_killed_is_swept_by_the_resume(name, copy_of, reference, scene_file):
    """SIGKILL while the run rewrote one of the dataset's JSON files leaves its temporary
    file (``.manifest.XXXXXXXX.tmp.json``: the kill skips the clean-up). The SIGKILL test
    above kills the run right after sample 0 appears, as the manifest is updated: what most
    likely failed CI once at d1f9083 (its log kept only a dataset diff's tail; 2 of 15 runs
    SIGKILLed 0-3 ms after sample 0's meta.json appeared left one, a one-off loop). The
    resume removes it, and nothing else of the folder."""
    out = copy_of()
    stem, suffix = name.rsplit(".", 1)
    (out / f".{stem}.k1ll3d_x.tmp.{suffix}").write_text('{"half": ')
    (out / ".not-ours.tmp.json").write_text("a user's file")
    r = run_cli("verify", out)
    assert r.returncode == 1 and r.stdout.splitlines() == [
        f"{out / f'.{stem}.k1ll3d_x.tmp.{suffix}'}: the temporary file of a run killed while it wrote {name}; "
        "generate --resume removes it"], r.stdout
    r = generate(scene_file, out, "--resume")
    assert r.returncode == 0, r.stderr
    assert dataset_digests(out) == {**dataset_digests(reference), ".not-ours.tmp.json": "13 sha256:"
                                    + hashlib.sha256(b"a user's file").hexdigest()}


@pytest.mark.parametrize("case", list(DAMAGE))
def test_damaged_sample_is_reported_then_redone(case, copy_of, reference, scene_file):
    out = copy_of()
    damage, name = DAMAGE[case]
    damage(out / "samples" / "000001")
    r = run_cli("verify", out)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 1 and "samples/000001" in lines[0] and name in lines[0], r.stdout
    r = generate(scene_file, out, "--resume")
    assert r.returncode == 0, r.stderr
    assert "samples/000001" in r.stderr and "redoing it" in r.stderr and "Traceback" not in r.stderr
    assert dataset_digests(out) == dataset_digests(reference)


def test_pending_sample_with_a_corrupt_file_is_redone(copy_of, reference, scene_file):
    """Killed between a sample's rename and the manifest's update: the folder is there,
    the manifest says pending; a damaged file in it must not be adopted."""
    out = copy_of()
    m = json.loads((out / "manifest.json").read_text())
    m["samples"][2] = {"index": 2, "status": "pending", "dir": "samples/000002"}
    (out / "manifest.json").write_text(json.dumps(m))
    _truncate(out / "samples" / "000002" / "raw.png")
    r = generate(scene_file, out, "--resume")
    assert r.returncode == 0 and "samples/000002" in r.stderr, r.stderr
    assert dataset_digests(out) == dataset_digests(reference)


def test_deleted_manifest_resumes_only_the_same_dataset(copy_of, reference, scene_file):
    out = copy_of()
    (out / "manifest.json").unlink()
    before = dataset_digests(out)
    one_error_line(generate(scene_file, out, "--resume", seed=SEED + 1), "samples/000000", "meta.json", "seed")
    one_error_line(generate(scene_file, out, "--resume", "--set", "render.spp=3"), "meta.json", "scenario")
    assert dataset_digests(out) == before  # untouched
    r = generate(scene_file, out, "--resume")  # the same seed and scenario: the samples are checked and kept
    assert r.returncode == 0 and "redoing" not in r.stderr, r.stderr
    assert dataset_digests(out) == dataset_digests(reference)


@pytest.mark.parametrize("content", ["{garbage", "", "[1, 2]", "{}"])
def test_corrupt_manifest_is_one_line_and_touches_nothing(content, copy_of, scene_file):
    out = copy_of()
    (out / "manifest.json").write_text(content)
    before = dataset_digests(out)
    for r in (run_cli("verify", out), generate(scene_file, out, "--resume")):
        one_error_line(r, "manifest.json", "--resume", "afresh")
    assert dataset_digests(out) == before


def test_resume_with_another_seed_or_scenario_is_refused(copy_of, scene_file):
    out = copy_of()
    before = dataset_digests(out)
    one_error_line(generate(scene_file, out, "--resume", seed=SEED + 1), "manifest.json", "seed")
    one_error_line(generate(scene_file, out, "--resume", "--set", "render.spp=3"), "manifest.json", "scenario")
    assert dataset_digests(out) == before


def test_a_second_writer_is_refused_while_the_first_holds_the_lock(copy_of, reference, scene_file):
    out = copy_of()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from moldsim.fsio import FolderLock\n"
         f"with FolderLock({str(out)!r}, 'generate'):\n    print('locked', flush=True); time.sleep(120)"],
        env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        m = json.loads((out / "manifest.json").read_text())
        m["samples"][2] = {"index": 2, "status": "pending", "dir": "samples/000002"}  # work for the 2nd writer
        (out / "manifest.json").write_text(json.dumps(m))
        before = dataset_digests(out)
        one_error_line(generate(scene_file, out, "--resume", "--set", "render.spp=3"), str(out),
                       f"pid {holder.pid}")
        one_error_line(generate(scene_file, out, "--resume"), f"pid {holder.pid}")
        one_error_line(run_cli("verify", out), f"pid {holder.pid}")
        assert dataset_digests(out) == before
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    r = generate(scene_file, out, "--resume")  # SIGKILL released the lock
    assert r.returncode == 0, r.stderr
    assert dataset_digests(out) == dataset_digests(reference)


def test_full_disk_leaves_a_consistent_dataset_that_resumes(reference, scene_file, tmp_path, monkeypatch):
    """ENOSPC while sample 1 is written (in-process, one worker): one line, exit 2, no
    half-written sample; the manifest says failed; --resume then completes it."""
    from click.testing import CliRunner

    import simgen.io
    from moldsim.cli import main

    real = simgen.io.write_png16

    def full_disk(path, image):
        if "000001" in str(path) and path.name == "raw.png":
            path.write_bytes(b"\x89PNG half")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        real(path, image)

    monkeypatch.setattr(simgen.io, "write_png16", full_disk)
    out = tmp_path / "full"
    args = ["generate", str(scene_file), "--count", str(COUNT), "--seed", str(SEED), "--out", str(out), "--no-progress"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "No space left on device" in lines[0] and "sample 1" in lines[0], r.stderr
    assert sorted(p.name for p in (out / "samples").iterdir()) == ["000000", "000002"]  # nothing half-written
    m = json.loads((out / "manifest.json").read_text())
    assert [s["status"] for s in m["samples"]] == ["done", "failed", "done"]
    monkeypatch.setattr(simgen.io, "write_png16", real)
    r = CliRunner().invoke(main, [*args, "--resume"])
    assert r.exit_code == 0, r.output
    assert dataset_digests(out) == dataset_digests(reference)


@pytest.mark.parametrize("content", ["{not json", "{}"])
def test_unreadable_meta_without_a_manifest_is_refused_not_deleted(content, copy_of, scene_file):
    """Nothing vouches for a sample whose meta.json cannot be read once the manifest is
    gone: one line naming the file, and the folder is left as it is."""
    out = copy_of()
    (out / "manifest.json").unlink()
    (out / "samples" / "000001" / "meta.json").write_text(content)
    before = dataset_digests(out)
    one_error_line(generate(scene_file, out, "--resume"), "samples/000001", "meta.json", "remove the sample folder")
    assert dataset_digests(out) == before
