"""The bounded search returns the whole-window Dijkstra's plans, bit for bit.

The fast path (``plan``, ``planner.bounded``) searches only a set of cells that holds
every optimal route (an ellipse of lower bounds, or the cells A* finds), on a graph
built once whose weights each search overwrites in part; the
reference (``plan(reference=True)``) is the original search, Dijkstra over the whole
window on a graph built afresh. On scans of BARN-like clutter, with BARN's planner
tuning, the clearance penalty alone and a coarse search, from many starts to many goals
(reachable, enclosed, inside the band, the rover inside the band), run one after
another on the same cached graph, every plan must be the reference's.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from smz_rover.bench.planner import CYLINDER_M, cast, clutter
from smz_rover.planner import bounded, search
from smz_rover.planner.grid import LocalGrid
from smz_rover.planner.search import _PULL_REACH, Plan, SearchParams, _pull, plan

BARN = SearchParams(block_m=0.334, prefer_m=0.6, squeeze_m=0.25, unknown_cost=2.0)
PENALTY = SearchParams(block_m=0.384, prefer_m=0.784)
COARSE = SearchParams(block_m=0.384, prefer_m=0.784, coarsen=2, unknown_cost=0.5)


def scanned(seed: int, fill: float) -> LocalGrid:
    """A 12 m, 5 cm map of a BARN-like field after a few lidar scans from its start."""
    rng = np.random.default_rng(seed)
    centres = clutter(rng, fill)
    radii = np.full(centres.shape[0], CYLINDER_M)
    grid = LocalGrid(12.0, 0.05, decay_s=30.0, center_ne=(3.0, 0.0))
    for north in (-1.0, 0.0, 1.0):
        pos = np.array([north, 0.0])
        hits, free = cast(pos, 0.0, centres, radii, 720, math.radians(270.0), 6.0)
        grid.insert((north, 0.0), hits, free, math.radians(0.1875))
    # A closed ring of radius 0.8 m round (6, 3): a goal inside it is enclosed.
    ring = np.linspace(0.0, 2.0 * math.pi, 400)
    cells = grid.cell_of(np.stack([6.0 + 0.8 * np.cos(ring), 3.0 + 0.8 * np.sin(ring)], axis=1))
    grid.log_odds[cells[:, 0], cells[:, 1]] = 3.0
    return grid


def same(a: Plan, b: Plan) -> bool:
    return (
        a.status == b.status
        and a.waypoints_ne == b.waypoints_ne
        and np.array_equal(a.s_m, b.s_m)
        and np.array_equal(a.clearance_m, b.clearance_m)
    )


@pytest.mark.parametrize("params", [BARN, PENALTY, COARSE], ids=["barn", "penalty", "coarse"])
@pytest.mark.parametrize("seed, fill", [(1, 0.04), (2, 0.12), (3, 0.25)])
def test_the_bounded_search_plans_what_the_whole_window_search_plans(
    params: SearchParams, seed: int, fill: float
) -> None:
    grid = scanned(seed, fill)
    clear = grid.clearance()
    unknown = grid.unknown()
    n0, e0, n1, e1 = grid.window_ne
    rng = np.random.default_rng(seed + 100)
    occupied = grid.occupied_ne()
    hit = (float(occupied[0, 0]), float(occupied[0, 1]))  # inside the band
    starts = [(-1.0, 0.0), (0.5, 0.1), (6.0, 3.0), (hit[0] + 0.1, hit[1])] + [
        (float(rng.uniform(n0, n1)), float(rng.uniform(e0, e1))) for _ in range(4)
    ]
    goals = [(8.5, 0.0), (8.5, -5.5), (3.0, 5.0), (6.0, 3.0), hit] + [
        (float(rng.uniform(n0, n1)), float(rng.uniform(e0, e1))) for _ in range(4)
    ]
    statuses = set()
    for start in starts:
        for goal in goals:
            args = (clear, (n0, e0), grid.res, start, goal, params, unknown)
            fast, ref = plan(*args), plan(*args, reference=True)
            assert same(fast, ref), (start, goal, fast.status, ref.status)
            statuses.add(ref.status)
    assert {"ok", "enclosed", "goal_blocked"} <= statuses


def test_the_route_cells_and_their_costs_are_the_whole_window_searchs() -> None:
    grid = scanned(4, 0.12)
    c = grid.clearance().ravel()
    n = grid.size
    unseen = grid.unknown().ravel().astype(np.float64)
    node = 1.0 + BARN.gain * np.clip((BARN.prefer_m - c) / 0.266, 0.0, 1.0) ** 2
    node += BARN.unknown_cost * unseen
    blocked = c < BARN.forbid_m
    node[blocked] = np.inf
    free = np.flatnonzero(~blocked)
    lower = search._Lower(n, 0.05, BARN.unknown_cost, unseen)
    rng = np.random.default_rng(5)
    for start, goal in rng.choice(free, size=(40, 2)):
        gi, gj = divmod(int(goal), n)
        fast = search._search(node, blocked, lower, int(start), int(goal), gi, gj, False)
        ref = search._search(node, blocked, lower, int(start), int(goal), gi, gj, True)
        assert fast[:2] == ref[:2]
        cells = [fast[1]]
        while cells[-1] != start:
            assert fast[3][cells[-1]] == ref[3][cells[-1]]  # the same predecessor
            cells.append(int(fast[3][cells[-1]]))
        assert np.array_equal(fast[2][cells], ref[2][cells])  # the same costs, bit for bit


def test_plans_on_different_maps_one_after_another_share_the_graph_yet_match() -> None:
    # Each search rewrites only the weights it reads: a map's weights must never leak
    # into the next search on another map.
    grids = [scanned(seed, fill) for seed, fill in ((6, 0.25), (7, 0.04), (8, 0.12))]
    fields = [(g.clearance(), g.unknown(), g.window_ne) for g in grids]
    rng = np.random.default_rng(9)
    for _ in range(12):
        start = (float(rng.uniform(-2.0, 8.0)), float(rng.uniform(-5.0, 5.0)))
        goal = (float(rng.uniform(-2.0, 8.0)), float(rng.uniform(-5.0, 5.0)))
        for clear, unknown, (n0, e0, _, _) in fields:
            args = (clear, (n0, e0), 0.05, start, goal, BARN, unknown)
            assert same(plan(*args), plan(*args, reference=True)), (start, goal)


def test_a_goal_in_the_rovers_cell_is_reached_without_a_search() -> None:
    grid = scanned(1, 0.04)
    n0, e0, _, _ = grid.window_ne
    p = plan(grid.clearance(), (n0, e0), grid.res, (0.51, 0.11), (0.53, 0.12), BARN)
    assert p.status == "at_goal" and p.reaches_goal
    assert p.waypoints_ne == ((0.51, 0.11), (0.53, 0.12))


def _fields(seed: int = 4, fill: float = 0.12) -> tuple[np.ndarray, np.ndarray, bounded._Lower]:
    """(node costs, forbidden cells, lower bounds) of a scanned field, as ``plan``
    builds them with BARN's tuning."""
    grid = scanned(seed, fill)
    c = grid.clearance().ravel()
    unseen = grid.unknown().ravel().astype(np.float64)
    node = 1.0 + BARN.gain * np.clip((BARN.prefer_m - c) / 0.266, 0.0, 1.0) ** 2
    node += BARN.unknown_cost * unseen
    blocked = c < BARN.forbid_m
    node[blocked] = np.inf
    return node, blocked, bounded._Lower(grid.size, 0.05, BARN.unknown_cost, unseen)


