"""``moldsim refine`` end to end on a sample folder with a cross drawn at a known centre."""

import json
import subprocess
import sys

import cv2
import numpy as np

from detector.testing.synthetic import draw_cross


def _sample_folder(tmp_path, centre, rng):
    h, w = 96, 128  # per-angle frame
    img = draw_cross((h, w), centre, (20.0, 110.0), bar_width=3.0, arm_length=30.0, blur_sigma=1.0,
                     contrast=800.0, background=300.0, rng=rng, noise_sigma=5.0)
    mosaic = np.zeros((2 * h, 2 * w), np.uint16)
    for r in range(2):
        for c in range(2):  # unpolarized: every polarizer reads S0/2
            mosaic[r::2, c::2] = np.clip(np.rint(img / 2), 0, 4095).astype(np.uint16)
    d = tmp_path / "samples" / "000000"
    d.mkdir(parents=True)
    cv2.imwrite(str(d / "raw.png"), mosaic)
    meta = {"camera": {"width_px": 2 * w, "height_px": 2 * h, "bit_depth": 12, "mosaic_layout": [[90, 45], [135, 0]],
                       "pixel_pitch_mm": 0.00345}, "sensor": {"black_level_dn": 0, "burst": 1}}
    (d / "meta.json").write_text(json.dumps(meta))
    return d


