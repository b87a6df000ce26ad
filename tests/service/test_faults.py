"""Issue 8 faults, injected by the simulator's fault schedule (``smz_rover.sim.faults``),
against the service over loopback UDP: an autopilot reboot, the lidar going away and
coming back, a 5 s link drop.

These run in lockstep: the simulator owns time, so "one tick" is exact and a loaded
machine cannot blur it. A link drop keeps the simulator's TIMESYNC clock running (it is
the simulation's clock, not traffic of the modelled link), so the service's timeouts
still see time pass while nothing else gets through.

Each test checks both sides: what the vehicle actually received (``SimHarness``: only
what a cut link did not lose, stamped with simulation time) and what the service
decided and sent (``ServiceRun``: every tick's decision, every setpoint it handed to its
link). "Detectable" is the first instant at which the service's own rule can see the
fault (a message of the new boot has arrived; the last message of a stream is older
than its timeout); the stop must follow within one guidance tick. The measured figures
are printed (``pytest -s``) for RELIABILITY.md.
"""

from __future__ import annotations

import math
from pathlib import Path

from svc_harness import (
    EPS,
    ServiceRun,
    SimHarness,
    Tick,
    at_goal,
    config_from,
    operator_arm,
    operator_mode,
    run_async,
    scenario,
    service_config,
    within,
)

from smz_rover.service.streams import ask_rate, interval_us
from smz_rover.service.supervisor import Action
from smz_rover.sim.autopilot import GUIDED, GUIDED_TIMEOUT_S, HOLD, Autopilot
from smz_rover.sim.faults import parse_fault
from smz_rover.world.model import Scenario

MOTOR_SETTLE_S = 0.4  # several motor time constants (0.05 s) and the deceleration


def _max_wheel(ap: Autopilot, t0: float, t1: float) -> float:
    rows = [r for r in ap.truth if t0 <= r.t <= t1]
    assert rows, f"no truth rows in [{t0}, {t1}]"
    return max(max(abs(r.w_left), abs(r.w_right)) for r in rows)


def _first(svc: ServiceRun, after: float, action: Action, reason: str | None = None) -> Tick:
    tick = svc.first_tick(
        after,
        lambda k: k.decision.action is action and (reason is None or k.decision.reason == reason),
    )
    assert tick is not None, f"no {action.value} ({reason}) tick after t={after:.3f}"
    return tick


def _ticks(t_detectable: float, t_stop: float, period: float) -> float:
    return (t_stop - t_detectable) / period


def _check_end(sim: SimHarness, svc: ServiceRun) -> float:
    """The run ended at the goal, never nearer than B_S to an obstacle (truth); returns
    the minimum clearance."""
    ap = sim.ap
    assert ap is not None and svc.service is not None
    assert svc.service.reached
    clearance = at_goal(ap, sim.sc)
    assert clearance >= sim.sc.guidance.safety_margin_m
    return clearance


async def _drive_to_end(
    sim: SimHarness, sc: Scenario, tmp_path: Path
) -> tuple[Autopilot, ServiceRun]:
    """Start the faulted simulator and the service in lockstep; run to the path's end."""
    await sim.start()
    cfg = config_from(service_config(sc, f"udpout:127.0.0.1:{sim.port}"), tmp_path)
    svc = ServiceRun(cfg, lockstep=True)
    svc.start()
    await within(sim.when(lambda ap: ap.mode == HOLD), 90.0, "the end of the path")
    ap = sim.ap
    assert ap is not None
    await sim.close()
    await svc.close()
    return ap, svc


def _report(name: str, **figures: float | str) -> None:
    text = ", ".join(
        f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in figures.items()
    )
    print(f"\nFAULT {name}: {text}")


