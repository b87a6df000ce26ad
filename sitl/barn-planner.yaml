# BARN with the planner on (issue 18): sitl/barn.yaml's Jackal, gains and lidar, plus
#   smz-rover scenario batch ../shared/benchmarks/barn --jobs 2 --config sitl/barn-planner.yaml --out OUT
# Tuning (docs/planner.md): the forbidden band is the footprint alone (clearance_margin_m
# 0; the safety filter holds B_S = 0.37 m on every step), searched at the map's 5 cm (a
# 10 cm search takes each block's lowest clearance and closes BARN's 0.75-0.85 m
# passages), a map that keeps what it saw for 30 s (BARN's cylinders do not move; with
# 5 s the walls fade and the planner routes through them), and a preferred clearance of
# 0.6 m (r_S at 1 m/s is 0.55 m).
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
  loop_rate_hz: 100.0
planner:
  enabled: true
  clearance_margin_m: 0.0
  search_resolution_m: 0.05
  decay_s: 30.0
  preferred_clearance_m: 0.6
  squeeze_clearance_m: 0.25
  unknown_cost: 2.0
  release_wound_smz: true
