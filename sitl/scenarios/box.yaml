name: box
description: A 3 m box across a straight path.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 25]]
world:
  obstacles:
    - polygon: [[-1.2, 10.5], [-1.2, 13.5], [1.8, 13.5], [1.8, 10.5]]
timeout_s: 60
