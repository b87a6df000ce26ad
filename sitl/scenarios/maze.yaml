name: maze
description: >
  A small serpentine maze: two baffles inside an outer corridor, every free corridor
  2.55 m wide: 2 r_S + 0.08 m for the default vehicle (r_S = 1.236 m; 2 r_S +
  0.5 m when it was written, before the sector and motor-lag terms of issue 15).
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 30]]
world:
  obstacles:
    - wall: [[3.8, 4], [3.8, 26]]
    - wall: [[-3.8, 4], [-3.8, 26]]
    - wall: [[-3.8, 10], [1.25, 10]]
    - wall: [[3.8, 12.55], [-1.25, 12.55]]
    - wall: [[-3.8, 15.1], [1.25, 15.1]]
timeout_s: 180
