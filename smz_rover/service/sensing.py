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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from smz_rover.config import SensorsConfig
from smz_rover.core.angles import heading_ned_to_psi
from smz_rover.core.guidance import Pose
from smz_rover.core.readings import to_world
from smz_rover.mavlink.protocol import UINT16_MAX
from smz_rover.mavlink.ranges import (
    DecodeStats,
    ScanMerger,
    decode_distance_sensor,
    decode_obstacle_sectors,
)

FloatArray = npt.NDArray[np.float64]
EARTH_RADIUS_M = 6_378_137.0
_EMPTY = np.zeros((0, 2))
_NO_SECTORS = np.zeros((0, 5))


def _sectors(
    pose: Pose, bearings: FloatArray, half_width: float, distances: FloatArray
) -> FloatArray:
    """(n, 5) rows for the safety filter: origin x, y, absolute bearing (planar, CCW),
    half width, distance; each reading placed at the pose of its own scan."""
    n = distances.shape[0]
    return np.stack(
        [
            np.full(n, pose.x),
            np.full(n, pose.y),
            bearings + pose.psi,
            np.full(n, half_width),
            distances,
        ],
        axis=1,
    )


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


# The plausibility gate (docs/service.md, "Pose plausibility"). A new position must be
# reachable from the last accepted one: within JUMP_SLACK_M plus max_speed times the
# time since. max_speed defaults to twice the vehicle's top speed (R w_max): far beyond
# what the rover does, well below a position kilometres away in one tick.
JUMP_SLACK_M = 2.0
# A jump is re-acquired (a genuine EKF reset or autopilot reboot) after this many
# consecutive positions that agree with each other at the new place; until then the
# pose is untrusted and the guidance stops (the pose counts as stale).
REACQUIRE_MESSAGES = 5
# A candidate place that no position has confirmed for this long gives way to a new one.
CANDIDATE_EXPIRY_S = 1.0
# time_boot_ms going back by at most this is reordering (dropped); by more, a reboot
# (the daemon's rule, _REBOOT_STEP_BACK_MS): the message is taken, and a position at
# a new place then goes through the jump gate like any other.
STEP_BACK_MS = 1000
YAW_LIMIT_RAD = 2.0 * math.pi  # ArduPilot sends (-pi, pi]; a little slack, no more
YAW_RATE_LIMIT_RAD_S = 50.0


class JumpGate:
    """Accepts positions reachable from the last accepted one; re-acquires a new place
    after ``REACQUIRE_MESSAGES`` consistent positions there."""

    def __init__(self, max_speed_m_s: float) -> None:
        self.max_speed = max_speed_m_s
        self.ref: tuple[float, float, float] | None = None  # north, east, arrival
        self.candidate: tuple[float, float, float] | None = None
        self.count = 0
        # The last position that fitted neither the reference nor the candidate, and
        # how many consecutive such positions agree with it (see check()).
        self.challenger: tuple[float, float, float] | None = None
        self.challenger_count = 0

    @property
    def pending(self) -> bool:
        """A jump was seen and is neither confirmed nor refuted yet."""
        return self.candidate is not None

    def _reachable(self, ref: tuple[float, float, float], n: float, e: float, t: float) -> bool:
        dt = max(t - ref[2], 0.0)
        return math.hypot(n - ref[0], e - ref[1]) <= JUMP_SLACK_M + self.max_speed * dt

    def check(self, north: float, east: float, now: float) -> str:
        """'ok' (accept), 'jump' (drop) or 'reacquired' (accept: a new place)."""
        if self.ref is None:
            self.ref = (north, east, now)
            return "ok"
        # A position reachable from the pending new place confirms it, even once enough
        # time has passed for the old place to look reachable too, unless it is nearer
        # the old place (the old stream goes on: the jump was an outlier).
        to_ref = self._reachable(self.ref, north, east, now)
        cand = self.candidate
        if cand is not None and self._reachable(cand, north, east, now):
            to_cand = math.hypot(north - cand[0], east - cand[1])
            if to_ref and math.hypot(north - self.ref[0], east - self.ref[1]) <= to_cand:
                cand = None
        else:
            cand = None
        if cand is not None:
            self.count += 1
        elif to_ref:
            self._clear((north, east, now))
            return "ok"
        elif self.candidate is None or now - self.candidate[2] > CANDIDATE_EXPIRY_S:
            self.count = 1
        else:
            # An outlier of the outlier (e.g. spoofed positions during a genuine reset):
            # dropped without resetting the count at the new place. But the candidate
            # may itself be the outlier: a single spoofed position just before a genuine
            # reset would otherwise hold off the genuine new place for up to
            # CANDIDATE_EXPIRY_S, while the old reference's bound grows until the new
            # place passes as reachable, and the jump is taken without re-acquisition
            # (readings in the old frame kept). So outliers of the outlier that agree
            # with each other take the candidate's place once they outnumber it.
            ch = self.challenger
            if ch is not None and self._reachable(ch, north, east, now):
                self.challenger_count += 1
            else:
                self.challenger_count = 1
            self.challenger = (north, east, now)
            if self.challenger_count <= self.count:
                return "jump"
            self.count = self.challenger_count
        self.candidate = (north, east, now)
        self.challenger, self.challenger_count = None, 0
        if self.count >= REACQUIRE_MESSAGES:
            self._clear((north, east, now))
            return "reacquired"
        return "jump"

    def _clear(self, ref: tuple[float, float, float]) -> None:
        self.ref, self.candidate, self.count = ref, None, 0
        self.challenger, self.challenger_count = None, 0


