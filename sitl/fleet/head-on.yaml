name: head-on
description: >
  Two rovers on the same line in opposite directions (closing at 2 u_d = 4 m/s), in an
  empty world: only the fleet channel tells them about each other (the simulators do
  not see other rovers). Fleet on: both avoid and reach their goals with at least
  footprints + B_S between them. Fleet off: they meet head-on and collide.
timeout_s: 40
rovers:
  - id: west
    start: {north: 0.0, east: 0.0, heading_deg: 90}
    path: {waypoints: [[0, 0], [0, 24]]}
  - id: east
    start: {north: 0.0, east: 24.0, heading_deg: 270}
    path: {waypoints: [[0, 24], [0, 0]]}
