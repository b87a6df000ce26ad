"""The bounded search under ``planner.search.plan``: Dijkstra (scipy.sparse.csgraph) over a
set of cells that holds every optimal route, on a graph built once per size.

Its routes (cells and costs) are those of Dijkstra over the whole window
(``search.plan(reference=True)``); ``_bounded`` says how the set is chosen.
"""

from __future__ import annotations

import functools
import math
import threading
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import ndimage  # type: ignore[import-untyped]
from scipy.sparse import csr_matrix  # type: ignore[import-untyped]
from scipy.sparse.csgraph import dijkstra  # type: ignore[import-untyped]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_MOVES = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


_SLACK = 1e-9  # relative: a bound keeps every cell within rounding of an optimal route
# The bound: the last search's cost over its lower bound, x 1.2; beyond 4 the set is
# most of the window, which is then searched whole at once.
_BOUND_MARGIN, _BOUND_MAX = 1.2, 4.0
_ELLIPSE_MAX = 1.6  # U over the lower bound beyond this: the ellipse of U at once
# No last route to bound the cost and the ellipse too narrow (the route was cut off):
# A* up to this many times the lower bound (BARN's routes cost up to 2.4 times).
_ASTAR_RATIO = 2.5
_LIMIT = float(np.finfo(np.float64).max)  # finite: scipy then never queues an inf edge
_DEPTH_BLOCK = 4  # cells per side of the blocks the unknown depth is measured on