def test_autopilot_reboot_idles_at_once_and_drives_only_when_engaged_again(
    tmp_path: Path,
) -> None:
    """The autopilot reboots while the rover drives (time_boot_ms restarts, MANUAL,
    disarmed, default streams). The service goes idle at the first tick after the first
    message of the new boot, sends nothing at all while the operator has not engaged
    again (``engage: wait``), asks for its streams again, and drives once the operator
    has selected GUIDED and armed, with the pose and ranges of the new boot."""
    sc = scenario("box")
    period = 1.0 / sc.guidance.rate_hz
    reengage_after_s = 1.5

    async def main() -> None:
        sim = SimHarness(sc, lockstep_period_s=period, faults=[parse_fault("reboot@moving+1")])
        await sim.start()
        doc = service_config(
            sc, f"udpout:127.0.0.1:{sim.port}", service={"engage": "wait", "arm_at_start": False}
        )
        cfg = config_from(doc, tmp_path)
        svc = ServiceRun(cfg, lockstep=True)
        svc.start()

        def engage(ap: Autopilot) -> None:  # what the operator does on the ground station
            operator_mode(ap, GUIDED)
            operator_arm(ap)

        # The operator can engage once the EKF has an origin (ArduPilot refuses GUIDED
        # and arming before), after the boot and again after the reboot.
        await within(sim.when(lambda ap: ap.has_origin, engage), 30.0, "the first engagement")
        sched = sim.schedule

        def rebooted_a_while_ago(ap: Autopilot) -> bool:
            t = sched.started("reboot")
            return t is not None and ap.now >= t + reengage_after_s and ap.has_origin

        t_engage = await within(sim.when(rebooted_a_while_ago, engage), 60.0, "the reboot")
        t_reboot = sched.started("reboot")
        assert t_reboot is not None
        await within(sim.when(lambda ap: ap.now > t_engage and ap.mode == HOLD), 60.0, "the end")
        ap = sim.ap
        assert ap is not None
        await sim.close()
        await svc.close()
        service = svc.service
        assert service is not None

        # The new boot is visible in the first messages it sends, at t_reboot (no
        # LOCAL_POSITION_NED before its EKF has an origin again: ATTITUDE carries it).
        assert sim.first_sent_after("HEARTBEAT", t_reboot) <= t_reboot + EPS
        assert sim.first_sent_after("ATTITUDE", t_reboot) <= t_reboot + EPS
        drive_before = [k for k in svc.ticks if k.t < t_reboot - EPS][-1]
        assert drive_before.decision.action is Action.DRIVE, "not driving when rebooted"
        idle = _first(svc, t_reboot - EPS, Action.IDLE)
        first_after = svc.first_tick(t_reboot - EPS, lambda k: True)
        assert first_after is idle, f"first tick after the reboot: {first_after}"
        ticks = _ticks(t_reboot, idle.t, period)
        assert 0.0 <= ticks <= 1.0 + EPS

        # Until the operator engages, nothing but the one stop sent when the reboot is
        # seen (what keeps a spoofed boot time from letting the rover coast on).
        quiet = [sp for sp in sim.setpoints if t_reboot - EPS <= sp.t < t_engage - EPS]
        assert len(quiet) <= 1 and all(sp.u == 0.0 and sp.yaw_rate == 0.0 for sp in quiet), quiet
        assert [s for s in svc.sent if t_reboot - EPS <= s[0] < t_engage - EPS] == []
        assert {k.decision.action for k in svc.ticks if idle.t <= k.t < t_engage} == {Action.IDLE}
        # The vehicle itself stopped (disarmed): truth wheel speeds.
        w_max = sc.vehicle.wheel_speed_max_rad_s
        assert _max_wheel(ap, t_reboot + MOTOR_SETTLE_S, t_engage) < 0.02 * w_max

        # Session set-up again: the pose streams at their rate, asked after the reboot.
        pose_us = interval_us(
            ask_rate(
                cfg.guidance.rate_hz,
                cfg.service.pose_timeout_s,
                cfg.autopilot.stream_rate_max_hz,
            )
        )
        pose_ids = {
            msg_id
            for t, msg_id, us in sim.intervals
            if t >= t_reboot - EPS and math.isclose(us, pose_us)
        }
        assert {32, 30} <= pose_ids, sim.intervals  # LOCAL_POSITION_NED, ATTITUDE
        assert any("autopilot restarted" in text for t, text in sim.texts if t >= t_reboot - EPS)
        interval = ap.interval_of(32)
        assert interval is not None and math.isclose(interval, pose_us * 1e-6)

        # Drives again only in GUIDED + armed, after the operator, with fresh data.
        moving = [sp for sp in sim.setpoints if sp.t >= t_reboot - EPS and sp.motion]
        assert moving, "never drove again"
        first_motion = moving[0]
        assert first_motion.t >= t_engage - EPS
        assert all(sp.mode == GUIDED and sp.armed for sp in moving if sp.t < ap.now - 1.0)
        for kind, timeout in (
            ("LOCAL_POSITION_NED", cfg.service.pose_timeout_s),
            ("ATTITUDE", cfg.service.pose_timeout_s),
            ("OBSTACLE_DISTANCE", cfg.service.range_timeout_s),
        ):
            assert sim.last_sent_before(kind, first_motion.t + EPS) >= first_motion.t - timeout
        assert ap.mode == HOLD
        clearance = _check_end(sim, svc)
        _report(
            "reboot",
            t_reboot=t_reboot,
            detect_to_idle_ticks=ticks,
            reengaged=t_engage,
            resume_after_engage_s=first_motion.t - t_engage,
            min_clearance_m=clearance,
        )

    run_async(main, 120.0)


