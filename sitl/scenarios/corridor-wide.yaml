name: corridor-wide
description: >
  The goal is inside a 16 m x 16 m room whose only door is a 10 m corridor just
  wider than 2 r_S (2 r_S + 0.3 m = 2.773 m between the walls; r_S = 1.236 m for
  the default vehicle). The rover starts outside, 8 m before the corridor's mouth
  and 1 m off its centre line, converges onto the path and drives through: the
  SMZ fits in the corridor, so the walls' ends never enter the cone once the rover
  is on the centre line. Expected: reached.
start: {north: 1.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 30]]
world:
  obstacles:
    - wall: [[1.386, 8], [1.386, 18], [8, 18], [8, 34], [-8, 34], [-8, 18], [-1.386, 18], [-1.386, 8]]
expect: {outcomes: [reached]}
timeout_s: 60
