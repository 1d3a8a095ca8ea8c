"""Fixtures of the fault-injection tests: the tiny scene and a reference dataset made by an
uninterrupted run."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml
from reliability_helpers import TINY, generate


@pytest.fixture(scope="session")
def scene_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("scene") / "tiny.yaml"
    p.write_text(yaml.safe_dump(TINY))
    return p


@pytest.fixture(scope="session")
def reference(tmp_path_factory, scene_file, renderer) -> Path:
    """The dataset of an uninterrupted run (COUNT samples, SEED)."""
    out = tmp_path_factory.mktemp("ref") / "ds"
    r = generate(scene_file, out)
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture
def copy_of(reference, tmp_path):
    """A fresh copy of the reference dataset to damage."""
    def make(name="ds") -> Path:
        dst = tmp_path / name
        shutil.copytree(reference, dst)
        return dst
    return make
