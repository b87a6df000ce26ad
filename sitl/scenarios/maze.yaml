name: maze
description: >
  A small serpentine maze: two baffles inside an outer corridor, every free corridor
  2 r_S + 0.5 m = 2.972 m wide for the default vehicle (r_S = 1.236 m).
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 30]]
world:
  obstacles:
    - wall: [[3.8, 4], [3.8, 26]]
    - wall: [[-3.8, 4], [-3.8, 26]]
    - wall: [[-3.8, 10], [0.828, 10]]
    - wall: [[3.8, 12.972], [-0.828, 12.972]]
    - wall: [[-3.8, 15.944], [0.828, 15.944]]
timeout_s: 180
