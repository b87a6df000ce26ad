"""Parameters of the guidance core: plain frozen dataclasses, validated by ``smz_rover.config``.

Three kinds, kept apart:

- ``Gains``: tuning constants of the laws (the path-following law (8)-(11) and the
  SMZ's engagement and memory). They change how the rover steers; the certificate's
  numbers follow from them through ``core.design``.
- ``Limits``: what the design certifies and the mission asks: the design speed u_d
  (every term of r_S scales with it), the clearance B_S, the dead time T_lag, the
  autopilot's turn-rate limits, and how the rover stops at the end of the path.
- ``GuidanceParams``: the above with the vehicle, r_S from ``core.design`` and the
  autopilot response the safety filter predicts through: everything a step needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from smz_rover.core.autopilot import AutopilotLimits, autopilot_terms
from smz_rover.core.records import Vehicle as Vehicle
from smz_rover.core.safety import AutopilotResponse


@dataclass(frozen=True, slots=True)
class Gains:
    """Gains of the saturated law (SPEC 3) and of the SMZ (SPEC 4)."""

    k3: float = 3.5
    k_k: float = 1.0
    k_delta: float = 1.0
    theta_a: float = math.pi / 2.0
    # K_2 of (17)-(19): the gain of the unsaturated reference law (5) whose
    # exponential convergence bounds the saturated law's maneuvers (Table 1's k_1).
    k2: float = 1.0
    hysteresis_rad: float = math.radians(3.0)  # of the engagement cone, on leaving (12)
    # A stored C_OA with no reading inside its SMZ circle for this long expires.
    impact_expiry_s: float = 1.0


@dataclass(frozen=True, slots=True)
class Limits:
    """Speeds, margins and tolerances: the design's inputs besides the gains (SPEC 4.5)
    and the end of the path (SPEC 3)."""

    cruise_speed_m_s: float = 2.0  # u_d: the speed r_S is designed for
    safety_margin_m: float = 0.5  # B_S
    lag_s: float = 0.16  # T_lag (core.design.lag)
    brake_decel_m_s2: float = 1.0  # the end-of-path brake (core.speed)
    goal_tolerance_m: float = 0.3
    # The autopilot's turn-rate limits: part of the design (core.autopilot).
    autopilot: AutopilotLimits = field(default_factory=AutopilotLimits)


@dataclass(frozen=True, slots=True)
class GuidanceParams:
    """Everything one guidance step needs; r_S comes from ``core.design``."""

    vehicle: Vehicle
    gains: Gains
    limits: Limits
    r_s_m: float
    # The autopilot's response, which the safety filter (core.safety) predicts through.
    response: AutopilotResponse = field(default_factory=AutopilotResponse)
    # Taken off every reading's distance by the filter: the sensors' range error.
    range_margin_m: float = 0.0
    # The yaw rate the autopilot executes (core.autopilot), from vehicle and limits.
    turn_rate_cap_rad_s: float = field(init=False)

    def __post_init__(self) -> None:
        cap = autopilot_terms(self.vehicle, self.limits.autopilot).turn_rate_cap_rad_s
        object.__setattr__(self, "turn_rate_cap_rad_s", cap)
