# BARN with the planner and 1 deg sectors (issue 18, item 4): sitl/barn-planner.yaml
# with a 360 x 1 deg scan, which the simulator sends as five OBSTACLE_DISTANCE messages
# of 72 sectors (angle_offset 0, 72, 144, 216, 288 deg) and the service merges into one
# set of readings; BARN's Jackal carries a 270 deg, 720-beam lidar. Results:
# docs/results/barn-planner.md, BENCHMARKS.md.
extends: barn-planner.yaml
sensors:
  lidar:
    sectors: 360
    increment_deg: 1
