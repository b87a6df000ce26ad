name: convoy
description: >
  Three rovers on one straight line, 4 m apart, the leader at half speed (1 m/s) and
  stopping first (its path ends 8 m before the others'): the two followers at 2 m/s
  catch up with it and, fleet on, go round it as round any obstacle, then round it
  again where it has parked. The goals are staggered so that nobody parks on anyone's
  goal. Fleet off: the followers run into the leader.
timeout_s: 60
rovers:
  - id: leader
    start: {north: 0.0, east: 8.0, heading_deg: 90}
    path: {waypoints: [[0, 8], [0, 24]]}
    guidance: {cruise_speed_m_s: 1.0}
  - id: second
    start: {north: 0.0, east: 4.0, heading_deg: 90}
    path: {waypoints: [[0, 4], [0, 36]]}
  - id: third
    start: {north: 0.0, east: 0.0, heading_deg: 90}
    path: {waypoints: [[0, 0], [0, 32]]}
