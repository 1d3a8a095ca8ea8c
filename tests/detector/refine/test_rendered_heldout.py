"""The refiners on the HELD-OUT rendered crosses (``tests/data/rendered_crosses_heldout.npz``,
made by ``scripts/make_refiner_fixture.py --set heldout``): nothing was tuned on them.

The development set (``rendered_crosses.npz``, default scene, seeds 5 and 17) chose the
texture-tolerant thresholds and is tested in ``refine/test_rendered.py``; this set is other
seeds and other scenes: the default scene on a curved panel (radius 1200 mm, seed 101), the
default scene with the weave at 40 degrees (seed 202), and ``scenes/paper.yaml`` at half
resolution (seed 303); 4, 3 and 3 samples, 10-frame bursts. Per marker the crop holds S0 and
DoLP of the noise-free ``stokes.exr``, of frame 0 and of the 10-frame mean (bilinear
demosaic, float16; saturated pixels passed as NaN), and the sample's view, rebuilt here with
the library (:func:`detector.refine.view_for_capture` on the stored ``meta.json`` fields,
``crop_origin`` the crop's place in the frame). Marker-free crops of the same renders
(48-80 px, clear of every instance mask and box, on the panel; their 10-frame S0 and DoLP)
make the false-acceptance set.

Three ways, on the fully visible markers: ``model`` with the view (the relief fit: the
default when a view is given), ``model`` without it (``ModelParams(relief="off")``: the 2-D
cross) and ``hough``. The table printed (``pytest -s``) gives per image and way the markers
accepted, the median, the largest and the RMS |error to the top-face centre| (px; the RMS
is the development table's figure in docs/refiner.md).

Bounds (``BOUNDS``) are regression bounds set from one measured run (the relief rows re-measured
once after the move-along-p and box-centre rules of 287f60c and b293f3e, which were chosen
on development renders, not here) with a margin from the
sampling uncertainty of the figure, not from the measured value: with ``k`` of ``n``
markers accepted, the smallest accepted count is ``k - 2 sqrt(k (1 - k / n))`` rounded down
(two binomial standard deviations); the largest median error is the upper end of the
distribution-free ~95 % confidence interval of the median, the order statistic of rank
``ceil(m / 2 + sqrt(m))`` of the ``m`` accepted errors (``median_upper`` below; no
median bound below 5 accepted, where that is the largest error itself). The default run covers DoLP, noise-free and 10-frame mean; the S0
and single-frame rows and the false acceptance with the view are ``@pytest.mark.slow``.

What it found (docs/refiner.md, "Held-out rendered markers"): with the view the relief fit
is far closer to the top-face centre on noise-free DoLP, and not in the frames or in S0;
those two comparisons are ``xfail(strict=True)``, so they turn into failures (and the mark
must go) when the refiner gets there.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from detector.refine import ModelParams, refine_cross, view_for_capture
from detector.testing.rendered_crosses import crop_pixels
from detector.testing.rendered_crosses import fully_visible

FIXTURE = Path(__file__).resolve().parents[2] / "data" / "rendered_crosses_heldout.npz"
LABELS = {"clean": "noise-free", "single": "1 frame", "avg10": "10 frames"}
WAYS = ("relief, view", "2-D", "hough")


@pytest.fixture(scope="module")
def fixture():
    if not FIXTURE.is_file():
        pytest.skip(f"{FIXTURE} missing (scripts/make_refiner_fixture.py --set heldout makes it)")
    with np.load(FIXTURE) as data:
        return {k: data[k] for k in data.files}


@pytest.fixture(scope="module")
def view_files(fixture, tmp_path_factory):
    """Each source sample's stored view fields as a file, as a capture's view file."""
    folder = tmp_path_factory.mktemp("heldout-views")
    files = []
    for i, text in enumerate(fixture["views"]):
        path = folder / f"view-{i}.json"
        path.write_text(str(text))
        files.append(path)
    return files


def crop_view(data, files, i, prefix=""):
    """The view of crop ``i`` in crop pixels: the sample's view with its principal point
    moved by the crop's origin (per-angle px; ``crop_origin`` is in sensor px)."""
    x0, y0 = (int(v) for v in data[f"{prefix}origin"][i])
    path = files[int(data[f"{prefix}view"][i])]
    return view_for_capture(path, view_file=path, crop_origin=(2 * x0, 2 * y0))




def fit(data, files, way, image, setting, i, prefix=""):
    pixels = crop_pixels(data, image, setting, i, prefix)
    if prefix:
        box = (0, 0, pixels.shape[1] - 1, pixels.shape[0] - 1)
    else:
        box = tuple(float(v) for v in data["box"][i])
    if way == "relief, view":
        return refine_cross(pixels, box, view=crop_view(data, files, i, prefix))
    if way == "2-D":
        return refine_cross(pixels, box, params=ModelParams(relief="off"))
    return refine_cross(pixels, box, method="hough")


