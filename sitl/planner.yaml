# The planner on (issue 18), as the scenario library is run with it:
#   smz-rover scenario batch sitl/scenarios --config sitl/planner.yaml --out OUT
# A 30 m window holds each library trap whole (a 12 m window puts the leg's goal inside
# u-trap's U); a preferred clearance over r_S at the top speed (1.236 m) lets the
# governor drive at it in open ground. Unknown cells cost 2 more per metre than seen
# free ones: corridor-narrow's only door is a narrow corridor, which cost more than
# the unseen space round the room (it timed out; now reached). In lockstep the planner
# runs inline, at replan_hz of simulation time; a 30 m window is too slow for 5 Hz in
# real time on this machine.
planner:
  enabled: true
  window_m: 30.0
  preferred_clearance_m: 1.4
  unknown_cost: 2.0
