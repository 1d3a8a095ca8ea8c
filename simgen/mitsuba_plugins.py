"""Two Mitsuba plugins written in Python (registered by :func:`register`):

``moldsim_camera`` (sensor)
    The camera of :mod:`simgen.camera`: Brown-Conrady distortion (inverted per sample by
    fixed-point iteration, as OpenCV's ``undistortPoints``) and an optional thin lens.
    Mitsuba's own ``perspective``/``thinlens`` sensors have no lens distortion, so the
    mapping is written here, mirroring :meth:`simgen.camera.CameraModel.project`.
    Wavelengths are importance-sampled from the camera's spectral response.
    Its ``to_world`` uses OpenCV camera axes (x right, y down, z forward).

``moldsim_stokes`` (integrator)
    Wraps a ``path`` integrator and writes the Stokes vector (S0..S3) seen by a
    *monochrome* sensor as four AOV channels: each component weighted by the camera's
    spectral response r(lambda), not converted to sRGB as the stock ``stokes``
    integrator does (whose ``sample()`` cannot be called from Python). The final
    rotation of the Stokes frame to the sensor's x axis is the same as in ``stokes``
    (``mueller.rotate_stokes_basis`` onto ``cross(d, up)``), so the convention is
    Mitsuba's (see :mod:`moldsim.conventions`).

Convention: pixels — Mitsuba's film coordinate ``p`` in ``[0, W)`` maps to our ``x = p - 0.5``;
with a film crop, ``p`` counts from the full film's origin (the crop's offset added).
"""

from __future__ import annotations

import numpy as np

_REGISTERED: set[str] = set()

#: Fixed-point iterations to invert the distortion (converges to < 1e-7 px for the
#: distortions a machine-vision lens has; a test checks it against OpenCV).
UNDISTORT_ITERATIONS = 12


#: Floor of the wavelength pdf's shape (relative), so every wavelength the camera sees
#: keeps a non-zero probability.
DEFENSIVE_FRACTION = 1e-3


def response_properties(wl: np.ndarray, r: np.ndarray, illuminants: list | None = None,
                        step_nm: float = 1.0) -> dict:
    """Plugin properties describing the camera response r and the wavelength pdf, on a
    regular grid.

    Wavelengths are drawn in proportion to ``r * (sum_k w_k s_k / max s_k + f)`` over the
    scene's illuminant SPDs ``illuminants = [(wavelengths, values, weight), ...]`` (None
    = flat) with ``f = DEFENSIVE_FRACTION``: with spectrally flat materials, a pixel lit
    by one illuminant then has (almost) no spectral Monte Carlo noise.
    """
    grid = np.arange(wl[0], wl[-1] + 0.5 * step_nm, step_nm)
    vals = np.interp(grid, wl, r)
    shape = np.ones_like(grid)
    if illuminants:
        shape = np.full_like(grid, DEFENSIVE_FRACTION)
        for w_, s_, weight in illuminants:
            s = np.interp(grid, w_, s_, left=0.0, right=0.0)
            shape += weight * s / s.max()
    return {"response_wl0": float(grid[0]), "response_step": float(step_nm),
            "response": ",".join(f"{v:.6g}" for v in vals),
            "sampling": ",".join(f"{v:.6g}" for v in vals * shape)}


