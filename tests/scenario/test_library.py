"""The issue 5 library files show what their descriptions claim (geometry, no runs
except one blind run that proves the crossing obstacle is on a collision course)."""

from __future__ import annotations

import asyncio
import itertools
import math
from pathlib import Path

import pytest

from smz_rover.scenario.runner import run_scenario
from smz_rover.world.model import Obstacle, Scenario, load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "sitl" / "scenarios"
Pt = tuple[float, float]


def _load(name: str) -> Scenario:
    return load_scenario(SCENARIOS / f"{name}.yaml")


def _r_s(scenario: Scenario) -> float:
    cfg = scenario.config()
    return cfg.design_report().r_s_m


def _seg_point(p: Pt, a: Pt, b: Pt) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    t = ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy)
    t = min(max(t, 0.0), 1.0)
    return math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy)


def _seg_seg(a: Pt, b: Pt, c: Pt, d: Pt) -> float:
    """Distance between two segments that do not cross (true of the files checked)."""
    return min(_seg_point(a, c, d), _seg_point(b, c, d), _seg_point(c, a, b), _seg_point(d, a, b))


def _edges(ob: Obstacle) -> list[tuple[Pt, Pt]]:
    pts = ob.polygon or ob.wall or []
    closed = ob.polygon is not None
    pairs = list(itertools.pairwise(pts)) + ([(pts[-1], pts[0])] if closed else [])
    return [(tuple(a), tuple(b)) for a, b in pairs]  # type: ignore[misc]


def _gap(a: Obstacle, b: Obstacle) -> float:
    """Free distance between two static obstacles (circles, polygons, walls)."""
    if a.circle and b.circle:
        d = math.dist(a.circle.center, b.circle.center)
        return d - a.circle.radius - b.circle.radius
    if a.circle or b.circle:
        circ, other = (a, b) if a.circle else (b, a)
        assert circ.circle is not None
        c = circ.circle.center
        return min(_seg_point(c, p, q) for p, q in _edges(other)) - circ.circle.radius
    return min(_seg_seg(p, q, r, s) for p, q in _edges(a) for r, s in _edges(b))


def test_clutter_passages_are_at_least_two_r_s_plus_0_3() -> None:
    scenario = _load("clutter")
    r_s = _r_s(scenario)
    obstacles = scenario.world.obstacles
    assert len(obstacles) >= 30
    assert {ob.kind for ob in obstacles} == {"circle", "polygon"}
    narrowest = min(_gap(a, b) for a, b in itertools.combinations(obstacles, 2))
    assert narrowest >= 2 * r_s + 0.3, (narrowest, r_s)
    assert scenario.build_path().length == pytest.approx(42.0)
    # The field spans the path: obstacles from one end to the other, on both sides.
    east = [ob.circle.center[1] if ob.circle else ob.polygon[0][1] for ob in obstacles]  # type: ignore[index]
    assert min(east) < 8.0 and max(east) > 34.0


def _corridor_width(scenario: Scenario) -> float:
    (wall,) = (ob.wall for ob in scenario.world.obstacles if ob.wall)
    return wall[0][0] - wall[-1][0]  # the mouth's two ends, north minus south


def test_corridor_widths_straddle_two_r_s() -> None:
    wide, narrow = _load("corridor-wide"), _load("corridor-narrow")
    r_s = _r_s(wide)
    assert _r_s(narrow) == r_s
    assert _corridor_width(wide) == pytest.approx(2 * r_s + 0.3, abs=0.01)
    assert _corridor_width(narrow) == pytest.approx(2 * r_s - 0.3, abs=0.01)
    for sc in (wide, narrow):
        assert sc.start.east < 8.0  # starts outside the corridor's mouth at east = 8 m
    assert wide.expect.outcomes == ["reached"]
    assert set(narrow.expect.outcomes) == {"stopped", "timeout"}


def test_long_mission_is_long_with_corners() -> None:
    scenario = _load("long-mission")
    path = scenario.build_path()
    assert path.length >= 300.0
    assert len(scenario.path.waypoints) >= 5 and (scenario.path.fillet_radius_m or 0) > 0
    assert scenario.world.obstacles
    # Enough time at cruise speed, with room for the detours.
    speed = scenario.config().guidance.cruise_speed_m_s
    assert scenario.timeout_s >= 1.3 * path.length / speed


def test_moving_crossing_is_a_collision_course() -> None:
    """Driving blind down its path at cruise speed (from when the run starts moving),
    the rover would meet the moving pillar: the avoidance is what saves it."""
    scenario = _load("moving-crossing")
    (ob,) = scenario.world.obstacles
    assert ob.circle is not None and math.hypot(*ob.velocity) > 0
    result = asyncio.run(run_scenario(scenario))
    assert result.outcome == "reached", result
    t0 = next(r.t for r in result.rows if r.u > 0.1)  # engagement: arming, GUIDED
    u_d = scenario.config().guidance.cruise_speed_m_s
    footprint = scenario.config().vehicle.footprint_radius_m
    (n0, e0), radius = ob.circle.center, ob.circle.radius
    closest = min(
        math.hypot(n0 + ob.velocity[0] * t, e0 + ob.velocity[1] * t - u_d * (t - t0))
        for t in (t0 + k * 0.01 for k in range(3000))
    )
    assert closest - radius < footprint, closest
