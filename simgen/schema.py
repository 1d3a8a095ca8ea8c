"""The scene schema: pydantic models for one *concrete* scene (every value fixed).

A scenario file (YAML in ``scenes/``) has the same shape, but any field may instead be a
sampler, ``{range: [lo, hi]}`` or ``{choice: [a, b, ...]}``; :mod:`simgen.scenario`
validates the samplers and draws concrete scenes from them. These models know nothing
of the renderer.

Units: millimetres and degrees everywhere (``*_mm``, ``*_deg``), milliseconds for
exposure, watts for radiant power, electrons (``_e``) and digital numbers (``_dn``) in
the sensor.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from moldsim.conventions import check_layout


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --- panel -------------------------------------------------------------------------------

class Weave(_Model):
    """Carbon-fibre weave on the panel's top face; fibres follow the mesh UVs."""

    pattern: Literal["twill_2x2", "plain", "unidirectional"] = Field(
        "twill_2x2", description="how the tows cross: 2x2 twill, plain (over one, under one), or unidirectional "
        "(all fibres one way, no crossings)")
    tow_width_mm: float = Field(3.0, gt=0.1, le=50, description="width of one fibre tow (the weave repeats every "
                                "4, 2 or 1 tow widths)")
    gap_fraction: float = Field(0.0, ge=0, lt=0.5, description="resin-rich gap along tow sides and at float ends (crossovers), fraction of a tow width")
    angle_deg: float = Field(0.0, ge=-180, le=180, description="warp direction w.r.t. the panel x axis")


class CfrpMaterial(_Model):
    """CFRP as resin over anisotropic fibres (both polarization-preserving BSDFs)."""

    resin_ior: float = Field(1.55, ge=1.2, le=2.0, description="refractive index of the resin over the fibres")
    resin_roughness: float = Field(0.06, gt=0, le=1, description="Beckmann alpha of the resin surface")
    diffuse_reflectance: float = Field(0.02, ge=0, le=1, description="bulk (subsurface) albedo below the resin")
    fibre_eta: float = Field(2.4, gt=0.5, le=5, description="carbon fibre refractive index (real part)")
    fibre_k: float = Field(1.2, ge=0, le=5, description="carbon fibre extinction coefficient")
    fibre_roughness_along: float = Field(0.1, gt=0, le=1, description="Beckmann alpha along the fibres")
    fibre_roughness_across: float = Field(0.4, gt=0, le=1, description="Beckmann alpha across the fibres")
    fibre_weight: float = Field(0.12, ge=0, le=1, description="fraction of the reflection from exposed fibres")
    weave: Weave = Weave()


class Panel(_Model):
    size_mm: tuple[float, float] = Field((400.0, 300.0), description="width (along panel x) and height (along "
                                         "panel y) of the top face, centred at the origin; on a curved panel the "
                                         "width is the arc length (0 < each <= 5000)")
    thickness_mm: float = Field(3.0, gt=0, le=100, description="thickness below the top face (z = 0)")
    curvature_radius_mm: float | None = Field(None, description="cylindrical bend about the panel y axis; null = flat")
    material: CfrpMaterial = CfrpMaterial()
    reference_albedo: float | None = Field(None, ge=0, le=1, description=(
        "null = the CFRP material; a number = an ideal diffuse (Lambertian, spectrally flat, depolarizing) "
        "reference panel of that albedo instead, like a white calibration target (radiometric checks)"))

    @model_validator(mode="after")
    def _check(self):
        if min(self.size_mm) <= 0 or max(self.size_mm) > 5000:
            raise ValueError("size_mm must be two values in (0, 5000]")
        if self.curvature_radius_mm is not None:
            if self.curvature_radius_mm < 100:
                raise ValueError("curvature_radius_mm must be >= 100 (or null for flat)")
            if self.size_mm[0] / self.curvature_radius_mm > 3.0:
                raise ValueError("panel wraps more than ~170 degrees: reduce size_mm[0] or increase curvature_radius_mm")
        return self


# --- markers ------------------------------------------------------------------------------

