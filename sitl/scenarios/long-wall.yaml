name: long-wall
description: A 14 m wall across the path; the rover goes round its nearer end.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 30]]
world:
  obstacles:
    - wall: [[-10, 12], [4, 12]]
timeout_s: 120
