"""The service's parts on their own, with times given by the test (a fake clock): the
autopilot connection, the latency monitor, the guidance controller and the reports."""

from __future__ import annotations

import logging
import math
from collections import Counter
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.config import parse_config
from smz_rover.core.guidance import Command
from smz_rover.core.law import within_wheel_limits
from smz_rover.core.path import Path
from smz_rover.mavlink.protocol import RoverMode
from smz_rover.service.autopilot import AutopilotConnection, pose_ask_rate
from smz_rover.service.controller import FAULT_HOLDOFF_S, GuidanceController
from smz_rover.service.latency import LatencyMonitor
from smz_rover.service.reports import Counters, Situation, status_report, telemetry_state
from smz_rover.service.sensing import PoseTracker, RangeTracker

LOG = logging.getLogger("test")
ENC = M.MAVLink(None, 1, 1)


def _decoded(msg: Any, system: int = 1, component: int = 1) -> Any:
    enc = M.MAVLink(None, system, component)
    out = M.MAVLink(None).parse_char(msg.pack(enc))
    assert out is not None
    return out


class _Sent:
    """A link that keeps what is sent (the encoder is pymavlink's own)."""

    def __init__(self) -> None:
        self.mav = M.MAVLink(None, 1, 191)
        self.sent: list[Any] = []

    def send(self, msg: Any) -> bool:
        self.sent.append(msg)
        return True


def _heartbeat(mode: int = 15, armed: bool = True, autopilot: int = 3) -> Any:
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return _decoded(M.MAVLink_heartbeat_message(10, autopilot, base, mode, 4, 3))


# -- the autopilot connection ------------------------------------------------------------


def test_heartbeat_brings_the_link_up_once_and_its_silence_takes_it_down() -> None:
    cfg = parse_config({})
    ignored: Counter[str] = Counter()
    ap = AutopilotConnection(cfg, LOG, ignored)
    assert ap.on_heartbeat(_heartbeat(), 1.0)
    assert not ap.on_heartbeat(_heartbeat(), 1.5)  # already up
    assert ap.up and ap.guided and ap.armed and ap.heartbeat_t == 1.5
    assert not ap.on_heartbeat(_heartbeat(autopilot=M.MAV_AUTOPILOT_INVALID), 1.6)
    assert ignored["not_an_autopilot"] == 1 and ap.heartbeat_t == 1.5
    timeout = cfg.service.link_timeout_s
    assert not ap.check_link(1.5 + timeout)
    assert ap.check_link(1.5 + timeout + 1e-3) and not ap.up
    assert not ap.check_link(10.0)  # lost once


def test_a_new_boot_is_a_step_back_of_over_a_second_or_any_after_a_silence() -> None:
    ap = AutopilotConnection(parse_config({}), LOG, Counter())
    ap.on_heartbeat(_heartbeat(), 0.0)
    assert ap.observe_boot_time(10_000, 0.0) is None
    assert ap.observe_boot_time(9_500, 0.1) is None  # reordering
    assert ap.observe_boot_time(8_000, 0.2) == (9_500, 8_000)
    assert ap.mode is None and not ap.armed  # the old boot's state is gone
    assert ap.observe_boot_time(9_000, 0.3) is None
    assert ap.observe_boot_time(8_900, 1.31) == (9_000, 8_900)  # back after 1.01 s silent


