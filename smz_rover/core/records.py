"""Plain records every core stage shares: the pose and the vehicle."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Pose:
    """The rover's pose in the planar frame of SPEC section 1."""

    x: float  # east, m
    y: float  # north, m
    psi: float  # rad, counter-clockwise from east


@dataclass(frozen=True, slots=True)
class Vehicle:
    """Skid-steer vehicle (paper section 2): wheel radius R, half-track L, wheel limit w_max."""

    wheel_radius_m: float = 0.1
    half_track_m: float = 0.25
    wheel_speed_max_rad_s: float = 10.0 * math.pi
    footprint_radius_m: float = 0.3

    @property
    def yaw_rate_max(self) -> float:
        """(R/L) w_max: the yaw rate with one wheel at +w_max and the other at -w_max."""
        return self.wheel_radius_m / self.half_track_m * self.wheel_speed_max_rad_s
