"""Skid-steer unicycle with motor lag, as the simulated rover's body.

Frames: position in the scenario's ``[north, east]`` metres, heading in radians
clockwise from north (NED). Speeds handed in and out are the planar ones of SPEC
section 2: forward speed ``u`` (m/s) and yaw rate ``r`` (rad/s, counter-clockwise
positive), so ``heading' = -r``.
"""

from __future__ import annotations

import math

from smz_rover.config import VehicleConfig


def mix_turn_first(
    u: float, r: float, wheel_radius: float, half_track: float, w_max: float
) -> tuple[float, float]:
    """Fit a commanded (u, r) into the wheel limit, turn rate first.

    ArduPilot's skid-steer mixer (``AR_MotorsUGV::output_skid_steering``) scales
    steering and throttle back when ``|steering| + |throttle| > 1``; with
    ``MOT_STR_THR_MIX`` at 1 it keeps the steering and gives throttle only what is
    left. That is modelled here: ``r`` is kept (clipped only to ``(R/L) w_max``,
    the rate with one wheel at ``+w_max`` and the other at ``-w_max``), then ``|u|``
    is reduced to ``R w_max - L |r|``, so that ``|w_l|, |w_r| <= w_max``.
    (ArduPilot's default MOT_STR_THR_MIX = 0.5 scales both in proportion instead.)
    """
    r_lim = wheel_radius * w_max / half_track
    r = min(max(r, -r_lim), r_lim)
    u_lim = max(wheel_radius * w_max - half_track * abs(r), 0.0)
    u = min(max(u, -u_lim), u_lim)
    return u, r


class SkidSteer:
    """Unicycle kinematics driven through two lagging wheels.

    Each wheel follows its commanded speed with a first-order lag
    (``motor_time_constant_s``; 0 = no lag), integrated exactly over the step. A
    collision latches: the wheels stop at once and the vehicle stays where it is.
    """

    __slots__ = (
        "_alpha",
        "_alpha_dt",
        "cmd_r",
        "cmd_u",
        "collided",
        "east",
        "half_track",
        "heading",
        "north",
        "radius",
        "tau",
        "w_left",
        "w_left_cmd",
        "w_max",
        "w_right",
        "w_right_cmd",
    )

    def __init__(self, cfg: VehicleConfig, north: float, east: float, heading_rad: float) -> None:
        self.radius = cfg.wheel_radius_m
        self.half_track = cfg.half_track_m
        self.w_max = cfg.wheel_speed_max_rad_s
        self.tau = cfg.motor_time_constant_s
        self.north, self.east, self.heading = north, east, heading_rad
        self.w_left = self.w_right = 0.0
        self.w_left_cmd = self.w_right_cmd = 0.0
        self.cmd_u = self.cmd_r = 0.0
        self.collided = False
        self._alpha_dt = -1.0
        self._alpha = 1.0

    def command(self, u: float, r: float) -> None:
        """Set the wheel targets for a forward speed u and CCW yaw rate r (mixed, turn first)."""
        if self.collided:
            u = r = 0.0
        u, r = mix_turn_first(u, r, self.radius, self.half_track, self.w_max)
        self.cmd_u, self.cmd_r = u, r
        self.w_left_cmd = (u - self.half_track * r) / self.radius
        self.w_right_cmd = (u + self.half_track * r) / self.radius

    @property
    def speed(self) -> float:
        """Actual forward speed from the wheels (m/s)."""
        return self.radius * (self.w_left + self.w_right) * 0.5

    @property
    def yaw_rate(self) -> float:
        """Actual yaw rate from the wheels (rad/s, CCW positive)."""
        return self.radius * (self.w_right - self.w_left) / (2.0 * self.half_track)

    def collide(self) -> None:
        self.collided = True
        self.w_left = self.w_right = self.w_left_cmd = self.w_right_cmd = 0.0
        self.cmd_u = self.cmd_r = 0.0

    def step(self, dt: float) -> None:
        if self.collided:
            return
        if dt != self._alpha_dt:  # the step is fixed, so this runs once
            self._alpha_dt = dt
            self._alpha = 1.0 if self.tau <= 0.0 else 1.0 - math.exp(-dt / self.tau)
        a = self._alpha
        wl0, wr0 = self.w_left, self.w_right
        self.w_left = wl0 + (self.w_left_cmd - wl0) * a
        self.w_right = wr0 + (self.w_right_cmd - wr0) * a
        # Average of start and end wheel speeds over the step (trapezoid), then an
        # arc at the midpoint heading: second order, plenty at a 5 ms step.
        k = self.radius * 0.5
        u = k * (wl0 + wr0 + self.w_left + self.w_right) * 0.5
        r = k * (wr0 - wl0 + self.w_right - self.w_left) * 0.5 / self.half_track
        mid = self.heading - 0.5 * r * dt
        self.north += u * math.cos(mid) * dt
        self.east += u * math.sin(mid) * dt
        self.heading = (self.heading - r * dt) % (2.0 * math.pi)
