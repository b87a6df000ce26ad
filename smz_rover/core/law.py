"""Path following with wheel saturation: paper eqs (4)-(11), as fixed by SPEC section 3.

Pure functions of the Frenet errors; the same law drives the path target and the
SMZ avoidance target (with s1 = 0 and c = +-1/r_S, SPEC 4.3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from smz_rover.core.admissible import u_max
from smz_rover.core.angles import wrap
from smz_rover.core.params import Gains
from smz_rover.core.records import Vehicle


@dataclass(frozen=True, slots=True)
class LawOutput:
    u: float  # forward speed, m/s, >= 0
    r: float  # yaw rate, rad/s, counter-clockwise positive
    s_dot: float  # virtual target speed along the path, eq (11)
    delta: float  # approach angle delta(y1)
    k4: float


def approach_angle(y1: float, gains: Gains) -> tuple[float, float]:
    """delta(y1) = -theta_A tanh(k_delta y1) and its derivative d delta / d y1."""
    th = math.tanh(gains.k_delta * y1)
    return -gains.theta_a * th, -gains.theta_a * gains.k_delta * (1.0 - th * th)


def saturated_law(
    s1: float,
    y1: float,
    theta: float,
    curvature: float,
    cruise_speed: float,
    vehicle: Vehicle,
    gains: Gains,
) -> LawOutput:
    """One evaluation of (8)-(11): yaw rate and the speed that keeps both wheels <= w_max."""
    delta, d_delta = approach_angle(y1, gains)
    one_minus = 1.0 - s1 * d_delta
    q = s1 * curvature * one_minus
    k4 = gains.k_k / (1.0 + q * q)  # (9): |k4 q| <= k_k / 2
    f_r = -gains.k3 * math.tanh(wrap(theta - delta)) + k4 * q  # (9)
    g_r = curvature * math.cos(theta) * one_minus + d_delta * math.sin(theta)  # (9)
    lt = vehicle.half_track_m
    # (9) speed law, clamped at 0: below it the law would ask for reverse (SPEC 3).
    u = (cruise_speed / u_max(vehicle)) * (
        (vehicle.wheel_radius_m * vehicle.wheel_speed_max_rad_s - lt * (0.25 + f_r * f_r))
        / (1.0 + lt * (0.25 + g_r * g_r))
    )
    if u < 0.0:
        u = 0.0
    r = f_r + g_r * u  # (8)
    s_dot = u * math.cos(theta) + k4 * s1  # (11)
    return LawOutput(u, r, s_dot, delta, k4)


def wheel_speeds(u: float, r: float, vehicle: Vehicle) -> tuple[float, float]:
    """Actuation model (2): (w_left, w_right) in rad/s."""
    rad, lt = vehicle.wheel_radius_m, vehicle.half_track_m
    return (u - lt * r) / rad, (u + lt * r) / rad


def within_wheel_limits(u: float, r: float, vehicle: Vehicle) -> tuple[float, float, bool]:
    """A last guard before a setpoint leaves: finite, and both wheels within w_max.

    The law respects (7) by construction; this catches what it cannot (a bug, a
    hostile input). Non-finite -> (0, 0); too fast -> scaled down along the same
    curvature. Returns (u, r, changed).
    """
    if not (math.isfinite(u) and math.isfinite(r)):
        return 0.0, 0.0, True
    w_left, w_right = wheel_speeds(u, r, vehicle)
    worst = max(abs(w_left), abs(w_right))
    if worst <= vehicle.wheel_speed_max_rad_s:
        return u, r, False
    k = vehicle.wheel_speed_max_rad_s / worst * (1.0 - 1e-12)
    return u * k, r * k, True
