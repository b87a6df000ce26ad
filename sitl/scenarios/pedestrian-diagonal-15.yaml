name: pedestrian-diagonal-15
description: >
  A pedestrian (a 0.3 m wide cylinder) at 1.5 m/s crosses the path diagonally from the front right (south-east, 45 degrees) on a collision course at east = 15 m. The tracker
  (core.tracking) estimates its velocity; the safety filter keeps B_S from the region
  it sweeps within the horizon, the SMZ grows r_S with the closing speed and passes
  behind it. Judged from the simulator's truth (tests/scenario/test_moving.py): no
  contact while the rover moves, the end reached, no capture.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 30]]
world:
  obstacles:
    - circle: {center: [-10.182, 25.182], radius: 0.15}
      velocity: [1.0607, -1.0607]
expect: {outcomes: [reached]}
timeout_s: 90
