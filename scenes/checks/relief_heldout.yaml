# Held-out check of the relief refiner (issue 10): nothing in the refiner was tuned on it.
# As scenes/checks/relief_clean.yaml (textureless resin panel, ring + ambient light, no
# distortion, 64 spp, half resolution) but other marker positions and rotations, 620 mm
# away, and in the tilted variant a cylindrical panel: --set pose.tilt_deg=20
# --set panel.curvature_radius_mm=1500. Units: mm, degrees, ms.
name: relief_heldout
description: Seven crosses at other places and angles on a textureless panel, 620 mm, half resolution, 64 spp.
seed: 1
panel:
  size_mm: [400, 300]
  thickness_mm: 3
  material: {fibre_weight: 0.0}
markers:
  layout: explicit
  explicit:
    - {position_mm: [35, -20], rotation_deg: 13}
    - {position_mm: [-105, 70], rotation_deg: 33}
    - {position_mm: [-70, -95], rotation_deg: 48}
    - {position_mm: [135, -45], rotation_deg: 62}
    - {position_mm: [-140, 5], rotation_deg: 77}
    - {position_mm: [95, 100], rotation_deg: 21}
    - {position_mm: [20, 95], rotation_deg: 84}
  geometry: {size_mm: 20, bar_width_mm: 0.5, height_mm: 1.5, draft_deg: 5, fillet_mm: 0.05}
camera:
  model: FLIR BFS-PGE-123S6P-C
  sensor: {width_px: 4096, height_px: 3000, pixel_pitch_mm: 0.00345, bit_depth: 12, mosaic_layout: [[90, 45], [135, 0]]}
  lens: {focal_length_mm: 25, f_number: 8}
pose:
  distance_mm: 620
  tilt_deg: 0
lighting:
  ring: {led_count: 16, radius_mm: 40, beam_angle_deg: 20, power_w: 0.03}
  ambient: {illuminance_lux: 3000}
sensor:
  exposure_ms: 30
  burst: 10
render:
  spp: 64
  max_depth: 4
  resolution_scale: 0.5
  # the markers' windows as when this scene's recorded figures were made (before 2026-12-18's
  # all-lights default): 256 spp, one light per sample (docs/rendering.md)
  marker_spp: 256
  marker_light_sampling: one
