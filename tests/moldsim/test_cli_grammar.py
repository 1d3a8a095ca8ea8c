"""One CLI grammar: the shared flags have one help text in every command's --help, the
old spellings still work for one release with one deprecation line, and every command
records its run the same way (moldsim.provenance.record_run)."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import click
import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from moldsim.cli import main
from moldsim.commands import options
from moldsim.provenance import read_run_args, record_run, run_args_path

REPO = Path(__file__).resolve().parents[2]

#: Which commands carry each shared flag (the grammar, as the user sees it).
SHARED = {
    "--image": {"detect", "refine", "experiment", "score"},
    "--method": {"detect", "refine", "experiment", "score", "paper-tables"},
    "--box-margin": {"refine", "score", "paper-tables"},
    "--arch": {"train", "paper-tables"},
    "--camera": {"detect", "refine", "polar"},
    "--view": {"detect", "refine", "experiment", "score"},
    "--view-file": {"detect", "refine"},
    "--tolerance": {"score", "paper-tables"},
    "--no-crlb": {"score", "paper-tables"},
    "--demosaic": {"polar", "train"},
    "--executor": {"generate", "sweep"},
    "--address": {"generate", "sweep"},
    "--tta": {"detect", "evaluate"},
    "--layout": {"generate"},
    "--set": {"generate", "experiment", "preview", "paper-tables"},
    # every command with a progress bar
    "--no-progress": {"generate", "experiment", "sweep", "score", "paper-tables", "train", "train-fast", "evaluate",
                      "fast-thresholds"},
    "--dot-box-partner": {"detect", "evaluate", "fast-thresholds"},
    "--no-dot-box-partner": {"detect", "evaluate", "fast-thresholds"},
}
DEPRECATED = {"train": {"--repr": "--image", "--model": "--arch"}, "paper-tables": {"--model": "--arch"},
              "refine": {"--margin-px": "--box-margin"}, "score": {"--refine": "--image"}}


def _words(text: str) -> str:
    return " ".join(text.split())


def _help(name: str) -> str:
    r = CliRunner().invoke(main, [name, "--help"], terminal_width=200)
    assert r.exit_code == 0, r.output
    return _words(r.output)


def _flags(cmd: click.Command, hidden: bool = False) -> set[str]:
    return {o for p in cmd.params if isinstance(p, click.Option) and p.hidden == hidden for o in p.opts}


@pytest.mark.parametrize("flag", sorted(SHARED))
def test_a_shared_flag_has_one_help_text_in_every_command(flag):
    have = {name for name, cmd in main.commands.items() if flag in _flags(cmd)}
    expected = SHARED[flag] | ({"train"} if flag == "--image" else set())  # train: the network's input image
    assert have == expected
    for name in sorted(SHARED[flag]):
        assert _words(options.HELP[flag]) in _help(name), (flag, name)


def test_the_old_spellings_are_hidden_and_mean_one_thing():
    assert "--repr" not in _help("train") and "--margin-px" not in _help("refine")
    for name, aliases in DEPRECATED.items():
        assert set(aliases) <= _flags(main.commands[name], hidden=True), name
    # --model is a checkpoint wherever it is shown; --refine a switch of detect only
    assert {n for n, c in main.commands.items() if "--model" in _flags(c)} == {"detect"}
    assert {n for n, c in main.commands.items() if "--refine" in _flags(c)} == {"detect"}
    assert {n for n, c in main.commands.items() if "--repr" in _flags(c) | _flags(c, hidden=True)} == {"train"}


def test_the_choices_are_the_library_names():
    from detector import augment, demosaic, names, polarimetry, refine

    assert tuple(polarimetry.REPRESENTATIONS) == tuple(names.REPRESENTATIONS)
    assert set(refine.METHODS) == set(names.REFINE_METHODS)
    assert augment.MODES == names.AUGMENT_MODES and demosaic.METHODS == names.DEMOSAIC_METHODS
    train = {p.name: p for p in main.commands["train"].params}
    assert list(train["representation"].type.choices) == list(names.REPRESENTATIONS)
    assert list(train["augment"].type.choices) == list(names.AUGMENT_MODES)


def test_the_architectures_are_the_models():
    pytest.importorskip("torch")
    from detector import model, names

    assert tuple(model.ARCHITECTURES) == names.ARCHITECTURES


def _context(name, args):
    cmd = main.commands[name]
    return cmd.make_context(name, list(args))


@pytest.mark.parametrize("name, old, value, param, expected", [
    ("train", "--repr", "stokes", "representation", "stokes"),
    ("train", "--model", "mobilenet", "arch", "mobilenet"),
    ("paper-tables", "--model", "r50", "arch", "r50"),
    ("refine", "--margin-px", "2.5", "box_margin", 2.5),
    ("score", "--refine", "s0", "images", ("s0",)),
])
def test_an_old_flag_still_works_with_one_deprecation_line(tmp_path, capsys, name, old, value, param, expected):
    (tmp_path / "f").write_text("[]")
    required = {"train": [str(tmp_path), "--out", str(tmp_path / "run")], "paper-tables": ["--out", str(tmp_path)],
                "refine": [str(tmp_path / "f"), "--boxes", str(tmp_path / "f"), "--out", str(tmp_path / "o.json")],
                "score": [str(tmp_path), "--out", str(tmp_path / "rep")]}[name]
    capsys.readouterr()
    ctx = _context(name, [*required, old, value])
    assert ctx.params[param] == expected
    new = DEPRECATED[name][old]
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"moldsim: warning: {old} is deprecated and will be removed in the next release; use {new}"]
    # the new spelling gives the same, without the line; both at once is refused
    assert _context(name, [*required, new, value]).params[param] == expected
    assert capsys.readouterr().err == ""
    for order in ([old, value, new, value], [new, value, old, value]):
        with pytest.raises(click.UsageError):
            _context(name, [*required, *order])


def test_repeated_old_flags_collect_like_the_new_one(tmp_path, capsys):
    ctx = _context("score", [str(tmp_path), "--out", str(tmp_path / "r"), "--refine", "dolp", "--refine", "s0"])
    assert ctx.params["images"] == ("dolp", "s0")


def test_record_run_is_one_list_beside_a_folder_or_a_file(tmp_path):
    folder, file = tmp_path / "rep", tmp_path / "dets.json"
    folder.mkdir()
    assert run_args_path(folder) == folder / "run_args.json"
    assert run_args_path(file) == tmp_path / "dets.run_args.json"
    for k in range(2):
        record_run(folder, "score", {"k": k})
        record_run(file, "detect", {"k": k, "path": Path("x")}, folder=False, per_capture=[1])
    runs = read_run_args(folder)
    assert [(r["command"], r["args"]) for r in runs] == [("score", {"k": 0}), ("score", {"k": 1})]
    last = read_run_args(file, folder=False)[-1]
    assert last["args"] == {"k": 1, "path": "x"} and last["per_capture"] == [1]
    assert set(last) == {"command", "args", "argv", "versions", "per_capture"} and "numpy" in last["versions"]


def _sample(tmp_path) -> Path:
    """A sample folder with a plain unpolarized frame (any values: only the files matter here)."""
    d = tmp_path / "samples" / "000000"
    d.mkdir(parents=True)
    mosaic = np.random.default_rng(0).integers(200, 400, (64, 96)).astype(np.uint16)
    cv2.imwrite(str(d / "raw.png"), mosaic)
    meta = {"camera": {"width_px": 96, "height_px": 64, "bit_depth": 12, "mosaic_layout": [[90, 45], [135, 0]],
                       "pixel_pitch_mm": 0.00345}, "sensor": {"black_level_dn": 0, "burst": 1}}
    (d / "meta.json").write_text(json.dumps(meta))
    return d


def test_each_command_records_its_run_the_same_way(tmp_path):
    """refine (a file output, run with an old flag) and polar (a folder output) end to end."""
    d = _sample(tmp_path)
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps([[10, 10, 30, 30]]))
    fits = tmp_path / "fits.json"
    r = CliRunner().invoke(main, ["refine", str(d), "--boxes", str(boxes), "--image", "s0", "--no-view",
                                  "--margin-px", "1", "--out", str(fits)])
    assert r.exit_code == 0, r.output
    assert "--margin-px is deprecated" in r.output
    assert list(json.loads(fits.read_text())) == ["fits"]
    run = read_run_args(fits, folder=False)[-1]
    assert run["command"] == "refine" and run["args"]["box_margin_px"] == 1.0 and run["params"]["margin_px"] == 1.0
    out = tmp_path / "polar"
    r = CliRunner().invoke(main, ["polar", str(d), "--out", str(out), "--format", "tiff"])
    assert r.exit_code == 0, r.output
    run = read_run_args(out)[-1]
    assert run["command"] == "polar" and run["args"]["format"] == "tiff" and "s0.tiff" in run["files"]
    assert not (out / "args.json").exists()
    for a in (read_run_args(fits, folder=False)[-1], run):
        assert set(a) >= {"command", "args", "argv", "versions"}


def test_no_command_writes_its_arguments_another_way():
    """Every command module records through record_run (schema and verify write no results;
    generate, train and train-fast record in the library function they call)."""
    by_library = {"generate": "simgen/writer.py", "train": "detector/train.py", "train_fast": "detector/fast/train.py"}
    for path in sorted((REPO / "moldsim" / "commands").glob("*.py")):
        text = path.read_text()
        assert not re.search(r"args\.json|\"args\":", text.replace("run_args.json", "")), path.name
        if path.stem in by_library:
            text = (REPO / by_library[path.stem]).read_text()
        if path.stem not in ("__init__", "options", "schema", "verify"):
            assert "record_run(" in text, path.name
    assert sys.modules["moldsim.commands.options"] is options
