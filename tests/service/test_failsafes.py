"""Failsafes: stale pose, stale ranges, link loss and a restarted autopilot, SIGTERM.

Stale-data tests run in lockstep (exact ticks, fast); link loss needs the service's
own clock to keep running while the simulator is silent, so it runs in real time;
SIGTERM is about a process, so the service is one.
"""

from __future__ import annotations

import asyncio
import signal
from pathlib import Path

from svc_harness import (
    EPS,
    ServiceRun,
    SimHarness,
    config_from,
    distance_to_goal,
    free_udp_port,
    run_async,
    scenario,
    service_config,
    smz_rover_cmd,
    tail,
    wait_until,
    within,
    write_config,
)

from smz_rover.sim.autopilot import GUIDED, HOLD, Autopilot
from smz_rover.world.model import parse_scenario


def _driving(ap: Autopilot) -> bool:
    return ap.mode == GUIDED and ap.armed and ap.vehicle.speed > 1.0


def _max_wheel(ap: Autopilot, t0: float, t1: float) -> float:
    rows = [r for r in ap.truth if t0 <= r.t <= t1]
    assert rows
    return max(max(abs(r.w_left), abs(r.w_right)) for r in rows)


def _check_run_end(sim: SimHarness, svc: ServiceRun) -> None:
    """The rover reached the goal, never closer than B_S to an obstacle, wheels in limits."""
    ap = sim.ap
    assert ap is not None and svc.service is not None
    sc = sim.sc
    assert ap.collision is None, f"collision {ap.collision}"
    assert svc.service.reached
    v = ap.vehicle
    assert distance_to_goal(sc, v.north, v.east) <= sc.guidance.goal_tolerance_m + 0.2
    assert min(r.clearance for r in ap.truth) >= sc.guidance.safety_margin_m
    w_max = sc.vehicle.wheel_speed_max_rad_s
    assert max(max(abs(r.w_left), abs(r.w_right)) for r in ap.truth) <= w_max + 1e-9


def _stale_data_run(tmp_path: Path, cut: str) -> None:
    """Cut one data stream for 1 s while the rover drives the box scenario, then restore it.

    While it is missing for longer than its timeout, every setpoint is zero from the
    next tick on (and the rover stops); once it is back, driving resumes within a few
    ticks and the run still ends at the goal with clearance >= B_S.
    """
    sc = scenario("box")
    rate = sc.guidance.rate_hz
    period = 1.0 / rate

    async def main() -> None:
        sim = SimHarness(sc, lockstep_period_s=period)
        await sim.start()
        doc = service_config(sc, f"udpout:127.0.0.1:{sim.port}")
        cfg = config_from(doc, tmp_path)
        svc = ServiceRun(cfg, lockstep=True)
        svc.start()

        if cut == "pose":
            timeout = cfg.service.pose_timeout_s
            kinds: tuple[str, ...] = ("LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT")

            # The EKF gives no pose (global position alone would still be one): the
            # streams stay as asked, so asking for them again cannot end the outage.
            def off(ap: Autopilot) -> None:
                ap.pose_off = True

            def on(ap: Autopilot) -> None:
                ap.pose_off = False
        else:
            timeout = cfg.service.range_timeout_s
            kinds = ("OBSTACLE_DISTANCE",)

            def off(ap: Autopilot) -> None:
                ap.set_lidar(False)  # the lidar bridge component dies

            def on(ap: Autopilot) -> None:
                ap.set_lidar(True)

        t_off = await within(sim.when(_driving, off), 30.0, "the rover driving")
        t_on = await within(sim.at(t_off + 1.0, on), 30.0, "1 s of outage")
        await within(sim.when(lambda ap: ap.mode == HOLD), 60.0, "the end of the path")
        ap = sim.ap
        assert ap is not None
        await sim.close()
        await svc.close()

        last = max(sim.last_sent_before(k, t_on) for k in kinds)
        assert last <= t_off + EPS
        # The service's age test is "older than the timeout": the first tick after
        # last + timeout stops, i.e. within one period of it being exceeded.
        t_stop = last + timeout + period
        outage = [sp for sp in sim.setpoints if t_stop + EPS < sp.t < t_on - EPS]
        assert len(outage) >= round((t_on - t_stop) * rate) - 1, "stop setpoints not sent"
        moving = [sp for sp in outage if sp.motion]
        assert moving == [], f"motion setpoints with {cut} stale: {moving[:3]}"
        reasons = {k.decision.reason for k in svc.ticks if t_stop + EPS < k.t < t_on - EPS}
        assert reasons == {"pose stale" if cut == "pose" else "range stale: lidar"}
        assert _max_wheel(ap, t_stop + 0.3, t_on) < 0.02 * sc.vehicle.wheel_speed_max_rad_s
        # Resumes: a motion setpoint within a few ticks of the data being back.
        resumed = next((sp for sp in sim.setpoints if sp.t >= t_on - EPS and sp.motion), None)
        assert resumed is not None and resumed.t <= t_on + 3 * period + EPS
        _check_run_end(sim, svc)

    run_async(main, 90.0)


def test_pose_stream_stops_and_returns(tmp_path: Path) -> None:
    _stale_data_run(tmp_path, "pose")


def test_range_stream_stops_and_returns(tmp_path: Path) -> None:
    _stale_data_run(tmp_path, "lidar")


