name: moving-crossing
description: >
  A 0.5 m pillar crosses the straight path from the right (south) at 0.5 m/s on a
  collision course: without sensing it would hit the rover at east = 15 m. The rover
  sees it coming, turns left (away from where it first sees it, so ahead of the
  pillar), contours it across its bow and rejoins the path as the pillar moves on
  north. The SMZ certificate is for static obstacles (r_S has no term for the
  obstacle's speed): at 1 m/s the same crossing ends in a collision (the rover turns
  the way the pillar is going and the pillar catches up), so this file stays at 0.5 m/s.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 30]]
world:
  obstacles:
    - circle: {center: [-4.8, 15.0], radius: 0.5}
      velocity: [0.5, 0.0]
expect: {outcomes: [reached]}
timeout_s: 60
