name: paper-fig5
description: >
  Reproduction of the paper's simulation (Figs. 5-8): Table 1 vehicle and gains
  (R = 0.1 m, L = 0.25 m, w_max = 10 pi, k3 = 3.5, k_delta = 1, k_k = 1),
  u_d = 2 m/s, B_S = 0.5 m; the rover starts off the path, converges, meets a
  polygonal obstacle with a salient angle across the path, contours it and rejoins.
  The paper's exact path is not published; this one has the same ingredients.
start: {north: -6.0, east: -4.0, heading_deg: 0}
path:
  waypoints: [[0, 0], [0, 15], [8, 25], [8, 45]]
  fillet_radius_m: 5.0
world:
  obstacles:
    - polygon: [[1.5, 17.5], [4.0, 19.0], [6.5, 21.5], [5.0, 23.5], [2.5, 22.5]]
vehicle:
  wheel_radius_m: 0.1
  half_track_m: 0.25
  wheel_speed_max_rad_s: 31.4159265
guidance:
  cruise_speed_m_s: 2.0
  k3: 3.5
  k_delta: 1.0
  k_k: 1.0
  safety_margin_m: 0.5
timeout_s: 90
