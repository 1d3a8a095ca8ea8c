"""Accurate cross-marker centre refinement on a crop of one image.

Two methods behind one call:

- ``"hough"`` (:mod:`detector.refine.hough`): the paper's algorithm (§3.2): Sauvola
  binarisation, probabilistic Hough segments, two direction groups, length-weighted
  axes, comparison with the ideal cross to accept or reject.
- ``"model"`` (:mod:`detector.refine.model`): ours: least-squares fit of a parametric
  blurred-cross intensity model, with a covariance, aiming at the Cramer-Rao bound
  (:mod:`detector.crlb`).

Example::

    from detector.refine import refine_cross
    fit = refine_cross(image, (x0, y0, x1, y1), method="model")
    if fit.accepted:
        print(fit.x, fit.y, fit.cov)

Convention: pixels
    From :mod:`moldsim.conventions`: x right, y down, integer coordinate = pixel centre.
    Boxes and results are in the pixel coordinates of ``image``; angles as in
    :mod:`detector.refine.common`.
"""

from __future__ import annotations

from detector.refine.common import CrossFit, check_box, check_boxes, check_image, one_blas_thread
from detector.refine.height_field import estimate_panel, refine_pooled
from detector.refine.hough import HoughParams, refine_hough
from detector.refine.model import ModelParams, refine_model
from detector.refine.view import (MarkerDims, MarkerView, resolve_refine_image, view_for_capture,
                                  view_from_sample_meta)
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

__all__ = ["CrossFit", "estimate_panel", "HoughParams", "MarkerDims", "MarkerView", "ModelParams", "METHODS", "refine_cross",
           "refine_crosses", "resolve_refine_image", "view_for_capture", "view_from_sample_meta"]

METHODS = {"hough": (refine_hough, HoughParams), "model": (refine_model, ModelParams)}


def _method(method: str, params):
    if method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    function, params_type = METHODS[method]
    if params is None:
        params = params_type()
    elif not isinstance(params, params_type):
        raise ValueError(f"method {method!r} takes {params_type.__name__}, got {type(params).__name__}")
    return function, params


def _call(function, method, pixels, box, params, view):
    # BLAS on one thread: the fits' problems are small (measured: make demo's sample 5, five
    # DoLP boxes with the view, 1.7 s on one thread against 20 s on OpenBLAS's two on a busy
    # 2-core machine; detector.refine.common.one_blas_thread)
    with one_blas_thread():
        if view is not None and method == "model":
            return function(pixels, box, params, view)
        return function(pixels, box, params)


def refine_cross(image, box, method: str = "model", params=None, view=None) -> CrossFit:
    """Refine the centre of the cross marker inside ``box``.

    Parameters
    ----------
    image : (H, W) numpy array, any real integer or float dtype (one polarimetric image:
        S0, DoLP, ...). NaN pixels are tolerated up to the method's limit.
    box : ``(x0, y0, x1, y1)``, pixel coordinates; the crop is every pixel whose centre
        lies inside (see Convention).
    method : "model" (default) or "hough".
    params : :class:`ModelParams` / :class:`HoughParams`, or None for the defaults.
    view : :class:`~detector.refine.view.MarkerView` (camera and panel pose) or None. With
        a view, the "model" method's relief fit takes the marker's projected height vector
        from it; without, it estimates it from the image. "hough" ignores it.

    Returns
    -------
    :class:`CrossFit`: centre, axes, covariance, ``accepted`` and ``reason``. Bad image
    content gives a rejected (NaN) fit, never an exception.

    Raises
    ------
    ValueError : wrong type, shape or dtype of ``image``, malformed ``box``, unknown
        ``method`` or ``params`` of the wrong type.
    """
    function, params = _method(method, params)
    return _call(function, method, check_image(image), check_box(box), params, view)


def refine_crosses(image, boxes, method: str = "model", params=None, view=None, intrinsics=None) -> list[CrossFit]:
    """:func:`refine_cross` for many boxes of one image.

    Parameters
    ----------
    image : (H, W) numpy array (as :func:`refine_cross`).
    boxes : (N, 4) array-like of ``(x0, y0, x1, y1)``; N may be 0.
    method, params, view : as :func:`refine_cross`. With ``method="model"``,
        ``params.relief == "image"`` and no view, the markers' projected height vectors
        are pooled over the image (``params.relief_pool``,
        :func:`detector.refine.height_field.refine_pooled`).
    intrinsics : None, or ``(K (3, 3), dist (5,))`` of the image's pixels (a calibrated
        camera whose pose is unknown): with ``relief="image"`` and no view, the panel's
        pose is fitted to the markers' sizes and gives each its ``p``.

    Returns
    -------
    list of N :class:`CrossFit`, in the order of ``boxes``.
    """
    function, params = _method(method, params)
    pixels = check_image(image)
    boxes = check_boxes(boxes)
    if method == "model" and view is None and params.relief == "image" and params.relief_pool:
        with one_blas_thread():
            return refine_pooled(pixels, boxes, params, intrinsics)
    return [_call(function, method, pixels, box, params, view) for box in boxes]