def _backwards(last_ms: int | None, t_ms: int) -> bool:
    """time_boot_ms older than the last one, but not by enough to be a reboot."""
    return last_ms is not None and last_ms - STEP_BACK_MS <= t_ms < last_ms


class PoseTracker:
    """The latest pose and when each part of it arrived (service clock).

    Every message is checked before it is used: non-finite or out-of-range fields,
    time_boot_ms going backwards, and positions no vehicle could reach (the jump
    gate) are dropped and counted in ``dropped`` by reason. ``on_reacquired`` is
    called when a jump is confirmed: positions from before it are in another frame.
    """

    def __init__(
        self,
        max_speed_m_s: float = 2.0 * math.pi,
        on_reacquired: Callable[[], None] | None = None,
    ) -> None:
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
        self.reacquired = 0  # confirmed jumps (EKF resets, reboots)
        self.max_speed = max_speed_m_s
        self._local_gate = JumpGate(max_speed_m_s)
        self._global_gate = JumpGate(max_speed_m_s)
        self._local_ms: int | None = None
        self._attitude_ms: int | None = None
        self._on_reacquired = on_reacquired

    @property
    def local_gate(self) -> JumpGate:
        """The jump gate of LOCAL_POSITION_NED (GLOBAL_POSITION_INT has its own)."""
        return self._local_gate

    @property
    def global_gate(self) -> JumpGate:
        return self._global_gate

    @property
    def local_ms(self) -> int | None:
        """time_boot_ms of the last position taken."""
        return self._local_ms

    def new_boot(self) -> None:
        """The autopilot restarted: its time_boot_ms starts again; the old one is no
        reference for "time going backwards" any more."""
        self._local_ms = self._attitude_ms = None

    def _drop(self, reason: str) -> bool:
        self.dropped[reason] += 1
        return False

    def _gate(self, gate: JumpGate, north: float, east: float, now: float) -> bool:
        verdict = gate.check(north, east, now)
        if verdict == "jump":
            return self._drop("implausible_jump")
        if verdict == "reacquired":
            self.reacquired += 1
            if self._on_reacquired is not None:
                self._on_reacquired()
        return True

    def on_local_position(self, msg: Any, now: float) -> bool:
        try:
            x, y = float(msg.x), float(msg.y)
            vn, ve = float(msg.vx), float(msg.vy)
            t_ms = int(msg.time_boot_ms)
        except (TypeError, ValueError, OverflowError):
            return self._drop("malformed")
        if not _finite(x, y, vn, ve):
            return self._drop("non_finite")
        if math.hypot(vn, ve) > self.max_speed:
            return self._drop("implausible_velocity")
        if _backwards(self._local_ms, t_ms):
            return self._drop("time_backwards")
        if not self._gate(self._local_gate, x, y, now):
            return False
        self._local_ms = t_ms
        self.north, self.east, self.local_t = x, y, now
        self.v_north, self.v_east = vn, ve
        return True

    def on_attitude(self, msg: Any, now: float) -> bool:
        try:
            yaw, rate = float(msg.yaw), float(msg.yawspeed)
            t_ms = int(msg.time_boot_ms)
        except (TypeError, ValueError, OverflowError):
            return self._drop("malformed")
        if not _finite(yaw, rate):
            return self._drop("non_finite")
        if abs(yaw) > YAW_LIMIT_RAD or abs(rate) > YAW_RATE_LIMIT_RAD_S:
            return self._drop("out_of_range")
        if _backwards(self._attitude_ms, t_ms):
            return self._drop("time_backwards")
        self._attitude_ms = t_ms
        self.yaw, self.attitude_t = yaw, now
        self.yaw_rate = rate
        return True

    def on_origin(self, msg: Any) -> None:
        lat, lon = msg.latitude / 1e7, msg.longitude / 1e7
        if _finite(lat, lon) and abs(lat) <= 90 and abs(lon) <= 180:
            self.origin = Origin(lat, lon)
        else:
            self.dropped["out_of_range"] += 1

    def on_global_position(self, msg: Any, now: float) -> bool:
        if self.origin is None:
            return False
        lat, lon = msg.lat / 1e7, msg.lon / 1e7
        hdg = int(msg.hdg)
        if not (abs(lat) <= 90 and abs(lon) <= 180) or not (hdg < 36000 or hdg == UINT16_MAX):
            return self._drop("out_of_range")
        ne = self.origin.to_north_east(lat, lon)
        if not self._gate(self._global_gate, ne[0], ne[1], now):
            return False
        self.global_ne = ne
        self.global_hdg = None if hdg == UINT16_MAX else math.radians(hdg / 100.0)
        self.global_t = now
        return True

    @property
    def jump_pending(self) -> bool:
        """A jump is being re-acquired: the pose is not to be trusted meanwhile."""
        return self._local_gate.pending or self._global_gate.pending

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
        if self.jump_pending:
            # A position jumped and is being re-acquired: no pose is trusted meanwhile
            # (it counts as never heard, so the guidance stops), whichever source.
            pos_t = -math.inf
        if self.attitude_t > -math.inf or self.global_hdg is None:
            return pos, self.yaw, min(pos_t, self.attitude_t)
        return pos, self.global_hdg, min(pos_t, self.global_t)

    def planar(self, now: float) -> Pose:
        (north, east), yaw, _ = self.position_and_heading(now)
        return Pose(east, north, heading_ned_to_psi(yaw))

    def body_velocity(self) -> tuple[float, float]:
        """(forward speed, yaw rate CCW) from LOCAL_POSITION_NED and ATTITUDE."""
        fwd = self.v_north * math.cos(self.yaw) + self.v_east * math.sin(self.yaw)
        return fwd, -self.yaw_rate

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
        self.lidar_sectors = _NO_SECTORS
        self.lidar_t = -math.inf
        # The parts of a scan sent as several messages (mavlink.ranges.ScanMerger): each
        # placed with its own pose; a part not renewed within 1.5 scan periods is gone.
        self.scan: ScanMerger[tuple[FloatArray, FloatArray]] = ScanMerger()
        self.part_max_age_s = 1.5 / sensors.lidar.rate_hz
        self.rangefinder_points: dict[int, FloatArray] = {}
        self.rangefinder_sectors: dict[int, FloatArray] = {}
        self._rf_half_width = {
            rf.orientation: math.radians(rf.fov_deg) / 2.0 for rf in sensors.rangefinders
        }
        self.rangefinder_t: dict[int, float] = {}
        self.configured_orientations = {rf.orientation for rf in sensors.rangefinders}
        frame = sensors.lidar.frame
        self._frame = None if frame == "auto" else frame

    def on_obstacle_distance(self, msg: Any, pose: Pose, yaw_ned: float, now: float) -> None:
        """Store a scan. Only a usable one refreshes the lidar's age: a dropped message
        (bad increment, non-finite fields) or one with no data in any sector says
        nothing about what is ahead, and must not keep the rover driving."""
        sectors = decode_obstacle_sectors(msg, yaw_ned, self._frame, self.decode)
        if sectors is None:
            return
        if not _has_data(msg):
            self.decode.drop("no_data")
            return
        b, d = sectors.bearings, sectors.distances
        rows = _sectors(pose, b, sectors.half_width_rad, d)  # the message's own width
        self.scan.add(sectors, (to_world(pose, b, d), rows), now)
        parts = [p.payload for p in self.scan.parts(now, self.part_max_age_s)]
        if len(parts) == 1:
            self.lidar_points, self.lidar_sectors = parts[0]
        else:
            self.lidar_points = np.concatenate([p[0] for p in parts])
            self.lidar_sectors = np.concatenate([p[1] for p in parts])
        self.lidar_t = now

    def on_distance_sensor(self, msg: Any, pose: Pose, now: float) -> None:
        """Store a reading. The sensor's age is refreshed by a reading in range or by a
        clean "nothing within max_distance"; invalid or malformed ones do not count."""
        orientation = int(msg.orientation) if msg.orientation in range(8) else -1
        if orientation not in self.configured_orientations:
            self.decode.drop("unconfigured_orientation")
            return
        if _nothing_seen(msg):
            # Not a drop: a sensor saying "free up to max_distance" is a good reading.
            self.rangefinder_points[orientation] = _EMPTY
            self.rangefinder_sectors[orientation] = _NO_SECTORS
            self.rangefinder_t[orientation] = now
            return
        reading = decode_distance_sensor(msg, self.decode)
        if reading is None:
            return
        b, d = reading
        self.rangefinder_points[orientation] = to_world(pose, np.array([b]), np.array([d]))
        self.rangefinder_sectors[orientation] = _sectors(
            pose, np.array([b]), self._rf_half_width[orientation], np.array([d])
        )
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

    def clear(self) -> None:
        """Forget every reading: they were placed with a pose in a frame that is gone
        (a re-acquired jump). Each sensor counts as silent until it speaks again."""
        self.lidar_points, self.lidar_t = _EMPTY, -math.inf
        self.lidar_sectors = _NO_SECTORS
        self.scan.clear()
        self.rangefinder_points.clear()
        self.rangefinder_sectors.clear()
        self.rangefinder_t.clear()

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

    def world_sectors(self, now: float, timeout: float) -> FloatArray:
        """The fresh readings as sectors (rows of ``_sectors``), for the safety filter."""
        parts = []
        if now - self.lidar_t <= timeout:
            parts.append(self.lidar_sectors)
        for o, rows in self.rangefinder_sectors.items():
            if now - self.rangefinder_t.get(o, -math.inf) <= timeout:
                parts.append(rows)
        if not parts:
            return _NO_SECTORS
        return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _has_data(msg: Any) -> bool:
    """Some sector of an OBSTACLE_DISTANCE holds a measurement (UINT16_MAX = no data)."""
    try:
        return any(int(d) != UINT16_MAX for d in msg.distances)
    except (TypeError, ValueError):
        return False


def _nothing_seen(msg: Any) -> bool:
    """A DISTANCE_SENSOR beyond its max_distance with a valid signal: free ahead.
    A message whose max_distance is below its min_distance says nothing."""
    try:
        current, lo = float(msg.current_distance), float(msg.min_distance)
        hi = float(msg.max_distance)
        quality = int(getattr(msg, "signal_quality", 0))
    except (TypeError, ValueError, OverflowError):
        return False
    return _finite(current, lo, hi) and lo <= hi < current and quality != 1
