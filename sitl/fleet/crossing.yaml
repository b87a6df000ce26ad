name: crossing
description: >
  Two rovers whose paths cross at right angles in the middle of an empty world, both
  arriving at the crossing at t = 6 s. Fleet on: they avoid each other and reach
  their goals with footprints + B_S between them; fleet off: they collide at the
  crossing.
timeout_s: 40
rovers:
  - id: south
    start: {north: -12.0, east: 0.0, heading_deg: 0}
    path: {waypoints: [[-12, 0], [12, 0]]}
  - id: west
    start: {north: 0.0, east: -12.0, heading_deg: 90}
    path: {waypoints: [[0, -12], [0, 12]]}
