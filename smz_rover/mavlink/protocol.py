"""Constants and tiny pure helpers of the autopilot contract (SPEC section 5).

Values are taken from pymavlink's ardupilotmega dialect rather than retyped, so a
typo cannot drift from what goes on the wire; tests pin the numbers the SPEC names.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as _m

MAVLinkMessage = Any  # pymavlink is untyped; messages are plain attribute bags


class RoverMode(IntEnum):
    """ArduPilot Rover flight modes (HEARTBEAT.custom_mode)."""

    MANUAL = _m.ROVER_MODE_MANUAL
    ACRO = _m.ROVER_MODE_ACRO
    STEERING = _m.ROVER_MODE_STEERING
    HOLD = _m.ROVER_MODE_HOLD
    LOITER = _m.ROVER_MODE_LOITER
    FOLLOW = _m.ROVER_MODE_FOLLOW
    SIMPLE = _m.ROVER_MODE_SIMPLE
    DOCK = _m.ROVER_MODE_DOCK
    CIRCLE = _m.ROVER_MODE_CIRCLE
    AUTO = _m.ROVER_MODE_AUTO
    RTL = _m.ROVER_MODE_RTL
    SMART_RTL = _m.ROVER_MODE_SMART_RTL
    GUIDED = _m.ROVER_MODE_GUIDED
    # ArduPilot and MAVProxy spell it INITIALISING; pymavlink's enum says INITIALIZING.
    INITIALISING = _m.ROVER_MODE_INITIALIZING


MODE_NAMES: dict[int, str] = {m.value: m.name for m in RoverMode}
MODE_NUMBERS: dict[str, int] = {m.name: m.value for m in RoverMode}

# --- setpoints -------------------------------------------------------------------

# SET_POSITION_TARGET_LOCAL_NED: use vx, vy and yaw_rate; ignore position, vz,
# acceleration and yaw. Rover reads vx as forward speed in a body frame.
TYPE_MASK_VELOCITY_YAW_RATE: int = (
    _m.POSITION_TARGET_TYPEMASK_X_IGNORE
    | _m.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | _m.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | _m.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | _m.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | _m.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | _m.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | _m.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)  # == 1511

MAV_FRAME_GLOBAL: int = _m.MAV_FRAME_GLOBAL  # 0, north-aligned (OBSTACLE_DISTANCE default)
MAV_FRAME_LOCAL_NED: int = _m.MAV_FRAME_LOCAL_NED  # 1
MAV_FRAME_BODY_NED: int = _m.MAV_FRAME_BODY_NED  # 8, what Rover expects for velocity setpoints
MAV_FRAME_BODY_OFFSET_NED: int = _m.MAV_FRAME_BODY_OFFSET_NED  # 9
MAV_FRAME_BODY_FRD: int = _m.MAV_FRAME_BODY_FRD  # 12, body-relative OBSTACLE_DISTANCE

# --- identities ------------------------------------------------------------------

COMP_ID_AUTOPILOT: int = _m.MAV_COMP_ID_AUTOPILOT1  # 1
COMP_ID_ONBOARD_COMPUTER: int = _m.MAV_COMP_ID_ONBOARD_COMPUTER  # 191, the service
# Default for a lidar bridge: MAV_COMP_ID_PERIPHERAL (158) is MAVLink's id for
# "a peripheral that does not implement the parameter protocol", which is what a
# simple range-to-OBSTACLE_DISTANCE bridge is. ArduPilot accepts range messages
# from any component, so receivers must not filter on this value.
COMP_ID_LIDAR_DEFAULT: int = _m.MAV_COMP_ID_PERIPHERAL

MAV_TYPE_GROUND_ROVER: int = _m.MAV_TYPE_GROUND_ROVER  # 10
MAV_TYPE_ONBOARD_CONTROLLER: int = _m.MAV_TYPE_ONBOARD_CONTROLLER  # 18
MAV_TYPE_GCS: int = _m.MAV_TYPE_GCS  # 6
MAV_AUTOPILOT_ARDUPILOTMEGA: int = _m.MAV_AUTOPILOT_ARDUPILOTMEGA  # 3
MAV_AUTOPILOT_INVALID: int = _m.MAV_AUTOPILOT_INVALID  # 8

MAV_MODE_FLAG_SAFETY_ARMED: int = _m.MAV_MODE_FLAG_SAFETY_ARMED  # 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: int = _m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1

# --- commands --------------------------------------------------------------------

MAV_CMD_DO_SET_MODE: int = _m.MAV_CMD_DO_SET_MODE  # 176; param1 = 1 (custom), param2 = mode
MAV_CMD_COMPONENT_ARM_DISARM: int = _m.MAV_CMD_COMPONENT_ARM_DISARM  # 400
MAV_CMD_SET_MESSAGE_INTERVAL: int = _m.MAV_CMD_SET_MESSAGE_INTERVAL  # 511; param2 in us
MAV_RESULT_ACCEPTED: int = _m.MAV_RESULT_ACCEPTED  # 0

UINT16_MAX = 0xFFFF  # OBSTACLE_DISTANCE "no data"


def mode_name(number: int) -> str:
    """Rover mode name for a custom_mode number; unknown numbers read as ``MODE_<n>``."""
    return MODE_NAMES.get(number, f"MODE_{number}")


def mode_number(name: str) -> int:
    """Rover mode number for a name (case-insensitive). Raises ValueError when unknown."""
    key = name.strip().upper().replace("INITIALIZING", "INITIALISING")
    try:
        return MODE_NUMBERS[key]
    except KeyError:
        raise ValueError(f"unknown Rover mode {name!r}; known: {', '.join(MODE_NUMBERS)}") from None


def is_armed(heartbeat: MAVLinkMessage) -> bool:
    """True when the HEARTBEAT says the vehicle is armed."""
    return bool(int(heartbeat.base_mode) & MAV_MODE_FLAG_SAFETY_ARMED)


def mode_of(heartbeat: MAVLinkMessage) -> int:
    """The Rover mode number (custom_mode) in a HEARTBEAT."""
    return int(heartbeat.custom_mode)


def is_autopilot_heartbeat(heartbeat: MAVLinkMessage) -> bool:
    """True for a HEARTBEAT from a flight controller, not from a GCS, companion,
    camera or gimbal (those send MAV_AUTOPILOT_INVALID), whose custom_mode means
    nothing as a Rover mode."""
    return (
        int(heartbeat.autopilot) != MAV_AUTOPILOT_INVALID
        and int(heartbeat.type) != MAV_TYPE_GCS
        and int(heartbeat.type) != MAV_TYPE_ONBOARD_CONTROLLER
    )
