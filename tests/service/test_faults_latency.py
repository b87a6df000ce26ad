"""Issue 8: messages arrive late (``latency=200@0``: everything the vehicle sends leaves
200 ms late). Lockstep, so the latency is exact simulation time.

What the design does about it: r_S = Y_max + B_S + u_d T_lag budgets
``guidance.link_latency_s`` (10 ms by default) in T_lag. The service measures the link
latency (TIMESYNC round trips, a bound on how old what it receives is), adds it to the
ages its freshness checks use, and beyond the budget grows r_S by u_d x the excess
(and says so: STATUSTEXT, event). In lockstep the
service stamps a message with the last TIMESYNC's time, so the measured round trip is
up to one tick short (150..200 ms here).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
from svc_harness import (
    EPS,
    ServiceRun,
    SimHarness,
    at_goal,
    config_from,
    run_async,
    scenario,
    service_config,
    within,
)

from smz_rover.service.latency import LatencyMonitor
from smz_rover.service.supervisor import Action
from smz_rover.sim.autopilot import HOLD
from smz_rover.sim.faults import parse_fault

LATENCY_S = 0.2


async def _run(
    tmp_path: Path, name: str, guidance: dict[str, Any], service: dict[str, Any], sim_s: float
) -> tuple[SimHarness, ServiceRun]:
    sc = scenario(name)
    period = 1.0 / sc.guidance.rate_hz
    sim = SimHarness(
        sc, lockstep_period_s=period, faults=[parse_fault(f"latency={LATENCY_S * 1e3:g}@0")]
    )
    await sim.start()
    doc = service_config(sc, f"udpout:127.0.0.1:{sim.port}", service=service)
    doc["guidance"].update(guidance)
    svc = ServiceRun(config_from(doc, tmp_path), lockstep=True)
    svc.start()
    await within(sim.when(lambda ap: ap.mode == HOLD or ap.now >= sim_s), 120.0, f"{name}: the end")
    await sim.close()
    await svc.close()
    return sim, svc


def _measured_latency(svc: ServiceRun) -> float:
    assert svc.service is not None
    period = 1.0 / svc.cfg.guidance.rate_hz
    latency = svc.service.latency.link_latency_s
    assert LATENCY_S - period - EPS <= latency <= LATENCY_S + EPS, latency
    return latency


def _reached_clear(sim: SimHarness, svc: ServiceRun) -> float:
    ap = sim.ap
    assert ap is not None and svc.service is not None
    assert svc.service.reached
    return at_goal(ap, sim.sc)


def test_latency_beyond_the_budget_grows_r_s_and_keeps_the_clearance(tmp_path: Path) -> None:
    """u-trap with 200 ms injected and the default 10 ms budget: the service measures
    the latency, says so, grows r_S by u_d x (measured - budget) and reaches the goal
    with clearance >= B_S, less what the measurement missed: in lockstep the round
    trip reads up to a tick short, so the bound is B_S - u_d (injected - measured)."""

    async def main() -> None:
        sim, svc = await _run(tmp_path, "u-trap", {}, {}, 90.0)
        latency = _measured_latency(svc)
        assert any("> budget" in text for _, text in sim.texts)
        clearance = _reached_clear(sim, svc)
        g = sim.sc.guidance
        budget = svc.cfg.guidance.link_latency_s
        grown = svc.service.params.r_s_m - svc.service.design.r_s_m
        assert grown >= g.cruise_speed_m_s * (latency - budget) - 1e-9
        bound = g.safety_margin_m - g.cruise_speed_m_s * max(LATENCY_S - latency, 0.0)
        assert clearance >= bound
        print(
            f"\nFAULT latency (u-trap, budget {budget * 1e3:g} ms): measured "
            f"{latency * 1e3:.0f} ms, r_S grown by {grown:.3f} m, min clearance "
            f"{clearance:.3f} m (B_S {g.safety_margin_m} m, bound {bound:.3f} m)"
        )

    run_async(main, 120.0)


def test_latency_within_the_budget_keeps_clearance(tmp_path: Path) -> None:
    """The same 200 ms, budgeted (``guidance.link_latency_s: 0.2``: r_S grows by u_d x
    0.19 m): no warning, clearance >= B_S on the box."""

    async def main() -> None:
        sim, svc = await _run(tmp_path, "box", {"link_latency_s": LATENCY_S}, {}, 90.0)
        latency = _measured_latency(svc)
        assert not any("> budget" in text for _, text in sim.texts)
        clearance = _reached_clear(sim, svc)
        assert clearance >= sim.sc.guidance.safety_margin_m
        assert svc.service is not None
        print(
            f"\nFAULT latency (box, budget 200 ms, r_S {svc.service.design.r_s_m:.3f} m): "
            f"measured {latency * 1e3:.0f} ms, min clearance {clearance:.3f} m"
        )

    run_async(main, 120.0)


def test_freshness_timeouts_shorter_than_the_latency_stop_the_rover(tmp_path: Path) -> None:
    """pose_timeout_s 0.15 and range_timeout_s 0.18, shorter than the 200 ms the data
    take: every message still arrives at its full rate, but the service must not take
    200 ms old data for fresh. It stops (zero setpoints, never a motion one) and the
    rover does not leave the start."""

    async def main() -> None:
        timeouts = {"pose_timeout_s": 0.15, "range_timeout_s": 0.18}
        sim, svc = await _run(tmp_path, "box", {}, timeouts, 8.0)
        latency = _measured_latency(svc)
        ap = sim.ap
        assert ap is not None
        assert sim.setpoints, "no setpoint at all"
        assert [sp for sp in sim.setpoints if sp.motion] == []
        engaged = [k for k in svc.ticks if k.decision.action is not Action.IDLE]
        assert engaged and {k.decision.action for k in engaged} == {Action.STOP}
        assert {k.decision.reason for k in engaged} <= {"pose stale", "range stale: lidar"}
        v = ap.vehicle
        assert abs(v.north) + abs(v.east) < 0.01
        print(
            f"\nFAULT latency (timeouts 150/180 ms): measured {latency * 1e3:.0f} ms, "
            f"{len(sim.setpoints)} zero setpoints, 0 in motion"
        )

    run_async(main, 60.0)


DOC = Path(__file__).resolve().parents[2] / "docs" / "service.md"
DOC_FIGURES = re.compile(
    r"u-trap with 200 ms injected: clearance ([0-9.]+) m with the growth, ([0-9.]+) m "
    r"without"
)


def test_the_latency_figures_are_what_docs_service_md_says(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """docs/service.md: "u-trap with 200 ms injected: clearance 1.100 m with the growth,
    0.688 m without". Both runs, both figures (to 5 mm: lockstep runs are repeatable),
    both >= B_S: without the r_S growth the SMZ's intrusion bound no longer holds, but the
    safety filter, whose dead time includes the measured latency, still keeps B_S; the
    growth is the margin above it. (Before the filter: 0.836 / 0.341 m, below B_S.)

    Without the growth = the service measuring the latency (its freshness checks and the
    filter still add it) but keeping r_S: ``_on_round_trip`` patched for this test only.
    Break and fail (observed): the growth removed from the daemon (r_S + 0 x excess) ->
    the first run's clearance is 0.688 m, not 1.100 m."""
    found = DOC_FIGURES.search(" ".join(DOC.read_text(encoding="utf-8").split()))
    assert found is not None, "docs/service.md no longer states the u-trap figures"
    with_growth, without_growth = float(found.group(1)), float(found.group(2))

    def min_clearance(sim: SimHarness) -> float:
        assert sim.ap is not None
        return min(r.clearance for r in sim.ap.truth)

    async def grown() -> float:
        sim, _ = await _run(tmp_path, "u-trap", {}, {}, 90.0)
        return min_clearance(sim)

    def measure_only(self: LatencyMonitor, rtt: float) -> None:
        self.rtts.append(rtt)
        self.link_latency_s = min(self.rtts)

    async def kept() -> float:
        monkeypatch.setattr(LatencyMonitor, "on_round_trip", measure_only)
        sim, svc = await _run(tmp_path, "u-trap", {}, {}, 90.0)
        assert svc.service is not None
        assert svc.service.params.r_s_m == svc.service.design.r_s_m  # not grown
        _measured_latency(svc)
        return min_clearance(sim)

    b_s = scenario("u-trap").guidance.safety_margin_m
    measured = run_async(grown, 120.0)
    measured_kept = run_async(kept, 120.0)
    assert measured == pytest.approx(with_growth, abs=0.005)
    assert measured >= b_s
    assert measured_kept == pytest.approx(without_growth, abs=0.005)
    assert b_s <= measured_kept < measured
    print(f"\nu-trap, 200 ms: clearance {measured:.3f} m grown, {measured_kept:.3f} m kept")
