"""BARN's score (Perille et al. 2020) for runs of its worlds.

score = success x T_opt / clip(t, 2 T_opt, 8 T_opt), T_opt = reference_path_m / 2 m/s,
with the reference path lengths from the benchmark's ``index.json``.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from pathlib import Path as FsPath
from typing import Any

BARN_SPEED_M_S = 2.0


@lru_cache(maxsize=8)
def _index(index_path: str) -> dict[str, float]:
    data = json.loads(FsPath(index_path).read_text(encoding="utf-8"))
    return {FsPath(e["file"]).stem: float(e["reference_path_m"]) for e in data}


def reference_for(scenario_file: FsPath) -> float | None:
    """The world's reference path length when the file sits beside a BARN index.json."""
    index = scenario_file.parent / "index.json"
    if not index.is_file():
        return None
    return _index(str(index.resolve())).get(scenario_file.stem)


def score(success: bool, duration_s: float, reference_path_m: float) -> dict[str, Any]:
    t_opt = reference_path_m / BARN_SPEED_M_S
    clipped = min(max(duration_s, 2.0 * t_opt), 8.0 * t_opt)
    value = (t_opt / clipped) if success else 0.0
    return {
        "reference_path_m": reference_path_m,
        "t_opt_s": t_opt,
        "score": value if math.isfinite(value) else 0.0,
    }


def widest_passage_m(
    circles: list[tuple[float, float, float]],
    start: tuple[float, float],
    goal: tuple[float, float],
    cell_m: float = 0.05,
    margin_m: float = 2.0,
) -> float:
    """Width (2 x the bottleneck clearance) of the widest free passage from start to goal.

    A maximin (widest-path) search on a grid of the clearance to the cylinders: the
    SMZ method can only guarantee a way through where this is at least 2 r_S.
    ``circles`` are (north, east, radius); the grid spans start, goal and the circles.
    """
    import heapq

    import numpy as np

    pts = np.array([(n, e) for n, e, _ in circles] + [start, goal])
    lo = pts.min(axis=0) - margin_m
    hi = pts.max(axis=0) + margin_m
    shape = (np.ceil((hi - lo) / cell_m).astype(int) + 1).tolist()
    ns = lo[0] + cell_m * np.arange(shape[0])
    es = lo[1] + cell_m * np.arange(shape[1])
    grid_n, grid_e = np.meshgrid(ns, es, indexing="ij")
    clear = np.full(grid_n.shape, np.inf)
    for n, e, r in circles:
        np.minimum(clear, np.hypot(grid_n - n, grid_e - e) - r, out=clear)
    # Leaving the area round the field is not a way through: the border is blocked.
    clear[0, :] = clear[-1, :] = clear[:, 0] = clear[:, -1] = 0.0

    def cell(p: tuple[float, float]) -> tuple[int, int]:
        return (round((p[0] - lo[0]) / cell_m), round((p[1] - lo[1]) / cell_m))

    s, g = cell(start), cell(goal)
    best = np.full(clear.shape, -1.0)
    best[s] = clear[s]
    heap = [(-float(clear[s]), s)]
    while heap:
        neg, (i, j) = heapq.heappop(heap)
        width = -neg
        if (i, j) == g:
            return 2.0 * width
        if width < best[i, j]:
            continue
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            a, b = i + di, j + dj
            if 0 <= a < shape[0] and 0 <= b < shape[1]:
                w = min(width, float(clear[a, b]))
                if w > best[a, b]:
                    best[a, b] = w
                    heapq.heappush(heap, (-w, (a, b)))
    return 0.0
