"""``moldsim score``: refined centres against exact ground truth; report with plots and HTML."""

from __future__ import annotations

from pathlib import Path

import click

from detector.names import REFINE_IMAGES, SINGLE_IMAGES
from moldsim.commands import options


def parse_frames(values) -> list[int | None]:
    """``("1", "all")`` -> ``[1, None]``; MoldsimError for anything else."""
    from moldsim.errors import MoldsimError

    out = []
    for v in values:
        if str(v).lower() == "all":
            out.append(None)
        elif str(v).isdigit() and int(v) >= 1:
            out.append(int(v))
        else:
            raise MoldsimError(f"--frames {v}: expected a frame count >= 1 or 'all'")
    return out


def headline(summary: dict) -> str:
    """One line of the figures a user looks at first."""

    def f(key, digits=3):
        v = summary.get(key)
        return "n/a" if v is None or v != v else f"{v:.{digits}f}"

    return (f"{summary['n_markers']} marker(s) x run(s): accurate-centre rate {f('detection_rate')} "
            f"(|e| <= {summary['tolerance_px']:g} px), accepted {f('accepted_rate')}, bias ({f('bias_x')}, "
            f"{f('bias_y')}) px, RMS {f('rms')} px, median {f('median')} px, p95 {f('p95')} px, "
            f"CRLB RMS {f('crlb_rms')} px, mAP50 {f('map50')}, FP/image {f('false_positives_per_image', 2)}")


@click.command("score")
@click.argument("dataset", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.argument("detections", required=False, type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Report folder: summary.json, breakdowns.json, markers.csv, breakdown_*.csv, plots/, report.html.")
@options.image(multiple=True, param="images", choices=REFINE_IMAGES,
               note="Refine the boxes (DETECTIONS', or the ground-truth boxes when DETECTIONS is omitted) on this "
                    "image first; repeatable; mosaic = the relief fit on the raw mosaic's own pixels (model "
                    "method with the sample's view only; no CRLB). The refined detections are written to "
                    "OUT/detections.json.")
@options.deprecated_alias("--refine", "--image", "images", multiple=True, type=click.Choice(list(SINGLE_IMAGES)))
@options.method(multiple=True, param="methods", note="For --image; repeatable; default: model.")
@click.option("--frames", "frames", multiple=True, metavar="N|all",
              help="Burst frames averaged for --image (raw.png = frame 0, burst/000.png = 1, ...); repeatable; "
                   "default: all.")
@options.box_margin()
@options.tolerance()
@click.option("--reference", type=click.Choice(["top", "base"]), default="top", show_default=True,
              help="Ground-truth centre: the top-face centre (the annotation keypoint) or the base-plane centre.")
@click.option("--min-iou", type=click.FloatRange(0, 1), default=0.5, show_default=True,
              help="Smallest box IoU of a detection/ground-truth match.")
@click.option("--score-threshold", type=click.FloatRange(0, 1), default=0.5, show_default=True,
              help="Detections below this score are ignored for matching, rates and false positives "
                   "(mAP50 uses all).")
@click.option("--min-visible", type=click.FloatRange(0, 1), default=0.5, show_default=True,
              help="Markers with a smaller visible fraction of the top face are ignored (neither misses nor "
                   "false positives).")
@click.option("--image-type", default=None, help="Label for detections that do not say which image was refined.")
@click.option("--score-rejected", is_flag=True,
              help="Diagnostic: also score rejected fits' candidate centres as if accepted.")
@options.no_crlb()
@options.view(note="With --image.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="With --image: samples refined at once, each in its own process (the results are the same "
                   "whatever the number; 1: in this process).")
@options.no_progress()
def command(dataset, detections, out, images, methods, frames, box_margin, tolerance, reference, min_iou,
            score_threshold, min_visible, image_type, score_rejected, no_crlb, use_view, workers, no_progress):
    """Score the centres in DETECTIONS (COCO results JSON) against DATASET's ground truth.

    Keypoints are the refined centres in per-angle px (x right, y down, integer = pixel
    centre; v = 0 when the refiner rejected the marker). Without DETECTIONS, --image
    runs the refiner on the ground-truth boxes (the paper's Table 3 protocol). See
    docs/validation.md for every metric and file.
    """
    import json

    from moldsim.errors import MoldsimError
    from moldsim.fsio import check_out_folder, staged_folder
    from moldsim.provenance import record_run
    from validation.groundtruth import load_annotations, load_detections
    from validation.report import write_report
    from validation.score import ScoreConfig, score

    check_out_folder(out)  # before any work
    coco = load_annotations(dataset)
    dets = load_detections(detections) if detections is not None else None
    if images and set(images) == {"mosaic"} and "model" not in (methods or ("model",)):
        raise MoldsimError("--image mosaic: only --method model refines the mosaic")
    if dets is None and not images:
        raise MoldsimError(f"{dataset}: no DETECTIONS file given: pass one, or --image IMAGE to refine the "
                           "ground-truth boxes")
    with staged_folder(out) as stage:  # the report's files appear only once all of them are written
        if images:
            from validation.refine_dataset import refine_dataset

            dets = refine_dataset(dataset, images, methods or ("model",), parse_frames(frames or ("all",)),
                                  detections=dets, box_margin_px=box_margin, with_crlb=not no_crlb,
                                  progress=not no_progress, use_view=use_view, workers=workers)
            (stage / "detections.json").write_text(json.dumps(dets))
        try:
            config = ScoreConfig(tolerance_px=tolerance, reference=reference, min_iou=min_iou,
                                 score_threshold=score_threshold, min_visible=min_visible, image_type=image_type,
                                 score_rejected=score_rejected)
            result = score(coco, dets, config)
        except ValueError as exc:
            raise MoldsimError(f"{detections or out / 'detections.json'}: {exc}") from None
        page = out / write_report(result, stage, title=f"moldsim score — {dataset}").relative_to(stage)
    record_run(out, "score", {"dataset": str(dataset), "detections": str(detections) if detections else None,
                              "image": list(images), "methods": list(methods), "frames": list(frames),
                              "box_margin_px": box_margin, "tolerance_px": tolerance, "reference": reference,
                              "view": use_view,
                              "min_iou": min_iou, "score_threshold": score_threshold, "min_visible": min_visible,
                              "image_type": image_type, "score_rejected": score_rejected, "crlb": not no_crlb})
    click.echo(headline(result.summary))
    click.echo(f"report: {page}  (summary: {out / 'summary.json'})")
