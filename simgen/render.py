"""Rendering Stokes images with Mitsuba 3.

Variant choice: ``llvm_ad_spectral_polarized`` needs a system ``libLLVM`` >= 16; with an
older one (Debian 12's default LLVM 15) Dr.Jit **aborts the process** on the first
kernel, with no exception to catch. So the library is chosen *before* Dr.Jit is
imported: :func:`find_libllvm` looks for the newest ``libLLVM`` >= 16 and points
``DRJIT_LIBLLVM_PATH`` at it. Without one, ``variant: auto`` falls back to
``scalar_spectral_polarized`` with a warning (about 12x slower, no lens distortion and
an sRGB-luminance spectral response: for checking, not for datasets), and an explicit
``llvm_ad_spectral_polarized`` is an error.
"""

from __future__ import annotations

import glob
import os
import re
import sys
import time
import warnings
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from moldsim.errors import RendererUnavailable

JIT_VARIANT = "llvm_ad_spectral_polarized"
SCALAR_VARIANT = "scalar_spectral_polarized"
MIN_LLVM = 16
_LLVM_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib",
              "/usr/local/lib", "/usr/lib/llvm-*/lib", "/opt/homebrew/opt/llvm/lib")


def _llvm_version(path: str) -> int | None:
    m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(path))
    return int(m.group(1)) if m else None


def find_libllvm() -> tuple[str | None, list[tuple[int, str]]]:
    """The newest ``libLLVM`` >= 16 on this machine, and every versioned one found."""
    found = []
    for d in _LLVM_DIRS:
        for p in glob.glob(os.path.join(d, "libLLVM*.so*")):
            v = _llvm_version(p)
            if v is not None and os.path.exists(p):
                found.append((v, p))
    found.sort(reverse=True)
    good = [p for v, p in found if v >= MIN_LLVM]
    return (good[0] if good else None), found


@lru_cache(maxsize=None)
def select_variant(requested: str = "auto") -> str:
    """Set and return the Mitsuba variant (see module docstring).

    Raises
    ------
    RendererUnavailable
        Mitsuba is not installed, or ``llvm_ad_spectral_polarized`` was requested and no
        libLLVM >= 16 exists (one line saying what to install).
    """
    try:
        import importlib.util

        if importlib.util.find_spec("mitsuba") is None:
            raise ImportError
    except ImportError:
        raise RendererUnavailable("mitsuba is not installed: run `make setup` "
                                  "(or pip install -e '.[render]')") from None
    variant = requested
    if requested in ("auto", JIT_VARIANT):
        env = os.environ.get("DRJIT_LIBLLVM_PATH")
        lib, found = find_libllvm()
        if env:
            ok = (_llvm_version(env) or MIN_LLVM) >= MIN_LLVM and os.path.exists(env)
        elif "drjit" in sys.modules:
            ok = lib is not None  # already imported: it found its own library
        else:
            ok = lib is not None
            if ok:
                os.environ["DRJIT_LIBLLVM_PATH"] = lib
        if ok:
            variant = JIT_VARIANT
        else:
            have = ", ".join(f"LLVM {v}" for v, _ in found) or "none"
            msg = (f"no libLLVM >= {MIN_LLVM} found (have: {have}); the LLVM renderer needs it: "
                   "install it with `apt-get install libllvm19` (Debian/Ubuntu) or set DRJIT_LIBLLVM_PATH")
            if requested == JIT_VARIANT:
                raise RendererUnavailable(msg)
            warnings.warn(msg + f" -- falling back to {SCALAR_VARIANT} (about 12x slower, no lens "
                          "distortion, sRGB-luminance spectral response)", RuntimeWarning, stacklevel=2)
            variant = SCALAR_VARIANT
    import mitsuba as mi

    mi.set_variant(variant)
    threads = os.environ.get("MOLDSIM_RENDER_THREADS")
    if threads:
        import drjit as dr

        dr.set_thread_count(int(threads))
    return variant


@dataclass
class StokesRender:
    """Noise-free Stokes images at sensor-pixel (mosaic) resolution.

    ``stokes``: (4, H, W) float32, S0..S3 of the response-weighted radiance
    (W/(mm^2 sr) times the relative photon response, see :mod:`simgen.spectra`), in the
    Stokes convention of :mod:`moldsim.conventions`.
    """

    stokes: np.ndarray
    variant: str
    seconds: float
    spp: int


def load_scene(scene_dict: dict):
    """Load a dict built by :func:`simgen.mitsuba_scene.scene_to_mitsuba` (variant set).

    Mesh merging is off: the ground truth needs each marker as its own shape.
    """
    import mitsuba as mi

    return mi.load_dict(scene_dict, optimize=False)


