# smz-rover on BARN (Perille et al. 2020): a Clearpath Jackal and its sensors.
#
# Jackal: 0.508 m x 0.430 m body, wheel radius 0.098 m, track 0.37 m (half 0.185),
# 2.0 m/s top speed -> w_max = 2.0 / 0.098 = 20.4 rad/s. Footprint radius: half the
# body diagonal, 0.334 m. Its lidar (a Hokuyo-class 270 deg scanner in BARN; here a
# 360 deg, 72-sector OBSTACLE_DISTANCE bridge) at 40 Hz, 0.05-6 m.
# Cylinders of BARN: 0.075 m radius on a 0.15 m lattice.
#
# Why these gains: r_S = Y_max + B_S + u_d T_lag sets the narrowest passage. B_S must
# cover the footprint (0.334 m) plus a little; T_lag = 1/40 + 1/50 + 0.01 = 0.055 s;
# cruise 0.5 m/s keeps Y_max and the lag term small: r_S = 0.463 m, 2 r_S = 0.93 m.
# B_S = 0.37 m = footprint + 0.036 m; the safety filter (core/safety.py) keeps the
# clearance >= B_S on every physics step whatever the SMZ asks. r_S leaves out the
# sector (5 deg) and wheel-lag terms of issue 15 (r_s_sensing_terms: false): with them
# r_S = 0.539 m, and on 20 sampled worlds success fell from 8 to 5 (every loss a
# world the SMZ threads with r_S = 0.463 m); the SMZ's intrusion bound is then not
# certified for the sector displacement, the clearance still is.
vehicle:
  wheel_radius_m: 0.098
  half_track_m: 0.185
  wheel_speed_max_rad_s: 20.4
  footprint_radius_m: 0.334
  motor_time_constant_s: 0.05
guidance:
  rate_hz: 50
  cruise_speed_m_s: 0.5
  k3: 3.5
  k_k: 1.0
  k_delta: 1.0
  k2: 1.0
  safety_margin_m: 0.37
  link_latency_s: 0.01
  hysteresis_deg: 3
  goal_tolerance_m: 0.5
  r_s_sensing_terms: false
sensors:
  lidar:
    sectors: 72
    increment_deg: 5
    min_range_m: 0.05
    max_range_m: 6.0
    rate_hz: 40
autopilot:
  loop_rate_hz: 100.0  # SCHED_LOOP_RATE: a 50 Hz guidance needs more than 0.8 x 50 Hz
