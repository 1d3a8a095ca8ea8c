"""The one function that turns a scene instance into a Mitsuba scene dict.

Scene units are millimetres; radiometric quantities are W, W/sr, W/(mm^2 sr), per nm
of wavelength. The renderer then returns, per pixel, the Stokes vector of the radiance
weighted by the camera's relative photon response r(lambda) (see
:func:`simgen.spectra.camera_response`); :mod:`simgen.sensor` turns that into electrons.

Needs ``mitsuba`` with a variant already set (:func:`simgen.render.select_variant`).
"""

from __future__ import annotations

import math

import numpy as np

from simgen import geometry, spectra
from simgen.instance import SceneInstance
from simgen.materials import cfrp_bsdf, resin_bsdf, weave_uv_scale
from simgen.mitsuba_plugins import register, response_properties

#: Spot falloff: full intensity inside BEAM_INNER * half-angle, linear (Mitsuba's ramp)
#: down to 0 at BEAM_OUTER * half-angle, so intensity is 1/2 at the half-angle.
BEAM_INNER, BEAM_OUTER = 0.6, 1.4


def spot_angles(beam_angle_deg: float) -> tuple[float, float]:
    """``(beam_width, cutoff_angle)`` in degrees of Mitsuba's ``spot`` for a full-width-at-
    half-maximum cone angle."""
    half = beam_angle_deg / 2.0
    return BEAM_INNER * half, min(BEAM_OUTER * half, 89.0)


def spot_solid_angle(beam_width_deg: float, cutoff_deg: float) -> float:
    """Integral of Mitsuba's spot falloff over the sphere (sr): ``2 pi int f(t) sin t dt``."""
    tb, tc = math.radians(beam_width_deg), math.radians(cutoff_deg)
    t = np.linspace(0.0, tc, 4001)
    f = np.where(t <= tb, 1.0, (tc - t) / max(tc - tb, 1e-12))
    return float(2 * math.pi * np.trapezoid(f * np.sin(t), t))


def illuminant_mixture(scene) -> list[tuple[str, float]]:
    """The SPDs wavelengths are importance-sampled for, with mixture weights: the ring
    light (the main light, weight 1) and any other light (weight 0.25)."""
    lit = scene.lighting
    out = []
    if lit.ring.enabled and lit.ring.power_w > 0:
        out.append((lit.ring.spectrum, 1.0))
    for o in lit.overhead:
        out.append((o.spectrum, 0.25 if out else 1.0))
    if lit.ambient.illuminance_lux > 0:
        out.append((lit.ambient.spectrum, 0.25 if out else 1.0))
    return out


def _spectrum(name: str, scale: float) -> dict:
    wl, s = spectra.normalized_spd(name)
    return {"type": "irregular", "wavelengths": ",".join(f"{w:g}" for w in wl),
            "values": ",".join(f"{v * scale:.6g}" for v in s)}


def _transform(M: np.ndarray):
    import mitsuba as mi

    return mi.ScalarTransform4f(np.asarray(M, dtype=np.float64).tolist())


