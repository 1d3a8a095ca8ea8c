"""``generate --executor ray``: the same bytes as a serial local run, ``--resume`` across
executors, a SIGKILLed Ray worker retried, a sample failing for its own reason recorded
(not retried forever), Ctrl-C then ``--resume``.

Ray runs here as a small local instance (the machine's 2 cores, a 100 MiB object store,
no dashboard); each test pays its start-up (~6 s) and the JIT compile of its workers, so
the failing-sample and the Ray Ctrl-C cases are marked slow (``make test-all``)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from reliability_helpers import COUNT, REPO, SEED, TINY, dataset_digests, generate, one_error_line

pytestmark = pytest.mark.render
ray = pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[ray]')")

RAY = ("--executor", "ray", "--workers", "2")


def _pending(out: Path, index: int) -> None:
    """As if the run had stopped before sample ``index``: its folder gone, the manifest pending."""
    shutil.rmtree(out / "samples" / f"{index:06d}")
    m = json.loads((out / "manifest.json").read_text())
    m["samples"][index] = {"index": index, "status": "pending", "dir": f"samples/{index:06d}"}
    (out / "manifest.json").write_text(json.dumps(m))


def _popen(scene_file, out, *extra) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "moldsim", "generate", str(scene_file), "--count", str(COUNT),
                             "--seed", str(SEED), "--out", str(out), "--no-progress", *extra],
                            env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=_default_sigint)


def _default_sigint() -> None:
    """In the child before exec: Ctrl-C's default action (a test run started in the background
    of a non-interactive shell, as CI may start it, has SIGINT ignored, and an ignored SIGINT
    is inherited: the run would never see the test's Ctrl-C and finish with exit 0)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _ray_task_pids() -> list[int]:
    """Ray worker processes running one of our tasks (Ray titles them ``ray::<function>``)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if (d / "cmdline").read_bytes().startswith(b"ray::_ray_sample"):
                    pids.append(int(d.name))
            except OSError:
                continue
    return pids


def test_ray_equals_serial_and_resumes_across_executors(reference, copy_of, scene_file, tmp_path):
    """2 Ray workers give the serial run's bytes; a local dataset finished on Ray and a Ray
    dataset finished locally too."""
    out = tmp_path / "ray"
    r = generate(scene_file, out, *RAY)
    assert r.returncode == 0, r.stderr
    assert dataset_digests(out) == dataset_digests(reference)
    _pending(out, 1)  # started on Ray, finished locally
    r = generate(scene_file, out, "--resume")
    assert r.returncode == 0, r.stderr
    assert dataset_digests(out) == dataset_digests(reference)
    local = copy_of("local")  # started locally, finished on Ray
    _pending(local, 0)
    _pending(local, 2)
    r = generate(scene_file, local, "--resume", *RAY)
    assert r.returncode == 0, r.stderr
    assert dataset_digests(local) == dataset_digests(reference)
    runs = json.loads((local / "run_args.json").read_text())
    assert runs[-1]["args"]["executor"] == "ray" and sorted(runs[-1]["timings_s"]) == ["000000", "000002"]


def test_sigkilled_ray_worker_is_retried_and_the_dataset_equals_a_serial_run(reference, scene_file, tmp_path):
    out = tmp_path / "killed"
    proc = _popen(scene_file, out, *RAY)
    killed = None
    deadline = time.time() + 120
    while killed is None and time.time() < deadline and proc.poll() is None:
        pids = _ray_task_pids()
        if pids:  # a worker in the middle of a sample (its first one pays seconds of JIT compile)
            killed = pids[0]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    _, err = proc.communicate(timeout=300)
    assert killed is not None, "no Ray worker was seen running a sample"
    assert proc.returncode == 0, err
    assert dataset_digests(out) == dataset_digests(reference)  # no leftover of the killed worker either
    m = json.loads((out / "manifest.json").read_text())
    assert [s["status"] for s in m["samples"]] == ["done"] * COUNT


@pytest.mark.slow  # the executor-level property is in tests/moldsim/test_executor.py (default set)
def test_a_sample_failing_for_its_own_reason_is_recorded_not_retried(tmp_path):
    """Draws of count and spacing that cannot be placed (the scenario's endpoints are valid):
    with seed 19, sample 1 fails; it is recorded as failed with its message, the others are
    written, the run ends with one line and exit status 2."""
    scene = tmp_path / "bad.yaml"
    scene.write_text(yaml.safe_dump({**TINY, "markers": {"random": {
        "count": {"range": [1, 12]}, "min_spacing_mm": {"range": [20, 90]}, "region_mm": [120, 90]}}}))
    out = tmp_path / "ds"
    t0 = time.time()
    r = generate(scene, out, *RAY, seed=19)
    line = one_error_line(r, "1 of 3 samples failed", "sample 1", "do not fit", "--resume")
    assert time.time() - t0 < 240, line
    m = json.loads((out / "manifest.json").read_text())
    assert [s["status"] for s in m["samples"]] == ["done", "failed", "done"]
    assert "markers.random.count" in m["samples"][1]["error"] and "do not fit" in m["samples"][1]["error"]
    assert sorted(p.name for p in (out / "samples").iterdir()) == ["000000", "000002"]


@pytest.mark.parametrize("executor", [(), pytest.param(RAY, marks=pytest.mark.slow)], ids=["local", "ray"])
def test_ctrl_c_stops_cleanly_and_resume_continues(executor, reference, scene_file, tmp_path):
    out = tmp_path / "interrupted"
    proc = _popen(scene_file, out, *(executor or ("--workers", "2")))
    deadline = time.time() + 120
    # interrupted once the run has begun (its manifest written, the samples pending): waiting for a
    # finished sample instead raced with the end of a 3-sample run on an idle machine (exit 0)
    while not (out / "manifest.json").exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole process group
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, (proc.returncode, err)
    m = json.loads((out / "manifest.json").read_text())
    done = {f"{s['index']:06d}" for s in m["samples"] if s["status"] == "done"}
    assert done <= {p.name for p in (out / "samples").glob("[0-9]*")}  # the manifest never runs ahead
    r = generate(scene_file, out, "--resume", *executor)
    assert r.returncode == 0, r.stderr
    assert dataset_digests(out) == dataset_digests(reference)
