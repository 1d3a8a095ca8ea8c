"""``moldsim sweep --executor ray``: the same datasets and rows as the local executor."""

import hashlib
import json

import pytest
from click.testing import CliRunner
from test_sweep_e2e import TINY

from moldsim.cli import main

pytestmark = [pytest.mark.render, pytest.mark.slow]


def _files(root):
    """Relative path -> SHA-256 of every data file: a failed == names the files that differ."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name not in ("run_args.json", ".moldsim.lock")}


def test_ray_sweep_equals_the_local_one(tmp_path, renderer):
    pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[ray]')")
    spec = tmp_path / "tiny.yaml"
    spec.write_text(TINY)
    outs = {}
    for kind in ("local", "ray"):
        outs[kind] = tmp_path / kind
        res = CliRunner().invoke(main, ["sweep", str(spec), "--out", str(outs[kind]), "--no-progress",
                                        "--executor", kind, "--workers", "2"])
        assert res.exit_code == 0, res.output
    assert _files(outs["ray"] / "datasets") == _files(outs["local"] / "datasets")
    rows = [json.loads((outs[k] / "sweep.json").read_text())["points"] for k in ("local", "ray")]
    assert rows[0] == rows[1]