def test_lidar_stops_and_comes_back(tmp_path: Path) -> None:
    """The lidar bridge component dies for 1.5 s while the rover drives towards the box:
    zero setpoints from the first tick after range_timeout, not one motion setpoint while
    the scan is stale, and driving resumes with the first fresh scan."""
    sc = scenario("box")
    period = 1.0 / sc.guidance.rate_hz

    async def main() -> None:
        sim = SimHarness(
            sc, lockstep_period_s=period, faults=[parse_fault("lidar_off@moving+1:1.5")]
        )
        ap, svc = await _drive_to_end(sim, sc, tmp_path)
        cfg = svc.cfg
        t_off, t_on = sim.schedule.started("lidar_off"), sim.schedule.ended("lidar_off")
        assert t_off is not None and t_on is not None

        last_scan = sim.last_sent_before("OBSTACLE_DISTANCE", t_off + EPS)
        assert sim.sent_between("OBSTACLE_DISTANCE", t_off + EPS, t_on - EPS) == []
        t_detectable = last_scan + cfg.service.range_timeout_s
        stop = _first(svc, t_off, Action.STOP, "range stale: lidar")
        ticks = _ticks(t_detectable, stop.t, period)
        assert 0.0 < ticks <= 1.0 + EPS
        assert [
            k for k in svc.ticks if t_off <= k.t < stop.t and k.decision.action is not Action.DRIVE
        ] == []

        first_scan = sim.first_sent_after("OBSTACLE_DISTANCE", t_on)
        stale = [sp for sp in sim.setpoints if stop.t - EPS <= sp.t < first_scan - EPS]
        assert stale, "no stop setpoints while the lidar was stale"
        assert [sp for sp in stale if sp.motion] == [], "motion while the lidar was stale"
        assert len(stale) >= round((first_scan - stop.t) / period) - 1  # one every tick
        w_max = sc.vehicle.wheel_speed_max_rad_s
        assert _max_wheel(ap, stop.t + MOTOR_SETTLE_S, first_scan) < 0.02 * w_max

        resumed = next(sp for sp in sim.setpoints if sp.t >= first_scan - EPS and sp.motion)
        assert resumed.t <= first_scan + period + EPS, "did not resume with the fresh scan"
        clearance = _check_end(sim, svc)
        _report(
            "lidar_off",
            t_off=t_off,
            t_on=t_on,
            detectable=t_detectable,
            detect_to_stop_ticks=ticks,
            first_scan_to_motion_ticks=(resumed.t - first_scan) / period,
            min_clearance_m=clearance,
        )

    run_async(main, 120.0)


