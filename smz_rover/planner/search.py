"""Shortest path with clearance over the local map (scipy.sparse.csgraph.dijkstra).

The search graph is the map (or a coarser grid of ``coarsen`` x ``coarsen`` map cells,
each taking its block's lowest clearance), 8-connected. A cell whose clearance is
below ``block_m`` (the footprint plus a margin) is forbidden; an edge between cells u
and v of length L costs

    L (1 + gain (p(u) + p(v)) / 2),   p = ((prefer - c) / (prefer - block))^2 on [block, prefer]

so that the path is short where there is room and keeps to the middle of a narrow
passage. Unknown cells are free (optimistic). The graph's structure depends only on
the grid's size and is built once; each search only fills in the weights and runs
Dijkstra in compiled code.

No path to the goal (it is enclosed, or itself inside the forbidden band) is a result
(``Plan.status``), with the path to the reachable cell nearest the goal: the rover
stops at the mouth while the caller keeps re-planning.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix  # type: ignore[import-untyped]
from scipy.sparse.csgraph import dijkstra  # type: ignore[import-untyped]

from smz_rover.core.path import Path

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
Status = Literal["ok", "at_goal", "enclosed", "goal_blocked"]

_MOVES = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


@dataclass(frozen=True, slots=True)
class SearchParams:
    block_m: float  # forbidden below this clearance: footprint radius + margin
    prefer_m: float  # no penalty at or above this clearance
    gain: float = 4.0  # weight of the clearance penalty against length
    coarsen: int = 1  # search cells per map cell side
    simplify_m: float = 0.5  # polyline tolerance, in search cells

    def __post_init__(self) -> None:
        if not (0.0 <= self.block_m < self.prefer_m) or not math.isfinite(self.prefer_m):
            raise ValueError(
                f"planner: block_m = {self.block_m}, prefer_m = {self.prefer_m}: "
                "need 0 <= block_m < prefer_m"
            )
        if self.coarsen < 1 or self.gain < 0.0 or self.simplify_m < 0.0:
            raise ValueError(
                f"planner: coarsen = {self.coarsen}, gain = {self.gain}, "
                f"simplify_m = {self.simplify_m}: need coarsen >= 1, gain >= 0, simplify >= 0"
            )


@dataclass(frozen=True, slots=True)
class Plan:
    """A planned route in ``[north, east]`` metres, first point the rover's position.

    ``status``: "ok" (reaches the goal), "at_goal" (nothing to do), "enclosed" (the
    goal is free but unreachable) or "goal_blocked" (the goal is within the forbidden
    band); in the last two the route ends at the reachable cell nearest the goal.
    ``s_m``/``clearance_m``: the map's clearance sampled along the route (for the
    speed governor, ``core.governor``)."""

    status: Status
    waypoints_ne: tuple[tuple[float, float], ...]
    goal_ne: tuple[float, float]
    length_m: float
    s_m: FloatArray
    clearance_m: FloatArray

    @property
    def reaches_goal(self) -> bool:
        return self.status in ("ok", "at_goal")

    def path(self, fillet_radius_m: float) -> Path | None:
        """The route as the path-following law's Path (None: fewer than two points)."""
        if len(self.waypoints_ne) < 2:
            return None
        return Path(self.waypoints_ne, fillet_radius_m)


@functools.lru_cache(maxsize=4)
def _structure(n: int) -> tuple[IntArray, IntArray, FloatArray]:
    """(source, target, length in cells) of every edge of an n x n 8-connected grid,
    sorted by source (CSR order)."""
    idx = np.arange(n * n, dtype=np.int64).reshape(n, n)
    src, dst, length = [], [], []
    for di, dj in _MOVES:
        a = idx[max(-di, 0) : n - max(di, 0), max(-dj, 0) : n - max(dj, 0)]
        b = idx[max(di, 0) : n - max(-di, 0), max(dj, 0) : n - max(-dj, 0)]
        src.append(a.ravel())
        dst.append(b.ravel())
        length.append(np.full(a.size, math.hypot(di, dj)))
    s, d, ln = np.concatenate(src), np.concatenate(dst), np.concatenate(length)
    order = np.argsort(s, kind="stable")
    return s[order], d[order], ln[order]