def render_stokes(scene, spp: int, seed: int, variant: str, sensor=None, integrator=None) -> StokesRender:
    """Render a loaded scene (see :func:`load_scene`).

    Parameters
    ----------
    scene : the loaded Mitsuba scene (its sensor's film gives the size).
    spp : samples per pixel.
    seed : render seed (the same seed gives bit-identical images on any thread count).
    variant : the variant returned by :func:`select_variant`.
    sensor : another loaded sensor to render the scene with (e.g. a film crop,
        :func:`render_stokes_windows`); default the scene's own.
    integrator : another loaded integrator (its output channels those of the scene's own);
        default the scene's own.
    """
    import mitsuba as mi

    t0 = time.perf_counter()
    kwargs = {} if sensor is None else {"sensor": sensor}
    if integrator is not None:
        kwargs["integrator"] = integrator
    img = np.asarray(mi.render(scene, spp=spp, seed=int(seed) & 0x7FFFFFFF, **kwargs), dtype=np.float32)
    if variant == JIT_VARIANT:
        stokes = img[..., 3:7]
    else:
        # Stock ``stokes`` integrator: RGB, then S0..S3 as linear-sRGB triples; take the
        # luminance Y (Rec. 709 weights) as the monochrome response (approximation).
        # The scale makes a spectrally flat radiance read as with the camera response.
        from simgen.spectra import camera_response

        wl, r = camera_response()
        y = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32) * np.float32(np.trapezoid(r, wl))
        stokes = np.stack([img[..., 3 + 3 * k: 6 + 3 * k] @ y for k in range(4)], axis=-1)
    return StokesRender(stokes=np.ascontiguousarray(np.moveaxis(stokes, -1, 0)), variant=variant,
                        seconds=time.perf_counter() - t0, spp=spp)


