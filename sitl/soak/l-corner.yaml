name: l-corner
description: 'Soak seed 2026 index 89, with perfect sensing (72 x 5 deg lidar, no noise, no dropouts):
  the rover contours an L-shaped wall into its inside corner; the closest impact switches to the second
  arm, already inside the zone, and the clearance guard stops it at 0.474 m (B_S = 0.5 m; intrusion 0.404
  m against the bound Y_max + u_d T_lag = 0.362 m). Reached, no collision: the single-obstacle certificate
  does not cover a concave corner even when every passage is >= 2 r_S.'
start:
  heading_deg: 334.024
path:
  waypoints:
  - - 0.0
    - 0.0
  - - 13.183
    - -8.402
  - - 16.487
    - -19.141
  - - 29.682
    - -17.92
  fillet_radius_m: 2.638
world:
  obstacles:
  - wall:
    - - 21.294
      - -15.152
    - - 22.4
      - -18.872
    - - 19.447
      - -19.75
  - circle:
      center:
      - 14.734
      - -8.14
      radius: 0.572
  - wall:
    - - 10.086
      - -3.364
    - - 8.604
      - -5.859
    - - 5.602
      - -4.075
  - polygon:
    - - 25.863
      - -17.019
    - - 26.045
      - -18.297
    - - 26.37
      - -18.693
    - - 26.704
      - -18.055
    - - 26.659
      - -16.719
    - - 26.204
      - -15.952
    vanish_s: 20.725
  - polygon:
    - - 15.686
      - -17.619
    - - 15.398
      - -16.016
    - - 14.091
      - -14.96
    - - 13.717
      - -15.922
    - - 14.802
      - -17.85
timeout_s: 60.12
seed: 789106485
guidance:
  rate_hz: 50.0
sensors:
  lidar:
    sectors: 72
    increment_deg: 5.0
    rate_hz: 20.0
  noise_std_m: 0.0
  dropout_prob: 0.0
expect:
  outcomes:
  - reached
autopilot:
  loop_rate_hz: 100.0  # SCHED_LOOP_RATE: a 50 Hz guidance needs more than 0.8 x 50 Hz
