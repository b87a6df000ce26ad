"""The simulator without transport: vehicle, autopilot logic, sensors, truth log."""

from __future__ import annotations

import itertools
import math
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.config import VehicleConfig
from smz_rover.sim.autopilot import AUTO, GUIDED, HOLD, MANUAL, Autopilot
from smz_rover.sim.truth import TRUTH_FIELDS
from smz_rover.sim.vehicle import SkidSteer, mix_turn_first
from smz_rover.world.model import Scenario, parse_scenario

GCS = M.MAVLink(None, 255, 190)


def wire(msg: Any) -> Any:
    """Pack and decode, so the message carries a header like a received one."""
    return M.MAVLink(None).decode(bytearray(msg.pack(GCS)))


def scenario(**extra: Any) -> Scenario:
    data: dict[str, Any] = {
        "name": "t",
        "start": {"north": 0.0, "east": 0.0, "heading_deg": 0.0},
        "path": {"waypoints": [[0, 0], [10, 0], [10, 10]]},
    }
    data.update(extra)
    return parse_scenario(data)


def command(ap: Autopilot, cmd: int, *params: float, target: int = 1) -> Any:
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    ap.handle(wire(M.MAVLink_command_long_message(target, 1, cmd, 0, *p)))
    acks = [m for _, m in ap.drain() if m.get_type() == "COMMAND_ACK"]
    return acks[-1] if acks else None


def setpoint(u: float, yaw_rate: float, frame: int = 8, mask: int = 1511, vy: float = 0.0) -> Any:
    return wire(
        M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, frame, mask, 0, 0, 0, u, vy, 0, 0, 0, 0, 0, yaw_rate
        )
    )


