name: wall-orbit
description: 'Soak seed 2026 index 57 (smz-rover soak --seed 2026): an isolated 5.5 m straight wall (zero
  thickness) across a 23 m line, one polygon further on; every gap >= 2 r_S + 0.25 m. The rover engages
  the SMZ at t = 2.8 s and orbits the wall clockwise (side -1) for as long as it runs (200 s tried: avoiding
  98.6 % of ticks, never back on the path). Should be reached; it times out. A liveness bug of the leaving
  rule, not a safety one (clearance >= 0.59 m).'
start:
  heading_deg: 116.932
path:
  waypoints:
  - - 0.0
    - 0.0
  - - -14.548
    - 17.994
world:
  obstacles:
  - polygon:
    - - -9.194
      - 12.663
    - - -8.102
      - 11.531
    - - -7.927
      - 12.024
    - - -8.957
      - 13.896
    - - -9.634
      - 14.016
  - wall:
    - - -2.363
      - 2.442
    - - -2.782
      - 7.937
timeout_s: 120
seed: 756631135
guidance:
  rate_hz: 50.0
sensors:
  lidar:
    sectors: 24
    increment_deg: 15.0
  rangefinders:
  - orientation: 0
    fov_deg: 10.0
  - orientation: 1
    fov_deg: 10.0
  - orientation: 7
    fov_deg: 10.0
  noise_std_m: 0.014
expect:
  outcomes:
  - reached
autopilot:
  loop_rate_hz: 100.0  # SCHED_LOOP_RATE: a 50 Hz guidance needs more than 0.8 x 50 Hz
