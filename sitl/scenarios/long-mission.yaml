name: long-mission
description: >
  A 310 m survey mission: five legs joined by 4 m fillets (four corners, turning
  both ways), with a few obstacles on the way: a 3 m box on the first leg, a pillar
  just off the second, a wall across the third and a box just after the last corner.
  Checks that path following, avoidance and rejoining hold over a long run.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 80], [40, 80], [40, 10], [80, 10], [80, 90]]
  fillet_radius_m: 4.0
world:
  obstacles:
    - polygon: [[-1.2, 30.5], [-1.2, 33.5], [1.8, 33.5], [1.8, 30.5]]
    - circle: {center: [20.0, 80.4], radius: 0.6}
    - wall: [[42.5, 45.0], [37.0, 45.0]]
    - polygon: [[79.0, 20.0], [79.0, 22.0], [81.5, 22.0], [81.5, 20.0]]
expect: {outcomes: [reached]}
timeout_s: 240
