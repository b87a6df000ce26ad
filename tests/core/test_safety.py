"""The safety filter (core.safety): its certificate against an independent model.

The reference here integrates the same autopilot response (first-order lag in phases
A and B, a decel-limited ramp behind the lag along the arc in phase C) in fine steps,
and measures the distance to each shadow with a differently written formula (bearing
test with atan2, point-to-ray distance). The filter must never issue a command whose
reference trajectory comes nearer than B_S to a shadow while the rover starts clear
of B_S, and must return the request itself whenever the request is clearly safe.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.core.safety import (
    AutopilotResponse,
    SafetyState,
    distance_to_shadows,
    filter_command,
    shadows,
)

B_S = 0.5
LAG = 0.16
RESPONSE = AutopilotResponse(motor_time_constant_s=0.05, decel_max_m_s2=1.0)
FINE_DT = 1e-3
TURN = (3.5 * math.tanh(1.0), 0.1 * 10.0 * math.pi, 0.25)  # the default vehicle's
# Half the filter's largest sample spacing at 2 m/s (stopping arc / 16) plus its 1 mm
# integration bound, rounded up: a request this far clear must come back unchanged.
CLEAR_MARGIN = 0.1


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def ref_distance(px: float, py: float, sh: tuple[float, float, float, float, float]) -> float:
    """Distance from a point to {|q - O| >= d, bearing in [b - h, b + h]}."""
    ox, oy, b, h, d = sh
    rx, ry = px - ox, py - oy
    rho = math.hypot(rx, ry)
    if rho > 0.0 and abs(_wrap(math.atan2(ry, rx) - b)) <= h:
        return max(d - rho, 0.0)
    best = math.inf
    for edge in (b - h, b + h):
        ex, ey = math.cos(edge), math.sin(edge)
        t = max(rx * ex + ry * ey, d)
        best = min(best, math.hypot(rx - t * ex, ry - t * ey))
    return best


def ref_trajectory(
    pose: tuple[float, float, float],
    velocity: tuple[float, float],
    previous: tuple[float, float],
    command: tuple[float, float],
    dt: float,
) -> list[tuple[float, float]]:
    """The rover's predicted path in FINE_DT steps (exact lag, midpoint heading)."""
    tau = RESPONSE.motor_time_constant_s
    x, y, psi = pose
    u, r = max(velocity[0], 0.0), velocity[1]
    pts = [(x, y)]

    def lag_phase(
        x: float, y: float, psi: float, u: float, r: float, tgt: tuple[float, float], span: float
    ) -> tuple[float, float, float, float, float]:
        n = max(1, math.ceil(span / FINE_DT))
        h = span / n
        a = math.exp(-h / tau)
        for _ in range(n):
            u1 = tgt[0] + (u - tgt[0]) * a
            r1 = tgt[1] + (r - tgt[1]) * a
            # int u over the step is exact; the heading at the middle to second order.
            ds = tgt[0] * h + (u - tgt[0]) * tau * (1.0 - a)
            mid = psi + tgt[1] * 0.5 * h + (r - tgt[1]) * tau * (1.0 - math.exp(-0.5 * h / tau))
            x += ds * math.cos(mid)
            y += ds * math.sin(mid)
            psi += tgt[1] * h + (r - tgt[1]) * tau * (1.0 - a)
            u, r = u1, r1
            pts.append((x, y))
        return x, y, psi, u, r

    x, y, psi, u, r = lag_phase(x, y, psi, u, r, previous, LAG)
    x, y, psi, u, r = lag_phase(x, y, psi, u, r, command, dt)
    # C: ramp the target down at the decel limit, the speed lagging it, along the arc.
    kappa = r / u if u > 1e-3 else 0.0
    if u <= 1e-3:
        return pts
    dec = RESPONSE.decel_max_m_s2
    target = u
    while u > 1e-5 or target > 0.0:
        target = max(target - dec * FINE_DT, 0.0)
        u_next = target + (u - target) * math.exp(-FINE_DT / tau)
        ds = 0.5 * (u + u_next) * FINE_DT
        mid = psi + 0.5 * kappa * ds
        x += ds * math.cos(mid)
        y += ds * math.sin(mid)
        psi += kappa * ds
        u = u_next
        pts.append((x, y))
    return pts


def ref_clearance(pts: list[tuple[float, float]], secs: list[tuple[float, ...]]) -> float:
    return min(ref_distance(px, py, sh) for px, py in pts for sh in secs)  # type: ignore[arg-type]


