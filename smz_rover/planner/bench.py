"""``python -m smz_rover.planner.bench``: map update and re-planning times on BARN-like clutter.

A 12 m window at 5 cm (240 x 240 cells) filled by scans of a 720-beam, 270 deg lidar
(6 m range) ray-cast against BARN's cylinders (0.075 m radius on a 0.15 m lattice,
random fill, seeded); then, from random rover positions towards a goal 10 m ahead,
A kinematic rover scans, re-plans and moves a step along its plan (BARN's worlds given
as files, or random clutter); one re-plan = the clearance field (EDT) + the search +
the polyline. Prints median, p99 and max (ms) of each stage, for the search at 2x the
map's cell and at the map's cell, and how the drives ended.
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
    radii: FloatArray,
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
    half = np.sqrt(np.maximum(radii[None, :] ** 2 - off2, 0.0))
    t = np.where((off2 <= radii[None, :] ** 2) & (t_c - half > 0.0), t_c - half, np.inf)
    rng = t.min(axis=1) if t.shape[1] else np.full(beams, np.inf)
    hit = rng <= max_range
    hits = origin + d[hit] * rng[hit, None]
    free = origin + d[~hit] * max_range
    return hits, free


def load_world(
    path: str,
) -> tuple[FloatArray, FloatArray, tuple[float, float], tuple[float, float]]:
    """(centres, radii, start, goal) of a scenario file's circles (BARN's worlds)."""
    import yaml

    with open(path, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    circles = [o["circle"] for o in data["world"]["obstacles"] if "circle" in o]
    centres = np.array([c["center"] for c in circles], dtype=np.float64).reshape(-1, 2)
    radii = np.array([c["radius"] for c in circles], dtype=np.float64)
    wps = data["path"]["waypoints"]
    return (
        centres,
        radii,
        (float(wps[0][0]), float(wps[0][1])),
        (float(wps[-1][0]), float(wps[-1][1])),
    )


def drive(
    centres: FloatArray,
    radii: FloatArray,
    start: tuple[float, float],
    goal: tuple[float, float],
    params: SearchParams,
    step_m: float,
    times: dict[str, list[float]],
) -> str:
    """A kinematic rover that scans, re-plans and moves ``step_m`` along its plan, until
    it is within 0.5 m of the goal; returns how it ended."""
    grid = LocalGrid(12.0, 0.05, decay_s=5.0, center_ne=start)
    pos = np.asarray(start, dtype=np.float64)
    heading = math.atan2(goal[1] - start[1], goal[0] - start[0])
    for _ in range(int(4.0 * math.dist(start, goal) / step_m)):
        grid.recenter((float(pos[0]), float(pos[1])))
        hits, free = cast(pos, heading, centres, radii, 720, math.radians(270.0), 6.0)
        t0 = time.perf_counter()
        grid.decay(step_m / 1.0)
        grid.insert((float(pos[0]), float(pos[1])), hits, free, math.radians(0.1875))
        t1 = time.perf_counter()
        clear = grid.clearance()
        t2 = time.perf_counter()
        n0, e0, n1, e1 = grid.window_ne
        inset = 0.5
        target = (
            min(max(goal[0], n0 + inset), n1 - inset),
            min(max(goal[1], e0 + inset), e1 - inset),
        )
        result = plan(clear, (n0, e0), grid.res, (float(pos[0]), float(pos[1])), target, params)
        t3 = time.perf_counter()
        times["insert"].append(1e3 * (t1 - t0))
        times["clearance"].append(1e3 * (t2 - t1))
        times["search"].append(1e3 * (t3 - t2))
        times["re-plan"].append(1e3 * (t3 - t1))
        if math.dist(pos, goal) < 0.5:
            return "reached"
        way = np.array(result.waypoints_ne)
        if way.shape[0] < 2 or (not result.reaches_goal and result.length_m < step_m):
            return result.status  # stopped at the mouth
        d = way[1] - way[0]
        length = float(np.hypot(*d))
        move = min(step_m, length)
        heading = math.atan2(d[1], d[0])
        pos = pos + d / length * move
        gap = np.hypot(*(centres - pos).T) - radii
        if gap.size and gap.min() < 0.334:
            return "collision"
    return "timeout"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m smz_rover.planner.bench")
    ap.add_argument("worlds", nargs="*", help="scenario files (e.g. BARN's); none: random clutter")
    ap.add_argument("--coarsen", type=int, nargs="+", default=[2, 1])
    ap.add_argument("--fill", type=float, default=0.04, help="random clutter: lattice share")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--step", type=float, default=0.25, help="metres driven per re-plan")
    ap.add_argument("--block", type=float, default=0.384, help="footprint + margin, m")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    if args.worlds:
        worlds = [load_world(w) for w in args.worlds]
    else:
        c = clutter(rng, args.fill)
        worlds = [(c, np.full(c.shape[0], CYLINDER_M), (-1.0, 0.0), (10.5, 0.0))]
    print(
        f"{len(worlds)} world(s), a 12 m window at 0.05 m (240 x 240 cells), 720-beam "
        f"270 deg lidar, a re-plan every {args.step} m"
    )
    for k in args.coarsen:
        params = SearchParams(block_m=args.block, prefer_m=args.block + 0.4, coarsen=k)
        times: dict[str, list[float]] = {
            n: [] for n in ("insert", "clearance", "search", "re-plan")
        }
        ends: dict[str, int] = {}
        for centres, radii, start, goal in worlds:
            end = drive(centres, radii, start, goal, params, args.step, times)
            ends[end] = ends.get(end, 0) + 1
        print(
            f"search cell {0.05 * k:.2f} m ({240 // k}^2 nodes): "
            f"{len(times['re-plan'])} re-plans; ends {dict(sorted(ends.items()))}"
        )
        for name, xs in times.items():
            a = np.asarray(xs)
            print(
                f"  {name:9s} median {np.median(a):6.2f} ms  p99 {np.percentile(a, 99):6.2f} ms"
                f"  max {a.max():6.2f} ms"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
