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


def git_commit(path: str | Path | None = None) -> str | None:
    """The commit checked out where ``path`` lies (default: this package's checkout), or
    None when that is not a git checkout or git is missing."""
    import subprocess

    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, cwd=where)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def write_json_atomic(path: str | Path, obj, indent: int | None = 1) -> None:
    """Write JSON so that a reader (or a crash, or a full disk) never sees a half-written file."""
    with atomic_path(path) as tmp:
        with open(tmp, "w") as fh:
            json.dump(obj, fh, indent=indent, sort_keys=False, allow_nan=True)
            fh.write("\n")


#: The run log of a folder of outputs: ``FOLDER/run_args.json``; of a file output
#: ``OUT.json``: ``OUT.run_args.json`` beside it (:func:`run_args_path`).
RUN_ARGS = "run_args.json"


def run_args_path(out: str | Path, folder: bool | None = None) -> Path:
    """Where the runs that wrote ``out`` are recorded: ``out/run_args.json`` for a folder of
    outputs, ``out`` with the suffix ``.run_args.json`` for a file (``dets.json`` ->
    ``dets.run_args.json``). ``folder``: whether ``out`` is a folder (default: whether it
    is one on disk now)."""
    out = Path(out)
    folder = out.is_dir() if folder is None else folder
    return out / RUN_ARGS if folder else out.with_suffix("." + RUN_ARGS)


def read_run_args(out: str | Path, folder: bool | None = None) -> list:
    """The invocations recorded for ``out`` (:func:`run_args_path`; [] if none); one-line
    error if the log is corrupt."""
    path = run_args_path(out, folder)
    if not path.exists():
        return []
    try:
        runs = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise MoldsimError(f"{path}: cannot read ({exc}); move it away to start a new log") from None
    if not isinstance(runs, list):
        raise MoldsimError(f"{path}: not a JSON list of runs; move it away to start a new log")
    return runs


def record_run(out: str | Path, command: str, args: dict, folder: bool | None = None, **extra) -> Path:
    """Record one invocation of ``command`` that wrote ``out``: the one way every moldsim
    command records its arguments.

    Appends ``{"command", "args", "argv", "versions", **extra}`` to the JSON list in
    :func:`run_args_path` (written atomically); the last entry is the latest run. Returns
    that path."""
    path = run_args_path(out, folder)
    runs = read_run_args(out, folder)
    runs.append({"command": command, "args": args, "argv": sys.argv, "versions": package_versions(), **extra})
    write_json_atomic(path, json.loads(json.dumps(runs, default=str)))
    return path