class _Graph:
    """The n x n grid's 8-connected graph for the bounded search, built once per thread
    and size: each cell has its eight edges in ``_MOVES`` order (the reference's order),
    a move off the grid leading to an extra cell N = n^2 at an infinite cost (under a
    finite limit scipy never queues it), so that the weights are whole-array slices.
    Each search writes the weights of the edges out of the box it lets Dijkstra scan,
    every edge leaving the box at +inf; the others keep stale values, which it never
    reads (their cells are never reached). It also keeps the last route (a bound for
    the next search, ``route_cost``)."""

    def __init__(self, n: int) -> None:
        self.n = n
        idx = np.arange(n * n, dtype=np.int32).reshape(n, n)
        dst = np.full((n, n, len(_MOVES)), n * n, dtype=np.int32)
        for m, (di, dj) in enumerate(_MOVES):
            rows, cols = _valid(n, di, dj)
            dst[rows, cols, m] = idx[
                rows.start + di : rows.stop + di, cols.start + dj : cols.stop + dj
            ]
        count = n * n * len(_MOVES)
        indptr = np.concatenate([np.arange(0, count + 1, len(_MOVES)), [count]]).astype(np.int32)
        self.matrix = csr_matrix(
            (np.full(count, np.inf), dst.ravel(), indptr), shape=(n * n + 1, n * n + 1)
        )
        self.data = self.matrix.data[:count].reshape(n, n, len(_MOVES))
        # The last bounded search's cost over its lower bound: where the next starts
        # (consecutive re-plans are alike). It only sets how fast a search is.
        self.ratio = 1.0
        # The last route's cells as (row, column) of the world's cell lattice (a window
        # that moves keeps them): joined to the next start and target, a bound.
        self.route = np.zeros((0, 2), dtype=np.int64)

    def keep_route(self, pred: IntArray, offset: tuple[int, int], start: int, target: int) -> None:
        cells = [target]
        while cells[-1] != start and len(cells) <= self.n * self.n:
            cells.append(int(pred[cells[-1]]))
        flat = np.asarray(cells[::-1], dtype=np.int64)
        self.route = np.stack(np.divmod(flat, self.n), axis=1) + np.asarray(offset)

    def route_cost(
        self, node: FloatArray, res: float, offset: tuple[int, int], start: int, target: int
    ) -> float:
        """The cost of a route from ``start`` to ``target``: straight 8-connected legs
        from the start to the last route's nearest cell, along it, and on to the target;
        +inf without a last route or when a cell of it is forbidden or off the window."""
        if self.route.shape[0] == 0:
            return math.inf
        n = self.n
        old = self.route - np.asarray(offset)
        s = np.array(divmod(start, n))
        t = np.array(divmod(target, n))
        join = int(np.abs(old - s).max(axis=1).argmin())
        cells = np.concatenate([_line(s, old[join]), old[join:], _line(old[-1], t)])
        if cells.min() < 0 or cells.max() >= n:
            return math.inf
        step = np.abs(np.diff(cells, axis=0))
        move = step.max(axis=1) > 0
        a, b = cells[:-1][move], cells[1:][move]
        length = np.where(step[move].min(axis=1) > 0, math.sqrt(2.0), 1.0)
        w = length * (0.5 * res) * (node[a[:, 0], a[:, 1]] + node[b[:, 0], b[:, 1]])
        return float(w.sum())

    def fill(
        self,
        res: float,
        node: FloatArray,
        corner: tuple[int, int],
        h: FloatArray | None = None,
    ) -> None:
        """Weights of the edges out of a box of cells, its corner cell ``corner``, its
        node costs ``node`` (every cell outside the box counts as +inf: never entered):
        length x res / 2 x (sum of the end cells' costs), bit for bit the reference's;
        with ``h`` (A*'s heuristic over the box) the reduced weights, w + h(v) - h(u),
        at least 0."""
        bi, bj = node.shape
        pad = np.full((bi + 2, bj + 2), np.inf)
        pad[1:-1, 1:-1] = node
        if h is not None:
            h_pad = np.zeros((bi + 2, bj + 2))
            h_pad[1:-1, 1:-1] = h
        # Move by move into contiguous planes, then one transposing copy into the
        # CSR's cell-major layout (a plane written straight into it strides by 8).
        planes = np.empty((len(_MOVES), bi, bj))
        for m, (di, dj) in enumerate(_MOVES):
            far = (slice(1 + di, 1 + di + bi), slice(1 + dj, 1 + dj + bj))
            w = planes[m]
            np.add(pad[far], node, out=w)
            w *= math.hypot(di, dj) * (0.5 * res)
            if h is not None:
                w += h_pad[far]
                w -= h
        if h is not None:
            np.maximum(planes, 0.0, out=planes)  # rounding: h is consistent
        out = self.data[corner[0] : corner[0] + bi, corner[1] : corner[1] + bj]
        np.copyto(out, planes.transpose(1, 2, 0))

    def dijkstra(self, start: int, limit: float) -> tuple[FloatArray, IntArray]:
        dist, pred, _ = dijkstra(
            self.matrix,
            directed=True,
            indices=start,
            return_predecessors=True,
            min_only=True,
            limit=limit,
        )
        return dist[:-1], pred[:-1]


def _valid(n: int, di: int, dj: int) -> tuple[slice, slice]:
    """The rows and columns of the cells whose move (di, dj) stays on the n x n grid."""
    return slice(max(-di, 0), n - max(di, 0)), slice(max(-dj, 0), n - max(dj, 0))


_graphs = threading.local()


def _graph(n: int) -> _Graph:
    cache: dict[int, _Graph] = _graphs.__dict__.setdefault("by_size", {})
    if n not in cache:
        cache.clear()
        cache[n] = _Graph(n)
    return cache[n]