def scene_to_mitsuba(inst: SceneInstance, use_python_plugins: bool = True) -> dict:
    """The Mitsuba scene dict of a scene instance.

    Parameters
    ----------
    inst : the scene instance (markers placed, camera resolved).
    use_python_plugins : use ``moldsim_camera`` + ``moldsim_stokes`` (JIT variants).
        ``False`` builds the stock ``perspective``/``thinlens`` + ``stokes`` pair for the
        scalar fallback (no lens distortion, sRGB-based Stokes; see :mod:`simgen.render`).
    """
    import mitsuba as mi

    scene = inst.scene
    cam = inst.camera
    wl, r = spectra.camera_response()
    resp = response_properties(wl, r, [(*spectra.normalized_spd(n), w) for n, w in illuminant_mixture(scene)])
    film = {"type": "hdrfilm", "width": cam.width, "height": cam.height, "rfilter": {"type": "box"},
            "pixel_format": "rgb", "component_format": "float32"}
    sampler = {"type": scene.render.sampler, "sample_count": scene.render.spp}
    path = {"type": "path", "max_depth": scene.render.max_depth, "hide_emitters": False}
    if use_python_plugins:
        register()
        K = cam.K
        k1, k2, p1, p2, k3 = (float(v) for v in cam.dist)
        sensor = {"type": "moldsim_camera", "to_world": _transform(cam.camera_to_world),
                  "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
                  "k1": k1, "k2": k2, "p1": p1, "p2": p2, "k3": k3,
                  "aperture_radius": cam.aperture_radius_mm, "focus_distance": cam.focus_distance_mm,
                  "film": film, "sampler": sampler, **resp}
        integrator = {"type": "moldsim_stokes", "inner": path, **resp}
    else:
        flip = np.diag([-1.0, -1.0, 1.0, 1.0])  # Mitsuba's camera axes: x left, y up
        fov = math.degrees(2 * math.atan(cam.width / 2.0 / cam.K[0, 0]))
        sensor = {"type": "thinlens" if cam.aperture_radius_mm > 0 else "perspective",
                  "to_world": _transform(cam.camera_to_world @ flip), "fov": fov, "fov_axis": "x",
                  "principal_point_offset_x": float((cam.K[0, 2] - (cam.width - 1) / 2) / cam.width),
                  "principal_point_offset_y": float((cam.K[1, 2] - (cam.height - 1) / 2) / cam.height),
                  "film": film, "sampler": sampler}
        if cam.aperture_radius_mm > 0:
            sensor.update(aperture_radius=cam.aperture_radius_mm, focus_distance=cam.focus_distance_mm)
        integrator = {"type": "stokes", "inner": path}

    mat = scene.panel.material
    uv = mi.ScalarTransform3f().rotate(-mat.weave.angle_deg).scale([weave_uv_scale(mat.weave)] * 2)
    cfrp = cfrp_bsdf(mat, mi.Bitmap, uv)
    panel_bsdf = cfrp
    if scene.panel.reference_albedo is not None:  # a Lambertian calibration target
        panel_bsdf = {"type": "diffuse", "reflectance": {"type": "spectrum", "value": scene.panel.reference_albedo}}
    out: dict = {"type": "scene", "integrator": integrator, "sensor": sensor,
                 "panel": {"type": "ply", "filename": str(geometry.panel_mesh_path(scene.panel)), "bsdf": panel_bsdf}}

    g = scene.markers.geometry
    embed = geometry.marker_embed_mm(scene.panel, g)
    marker_bsdf = cfrp if scene.markers.material == "cfrp" else resin_bsdf(mat)
    for m in inst.markers:
        out[f"marker_{m.marker_id:03d}"] = {
            "type": "ply", "filename": str(geometry.marker_mesh_path(m.shape, g, embed)),
            "to_world": _transform(m.to_world), "bsdf": marker_bsdf}

    ring = scene.lighting.ring
    if inst.leds:
        beam, cutoff = spot_angles(ring.beam_angle_deg)
        intensity = ring.power_w / spot_solid_angle(beam, cutoff)  # W/sr on the axis
        for k, led in enumerate(inst.leds):
            up = np.cross(led.direction, [1.0, 0.0, 0.0])
            if np.linalg.norm(up) < 1e-6:
                up = np.array([0.0, 1.0, 0.0])
            out[f"led_{k:03d}"] = {
                "type": "spot", "beam_width": beam, "cutoff_angle": cutoff,
                "intensity": _spectrum(ring.spectrum, intensity),
                "to_world": mi.ScalarTransform4f().look_at(origin=led.position.tolist(),
                                                           target=(led.position + led.direction).tolist(),
                                                           up=up.tolist())}
    amb = scene.lighting.ambient
    if amb.illuminance_lux > 0:
        # Uniform sky of radiance L gives E = pi L on a horizontal surface; lux -> W via efficacy.
        e_w_per_mm2 = amb.illuminance_lux / spectra.luminous_efficacy(amb.spectrum) * 1e-6
        out["ambient"] = {"type": "constant", "radiance": _spectrum(amb.spectrum, e_w_per_mm2 / math.pi)}
    for k, o in enumerate(scene.lighting.overhead):
        w, h = o.size_mm
        radiance = o.power_w / (math.pi * w * h)  # Lambertian: P = pi L A
        M = np.eye(4)
        M[:3, :3] = np.diag([w / 2, -h / 2, -1.0])  # rectangle is [-1, 1]^2, normal +z -> face down
        M[:3, 3] = o.position_mm
        out[f"overhead_{k:02d}"] = {"type": "rectangle", "to_world": _transform(M),
                                    "emitter": {"type": "area", "radiance": _spectrum(o.spectrum, radiance)}}
    return out


def window_integrator(scene_dict: dict, render) -> dict | None:
    """The integrator dict for the markers' ``marker_spp`` windows, or None to render them
    with the scene's own (``render.marker_light_sampling: one``, or a scene dict built
    without the Python plugins, whose stock ``stokes`` integrator cannot wrap
    ``moldsim_path``, or a ``max_depth`` beyond
    :data:`simgen.mitsuba_path.MAX_UNROLLED_DEPTH`).

    ``render`` is the scene's :class:`simgen.schema.Render`. The windows keep the frame's
    ``moldsim_stokes`` (its camera response) round ``moldsim_path``
    (:mod:`simgen.mitsuba_path`: every light sampled at the first ``all_lights_depth``
    vertices), with the frame's ``max_depth``: the same expectation as the frame's
    ``path``, less noise where the LEDs glint.
    """
    from simgen.mitsuba_path import MAX_UNROLLED_DEPTH

    integrator = scene_dict["integrator"]
    if (render.marker_light_sampling != "all" or integrator.get("type") != "moldsim_stokes"
            or render.max_depth > MAX_UNROLLED_DEPTH):  # a longer path: the loop is unrolled
        return None
    inner = {"type": "moldsim_path", "max_depth": render.max_depth,
             "all_lights_depth": min(render.all_lights_depth, render.max_depth),
             "first_vertex_splits": render.first_vertex_splits}
    return {**integrator, "inner": inner}
