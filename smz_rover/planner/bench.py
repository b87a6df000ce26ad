"""``python -m smz_rover.planner.bench``: map update and re-planning times on BARN-like clutter.

A 12 m window at 5 cm (240 x 240 cells) filled by scans of a 720-beam, 270 deg lidar
(6 m range) ray-cast against BARN's cylinders (0.075 m radius on a 0.15 m lattice,
random fill, seeded); then, from random rover positions towards a goal 10 m ahead,
one re-plan = the clearance field (EDT) + the search + the polyline. Prints median,
p99 and max (ms) of each, for the search at the map's resolution and at 2x.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import numpy.typing as npt

from smz_rover.planner.grid import LocalGrid
from smz_rover.planner.search import SearchParams, plan

FloatArray = npt.NDArray[np.float64]
CYLINDER_M = 0.075
LATTICE_M = 0.15


def clutter(rng: np.random.Generator, fill: float) -> FloatArray:
    """(K, 2) [north, east] cylinder centres: a 4.5 m wide, 10 m long BARN-like field."""
    ni, ej = np.meshgrid(np.arange(1, 66), np.arange(-15, 15), indexing="ij")
    keep = rng.random(ni.shape) < fill
    return np.stack([ni[keep] * LATTICE_M, ej[keep] * LATTICE_M], axis=1)


def cast(
    origin: FloatArray,
    heading: float,
    centres: FloatArray,
    beams: int,
    fov: float,
    max_range: float,
) -> tuple[FloatArray, FloatArray]:
    """(hits, free ends) [north, east] of a lidar at ``origin`` (NED heading, rad)."""
    ang = heading + np.linspace(-fov / 2.0, fov / 2.0, beams)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # (B, 2)
    rel = centres - origin  # (K, 2)
    t_c = d @ rel.T  # (B, K) along-beam distance of each centre
    off2 = np.sum(rel * rel, axis=1)[None, :] - t_c * t_c
    half = np.sqrt(np.maximum(CYLINDER_M**2 - off2, 0.0))
    t = np.where((off2 <= CYLINDER_M**2) & (t_c - half > 0.0), t_c - half, np.inf)
    rng = t.min(axis=1) if t.shape[1] else np.full(beams, np.inf)
    hit = rng <= max_range
    hits = origin + d[hit] * rng[hit, None]
    free = origin + d[~hit] * max_range
    return hits, free


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m smz_rover.planner.bench")
    ap.add_argument("--replans", type=int, default=300)
    ap.add_argument("--fill", type=float, default=0.15, help="share of lattice sites filled")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    centres = clutter(rng, args.fill)
    # Clear the rover's lane start so that start cells are free.
    grid = LocalGrid(12.0, 0.05, decay_s=5.0, center_ne=(5.0, 0.0))
    insert_ms = []
    for north in np.arange(-1.0, 9.0, 0.25):
        origin = np.array([north, rng.uniform(-1.5, 1.5)])
        hits, free = cast(origin, 0.0, centres, 720, math.radians(270.0), 6.0)
        t0 = time.perf_counter()
        grid.insert((float(origin[0]), float(origin[1])), hits, free, math.radians(0.1875))
        insert_ms.append(1e3 * (time.perf_counter() - t0))
    n0, e0, _, _ = grid.window_ne
    print(
        f"map: {grid.size} x {grid.size} cells of {grid.res} m, {int(grid.occupied().sum())} "
        f"occupied; scan insert (720 beams) median {np.median(insert_ms):.2f} ms, "
        f"p99 {np.percentile(insert_ms, 99):.2f} ms"
    )
    for k in (1, 2):
        params = SearchParams(block_m=0.384, prefer_m=0.8, coarsen=k)
        edt, search, total, found = [], [], [], 0
        for _ in range(args.replans):
            start = (rng.uniform(-0.8, 0.8), rng.uniform(-1.5, 1.5))
            goal = (start[0] + 10.0, rng.uniform(-1.5, 1.5))
            t0 = time.perf_counter()
            clear = grid.clearance()
            t1 = time.perf_counter()
            result = plan(clear, (n0, e0), grid.res, start, goal, params)
            t2 = time.perf_counter()
            found += result.reaches_goal
            edt.append(1e3 * (t1 - t0))
            search.append(1e3 * (t2 - t1))
            total.append(1e3 * (t2 - t0))
        print(
            f"search cell {grid.res * k:.2f} m ({grid.size // k}^2 nodes), {args.replans} "
            f"re-plans, {found} reach the goal:"
        )
        for name, xs in (("clearance", edt), ("search", search), ("re-plan", total)):
            a = np.asarray(xs)
            print(
                f"  {name:9s} median {np.median(a):6.2f} ms  p99 {np.percentile(a, 99):6.2f} ms"
                f"  max {a.max():6.2f} ms"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