def guided_armed(ap: Autopilot) -> None:
    assert command(ap, M.MAV_CMD_DO_SET_MODE, 1, GUIDED).result == M.MAV_RESULT_ACCEPTED
    assert command(ap, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED


def ask(ap: Autopilot, hz: float, *msg_ids: int) -> None:
    """What a controller does first: ask for its streams (Rover sends 1 Hz until asked)."""
    for msg_id in msg_ids or (32, 30, 33):
        command(ap, M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)


def run(ap: Autopilot, seconds: float, sp: Any = None, every_s: float = 0.05) -> list[Any]:
    """Step for `seconds` of sim time, sending `sp` every `every_s`; all messages out."""
    out: list[Any] = []
    every = round(every_s / ap.dt)
    for i in range(round(seconds / ap.dt)):
        if sp is not None and i % every == 0:
            ap.handle(sp)
        ap.step()
        out += [m for _, m in ap.drain()]
    return out


# ------------------------------------------------------------------- vehicle


def test_mixer_keeps_turn_rate_and_respects_wheel_limit() -> None:
    r_w, half, w_max = 0.1, 0.25, 10.0 * math.pi
    u, r = mix_turn_first(3.0, 4.0, r_w, half, w_max)
    assert r == 4.0
    assert u == pytest.approx(r_w * w_max - half * 4.0)
    for cu, cr in ((5.0, 0.0), (-5.0, 1.0), (1.0, 50.0), (0.5, -2.0)):
        u, r = mix_turn_first(cu, cr, r_w, half, w_max)
        assert abs(u - half * r) / r_w <= w_max + 1e-9
        assert abs(u + half * r) / r_w <= w_max + 1e-9
    assert mix_turn_first(0.5, -2.0, r_w, half, w_max) == (0.5, -2.0)  # fits: untouched
    assert mix_turn_first(1.0, 50.0, r_w, half, w_max) == (0.0, r_w * w_max / half)


def test_motor_lag_and_kinematics() -> None:
    v = SkidSteer(VehicleConfig(motor_time_constant_s=0.05), 0.0, 0.0, math.pi / 2)  # east
    v.command(1.0, 0.0)
    v.step(0.05)
    assert v.speed == pytest.approx(1.0 - math.exp(-1.0), rel=1e-6)  # one time constant
    for _ in range(400):
        v.step(0.005)
    assert v.speed == pytest.approx(1.0)
    assert v.east > 1.9 and abs(v.north) < 1e-9
    v.command(0.0, 1.0)  # CCW in the planar frame = heading decreases (NED)
    for _ in range(200):
        v.step(0.005)
    assert math.sin(v.heading) < 1.0 and v.heading < math.pi / 2


# ----------------------------------------------------------------- autopilot


def test_heartbeat_mode_and_arming() -> None:
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    ap.start()
    hb = next(m for _, m in ap.drain() if m.get_type() == "HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.custom_mode) == (10, 3, MANUAL)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_STANDBY
    guided_armed(ap)
    hb = ap.messages.heartbeat()
    assert hb.custom_mode == GUIDED and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_ACTIVE
    # A refused mode is FAILED (GCS_Common.cpp _set_mode_common).
    assert command(ap, M.MAV_CMD_DO_SET_MODE, 1, 99).result == M.MAV_RESULT_FAILED
    assert ap.mode == GUIDED
    # SET_MODE is applied and, as in ArduPilot master (handle_set_mode), never acked.
    ap.handle(wire(M.MAVLink_set_mode_message(1, 1, HOLD)))
    assert not [m for _, m in ap.drain() if m.get_type() == "COMMAND_ACK"]
    assert ap.mode == HOLD
    assert [t for _, t in ap.statustexts][:2] == ["Mode GUIDED", "Arming motors"]


def test_commands_to_other_systems_are_ignored() -> None:
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    assert command(ap, M.MAV_CMD_DO_SET_MODE, 1, GUIDED, target=7) is None
    assert ap.mode == MANUAL
    assert command(ap, M.MAV_CMD_DO_SET_MODE, 1, GUIDED, target=0).result == 0  # broadcast


def test_guided_setpoint_moves_the_vehicle_north() -> None:
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    ap.start()
    guided_armed(ap)
    run(ap, 2.0, setpoint(1.0, 0.0))
    v = ap.vehicle
    assert v.north == pytest.approx(2.0, abs=0.1)  # motor lag costs tau * u = 5 cm
    assert abs(v.east) < 1e-6


def test_setpoints_ignored_outside_guided_and_when_disarmed() -> None:
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    ap.start()
    command(ap, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    for mode in (MANUAL, HOLD):
        command(ap, M.MAV_CMD_DO_SET_MODE, 1, mode)
        run(ap, 1.0, setpoint(1.0, 0.0))
        assert ap.vehicle.north == 0.0
    command(ap, M.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    command(ap, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    run(ap, 1.0, setpoint(1.0, 0.0))
    assert ap.vehicle.north == 0.0


def test_guid_timeout_stops_with_statustext() -> None:
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    ap.start()
    guided_armed(ap)
    ap.handle(setpoint(1.0, 0.0))
    out = run(ap, 2.9)
    assert ap.vehicle.cmd_u == 1.0
    out = run(ap, 0.2)
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    assert "target not received last 3secs, stopping" in texts  # Rover/mode_guided.cpp
    assert ap.vehicle.cmd_u == 0.0
    run(ap, 1.0)
    assert abs(ap.vehicle.speed) < 1e-3


def test_turn_rate_is_limited_by_atc_turn_max_g() -> None:
    """AR_AttitudeControl::get_steering_out_rate clamps the turn rate, after
    ATC_STR_RAT_MAX, to ATC_TURN_MAX_G x g / max(|speed|, 1 m/s): with ArduPilot's 0.6 g
    a pivot turn is held to 5.88 rad/s even with ATC_STR_RAT_MAX 720 deg/s, and the
    parameter file's 1.3 g lets the paper vehicle's 12.57 rad/s through. (Broken on
    purpose, the simulator without that clamp: the pivot turn executed at 10 rad/s.)"""
    for g, expect in ((0.6, 0.6 * 9.80665), (1.3, 10.0)):
        ap = Autopilot(scenario(), ekf_origin_delay_s=0.0, params={"ATC_TURN_MAX_G": g})
        ap.start()
        guided_armed(ap)
        run(ap, 0.5, setpoint(0.0, 10.0))  # 10 rad/s clockwise, standing
        assert ap.params["ATC_STR_RAT_MAX"] == 720.0
        assert ap.vehicle.cmd_r == pytest.approx(-expect), g


def test_position_target_has_no_guided_timeout() -> None:
    """Rover/mode_guided.cpp has the 3 s timeout in the heading, turn-rate and
    steering/throttle sub-modes only: a position target (SubMode::WP) is driven to
    until reached, however long ago it came. (Broken on purpose, the simulator's
    timeout on every target: stopped at 3 s with "target not received last 3secs".)"""
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    ap.start()
    guided_armed(ap)
    position_only = 3576  # ignore velocity, acceleration, yaw and yaw rate
    ap.handle(
        wire(
            M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, position_only, 30.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )
    )
    out = run(ap, 5.0)
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    assert "target not received last 3secs, stopping" not in texts
    assert ap.vehicle.speed > 0.5 and ap.vehicle.north > 5.0


def test_yaw_rate_sign_and_frames() -> None:
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    ap.start()
    guided_armed(ap)
    run(ap, 1.0, setpoint(0.0, 0.5))  # +0.5 rad/s clockwise (NED)
    # The wheels follow with the motor lag tau: the yaw rate is r (1 - e^(-t/tau)), so
    # the heading after T is r (T - tau (1 - e^(-T/tau))) = 27.22 deg (tau = 0.05 s),
    # not r T = 28.65 deg; 0.01 deg is what the 5 ms steps leave (measured 0.001 deg).
    # Break and fail (observed): a lag of 1.5 tau -> 26.50 deg (the old 27.2 +- 1 passed).
    tau, r, t_s = ap.vehicle.tau, 0.5, 1.0
    lagged = math.degrees(r * (t_s - tau * (1.0 - math.exp(-t_s / tau))))
    assert math.degrees(ap.vehicle.heading) == pytest.approx(lagged, abs=0.01)
    assert ap.vehicle.cmd_r == -0.5  # planar: counter-clockwise positive
    # LOCAL_NED velocity: forward speed is the projection on the heading.
    ap2 = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    guided_armed(ap2)
    ap2.handle(setpoint(1.0, 0.0, frame=M.MAV_FRAME_LOCAL_NED, vy=1.0))
    ap2.step()
    assert ap2.vehicle.cmd_u == pytest.approx(1.0)  # heading north: vx projects fully


def test_set_attitude_target_thrust_and_yaw_rate() -> None:
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    guided_armed(ap)
    mask = (
        M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
        | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    )
    msg = M.MAVLink_set_attitude_target_message(0, 1, 1, mask, [1, 0, 0, 0], 0, 0, 0.2, 0.5)
    ap.handle(wire(msg))
    ap.step()
    assert (ap.vehicle.cmd_u, ap.vehicle.cmd_r) == pytest.approx((1.0, -0.2))  # 0.5 x WP_SPEED 2


def test_stream_intervals_count_over_sim_time() -> None:
    """Rover's 1 Hz stream groups until asked (GCS_MAVLink_Parameters.cpp); 40 Hz is the
    fastest SET_MESSAGE_INTERVAL takes on a 50 Hz loop (GCS_Common.cpp)."""
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    ap.start()
    ack = command(ap, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20_000)
    assert ack.result == M.MAV_RESULT_DENIED  # 50 Hz > 0.8 x SCHED_LOOP_RATE
    assert any("too fast. Increase SCHED_LOOP_RATE" in t for _, t in ap.statustexts)
    ack = command(ap, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 25_000)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    command(ap, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)
    out = run(ap, 10.0)
    counts: dict[str, int] = {}
    for m in out:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert counts["LOCAL_POSITION_NED"] == pytest.approx(400, abs=2)
    assert "ATTITUDE" not in counts
    assert counts["GLOBAL_POSITION_INT"] == pytest.approx(10, abs=1)
    assert counts["HEARTBEAT"] == pytest.approx(20, abs=1)  # autopilot + lidar bridge
    assert counts["SYS_STATUS"] == pytest.approx(10, abs=1)
    command(ap, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0)  # default again
    assert sum(m.get_type() == "ATTITUDE" for m in run(ap, 2.0)) == pytest.approx(2, abs=1)
    unknown = command(ap, M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)
    assert unknown.result == M.MAV_RESULT_DENIED  # no ap_message for it (GCS_Common.cpp)


def test_request_message_and_unknown_command() -> None:
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    ap.handle(wire(M.MAVLink_command_long_message(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)))
    kinds = [m.get_type() for _, m in ap.drain()]
    assert kinds == ["COMMAND_ACK", "HOME_POSITION"]
    assert command(ap, 31000).result == M.MAV_RESULT_UNSUPPORTED


def test_pose_messages_agree() -> None:
    ap = Autopilot(
        scenario(start={"north": 3.0, "east": -2.0, "heading_deg": 200.0}), ekf_origin_delay_s=0.0
    )
    guided_armed(ap)
    ask(ap, 10.0)
    out = run(ap, 1.0, setpoint(1.0, 0.0))
    lpn = [m for m in out if m.get_type() == "LOCAL_POSITION_NED"][-1]
    att = [m for m in out if m.get_type() == "ATTITUDE"][-1]
    gpi = [m for m in out if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    assert lpn.time_boot_ms == att.time_boot_ms == gpi.time_boot_ms
    assert att.yaw == pytest.approx(math.radians(200.0 - 360.0), abs=1e-6)
    assert gpi.hdg == 20000
    speed = math.hypot(lpn.vx, lpn.vy)
    assert math.degrees(math.atan2(lpn.vy, lpn.vx)) % 360 == pytest.approx(200.0, abs=0.01)
    assert (gpi.vx / 100, gpi.vy / 100) == pytest.approx((lpn.vx, lpn.vy), abs=0.006)
    north, east = ap.geo.to_local(gpi.lat, gpi.lon)
    assert (north, east) == pytest.approx((lpn.x, lpn.y), abs=0.02)
    assert speed == pytest.approx(1.0, abs=0.01)


def test_mission_download() -> None:
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    ap.handle(wire(M.MAVLink_mission_request_list_message(1, 1, 0)))
    (count,) = [m for _, m in ap.drain()]
    assert count.get_type() == "MISSION_COUNT" and count.count == 4  # home + 3 waypoints
    items = []
    for seq in range(count.count):
        ap.handle(wire(M.MAVLink_mission_request_int_message(1, 1, seq, 0)))
        items += [m for _, m in ap.drain()]
    assert [i.seq for i in items] == [0, 1, 2, 3]
    assert items[0].frame == M.MAV_FRAME_GLOBAL
    assert all(i.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT for i in items[1:])
    assert all(i.command == M.MAV_CMD_NAV_WAYPOINT for i in items)
    assert ap.geo.to_local(items[2].x, items[2].y) == pytest.approx((10.0, 0.0), abs=0.02)
    ap.handle(wire(M.MAVLink_mission_request_message(1, 1, 3, 0)))  # legacy: float item
    (legacy,) = [m for _, m in ap.drain()]
    assert legacy.get_type() == "MISSION_ITEM"
    assert legacy.x == pytest.approx(items[3].x * 1e-7)


def test_auto_drives_the_mission_then_holds() -> None:
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    command(ap, M.MAV_CMD_DO_SET_MODE, 1, AUTO)
    command(ap, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    run(ap, 30.0)
    assert ap.mode == HOLD
    assert (ap.vehicle.north, ap.vehicle.east) == pytest.approx((10.0, 10.0), abs=0.5)


def test_timesync_answered_like_ardupilot() -> None:
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    run(ap, 1.0)
    ap.handle(wire(M.MAVLink_timesync_message(0, 123456)))
    (reply,) = [m for _, m in ap.drain()]
    assert (reply.tc1, reply.ts1) == (1_000_000_000, 123456)


def test_reboot_and_lidar_switch() -> None:
    ap = Autopilot(scenario(), ekf_origin_delay_s=0.0)
    guided_armed(ap)
    run(ap, 2.0)
    ap.reboot()
    assert (ap.mode, ap.armed, ap.time_boot_ms) == (MANUAL, False, 0)
    assert "Rebooted" in ap.statustexts[-1][1]
    ap.set_lidar(False)
    out = run(ap, 2.0)
    assert not any(m.get_type() == "OBSTACLE_DISTANCE" for m in out)
    ap.set_lidar(True)
    assert any(m.get_type() == "OBSTACLE_DISTANCE" for m in run(ap, 0.2))


# ------------------------------------------------------------------- sensors


WALL_AHEAD = {"obstacles": [{"wall": [[4, -20], [4, 20]]}]}
SENSORS = {"rangefinders": [{"orientation": k, "max_range_m": 7.0} for k in range(8)]}


def sensor_messages(ap: Autopilot) -> tuple[Any, dict[int, int]]:
    ask(ap, 10.0, M.MAVLINK_MSG_ID_DISTANCE_SENSOR)  # EXTRA3's 1 Hz until asked
    out = run(ap, 0.1)
    od = [m for m in out if m.get_type() == "OBSTACLE_DISTANCE"][-1]
    ds = {m.orientation: m.current_distance for m in out if m.get_type() == "DISTANCE_SENSOR"}
    return od, ds


def test_wall_ahead_and_on_the_right() -> None:
    world = {"obstacles": [{"wall": [[4, -20], [4, 20]]}, {"wall": [[-20, 3], [20, 3]]}]}
    ap = Autopilot(
        scenario(world=world, sensors=SENSORS),
        ekf_origin_delay_s=0.0,
        lidar_frame=M.MAV_FRAME_BODY_FRD,  # a bridge that fills frame in (default: 0)
    )
    od, ds = sensor_messages(ap)
    assert od.frame == M.MAV_FRAME_BODY_FRD and od.increment == 5 and od.increment_f == 5.0
    assert od.distances[0] == 400 and ds[0] == 400
    assert od.distances[18] == 300 and ds[2] == 300  # right: yaw 90 clockwise
    assert od.distances[54] == od.max_distance + 1  # left: nothing seen
    assert ds[6] == 700 + 100  # out of range high: max + 1 m, as ArduPilot drivers
    assert ds[4] == 800


def test_after_turning_right_the_wall_is_on_the_left() -> None:
    ap = Autopilot(scenario(world=WALL_AHEAD, sensors=SENSORS), ekf_origin_delay_s=0.0)
    guided_armed(ap)
    run(ap, math.pi / 2 / 0.5, setpoint(0.0, 0.5))  # ~90 deg clockwise
    run(ap, 0.5, setpoint(0.0, 0.0))  # stop turning, let the motor lag settle
    turned = math.degrees(ap.vehicle.heading)
    od, ds = sensor_messages(ap)
    left = round((360.0 - turned) / 5.0) % 72
    assert od.distances[left] == pytest.approx(400, abs=8)
    assert 50 <= left <= 56  # the left quarter, sector 54 = 270 deg clockwise
    assert ds[6] == pytest.approx(400 / math.cos(math.radians(turned - 90.0)), abs=3)


def test_unused_sectors_and_fov() -> None:
    sensors = {
        "lidar": {"sectors": 36, "increment_deg": 10.0},
        "rangefinders": [{"orientation": 0, "fov_deg": 30.0}],
    }
    world = {"obstacles": [{"circle": {"center": [4.0, 0.8], "radius": 0.2}}]}
    ap = Autopilot(scenario(world=world, sensors=sensors), ekf_origin_delay_s=0.0)
    od, ds = sensor_messages(ap)
    assert od.distances[36:] == [0xFFFF] * 36
    assert od.increment == 10
    assert ds[0] < 400  # the pillar off the axis is inside the 30 deg cone


def test_noise_and_dropouts_are_seeded() -> None:
    sensors = {**SENSORS, "noise_std_m": 0.05, "dropout_prob": 0.3}

    def trace(seed: int) -> list[Any]:
        ap = Autopilot(
            scenario(world=WALL_AHEAD, sensors=sensors), seed=seed, ekf_origin_delay_s=0.0
        )
        ask(ap, 10.0, M.MAVLINK_MSG_ID_DISTANCE_SENSOR)
        out = run(ap, 3.0)
        return [m.current_distance for m in out if m.get_type() == "DISTANCE_SENSOR"]

    a, b, c = trace(1), trace(1), trace(2)
    assert a == b and a != c
    assert 0.5 * 240 < len(a) < 0.9 * 240  # 8 sensors x 30 messages, ~30% dropped


# --------------------------------------------------------- collision / truth


def test_collision_stops_and_is_recorded(tmp_path: Any) -> None:
    ap = Autopilot(scenario(world=WALL_AHEAD), ekf_origin_delay_s=0.0)
    guided_armed(ap)
    out = run(ap, 8.0, setpoint(1.0, 0.0))
    assert ap.collision is not None
    _t, north, _ = ap.collision
    assert north == pytest.approx(4.0 - 0.3, abs=0.02)  # footprint radius 0.3 m
    assert ap.vehicle.north == north and ap.vehicle.speed == 0.0
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT" and "Collision" in m.text]
    assert len(texts) == 1
    rows = ap.truth
    assert rows[-1].collided and not rows[0].collided
    assert min(r.clearance for r in rows) == pytest.approx(0.3, abs=0.02)
    assert all(b.t - a.t <= 0.02 + 1e-9 for a, b in itertools.pairwise(rows))
    path = tmp_path / "truth.csv"
    ap.write_csv(str(path))
    lines = path.read_text().splitlines()
    assert lines[0].split(",") == list(TRUTH_FIELDS)
    assert len(lines) == len(rows) + 1