def run(data, files, image, setting):
    """Per way: the |error to the top-face centre| of every fully visible marker (NaN where
    rejected)."""
    out = {}
    for way in WAYS:
        errors = []
        for i in fully_visible(data):
            f = fit(data, files, way, image, setting, i)
            top = data["top"][i]
            errors.append(math.hypot(f.x - top[0], f.y - top[1]) if f.accepted else math.nan)
        out[way] = np.array(errors)
    return out


def median_upper(errors):
    """Upper end of the distribution-free ~95 % confidence interval of the median of
    ``errors`` (finite ones): the order statistic of rank ceil(m/2 + sqrt(m)), 1-based;
    NaN (no bound) for fewer than 5 errors, where it is the largest error itself."""
    e = np.sort(errors[np.isfinite(errors)])
    if e.size < 5:
        return math.nan
    return float(e[min(math.ceil(e.size / 2 + math.sqrt(e.size)), e.size) - 1])


def min_count(k, n):
    return max(math.floor(k - 2.0 * math.sqrt(k * (1.0 - k / n))), 0) if n else 0


def table(results):
    lines = [f"{'image, frames':22} {'way':13} {'accepted':>9} {'median':>7} {'max':>6} {'RMS':>6}   bounds rule: "
             f"{'min acc.':>8} {'median <=':>9}"]
    for (image, setting), ways in results.items():
        for way, e in ways.items():
            ok = e[np.isfinite(e)]
            med, big, rms = ((float(np.median(ok)), float(ok.max()), float(np.sqrt(np.mean(ok**2)))) if ok.size
                             else (math.nan,) * 3)
            lines.append(f"{image + ', ' + LABELS[setting]:22} {way:13} {ok.size:4d}/{e.size:<4d} {med:7.2f} {big:6.2f}"
                         f" {rms:6.2f}   {'':13} {min_count(ok.size, e.size):8d} {median_upper(e):9.2f}")
    return "\n".join(lines)


@pytest.fixture(scope="module")
def results(fixture, view_files):
    """``results(pairs)``: :func:`run` of each ``(image, setting)`` (each computed once per
    module), printed as a table."""
    cache = {}

    def get(pairs):
        for pair in pairs:
            if pair not in cache:
                cache[pair] = run(fixture, view_files, *pair)
        out = {pair: cache[pair] for pair in pairs}
        print("\nheld-out rendered crosses (fully visible), |error to the top-face centre|, px:\n" + table(out))
        return out

    return get


DEFAULT = (("dolp", "clean"), ("dolp", "avg10"))
SLOW = (("s0", "clean"), ("s0", "single"), ("s0", "avg10"), ("dolp", "single"))

# (image, setting, way): smallest accepted count, largest median |error to the top| (px;
# None: no median bound), by the rule of the module docstring from the run recorded in
# docs/refiner.md (commit 54c9e47's fixture; measured count and median after each)
BOUNDS = {
    ("dolp", "clean", "relief, view"): (24, 0.11),  # 28/31, median 0.06
    ("dolp", "clean", "2-D"): (18, 2.01),  # 23/31, median 1.94
    ("dolp", "clean", "hough"): (1, 2.28),  # 6/31, median 1.88
    ("dolp", "avg10", "relief, view"): (4, 1.28),  # 10/31, median 0.35 (at 842a009: 14/31, 0.83)
    ("dolp", "avg10", "2-D"): (12, 1.73),  # 18/31, median 1.43
    ("dolp", "avg10", "hough"): (13, 1.41),  # 19/31, median 1.27
    ("s0", "clean", "relief, view"): (0, None),  # 0/31 (at 842a009: 3/31, median 2.20)
    ("s0", "clean", "2-D"): (0, 1.74),  # 5/31, median 1.51
    ("s0", "clean", "hough"): (0, None),  # 1/31, median 1.44
    ("s0", "single", "relief, view"): (0, None),  # 3/31, median 1.09 (at 842a009: 7/31, 1.84)
    ("s0", "single", "2-D"): (5, 1.04),  # 11/31, median 0.36
    ("s0", "single", "hough"): (0, None),  # 1/31, median 0.42
    ("s0", "avg10", "relief, view"): (0, None),  # 2/31, median 1.15 (at 842a009: 8/31, 1.84)
    ("s0", "avg10", "2-D"): (5, 1.06),  # 11/31, median 0.36
    ("s0", "avg10", "hough"): (0, None),  # 1/31, median 0.57
    ("dolp", "single", "relief, view"): (4, 3.75),  # 10/31, median 0.33 (at 842a009: 13/31, 0.63)
    ("dolp", "single", "2-D"): (11, 1.75),  # 17/31, median 1.43
    ("dolp", "single", "hough"): (11, 1.50),  # 17/31, median 1.26
}


