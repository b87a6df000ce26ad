"""Range decoding geometry (clockwise MAVLink angles -> CCW body bearings) and robustness."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as m

from smz_rover.mavlink.ranges import (
    DecodeStats,
    decode_distance_sensor,
    decode_obstacle_distance,
    decode_obstacle_sectors,
)

NO_DATA = 0xFFFF
HALF_PI = math.pi / 2


def distance_sensor(
    orientation: int, cm: int, lo: int = 20, hi: int = 1200, quality: int = 0
) -> Any:
    return m.MAVLink_distance_sensor_message(
        0, lo, hi, cm, 0, 0, orientation, 0, signal_quality=quality
    )


def obstacle(
    sectors: dict[int, int],
    *,
    increment: int = 5,
    increment_f: float = 0.0,
    angle_offset: float = 0.0,
    frame: int = 12,
    lo: int = 20,
    hi: int = 1000,
) -> Any:
    distances = [NO_DATA] * 72
    for i, cm in sectors.items():
        distances[i] = cm
    return m.MAVLink_obstacle_distance_message(
        0, 0, distances, increment, lo, hi, increment_f, angle_offset, frame
    )


def through_the_wire(msg: Any) -> Any:
    """Pack and parse, so the decoders see what a link would deliver."""
    codec = m.MAVLink(None, 1, 158)
    return codec.parse_char(msg.pack(codec))


# --- DISTANCE_SENSOR ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("orientation", "bearing"),
    [(0, 0.0), (1, -math.pi / 4), (2, -HALF_PI), (4, math.pi), (6, HALF_PI), (7, math.pi / 4)],
)
def test_distance_sensor_orientation_is_clockwise_yaw(orientation: int, bearing: float) -> None:
    reading = decode_distance_sensor(through_the_wire(distance_sensor(orientation, 250)))
    assert reading is not None
    assert reading[0] == pytest.approx(bearing)
    assert reading[1] == pytest.approx(2.5)


@pytest.mark.parametrize(
    ("msg", "reason"),
    [
        (distance_sensor(0, 10), "out_of_range"),
        (distance_sensor(0, 1300), "out_of_range"),
        (distance_sensor(0, 500, lo=600, hi=400), "out_of_range"),
        (distance_sensor(24, 500), "orientation"),  # pitch 90 = up
        (distance_sensor(25, 500), "orientation"),  # pitch 270 = down
        (distance_sensor(8, 500), "orientation"),
        (distance_sensor(0, 500, quality=1), "invalid_signal"),
        (
            SimpleNamespace(
                orientation=math.nan, current_distance=1, min_distance=0, max_distance=9
            ),
            "non_finite",
        ),
        (
            SimpleNamespace(orientation=None, current_distance=1, min_distance=0, max_distance=9),
            "malformed",
        ),
        (object(), "malformed"),
    ],
)
def test_distance_sensor_drops_are_counted(msg: Any, reason: str) -> None:
    stats = DecodeStats()
    assert decode_distance_sensor(msg, stats) is None
    assert stats.dropped == {reason: 1}


def test_distance_sensor_limits_are_inclusive() -> None:
    assert decode_distance_sensor(distance_sensor(0, 20)) == (0.0, 0.2)
    assert decode_distance_sensor(distance_sensor(0, 1200)) == (0.0, 12.0)


# --- OBSTACLE_DISTANCE -------------------------------------------------------------


def readings(msg: Any, yaw: float = 0.0, override: Any = None) -> list[tuple[float, float]]:
    bearings, distances = decode_obstacle_distance(msg, yaw, override)
    assert bearings.dtype == np.float64 and distances.dtype == np.float64
    return list(zip(bearings.tolist(), distances.tolist(), strict=True))


def test_sector_geometry_in_body_frame() -> None:
    msg = through_the_wire(obstacle({0: 300, 18: 400, 54: 500}))
    (b0, d0), (b18, d18), (b54, d54) = readings(msg)
    assert (b0, d0) == pytest.approx((0.0, 3.0))  # sector 0, offset 0: ahead
    assert (b18, d18) == pytest.approx((-HALF_PI, 4.0))  # 90 deg clockwise: right
    assert (b54, d54) == pytest.approx((HALF_PI, 5.0))  # 270 deg clockwise: left


def test_increment_f_wins_and_offset_applies() -> None:
    msg = obstacle({0: 300, 1: 300}, increment=5, increment_f=2.5, angle_offset=-90.0)
    (b0, _), (b1, _) = readings(msg)
    assert b0 == pytest.approx(HALF_PI)  # offset -90 cw = 90 ccw = left
    assert b1 == pytest.approx(HALF_PI - math.radians(2.5))


def test_no_data_free_and_too_close_are_skipped() -> None:
    msg = obstacle({0: NO_DATA, 1: 1001, 2: 19, 3: 20, 4: 1000, 5: 2000})
    got = readings(msg)
    assert [d for _, d in got] == pytest.approx([0.2, 10.0])
    assert [b for b, _ in got] == pytest.approx([-math.radians(15), -math.radians(20)])


def test_north_aligned_frame_is_rotated_by_vehicle_yaw() -> None:
    # Vehicle heading east (NED yaw +90 deg). Obstacles due east (sector 18) and due north (0).
    msg = obstacle({0: 300, 18: 400}, frame=0)
    got = dict((round(d, 6), b) for b, d in readings(msg, yaw=HALF_PI))
    assert got[4.0] == pytest.approx(0.0)  # east = straight ahead
    assert got[3.0] == pytest.approx(HALF_PI)  # north = on the left


def test_frame_override() -> None:
    body = obstacle({18: 400}, frame=12)
    north = obstacle({18: 400}, frame=0)
    yaw = HALF_PI
    assert readings(north, yaw, "body")[0][0] == pytest.approx(-HALF_PI)
    assert readings(body, yaw, "north")[0][0] == pytest.approx(0.0)
    assert readings(body, yaw)[0][0] == pytest.approx(-HALF_PI)  # yaw ignored for BODY_FRD
    with pytest.raises(ValueError, match="frame_override"):
        decode_obstacle_distance(body, yaw, "up")  # type: ignore[arg-type]


def test_whole_message_drops() -> None:
    stats = DecodeStats()
    assert readings(obstacle({0: 300}, increment=0, increment_f=0.0)) == []
    decode_obstacle_distance(obstacle({0: 300}, increment=0), 0.0, stats=stats)
    decode_obstacle_distance(obstacle({0: 300}, angle_offset=math.inf), 0.0, stats=stats)
    decode_obstacle_distance(obstacle({0: 300}, frame=0), math.nan, stats=stats)
    decode_obstacle_distance(SimpleNamespace(distances=None), 0.0, stats=stats)
    assert stats.dropped == {"increment_zero": 1, "non_finite": 2, "malformed": 1}
    # A body-frame scan does not need the yaw, so a NaN yaw is harmless there.
    assert len(readings(obstacle({0: 300}, frame=12), math.nan)) == 1


def test_max_below_min_yields_nothing() -> None:
    assert readings(obstacle({0: 300, 1: 500}, lo=600, hi=400)) == []


# --- hostile input ----------------------------------------------------------------

anything = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=3),
)
number = st.one_of(st.integers(-(2**40), 2**40), st.floats(allow_nan=True, allow_infinity=True))


def assert_finite(bearings: np.ndarray[Any, Any], distances: np.ndarray[Any, Any]) -> None:
    assert bearings.shape == distances.shape
    assert np.isfinite(bearings).all() and np.isfinite(distances).all()
    assert (np.abs(bearings) <= math.pi + 1e-12).all()


@settings(max_examples=300, deadline=None)
@given(
    orientation=st.one_of(number, anything),
    current=st.one_of(number, anything),
    lo=number,
    hi=number,
    quality=st.one_of(number, anything),
)
def test_distance_sensor_never_raises(
    orientation: Any, current: Any, lo: Any, hi: Any, quality: Any
) -> None:
    msg = SimpleNamespace(
        orientation=orientation,
        current_distance=current,
        min_distance=lo,
        max_distance=hi,
        signal_quality=quality,
    )
    reading = decode_distance_sensor(msg, DecodeStats())
    if reading is not None:
        assert all(math.isfinite(v) for v in reading)
        assert -math.pi < reading[0] <= math.pi


@settings(max_examples=300, deadline=None)
@given(
    distances=st.one_of(st.lists(number, max_size=80), anything),
    increment=st.one_of(number, anything),
    increment_f=st.one_of(number, anything),
    offset=st.one_of(number, anything),
    lo=number,
    hi=number,
    frame=anything,
    yaw=st.one_of(number, anything),
    override=st.sampled_from([None, "body", "north"]),
)
def test_obstacle_distance_never_raises(
    distances: Any,
    increment: Any,
    increment_f: Any,
    offset: Any,
    lo: Any,
    hi: Any,
    frame: Any,
    yaw: Any,
    override: Any,
) -> None:
    msg = SimpleNamespace(
        distances=distances,
        increment=increment,
        increment_f=increment_f,
        angle_offset=offset,
        min_distance=lo,
        max_distance=hi,
        frame=frame,
    )
    assert_finite(*decode_obstacle_distance(msg, yaw, override, DecodeStats()))


u16 = st.integers(0, 0xFFFF)
f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)


@settings(max_examples=200, deadline=None)
@given(
    distances=st.lists(u16, min_size=72, max_size=72),
    increment=st.integers(0, 255),
    lo=u16,
    hi=u16,
    increment_f=f32,
    offset=f32,
    frame=st.integers(0, 255),
    yaw=st.floats(allow_nan=True, allow_infinity=True),
    orientation=st.integers(0, 255),
    current=u16,
)
def test_wire_messages_never_raise(
    distances: list[int],
    increment: int,
    lo: int,
    hi: int,
    increment_f: float,
    offset: float,
    frame: int,
    yaw: float,
    orientation: int,
    current: int,
) -> None:
    obstacle_msg = m.MAVLink_obstacle_distance_message(
        0, 0, distances, increment, lo, hi, increment_f, offset, frame
    )
    assert_finite(*decode_obstacle_distance(through_the_wire(obstacle_msg), yaw))
    sensor = m.MAVLink_distance_sensor_message(0, lo, hi, current, 0, 0, orientation, 0)
    reading = decode_distance_sensor(through_the_wire(sensor))
    if reading is not None:
        assert all(math.isfinite(v) for v in reading)


def test_sector_bearings_from_the_table_are_the_plain_formula_bit_for_bit() -> None:
    """The bearings (and free bearings) indexed from the remembered table are those
    computed for the kept sectors alone, over random scans, steps, offsets and frames
    (north-aligned: the yaw in the key). Broken on purpose (the table's offset 1e-12
    deg off), this fails."""
    rng = np.random.default_rng(9)
    for _ in range(400):
        step = float(rng.choice([1.0, 2.5, 5.0, 7.0, -5.0]))
        offset = float(rng.uniform(-180.0, 180.0))
        yaw = float(rng.uniform(-4.0, 4.0))
        frame = int(rng.choice([0, 12]))
        cm = rng.integers(0, 1100, 72)
        cm[rng.random(72) < 0.2] = 1001  # hi + 1: nothing seen
        msg = obstacle(
            dict(enumerate(cm.tolist())), increment_f=step, angle_offset=offset, frame=frame
        )
        got = decode_obstacle_sectors(msg, yaw)
        assert got is not None
        raw = np.asarray(msg.distances, dtype=np.float64)[: got.key[2]]
        keep = (raw != 0.0) & (raw >= 20.0) & (raw <= 1000.0) & (raw != NO_DATA)
        free = raw == 1001.0
        turn = yaw if frame != 12 else 0.0
        for index, decoded in ((keep, got.bearings), (free, got.free_bearings)):
            a = turn - np.radians(offset + np.flatnonzero(index) * step)
            assert np.array_equal(decoded, np.pi - np.mod(np.pi - a, 2.0 * np.pi))
        assert np.array_equal(got.distances, raw[keep] / 100.0)
