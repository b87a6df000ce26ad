"""GUIDED and the navigation of the simulated Rover: the targets a ground station's
setpoints make (``Rover/GCS_MAVLink_Rover.cpp``), driving to a point, and the attitude
controller that turns a (speed, turn rate) target into what the wheels get
(``libraries/APM_Control/AR_AttitudeControl.cpp``). Speeds are planar (r
counter-clockwise); headings NED radians."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.core.angles import wrap
from smz_rover.core.design import GRAVITY_M_S2, TURN_SPEED_MIN_M_S

MAVLinkMessage = Any  # pymavlink is untyped

# SET_POSITION_TARGET_LOCAL_NED type_mask bits (1 = ignore the field)
_PT_X = M.POSITION_TARGET_TYPEMASK_X_IGNORE
_PT_Y = M.POSITION_TARGET_TYPEMASK_Y_IGNORE
_PT_VX = M.POSITION_TARGET_TYPEMASK_VX_IGNORE
_PT_VY = M.POSITION_TARGET_TYPEMASK_VY_IGNORE
_PT_YAW = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
_PT_YAW_RATE = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
_AT_YAW_RATE = M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
_AT_THROTTLE = M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
_AT_ATTITUDE = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE

HEADING_GAIN = 2.0  # (rad/s) per rad of heading error, for heading/position targets
BRAKE_DECEL = 1.0  # m/s^2 when arriving at a waypoint


@dataclass(slots=True)
class Target:
    """A GUIDED target. Speeds in the planar convention (r counter-clockwise)."""

    received_t: float
    u: float = 0.0
    r: float | None = None  # fixed yaw rate, or None to steer to heading / position
    heading: float | None = None  # NED rad
    position: tuple[float, float] | None = None


def position_target(
    msg: MAVLinkMessage, now: float, heading: float, speed_max: float
) -> Target | None:
    """The target of a SET_POSITION_TARGET_LOCAL_NED (None: a frame Rover refuses)."""
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    tg = Target(now)
    body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
    if not mask & (_PT_X | _PT_Y) and frame == M.MAV_FRAME_LOCAL_NED:
        tg.position = (float(msg.x), float(msg.y))
    elif not mask & _PT_VX or not mask & _PT_VY:
        vx = 0.0 if mask & _PT_VX else float(msg.vx)
        vy = 0.0 if mask & _PT_VY else float(msg.vy)
        direction: float | None = None
        if body:
            # A skid-steer cannot strafe: forward speed is vx, vy only steers.
            tg.u = vx
            if vy:
                direction = heading + math.atan2(vy, vx)
        elif frame == M.MAV_FRAME_LOCAL_NED:
            tg.u = vx * math.cos(heading) + vy * math.sin(heading)
            if vx or vy:
                direction = math.atan2(vy, vx)
        else:
            return None  # a frame Rover does not take for velocity
        if direction is not None:
            tg.heading = direction
    elif frame not in (
        M.MAV_FRAME_LOCAL_NED,
        M.MAV_FRAME_BODY_NED,
        M.MAV_FRAME_BODY_OFFSET_NED,
    ):
        return None
    if not mask & _PT_YAW_RATE:
        tg.r = -float(msg.yaw_rate)  # NED clockwise -> planar CCW
    elif not mask & _PT_YAW:
        tg.heading = float(msg.yaw) + (heading if body else 0.0)
    if tg.heading is not None and tg.position is None and tg.u < 0.0:
        tg.heading = None  # reversing along a direction: just hold the current yaw
    # constrained to get_speed_default()
    tg.u = min(max(tg.u, -speed_max), speed_max)
    return tg


def attitude_target(msg: MAVLinkMessage, now: float, speed_max: float) -> Target:
    """The target of a SET_ATTITUDE_TARGET: thrust x WP_SPEED, body yaw rate or yaw."""
    mask = int(msg.type_mask)
    tg = Target(now)
    if not mask & _AT_THROTTLE:
        tg.u = max(-1.0, min(1.0, float(msg.thrust))) * speed_max
    if not mask & _AT_YAW_RATE:
        tg.r = -float(msg.body_yaw_rate)
    elif not mask & _AT_ATTITUDE:
        w, x, y, z = (float(q) for q in msg.q)
        tg.heading = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return tg


def turn_towards(heading_ned: float, heading: float) -> float:
    """CCW yaw rate that turns a vehicle at ``heading`` to a NED heading."""
    return -HEADING_GAIN * wrap(heading_ned - heading)


def goto(
    north: float,
    east: float,
    heading: float,
    point: tuple[float, float],
    stop_there: bool,
    params: dict[str, float],
) -> tuple[float, float] | None:
    """Drive to a point at WP_SPEED; None once within WP_RADIUS (arrived)."""
    dn, de = point[0] - north, point[1] - east
    dist = math.hypot(dn, de)
    if dist <= params["WP_RADIUS"] * (0.25 if stop_there else 1.0):
        return None
    err = wrap(math.atan2(de, dn) - heading)
    u = params["WP_SPEED"] * max(0.0, math.cos(err))
    if stop_there:
        u = min(u, math.sqrt(2.0 * BRAKE_DECEL * dist))
    return u, -HEADING_GAIN * err


class AttitudeControl:
    """What AR_AttitudeControl makes of a (speed, turn rate) target: the turn rate
    slewed by ATC_STR_ACC_MAX then clamped to ATC_STR_RAT_MAX and to ATC_TURN_MAX_G's
    lateral acceleration at the current speed, the speed slewed by
    ATC_ACCEL_MAX / ATC_DECEL_MAX (0 = ATC_ACCEL_MAX), 0 meaning no limit."""

    def __init__(self) -> None:
        self.turn_rate = 0.0  # the slewed turn-rate target (CCW)
        self.speed = 0.0  # the speed controller's accel-limited target

    def __call__(
        self, u: float, r: float, params: dict[str, float], speed: float, dt: float, armed: bool
    ) -> tuple[float, float]:
        p = params
        if not armed:
            self.turn_rate = self.speed = 0.0
            return 0.0, 0.0
        acc = math.radians(p["ATC_STR_ACC_MAX"])
        if acc > 0.0:
            r = min(max(r, self.turn_rate - acc * dt), self.turn_rate + acc * dt)
        self.turn_rate = r
        rate_max = math.radians(p["ATC_STR_RAT_MAX"])
        if rate_max > 0.0:
            r = min(max(r, -rate_max), rate_max)
        # ATC_TURN_MAX_G: lateral acceleration limit at the current speed (not below
        # 1 m/s, and never below 1 deg/s).
        g_max = max(
            p["ATC_TURN_MAX_G"] * GRAVITY_M_S2 / max(abs(speed), TURN_SPEED_MIN_M_S),
            math.radians(1.0),
        )
        r = min(max(r, -g_max), g_max)
        accel = p["ATC_ACCEL_MAX"]
        decel = p["ATC_DECEL_MAX"] or accel
        slowing = abs(u) < abs(self.speed) or u * self.speed < 0.0
        limit = decel if slowing else accel
        if limit > 0.0:
            u = min(max(u, self.speed - limit * dt), self.speed + limit * dt)
        self.speed = u
        return u, r