def _connected_pairs(blocked: np.ndarray, n: int, count: int, seed: int) -> list[tuple[int, int]]:
    from scipy import ndimage

    labels, _ = ndimage.label(~blocked.reshape(n, n), structure=np.ones((3, 3), dtype=bool))
    flat = labels.ravel()
    rng = np.random.default_rng(seed)
    free = np.flatnonzero(~blocked)
    pairs: list[tuple[int, int]] = []
    while len(pairs) < count:
        a, b = (int(x) for x in rng.choice(free, size=2))
        if a != b and flat[a] == flat[b]:
            pairs.append((a, b))
    return pairs


def _same_route(
    fast: tuple[np.ndarray, np.ndarray], ref: tuple[np.ndarray, np.ndarray], start: int, target: int
) -> bool:
    cell = target
    while cell != start:
        if fast[1][cell] != ref[1][cell] or fast[0][cell] != ref[0][cell]:
            return False
        cell = int(ref[1][cell])
    return True


def test_astar_within_a_route_bound_finds_the_whole_window_route() -> None:
    # The fast path for wide bounds: A* on the reduced weights up to an upper bound of
    # the cost, then Dijkstra over the cells it finds; it must give the reference's
    # route cells and costs whatever the slack of the bound, never falling back.
    node, blocked, lower = _fields()
    n = lower.n
    graph = bounded._Graph(n)
    for start, target in _connected_pairs(blocked, n, 25, 11):
        ref = search._reference(node, n, 0.05, start)
        optimum = float(ref[0][target])
        seen_t = lower.to_seen(target)
        for slack in (1.0, 1.3, 2.5):
            fast = bounded._astar(
                graph, node.reshape(n, n), lower, start, target, optimum * slack, seen_t
            )
            assert fast is not None, (start, target, slack)
            assert _same_route(fast, ref, start, target), (start, target, slack)


