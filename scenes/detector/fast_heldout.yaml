# Held-out set of the fast detector (docs/fast_detector.md): a seed (1399) no decision used,
# and variations: tilt up to 30 deg, a dimmer ring (0.008-0.02 W per LED, vs 0.01-0.05 in
# training), 300-1500 mm. Generated once, scored once with the threshold chosen on validation.
# Seed 1299 held out the first weights (2026-12-17) and was looked at then (the decision to
# train on more data followed it), so the second weights are scored on 1399.
# Units: mm, degrees, ms.
name: fast_heldout
description: Held-out set of the fast detector, seed 1399, dimmer ring (0.008-0.02 W), 300-1500 mm, tilt 0-30 deg.
seed: 1399
panel:
  size_mm: [400, 300]
  thickness_mm: 3
  material:
    weave: {pattern: twill_2x2, tow_width_mm: 3.0, angle_deg: {range: [-10, 10]}}
markers:
  layout: random
  random:
    count: {range: [2, 6]}
    min_spacing_mm: 45
    rotation_deg: [0, 90]
    region_mm: [240, 170]
    shapes: [cross, cross, dot]
  geometry: {size_mm: 20, bar_width_mm: 0.5, height_mm: 1.5, draft_deg: 5, fillet_mm: 0.05}
camera:
  model: FLIR BFS-PGE-123S6P-C
  sensor: {width_px: 4096, height_px: 3000, pixel_pitch_mm: 0.00345, bit_depth: 12, mosaic_layout: [[90, 45], [135, 0]]}
  lens: {focal_length_mm: 25, f_number: 8, distortion: {k1: -0.02}}
pose:
  distance_mm: {range: [300, 1500]}
  tilt_deg: {range: [0, 30]}
  tilt_azimuth_deg: {range: [0, 360]}
  roll_deg: {range: [-45, 45]}
lighting:
  ring: {led_count: 16, radius_mm: 40, beam_angle_deg: 20, power_w: {range: [0.008, 0.02]}}
  ambient: {illuminance_lux: {range: [0, 1500]}}
sensor:
  exposure_ms: 60
  burst: 1
render:
  spp: 8
  max_depth: 4
  resolution_scale: 0.25
  # the markers' windows as when this scene's recorded figures were made (before 2026-12-18's
  # all-lights default): 256 spp, one light per sample (docs/rendering.md)
  marker_spp: 256
  marker_light_sampling: one
