"""Shared test fixtures: a seeded generator, an isolated mesh cache, the renderer.

The renderer is never skipped silently: where Mitsuba's LLVM variant cannot run, every
test that needs it **fails** (``make test`` set the renderer up, so a missing one is a
broken set-up), unless the developer asks for the skip with ``MOLDSIM_SKIP_RENDER=1``.
The summary line at the end says how many render tests ran, passed, failed and skipped.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261214)


@pytest.fixture(scope="session", autouse=True)
def _mesh_cache(tmp_path_factory):
    """Meshes go to a per-session cache, so tests never depend on a user's cache."""
    os.environ.setdefault("MOLDSIM_CACHE", str(tmp_path_factory.mktemp("moldsim-cache")))
    yield


SKIP_RENDER_ENV = "MOLDSIM_SKIP_RENDER"
_render_counts = {"passed": 0, "failed": 0, "skipped": 0}


def render_skip_requested() -> bool:
    """True when the developer asked to skip the render tests (``MOLDSIM_SKIP_RENDER=1``)."""
    return os.environ.get(SKIP_RENDER_ENV, "").strip().lower() in ("1", "true", "yes")


@pytest.fixture(scope="session")
def renderer() -> str:
    """The Mitsuba variant (JIT).

    Fails the test where the LLVM renderer is unavailable (a set-up that ``make test`` was
    meant to provide), skips it only when ``MOLDSIM_SKIP_RENDER=1`` asks for that.
    """
    if render_skip_requested():
        pytest.skip(f"render tests skipped on request ({SKIP_RENDER_ENV}=1)")
    from moldsim.errors import RendererUnavailable

    try:
        from simgen.render import JIT_VARIANT, select_variant

        return select_variant(JIT_VARIANT)
    except RendererUnavailable as exc:
        pytest.fail(f"renderer unavailable: {exc} (a machine without LLVM can skip the render tests "
                    f"explicitly with {SKIP_RENDER_ENV}=1)", pytrace=False)


def pytest_collection_modifyitems(config, items):
    """Every test that uses the renderer carries the ``render`` marker, every test of a module
    that imports torch the ``torch`` marker (``-m 'not render and not torch'``)."""
    for item in items:
        if "renderer" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.render)
        module = getattr(item, "module", None)
        if module is not None and "torch" in vars(module):
            item.add_marker(pytest.mark.torch)


def pytest_runtest_logreport(report):
    """Counts the render tests' outcomes (also under xdist: reports carry the markers)."""
    if "render" not in report.keywords:
        return
    if report.when == "call" or (report.when == "setup" and report.outcome != "passed"):
        _render_counts[report.outcome] += 1


def pytest_terminal_summary(terminalreporter):
    c = _render_counts
    ran = c["passed"] + c["failed"]
    why = f" ({SKIP_RENDER_ENV}=1)" if render_skip_requested() else ""
    terminalreporter.write_line(f"render tests: {ran} ran ({c['passed']} passed, {c['failed']} failed), "
                                f"{c['skipped']} skipped{why}")


@pytest.fixture(scope="session")
def real_captures() -> Path:
    p = Path(os.environ.get("MOLDSIM_REAL_CAPTURES") or REPO.parent / "shared" / "real-captures")
    if not (p / "polarizer_IMX250MZR.png").exists():
        pytest.skip(f"real captures not found in {p}")
    return p
