"""The local map: cells from readings, decay, re-centring, the clearance field."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.planner.grid import LOG_MAX, LocalGrid, sector_rows_ne

RES = 0.05


def state_at(grid: LocalGrid, ne: tuple[float, float]) -> str:
    """'occupied', 'free' or 'unknown' for the cell holding a [north, east] point."""
    i, j = grid.cell_of(np.array([ne]))[0]
    v = grid.log_odds[i, j]
    if grid.occupied()[i, j]:
        return "occupied"
    return "free" if grid.known_free()[i, j] or v < 0.0 else "unknown"


def test_a_hit_occupies_its_cell_and_frees_the_ray_only() -> None:
    g = LocalGrid(12.0, RES, center_ne=(0.0, 0.0))
    c = RES / 2.0  # on cell centres
    g.insert((c, c), np.array([[3.0 + c - 0.02, c]]), half_width_rad=math.radians(0.5))
    assert state_at(g, (3.0 + c, c)) == "occupied"
    for north in (0.5, 1.5, 2.5, 2.9):
        assert state_at(g, (north + c, c)) == "free", north
    assert state_at(g, (3.5, c)) == "unknown"  # beyond the hit: shadow
    assert state_at(g, (3.0 + c + RES, c)) == "unknown"  # the very next cell too
    assert state_at(g, (1.5, 1.0)) == "unknown"  # beside the ray
    assert int(g.occupied().sum()) == 1


def test_a_sector_frees_its_whole_cone() -> None:
    g = LocalGrid(12.0, RES)
    g.insert((0.0, 0.0), np.array([[0.0, 4.0]]), half_width_rad=math.radians(2.5))
    # 2 deg off the centre line, 3 m out: inside the 5 deg cone, before the reading.
    b = math.radians(90.0 - 2.0)
    assert state_at(g, (3.0 * math.cos(b), 3.0 * math.sin(b))) == "free"
    b = math.radians(90.0 - 4.0)
    assert state_at(g, (3.0 * math.cos(b), 3.0 * math.sin(b))) == "unknown"


def test_nothing_seen_frees_without_occupying() -> None:
    g = LocalGrid(12.0, RES)
    c = RES / 2.0
    g.insert((c, c), np.zeros((0, 2)), np.array([[c, c - 4.98]]), math.radians(0.5))
    assert not g.occupied().any()
    assert state_at(g, (c, c - 4.0)) == "free"
    assert state_at(g, (c, c - 5.0)) == "unknown"  # the end's own cell: not beyond


def test_decay_fades_a_cell_back_to_unknown() -> None:
    g = LocalGrid(12.0, RES, decay_s=2.0)
    g.insert((0.0, 0.0), np.array([[2.0, 0.0]]))
    assert state_at(g, (2.0, 0.0)) == "occupied"
    g.decay(0.5)
    assert state_at(g, (2.0, 0.0)) == "occupied"  # one hit: 0.85 e^-0.25 = 0.66
    g.decay(1.0)
    assert state_at(g, (2.0, 0.0)) == "unknown"  # 0.85 e^-0.75 = 0.40 < 0.5


def test_an_obstacle_that_leaves_is_cleared_by_the_rays_through_it() -> None:
    g = LocalGrid(12.0, RES)
    c = RES / 2.0
    for _ in range(20):  # seen often: log-odds at its clamp
        g.insert((c, c), np.array([[2.0 + c, c]]))
    assert g.log_odds.max() == np.float32(LOG_MAX)
    scans = 0
    while state_at(g, (2.0 + c, c)) == "occupied":
        g.insert((c, c), np.array([[5.0 + c, c]]))  # it moved away: seen through
        scans += 1
        assert scans <= 8  # (LOG_MAX - 0.5) / 0.4 = 7.5
    assert scans >= 7
    assert state_at(g, (5.0 + c, c)) == "occupied"


def test_the_hit_cell_wins_over_rays_crossing_it_in_the_same_scan() -> None:
    g = LocalGrid(12.0, RES)
    # From two places in one scan: the ray from B to (4, 1) crosses A's hit at (2, 0).
    c = RES / 2.0
    a, b = (c, c), (c, c - 1.0)
    rows = np.array(
        [
            [a[0], a[1], 0.0, 0.0, 2.0, 1.0],
            [b[0], b[1], math.atan2(2.0, 4.0), 0.0, math.hypot(2.0, 4.0), 1.0],
        ]
    )
    g.insert_sectors(rows)
    assert state_at(g, (2.0 + c, c)) == "occupied"
    assert state_at(g, (1.0 + c, c - 0.5)) == "free"  # on B's ray


def world_cells(g: LocalGrid) -> set[tuple[int, int]]:
    occ = np.argwhere(g.occupied()) + np.asarray(g.origin)
    return {(int(a), int(b)) for a, b in occ}


@settings(max_examples=40, deadline=None)
@given(
    pts=st.lists(st.tuples(st.floats(-5.5, 5.5), st.floats(-5.5, 5.5)), min_size=1, max_size=30),
    move=st.tuples(st.floats(-8.0, 8.0), st.floats(-8.0, 8.0)),
)
def test_recentring_keeps_every_cell_in_its_place_in_the_world(
    pts: list[tuple[float, float]], move: tuple[float, float]
) -> None:
    g = LocalGrid(12.0, RES, center_ne=(0.0, 0.0))
    g.insert((0.0, 0.0), np.array(pts))
    before = world_cells(g)
    g.recenter(move, hysteresis_m=0.0)
    n0, e0, n1, e1 = g.window_ne
    assert n0 <= move[0] < n1 and e0 <= move[1] < e1
    lo, hi = np.asarray(g.origin), np.asarray(g.origin) + g.size
    inside = {c for c in before if lo[0] <= c[0] < hi[0] and lo[1] <= c[1] < hi[1]}
    assert world_cells(g) == inside
    # A point inserted after the move lands in the same world cell as it would have.
    p = np.array([[move[0] + 1.0, move[1]]])
    assert tuple(g.cell_of(p)[0] + np.asarray(g.origin)) == tuple(np.floor(p[0] / RES))


def test_recentring_waits_for_the_hysteresis_and_forgets_what_leaves() -> None:
    g = LocalGrid(12.0, RES, center_ne=(0.0, 0.0))
    g.insert((0.0, 0.0), np.array([[-5.0, 0.0]]))
    assert not g.recenter((0.3, 0.0), hysteresis_m=0.5)
    assert g.recenter((4.0, 0.0), hysteresis_m=0.5)
    assert not g.occupied().any()  # -5 m north is now outside [-2, 10)
    g.recenter((0.0, 0.0), hysteresis_m=0.0)
    assert not g.occupied().any()  # and does not come back


@settings(max_examples=30, deadline=None)
@given(pts=st.lists(st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0)), min_size=1, max_size=8))
def test_clearance_never_exceeds_the_distance_to_an_obstacle_point(
    pts: list[tuple[float, float]],
) -> None:
    g = LocalGrid(12.0, RES, center_ne=(0.0, 0.0))
    g.insert((0.0, 0.0), np.array(pts))
    clear = g.clearance()
    centres = g.center_of(np.argwhere(np.ones_like(clear, dtype=bool)))
    obstacles = np.array(pts)
    hit = g.inside(g.cell_of(obstacles))
    true = np.min(
        np.hypot(
            centres[:, None, 0] - obstacles[None, hit, 0],
            centres[:, None, 1] - obstacles[None, hit, 1],
        ),
        axis=1,
    ).reshape(clear.shape)
    # Conservative (never more than the truth), and not by more than one cell diagonal.
    assert np.all(clear <= true + 1e-9)
    assert np.all(clear >= true - RES * math.sqrt(2.0) - 1e-9)


def test_the_services_planar_sector_rows_land_where_they_point() -> None:
    # From x east 1, y north 2, pointing north (planar pi/2), 3 m: the hit is at N 5, E 1.
    rows = sector_rows_ne(np.array([[1.0, 2.0, math.pi / 2.0, 0.01, 3.0]]))
    assert rows[0, :2] == pytest.approx([2.0, 1.0]) and rows[0, 2] == pytest.approx(0.0)
    g = LocalGrid(12.0, RES)
    g.insert_sectors(rows)
    assert state_at(g, (5.0, 1.0)) == "occupied"
    free = sector_rows_ne(np.array([[1.0, 2.0, 0.0, 0.03, 3.0]]), hit=False)  # due east
    g.insert_sectors(free)
    assert state_at(g, (2.0, 3.0)) == "free" and int(g.occupied().sum()) == 1
