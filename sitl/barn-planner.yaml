# BARN with the planner on (issue 18): sitl/barn.yaml (its Jackal, gains and lidar:
# `extends`, docs/service.md) with this planner block on top; run with
#   smz-rover scenario batch ../shared/benchmarks/barn --jobs 2 --config sitl/barn-planner.yaml --out OUT
# Tuning (docs/planner.md): the forbidden band is the footprint alone (clearance_margin_m
# 0; the safety filter holds B_S on every step), searched at the map's 5 cm (a
# 10 cm search takes each block's lowest clearance and closes BARN's 0.75-0.85 m
# passages), a map that keeps what it saw for 30 s (BARN's cylinders do not move; with
# 5 s the walls fade and the planner routes through them), and a preferred clearance of
# 0.6 m (r_S at 1 m/s is 0.55 m).
#
# B_S = 0.355 m (footprint 0.334 + 0.021), not barn.yaml's 0.37: 71 of BARN's worlds
# are only passable through 0.75 m gaps (cylinders 6 lattice pitches apart), whose
# centre is 0.375 m from the cylinders. The filter takes the messages' centimetre off
# every reading, so a 0.75 m gap reads at most 0.37 m free on each side: no trajectory
# through it is certifiable at B_S = 0.37 m, with 5 deg or 1 deg sectors
# (docs/results/barn-planner.md). 0.355 m leaves a centimetre of lateral error.
#
# Crawl 0.25 m/s (default 0.1): the governor's speed where no r_S fits. In a 0.75 m
# gap none does (r_S at 0.1 m/s is 0.376 m, and the map reads the gap narrower
# still), so the crawl is what crosses them, the safety filter certifying every
# command; the SMZ, engaged in the gap, runs its circle at about half of it. The 300
# worlds at 5 re-plans/s, 0.1 -> 0.25 m/s: mean score 0.3258 -> 0.3576, success 0.973 ->
# 0.977, lowest clearance 0.362 m both (BENCHMARKS.md; the sample: docs/planner.md).
#
# Re-planning at 4 Hz (default 5): the service at 20 Hz with this planner takes 8.0-8.8 %
# of a core instead of 8.7-9.6 %, its planner process about a sixth less (BENCHMARKS.md,
# the planner's cost, third pass); BARN's 300 are reached as often (0.977) and score
# 0.3564 instead of 0.3576 (docs/results/barn-planner.md).
extends: barn.yaml
guidance:
  safety_margin_m: 0.355
planner:
  enabled: true
  replan_hz: 4.0
  crawl_speed_m_s: 0.25
  clearance_margin_m: 0.0
  search_resolution_m: 0.05
  decay_s: 30.0
  preferred_clearance_m: 0.6
  squeeze_clearance_m: 0.25
  unknown_cost: 2.0
  release_wound_smz: true
