"""The saturated law keeps both wheels within w_max for every state (SPEC 3, eq 7)."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.core.admissible import u_max
from smz_rover.core.law import saturated_law, wheel_speeds
from smz_rover.core.params import Gains, Limits, Vehicle

finite = {"allow_nan": False, "allow_infinity": False}


@st.composite
def admissible(draw: st.DrawFn) -> tuple[Vehicle, Gains, float]:
    """Random vehicles, gains and cruise speeds satisfying (10) and (18)."""
    radius = draw(st.floats(0.03, 0.5))
    half_track = draw(st.floats(0.05, 1.0))
    w_max = draw(st.floats(1.05, 40.0)) * max(half_track / (4 * radius), 1.0)
    vehicle = Vehicle(radius, half_track, w_max, 0.2)
    yaw_max = vehicle.yaw_rate_max
    k_k = draw(st.floats(0.01, 2.0)) * yaw_max / 4
    k3 = draw(st.floats(0.01, 0.99)) * (yaw_max - k_k / 2)
    u_d = draw(st.floats(0.0, 1.0)) * u_max(vehicle)
    gains = Gains(
        k3=k3,
        k_k=k_k,
        k_delta=draw(st.floats(0.05, 10.0)),
        theta_a=draw(st.floats(0.05, math.pi / 2)),
    )
    return vehicle, gains, u_d


@settings(max_examples=3000, deadline=None)
@given(
    params=admissible(),
    s1=st.floats(-100.0, 100.0, **finite),
    y1=st.floats(-100.0, 100.0, **finite),
    theta=st.floats(-20.0, 20.0, **finite),
    curvature=st.floats(-10.0, 10.0, **finite),
)
def test_wheels_never_exceed_w_max(
    params: tuple[Vehicle, Gains, float], s1: float, y1: float, theta: float, curvature: float
) -> None:
    vehicle, gains, u_d = params
    out = saturated_law(s1, y1, theta, curvature, u_d, vehicle, gains)
    w_left, w_right = wheel_speeds(out.u, out.r, vehicle)
    tol = 1e-9 * vehicle.wheel_speed_max_rad_s
    assert abs(w_left) <= vehicle.wheel_speed_max_rad_s + tol
    assert abs(w_right) <= vehicle.wheel_speed_max_rad_s + tol
    assert out.u >= 0.0
    for value in (out.u, out.r, out.s_dot, out.delta, out.k4, w_left, w_right):
        assert math.isfinite(value)


def test_on_the_path_drives_at_cruise_speed() -> None:
    """Zero error on a straight path: u = u_d and no turn (paper, after eq 11)."""
    vehicle, gains, u_d = Vehicle(), Gains(), Limits().cruise_speed_m_s
    out = saturated_law(0.0, 0.0, 0.0, 0.0, u_d, vehicle, gains)
    assert math.isclose(out.u, u_d, rel_tol=1e-12)
    assert out.r == 0.0
    assert out.s_dot == out.u


def test_reverse_speed_is_clamped() -> None:
    """A huge heading error with a big k3 would ask for u < 0 without the clamp."""
    vehicle = Vehicle()
    gains = Gains(k3=12.0, k_k=1.0)
    out = saturated_law(0.0, 0.0, 3.0, 0.0, 2.0, vehicle, gains)
    raw = vehicle.wheel_radius_m * vehicle.wheel_speed_max_rad_s - 0.25 * (0.25 + 12.0**2)
    assert raw < 0.0  # the unclamped law would reverse
    assert out.u == 0.0
