"""The fleet scenarios with mutual TLS and zenoh access control on (``run_fleet(secure=
True)``: fresh credentials, the router and every service on TLS with the generated
access control) give the same runs as without: every rover reaches its goal, no
collision, and the closest pair's gap is the same, to the bit (the runner is
deterministic: docs/fleet.md). The same scenarios with the fleet channel off collide
(tests/scenario/test_fleet.py), so an equal gap also shows that the states crossed
the secured router.

Break: drop the rovers' ``rover-reads`` rule in telemetry/acl.py (their subscriptions
denied) -> the secured runs end in collisions (observed on crossing)."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import pytest

from smz_rover.scenario.fleet import run_fleet
from smz_rover.scenario.results import FleetResult
from smz_rover.world.model import load_fleet

FLEET = Path(__file__).resolve().parents[2] / "sitl" / "fleet"


def _go(name: str, secure: bool) -> FleetResult:
    log = logging.getLogger("smz_rover")
    level = log.level
    log.setLevel(logging.ERROR)  # the services' start/stop lines, eight runs of them
    try:
        return asyncio.run(run_fleet(load_fleet(FLEET / f"{name}.yaml"), secure=secure))
    finally:
        log.setLevel(level)  # later tests capture smz_rover's warnings


@pytest.mark.parametrize("name", ["crossing", "head-on", "four-corners", "convoy"])
def test_fleet_scenarios_pass_with_tls_and_access_control_at_the_same_gaps(name: str) -> None:
    plain = _go(name, secure=False)
    secure = _go(name, secure=True)
    assert secure.secure and not plain.secure
    assert secure.outcome == "reached", secure.summary()
    assert all(r.outcome == "reached" for r in secure.rovers)
    assert secure.collision is None and secure.respected
    assert secure.min_gap_m == plain.min_gap_m, (secure.min_gap_m, plain.min_gap_m)
    assert secure.min_pair == plain.min_pair
