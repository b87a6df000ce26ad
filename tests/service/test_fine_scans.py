"""Finer scans (issue 18): the simulator sends a scan of more than 72 sectors as several
OBSTACLE_DISTANCE messages, and the service merges them into one set of readings, each
sector as wide as its message says. Real bytes: packed by the simulator, parsed as a
link delivers them."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.config import ConfigError, SensorsConfig, parse_config
from smz_rover.core.guidance import Pose
from smz_rover.service.sensing import RangeTracker
from smz_rover.sim.sensors import RangeSensors
from smz_rover.sim.world import World
from smz_rover.world.model import Obstacle


def _sensors(**lidar: Any) -> SensorsConfig:
    return parse_config({"sensors": {"lidar": {"max_range_m": 10.0, **lidar}}}).sensors


def _wire(msgs: list[Any]) -> list[Any]:
    codec = M.MAVLink(None, 1, 158)
    return [codec.parse_char(m.pack(codec)) for m in msgs]


# Pillars (radius 0.2 m) 3 m north, east, south and west of the rover, which faces
# north: each in another message of a 360-sector scan.
CENTRES = [(3.0, 0.0), (0.0, 3.0), (-3.0, 0.0), (0.0, -3.0)]
WORLD = World(
    [Obstacle.model_validate({"circle": {"center": list(c), "radius": 0.2}}) for c in CENTRES]
)


def test_a_360_sector_scan_is_five_messages_merged_into_360_one_degree_readings() -> None:
    cfg = _sensors(sectors=360, increment_deg=1.0)
    sim = RangeSensors(cfg, WORLD, seed=0)
    msgs = _wire(sim.obstacle_scan(1_000_000, 0.0, 0.0, 0.0, 0.0))
    assert [m.angle_offset for m in msgs] == [0.0, 72.0, 144.0, 216.0, 288.0]
    assert {m.time_usec for m in msgs} == {1_000_000}
    ranges = RangeTracker(cfg)
    pose = Pose(0.0, 0.0, math.pi / 2)  # planar: facing north
    for k, msg in enumerate(msgs):
        ranges.on_obstacle_distance(msg, pose, 0.0, 1.0 + 1e-4 * k)
    rows = ranges.world_sectors(1.001, 0.5)
    assert np.all(rows[:, 3] == pytest.approx(math.radians(0.5)))  # the sector's own width
    # Each pillar subtends 2 asin(0.2 / 3) = 7.6 deg: 7 or 8 one-degree sectors see it
    # at 2.8-3 m, in every direction: the five messages' readings are all there.
    assert np.all((rows[:, 4] >= 2.8 - 0.01) & (rows[:, 4] <= 3.0))  # on the pillars
    clockwise = np.mod(90.0 - np.degrees(rows[:, 2]), 360.0)
    for centre_deg in (0.0, 90.0, 180.0, 270.0):
        off = np.abs(np.mod(clockwise - centre_deg + 180.0, 360.0) - 180.0)
        assert 7 <= int(np.sum(off < 4.5)) <= 9, centre_deg
    assert rows.shape[0] == int(np.sum(np.isfinite(rows[:, 4]))) <= 4 * 9
    assert ranges.world_points(1.001, 0.5).shape == (rows.shape[0], 2)


def test_a_part_not_renewed_within_a_scan_and_a_half_is_gone() -> None:
    cfg = _sensors(sectors=360, increment_deg=1.0, rate_hz=10.0)
    sim = RangeSensors(cfg, WORLD, seed=0)
    msgs = _wire(sim.obstacle_scan(1_000_000, 0.0, 0.0, 0.0, 0.0))
    ranges = RangeTracker(cfg)
    pose = Pose(0.0, 0.0, math.pi / 2)
    for msg in msgs:
        ranges.on_obstacle_distance(msg, pose, 0.0, 1.0)
    ranges.on_obstacle_distance(msgs[0], pose, 0.0, 1.0 + 0.16)  # only the first part again
    rows = ranges.world_sectors(1.16, 0.5)
    clockwise = np.mod(90.0 - np.degrees(rows[:, 2]), 360.0)
    assert rows.shape[0] >= 3 and np.all(clockwise < 72.0)  # the pillar north's near half


def test_up_to_72_sectors_a_scan_is_the_one_message_it_was() -> None:
    cfg = _sensors()
    scan = RangeSensors(cfg, WORLD, seed=3).obstacle_scan(5, 0.0, 0.0, 0.3, 0.0)
    assert len(scan) == 1
    (msg,) = _wire(scan)  # through real bytes: one message covering the whole scan
    assert msg.angle_offset == 0.0 and len(msg.distances) == 72
    assert msg.increment_f == pytest.approx(cfg.lidar.increment_deg)


def test_over_72_sectors_the_scan_must_fit_in_a_turn() -> None:
    with pytest.raises(ConfigError, match=r"sensors\.lidar\.sectors = 360: over 72 sectors"):
        _sensors(sectors=360, increment_deg=5.0)
