"""Stress-test sweeps: vary scene (or analysis) fields, generate, refine, score, plot.

A sweep file (YAML, e.g. ``scenes/sweeps/distance.yaml``)::

    name: distance
    base: ../paper.yaml              # the scenario, relative to this file
    set: {render.resolution_scale: 0.25, pose.tilt_deg: 0}   # fixed overrides of every point
    parameters:                      # dotted keys as in `moldsim generate --set`
      - {key: pose.distance_mm, values: [300, 600, 900, 1200, 1500]}
    combine: grid                    # grid: every combination; zip: the i-th values together
    samples: 3                       # samples per point
    seed: 0
    analysis:                        # how each point is scored (defaults shown)
      image: dolp                    # the image the refiner sees
      method: model                  # model | hough
      frames: all                    # frames averaged: a count or "all"
      tolerance_px: 0.5
      box_margin_px: 0
      detector: gt                   # gt = ground-truth boxes, or a model.pt path (relative to this file)
      score_rejected: false
      view: true                     # give the model refiner each sample's view (false: the image alone)

A parameter key ``analysis.<name>`` varies an analysis setting instead of the scene
(e.g. ``analysis.image: [s0, dolp]``); points that differ only there share a dataset.

Output (resumable: a point whose ``summary.json`` exists for the same settings is not
redone, and each dataset is completed with the writer's resume; a point's files are
written atomically, ``summary.json`` last, and a point redone for other settings drops
its old ``summary.json`` first)::

    OUT/datasets/<scene hash>/        one moldsim dataset per distinct scene
    OUT/points/NNN/                   point.json, detections.json, summary.json, breakdowns.json
    OUT/sweep.json, OUT/sweep.csv     one row per point: its values and metrics with 95 % intervals
    OUT/plots/<metric>.png, OUT/index.html

Intervals: rates Wilson, bias t, RMS / median bootstrap (:mod:`validation.stats`).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path


from moldsim import dataset_format
from moldsim.errors import ConfigError
from moldsim.provenance import write_json_atomic
from moldsim.yamlio import read_yaml

ANALYSIS_DEFAULTS = {"image": "dolp", "method": "model", "frames": "all", "tolerance_px": 0.5, "box_margin_px": 0.0,
                     "detector": "gt", "score_rejected": False, "score_threshold": 0.5, "view": True}
TOP_KEYS = {"name", "description", "base", "set", "parameters", "combine", "samples", "seed", "analysis"}
PLOTTED = (("detection_rate", "accurate-centre detection rate"), ("accepted_rate", "accepted rate"),
           ("within_tolerance_rate", "any estimate within τ"), ("rms", "RMS |error| (px)"),
           ("median", "median |error| (px)"), ("bias_x", "bias x (px)"), ("bias_y", "bias y (px)"))


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file (see module docstring)."""

    source: str
    name: str
    base: Path
    fixed: dict
    parameters: tuple[tuple[str, tuple], ...]
    combine: str
    samples: int
    seed: int
    analysis: dict = field(default_factory=dict)

    def points(self) -> list[dict]:
        """``[{key: value, ...}, ...]``: the grid or the zip of the parameters' values."""
        keys = [k for k, _ in self.parameters]
        values = [v for _, v in self.parameters]
        combos = itertools.product(*values) if self.combine == "grid" else zip(*values)
        return [dict(zip(keys, c)) for c in combos]

    def scene_overrides(self, point: dict) -> dict:
        return {**self.fixed, **{k: v for k, v in point.items() if not k.startswith("analysis.")}}

    def analysis_of(self, point: dict) -> dict:
        out = {**ANALYSIS_DEFAULTS, **self.analysis}
        out.update({k.removeprefix("analysis."): v for k, v in point.items() if k.startswith("analysis.")})
        return out


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file; :class:`ConfigError` (one line: file and field) if bad.

    Every point's scenario is validated here (through :func:`simgen.scenario.load_scenario`),
    so that a bad value is reported before anything is rendered.
    """
    from simgen.scenario import load_scenario

    path = Path(path)
    raw = read_yaml(path, "sweep file")
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: a sweep file is a mapping of keys")
    unknown = sorted(set(raw) - TOP_KEYS)
    if unknown:
        raise ConfigError(f"{path}: {unknown[0]}: unknown key (known: {', '.join(sorted(TOP_KEYS))})")
    if "base" not in raw:
        raise ConfigError(f"{path}: base: missing (the scenario file to vary)")
    base = (path.parent / str(raw["base"])).resolve()
    fixed = raw.get("set") or {}
    if not isinstance(fixed, dict):
        raise ConfigError(f"{path}: set: must be a mapping of dotted keys to values")
    params = raw.get("parameters")
    if not isinstance(params, list) or not params:
        raise ConfigError(f"{path}: parameters: must be a non-empty list of {{key, values}}")
    parameters = []
    for k, p in enumerate(params):
        if not isinstance(p, dict) or set(p) != {"key", "values"}:
            raise ConfigError(f"{path}: parameters[{k}]: must have exactly 'key' and 'values'")
        if not isinstance(p["values"], list) or not p["values"]:
            raise ConfigError(f"{path}: parameters[{k}].values: must be a non-empty list")
        parameters.append((str(p["key"]), tuple(p["values"])))
    combine = raw.get("combine", "grid")
    if combine not in ("grid", "zip"):
        raise ConfigError(f"{path}: combine: must be 'grid' or 'zip', got {combine!r}")
    if combine == "zip" and len({len(v) for _, v in parameters}) > 1:
        raise ConfigError(f"{path}: parameters: combine 'zip' needs lists of one length")
    samples, seed = raw.get("samples", 3), raw.get("seed", 0)
    for name, v in (("samples", samples), ("seed", seed)):
        if not isinstance(v, int) or isinstance(v, bool) or v < (1 if name == "samples" else 0):
            raise ConfigError(f"{path}: {name}: must be an integer >= {1 if name == 'samples' else 0}, got {v!r}")
    analysis = raw.get("analysis") or {}
    if not isinstance(analysis, dict):
        raise ConfigError(f"{path}: analysis: must be a mapping")
    sweep = Sweep(str(path), str(raw.get("name", path.stem)), base, dict(fixed), tuple(parameters), combine, samples,
                  seed, dict(analysis))
    for point in sweep.points():
        _check_analysis(sweep, sweep.analysis_of(point), path)
        try:
            load_scenario(base, sweep.scene_overrides(point))
        except ConfigError as exc:
            raise ConfigError(f"{path}: point {point}: {exc}") from None
    return sweep


def _check_analysis(sweep: Sweep, a: dict, path: Path) -> None:
    from detector.polarimetry import SINGLE_IMAGES

    unknown = sorted(set(a) - set(ANALYSIS_DEFAULTS))
    if unknown:
        raise ConfigError(f"{path}: analysis.{unknown[0]}: unknown key (known: {', '.join(ANALYSIS_DEFAULTS)})")
    if a["image"] not in SINGLE_IMAGES:
        raise ConfigError(f"{path}: analysis.image: must be one of {', '.join(SINGLE_IMAGES)}, got {a['image']!r}")
    if a["method"] not in ("model", "hough"):
        raise ConfigError(f"{path}: analysis.method: must be 'model' or 'hough', got {a['method']!r}")
    if not (a["frames"] == "all" or (isinstance(a["frames"], int) and a["frames"] >= 1)):
        raise ConfigError(f"{path}: analysis.frames: must be a frame count >= 1 or 'all', got {a['frames']!r}")
    if not isinstance(a["view"], bool):
        raise ConfigError(f"{path}: analysis.view: must be true or false, got {a['view']!r}")
    if a["detector"] != "gt" and not (path.parent / str(a["detector"])).is_file():
        raise ConfigError(f"{path}: analysis.detector: {a['detector']!r} is neither 'gt' nor a model file")


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def _model_detections(dataset: Path, model_path: Path, threshold: float) -> list[dict]:
    """Boxes of a trained detector on every sample of a dataset (COCO results)."""
    from detector.capture import read_capture
    from detector.infer import detect_capture
    from detector.model import load_checkpoint

    model, meta = load_checkpoint(model_path)
    coco = json.loads((dataset / dataset_format.ANNOTATIONS).read_text())
    dets = []
    for im in coco["images"]:
        dets += detect_capture(model, meta, read_capture(dataset / Path(im["file_name"]).parent), int(im["id"]),
                               min(threshold, 0.05))
    return dets


def run_point(sweep: Sweep, point: dict, out: Path, index: int, workers: int = 1, executor=None) -> dict:
    """Generate (or complete) the point's dataset, refine, score; returns the point's row.
    Skips everything already done for the same settings. ``executor``: a
    :class:`moldsim.executor.ExecutorConfig` for the point's samples (default: local)."""
    from simgen.scenario import load_scenario
    from simgen.writer import generate_dataset
    from validation.refine_dataset import refine_dataset
    from validation.report import jsonable
    from validation.score import ScoreConfig, score

    overrides, analysis = sweep.scene_overrides(point), sweep.analysis_of(point)
    settings = {"base": str(sweep.base), "overrides": overrides, "samples": sweep.samples, "seed": sweep.seed,
                "analysis": analysis}
    folder = out / "points" / f"{index:03d}"
    done = folder / "summary.json"
    finished = _finished_summary(folder, jsonable(settings))
    if finished is not None:
        return _row(point, finished, analysis)
    # redone: first drop the old summary, so that a run killed below never leaves this point's
    # point.json beside a summary of other settings (which the next run would take as done)
    done.unlink(missing_ok=True)
    dataset = out / "datasets" / _digest({k: settings[k] for k in ("base", "overrides", "samples", "seed")})
    scenario = load_scenario(sweep.base, overrides)
    generate_dataset(scenario, count=sweep.samples, seed=sweep.seed, out=dataset, workers=workers, resume=True,
                     progress=False, executor=executor)
    boxes = None
    if analysis["detector"] != "gt":
        boxes = _model_detections(dataset, Path(sweep.source).parent / analysis["detector"], analysis["score_threshold"])
    frames = None if analysis["frames"] == "all" else int(analysis["frames"])
    dets = refine_dataset(dataset, (analysis["image"],), (analysis["method"],), (frames,), detections=boxes,
                          box_margin_px=float(analysis["box_margin_px"]), progress=False,
                          use_view=bool(analysis["view"]), workers=workers)
    coco = json.loads((dataset / dataset_format.ANNOTATIONS).read_text())
    result = score(coco, dets, ScoreConfig(tolerance_px=float(analysis["tolerance_px"]),
                                           score_threshold=float(analysis["score_threshold"]),
                                           score_rejected=bool(analysis["score_rejected"])),
                   fields=("radial_position_mm", "incidence_deg"))
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / "detections.json", dets, indent=None)
    write_json_atomic(folder / "breakdowns.json", jsonable(result.breakdowns), indent=None)
    write_json_atomic(folder / "point.json",
                      jsonable({"point": point, "settings": settings, "dataset": str(dataset)}))
    summary = jsonable(result.summary)
    write_json_atomic(done, summary)  # last: its presence marks the point as finished
    return _row(point, summary, analysis)