def test_the_last_route_joined_to_the_new_ends_bounds_the_cost_from_above() -> None:
    # route_cost is a route's cost: never below the optimum (else the bounded searches
    # would miss the target and fall back), and the optimum itself when the ends are
    # the last route's own.
    node, blocked, lower = _fields()
    n = lower.n
    graph = bounded._Graph(n)
    pairs = _connected_pairs(blocked, n, 30, 12)
    moved_windows = 0
    assert graph.route_cost(node.reshape(n, n), 0.05, (3, -2), *pairs[0]) == math.inf
    for (start, target), (start2, target2) in itertools.pairwise(pairs):
        ref = search._reference(node, n, 0.05, start)
        graph.keep_route(ref[1], (3, -2), start, target)
        again = graph.route_cost(node.reshape(n, n), 0.05, (3, -2), start, target)
        assert again == pytest.approx(float(ref[0][target]), rel=1e-12)
        moved = graph.route_cost(node.reshape(n, n), 0.05, (3, -2), start2, target2)
        optimum = float(search._reference(node, n, 0.05, start2)[0][target2])
        assert moved >= optimum * (1.0 - 1e-12)
        # The window moved one cell north: the route keeps its world cells.
        if graph.route[:, 0].min() - 4 >= 0:
            moved_windows += 1
            graph.keep_route(ref[1], (3, -2), start, target)
            shifted = np.full((n, n), np.inf)
            shifted[:-1] = node.reshape(n, n)[1:]
            assert graph.route_cost(shifted, 0.05, (4, -2), start - n, target - n) == again
    assert moved_windows > 10


def test_each_bounded_path_gives_the_reference_route(monkeypatch: pytest.MonkeyPatch) -> None:
    # _bounded takes the ellipse of a guess or of U, A* or the whole window by the bound
    # it has: force each (a low or a high last ratio, with and without the last route),
    # compare, and check that each path ran.
    node, blocked, lower = _fields(5, 0.2)
    n = lower.n
    graph = bounded._Graph(n)
    pairs = _connected_pairs(blocked, n, 20, 13)
    ran: list[str] = []
    for name in ("_ellipse", "_astar"):
        real = getattr(bounded, name)

        def counted(*args: object, _real: object = real, _name: str = name) -> object:
            out = _real(*args)  # type: ignore[operator]
            ran.append(_name + ("" if out is not None else " failed"))
            return out

        monkeypatch.setattr(bounded, name, counted)
    whole = bounded._Graph.dijkstra

    def counted_dijkstra(self: bounded._Graph, start: int, limit: float) -> object:
        if limit == bounded._LIMIT:
            ran.append("whole")
        return whole(self, start, limit)

    monkeypatch.setattr(bounded._Graph, "dijkstra", counted_dijkstra)
    for (start, target), (prev_s, prev_t) in zip(pairs, pairs[::-1], strict=True):
        ref = search._reference(node, n, 0.05, start)
        prev = search._reference(node, n, 0.05, prev_s)
        for ratio, route in ((1.0, False), (1.0, True), (3.0, True), (3.0, False)):
            graph.ratio = ratio
            graph.route = np.zeros((0, 2), dtype=np.int64)
            if route:
                graph.keep_route(prev[1], (0, 0), prev_s, prev_t)
            fast = bounded._bounded(graph, node, lower, start, target)
            assert _same_route(fast, ref, start, target), (start, target, ratio, route)
    assert {"_ellipse", "_ellipse failed", "_astar", "whole"} <= set(ran), sorted(set(ran))


