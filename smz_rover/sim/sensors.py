"""Simulated range sensors: a lidar bridge (OBSTACLE_DISTANCE) and single rangefinders
(DISTANCE_SENSOR), cast against the world with ``World.raycast``.

Sensor yaws are clockwise from the nose, so a ray's absolute bearing is the vehicle
heading (NED, clockwise) plus the sensor yaw. Each lidar sector (+- increment / 2) and
each rangefinder cone (+- fov / 2) reports its nearest obstacle point, exactly
(``World.sector_min``; the lidar's sectors through ``smz_rover.sim.scan``), as a lidar
bridge's per-sector minimum and a rangefinder's
cone do; the safety filter (core.safety) relies on it.

Out-of-range conventions, as ArduPilot and MAVLink use them:

- OBSTACLE_DISTANCE (MAVLink definition): ``max_distance + 1`` = nothing seen in that
  sector, ``UINT16_MAX`` = no data (sectors past ``sectors``).
- DISTANCE_SENSOR: ArduPilot forwards ``distance_cm()`` unclamped
  (``GCS_MAVLINK::send_distance_sensor``), and its drivers report "nothing within
  range" as ``max_distance + 1 m`` (``BENEWAKE_OUT_OF_RANGE_ADD_CM``, the Benewake
  and TFMini drivers); we do the same, with ``signal_quality`` 0 (unknown). Readings
  nearer than ``min_distance`` are sent as measured (below the minimum), which a
  receiver drops as out of range, as ArduPilot's ``OutOfRangeLow`` status does.

Noise (gaussian, ``noise_std_m``) is added to every ray; a dropout (``dropout_prob``)
suppresses a whole message. Both draw from one seeded generator in a fixed order,
so a run is reproducible.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from smz_rover.config import RangefinderConfig, SensorsConfig
from smz_rover.sim.scan import SectorLayout
from smz_rover.sim.world import World

FloatArray = npt.NDArray[np.float64]
MAVLinkMessage = Any

UINT16_MAX = 0xFFFF
OUT_OF_RANGE_ADD_CM = 100  # ArduPilot's BENEWAKE_OUT_OF_RANGE_ADD_CM
OBSTACLE_SECTORS = 72  # the fixed array length of OBSTACLE_DISTANCE


def _cm(m: float) -> int:
    return min(max(round(m * 100.0), 0), UINT16_MAX - 1)


class RangeSensors:
    """Builds the sensor messages for a pose; knows nothing of rates or transport."""

    def __init__(self, cfg: SensorsConfig, world: World, seed: int) -> None:
        self.cfg = cfg
        self.world = world
        self._rng = np.random.default_rng(seed)
        lidar = cfg.lidar
        self.lidar_enabled = lidar.enabled
        self._lidar_yaw = np.radians(
            lidar.angle_offset_deg + lidar.increment_deg * np.arange(lidar.sectors)
        )
        self._lidar_half = math.radians(lidar.increment_deg) / 2.0
        self._lidar_layout = SectorLayout(
            self._lidar_yaw, math.radians(lidar.increment_deg), self._lidar_half
        )
        self._lidar_min_cm = _cm(lidar.min_range_m)
        self._lidar_max_cm = _cm(lidar.max_range_m)
        self._lidar_increment = min(max(round(lidar.increment_deg), 1), 255)
        # A scan of more than 72 sectors goes as several messages of 72.
        self._parts = [
            (k, min(k + OBSTACLE_SECTORS, lidar.sectors))
            for k in range(0, lidar.sectors, OBSTACLE_SECTORS)
        ]
        self._rf: list[RangefinderConfig] = list(cfg.rangefinders)

    # --------------------------------------------------------------- geometry

    def _noisy(self, d: FloatArray) -> FloatArray:
        if self.cfg.noise_std_m > 0.0:
            # inf stays inf: a ray that saw nothing has nothing to be noisy about.
            d = np.maximum(d + self._rng.normal(0.0, self.cfg.noise_std_m, d.shape[0]), 0.0)
        return d

    def _dropped(self) -> bool:
        return self.cfg.dropout_prob > 0.0 and bool(self._rng.random() < self.cfg.dropout_prob)

    # --------------------------------------------------------------- messages

    def obstacle_scan(
        self,
        time_usec: int,
        north: float,
        east: float,
        heading: float,
        t: float,
        frame: int = mavlink.MAV_FRAME_BODY_FRD,
    ) -> list[MAVLinkMessage]:
        """One scan's OBSTACLE_DISTANCE messages (one for up to 72 sectors; each of
        several covers 72 with its own angle_offset and the scan's time_usec), or none
        for a dropout. The sectors are body-relative whatever ``frame`` says: bridges
        written for ArduPilot leave it 0, since AP_Proximity_MAV never reads it."""
        if self._dropped():
            return []
        lidar = self.cfg.lidar
        # A lidar bridge reports the nearest return in each sector (+- increment / 2):
        # the safety filter (core.safety) relies on it.
        d = self._noisy(
            self._lidar_layout.sector_min(
                north, east, heading, lidar.max_range_m, self.world.geometry_at(t)
            )
        )
        nothing = self._lidar_max_cm + 1
        cm = np.where(np.isfinite(d) & (d <= lidar.max_range_m), np.round(d * 100.0), nothing)
        values = cm.astype(np.int64).tolist()
        return [
            mavlink.MAVLink_obstacle_distance_message(
                time_usec,
                mavlink.MAV_DISTANCE_SENSOR_LASER,
                values[a:b] + [UINT16_MAX] * (OBSTACLE_SECTORS - (b - a)),
                self._lidar_increment,
                self._lidar_min_cm,
                self._lidar_max_cm,
                float(lidar.increment_deg),
                float(lidar.angle_offset_deg + a * lidar.increment_deg),
                frame,
            )
            for a, b in self._parts
        ]

    @property
    def rangefinder_count(self) -> int:
        return len(self._rf)

    def distance_sensors(
        self,
        indices: list[int],
        time_boot_ms: int,
        north: float,
        east: float,
        heading: float,
        t: float,
    ) -> list[MAVLinkMessage]:
        """DISTANCE_SENSOR messages for the given rangefinders (one raycast for all)."""
        keep = [i for i in indices if not self._dropped()]
        if not keep:
            return []
        # Each cone's nearest return, exactly (World.sector_min), noise drawn in one go.
        d = self._noisy(
            np.array(
                [
                    float(
                        self.world.sector_min(
                            north,
                            east,
                            np.array([heading + math.radians(45.0 * self._rf[i].orientation)]),
                            math.radians(self._rf[i].fov_deg) / 2.0,
                            self._rf[i].max_range_m,
                            t,
                        )[0]
                    )
                    for i in keep
                ]
            )
        )
        out = []
        for j, i in enumerate(keep):
            rf = self._rf[i]
            nearest = float(d[j])
            max_cm = _cm(rf.max_range_m)
            if math.isfinite(nearest) and nearest <= rf.max_range_m:
                current = _cm(nearest)
            else:
                current = min(max_cm + OUT_OF_RANGE_ADD_CM, UINT16_MAX)
            out.append(
                mavlink.MAVLink_distance_sensor_message(
                    time_boot_ms,
                    _cm(rf.min_range_m),
                    max_cm,
                    current,
                    mavlink.MAV_DISTANCE_SENSOR_LASER,
                    i,
                    rf.orientation,
                    0,  # covariance: 0 = unknown, as ArduPilot sends it
                    math.radians(rf.fov_deg),
                    math.radians(rf.fov_deg),
                    [0.0, 0.0, 0.0, 0.0],
                    0,
                )
            )
        return out
