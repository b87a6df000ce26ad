"""Parameters of the guidance core: plain frozen dataclasses, validated by ``smz_rover.config``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from smz_rover.core.safety import AutopilotResponse


@dataclass(frozen=True, slots=True)
class Vehicle:
    """Skid-steer vehicle (paper section 2): wheel radius R, half-track L, wheel limit w_max."""

    wheel_radius_m: float = 0.1
    half_track_m: float = 0.25
    wheel_speed_max_rad_s: float = 10.0 * math.pi
    footprint_radius_m: float = 0.3

    @property
    def u_max(self) -> float:
        """Largest cruise speed the saturated law admits, eq (10)."""
        r, lt, w = self.wheel_radius_m, self.half_track_m, self.wheel_speed_max_rad_s
        return (r * w - lt / 4.0) / (1.0 + lt / 4.0)

    @property
    def yaw_rate_max(self) -> float:
        """(R/L) w_max: the yaw rate with one wheel at +w_max and the other at -w_max."""
        return self.wheel_radius_m / self.half_track_m * self.wheel_speed_max_rad_s


@dataclass(frozen=True, slots=True)
class AutopilotLimits:
    """What the autopilot executes of a turn-rate setpoint (0 = no limit): ArduPilot's
    ATC_STR_RAT_MAX clamps it, ATC_STR_ACC_MAX slews it (both in rad/s, rad/s^2 here)."""

    turn_rate_max_rad_s: float = 0.0
    turn_accel_max_rad_s2: float = 0.0


@dataclass(frozen=True, slots=True)
class Gains:
    """Guidance gains and the SMZ design inputs (SPEC sections 3 and 4)."""

    k3: float = 3.5
    k_k: float = 1.0
    k_delta: float = 1.0
    theta_a: float = math.pi / 2.0
    # K_2 of (17)-(19): the gain of the unsaturated reference law (5) whose
    # exponential convergence bounds the saturated law's maneuvers (Table 1's k_1).
    k2: float = 1.0
    cruise_speed_m_s: float = 2.0
    safety_margin_m: float = 0.5
    lag_s: float = 0.16
    hysteresis_rad: float = math.radians(3.0)
    brake_decel_m_s2: float = 1.0
    goal_tolerance_m: float = 0.3
    # A stored C_OA with no reading inside its SMZ circle for this long expires.
    impact_expiry_s: float = 1.0
    # The autopilot's turn-rate limits: part of the design (core.design.autopilot_terms).
    limits: AutopilotLimits = AutopilotLimits()


@dataclass(frozen=True, slots=True)
class GuidanceParams:
    """Everything one guidance step needs; r_S comes from ``core.design``."""

    vehicle: Vehicle
    gains: Gains
    r_s_m: float
    # The autopilot's response, which the safety filter (core.safety) predicts through.
    response: AutopilotResponse = field(default_factory=AutopilotResponse)
    # Taken off every reading's distance by the filter: the sensors' range error.
    range_margin_m: float = 0.0
