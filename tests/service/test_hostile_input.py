"""Hostile values on the service's receive path: decoded MAVLink messages with NaN,
infinity, absurd ranges and orientations, time going backwards, jumps of kilometres,
fed straight to the service (no transport: the codec's own robustness is the link's
tests'). Nothing may raise, and no setpoint may leave non-finite or beyond the wheels."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.config import parse_config
from smz_rover.mavlink.link import LinkStats
from smz_rover.mavlink.protocol import UINT16_MAX
from smz_rover.service.daemon import Service
from smz_rover.service.sensing import REACQUIRE_MESSAGES, PoseTracker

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
    service.ap.link = link  # type: ignore[assignment]
    service.load_configured_path()
    service.scheduler.start(service.clock, 0.05)
    # A good start: GUIDED, armed, a pose and a scan, so the service does drive.
    t = 0.0
    service.on_message(_from_autopilot(_heartbeat(True, 15)))
    for msg, component in stream:
        t += 0.01
        # Time moves on in lockstep only through TIMESYNC: interleave one at times.
        service.on_message(_from_autopilot(M.MAVLink_timesync_message(0, int(t * 1e9))))
        service.on_message(_from_autopilot(msg, component))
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
    service.ap.link = link  # type: ignore[assignment]
    service.load_configured_path()
    service.scheduler.start(service.clock, 0.05)
    service.on_message(_from_autopilot(_heartbeat(True, 15)))
    for k in range(1, 41):
        _feed_tick(service, k, 0.0, 0.1 * k)
    moving = [
        m for m in link.sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.vx > 0.5
    ]
    assert len(moving) > 20, service.status()


# -- the position plausibility gate (docs/service.md, "Pose plausibility") -------------


def _lpn(t_ms: int, north: float, east: float) -> Any:
    return M.MAVLink_local_position_ned_message(t_ms, north, east, 0.0, 0.0, 2.0, 0.0)


def test_a_position_10km_away_in_one_tick_is_dropped_and_the_pose_kept() -> None:
    pose = PoseTracker(max_speed_m_s=6.3)
    assert pose.on_attitude(M.MAVLink_attitude_message(1000, 0, 0, 0.5, 0, 0, 0), 1.0)
    assert pose.on_local_position(_lpn(1000, 0.0, 0.0), 1.0)
    assert not pose.on_local_position(_lpn(1050, 1e4, 0.0), 1.05)
    assert pose.dropped == {"implausible_jump": 1}
    assert (pose.north, pose.east) == (0.0, 0.0)
    assert pose.age(1.06) == math.inf  # untrusted until confirmed or refuted
    assert pose.on_local_position(_lpn(1100, 0.0, 0.1), 1.1)  # the genuine stream goes on
    assert pose.age(1.1) == pytest.approx(0.1) and pose.reacquired == 0  # attitude's age
    # Reachable is slack + max_speed x elapsed time: 1 s later, 8 m is plausible.
    assert pose.on_local_position(_lpn(2100, 0.0, 8.0), 2.1)


def test_time_going_backwards_is_dropped_but_a_reboot_is_not() -> None:
    pose = PoseTracker()
    assert pose.on_local_position(_lpn(5000, 0.0, 0.0), 1.0)
    assert not pose.on_local_position(_lpn(4200, 0.0, 0.0), 1.05)  # 0.8 s back: reordered
    assert pose.dropped == {"time_backwards": 1}
    assert pose.on_local_position(_lpn(300, 0.0, 0.1), 1.1)  # 4.7 s back: a new boot


def _feed_tick(service: Service, k: int, north: float, east: float) -> None:
    """One 20 Hz tick of a vehicle driving east: pose, a free scan, then time."""
    t_ms = 50 * k
    free = [UINT16_MAX - 1] * 72  # > max_distance: nothing seen, in every sector
    if k % 20 == 0:
        service.on_message(_from_autopilot(_heartbeat(True, 15)))  # the link stays up
    for msg, comp in (
        (M.MAVLink_local_position_ned_message(t_ms, north, east, 0, 0, 2.0, 0), 1),
        (M.MAVLink_attitude_message(t_ms, 0, 0, math.pi / 2, 0, 0, 0), 1),
        (M.MAVLink_obstacle_distance_message(0, 0, free, 5, 5, 1200, 0, 0, 12), 158),
        (M.MAVLink_distance_sensor_message(t_ms, 20, 700, 800, 0, 0, 0, 0), 1),
        (M.MAVLink_distance_sensor_message(t_ms, 20, 700, 800, 0, 0, 2, 0), 1),
        (M.MAVLink_timesync_message(0, t_ms * 1_000_000), 1),
    ):
        service.on_message(_from_autopilot(msg, comp))


def test_a_genuine_jump_is_reacquired_and_the_rover_stops_meanwhile() -> None:
    """An EKF reset moves the reported position 30 m in one tick. The first positions
    at the new place are dropped and the rover gets zero setpoints; after
    REACQUIRE_MESSAGES consistent ones the pose is re-acquired (readings from the old
    frame forgotten, the guidance restarted) and it drives again."""
    service = Service(CFG, lockstep=True)
    link = FakeLink()
    service.ap.link = link  # type: ignore[assignment]
    service.load_configured_path()
    service.scheduler.start(service.clock, 0.05)
    service.on_message(_from_autopilot(_heartbeat(True, 15)))
    decisions: list[tuple[int, str, str]] = []
    during: list[Any] = []  # setpoints sent while the jump was being re-acquired
    for k in range(1, 61):
        east = 0.1 * k if k <= 30 else 0.1 * k - 30.0  # the jump at k = 31
        sent = len(link.sent)
        _feed_tick(service, k, 0.0, east)
        st = service.status()
        decisions.append((k, st["decision"], st["reason"]))
        if 31 <= k < 31 + REACQUIRE_MESSAGES - 1:
            assert service.pose.jump_pending, k
            during += [
                m for m in link.sent[sent:] if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
            ]
    assert during and all(m.vx == 0.0 and m.yaw_rate == 0.0 for m in during)
    assert decisions[29][1] == "drive"  # driving before the jump
    assert service.pose.dropped["implausible_jump"] == REACQUIRE_MESSAGES - 1
    assert service.pose.reacquired == 1
    assert {d[1:] for d in decisions if 32 <= d[0] < 31 + REACQUIRE_MESSAGES - 1} == {
        ("stop", "pose stale")
    }
    assert decisions[-1][1] == "drive", decisions[-5:]
    assert service.pose.east == pytest.approx(0.1 * 60 - 30.0)  # following the new place


def test_a_spoofed_position_just_before_a_genuine_reset_does_not_hold_it_off() -> None:
    """The fuzz benchmark's failure (seed 200, one reset in 60-120 ticks), replayed: a
    single position 10 km away arrives in the tick before a reboot moves the position
    6.4 m. It becomes the candidate, so the genuine positions at the new place fitted
    neither it nor the old place and were all dropped, as outliers of the outlier,
    until the old place's bound had grown enough (0.75 s later) for the new place to
    pass as reachable: the jump was then taken without re-acquisition, and readings
    from the old frame kept. Positions that agree with each other now take the place
    of a candidate they outnumber: the new place is re-acquired as without the spoof."""
    pose = PoseTracker()  # max_speed 2 pi, the fuzz vehicle's
    assert pose.on_local_position(_lpn(120_000, -0.0, 6.34), 818.0)
    assert not pose.on_local_position(_lpn(120_000, 9970.25, -764.48), 818.0)  # spoofed
    reacquired_at = None
    for i, t in enumerate([818.15, 818.2, 818.25, 818.3, 818.4, 818.45, 818.5, 818.55]):
        taken = pose.on_local_position(_lpn(3050 + round((t - 818.15) * 1000), 0.95, 0.0), t)
        if pose.reacquired:
            reacquired_at = i
            break
        assert not taken and pose.jump_pending, t  # the rover stops meanwhile
    assert reacquired_at == REACQUIRE_MESSAGES - 1  # the same 5 positions as unspoofed
    assert (pose.north, pose.east) == (0.95, 0.0) and not pose.jump_pending


def test_spoofed_positions_between_the_genuine_ones_do_not_hold_off_a_reset() -> None:
    """Outliers that do not agree with each other never take the candidate's place."""
    pose = PoseTracker()
    assert pose.on_local_position(_lpn(1000, 0.0, 0.0), 1.0)
    for k in range(1, REACQUIRE_MESSAGES + 1):
        t = 1.0 + 0.05 * k
        assert pose.reacquired == 0
        pose.on_local_position(_lpn(1000 + 50 * k, 30.0, 0.1 * k), t)  # genuine, 30 m on
        if k < REACQUIRE_MESSAGES:
            a = 1.3 * k
            spoof = _lpn(1000 + 50 * k, 1e4 * math.cos(a), 1e4 * math.sin(a))
            assert not pose.on_local_position(spoof, t)
    assert pose.reacquired == 1 and pose.north == 30.0


def test_a_reboot_during_a_silence_is_a_new_boot_even_if_quicker_than_1_s() -> None:
    """time_boot_ms back by less than 1 s is reordering, unless the autopilot was silent
    for longer than that: then it rebooted (during a link outage, say, after less than
    a second of uptime), and arm_at_start / engage: auto must apply again. Found as a
    1-in-4 flake of test_failsafes' restarted simulator."""
    for silence_s, rebooted in ((0.05, False), (2.5, True)):
        service = Service(CFG, lockstep=True)
        link = FakeLink()
        service.ap.link = link  # type: ignore[assignment]
        service.clock.observe_timesync(1.0)
        service.on_message(_from_autopilot(_heartbeat(True, 15)))
        service.observe_boot_time(900)
        service.clock.observe_timesync(1.0 + silence_s)
        service.observe_boot_time(400)  # 0.5 s "back"
        assert (service.ap.mode is None) == rebooted, silence_s
        stops = [m for m in link.sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert (len(stops) == 1 and stops[0].vx == 0.0) == rebooted, silence_s