def test_refine_cli_finds_the_centre(tmp_path, rng):
    centre = (61.37, 47.81)
    d = _sample_folder(tmp_path, centre, rng)
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps([{"bbox": [centre[0] - 26, centre[1] - 26, 52, 52]}]))
    out = tmp_path / "fits.json"
    r = subprocess.run([sys.executable, "-m", "moldsim.cli", "refine", str(d), "--boxes", str(boxes), "--image", "s0",
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    fits = json.loads(out.read_text())
    fit = fits["fits"][0] if isinstance(fits, dict) else fits[0]
    assert fit["accepted"]
    assert abs(fit["x"] - centre[0]) < 0.1 and abs(fit["y"] - centre[1]) < 0.1
    assert json.loads((tmp_path / "fits.run_args.json").read_text())[-1]["command"] == "refine"


def test_refine_cli_bad_boxes_is_one_line(tmp_path, rng):
    d = _sample_folder(tmp_path, (60.0, 48.0), rng)
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps([{"bbox": [1, 2, 3]}]))
    r = subprocess.run([sys.executable, "-m", "moldsim.cli", "refine", str(d), "--boxes", str(boxes),
                        "--out", str(tmp_path / "f.json")], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert str(boxes) in r.stderr and "[0].bbox" in r.stderr and r.stderr.strip().count("\n") == 0


def _relief_sample_folder(tmp_path):
    """A sample folder holding a relief cross drawn as a straight-down pinhole camera sees
    it off-axis (p from similar triangles, ``view.height_vector``), its meta.json recording
    that camera and panel: ``(folder, top-face centre, view)``."""
    from detector.refine.view import MarkerDims, MarkerView
    from detector.testing.synthetic_relief import draw_relief_cross

    f_px, distance, cx, cy = 1811.6, 550.0, -400.0, -300.0  # the crop is a corner of a frame: p ~ (1.3, 1.0) px
    dims = MarkerDims()
    K = [[f_px, 0, cx], [0, f_px, cy], [0, 0, 1.0]]
    w2c = [[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, distance], [0, 0, 0, 1]]
    view = MarkerView(np.array(K), np.zeros(5), np.array(w2c), None, dims)
    centre = np.array([60.3, 48.6])
    (g0, _), p = view.bar_geometry(*centre, [0.3, 0.3 + np.pi / 2]), view.height_vector(*centre)
    scale = g0.width / dims.bar_width_mm
    img = draw_relief_cross((96, 128), centre, (0.3 * 180 / np.pi, 0.3 * 180 / np.pi + 90), bar_width=g0.width,
                            arm_length=dims.size_mm / 2 * scale, draft=g0.draft, height_vector=p, blur_sigma=0.5,
                            background=1500.0, wall_levels=(-900.0, -500.0, -700.0, -400.0))
    d = _sample_folder(tmp_path, centre, np.random.default_rng(0))
    mosaic = np.zeros((192, 256), np.uint16)
    for r in range(2):
        for c in range(2):
            mosaic[r::2, c::2] = np.clip(np.rint(img / 2), 0, 4095).astype(np.uint16)
    cv2.imwrite(str(d / "raw.png"), mosaic)
    meta = json.loads((d / "meta.json").read_text())
    meta["camera"].update(K_per_angle=K, world_to_camera=w2c,
                          distortion={"k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "k3": 0.0})
    meta["scene"] = {"panel": {"curvature_radius_mm": None}, "markers": {"geometry": {
        "size_mm": dims.size_mm, "bar_width_mm": dims.bar_width_mm, "height_mm": dims.height_mm,
        "draft_deg": dims.draft_deg}}}
    (d / "meta.json").write_text(json.dumps(meta))
    return d, centre, view


def test_refine_cli_uses_the_samples_view_for_the_top_face_centre(tmp_path):
    """A relief cross drawn as a straight-down pinhole camera sees it off-axis (p from
    similar triangles, ``view.height_vector``), in a sample folder whose meta.json records
    that camera and panel: ``moldsim refine`` with the view (its default) gives exactly the
    fit of ``refine_cross`` with the sample's view, and lands at least 5x closer to the
    top-face centre than with ``--no-view``, whose 2-D cross sits on the visible wall
    (> 1 px away). The relief fit's own accuracy is tested in refine/test_relief.py."""
    d, centre, _ = _relief_sample_folder(tmp_path)
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps([{"bbox": [centre[0] - 40, centre[1] - 40, 80, 80]}]))
    errors = {}
    for flag in ("--view", "--no-view"):
        out = tmp_path / f"fits{flag}.json"
        r = subprocess.run([sys.executable, "-m", "moldsim.cli", "refine", str(d), "--boxes", str(boxes), "--image",
                            "s0", flag, "--out", str(out)], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        doc = json.loads(out.read_text())
        assert json.loads(out.with_suffix(".run_args.json").read_text())[-1]["args"]["view"] is (flag == "--view")
        fit = doc["fits"][0]
        assert fit["accepted"], fit["reason"]
        errors[flag] = float(np.hypot(fit["x"] - centre[0], fit["y"] - centre[1]))
    assert errors["--no-view"] > 1.0 and errors["--view"] < errors["--no-view"] / 5, errors
    from detector.capture import read_capture
    from detector.refine import refine_cross, view_for_capture

    from detector.demosaic import REFINE_DEMOSAIC

    s0 = read_capture(d).stokes(REFINE_DEMOSAIC)[0]
    api = refine_cross(s0, (centre[0] - 40, centre[1] - 40, centre[0] + 40, centre[1] + 40), view=view_for_capture(d))
    cli = json.loads((tmp_path / "fits--view.json").read_text())["fits"][0]
    assert (cli["x"], cli["y"]) == (api.x, api.y)


def test_refine_cli_refines_dolp_demosaiced_bilinearly(tmp_path, rng):
    """``moldsim refine`` gives the refiner the bilinear demosaic (every angle on the
    superpixel centres, :data:`detector.demosaic.REFINE_DEMOSAIC`), as ``score`` does: with
    the superpixel split each angle sits +-0.25 px off and its false polarization at S0's
    edges would be fitted as walls. A cross polarized at 0 deg on an unpolarized panel: the
    CLI's fit is the API's on the bilinear DoLP, and not the one on the split's."""
    from detector.capture import read_capture
    from detector.demosaic import mosaic_from_angles
    from detector.polarimetry import image_by_name
    from detector.refine import refine_cross

    centre = (61.37, 47.81)
    d = _sample_folder(tmp_path, centre, rng)
    s0 = draw_cross((96, 128), centre, (20.0, 110.0), bar_width=3.0, arm_length=30.0, blur_sigma=1.0,
                    contrast=1200.0, background=1500.0, rng=rng, noise_sigma=5.0)
    dolp = 0.3 * np.clip((s0 - 1500.0) / 1200.0, 0.0, 1.0)
    per = {a: s0 / 2 * (1 + dolp * np.cos(np.radians(2 * a))) for a in (0, 45, 90, 135)}
    layout = json.loads((d / "meta.json").read_text())["camera"]["mosaic_layout"]
    cv2.imwrite(str(d / "raw.png"), np.clip(np.rint(mosaic_from_angles(per, layout)), 0, 4095).astype(np.uint16))
    box = (centre[0] - 26, centre[1] - 26, centre[0] + 26, centre[1] + 26)
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps([{"bbox": [box[0], box[1], 52, 52]}]))
    out = tmp_path / "fits.json"
    r = subprocess.run([sys.executable, "-m", "moldsim.cli", "refine", str(d), "--boxes", str(boxes), "--image", "dolp",
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    cli = json.loads(out.read_text())["fits"][0]
    fits = {m: refine_cross(image_by_name(*read_capture(d).stokes(m), "dolp"), box) for m in ("bilinear", "superpixel")}
    assert cli["accepted"] and fits["bilinear"].accepted
    assert (cli["x"], cli["y"]) == (fits["bilinear"].x, fits["bilinear"].y)
    assert (cli["x"], cli["y"]) != (fits["superpixel"].x, fits["superpixel"].y)


def test_refine_cli_refines_the_mosaic_with_the_view(tmp_path):
    """``--image mosaic``: the fits of :func:`detector.refine.mosaic.refine_crosses_mosaic`
    on the capture's raw mosaic with its view (and so the default ``--image auto`` with the
    sample's view; without it, DoLP); with ``--method hough`` or without a view, a one-line
    error and no output file."""
    from detector.capture import read_capture
    from detector.refine import view_for_capture
    from detector.refine.mosaic import refine_crosses_mosaic

    d, centre, _ = _relief_sample_folder(tmp_path)
    box = [centre[0] - 40, centre[1] - 40, 80, 80]
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps([{"bbox": box}]))
    out = tmp_path / "fits.json"
    base = [sys.executable, "-m", "moldsim.cli", "refine", str(d), "--boxes", str(boxes), "--image", "mosaic", "--out"]
    r = subprocess.run(base + [str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    cli = json.loads(out.read_text())["fits"][0]
    raw = read_capture(d)
    api = refine_crosses_mosaic(raw.mosaic, raw.layout, [(box[0], box[1], box[0] + 80, box[1] + 80)],
                                view_for_capture(d), saturated=raw.saturated)[0]
    assert cli["accepted"] == api.accepted and cli["reason"] == api.reason
    if api.accepted:
        assert (cli["x"], cli["y"]) == (api.x, api.y)
    # the default, --image auto: the same fits on the mosaic with the sample's view, DoLP without it
    auto = [a for a in base if a not in ("--image", "mosaic")]
    for extra, refined_on in (([], "mosaic"), (["--no-view"], "dolp")):
        out_auto = tmp_path / f"auto{len(extra)}.json"
        r = subprocess.run(auto + [str(out_auto)] + extra, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        run = json.loads(out_auto.with_suffix(".run_args.json").read_text())[-1]["args"]
        assert (run["image"], run["refined_on"]) == ("auto", refined_on)
        if refined_on == "mosaic":
            assert json.loads(out_auto.read_text())["fits"][0] == cli
    for extra, message in ((["--method", "hough"], "only --method model"), (["--no-view"], "needs the capture's view")):
        bad = tmp_path / f"bad{extra[-1]}.json"
        r = subprocess.run(base + [str(bad)] + extra, capture_output=True, text=True)
        assert r.returncode != 0 and message in r.stderr and "Traceback" not in r.stderr
        assert r.stderr.strip().count("\n") == 0 and not bad.exists()


def test_the_faster_rcnn_paths_mosaic_centres_are_the_mosaic_fits(tmp_path):
    """``detector.infer.refined_centre("mosaic")`` (``moldsim detect --image mosaic`` with a
    Faster R-CNN model): each box's centre is :func:`refine_crosses_mosaic`'s on the
    capture's raw mosaic with its view; ``"auto"`` is that with the view, DoLP without."""
    from detector.capture import read_capture
    from detector.infer import refined_centre
    from detector.refine import view_for_capture
    from detector.refine.mosaic import refine_crosses_mosaic

    d, centre, _ = _relief_sample_folder(tmp_path)
    boxes = np.array([[centre[0] - 40, centre[1] - 40, centre[0] + 40, centre[1] + 40]])
    raw = read_capture(d)
    got = refined_centre("mosaic")(boxes, raw)
    fit = refine_crosses_mosaic(raw.mosaic, raw.layout, boxes, view_for_capture(d), saturated=raw.saturated)[0]
    np.testing.assert_array_equal(got, [[fit.x, fit.y]])
    # "auto" (detect's default): the mosaic with the sample's view, DoLP without it
    np.testing.assert_array_equal(refined_centre("auto")(boxes, raw), got)
    np.testing.assert_array_equal(refined_centre("auto", use_view=False)(boxes, raw),
                                  refined_centre("dolp", use_view=False)(boxes, raw))



def _panel_capture(tmp_path, rng):
    """A capture of five relief crosses on a panel facing the camera (drawn at the view's
    p, widths and draft; unpolarized) and a view file with the camera's intrinsics but no
    pose: ``(capture folder, view file, boxes [x, y, w, h], top-face centres, true view)``."""
    import yaml

    from detector.refine.view import MarkerDims, MarkerView
    from detector.testing.synthetic_relief import draw_relief_cross

    dims, (h, w) = MarkerDims(), (750, 1024)
    K = [[1811.6, 0, 511.5], [0, 1811.6, 374.5], [0, 0, 1.0]]
    w2c = [[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 550.0], [0, 0, 0, 1]]
    view = MarkerView(np.array(K), np.zeros(5), np.array(w2c), None, dims)
    img = np.full((h, w), 1500.0)
    truth, boxes = [], []
    for k, (u, v) in enumerate([(110.0, 100.0), (900.0, 120.0), (520.0, 380.0), (130.0, 640.0), (880.0, 650.0)]):
        centre = np.array([u, v]) + rng.uniform(-0.5, 0.5, 2)
        phi = np.radians(15.0 + 13 * k)
        (g, _) = view.bar_geometry(*centre, [-phi, -phi - np.pi / 2])
        ox, oy = int(centre[0]) - 40, int(centre[1]) - 40
        img[oy:oy + 81, ox:ox + 81] = draw_relief_cross(
            (81, 81), centre - (ox, oy), (np.degrees(phi), np.degrees(phi) + 90), g.width,
            dims.size_mm / 2 * g.width / dims.bar_width_mm, g.draft, view.height_vector(*centre), 0.15, 1500.0,
            rng.uniform(-900.0, -400.0, 4))
        truth.append(centre)
        boxes.append([ox + 3, oy + 3, 75, 75])
    img += rng.normal(0.0, 10.0, img.shape)
    d = tmp_path / "capture"
    d.mkdir()
    mosaic = np.zeros((2 * h, 2 * w), np.uint16)
    for r in range(2):
        for c in range(2):  # unpolarized: every polarizer reads S0/2
            mosaic[r::2, c::2] = np.clip(np.rint(img / 2), 0, 4095).astype(np.uint16)
    cv2.imwrite(str(d / "raw.png"), mosaic)
    (d / "meta.json").write_text(json.dumps({"camera": {"width_px": 2 * w, "height_px": 2 * h, "bit_depth": 12,
                                                        "mosaic_layout": [[90, 45], [135, 0]], "pixel_pitch_mm": 0.00345},
                                             "sensor": {"black_level_dn": 0, "burst": 1}}))
    cam = tmp_path / "camera.yaml"
    cam.write_text(yaml.safe_dump({
        "camera": {"K_per_angle": K, "distortion": {"k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "k3": 0.0}},
        "scene": {"panel": {"curvature_radius_mm": None}, "markers": {"geometry": {
            "size_mm": dims.size_mm, "bar_width_mm": dims.bar_width_mm, "height_mm": dims.height_mm,
            "draft_deg": dims.draft_deg}}}}))
    return d, cam, boxes, truth, view


def test_refine_cli_with_intrinsics_alone_fits_the_panels_pose(tmp_path, rng):
    """``moldsim refine --view-file`` with the camera's intrinsics but no pose fits the
    panel's pose to the markers' sizes on S0 (``detector.refine.height_field.resolve_view``)
    and meets issue 10's goal for the top-face centres (median <= 0.1 px, max <= 0.3 px),
    where ``--no-view``'s 2-D cross sits on the visible walls (the off-axis ones > 0.5 px
    away)."""
    d, cam, boxes, truth, _ = _panel_capture(tmp_path, rng)
    (tmp_path / "boxes.json").write_text(json.dumps([{"bbox": b} for b in boxes]))
    errors = {}
    for flags in (["--view-file", str(cam)], ["--no-view"]):
        out = tmp_path / f"fits{flags[0]}.json"
        r = subprocess.run([sys.executable, "-m", "moldsim.cli", "refine", str(d), "--boxes", str(tmp_path / "boxes.json"),
                            "--image", "s0", *flags, "--out", str(out)], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        fits = json.loads(out.read_text())["fits"]
        assert all(f["accepted"] for f in fits), [f["reason"] for f in fits]
        errors[flags[0]] = [float(np.hypot(f["x"] - c[0], f["y"] - c[1])) for f, c in zip(fits, truth)]
    with_k = errors["--view-file"]
    assert np.median(with_k) <= 0.1 and max(with_k) <= 0.3, with_k
    assert min(e for e, c in zip(errors["--no-view"], truth) if np.hypot(*(c - (511.5, 374.5))) > 300) > 0.5, errors


def test_the_fast_detector_makes_intrinsics_a_view_from_its_crosses(tmp_path, rng):
    """The fast detector's refinement given intrinsics alone fits the panel to its cross
    boxes on the frame's S0 (dots left out): the view it makes predicts each marker's p as
    the true view does, to 0.1 px (a third of issue 10's 0.3 px goal for p), and with no
    cross there is no view."""
    from detector.capture import read_capture
    from detector.fast.pipeline import FastDetector
    from detector.refine import view_for_capture

    d, cam, boxes, truth, view = _panel_capture(tmp_path, rng)
    raw = read_capture(d)
    intrinsics = view_for_capture(d, cam)
    xyxy = np.array([[x, y, x + w, y + h] for x, y, w, h in boxes] + [[300.0, 300.0, 310.0, 310.0]])
    names = ["cross"] * len(boxes) + ["dot"]
    made = FastDetector._panel_view(raw.mosaic, raw.layout, 0.0, intrinsics, xyxy, names)
    for c in truth:
        assert np.hypot(*(made.height_vector(*c) - view.height_vector(*c))) <= 0.1
    assert FastDetector._panel_view(raw.mosaic, raw.layout, 0.0, intrinsics, xyxy[-1:], names[-1:]) is None
