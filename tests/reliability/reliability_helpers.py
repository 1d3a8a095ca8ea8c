"""Helpers of the fault-injection tests: a tiny scene, the CLI run as a user runs it, and
datasets compared byte for byte."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]

TINY = yaml.safe_load((REPO / "tests" / "data" / "tiny_scene.yaml").read_text())
COUNT, SEED = 3, 5
#: Files that record an invocation, not the data: they differ between runs by design.
NOT_DATA = ("run_args.json", ".moldsim.lock")


def run_cli(*args, **kw) -> subprocess.CompletedProcess:
    """``moldsim ARGS`` in a fresh process (this checkout's code)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "moldsim", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=300, **kw)


def one_error_line(r: subprocess.CompletedProcess, *needles: str) -> str:
    """Exit status 2, a single ``moldsim: error:`` line on stderr naming every needle, no traceback."""
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("moldsim: error: "), r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def dataset_digests(out: Path) -> dict[str, str]:
    """Every file of a dataset (relative path -> ``"SIZE sha256:HEX"``), but the invocation
    log and the lock: two datasets are the same bytes where these are equal, and a failed
    ``==`` names the files that differ (a dict of the bytes themselves printed a whole
    dataset into CI's log, and the names were lost in it)."""
    return {str(p.relative_to(out)): f"{p.stat().st_size} sha256:{hashlib.sha256(p.read_bytes()).hexdigest()}"
            for p in sorted(out.rglob("*")) if p.is_file() and p.name not in NOT_DATA}


def generate(scene_file, out, *extra, seed=SEED, count=COUNT):
    return run_cli("generate", scene_file, "--count", count, "--seed", seed, "--out", out, "--no-progress", *extra)
