"""What every output records about how it was made: package versions, platform, args."""

from __future__ import annotations

import json
import platform
import sys
from importlib import metadata
from pathlib import Path

from moldsim.errors import MoldsimError
from moldsim.fsio import atomic_path

PACKAGES = ("moldsim", "numpy", "scipy", "mitsuba", "drjit", "cadquery", "trimesh", "opencv-python-headless",
            "scikit-image", "pycocotools", "OpenEXR", "pydantic", "torch", "torchvision")


def package_versions() -> dict:
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def write_json_atomic(path: str | Path, obj, indent: int | None = 1) -> None:
    """Write JSON so that a reader (or a crash, or a full disk) never sees a half-written file."""
    with atomic_path(path) as tmp:
        with open(tmp, "w") as fh:
            json.dump(obj, fh, indent=indent, sort_keys=False, allow_nan=True)
            fh.write("\n")


def read_run_args(folder: str | Path) -> list:
    """The invocations recorded in ``folder/run_args.json`` ([] if none); one-line error if corrupt."""
    path = Path(folder) / "run_args.json"
    if not path.exists():
        return []
    try:
        runs = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise MoldsimError(f"{path}: cannot read ({exc}); move it away to start a new log") from None
    if not isinstance(runs, list):
        raise MoldsimError(f"{path}: not a JSON list of runs; move it away to start a new log")
    return runs


def append_run_args(folder: str | Path, command: str, args: dict, **extra) -> None:
    """Record one invocation (its arguments, versions and ``extra`` fields) in ``folder/run_args.json``."""
    runs = read_run_args(folder)
    runs.append({"command": command, "args": args, "argv": sys.argv, "versions": package_versions(), **extra})
    write_json_atomic(Path(folder) / "run_args.json", runs)
