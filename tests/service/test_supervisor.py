"""The pure parts: decide() and the notify protocol's parsing of systemd's environment."""

from __future__ import annotations

import os
import socket
from dataclasses import replace
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.service.notify import Notifier
from smz_rover.service.supervisor import (
    REASON_END,
    REASON_FLEET_DOWN,
    REASON_FLEET_SILENT,
    Action,
    Inputs,
    decide,
)

inputs = st.builds(
    Inputs,
    link_up=st.booleans(),
    guided=st.booleans(),
    armed=st.booleans(),
    pose_age_s=st.one_of(st.floats(0.0, 0.3), st.floats(0.0, 10.0)),  # half of them fresh
    pose_timeout_s=st.just(0.3),
    stale_ranges=st.sampled_from([(), ("lidar",), ("lidar", "rangefinder 0")]),
    sensors_reach=st.booleans(),
    path_ready=st.booleans(),
    reached=st.booleans(),
    guidance_fault=st.sampled_from([None, "ValueError"]),
    fleet_enabled=st.booleans(),
    fleet_channel_up=st.booleans(),
    fleet_silent_s=st.one_of(st.none(), st.floats(0.0, 5.0)),
    fleet_max_age_s=st.just(1.0),
)


def _fleet_blind(i: Inputs) -> bool:
    """With the fleet on: no channel, or every known neighbour's state too old."""
    silent = i.fleet_silent_s is not None and i.fleet_silent_s > i.fleet_max_age_s
    return i.fleet_enabled and (not i.fleet_channel_up or silent)


@given(inputs)
def test_drive_only_when_everything_is_fine(i: Inputs) -> None:
    d = decide(i)
    fine = (
        i.link_up
        and i.guided
        and i.armed
        and i.pose_age_s <= i.pose_timeout_s
        and not i.stale_ranges
        and i.sensors_reach
        and i.path_ready
        and not i.reached
        and i.guidance_fault is None
        and not _fleet_blind(i)
    )
    assert (d.action is Action.DRIVE) == fine
    assert (d.reason == "") == fine


@given(inputs)
def test_idle_exactly_when_the_rover_is_not_ours(i: Inputs) -> None:
    """Never a setpoint (not even a stop) unless linked, GUIDED and armed; always a
    stop setpoint (STOP) when ours but something forbids motion."""
    d = decide(i)
    ours = i.link_up and i.guided and i.armed
    assert (d.action is Action.IDLE) == (not ours)


@settings(max_examples=1000)  # a pure function: every combination of causes, often
@given(inputs)
def test_a_stop_is_a_failsafe_exactly_when_a_fault_forbids_motion(i: Inputs) -> None:
    """From the inputs, not from is_failsafe's own definition: a STOP is a failsafe
    when any input is at fault, and the end of the path only when none is (reaching
    the goal with a stale pose is still a fault to report, and to HOLD on).

    Break and fail (observed): ``is_failsafe`` always True -> fails on a clean end of
    path; ``decide`` testing ``reached`` before the guidance fault -> a fault reported
    as "end of path"."""
    d = decide(i)
    if d.action is not Action.STOP:
        return
    fault = (
        i.pose_age_s > i.pose_timeout_s
        or bool(i.stale_ranges)
        or not i.sensors_reach
        or not i.path_ready
        or i.guidance_fault is not None
        or _fleet_blind(i)
    )
    assert d.is_failsafe == fault, (d, i)
    if not fault:
        assert i.reached and d.reason == REASON_END


def test_the_fleet_channel_fails_closed() -> None:
    """fleet.enabled: silent longer than max_age_s (neighbours known) or no channel at
    all stops; silent exactly max_age_s, nobody heard yet, or the fleet off drives."""
    ok = Inputs(True, True, True, 0.0, 0.3, (), True, True, False, None, True, True, 0.0, 1.0)
    assert decide(ok).action is Action.DRIVE
    assert decide(replace(ok, fleet_silent_s=1.0)).action is Action.DRIVE
    silent = decide(replace(ok, fleet_silent_s=1.05))
    assert (silent.action, silent.reason) == (Action.STOP, REASON_FLEET_SILENT)
    assert silent.is_failsafe
    down = decide(replace(ok, fleet_channel_up=False, fleet_silent_s=None))
    assert (down.action, down.reason) == (Action.STOP, REASON_FLEET_DOWN)
    assert decide(replace(ok, fleet_silent_s=None)).action is Action.DRIVE  # nobody heard
    off = replace(ok, fleet_enabled=False, fleet_channel_up=False, fleet_silent_s=99.0)
    assert decide(off).action is Action.DRIVE
    # Not ours to drive: IDLE whatever the fleet says (no setpoint at all).
    assert decide(replace(ok, armed=False, fleet_silent_s=99.0)).action is Action.IDLE


def test_notifier_reads_systemd_environment(tmp_path: Path) -> None:
    path = tmp_path / "n.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(path))
        n = Notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "2000000"})
        assert n.enabled and n.watchdog_s == 2.0
        assert n.notify("READY=1", "STATUS=up")
        assert sock.recv(100) == b"READY=1\nSTATUS=up"
        n.close()
    # Not for us: another pid's watchdog; no socket at all: a silent no-op.
    other = Notifier({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.watchdog_s is None and not other.enabled and not other.notify("READY=1")
