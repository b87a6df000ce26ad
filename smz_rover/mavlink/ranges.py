"""Decode DISTANCE_SENSOR and OBSTACLE_DISTANCE into range readings (pure, no I/O).

A reading is ``(bearing, distance)``: bearing in radians relative to the vehicle
heading, counter-clockwise positive (positive = left/port, SPEC section 1), wrapped
to (-pi, pi]; distance in metres. MAVLink states angles clockwise, so every angle
changes sign here, once.

Messages come from other components and may be hostile or broken: the decoders
never raise on message content and never return non-finite values. What they
drop is counted by reason in an optional DecodeStats.
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Generic, Literal, TypeVar

import numpy as np
import numpy.typing as npt

from smz_rover.core.angles import wrap
from smz_rover.mavlink.protocol import MAV_FRAME_BODY_FRD, UINT16_MAX

FloatArray = npt.NDArray[np.float64]
FrameOverride = Literal["body", "north"] | None

_EMPTY = np.zeros(0, dtype=np.float64)
_SECTOR_MAX_ORIENTATION = 7  # MAV_SENSOR_ROTATION_YAW_315; 24/25 (up/down) and others are ignored


@dataclass
class DecodeStats:
    """Drop counts by reason: 'orientation', 'out_of_range', 'invalid_signal',
    'non_finite', 'malformed', 'increment_zero'."""

    dropped: Counter[str] = field(default_factory=Counter)

    def drop(self, reason: str) -> None:
        self.dropped[reason] += 1


def _drop(stats: DecodeStats | None, reason: str) -> None:
    if stats is not None:
        stats.drop(reason)


def _wrap_array(a: FloatArray) -> FloatArray:
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def decode_distance_sensor(
    msg: Any, stats: DecodeStats | None = None
) -> tuple[float, float] | None:
    """One DISTANCE_SENSOR -> ``(bearing_ccw_rad, distance_m)``, or None when unusable.

    Orientation 0..7 is a yaw of 0, 45, ..., 315 degrees clockwise; anything else
    (up, down, pitched, custom) is not a horizontal range and is ignored. Readings
    outside [min_distance, max_distance] are out of range, and signal_quality 1
    means "invalid signal" by the MAVLink definition.
    """
    try:
        orientation = float(msg.orientation)
        current = float(msg.current_distance)
        lo = float(msg.min_distance)
        hi = float(msg.max_distance)
        quality = float(getattr(msg, "signal_quality", 0))
    except Exception:  # hostile field types of any kind: count, never raise
        _drop(stats, "malformed")
        return None
    if not all(math.isfinite(v) for v in (orientation, current, lo, hi, quality)):
        _drop(stats, "non_finite")
        return None
    if orientation not in range(_SECTOR_MAX_ORIENTATION + 1):
        _drop(stats, "orientation")
        return None
    # Also rejects every reading when max < min, which is the only safe reading of that.
    if not lo <= current <= hi:
        _drop(stats, "out_of_range")
        return None
    if quality == 1:
        _drop(stats, "invalid_signal")
        return None
    bearing = wrap(-math.radians(45.0 * orientation))
    return bearing, current / 100.0


def decode_obstacle_distance(
    msg: Any,
    vehicle_yaw_ned_rad: float,
    frame_override: FrameOverride = None,
    stats: DecodeStats | None = None,
) -> tuple[FloatArray, FloatArray]:
    """One OBSTACLE_DISTANCE -> ``(bearings_ccw_rad, distances_m)`` float64 arrays.

    Sector i points at ``angle_offset + i * step`` degrees clockwise, where step is
    increment_f if non-zero, else increment; only the first ``360 / |step|`` sectors
    are read (``AP_Proximity_MAV::handle_msg``). Sectors holding 0 or UINT16_MAX (no
    data), more than max_distance (max_distance + 1 = "nothing seen", i.e. free) or
    less than min_distance carry no obstacle and are left out.

    ``frame_override`` None reads the frame field: BODY_FRD (12) is body-relative,
    GLOBAL (0) and anything else north-aligned (the vehicle yaw, NED clockwise from
    north, is subtracted). "body" / "north" force one reading: ArduPilot itself treats
    every OBSTACLE_DISTANCE as body-relative (``AP_Proximity_MAV`` never reads
    ``frame``), and bridges written for it leave frame 0; the service's default is
    "body" (``sensors.lidar.frame``).

    Raises ValueError only for a bad ``frame_override`` (a configuration bug).
    """
    sectors = decode_obstacle_sectors(msg, vehicle_yaw_ned_rad, frame_override, stats)
    if sectors is None:
        return _EMPTY, _EMPTY
    return sectors.bearings, sectors.distances


@dataclass(frozen=True, slots=True)
class Sectors:
    """One OBSTACLE_DISTANCE decoded: its obstacle sectors, its "nothing seen" sectors
    (max_distance + 1: free up to max_distance, for a map), each ``half_width_rad``
    wide (|step| / 2), bearings CCW relative to the heading as everywhere here.
    ``key``: the message's coverage (angle_offset deg, step deg, sectors read), which
    tells the parts of a multi-message scan apart (``ScanMerger``)."""

    bearings: FloatArray
    distances: FloatArray
    free_bearings: FloatArray
    half_width_rad: float
    max_range_m: float
    time_usec: int
    key: tuple[float, float, int]


def sector_bearings(yaw: float, offset: float, step: float, sectors: int) -> FloatArray:
    """Every sector's bearing, CCW radians relative to the heading (read-only: index
    it). Scan after scan from one body-relative sensor (yaw 0) has the same: cached;
    an earth-frame scan's yaw changes with the vehicle's, so caching it would only churn."""
    if yaw == 0.0 and math.copysign(1.0, yaw) > 0.0:  # -0.0 would be a key equal to it
        return _body_sector_bearings(offset, step, sectors)
    return _sector_bearings(yaw, offset, step, sectors)


@functools.lru_cache(maxsize=64)
def _body_sector_bearings(offset: float, step: float, sectors: int) -> FloatArray:
    return _sector_bearings(0.0, offset, step, sectors)


def _sector_bearings(yaw: float, offset: float, step: float, sectors: int) -> FloatArray:
    with np.errstate(over="ignore", invalid="ignore"):
        table = _wrap_array(yaw - np.radians(offset + np.arange(sectors) * step))
    table.flags.writeable = False
    return table


def decode_obstacle_sectors(
    msg: Any,
    vehicle_yaw_ned_rad: float,
    frame_override: FrameOverride = None,
    stats: DecodeStats | None = None,
) -> Sectors | None:
    """One OBSTACLE_DISTANCE -> ``Sectors``, or None when the message is unusable
    (counted in ``stats``); the reading rules of ``decode_obstacle_distance``."""
    if frame_override not in (None, "body", "north"):
        raise ValueError(f"frame_override must be None, 'body' or 'north', not {frame_override!r}")
    try:
        raw = np.asarray(msg.distances, dtype=np.float64).ravel()
        increment_f = float(msg.increment_f)
        increment = float(msg.increment)
        offset = float(msg.angle_offset)
        lo = float(msg.min_distance)
        hi = float(msg.max_distance)
        frame = msg.frame
        time_usec = int(getattr(msg, "time_usec", 0))
    except Exception:  # hostile field types of any kind: count, never raise
        _drop(stats, "malformed")
        return None
    if not all(math.isfinite(v) for v in (increment_f, increment, offset, lo, hi)):
        _drop(stats, "non_finite")
        return None
    step = increment_f if increment_f != 0.0 else increment
    if step == 0.0:
        _drop(stats, "increment_zero")
        return None

    if frame_override is not None:
        north_aligned = frame_override == "north"
    else:
        north_aligned = frame != MAV_FRAME_BODY_FRD
    yaw = 0.0
    if north_aligned:
        try:
            yaw = float(vehicle_yaw_ned_rad)
        except Exception:
            yaw = math.nan
        if not math.isfinite(yaw):
            # Without a heading a north-aligned scan cannot be placed around the vehicle.
            _drop(stats, "non_finite")
            return None

    # As AP_Proximity_MAV reads it: only the first 360/|step| sectors (rounded, at most
    # the 72 the message has) and never a sector of 0 (no reading), so that a bridge
    # that works with ArduPilot means the same here.
    with np.errstate(over="ignore"):
        read = 360.0 / abs(step) + 0.5  # inf for a subnormal step: then every sector
    sectors = raw.shape[0] if not math.isfinite(read) else min(int(read), raw.shape[0])
    raw = raw[:sectors]
    with np.errstate(invalid="ignore", over="ignore"):
        keep = np.isfinite(raw) & (raw != UINT16_MAX) & (raw != 0.0) & (raw >= lo) & (raw <= hi)
        index = np.flatnonzero(keep)
        # Clockwise degrees -> counter-clockwise radians relative to the heading.
        table = sector_bearings(yaw, offset, step, sectors)
        bearings = table[index]
        distances = raw[index] / 100.0
        finite = np.isfinite(bearings) & np.isfinite(distances)
        free_index = np.flatnonzero(np.isfinite(raw) & (raw == hi + 1.0) & (raw != UINT16_MAX))
        free = table[free_index]
    if not finite.all():  # only reachable with absurd offsets/steps; stay finite anyway
        bearings, distances = bearings[finite], distances[finite]
    free = free[np.isfinite(free)]
    return Sectors(
        bearings=bearings.astype(np.float64, copy=False),
        distances=distances.astype(np.float64, copy=False),
        free_bearings=free.astype(np.float64, copy=False),
        half_width_rad=abs(math.radians(step)) / 2.0,
        max_range_m=hi / 100.0,
        time_usec=time_usec,
        key=(round(offset, 3), round(step, 4), sectors),
    )


P = TypeVar("P")


@dataclass(frozen=True, slots=True)
class ScanPart(Generic[P]):
    """One message of a scan, with what its receiver attached (e.g. the pose it was
    placed with) and its arrival time."""

    sectors: Sectors
    payload: P
    arrival_s: float


class ScanMerger(Generic[P]):
    """The messages of one lidar scan merged into one set of readings.

    OBSTACLE_DISTANCE carries at most 72 sectors; a finer scan (e.g. 360 one-degree
    sectors) comes as several messages with different ``angle_offset`` and the same
    ``time_usec``. ArduPilot does not merge them: ``AP_Proximity_MAV``
    (libraries/AP_Proximity/AP_Proximity_MAV.cpp) resets its whole boundary on every
    OBSTACLE_DISTANCE (``boundary.reset()`` in ``handle_obstacle_distance_msg``; older
    versions set every sector back to MAX_DISTANCE), so only the last message's
    sectors are in its boundary (each sector still goes into its object database); it
    groups by timestamp only DISTANCE_SENSOR and OBSTACLE_DISTANCE_3D (equal
    ``time_boot_ms`` arriving within PROXIMITY_TIMESTAMP_MSG_TIMEOUT_MS = 50 ms go into
    one temporary boundary).

    Here each message is one part of the scan, keyed by its coverage (``Sectors.key``):
    a message replaces the part of the same coverage at once (no waiting for the rest
    of its scan: each part keeps its own pose and age), and ``parts`` is the union of
    the latest part of every coverage no older than ``max_age_s``. A scan is
    ``complete`` when every part carries the newest ``time_usec``. At most
    ``max_parts`` coverages are kept (a hostile stream of offsets cannot grow it).
    """

    def __init__(self, max_parts: int = 16) -> None:
        self.max_parts = max_parts
        self._parts: dict[tuple[float, float, int], ScanPart[P]] = {}

    def add(self, sectors: Sectors, payload: P, now: float) -> None:
        self._parts.pop(sectors.key, None)
        self._parts[sectors.key] = ScanPart(sectors, payload, now)
        while len(self._parts) > self.max_parts:
            oldest = min(self._parts, key=lambda k: self._parts[k].arrival_s)
            del self._parts[oldest]

    def parts(self, now: float, max_age_s: float) -> list[ScanPart[P]]:
        """The latest part of each coverage that arrived within ``max_age_s``."""
        for key in [k for k, p in self._parts.items() if now - p.arrival_s > max_age_s]:
            del self._parts[key]
        return list(self._parts.values())

    @property
    def complete(self) -> bool:
        """Every part kept belongs to the newest scan (the same ``time_usec``)."""
        stamps = {p.sectors.time_usec for p in self._parts.values()}
        return len(stamps) == 1

    def clear(self) -> None:
        self._parts.clear()


def merged(parts: list[ScanPart[P]]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(bearings, distances, half widths) of the obstacle sectors of every part, in the
    body frame of each part's own arrival (for readers that need no pose)."""
    if not parts:
        return _EMPTY, _EMPTY, _EMPTY
    b = np.concatenate([p.sectors.bearings for p in parts])
    d = np.concatenate([p.sectors.distances for p in parts])
    h = np.concatenate(
        [np.full(p.sectors.bearings.shape[0], p.sectors.half_width_rad) for p in parts]
    )
    return b, d, h