class MarkerGeometry(_Model):
    """Molded marker geometry; widths and lengths are measured on the **top** face."""

    size_mm: float = Field(20.0, gt=1, le=200, description="cross tip-to-tip length on the top face")
    bar_width_mm: float = Field(0.5, gt=0.05, le=20, description="bar width on the top face")
    height_mm: float = Field(1.5, gt=0.05, le=20, description="height of the top face above the panel surface")
    draft_deg: float = Field(5.0, ge=0, le=30, description="wall draft: the base is wider than the top")
    fillet_mm: float = Field(0.05, ge=0, le=2, description="top-edge fillet radius (0 = sharp)")
    dot_diameter_mm: float = Field(3.0, gt=0.1, le=100, description="top-face diameter of 'dot' markers")

    @model_validator(mode="after")
    def _check(self):
        if self.fillet_mm >= self.bar_width_mm / 2:
            raise ValueError("fillet_mm must be smaller than half of bar_width_mm")
        if self.bar_width_mm >= self.size_mm / 2:
            raise ValueError("bar_width_mm must be smaller than half of size_mm")
        return self


class PlacedMarker(_Model):
    shape: Literal["cross", "dot"] = Field("cross", description="a cross, or a round dot of "
                                           "`markers.geometry.dot_diameter_mm`")
    position_mm: tuple[float, float] = Field((0.0, 0.0), description="centre on the panel (x, y; on a curved panel x "
                                             "is the arc length from the centre line); must lie on the panel")
    rotation_deg: float = Field(0.0, ge=-360, le=360, description="counter-clockwise seen from above, from the "
                                "panel x axis")


class RandomLayout(_Model):
    count: int = Field(4, ge=1, le=200, description="number of markers placed (refused if they cannot fit)")
    min_spacing_mm: float = Field(40.0, ge=0, le=2000, description="minimum centre-to-centre distance")
    rotation_deg: tuple[float, float] = Field((0.0, 90.0), description="uniform rotation range")
    margin_mm: float = Field(15.0, ge=0, le=1000, description="keep-out band along the panel edges")
    shapes: tuple[Literal["cross", "dot"], ...] = Field(("cross",), description="shapes to draw from, uniformly "
                                                        "per marker")
    region_mm: tuple[float, float] | None = Field(None, description="centred region to place markers in; null = whole panel")

    def placement_half_extent(self, panel_size_mm: tuple[float, float]) -> tuple[float, float]:
        """Half width and height (mm) of the rectangle that marker centres are drawn from."""
        w, h = panel_size_mm
        if self.region_mm is not None:
            w, h = min(w, self.region_mm[0] + 2 * self.margin_mm), min(h, self.region_mm[1] + 2 * self.margin_mm)
        return w / 2 - self.margin_mm, h / 2 - self.margin_mm

    def max_count(self, panel_size_mm: tuple[float, float]) -> int | None:
        """The most markers that random placement (dart throwing) places reliably on the panel,
        None without a limit: disks of diameter ``min_spacing_mm`` round the centres may cover
        at most 40 % of the placement rectangle grown by one spacing (dense packing reaches
        91 %, random placement jams near 55 %)."""
        d = self.min_spacing_mm
        if d <= 0:
            return None
        hw, hh = self.placement_half_extent(panel_size_mm)
        return max(1, int(0.40 * (2 * hw + d) * (2 * hh + d) / (math.pi * d * d / 4)))


class Markers(_Model):
    layout: Literal["random", "explicit"] = Field("random", description="random: placed as `markers.random` says; "
                                                  "explicit: the list `markers.explicit`")
    random: RandomLayout = RandomLayout()
    explicit: tuple[PlacedMarker, ...] = Field((), description="the markers of an explicit layout")
    geometry: MarkerGeometry = MarkerGeometry()
    material: Literal["resin", "cfrp"] = Field("resin", description="molded markers are resin-rich by default")

    @model_validator(mode="after")
    def _check(self):
        if self.layout == "explicit" and not self.explicit:
            raise ValueError("layout 'explicit' needs a non-empty 'explicit' list")
        return self


# --- camera and pose -----------------------------------------------------------------------

class Distortion(_Model):
    """Brown-Conrady distortion, OpenCV order and normalised-coordinate convention."""

    k1: float = Field(0.0, description="radial coefficient of r^2")
    k2: float = Field(0.0, description="radial coefficient of r^4")
    p1: float = Field(0.0, description="tangential coefficient (OpenCV p1)")
    p2: float = Field(0.0, description="tangential coefficient (OpenCV p2)")
    k3: float = Field(0.0, description="radial coefficient of r^6")

    def coefficients(self) -> tuple[float, float, float, float, float]:
        return (self.k1, self.k2, self.p1, self.p2, self.k3)


