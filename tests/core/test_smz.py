"""The SMZ rules of SPEC 4: impact memory, engagement cone, side, target, wind gate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from smz_rover.core.guidance import smz_target
from smz_rover.core.params import Gains, GuidanceParams, Limits, Vehicle
from smz_rover.core.records import Pose
from smz_rover.core.smz import (
    SmzState,
    avoidance_target,
    confirm_impact,
    engagement,
    update_impact,
)
from smz_rover.core.tracking import Movers

R_S = 1.0
HYST = math.radians(3)


def _impact_at(x: float, y: float, bearing: float = 0.1) -> SmzState:
    return SmzState(has_impact=True, c_x=x, c_y=y, c_bearing=bearing)


def test_impact_is_replaced_only_by_a_nearer_reading() -> None:
    s = update_impact(SmzState(), 0.0, 0.0, 0.0, math.pi / 2, 2.0)  # left, 2 m
    assert (s.c_x, s.c_y, s.c_bearing) == pytest.approx((0.0, 2.0, math.pi / 2))
    assert update_impact(s, 0.0, 0.0, 0.0, 0.0, 2.5) is s  # farther: kept
    s2 = update_impact(s, 0.0, 0.0, 0.0, -0.3, 1.5)  # nearer, on the right
    assert s2.c_bearing == pytest.approx(-0.3)
    assert update_impact(s, 0.0, 0.0, 0.0, 0.0, math.nan) is s


def test_engages_when_heading_reference_crosses_the_disc() -> None:
    s = _impact_at(1.8, 0.0, bearing=0.05)  # ahead, slightly left, D = 1.8 < 2 r_S
    s, dist, _phi = engagement(s, 0.0, 0.0, psi_pf=0.0, psi_f=0.0, r_s=R_S, hysteresis=HYST)
    assert s.engaged and s.side == 1 and dist == pytest.approx(1.8)
    # Heading reference pointing away from the disc: no avoidance.
    off = engagement(_impact_at(1.8, 0.0), 0.0, 0.0, math.pi / 2, 0.0, R_S, HYST)[0]
    assert not off.engaged
    # Farther than 2 r_S: no avoidance whatever the heading.
    assert not engagement(_impact_at(2.1, 0.0), 0.0, 0.0, 0.0, 0.0, R_S, HYST)[0].engaged


def test_inside_the_circle_only_headings_that_go_deeper_engage() -> None:
    """SPEC 4.2's fix: beta = pi/2 when D <= r_S (literally every ray would cross)."""
    inside = _impact_at(0.8, 0.0)
    assert engagement(inside, 0.0, 0.0, math.radians(80), 0.0, R_S, HYST)[0].engaged
    assert not engagement(inside, 0.0, 0.0, math.radians(100), 0.0, R_S, HYST)[0].engaged


def test_side_comes_from_the_recorded_bearing() -> None:
    right = engagement(_impact_at(1.5, 0.0, bearing=-0.2), 0.0, 0.0, 0.0, 0.0, R_S, HYST)[0]
    assert right.side == -1


@pytest.mark.parametrize("side", [1, -1])
def test_avoidance_target_is_the_circle_tangent(side: int) -> None:
    s = SmzState(has_impact=True, c_x=0.0, c_y=1.5, engaged=True, side=side)
    dist, phi = 1.5, math.pi / 2  # obstacle due north (left of an east-bound robot)
    tgt = avoidance_target(s, 0.0, 0.0, 0.0, dist, phi, R_S)
    assert tgt.psi_oa == pytest.approx(phi - side * math.pi / 2)
    assert tgt.y1 == pytest.approx(side * (R_S - dist))
    assert tgt.curvature == pytest.approx(side / R_S)
    assert (tgt.x, tgt.y) == pytest.approx((0.0, 0.5))  # the robot's projection on the circle


def test_hysteresis_keeps_avoidance_at_the_cone_edge() -> None:
    s = engagement(_impact_at(1.5, 0.0, 0.1), 0.0, 0.0, 0.0, 0.0, R_S, HYST)[0]
    beta = math.asin(R_S / 1.5)
    edge = beta + HYST / 2  # outside the cone, inside the hysteresis band
    assert engagement(s, 0.0, 0.0, edge, 0.0, R_S, HYST)[0].engaged
    fresh = _impact_at(1.5, 0.0, 0.1)
    assert not engagement(fresh, 0.0, 0.0, edge, 0.0, R_S, HYST)[0].engaged


