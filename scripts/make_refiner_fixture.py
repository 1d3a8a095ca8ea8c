"""Render default-scene samples and cut the crops of ``tests/data/rendered_crosses.npz``:
the refiners' test fixture of crosses as the simulator draws them.

How the shipped fixture was made (on the shared 2-core machine, ~5 min of rendering,
checkout at commit c9646a5 with simgen/ and scenes/ unmodified; 42 crosses, 5.5 MB)::

    .venv/bin/python scripts/make_refiner_fixture.py --seeds 5 17 --count 6 --size 84 \\
        --work /tmp/refiner-fixture --out tests/data/rendered_crosses.npz

i.e. for each seed, ``moldsim generate scenes/default.yaml --count 6 --seed SEED --out
WORK/seed-SEED --set sensor.burst=10`` (half-resolution sensor, 2048x1500 mosaic, 16 spp,
10-frame bursts, 2-5 crosses per sample at 500-600 mm, the ring light's highlight on the
panel), then every cross annotation of every sample. The git commit of the checkout, the
command line and the package versions are stored in the file (``meta``, a JSON string)
and printed. Sample ``i`` of seed ``s`` depends only on ``(scene, s, i)``: the same command
on the same simgen gives the same crops.

Per marker (arrays indexed by marker, crops ``SIZE x SIZE`` float32, crop pixel ``(r, c)``
is per-angle image pixel ``(x0 + c, y0 + r)``; pixel convention of
:mod:`moldsim.conventions`, integer = pixel centre):

========================  ==============================================================
``s0_clean, dolp_clean``  S0 (DN) and DoLP of the noise-free ``stokes.exr`` (no saturation)
``s0_single, dolp_single`` frame 0 (``raw.png``) alone, bilinear demosaic (DoLP 0 where
                          invalid: saturated or S0 <= 0, as ``image_by_name``)
``s0_avg10, dolp_avg10``  the mean of the 10 frames, bilinear demosaic
``sat_single, sat_avg10`` bool: superpixel saturated in frame 0 / in any of the 10 frames
``noise_s0, noise_dolp``  one frame's temporal noise sigma (per-pixel std over the 10
                          frames, median over the crop), S0 (DN) and DoLP
``box``                   the annotation box as ``(x0, y0, x1, y1)`` in crop coordinates
``top, base``             top-face centre (the annotation keypoint) and base centre, crop px
``origin``                ``(x0, y0)``: the crop's top-left pixel in the per-angle frame
``visible_fraction``, ``in_frame_fraction``, ``radial_position_mm``, ``distance_mm``,
``incidence_deg``, ``light_incidence_deg``, ``rotation_deg``: from the annotation
``seed, sample, marker_id``  where it came from
========================  ==============================================================

Bilinear demosaicing for the frames: the superpixel split puts the four polarizers of a
superpixel ±0.5 mosaic px apart, which on the weave's sharp S0 edges reads as false DoLP.

**The held-out set** (``--set heldout``: ``tests/data/rendered_crosses_heldout.npz``, read
by ``tests/detector/refine/test_rendered_heldout.py``; nothing is tuned on it). Fixed
datasets, ``HELDOUT`` below (``--seeds``/``--count`` are ignored)::

    .venv/bin/python scripts/make_refiner_fixture.py --set heldout --work /tmp/heldout

renders ``moldsim generate SCENE --count N --seed S --set ...`` of

- ``curved``: ``scenes/default.yaml``, seed 101, 4 samples, ``sensor.burst=10``,
  ``panel.curvature_radius_mm=1200`` (a cylinder about the panel's y axis);
- ``weave40``: ``scenes/default.yaml``, seed 202, 3 samples, ``sensor.burst=10``,
  ``panel.material.weave.angle_deg=40`` (the development set's weave is within +-10 deg);
- ``paper``: ``scenes/paper.yaml``, seed 303, 3 samples, ``render.resolution_scale=0.5``
  (half resolution, like the default scene; its 10-frame bursts, draft 3-8 deg, weave
  +-45 deg, curvature drawn from flat/1500/3000 mm, 0-20 lux ambient light).

Per marker the same columns as above, with the crops stored as **float16** (relative
step 2^-11 = 4.9e-4, below the Monte Carlo noise of the 16-spp noise-free images and
far below a frame's temporal noise; the noise-free S0 clipped at float16's 65504 DN,
reached only in a specular highlight), plus ``group`` (curved / weave40 / paper) and
``view``, an index into ``views``: one JSON string per source sample holding the
``meta.json`` fields :func:`detector.refine.view_from_sample_meta` reads
(``camera.K_per_angle``, ``distortion``, ``world_to_camera``, the per-angle frame size,
``scene.panel``, ``scene.markers.geometry``). With ``origin`` (the crop's top-left in the
per-angle frame) the view in crop pixels is
``view_for_capture(FILE, view_file=FILE, crop_origin=(2 * x0, 2 * y0))`` (sensor px).

Marker-free crops, ``neg_*`` (``NEGATIVES_PER_SAMPLE`` per sample, side drawn in
``NEGATIVE_SIZES``, stored padded to 80 x 80 with NaN; ``neg_size`` is the side):
random places, ``numpy.random.SeedSequence([NEGATIVE_SEED, seed, sample])``, inside the
frame, ``NEGATIVE_MARGIN_PX`` clear of every marker's instance mask (``instances.png``)
and box (``meta.json``), on the panel (the view's rays through the corners and the
centre meet its top face), <= 5 % saturated, not overlapping each other; their 10-frame
S0, DoLP and saturation (``neg_s0_avg10``, ``neg_dolp_avg10``, ``neg_sat_avg10``; the
other settings are left out for the file's size), ``neg_origin``, ``neg_view``,
``neg_group``, ``neg_seed``, ``neg_sample``.

Usage: ``python scripts/make_refiner_fixture.py [--set development|heldout] [--seeds 5 17]
[--count 6] [--size 84] [--work DIR] [--out FILE]`` (``--work`` keeps the datasets and
resumes them; by default a temporary folder is used and removed).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SCENE = REPO / "scenes" / "default.yaml"


def generate(out: Path, seed: int, count: int, scene: Path = SCENE, sets=("sensor.burst=10",)) -> None:
    """``moldsim generate SCENE --count COUNT --seed SEED --set ...`` into ``out`` (resumable)."""
    cmd = [sys.executable, "-m", "moldsim.cli", "generate", str(scene), "--count", str(count), "--seed", str(seed),
           "--out", str(out), "--no-progress"]
    for item in sets:
        cmd += ["--set", item]
    if (out / "manifest.json").exists():
        cmd.append("--resume")
    print(" ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=REPO)


def sample_images(sample_dir: Path) -> dict:
    """``{setting: (s0, dolp, saturated)}`` of one sample and the per-pixel temporal std
    of one frame's S0 and DoLP (``"std"``)."""
    from detector.camera import camera_from_sample_meta
    from detector.capture import Capture, read_capture
    from detector.polarimetry import image_by_name, invalid_mask
    from simgen.io import read_exr
    from validation.frames import frame_files

    meta = json.loads((sample_dir / "meta.json").read_text())
    camera = camera_from_sample_meta(meta, str(sample_dir / "meta.json"))
    exr = read_exr(sample_dir / "stokes.exr")
    s0, s1, s2 = (exr[k].astype(np.float64) for k in ("S0", "S1", "S2"))
    out = {"clean": (s0, image_by_name(s0, s1, s2, "dolp"), np.zeros(s0.shape, bool))}
    files = frame_files(sample_dir)
    if len(files) != 10:
        raise SystemExit(f"{sample_dir}: {len(files)} frames, expected 10")
    total, saturated = None, None
    sums = np.zeros((2,) + s0.shape)
    squares = np.zeros((2,) + s0.shape)
    for k, path in enumerate(files):
        frame = read_capture(path, camera)
        one = Capture(frame.mosaic, camera, 1, frame.saturated, path)
        f0, f1, f2 = one.stokes("bilinear")
        sat = one.saturated_per_angle()
        d = image_by_name(f0, f1, f2, "dolp", invalid=invalid_mask(f0, f1, f2, saturated=sat))
        if k == 0:
            out["single"] = (f0, d, sat)
        sums += (f0, d)
        squares += (f0 * f0, d * d)
        total = frame.mosaic.copy() if total is None else total + frame.mosaic
        saturated = frame.saturated.copy() if saturated is None else saturated | frame.saturated
    mean = Capture(total / len(files), camera, len(files), saturated, sample_dir)
    a0, a1, a2 = mean.stokes("bilinear")
    sat = mean.saturated_per_angle()
    out["avg10"] = (a0, image_by_name(a0, a1, a2, "dolp", invalid=invalid_mask(a0, a1, a2, saturated=sat)), sat)
    n = len(files)
    out["std"] = np.sqrt(np.clip((squares - sums * sums / n) / (n - 1), 0.0, None))
    return out