class SensorGeometry(_Model):
    width_px: int = Field(4096, ge=16, le=20000, description="sensor pixels across, polarizer mosaic (even)")
    height_px: int = Field(3000, ge=16, le=20000, description="sensor pixels down, polarizer mosaic (even)")
    pixel_pitch_mm: float = Field(0.00345, gt=0.0005, le=0.05, description="centre-to-centre distance of sensor "
                                  "pixels")
    bit_depth: int = Field(12, ge=8, le=16, description="ADC bits of the raw values (full scale 2^bits - 1 DN)")
    mosaic_layout: tuple[tuple[int, int], tuple[int, int]] = Field(
        ((90, 45), (135, 0)), description="polarizer angle (deg) of each pixel of the 2x2 superpixel whose top-left "
        "pixel is (0, 0), `layout[row][col]` (moldsim/conventions.py)")

    @model_validator(mode="after")
    def _check(self):
        if self.width_px % 2 or self.height_px % 2:
            raise ValueError("width_px and height_px must be even (2x2 polarizer superpixels)")
        check_layout(self.mosaic_layout)
        return self


class Lens(_Model):
    focal_length_mm: float = Field(25.0, gt=1, le=500, description="lens focal length")
    f_number: float = Field(8.0, ge=0.7, le=64, description="focal length / aperture diameter")
    focus_distance_mm: float | None = Field(None, description="null = focused at the pose distance")
    distortion: Distortion = Distortion(k1=-0.02)
    principal_point_offset_px: tuple[float, float] = Field((0.0, 0.0), description="principal point minus the "
                                                           "sensor centre (x right, y down), in native sensor pixels")
    thin_lens: bool = Field(True, description="sample the aperture (depth of field); false = pinhole")
    diffraction: bool = Field(True, description="Airy-equivalent Gaussian blur of the optics")


class Camera(_Model):
    model: str = Field("FLIR BFS-PGE-123S6P-C", description="a name, recorded in each sample's meta.json (no "
                       "effect on the render)")
    sensor: SensorGeometry = SensorGeometry()
    lens: Lens = Lens()


class Pose(_Model):
    """Camera pose relative to the panel (panel top face: z = 0, normal +z)."""

    distance_mm: float = Field(550.0, ge=300, le=1500, description="look-at point to camera centre")
    tilt_deg: float = Field(0.0, ge=0, le=75, description="angle between the optical axis and the panel normal")
    tilt_azimuth_deg: float = Field(0.0, ge=-360, le=360, description="direction of the tilt in the panel plane")
    roll_deg: float = Field(0.0, ge=-360, le=360, description="camera rotation about its optical axis, "
                            "counter-clockwise as seen from behind the camera")
    look_at_mm: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="the point the camera looks at "
                                                   "(panel frame: top face at z = 0, centred at the origin)")


# --- lighting -------------------------------------------------------------------------------

class RingLight(_Model):
    """A ring of narrow-angle white LEDs around the lens, aimed along the optical axis."""

    enabled: bool = Field(True, description="false = no ring light")
    led_count: int = Field(16, ge=1, le=512, description="LEDs, evenly spaced on the ring")
    radius_mm: float = Field(40.0, gt=0, le=1000, description="ring radius about its centre (the lens axis, moved by "
                             "offset_mm)")
    beam_angle_deg: float = Field(20.0, gt=0.5, le=170, description="full cone angle of each LED")
    power_w: float = Field(0.03, ge=0, le=100, description="radiant power of each LED")
    offset_mm: tuple[float, float] = Field((0.0, 0.0), description="lateral offset of the ring from the lens axis (camera x, y)")
    spectrum: Literal["white_led", "d65", "flat"] = Field("white_led", description="white_led: assets/spectra/white_led.csv; d65: CIE D65; flat: equal power per nm")


class Ambient(_Model):
    illuminance_lux: float = Field(0.0, ge=0, le=200000, description="uniform unpolarized ambient light")
    spectrum: Literal["white_led", "d65", "flat"] = Field("d65", description="white_led: assets/spectra/white_led.csv; d65: CIE D65; flat: equal power per nm")


