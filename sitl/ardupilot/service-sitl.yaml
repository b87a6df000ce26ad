# smz-rover service config for ArduPilot SITL (see sitl/ardupilot/README.md).
# sim_vehicle.py's MAVProxy already sends MAVLink here (its --out 127.0.0.1:14550;
# add no second --out). MAVProxy resets the streams every 15 s on this channel; the
# service asks again within a second (or: MAVProxy `set streamrate -1`).
vehicle_id: sitl1
mavlink:
  endpoint: udpin:127.0.0.1:14550
service:
  engage: wait          # you switch to GUIDED and arm, from MAVProxy or a GCS
  on_end: hold
path:
  waypoints: [[0, 0], [0, 20]]   # [north, east] m from SITL's EKF origin
  fillet_radius_m: 1.0
