# The paper's conditions (Ibarra Ibaibarriaga et al.): a FLIR BFS-PGE-123S6P-C (IMX253MZR)
# with a 25 mm lens and a narrow-angle white LED ring light, CFRP pieces with molded
# 20x20 mm crosses at 500-600 mm, at least one marker per image; markers far from the
# light's centre are poorly lit. Full sensor resolution, 10-frame bursts (Table 3).
# Units: mm, degrees; exposure in ms.
name: paper
description: Paper conditions - 500-600 mm, ring light, CFRP, full resolution, 10-frame bursts.
seed: 2024
panel:
  size_mm: [500, 400]
  thickness_mm: 4
  curvature_radius_mm: {choice: [null, null, 1500, 3000]}
  material:
    resin_roughness: {range: [0.04, 0.1]}
    fibre_weight: {range: [0.06, 0.2]}
    weave: {pattern: twill_2x2, tow_width_mm: {range: [2.5, 4.0]}, angle_deg: {range: [-45, 45]}}
markers:
  layout: random
  random:
    count: {range: [1, 4]}
    min_spacing_mm: 45
    rotation_deg: [0, 90]
    region_mm: [260, 190]
  geometry: {size_mm: 20, bar_width_mm: 0.5, height_mm: 1.5, draft_deg: {range: [3, 8]}, fillet_mm: 0.05}
camera:
  model: FLIR BFS-PGE-123S6P-C
  sensor: {width_px: 4096, height_px: 3000, pixel_pitch_mm: 0.00345, bit_depth: 12, mosaic_layout: [[90, 45], [135, 0]]}
  lens: {focal_length_mm: 25, f_number: 8, distortion: {k1: -0.02}}
pose:
  distance_mm: {range: [500, 600]}
  tilt_deg: {range: [0, 20]}
  tilt_azimuth_deg: {range: [0, 360]}
  roll_deg: {range: [-30, 30]}
lighting:
  ring: {led_count: 16, radius_mm: 40, beam_angle_deg: 20, power_w: 0.03}
  ambient: {illuminance_lux: {range: [0, 20]}}
sensor:
  exposure_ms: 60
  burst: 10
render:
  spp: 16
  max_depth: 4
  resolution_scale: 1.0
  # the markers' windows at 1024 spp (the default is 64): the walls are lit mostly by light the
  # panel reflects into them, which a path tracer finds in rare bright samples, and that noise is
  # the same in every frame of a burst (a camera has none): with 1024 instead of 64, Table 3's
  # raw-mosaic rate read 0.78 -> 0.88 on six sets, kept-off centres 23 -> 10 (docs/validation.md,
  # session 25); generation ~1.6x slower
  marker_spp: 1024
