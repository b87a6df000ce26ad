"""What the service knows of the vehicle: pose and range readings, each with its age.

Pose comes from LOCAL_POSITION_NED + ATTITUDE, or from GLOBAL_POSITION_INT against
GPS_GLOBAL_ORIGIN when local position is absent. Range messages are turned into
world points (planar frame) with the pose at their arrival, and re-expressed
relative to the current pose at each tick, so they stay right while the rover moves.
The NED <-> planar conversion happens here, at the service's edge.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from smz_rover.config import SensorsConfig
from smz_rover.core.angles import heading_ned_to_psi
from smz_rover.core.guidance import Pose
from smz_rover.core.readings import to_world
from smz_rover.mavlink.protocol import UINT16_MAX
from smz_rover.mavlink.ranges import DecodeStats, decode_distance_sensor, decode_obstacle_distance

FloatArray = npt.NDArray[np.float64]
EARTH_RADIUS_M = 6_378_137.0
_EMPTY = np.zeros((0, 2))


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


@dataclass
class Origin:
    lat_deg: float
    lon_deg: float

    def to_north_east(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Flat-earth conversion, good to centimetres over a few kilometres."""
        north = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        east = (
            math.radians(lon_deg - self.lon_deg)
            * EARTH_RADIUS_M
            * math.cos(math.radians(self.lat_deg))
        )
        return north, east


class PoseTracker:
    """The latest pose and when each part of it arrived (service clock)."""

    def __init__(self) -> None:
        self.north = self.east = 0.0
        self.yaw = 0.0  # NED, rad
        self.v_north = self.v_east = 0.0  # m/s, from LOCAL_POSITION_NED
        self.yaw_rate = 0.0  # rad/s clockwise, from ATTITUDE
        self.local_t = -math.inf
        self.attitude_t = -math.inf
        self.global_t = -math.inf
        self.global_ne: tuple[float, float] = (0.0, 0.0)
        self.global_hdg: float | None = None
        self.origin: Origin | None = None
        self.dropped: Counter[str] = Counter()

    def on_local_position(self, msg: Any, now: float) -> bool:
        x, y = float(msg.x), float(msg.y)
        if not _finite(x, y):
            self.dropped["non_finite"] += 1
            return False
        self.north, self.east, self.local_t = x, y, now
        vn, ve = float(msg.vx), float(msg.vy)
        self.v_north, self.v_east = (vn, ve) if _finite(vn, ve) else (0.0, 0.0)
        return True

    def on_attitude(self, msg: Any, now: float) -> bool:
        yaw = float(msg.yaw)
        if not _finite(yaw):
            self.dropped["non_finite"] += 1
            return False
        self.yaw, self.attitude_t = yaw, now
        rate = float(msg.yawspeed)
        self.yaw_rate = rate if _finite(rate) else 0.0
        return True

    def on_origin(self, msg: Any) -> None:
        lat, lon = msg.latitude / 1e7, msg.longitude / 1e7
        if _finite(lat, lon) and abs(lat) <= 90 and abs(lon) <= 180:
            self.origin = Origin(lat, lon)

    def on_global_position(self, msg: Any, now: float) -> bool:
        if self.origin is None:
            return False
        lat, lon = msg.lat / 1e7, msg.lon / 1e7
        if not (abs(lat) <= 90 and abs(lon) <= 180):
            self.dropped["out_of_range"] += 1
            return False
        self.global_ne = self.origin.to_north_east(lat, lon)
        self.global_hdg = None if msg.hdg == 65535 else math.radians(msg.hdg / 100.0)
        self.global_t = now
        return True

    def age(self, now: float) -> float:
        """Age of the pose the guidance would use (the older of position and heading)."""
        return now - self.position_and_heading(now)[2]

    def position_and_heading(self, now: float) -> tuple[tuple[float, float], float, float]:
        """((north, east), yaw NED, time of the older part)."""
        # Local position first; fall back to the global one when local is older.
        if self.local_t >= self.global_t or self.origin is None:
            pos, pos_t = (self.north, self.east), self.local_t
        else:
            pos, pos_t = self.global_ne, self.global_t
        if self.attitude_t > -math.inf or self.global_hdg is None:
            return pos, self.yaw, min(pos_t, self.attitude_t)
        return pos, self.global_hdg, min(pos_t, self.global_t)

    def planar(self, now: float) -> Pose:
        (north, east), yaw, _ = self.position_and_heading(now)
        return Pose(east, north, heading_ned_to_psi(yaw))

    def planar_at(self, now: float, limit_s: float = 0.2) -> Pose:
        """The pose dead-reckoned to ``now`` with the last velocity and yaw rate.

        Range messages arrive between poses; at 2 m/s and 1 rad/s, 50 ms of staleness
        would misplace an impact 3 m away by 0.25 m. Extrapolation removes most of it.
        """
        dt_pos = min(max(now - self.local_t, 0.0), limit_s)
        dt_yaw = min(max(now - self.attitude_t, 0.0), limit_s)
        (north, east), yaw, _ = self.position_and_heading(now)
        if self.local_t >= self.global_t:
            north += self.v_north * dt_pos
            east += self.v_east * dt_pos
        return Pose(east, north, heading_ned_to_psi(yaw + self.yaw_rate * dt_yaw))


