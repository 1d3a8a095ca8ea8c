"""The experiment end to end: render (cached), measure, triangulate, score, error budget.

For each repeat ``r`` (new sensor noise, new tracker errors, a new eye-hand calibration
error; same part and same renders) every view's target marker is refined once, and the
markers are triangulated under each *configuration* of the error budget:

=========================  ===========  ===================================
configuration              centres      camera poses
=========================  ===========  ===================================
full                       refined      tracker error and eye-hand error
perfect_centres            exact        tracker error and eye-hand error
perfect_poses              refined      exact
both                       exact        exact  (errors vanish: a test)
tracker_only               exact        tracker error only
eye_hand_only              exact        eye-hand error only
perfect_centres_all_views  exact        tracker and eye-hand; every view in which the marker is seen
both_all_views             exact        exact; every view
=========================  ===========  ===================================

The first six use the same views (those whose refined fit was accepted), so that their
mean squares add up to the full one's; the last two use every view that sees the marker
(``--perfect-centres`` headlines with them).

Randomness: every stream is ``simgen.scenario.sample_rng(seed, index, name)``: views
("views", per marker), sensor noise ("noise-r", per view), tracker ("tracker", per
repeat), eye-hand ("eye-hand", per repeat), bootstrap ("bootstrap").
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from moldsim.fsio import remove_dead_writers_folders
from moldsim.provenance import write_json_atomic
from simgen.scenario import sample_rng
from validation.experiment import poses
from validation.experiment.triangulate import triangulate
from validation.experiment.views import load_view, measure_view, plan_views, render_view

CONFIGURATIONS = {  # name: (exact centres, tracker error, eye-hand error, all views)
    "full": (False, True, True, False),
    "perfect_centres": (True, True, True, False),
    "perfect_poses": (False, False, False, False),
    "both": (True, False, False, False),
    "tracker_only": (True, True, False, False),
    "eye_hand_only": (True, False, True, False),
    "perfect_centres_all_views": (True, True, True, True),
    "both_all_views": (True, False, False, True),
}


@dataclass
class ViewData:
    """What triangulation needs of one view (all in the world = part frame)."""

    index: int
    marker: int
    camera_true: np.ndarray  #: (4, 4) camera-to-world
    K: np.ndarray  #: (3, 3) per-angle intrinsics
    dist: np.ndarray  #: (5,)
    truth_xy: np.ndarray  #: (2,) exact top-face centre, per-angle px
    exact_world: np.ndarray  #: (3,) the marker's top-face centre


@dataclass
class Outcome:
    """One repeat under one configuration."""

    points: np.ndarray  #: (M, 3) triangulated (NaN where not)
    status: list  #: per marker, "ok" or why not
    residuals: list = field(default_factory=list)  #: per marker (N, 2) px
    cov: list = field(default_factory=list)


def view_data(meta: dict) -> ViewData:
    L = np.asarray(meta["local_to_world"], dtype=np.float64)
    cam = meta["camera"]
    d = cam["distortion"]
    t = meta["markers"][0]
    return ViewData(index=int(meta["index"]), marker=int(meta["marker"]),
                    camera_true=L @ np.asarray(cam["camera_to_world"], dtype=np.float64),
                    K=np.asarray(cam["K_per_angle"], dtype=np.float64),
                    dist=np.array([d[k] for k in ("k1", "k2", "p1", "p2", "k3")], dtype=np.float64),
                    truth_xy=np.asarray(t["top"], dtype=np.float64),
                    exact_world=(L @ np.append(np.asarray(t["world_xyz"], dtype=np.float64), 1.0))[:3])


def render_all(exp, out: Path, progress: bool = True) -> list[Path]:
    """Render (or find cached) every view; returns their folders in view order."""
    from tqdm import tqdm
    import sys

    plans = plan_views(exp)
    counts: dict = {}
    remove_dead_writers_folders(out / "views")  # the half-written views of killed runs (mean_e.npy: up to 49 MB)
    folders = [render_view(exp, p, out / "views", counts)
               for p in tqdm(plans, desc="render", unit="view", disable=not progress, file=sys.stderr)]
    if progress:
        print(f"views: {counts.get('cached', 0)} from the cache, {counts.get('updated', 0)} from the cache with "
              f"their noise model updated, {counts.get('rendered', 0)} rendered", file=sys.stderr)
    return folders


def measure_all(exp, out: Path, folders: list[Path], repeat: int, progress: bool = True) -> list[dict]:
    """Every view's refined centre in repeat ``repeat`` (cached in ``OUT/measure/``)."""
    from tqdm import tqdm
    import sys

    m = exp.measurement
    name = f"r{repeat:02d}_{m.method}_{m.image}_{'view' if m.use_view else 'noview'}_f{m.frames}"
    name += (f"_e{m.exposure_fill:g}" if m.exposure_fill is not None else "")
    name += ("_det" if m.boxes == "detector" else "") + ".json"
    key = m.model_dump(exclude_none=True)
    path = out / "measure" / name
    sensor = load_view(folders[0])[0].get("sensor") if folders else None  # the noise model (one for all views)
    # the renders measured (their mean_e.npy's sha256): a view rendered again is measured again
    renders = [json.loads((f / "view.json").read_text()).get("mean_e_sha256") for f in folders]
    if path.is_file():
        try:
            cached = json.loads(path.read_text())
            if (cached.get("measurement") == key and cached.get("sensor") == sensor
                    and cached.get("renders") == renders and len(cached.get("views", [])) == len(folders)):
                return cached["views"]
        except (OSError, ValueError):
            pass
    rows = []
    detector = None
    if m.boxes == "detector":
        from validation.experiment.boxes import load_detector

        detector = load_detector()
    for folder in tqdm(folders, desc=f"refine r{repeat}", unit="view", disable=not progress, file=sys.stderr):
        meta, mean_e = load_view(folder)
        rows.append(measure_view(meta, mean_e, m, sample_rng(exp.seed, int(meta["index"]), f"noise-{repeat}"),
                                 detector))
    write_json_atomic(path, {"measurement": key, "sensor": sensor, "renders": renders, "views": rows})
    return rows


