"""The on-disk format of a moldsim dataset, as code: its name and version, its file
names, and a validating reader of a sample folder.

``simgen`` writes through these names, ``detector`` and ``validation`` read through them;
nothing else spells them out. Pure Python (json, pathlib): importable anywhere.

Layout (``moldsim generate``; docs/dataset-format.md)::

    DATASET/manifest.json      format DATASET_FORMAT, scenario, seed, count, versions, samples
            annotations.json   COCO (per-angle px, integer = pixel centre), info.version = DATASET_FORMAT
            run_args.json      one entry per invocation (moldsim.provenance.RUN_ARGS)
            samples/000000/    raw.png, burst/000.png ..., stokes.exr, instances.png, meta.json
                               (layout "compact": raw.png, mean_e.exr, stokes.exr (float16),
                               instances.png, meta.json; the burst is regenerated on read)

A dataset or sample written with another version of the format is refused with one line
that names the file, the field and the version (:class:`DatasetFormatError`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from moldsim.errors import ConfigError

#: Name and version of the dataset format (``manifest.json``'s "format",
#: ``annotations.json``'s "info.version").
FORMAT_NAME = "moldsim-dataset"
FORMAT_VERSION = 1
DATASET_FORMAT = f"{FORMAT_NAME}/{FORMAT_VERSION}"
#: A sample's ``meta.json`` "format".
SAMPLE_FORMAT_NAME = "moldsim-sample"
SAMPLE_FORMAT = f"{SAMPLE_FORMAT_NAME}/{FORMAT_VERSION}"

# Dataset folder
MANIFEST = "manifest.json"
ANNOTATIONS = "annotations.json"
SAMPLES_DIR = "samples"

# Sample folder
RAW = "raw.png"            #: frame 0, the raw DoFP mosaic (16-bit PNG, DN)
BURST_DIR = "burst"        #: frames 1..N-1 (layout "full"): burst/000.png, burst/001.png, ...
STOKES = "stokes.exr"      #: noise-free S0, S1, S2 (DN), per-angle frame
INSTANCES = "instances.png"  #: per-angle label image, marker_id + 1 (0 = background)
META = "meta.json"         #: the sample's record (camera, sensor, scene, markers, file hashes)
MEAN_E = "mean_e.exr"      #: layout "compact": noise-free expected electrons (mosaic), channel "E"
FRAME_SUFFIX = ".png"

#: Storage layouts of a sample (``moldsim generate --layout``; :mod:`simgen.storage`).
LAYOUTS = ("full", "compact")


class DatasetFormatError(ConfigError):
    """A dataset or sample folder is not in this version of the format (one line naming
    the file and the field)."""


def sample_name(index: int) -> str:
    """Folder name of sample ``index``: ``"000042"``."""
    return f"{int(index):06d}"


def sample_rel(index: int) -> str:
    """Sample folder relative to the dataset folder: ``"samples/000042"`` (manifest "dir")."""
    return f"{SAMPLES_DIR}/{sample_name(index)}"


def raw_rel(index: int) -> str:
    """``raw.png`` of sample ``index`` relative to the dataset folder (COCO "file_name")."""
    return f"{sample_rel(index)}/{RAW}"


def burst_frame(k: int) -> str:
    """Burst frame ``k`` (0-based, = frame k + 1 of the sample) relative to the sample
    folder: ``"burst/000.png"``."""
    return f"{BURST_DIR}/{int(k):03d}{FRAME_SUFFIX}"


def check_format(value, path: str | Path, field: str = "format", expected: str = DATASET_FORMAT) -> None:
    """Refuse a format string other than ``expected``, with one line naming ``path``,
    ``field`` and the version found.

    Raises
    ------
    DatasetFormatError
    """
    if value == expected:
        return
    name = expected.split("/")[0]
    if isinstance(value, str) and value.startswith(name + "/"):
        raise DatasetFormatError(f"{path}: {field}: version {value.split('/', 1)[1]!r} ({value!r}) is not "
                                 f"supported; this moldsim reads {expected!r} (regenerate the data with it)")
    raise DatasetFormatError(f"{path}: {field}: expected {expected!r}, got {value!r}")


def read_json(path: str | Path, what: str = "JSON", hint: str = ""):
    """Parsed JSON of ``path``; one-line :class:`DatasetFormatError` naming it otherwise
    (``hint`` is appended when the file is missing)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetFormatError(f"{path}: missing{hint}") from None
    except OSError as exc:
        raise DatasetFormatError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetFormatError(f"{path}: not valid {what} ({exc})") from None


def read_index(root: str | Path) -> tuple[dict, dict]:
    """``(manifest, annotations)`` of a dataset folder, checked for format and form.

    Raises
    ------
    DatasetFormatError : naming the file (and field) that is missing or wrong.
    """
    root = Path(root)
    manifest, coco = read_json(root / MANIFEST), read_json(root / ANNOTATIONS)
    if not isinstance(manifest, dict):
        raise DatasetFormatError(f"{root / MANIFEST}: expected a JSON object, got {type(manifest).__name__}")
    check_format(manifest.get("format"), root / MANIFEST)
    check_coco(coco, root / ANNOTATIONS)
    return manifest, coco


