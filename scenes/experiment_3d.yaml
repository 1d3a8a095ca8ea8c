# The paper's 3-D photogrammetric experiment (§4.4, §5.3) in simulation: a 3600 x 1300 mm
# CFRP part with 17 molded crosses; a polarimetric camera on a robot flange takes 5 views
# of each marker from 500-600 mm; a tracker measures the flange (0.045 mm); an eye-hand
# calibration maps camera to flange. `moldsim experiment scenes/experiment_3d.yaml --out DIR`.
# Units: mm, degrees. docs/experiment.md explains every key.
name: experiment_3d
description: Paper §4.4 - 17 markers on a 3600 x 1300 mm part, 5 views each from 500-600 mm, tracked flange.
seed: 2025
repeats: 4
part:
  size_mm: [3600, 1300]
  markers:   # (x, y) on the part's top face (part centred at 0, 0); two long rows and a middle row
    - {position_mm: [-1700, -560], rotation_deg: 0}
    - {position_mm: [-1020, -560], rotation_deg: 15}
    - {position_mm: [-340, -560], rotation_deg: 30}
    - {position_mm: [340, -560], rotation_deg: 45}
    - {position_mm: [1020, -560], rotation_deg: 60}
    - {position_mm: [1700, -560], rotation_deg: 75}
    - {position_mm: [-1700, 560], rotation_deg: 10}
    - {position_mm: [-1020, 560], rotation_deg: 25}
    - {position_mm: [-340, 560], rotation_deg: 40}
    - {position_mm: [340, 560], rotation_deg: 55}
    - {position_mm: [1020, 560], rotation_deg: 70}
    - {position_mm: [1700, 560], rotation_deg: 85}
    - {position_mm: [-1360, 0], rotation_deg: 5}
    - {position_mm: [-680, 0], rotation_deg: 20}
    - {position_mm: [0, 0], rotation_deg: 35}
    - {position_mm: [680, 0], rotation_deg: 50}
    - {position_mm: [1360, 0], rotation_deg: 65}
view_panel_mm: [500, 500]   # the patch of the part in each Mitsuba scene (a full view covers ~280 x 210 mm)
crop_px: [640, 640]         # only this window of the full-resolution sensor, round the marker, is rendered
views:
  per_marker: 5
  distance_mm: [500, 600]    # paper: at least 500 mm
  tilt_deg: [5, 12]          # the 5 views' azimuths are spread evenly round the marker
  roll_deg: [-30, 30]
  look_at_offset_mm: 20
robot:
  eye_hand_translation_mm: [0, -80, 150]   # camera centre in the flange frame
  eye_hand_rotation_deg: [0, 0, 0]
  # tracker: the paper's stated 0.045 mm, per axis; its rotation error from 0.045 mm over
  # coded targets ~250 mm apart on the gripper: 0.045/250 rad = 0.01 deg
  tracker: {position_sigma_mm: 0.045, rotation_sigma_deg: 0.01}
  eye_hand_error: {position_sigma_mm: 0.03, rotation_sigma_deg: 0.005}
measurement:
  boxes: detector       # the shipped fast detector, position-gated (docs/experiment.md "Boxes"); truth: the ground-truth boxes
  method: model
  image: dolp
  use_view: true
  frames: 1
  box_margin_px: 2
  exposure_fill: 0.8    # auto-exposure: near-normal views mirror the ring light and saturate at the 60 ms exposure
results:
  min_distance_mm: 1000
  bootstrap: 2000
view_scene:   # a simgen scene (scenes/paper.yaml's conditions, every value fixed)
  panel:
    thickness_mm: 4
    material: {resin_roughness: 0.06, fibre_weight: 0.12, weave: {pattern: twill_2x2, tow_width_mm: 3.0, angle_deg: 0}}
  markers:
    geometry: {size_mm: 20, bar_width_mm: 0.5, height_mm: 1.5, draft_deg: 5, fillet_mm: 0.05}
  camera:
    model: FLIR BFS-PGE-123S6P-C
    sensor: {width_px: 4096, height_px: 3000, pixel_pitch_mm: 0.00345, bit_depth: 12, mosaic_layout: [[90, 45], [135, 0]]}
    lens: {focal_length_mm: 25, f_number: 8, distortion: {k1: -0.02}}
  lighting:
    ring: {led_count: 16, radius_mm: 40, beam_angle_deg: 20, power_w: 0.03}
    ambient: {illuminance_lux: 10}
  sensor: {exposure_ms: 60}
  render: {spp: 16, max_depth: 4, resolution_scale: 1.0}