class _Lower:
    """Lower bounds of route costs on the n x n search grid. Every edge costs at least
    its length x res (node costs are >= 1), and ``unknown_cost`` more per length on
    unknown cells, half of it on an edge from a seen cell into one: a route from p to q
    costs at least, in cells x res, octile(p, q) (the shortest 8-connected length) plus
    unknown_cost x (min(octile(p, q), the octile distance from q to the nearest seen
    cell) - 1), the length it must run on unknown cells to reach q, less the half edge
    (at most a cell) that enters them (the same from p's side)."""

    def __init__(
        self,
        n: int,
        res: float,
        unknown_cost: float,
        unseen: FloatArray | None,
        offset: tuple[int, int] = (0, 0),
    ) -> None:
        self.n, self.res = n, res
        self.offset = offset  # the window's corner cell on the world's lattice
        self.unknown_cost = unknown_cost if unseen is not None else 0.0
        self.seen = None if unseen is None else (np.asarray(unseen) < 0.5).reshape(n, n)
        self.any_seen = self.seen is not None and bool(self.seen.any())
        self._depth: FloatArray | None = None  # per block, cells (``depth``)

    def to_seen(self, cell: int) -> float:
        """The octile distance (cells) from ``cell`` to the nearest seen cell: the
        nearest within a box round it, grown until no cell outside can be nearer (one
        r cells away in rows or columns is at least r away in octile distance)."""
        if self.seen is None or not self.any_seen:
            return math.inf
        n = self.n
        i, j = divmod(cell, n)
        r = 8
        while True:
            i0, j0 = max(i - r, 0), max(j - r, 0)
            si, sj = np.nonzero(self.seen[i0 : i + r + 1, j0 : j + r + 1])
            whole = i0 == 0 and j0 == 0 and i + r >= n - 1 and j + r >= n - 1
            if si.size:
                near = float(_octile(np.abs(si + i0 - i), np.abs(sj + j0 - j)).min())
                if near <= r + 1 or whole:
                    return near
                r = math.ceil(near)  # every cell nearer than that is in this box
            else:
                r *= 2

    def depth(self, rows: IntArray, cols: IntArray) -> FloatArray | None:
        """A lower bound of each cell's octile distance (cells) to the nearest seen cell,
        less one, at least 0, over the box of ``rows`` x ``cols``; None without unknown
        cost or seen cells. From blocks of ``_DEPTH_BLOCK`` cells (a block is seen if a
        cell of it is): a cell whose block is d blocks from the nearest seen block in
        chessboard distance is at least k d - (k - 1) cells from every seen cell in
        chessboard distance, which the octile distance is at least."""
        if self.seen is None or not self.any_seen or self.unknown_cost <= 0.0:
            return None
        k = _DEPTH_BLOCK
        if self._depth is None:
            n, m = self.n, -(-self.n // _DEPTH_BLOCK)
            seen = self.seen
            if m * k != n:  # blocks past the window's edge: no seen cell there
                seen = np.zeros((m * k, m * k), dtype=bool)
                seen[:n, :n] = self.seen
            # A block is seen if a cell of it is: k strided slices or'ed, columns then
            # rows (a reshape's any() over the block axes is seven times slower).
            in_cols = functools.reduce(np.logical_or, (seen[:, c::k] for c in range(k)))
            blocks = functools.reduce(np.logical_or, (in_cols[r::k] for r in range(k)))
            d = ndimage.distance_transform_cdt(~blocks, metric="chessboard")
            self._depth = np.maximum(k * d.astype(np.float64) - k, 0.0)
        return np.asarray(self._depth.take(rows // k, axis=0).take(cols // k, axis=1))

    def between_cells(self, a: IntArray, b: IntArray, seen_m: float, depth: FloatArray) -> Any:
        """``between`` for a column ``a`` by a row ``b`` of offsets to cells of ``depth``
        (``depth``'s box), counting the unknown length at the cell's end too: a route
        from p to q runs at least the distance to the nearest seen cell on unknown cells
        from each end, at (1 + unknown_cost) per length but for the half edge (at most a
        cell) that leaves them, unless it runs on unknown cells all the way, every edge at
        (1 + unknown_cost): octile x (1 + unknown_cost x min(1, ends' depths / octile))."""
        o = _octile_box(a, b)
        extra = depth + max(seen_m - 1.0, 0.0)
        np.minimum(extra, o, out=extra)
        extra *= self.unknown_cost
        o += extra
        o *= self.res
        return o

    def between(self, a: Any, b: Any, seen_m: float) -> Any:
        """Lower bound, cells x res, of a route over offsets (a, b) (integers in [0, n))
        to a cell whose nearest seen cell is ``seen_m`` cells away (an end of the route)."""
        if np.ndim(a) == 2 and np.shape(a)[1] == 1 and np.shape(b)[0] == 1:
            o = _octile_box(a, b)  # a column by a row: in place, not from the table
            if self.unknown_cost > 0.0 and seen_m > 1.0:
                extra = np.minimum(o, seen_m)
                extra -= 1.0
                np.maximum(extra, 0.0, out=extra)
                extra *= self.unknown_cost
                o += extra
            o *= self.res
            return o
        o = _octiles(self.n)[a, b]
        if self.unknown_cost > 0.0 and seen_m > 1.0:
            o = o + self.unknown_cost * np.maximum(np.minimum(o, seen_m) - 1.0, 0.0)
        return o * self.res


def _bounded(
    graph: _Graph,
    node: FloatArray,
    lower: _Lower,
    start: int,
    target: int,
    route_cost: float | None = None,
) -> tuple[FloatArray, IntArray]:
    """Dijkstra from ``start`` to a reachable ``target`` over a bounded set of cells
    whose route cells and costs are those of Dijkstra over the whole window.

    A bound B on the route's cost: the target's lower bound times the last search's
    ratio of cost to lower bound (with a margin), or, when lower, the cost U of the
    last route joined to this start and target (``_Graph.route_cost``: a route, so
    U >= the optimum). The set: the cells whose lower bounds from the start and to
    the target (``_Lower``) sum to at most B (an ellipse; if the target's cost comes
    out above B, B was too low). With U known, the ellipse of B when it is narrow
    (U over the lower bound at most ``_ELLIPSE_MAX``), else or when B was too low the
    ellipse of U, which holds every optimal route. No U (the last route is cut off,
    which is when the cost jumps): the ellipse of B, then A* (Dijkstra on the reduced
    weights w(u, v) - h(u) + h(v), ``_heuristic``) up to ``_ASTAR_RATIO`` times the
    lower bound, which gives the optimum D and the cells v with d(start, v) + h(v) <=
    D. Every cell of an optimal route is in either set, so Dijkstra on the true
    weights over it finds the whole window's route. All failing: the whole window.
    (Against A* bounded by U, the ellipse of U costs a third less on BARN's re-plans:
    one Dijkstra instead of two, and its weights without the heuristic's.)"""
    n, res = lower.n, lower.res
    si, sj = divmod(start, n)
    ti, tj = divmod(target, n)
    seen_s, seen_t = lower.to_seen(start), lower.to_seen(target)
    low = float(lower.between(abs(si - ti), abs(sj - tj), max(seen_s, seen_t)))
    grid_node = node.reshape(n, n)
    if route_cost is None:
        route_cost = graph.route_cost(grid_node, res, lower.offset, start, target)
    upper = route_cost * (1.0 + _SLACK)
    bound = min(low * max(graph.ratio * _BOUND_MARGIN, 1.0), upper)
    done: tuple[FloatArray, IntArray] | None = None
    if math.isfinite(upper):
        if upper < low * _BOUND_MAX:
            if bound < upper <= low * _ELLIPSE_MAX:  # the guess first: a smaller ellipse
                done = _ellipse(graph, grid_node, lower, start, target, bound, seen_s, seen_t)
            if done is None:  # U bounds the optimum: this ellipse holds its routes
                done = _ellipse(graph, grid_node, lower, start, target, upper, seen_s, seen_t)
    else:
        if bound < low * _BOUND_MAX:
            done = _ellipse(graph, grid_node, lower, start, target, bound, seen_s, seen_t)
        if done is None and bound < low * _ASTAR_RATIO:
            done = _astar(graph, grid_node, lower, start, target, low * _ASTAR_RATIO, seen_t)
    if done is None:
        graph.fill(res, grid_node, (0, 0))
        done = graph.dijkstra(start, _LIMIT)
    dist, pred = done
    graph.ratio = float(dist[target]) / low if low > 0.0 else graph.ratio
    graph.keep_route(pred, lower.offset, start, target)
    return dist, pred


def _ellipse(
    graph: _Graph,
    grid_node: FloatArray,
    lower: _Lower,
    start: int,
    target: int,
    bound: float,
    seen_s: float,
    seen_t: float,
) -> tuple[FloatArray, IntArray] | None:
    """Dijkstra over the cells whose lower bounds from the start and to the target sum
    to at most ``bound``; None when the target's cost is above it."""
    n, res = lower.n, lower.res
    si, sj = divmod(start, n)
    ti, tj = divmod(target, n)
    limit = bound * (1.0 + _SLACK)
    i0, i1, j0, j1 = _box(n, si, sj, ti, tj, limit / res)
    ii = np.arange(i0, i1 + 1)[:, None]
    jj = np.arange(j0, j1 + 1)[None, :]
    depth = lower.depth(ii[:, 0], jj[0])
    if depth is None:
        sum_lb = lower.between(np.abs(ii - si), np.abs(jj - sj), seen_s) + lower.between(
            np.abs(ii - ti), np.abs(jj - tj), seen_t
        )
    else:  # the unknown cells' extra cost near each cell too: deep unknown space is out
        sum_lb = lower.between_cells(
            np.abs(ii - si), np.abs(jj - sj), seen_s, depth
        ) + lower.between_cells(np.abs(ii - ti), np.abs(jj - tj), seen_t, depth)
    inside = sum_lb <= limit
    if not inside[si - i0, sj - j0]:  # the bound is below the start's own: no route in it
        return None
    rows, cols = np.flatnonzero(inside.any(axis=1)), np.flatnonzero(inside.any(axis=0))
    # The ellipse's own bounding box (the octile box is loose across the diagonal).
    k0, k1, l0, l1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    box_node = grid_node[i0 + k0 : i0 + k1, j0 + l0 : j0 + l1]
    graph.fill(res, np.where(inside[k0:k1, l0:l1], box_node, np.inf), (i0 + k0, j0 + l0))
    dist, pred = graph.dijkstra(start, limit)
    return (dist, pred) if dist[target] <= bound else None


def _astar(
    graph: _Graph,
    grid_node: FloatArray,
    lower: _Lower,
    start: int,
    target: int,
    upper: float,
    seen_t: float,
) -> tuple[FloatArray, IntArray] | None:
    """A* limited to ``upper``, then Dijkstra over the cells it finds within rounding of
    d(start, v) + h(v) <= the optimum; None when the target costs more than ``upper``
    (or rounding defeats the slack). ``seen_t``: the octile distance (cells) from the
    target to the nearest seen cell (``_heuristic``)."""
    n, res = graph.n, lower.res
    si, sj = divmod(start, n)
    ti, tj = divmod(target, n)
    i0, i1, j0, j1 = _box(n, si, sj, ti, tj, upper / res)
    o = _octiles(n)[np.abs(np.arange(i0, i1 + 1) - ti)][:, np.abs(np.arange(j0, j1 + 1) - tj)]
    h = _heuristic(o, lower.unknown_cost, seen_t) * res
    h_start = float(h[si - i0, sj - j0])
    graph.fill(res, grid_node[i0 : i1 + 1, j0 : j1 + 1], (i0, j0), h)
    reduced, _ = graph.dijkstra(start, upper * (1.0 + _SLACK) - h_start)
    if not math.isfinite(reduced[target]):
        return None
    cost = float(reduced[target]) + h_start
    box_reduced = reduced.reshape(n, n)[i0 : i1 + 1, j0 : j1 + 1]
    # The reduced distance is d(start, v) + h(v) - h(start): the cells of every optimal
    # route have d + h <= the optimum.
    within = box_reduced + h_start <= cost * (1.0 + _SLACK) + h_start * _SLACK
    ii, jj = np.nonzero(within)
    k0, k1, l0, l1 = int(ii.min()), int(ii.max()) + 1, int(jj.min()), int(jj.max()) + 1
    sub = np.where(within[k0:k1, l0:l1], grid_node[i0 + k0 : i0 + k1, j0 + l0 : j0 + l1], np.inf)
    graph.fill(res, sub, (i0 + k0, j0 + l0))
    dist, pred = graph.dijkstra(start, cost * (1.0 + 2.0 * _SLACK) + h_start * _SLACK)
    return (dist, pred) if math.isfinite(dist[target]) else None


def _heuristic(octile: FloatArray, unknown_cost: float, seen_t: float) -> FloatArray:
    """A* heuristic, in cells, from the octile distances ``octile`` to the target:
    o + unknown_cost x min(o, S - 1), S = ``seen_t``. Consistent: every cell nearer the
    target than S is unknown (S is the nearest seen cell), so an edge whose ends are both
    there costs (1 + unknown_cost) per length at least, and h changes by at most that
    (octile distances change by at most the edge's length L); an edge from such a cell
    to one S or further away costs at least (1 + unknown_cost / 2) L (one end unknown),
    and the steep part of h it spans, from o >= S - L up to S - 1, is at most
    L - 1 <= L / 2. Elsewhere h grows by the length alone, and every edge costs at least
    that (node costs >= 1)."""
    if unknown_cost <= 0.0 or not seen_t > 1.0:
        return np.array(octile, dtype=np.float64)
    steep = np.minimum(octile, seen_t - 1.0) if math.isfinite(seen_t) else octile
    return np.asarray(octile + unknown_cost * steep, dtype=np.float64)


def _line(a: IntArray, b: IntArray) -> IntArray:
    """The cells of a straight 8-connected leg from cell a to cell b (both included)."""
    k = int(np.abs(b - a).max())
    t = np.linspace(0.0, 1.0, k + 1)[:, None]
    return np.rint(a + t * (b - a)).astype(np.int64)


def _box(n: int, si: int, sj: int, ti: int, tj: int, span: float) -> tuple[int, int, int, int]:
    """Rows and columns (first, last) of the cells whose octile distances from (si, sj)
    and to (ti, tj) sum to at most ``span`` cells: |i - si| + |i - ti| <= span."""
    span += 1.0
    i0 = max(math.ceil((si + ti - span) / 2), 0)
    i1 = min(math.floor((si + ti + span) / 2), n - 1)
    j0 = max(math.ceil((sj + tj - span) / 2), 0)
    j1 = min(math.floor((sj + tj + span) / 2), n - 1)
    return i0, i1, j0, j1


@functools.lru_cache(maxsize=4)
def _octiles(n: int) -> FloatArray:
    """``_octile`` of every offset (a, b) in [0, n)^2, as a table."""
    i = np.arange(n)
    table = np.asarray(_octile(i[:, None], i[None, :]), dtype=np.float64)
    table.flags.writeable = False  # shared by every caller: index it, never write it
    return table


def _octile_box(a: Any, b: Any) -> FloatArray:
    """``_octile`` of a column ``a`` by a row ``b`` of offsets, broadcast and computed
    in place (the table's own values, bit for bit)."""
    a_f, b_f = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    o = np.minimum(a_f, b_f)
    o *= math.sqrt(2.0) - 1.0
    o += np.maximum(a_f, b_f)
    return o


def _octile(a: Any, b: Any) -> Any:
    """The shortest 8-connected length, in cells, of a (a, b) cell offset (a, b >= 0)."""
    return np.maximum(a, b) + (math.sqrt(2.0) - 1.0) * np.minimum(a, b)
