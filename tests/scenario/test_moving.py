"""Moving obstacles through the MAVLink runner against the simulator (issue 15, item 3),
judged from the simulator's truth: pedestrians (0.3 m wide) at 0.5, 1.0 and 1.5 m/s
crossing, head-on, diagonal and overtaking, and the 1 m/s moving-crossing pillar.

Capture is the object leading the rover: the issue's failure, a 1.2 m/s pedestrian
crossing the path that the rover followed for 60 m until the timeout. The issue asks
that the rover yield to a crossing object or pass behind it and rejoin the path. So,
measured: the time the rover spends within ``CAPTURE_RADIUS_M`` of the object's centre
*moving with it* (its velocity's component along the object's at least half the
object's speed), bounded by the pass: a disc of the capture radius crossed at the
relative speed u_d - v, twice over (the SMZ's detour at a lower speed). For an object
going the path's way (overtaking: core.moving.follow_speed follows it at its speed,
2 r_S + B_S behind, beyond the SMZ's reach) moving with it on the path is yielding,
not capture: there only the time moving with it *off the path* (farther than r_S
from it, beyond the path-following law's tolerance: led away) counts, against the
same bound; and the rover must still reach the end of its path (behind the object).
"""

from __future__ import annotations

import asyncio
import itertools
import math
from pathlib import Path

import pytest

from smz_rover.core.fleet import FOLLOW_SAME_WAY
from smz_rover.scenario.results import RunResult
from smz_rover.scenario.runner import run_scenario
from smz_rover.world.model import Scenario, load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "sitl" / "scenarios"
PEDESTRIANS = sorted(SCENARIOS.glob("pedestrian-*.yaml"))
CAPTURE_RADIUS_M = 4.0


def _goes_the_path_way(scenario: Scenario) -> bool:
    """The object moves along the path's first leg, the same way (overtaking)."""
    (ob,) = [o for o in scenario.world.obstacles if any(o.velocity)]
    path = scenario.build_path()
    p = path.point(0.0)
    vx, vy = float(ob.velocity[1]), float(ob.velocity[0])  # planar: x east, y north
    along = vx * math.cos(p.psi_f) + vy * math.sin(p.psi_f)
    return along >= FOLLOW_SAME_WAY * math.hypot(vx, vy)


def _capture_s(scenario: Scenario, result: RunResult) -> float:
    """Seconds within CAPTURE_RADIUS_M of the moving obstacle, moving with it (off the
    path by more than r_S, for an object going the path's way: module docstring)."""
    (ob,) = [o for o in scenario.world.obstacles if any(o.velocity)]
    assert ob.circle is not None
    vn, ve = float(ob.velocity[0]), float(ob.velocity[1])
    speed = math.hypot(vn, ve)
    path = scenario.build_path()
    r_s = scenario.config().design_report().r_s_m
    following = _goes_the_path_way(scenario)
    rows = result.rows
    total = 0.0
    for a, b in itertools.pairwise(rows):
        cn = ob.circle.center[0] + vn * b.t
        ce = ob.circle.center[1] + ve * b.t
        if math.hypot(b.north - cn, b.east - ce) > CAPTURE_RADIUS_M:
            continue
        if following:
            q = path.point(path.closest_s(b.east, b.north))
            if math.hypot(b.east - q.x, b.north - q.y) <= r_s:
                continue  # yielding on its path, behind the object
        h = math.radians(b.heading_deg)
        along = b.u * (math.cos(h) * vn + math.sin(h) * ve) / speed  # north = cos, east = sin
        if along >= 0.5 * speed:
            total += b.t - a.t
    return total


def _capture_bound_s(scenario: Scenario) -> float:
    (ob,) = [o for o in scenario.world.obstacles if any(o.velocity)]
    cruise = scenario.config().guidance.cruise_speed_m_s
    # Moving with the object only happens while overtaking it: the capture disc's
    # diameter at the relative speed, twice over (the SMZ's detour at a lower speed).
    vn, ve = float(ob.velocity[0]), float(ob.velocity[1])
    return 2.0 * (2.0 * CAPTURE_RADIUS_M) / (cruise - math.hypot(vn, ve))


def _run(path: Path) -> tuple[Scenario, RunResult]:
    scenario = load_scenario(path)
    return scenario, asyncio.run(run_scenario(scenario))


CASES = [*PEDESTRIANS, SCENARIOS / "moving-crossing.yaml"]


@pytest.mark.parametrize("path", CASES, ids=lambda p: p.stem)
def test_moving_obstacle_no_contact_reached_no_capture(path: Path) -> None:
    scenario, result = _run(path)
    summary = result.summary()
    assert result.contacts_moving == 0, summary
    assert result.outcome == "reached", summary
    capture = _capture_s(scenario, result)
    assert capture <= _capture_bound_s(scenario), (capture, summary)
    assert result.max_wheel_ratio <= 1.0 + 1e-9, summary


def test_pedestrian_library_covers_speeds_and_encounters() -> None:
    names = {p.stem for p in PEDESTRIANS}
    for kind in ("crossing", "head-on", "diagonal", "overtaking"):
        for speed in ("05", "10", "15"):
            assert f"pedestrian-{kind}-{speed}" in names
    for path in PEDESTRIANS:
        (ob,) = load_scenario(path).world.obstacles
        assert ob.circle is not None and ob.circle.radius == pytest.approx(0.15)
    crossing = load_scenario(SCENARIOS / "moving-crossing.yaml").world.obstacles[0]
    assert math.hypot(*crossing.velocity) == pytest.approx(1.0)