def test_acks_for_another_are_counted_and_a_denied_rate_is_halved() -> None:
    cfg = parse_config({})
    ignored: Counter[str] = Counter()
    ap = AutopilotConnection(cfg, LOG, ignored)
    link = _Sent()
    ap.link = link  # type: ignore[assignment]
    ap.start_session(0.0)
    asked = [m for m in link.sent if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert asked[0].param1 == 32 and asked[0].param2 == pytest.approx(
        math.floor(1e3 / pose_ask_rate(cfg)) * 1e3
    )
    other = _decoded(M.MAVLink_command_ack_message(511, 4, 0, 0, 255, 190))
    ap.on_command_ack(other, 0.1)
    assert ignored["ack_for_another"] == 1
    pose = ap.streams.streams[32].rate_hz
    denied = _decoded(M.MAVLink_command_ack_message(511, M.MAV_RESULT_DENIED, 0, 0, 1, 191))
    ap.on_command_ack(denied, 0.1)  # answers the oldest request: LOCAL_POSITION_NED's
    assert ap.streams.streams[32].rate_hz == pose / 2 and ap.streams.denied == 1


def test_setpoint_and_engagement_at_start() -> None:
    cfg = parse_config({"service": {"engage": "auto", "arm_at_start": True}})
    ap = AutopilotConnection(cfg, LOG, Counter())
    link = _Sent()
    ap.link = link  # type: ignore[assignment]
    ap.boot_t = 2.0
    ap.send_setpoint(1.5, 0.25, 3.5)
    sp = link.sent[-1]
    assert (sp.time_boot_ms, sp.vx, sp.yaw_rate) == (1500, 1.5, -0.25)  # NED: clockwise
    ap.engage_at_start()
    assert len(link.sent) == 1  # nothing known of the autopilot yet
    ap.on_heartbeat(_heartbeat(mode=int(RoverMode.MANUAL), armed=False), 4.0)
    ap.engage_at_start()
    commands = [m.command for m in link.sent[1:]]
    assert commands == [M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE]
    ap.on_heartbeat(_heartbeat(), 5.0)  # armed, GUIDED
    ap.engage_at_start()
    ap.engage_at_start()
    assert len(link.sent) == 3 and ap.armed_once and ap.auto_guided_done


# -- the latency monitor -----------------------------------------------------------------


def test_latency_is_the_minimum_of_three_round_trips_and_grows_r_s() -> None:
    cfg = parse_config({"guidance": {"link_latency_s": 0.05}})
    design = cfg.design_report()
    events: list[tuple[str, bool]] = []
    lat = LatencyMonitor(
        cfg,
        design,
        cfg.guidance_params(design.r_s_m),
        lambda text, warn: events.append((text, warn)),
        LOG.info,
    )
    assert not lat.on_reply(12345, 1.0)  # not ours
    for sent_at, rtt in ((0.0, 0.3), (1.0, 0.2), (2.0, 0.25)):
        ts1 = lat.request(sent_at)
        assert lat.on_reply(ts1, sent_at + rtt)
        assert not lat.on_reply(ts1, sent_at + rtt)  # answered once
    assert lat.link_latency_s == pytest.approx(0.2)
    # r_S grows by u_d x the excess over the budget, in whole 10 ms (SPEC 4.5).
    excess = math.ceil((0.2 - 0.05) * 100.0 - 1e-9) / 100.0
    u_d = cfg.guidance.cruise_speed_m_s
    assert lat.params.r_s_m == pytest.approx(design.r_s_m + u_d * excess)
    assert lat.params.limits.lag_s == pytest.approx(cfg.lag_s + excess)
    assert events == [
        (f"link latency 300 ms > budget 50: r_S {design.r_s_m + u_d * 0.25:.2f} m", True)
    ]
    for _k in range(3):
        lat.on_round_trip(0.01)
    assert lat.params.r_s_m == pytest.approx(design.r_s_m)
    assert events[-1] == ("link latency back within r_S's budget", False)


def test_a_grown_r_s_needs_the_sensors_to_see_further() -> None:
    """The default lidar (12 m) sees 2 r_S ahead; with r_S grown past 6 m it does not."""
    cfg = parse_config({})
    design = cfg.design_report()
    lat = LatencyMonitor(cfg, design, cfg.guidance_params(design.r_s_m), lambda *a: None, LOG.info)
    assert lat.sensors_reach
    lat.on_round_trip(cfg.guidance.link_latency_s + 3.0)  # r_S grows by u_d x 3 s
    assert 2.0 * lat.params.r_s_m > 12.0 and not lat.sensors_reach
    assert lat.blind_ahead == cfg.sensors.blind_ahead(2.0 * lat.params.r_s_m)


def test_an_unanswered_request_is_forgotten() -> None:
    cfg = parse_config({})
    design = cfg.design_report()
    lat = LatencyMonitor(cfg, design, cfg.guidance_params(design.r_s_m), lambda *a: None, LOG.info)
    ts1 = lat.request(0.0)
    lat.request(10.5)
    assert not lat.on_reply(ts1, 10.6)


# -- the guidance controller -------------------------------------------------------------


def _controller(doc: dict[str, Any] | None = None) -> tuple[GuidanceController, PoseTracker]:
    cfg = parse_config(doc or {"sensors": {"lidar": {"enabled": False}}})
    pose = PoseTracker()
    ctl = GuidanceController(
        cfg, cfg.design_report(), pose, RangeTracker(cfg.sensors), Counters(), LOG, True
    )
    ctl.set_path(Path([(0.0, 0.0), (0.0, 20.0)], 1.0, False))
    return ctl, pose


def _feed_pose(pose: PoseTracker, t: float, north: float, east: float, yaw: float) -> None:
    ms = int(t * 1000)
    pose.on_local_position(M.MAVLink_local_position_ned_message(ms, north, east, 0, 0, 0, 0), t)
    pose.on_attitude(M.MAVLink_attitude_message(ms, 0, 0, yaw, 0, 0, 0), t)


def test_inputs_add_the_link_latency_to_the_ages() -> None:
    ctl, pose = _controller()
    _feed_pose(pose, 1.0, 0.0, 0.0, math.pi / 2)
    i = ctl.inputs(1.1, link_up=True, guided=True, armed=True, latency_s=0.05,
                   sensors_reach=True, neighbours=None)  # fmt: skip
    assert i.pose_age_s == pytest.approx(0.15) and i.path_ready and not i.fleet_enabled
    assert i.guidance_fault is None and i.fleet_silent_s is None


def test_drive_gives_a_setpoint_within_the_wheel_limits() -> None:
    ctl, pose = _controller()
    cfg = ctl.cfg
    params = cfg.guidance_params(ctl.design.r_s_m)
    for k in range(40):
        t = 1.0 + k * ctl.period
        _feed_pose(pose, t, 2.0, 0.1 * k, 0.0)  # 2 m off the path, facing north
        out = ctl.drive(t, params, 0.0, None)
        assert isinstance(out.cmd, Command)
        assert not within_wheel_limits(out.u, out.r, params.vehicle)[2]
        assert abs(out.r) <= ctl.design.turn_rate_cap_rad_s + 1e-12
    assert ctl.last_command is out.cmd and not ctl.reached


def test_a_guidance_fault_is_latched_for_a_second() -> None:
    ctl, pose = _controller()
    _feed_pose(pose, 1.0, 0.0, 0.0, math.pi / 2)

    def broken() -> Any:
        raise FloatingPointError("overflow")

    pose.body_velocity = broken  # type: ignore[method-assign]
    out = ctl.drive(1.0, ctl.cfg.guidance_params(ctl.design.r_s_m), 0.0, None)
    assert out.cmd is None and ctl.counters.guidance_faults == 1 and ctl.gstate is None
    kw: dict[str, Any] = dict(link_up=True, guided=True, armed=True, latency_s=0.0,
                              sensors_reach=True, neighbours=None)  # fmt: skip
    assert ctl.inputs(1.0 + FAULT_HOLDOFF_S - 1e-3, **kw).guidance_fault == "FloatingPointError"
    assert ctl.inputs(1.0 + FAULT_HOLDOFF_S, **kw).guidance_fault is None


# -- the reports -------------------------------------------------------------------------


SIT = Situation("GUIDED", True, True, "drive", "", False, 1.25)


def test_telemetry_state_of_a_stopped_and_of_a_driving_rover() -> None:
    cfg = parse_config({})
    vehicle = cfg.vehicle.core()
    kw: dict[str, Any] = dict(t=2.0, north=1.0, east=2.0, yaw=-math.pi / 2, vehicle=vehicle,
                              stamp=2.0, v_ne=(0.5, 0.0), origin=None)  # fmt: skip
    idle = telemetry_state(SIT, cmd=None, sent=(0.0, 0.0), **kw)
    assert idle["heading_deg"] == pytest.approx(270.0) and idle["engaged"]
    assert (idle["u"], idle["w_left"], idle["target"], idle["s"]) == (0.0, 0.0, "none", None)
    cmd = Command(
        u=1.0, r=0.5, w_left=0.0, w_right=0.0, target="path", target_x=3.0, target_y=4.0,
        s=7.0, s1=7.0, y1=0.2, theta=0.0, delta=0.0, psi_pf=0.0, c_oa=None, side=0,
        r_s=1.25, sigma_oa=False, smz_distance=math.inf, reached=False,
    )  # fmt: skip
    st = telemetry_state(SIT, cmd=cmd, sent=(0.8, 0.4), **kw)
    assert st["u"] == 0.8 and st["r"] == -0.4  # clockwise on the wire
    assert st["target_ne"] == [4.0, 3.0] and st["r_s"] == 1.25


def test_status_report_without_a_link() -> None:
    c = Counters(ticks=5, stops=2)
    c.ignored["other_system"] = 3
    st = status_report(
        SIT, c, version="v", vehicle_id="r1", endpoint="udpin:127.0.0.1:1", rate_hz=20.0,
        y_max_m=0.5, cruise_speed_m_s=1.0, path_m=None, reached=False, link_latency_s=0.01234,
        fleet_in_view=None, fleet_counters=None, measured_rates_hz={"ATTITUDE": 40.0},
        range_dropped={}, pose_dropped={"non_finite": 1}, link_counters=None,
        stream_reasks=4, stream_denied=0,
    )  # fmt: skip
    assert st["link_latency_ms"] == 12.3 and st["decision"] == "drive"
    n = st["counters"]
    assert (n["ticks"], n["stops"], n["rx_bad"], n["tx_dropped"], n["reconnects"]) == (
        5,
        2,
        {},
        0,
        0,
    )
    assert n["ignored"] == {"other_system": 3} and n["stream_reasks"] == 4