def test_an_ellipse_route_dearer_than_its_bound_is_not_taken() -> None:
    # A dear band (node cost 5, passable) across the straight line, a free way round it
    # outside the narrow ellipse of a low last ratio: the ellipse's own route (through
    # the band) costs more than its bound, so the optimum may lie outside it and the
    # search must go on (it is the way round).
    n = 240
    node = np.ones((n, n))
    node[60:181, 100:130] = 5.0
    lower = bounded._Lower(n, 0.05, 0.0, None)
    graph = bounded._Graph(n)
    start, target = 120 * n + 20, 120 * n + 220
    ref = search._reference(node.ravel(), n, 0.05, start)
    cell, rows = target, []
    while cell != start:
        rows.append(cell // n)
        cell = int(ref[1][cell])
    assert min(rows) < 60 or max(rows) > 180  # the optimum goes round the band
    graph.ratio = 1.0
    fast = bounded._bounded(graph, node.ravel(), lower, start, target)
    assert _same_route(fast, ref, start, target)


@pytest.mark.parametrize("shape", ["wall", "cup"])
def test_astar_keeps_a_route_that_leads_away_from_the_target(shape: str) -> None:
    # A* keeps the cells with d(start, v) + h(v) <= the optimum. On a route round a wall
    # across the straight line, or out of a cup open away from the target, h rises along
    # the way: a set that counted h twice lost those cells and A* gave up (the whole
    # window was searched after it).
    n = 240
    node = np.ones((n, n))
    node[40:201, 120] = np.inf  # a wall across the line start-target
    if shape == "cup":  # and a cup round the start, open to the west
        node[80, 20:61] = node[160, 20:61] = node[80:161, 60] = np.inf
    graph = bounded._Graph(n)
    start, target = 120 * n + 40, 120 * n + 220
    ref = search._reference(node.ravel(), n, 0.05, start)
    optimum = float(ref[0][target])
    lower = bounded._Lower(n, 0.05, 0.0, None)
    for slack in (1.0, 1.3, 2.5):
        fast = bounded._astar(graph, node, lower, start, target, optimum * slack, math.inf)
        assert fast is not None, slack
        assert _same_route(fast, ref, start, target), slack


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_astar_heuristic_is_consistent_over_unknown_space(seed: int) -> None:
    # h(u) <= w(u, v) + h(v) on every edge, with the unknown cells' extra cost counted
    # near a target deep in unknown space: a heuristic that is not consistent would let
    # A* settle a cell too early and drop cells of the optimal route from its set.
    rng = np.random.default_rng(seed)
    n, res, u = 120, 0.05, 2.0
    unseen = np.ones((n, n))
    unseen[: int(rng.integers(20, 60)), :] = 0.0  # seen: the rows nearer the rover
    unseen[rng.random((n, n)) < 0.002] = 0.0  # and a few scattered seen cells
    node = 1.0 + 4.0 * rng.random((n, n)) ** 4 + u * unseen
    lower = bounded._Lower(n, res, u, unseen.ravel())
    deep = rng.permutation(np.flatnonzero(unseen.ravel() > 0.5))[:400]
    targets = [int(t) for t in deep if lower.to_seen(int(t)) > 6.0][:3]
    assert len(targets) == 3  # targets deep in unknown space: the unknown term counts
    for target in targets:
        ti, tj = divmod(target, n)
        octile = bounded._octiles(n)[np.abs(np.arange(n) - ti)][:, np.abs(np.arange(n) - tj)]
        seen_t = lower.to_seen(target)
        h = bounded._heuristic(octile, u, seen_t) * res
        assert h[ti, tj] == 0.0
        for di, dj in bounded._MOVES:
            a = (slice(max(-di, 0), n - max(di, 0)), slice(max(-dj, 0), n - max(dj, 0)))
            b = (slice(max(di, 0), n - max(-di, 0)), slice(max(dj, 0), n - max(-dj, 0)))
            w = math.hypot(di, dj) * 0.5 * res * (node[a] + node[b])
            assert np.all(h[a] <= w + h[b] + 1e-12), (di, dj)


def test_astar_with_unknown_space_finds_the_whole_window_route() -> None:
    # A target in unknown space, its heuristic counting the unknown cost: the route is
    # the reference's at every slack of the bound.
    n = 240
    unseen = np.ones((n, n))
    unseen[:, :140] = 0.0  # seen up to column 140, the target at 220
    node = 1.0 + 2.0 * unseen
    node[40:201, 100] = np.inf  # a wall in the seen part
    lower = bounded._Lower(n, 0.05, 2.0, unseen.ravel())
    graph = bounded._Graph(n)
    start, target = 120 * n + 40, 130 * n + 220
    ref = search._reference(node.ravel(), n, 0.05, start)
    optimum = float(ref[0][target])
    seen_t = lower.to_seen(target)
    assert seen_t == 81.0  # the nearest seen column is 139
    for slack in (1.0, 1.3, 2.5):
        fast = bounded._astar(graph, node, lower, start, target, optimum * slack, seen_t)
        assert fast is not None, slack
        assert _same_route(fast, ref, start, target), slack


# -- the straightening: the farthest candidates first, a block at a time -------------


def every_candidate(
    cells: np.ndarray, cost: np.ndarray, node: np.ndarray, res: float
) -> np.ndarray:
    m = cells.shape[0]
    keep, a = [0], 0
    pos = cells.astype(np.float64)
    while a < m - 1:
        js = np.arange(a + 1, min(m, a + 1 + _PULL_REACH))
        seg = pos[js] - pos[a]
        length = np.hypot(seg[:, 0], seg[:, 1])
        t = np.linspace(0.0, 1.0, int(2.0 * length.max()) + 2)
        ii = np.rint(pos[a, 0] + np.outer(seg[:, 0], t)).astype(np.int64)
        jj = np.rint(pos[a, 1] + np.outer(seg[:, 1], t)).astype(np.int64)
        mean = node[ii, jj].mean(axis=1)
        with np.errstate(invalid="ignore"):
            ok = mean * length * res <= cost[js] - cost[a] + 1e-9
        a = int(js[ok].max()) if ok.any() else a + 1
        keep.append(a)
    return np.asarray(keep, dtype=np.int64)


def test_the_routes_of_searches_in_clutter_keep_the_same_vertices() -> None:
    node, blocked, lower = _fields()
    n = lower.n
    grid_node = node.reshape(n, n)
    for start, target in _connected_pairs(blocked, n, 30, 21):
        dist, pred = search._reference(node, n, 0.05, start)
        nodes = [target]
        while nodes[-1] != start:
            nodes.append(int(pred[nodes[-1]]))
        path = np.asarray(nodes[::-1], dtype=np.int64)
        cells = np.stack(np.divmod(path, n), axis=1)
        cost = dist[path]
        expected = every_candidate(cells, cost, grid_node, 0.05)
        assert np.array_equal(_pull(cells, cost, grid_node, 0.05), expected), (start, target)


@pytest.mark.parametrize("seed", range(6))
def test_random_walks_keep_the_same_vertices(seed: int) -> None:
    # Walks of straight runs in random directions over cheap cells, dear cells round
    # them: legs that cut a corner cost more than the walk, so the farthest block of
    # candidates often has none that fits and the vertices are many.
    rng = np.random.default_rng(seed)
    n = 400
    node = 2.0 + 3.0 * rng.random((n, n))
    node[rng.random((n, n)) < 0.01] = np.inf
    moves = np.array([(1, 0), (1, 1), (1, -1), (0, 1), (0, -1)])  # northwards: no loops
    pos, cells = np.array([0, n // 2]), []
    for _ in range(14):
        step = moves[rng.integers(len(moves))]
        for _ in range(int(rng.integers(15, 40))):
            pos = np.clip(pos + step, 0, n - 1)
            cells.append(pos.copy())
    walk = np.asarray(cells)
    walk = walk[np.concatenate([[True], np.any(np.diff(walk, axis=0) != 0, axis=1)])]
    node[walk[:, 0], walk[:, 1]] = 1.0
    step_len = np.hypot(*np.diff(walk, axis=0).T)
    ends = node[walk[:-1, 0], walk[:-1, 1]] + node[walk[1:, 0], walk[1:, 1]]
    cost = np.concatenate([[0.0], np.cumsum(step_len * 0.5 * 0.05 * ends)])
    expected = every_candidate(walk, cost, node, 0.05)
    assert expected.size >= 3
    assert np.array_equal(_pull(walk, cost, node, 0.05), expected)


@pytest.mark.parametrize("seed", range(4))
def test_the_nearest_reachable_cell_is_the_nearest_then_cheapest_then_first(seed: int) -> None:
    # The definition as a sort: by distance to the goal, then cost, then index.
    rng = np.random.default_rng(seed)
    n = 60
    gi, gj = 30, 30
    cells = rng.choice(n * n, size=900, replace=False)
    ci, cj = np.divmod(cells, n)
    ring = [(gi - 3) * n + gj, gi * n + gj - 3, gi * n + gj + 3, (gi + 3) * n + gj]
    # None nearer than 3 cells; the four at 3 all reachable, two of them equally cheap.
    reach = np.union1d(cells[np.hypot(ci - gi, cj - gj) > 3.0], ring)
    dist = np.full(n * n, np.inf)
    dist[reach] = rng.integers(0, 4, size=reach.size) * 0.5  # many equal costs
    dist[ring] = [2.0, 1.0 + seed % 2, 1.0, 1.0 + (seed + 1) % 2]
    blocked = np.zeros(n * n, dtype=bool)
    ri, rj = np.divmod(reach, n)
    far = np.hypot(ri - gi, rj - gj)
    expected = int(reach[np.lexsort((dist[reach], far))[0]])
    assert search._nearest(blocked, n, gi, gj, dist, reach) == ("enclosed", expected)


def test_a_goal_equally_near_two_reachable_cells_gets_the_reference_route() -> None:
    # A goal inside a wall's band, on its axis of symmetry: the reachable cells nearest
    # it are a pair, one each side; the cheaper to reach (the rover's side) wins.
    n, res = 240, 0.05
    clearance = np.full((n, n), 5.0)
    rows, cols = np.mgrid[0:n, 0:n]
    d_wall = np.hypot(np.maximum(np.abs(rows - 120) - 30, 0), np.abs(cols - 160)) * res
    clearance = np.minimum(clearance, d_wall)  # a wall 61 cells long across column 160
    corner = (0.0, 0.0)
    goal = ((120 + 0.5) * res, (160 + 0.5) * res)  # on the wall
    ends = set()
    for start in (((100 + 0.5) * res, (40 + 0.5) * res), ((140 + 0.5) * res, (220 + 0.5) * res)):
        fast = plan(clearance, corner, res, start, goal, PENALTY)
        ref = plan(clearance, corner, res, start, goal, PENALTY, reference=True)
        assert fast.status == "goal_blocked"
        assert same(fast, ref)
        ends.add(round(fast.waypoints_ne[-1][1] / res))
    assert ends == {152, 168}  # each side's cell, from its side


@pytest.mark.parametrize("density", [0.5, 0.01, 0.0005, 0.0])
def test_the_nearest_seen_cell_is_found_from_any_cell(density: float) -> None:
    # to_seen searches a growing box round the cell; its answer must be the minimum
    # over every seen cell of the window, from the middle, the edges and the corners.
    rng = np.random.default_rng(int(density * 1e4))
    n = 240
    unseen = (rng.random(n * n) >= density).astype(np.float64)
    lower = bounded._Lower(n, 0.05, 2.0, unseen)
    seen = np.flatnonzero(unseen < 0.5)
    cells = [0, n - 1, n * n - 1, n * (n - 1), 120 * n + 120, *rng.integers(0, n * n, 40)]
    for cell in cells:
        if seen.size == 0:
            assert lower.to_seen(int(cell)) == math.inf
            continue
        si, sj = np.divmod(seen, n)
        i, j = divmod(int(cell), n)
        expected = float(bounded._octile(np.abs(si - i), np.abs(sj - j)).min())
        assert lower.to_seen(int(cell)) == expected, (density, cell)


def test_the_lower_bound_over_a_box_is_the_tables() -> None:
    # between's column-by-row path computes the octile formula in place; it must be
    # the octile table's values (and the unknown term on them), bit for bit.
    rng = np.random.default_rng(3)
    n = 240
    lower = bounded._Lower(n, 0.05, 2.0, np.ones(n * n))
    table = bounded._octiles(n)
    for _ in range(20):
        si, sj = (int(x) for x in rng.integers(0, n, 2))
        i0, i1 = sorted(int(x) for x in rng.integers(0, n, 2))
        j0, j1 = sorted(int(x) for x in rng.integers(0, n, 2))
        a = np.abs(np.arange(i0, i1 + 1)[:, None] - si)
        b = np.abs(np.arange(j0, j1 + 1)[None, :] - sj)
        seen_m = float(rng.uniform(0.0, 60.0))
        o = table[a, b]
        expected = (o + 2.0 * np.maximum(np.minimum(o, seen_m) - 1.0, 0.0)) * 0.05
        if seen_m <= 1.0:
            expected = o * 0.05
        assert np.array_equal(lower.between(a, b, seen_m), expected)


def test_a_seen_cell_just_outside_the_first_box_is_nearer_than_one_inside() -> None:
    # From (100, 100): (108, 103) lies in the first box (8 cells) at octile 9.24;
    # (109, 100) lies outside it at 9. The box must grow before answering.
    n = 240
    unseen = np.ones((n, n))
    unseen[108, 103] = unseen[109, 100] = 0.0
    lower = bounded._Lower(n, 0.05, 2.0, unseen.ravel())
    assert lower.to_seen(100 * n + 100) == 9.0


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_the_ellipse_lower_bound_with_the_unknown_depth_never_exceeds_a_route(seed: int) -> None:
    # The ellipse keeps the cells c with lower(start, c) + lower(c, target) <= the bound;
    # counting the unknown cells round c (their depth) must keep that sum at most the
    # cheapest route through c, d(start, c) + d(c, target), on every cell: maps seen
    # near the rover, with scattered seen cells and walls, targets deep in unknown space.
    rng = np.random.default_rng(seed)
    n, res, u = (120 if seed < 4 else 118), 0.05, 2.0  # 118: blocks past the window's edge
    unseen = np.ones((n, n))
    unseen[: int(rng.integers(15, 50)), :] = 0.0
    unseen[rng.random((n, n)) < 0.001] = 0.0
    # Node costs at their least (1, and 1 + u unknown) but for a few dearer cells and
    # walls: routes as cheap as the bound allows, so that a bound too high shows.
    node = 1.0 + u * unseen
    node[rng.random((n, n)) < 0.02] += 3.0
    node[rng.random((n, n)) < 0.01] = np.inf
    lower = bounded._Lower(n, res, u, unseen.ravel())
    free = np.flatnonzero(np.isfinite(node.ravel()))
    starts = [int(s) for s in free if s < 10 * n][:2]
    targets = [int(t) for t in rng.permutation(free) if lower.to_seen(int(t)) > 8.0][:2]
    assert len(starts) == 2 and len(targets) == 2
    rows = np.arange(n)
    depth = lower.depth(rows, rows)
    assert depth is not None and depth.max() >= 12.0  # deep unknown space: the term counts
    deeper = 0
    for start in starts:
        d_start = search._reference(node.ravel(), n, res, start)[0].reshape(n, n)
        si, sj = divmod(start, n)
        for target in targets:
            d_target = search._reference(node.ravel(), n, res, target)[0].reshape(n, n)
            ti, tj = divmod(target, n)
            seen_s, seen_t = lower.to_seen(start), lower.to_seen(target)
            a_s, b_s = np.abs(rows - si)[:, None], np.abs(rows - sj)[None, :]
            a_t, b_t = np.abs(rows - ti)[:, None], np.abs(rows - tj)[None, :]
            bound = lower.between_cells(a_s, b_s, seen_s, depth) + lower.between_cells(
                a_t, b_t, seen_t, depth
            )
            exact = d_start + d_target
            reach = np.isfinite(exact)
            assert np.all(bound[reach] <= exact[reach] * (1.0 + 1e-12)), (start, target)
            plain = lower.between(a_s, b_s, seen_s) + lower.between(a_t, b_t, seen_t)
            assert np.all(bound >= plain - 1e-12)  # never below the plain bound
            deeper += int(np.count_nonzero(bound[reach] > plain[reach] + res))
    assert deeper > 1000  # the depth raises the bound on many reachable cells


def test_the_unknown_depth_bound_is_met_by_a_straight_route_into_unknown_space() -> None:
    # Seen rows above, unknown below, a straight column from the start into unknown
    # space: the route along it costs the bound but for the half edge that enters the
    # unknown cells (u / 2 x res), so a bound that drops the "less one" at either end
    # exceeds it on the column's cells (the target's end on the seen ones, the cell's
    # own deeper down).
    n, res, u = 120, 0.05, 2.0
    unseen = np.ones((n, n))
    unseen[:48, :] = 0.0  # ends on a block's edge: the depth is exact on the column
    node = 1.0 + u * unseen
    lower = bounded._Lower(n, res, u, unseen.ravel())
    start, target = 10 * n + 60, 100 * n + 60
    d_start = search._reference(node.ravel(), n, res, start)[0].reshape(n, n)
    d_target = search._reference(node.ravel(), n, res, target)[0].reshape(n, n)
    rows = np.arange(n)
    depth = lower.depth(rows, rows)
    assert depth is not None
    bound = lower.between_cells(
        np.abs(rows - 10)[:, None], np.abs(rows - 60)[None, :], lower.to_seen(start), depth
    ) + lower.between_cells(
        np.abs(rows - 100)[:, None], np.abs(rows - 60)[None, :], lower.to_seen(target), depth
    )
    exact = d_start + d_target
    assert np.all(bound <= exact * (1.0 + 1e-12))
    # On the column's seen cells the bound is the route's cost less the half edge.
    gap = exact[10:48, 60] - bound[10:48, 60]
    assert np.all(gap <= 0.5 * u * res + 1e-9), gap


@pytest.mark.parametrize("n", [118, 120])
def test_the_unknown_depth_is_at_most_the_distance_to_the_nearest_seen_cell_less_one(
    n: int,
) -> None:
    # The depth against the exact octile distance to the nearest seen cell (Dijkstra
    # from every seen cell over the 8-connected grid), on every cell: seen cells in a
    # band, scattered, and alone in the last rows and columns, which a window of 118
    # cells puts in blocks that run past its edge.
    rng = np.random.default_rng(n)
    unseen = np.ones((n, n))
    unseen[:20, :] = 0.0
    unseen[rng.random((n, n)) < 0.0005] = 0.0
    unseen[n - 1, 30] = unseen[n - 2, 90] = unseen[70, n - 1] = 0.0
    lower = bounded._Lower(n, 0.05, 2.0, unseen.ravel())
    _, dst, length, indptr = search._structure(n)
    graph = search.csr_matrix((length, dst, indptr), shape=(n * n, n * n))
    exact = search.dijkstra(
        graph, directed=True, indices=np.flatnonzero(unseen.ravel() < 0.5), min_only=True
    ).reshape(n, n)
    rows = np.arange(n)
    depth = lower.depth(rows, rows)
    assert depth is not None
    assert np.all(depth <= np.maximum(exact - 1.0, 0.0) + 1e-9)
    assert depth.max() >= 20.0  # and it counts: deep unknown space reads deep
    assert depth[n - 1, 30] == depth[n - 1, 90] == depth[70, n - 1] == 0.0
