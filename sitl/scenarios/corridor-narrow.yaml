name: corridor-narrow
description: >
  The goal is inside a 16 m x 16 m room whose only door is a 10 m corridor just
  narrower than 2 r_S (2 r_S - 0.3 m = 2.173 m between the walls; r_S = 1.236 m
  for the default vehicle). The rover starts outside, 8 m before the corridor's
  mouth, on its centre line. The SMZ does not fit in the corridor, so the rover
  turns away at the mouth and follows the room's outside wall: it must end in a
  safe stop or a timeout, never a collision (the safety filter, core.safety, keeps
  the clearance B_S whatever the SMZ asks).
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 30]]
world:
  obstacles:
    - wall: [[1.086, 8], [1.086, 18], [8, 18], [8, 34], [-8, 34], [-8, 18], [-1.086, 18], [-1.086, 8]]
expect: {outcomes: [stopped, timeout]}
timeout_s: 60