def coarse_clearance(clearance: FloatArray, k: int) -> FloatArray:
    """Each k x k block's lowest clearance (the window is cropped to whole blocks)."""
    if k == 1:
        return clearance
    n = (clearance.shape[0] // k) * k
    c = clearance[:n, :n].reshape(n // k, k, n // k, k)
    return np.asarray(c.min(axis=(1, 3)), dtype=np.float64)


def plan(
    clearance: FloatArray,
    corner_ne: tuple[float, float],
    resolution_m: float,
    start_ne: tuple[float, float],
    goal_ne: tuple[float, float],
    params: SearchParams,
) -> Plan:
    """Route from ``start_ne`` to ``goal_ne`` over a clearance field (``LocalGrid.
    clearance()``) whose cell (0, 0) has its corner at ``corner_ne``. The goal is
    clamped into the window."""
    k = params.coarsen
    c = coarse_clearance(np.asarray(clearance, dtype=np.float64), k)
    n = c.shape[0]
    res = resolution_m * k
    corner = np.asarray(corner_ne, dtype=np.float64)

    def cell(p: tuple[float, float]) -> tuple[int, int]:
        ij = np.floor((np.asarray(p) - corner) / res).astype(np.int64)
        return int(np.clip(ij[0], 0, n - 1)), int(np.clip(ij[1], 0, n - 1))

    si, sj = cell(start_ne)
    gi, gj = cell(goal_ne)
    start, goal = si * n + sj, gi * n + gj
    flat = c.ravel()
    blocked = flat < params.block_m
    if blocked[start]:
        # The rover is inside the band (pushed there, or the band grew): it may move
        # through cells near it that are no closer to an obstacle than it is.
        ii, jj = np.divmod(np.arange(n * n), n)
        near = np.hypot(ii - si, jj - sj) * res <= params.block_m
        blocked = blocked & ~(near & (flat >= flat[start] - res))
        blocked[start] = False
    span = params.prefer_m - params.block_m
    pen = np.clip((params.prefer_m - flat) / span, 0.0, 1.0) ** 2
    src, dst, length = _structure(n)
    weight = length * res * (1.0 + params.gain * 0.5 * (pen[src] + pen[dst]))
    weight[blocked[src] | blocked[dst]] = np.inf
    graph = csr_matrix((weight, (src, dst)), shape=(n * n, n * n))
    dist, pred = dijkstra(graph, directed=True, indices=start, return_predecessors=True)

    status: Status = "ok"
    target = goal
    if start == goal:
        status = "at_goal"
    elif not math.isfinite(dist[goal]):
        status = "goal_blocked" if blocked[goal] else "enclosed"
        reach = np.flatnonzero(np.isfinite(dist))
        ri, rj = np.divmod(reach, n)
        far = np.hypot(ri - gi, rj - gj)
        # Nearest the goal; among equals the cheapest to get to.
        target = int(reach[np.lexsort((dist[reach], far))[0]])
    nodes = [target]
    while nodes[-1] != start:
        nodes.append(int(pred[nodes[-1]]))
    nodes.reverse()
    cells = np.array(divmod(np.array(nodes), n)).T
    pts = corner + (cells + 0.5) * res
    pts[0] = start_ne
    if status == "ok":
        pts[-1] = goal_ne
    elif status == "at_goal":
        pts = np.array([start_ne, goal_ne], dtype=np.float64)
    kept = simplify(pts, params.simplify_m * res)
    kept = _dedup(kept)
    s, cl = clearance_along(clearance, corner_ne, resolution_m, kept, resolution_m)
    return Plan(
        status=status,
        waypoints_ne=tuple((float(p[0]), float(p[1])) for p in kept),
        goal_ne=(float(goal_ne[0]), float(goal_ne[1])),
        length_m=float(s[-1]) if s.size else 0.0,
        s_m=s,
        clearance_m=cl,
    )


def _dedup(pts: FloatArray) -> FloatArray:
    if pts.shape[0] < 2:
        return pts
    step = np.hypot(*np.diff(pts, axis=0).T)
    keep = np.concatenate([[True], step > 1e-6])
    return pts[keep]


def simplify(pts: FloatArray, tolerance_m: float) -> FloatArray:
    """Ramer-Douglas-Peucker: the fewest points whose polyline stays within
    ``tolerance_m`` of ``pts`` (each split's distances in numpy)."""
    n = pts.shape[0]
    if n <= 2:
        return pts
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        seg = pts[b] - pts[a]
        rel = pts[a + 1 : b] - pts[a]
        norm = math.hypot(seg[0], seg[1])
        if norm > 1e-12:
            d = np.abs(rel[:, 0] * seg[1] - rel[:, 1] * seg[0]) / norm
        else:
            d = np.hypot(rel[:, 0], rel[:, 1])
        i = int(np.argmax(d))
        if d[i] > tolerance_m:
            m = a + 1 + i
            keep[m] = True
            stack.extend(((a, m), (m, b)))
    return pts[keep]


def clearance_along(
    clearance: FloatArray,
    corner_ne: tuple[float, float],
    resolution_m: float,
    polyline_ne: FloatArray,
    step_m: float,
) -> tuple[FloatArray, FloatArray]:
    """(arc length, clearance) sampled every ``step_m`` along a polyline (and at its
    vertices' ends), the clearance of the map cell under each sample; samples outside
    the window read the window's largest clearance (unknown: optimistic)."""
    pts = np.asarray(polyline_ne, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] == 0:
        return np.zeros(0), np.zeros(0)
    seg = np.hypot(*np.diff(pts, axis=0).T) if pts.shape[0] > 1 else np.zeros(0)
    s_vert = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(s_vert[-1])
    s = np.unique(np.concatenate([np.arange(0.0, total, step_m), [total]]))
    north = np.interp(s, s_vert, pts[:, 0])
    east = np.interp(s, s_vert, pts[:, 1])
    ij = np.floor((np.stack([north, east], axis=1) - np.asarray(corner_ne)) / resolution_m)
    ij = ij.astype(np.int64)
    n0, n1 = clearance.shape
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < n0) & (ij[:, 1] >= 0) & (ij[:, 1] < n1)
    out = np.full(s.shape, float(np.max(clearance)))
    out[inside] = clearance[ij[inside, 0], ij[inside, 1]]
    return s, out


def leg_goal(
    mission: Path,
    s_now: float,
    window_ne: tuple[float, float, float, float],
    inset_m: float,
    step_m: float = 0.1,
) -> tuple[float, float]:
    """The planner's goal on the mission path: from abscissa ``s_now`` onwards, the
    path's end if it stays inside the window (inset by ``inset_m``), else the last
    point before it first leaves it. Returns ``[north, east]``."""
    n0, e0, n1, e1 = window_ne
    lo = np.array([n0 + inset_m, e0 + inset_m])
    hi = np.array([n1 - inset_m, e1 - inset_m])
    horizon = 2.0 * float(np.hypot(*(hi - lo)))
    end = s_now + horizon if mission.closed else min(mission.length, s_now + horizon)
    count = max(2, math.ceil(max(end - s_now, 0.0) / step_m) + 1)
    s = np.linspace(s_now, max(end, s_now), count)
    pts = [mission.point(float(v)) for v in s]
    ne = np.array([(p.y, p.x) for p in pts])
    inside = np.all((ne >= lo) & (ne <= hi), axis=1)
    if not inside[0]:
        return float(ne[0, 0]), float(ne[0, 1])
    first_out = int(np.argmin(inside)) if not inside.all() else count
    last = ne[first_out - 1]
    return float(last[0]), float(last[1])
