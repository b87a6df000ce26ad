"""Engagement: the service drives only a GUIDED, armed rover, and lets the operator take it back.

In-process, in lockstep over UDP loopback: the simulator is the master of time, so
"one tick" is exact and a run takes a fraction of its simulated time.
"""

from __future__ import annotations

from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from svc_harness import (
    EPS,
    ServiceRun,
    SimHarness,
    config_from,
    operator_arm,
    operator_mode,
    run_async,
    scenario,
    service_config,
    within,
)

from smz_rover.service.supervisor import Action
from smz_rover.sim.autopilot import GUIDED, HOLD, MANUAL

SERVICE_COMPONENT = 191


def test_engage_wait_sends_nothing_until_guided_and_armed(tmp_path: Path) -> None:
    """engage: wait: no SET_POSITION_TARGET_LOCAL_NED reaches the vehicle while it is MANUAL,
    nor while it is GUIDED but disarmed; the service never changes mode or arms by itself;
    once the operator has done both, setpoints flow and the rover drives."""
    sc = scenario("box")
    period = 1.0 / sc.guidance.rate_hz

    async def main() -> None:
        sim = SimHarness(sc, lockstep_period_s=period)
        await sim.start()
        doc = service_config(
            sc,
            f"udpout:127.0.0.1:{sim.port}",
            service={"engage": "wait", "arm_at_start": False},
        )
        svc = ServiceRun(config_from(doc, tmp_path), lockstep=True)
        svc.start()
        t_guided = sim.at(3.0, lambda ap: operator_mode(ap, GUIDED))
        t_armed = sim.at(5.0, lambda ap: operator_arm(ap))
        end = sim.at(8.0, lambda ap: None)
        await within(end, 30.0, "8 s of simulated time")
        ap = sim.ap
        assert ap is not None
        moved = ap.vehicle.east
        await sim.close()  # first: a lockstep simulator would wait for the service's reply
        await svc.close()

        tg, ta = t_guided.result(), t_armed.result()
        assert sim.setpoints, "no setpoint at all once GUIDED and armed"
        first = sim.setpoints[0]
        # Nothing before both; the first one within a heartbeat period (how the service
        # learns of the arming) plus one tick.
        assert first.t >= ta - EPS, f"setpoint at t={first.t:.3f} s before arming at {ta:.3f} s"
        assert all(sp.mode == GUIDED and sp.armed for sp in sim.setpoints)
        assert first.t <= ta + 1.0 + period + EPS
        # The service left mode and arming to the operator.
        ours = [(t, c) for t, comp, c in sim.commands if comp == SERVICE_COMPONENT]
        assert not [c for _, c in ours if c == mavlink.MAV_CMD_DO_SET_MODE]
        assert not [c for _, c in ours if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
        modes_before = {row.mode for row in ap.truth if row.t < tg - EPS}
        assert modes_before == {"MANUAL"}
        # And it drives once engaged.
        assert moved > 2.0, f"rover moved only {moved:.2f} m east after engagement"
        idle_reasons = {k.decision.reason for k in svc.ticks if k.t < ta - EPS}
        assert idle_reasons <= {"not in GUIDED", "disarmed", "autopilot link down"}
        assert any(k.decision.action is Action.DRIVE for k in svc.ticks)

    run_async(main, 60.0)


def test_operator_hold_stops_within_one_tick(tmp_path: Path) -> None:
    """The operator switches a driving rover to HOLD: at the first tick after the HEARTBEAT
    that says HOLD the service goes idle and sends nothing more; the vehicle stops; and
    engage: auto does not take GUIDED back from the operator."""
    sc = scenario("box")
    period = 1.0 / sc.guidance.rate_hz

    async def main() -> None:
        sim = SimHarness(sc, lockstep_period_s=period)
        await sim.start()
        doc = service_config(sc, f"udpout:127.0.0.1:{sim.port}")
        svc = ServiceRun(config_from(doc, tmp_path), lockstep=True)
        svc.start()
        t_hold_f = sim.when(
            lambda ap: ap.mode == GUIDED and ap.vehicle.speed > 1.0,
            lambda ap: operator_mode(ap, HOLD),
        )
        t_hold = await within(t_hold_f, 30.0, "the rover driving in GUIDED")
        await within(sim.at(t_hold + 4.0, lambda ap: None), 30.0, "4 s after HOLD")
        ap = sim.ap
        assert ap is not None
        await sim.close()  # first: a lockstep simulator would wait for the service's reply
        await svc.close()

        assert sim.hold_heartbeat_t is not None
        seen = svc.first_tick(sim.hold_heartbeat_t, lambda k: k.decision.action is Action.IDLE)
        assert seen is not None, "the service never went idle after HOLD"
        assert seen.decision.reason == "not in GUIDED"
        assert seen.t <= sim.hold_heartbeat_t + period + EPS, (
            f"idle at t={seen.t:.3f} s, HOLD heartbeat at {sim.hold_heartbeat_t:.3f} s"
        )
        late = [sp for sp in sim.setpoints if sp.t >= seen.t - EPS]
        assert late == [], f"setpoints after the service saw HOLD: {late[:3]}"
        # The vehicle stopped (HOLD stops it at once; the wheels lag by a few tau).
        w_max = sc.vehicle.wheel_speed_max_rad_s
        after = [row for row in ap.truth if row.t > t_hold + 0.5]
        assert after and max(max(abs(r.w_left), abs(r.w_right)) for r in after) < 0.01 * w_max
        assert ap.mode == HOLD, "the service took the rover back from the operator"
        assert ap.mode != MANUAL

    run_async(main, 60.0)
