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

    The maximin (widest-path) value on a grid of the clearance to the cylinders: the
    largest clearance c such that start and goal are 4-connected through cells of
    clearance >= c, found by bisection over the grid's clearance values with
    scipy.ndimage.label, the clearance from k-d trees (scipy.spatial): compiled, where
    a Python search over the cells took a second per world.
    The SMZ method can only guarantee a way through where this is at least 2 r_S.
    ``circles`` are (north, east, radius); the grid spans start, goal and the circles.
    """
    import numpy as np
    from scipy import ndimage, spatial  # type: ignore[import-untyped]

    pts = np.array([(n, e) for n, e, _ in circles] + [start, goal])
    lo = pts.min(axis=0) - margin_m
    hi = pts.max(axis=0) + margin_m
    shape = (np.ceil((hi - lo) / cell_m).astype(int) + 1).tolist()
    ns = lo[0] + cell_m * np.arange(shape[0])
    es = lo[1] + cell_m * np.arange(shape[1])
    grid_n, grid_e = np.meshgrid(ns, es, indexing="ij")
    cells = np.column_stack([grid_n.ravel(), grid_e.ravel()])
    clear = np.full(grid_n.shape, np.inf)
    # Per radius, the nearest circle is the one of nearest centre (a k-d tree query).
    for r in sorted({c[2] for c in circles}):
        centres = np.array([(n, e) for n, e, radius in circles if radius == r])
        nearest, _ = spatial.cKDTree(centres).query(cells)
        np.minimum(clear, nearest.reshape(clear.shape) - r, out=clear)
    # Leaving the area round the field is not a way through: the border is blocked.
    clear[0, :] = clear[-1, :] = clear[:, 0] = clear[:, -1] = 0.0

    def cell(p: tuple[float, float]) -> tuple[int, int]:
        return (round((p[0] - lo[0]) / cell_m), round((p[1] - lo[1]) / cell_m))

    s, g = cell(start), cell(goal)
    # A path's width is its lowest cell, start and goal included.
    values = np.unique(clear[clear <= min(clear[s], clear[g])])

    def connected(c: float) -> bool:
        labels, _ = ndimage.label(clear >= c)
        return bool(labels[s] == labels[g])

    ok, bad = 0, values.shape[0]  # values[ok] connects (the lowest always does)
    while bad - ok > 1:
        mid = (ok + bad) // 2
        if connected(float(values[mid])):
            ok = mid
        else:
            bad = mid
    return 2.0 * float(values[ok])
