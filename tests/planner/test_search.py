"""The planner on hand-built grids: shortest with clearance, enclosure, the goal on the leg."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.core.path import Path
from smz_rover.planner.grid import LocalGrid
from smz_rover.planner.search import (
    Plan,
    SearchParams,
    clearance_along,
    coarse_clearance,
    leg_goal,
    plan,
)

RES = 0.05
BLOCK = 0.4  # footprint + margin
PARAMS = SearchParams(block_m=BLOCK, prefer_m=0.8, coarsen=1)


def walls(segments: list[tuple[tuple[float, float], tuple[float, float]]]) -> LocalGrid:
    """A 12 m window round (0, 0) with straight walls of occupied cells."""
    g = LocalGrid(12.0, RES, center_ne=(0.0, 0.0))
    for a, b in segments:
        count = math.ceil(math.dist(a, b) / (RES / 4.0)) + 1
        t = np.linspace(0.0, 1.0, count)[:, None]
        pts = np.asarray(a) + t * (np.asarray(b) - np.asarray(a))
        cells = g.cell_of(pts)
        cells = cells[g.inside(cells)]
        g.log_odds[cells[:, 0], cells[:, 1]] = 3.0
    return g


def run(
    g: LocalGrid,
    start: tuple[float, float],
    goal: tuple[float, float],
    params: SearchParams = PARAMS,
) -> Plan:
    n0, e0, _, _ = g.window_ne
    return plan(g.clearance(), (n0, e0), g.res, start, goal, params)


def test_open_ground_gives_the_straight_line() -> None:
    p = run(walls([]), (-4.0, -1.0), (4.0, 2.0))
    assert p.status == "ok"
    assert p.waypoints_ne[0] == (-4.0, -1.0) and p.waypoints_ne[-1] == (4.0, 2.0)
    assert p.length_m == pytest.approx(math.dist((-4.0, -1.0), (4.0, 2.0)), abs=2 * RES)
    assert len(p.waypoints_ne) <= 3


def test_a_wall_with_a_gap_is_passed_through_the_middle_of_the_gap() -> None:
    # A wall across north = 0 from east -6 to 6 with a 1.2 m gap centred on east = 2.
    g = walls([((0.0, -6.0), (0.0, 1.4)), ((0.0, 2.6), (0.0, 6.0))])
    p = run(g, (-3.0, -2.0), (3.0, -2.0))
    assert p.status == "ok"
    # Shortest through the gap: the two legs via the gap's centre, give or take the
    # clearance's detour near the wall ends.
    best = 2.0 * math.hypot(3.0, 4.0)
    assert best - 0.05 <= p.length_m <= best * 1.05
    pts = np.array(p.waypoints_ne)
    s, north = np.linspace(0, 1, 500), None
    dense = np.stack([np.interp(s, np.linspace(0, 1, len(pts)), pts[:, i]) for i in (0, 1)], 1)
    del north
    crossing = dense[np.argmin(np.abs(dense[:, 0]))]
    assert crossing[1] == pytest.approx(2.0, abs=0.1)  # the gap's middle
    # Never inside the forbidden band (less the polyline's tolerance and the cell).
    assert p.clearance_m.min() >= BLOCK - 2 * RES


def test_the_clearance_penalty_prefers_the_wider_of_two_equal_gaps() -> None:
    # Two gaps symmetric about the line start-goal: 0.9 m at east -2, 1.6 m at east +2.
    g = walls([((0.0, -6.0), (0.0, -2.45)), ((0.0, -1.55), (0.0, 1.2)), ((0.0, 2.8), (0.0, 6.0))])
    p = run(g, (-3.0, 0.0), (3.0, 0.0))
    assert p.status == "ok"
    crossing = min(p.waypoints_ne, key=lambda q: abs(q[0]))
    assert crossing[1] > 0.0
    no_penalty = run(g, (-3.0, 0.0), (3.0, 0.0), SearchParams(BLOCK, 0.8, gain=0.0))
    assert no_penalty.status == "ok"


def test_a_gap_narrower_than_the_band_encloses_the_goal() -> None:
    # A closed box round the goal, with a 0.6 m gap (< 2 x 0.4 m).
    box = [
        ((1.0, -2.0), (1.0, -0.3)),
        ((1.0, 0.3), (1.0, 2.0)),
        ((1.0, 2.0), (5.0, 2.0)),
        ((5.0, 2.0), (5.0, -2.0)),
        ((5.0, -2.0), (1.0, -2.0)),
    ]
    p = run(walls(box), (-3.0, 0.0), (3.0, 0.0))
    assert p.status == "enclosed"
    assert not p.reaches_goal
    end = p.waypoints_ne[-1]
    assert end[0] < 1.0 - BLOCK + 2 * RES  # stops at the mouth, outside the box
    assert abs(end[1]) < 0.3
    # Widen the gap to 1.0 m: a path.
    box[0], box[1] = ((1.0, -2.0), (1.0, -0.5)), ((1.0, 0.5), (1.0, 2.0))
    assert run(walls(box), (-3.0, 0.0), (3.0, 0.0)).status == "ok"


def _box_with_gap(half_gap: float) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    return [
        ((1.0, -2.0), (1.0, -half_gap)),
        ((1.0, half_gap), (1.0, 2.0)),
        ((1.0, 2.0), (5.0, 2.0)),
        ((5.0, 2.0), (5.0, -2.0)),
        ((5.0, -2.0), (1.0, -2.0)),
    ]


def test_a_squeeze_band_takes_a_gap_narrower_than_the_band_only_when_nothing_wider_leads() -> None:
    # BARN with 5 degree sectors: a 0.80 m passage (0.40 m each side) is mapped narrower
    # (a reading lies on its sector's centre line, up to 9 cm off at 2 m) and the band
    # of the footprint enclosed the goal: the rover held at the mouth for 30 s at a time.
    squeeze = SearchParams(BLOCK, 0.8, squeeze_m=0.25)
    g = walls(_box_with_gap(0.35))  # a 0.7 m gap, less than 2 x BLOCK
    assert run(g, (-3.0, 0.0), (3.0, 0.0)).status == "enclosed"
    p = run(g, (-3.0, 0.0), (3.0, 0.0), squeeze)
    assert p.status == "ok"
    assert p.clearance_m.min() >= 0.25 - 2 * RES
    # A gap narrower than 2 x squeeze_m stays closed.
    assert run(walls(_box_with_gap(0.2)), (-3.0, 0.0), (3.0, 0.0), squeeze).status == "enclosed"
    # A 0.7 m gap on the straight line and a 1.6 m one 2 m aside: the wide one.
    g = walls([((0.0, -6.0), (0.0, -0.35)), ((0.0, 0.35), (0.0, 1.2)), ((0.0, 2.8), (0.0, 6.0))])
    p = run(g, (-3.0, 0.0), (3.0, 0.0), squeeze)
    assert p.status == "ok"
    crossing = min(p.waypoints_ne, key=lambda q: abs(q[0]))
    assert crossing[1] > 1.2


def test_unknown_space_costs_more_so_a_route_through_seen_free_space_is_preferred() -> None:
    # BARN: the field's walls, seen through 5 degree sectors at a grazing angle, are
    # dotted with unknown gaps, and unknown space (free to the planner) outside the
    # field gave routes round the walls that the rover drove to, saw closed, and left.
    g = walls([])
    unknown = np.zeros_like(g.log_odds, dtype=bool)
    lo, hi = g.cell_of(np.array([[-1.0, -1.0], [1.0, 1.0]]))
    unknown[lo[0] : hi[0], lo[1] : hi[1]] = True  # a 2 m square on the straight line
    n0, e0, _, _ = g.window_ne
    start, goal = (-3.0, 0.0), (3.0, 0.0)
    for cost, detour in ((0.0, False), (3.0, True)):
        params = SearchParams(BLOCK, 0.8, unknown_cost=cost)
        p = plan(g.clearance(), (n0, e0), g.res, start, goal, params, unknown)
        assert p.status == "ok"
        widest = max(abs(q[1]) for q in p.waypoints_ne)
        assert (widest > 1.0) is detour, (cost, p.waypoints_ne)
    # Unknown, it is still free: a goal inside it is reached.
    p = plan(g.clearance(), (n0, e0), g.res, start, (0.0, 0.0), params, unknown)
    assert p.status == "ok"


def test_a_goal_inside_the_band_is_reported_and_approached() -> None:
    g = walls([((2.0, -6.0), (2.0, 6.0))])
    p = run(g, (-3.0, 0.0), (2.1, 0.0))
    assert p.status == "goal_blocked"
    assert p.waypoints_ne[-1][0] == pytest.approx(2.0 - BLOCK, abs=3 * RES)


def test_a_rover_inside_the_band_still_gets_out() -> None:
    g = walls([((0.0, -3.0), (0.0, 3.0))])
    p = run(g, (-0.25, 0.0), (-3.0, 0.0))
    assert p.status == "ok"


def test_the_coarse_search_keeps_the_forbidden_band() -> None:
    g = walls([((0.0, -6.0), (0.0, 1.4)), ((0.0, 2.6), (0.0, 6.0))])
    p = run(g, (-3.0, -2.0), (3.0, -2.0), SearchParams(BLOCK, 0.8, coarsen=2))
    assert p.status == "ok"
    assert p.clearance_m.min() >= BLOCK - 2 * RES


def test_the_plan_is_a_path_the_law_can_follow() -> None:
    g = walls([((0.0, -6.0), (0.0, 1.4)), ((0.0, 2.6), (0.0, 6.0))])
    p = run(g, (-3.0, -2.0), (3.0, -2.0))
    path = p.path(0.2)
    assert path is not None
    assert path.length == pytest.approx(p.length_m, rel=0.05)
    end = path.point(path.length)
    assert (end.y, end.x) == pytest.approx(p.waypoints_ne[-1], abs=1e-6)


def test_clearance_along_reads_the_cells_under_the_line() -> None:
    g = walls([((1.0, -6.0), (1.0, 6.0))])
    n0, e0, _, _ = g.window_ne
    s, c = clearance_along(g.clearance(), (n0, e0), RES, np.array([[-3.0, 0.0], [0.0, 0.0]]), 0.1)
    assert s[0] == 0.0 and s[-1] == pytest.approx(3.0)
    assert np.all(np.diff(c) <= 1e-9)  # nearer the wall, less clearance
    assert c[-1] == pytest.approx(1.0, abs=2 * RES)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    count=st.integers(0, 25),
    coarsen=st.sampled_from([1, 2]),
)
def test_a_route_never_enters_the_band_and_is_never_shorter_than_the_line(
    seed: int, count: int, coarsen: int
) -> None:
    rng = np.random.default_rng(seed)
    g = LocalGrid(12.0, RES, center_ne=(0.0, 0.0))
    pts = rng.uniform(-5.5, 5.5, size=(count * 10, 2))
    cells = g.cell_of(pts)
    g.log_odds[cells[:, 0], cells[:, 1]] = 3.0
    start, goal = (-5.0, float(rng.uniform(-4, 4))), (5.0, float(rng.uniform(-4, 4)))
    p = run(g, start, goal, SearchParams(BLOCK, 0.8, coarsen=coarsen))
    assert p.waypoints_ne[0] == start
    if p.status == "ok":
        assert p.waypoints_ne[-1] == goal
        assert p.length_m >= math.dist(start, goal) - 1e-9
    clear_start = float(g.clearance()[tuple(g.cell_of(np.array([start]))[0])])
    # Samples within the band only near the start (it may begin there) or the goal.
    s = p.s_m
    low = p.clearance_m < BLOCK - 2 * RES * coarsen
    near_ends = (s <= BLOCK + RES) | (s >= p.length_m - BLOCK - RES)
    assert not np.any(low & ~near_ends), clear_start


def test_leg_goal_is_the_end_inside_the_window_or_where_the_path_leaves_it() -> None:
    window = (-6.0, -6.0, 6.0, 6.0)
    short = Path([(0.0, 0.0), (3.0, 0.0), (3.0, 3.0)], 0.5)
    assert leg_goal(short, 0.0, window, 0.5) == pytest.approx((3.0, 3.0), abs=1e-6)
    long = Path([(0.0, 0.0), (30.0, 0.0)], 0.5)
    goal = leg_goal(long, 0.0, window, 0.5)
    assert goal[1] == pytest.approx(0.0, abs=1e-9)
    assert 5.4 <= goal[0] <= 5.5  # the last sample inside the inset window
    assert leg_goal(long, 2.0, window, 0.5)[0] == pytest.approx(goal[0], abs=0.1)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 1000), k=st.integers(1, 4))
def test_the_coarse_grid_takes_each_blocks_lowest_clearance(seed: int, k: int) -> None:
    c = np.random.default_rng(seed).random((24, 24))
    n = (24 // k) * k
    ref = c[:n, :n].reshape(n // k, k, n // k, k).min(axis=(1, 3))
    assert np.array_equal(coarse_clearance(c, k), ref)


def test_straightening_keeps_the_clearance_the_cost_bought() -> None:
    # A wall ending 0.5 m from the straight line start-goal: inside the penalty band
    # (0.4 .. 0.8 m); the route swings out, and the straight legs must not cut back.
    g = walls([((0.0, -6.0), (0.0, -0.5))])
    p = run(g, (-3.0, 0.0), (3.0, 0.0))
    assert p.status == "ok"
    assert p.clearance_m.min() >= 0.65
    assert p.length_m <= 6.0 * 1.02


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"coarsen": 0}, "coarsen = 0"),
        ({"gain": -1.0}, "gain = -1.0"),
        ({"squeeze_m": BLOCK + 0.1}, "squeeze_m ="),
        ({"unknown_cost": -0.5}, "unknown_cost = -0.5"),
    ],
)
def test_search_params_refuse_each_bad_value_naming_it(
    kwargs: dict[str, float], field: str
) -> None:
    with pytest.raises(ValueError, match=field):
        SearchParams(BLOCK, 0.8, **kwargs)  # type: ignore[arg-type]