SHORT = {
    "name": "short",
    "start": {"north": 0.0, "east": 0.0, "heading_deg": 90},
    "path": {"waypoints": [[0, 0], [0, 5]]},
    "timeout_s": 30,
}


def test_link_loss_stops_and_restarted_simulator_recovers(tmp_path: Path) -> None:
    """The vehicle's downlink dies while driving: the rover gets zero setpoints from one
    tick after the pose timeout, and the service declares the link lost. A new simulator
    (fresh boot: MANUAL, disarmed) then appears on the same endpoint: the service sees a
    restarted autopilot, sets it up again (streams, arm_at_start, engage: auto) and
    drives the path to its end. Real time: the service's clock must run while the
    simulator is silent."""
    sc = parse_scenario(SHORT)
    port = free_udp_port()
    endpoint = f"udpout:127.0.0.1:{port}"

    async def main() -> None:
        doc = service_config(sc, f"udpin:127.0.0.1:{port}", service={"link_timeout_s": 1.5})
        cfg = config_from(doc, tmp_path)
        svc = ServiceRun(cfg, lockstep=False)
        service = svc.start()
        sim1 = SimHarness(sc, endpoint=endpoint)
        await sim1.start()

        def mute(ap: Autopilot) -> None:
            sim1.muted = True

        t_mute = await within(sim1.when(_driving, mute), 15.0, "the rover driving")
        period = 1.0 / cfg.guidance.rate_hz
        # Real time: allow the scheduling jitter of one more tick.
        t_stop = t_mute + cfg.service.pose_timeout_s + 2 * period
        stopped = sim1.when(lambda ap: ap.now > t_stop + 0.5)
        await within(stopped, 5.0, "0.5 s of zero setpoints")
        ap1 = sim1.ap
        assert ap1 is not None
        late = [sp for sp in sim1.setpoints if sp.t > t_stop and sp.motion]
        assert late == [], f"motion setpoints after the link died: {late[:3]}"
        assert [sp for sp in sim1.setpoints if sp.t > t_stop], "no stop setpoint sent"
        assert ap1.vehicle.speed < 0.05
        await wait_until(
            lambda: not service.ap.up and svc.ticks[-1].decision.reason == "autopilot link down",
            5.0,
            "the service declaring link loss",
        )
        await sim1.close()

        sim2 = SimHarness(sc, endpoint=endpoint)
        ap2 = await sim2.start()
        await within(
            sim2.when(lambda ap: ap.mode == HOLD and ap.armed), 20.0, "the second run's end"
        )
        await sim2.close()
        await svc.close()
        assert service.ap.up
        assert any(sp.motion for sp in sim2.setpoints)
        bad = [sp for sp in sim2.setpoints if not (sp.mode == GUIDED and sp.armed)]
        # Only stops may reach a vehicle that is not GUIDED: the one sent when the new
        # boot is seen (the restarted simulator's time starts again), and those of the
        # last ticks before the service hears the HOLD it asked for at the end.
        assert all(not sp.motion for sp in bad), bad[:3]
        assert all(sp.mode == HOLD for sp in bad if sp.t > 1.0), bad[:3]
        v = ap2.vehicle
        assert distance_to_goal(sc, v.north, v.east) <= sc.guidance.goal_tolerance_m + 0.2
        assert service.counters.stops > 0

    run_async(main, 60.0)


def test_sigterm_stops_the_rover_and_exits_zero(tmp_path: Path) -> None:
    """SIGTERM to a driving service process: the last setpoint the vehicle receives is a
    zero one, sent after the signal; the process exits with code 0 within 1 s."""
    sc = scenario("box")
    port = free_udp_port()
    cfg_path = write_config(
        service_config(sc, f"udpin:127.0.0.1:{port}"), tmp_path / "service.yaml"
    )
    log = tmp_path / "service.log"

    async def main() -> None:
        with log.open("wb") as out:
            proc = await asyncio.create_subprocess_exec(
                *smz_rover_cmd("run", "--config", str(cfg_path)), stdout=out, stderr=out
            )
        sim = SimHarness(sc, endpoint=f"udpout:127.0.0.1:{port}")
        try:
            await sim.start()
            t_sig_f = sim.when(_driving, lambda ap: proc.send_signal(signal.SIGTERM))
            t_sig = await within(t_sig_f, 20.0, "the rover driving")
            rc = await within(proc.wait(), 1.0, "the service exiting within 1 s of SIGTERM")
            assert rc == 0, tail(log)
            # The final datagram may still sit in the socket: wait for the simulator to
            # read it, then give it half a second more to show nothing follows.
            await wait_until(
                lambda: (
                    bool(sim.setpoints)
                    and sim.setpoints[-1].t >= t_sig
                    and not sim.setpoints[-1].motion
                ),
                2.0,
                "the stop setpoint at the vehicle",
            )
            n = len(sim.setpoints)
            await within(sim.at(sim.setpoints[-1].t + 0.5, lambda ap: None), 5.0, "0.5 s more")
            ap = sim.ap
            assert ap is not None
            await sim.close()
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
        assert len(sim.setpoints) == n, "setpoints after the stop"
        last = sim.setpoints[-1]
        assert not last.motion and last.t >= t_sig
        assert ap.vehicle.speed < 0.05, "the rover did not stop"

    run_async(main, 60.0)
