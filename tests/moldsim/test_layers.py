"""The layering of pyproject.toml's [tool.importlinter] contracts, checked by import-linter
on the checkout, and shown to catch a violation on a damaged copy of it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("moldsim", "simgen", "detector", "validation")
# The moldsim modules above the shared ones: the command line and its commands.
CLI_MODULES = {"cli", "__main__", "commands"}


def contracts() -> list[dict]:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]


def lint_imports(root: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` on the packages under ``root`` with ``root``'s pyproject.toml."""
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run(
        [sys.executable, "-c", "from importlinter.cli import lint_imports_command; lint_imports_command()",
         "--no-cache", "--config", str(root / "pyproject.toml")],
        cwd=root, env=env, capture_output=True, text=True, timeout=120)


def test_the_contracts_are_the_documented_ones():
    by_id = {c["id"]: c for c in contracts()}
    assert set(by_id) == {"layers", "detector-no-renderer"}
    layers = [[m.strip() for m in layer.replace("|", ":").split(":")] for layer in by_id["layers"]["layers"]]
    assert layers[:4] == [["moldsim.cli", "moldsim.__main__"], ["moldsim.commands"], ["validation"],
                          ["simgen", "detector"]]
    assert "|" in by_id["layers"]["layers"][3]  # simgen and detector independent of each other
    # every other moldsim module is a shared one, in the bottom layer: a new module must be placed
    shared = {p.stem for p in (REPO / "moldsim").iterdir()
              if (p.suffix == ".py" or (p / "__init__.py").exists()) and p.name != "__init__.py"} - CLI_MODULES
    assert {m.removeprefix("moldsim.") for m in layers[4]} == shared
    assert set(by_id["detector-no-renderer"]["forbidden_modules"]) >= {"mitsuba", "drjit", "cadquery"}


def test_the_checkout_keeps_its_layers():
    r = lint_imports(REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Contracts: 2 kept, 0 broken." in r.stdout


@pytest.mark.parametrize("path, injected, broken", [
    ("detector/polarimetry.py", "import simgen.schema\n", "detector.polarimetry -> simgen.schema"),
    ("simgen/schema.py", "from detector import polarimetry\n", "simgen.schema -> detector"),
    ("moldsim/errors.py", "def _f():\n    from moldsim.commands import score\n", "moldsim.errors -> moldsim.commands"),
    ("validation/score.py", "import moldsim.cli\n", "validation.score -> moldsim.cli"),
    ("detector/demosaic.py", "def _f():\n    import mitsuba\n", "detector.demosaic -> mitsuba"),
])
def test_a_violation_is_reported(tmp_path, path, injected, broken):
    for package in PACKAGES:
        shutil.copytree(REPO / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", tmp_path)
    with open(tmp_path / path, "a") as f:
        f.write("\n\n" + injected)
    r = lint_imports(tmp_path)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "Contracts: 1 kept, 1 broken." in r.stdout
    assert broken in r.stdout