def check_bounds(results):
    for (image, setting), ways in results.items():
        assert ways["2-D"].size == 31  # the fully visible markers of the fixture
        for way, e in ways.items():
            least, median_max = BOUNDS[image, setting, way]
            ok = e[np.isfinite(e)]
            assert ok.size >= least, ((image, setting, way), ok.size)
            if median_max is not None:
                assert float(np.median(ok)) <= median_max, ((image, setting, way), float(np.median(ok)))


def relief_closer_than_2d(results):
    """Over the markers both ways accept: how many the relief fit with the view puts closer
    to the top-face centre than the 2-D fit, of how many, and the two medians."""
    closer, both, relief, flat = 0, 0, [], []
    for ways in results.values():
        a, b = ways["relief, view"], ways["2-D"]
        m = np.isfinite(a) & np.isfinite(b)
        closer += int((a[m] < b[m]).sum())
        both += int(m.sum())
        relief += list(a[m])
        flat += list(b[m])
    print(f"relief with the view closer to the top-face centre than the 2-D fit on {closer} of {both} markers both "
          f"accept; their median |error| {np.median(relief):.2f} vs {np.median(flat):.2f} px")
    return closer, both, float(np.median(relief)), float(np.median(flat))


def assert_relief_closer(results):
    # a sign test: were the relief fit no closer, ``closer`` would be ~ Binomial(both, 1/2);
    # demand more than 3 sigma above its mean, and a smaller median error
    closer, both, relief, flat = relief_closer_than_2d(results)
    assert both >= 10, both
    assert closer > both / 2 + 3 * math.sqrt(both) / 2, (closer, both)
    assert relief < flat, (relief, flat)


def test_the_views_rebuilt_from_the_fixture_predict_each_markers_top_to_base_vector(fixture, view_files):
    # the stored camera/panel fields and the crop origin give the view in crop pixels: its
    # projected height vector at the top-face centre is the annotation's top - base
    for i in range(len(fixture["seed"])):
        view = crop_view(fixture, view_files, i)
        top, base = fixture["top"][i], fixture["base"][i]
        p = view.height_vector(*top)
        assert np.hypot(*(p - (top - base))) < 0.02, (i, p, top - base)


def test_relief_fit_with_the_view_is_closer_than_the_2d_fit_on_noise_free_dolp(results):
    # measured: 23 of the 23 both accept, median 0.06 vs 1.94 px
    assert_relief_closer(results((("dolp", "clean"),)))


@pytest.mark.xfail(strict=True, reason="held-out finding (docs/refiner.md): in the frames the relief fit with "
                   "the view is closer on 5 of the 6 markers both accept (median 0.19 vs 1.25 px; at "
                   "842a009: 5 of 10, 0.94 vs 1.36)")
def test_relief_fit_with_the_view_is_closer_than_the_2d_fit_on_dolp_10_frames(results):
    assert_relief_closer(results((("dolp", "avg10"),)))


def test_regression_bounds_dolp_noise_free_and_10_frames(results):
    check_bounds(results(DEFAULT))


@pytest.mark.slow
def test_regression_bounds_s0_and_single_frame(results):
    check_bounds(results(SLOW))


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="held-out finding (docs/refiner.md): on S0 and single frames the relief "
                   "fit with the view is closer on 9 of the 10 markers both accept (median 0.80 vs 1.37 px; "
                   "at 842a009: 10 of 26)")
def test_relief_fit_with_the_view_is_closer_than_the_2d_fit_on_s0_and_single_frames(results):
    assert_relief_closer(results(SLOW))


def false_acceptance(data, files, ways):
    """Accepted marker-free crops (their 10-frame S0 and DoLP), per (way, image)."""
    n = len(data["neg_seed"])
    counts = {(way, image): sum(fit(data, files, way, image, "avg10", i, prefix="neg_").accepted for i in range(n))
              for way in ways for image in ("s0", "dolp")}
    print(f"\nmarker-free rendered crops accepted (10 frames, of {n} each): " +
          ", ".join(f"{way} {image} {c}" for (way, image), c in counts.items()))
    return n, counts


def test_false_acceptance_on_marker_free_rendered_crops_without_the_view(fixture, view_files):
    # model without the view (the 2-D cross): at most 1 % of the 2 n fits (S0 and DoLP
    # together) accepted; hough's count is printed
    n, counts = false_acceptance(fixture, view_files, ("2-D", "hough"))
    assert n >= 100
    assert counts["2-D", "s0"] + counts["2-D", "dolp"] <= 0.01 * 2 * n, counts


@pytest.mark.slow
def test_false_acceptance_on_marker_free_rendered_crops_with_the_view(fixture, view_files):
    # with the view every crop whose 2-D fit fails on a "rescuable" reason (reduced chi2,
    # ...) gets relief fits from up to six starts: 0.3-0.8 s per crop, hence slow
    n, counts = false_acceptance(fixture, view_files, ("relief, view",))
    assert counts["relief, view", "s0"] + counts["relief, view", "dolp"] <= 0.01 * 2 * n, counts
