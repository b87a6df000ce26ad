name: wall-tip-stall
description: 'Soak seed 2026 index 131: a straight wall near the end of a 37.4 m line. While the rover
  contours the wall, the path''s virtual target runs on to the end of the open path (s = 37.41 m = path
  length), so the end-of-path slow-down sqrt(2 a_brake (s_end - s)) commands zero speed: the rover stops
  at t = 49 s at the wall''s tip, 3.7 m off the path and 4 m short of the goal, and stays there (target
  avoid, u = r = 0, not guarded) until the timeout: outcome stopped. Should be reached.'
start:
  heading_deg: 128.46
path:
  waypoints:
  - - 0.0
    - 0.0
  - - -16.815
    - 33.418
world:
  obstacles:
  - wall:
    - - -15.249
      - 31.382
    - - -19.412
      - 31.826
  - polygon:
    - - -2.008
      - 6.253
    - - -0.858
      - 4.99
    - - -0.053
      - 5.891
    - - -1.614
      - 6.86
  - circle:
      center:
      - -2.712
      - -1.285
      radius: 0.81
    vanish_s: 52.205
  - polygon:
    - - -6.022
      - 12.232
    - - -6.888
      - 11.919
    - - -7.304
      - 10.227
    - - -6.466
      - 10.058
  - polygon:
    - - -9.668
      - 16.658
    - - -8.999
      - 17.25
    - - -8.687
      - 19.264
    - - -9.326
      - 19.741
    - - -10.232
      - 18.907
    - - -10.346
      - 16.948
  - circle:
      center:
      - -8.637
      - 23.839
      radius: 0.88
timeout_s: 150
seed: 253145477
guidance:
  rate_hz: 50.0
  cruise_speed_m_s: 1.0
sensors:
  lidar:
    sectors: 36
    increment_deg: 10.0
  noise_std_m: 0.018
expect:
  outcomes:
  - reached
autopilot:
  loop_rate_hz: 100.0  # SCHED_LOOP_RATE: a 50 Hz guidance needs more than 0.8 x 50 Hz
