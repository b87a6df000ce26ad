"""The admissibility conditions (10) and (18) of the paper, and the bounds they set.

(10): the saturated law keeps both wheels within w_max for every state when
w_max > L/(4R), u_d <= u_max and k3 + k_k/2 < (R/L) w_max. (18): the SMZ's intrusion
bound holds when (R/L) w_max > k3 > K_2 (1 + pi^2/4). ``smz_rover.config`` turns a
violation into a one-line error naming the config key; the design reports the bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from smz_rover.core.records import Vehicle


def u_max(vehicle: Vehicle) -> float:
    """Largest cruise speed the saturated law admits, eq (10): (R w_max - L/4)/(1 + L/4)."""
    r, lt, w = vehicle.wheel_radius_m, vehicle.half_track_m, vehicle.wheel_speed_max_rad_s
    return (r * w - lt / 4.0) / (1.0 + lt / 4.0)


def k3_min(k2: float) -> float:
    """The lower end of (18): k3 > K_2 (1 + pi^2/4)."""
    return k2 * (1.0 + math.pi**2 / 4.0)


@dataclass(frozen=True, slots=True)
class Violation:
    """A failed condition: ``owner`` (``vehicle`` or ``guidance``) and ``parameter`` name
    the value at fault, ``rule`` says the condition with its number and the numbers."""

    owner: str
    parameter: str
    value: float
    rule: str


def violation(
    vehicle: Vehicle, k3: float, k_k: float, k2: float, cruise_m_s: float
) -> Violation | None:
    """The first of (10) and (18) that fails, or None when all hold."""
    rad, lt, w = vehicle.wheel_radius_m, vehicle.half_track_m, vehicle.wheel_speed_max_rad_s
    if w <= lt / (4.0 * rad):
        return Violation(
            "vehicle", "wheel_speed_max_rad_s", w, f"(10) needs w_max > L/(4R) = {lt / (4 * rad):g}"
        )
    top = u_max(vehicle)
    if cruise_m_s > top:
        return Violation(
            "guidance",
            "cruise_speed_m_s",
            cruise_m_s,
            f"(10) needs u_d <= u_max = (R w_max - L/4)/(1 + L/4) = {top:.4g} m/s",
        )
    yaw_max = vehicle.yaw_rate_max
    if k3 + k_k / 2.0 >= yaw_max:
        return Violation(
            "guidance",
            "k3",
            k3,
            f"(10) needs k3 + k_k/2 = {k3 + k_k / 2:g} < (R/L) w_max = {yaw_max:.4g}",
        )
    low = k3_min(k2)
    if not low < k3 < yaw_max:
        return Violation(
            "guidance",
            "k3",
            k3,
            f"(18) needs (R/L) w_max = {yaw_max:.4g} > k3 > K_2 (1 + pi^2/4) = {low:.4g} "
            f"(K_2 = guidance.k2 = {k2:g})",
        )
    return None
