"""The autopilot-limits stage: what ArduPilot's AR_AttitudeControl does to a turn rate.

ATC_STR_RAT_MAX clamps the turn rate it is asked for and ATC_STR_ACC_MAX slews it. The
guidance scales its request to the cap before the safety filter (core.guidance), so the
filter certifies what the autopilot executes; the design (core.design) budgets the slew.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from smz_rover.core.records import Vehicle


@dataclass(frozen=True, slots=True)
class AutopilotLimits:
    """What the autopilot executes of a turn-rate setpoint (0 = no limit): ArduPilot's
    ATC_STR_RAT_MAX clamps it, ATC_STR_ACC_MAX slews it (both in rad/s, rad/s^2 here)."""

    turn_rate_max_rad_s: float = 0.0
    turn_accel_max_rad_s2: float = 0.0


@dataclass(frozen=True, slots=True)
class AutopilotTerms:
    """What the autopilot's turn-rate limits add to the design."""

    turn_rate_cap_rad_s: float  # the law's yaw rate is executed up to this
    turn_response_s: float  # a lag in r_S: reaching a turn rate takes this long


def autopilot_terms(vehicle: Vehicle, limits: AutopilotLimits) -> AutopilotTerms:
    """The yaw-rate cap and the turn-response lag the autopilot imposes.

    The cap: the smaller of (R/L) w_max (both wheels at the limit, opposite ways) and
    ATC_STR_RAT_MAX. The lag: ATC_STR_ACC_MAX slews the turn rate it is asked for, so a
    reversal from -cap to +cap takes 2 cap / a; the heading it loses against an instant
    reversal, 2 cap^2 / a, is that of a pure delay of cap / a at the rate difference
    2 cap. That delay is driven on old data like the sensing lag: it enters r_S as
    u_d x cap / a (SPEC 4.5's T_lag term).
    """
    cap = vehicle.yaw_rate_max
    if limits.turn_rate_max_rad_s > 0.0:
        cap = min(cap, limits.turn_rate_max_rad_s)
    accel = limits.turn_accel_max_rad_s2
    response = cap / accel if accel > 0.0 else 0.0
    return AutopilotTerms(cap, response)


def cap_turn_rate(u: float, r: float, cap: float) -> tuple[float, float, bool]:
    """(u, r) with |r| <= cap, scaled along the same curvature r/u (the turn the law
    wants, driven slower) rather than clipping r alone (a wider turn). Returns
    (u, r, capped)."""
    if abs(r) <= cap or not math.isfinite(r):
        return u, r, False
    k = cap / abs(r)
    return u * k, r * k, True
