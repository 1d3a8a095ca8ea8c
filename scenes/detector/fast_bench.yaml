# The speed benchmark's frame (benchmarks/bench_fast_detect.py): four crosses at 550 mm on the
# default twill panel, a full-resolution 4096 x 3000 mosaic, as a camera delivers it. Not used
# for training or for any accuracy figure. Units: mm, degrees, ms.
name: fast_bench
description: Four crosses, 550 mm, full-resolution 4096x3000 mosaic, 2 spp.
seed: 1350
panel:
  size_mm: [400, 300]
  thickness_mm: 3
  material:
    weave: {pattern: twill_2x2, tow_width_mm: 3.0, angle_deg: 5}
markers:
  layout: explicit
  explicit:
    - {position_mm: [-50, -35], rotation_deg: 12}
    - {position_mm: [55, -40], rotation_deg: 40}
    - {position_mm: [-45, 45], rotation_deg: 67}
    - {position_mm: [50, 38], rotation_deg: 81}
  geometry: {size_mm: 20, bar_width_mm: 0.5, height_mm: 1.5, draft_deg: 5, fillet_mm: 0.05}
camera:
  model: FLIR BFS-PGE-123S6P-C
  sensor: {width_px: 4096, height_px: 3000, pixel_pitch_mm: 0.00345, bit_depth: 12, mosaic_layout: [[90, 45], [135, 0]]}
  lens: {focal_length_mm: 25, f_number: 8, distortion: {k1: -0.02}}
pose:
  distance_mm: 550
  tilt_deg: 8
  tilt_azimuth_deg: 30
  roll_deg: 5
lighting:
  ring: {led_count: 16, radius_mm: 40, beam_angle_deg: 20, power_w: 0.03}
sensor:
  exposure_ms: 60
  burst: 1
render:
  spp: 2
  max_depth: 4
  resolution_scale: 1.0
