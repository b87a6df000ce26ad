name: dead-end
description: >
  The corner situation: the path runs into a 3.2 m dead-end corridor, with walls on
  both sides; the rover U-turns inside, follows the outside and rejoins the path.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 26]]
world:
  obstacles:
    - wall: [[1.6, 4], [1.6, 14], [-1.6, 14], [-1.6, 4]]
timeout_s: 150
