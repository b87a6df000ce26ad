"""The pure stages of the guidance step, one by one: goal check, speed limit, turn-rate
cap before the filter, admissibility (10)/(18), T_lag, r_S's latency growth, follow gap."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.config import ConfigError, check_admissible, parse_config
from smz_rover.core.admissible import k3_min, u_max, violation
from smz_rover.core.autopilot import AutopilotLimits
from smz_rover.core.design import design, lag, latency_growth, smz_radius
from smz_rover.core.fleet import FleetParams, Neighbour, follow_gap, follow_speed
from smz_rover.core.goal import GoalStatus, goal_check, path_errors
from smz_rover.core.guidance import Command, certify, initial_state, step
from smz_rover.core.params import Gains, GuidanceParams, Limits, Vehicle
from smz_rover.core.path import Path
from smz_rover.core.records import Pose
from smz_rover.core.safety import SafetyState, point_shadows
from smz_rover.core.speed import brake_speed, speed_limit

EMPTY = np.zeros(0)
LINE = Path([[0.0, 0.0], [0.0, 20.0]], 1.0, False)  # east along y = 0, 20 m


def _goal(
    pose: Pose, s: float, reached: bool = False, r_s: float = 1.0, tol: float = 0.3
) -> GoalStatus:
    errors = path_errors(LINE.point(s), pose)
    return goal_check(LINE, s, pose, errors, reached, r_s, tol)


# ---- goal check ---------------------------------------------------------------------


def test_goal_reached_within_the_tolerance_only() -> None:
    assert _goal(Pose(19.75, 0.0, 0.0), 19.75).reached
    assert not _goal(Pose(19.6, 0.0, 0.0), 19.6).reached


def test_goal_level_with_the_end_within_r_s_once_the_target_is_there() -> None:
    beside = Pose(20.0, 0.8, 0.0)  # 0.8 m off the end: beyond the tolerance, within r_S
    assert _goal(beside, 20.0).reached
    assert not _goal(beside, 19.0).reached  # the virtual target is not at the end yet
    assert not _goal(beside, 20.0, r_s=0.7).reached  # farther than r_S


def test_goal_latches() -> None:
    assert _goal(Pose(0.0, 0.0, 0.0), 0.0, reached=True).reached


def test_to_go_counts_the_cross_track_error() -> None:
    status = _goal(Pose(18.0, 3.0, 0.0), 18.0)  # beside the path, 2 m from its end
    assert status.to_go_m == pytest.approx(3.0)  # |y1| > the 2 m along the path
    assert _goal(Pose(18.0, 0.5, 0.0), 18.0).to_go_m == pytest.approx(2.0)


def test_past_the_end_the_law_tracks_the_end_reversed() -> None:
    status = _goal(Pose(21.0, 0.5, 0.0), 20.0)  # 1 m beyond the end, heading on
    assert not status.reached
    assert status.to_go_m == pytest.approx(math.hypot(1.0, 0.5))
    law = status.law
    assert (law.s1, law.y1) == pytest.approx((-1.0, -0.5))
    assert law.theta == pytest.approx(-math.pi) or law.theta == pytest.approx(math.pi)
    assert law.psi_f == pytest.approx(math.pi)
    assert law.curvature == 0.0


def test_a_closed_path_has_no_goal() -> None:
    ring = Path([[0.0, 0.0], [0.0, 10.0], [10.0, 10.0], [10.0, 0.0]], 1.0, True)
    pose = Pose(0.0, 0.0, 0.0)
    status = goal_check(ring, 0.0, pose, path_errors(ring.point(0.0), pose), False, 1.0, 0.3)
    assert not status.reached
    assert status.to_go_m == math.inf


# ---- speed limit --------------------------------------------------------------------


@given(
    cruise=st.floats(0.0, 5.0),
    to_go=st.floats(-1.0, 50.0),
    decel=st.floats(0.1, 5.0),
    follow=st.floats(0.0, 10.0) | st.just(math.inf),
)
def test_speed_limit_is_the_least_of_cruise_brake_and_follow(
    cruise: float, to_go: float, decel: float, follow: float
) -> None:
    brake = brake_speed(to_go, decel)
    assert brake == pytest.approx(math.sqrt(2.0 * decel * max(to_go, 0.0)))
    limit = speed_limit(cruise, brake, follow)
    assert limit == min(cruise, brake, follow)
    assert limit in (cruise, brake, follow)


def _params(**limits: object) -> GuidanceParams:
    vehicle, gains, lim = Vehicle(), Gains(), Limits(**limits)  # type: ignore[arg-type]
    return GuidanceParams(vehicle, gains, lim, design(vehicle, gains, lim).r_s_m)


def _first(params: GuidanceParams, pose: Pose, **kw: float) -> Command:
    state = initial_state(LINE, pose)
    return step(params, LINE, state, pose, EMPTY, EMPTY, 0.05, **kw)[1]  # type: ignore[arg-type]


def test_step_speed_is_the_minimum_of_brake_and_follow() -> None:
    params = _params()
    on_line = Pose(2.0, 0.0, 0.0)  # on the path, far from the end: cruise
    assert _first(params, on_line).u == pytest.approx(2.0)
    assert _first(params, on_line, cruise_m_s=1.2).u == pytest.approx(1.2)
    assert _first(params, on_line, follow_m_s=0.7).u == pytest.approx(0.7)
    near_end = Pose(19.5, 0.0, 0.0)  # 0.5 m to go: the brake allows sqrt(2 x 1 x 0.5) = 1
    assert _first(params, near_end).u == pytest.approx(1.0)
    assert _first(params, near_end, follow_m_s=1.5).u == pytest.approx(1.0)  # brake lower
    assert _first(params, near_end, follow_m_s=0.4).u == pytest.approx(0.4)  # follow lower


# ---- the turn-rate cap, before the filter -------------------------------------------


def test_turn_rate_cap_applies_before_the_filter() -> None:
    cap = 0.5
    params = _params(autopilot=AutopilotLimits(turn_rate_max_rad_s=cap))
    assert params.turn_rate_cap_rad_s == cap
    across = Pose(5.0, -2.0, -0.5 * math.pi)  # heading south, away from the path: a hard turn
    free = _first(params, across)
    assert free.turn_capped
    assert abs(free.r) == pytest.approx(cap)
    uncapped = _first(_params(), across)
    assert not uncapped.turn_capped
    # Scaled along the law's curvature: the same turn, slower.
    assert free.u / free.r == pytest.approx(uncapped.u / uncapped.r)
    # The filter certifies the capped command: the request goes in capped.
    wall = point_shadows(5.0, -2.0, np.array([-0.5 * math.pi]), np.array([1.2]))
    _, filt, capped = certify(params, 2.0, 2.0, across, (0.0, 0.0), SafetyState(), wall, 0.16, 0.05)
    assert capped
    assert abs(filt.r) <= cap


def test_the_filter_tries_other_turn_rates_only_within_the_cap() -> None:
    """A rover at 1.5 m/s, a reading 1.2 m dead ahead: the straight request is refused
    and the filter tries other yaw rates; uncapped it takes a hard one, capped never."""
    reading = point_shadows(0.0, 0.0, np.array([0.0]), np.array([1.2]))
    pose, moving = Pose(0.0, 0.0, 0.0), SafetyState(1.5, 0.0)
    _, free, _ = certify(_params(), 2.0, 0.0, pose, (1.5, 0.0), moving, reading, 0.16, 0.05)
    assert free.changed and abs(free.r) > 1.0  # another rate: turning past the reading
    cap = 0.5
    params = _params(autopilot=AutopilotLimits(turn_rate_max_rad_s=cap))
    _, held, _ = certify(params, 2.0, 0.0, pose, (1.5, 0.0), moving, reading, 0.16, 0.05)
    assert held.changed and abs(held.r) <= cap


# ---- admissibility (10) and (18) ----------------------------------------------------


def test_u_max_of_the_paper_vehicle() -> None:
    # Table 1: R = 0.1 m, L = 0.25 m, w_max = 10 pi: (pi - 1/16) / (1 + 1/16).
    assert u_max(Vehicle()) == pytest.approx((math.pi - 0.0625) / 1.0625)
    assert k3_min(1.0) == pytest.approx(1.0 + math.pi**2 / 4.0)


@pytest.mark.parametrize(
    ("vehicle", "k3", "cruise", "parameter", "number"),
    [
        (Vehicle(wheel_speed_max_rad_s=0.6), 3.5, 0.0, "wheel_speed_max_rad_s", "(10)"),
        (Vehicle(), 3.5, 2.9, "cruise_speed_m_s", "(10)"),
        (Vehicle(), 12.2, 2.0, "k3", "(10)"),  # k3 + k_k/2 = 12.7 >= (R/L) w_max = 12.57
        (Vehicle(), 3.4, 2.0, "k3", "(18)"),  # below K_2 (1 + pi^2/4) = 3.467
    ],
)
def test_each_condition_names_its_parameter(
    vehicle: Vehicle, k3: float, cruise: float, parameter: str, number: str
) -> None:
    bad = violation(vehicle, k3, 1.0, 1.0, cruise)
    assert bad is not None
    assert bad.parameter == parameter
    assert bad.rule.startswith(number)
    gains, limits = Gains(k3=k3), Limits(cruise_speed_m_s=cruise)
    with pytest.raises(ConfigError, match=rf"^{bad.owner}\.{parameter} = .*{re.escape(number)}"):
        check_admissible(vehicle, gains, limits)


def test_the_boundaries_of_the_conditions() -> None:
    vehicle = Vehicle()
    assert violation(vehicle, 3.5, 1.0, 1.0, u_max(vehicle)) is None  # u_d = u_max is allowed
    assert violation(vehicle, 3.5, 1.0, 1.0, u_max(vehicle) * (1 + 1e-9)) is not None
    low = k3_min(1.0)
    assert violation(vehicle, low, 1.0, 1.0, 2.0) is not None  # strict
    assert violation(vehicle, low * (1 + 1e-9), 1.0, 1.0, 2.0) is None


# ---- T_lag, r_S and its latency growth, the follow gap ------------------------------


def test_lag_is_the_sum_of_its_periods_and_the_config_uses_it() -> None:
    assert lag(0.1, 0.05, 0.01) == pytest.approx(0.16)
    cfg = parse_config({"guidance": {"rate_hz": 25.0, "link_latency_s": 0.02}})
    assert cfg.lag_s == lag(cfg.sensors.period_s, 1.0 / 25.0, 0.02)
    assert cfg.limits().lag_s == cfg.lag_s


def test_smz_radius_is_the_design_report_r_s() -> None:
    rep = parse_config({}).design_report()
    turn = rep.turn_response_margin_m
    lag_margin = rep.lag_margin_m + turn
    expected = smz_radius(
        rep.y_max_m, rep.safety_margin_m, lag_margin, rep.response_margin_m, rep.sector_factor
    )
    assert rep.r_s_m == pytest.approx(expected, abs=1e-4)  # the fixed point's tolerance
    assert smz_radius(0.2, 0.5, 0.3, 0.1, 0.0) == pytest.approx(1.1)
    assert smz_radius(0.2, 0.5, 0.3, 0.1, 0.5) == pytest.approx(2.2)


def test_r_s_grows_with_the_latency_beyond_its_budget_in_10_ms_steps() -> None:
    assert latency_growth(1.2, 0.16, 2.0, 0.005, 0.01) == (1.2, 0.16)  # within budget
    assert latency_growth(1.2, 0.16, 2.0, 0.01, 0.01) == (1.2, 0.16)  # at it
    r_s, lag_s = latency_growth(1.2, 0.16, 2.0, 0.031, 0.01)  # 21 ms over: 30 ms
    assert r_s == pytest.approx(1.2 + 2.0 * 0.03)
    assert lag_s == pytest.approx(0.16 + 0.03)
    r_s, lag_s = latency_growth(1.2, 0.16, 0.5, 0.05, 0.01)  # exactly 40 ms over
    assert r_s == pytest.approx(1.2 + 0.5 * 0.04)
    assert lag_s == pytest.approx(0.2)


@settings(max_examples=200)
@given(latency=st.floats(0.0, 2.0), budget=st.floats(0.0, 0.5), cruise=st.floats(0.1, 3.0))
def test_latency_growth_covers_the_excess(latency: float, budget: float, cruise: float) -> None:
    r_s, lag_s = latency_growth(1.0, 0.1, cruise, latency, budget)
    excess = lag_s - 0.1
    over = max(latency - budget, 0.0)
    assert over - 1e-12 <= excess <= over + 0.01 + 1e-9  # (on a step, float may round up one)
    assert r_s == pytest.approx(1.0 + cruise * excess)


def test_follow_gap_is_where_the_follower_matches_the_leader() -> None:
    r_s, b_s = 1.2, 0.5
    gap = follow_gap(r_s, b_s)
    assert gap == pytest.approx(2.0 * r_s + b_s)
    fleet = FleetParams(own_footprint_m=0.3, range_m=10.0, max_age_s=1.0)
    # A leader at 0.6 m/s straight ahead, edges ``gap`` apart: exactly its speed.
    ahead = 0.3 + 0.3 + gap
    leader = Neighbour("l", ahead, 0.0, 0.6, 0.0, 0.3, 0.0)
    assert follow_speed(0.0, 0.0, 0.0, [leader], 0.0, fleet, gap, 2.0) == pytest.approx(0.6)
    nearer = Neighbour("l", ahead - 0.4, 0.0, 0.6, 0.0, 0.3, 0.0)
    assert follow_speed(0.0, 0.0, 0.0, [nearer], 0.0, fleet, gap, 2.0) < 0.6
