"""Real IMX250MZR captures through the capture reader: layout and AoLP convention.

Two independent checks of ``assets/cameras/bfs-u3-51s5p-c.yaml``'s mosaic layout under
the viewer-counter-clockwise AoLP convention of :mod:`moldsim.conventions`:

1. ``polarizer_IMX250MZR.png``: the four filters (the four high-DoLP regions, left to
   right, labelled 0, 45, 90, 135) read AoLPs 45 degrees apart in label order up to one
   shared offset, with the AoLP counted counter-clockwise *facing the source*
   (:func:`moldsim.conventions.aolp_facing_source_deg`, the sense of a polarizer's angle
   mark): AoLP_facing = label + c. In the image convention they run against the labels
   (AoLP = c' - label). This check fixes the layout up to a mirror, not the handedness.
2. ``carps_IMX250MZR.png``: light reflected by the pond is polarized perpendicular to
   its plane of incidence (Fresnel), so across the frame the AoLP is perpendicular to
   the direction towards the nadir's vanishing point, and DoLP falls towards the
   nadir. This fixes the handedness: the documented layout fits with the nadir below
   the image (the camera looks down at the pond); the mirrored layout fits worse and
   only with a "nadir" above the image.

3. The shipped fast detector (``assets/detector/fast_centrenet.pt``, docs/fast_detector.md)
   reports no marker at its recommended threshold on any of the four captures, which hold
   none; this runs wherever the captures are (CI included).
4. A trained Faster R-CNN (``runs/paper_h360/model.pt``, else ``runs/paper_h/model.pt``, from
   ``benchmarks/bench_paper_map.py``, or ``$MOLDSIM_DETECTOR_MODEL``) reports no marker (score >= 0.5) on any of the four
   captures. Skipped where no such model exists (a checkpoint is ~75 MB and is not shipped).

Run with ``-s`` to print the measured values (docs/detector.md quotes them).
"""

from __future__ import annotations

import dataclasses
import itertools
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.optimize import least_squares

from detector.camera import load_camera
from detector.capture import read_capture
from moldsim.conventions import aolp_deg, aolp_facing_source_deg

CAPTURES = Path(os.environ.get("MOLDSIM_REAL_CAPTURES")
                or Path(__file__).resolve().parents[2].parent / "shared" / "real-captures")
NAMES = ("polarizer", "camera", "fruits", "carps")
LABELS = np.array([0.0, 45.0, 90.0, 135.0])
MIRRORED = ((0, 45), (135, 90))  # the documented layout with 0 and 90 exchanged: AoLP -> 90 - AoLP


def _path(name: str) -> Path:
    p = CAPTURES / f"{name}_IMX250MZR.png"
    if not p.is_file():
        pytest.skip(f"real capture {p} not found (set MOLDSIM_REAL_CAPTURES to the folder holding it)")
    return p


def _camera(layout=None):
    cam = load_camera("bfs-u3-51s5p-c")
    return cam if layout is None else cam.model_copy(update={"mosaic_layout": layout})