def _finished_summary(folder: Path, settings: dict) -> dict | None:
    """The point's ``summary.json`` where it was finished with these ``settings``; None where
    it must be (re)done: never run, other settings, or a file that cannot be read (a warning)."""
    import warnings

    done, record = folder / "summary.json", folder / "point.json"
    if not done.is_file():
        return None
    try:
        same = json.loads(record.read_text()).get("settings") == settings
        return json.loads(done.read_text()) if same else None
    except (OSError, ValueError, AttributeError) as exc:
        warnings.warn(f"{folder}: cannot read its point.json / summary.json ({exc}); redoing the point", stacklevel=2)
        return None


def _row(point: dict, summary: dict, analysis: dict) -> dict:
    row = {k: (v if isinstance(v, (int, float, str)) else json.dumps(v)) for k, v in point.items()}
    for key in ("n_markers", "n_accepted", "n_scored", "detection_rate", "accepted_rate", "within_tolerance_rate",
                "rms", "median", "p95", "bias_x", "bias_y", "crlb_rms", "crlb_median", "map50",
                "false_positives_per_image"):
        row[key] = summary.get(key)
        if f"{key}_ci" in summary:
            row[f"{key}_ci"] = summary[f"{key}_ci"]
    row["image"], row["method"], row["frames"] = analysis["image"], analysis["method"], analysis["frames"]
    return row


