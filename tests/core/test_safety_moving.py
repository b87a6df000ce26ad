"""The safety filter with moving objects (core.safety + core.moving), against the
independent reference of tests/core/test_safety.py (fine-step trajectory) and a
separately written capsule distance.

The certificate with moving objects: the issued command's reference path keeps B_S
from the region each object sweeps within the filter's horizon whenever the rover
starts clear of it; when it does not (an object driving at the rover faster than it
can escape), the command issued never brings the rover nearer than it is, and the
fallback is the stop (passive safety: stopped at contact).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.core.safety import SafetyState, filter_command, no_shadows
from smz_rover.core.tracking import Movers
from tests.core.test_safety import B_S, CLEAR_MARGIN, LAG, RESPONSE, TURN, ref_trajectory

Obj = tuple[float, float, float, float, float, float]  # cx, cy, vx, vy, radius, sigma_v


def _horizon(u0: float, prev_u: float, u_req: float, dt: float) -> float:
    v = max(u0, prev_u, u_req)
    return LAG + dt + v / RESPONSE.decel_max_m_s2 + RESPONSE.motor_time_constant_s


def ref_capsule_distance(px: float, py: float, ob: Obj, horizon: float) -> float:
    """Distance from a point to where the object can be within the horizon."""
    cx, cy, vx, vy, radius, sigma_v = ob
    ex, ey = vx * horizon, vy * horizon
    l2 = ex * ex + ey * ey
    t = 0.0 if l2 == 0.0 else min(max(((px - cx) * ex + (py - cy) * ey) / l2, 0.0), 1.0)
    gap = math.hypot(px - cx - t * ex, py - cy - t * ey)
    return max(gap - radius - 2.0 * sigma_v * horizon, 0.0)


def _clearance(pts: list[tuple[float, float]], objs: list[Obj], horizon: float) -> float:
    return min(ref_capsule_distance(x, y, ob, horizon) for x, y in pts for ob in objs)


obj = st.tuples(
    st.floats(-5.0, 5.0),
    st.floats(-5.0, 5.0),
    st.floats(-2.5, 2.5),
    st.floats(-2.5, 2.5),
    st.floats(0.1, 0.5),
    st.floats(0.0, 0.3),
)


@settings(max_examples=400, deadline=None)
@given(
    objs=st.lists(obj, min_size=1, max_size=3),
    psi=st.floats(-math.pi, math.pi),
    u0=st.floats(0.0, 2.0),
    r0=st.floats(-1.5, 1.5),
    prev=st.tuples(st.floats(0.0, 2.0), st.floats(-1.5, 1.5)),
    req=st.tuples(st.floats(0.0, 2.0), st.floats(-2.0, 2.0)),
    dt=st.sampled_from([0.02, 0.05, 0.1]),
)
def test_filter_keeps_b_s_from_swept_regions_or_stops(
    objs: list[Obj],
    psi: float,
    u0: float,
    r0: float,
    prev: tuple[float, float],
    req: tuple[float, float],
    dt: float,
) -> None:
    """Broken on purpose: with the capsule's length dropped (``swept`` at horizon 0)
    hypothesis finds issued paths well inside B_S of the swept region."""
    arr = np.array(objs, dtype=float)
    movers = Movers(*arr.T, np.zeros(0, dtype=np.bool_))
    pose = (0.0, 0.0, psi)
    state, out = filter_command(
        req[0],
        req[1],
        pose,
        (u0, r0),
        SafetyState(*prev),
        no_shadows(),
        B_S,
        LAG,
        dt,
        RESPONSE,
        TURN,
        movers,
    )
    horizon = _horizon(u0, prev[0], req[0], dt)
    here = _clearance([(0.0, 0.0)], objs, horizon)
    if not out.certified:
        assert (out.u, out.r) == (0.0, 0.0)  # the stop: passive safety
        return
    issued = ref_trajectory(pose, (u0, r0), prev, (state.u, state.r), dt)
    clear = _clearance(issued, objs, horizon)
    if here >= B_S + CLEAR_MARGIN:
        assert clear >= B_S - 1e-6
    else:
        # Already inside: never nearer than it is (within the sampling margin).
        assert clear >= min(here, B_S) - CLEAR_MARGIN
    r_req = min(max(req[1], -RESPONSE.steer_rate_max_rad_s), RESPONSE.steer_rate_max_rad_s)
    requested = ref_trajectory(pose, (u0, r0), prev, (req[0], r_req), dt)
    if _clearance(requested, objs, horizon) >= B_S + CLEAR_MARGIN:
        assert (out.u, out.r) == req and not out.changed


def _one_mover(cx: float, cy: float, vx: float, vy: float) -> Movers:
    a = np.array
    return Movers(a([cx]), a([cy]), a([vx]), a([vy]), a([0.15]), a([0.1]), a([True]))


def test_a_slower_object_ahead_going_our_way_is_followed_beyond_the_smz() -> None:
    """core.moving.follow_speed: ahead and going our way, the cap holds the object's
    edge at the gap wanted (at the gap: its speed; nearer: slower; far: the cruise);
    crossing, head-on, behind or stopped: no cap (the SMZ's business)."""
    from smz_rover.core.fleet import FOLLOW_GAIN_PER_S
    from smz_rover.core.moving import follow_speed

    gap = 3.0
    at_gap = _one_mover(gap + 0.15, 0.0, 1.0, 0.0)
    assert follow_speed(at_gap, 0.0, 0.0, 0.0, gap, 2.0) == pytest.approx(1.0)
    near = _one_mover(2.0 + 0.15, 0.0, 1.0, 0.0)
    assert follow_speed(near, 0.0, 0.0, 0.0, gap, 2.0) == pytest.approx(
        1.0 - FOLLOW_GAIN_PER_S * 1.0
    )
    assert follow_speed(_one_mover(20.0, 0.0, 1.0, 0.0), 0.0, 0.0, 0.0, gap, 2.0) == 2.0
    for crossing in (
        _one_mover(3.0, 0.0, 0.0, 1.0),  # crossing
        _one_mover(3.0, 0.0, -1.0, 0.0),  # head-on
        _one_mover(-3.0, 0.0, 1.0, 0.0),  # behind
        _one_mover(3.0, 0.0, 0.05, 0.0),  # stopped
    ):
        assert follow_speed(crossing, 0.0, 0.0, 0.0, gap, 2.0) == 2.0
