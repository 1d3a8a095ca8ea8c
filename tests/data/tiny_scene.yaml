# The tiny scene of the writer and reliability tests: 2 crosses, 1/16 of the sensor, 2 spp,
# 2-frame bursts (a sample renders in well under a second).
name: tiny
markers: {random: {count: 2, min_spacing_mm: 40, region_mm: [120, 90]}}
pose: {distance_mm: {range: [500, 600]}, tilt_deg: {range: [0, 10]}}
sensor: {burst: 2}
render: {spp: 2, resolution_scale: 0.0625, marker_spp: 4}  # the markers' windows at 4 spp: exercised, cheap
