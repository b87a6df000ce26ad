"""Hostile values on the service's receive path: decoded MAVLink messages with NaN,
infinity, absurd ranges and orientations, time going backwards, jumps of kilometres,
fed straight to the service (no transport: the codec's own robustness is the link's
tests'). Nothing may raise, and no setpoint may leave non-finite or beyond the wheels."""

from __future__ import annotations

import math
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.config import parse_config
from smz_rover.mavlink.link import LinkStats
from smz_rover.mavlink.protocol import UINT16_MAX
from smz_rover.service.daemon import Service

CFG = parse_config(
    {
        "path": {"waypoints": [[0, 0], [0, 30]]},
        "service": {"engage": "wait", "pose_timeout_s": 0.3, "range_timeout_s": 0.5},
        "sensors": {"rangefinders": [{"orientation": 0}, {"orientation": 2}]},
    },
    "hostile",
)


class FakeLink:
    """Stands in for MavLink: an encoder, and a record of what was sent."""

    def __init__(self) -> None:
        self.mav = M.MAVLink(None, srcSystem=1, srcComponent=191)
        self.sent: list[Any] = []
        self.connected = True
        self.stats = LinkStats()

    def send(self, msg: Any) -> bool:
        self.sent.append(msg)
        return True


def _from_autopilot(msg: Any, component: int = 1) -> Any:
    msg._header.srcSystem = 1
    msg._header.srcComponent = component
    return msg


weird_float = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e4, 1e4),
    st.sampled_from([0.0, -0.0, 1e308, -1e308]),
)
uint16 = st.one_of(st.integers(0, UINT16_MAX), st.sampled_from([0, 1, UINT16_MAX]))
boot_ms = st.integers(0, 2**32 - 1)


def _heartbeat(armed: bool, mode: int) -> Any:
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return M.MAVLink_heartbeat_message(
        M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode, M.MAV_STATE_ACTIVE, 3
    )


messages = st.one_of(
    st.builds(
        lambda t, x, y, vx, vy: M.MAVLink_local_position_ned_message(t, x, y, 0.0, vx, vy, 0.0),
        boot_ms,
        weird_float,
        weird_float,
        weird_float,
        weird_float,
    ),
    st.builds(
        lambda t, yaw, rate: M.MAVLink_attitude_message(t, 0.0, 0.0, yaw, 0.0, 0.0, rate),
        boot_ms,
        weird_float,
        weird_float,
    ),
    st.builds(
        lambda t, lat, lon, hdg: M.MAVLink_global_position_int_message(
            t, lat, lon, 0, 0, 0, 0, 0, hdg
        ),
        boot_ms,
        st.integers(-(2**31), 2**31 - 1),
        st.integers(-(2**31), 2**31 - 1),
        uint16,
    ),
    st.builds(
        lambda d, inc, lo, hi, inc_f, off, frame: M.MAVLink_obstacle_distance_message(
            0, 0, d, inc, lo, hi, inc_f, off, frame
        ),
        st.lists(uint16, min_size=72, max_size=72),
        st.integers(0, 255),
        uint16,
        uint16,
        weird_float,
        weird_float,
        st.sampled_from([0, 1, 8, 12, 255]),
    ),
    st.builds(
        lambda lo, hi, cur, orient, quality: M.MAVLink_distance_sensor_message(
            0, lo, hi, cur, 0, 0, orient, 0, signal_quality=quality
        ),
        uint16,
        uint16,
        uint16,
        st.integers(0, 255),
        st.integers(0, 100),
    ),
    st.builds(_heartbeat, st.booleans(), st.sampled_from([0, 4, 10, 15, 99])),
    st.builds(lambda ts: M.MAVLink_timesync_message(0, ts), st.integers(0, 2**62)),
)


@settings(max_examples=300, deadline=None)
@given(
    stream=st.lists(
        st.tuples(messages, st.sampled_from([1, 1, 1, 158, 42])), min_size=1, max_size=120
    )
)
def test_hostile_messages_never_raise_nor_leave_a_bad_setpoint(
    stream: list[tuple[Any, int]],
) -> None:
    service = Service(CFG, lockstep=True)
    link = FakeLink()
    service.link = link  # type: ignore[assignment]
    service._load_configured_path()
    service._schedule_from(0.05)
    # A good start: GUIDED, armed, a pose and a scan, so the service does drive.
    t = 0.0
    service._on_message(_from_autopilot(_heartbeat(True, 15)))
    for msg, component in stream:
        t += 0.01
        # Time moves on in lockstep only through TIMESYNC: interleave one at times.
        service._on_message(_from_autopilot(M.MAVLink_timesync_message(0, int(t * 1e9))))
        service._on_message(_from_autopilot(msg, component))
    w_max = CFG.vehicle.wheel_speed_max_rad_s
    radius, half_track = CFG.vehicle.wheel_radius_m, CFG.vehicle.half_track_m
    for msg in link.sent:
        if msg.get_type() != "SET_POSITION_TARGET_LOCAL_NED":
            continue
        u, r = msg.vx, -msg.yaw_rate
        assert math.isfinite(u) and math.isfinite(r)
        assert u >= 0.0
        for w in ((u - half_track * r) / radius, (u + half_track * r) / radius):
            # float32 on the wire: allow its rounding.
            assert abs(w) <= w_max * (1 + 1e-6)


def test_the_harness_drives_on_good_input() -> None:
    """The same harness with sane messages does drive: the property above is not empty."""
    service = Service(CFG, lockstep=True)
    link = FakeLink()
    service.link = link  # type: ignore[assignment]
    service._load_configured_path()
    service._schedule_from(0.05)
    service._on_message(_from_autopilot(_heartbeat(True, 15)))
    free = [UINT16_MAX - 1] * 72  # > max_distance: nothing seen, in every sector
    for k in range(1, 41):
        t_ms = 50 * k
        for msg, comp in (
            (M.MAVLink_local_position_ned_message(t_ms, 0.0, 0.1 * k, 0, 0, 2.0, 0), 1),
            (M.MAVLink_attitude_message(t_ms, 0, 0, math.pi / 2, 0, 0, 0), 1),
            (M.MAVLink_obstacle_distance_message(0, 0, free, 5, 5, 1200, 0, 0, 12), 158),
            (M.MAVLink_distance_sensor_message(t_ms, 20, 700, 800, 0, 0, 0, 0), 1),
            (M.MAVLink_distance_sensor_message(t_ms, 20, 700, 800, 0, 0, 2, 0), 1),
            (M.MAVLink_timesync_message(0, t_ms * 1_000_000), 1),
        ):
            service._on_message(_from_autopilot(msg, comp))
    moving = [
        m for m in link.sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.vx > 0.5
    ]
    assert len(moving) > 20, service.status()
