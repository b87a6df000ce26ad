name: demo-u-trap
description: A U-shaped trap opening toward the rover (SPEC example); needs the wind gate.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 25]]
world:
  obstacles:
    - wall: [[4, 6], [4, 12], [-4, 12], [-4, 6]]
timeout_s: 120
