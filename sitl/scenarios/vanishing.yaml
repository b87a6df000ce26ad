name: vanishing
description: >
  A box that vanishes while the rover contours it (paper Fig. 8f): the stored C_OA
  survives it and the rover finishes the turn round it before rejoining the path.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 25]]
world:
  obstacles:
    - polygon: [[-1.2, 10.5], [-1.2, 13.5], [1.8, 13.5], [1.8, 10.5]]
      vanish_s: 7.0
timeout_s: 60
