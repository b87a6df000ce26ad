"""The clearance certificate (core.safety) on every physics step, judged from the
simulator's truth: the soak's known violations and the clutter worlds across lidar
resolutions (8, 24, 36 and 72 sectors) and guidance rates (10, 20 and 50 Hz).

Before the safety filter these broke: l-corner 0.474 m (B_S 0.5 m), 0.42-0.46 m with
an 8-sector lidar and a collision with the clearance guard off; wall-tip-stall 0.464 m
with 8 rays; sparse lidars 0.447 m (issue 15). The clearance is the minimum over the
simulator's 5 ms physics steps (``Autopilot.take_min_clearance``), not tick samples.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from smz_rover.scenario.results import RunResult
from smz_rover.scenario.runner import run_scenario
from smz_rover.world.model import Scenario, load_scenario

ROOT = Path(__file__).resolve().parents[2] / "sitl"
SOAK = sorted((ROOT / "soak").glob("*.yaml"))
SECTORS = (8, 24, 36, 72)


def _with_sectors(path: Path, sectors: int) -> Scenario:
    lidar = {"sectors": sectors, "increment_deg": 360.0 / sectors}
    return load_scenario(path, overrides={"sensors": {"lidar": lidar}})


def _run(scenario: Scenario, rate_hz: float | None = None) -> RunResult:
    return asyncio.run(run_scenario(scenario, rate_hz=rate_hz))


# The worlds leave passages of 2 r_S + 0.3 m for the 72-sector lidar; a coarser lidar
# grows r_S by its sector term (core.design.sector_factor), and where 2 r_S no longer
# fits the passages the SMZ need not get through: a safe timeout is then allowed.
LIVE_SECTORS = (36, 72)


def _check(scenario: Scenario, result: RunResult, live: bool = True) -> None:
    b_s = scenario.config().guidance.safety_margin_m
    summary = result.summary()
    assert result.min_clearance_m >= b_s, summary
    if live:
        assert result.outcome in scenario.expect.outcomes, summary
    else:
        assert result.outcome in ("reached", "timeout", "stopped"), summary
    assert result.max_wheel_ratio <= 1.0 + 1e-9, summary


@pytest.mark.parametrize("sectors", SECTORS)
@pytest.mark.parametrize("file", SOAK, ids=[f.stem for f in SOAK])
def test_soak_violations_hold_b_s_across_lidar_resolutions(file: Path, sectors: int) -> None:
    """With the sector terms in r_S the SMZ alone keeps these above B_S (filter
    bypassed: l-corner 0.617 m at 72 sectors); the next test takes them out."""
    scenario = _with_sectors(file, sectors)
    _check(scenario, _run(scenario), sectors in LIVE_SECTORS)


CLUTTER = ("scenarios/box", "scenarios/u-trap", "scenarios/clutter", "soak/l-corner")


@pytest.mark.parametrize("sectors", SECTORS)
@pytest.mark.parametrize("name", CLUTTER)
def test_clutter_holds_b_s_with_sparse_lidars_at_10_hz(name: str, sectors: int) -> None:
    scenario = _with_sectors(ROOT / f"{name}.yaml", sectors)
    _check(scenario, _run(scenario, rate_hz=10.0), sectors in LIVE_SECTORS)


@pytest.mark.parametrize("rate_hz", (10.0, 20.0, 50.0))
@pytest.mark.parametrize("name", ("box", "u-trap", "clutter", "long-wall", "maze"))
def test_library_holds_b_s_at_every_guidance_rate(name: str, rate_hz: float) -> None:
    # Rover streams at most 0.8 x SCHED_LOOP_RATE: 50 Hz guidance needs a 100 Hz loop.
    overrides = {"autopilot": {"loop_rate_hz": 100.0}} if rate_hz > 40.0 else None
    scenario = load_scenario(ROOT / "scenarios" / f"{name}.yaml", overrides=overrides)
    _check(scenario, _run(scenario, rate_hz=rate_hz))


@pytest.mark.parametrize("sectors", (8, 72))
def test_the_filter_alone_holds_b_s_in_the_l_corner(sectors: int) -> None:
    """r_S without the issue-15 terms (the paper's, as BARN's config runs): the SMZ's
    one-obstacle bound does not cover the concave corner, the filter does.
    Broken on purpose (``filter_command`` returning the request): 0.414 m (72 sectors)
    and 0.469 m (8 sectors) < B_S = 0.5 m, so this fails; with the filter, 0.505 m and
    0.529 m."""
    lidar = {"sectors": sectors, "increment_deg": 360.0 / sectors}
    scenario = load_scenario(
        ROOT / "soak" / "l-corner.yaml",
        overrides={"guidance": {"r_s_sensing_terms": False}, "sensors": {"lidar": lidar}},
    )
    _check(scenario, _run(scenario))
