"""A lockstep run does not depend on how long its first design takes: the runner
computes the design and the planner's speed table (closed-loop simulations, seconds of
CPU, cached per process) before the simulator's clock starts. Computed on the first
tick instead, they held the TIMESYNC reply past its grace: the run started a tick or
more late, by an amount that followed the machine's load (barn-234: 34.28 s instead
of 33.28 s in a loaded fresh process)."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from smz_rover.config import load_config
from smz_rover.core.design import design
from smz_rover.scenario.runner import run_scenario
from smz_rover.sim import clock as sim_clock
from smz_rover.sim.autopilot import Autopilot
from smz_rover.world.model import load_scenario

REPO = Path(__file__).resolve().parents[2]


def test_a_cold_design_does_not_hold_up_the_lockstep(caplog: pytest.LogCaptureFixture) -> None:
    base = load_config(str(REPO / "sitl" / "planner.yaml"))
    scenario = load_scenario(REPO / "sitl" / "scenarios" / "box.yaml")
    design.cache_clear()  # as in a fresh batch worker: the design is seconds away
    with caplog.at_level(logging.WARNING, logger="smz_rover.sim.clock"):
        result = asyncio.run(run_scenario(scenario, base_config=base))
    assert result.outcome == "reached"
    late = [r.getMessage() for r in caplog.records if "no TIMESYNC reply" in r.getMessage()]
    assert not late, late[:3]


def test_the_lockstep_starts_when_the_service_is_heard(monkeypatch: pytest.MonkeyPatch) -> None:
    # The simulator waits for its peer's first message, re-sending its HEARTBEAT every
    # _PEER_HEARTBEAT_S (made an hour here): the message must wake it at once, and a
    # HEARTBEAT must go to the peer then, before time starts (the first went out before
    # the peer's address was known; the next comes a simulated second later, and the
    # mission with it: barn-100 took 12.5 s instead of 11.5 s without it).
    monkeypatch.setattr(sim_clock, "_PEER_HEARTBEAT_S", 3600.0)
    scenario = load_scenario(REPO / "sitl" / "scenarios" / "box.yaml")
    ap = Autopilot(scenario)
    sent: list[str] = []

    def flush(out: list[Any]) -> None:
        sent.extend(m.get_type() for _, m in out)

    async def main() -> None:
        stop = asyncio.Event()
        waiting = asyncio.create_task(sim_clock._wait_for_peer(ap, flush, stop, 3600.0))
        await asyncio.sleep(0)  # it is waiting now
        assert not waiting.done() and sent == []
        gcs = mavlink.MAVLink(None, 255, 190)
        hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
        ap.handle(mavlink.MAVLink(None).decode(bytearray(hb.pack(gcs))))
        # Returns at once; the limit only turns a wait for the re-send into a failure.
        await asyncio.wait_for(waiting, 60.0)

    asyncio.run(main())
    assert ap.peer_seen and sent == ["HEARTBEAT"]


def test_a_peer_heard_before_the_wait_still_gets_a_heartbeat_first() -> None:
    # The service's first message can arrive before the wait begins: no wait then, but
    # the HEARTBEAT to the now known peer all the same, before time starts.
    scenario = load_scenario(REPO / "sitl" / "scenarios" / "box.yaml")
    ap = Autopilot(scenario)
    gcs = mavlink.MAVLink(None, 255, 190)
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    ap.handle(mavlink.MAVLink(None).decode(bytearray(hb.pack(gcs))))
    sent: list[str] = []

    def flush(out: list[Any]) -> None:
        sent.extend(m.get_type() for _, m in out)

    asyncio.run(sim_clock._wait_for_peer(ap, flush, asyncio.Event(), 3600.0))
    assert ap.peer_seen and sent == ["HEARTBEAT"]
