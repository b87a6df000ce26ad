name: pedestrian-overtaking-05
description: >
  A pedestrian (a 0.3 m wide cylinder) at 0.5 m/s walks along the path ahead of the rover, the same way, slower: the rover follows it at its speed, its edge 2 r_S + B_S ahead, beyond the SMZ's reach (core.moving.follow_speed), or, when the SMZ engages before the tracker counts it as moving (slow: 0.8 m of travel to tell it from a static pillar), passes it (measured: passed, the end reached in 38.5 s; the timeout leaves room to follow it for 70 m). The tracker
  (core.tracking) estimates its velocity; the safety filter keeps B_S from the region
  it sweeps within the horizon, the SMZ grows r_S with the closing speed and passes
  behind it. Judged from the simulator's truth (tests/scenario/test_moving.py): no
  contact while the rover moves, the end reached, no capture.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 70]]
world:
  obstacles:
    - circle: {center: [0.000, 6.000], radius: 0.15}
      velocity: [0.0000, 0.5000]
expect: {outcomes: [reached]}
timeout_s: 200