def crop(image: np.ndarray, x0: int, y0: int, size: int, fill) -> np.ndarray:
    """``image[y0 : y0 + size, x0 : x0 + size]``, padded with ``fill`` outside the frame."""
    out = np.full((size, size), fill, dtype=image.dtype)
    h, w = image.shape
    r0, c0 = max(y0, 0), max(x0, 0)
    r1, c1 = min(y0 + size, h), min(x0 + size, w)
    if r1 > r0 and c1 > c0:
        out[r0 - y0 : r1 - y0, c0 - x0 : c1 - x0] = image[r0:r1, c0:c1]
    return out


def as_stored(pixels: np.ndarray, dtype) -> np.ndarray:
    """``pixels`` as ``dtype``; float16 clips at its largest value 65504 (only the
    noise-free S0 of a specular highlight reaches that: 16x the 12-bit full scale)."""
    if dtype == np.float16:
        pixels = np.clip(pixels, -65504.0, 65504.0)
    return pixels.astype(dtype)


def git_commit() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "simgen", "scenes"], cwd=REPO, capture_output=True,
                               text=True, check=True).stdout.strip()
        return head + (" (simgen/ or scenes/ modified)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


#: the held-out set (``--set heldout``): (name, scene, seed, samples, --set overrides).
#: Chosen before any refiner ran on them, and nothing is tuned on them.
HELDOUT = (
    ("curved", "scenes/default.yaml", 101, 4, ("sensor.burst=10", "panel.curvature_radius_mm=1200")),
    ("weave40", "scenes/default.yaml", 202, 3, ("sensor.burst=10", "panel.material.weave.angle_deg=40")),
    ("paper", "scenes/paper.yaml", 303, 3, ("render.resolution_scale=0.5",)),
)
NEGATIVES_PER_SAMPLE = 15
NEGATIVE_SETTINGS = ("avg10",)  # the 10-frame mean only (the file's size)
NEGATIVE_SIZES = (48, 80)  # side, per-angle px, drawn uniformly (inclusive)
NEGATIVE_MARGIN_PX = 6  # clearance from every marker's instance mask and box
NEGATIVE_SEED = 2026  # negatives of sample i of seed s: SeedSequence([NEGATIVE_SEED, s, i])


def view_fields(meta: dict) -> dict:
    """What :func:`detector.refine.view_from_sample_meta` reads from a ``meta.json`` (the
    camera's intrinsics, distortion and pose; the panel; the marker geometry)."""
    cam = meta["camera"]
    return {"camera": {k: cam[k] for k in ("K_per_angle", "distortion", "world_to_camera", "per_angle_width_px",
                                           "per_angle_height_px")},
            "scene": {"panel": meta["scene"]["panel"], "markers": {"geometry": meta["scene"]["markers"]["geometry"]}}}


def on_panel(view, meta: dict, x0: int, y0: int, size: int, margin_mm: float = 5.0) -> bool:
    """Whether the crop's corners and centre all see the panel's top face (its ray meets it
    inside ``size_mm`` less ``margin_mm``; a curved panel's chord is shorter than its arc,
    so this is conservative)."""
    w, h = meta["scene"]["panel"]["size_mm"]
    for u, v in ((0, 0), (1, 0), (0, 1), (1, 1), (0.5, 0.5)):
        hit = view.top_point(x0 + u * (size - 1), y0 + v * (size - 1))
        if hit is None or abs(hit[0][0]) > w / 2 - margin_mm or abs(hit[0][1]) > h / 2 - margin_mm:
            return False
    return True


def negative_origins(sample_dir: Path, meta: dict, saturated: np.ndarray, rng: np.random.Generator, count: int):
    """``count`` marker-free crops of one sample, ``[(x0, y0, size)]``: inside the frame, on
    the panel, ``NEGATIVE_MARGIN_PX`` clear of every marker's instance mask and box
    (``instances.png``, ``meta.json`` markers' ``bbox``), <= 5 % saturated in the 10 frames."""
    import cv2

    from detector.refine import view_from_sample_meta

    labels = cv2.imread(str(sample_dir / "instances.png"), cv2.IMREAD_UNCHANGED)
    taken = labels > 0
    for m in meta["markers"]:
        x, y, w, h = m["bbox"]
        taken[max(int(y), 0) : int(np.ceil(y + h)) + 1, max(int(x), 0) : int(np.ceil(x + w)) + 1] = True
    k = 2 * NEGATIVE_MARGIN_PX + 1
    taken = cv2.dilate(taken.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    view = view_from_sample_meta(meta, str(sample_dir / "meta.json"))
    height, width = taken.shape
    out = []
    for _ in range(200 * count):
        if len(out) == count:
            break
        size = int(rng.integers(NEGATIVE_SIZES[0], NEGATIVE_SIZES[1] + 1))
        x0, y0 = int(rng.integers(0, width - size + 1)), int(rng.integers(0, height - size + 1))
        window = (slice(y0, y0 + size), slice(x0, x0 + size))
        if taken[window].any() or saturated[window].mean() > 0.05 or not on_panel(view, meta, x0, y0, size):
            continue
        if any(abs(x0 - a) < size and abs(y0 - b) < size for a, b, _ in out):
            continue  # no two negatives of a sample overlap
        out.append((x0, y0, size))
    return out


def datasets(args) -> list[tuple]:
    """``[(name, folder, scene, seed, count, overrides)]`` of the chosen set."""
    if args.set == "heldout":
        return [(name, f"{name}-{seed}", REPO / scene, seed, count, sets) for name, scene, seed, count, sets in HELDOUT]
    return [("default", f"seed-{seed}", SCENE, seed, args.count, ("sensor.burst=10",)) for seed in args.seeds]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", choices=("development", "heldout"), default="development",
                    help="development: the default scene, --seeds/--count; heldout: the fixed HELDOUT renders, "
                         "with views and marker-free crops")
    ap.add_argument("--seeds", type=int, nargs="+", default=[5, 17])
    ap.add_argument("--count", type=int, default=6, help="samples per seed")
    ap.add_argument("--size", type=int, default=84, help="crop side, per-angle px")
    ap.add_argument("--work", type=Path, default=None, help="folder for the datasets (kept; default: temporary)")
    ap.add_argument("--out", type=Path, default=None,
                    help="default: tests/data/rendered_crosses.npz (development), rendered_crosses_heldout.npz")
    args = ap.parse_args()
    sys.path.insert(0, str(REPO))
    heldout = args.set == "heldout"
    if args.out is None:
        args.out = REPO / "tests" / "data" / ("rendered_crosses_heldout.npz" if heldout else "rendered_crosses.npz")
    dtype = np.float16 if heldout else np.float32

    tmp = None
    if args.work is None:
        tmp = tempfile.TemporaryDirectory(prefix="refiner-fixture-")
        work = Path(tmp.name)
    else:
        work = args.work
    work.mkdir(parents=True, exist_ok=True)
    columns: dict[str, list] = {}
    negatives: dict[str, list] = {}
    views: list[str] = []
    half = args.size // 2
    for group, folder, scene, seed, count, sets in datasets(args):
        dataset = work / folder
        generate(dataset, seed, count, scene, sets)
        coco = json.loads((dataset / "annotations.json").read_text())
        for image in sorted(coco["images"], key=lambda im: int(im["id"])):
            anns = [a for a in coco["annotations"] if a["image_id"] == image["id"] and a["category_id"] == 1]
            if not anns and not heldout:
                continue
            sample_dir = dataset / Path(image["file_name"]).parent
            images = sample_images(sample_dir)
            meta = json.loads((sample_dir / "meta.json").read_text())
            extra = {}
            if heldout:
                extra = {"group": group, "view": len(views)}
                views.append(json.dumps(view_fields(meta)))
            for a in anns:
                x, y, w, h = a["bbox"]
                x0, y0 = int(round(x + 0.5 * w)) - half, int(round(y + 0.5 * h)) - half
                row = {"seed": seed, "sample": int(image["id"]), "marker_id": int(a["marker_id"]), **extra,
                       "origin": (x0, y0), "box": (x - x0, y - y0, x + w - x0, y + h - y0),
                       "top": (a["keypoints"][0] - x0, a["keypoints"][1] - y0),
                       "base": (a["centre_base"][0] - x0, a["centre_base"][1] - y0)}
                for key in ("visible_fraction", "in_frame_fraction", "radial_position_mm", "distance_mm",
                            "incidence_deg", "light_incidence_deg", "rotation_deg"):
                    row[key] = float(a[key])
                for setting in ("clean", "single", "avg10"):
                    s0, dolp, sat = images[setting]
                    row[f"s0_{setting}"] = as_stored(crop(s0, x0, y0, args.size, np.nan), dtype)
                    row[f"dolp_{setting}"] = as_stored(crop(dolp, x0, y0, args.size, np.nan), dtype)
                    if setting != "clean":
                        row[f"sat_{setting}"] = crop(sat, x0, y0, args.size, False)
                std = images["std"]
                row["noise_s0"] = float(np.nanmedian(crop(std[0], x0, y0, args.size, np.nan)))
                row["noise_dolp"] = float(np.nanmedian(crop(std[1], x0, y0, args.size, np.nan)))
                for key, value in row.items():
                    columns.setdefault(key, []).append(value)
                print(f"{group} seed {seed} sample {image['id']} marker {a['marker_id']}: box {w:.0f}x{h:.0f} px, "
                      f"visible {row['visible_fraction']:.2f}, radial {row['radial_position_mm']:.0f} mm, "
                      f"saturated {row['sat_avg10'].mean():.3f}", flush=True)
            if heldout:
                rng = np.random.default_rng(np.random.SeedSequence([NEGATIVE_SEED, seed, int(image["id"])]))
                side = NEGATIVE_SIZES[1]
                for x0, y0, size in negative_origins(sample_dir, meta, images["avg10"][2], rng, NEGATIVES_PER_SAMPLE):
                    row = {"seed": seed, "sample": int(image["id"]), **extra, "origin": (x0, y0), "size": size}
                    for setting in NEGATIVE_SETTINGS:
                        s0, dolp, sat = images[setting]
                        for name, img in (("s0", s0), ("dolp", dolp)):
                            pad = np.full((side, side), np.nan, dtype)
                            pad[:size, :size] = as_stored(crop(img, x0, y0, size, np.nan), dtype)
                            row[f"{name}_{setting}"] = pad
                        if setting != "clean":
                            pad = np.zeros((side, side), bool)
                            pad[:size, :size] = crop(sat, x0, y0, size, False)
                            row[f"sat_{setting}"] = pad
                    for key, value in row.items():
                        negatives.setdefault(key, []).append(value)
                print(f"{group} seed {seed} sample {image['id']}: {len(negatives.get('seed', []))} marker-free crops "
                      "so far", flush=True)
    import importlib.metadata as md

    versions = {p: md.version(p) for p in ("moldsim", "mitsuba", "numpy") if _installed(p)}
    meta = {"command": " ".join([Path(sys.executable).name, *sys.argv]), "git_commit": git_commit(),
            "versions": versions, "demosaic": "bilinear", "units": {"s0": "DN, black level removed", "dolp": "1"}}
    if heldout:
        meta.update({"set": "heldout", "size": args.size, "dtype": "float16",
                     "datasets": [{"name": n, "scene": sc, "seed": sd, "count": c, "set": list(st)}
                                  for n, sc, sd, c, st in HELDOUT],
                     "negatives": {"per_sample": NEGATIVES_PER_SAMPLE, "sizes": NEGATIVE_SIZES,
                                   "margin_px": NEGATIVE_MARGIN_PX, "seed": NEGATIVE_SEED,
                                   "settings": NEGATIVE_SETTINGS}})
    else:
        meta.update({"seeds": args.seeds, "count": args.count, "size": args.size, "scene": "scenes/default.yaml",
                     "set": ["sensor.burst=10"]})
    arrays = {k: np.asarray(v) for k, v in columns.items()}
    arrays.update({f"neg_{k}": np.asarray(v) for k, v in negatives.items()})
    if heldout:
        arrays["views"] = np.asarray(views)
    arrays["meta"] = np.asarray(json.dumps(meta))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arrays)
    print(f"{len(columns['seed'])} markers, {len(negatives.get('seed', []))} marker-free crops -> {args.out} "
          f"({args.out.stat().st_size / 1e6:.2f} MB); {json.dumps(meta)}")
    if tmp is not None:
        tmp.cleanup()


def _installed(name: str) -> bool:
    import importlib.metadata as md

    try:
        md.version(name)
        return True
    except md.PackageNotFoundError:
        return False


if __name__ == "__main__":
    main()