class RangeTracker:
    """Range readings as world points, with the arrival time of each source."""

    def __init__(self, sensors: SensorsConfig) -> None:
        self.cfg = sensors
        self.decode = DecodeStats()
        self.lidar_points = _EMPTY
        self.lidar_t = -math.inf
        self.rangefinder_points: dict[int, FloatArray] = {}
        self.rangefinder_t: dict[int, float] = {}
        self.configured_orientations = {rf.orientation for rf in sensors.rangefinders}
        frame = sensors.lidar.frame
        self._frame = None if frame == "auto" else frame

    def on_obstacle_distance(self, msg: Any, pose: Pose, yaw_ned: float, now: float) -> None:
        """Store a scan. Only a usable one refreshes the lidar's age: a dropped message
        (bad increment, non-finite fields) or one with no data in any sector says
        nothing about what is ahead, and must not keep the rover driving."""
        dropped = sum(self.decode.dropped.values())
        bearings, distances = decode_obstacle_distance(msg, yaw_ned, self._frame, self.decode)
        if sum(self.decode.dropped.values()) > dropped:
            return
        if not _has_data(msg):
            self.decode.drop("no_data")
            return
        self.lidar_points = to_world(pose, bearings, distances)
        self.lidar_t = now

    def on_distance_sensor(self, msg: Any, pose: Pose, now: float) -> None:
        """Store a reading. The sensor's age is refreshed by a reading in range or by a
        clean "nothing within max_distance"; invalid or malformed ones do not count."""
        orientation = int(msg.orientation) if msg.orientation in range(8) else -1
        if orientation not in self.configured_orientations:
            self.decode.drop("unconfigured_orientation")
            return
        reading = decode_distance_sensor(msg, self.decode)
        if reading is None:
            if not _nothing_seen(msg):
                return
            self.rangefinder_points[orientation] = _EMPTY
        else:
            b, d = reading
            self.rangefinder_points[orientation] = to_world(pose, np.array([b]), np.array([d]))
        self.rangefinder_t[orientation] = now

    def stale_sources(self, now: float, timeout: float) -> list[str]:
        """Configured sensors whose last message is older than ``timeout``."""
        out = []
        if self.cfg.lidar.enabled and now - self.lidar_t > timeout:
            out.append("lidar")
        for o in sorted(self.configured_orientations):
            if now - self.rangefinder_t.get(o, -math.inf) > timeout:
                out.append(f"rangefinder {o}")
        return out

    def world_points(self, now: float, timeout: float) -> FloatArray:
        parts = []
        if now - self.lidar_t <= timeout:
            parts.append(self.lidar_points)
        for o, pts in self.rangefinder_points.items():
            if now - self.rangefinder_t.get(o, -math.inf) <= timeout:
                parts.append(pts)
        if not parts:
            return _EMPTY
        return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _has_data(msg: Any) -> bool:
    """Some sector of an OBSTACLE_DISTANCE holds a measurement (UINT16_MAX = no data)."""
    try:
        return any(int(d) != UINT16_MAX for d in msg.distances)
    except (TypeError, ValueError):
        return False


def _nothing_seen(msg: Any) -> bool:
    """A DISTANCE_SENSOR beyond its max_distance with a valid signal: free ahead."""
    try:
        current, hi = float(msg.current_distance), float(msg.max_distance)
        quality = int(getattr(msg, "signal_quality", 0))
    except (TypeError, ValueError):
        return False
    return math.isfinite(current) and current > hi and quality != 1