def check_coco(coco, path: str | Path) -> None:
    """Refuse anything but a COCO object with "images", "annotations" and "categories"
    lists, in one line naming ``path`` and the field."""
    if not isinstance(coco, dict):
        raise DatasetFormatError(f"{path}: expected a COCO object, got {type(coco).__name__}")
    for key in ("images", "annotations", "categories"):
        if not isinstance(coco.get(key), list):
            raise DatasetFormatError(f"{path}: {key}: missing list")


def check_dataset_version(root: str | Path) -> None:
    """Refuse a dataset folder whose ``manifest.json`` names another format version (a
    folder without a manifest, e.g. a bare COCO file's, passes)."""
    path = Path(root) / MANIFEST
    if path.is_file():
        manifest = read_json(path)
        check_format(manifest.get("format") if isinstance(manifest, dict) else manifest, path)


def done_dirs(manifest: dict) -> set[str]:
    """The ``dir`` of every finished sample of a manifest (``"samples/000000"``, ...)."""
    return {s.get("dir") for s in manifest.get("samples", []) if s.get("status") == "done"}


@dataclass(frozen=True)
class SampleFolder:
    """The files of one sample folder (:func:`read_sample`).

    ``frames`` is ``(raw.png, burst/000.png, ...)`` as stored; a "compact" sample stores
    frame 0 only (``mean_e`` is set: read its burst with :func:`simgen.storage.read_frames`).
    ``meta`` is the parsed ``meta.json`` (None when the folder has none: a capture folder
    made by hand).
    """

    dir: Path
    meta: dict | None
    layout: str
    raw: Path
    burst: tuple[Path, ...]
    stokes: Path | None
    instances: Path | None
    mean_e: Path | None

    @property
    def frames(self) -> tuple[Path, ...]:
        return (self.raw, *self.burst)

    @property
    def meta_path(self) -> Path:
        return self.dir / META


def is_sample_folder(path: str | Path) -> bool:
    """Whether ``path`` is a folder with a ``raw.png`` or a ``meta.json`` (a sample's)."""
    path = Path(path)
    return path.is_dir() and ((path / RAW).is_file() or (path / META).is_file())


def read_sample(sample_dir: str | Path, require_meta: bool = True, burst_suffixes=(FRAME_SUFFIX,)) -> SampleFolder:
    """Check a sample folder and return its files and parsed ``meta.json``.

    Checked: ``raw.png`` exists; ``meta.json`` (required unless ``require_meta`` is
    False) is a JSON object whose "format", when given, is :data:`SAMPLE_FORMAT`, and whose
    "layout" is one of :data:`LAYOUTS`; a compact sample has ``mean_e.exr``.
    ``burst_suffixes``: the frame file suffixes taken from ``burst/`` (lower case).

    Raises
    ------
    DatasetFormatError : one line naming the file (and field).
    """
    d = Path(sample_dir)
    meta_path = d / META
    if not (d / RAW).is_file():
        why = "sample folder with meta.json" if meta_path.is_file() else "not a moldsim sample folder"
        raise DatasetFormatError(f"{d / RAW}: missing ({why})")
    meta = None
    if meta_path.is_file() or require_meta:
        meta = read_json(meta_path)
        if not isinstance(meta, dict):
            raise DatasetFormatError(f"{meta_path}: expected a JSON object, got {type(meta).__name__}")
        if "format" in meta:
            check_format(meta["format"], meta_path, expected=SAMPLE_FORMAT)
    layout = ((meta or {}).get("layout") or {}).get("name", "full")
    if layout not in LAYOUTS:
        raise DatasetFormatError(f"{meta_path}: layout.name: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
    burst_dir = d / BURST_DIR
    burst = tuple(sorted(p for p in burst_dir.glob("*") if p.suffix.lower() in burst_suffixes)) \
        if burst_dir.is_dir() else ()
    mean_e = d / MEAN_E if layout == "compact" else None
    if mean_e is not None and not mean_e.is_file():
        raise DatasetFormatError(f"{mean_e}: missing (a compact sample's burst is made from it)")
    stokes, instances = d / STOKES, d / INSTANCES
    return SampleFolder(dir=d, meta=meta, layout=layout, raw=d / RAW, burst=burst,
                        stokes=stokes if stokes.is_file() else None,
                        instances=instances if instances.is_file() else None, mean_e=mean_e)


def dataset_image_id(path: str | Path) -> int | None:
    """The COCO image id of a sample folder (or of its ``raw.png``) inside a moldsim dataset,
    from the dataset's ``annotations.json``; None when ``path`` is not in one (or the
    annotations cannot be read)."""
    p = Path(path).resolve()
    sample = p if p.is_dir() else p.parent
    ann = sample.parent.parent / ANNOTATIONS
    if sample.parent.name != SAMPLES_DIR or not ann.is_file():
        return None
    try:
        images = json.loads(ann.read_text()).get("images", [])
    except (OSError, ValueError, AttributeError):
        return None
    rel = f"{SAMPLES_DIR}/{sample.name}/{RAW}"
    for im in images:
        if im.get("file_name") == rel:
            return int(im["id"])
    return None
