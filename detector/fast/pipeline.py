"""The fast detector end to end: a raw mosaic in memory -> boxes -> refined centres.

Stages (each timed by :meth:`FastDetector.detect_mosaic`): ``polarimetry`` (the network
input, :func:`detector.fast.prep.network_input`), ``network`` (the forward pass and
decoding), ``dots`` (each dot's box fused with a partner network's where the weights name one,
:func:`detector.fast.dots.fuse_dot_boxes`; or, for weights that ask for it and where the
per-angle image is at least ``MIN_GRID_FACTOR`` = 4 times finer than the network's grid,
moved onto its top face in the full-resolution S0, :func:`detector.fast.dots.recentre_dot`),
``refine`` (per cross, ``refine_threads`` at once: the full-resolution DoLP inside its box,
:func:`detector.fast.prep.crop_image`, then :func:`detector.refine.refine_cross`; or, for
``"mosaic"``, the box's raw mosaic, :func:`detector.refine.mosaic.refine_cross_mosaic`).
Dots: where the view gives their ellipses (a camera and panel pose, or the pose fitted to
the crosses) and the frame is at least ``DOT_FIT_MIN_GRID_FACTOR`` = 2 times finer than the
network's grid, their top-face centre fitted on the full-resolution DoLP
(:func:`detector.refine.dot.refine_dot`; S0 with ``refine_image="s0"``), else their box centre.

Results are COCO results dicts, as :mod:`detector.infer`'s: ``image_id, category_id,
bbox [x, y, w, h], score, keypoints [x, y, v]`` with ``v = 2`` for a refined centre (or
an unfitted dot's box centre) and ``v = 0`` (box centre) where the refiner rejected the
marker, with its ``reason``; an accepted dot fit's ``bbox`` is its fitted outline's, the
network's box beside it as ``network_bbox``.

Convention: pixels
    Boxes and keypoints in the per-angle frame of :mod:`moldsim.conventions` (integer =
    pixel centre); a crop's results are shifted by its origin.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from detector.fast.dots import DOT_FIT_MIN_GRID_FACTOR, MIN_GRID_FACTOR
from detector.fast.prep import crop_image, crop_mosaic, grid_factor, grid_to_per_angle, network_input
from moldsim.paths import assets_dir

#: The shipped weights (docs/fast_detector.md; provenance in the JSON beside them).
SHIPPED_WEIGHTS = assets_dir() / "detector" / "fast_centrenet.pt"
#: Per-angle pixels added round a box before refining (the refiner wants some background).
REFINE_MARGIN_PX = 4.0


def _per_angle_crop(mosaic, layout, box, image: str, black_level: float, saturated_crop):
    """``(crop, (ox, oy), local box)``: ``image`` (a per-angle image name) round ``box`` with
    :data:`REFINE_MARGIN_PX`, NaN where ``saturated_crop`` (the box's crop of the mosaic's
    clipped pixels, or None) marks a superpixel (missing, as ``moldsim score``'s), and the box
    in the crop's coordinates."""
    from detector.demosaic import REFINE_DEMOSAIC, saturated_as_nan

    crop, (ox, oy) = crop_image(mosaic, layout, box, image, black_level, REFINE_MARGIN_PX, REFINE_DEMOSAIC)
    return saturated_as_nan(crop, saturated_crop), (ox, oy), (box[0] - ox, box[1] - oy, box[2] - ox, box[3] - oy)


class FastDetector:
    """A loaded fast detector (:func:`detector.fast.net.load_fast`).

    Parameters
    ----------
    path : weights file; None = :data:`SHIPPED_WEIGHTS`.
    score_threshold : one threshold for every class; None = the checkpoint's recommended
        ones (chosen on validation: one per class where the checkpoint has them,
        ``meta["class_score_thresholds"]``, else its single ``score_threshold``; and, where
        it has them, one per class for a frame's grid factor,
        ``meta["class_score_thresholds_by_grid"]``, :meth:`thresholds_at`).
    threads : torch intra-op threads (None: leave torch's setting).
    recentre_dots : move each dot's box onto its top face at full per-angle resolution
        where that is at least ``MIN_GRID_FACTOR`` times finer than the grid
        (:mod:`detector.fast.dots`); False: the network's boxes as they are; None (the
        default): the weights' own choice, ``meta["recentre_dots"]`` (chosen on validation
        with them; True for weights that do not say).
    dot_box_partner : weights of a second network whose dot boxes are fused with this one's
        (:func:`detector.fast.dots.fuse_dot_boxes`; its scores decide nothing); False: none;
        None (the default): the weights' own, ``meta["dot_box_partner"]`` (a path relative to
        the weights' folder), if any.
    fit_dots : fit each dot's top-face centre where refining with a view
        (:func:`detector.refine.dot.refine_dot`, frames of grid factor >= 2); False: dots keep
        their box centre.
    refine_threads : crosses refined at once (threads; the refiner's compiled kernels
        release the GIL): 1 = one after the other. The results do not depend on it.

    Attributes: ``thresholds`` ``{class name: threshold}`` in use (where no grid factor has
    its own); ``thresholds_by_grid`` ``{grid factor: {class name: threshold}}`` (empty with
    ``score_threshold`` given); ``score_threshold`` the lowest of them all (what the decoder
    keeps before the per-class cut).
    """

    def __init__(self, path: str | Path | None = None, score_threshold: float | None = None,
                 threads: int | None = None, recentre_dots: bool | None = None, refine_threads: int = 1,
                 dot_box_partner: str | Path | bool | None = None, fit_dots: bool = True):
        import torch

        from detector.fast.net import load_fast

        if int(refine_threads) < 1:
            raise ValueError(f"refine_threads must be >= 1, got {refine_threads}")
        self.path = Path(path) if path is not None else SHIPPED_WEIGHTS
        self.refine_threads = int(refine_threads)
        self.net, self.meta = load_fast(self.path)
        self.recentre_dots = bool(self.meta.get("recentre_dots", True) if recentre_dots is None else recentre_dots)
        self.fit_dots = bool(fit_dots)
        self.partner_path = self._partner_path(dot_box_partner)
        self.partner = None if self.partner_path is None else FastDetector(self.partner_path, dot_box_partner=False)
        if self.partner is not None and "dot" not in self.partner.class_names:
            from moldsim.errors import ConfigError

            raise ConfigError(f"{self.partner_path}: dot box partner has no 'dot' class")
        if threads is not None:
            torch.set_num_threads(int(threads))
        self.class_names = list(self.meta["class_names"])
        self.category_ids = [int(c) for c in self.meta["category_ids"]]
        per = self.meta.get("class_score_thresholds") if score_threshold is None else None
        single = float(self.meta["score_threshold"] if score_threshold is None else score_threshold)
        self.thresholds = {n: float(per[n]) if per else single for n in self.class_names}
        by_grid = self.meta.get("class_score_thresholds_by_grid") if score_threshold is None else None
        self.thresholds_by_grid = {int(f): {n: float(t[n]) for n in self.class_names}
                                   for f, t in (by_grid or {}).items()}
        self.score_threshold = min([*self.thresholds.values(),
                                    *(t for cut in self.thresholds_by_grid.values() for t in cut.values())])

    def _partner_path(self, given) -> Path | None:
        if given is False:
            return None
        if given is None or given is True:
            own = self.meta.get("dot_box_partner")
            if given is True and not own:
                from moldsim.errors import ConfigError

                raise ConfigError(f"{self.path}: dot_box_partner: these weights name none")
            return None if not own else (self.path.parent / own)
        return Path(given)

    def thresholds_at(self, grid_factor: int | None = None) -> dict:
        """``{class name: threshold}`` for a frame of ``grid_factor``
        (:func:`detector.fast.prep.grid_factor`): its own where the checkpoint has them,
        else :attr:`thresholds`."""
        return self.thresholds_by_grid.get(None if grid_factor is None else int(grid_factor), self.thresholds)

    def thresholds_by_category(self, grid_factor: int | None = None) -> dict:
        """``{category_id: threshold}`` at ``grid_factor`` (:meth:`thresholds_at`; for
        :func:`detector.fast.metrics.operating_point`)."""
        cut = self.thresholds_at(grid_factor)
        return {c: cut[n] for n, c in zip(self.class_names, self.category_ids)}

    def boxes(self, x: np.ndarray, score_threshold: float | None = None, grid_factor: int | None = None):
        """Network + decoding on an input ``(2, h, w)`` -> boxes (N, 4) xyxy input px,
        scores (N,), labels (N,) 1-based; without ``score_threshold``, each class cut at
        its threshold for ``grid_factor`` (:meth:`thresholds_at`)."""
        import torch

        from detector.fast.net import decode, pad_to

        thr = self.score_threshold if score_threshold is None else float(score_threshold)
        with torch.inference_mode():
            heat, box = self.net(torch.from_numpy(pad_to(x))[None])
        boxes, scores, labels = decode(heat[0], box[0], thr, stride=self.net.stride)
        if score_threshold is None:  # each class at its own threshold
            cut = self.thresholds_at(grid_factor)
            own = np.array([cut[n] for n in self.class_names])
            keep = scores >= own[labels - 1]
            boxes, scores, labels = boxes[keep], scores[keep], labels[keep]
        return boxes, scores, labels

    def detect_mosaic(self, mosaic: np.ndarray, layout, pixel_pitch_mm: float, black_level: float = 0.0,
                      refine: bool = True, refine_image: str = "dolp", method: str = "model", view=None,
                      image_id: int = 1, score_threshold: float | None = None, timings: dict | None = None,
                      saturated: np.ndarray | None = None, refine_min_score: float = 0.0):
        """Markers of one raw mosaic.

        Parameters
        ----------
        mosaic : (H, W) raw DoFP mosaic (uint8/uint16 as the camera delivers it, or float).
        layout : the camera's mosaic layout; pixel_pitch_mm : its pixel pitch (sets the
            grid factor, :func:`detector.fast.prep.grid_factor`); black_level : DN.
        refine : refine each cross's centre (else the box centre, v = 2).
        refine_image : "dolp", "s0", "mosaic" or "auto" (:func:`detector.refine.resolve_refine_image`:
            the mosaic with a full view); method : "model" or "hough" (:mod:`detector.refine`).
        view : optional :class:`detector.refine.view.MarkerView` of the full frame, or its
            :class:`~detector.refine.view.CameraIntrinsics` alone (the panel's pose is then
            fitted to the detected crosses on S0).
        timings : if a dict, seconds per stage are added to it.
        saturated : (H, W) bool, the mosaic's pixels at the camera's maximum DN (in any frame
            of a burst), or None: the refiners leave them out (the mosaic fit its raw pixels,
            the per-angle images their superpixels, as ``moldsim score`` does).
        refine_min_score : detections scored below this are not refined (their box and its
            centre, ``v = 2``): with a low ``score_threshold`` for mAP, only those an
            operating point keeps cost a fit (``moldsim evaluate --fit-dots``).

        Returns
        -------
        list of COCO result dicts (module docstring).
        """
        from detector.refine import resolve_refine_image

        refine_image = resolve_refine_image(refine_image, method, view)  # before a pose is fitted, as the CLI's
        t0 = time.perf_counter()
        f = grid_factor(pixel_pitch_mm)
        x = network_input(mosaic, layout, f, black_level)
        t1 = time.perf_counter()
        boxes, scores, labels = self.boxes(x, score_threshold, f)
        names = [self.class_names[int(lab) - 1] for lab in labels]
        t2 = time.perf_counter()
        if self.partner is not None:
            from detector.fast.dots import fuse_dot_boxes

            boxes = fuse_dot_boxes(self.partner, x, boxes, np.array([n == "dot" for n in names], dtype=bool))
        boxes = np.concatenate([grid_to_per_angle(boxes[:, :2], f), grid_to_per_angle(boxes[:, 2:], f)], axis=1)
        if self.recentre_dots and f >= MIN_GRID_FACTOR:
            boxes = self._recentre_dots(mosaic, layout, black_level, boxes, names)
        t2b = time.perf_counter()
        if refine and method == "model" and view is not None and not hasattr(view, "world_to_camera"):
            view = self._panel_view(mosaic, layout, black_level, view, boxes, names, saturated)
        centres = [(np.array([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2]), True, "") for b in boxes]
        # crosses always; dots where the view gives their ellipses (detector.refine.dot)
        dots = (self.fit_dots and refine and method == "model" and hasattr(view, "local_frames")
                and f >= DOT_FIT_MIN_GRID_FACTOR)
        which = [k for k, name in enumerate(names) if refine and scores[k] >= refine_min_score
                 and (name == "cross" or (dots and name == "dot"))]
        fits = self._refine_all(mosaic, layout, boxes, which, names, black_level, refine_image, method, view,
                                centres, saturated)
        fitted_boxes = {}  # an accepted dot fit's silhouette box replaces the network's
        for k, (centre, ok, reason, outline) in zip(which, fits):
            centres[k] = (centre, ok, reason)
            if outline is not None:
                fitted_boxes[k] = outline
        out = []

        def xywh(b):
            return [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])]

        for k, (b, s, lab, (c, ok, reason)) in enumerate(zip(boxes, scores, labels, centres)):
            out.append({"image_id": int(image_id), "category_id": self.category_ids[int(lab) - 1],
                        "bbox": xywh(fitted_boxes.get(k, b)), "score": float(s),
                        "keypoints": [float(c[0]), float(c[1]), 2 if ok else 0]})
            if k in fitted_boxes:
                out[-1]["network_bbox"] = xywh(b)
            if not ok:  # why the refiner rejected it (``moldsim score`` tallies these)
                out[-1]["reason"] = reason
        t3 = time.perf_counter()
        if timings is not None:
            for k, v in (("polarimetry", t1 - t0), ("network", t2 - t1), ("dots", t2b - t2), ("refine", t3 - t2b)):
                timings[k] = timings.get(k, 0.0) + v
        return out

    def _refine_all(self, mosaic, layout, boxes, which, names, black_level, image, method, view, centres,
                    saturated):
        """``(centre, accepted, reason, outline)`` of :meth:`_refine` (a cross: outline None)
        or :meth:`_refine_dot` (a dot, ``names[k]``) of ``boxes[k]`` for each k of ``which``, on
        ``refine_threads`` threads (BLAS on one thread for all of them: a limit set and reset
        by threads that overlap would leave it wrong)."""
        from concurrent.futures import ThreadPoolExecutor

        from detector.refine import one_blas_thread

        def one(k):
            if names[k] == "dot":
                return self._refine_dot(mosaic, layout, boxes[k], black_level, image, view, centres[k][0], saturated)
            return (*self._refine(mosaic, layout, boxes[k], black_level, image, method, view, centres[k][0],
                                  saturated), None)

        if self.refine_threads == 1 or len(which) < 2:
            return [one(k) for k in which]
        with one_blas_thread(), ThreadPoolExecutor(min(self.refine_threads, len(which))) as pool:
            return list(pool.map(one, which))

    def _recentre_dots(self, mosaic, layout, black_level, boxes, names):
        """``boxes`` with each dot's (``names``: each box's class) moved (same size) onto
        :func:`detector.fast.dots.recentre_dot`'s point."""
        from detector.fast.dots import recentre_dot

        out = boxes.copy()
        for k, (b, name) in enumerate(zip(boxes, names)):
            if name != "dot":
                continue
            margin = max(b[2] - b[0], b[3] - b[1])  # the search radius and the blurs' context
            s0, (ox, oy) = crop_image(mosaic, layout, b, "s0", black_level, margin)
            x, y = recentre_dot(s0, (b[0] - ox, b[1] - oy, b[2] - ox, b[3] - oy))
            dx, dy = x + ox - 0.5 * (b[0] + b[2]), y + oy - 0.5 * (b[1] + b[3])
            out[k] = b + np.array([dx, dy, dx, dy])
        return out

    @staticmethod
    def _panel_view(mosaic, layout, black_level, intrinsics, boxes, names, saturated=None):
        """A :class:`detector.refine.view.CameraIntrinsics` (no pose) made a view: the
        panel's pose fitted to the detected crosses (``names``: each box's class) on the
        frame's S0 (:func:`detector.refine.height_field.resolve_view`; ``saturated``
        superpixels NaN), or None."""
        from detector.demosaic import REFINE_DEMOSAIC, saturated_as_nan
        from detector.refine.height_field import resolve_view

        crosses = boxes[np.array([name == "cross" for name in names], dtype=bool)]
        h, w = mosaic.shape[0] // 2, mosaic.shape[1] // 2
        s0, _ = crop_image(mosaic, layout, (0, 0, w - 1, h - 1), "s0", black_level, 0.0, REFINE_DEMOSAIC)
        return resolve_view(intrinsics, np.asarray(saturated_as_nan(s0, saturated), dtype=np.float64), crosses)

    @staticmethod
    def _refine(mosaic, layout, box, black_level, image, method, view, fallback, saturated=None):
        """``(centre (2,), accepted, reason)`` of the cross in ``box``: the refined centre in
        the frame's per-angle px, or ``fallback`` with the refiner's reason for rejecting it;
        ``saturated`` (the mosaic's shape, or None) left out."""
        from detector.refine import refine_cross
        from detector.refine.view import shifted_view

        sat = None if saturated is None else crop_mosaic(saturated, box, REFINE_MARGIN_PX)[0]
        if image == "mosaic":  # the relief fit on the raw pixels of the box (detector.refine.mosaic)
            from detector.refine.mosaic import refine_cross_mosaic

            sub, (ox, oy) = crop_mosaic(mosaic, box, REFINE_MARGIN_PX)
            local = (box[0] - ox, box[1] - oy, box[2] - ox, box[3] - oy)
            fit = refine_cross_mosaic(np.asarray(sub, dtype=np.float64) - black_level, layout, local,
                                      shifted_view(view, ox, oy), saturated=sat)
        else:
            crop, (ox, oy), local = _per_angle_crop(mosaic, layout, box, image, black_level, sat)
            fit = refine_cross(crop, local, method=method, view=shifted_view(view, ox, oy))
        if fit.accepted and np.isfinite(fit.x) and np.isfinite(fit.y):
            return np.array([fit.x + ox, fit.y + oy]), True, ""
        return fallback, False, fit.reason or "rejected (the refiner gave no reason)"

    @staticmethod
    def _refine_dot(mosaic, layout, box, black_level, image, view, fallback, saturated=None):
        """``(centre (2,), accepted, reason, box)`` of the dot in ``box``: its top-face centre
        fitted with the view (:func:`detector.refine.dot.refine_dot`) on the full-resolution
        DoLP (S0 where ``image`` is "s0"; the raw mosaic has no dot fit) and the fitted
        silhouette's box (per-angle xyxy), or ``fallback``, the reason and None."""
        from detector.refine.dot import refine_dot
        from detector.refine.view import shifted_view

        sat = None if saturated is None else crop_mosaic(saturated, box, REFINE_MARGIN_PX)[0]
        crop, (ox, oy), local = _per_angle_crop(mosaic, layout, box, "s0" if image == "s0" else "dolp", black_level,
                                                sat)
        fit = refine_dot(np.asarray(crop, dtype=np.float64), local, shifted_view(view, ox, oy))
        if fit.accepted:
            sb = fit.silhouette_box
            outline = np.array([sb[0] + ox, sb[1] + oy, sb[2] + ox, sb[3] + oy])
            return np.array([fit.x + ox, fit.y + oy]), True, "", outline
        return fallback, False, f"dot: {fit.reason or 'rejected'}", None

    def detect_capture(self, capture, image_id: int = 1, refine: bool = True, refine_image: str = "dolp",
                       method: str = "model", view=None, score_threshold: float | None = None,
                       refine_min_score: float = 0.0) -> list[dict]:
        """:meth:`detect_mosaic` on a :class:`detector.capture.Capture` (its black level is
        already subtracted; a crop's detections stay in the crop's frame)."""
        cam = capture.camera
        return self.detect_mosaic(capture.mosaic, cam.mosaic_layout, cam.pixel_pitch_mm, 0.0, refine,
                                  refine_image, method, view, image_id, score_threshold, saturated=capture.saturated,
                                  refine_min_score=refine_min_score)
