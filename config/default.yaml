# smz-rover service configuration: the defaults, with the paper's Table 1 vehicle.
# Every key is optional; unknown keys are an error. Frames: [north, east] metres,
# headings in degrees clockwise from north (the autopilot's local frame).

vehicle_id: rover1              # telemetry key space smz/<vehicle_id>/...

vehicle:
  wheel_radius_m: 0.1           # R
  half_track_m: 0.25            # L (half the distance between the wheels)
  wheel_speed_max_rad_s: 31.41592653589793  # w_max = 10 pi
  footprint_radius_m: 0.3       # circle around the reference point that covers the body
  motor_time_constant_s: 0.05   # simulator only: first-order wheel lag

guidance:
  rate_hz: 20                   # guidance tick, 1..50 Hz
  cruise_speed_m_s: 2.0         # u_d, must be <= u_max (10)
  k3: 3.5                       # heading gain, (10) and (18)
  k_k: 1.0                      # virtual-target gain
  k_delta: 1.0                  # approach-angle slope
  theta_a_deg: 90               # asymptotic approach angle theta_A
  k2: 1.0                       # K_2 of (17)-(18): gain of the unsaturated reference law
  safety_margin_m: 0.5          # B_S: clearance wanted from the reference point
  link_latency_s: 0.01          # measured link latency, part of T_lag
  lag_s: null                   # T_lag override; null = sensor period + 1/rate_hz + latency
  hysteresis_deg: 3             # cone hysteresis on leaving avoidance
  brake_decel_m_s2: 1.0         # end-of-path slow-down
  goal_tolerance_m: 0.3         # "reached" within this distance of the last waypoint
  y_max_source: closed_loop     # closed_loop (simulated, 0.21 m here) or paper (eq 21)
  r_s_sensing_terms: true       # r_S budgets sector width and wheel lag (issue 15)
  impact_expiry_s: 1.0          # a stored C_OA with nothing seen within r_S expires

sensors:
  lidar:                        # OBSTACLE_DISTANCE from a lidar bridge component
    enabled: true
    component_id: 158
    sectors: 72
    increment_deg: 5
    angle_offset_deg: 0
    min_range_m: 0.05
    max_range_m: 12.0
    rate_hz: 10
    endpoint: null              # a second link for range messages only (wiring (c), docs/service.md)
    frame: body                 # body (as ArduPilot reads it, frame field ignored), north, auto
  rangefinders: []              # DISTANCE_SENSORs: [{orientation: 0..7, min_range_m, max_range_m, fov_deg, rate_hz}]
  rangefinder_component_id: 1
  noise_std_m: 0.0              # simulator only
  dropout_prob: 0.0             # simulator only

path:
  source: local                 # local ([north, east] m), global ([lat, lon] deg), mission
  waypoints: []
  fillet_radius_m: 1.0
  closed: false

mavlink:
  endpoint: udpin:127.0.0.1:14550   # udpin/udpout/tcpin/tcp:HOST:PORT or serial:DEVICE:BAUD
  system_id: 1
  component_id: 191             # MAV_COMP_ID_ONBOARD_COMPUTER
  autopilot_system_id: 1
  autopilot_component_id: 1
  signing_key_file: null        # 32 raw bytes or 64 hex digits: sign what we send
  signing_passphrase_file: null # or a passphrase: key = SHA-256 of it, as MAVProxy's `signing setup`
  require_signing: false        # drop every incoming frame not signed with that key

service:
  engage: wait                  # wait for the operator's GUIDED, or auto: set GUIDED at start
  on_end: hold                  # at the end of the path: hold (switch to HOLD) or wait
  failsafe_hold: false          # also switch to HOLD on a failsafe (a stop is always sent)
  arm_at_start: false           # simulation only: arming a real rover is the operator's call
  pose_timeout_s: 0.3
  range_timeout_s: 0.5
  link_timeout_s: 2.0
  state_dir: /var/lib/smz-rover  # `run` writes status.json here, nothing else anywhere
  state_interval_s: 30          # how often status.json is rewritten (also at start and exit)

telemetry:
  enabled: false
  rate_hz: 10
  mode: peer
  connect: []
  listen: []
  scouting: false
  config_file: null
  queue_size: 64
  inject_delay_s: 0.0           # tests only: hold each state sample this long before sending
  tls: null                     # {ca, cert, key}: mutual TLS on every endpoint (docs/fleet.md)
  access_control: null          # {rovers, dashboards, routers}: zenoh access control from them
  foxglove: null                # HOST:PORT: a live Foxglove WebSocket server (record extra; docs/records.md)

fleet:                          # other rovers' telemetry states as SMZ obstacles (docs/fleet.md)
  enabled: false                # needs telemetry.enabled: the states come over its zenoh session
  range_m: 10.0                 # rovers farther than this (edge to edge) are ignored
  max_age_s: 1.0                # states older than this are ignored

record:                         # logs of the run (docs/records.md); paths relative to service.state_dir
  tlog: null                    # e.g. flight.tlog: every MAVLink frame sent and received (MAVProxy's format)
  mcap: null                    # e.g. flight.mcap: the telemetry in Foxglove's schemas (record extra)
  max_bytes: 67108864           # rotate at this size: flight.tlog -> flight.1.tlog -> ...
  keep: 10                      # rotated files kept per log; older ones are deleted

autopilot:                      # what the autopilot's parameters set (sitl/ardupilot/smz-rover.parm)
  turn_rate_max_deg_s: 720      # ATC_STR_RAT_MAX (ArduPilot's default 120); 0 = no limit
  turn_accel_max_deg_s2: 0      # ATC_STR_ACC_MAX (default 120); 0 = no limit
  accel_max_m_s2: 0             # ATC_ACCEL_MAX (default 1); 0 = no limit
  decel_max_m_s2: 0             # ATC_DECEL_MAX (default 0 = ATC_ACCEL_MAX)
  speed_max_m_s: 2.0            # WP_SPEED: GUIDED speeds are clamped to it
  loop_rate_hz: 50              # SCHED_LOOP_RATE: streams at most 0.8 x this
