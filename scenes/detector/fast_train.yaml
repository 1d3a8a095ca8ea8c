# Training/validation data of the fast detector (docs/fast_detector.md): the default scenario
# widened to every condition the detector is meant for (300-1500 mm, tilt 0-30 deg, ring power
# x0.3-1.7, some ambient light, crosses and dots), rendered at a quarter of the sensor's pixel
# count (1024x750 mosaic, per-angle 512x375 = the detector's input grid) at 8 spp.
# Seeds: train/val use scenario seed 1200 (split 85/15 by the trainer); the held-out set
# (fast_heldout.yaml) uses seed 1399, which no decision looked at (1299 held out the first
# weights). Renders at half the pixel count (--set render.resolution_scale=0.5) use seed 1201.
# Units: mm, degrees, ms.
name: fast_train
description: Crosses and dots, 300-1500 mm, tilt 0-30 deg, ring power 0.01-0.05 W, quarter pixel count, 8 spp.
seed: 1200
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
  ring: {led_count: 16, radius_mm: 40, beam_angle_deg: 20, power_w: {range: [0.01, 0.05]}}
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
