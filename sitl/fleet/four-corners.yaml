name: four-corners
description: >
  Four rovers at the corners of a 16 m square, each going to the opposite corner: the
  four diagonals meet in the centre, where all four arrive at once (t = 5.7 s).
  Fleet on: everyone reaches its corner with footprints + B_S between every pair;
  fleet off: they collide in the centre.
timeout_s: 60
rovers:
  - id: sw
    start: {north: -8.0, east: -8.0, heading_deg: 45}
    path: {waypoints: [[-8, -8], [8, 8]]}
  - id: se
    start: {north: -8.0, east: 8.0, heading_deg: 315}
    path: {waypoints: [[-8, 8], [8, -8]]}
  - id: ne
    start: {north: 8.0, east: 8.0, heading_deg: 225}
    path: {waypoints: [[8, 8], [-8, -8]]}
  - id: nw
    start: {north: 8.0, east: -8.0, heading_deg: 135}
    path: {waypoints: [[8, -8], [-8, 8]]}
