"""The renderer gate of tests/conftest.py: a missing renderer fails, a skip must be asked for."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ONE_RENDER_TEST = "tests/simgen/test_render.py::test_monochrome_response_of_a_known_spectrum"


def _pytest(env_extra: dict) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("MOLDSIM_SKIP_RENDER", "DRJIT_LIBLLVM_PATH")}
    env.update(env_extra)
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", ONE_RENDER_TEST],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=300)


def test_missing_renderer_fails_the_run_and_the_summary_says_so(tmp_path):
    # An LLVM 15 library (the version that aborts Dr.Jit) is refused before Dr.Jit loads it.
    r = _pytest({"DRJIT_LIBLLVM_PATH": str(tmp_path / "libLLVM-15.so")})
    assert r.returncode != 0, r.stdout
    assert "render tests: 1 ran (0 passed, 1 failed), 0 skipped" in r.stdout
    assert "MOLDSIM_SKIP_RENDER=1" in r.stdout


def test_render_tests_skip_only_when_asked():
    r = _pytest({"DRJIT_LIBLLVM_PATH": "/nonexistent/libLLVM-15.so", "MOLDSIM_SKIP_RENDER": "1"})
    assert r.returncode == 0, r.stdout
    assert "render tests: 0 ran (0 passed, 0 failed), 1 skipped (MOLDSIM_SKIP_RENDER=1)" in r.stdout
