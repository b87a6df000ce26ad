name: moving-crossing
description: >
  A 0.5 m pillar crosses the straight path from the right (south) at 1 m/s on a
  collision course: without sensing it would hit the rover at east = 15 m. The
  tracker (core.tracking) estimates its velocity: the SMZ picks the side behind its
  motion (right, south) with r_S grown by the closing speed, and the safety filter
  keeps B_S from the region the pillar sweeps within the horizon (core.moving). The
  rover passes behind it and rejoins the path. (Without the tracker this crossing
  collided at 1 m/s: the rover turned the way the pillar was going.)
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 30]]
world:
  obstacles:
    - circle: {center: [-9.6, 15.0], radius: 0.5}
      velocity: [1.0, 0.0]
expect: {outcomes: [reached]}
timeout_s: 60
