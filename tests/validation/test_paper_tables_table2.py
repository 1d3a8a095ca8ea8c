"""Table 2's resume: a cell's result.json is read back only for the dataset and budget it was
trained with. Training and scoring are replaced by stand-ins that count their calls (what
is tested is which cells are trained again, not the detector)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest

from validation import paper_tables as pt


@pytest.fixture
def counted(monkeypatch, tmp_path):
    """``(dataset folder, calls)``: every cell trained appends its folder to ``calls``."""
    import detector.dataset
    import detector.evaluate
    import detector.model
    import detector.train

    calls = []

    def train(cfg):
        calls.append(cfg.out)
        Path(cfg.out).mkdir(parents=True, exist_ok=True)  # as the trainer makes it
        return {"model": f"{cfg.out}/model.pt", "best_val_map50": 0.5}

    monkeypatch.setattr(detector.train, "train", train)
    monkeypatch.setattr(detector.model, "load_checkpoint", lambda path: (None, {}))
    monkeypatch.setattr(detector.dataset, "MoldsimDetectionDataset", lambda *a, **k: None)
    monkeypatch.setattr(detector.evaluate, "evaluate_dataset",
                        lambda model, meta, test: {"map50": 0.4, "n_images": 2, "n_gt": 4})
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "annotations.json").write_text('{"images": []}')
    return ds, calls


def _run(ds, out, **budget):
    return pt.table2(ds, out, pt.Table2Budget(**budget), representations=("s0",), augmentations=("none",),
                     progress=False)


def test_a_cell_is_read_back_only_for_its_dataset_and_budget(counted, tmp_path):
    ds, calls = counted
    out = tmp_path / "out"
    first = _run(ds, out)
    assert len(calls) == 1 and first["cells"][0]["map50"] == 0.4
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _run(ds, out) == first and len(calls) == 1  # read back, silently
    _run(ds, out, epochs=3)
    assert len(calls) == 2  # another budget: trained again
    (ds / "annotations.json").write_text('{"images": [1]}')
    _run(ds, out, epochs=3)
    assert len(calls) == 3  # other labels at the same path: trained again


def test_an_unreadable_result_is_trained_again_and_an_unrecorded_one_kept(counted, tmp_path):
    ds, calls = counted
    out = tmp_path / "out"
    _run(ds, out)
    done = out / "table2" / "s0-none" / "result.json"
    done.write_text(done.read_text()[:30])  # half written
    with pytest.warns(UserWarning, match="result.json: cannot be read .*training the cell again"):
        _run(ds, out)
    assert len(calls) == 2
    res = json.loads(done.read_text())
    del res["settings"]  # a result of the code before the settings were recorded
    done.write_text(json.dumps(res))
    with pytest.warns(UserWarning, match="made before its dataset and budget were recorded; kept"):
        again = _run(ds, out)
    assert len(calls) == 2 and again["cells"][0]["map50"] == 0.4
