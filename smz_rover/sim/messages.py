"""The messages the simulated Rover sends about itself, built from its state:
HEARTBEAT as ``GCS_MAVLINK_Rover::base_mode`` (``Rover/GCS_MAVLink_Rover.cpp``), the
pose messages (none relative to an origin before the EKF has one), home, origin,
the GUIDED target, SYS_STATUS, SYSTEM_TIME, AUTOPILOT_VERSION."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.core.angles import wrap
from smz_rover.sim.geo import FlatEarth
from smz_rover.sim.guided import Target
from smz_rover.sim.modes import AUTO, GUIDED, MANUAL, RTL
from smz_rover.sim.sensors import RangeSensors
from smz_rover.sim.vehicle import SkidSteer

MAVLinkMessage = Any  # pymavlink is untyped
_FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | 255  # 4.5.0 official


class Source(Protocol):
    """What the messages are built from (the autopilot)."""

    mode: int
    armed: bool
    vehicle: SkidSteer
    geo: FlatEarth
    home: tuple[float, float]
    system_id: int
    sensors: RangeSensors
    lidar_enabled: bool
    target: Target | None
    unix_epoch: float

    @property
    def now(self) -> float: ...

    @property
    def time_boot_ms(self) -> int: ...

    @property
    def has_origin(self) -> bool: ...


class Messages:
    """One builder per message id (``builders``); None: nothing to say now."""

    def __init__(self, src: Source) -> None:
        self.src = src
        self.builders: dict[int, Callable[[], MAVLinkMessage | None]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position,
            M.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position,
            M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self.origin,
            M.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self.position_target,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
        }

    def base_mode(self) -> int:
        s = self.src
        bm = int(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if s.mode == MANUAL:
            bm |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if s.mode in (AUTO, RTL, GUIDED):
            bm |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if s.armed:
            bm |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return bm

    def heartbeat(self) -> MAVLinkMessage:
        s = self.src
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_GROUND_ROVER,
            M.MAV_AUTOPILOT_ARDUPILOTMEGA,
            self.base_mode(),
            s.mode,
            M.MAV_STATE_ACTIVE if s.armed else M.MAV_STATE_STANDBY,
            3,
        )

    def sys_status(self) -> MAVLinkMessage:
        sensors = (
            M.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | M.MAV_SYS_STATUS_SENSOR_GPS
            | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | M.MAV_SYS_STATUS_AHRS
        )
        if self.src.sensors.rangefinder_count:
            sensors |= M.MAV_SYS_STATUS_SENSOR_LASER_POSITION
        if self.src.lidar_enabled:
            sensors |= M.MAV_SYS_STATUS_SENSOR_PROXIMITY
        # ArduPilot reports the fence healthy whenever it is not breached, present or not
        # (GCS tools such as MAVProxy announce a breach when that bit is missing).
        health = sensors | M.MAV_SYS_STATUS_GEOFENCE
        return M.MAVLink_sys_status_message(
            sensors, sensors, health, 100, 12600, -1, -1, 0, 0, 0, 0, 0, 0
        )

    def system_time(self) -> MAVLinkMessage:
        s = self.src
        return M.MAVLink_system_time_message(int((s.unix_epoch + s.now) * 1e6), s.time_boot_ms)

    def _velocity_ne(self) -> tuple[float, float]:
        v = self.src.vehicle
        u = v.speed
        return u * math.cos(v.heading), u * math.sin(v.heading)

    def local_position(self) -> MAVLinkMessage | None:
        s = self.src
        if not s.has_origin:
            return None  # send_local_position: no position relative to an origin
        v = s.vehicle
        vn, ve = self._velocity_ne()
        return M.MAVLink_local_position_ned_message(
            s.time_boot_ms, v.north, v.east, 0.0, vn, ve, 0.0
        )

    def attitude(self) -> MAVLinkMessage:
        v = self.src.vehicle
        return M.MAVLink_attitude_message(
            self.src.time_boot_ms, 0.0, 0.0, wrap(v.heading), 0.0, 0.0, -v.yaw_rate
        )

    def global_position(self) -> MAVLinkMessage:
        s = self.src
        v = s.vehicle
        # Without an origin ArduPilot sends its (zero) stale location anyway.
        lat, lon = s.geo.to_global_e7(v.north, v.east) if s.has_origin else (0, 0)
        vn, ve = self._velocity_ne()
        hdg = round(math.degrees(v.heading) * 100.0) % 36000
        alt = round(s.geo.alt_m * 1000.0)
        return M.MAVLink_global_position_int_message(
            s.time_boot_ms, lat, lon, alt, 0, round(vn * 100.0), round(ve * 100.0), 0, hdg
        )

    def origin(self) -> MAVLinkMessage | None:
        s = self.src
        if not s.has_origin:
            return None
        lat, lon = s.geo.to_global_e7(0.0, 0.0)
        return M.MAVLink_gps_global_origin_message(
            lat, lon, round(s.geo.alt_m * 1000.0), int(s.now * 1e6)
        )

    def home_position(self) -> MAVLinkMessage | None:
        s = self.src
        if not s.has_origin:
            return None
        lat, lon = s.geo.to_global_e7(*s.home)
        return M.MAVLink_home_position_message(
            lat, lon, round(s.geo.alt_m * 1000.0), s.home[0], s.home[1], 0.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(s.now * 1e6),
        )  # fmt: skip

    def position_target(self) -> MAVLinkMessage:
        tg = self.src.target
        u = tg.u if tg else 0.0
        yaw_rate = -(tg.r or 0.0) if tg else 0.0
        return M.MAVLink_position_target_local_ned_message(
            self.src.time_boot_ms, M.MAV_FRAME_BODY_NED, 1511, 0, 0, 0, u, 0, 0, 0, 0, 0, 0,
            yaw_rate,
        )  # fmt: skip

    def autopilot_version(self) -> MAVLinkMessage:
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        )
        return M.MAVLink_autopilot_version_message(
            caps, _FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.src.system_id
        )
