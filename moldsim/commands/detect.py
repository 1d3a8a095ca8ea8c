"""``moldsim detect``: run a detector (the shipped fast one by default) on captures; COCO results JSON."""

from __future__ import annotations

import click

from detector.names import REFINE_IMAGES
from moldsim.commands import options


def _split_model(model_path, captures):
    """``(model, captures)``: the old form ``detect MODEL.pt CAPTURE...`` still works."""
    from pathlib import Path

    if model_path is None and len(captures) > 1 and Path(captures[0]).suffix == ".pt" and Path(captures[0]).is_file():
        return captures[0], captures[1:]
    return model_path, captures


@click.command("detect")
@click.argument("captures", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--model", "model_path", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Detector weights: a fast detector (`moldsim train-fast`) or a Faster R-CNN model.pt "
                   "(`moldsim train`). Default: the shipped fast detector, assets/detector/fast_centrenet.pt.")
@options.camera()
@click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True,
              help="Detections JSON (COCO results: image_id, category_id, bbox [x,y,w,h] per-angle px, score, "
                   "keypoints [x,y,v]); the arguments go to OUT with the suffix .run_args.json.")
@click.option("--score-threshold", type=click.FloatRange(0, 1), default=None,
              help="Minimum score kept (0-1), for every class. Default: the fast detector's recommended "
                   "thresholds, one per class (chosen on its validation split, stored in its weights), 0.05 "
                   "for a Faster R-CNN model.")
@click.option("--refine/--no-refine", default=True, show_default=True,
              help="Refine each box's centre with the accurate refiner (else the keypoint is the box centre).")
@options.image(param="refine_image", choices=("auto",) + REFINE_IMAGES, default="auto",
               note="The fast detector: dolp, s0 or mosaic (the relief fit on the raw mosaic's own pixels: "
                    "--method model, with the view); auto: mosaic where the capture carries its full view "
                    "(camera and panel pose) and --method is model, else dolp (either detector). The "
                    "mosaic fit is the more accurate and the slower: seconds a cross at full resolution, where "
                    "dolp takes ~0.1 s.")
@options.method(param="refine_method")
@click.option("--recentre-dots/--no-recentre-dots", default=None,
              help="Fast detector: move each dot's box onto the dot's top face in the full-resolution S0 where "
                   "the per-angle image is at least 4x finer than the network's grid of 8 sensor pixels "
                   "(docs/fast_detector.md); the dot's keypoint is that point. Default: the weights' own choice "
                   "(made on their validation data; the shipped weights: off).")
@options.dot_box_partner()
@click.option("--fit-dots/--no-fit-dots", default=True, show_default=True,
              help="Fast detector, with a view and --method model: fit each dot's top-face centre (the projected "
                   "disc and its visible wall on the full-resolution DoLP, S0 with --image s0; frames at least 2x "
                   "finer than the network's grid) as its keypoint; --no-fit-dots keeps the box centre.")
@click.option("--refine-threads", type=click.IntRange(min=1), default=1, show_default=True,
              help="Fast detector: crosses refined at once (threads; the same results whatever the number). "
                   "2 on a dedicated 2-core machine roughly halves the refinement's time.")