sector = st.tuples(
    st.floats(-1.5, 1.5),  # origin x
    st.floats(-1.5, 1.5),  # origin y
    st.floats(-math.pi, math.pi),  # bearing
    st.floats(0.0, math.radians(25.0)),  # half width
    st.floats(0.2, 4.0),  # distance
)


@settings(max_examples=400, deadline=None)
@given(
    secs=st.lists(sector, min_size=1, max_size=6),
    psi=st.floats(-math.pi, math.pi),
    u0=st.floats(0.0, 2.0),
    r0=st.floats(-1.5, 1.5),
    prev=st.tuples(st.floats(0.0, 2.0), st.floats(-1.5, 1.5)),
    req=st.tuples(st.floats(0.0, 2.0), st.floats(-2.0, 2.0)),
    dt=st.sampled_from([0.02, 0.05, 0.1]),
)
def test_filter_never_lets_the_predicted_clearance_cross_b_s(
    secs: list[tuple[float, float, float, float, float]],
    psi: float,
    u0: float,
    r0: float,
    prev: tuple[float, float],
    req: tuple[float, float],
    dt: float,
) -> None:
    """Broken on purpose: with phase A left out (the dead time set to 0 in ``predict``)
    hypothesis finds a command whose reference path comes within 0.261 m of a shadow
    (B_S = 0.5 m). Dropping the half-spacing margin or the u_B tau term of the stopping
    arc was not caught in 400 examples: both are bounds whose effect is second order."""
    arr = np.array(secs, dtype=float)
    sh = shadows(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4])
    pose = (0.0, 0.0, psi)
    state, out = filter_command(
        req[0], req[1], pose, (u0, r0), SafetyState(*prev), sh, B_S, LAG, dt, RESPONSE, TURN
    )
    r_req = min(max(req[1], -RESPONSE.steer_rate_max_rad_s), RESPONSE.steer_rate_max_rad_s)
    assert 0.0 <= out.u <= req[0] and state.u == out.u and state.r in (r_req, 0.0, out.r)
    if out.r not in (req[1], 0.0):  # another yaw rate: within the law's turn and the wheels
        assert abs(out.r) <= TURN[0] and out.u + TURN[2] * abs(out.r) <= TURN[1] + 1e-9
    here = ref_clearance([(0.0, 0.0)], secs)
    if out.certified and here >= B_S + CLEAR_MARGIN:
        issued = ref_trajectory(pose, (u0, r0), prev, (state.u, state.r), dt)
        assert ref_clearance(issued, secs) >= B_S - 1e-6
    requested = ref_trajectory(pose, (u0, r0), prev, (req[0], r_req), dt)
    if ref_clearance(requested, secs) >= B_S + CLEAR_MARGIN:
        assert (out.u, out.r) == req and not out.changed


def test_distance_to_shadows_matches_the_reference() -> None:
    rng = np.random.default_rng(3)
    secs = [
        (*rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi), rng.uniform(0, 0.6), d)
        for d in rng.uniform(0.1, 3.0, 40)
    ]
    arr = np.array(secs)
    sh = shadows(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4])
    pts = rng.uniform(-4, 4, (200, 2))
    got = distance_to_shadows(pts[:, 0], pts[:, 1], sh)
    want = np.array([[ref_distance(px, py, s) for s in secs] for px, py in pts])
    assert np.allclose(got, want, atol=1e-9)


def test_stopped_rover_may_turn_in_place_beside_a_wall() -> None:
    """Stopped 0.505 m from a wall ahead: driving on is refused, turning in place is not."""
    b = np.radians(np.arange(-30, 31, 5.0))
    d = 0.505 / np.cos(b)
    n = b.shape[0]
    sh = shadows(np.zeros(n), np.zeros(n), b, np.full(n, math.radians(2.5)), d)
    _, out = filter_command(
        1.0, 0.0, (0, 0, 0), (0.0, 0.0), SafetyState(), sh, B_S, LAG, 0.05, RESPONSE
    )
    assert out.changed and out.certified and out.u == 0.0
    _, turn = filter_command(
        0.0, 1.5, (0, 0, 0), (0.0, 0.0), SafetyState(), sh, B_S, LAG, 0.05, RESPONSE
    )
    assert not turn.changed and (turn.u, turn.r) == (0.0, 1.5)
    # Driving away from it (heading pi) is the request itself.
    _, away = filter_command(
        1.0, 0.0, (0, 0, math.pi), (0.0, 0.0), SafetyState(), sh, B_S, LAG, 0.05, RESPONSE
    )
    assert not away.changed and away.u == 1.0
