name: pedestrian-head-on-05
description: >
  A pedestrian (a 0.3 m wide cylinder) at 0.5 m/s walks along the path towards the rover, head-on. The tracker
  (core.tracking) estimates its velocity; the safety filter keeps B_S from the region
  it sweeps within the horizon, the SMZ grows r_S with the closing speed and passes
  behind it. Judged from the simulator's truth (tests/scenario/test_moving.py): no
  contact while the rover moves, the end reached, no capture.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 30]]
world:
  obstacles:
    - circle: {center: [0.000, 28.000], radius: 0.15}
      velocity: [0.0000, -0.5000]
expect: {outcomes: [reached]}
timeout_s: 90
