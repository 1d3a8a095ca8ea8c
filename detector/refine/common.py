"""The fit result type and the box / crop handling shared by the cross-centre refiners.

Convention: pixels
    From :mod:`moldsim.conventions`: ``(x, y)``, x right, y down, an integer coordinate
    is the centre of a pixel. A box ``(x0, y0, x1, y1)`` is in the same coordinates; its
    crop holds every pixel whose centre lies inside the box (edges included), clipped to
    the image. Fits report full-image coordinates.

Convention: angles
    Axis directions are degrees in ``[0, 180)``, counter-clockwise as seen by the viewer
    from +x towards image up (the Stokes angle convention of :mod:`moldsim.conventions`):
    angle ``theta`` points along ``(cos theta, -sin theta)`` in ``(x, y-down)`` pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from moldsim import conventions  # noqa: F401  (the pixel and angle conventions cited above)


def one_blas_thread():
    """A context in which BLAS / LAPACK (numpy's, scipy's) run on one thread (threadpoolctl).

    The relief fits solve thousands of small least-squares problems (a few thousand rows,
    tens of columns) per marker, too small for BLAS's threads to pay: measured, the mosaic
    fit of ``make demo``'s sample 5 (5 boxes) took 146 s wall and 291 s CPU with OpenBLAS's
    default two threads against 56 s and 58 s on one, the same fits (2-core machine). One
    controller, made at the first call (numpy's and scipy's BLAS are loaded by then):
    ~0.03 ms per use against ~1 ms for ``threadpool_limits``, which looks the libraries up
    every time."""
    global _BLAS_CONTROLLER
    if _BLAS_CONTROLLER is None:
        import scipy.linalg  # noqa: F401  (its LAPACK/BLAS loaded before the look-up)
        from threadpoolctl import ThreadpoolController

        _BLAS_CONTROLLER = ThreadpoolController()
    return _BLAS_CONTROLLER.limit(limits=1, user_api="blas")


_BLAS_CONTROLLER = None


NAN_COV = np.full((2, 2), np.nan)
NAN_COV.setflags(write=False)
NAN_COV4 = np.full((4, 4), np.nan)
NAN_COV4.setflags(write=False)


@dataclass(frozen=True, eq=False)
class CrossFit:
    """Result of refining one cross marker.

    Attributes
    ----------
    x, y : centre (intersection of the two bar axes), full-image pixels; NaN when rejected.
    accepted : whether the fit passed every acceptance test of its method.
    reason : why it was rejected ("" when accepted).
    angles : the two axis directions, degrees in [0, 180) (see Convention); NaN when rejected.
    cov : (2, 2) covariance of (x, y), px^2, where the method gives one (else NaN).
    method : "model" or "hough".
    box : the box it was asked to refine, ``(x0, y0, x1, y1)``.
    bar_width, blur_sigma, contrast : fitted or measured bar width (px), Gaussian blur
        sigma (px) and signed contrast (bar minus background, image units); NaN when the
        method does not measure them.
    profile : "bar" (filled bars) or "double_edge" (wall lines only), "" if unknown.
    noise_sigma : noise standard deviation estimated from the crop (image units).
    residual_variance : mean squared residual of the model fit per degree of freedom.
    reduced_chi2 : residual variance over the noise (plus model-mismatch) variance.
    quality : method-specific acceptance figures (name -> value), and the rejected
        candidate's ``candidate_x`` / ``candidate_y`` where there was one.
    height_vector : the relief fit's projected height vector ``p`` (top-face centre minus
        base centre), px; NaN without a relief fit.
    base_centre : ``(x, y) - p``, the base centre, px.
    relief_cov : (4, 4) covariance of (x, y, px, py); the p block is 0 when p came from a view.
    view : whether ``p`` came from a view (camera and panel pose) rather than the image.
    """

    x: float
    y: float
    accepted: bool
    reason: str
    angles: tuple[float, float]
    cov: np.ndarray
    method: str
    box: tuple[float, float, float, float]
    bar_width: float = math.nan
    blur_sigma: float = math.nan
    contrast: float = math.nan
    profile: str = ""
    noise_sigma: float = math.nan
    residual_variance: float = math.nan
    reduced_chi2: float = math.nan
    quality: dict = field(default_factory=dict)
    height_vector: tuple[float, float] = (math.nan, math.nan)
    base_centre: tuple[float, float] = (math.nan, math.nan)
    relief_cov: np.ndarray = field(default_factory=lambda: NAN_COV4)
    view: bool = False

    def to_dict(self) -> dict:
        """JSON-ready dict (NaN -> None, arrays -> lists)."""

        def clean(v):
            if isinstance(v, (float, np.floating)):
                return None if not math.isfinite(v) else float(v)
            if isinstance(v, (np.integer,)):
                return int(v)
            if isinstance(v, (np.bool_,)):
                return bool(v)
            if isinstance(v, np.ndarray):
                return clean(v.tolist())
            if isinstance(v, (list, tuple)):
                return [clean(u) for u in v]
            if isinstance(v, dict):
                return {k: clean(u) for k, u in v.items()}
            return v

        names = ("x", "y", "accepted", "reason", "angles", "cov", "method", "box", "bar_width", "blur_sigma",
                 "contrast", "profile", "noise_sigma", "residual_variance", "reduced_chi2", "quality",
                 "height_vector", "base_centre", "relief_cov", "view")
        return {n: clean(getattr(self, n)) for n in names}


def rejected(reason: str, box, method: str, **quality) -> CrossFit:
    """A NaN fit that says why it was rejected."""
    return CrossFit(math.nan, math.nan, False, reason, (math.nan, math.nan), NAN_COV, method, tuple(box),
                    quality={k: float(v) for k, v in quality.items()})


def check_image(image) -> np.ndarray:
    """Validate the image argument: a 2-D real numeric numpy array. Returns it as float64.

    Raises ``ValueError`` for anything else (the content itself is never checked here).
    """
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array, got {type(image).__name__}")
    if image.ndim != 2:
        raise ValueError(f"image must be 2-D, got shape {image.shape}")
    if image.dtype == bool or not (np.issubdtype(image.dtype, np.integer) or np.issubdtype(image.dtype, np.floating)):
        raise ValueError(f"image must have a real integer or float dtype, got {image.dtype}")
    return np.asarray(image, dtype=np.float64)


def check_box(box) -> tuple[float, float, float, float]:
    """Validate one box ``(x0, y0, x1, y1)``: four finite numbers, ``x1 > x0``, ``y1 > y0``."""
    try:
        values = np.asarray(box, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"box must be 4 numbers (x0, y0, x1, y1), got {box!r}") from exc
    if values.shape != (4,) or not np.all(np.isfinite(values)):
        raise ValueError(f"box must be 4 finite numbers (x0, y0, x1, y1), got {box!r}")
    x0, y0, x1, y1 = (float(v) for v in values)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"box must have x1 > x0 and y1 > y0, got {box!r}")
    return x0, y0, x1, y1


def check_boxes(boxes) -> list[tuple[float, float, float, float]]:
    """Validate a sequence of boxes (an (N, 4) array-like; N may be 0)."""
    if isinstance(boxes, np.ndarray):
        if boxes.size == 0:
            return []
        if boxes.ndim != 2 or boxes.shape[1] != 4:
            raise ValueError(f"boxes must have shape (N, 4), got {boxes.shape}")
    try:
        items = list(boxes)
    except TypeError as exc:
        raise ValueError(f"boxes must be a sequence of (x0, y0, x1, y1), got {type(boxes).__name__}") from exc
    return [check_box(b) for b in items]


@dataclass(frozen=True)
class Crop:
    """Pixels of a box: ``pixels[r, c]`` is image pixel ``(x0 + c, y0 + r)``."""

    pixels: np.ndarray
    x0: int
    y0: int


def crop_box(image: np.ndarray, box, margin: float = 0.0) -> Crop | None:
    """Cut the pixels of ``box`` (grown by ``margin`` px on every side) out of ``image``.

    Parameters
    ----------
    image : (H, W) float array.
    box : ``(x0, y0, x1, y1)``, pixel coordinates (see Convention).
    margin : pixels added on every side.

    Returns
    -------
    The crop (a view), or None when no pixel centre lies in the box inside the image.
    """
    x0, y0, x1, y1 = box
    h, w = image.shape
    c0, c1 = max(math.ceil(x0 - margin), 0), min(math.floor(x1 + margin), w - 1)
    r0, r1 = max(math.ceil(y0 - margin), 0), min(math.floor(y1 + margin), h - 1)
    if c1 < c0 or r1 < r0:
        return None
    return Crop(image[r0 : r1 + 1, c0 : c1 + 1], c0, r0)


def robust_noise_sigma(pixels: np.ndarray) -> float:
    """Noise standard deviation from the median absolute first difference.

    Differences of neighbours cancel smooth content, and the median ignores the few
    pixels on edges, so this measures the pixel noise of a crop holding a few bars.

    Parameters
    ----------
    pixels : (h, w) float array (NaN allowed, ignored).

    Returns
    -------
    sigma (image units); 0 for a noise-free or quantised-flat crop.
    """
    # the same as np.diff along each axis, without its per-call overhead
    diffs = np.concatenate([(pixels[1:] - pixels[:-1]).ravel(), (pixels[:, 1:] - pixels[:, :-1]).ravel()])
    finite = np.isfinite(diffs)
    if not finite.all():  # speed: no copy when there is nothing to drop
        diffs = diffs[finite]
    if diffs.size == 0:
        return 0.0
    mad = quantile(np.abs(diffs - quantile(diffs, 0.5)), 0.5)
    return float(1.4826 * mad / math.sqrt(2.0))


def quantile(values: np.ndarray, q: float) -> float:
    """The ``q``-quantile of a 1-D array, nearest rank (np.partition: ~7x cheaper than
    np.median / np.percentile, which matters at ~1 ms per marker). 0 for an empty array."""
    if values.size == 0:
        return 0.0
    k = min(int(q * values.size), values.size - 1)
    return float(np.partition(values, k)[k])


def direction_deg(vector) -> float:
    """Convention angle (degrees in [0, 180)) of a pixel-space direction ``(dx, dy)``."""
    angle = math.degrees(math.atan2(-float(vector[1]), float(vector[0]))) % 180.0
    return 0.0 if angle >= 180.0 else angle