def register() -> None:
    """Register both plugins with the current Mitsuba variant (idempotent per variant)."""
    import drjit as dr
    import mitsuba as mi

    variant = mi.variant()
    if variant in _REGISTERED:
        return

    class _Response:
        """Piecewise-constant response r and wavelength pdf on a regular grid."""

        def __init__(self, props):
            vals = np.array([float(v) for v in props["response"].split(",")], dtype=np.float64)
            pdf = np.array([float(v) for v in props["sampling"].split(",")], dtype=np.float64) \
                if "sampling" in props else vals.copy()
            self.wl0 = float(props["response_wl0"])
            self.step = float(props["response_step"])
            self.n = len(vals)
            # weight = r / pdf on each bin (pdf normalised to unit integral)
            norm = pdf.sum() * self.step
            weight = np.where(pdf > 0, vals * norm / np.where(pdf > 0, pdf, 1.0), 0.0)
            cdf = np.concatenate([[0.0], np.cumsum(pdf) / pdf.sum()])
            self.weights = mi.Float(weight.astype(np.float32))
            self.cdf = mi.Float(cdf.astype(np.float32))

        def sample(self, u):
            """Wavelength (nm) for one Float of uniform samples ``u``."""
            idx = dr.binary_search(0, self.n - 1, lambda i: dr.gather(mi.Float, self.cdf, i + 1) <= u)
            idx = mi.UInt32(idx)
            c0 = dr.gather(mi.Float, self.cdf, idx)
            c1 = dr.gather(mi.Float, self.cdf, idx + 1)
            t = dr.clip((u - c0) / dr.maximum(c1 - c0, 1e-12), 0.0, 1.0)
            return self.wl0 + (mi.Float(idx) + t) * self.step

        def weight(self, lam):
            """r(lambda) / pdf(lambda) of the bin of ``lam``."""
            i = mi.UInt32(dr.clip(dr.floor((lam - self.wl0) / self.step), 0, self.n - 1))
            return dr.gather(mi.Float, self.weights, i)

    class MoldsimCamera(mi.Sensor):
        def __init__(self, props):
            super().__init__(props)
            g = lambda k, d=0.0: float(props[k]) if k in props else d
            self.fx, self.fy, self.cx, self.cy = g("fx"), g("fy"), g("cx"), g("cy")
            self.k1, self.k2, self.p1, self.p2, self.k3 = g("k1"), g("k2"), g("p1"), g("p2"), g("k3")
            self.aperture = g("aperture_radius")
            self.focus = g("focus_distance", 1.0)
            self.response = _Response(props)
            film = self.film()
            size, crop, offset = film.size(), film.crop_size(), film.crop_offset()
            self.width, self.height = int(size[0]), int(size[1])
            # A film crop (hdrfilm's crop_offset_x/y, crop_width/height) renders only a
            # window of the sensor: Mitsuba then passes position samples in [0, 1)^2 over
            # the *crop* (SamplingIntegrator::render_sample), so they map back to the full
            # sensor's pixels here; every pixel of the window sees the full sensor's rays.
            self.crop_w, self.crop_h = int(crop[0]), int(crop[1])
            self.crop_x, self.crop_y = int(offset[0]), int(offset[1])
            self.m_needs_sample_3 = self.aperture > 0

        def _undistort(self, xd, yd):
            x, y = mi.Float(xd), mi.Float(yd)
            for _ in range(UNDISTORT_ITERATIONS):  # OpenCV's fixed-point scheme
                r2 = x * x + y * y
                icdist = 1.0 / (1.0 + ((self.k3 * r2 + self.k2) * r2 + self.k1) * r2)
                dx = 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
                dy = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
                x = (xd - dx) * icdist
                y = (yd - dy) * icdist
            return x, y

        def sample_ray(self, time, wavelength_sample, position_sample, aperture_sample, active=True):
            u = mi.sample_shifted(wavelength_sample)  # 4 stratified samples
            wavelengths = mi.UnpolarizedSpectrum(*(self.response.sample(u[j]) for j in range(4)))
            px = self.crop_x + position_sample.x * self.crop_w - 0.5  # full-sensor px, our convention
            py = self.crop_y + position_sample.y * self.crop_h - 0.5
            x, y = self._undistort((px - self.cx) / self.fx, (py - self.cy) / self.fy)
            d = mi.Vector3f(x, y, 1.0)  # camera frame, OpenCV axes
            o = mi.Point3f(0.0, 0.0, 0.0)
            if self.aperture > 0:
                lens = mi.warp.square_to_uniform_disk_concentric(aperture_sample) * self.aperture
                o = mi.Point3f(lens.x, lens.y, 0.0)
                focus_point = d * self.focus  # d has z = 1
                d = mi.Vector3f(focus_point.x - o.x, focus_point.y - o.y, focus_point.z)
            T = self.world_transform()
            ray = mi.Ray3f(T @ o, dr.normalize(T @ d), time, wavelengths)
            return ray, mi.UnpolarizedSpectrum(1.0)

        def sample_ray_differential(self, time, wavelength_sample, position_sample, aperture_sample, active=True):
            ray, weight = self.sample_ray(time, wavelength_sample, position_sample, aperture_sample, active)
            return mi.RayDifferential3f(ray), weight

        def to_string(self):
            return f"MoldsimCamera[{self.width}x{self.height}, fx={self.fx:.2f}, k1={self.k1}]"

    class MoldsimStokes(mi.SamplingIntegrator):
        def __init__(self, props):
            super().__init__(props)
            self.inner = props["inner"]
            self.response = _Response(props)

        def sample(self, scene, sampler, ray, medium, active):
            spec, valid, _ = self.inner.sample(scene, sampler, ray, medium, active)
            sensor = scene.sensors()[0]
            up = sensor.world_transform() @ mi.Vector3f(0.0, -1.0, 0.0)  # OpenCV y is down
            current = mi.mueller.stokes_basis(-ray.d)
            target = dr.cross(ray.d, up)
            spec = mi.mueller.rotate_stokes_basis(-ray.d, current, target) @ spec
            out = []
            for k in range(4):  # column 0 of the Mueller matrix is the Stokes vector
                comp = spec[k][0]
                acc = 0.0
                for j in range(4):
                    acc += comp[j] * self.response.weight(ray.wavelengths[j])
                out.append(acc * 0.25)
            return spec, valid, out

        def aov_names(self):
            return ["S0", "S1", "S2", "S3"]

        def to_string(self):
            return "MoldsimStokes[]"

    mi.register_sensor("moldsim_camera", lambda props: MoldsimCamera(props))
    mi.register_integrator("moldsim_stokes", lambda props: MoldsimStokes(props))
    from simgen.mitsuba_path import register_path

    register_path(mi, dr)
    _REGISTERED.add(variant)
