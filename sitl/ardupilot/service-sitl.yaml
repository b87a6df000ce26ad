# smz-rover service config for ArduPilot SITL (see sitl/ardupilot/README.md).
# sim_vehicle.py ... --out udp:127.0.0.1:14550  sends MAVLink here.
vehicle_id: sitl1
mavlink:
  endpoint: udpin:127.0.0.1:14550
service:
  engage: wait          # you switch to GUIDED and arm, from MAVProxy or a GCS
  on_end: hold
path:
  waypoints: [[0, 0], [0, 20]]   # [north, east] m from SITL's EKF origin
  fillet_radius_m: 1.0
