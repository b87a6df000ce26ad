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

import pytest

from smz_rover.config import load_config
from smz_rover.core.design import design
from smz_rover.scenario.runner import run_scenario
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