def run_sweep(sweep: Sweep, out: str | Path, workers: int = 1, progress: bool = True, executor=None) -> list[dict]:
    """Every point of the sweep (resumable), then ``sweep.json``, ``sweep.csv``, plots and
    ``index.html``; returns the rows. ``executor``: where the samples run
    (:class:`moldsim.executor.ExecutorConfig`; one Ray session for the whole sweep)."""
    from tqdm import tqdm

    from moldsim.executor import ExecutorConfig, session

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    points = sweep.points()
    rows = []
    bar = tqdm(points, desc=f"sweep {sweep.name}", unit="point", disable=not progress, file=sys.stderr,
               dynamic_ncols=True)
    executor = executor or ExecutorConfig(workers=workers)
    with session(executor):
        for index, point in enumerate(bar):
            bar.set_postfix_str(", ".join(f"{k}={v}" for k, v in point.items()))
            rows.append(run_point(sweep, point, out, index, workers, executor))
    write_outputs(sweep, rows, out)
    return rows


def write_outputs(sweep: Sweep, rows: list[dict], out: Path) -> None:
    """sweep.json, sweep.csv, one plot per metric against the first parameter (one line
    per value of the others), index.html."""
    from validation import plots
    from validation.report import CSS, jsonable, write_csv

    (out / "sweep.json").write_text(json.dumps(jsonable({"sweep": sweep.source, "name": sweep.name,
                                                         "parameters": [k for k, _ in sweep.parameters],
                                                         "points": rows}), indent=1))
    flat = [{k: v for k, v in r.items() if not k.endswith("_ci")} |
            {f"{k}_low": v[0] for k, v in r.items() if k.endswith("_ci")} |
            {f"{k}_high": v[1] for k, v in r.items() if k.endswith("_ci")} for r in rows]
    write_csv(flat, out / "sweep.csv")
    first, others = sweep.parameters[0][0], [k for k, _ in sweep.parameters[1:]]
    series_rows = [dict(r, series=", ".join(f"{k}={r[k]}" for k in others)) for r in rows]
    figures = []
    with_candidates = bool(sweep.analysis_of({}).get("score_rejected"))
    tolerance = float(sweep.analysis_of({}).get("tolerance_px"))
    for metric, label in PLOTTED:
        note = ""
        if with_candidates and metric in ("rms", "median", "bias_x", "bias_y"):
            note = "errors of accepted fits and of rejected fits' candidates (score_rejected)"
        errors = metric in ("rms", "median")
        figures.append(plots.metric_vs_parameter(series_rows, first, metric, out / "plots" / f"{metric}.png", label,
                                                 note, reference=tolerance if errors else None,
                                                 reference_label=f"tolerance τ = {tolerance:g} px" if errors else "",
                                                 bound={"rms": "crlb_rms", "median": "crlb_median"}.get(metric)))
    import base64

    imgs = "".join(f"<img src='data:image/png;base64,{base64.b64encode(p.read_bytes()).decode()}'>" for p in figures)
    table_cols = [k for k, _ in sweep.parameters] + ["n_markers", "detection_rate", "accepted_rate", "rms", "median",
                                                     "bias_x", "bias_y", "crlb_rms"]
    head = "".join(f"<th>{c}</th>" for c in table_cols)
    body = "".join("<tr>" + "".join(f"<td>{_cell(r.get(c))}</td>" for c in table_cols) + "</tr>" for r in rows)
    (out / "index.html").write_text(
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>sweep {sweep.name}</title><style>{CSS}</style>"
        f"</head><body><h1>Sweep {sweep.name}</h1><p>{sweep.source}: {sweep.samples} sample(s) per point, seed "
        f"{sweep.seed}, analysis {sweep.analysis_of({})}. Pixels are per-angle px; intervals 95 % (rates Wilson, "
        f"bias t, RMS/median bootstrap).</p><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
        f"{imgs}</body></html>")


def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.3f}" if v == v else "–"
    return "–" if v is None else str(v)


def copy_sweep_file(sweep: Sweep, out: Path) -> None:
    """Keep the sweep file beside its results (what was run)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.yaml").write_text(Path(sweep.source).read_text())