def test_wind_gate_holds_avoidance_until_unwound() -> None:
    """SPEC 4.4: leaving needs the cone to fail AND |psi_OA_u - psi_F| <= pi/2."""
    # Engaged, wound a full turn away from the path direction (psi_F = 0).
    wound = SmzState(
        has_impact=True,
        c_x=0.0,
        c_y=1.5,
        engaged=True,
        side=1,
        phi_u=math.pi / 2 + 2 * math.pi,
        psi_oa_u=2 * math.pi,
    )
    # psi_PF points away from the disc: the cone test fails ...
    s, _, _ = engagement(wound, 0.0, 0.0, -math.pi / 2, 0.0, R_S, HYST)
    assert s.engaged  # ... but the rover has not unwound: it keeps following the obstacle
    unwound = SmzState(
        has_impact=True, c_x=0.0, c_y=1.5, engaged=True, side=1, phi_u=math.pi / 2, psi_oa_u=0.0
    )
    s, _, _ = engagement(unwound, 0.0, 0.0, -math.pi / 2, 0.0, R_S, HYST)
    assert not s.engaged and s.side == 0
    # Beyond 2 r_S avoidance ends at once, wound or not.
    far = engagement(wound, 0.0, -2.0, -math.pi / 2, 0.0, R_S, HYST)[0]
    assert not far.engaged


def test_vanished_impact_expires_and_is_replaced_or_dropped() -> None:
    s = SmzState(has_impact=True, c_x=3.0, c_y=0.0, engaged=True, side=1, psi_oa_u=7.0)
    none = np.zeros(0)
    for _ in range(9):
        s = confirm_impact(s, 0.0, 0.0, 0.0, none, none, 0.1, R_S, 1.0)
        assert s.has_impact  # kept for a while (paper Fig. 8f)
    assert not confirm_impact(s, 0.0, 0.0, 0.0, none, none, 0.2, R_S, 1.0).has_impact
    # With something else in view, C_OA moves there and the winding survives.
    b, d = np.array([math.pi / 2]), np.array([4.0])
    moved = confirm_impact(s, 0.0, 0.0, 0.0, b, d, 0.2, R_S, 1.0)
    assert (moved.c_x, moved.c_y) == pytest.approx((0.0, 4.0))
    assert moved.psi_oa_u == 7.0 and moved.engaged
    # A reading within r_S of C_OA confirms it.
    seen = confirm_impact(s, 0.0, 0.0, 0.0, np.array([0.0]), np.array([3.2]), 0.2, R_S, 1.0)
    assert seen.unconfirmed_s == 0.0 and (seen.c_x, seen.c_y) == (3.0, 0.0)


def test_engaged_rover_keeps_the_wall_it_follows_between_two_walls() -> None:
    """Between two walls about 2 r_S apart (u-trap with ArduPilot's limits: 8 m for
    r_S 3.79 m) a reading of the wall across the robot, a little nearer than the
    followed one, must not take C_OA while engaged: with the kept side psi_OA would
    turn round by pi, the wind gate let go, and the path lead back into the trap
    (test_end_to_end_as_on_a_real_rover[u-trap-ardupilot] circled there). A reading
    round a concave corner (pi/2 from C_OA) and one of another rover still do.
    (Broken on purpose, kept_side returning the distances as they are: C_OA moves to
    the wall across, the rover disengages.)"""
    vehicle, gains = Vehicle(), Gains()
    r_s = 3.79
    params = GuidanceParams(vehicle, gains, Limits(), r_s)
    # Heading west (pi) along a wall 3.95 m to its right (north), the path east (0):
    # engaged, side -1, psi_OA west, wound pi away from the path.
    pose = Pose(7.6, 0.05, math.pi)
    smz = SmzState(
        has_impact=True, c_x=7.6, c_y=4.0, c_bearing=-math.pi / 2, engaged=True, side=-1,
        phi_u=math.pi / 2, psi_oa_u=math.pi,
    )  # fmt: skip
    north, south = -math.pi / 2, math.pi / 2  # bearings, heading west
    bearings = np.array([north, south])
    distances = np.array([3.95, 3.93])  # the wall across is 2 cm nearer
    cruise = params.limits.cruise_speed_m_s

    def still(n: int) -> Movers:  # nothing tracked as moving
        e = np.zeros(0)
        return Movers(e, e, e, e, e, e, np.zeros(n, dtype=np.bool_))

    out, _dist, _r, tgt = smz_target(
        params, smz, pose, bearings, distances, 0.05, None, 0.0, 0.0, still(2), cruise
    )
    assert (out.c_x, out.c_y) == pytest.approx((7.6, 4.0), abs=0.01)
    assert out.engaged and out.side == -1 and tgt is not None
    assert tgt.psi_oa == pytest.approx(math.pi, abs=0.05)  # still west, out of the trap
    # A wall ahead (a concave corner) is taken as before.
    ahead = smz_target(
        params,
        smz,
        pose,
        np.array([north, 0.0]),
        np.array([3.95, 3.0]),
        0.05,
        None,
        0.0,
        0.0,
        still(2),
        cruise,
    )[0]
    assert (ahead.c_x, ahead.c_y) == pytest.approx((4.6, 0.05), abs=0.01)
    # Another rover across is taken as before (core.fleet replaces it every step).
    rover = smz_target(params, smz, pose, bearings, distances, 0.05, 1, 0.0, 0.0, still(2), cruise)[
        0
    ]
    assert rover.c_rover and rover.c_y == pytest.approx(0.05 - 3.93, abs=0.01)
