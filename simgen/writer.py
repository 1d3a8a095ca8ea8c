"""The dataset writer: many samples, in parallel, resumable, reproducible.

Layout (the contract with ``detector``; see docs/dataset-format.md)::

    DATASET/manifest.json  annotations.json  run_args.json  samples/000000/{raw.png, burst/, stokes.exr,
                                                                     instances.png, meta.json}

Guarantees:

- a sample folder appears only complete (written under a temporary name, then renamed);
- ``manifest.json`` and ``annotations.json`` are replaced atomically, never half-written;
- one writer per dataset: the run holds an OS-level lock on the folder (``.moldsim.lock``),
  released when the process ends, even by SIGKILL; a second writer is refused;
- ``resume=True`` finishes an interrupted run (even one killed with SIGKILL): every sample
  kept is first checked (:mod:`simgen.verify`: its files against the manifest's sha256, its
  meta.json against the scenario and seed), a damaged one is redone, a sample of another
  seed or scenario is refused, leftovers of unfinished samples are removed;
- sample ``i`` depends only on (scenario, seed, i): the same seed gives byte-identical
  files (everything but ``run_args.json``) with any number of workers, with or without
  resuming.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
import warnings
from pathlib import Path

from moldsim import dataset_format as fmt
from moldsim.dataset_format import DATASET_FORMAT
from moldsim.errors import MoldsimError
from moldsim.executor import ExecutorConfig, Resources, TaskFailed, check_resources, run_tasks, threads_per_task
from moldsim.fsio import LOCK_NAME, FolderLock, atomic_leftovers, check_out_folder
from moldsim.provenance import package_versions, read_run_args, record_run, write_json_atomic
from simgen.io import sha256_file
from simgen.scenario import Scenario
from simgen.verify import ATOMIC_FILES, read_manifest, sample_problem

CATEGORIES = [
    {"id": 1, "name": "cross", "supercategory": "marker", "keypoints": ["centre"], "skeleton": []},
    {"id": 2, "name": "dot", "supercategory": "marker", "keypoints": ["centre"], "skeleton": []},
]
CATEGORY_ID = {c["name"]: c["id"] for c in CATEGORIES}
#: Versions that may differ between the runs of one dataset (all others must match).
_FREE_VERSIONS = ("platform",)
#: Seconds between manifest rewrites of a run of more than 100 samples (see ``flush``).
MANIFEST_EVERY_S = 10.0


def _sample_job(scenario: Scenario, index: int, seed: int, samples_dir: str, layout: str = "full",
                versions: dict | None = None) -> tuple[int, dict | None, str]:
    """Worker entry point (local pool or Ray task): render and write one sample; returns
    (index, record, error). A sample failing for a reason of its own is returned as an
    error (recorded as failed, never retried); only a dying process reaches the executor.
    ``versions``: the driver's packages; a worker (a cluster node) with others refuses,
    since its bytes would differ."""
    from simgen.pipeline import render_sample, write_sample

    if versions is not None:
        mine = package_versions()
        other = [k for k in sorted(set(mine) | set(versions))
                 if k not in _FREE_VERSIONS and mine.get(k) != versions.get(k)]
        if other:
            import socket

            k = other[0]
            return index, None, (f"worker {socket.gethostname()} has {k} {mine.get(k)}, the driver {versions.get(k)}: "
                                 "install the same versions on every node")
    try:
        res = render_sample(scenario, index, seed)
        meta = write_sample(res, scenario, Path(samples_dir), layout)
        meta_sha = sha256_file(Path(samples_dir) / fmt.sample_name(index) / fmt.META)
        return index, {"files": meta["files"], "meta_sha256": meta_sha, "timings": res.timings}, ""
    except MoldsimError as exc:
        return index, None, str(exc)
    except Exception as exc:  # a failed sample is recorded, the run goes on
        return index, None, f"{type(exc).__name__}: {exc}"


def check_output_dir(out: Path, resume: bool) -> None:
    """One-line errors for an unusable output folder (creates it)."""
    if out.exists() and not out.is_dir():
        raise MoldsimError(f"{out}: exists and is not a folder")
    if out.exists() and not resume and any(p.name != LOCK_NAME for p in out.iterdir()):
        raise MoldsimError(f"{out}: folder exists and is not empty; pass --resume to complete it, or choose another --out")
    check_out_folder(out)
    out.mkdir(parents=True, exist_ok=True)


def generate_dataset(scenario: Scenario, count: int, seed: int, out: str | Path, workers: int = 1,
                     resume: bool = False, progress: bool = True, run_args: dict | None = None,
                     executor: ExecutorConfig | None = None, layout: str = "full",
                     task_cpus: int | None = None) -> dict:
    """Generate (or complete) a dataset; returns the manifest.

    ``executor``: where the samples run (:mod:`moldsim.executor`; default: a local pool of
    ``workers`` processes); the bytes are the same whichever. ``task_cpus``: render threads
    per sample (default: this machine's cores / workers). ``layout``: "full" or "compact"
    (:mod:`simgen.storage`; a dataset keeps the layout it was started with).
    ``run_args``: the invocation's arguments, appended to ``run_args.json`` (with each new
    sample's timings) when the run succeeds. Raises :class:`MoldsimError` for an unusable or
    locked folder, a resume that does not match, or failed samples.
    """
    out = Path(out)
    executor = executor or ExecutorConfig(workers=workers)
    check_output_dir(out, resume)
    with FolderLock(out, "generate"):
        check_output_dir(out, resume)  # again, now that no other writer can be at work
        read_run_args(out)  # a corrupt log is reported before any work
        return _generate_locked(scenario, count, seed, out, executor, progress, run_args, layout, task_cpus)


def _generate_locked(scenario, count, seed, out: Path, executor: ExecutorConfig, progress, run_args, layout,
                     task_cpus) -> dict:
    from simgen.pipeline import sample_memory_bytes

    cpus = task_cpus or threads_per_task(executor.workers)
    need = Resources(cpus=cpus, memory_bytes=sample_memory_bytes(scenario.fixed()))
    check_resources(executor, need)  # before the first write (a connected Ray cluster)
    samples_dir = out / fmt.SAMPLES_DIR
    samples_dir.mkdir(exist_ok=True)
    manifest_path = out / fmt.MANIFEST
    config = scenario.as_dict()
    versions = package_versions()
    old = read_manifest(manifest_path) if manifest_path.exists() else None
    if old is not None:
        _check_same_dataset(old, manifest_path, config, seed, versions)
        if old.get("layout", "full") != layout:
            raise MoldsimError(f"{manifest_path}: made with --layout {old.get('layout', 'full')}, not {layout}; "
                               "resume it with that layout")
        count = max(count, old["count"])
    for leftover in samples_dir.glob(".*.tmp-*"):  # unfinished samples of a killed run
        shutil.rmtree(leftover, ignore_errors=True)
    for leftover, _ in atomic_leftovers(out, ATOMIC_FILES):  # a JSON killed mid-update
        leftover.unlink(missing_ok=True)
    existing = sorted(int(d.name) for d in samples_dir.glob("[0-9]*") if d.name.isdigit())
    count = max([count, *(i + 1 for i in existing)])
    status = _verified_samples(samples_dir, existing, seed, scenario, old)
    todo = [i for i in range(count) if i not in status]
    manifest = {"format": DATASET_FORMAT, "scenario": {"source": scenario.source, "name": scenario.name, "config": config},
                "seed": seed, "count": count, "versions": versions, "samples": []}
    if layout != "full":  # a full dataset's manifest stays as it was before layouts existed
        manifest["layout"] = layout

    last_flush = [0.0]

    def flush(force: bool = True):
        # Rewriting the manifest after every sample is O(count^2) bytes (20 000 samples: a 25 MB
        # file, 20 000 times): with many samples it is rewritten at most every MANIFEST_EVERY_S
        # seconds, and always at the end. A sample on disk that the manifest does not list yet is
        # checked against its own meta.json and kept by --resume.
        now = time.monotonic()
        if force or count <= 100 or now - last_flush[0] >= MANIFEST_EVERY_S:
            manifest["samples"] = [status.get(i, {"index": i, "status": "pending", "dir": fmt.sample_rel(i)})
                                   for i in range(count)]
            write_json_atomic(manifest_path, manifest)
            last_flush[0] = now

    flush()
    bar = _progress(len(todo), progress, initial_done=len(status), total=count)
    failures, timings = [], {}

    def record(index, info, error):
        if info is not None:
            status[index] = _done_entry(index, info["files"], info["meta_sha256"])
            timings[index] = {k: round(v, 4) for k, v in info["timings"].items()}
        else:
            status[index] = {"index": index, "status": "failed", "dir": fmt.sample_rel(index), "error": error}
            failures.append((index, error))
        flush(force=False)
        bar.update(1)

    jobs = [(i, (scenario, i, seed, str(samples_dir), layout, versions)) for i in todo]
    try:
        for i, result in run_tasks(_sample_job, jobs, executor, need):
            if isinstance(result, TaskFailed):  # its process died, after the executor's retries
                result = (i, None, f"worker died: {result.message}")
            record(*result)
            bar.set_postfix_str(f"failed {len(failures)}" if failures else "", refresh=False)
    finally:
        flush()  # also on Ctrl-C: every finished sample is recorded
        bar.close()
    for leftover in samples_dir.glob(".*.tmp-*"):  # of a worker killed mid-write (its task was redone)
        shutil.rmtree(leftover, ignore_errors=True)
    write_annotations(out)
    if failures:
        first = failures[0]
        raise MoldsimError(f"{len(failures)} of {count} samples failed (sample {first[0]}: {first[1]}); "
                           f"see {manifest_path}; rerun with --resume to retry them")
    if run_args is not None:
        record_run(out, "generate", run_args, timings_s={fmt.sample_name(i): t for i, t in sorted(timings.items())})
    return manifest


def _done_entry(index: int, files: dict, meta_sha256: str) -> dict:
    return {"index": index, "status": "done", "dir": fmt.sample_rel(index), "sha256": files,
            "meta_sha256": meta_sha256}


def _check_same_dataset(old: dict, path: Path, config: dict, seed: int, versions: dict) -> None:
    """A resume continues the manifest's dataset only: same seed, scenario and versions."""
    if old["seed"] != seed:
        raise MoldsimError(f"{path}: made with seed {old['seed']}, not {seed}; cannot --resume it with another seed")
    if old["scenario"]["config"] != json.loads(json.dumps(config)):
        raise MoldsimError(f"{path}: made with another scenario (or other --set values); cannot --resume it "
                           "with this one")
    for name in sorted(set(old["versions"]) | set(versions)):
        if name not in _FREE_VERSIONS and old["versions"].get(name) != versions.get(name):
            raise MoldsimError(f"{path}: made with {name} {old['versions'].get(name)}, now {versions.get(name)}; a "
                               "resumed dataset would mix versions: start afresh in another --out")


def _verified_samples(samples_dir: Path, existing: list[int], seed: int, scenario: Scenario, old: dict | None) -> dict:
    """The manifest entries of the intact finished samples; damaged ones are removed (to be
    redone), a sample of another seed or scenario is refused."""
    status = {}
    done_before = {e["index"] for e in old["samples"] if e["status"] == "done"} if old is not None else set()
    for i in sorted(set(existing) | done_before):
        d = samples_dir / fmt.sample_name(i)
        trusted = old["samples"][i] if i in done_before else None
        problem, kind = sample_problem(d, i, seed, scenario, trusted)
        if problem is None:
            meta = json.loads((d / fmt.META).read_text())
            status[i] = _done_entry(i, meta["files"], sha256_file(d / fmt.META))
        elif trusted is None and kind in ("foreign", "unknown"):
            # nothing vouches for this folder: it may be another dataset's sample; never delete it
            hint = "use the seed and scenario it was made with, or " if kind == "foreign" else ""
            raise MoldsimError(f"{d / 'meta.json'}: {problem}; this folder may hold another dataset: "
                               f"{hint}remove the sample folder and rerun, or use another --out")
        else:
            warnings.warn(f"{d}: {problem}; redoing it", stacklevel=2)
            shutil.rmtree(d, ignore_errors=True)
    return status


def _progress(n: int, enabled: bool, initial_done: int, total: int):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial_done, disable=not enabled or n == 0, unit="sample",
                desc="generate", file=sys.stderr, dynamic_ncols=True)


