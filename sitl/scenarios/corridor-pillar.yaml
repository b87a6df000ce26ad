name: corridor-pillar
description: An 8 m corridor with a pillar just off its centre line.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 30]]
world:
  obstacles:
    - wall: [[4, 3], [4, 28]]
    - wall: [[-4, 3], [-4, 28]]
    - circle: {center: [0.3, 15], radius: 0.4}
timeout_s: 60
