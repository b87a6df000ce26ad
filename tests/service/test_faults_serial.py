"""Issue 8: the serial device disappears and reappears (a USB adapter unplugged and
plugged again) while the rover drives. The simulator and the service are joined by a
``SerialCable`` (two ptys, the service's reached through a symlink that is removed and
re-created). Real time: the service's reconnect back-off and timeouts run on its
monotonic clock, the vehicle's GUIDED timeout on the simulator's; both clocks are the
event loop's here (simulation time = loop time - the simulator's start).
"""

from __future__ import annotations

from pathlib import Path

from svc_harness import (
    EPS,
    SerialCable,
    ServiceRun,
    SimHarness,
    at_goal,
    config_from,
    run_async,
    scenario,
    service_config,
    wait_until,
    within,
)

from smz_rover.service.supervisor import Action
from smz_rover.sim.autopilot import GUIDED, GUIDED_TIMEOUT_S, HOLD, Autopilot

UNPLUGGED_S = 4.0  # longer than the vehicle's fixed 3 s GUIDED timeout
# Real time on a shared 2-core machine: a tick may run this late (asserted in ticks
# with this much slack, and the measured figure printed).
JITTER_S = 0.03


def _driving(ap: Autopilot) -> bool:
    return ap.mode == GUIDED and ap.armed and ap.vehicle.speed > 1.0


def test_serial_device_disappears_and_reappears(tmp_path: Path) -> None:
    """Unplug for 4 s while driving: the service sees its port hang up at once and
    stops (zero setpoints, which cannot leave: counted as dropped) from the first tick
    after pose_timeout; the vehicle gets nothing and its GUIDED timeout (3 s, fixed in
    Rover/mode_guided.cpp) stops it.
    The service reopens the re-created device by itself; the vehicle gets no motion
    setpoint before the service has a pose and a scan sent after the reopening; the
    rover then reaches the goal."""
    sc = scenario("box")
    period = 1.0 / sc.guidance.rate_hz
    cable = SerialCable(tmp_path / "ttyAutopilot")

    async def main() -> None:
        sim = SimHarness(sc, endpoint=f"serial:{cable.sim_device}:115200")
        ap = await sim.start()
        doc = service_config(sc, f"serial:{cable.path}:115200")
        cfg = config_from(doc, tmp_path)
        svc = ServiceRun(cfg, lockstep=False)
        service = svc.start()
        transport: list[tuple[float, bool]] = []  # (service time, up)
        on_state = service.on_transport_state

        def record(up: bool) -> None:
            transport.append((service.clock.now(), up))
            on_state(up)

        service.on_transport_state = record  # type: ignore[method-assign]

        t_unplug = await within(sim.when(_driving, lambda ap: cable.unplug()), 30.0, "driving")
        await wait_until(lambda: any(not up for _, up in transport), 5.0, "the hang-up seen")
        t_plug = await within(
            sim.at(t_unplug + UNPLUGGED_S, lambda ap: cable.plug()), 10.0, "the re-plug"
        )
        await wait_until(lambda: len(transport) >= 3, 10.0, "reopened")  # up, down, up
        await within(sim.when(lambda ap: ap.mode == HOLD), 60.0, "the end of the path")
        await sim.close()
        await svc.close()
        cable.close()

        assert ap.wall_started is not None
        loop_t0 = ap.wall_started  # simulation time = loop time - loop_t0 (speedup 1)

        def sim_t(service_t: float) -> float:
            return service_t - loop_t0

        assert [up for _, up in transport[:3]] == [True, False, True], transport
        t_down, t_up = sim_t(transport[1][0]), sim_t(transport[2][0])
        hangup_ms = (t_down - t_unplug) * 1e3
        assert 0.0 <= t_down - t_unplug <= JITTER_S + 0.05, hangup_ms

        # STOP from the first tick after pose_timeout; sent, and dropped: no device.
        last_pose = max(
            sim.last_sent_before(k, t_unplug + EPS) for k in ("LOCAL_POSITION_NED", "ATTITUDE")
        )
        t_detectable = last_pose + cfg.service.pose_timeout_s
        stop = svc.first_tick(
            t_unplug + loop_t0,
            lambda k: k.decision.action is Action.STOP and k.decision.reason == "pose stale",
        )
        assert stop is not None
        stop_ticks = (sim_t(stop.t) - t_detectable) / period
        assert 0.0 < stop_ticks <= 1.0 + JITTER_S / period, stop_ticks
        # (Until then the service still "drives" with data within their timeouts; nothing
        # of it can leave: the port is gone.)
        outage = [s for s in svc.sent if stop.t - EPS <= s[0] < t_up + loop_t0]
        assert outage and all(u == 0.0 and r == 0.0 for _, u, r, _ok in outage)
        assert all(not ok for t, _u, _r, ok in outage if sim_t(t) > t_down + EPS)
        assert [
            k
            for k in svc.ticks
            if stop.t <= k.t < t_up + loop_t0 and k.decision.action is Action.DRIVE
        ] == []

        # The vehicle: nothing between the hang-up and the reopening; GUID_TIMEOUT stop.
        assert [sp for sp in sim.setpoints if t_down + EPS < sp.t < t_up - EPS] == []
        last_rx = max(sp.t for sp in sim.setpoints if sp.t < t_up)
        w_max = sc.vehicle.wheel_speed_max_rad_s
        rest = [r for r in ap.truth if last_rx + GUIDED_TIMEOUT_S + 0.4 <= r.t <= t_up]
        assert rest and max(max(abs(r.w_left), abs(r.w_right)) for r in rest) < 0.02 * w_max

        # Reopened: no motion before a pose and a scan sent after the reopening (the
        # bridge may still carry a few ms of bytes sent just before: JITTER_S).
        after = [sp for sp in sim.setpoints if sp.t >= t_up - JITTER_S]
        first_motion = next(sp for sp in after if sp.motion)
        fresh = max(
            sim.first_sent_after(k, t_up - JITTER_S)
            for k in ("LOCAL_POSITION_NED", "ATTITUDE", "OBSTACLE_DISTANCE")
        )
        assert first_motion.t >= fresh - EPS
        assert service.link is not None and service.link.stats.reconnects >= 1
        assert service.reached
        clearance = at_goal(ap, sc)
        assert clearance >= sc.guidance.safety_margin_m
        print(
            f"\nFAULT serial: unplug {t_unplug:.3f}, hang-up seen +{hangup_ms:.1f} ms, "
            f"pose stale detectable {t_detectable:.3f}, stop tick +{stop_ticks:.2f} ticks, "
            f"re-plug {t_plug:.3f}, reopened {t_up:.3f} (+{t_up - t_plug:.3f} s: back-off), "
            f"first motion {first_motion.t:.3f} ({(first_motion.t - fresh) * 1e3:.0f} ms after "
            f"fresh data), min clearance {clearance:.3f} m"
        )

    try:
        run_async(main, 90.0)
    finally:
        cable.close()
