"""Checking a dataset against what it says it is (``moldsim verify``, ``generate --resume``).

The manifest is the dataset's record: scenario, seed, count, package versions and, per
finished sample, the sha256 of every file (``sha256``) and of its ``meta.json``
(``meta_sha256``). A finished sample is intact when its folder holds exactly those files
with those hashes, and its ``meta.json`` says it is sample ``i`` of this seed and that its
scene is the one the scenario draws for ``(seed, i)``. Without a manifest, a sample's own
``meta.json`` is the record (its ``files`` hashes and its scene).
"""

from __future__ import annotations

import json
from pathlib import Path

from moldsim import dataset_format as fmt
from moldsim.dataset_format import DATASET_FORMAT
from moldsim.errors import MoldsimError
from moldsim.fsio import atomic_leftovers
from moldsim.provenance import RUN_ARGS
from simgen.io import sha256_file

#: the dataset files written atomically (a temporary file, then a rename): a run killed mid-write
#: leaves that temporary file, which ``verify`` names and ``generate --resume`` removes
ATOMIC_FILES = (fmt.MANIFEST, fmt.ANNOTATIONS, RUN_ARGS)

RECOVER = ("delete manifest.json and rerun generate --resume (each sample's meta.json is then checked "
           "against the scenario and seed), or start afresh in an empty --out")


def read_manifest(path: Path) -> dict:
    """The parsed manifest, checked for form; one-line :class:`MoldsimError` naming it otherwise."""
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise MoldsimError(f"{path}: not a readable moldsim manifest ({exc}); {RECOVER}") from None
    if not isinstance(m, dict):
        raise MoldsimError(f"{path}: not a {DATASET_FORMAT} manifest (a JSON {type(m).__name__}); {RECOVER}")
    try:
        fmt.check_format(m.get("format"), path)
    except fmt.DatasetFormatError as exc:
        raise MoldsimError(f"{exc}; {RECOVER}") from None
    ok = (isinstance(m.get("seed"), int) and isinstance(m.get("count"), int) and isinstance(m.get("versions"), dict)
          and isinstance(m.get("scenario"), dict) and isinstance(m["scenario"].get("config"), dict)
          and isinstance(m.get("samples"), list) and len(m["samples"]) == m["count"])
    for i, s in enumerate(m.get("samples") or []):
        ok = ok and isinstance(s, dict) and s.get("index") == i and s.get("status") in ("done", "failed", "pending")
        ok = ok and (s.get("status") != "done" or isinstance(s.get("sha256"), dict))
    if not ok:
        raise MoldsimError(f"{path}: seed, count, versions, scenario.config or samples malformed; {RECOVER}")
    return m


def sample_problem(sample_dir: Path, index: int, seed: int, scenario, entry: dict | None) -> tuple[str | None, str]:
    """What is wrong with one sample folder, as ``(problem, kind)``; ``(None, "")`` when
    intact. ``entry`` is the manifest's record of the sample (None: check the folder against
    its own meta.json). ``kind``: "damaged" (a file does not match its record), "unknown"
    (no readable meta.json says what the sample is) or "foreign" (a sample of another seed
    or scenario)."""
    meta_path = sample_dir / fmt.META
    if not sample_dir.is_dir():
        return "missing", "damaged"
    if not meta_path.is_file():
        return "meta.json missing", "unknown"
    if entry is not None and entry.get("meta_sha256") and sha256_file(meta_path) != entry["meta_sha256"]:
        return "meta.json does not match its sha256 in manifest.json (altered or truncated)", "damaged"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError):
        return "meta.json is not valid JSON", "unknown"
    if not (isinstance(meta, dict) and isinstance(meta.get("files"), dict) and "scene" in meta):
        return "meta.json is not a sample's meta (no files or scene)", "unknown"
    if entry is not None and meta["files"] != entry["sha256"]:
        return "meta.json's file hashes differ from manifest.json's", "damaged"
    if meta.get("index") != index or meta.get("seed") != seed:
        return f"meta.json says sample {meta.get('index')} of seed {meta.get('seed')}, not {index} of seed {seed}", "foreign"
    if meta["scene"] != scenario.sample(index, seed).model_dump(mode="json"):
        return "meta.json's scene is not this scenario's (another scenario or --set)", "foreign"
    on_disk = sorted(str(p.relative_to(sample_dir)) for p in sample_dir.rglob("*") if p.is_file())
    on_disk.remove(fmt.META)
    if on_disk != sorted(meta["files"]):
        missing = sorted(set(meta["files"]) - set(on_disk))
        extra = sorted(set(on_disk) - set(meta["files"]))
        return (f"{missing[0]} missing" if missing else f"{extra[0]}: not one of the sample's files"), "damaged"
    for name, digest in sorted(meta["files"].items()):
        if sha256_file(sample_dir / name) != digest:
            return f"{name} does not match its sha256 (truncated or altered)", "damaged"
    return None, ""


def verify_dataset(out: str | Path) -> list[str]:
    """Every problem of a dataset, one line each (empty when it is complete and intact).

    Raises :class:`MoldsimError` when the manifest is missing or unreadable.
    """
    from simgen.scenario import scenario_from_dict
    from simgen.writer import build_annotations

    out = Path(out)
    path = out / fmt.MANIFEST
    if not path.exists():
        raise MoldsimError(f"{path}: missing; not a moldsim dataset, or its manifest was deleted ({RECOVER})")
    m = read_manifest(path)
    try:
        scenario = scenario_from_dict(m["scenario"]["config"], source=f"{path}: scenario.config")
    except MoldsimError as exc:
        raise MoldsimError(f"{exc}; {RECOVER}") from None
    problems = []
    for entry in m["samples"]:
        i, d = entry["index"], out / fmt.SAMPLES_DIR / fmt.sample_name(entry["index"])
        if entry["status"] != "done":
            problems.append(f"{d}: {entry['status']}" + (f" ({entry['error']})" if entry.get("error") else "")
                            + "; generate --resume makes it")
            continue
        problem, _ = sample_problem(d, i, m["seed"], scenario, entry)
        if problem:
            problems.append(f"{d}: {problem}; generate --resume redoes it")
    names = {fmt.sample_name(i) for i in range(m["count"])}
    for d in sorted((out / fmt.SAMPLES_DIR).glob("*")):
        if d.name not in names:
            problems.append(f"{d}: not a sample of the manifest (a leftover?); remove it")
    for leftover, name in atomic_leftovers(out, ATOMIC_FILES):
        problems.append(f"{leftover}: the temporary file of a run killed while it wrote "
                        f"{name or 'its test of the folder'}; generate --resume removes it")
    if not problems:
        ann = out / fmt.ANNOTATIONS
        try:
            same = json.loads(ann.read_text()) == json.loads(json.dumps(build_annotations(out)))
        except (OSError, ValueError):
            same = False
        if not same:
            problems.append(f"{ann}: missing or not built from the samples' meta.json; generate --resume rebuilds it")
    return problems