class OverheadLight(_Model):
    """A Lambertian rectangular area light facing down (-z)."""

    position_mm: tuple[float, float, float] = Field((0.0, 0.0, 1500.0), description="centre of the rectangle "
                                                    "(panel frame)")
    size_mm: tuple[float, float] = Field((600.0, 600.0), description="extent along x and y")
    power_w: float = Field(5.0, ge=0, le=10000, description="radiant power emitted (downwards)")
    spectrum: Literal["white_led", "d65", "flat"] = Field("white_led", description="white_led: assets/spectra/white_led.csv; d65: CIE D65; flat: equal power per nm")


class Lighting(_Model):
    ring: RingLight = RingLight()
    ambient: Ambient = Ambient()
    overhead: tuple[OverheadLight, ...] = Field((), description="rectangular area lights facing down; none by default")


# --- sensor electronics and render ------------------------------------------------------------

class Sensor(_Model):
    """EMVA 1288 sensor model (defaults: Sony IMX253MZR in a FLIR BFS-PGE-123S6P-C)."""

    exposure_ms: float = Field(60.0, gt=0, le=10000, description="exposure time (signal and dark charge grow with it)")
    quantum_efficiency: float = Field(0.6, gt=0, le=1, description=(
        "peak QE for light polarized along a pixel's polarizer (its transmission axis), so it includes the "
        "polarizer's Tmax; an EMVA 1288 measurement with unpolarized light reads half of it "
        "(0.6 -> 0.30 here: each pixel passes (1 + 1/ER)/2 of unpolarized light)"))
    full_well_e: float = Field(10500.0, gt=10, le=1e7, description="full-well capacity: the charge clips here")
    read_noise_e: float = Field(2.3, ge=0, le=1000, description="read noise (Gaussian std)")
    dark_current_e_per_s: float = Field(3.0, ge=0, le=1e6, description="dark current (its charge is Poisson, like "
                                        "the signal)")
    gain_dn_per_e: float | None = Field(None, description="system gain K; null = full well maps to full scale")
    black_level_dn: float = Field(16.0, ge=0, le=65535, description=(
        "offset added before the ADC, DN (like a camera's black level); it keeps the dark noise above 0 DN "
        "(EMVA 1288: at most 0.5 % of dark pixels at 0 DN; 0 clips the noise floor) and every reader "
        "subtracts it (meta.json records it); must stay below full scale"))
    prnu_pct: float = Field(0.5, ge=0, le=20, description="photo-response non-uniformity (std, %)")
    dsnu_e: float = Field(1.0, ge=0, le=1000, description="dark-signal non-uniformity (std, electrons)")
    extinction_ratio: float = Field(300.0, ge=1, le=1e6, description="polarizer Tmax/Tmin")
    burst: int = Field(1, ge=1, le=100, description="independent noise realisations of one render")
    fixed_pattern_seed: int = Field(1288, ge=0, description="seed of the PRNU/DSNU pattern (one physical sensor)")


