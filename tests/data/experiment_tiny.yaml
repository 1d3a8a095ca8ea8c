# The experiment's CI configuration (tests/validation/test_experiment_e2e.py): 3 markers,
# 2 views each, 1/8 of the sensor's pixels in a 128 x 128 window, 2 spp.
name: experiment_tiny
seed: 7
repeats: 2
part:
  size_mm: [1400, 400]
  markers:
    - {position_mm: [-600, -100], rotation_deg: 0}
    - {position_mm: [0, 100], rotation_deg: 30}
    - {position_mm: [600, -100], rotation_deg: 60}
view_panel_mm: [200, 200]
crop_px: [1024, 1024]
views: {per_marker: 2, distance_mm: [500, 550], tilt_deg: [5, 10], roll_deg: [-20, 20], look_at_offset_mm: 5}
results: {min_distance_mm: 500, bootstrap: 200}
view_scene:
  lighting: {ambient: {illuminance_lux: 10}}
  render: {spp: 2, resolution_scale: 0.125}