def filter_aolps(s0, s1, s2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """AoLP and DoLP of the four largest high-DoLP regions, left to right, and their x."""
    b0, b1, b2 = (cv2.blur(a, (15, 15)) for a in (s0, s1, s2))
    high = (np.hypot(b1, b2) / np.maximum(b0, 1e-9) > 0.25).astype(np.uint8)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(high)
    biggest = np.argsort(stats[1:, cv2.CC_STAT_AREA])[::-1][:4] + 1
    biggest = sorted(biggest, key=lambda k: centroids[k][0])
    aolps, dolps = [], []
    for k in biggest:
        region = cv2.erode((labels == k).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
        aolps.append(float(aolp_deg(s1[region].sum(), s2[region].sum())))
        dolps.append(float(np.hypot(s1[region].sum(), s2[region].sum()) / s0[region].sum()))
    return np.array(aolps), np.array(dolps), np.array([centroids[k][0] for k in biggest])


def offset_fit(aolps, sign):
    """Best shared offset c of aolp = c + sign * label, and the residuals (degrees)."""
    c = np.rad2deg(np.angle(np.exp(2j * np.deg2rad(aolps - sign * LABELS)).mean())) / 2
    resid = (aolps - sign * LABELS - c + 90) % 180 - 90
    return c % 180, resid


def pond_blocks(capture, block=64):
    """The pond's reflecting blocks: centres (N, 2) per-angle px, AoLP (rad), DoLP, row."""
    s0, s1, s2 = capture.stokes()
    h, w = s0.shape
    dolp = np.hypot(s1, s2) / np.maximum(s0, 1e-9)
    pts, ang, wts, rows = [], [], [], []
    for by in range(0, h - block + 1, block):
        for bx in range(0, w - block + 1, block):
            sl = (slice(by, by + block), slice(bx, bx + block))
            m = dolp[sl] > 0.15  # reflecting water; the carps' bodies are weakly polarized
            if m.mean() < 0.5:
                continue
            S1, S2, S0 = s1[sl][m].sum(), s2[sl][m].sum(), s0[sl][m].sum()
            pts.append((bx + (block - 1) / 2, by + (block - 1) / 2))
            ang.append(0.5 * np.arctan2(S2, S1))
            wts.append(np.hypot(S1, S2) / S0)
            rows.append(by)
    return tuple(map(np.asarray, (pts, ang, wts, rows))) + ((h, w),)


def pond_fit(blocks, take=None):
    """Fit AoLP = perpendicular to (nadir vanishing point - pixel) + roll over the pond.

    ``take``: indices of the blocks to use (a bootstrap resample), default all.
    Returns (rms residual deg, (vx, vy) per-angle px, roll deg, DoLP of the top and bottom
    block rows).
    """
    pts, ang, wts, rows, (h, w) = blocks
    if take is not None:
        pts, ang, wts, rows = pts[take], ang[take], wts[take], rows[take]

    def residual(p):
        vx, vy, roll = p
        towards = np.arctan2(-(vy - pts[:, 1]), vx - pts[:, 0])  # viewer-CCW direction
        return 0.5 * np.sin(2 * (ang - towards - np.pi / 2 - roll)) * np.sqrt(wts)

    best = None
    for vy0 in (-3 * h, -1.5 * h, 2.5 * h, 4 * h):
        r = least_squares(residual, [w / 2, vy0, 0.0])
        rms = np.rad2deg(np.sqrt(np.mean(np.arcsin(np.clip(2 * residual(r.x) / np.sqrt(wts), -1, 1)) ** 2) / 4))
        if best is None or rms < best[0]:
            best = (rms, r.x)
    rms, (vx, vy, roll) = best
    top, bottom = wts[rows == rows.min()].mean(), wts[rows == rows.max()].mean()
    return rms, (vx, vy), (np.rad2deg(roll) + 90) % 180 - 90, (top, bottom)


@pytest.mark.parametrize("name", NAMES)
def test_real_captures_read_through_the_same_reader(name):
    cap = read_capture(_path(name))  # no camera given: the shipped camera of that size
    assert cap.camera.sensor == "Sony IMX250MZR" and cap.mosaic.shape == (2048, 2448) and cap.n_frames == 1
    s0, s1, s2 = cap.stokes()
    assert s0.shape == (1024, 1224) and np.isfinite(s0).all()
    raw = cv2.imread(str(_path(name)), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(cap.saturated, raw == 255)  # 8-bit: 255 DN is saturated


def _all_layouts():
    """The 24 ways to put the four polarizer angles on the 2x2 superpixel."""
    return [((a, b), (c, d)) for a, b, c, d in itertools.permutations((0, 45, 90, 135))]


def _same_up_to_offset_and_mirror(layout, reference) -> bool:
    """True when ``layout`` is ``reference`` with every angle mapped by t -> +-t + k*45:
    such layouts give the same AoLPs up to one shared offset and a sign, so the filter
    check cannot tell them apart (the pond check fixes the sign)."""
    a, r = np.ravel(layout), np.ravel(reference)
    return any(np.all((sign * r + k * 45 - a) % 180 == 0) for sign in (1, -1) for k in range(4))


def test_polarizer_filters_read_their_labels_45_degrees_apart():
    cap = read_capture(_path("polarizer"), _camera())
    aolps, dolps, xs = filter_aolps(*cap.stokes())
    c_rev, resid_rev = offset_fit(aolps, -1)
    print(f"\nfilters at x = {np.round(xs).astype(int).tolist()} per-angle px, labels {LABELS.tolist()}")
    print(f"AoLP (documented layout) = {np.round(aolps, 2).tolist()} deg, DoLP = {np.round(dolps, 3).tolist()}")
    print(f"AoLP = {c_rev:.2f} - label, residuals {np.round(resid_rev, 2).tolist()} deg")
    assert np.all(np.diff(xs) > 150) and np.all(dolps > 0.3)
    # the check: facing the source, the four read their labels + one shared offset
    c_face, resid_face = offset_fit(aolp_facing_source_deg(aolps), +1)
    print(f"AoLP facing the source = {np.round(aolp_facing_source_deg(aolps), 2).tolist()} deg = label + "
          f"{c_face:.2f}, residuals {np.round(resid_face, 2).tolist()} deg")
    # A wrong layout misreads filters by multiples of ~22.5-45 deg; the right one must read
    # them within half the smallest such step (11.25 deg), and so must only the 8 layouts
    # that no AoLP measurement can tell from it (shared offset, mirror).
    worst = {}
    for layout in _all_layouts():
        a = filter_aolps(*dataclasses.replace(cap, camera=_camera(layout)).stokes())[0]
        worst[layout] = min(np.max(np.abs(offset_fit(a, sign)[1])) for sign in (+1, -1))
    fits = {lay for lay, v in worst.items() if v < 11.25}
    print("worst filter residual, layouts that fit: "
          + ", ".join(f"{lay}: {worst[lay]:.1f}" for lay in sorted(fits))
          + f"; the best of the others {min(v for lay, v in worst.items() if lay not in fits):.1f} deg")
    assert fits == {lay for lay in _all_layouts() if _same_up_to_offset_and_mirror(lay, _camera().mosaic_layout)}
    assert np.max(np.abs(resid_face)) < 11.25
    assert np.max(np.abs(offset_fit(aolps, +1)[1])) > 22.5  # in the image convention they run against the labels
    # the documented bilinear demosaic agrees with the superpixel split
    aolps_bl = filter_aolps(*cap.stokes("bilinear"))[0]
    print(f"AoLP (bilinear demosaic) = {np.round(aolps_bl, 2).tolist()} deg")
    assert np.max(np.abs((aolps - aolps_bl + 90) % 180 - 90)) < 1.0


def test_pond_reflection_fixes_the_handedness(rng):
    """The documented layout fits the pond better than its mirror, by more than the fit's
    sampling uncertainty: a bootstrap over the pond's blocks (the same resample for both)."""
    cap = read_capture(_path("carps"), _camera())
    doc_blocks = pond_blocks(cap)
    mir_blocks = pond_blocks(dataclasses.replace(cap, camera=_camera(MIRRORED)))
    documented, mirrored = pond_fit(doc_blocks), pond_fit(mir_blocks)
    print(f"\npond, documented layout: rms {documented[0]:.2f} deg, nadir vanishing point "
          f"{np.round(documented[1]).tolist()} per-angle px, roll {documented[2]:.2f} deg, "
          f"DoLP top/bottom rows {documented[3][0]:.2f}/{documented[3][1]:.2f}")
    print(f"pond, mirrored layout:   rms {mirrored[0]:.2f} deg, vanishing point {np.round(mirrored[1]).tolist()}, "
          f"roll {mirrored[2]:.2f} deg")
    n = len(doc_blocks[0])
    assert len(mir_blocks[0]) == n  # the mirror changes AoLP only, not DoLP: the same blocks
    boot = []
    for _ in range(40):
        take = rng.integers(0, n, n)
        d, m = pond_fit(doc_blocks, take), pond_fit(mir_blocks, take)
        boot.append((m[0] - d[0], d[1][1], m[1][1], d[2]))
    gap, vy_doc, vy_mir, roll = np.array(boot).T
    gap_se = gap.std(ddof=1)
    print(f"bootstrap (40 resamples of {n} blocks): rms gap {mirrored[0] - documented[0]:.2f} +- {gap_se:.2f} deg, "
          f"documented vanishing point y {np.percentile(vy_doc, 5):.0f}..{np.percentile(vy_doc, 95):.0f}, "
          f"roll {roll.mean():.1f} +- {roll.std(ddof=1):.1f} deg")
    h = doc_blocks[-1][0]
    assert mirrored[0] - documented[0] > 3 * gap_se  # the mirror fits worse, beyond the sampling noise
    assert np.all(vy_doc > h)  # nadir below the image in every resample: the camera looks down
    assert np.all(vy_mir < 0)  # the mirrored fit needs a vanishing point above the image
    assert documented[3][0] > documented[3][1]  # DoLP falls towards the nadir
    # s-polarized (perpendicular to the plane of incidence), not p: the roll is nearer 0 than 90
    assert np.all(np.abs(roll) < 45)


def _trained_detector() -> Path:
    runs = Path(__file__).resolve().parents[2] / "runs"
    env = os.environ.get("MOLDSIM_DETECTOR_MODEL")
    candidates = [Path(env)] if env else [runs / "paper_h360" / "model.pt", runs / "paper_h" / "model.pt"]
    p = next((c for c in candidates if c.is_file()), candidates[0])
    if not p.is_file():
        pytest.skip(f"no trained detector at {p} (train one with benchmarks/bench_paper_map.py, "
                    "or set MOLDSIM_DETECTOR_MODEL)")
    return p


def test_the_shipped_fast_detector_reports_no_markers_on_the_real_captures():
    from detector.fast.pipeline import SHIPPED_WEIGHTS, FastDetector

    from detector.fast.prep import grid_factor

    # the shipped weights; every class at the lowest of the per-class recommended thresholds
    # for the captures' grid factor (3.45 um pixels: 4), stricter than each class's own
    det = FastDetector(SHIPPED_WEIGHTS, threads=1)
    threshold = min(det.thresholds_at(grid_factor(_camera().pixel_pitch_mm)).values())
    scored = {name: det.detect_capture(read_capture(_path(name), _camera()), refine=False, score_threshold=0.01)
              for name in NAMES}  # every peak, to print how close the highest came
    found = {n: [x for x in d if x["score"] >= threshold] for n, d in scored.items()}
    print("\n" + ", ".join(f"{n}: {len(d)} (highest score {max((x['score'] for x in scored[n]), default=0):.2f})"
                           for n, d in found.items()) + f" (threshold {threshold:.2f})")
    assert all(len(d) == 0 for d in found.values()), {n: [round(x["score"], 3) for x in d] for n, d in found.items()}


def test_a_trained_detector_reports_no_markers_on_the_real_captures():
    from detector.infer import detect_markers
    from detector.model import load_checkpoint

    model = load_checkpoint(_trained_detector())
    found = {name: detect_markers(model, _path(name), _camera()) for name in NAMES}  # score >= 0.5
    print("\n" + ", ".join(f"{n}: {len(d)}" for n, d in found.items()))
    assert all(len(d) == 0 for d in found.values()), {n: [round(x["score"], 3) for x in d] for n, d in found.items()}
