"""The library with the planner on (issue 18, ``sitl/planner.yaml``): the MAVLink runner
in lockstep, simulator and service, the planner inline at its rate of simulation time."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from smz_rover.config import load_config
from smz_rover.scenario.runner import run_scenario
from smz_rover.world.model import load_scenario

REPO = Path(__file__).resolve().parents[2]


# Issue 18: with the planner on, the traps are reached sooner than with the SMZ alone
# (u-trap: routed round the U instead of into it and out along its walls). maze,
# corridor-pillar and clutter check the mission leg (planner.mission_when_clear) is
# not taken by a rover the search led off the mission: its join back would run past
# the baffle or pillar just avoided, at the governor's crawl.
FASTER_THAN_OFF = ("maze", "u-trap", "g-trap", "dead-end", "corridor-pillar", "clutter")


@pytest.mark.parametrize("name", FASTER_THAN_OFF)
def test_with_the_planner_the_scenario_is_reached_sooner_and_keeps_b_s(name: str) -> None:
    scenario = load_scenario(REPO / "sitl" / "scenarios" / f"{name}.yaml")
    on_cfg = load_config(REPO / "sitl" / "planner.yaml")
    assert on_cfg.planner.enabled
    off = asyncio.run(run_scenario(scenario))
    on = asyncio.run(run_scenario(scenario, base_config=on_cfg))
    assert off.outcome == "reached" and on.outcome == "reached"
    assert on.duration_s < off.duration_s, (on.duration_s, off.duration_s)
    assert on.min_clearance_m >= on_cfg.guidance.safety_margin_m


def test_corridor_narrow_is_reached_on_the_mission_when_nothing_seen_blocks_it() -> None:
    # The only door to the goal is a corridor narrower than 2 r_S at the design speed:
    # the pure SMZ turns away at its mouth (the library expects a stop or a timeout).
    # Without planner.mission_when_clear the search prices the unseen end of the
    # corridor's wall cheaper than the corridor (clearance under the preferred one) and
    # the rover follows the room's outside wall round for ever: a timeout. With it the
    # mission is the route (nothing seen blocks it), its speed fitted to the clearance
    # 2 r_S ahead; planner.release_wound_smz lets go of an SMZ engaged at the mouth
    # whose wind gate alone holds it (without it, a timeout too).
    scenario = load_scenario(REPO / "sitl" / "scenarios" / "corridor-narrow.yaml")
    on_cfg = load_config(REPO / "sitl" / "planner.yaml")
    assert on_cfg.planner.mission_when_clear and on_cfg.planner.release_wound_smz
    on = asyncio.run(run_scenario(scenario, base_config=on_cfg))
    assert on.outcome == "reached"
    assert on.min_clearance_m >= on_cfg.guidance.safety_margin_m
