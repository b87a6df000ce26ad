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
from smz_rover.world.model import load_scenario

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


def test_each_substep_is_checked_at_its_own_time(monkeypatch: pytest.MonkeyPatch) -> None:
    """Moving obstacles are where they are at each substep: tick k's substeps ask the
    world's clearance at k T + h, k T + 2h, ..., (k + 1) T, never all at k T + h.

    Break and fail (observed): ``world.clearance(y, x, t + h)`` for every substep (the
    old harness) -> 945 of the 1260 substep times wrong, up to 0.0375 s early."""
    import smz_rover.scenario.kinematic as kinematic
    from smz_rover.sim.world import World

    asked: list[float] = []

    class Recording(World):
        def clearance(self, north: float, east: float, t: float = 0.0) -> float:
            asked.append(t)
            return super().clearance(north, east, t)

    monkeypatch.setattr(kinematic, "World", Recording)
    scenario = load_scenario(SCENARIOS / "box.yaml")
    rate_hz, substeps = 20.0, 4
    result = run_kinematic(scenario, rate_hz=rate_hz, substeps=substeps)
    assert result.outcome == "reached"
    dt = 1.0 / rate_hz
    per_tick = asked[1 : 1 + substeps * (result.ticks - 1)]  # [0] is the start's
    expected = [k * dt + j * dt / substeps for k in range(result.ticks - 1) for j in (1, 2, 3, 4)]
    assert per_tick == pytest.approx(expected, abs=1e-12)
