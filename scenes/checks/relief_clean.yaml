# Clean check of the relief refiner (issue 10): a flat textureless resin panel, ring light
# plus ambient light, no tilt, no distortion, seven crosses from the principal point out to
# the frame's corners (seen 0-13 degrees obliquely by perspective alone). Tilted variant:
# --set pose.tilt_deg=25. Units: mm, degrees, ms.
name: relief_clean
description: Seven crosses on a textureless panel, principal point to the corners, 550 mm, half resolution, 64 spp.
seed: 0
panel:
  size_mm: [400, 300]
  thickness_mm: 3
  material: {fibre_weight: 0.0}
markers:
  layout: explicit
  explicit:
    - {position_mm: [0, 0], rotation_deg: 0}
    - {position_mm: [120, 85], rotation_deg: 10}
    - {position_mm: [-120, 85], rotation_deg: 25}
    - {position_mm: [-120, -85], rotation_deg: 40}
    - {position_mm: [120, -85], rotation_deg: 55}
    - {position_mm: [120, 0], rotation_deg: 70}
    - {position_mm: [0, 85], rotation_deg: 5}
  geometry: {size_mm: 20, bar_width_mm: 0.5, height_mm: 1.5, draft_deg: 5, fillet_mm: 0.05}
camera:
  model: FLIR BFS-PGE-123S6P-C
  sensor: {width_px: 4096, height_px: 3000, pixel_pitch_mm: 0.00345, bit_depth: 12, mosaic_layout: [[90, 45], [135, 0]]}
  lens: {focal_length_mm: 25, f_number: 8}
pose:
  distance_mm: 550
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