def marker_windows(boxes, width: int, height: int, margin_px: float) -> list[tuple[int, int, int, int]]:
    """The windows of the sensor to render again round the markers' boxes.

    Parameters
    ----------
    boxes : iterable of per-angle ``(x, y, w, h)`` boxes (COCO xywh, per-angle pixels,
        :attr:`simgen.groundtruth.MarkerTruth.bbox`); None entries are skipped.
    width, height : the sensor's size in mosaic pixels (even).
    margin_px : per-angle pixels added on every side of each box.

    Returns
    -------
    list of ``(x0, y0, w, h)`` in mosaic pixels: every mosaic pixel the grown box touches,
    origin and size even (whole 2x2 superpixels), clipped to the sensor; empty ones dropped.

    Convention: per-angle pixel ``i`` is centred at mosaic ``2 i + 0.5`` (see
    :mod:`moldsim.conventions`), so a per-angle edge ``e`` is the mosaic edge ``2 e + 0.5``;
    mosaic pixel ``k`` spans ``[k - 0.5, k + 0.5)``.
    """
    out = []
    for b in boxes:
        if b is None:
            continue
        x, y, w, h = (float(v) for v in b)
        e0 = np.array([x - margin_px, y - margin_px]) * 2 + 0.5  # mosaic edges
        e1 = np.array([x + w + margin_px, y + h + margin_px]) * 2 + 0.5
        k0 = np.floor(e0 + 0.5).astype(int) // 2 * 2  # first pixel, even
        k1 = -(-np.ceil(e1 + 0.5).astype(int) // 2) * 2  # one past the last, even
        k0 = np.maximum(k0, 0)
        k1 = np.minimum(k1, [width, height])
        if (k1 > k0).all():
            out.append((int(k0[0]), int(k0[1]), int(k1[0] - k0[0]), int(k1[1] - k0[1])))
    return out


#: the most samples (pixels x spp) one Mitsuba pass over a marker's window holds. The windows'
#: every-light integrator keeps ~250 bytes a sample in flight on the LLVM variant: a 4096-spp
#: window of ~24 000 mosaic pixels (~1e8 samples) was killed for memory at 23.8 GB on a 24 GiB
#: machine, 1024 spp (2.5e7) rendered. A window beyond it is rendered in passes (pass_plan).
MAX_PASS_SAMPLES = 2 ** 25


def pass_plan(n_pixels: int, spp: int, max_samples: int | None = None) -> tuple[int, int]:
    """``(passes, spp per pass)`` for rendering ``n_pixels`` at ``spp``: one pass where
    ``n_pixels * spp <= max_samples`` (:data:`MAX_PASS_SAMPLES`), else the fewest passes
    that fit, each of ``spp / passes`` samples (a divisor of ``spp``; a power of 4 where
    ``spp`` is one, as the multijitter sampler wants); one sample a pass at the least."""
    from simgen.schema import is_power_of_4

    limit = MAX_PASS_SAMPLES if max_samples is None else int(max_samples)
    spp = int(spp)
    power4 = is_power_of_4(spp)
    for passes in range(1, spp + 1):
        per = spp // passes
        if spp % passes or (power4 and not is_power_of_4(per)):
            continue
        if n_pixels * per <= limit:
            return passes, per
    return spp, 1


def pass_seed(seed: int, k: int) -> int:
    """The render seed of pass ``k`` of a render seeded ``seed``: ``seed`` itself for the
    first (a one-pass render is the same bytes as before passes existed), then seeds
    scattered by a large odd multiplier (independent sample sequences)."""
    return int(seed) if k == 0 else (int(seed) + k * 0x9E3779B1) & 0x7FFFFFFF


def render_stokes_windows(scene, sensor_dict: dict, windows, spp: int, seeds, variant: str,
                          integrator_dict: dict | None = None) -> list[np.ndarray]:
    """Render windows of the sensor with Mitsuba's film crop, on the loaded ``scene``.

    Parameters
    ----------
    scene : the loaded scene (:func:`load_scene`).
    sensor_dict : the scene dict's ``"sensor"`` entry (its film is the full sensor).
    windows : ``(x0, y0, w, h)`` in mosaic pixels (:func:`marker_windows`).
    spp : samples per pixel of the windows.
    seeds : one render seed per window.
    variant : the variant returned by :func:`select_variant`.
    integrator_dict : the windows' integrator
        (:func:`simgen.mitsuba_scene.window_integrator`), or None for the scene's own.

    Returns
    -------
    list of (4, h, w) float32 Stokes images, each an independent estimate of the full
    render's pixels ``[y0:y0+h, x0:x0+w]`` (the camera maps a crop's pixels to the full
    sensor's rays; the box filter keeps every sample in its own pixel, so the crop's
    edge pixels have the same expectation as the full frame's). A window of more than
    :data:`MAX_PASS_SAMPLES` samples is the mean of :func:`pass_plan`'s passes, seeded
    :func:`pass_seed` (the same expectation; without passes 4096 spp ran out of memory).
    """
    import mitsuba as mi

    out = []
    integrator = None if integrator_dict is None else mi.load_dict(integrator_dict)
    for (x0, y0, w, h), seed in zip(windows, seeds):
        d = dict(sensor_dict)
        d["film"] = {**sensor_dict["film"], "crop_offset_x": int(x0), "crop_offset_y": int(y0),
                     "crop_width": int(w), "crop_height": int(h)}
        sensor = mi.load_dict(d)
        passes, per = pass_plan(int(w) * int(h), spp)
        crop = render_stokes(scene, per, pass_seed(seed, 0), variant, sensor=sensor, integrator=integrator).stokes
        if passes > 1:
            total = crop.astype(np.float64)
            for k in range(1, passes):
                total += render_stokes(scene, per, pass_seed(seed, k), variant, sensor=sensor,
                                       integrator=integrator).stokes
            crop = (total / passes).astype(np.float32)
        out.append(crop)
    return out


#: renders of a pixel whose first render is not finite before the sample fails
REPAIR_RENDERS = 4


def repair_non_finite(stokes: np.ndarray, render_pixel, renders: int = REPAIR_RENDERS) -> tuple[np.ndarray, list]:
    """``stokes`` with every pixel that is not finite in some channel rendered again.

    Mitsuba's path tracer now and then returns a NaN sample (seen: one pixel of a
    12-Mpx ``scenes/paper.yaml`` render, all four Stokes channels; the pixel's mean is then
    NaN, and the sensor's Poisson draw fails on it). The pixel is rendered again by itself
    with another seed: an independent estimate of the same expectation, so the sample stays
    unbiased where dropping or interpolating the pixel would not.

    Parameters
    ----------
    stokes : (C, H, W) float render.
    render_pixel : ``f(x, y, attempt) -> (C,)`` a new render of pixel ``(x, y)``.
    renders : attempts per pixel.

    Returns
    -------
    (stokes, repairs): a new array where any pixel was repaired (else ``stokes`` itself),
    and per repaired pixel ``{"x", "y", "renders"}`` (mosaic px, renders it took).

    Raises
    ------
    MoldsimError : a pixel still not finite after ``renders`` renders (the scene, not chance).
    """
    from moldsim.errors import MoldsimError

    bad = np.argwhere(~np.all(np.isfinite(stokes), axis=0))
    out, repairs = stokes, []
    for y, x in bad:
        for attempt in range(renders):
            value = np.asarray(render_pixel(int(x), int(y), attempt), dtype=stokes.dtype)
            if np.all(np.isfinite(value)):
                break
        else:
            raise MoldsimError(f"the render's pixel (x {x}, y {y}) is not finite in {renders + 1} renders")
        if out is stokes:
            out = stokes.copy()
        out[:, y, x] = value
        repairs.append({"x": int(x), "y": int(y), "renders": attempt + 1})
    return out, repairs


def merge_windows(stokes: np.ndarray, windows, crops) -> np.ndarray:
    """``stokes`` (C, H, W) with each window's pixels replaced by its crop (C, h, w), in
    order (a later window wins where two overlap). Returns a new array."""
    out = stokes.copy()
    for (x0, y0, w, h), c in zip(windows, crops):
        out[:, y0:y0 + h, x0:x0 + w] = c
    return out