@options.view()
@options.view_file()
@options.tta()
def command(captures, model_path, camera_path, out_path, score_threshold, refine, refine_image, refine_method,
            recentre_dots, dot_box_partner, no_dot_box_partner, fit_dots, refine_threads, use_view, view_file,
            tta):
    """Detect markers in CAPTURE files/folders (raw mosaics, burst folders, sample folders).

    Without --model the shipped fast detector runs (docs/fast_detector.md). Coordinates
    are per-angle pixels, integer = pixel centre. The keypoint is the refined centre
    (v = 2), or the box centre with v = 0 where the refiner rejected the marker (or with
    --no-refine, v = 2); the fast detector says why it rejected one ("reason"). With a view
    the fast detector fits dots too (top-face centre; the box becomes the fitted outline's,
    the network's kept as "network_bbox"; --no-fit-dots: box centres). Pixels at the
    camera's maximum DN (in any frame of a burst) are left out of the refinement, as
    `moldsim score` leaves them (on the raw mosaic a mostly clipped box's fit is started
    from the clipped images and fits the unclipped walls; on DoLP or S0 it is rejected,
    saying so). The old form
    `moldsim detect MODEL.pt CAPTURE...` still works.
    """
    import json
    from pathlib import Path

    from moldsim.errors import ConfigError
    from moldsim.fsio import check_out_file, write_text_atomic

    model_path, captures = _split_model(model_path, captures)
    if refine and refine_image == "mosaic" and (refine_method != "model" or not use_view):
        raise ConfigError("--image mosaic: refined by --method model with the view only")
    check_out_file(out_path)  # before the model is loaded and run
    from detector.capture import read_capture
    from detector.fast.net import is_fast_checkpoint
    from detector.fast.pipeline import SHIPPED_WEIGHTS
    from moldsim.dataset_format import dataset_image_id
    from moldsim.provenance import record_run

    model_file = Path(model_path) if model_path is not None else SHIPPED_WEIGHTS
    fast = model_path is None or is_fast_checkpoint(model_file)
    if fast:
        from detector.fast.pipeline import FastDetector

        if tta:
            raise ConfigError("--tta: only for a Faster R-CNN model (the fast detector has no TTA)")
        if refine and refine_image not in ("auto", "dolp", "s0", "mosaic"):
            raise ConfigError(f"--image: the fast detector refines on dolp, s0 or mosaic, got {refine_image!r}")
        det = FastDetector(model_file, score_threshold, recentre_dots=recentre_dots, refine_threads=refine_threads,
                           dot_box_partner=options.partner_choice(dot_box_partner, no_dot_box_partner),
                           fit_dots=fit_dots)
        meta, threshold = det.meta, (dict(det.thresholds) if score_threshold is None else score_threshold)
        if score_threshold is None and det.thresholds_by_grid:
            threshold = {"default": threshold, "by_grid_factor": {str(f): t for f, t in det.thresholds_by_grid.items()}}
    else:
        from detector.infer import box_centre, detect_capture, refined_centre
        from detector.model import load_checkpoint

        if dot_box_partner is not None or no_dot_box_partner:
            raise ConfigError("--dot-box-partner/--no-dot-box-partner: only for a fast detector")

        model, meta = load_checkpoint(model_file)
        threshold = 0.05 if score_threshold is None else score_threshold
        centre_fn = refined_centre(refine_image, refine_method, use_view=use_view,
                                   view_file=view_file) if refine else box_centre
    from detector.refine import resolve_refine_image, view_for_capture

    results, per_capture = [], []
    for k, cap_path in enumerate(captures):
        image_id = dataset_image_id(cap_path)
        image_id = k + 1 if image_id is None else image_id
        capture = read_capture(cap_path, camera_path)
        view = None  # the capture's view: the model refiner's, and what --image auto follows
        if refine and use_view and refine_method == "model":
            view = view_for_capture(capture.source, view_file, capture.crop_origin)
        image = resolve_refine_image(refine_image, refine_method, view)  # the run's record: both detectors resolve it
        if fast:
            dets = det.detect_capture(capture, image_id, refine, refine_image, refine_method, view)
        else:
            dets = detect_capture(model, meta, capture, image_id, threshold, centre_fn, tta=tta)
        results.extend(dets)
        per_capture.append({"capture": str(cap_path), "image_id": image_id, "detections": len(dets),
                            "refine_image": image if refine else None})
        click.echo(f"{cap_path}: {len(dets)} detection(s)")
    out = Path(out_path)
    write_text_atomic(out, json.dumps(results, indent=1))
    args = {"model": str(model_file), "captures": [str(c) for c in captures], "camera": camera_path,
            "score_threshold": threshold, "out": str(out), "refine": refine, "refine_image": refine_image,
            "refine_method": refine_method, "recentre_dots": det.recentre_dots if fast else None,
            "dot_box_partner": str(det.partner_path) if fast and det.partner_path is not None else None,
            "fit_dots": fit_dots if fast else None,
            "refine_threads": refine_threads, "view": use_view, "view_file": view_file, "tta": tta}
    record_run(out, "detect", args, folder=False, fast=fast,
               model_meta={k: v for k, v in meta.items() if k != "train_args"}, per_capture=per_capture)
