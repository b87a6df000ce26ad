# The planner on (issue 18), as the scenario library is run with it:
#   smz-rover scenario batch sitl/scenarios --config sitl/planner.yaml --out OUT
# A 30 m window holds each library trap whole (a 12 m window puts the leg's goal inside
# u-trap's U); a preferred clearance over r_S at the top speed (1.236 m) lets the
# governor drive at it in open ground. Unknown cells cost no more than seen free ones
# (unknown_cost 0): with 0.5, corridor-narrow is reached (the planner otherwise takes
# the unseen space round the room for cheaper than the narrow corridor) but u-trap,
# g-trap and dead-end are slower than without the planner; with 2 they time out.
# corridor-narrow (docs/planner.md, Limits): the mission is the route of a rover on it
# while nothing seen blocks it and the search's route leaves it through unseen space
# (mission_when_clear), and an SMZ its wind gate alone holds at the corridor's mouth is
# released at a new plan (release_wound_smz), not within 5 s of a moving object
# (release_hold_s: without it moving-crossing collided). In
# lockstep the planner runs inline, at replan_hz of simulation time; a 30 m window is
# too slow for 5 Hz in real time on this machine.
planner:
  enabled: true
  window_m: 30.0
  preferred_clearance_m: 1.4
  mission_when_clear: true
  release_wound_smz: true
  release_hold_s: 5.0
