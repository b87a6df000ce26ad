"""Issue 2's obstacle scenarios in the kinematic closed loop (no MAVLink).

Each must end at the goal with every tick's clearance (from the world geometry)
>= B_S, wheel ratio <= 1, and the intrusion into the SMZ within the certificate
r_S - B_S = Y_max + u_d T_lag, with 72 rays and with 8 rays, at 20 and 50 Hz.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from smz_rover.scenario.kinematic import LIDAR72, RING8, run_kinematic
from smz_rover.scenario.model import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "sitl" / "scenarios"
CORE_SCENARIOS = [
    "box",
    "long-wall",
    "u-trap",
    "g-trap",
    "corridor-pillar",
    "curved-pillars",
    "maze",
    "vanishing",
    "dead-end",
    "paper-fig5",
]


@pytest.mark.parametrize("rate_hz", [20.0, 50.0])
@pytest.mark.parametrize("rays", [LIDAR72, RING8])
@pytest.mark.parametrize("name", CORE_SCENARIOS)
def test_scenario_passes_safely(name: str, rays: str, rate_hz: float) -> None:
    scenario = load_scenario(SCENARIOS / f"{name}.yaml")
    cfg = scenario.config()
    report = cfg.design_report()
    result = run_kinematic(scenario, rays=rays, rate_hz=rate_hz)
    b_s = cfg.guidance.safety_margin_m
    assert result.outcome == "reached", result
    assert result.min_clearance_m >= b_s, result
    assert result.max_wheel_ratio <= 1.0, result
    assert result.avoid_ticks > 0  # the obstacle was really met
    assert result.max_intrusion_m <= report.intrusion_bound_m, result


def test_maze_corridors_are_two_r_s_plus_half_a_metre() -> None:
    """The maze's geometry matches its claim for the default vehicle."""
    scenario = load_scenario(SCENARIOS / "maze.yaml")
    cfg = scenario.config()
    r_s = cfg.design_report().r_s_m
    walls = [ob.wall for ob in scenario.world.obstacles if ob.wall]
    baffles = sorted(w[0][1] for w in walls if w[0][1] == w[1][1])
    gaps = [b - a for a, b in itertools.pairwise(baffles)]
    assert all(g == pytest.approx(2 * r_s + 0.5, abs=0.01) for g in gaps)


def test_dropping_into_a_wall_is_a_collision() -> None:
    """The harness itself can fail: a rover that sees nothing drives into the wall."""
    scenario = load_scenario(
        SCENARIOS / "long-wall.yaml",
        overrides={"sensors": {"lidar": {"enabled": False}}},
    )
    result = run_kinematic(scenario, rays=LIDAR72, rate_hz=20.0)
    assert result.outcome == "collision"
