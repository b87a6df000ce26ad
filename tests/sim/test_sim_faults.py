"""The simulator's fault schedule without transport: parsing, and what each fault does."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M
from test_autopilot import guided_armed, run, scenario, setpoint

from smz_rover.sim.autopilot import MANUAL, Autopilot
from smz_rover.sim.faults import Fault, FaultError, FaultSchedule, parse_fault


def test_parse() -> None:
    assert parse_fault("link_drop@moving+2:5") == Fault("link_drop", 2.0, 5.0, None, True)
    assert parse_fault("latency=200@0") == Fault("latency", 0.0, None, 200.0)
    assert parse_fault("reboot@30") == Fault("reboot", 30.0)
    for spec in ("link_drop@moving+2:5", "latency=200@0", "reboot@30:2.5", "lidar_off@1:1"):
        assert str(parse_fault(spec)) == spec
    for bad in ("nope@1", "reboot", "latency@1", "reboot=3@1", "lidar_off@-1", "lidar_off@1:0"):
        with pytest.raises(FaultError):
            parse_fault(bad)


def _with(*specs: str) -> Autopilot:
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    ap.faults = FaultSchedule(parse_fault(s) for s in specs)
    return ap


def test_link_drop_cuts_both_ways_then_returns() -> None:
    ap = _with("link_drop@1:1")
    assert run(ap, 0.99)
    out = run(ap, 1.0, setpoint(1.0, 0.0))
    assert out == [] and ap.link.cut_rx > 0 and ap.link.cut
    assert run(ap, 0.2) and not ap.link.cut
    assert ap.faults is not None and [w for _, w, _ in ap.faults.log] == ["start", "end"]


def test_silent_reboot_and_moving_trigger() -> None:
    ap = _with("reboot@moving+0.5:2")
    guided_armed(ap)
    run(ap, 1.0, setpoint(1.0, 0.0))
    assert ap.faults is not None and ap.faults.moving_t is not None
    t_reboot = ap.faults.started("reboot")
    assert t_reboot is not None and abs(t_reboot - ap.faults.moving_t - 0.5) < 0.01
    assert (ap.mode, ap.armed, ap.link.cut) == (MANUAL, False, True)
    assert run(ap, t_reboot + 1.9 - ap.now) == []
    out = run(ap, 0.5)
    pos = [m for m in out if m.get_type() == "LOCAL_POSITION_NED"]
    assert pos and 2000 <= pos[0].time_boot_ms <= 2300  # boot time counts from the reboot


def test_latency_pose_off_and_lidar_off() -> None:
    ap = _with("latency=200@0:1", "pose_off@2:0.5", "lidar_off@3:0.6")
    for msg_id in (32, 30, 33):  # a controller's streams (Rover sends 1 Hz until asked)
        ap.set_interval(msg_id, 0.1)
    ap.start()
    assert ap.drain() == [] and ap.link.tx_delay_s == 0.2
    run(ap, 1.5)
    assert ap.link.tx_delay_s == 0.0
    run(ap, 0.5)
    kinds = {m.get_type() for m in run(ap, 0.45)}
    assert not kinds & {"LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT"}
    assert "LOCAL_POSITION_NED" in {m.get_type() for m in run(ap, 0.2)}
    assert ap.interval_of(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == 0.1
    run(ap, 0.4)
    assert "OBSTACLE_DISTANCE" not in {m.get_type() for m in run(ap, 0.45)}
    assert "OBSTACLE_DISTANCE" in {m.get_type() for m in run(ap, 0.2)}
