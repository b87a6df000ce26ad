"""The pure parts: decide() and the notify protocol's parsing of systemd's environment."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from smz_rover.service.notify import Notifier
from smz_rover.service.supervisor import REASON_END, Action, Inputs, decide

inputs = st.builds(
    Inputs,
    link_up=st.booleans(),
    guided=st.booleans(),
    armed=st.booleans(),
    pose_age_s=st.floats(0.0, 10.0),
    pose_timeout_s=st.just(0.3),
    stale_ranges=st.sampled_from([(), ("lidar",), ("lidar", "rangefinder 0")]),
    sensors_reach=st.booleans(),
    path_ready=st.booleans(),
    reached=st.booleans(),
    guidance_fault=st.sampled_from([None, "ValueError"]),
)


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
    if d.action is Action.STOP:
        assert d.is_failsafe == (d.reason != REASON_END)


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
