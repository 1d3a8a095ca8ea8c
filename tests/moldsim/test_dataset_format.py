"""moldsim.dataset_format: the names, the validating reader of a sample folder, and the
refusal of another format version (by the reader, and by each package that reads)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from moldsim import dataset_format as fmt
from moldsim.cli import main
from moldsim.errors import MoldsimError

REPO = Path(__file__).resolve().parents[2]


def make_sample(d: Path, layout: str = "full", burst: int = 3, meta_format: str = fmt.SAMPLE_FORMAT) -> Path:
    """A hand-built sample folder with the files the writer makes (contents are placeholders)."""
    (d / fmt.BURST_DIR).mkdir(parents=True)
    for name in (fmt.RAW, fmt.STOKES, fmt.INSTANCES):
        (d / name).write_bytes(b"x")
    if layout == "full":
        for k in range(burst - 1):
            (d / fmt.burst_frame(k)).write_bytes(b"x")
    else:
        (d / fmt.MEAN_E).write_bytes(b"x")
    meta = {"format": meta_format, "index": 0, "seed": 0, "sensor": {"burst": burst}}
    if layout != "full":
        meta["layout"] = {"name": layout}
    (d / fmt.META).write_text(json.dumps(meta))
    return d


def make_dataset(root: Path, version: str = fmt.DATASET_FORMAT) -> Path:
    make_sample(root / fmt.sample_rel(0))
    (root / fmt.MANIFEST).write_text(json.dumps({"format": version, "seed": 0, "count": 1, "samples": [
        {"index": 0, "status": "done", "dir": fmt.sample_rel(0), "sha256": {}}]}))
    (root / fmt.ANNOTATIONS).write_text(json.dumps({"images": [{"id": 7, "file_name": fmt.raw_rel(0)}],
                                                    "annotations": [], "categories": []}))
    return root


def test_the_names_are_the_documented_layout():
    assert fmt.DATASET_FORMAT == "moldsim-dataset/1" and fmt.SAMPLE_FORMAT == "moldsim-sample/1"
    assert fmt.raw_rel(42) == "samples/000042/raw.png"
    assert fmt.burst_frame(0) == "burst/000.png" and fmt.burst_frame(12) == "burst/012.png"


def test_read_sample_returns_the_files_in_frame_order(tmp_path):
    d = make_sample(tmp_path / "s", burst=4)
    s = fmt.read_sample(d)
    assert s.layout == "full" and s.meta["sensor"]["burst"] == 4
    assert [p.relative_to(d).as_posix() for p in s.frames] == ["raw.png", "burst/000.png", "burst/001.png",
                                                                 "burst/002.png"]
    assert (s.stokes, s.instances, s.mean_e, s.meta_path) == (d / "stokes.exr", d / "instances.png", None,
                                                              d / "meta.json")


def test_a_compact_sample_stores_frame_0_and_mean_e(tmp_path):
    s = fmt.read_sample(make_sample(tmp_path / "s", layout="compact"))
    assert s.layout == "compact" and s.frames == (s.dir / "raw.png",) and s.mean_e == s.dir / "mean_e.exr"


@pytest.mark.parametrize("remove, named", [("raw.png", "raw.png: missing"), ("mean_e.exr", "mean_e.exr: missing"),
                                           ("meta.json", "meta.json: missing")])
def test_a_missing_file_is_named(tmp_path, remove, named):
    d = make_sample(tmp_path / "s", layout="compact")
    (d / remove).unlink()
    with pytest.raises(fmt.DatasetFormatError, match=named) as info:
        fmt.read_sample(d)
    assert "\n" not in str(info.value) and str(d) in str(info.value)


def test_a_bad_layout_names_the_field(tmp_path):
    d = make_sample(tmp_path / "s", layout="sparse")
    with pytest.raises(fmt.DatasetFormatError, match=r"meta.json: layout.name: .*'sparse'"):
        fmt.read_sample(d)


def test_a_sample_of_another_version_is_refused(tmp_path):
    d = make_sample(tmp_path / "s", meta_format="moldsim-sample/2")
    with pytest.raises(fmt.DatasetFormatError, match=r"meta.json: format: version '2' \('moldsim-sample/2'\)"):
        fmt.read_sample(d)


def test_read_index_round_trips_a_dataset(tmp_path):
    manifest, coco = fmt.read_index(make_dataset(tmp_path / "ds"))
    assert fmt.done_dirs(manifest) == {"samples/000000"} and coco["images"][0]["id"] == 7
    assert fmt.dataset_image_id(tmp_path / "ds" / fmt.sample_rel(0)) == 7
    assert fmt.dataset_image_id(tmp_path / "ds" / fmt.raw_rel(0)) == 7
    assert fmt.dataset_image_id(tmp_path) is None


def test_annotations_without_a_list_name_the_field(tmp_path):
    root = make_dataset(tmp_path / "ds")
    (root / fmt.ANNOTATIONS).write_text(json.dumps({"images": [], "annotations": []}))
    with pytest.raises(fmt.DatasetFormatError, match="annotations.json: categories: missing list"):
        fmt.read_index(root)


def old_dataset(tmp_path) -> Path:
    return make_dataset(tmp_path / "old", version="moldsim-dataset/0")


def test_every_reader_refuses_another_version_naming_it(tmp_path):
    from detector.dataset import load_dataset_index
    from simgen.verify import read_manifest
    from validation.groundtruth import load_annotations

    root = old_dataset(tmp_path)
    for read in (fmt.read_index, load_dataset_index, load_annotations,
                 lambda r: read_manifest(r / fmt.MANIFEST)):
        with pytest.raises(MoldsimError) as info:
            read(root)
        msg = str(info.value)
        assert f"{root / 'manifest.json'}: format: version '0' ('moldsim-dataset/0') is not supported" in msg, msg
        assert "\n" not in msg


def test_the_cli_refuses_another_version_in_one_line(tmp_path):
    root = old_dataset(tmp_path)
    r = CliRunner().invoke(main, ["score", str(root), "--image", "dolp", "--out", str(tmp_path / "rep")])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "version '0'" in lines[0] and "manifest.json: format" in lines[0]
    assert not (tmp_path / "rep").exists()


def test_no_other_module_spells_out_the_format():
    """The format string and the file names live in moldsim/dataset_format.py only."""
    spelled = ['"moldsim-dataset/', '"moldsim-sample/', '"manifest.json"', '"annotations.json"', '"raw.png"',
               '"meta.json"', '"stokes.exr"', '"instances.png"', '"mean_e.exr"']
    offenders = []
    for package in ("moldsim", "simgen", "detector", "validation"):
        for path in sorted((REPO / package).rglob("*.py")):
            if path.name == "dataset_format.py":
                continue
            text = path.read_text()
            offenders += [f"{path.relative_to(REPO)}: {s}" for s in spelled if s in text]
    assert offenders == []
