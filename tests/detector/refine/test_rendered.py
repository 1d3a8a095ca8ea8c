"""Both refiners on crosses rendered by the simulator (``tests/data/rendered_crosses.npz``,
made by ``scripts/make_refiner_fixture.py``: 42 crosses of 12 default-scene samples,
seeds 5 and 17, 41 fully visible; S0 and DoLP of the noise-free ``stokes.exr``, of one
frame and of the 10-frame mean, bilinear demosaic; saturated pixels passed as NaN).

What these crops hold, and what it means for the figures:

- S0: the bars are dark or bright lines 1-4 px wide on the twill weave, whose tows
  differ by up to ~10x in brightness; near the ring light's highlight the panel
  saturates (6 of the 41 markers are > 25 % saturated and rejected for it).
- DoLP: the bars are the camera-facing walls (the top face is dark), of unequal
  brightness per bar; in the frames also the demosaic's false DoLP on S0's edges (the
  bars' and the weave's).
- The reference is the top-face centre (the annotation keypoint). The wall a bar shows
  lies beside its top face on the base's side, so every estimate made from the walls is
  displaced from the top-face centre *along the top -> base direction*, by about 2x the
  top-to-base distance (noise-free DoLP; ~1.6x in the frames) - a property of the
  rendered images, not noise: across that direction the "model" DoLP error is 0.14-0.34 px.
  The error is therefore split into its part along the top -> base direction and its
  part across it (``perp``).

Measured (this checkout; ``OMP_NUM_THREADS=1 .venv/bin/pytest -s
tests/detector/refine/test_rendered.py`` prints the table), accepted of the 41 fully
visible markers, RMS error to the top-face centre / to the base centre / across the
top -> base direction, px; "before" is the refiners of commit c9646a5 on the same crops:

==============  ======  =====  ====================  ======  =====  ====================
image, frames   model   (bef.) model RMS top/base/⊥  hough   (bef.) hough RMS top/base/⊥
==============  ======  =====  ====================  ======  =====  ====================
S0 noise-free   11      0      0.96 / 0.56 / 0.44    6       5      0.40 / 0.33 / 0.11
S0 1 frame      9       0      1.25 / 0.80 / 0.22    2       1      0.53 / 0.46 / 0.28
S0 10 frames    8       0      1.03 / 0.72 / 0.21    2       1      0.47 / 0.66 / 0.34
DoLP noise-free 33      0      2.00 / 1.03 / 0.34    15      1      1.78 / 0.98 / 0.21
DoLP 1 frame    22      0      1.65 / 0.71 / 0.14    11      5      1.35 / 0.63 / 0.22
DoLP 10 frames  21      0      1.61 / 0.69 / 0.14    14      5      1.53 / 0.73 / 0.29
==============  ======  =====  ====================  ======  =====  ====================

(6 of the 41 are over 25 % saturated: 35 is the most any method can accept in the
frames.) The bounds below leave a margin of a few markers and ~20-40 % on the errors.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from detector.refine import HoughParams, ModelParams, refine_cross
from detector.testing.rendered_crosses import crop_pixels
from detector.testing.rendered_crosses import fully_visible

FIXTURE = Path(__file__).resolve().parents[2] / "data" / "rendered_crosses.npz"
SETTINGS = ("clean", "single", "avg10")
LABELS = {"clean": "noise-free", "single": "1 frame", "avg10": "10 frames"}


@pytest.fixture(scope="module")
def fixture():
    if not FIXTURE.is_file():
        pytest.skip(f"{FIXTURE} missing (scripts/make_refiner_fixture.py makes it)")
    with np.load(FIXTURE) as data:
        return {k: data[k] for k in data.files}




def run(data, method, image, setting, params=None):
    """Accepted count, markers, and the error vectors (to the top-face centre) of the
    accepted fits with their top -> base unit directions and top-to-base distances."""
    errors, directions, offsets, base_errors = [], [], [], []
    markers = fully_visible(data)
    for i in markers:
        fit = refine_cross(crop_pixels(data, image, setting, i), tuple(data["box"][i]), method=method, params=params)
        if not fit.accepted:
            continue
        top, base = data["top"][i], data["base"][i]
        shift = base - top
        errors.append((fit.x - top[0], fit.y - top[1]))
        base_errors.append((fit.x - base[0], fit.y - base[1]))
        offsets.append(float(np.hypot(*shift)))
        directions.append(shift / max(np.hypot(*shift), 1e-9))
    return {"accepted": len(errors), "markers": len(markers), "errors": np.array(errors).reshape(-1, 2),
            "base_errors": np.array(base_errors).reshape(-1, 2), "directions": np.array(directions).reshape(-1, 2),
            "offsets": np.array(offsets)}


def figures(result):
    """RMS of |error| to the top-face centre and to the base centre, RMS of the error's
    part across the top -> base direction, and the mean of its part along it over the
    top-to-base distance."""
    e, u = result["errors"], result["directions"]
    if len(e) == 0:
        return {"rms_top": math.nan, "rms_base": math.nan, "rms_perp": math.nan, "along_ratio": math.nan}
    along = (e * u).sum(axis=1)
    perp = u[:, 0] * e[:, 1] - u[:, 1] * e[:, 0]
    return {"rms_top": float(np.sqrt((e**2).sum(axis=1).mean())),
            "rms_base": float(np.sqrt((result["base_errors"] ** 2).sum(axis=1).mean())),
            "rms_perp": float(np.sqrt((perp**2).mean())),
            "along_ratio": float(np.mean(along / np.maximum(result["offsets"], 1e-9)))}


@pytest.fixture(scope="module")
def results(fixture):
    out = {}
    for method in ("model", "hough"):
        for image in ("s0", "dolp"):
            for setting in SETTINGS:
                out[method, image, setting] = run(fixture, method, image, setting)
    header = (f"{'image, frames':22} {'method':6} {'accepted':>9} {'RMS top':>8} {'RMS base':>9} {'RMS perp':>9} "
              f"{'along/|top-base|':>17}")
    lines = [header]
    for (method, image, setting), result in out.items():
        f = figures(result)
        lines.append(f"{image + ', ' + LABELS[setting]:22} {method:6} {result['accepted']:4d}/{result['markers']:<4d} "
                     f"{f['rms_top']:8.2f} {f['rms_base']:9.2f} {f['rms_perp']:9.2f} {f['along_ratio']:17.2f}")
    print("\nrendered crosses (fully visible), errors in px:\n" + "\n".join(lines))
    return out


# (method, image, setting): smallest accepted count, largest RMS to the top-face centre,
# largest RMS across the top -> base direction
BOUNDS = {
    ("model", "dolp", "clean"): (28, 2.4, 0.5),
    ("model", "dolp", "single"): (17, 2.1, 0.25),
    ("model", "dolp", "avg10"): (17, 2.1, 0.25),
    ("model", "s0", "clean"): (8, 1.3, 0.6),
    ("model", "s0", "single"): (6, 1.6, 0.8),
    ("model", "s0", "avg10"): (5, 1.4, 0.8),
    ("hough", "dolp", "clean"): (11, 2.2, 0.8),
    ("hough", "dolp", "single"): (8, 1.8, 0.7),
    ("hough", "dolp", "avg10"): (10, 1.9, 0.7),
    ("hough", "s0", "clean"): (4, 0.6, 0.4),
    ("hough", "s0", "single"): (1, 1.0, 0.6),
    ("hough", "s0", "avg10"): (1, 1.0, 0.6),
}


@pytest.mark.parametrize("key", sorted(BOUNDS), ids=lambda k: "-".join(k))
def test_acceptance_and_error_on_rendered_crosses(results, key):
    min_accepted, max_rms_top, max_rms_perp = BOUNDS[key]
    result = results[key]
    f = figures(result)
    assert result["markers"] == 41
    assert result["accepted"] >= min_accepted, (key, result["accepted"])
    assert f["rms_top"] <= max_rms_top, (key, f)
    assert f["rms_perp"] <= max_rms_perp, (key, f)


def test_dolp_estimates_sit_beyond_the_base_along_the_top_to_base_direction(results):
    # The walls' displacement is geometry, the same for every marker: the "model" DoLP
    # error runs along top -> base (about 2x the top-to-base distance noise-free, 1.6x
    # in the frames; measured 2.09 and 1.67), and is small across it (0.14-0.34 px)
    for setting, (lo, hi) in {"clean": (1.6, 2.4), "avg10": (1.2, 2.1)}.items():
        f = figures(results["model", "dolp", setting])
        assert lo <= f["along_ratio"] <= hi, (setting, f)
        assert f["rms_perp"] < 0.5 * f["rms_top"], (setting, f)


def test_the_texture_tolerant_paths_are_what_accepts_rendered_crosses(fixture, results):
    # without them (the refiners as they were) next to nothing is accepted
    plain = {"model": ModelParams(texture_tolerant=False), "hough": HoughParams(texture_tolerant=False)}
    for method, image, setting, before_max in (("model", "dolp", "clean", 2), ("model", "dolp", "avg10", 2),
                                               ("hough", "dolp", "clean", 3)):
        before = run(fixture, method, image, setting, plain[method])["accepted"]
        after = results[method, image, setting]["accepted"]
        print(f"{method} {image} {LABELS[setting]}: {before} accepted before, {after} with the texture-tolerant path")
        assert before <= before_max < after


def test_saturated_pixels_as_nan_are_tolerated_up_to_a_quarter_of_the_crop(fixture):
    # a marker with 5 % of its crop saturated is refined (it was rejected at > 5 % NaN);
    # one that is mostly saturated is rejected for it
    data = fixture
    saturated = np.array([data["sat_avg10"][i].mean() for i in range(len(data["seed"]))])
    some = int(np.flatnonzero((saturated > 0.03) & (saturated < 0.2))[0])
    fit = refine_cross(crop_pixels(data, "dolp", "avg10", some), tuple(data["box"][some]))
    assert fit.reason != "too many non-finite pixels"
    most = int(np.flatnonzero(saturated > 0.8)[0])
    fit = refine_cross(crop_pixels(data, "s0", "avg10", most), tuple(data["box"][most]))
    assert not fit.accepted and fit.reason == "too many non-finite pixels"


def test_numba_and_numpy_backends_agree_on_rendered_crosses(fixture):
    from detector.refine import model

    if model.kernels("auto") is None:
        pytest.skip("numba is not installed")
    fast, reference = ModelParams(backend="numba"), ModelParams(backend="numpy")
    compared = 0
    for image, setting in (("dolp", "clean"), ("dolp", "avg10"), ("s0", "avg10")):
        for i in range(0, 42, 6):
            pixels, box = crop_pixels(fixture, image, setting, i), tuple(fixture["box"][i])
            a, b = refine_cross(pixels, box, params=fast), refine_cross(pixels, box, params=reference)
            assert (a.accepted, a.reason, a.profile) == (b.accepted, b.reason, b.profile)
            if b.accepted:
                compared += 1
                assert abs(a.x - b.x) <= 1e-9 * max(1.0, abs(b.x)) and abs(a.y - b.y) <= 1e-9 * max(1.0, abs(b.y))
            for key, value in b.quality.items():
                if math.isfinite(value):
                    assert abs(a.quality[key] - value) <= 1e-9 * max(1.0, abs(value)), key
    assert compared >= 5
