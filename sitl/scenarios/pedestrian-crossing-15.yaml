name: pedestrian-crossing-15
description: >
  A pedestrian (a 0.3 m wide cylinder) at 1.5 m/s crosses the path from the right (south) on a collision course at east = 15 m. The tracker
  (core.tracking) estimates its velocity; the safety filter keeps B_S from the region
  it sweeps within the horizon, the SMZ grows r_S with the closing speed and passes
  behind it. Judged from the simulator's truth (tests/scenario/test_moving.py): no
  contact while the rover moves, the end reached, no capture.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 30]]
world:
  obstacles:
    - circle: {center: [-14.400, 15.000], radius: 0.15}
      velocity: [1.5000, 0.0000]
expect: {outcomes: [reached]}
timeout_s: 90
