"""Soak-test regressions (sitl/soak/): two liveness bugs of the guidance core.

- wall-orbit: with theta_A = pi/2, a rover far from the path has psi_PF ~ psi_F -+ pi/2,
  so the cone only fails once psi_OA is past psi_F -+ (pi/2 + hysteresis), where the
  wind gate measured from psi_F was already shut: it orbited a thin wall for ever.
- wall-tip-stall: beside the end of an open path the end-of-path slow-down used the
  projection s + s1 only, reached the path length with the goal metres away and set
  the cruise speed to 0 for ever.
"""

from __future__ import annotations

import math
from pathlib import Path as FsPath

import numpy as np

from smz_rover.core.design import guidance_params
from smz_rover.core.guidance import GuidanceState, Pose, step
from smz_rover.core.params import Gains, GuidanceParams, Limits, Vehicle
from smz_rover.core.path import Path
from smz_rover.core.smz import SmzState, engagement
from smz_rover.scenario.kinematic import run_kinematic
from smz_rover.world.model import load_scenario

SOAK = FsPath(__file__).resolve().parents[2] / "sitl" / "soak"
NO_READINGS = np.zeros(0)


def _run(name: str) -> None:
    scenario = load_scenario(SOAK / f"{name}.yaml")
    result = run_kinematic(scenario)
    assert result.outcome == "reached", result
    assert result.min_clearance_m >= scenario.config().guidance.safety_margin_m, result
    assert result.max_wheel_ratio <= 1.0, result


def test_wall_orbit_leaves_the_thin_wall_and_reaches_the_goal() -> None:
    _run("wall-orbit")


def test_wall_tip_stall_goes_round_the_wall_and_reaches_the_goal() -> None:
    _run("wall-tip-stall")  # needs both fixes: the stall, then the orbit it hid


def test_wind_gate_lets_go_when_psi_pf_is_near_psi_f_minus_theta_a() -> None:
    """Side -1, far left of the path: psi_PF = psi_F - 89.5 deg, the tangent is just past
    it (psi_OA = psi_F - 93.5 deg) and the cone fails: the rover has not wound away."""
    r_s, hyst = 1.0, math.radians(3.0)
    psi_oa = math.radians(-93.5)
    phi = psi_oa - math.pi / 2  # side -1: psi_OA = phi + pi/2
    state = SmzState(
        has_impact=True,
        c_x=0.95 * math.cos(phi),
        c_y=0.95 * math.sin(phi),
        engaged=True,
        side=-1,
        phi_u=phi,
        psi_oa_u=psi_oa,
    )
    psi_pf = math.radians(-89.5)
    left, _, _ = engagement(state, 0.0, 0.0, psi_pf, 0.0, r_s, hyst)
    assert not left.engaged
    # Wound a full turn further it still holds on (the Pledge rule).
    wound = SmzState(
        has_impact=True,
        c_x=state.c_x,
        c_y=state.c_y,
        engaged=True,
        side=-1,
        phi_u=phi - 2 * math.pi,
        psi_oa_u=psi_oa - 2 * math.pi,
    )
    assert engagement(wound, 0.0, 0.0, psi_pf, 0.0, r_s, hyst)[0].engaged


def test_beside_the_end_of_the_path_the_rover_still_moves_and_reaches_it() -> None:
    """Level with the last waypoint, 3 m to its side, the target at the end: not stopped."""
    params = guidance_params(Vehicle(), Gains(), Limits())
    path = Path([[0.0, 0.0], [0.0, 20.0]])  # [north, east]: due east, 20 m
    x, y, psi = 20.0, -3.0, 0.0
    state = GuidanceState(s=path.length)
    dt = 0.05
    state, cmd = step(params, path, state, Pose(x, y, psi), NO_READINGS, NO_READINGS, dt)
    assert cmd.u > 0.0 and not cmd.reached
    for _ in range(int(30.0 / dt)):
        if cmd.reached:
            break
        x += cmd.u * math.cos(psi) * dt
        y += cmd.u * math.sin(psi) * dt
        psi += cmd.r * dt
        state, cmd = step(params, path, state, Pose(x, y, psi), NO_READINGS, NO_READINGS, dt)
    assert cmd.reached
    assert math.hypot(x - 20.0, y) <= params.r_s_m + params.limits.goal_tolerance_m


def _drive(
    params: GuidanceParams, path: Path, x: float, y: float, psi: float, seconds: float
) -> tuple[float, float, bool]:
    """Ideal unicycle, no readings, the target at the end of the path."""
    state = GuidanceState(s=path.length)
    dt = 0.05
    for _ in range(int(seconds / dt)):
        state, cmd = step(params, path, state, Pose(x, y, psi), NO_READINGS, NO_READINGS, dt)
        if cmd.reached:
            return x, y, True
        x += cmd.u * math.cos(psi) * dt
        y += cmd.u * math.sin(psi) * dt
        psi += cmd.r * dt
    return x, y, False


def test_past_the_end_of_the_path_the_rover_comes_back_to_it() -> None:
    """4 m beyond the last waypoint, heading on, away from it (an avoidance carried it
    there): it turns back and reaches the goal, rather than creep away along the
    path's extension, and "reached" is never claimed metres past the goal."""
    params = guidance_params(Vehicle(), Gains(), Limits())
    path = Path([[0.0, 0.0], [0.0, 20.0]])  # due east, 20 m
    for y0, psi0 in ((0.0, 0.0), (-1.0, 0.3), (1.5, -0.5)):
        x, y, reached = _drive(params, path, 24.0, y0, psi0, 40.0)
        assert reached, (y0, psi0, x, y)
        assert math.hypot(x - 20.0, y) <= params.r_s_m, (y0, psi0, x, y)