class Render(_Model):
    spp: int = Field(16, ge=1, le=65536, description="samples per pixel")
    max_depth: int = Field(4, ge=1, le=64, description="longest light path of Mitsuba's path tracer (1: emitters "
                           "seen directly, 2: direct light, each more: one more bounce)")
    resolution_scale: float = Field(1.0, gt=0.01, le=1.0, description="scales the sensor's pixel count (the pitch grows; signal and noise per pixel stay those of the native pixel)")
    variant: Literal["auto", "llvm_ad_spectral_polarized", "scalar_spectral_polarized"] = Field(
        "auto", description="Mitsuba variant; auto: the LLVM one where libLLVM >= 16 is found, else the scalar one "
        "(with a warning)")
    sampler: Literal["multijitter", "ldsampler", "orthogonal", "stratified", "independent"] = Field(
        "multijitter", description="Mitsuba sampler; stratified ones spread the ring's LEDs evenly over the "
        "samples of a pixel (one emitter is picked per light sample)")
    marker_spp: int | None = Field(64, ge=1, le=65536, description=(
        "samples per pixel of a second render of the markers' neighbourhoods (each marker's box grown by "
        "marker_margin_px, rendered with the film's crop window and pasted into the spp frame; the same "
        "rays per pixel, so no seam, see docs/rendering.md); it lowers the render noise there at a fraction "
        "of the cost of a whole frame at that spp; a power of 4 with the multijitter sampler; a window of "
        "more than 2^25 samples (pixels x spp) is rendered in passes whose mean it takes (memory); null = off"))
    marker_margin_px: float = Field(4.0, ge=0, le=1000, description=(
        "per-angle pixels added on every side of each marker's ground-truth box for the marker_spp render"))
    marker_light_sampling: Literal["all", "one"] = Field("all", description=(
        "next-event estimation of the marker_spp windows: all = every light (each LED of the ring, the "
        "ambient) sampled at each of the first all_lights_depth surfaces a camera ray meets (moldsim_path, "
        "JIT variant only); one = one light picked per sample, as Mitsuba's path (and the frame at spp); the "
        "same expectation, see docs/rendering.md"))
    all_lights_depth: int = Field(1, ge=1, le=16, description=(
        "with marker_light_sampling: all, how many vertices of a path (1 = the surface the camera sees) "
        "sample every light; deeper ones pick one"))
    first_vertex_splits: int = Field(1, ge=1, le=16, description=(
        "with marker_light_sampling: all, how many BSDF samples continue each path from the surface the "
        "camera sees (each weighted 1/n): more samples of the indirect light there at ~n times its cost "
        "(measured: not a clear gain, docs/rendering.md)"))

    @model_validator(mode="after")
    def _check_marker_spp(self):
        # Mitsuba's multijitter sampler rounds a count that is not a square up (32 -> 35), and
        # measured here windows at 36 spp were noisier than at 16 (64 and 256 behave): powers of 4.
        m = self.marker_spp
        if m is not None and self.sampler == "multijitter" and not is_power_of_4(m):
            raise ValueError(f"render.marker_spp: {m} with the multijitter sampler must be a power of 4 "
                             "(4, 16, 64, 256, 1024, 4096, ...)")
        return self


def is_power_of_4(n: int) -> bool:
    """Whether ``n`` is 1, 4, 16, 64, ... (the sample counts the multijitter sampler keeps)."""
    return n > 0 and n & (n - 1) == 0 and (n.bit_length() - 1) % 2 == 0


class Scene(_Model):
    """One concrete scene: everything needed to render and annotate one sample."""

    panel: Panel = Panel()
    markers: Markers = Markers()
    camera: Camera = Camera()
    pose: Pose = Pose()
    lighting: Lighting = Lighting()
    sensor: Sensor = Sensor()
    render: Render = Render()

    @model_validator(mode="after")
    def _check(self):
        full_scale = (1 << self.camera.sensor.bit_depth) - 1
        if self.sensor.black_level_dn >= full_scale:
            raise ValueError(f"sensor.black_level_dn: {self.sensor.black_level_dn:g} leaves no signal range below "
                             f"the {self.camera.sensor.bit_depth}-bit full scale {full_scale} of camera.sensor.bit_depth")
        _check_markers_fit(self.markers, self.panel.size_mm)
        return self


def _check_markers_fit(markers: Markers, panel_size_mm: tuple[float, float]) -> None:
    """Markers that cannot be placed on the panel are refused when the scene is loaded."""
    w, h = panel_size_mm
    size = markers.geometry.size_mm
    if size > min(w, h):
        raise ValueError(f"markers.geometry.size_mm: a {size:g} mm marker does not fit the {w:g} x {h:g} mm panel")
    if markers.layout == "explicit":
        for k, m in enumerate(markers.explicit):
            x, y = m.position_mm
            if abs(x) > w / 2 or abs(y) > h / 2:
                raise ValueError(f"markers.explicit.{k}.position_mm: ({x:g}, {y:g}) is off the {w:g} x {h:g} mm "
                                 "panel (centred at 0, 0)")
        return
    lay = markers.random
    hw, hh = lay.placement_half_extent(panel_size_mm)
    if hw <= 0 or hh <= 0:
        raise ValueError(f"markers.random.margin_mm: {lay.margin_mm:g} mm leaves no room on the {w:g} x {h:g} mm panel")
    most = lay.max_count(panel_size_mm)
    if most is not None and lay.count > most:
        raise ValueError(f"markers.random.count: {lay.count} markers {lay.min_spacing_mm:g} mm apart do not fit the "
                         f"{2 * hw:g} x {2 * hh:g} mm placement area (at most {most}); lower count or "
                         "min_spacing_mm, or enlarge the panel or region_mm")
