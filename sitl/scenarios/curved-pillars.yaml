name: curved-pillars
description: A curved path (4 m fillets) past two pillars standing on it.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 10], [10, 20], [10, 32]]
  fillet_radius_m: 4.0
world:
  obstacles:
    - circle: {center: [4.4, 15.1], radius: 0.5}
    - circle: {center: [10.2, 26], radius: 0.6}
timeout_s: 90