def draw_errors(exp, n_views: int, repeat: int) -> tuple[np.ndarray, np.ndarray]:
    """``(tracker errors (N, 4, 4), eye-hand error (4, 4))`` of one repeat."""
    rt, re = exp.robot.tracker, exp.robot.eye_hand_error
    g = sample_rng(exp.seed, repeat, "tracker")
    D = np.stack([poses.pose_error(rt.position_sigma_mm, rt.rotation_sigma_deg, g) for _ in range(n_views)])
    E = poses.pose_error(re.position_sigma_mm, re.rotation_sigma_deg, sample_rng(exp.seed, repeat, "eye-hand"))
    return D, E


def solve(exp, views: list[ViewData], rows: list[dict] | None, D: np.ndarray, E: np.ndarray,
          configuration: str) -> Outcome:
    """Triangulate every marker of one repeat under one configuration."""
    exact_centres, with_tracker, with_eye_hand, all_views = CONFIGURATIONS[configuration]
    X = poses.rigid(exp.robot.eye_hand_rotation_deg, exp.robot.eye_hand_translation_mm)
    C_true = np.stack([v.camera_true for v in views])
    C_used = poses.measured_cameras(C_true, X, D if with_tracker else np.repeat(np.eye(4)[None], len(views), 0),
                                    E if with_eye_hand else np.eye(4))
    M = exp.n_markers
    points, status, residuals, covs = np.full((M, 3), np.nan), [], [], []
    for k in range(M):
        idx = [i for i, v in enumerate(views) if v.marker == k]
        if not idx:
            status.append("marker never in view (no view aims at it)")
            residuals.append(np.zeros((0, 2)))
            covs.append(None)
            continue
        use, xy, cv, reasons = [], [], [], []
        for i in idx:
            row = rows[i] if rows is not None else None
            if row is not None and not row["visible"] >= exp.measurement.min_visible:
                reasons.append(row["reason"])
                continue
            if exact_centres and not all_views and row is not None and not row["valid"]:
                reasons.append(row["reason"])  # the budget's rows use the views the refiner accepted
                continue
            if exact_centres:
                xy.append(views[i].truth_xy)
                cv.append(np.eye(2) * exp.measurement.perfect_sigma_px ** 2)
            else:
                if not row["valid"]:
                    reasons.append(row["reason"])
                    continue
                xy.append(np.asarray(row["xy"]))
                cv.append(np.asarray(row["cov"]))
            use.append(i)
        if not use and reasons and all(r.startswith("marker not in view") for r in reasons):
            status.append("marker never in view (" + reasons[0].removeprefix("marker not in view ").strip("()") + ")")
            residuals.append(np.zeros((0, 2)))
            covs.append(None)
            continue
        K, dist = views[idx[0]].K, views[idx[0]].dist
        same = all(np.allclose(views[i].K, K) for i in use)
        if not same:  # windows of the sensor differ in principal point: map to the first view's frame
            xy = [_to_frame(p, views[i], K) for p, i in zip(xy, use)]
        t = triangulate(np.asarray(xy).reshape(-1, 2), np.asarray(cv).reshape(-1, 2, 2), C_used[use], K, dist,
                        exp.results.min_ray_angle_deg)
        note = ""
        if not t.ok and reasons:
            note = f"; dropped: {_count(reasons)}"
        status.append(t.status + note)
        points[k] = t.point
        residuals.append(t.residuals_px)
        covs.append(t.cov if t.ok else None)
    return Outcome(points=points, status=status, residuals=residuals, cov=covs)


def _to_frame(xy: np.ndarray, v: ViewData, K: np.ndarray) -> np.ndarray:
    """A pixel of view ``v``'s window in the frame whose intrinsics are ``K`` (the windows
    share focal length and distortion; only the principal point moves)."""
    return np.asarray(xy) - v.K[:2, 2] + K[:2, 2]


def _count(reasons: list[str]) -> str:
    out: dict = {}
    for r in reasons:
        out[r] = out.get(r, 0) + 1
    return ", ".join(f"{n} x {r}" for r, n in out.items())


def exact_points(exp) -> np.ndarray:
    """(M, 3) the markers' exact top-face centres (world mm, flat part: z = height)."""
    h = float(exp.view_scene.get("markers", {}).get("geometry", {}).get("height_mm", 1.5))
    return np.array([[m.position_mm[0], m.position_mm[1], h] for m in exp.part.markers])