def test_link_drops_for_5_s(tmp_path: Path) -> None:
    """The link is cut both ways for 5 s while the rover drives. The service stops the
    rover from the first tick after pose_timeout (its setpoints are sent, and lost), sends
    one more zero setpoint when link_timeout declares the link lost, then nothing; the
    vehicle's own GUIDED timeout (3 s, fixed in Rover/mode_guided.cpp) stops it. After
    the link returns, the vehicle gets no motion setpoint before the service has a
    heartbeat, a pose and a scan sent after the return; then it drives to the goal."""
    sc = scenario("box")
    period = 1.0 / sc.guidance.rate_hz

    async def main() -> None:
        sim = SimHarness(
            sc,
            lockstep_period_s=period,
            faults=[parse_fault("link_drop@moving+1:5")],
        )
        ap, svc = await _drive_to_end(sim, sc, tmp_path)
        cfg = svc.cfg
        t_cut, t_back = sim.schedule.started("link_drop"), sim.schedule.ended("link_drop")
        assert t_cut is not None and t_back is not None
        assert ap.link.cut_rx > 0 and ap.link.cut_tx > 0

        # Pose stale: STOP within a tick (sent by the service, lost on the way).
        last_pose = max(
            sim.last_sent_before(k, t_cut + EPS) for k in ("LOCAL_POSITION_NED", "ATTITUDE")
        )
        t_pose_detectable = last_pose + cfg.service.pose_timeout_s
        stop = _first(svc, t_cut, Action.STOP, "pose stale")
        stop_ticks = _ticks(t_pose_detectable, stop.t, period)
        assert 0.0 < stop_ticks <= 1.0 + EPS
        # Link lost: IDLE within a tick of link_timeout, with one last zero setpoint.
        # The service stamps a HEARTBEAT with its clock on arrival; in lockstep that
        # clock is the last TIMESYNC's time, up to a tick before the simulator's.
        idle = _first(svc, t_cut, Action.IDLE, "autopilot link down")
        last_hb = sim.last_sent_before("HEARTBEAT", t_cut + EPS)
        assert last_hb - period - EPS <= idle.heartbeat_t <= last_hb + EPS
        t_link_detectable = idle.heartbeat_t + cfg.service.link_timeout_s
        idle_ticks = _ticks(t_link_detectable, idle.t, period)
        assert 0.0 < idle_ticks <= 1.0 + EPS
        during = [s for s in svc.sent if stop.t - EPS <= s[0] <= idle.t + EPS]
        assert during and all(u == 0.0 and r == 0.0 for _, u, r, _ok in during)
        assert len(during) >= round((idle.t - stop.t) / period)  # every tick, plus the last
        assert abs(during[-1][0] - idle.t) < EPS, "no final stop when the link was declared lost"
        assert [s for s in svc.sent if idle.t + EPS < s[0] < t_back - EPS] == []

        # The vehicle: nothing received during the cut; its GUIDED timeout stopped it.
        last_rx = max(sp.t for sp in sim.setpoints if sp.t < t_back)
        assert last_rx <= t_cut + EPS
        t_guid_stop = last_rx + GUIDED_TIMEOUT_S
        w_max = sc.vehicle.wheel_speed_max_rad_s
        assert _max_wheel(ap, t_guid_stop + MOTOR_SETTLE_S, t_back) < 0.02 * w_max

        # After the return: zero setpoints until heartbeat + pose + scan of after the return.
        after = [sp for sp in sim.setpoints if sp.t >= t_back - EPS]
        first_motion = next(sp for sp in after if sp.motion)
        fresh = max(
            sim.first_sent_after(k, t_back)
            for k in ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "OBSTACLE_DISTANCE")
        )
        assert first_motion.t >= fresh - EPS
        assert all(not sp.motion for sp in after if sp.t < first_motion.t)
        clearance = _check_end(sim, svc)
        _report(
            "link_drop",
            t_cut=t_cut,
            t_back=t_back,
            pose_detect_to_stop_ticks=stop_ticks,
            link_detect_to_idle_ticks=idle_ticks,
            stops_sent_while_cut=float(len(during)),
            fresh_data_to_motion_ticks=(first_motion.t - fresh) / period,
            zero_setpoints_received_after_return=float(
                len([sp for sp in after if sp.t < first_motion.t])
            ),
            min_clearance_m=clearance,
        )

    run_async(main, 120.0)