def write_annotations(out: str | Path) -> dict:
    """(Re)build ``annotations.json`` (COCO) from the complete sample folders."""
    coco = build_annotations(out)
    write_json_atomic(Path(out) / fmt.ANNOTATIONS, coco, indent=None)
    return coco


def build_annotations(out: str | Path) -> dict:
    """The COCO dict of the complete sample folders of ``out`` (their meta.json)."""
    out = Path(out)
    images, annotations = [], []
    ann_id = 1
    for meta_path in sorted((out / fmt.SAMPLES_DIR).glob(f"[0-9]*/{fmt.META}")):
        meta = json.loads(meta_path.read_text())
        idx = meta["index"]
        cam, sen, scene = meta["camera"], meta["sensor"], meta["scene"]
        images.append({
            "id": idx, "file_name": fmt.raw_rel(idx),
            "width": cam["per_angle_width_px"], "height": cam["per_angle_height_px"],
            "mosaic_width": cam["width_px"], "mosaic_height": cam["height_px"],
            "distance_mm": scene["pose"]["distance_mm"], "tilt_deg": scene["pose"]["tilt_deg"],
            "exposure_ms": sen["exposure_ms"], "burst": sen["burst"], "scenario": meta["scenario"],
        })
        for m in meta["markers"]:
            if m["bbox"] is None or m["visible_fraction"] <= 0 or m["mask_area"] <= 0:
                continue
            x, y = m["top"]
            annotations.append({
                "id": ann_id, "image_id": idx, "category_id": CATEGORY_ID[m["shape"]],
                "bbox": [round(v, 4) for v in m["bbox"]], "area": m["mask_area"], "iscrowd": 0,
                "segmentation": m["segmentation"], "num_keypoints": 1,
                "keypoints": [x, y, 2 if m["visible_fraction"] >= 0.5 else 1],
                "centre_base": m["base"], "centre_top_mosaic": m["top_mosaic"], "centre_base_mosaic": m["base_mosaic"],
                "marker_id": m["marker_id"], "world_xyz": m["world_xyz"], "world_base_xyz": m["world_base_xyz"],
                "visible_fraction": m["visible_fraction"], "in_frame_fraction": m["in_frame_fraction"],
                "incidence_deg": m["incidence_deg"], "light_incidence_deg": m["light_incidence_deg"],
                "distance_mm": m["distance_mm"], "radial_position_mm": m["radial_position_mm"],
                "rotation_deg": m["rotation_deg"],
            })
            ann_id += 1
    coco = {"info": {"description": "moldsim synthetic polarimetric dataset", "version": DATASET_FORMAT,
                     "keypoint_convention": "per-angle pixels, x right, y down, integer = pixel centre; "
                                            "keypoint = top-face centre"},
            "images": images, "annotations": annotations, "categories": CATEGORIES}
    return coco
