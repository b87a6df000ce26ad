"""A fine scan sent as several OBSTACLE_DISTANCE messages, merged into one set of readings."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as m

from smz_rover.mavlink.ranges import (
    DecodeStats,
    ScanMerger,
    decode_obstacle_distance,
    decode_obstacle_sectors,
    merged,
)

NO_DATA = 0xFFFF
HI = 600  # cm


def part(offset_deg: float, cm: list[int], *, step: float = 1.0, t_us: int = 1000) -> Any:
    """One message of a scan, packed and parsed as a link delivers it."""
    distances = (cm + [NO_DATA] * 72)[:72]
    msg = m.MAVLink_obstacle_distance_message(t_us, 0, distances, 0, 5, HI, step, offset_deg, 12)
    codec = m.MAVLink(None, 1, 158)
    return codec.parse_char(msg.pack(codec))


def one_degree_scan(cm: list[int], t_us: int) -> list[Any]:
    """360 one-degree sectors as five messages of 72 (sector i at i degrees clockwise)."""
    return [part(72.0 * k, cm[72 * k : 72 * (k + 1)], t_us=t_us) for k in range(5)]


def test_five_messages_of_one_scan_give_360_one_degree_readings() -> None:
    cm = [100 + i for i in range(360)]
    merger: ScanMerger[int] = ScanMerger()
    for i, msg in enumerate(one_degree_scan(cm, 5000)):
        sectors = decode_obstacle_sectors(msg, 0.0, "body")
        assert sectors is not None and sectors.time_usec == 5000
        merger.add(sectors, i, now=0.01 * i)
    assert merger.complete
    bearings, distances, half = merged(merger.parts(now=0.05, max_age_s=0.5))
    assert bearings.shape == (360,)
    assert np.all(half == pytest.approx(math.radians(0.5)))
    # Sector i degrees clockwise is i degrees to the right: bearing -i (CCW), wrapped.
    order = np.argsort(distances)
    cw_deg = np.mod(-np.degrees(bearings[order]), 360.0)
    assert cw_deg == pytest.approx(np.arange(360.0), abs=1e-4)
    assert distances[order] == pytest.approx((100 + np.arange(360)) / 100.0)


def test_a_new_scan_replaces_each_part_as_it_arrives() -> None:
    merger: ScanMerger[str] = ScanMerger()
    for msg in one_degree_scan([300] * 360, 1000):
        sectors = decode_obstacle_sectors(msg, 0.0, "body")
        assert sectors is not None
        merger.add(sectors, "old", now=0.0)
    new = decode_obstacle_sectors(part(72.0, [150] * 72, t_us=2000), 0.0, "body")
    assert new is not None
    merger.add(new, "new", now=0.025)
    parts = merger.parts(now=0.03, max_age_s=0.5)
    assert len(parts) == 5 and not merger.complete
    assert sorted(p.payload for p in parts) == ["new", "old", "old", "old", "old"]
    _, d, _ = merged(parts)
    assert np.sum(d == 1.5) == 72 and np.sum(d == 3.0) == 288
    # Parts older than the lidar's timeout are gone.
    assert [p.payload for p in merger.parts(now=0.52, max_age_s=0.5)] == ["new"]


def test_parts_keep_their_own_sector_width() -> None:
    merger: ScanMerger[None] = ScanMerger()
    fine = decode_obstacle_sectors(part(-36.0, [200] * 72, step=1.0), 0.0, "body")
    coarse = decode_obstacle_sectors(part(40.0, [400] * 56, step=5.0), 0.0, "body")
    assert fine is not None and coarse is not None
    merger.add(fine, None, 0.0)
    merger.add(coarse, None, 0.0)
    _, d, half = merged(merger.parts(0.0, 1.0))
    assert set(np.round(np.degrees(half[d == 2.0]), 6)) == {0.5}
    assert set(np.round(np.degrees(half[d == 4.0]), 6)) == {2.5}


def test_nothing_seen_sectors_are_decoded_as_free() -> None:
    msg = part(0.0, [HI + 1, 250, NO_DATA, HI + 1])
    sectors = decode_obstacle_sectors(msg, 0.0, "body")
    assert sectors is not None
    assert np.degrees(-sectors.free_bearings) == pytest.approx([0.0, 3.0], abs=1e-4)
    assert sectors.distances == pytest.approx([2.5])
    assert sectors.max_range_m == pytest.approx(6.0)
    b, d = decode_obstacle_distance(msg, 0.0, "body")  # unchanged: obstacles only
    assert b == pytest.approx([math.radians(-1.0)]) and d == pytest.approx([2.5])


def test_a_stream_of_offsets_cannot_grow_the_merger() -> None:
    merger: ScanMerger[int] = ScanMerger(max_parts=8)
    for k in range(100):
        sectors = decode_obstacle_sectors(part(float(k), [200]), 0.0, "body")
        assert sectors is not None
        merger.add(sectors, k, now=float(k))
    assert sorted(p.payload for p in merger.parts(now=100.0, max_age_s=1e9)) == list(range(92, 100))


def test_an_unusable_message_is_dropped_and_counted() -> None:
    stats = DecodeStats()
    msg = m.MAVLink_obstacle_distance_message(0, 0, [200] * 72, 0, 5, HI, 0.0, 0.0, 12)
    assert decode_obstacle_sectors(msg, 0.0, "body", stats) is None
    assert stats.dropped["increment_zero"] == 1
