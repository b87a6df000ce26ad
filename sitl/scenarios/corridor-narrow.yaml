name: corridor-narrow
description: >
  The goal is inside a 16 m x 16 m room whose only door is a 10 m corridor just
  narrower than 2 r_S (2 r_S - 0.3 m = 1.752 m between the walls; r_S = 1.026 m
  for the default vehicle). The rover starts outside, 8 m before the corridor's
  mouth, on its centre line. The SMZ does not fit in the corridor, so the rover
  turns away at the mouth and follows the room's outside wall: it must end in a
  safe stop or a timeout, never a collision (the clearance guard turns the rover
  in place rather than drive towards a reading nearer than B_S).
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 30]]
world:
  obstacles:
    - wall: [[0.876, 8], [0.876, 18], [8, 18], [8, 34], [-8, 34], [-8, 18], [-0.876, 18], [-0.876, 8]]
expect: {outcomes: [stopped, timeout]}
timeout_s: 60
