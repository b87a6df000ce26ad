"""The fleet channel fails closed: with ``fleet.enabled``, a service that loses sight of
the other rovers (their states stop arriving, or the telemetry never opens) stops.

The service runs the box scenario in lockstep against the simulator; its telemetry is
a stand-in whose ``neighbours()`` is one other rover parked far away (beyond
``fleet.range_m``, so it never changes the path), its state re-stamped every tick
(the fleet clock in lockstep is simulation time) until the test makes it go silent.

Break and fail (throw-away patches of ``supervisor.decide``, observed):
- the fleet-silence rule removed: the tick at 2.55 s, 0.55 s into the silence, still
  drives ('' instead of "fleet silent"), and so do all after it;
- silence judged against 2 x max_age_s: the same tick still drives (a late stop);
- the channel-down rule removed: the ticks' reasons are {''}, the rover drives with a
  telemetry that never started;
- "no neighbour heard yet" counted as silence: the fleet of one never drives (timed
  out waiting for the end of the path);
- "fleet silent" not a failsafe (``is_failsafe`` as for the end of path): with
  ``failsafe_hold`` no HOLD ("timed out after 30.0 s waiting for HOLD").
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from svc_harness import (
    EPS,
    ServiceRun,
    SimHarness,
    config_from,
    run_async,
    scenario,
    service_config,
    within,
)

from smz_rover.service.supervisor import REASON_FLEET_DOWN, REASON_FLEET_SILENT, Action
from smz_rover.sim.autopilot import GUIDED, HOLD, Autopilot

MAX_AGE_S = 0.5


class FakeFleetTelemetry:
    """daemon.Telemetry with one neighbour; records the events the service sends."""

    def __init__(self, starts: bool = True) -> None:
        self.starts = starts
        self.stamp: float | None = None  # the neighbour's last state (None: never heard)
        self.silent = False
        self.events: list[tuple[str, str]] = []

    def start(self) -> bool:
        return self.starts

    def offer_state(self, state: dict[str, Any]) -> None:
        if not self.silent:
            self.stamp = float(state["stamp"])  # the neighbour publishes as we tick

    def offer_ranges(self, points_ne: Any) -> None:
        pass

    def publish_path(self, polyline_ne: list[tuple[float, float]], closed: bool) -> None:
        pass

    def event(self, kind: str, text: str, **fields: Any) -> None:
        self.events.append((kind, text))

    def set_status_provider(self, fn: Any) -> None:
        pass

    def neighbours(self) -> list[dict[str, Any]]:
        if self.stamp is None:
            return []
        state = {"north": 60.0, "east": 60.0, "v_ne": [0.0, 0.0], "footprint_m": 0.3}
        return [{**state, "stamp": self.stamp, "origin": None, "vehicle_id": "far"}]

    def close(self) -> None:
        pass


def _config(sc: Any, port: int | None, tmp_path: Path) -> Any:
    doc = service_config(sc, f"udpout:127.0.0.1:{port}")
    doc["telemetry"] = {"enabled": True, "listen": ["tcp/127.0.0.1:0"], "scouting": False}
    doc["fleet"] = {"enabled": True, "max_age_s": MAX_AGE_S, "range_m": 10.0}
    return config_from(doc, tmp_path)


def _driving(ap: Autopilot) -> bool:
    return ap.mode == GUIDED and ap.armed and ap.vehicle.speed > 1.0


def test_a_silent_fleet_channel_stops_the_rover(tmp_path: Path) -> None:
    """The neighbour falls silent for 2 s while the rover drives: from the first tick
    at which its freshest state is older than max_age_s, every setpoint is zero (the
    decision says "fleet silent", one failsafe event); when its states come back the
    rover drives on and ends at the goal."""
    sc = scenario("box")
    period = 1.0 / sc.guidance.rate_hz

    async def main() -> None:
        sim = SimHarness(sc, lockstep_period_s=period)
        await sim.start()
        fake = FakeFleetTelemetry()
        svc = ServiceRun(_config(sc, sim.port, tmp_path), lockstep=True, telemetry=fake)
        svc.start()

        def mute(_ap: Autopilot) -> None:
            fake.silent = True

        def unmute(_ap: Autopilot) -> None:
            fake.silent = False

        t_off = await within(sim.when(_driving, mute), 30.0, "the rover driving")
        t_on = await within(sim.at(t_off + 2.0, unmute), 30.0, "2 s of silence")
        await within(sim.when(lambda ap: ap.mode == HOLD), 60.0, "the end of the path")
        ap = sim.ap
        assert ap is not None and svc.service is not None
        await sim.close()
        await svc.close()

        assert fake.stamp is not None
        last = max(k.t for k in svc.ticks if k.t <= t_off + EPS)  # the last state heard
        # Silent "longer than max_age_s": the first tick with an age above it stops.
        first_stop = next(k for k in svc.ticks if k.t > last + MAX_AGE_S + EPS)
        assert first_stop.decision.reason == REASON_FLEET_SILENT, first_stop
        before = [k for k in svc.ticks if t_off - EPS < k.t < first_stop.t - EPS]
        assert len(before) >= round(MAX_AGE_S / period) - 1
        assert all(k.decision.action is Action.DRIVE for k in before), "stopped too early"
        silence = [k for k in svc.ticks if first_stop.t - EPS < k.t < t_on - EPS]
        assert silence and {k.decision.reason for k in silence} == {REASON_FLEET_SILENT}
        assert all(k.decision.is_failsafe for k in silence)
        # What the vehicle got: zero setpoints only, from that tick until the states return.
        heard = [sp for sp in sim.setpoints if first_stop.t + EPS < sp.t < t_on - EPS]
        assert len(heard) >= len(silence) - 2
        moving = [sp for sp in heard if sp.motion]
        assert moving == [], moving[:3]
        # The vehicle's truth: commanded to zero from the tick after the stop (the
        # setpoint takes effect at the next physics step), wheels still once they settle.
        stopped = [r for r in ap.truth if first_stop.t + period < r.t < t_on - EPS]
        assert stopped and all(r.u == 0.0 and r.r == 0.0 for r in stopped), stopped[:2]
        settled = [r for r in stopped if r.t > first_stop.t + 1.0]
        assert settled and all(max(abs(r.w_left), abs(r.w_right)) < 0.05 for r in settled)
        assert ("failsafe", f"stop: {REASON_FLEET_SILENT}") in fake.events
        # Heard again: it drives on (the decision has no memory) and ends at the goal.
        after = [k for k in svc.ticks if k.t > t_on + 2 * period]
        assert any(k.decision.action is Action.DRIVE for k in after)
        assert svc.service.reached and ap.collision is None

    run_async(main, timeout=120.0)


def test_no_neighbour_heard_is_no_reason_to_stop(tmp_path: Path) -> None:
    """A fleet of one (nobody ever heard): the rover drives to the goal."""
    sc = scenario("box")
    period = 1.0 / sc.guidance.rate_hz

    async def main() -> None:
        sim = SimHarness(sc, lockstep_period_s=period)
        await sim.start()
        fake = FakeFleetTelemetry()
        fake.silent = True  # never heard
        svc = ServiceRun(_config(sc, sim.port, tmp_path), lockstep=True, telemetry=fake)
        svc.start()
        await within(sim.when(lambda ap: ap.mode == HOLD), 60.0, "the end of the path")
        await sim.close()
        await svc.close()
        assert svc.service is not None and svc.service.reached
        assert not any(k.decision.is_failsafe for k in svc.ticks)

    run_async(main, timeout=120.0)


def test_a_fleet_channel_that_never_opens_never_drives(tmp_path: Path) -> None:
    """fleet.enabled but the telemetry session did not open: blind to every other rover
    from the start, so it never sends a motion setpoint ("fleet channel down")."""
    sc = scenario("box")
    period = 1.0 / sc.guidance.rate_hz

    async def main() -> None:
        sim = SimHarness(sc, lockstep_period_s=period)
        await sim.start()
        fake = FakeFleetTelemetry(starts=False)
        svc = ServiceRun(_config(sc, sim.port, tmp_path), lockstep=True, telemetry=fake)
        svc.start()
        # 5 s beyond the EKF origin: before it the autopilot sends no pose (idle ticks).
        assert sim.ap is not None
        until = sim.ap.ekf_origin_delay_s + 5.0
        await within(sim.at(until, lambda _ap: None), 30.0, f"{until:g} s of simulated time")
        await sim.close()
        await svc.close()
        ours = [k for k in svc.ticks if k.decision.action is not Action.IDLE]
        assert len(ours) > 50
        assert {k.decision.reason for k in ours} == {REASON_FLEET_DOWN}
        assert sim.setpoints and not any(sp.motion for sp in sim.setpoints)
        assert all(math.isclose(r.u, 0.0, abs_tol=1e-9) for r in sim.ap.truth if sim.ap)

    run_async(main, timeout=120.0)


def test_a_silent_fleet_channel_holds_with_failsafe_hold(tmp_path: Path) -> None:
    """``service.failsafe_hold: true``: the fleet-silence stop also puts the vehicle in
    HOLD (the operator's decision to resume), and nothing moves it afterwards."""
    sc = scenario("box")
    period = 1.0 / sc.guidance.rate_hz

    async def main() -> None:
        sim = SimHarness(sc, lockstep_period_s=period)
        await sim.start()
        fake = FakeFleetTelemetry()
        cfg = _config(sc, sim.port, tmp_path)
        cfg = cfg.model_copy(
            update={"service": cfg.service.model_copy(update={"failsafe_hold": True})}
        )
        svc = ServiceRun(cfg, lockstep=True, telemetry=fake)
        svc.start()

        def mute(_ap: Autopilot) -> None:
            fake.silent = True

        t_off = await within(sim.when(_driving, mute), 30.0, "the rover driving")
        t_hold = await within(sim.when(lambda ap: ap.mode == HOLD), 30.0, "HOLD")
        await within(sim.at(t_hold + 2.0, lambda _ap: None), 30.0, "2 s in HOLD")
        ap = sim.ap
        assert ap is not None
        await sim.close()
        await svc.close()
        first_stop = next(k for k in svc.ticks if k.decision.reason == REASON_FLEET_SILENT)
        assert t_off + MAX_AGE_S < first_stop.t <= t_off + MAX_AGE_S + 2 * period + EPS
        assert first_stop.t <= t_hold <= first_stop.t + 2 * period + EPS
        assert not any(sp.motion for sp in sim.setpoints if sp.t > first_stop.t + EPS)
        assert ap.mode == HOLD and abs(ap.vehicle.speed) < 1e-3

    run_async(main, timeout=120.0)
