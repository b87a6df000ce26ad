name: g-trap
description: A G-shaped trap, a U whose lower arm hooks inwards.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 28]]
world:
  obstacles:
    - wall: [[4.5, 6], [4.5, 14], [-4.5, 14], [-4.5, 6], [-1.5, 6], [-1.5, 9]]
timeout_s: 150
