"""The soak (issue 8): random scenarios, seeded, back to back, with the service's memory.

``smz-rover soak --minutes M --seed S [--jobs N] [--out DIR]`` generates scenario
``i`` of seed ``S`` (``generate(S, i)``: the same pair always gives the same file)
and runs them with the real service in lockstep (``run_scenario``) until M minutes
of simulated driving are done. Each world is one of two kinds:

- ``2rs``: static obstacles (some vanish; that only widens passages) whose pairwise
  distances, and distances to the path's start and goal, are all at least
  ``2 r_S + margin``, checked geometrically when the world is made (and again, with
  the simulator's own geometry, by the tests). The safety filter promises clearance
  >= B_S on every physics step here: a collision, or a run below B_S, is a failure.
- ``dynamic``: the same, plus obstacles that move (up to 0.5 m/s). r_S has no term
  for an obstacle's speed, so nothing is promised: collisions are reported apart.

Memory: every run ends with a sample of the worker process (a long-lived process
running one service after another): RSS, the C heap in use (glibc ``mallinfo2``)
and Python's object heap in use (pymalloc), after a full collection. A slope is
fitted after a warm-up against hours of simulated driving. One long run (a loop
lapped for ``--long-minutes`` of simulated time in its own process) is sampled
*during* the run: the bytes reachable from the Service instance, so that a leak
inside one service (a deque, dict or buffer that grows per tick) shows too; with
``--long-tracemalloc`` also what is alive by the code that allocated it (6x slower,
so not by default: tracemalloc is not cheap here).

Outputs in DIR: ``soak.json`` (everything), ``runs.csv`` (one row per run) and
``scenarios/*.yaml`` (every generated scenario, written before it runs: any of them
re-runs alone with ``smz-rover scenario run``).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import csv
import ctypes
import gc
import json
import logging
import math
import multiprocessing
import multiprocessing.connection
import os
import random
import sys
import time
import traceback
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path as FsPath
from typing import Any

import yaml

from smz_rover.config import ConfigError
from smz_rover.scenario.outdir import ensure_out_dir
from smz_rover.scenario.runner import run_scenario
from smz_rover.world.geometry import Shape, distance, point_distance, self_gap, shape_of
from smz_rover.world.model import Obstacle, Scenario, parse_scenario

Pt = tuple[float, float]

DEFAULT_MARGIN_M = 0.25  # beyond 2 r_S: sensor noise (<= 3 cm), fillets, sampled time
# The verdict on memory: growth below this many MB per hour of simulated driving is
# flat. A leak of one small object per guidance tick (a float in a list: 32 bytes)
# is 2.3 MB/h at 20 Hz and 5.8 MB/h at 50 Hz, so it fails; a few kilobytes kept per
# service start (a logger, a cache entry) passes, as it should: a rover starts its
# service once per mission, and 1 MB/h is 0.1 % of a 1 GB Raspberry Pi in 8 hours.
GROWTH_LIMIT_MB_PER_H = 1.0
WARMUP_FRACTION = 0.25  # of each process's samples (caches, pools, first imports)
# Fewer simulated seconds than this after the warm-up give no verdict: RSS moves in
# steps of the allocator's arenas (about 1 MB), which a short fit turns into a slope.
MIN_FIT_SPAN_S = 900.0
LONG_MIN_FIT_SPAN_S = 120.0  # the long run's verdict is on counted bytes: no steps
MEMORY_KEYS = ("rss_mb", "heap_mb", "py_mb")  # the verdict's; py_kblocks is reported only
LONG_INDEX = 1_000_000  # scenario index of the long run (never one of the many runs)
# The fastest a pose-synchronised loop runs on Rover: its streams stop at 0.8 x
# SCHED_LOOP_RATE = 40 Hz (config.AutopilotConfig.stream_rate_max_hz).
LONG_RATE_HZ = 40.0
LONG_SAMPLE_EVERY_S = 20.0
# A run gets this much wall time beyond its simulated timeout before it counts as a
# hang (the lockstep runs at 10-50x real time; 1x would already be a stall).
HANG_GRACE_S = 120.0
LONG_MIN_S = 10.0  # a long run shorter than this measures nothing
RECORD_ROTATE_BYTES = 4 * 1024 * 1024  # --record: a 10 min long run rotates a few times

WORLD_2RS = "2rs"
WORLD_DYNAMIC = "dynamic"
PATH_KINDS = ("line", "polyline", "loop")
RUN_FIELDS = (
    "index",
    "name",
    "world",
    "path",
    "rate_hz",
    "cruise_m_s",
    "lidar_sectors",
    "lidar_rate_hz",
    "rangefinders",
    "noise_std_m",
    "dropout_prob",
    "obstacles",
    "moving",
    "r_s_m",
    "required_gap_m",
    "min_gap_m",
    "outcome",
    "expected",
    "timeout_s",
    "duration_s",
    "min_clearance_m",
    "b_s_m",
    "footprint_m",
    "max_intrusion_m",
    "intrusion_bound_m",
    "wall_time_s",
    "worker",
    "rss_mb",
    "warnings",
    "error",
)


# -- the generator ---------------------------------------------------------------------


@dataclass(frozen=True)
class Generated:
    index: int
    scenario: Scenario
    world: str  # WORLD_2RS | WORLD_DYNAMIC
    path_kind: str  # line | polyline | loop
    r_s_m: float
    required_gap_m: float  # 2 r_S + margin: what the world guarantees
    min_gap_m: float  # the narrowest separation actually generated (>= required)
    moving: int
    expected: str  # reached (open paths) | timeout (loops: they never end)

    @property
    def name(self) -> str:
        return self.scenario.name

    def yaml_text(self) -> str:
        return scenario_yaml(self.scenario)


def r_s_of(scenario: Scenario) -> float:
    cfg = scenario.config()
    return cfg.design_report().r_s_m


def scenario_yaml(scenario: Scenario) -> str:
    """The scenario as a file ``load_scenario`` reads back to the same scenario."""
    data = scenario.model_dump(mode="json", exclude_defaults=True)
    return yaml.safe_dump(data, sort_keys=False, width=100)


def _unit(bearing_deg: float) -> Pt:
    b = math.radians(bearing_deg)
    return (math.cos(b), math.sin(b))  # [north, east]: bearings clockwise from north


def _bearing(a: Pt, b: Pt) -> float:
    return math.degrees(math.atan2(b[1] - a[1], b[0] - a[0])) % 360.0


def _r(x: float) -> float:
    return round(x, 3)  # millimetres: short files; all checks use the rounded values


def _path(rng: random.Random, kind: str) -> tuple[list[Pt], float, bool]:
    """Waypoints from the origin, the fillet radius and closed."""
    h = rng.uniform(0.0, 360.0)
    if kind == "line":
        d = _unit(h)
        length = rng.uniform(20.0, 45.0)
        return [(0.0, 0.0), (_r(d[0] * length), _r(d[1] * length))], 1.0, False
    if kind == "polyline":
        pts = [(0.0, 0.0)]
        for _ in range(rng.randint(2, 4)):
            d = _unit(h)
            length = rng.uniform(8.0, 18.0)
            last = pts[-1]
            pts.append((_r(last[0] + d[0] * length), _r(last[1] + d[1] * length)))
            h += rng.choice((-1.0, 1.0)) * rng.uniform(25.0, 100.0)
        return pts, _r(rng.uniform(1.0, 3.0)), False
    n = rng.randint(4, 6)
    radius = rng.uniform(8.0, 15.0)
    turn = rng.choice((-1.0, 1.0))
    a0 = rng.uniform(0.0, 2.0 * math.pi)
    angles = [a0 + turn * 2.0 * math.pi * (i + rng.uniform(-0.2, 0.2)) / n for i in range(n)]
    raw = [(radius * math.cos(a), radius * math.sin(a)) for a in angles]
    ox, oy = raw[0]
    return [(_r(x - ox), _r(y - oy)) for x, y in raw], _r(rng.uniform(1.5, 3.5)), True


def _polyline_length(pts: Sequence[Pt], closed: bool) -> float:
    legs = list(zip(pts, [*pts[1:], pts[0]] if closed else pts[1:], strict=False))
    return sum(math.dist(a, b) for a, b in legs)


def _point_along(pts: Sequence[Pt], closed: bool, s: float) -> tuple[Pt, Pt]:
    """Point at arc length s along the waypoint polyline, and the unit tangent there."""
    legs = list(zip(pts, [*pts[1:], pts[0]] if closed else pts[1:], strict=False))
    for a, b in legs:
        length = math.dist(a, b)
        if s <= length or (a, b) == legs[-1]:
            u = ((b[0] - a[0]) / length, (b[1] - a[1]) / length)
            s = min(s, length)
            return (a[0] + u[0] * s, a[1] + u[1] * s), u
        s -= length
    raise AssertionError("unreachable: a path has at least one leg")


def _static_obstacle(rng: random.Random, p: Pt, required: float) -> dict[str, Any]:
    kind = rng.choices(("circle", "polygon", "wall"), (0.4, 0.35, 0.25))[0]
    if kind == "circle":
        return {"circle": {"center": [_r(p[0]), _r(p[1])], "radius": _r(rng.uniform(0.2, 1.2))}}
    phi = rng.uniform(0.0, 2.0 * math.pi)
    e = (math.cos(phi), math.sin(phi))
    n = (-e[1], e[0])

    def at(a: float, b: float) -> list[float]:
        return [_r(p[0] + a * e[0] + b * n[0]), _r(p[1] + a * e[1] + b * n[1])]

    if kind == "polygon":
        # Vertices in order on an ellipse: a convex polygon, so no passage inside it.
        count = rng.randint(3, 6)
        big = rng.uniform(0.4, 1.8)
        small = rng.uniform(0.3, big)
        t0 = rng.uniform(0.0, 2.0 * math.pi)
        ts = [t0 + 2.0 * math.pi * (i + rng.uniform(-0.3, 0.3)) / count for i in range(count)]
        return {"polygon": [at(big * math.cos(t), small * math.sin(t)) for t in ts]}
    shape = rng.choices(("straight", "L", "U"), (0.5, 0.3, 0.2))[0]
    if shape == "straight":
        half = rng.uniform(0.75, 3.0)
        return {"wall": [at(-half, 0.0), at(half, 0.0)]}
    if shape == "L":
        return {
            "wall": [at(rng.uniform(1.5, 4.0), 0.0), at(0.0, 0.0), at(0.0, rng.uniform(1.5, 4.0))]
        }
    # A U whose mouth is 2 r_S + margin or wider: a trap the rover can drive into and out of.
    half = rng.uniform(required, required + 1.5) / 2.0
    depth = rng.uniform(1.5, 3.5)
    return {"wall": [at(-half, depth), at(-half, 0.0), at(half, 0.0), at(half, depth)]}


def generate(
    seed: int,
    index: int,
    *,
    margin_m: float = DEFAULT_MARGIN_M,
    path_kind: str | None = None,
    dynamic: bool | None = None,
    rate_hz: float | None = None,
    timeout_s: float | None = None,
) -> Generated:
    """Scenario ``index`` of ``seed``: random path, vehicle set-up and obstacle field,
    with every obstacle at least ``2 r_S + margin_m`` from every other one and from the
    start and the goal (so every passage between them is that wide)."""
    rng = random.Random(f"smz-soak/{seed}/{index}")  # str seeds hash the same everywhere
    kind = path_kind or rng.choices(PATH_KINDS, (0.3, 0.4, 0.3))[0]
    is_dynamic = rng.random() < 0.2 if dynamic is None else dynamic
    rate = rate_hz or rng.choice((20.0, 50.0))
    cruise = rng.choice((1.0, 1.5, 2.0))
    sectors, increment = rng.choice(((72, 5.0), (36, 10.0), (24, 15.0)))
    lidar_rate = rng.choice((10.0, 20.0))
    # Three forward rangefinders (0, 45, 315 deg) beside the lidar, at its rate.
    rangefinders = (
        [{"orientation": o, "rate_hz": lidar_rate, "fov_deg": 10.0} for o in (0, 1, 7)]
        if rng.random() < 0.3
        else []
    )
    noise = _r(rng.uniform(0.0, 0.03))
    dropout = rng.choice((0.0, 0.0, 0.02, 0.05, 0.1))
    waypoints, fillet, closed = _path(rng, kind)
    h0 = _bearing(waypoints[0], waypoints[1]) + rng.uniform(-20.0, 20.0)
    base: dict[str, Any] = {
        "name": f"soak-{seed}-{index:04d}",
        "start": {"north": 0.0, "east": 0.0, "heading_deg": _r(h0)},
        "path": {
            "waypoints": [list(p) for p in waypoints],
            "fillet_radius_m": fillet,
            "closed": closed,
        },
        "seed": rng.randrange(2**31),
        "guidance": {"rate_hz": rate, "cruise_speed_m_s": cruise},
        "sensors": {
            "lidar": {"sectors": sectors, "increment_deg": increment, "rate_hz": lidar_rate},
            "rangefinders": rangefinders,
            "noise_std_m": noise,
            "dropout_prob": dropout,
        },
    }
    if rate > 40.0:
        # Rover's 50 Hz loop streams at most 40 Hz (config.check_autopilot): the vehicle
        # of a 50 Hz guidance runs SCHED_LOOP_RATE 100.
        base["autopilot"] = {"loop_rate_hz": 100.0}
    length = _polyline_length(waypoints, closed)
    if timeout_s is None:
        # Open paths: twice the time of the path at cruise speed, for detours; loops
        # (never "reached") one and a half laps.
        timeout_s = (1.5 * length if closed else 2.0 * length) / cruise + 20.0
    base["timeout_s"] = _r(timeout_s)
    r_s = r_s_of(parse_scenario(base, "soak generator"))
    required = 2.0 * r_s + margin_m
    ends: list[Pt] = [waypoints[0]] if closed else [waypoints[0], waypoints[-1]]

    accepted: list[tuple[dict[str, Any], Shape]] = []
    min_gap = math.inf

    def try_add(item: dict[str, Any]) -> bool:
        nonlocal min_gap
        shape = shape_of(Obstacle.model_validate(item))
        gaps = [point_distance(p, shape) for p in ends]
        gaps += [distance(shape, other) for _, other in accepted]
        gaps.append(self_gap(shape))
        if min(gaps) < required:
            return False
        accepted.append((item, shape))
        min_gap = min(min_gap, *gaps)
        return True

    wanted = int(length / rng.uniform(3.5, 8.0))
    attempts = 0
    placed = 0
    while placed < wanted and attempts < 40 * max(wanted, 1):
        attempts += 1
        p, u = _point_along(waypoints, closed, rng.uniform(0.0, length))
        off = max(-3.0, min(3.0, rng.gauss(0.0, 1.2)))
        item = _static_obstacle(rng, (p[0] - u[1] * off, p[1] + u[0] * off), required)
        if rng.random() < 0.1:
            item["vanish_s"] = _r(rng.uniform(5.0, timeout_s))  # only ever widens a passage
        placed += try_add(item)
    moving = 0
    if is_dynamic:
        for _ in range(40):
            if moving >= rng.randint(1, 2):
                break
            # A pillar crossing the path where the rover will be about then.
            s = rng.uniform(min(8.0, length / 2.0), length)
            p, u = _point_along(waypoints, closed, s)
            speed = rng.uniform(0.2, 0.5)
            side = rng.choice((-1.0, 1.0))
            reach = min(speed * s / cruise, 12.0)
            centre = (p[0] - u[1] * side * reach, p[1] + u[0] * side * reach)
            item = {
                "circle": {
                    "center": [_r(centre[0]), _r(centre[1])],
                    "radius": _r(rng.uniform(0.3, 0.6)),
                },
                "velocity": [_r(u[1] * side * speed), _r(-u[0] * side * speed)],
            }
            moving += try_add(item)
    base["world"] = {"obstacles": [item for item, _ in accepted]}
    world = WORLD_DYNAMIC if moving else WORLD_2RS
    base["description"] = (
        f"soak seed {seed} index {index}: {kind} path, {world} world, {len(accepted)} "
        f"obstacles ({moving} moving); obstacles >= 2 r_S + {margin_m:g} m = {required:.3f} m "
        f"apart and from the start and goal (r_S = {r_s:.3f} m)"
    )
    base["expect"] = {"outcomes": ["timeout"] if closed else ["reached"]}
    scenario = parse_scenario(base, f"soak generator ({base['name']})")
    return Generated(
        index=index,
        scenario=scenario,
        world=world,
        path_kind=kind,
        r_s_m=r_s,
        required_gap_m=required,
        min_gap_m=min_gap,
        moving=moving,
        expected="timeout" if closed else "reached",
    )


# -- memory ----------------------------------------------------------------------------


class _MallInfo2(ctypes.Structure):
    _fields_ = [
        (name, ctypes.c_size_t)
        for name in (
            "arena", "ordblks", "smblks", "hblks", "hblkhd",
            "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost",
        )
    ]  # fmt: skip


def _mallinfo() -> Callable[[], int] | None:
    try:
        libc = ctypes.CDLL("libc.so.6")
        fn = libc.mallinfo2
    except (OSError, AttributeError):
        return None  # not glibc >= 2.33: the C heap is not reported
    fn.restype = _MallInfo2

    def in_use() -> int:
        info = fn()
        return int(info.uordblks + info.hblkhd)

    return in_use


_HEAP = _mallinfo()
_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def _rss_bytes() -> int | None:
    try:
        with open("/proc/self/statm", encoding="ascii") as fh:
            return int(fh.read().split()[1]) * _PAGE
    except OSError:
        return None


def _pymalloc_bytes() -> int | None:
    """Bytes in Python's small-object allocator's blocks in use (objects <= 512 B live
    there, in mmap'ed arenas that malloc's statistics do not see). CPython only prints
    it, to the C-level stderr, so it is read back through a temporary file."""
    debug = getattr(sys, "_debugmallocstats", None)
    if debug is None:
        return None
    import tempfile

    with tempfile.TemporaryFile() as fh:
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            os.dup2(fh.fileno(), 2)
            debug()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        fh.seek(0)
        text = fh.read().decode("ascii", "replace")
    for line in text.splitlines():
        if line.startswith("# bytes in allocated blocks"):
            return int(line.rsplit("=", 1)[1].replace(",", "").strip())
    return None


def memory_sample() -> dict[str, float | None]:
    """This process now, after a full collection: RSS, the C heap in use (malloc), the
    Python object heap in use (pymalloc), all in MB, and Python blocks alive (thousands)."""
    gc.collect()
    rss = _rss_bytes()
    heap = _HEAP() if _HEAP is not None else None
    py = _pymalloc_bytes()
    return {
        "rss_mb": None if rss is None else rss / 2**20,
        "heap_mb": None if heap is None else heap / 2**20,
        "py_mb": None if py is None else py / 2**20,
        "py_kblocks": sys.getallocatedblocks() / 1000.0,
    }


def slope(xs: Sequence[float], ys: Sequence[float]) -> float | None:
    """Least-squares slope, or None with fewer than three points or no spread."""
    if len(xs) < 3:
        return None
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    sxx = sum((x - mx) ** 2 for x in xs)
    if sxx <= 0.0:
        return None
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx


def fit_series(
    samples: list[dict[str, Any]], x_key: str, warmup: float, keys: Sequence[str]
) -> dict[str, Any]:
    """Start/end and slope per hour of x (seconds) of each key, after x >= warmup."""
    out: dict[str, Any] = {"samples": len(samples), "warmup_s": warmup}
    kept = [s for s in samples if s[x_key] >= warmup]
    out["fitted"] = len(kept)
    out["fitted_span_s"] = kept[-1][x_key] - kept[0][x_key] if kept else 0.0
    for key in keys:
        vals = [s for s in kept if s.get(key) is not None]
        if samples and samples[0].get(key) is not None:
            out[f"{key}_start"] = samples[0][key]
            out[f"{key}_end"] = samples[-1][key]
        k = slope([s[x_key] / 3600.0 for s in vals], [s[key] for s in vals])
        out[f"{key}_per_h"] = k
    return out


def growth_verdict(fit: dict[str, Any], keys: Sequence[str], min_span_s: float) -> bool | None:
    """Flat (True), grew (False), or unknown (None: too little driving after warm-up)."""
    if fit.get("fitted", 0) < 3 or fit.get("fitted_span_s", 0.0) < min_span_s:
        return None
    slopes = [fit.get(f"{k}_per_h") for k in keys]
    known = [s for s in slopes if s is not None]
    if not known:
        return None
    return all(s < GROWTH_LIMIT_MB_PER_H for s in known)


# -- one run, in a worker process -------------------------------------------------------


class _LogCounter(logging.Handler):
    """Counts WARNING+ records by message template; keeps the first few errors."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.counts: Counter[str] = Counter()
        self.errors: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.counts[f"{record.levelname} {record.name.split('.')[0]}: {record.msg}"] += 1
        if record.levelno >= logging.ERROR and len(self.errors) < 5:
            text = record.getMessage()
            if record.exc_info:
                text += "\n" + "".join(traceback.format_exception(*record.exc_info)[-3:])
            self.errors.append(f"{record.name}: {text}")

    def take(self) -> tuple[dict[str, int], list[str]]:
        counts, errors = dict(self.counts), self.errors
        self.counts, self.errors = Counter(), []
        return counts, errors


_LOGS: _LogCounter | None = None


def _install_log_counter() -> _LogCounter:
    global _LOGS
    if _LOGS is None:
        _LOGS = _LogCounter()
        logging.getLogger().addHandler(_LOGS)
        logging.getLogger("smz_rover").setLevel(logging.WARNING)
    return _LOGS


def _describe(gen: Generated) -> dict[str, Any]:
    sc = gen.scenario
    cfg = sc.config()
    return {
        "index": gen.index,
        "name": gen.name,
        "world": gen.world,
        "path": gen.path_kind,
        "rate_hz": cfg.guidance.rate_hz,
        "cruise_m_s": cfg.guidance.cruise_speed_m_s,
        "lidar_sectors": cfg.sensors.lidar.sectors,
        "lidar_rate_hz": cfg.sensors.lidar.rate_hz,
        "rangefinders": len(cfg.sensors.rangefinders),
        "noise_std_m": cfg.sensors.noise_std_m,
        "dropout_prob": cfg.sensors.dropout_prob,
        "obstacles": len(sc.world.obstacles),
        "moving": gen.moving,
        "r_s_m": gen.r_s_m,
        "required_gap_m": gen.required_gap_m,
        "min_gap_m": gen.min_gap_m,
        "expected": gen.expected,
        "timeout_s": sc.timeout_s,
        "footprint_m": cfg.vehicle.footprint_radius_m,
        "b_s_m": cfg.guidance.safety_margin_m,
    }


def run_one(
    seed: int,
    index: int,
    out_dir: FsPath,
    *,
    margin_m: float = DEFAULT_MARGIN_M,
    gen: Generated | None = None,
    progress: Callable[[float, float], None] | None = None,
    record_dir: FsPath | None = None,
) -> dict[str, Any]:
    """Generate scenario ``index``, write it to ``out_dir/scenarios``, run it; the row
    for runs.csv. Any exception, and any ERROR logged, is a crash with its text.
    ``record_dir``: the run records its .tlog and .mcap there, rotating at 4 MB."""
    logs = _install_log_counter()
    logs.take()
    row: dict[str, Any] = {"index": index, "name": f"soak-{seed}-{index:04d}"}
    t0 = time.perf_counter()
    try:
        gen = gen or generate(seed, index, margin_m=margin_m)
        row.update(_describe(gen))
        scenario_file = out_dir / "scenarios" / f"{gen.name}.yaml"
        scenario_file.parent.mkdir(parents=True, exist_ok=True)
        scenario_file.write_text(gen.yaml_text(), encoding="utf-8")
        row["scenario_file"] = str(scenario_file)
        # One logger name for every run: the runner makes a logger per scenario name,
        # and logging keeps every logger forever (two per name, ~2 KB: this soak found
        # it); with unique names that is growth of the harness, not of the service.
        running = gen.scenario.model_copy(update={"name": "soak"})
        if record_dir is not None:
            record_dir.mkdir(parents=True, exist_ok=True)
        result = asyncio.run(
            run_scenario(
                running,
                progress=progress,
                record_dir=record_dir,
                record_max_bytes=RECORD_ROTATE_BYTES,
            )
        )
        result.rows.clear()  # the trajectory is the runner's, not ours to keep
        row.update(
            outcome=result.outcome,
            duration_s=result.duration_s,
            sim_time_s=result.sim_time_s,
            min_clearance_m=result.min_clearance_m,
            max_intrusion_m=result.max_intrusion_m,
            intrusion_bound_m=result.intrusion_bound_m,
            ticks=result.ticks,
            late_ticks=result.late_ticks,
        )
    except Exception:
        row.update(outcome="crash", error=traceback.format_exc(limit=8))
    counts, errors = logs.take()
    row["log"] = counts
    row["warnings"] = sum(counts.values())
    if errors and row.get("outcome") != "crash":
        # An ERROR from the service or asyncio (a guidance fault, an exception in a
        # callback) is a crash even if the run carried on: the soak exists to find them.
        row["outcome_run"] = row.get("outcome")
        row.update(outcome="crash", error="\n".join(errors))
    row["wall_time_s"] = time.perf_counter() - t0
    return row


def _worker_main(conn: Connection, seed: int, margin_m: float, out_dir: str) -> None:
    """A many-runs process: runs what it is sent, one service after the other, and
    samples its own memory after each run."""
    sim_total = 0.0
    out = FsPath(out_dir)
    while True:
        msg = conn.recv()
        if msg is None:
            return
        index = int(msg)
        row = run_one(seed, index, out, margin_m=margin_m)
        sim_total += float(row.get("sim_time_s") or 0.0)
        mem = memory_sample()
        mem["sim_s"] = sim_total
        mem["index"] = index
        row["memory"] = mem
        row["worker"] = os.getpid()
        conn.send(row)


# -- the long run ----------------------------------------------------------------------

_SERVICE_CODE = ("smz_rover/service/", "smz_rover/core/")
_HARNESS_CODE = ("smz_rover/scenario/", "smz_rover/sim/")


def _owner(filename: str) -> str:
    """tracemalloc attribution by the file that allocated a block (not who keeps it: the
    runner's tick rows keep floats the service made, and the simulator's truth log keeps
    pymavlink's)."""
    name = filename.replace(os.sep, "/")
    if any(p in name for p in _SERVICE_CODE):
        return "alloc_service_mb"
    if any(p in name for p in _HARNESS_CODE):
        return "alloc_harness_mb"
    return "alloc_shared_mb"  # smz_rover/mavlink, pymavlink, asyncio, numpy: both sides


def _walk_stops() -> tuple[type, ...]:
    import types

    # Not part of one service instance's state: code, modules and classes, and the
    # shared machinery a service points at (the event loop and its tasks, loggers).
    return (
        type, types.ModuleType, types.FunctionType, types.BuiltinFunctionType,
        types.CodeType, types.FrameType, types.MethodType, logging.Logger,
        asyncio.AbstractEventLoop, asyncio.Future, asyncio.Handle,
    )  # fmt: skip


def reachable_bytes(root: object, skip: Sequence[object] = ()) -> int:
    """``sys.getsizeof`` summed over every object reachable from ``root`` (a Service),
    not entering code, classes, modules, loggers, the event loop and its tasks, nor
    ``skip``: what a per-tick deque, dict or buffer of the instance would make grow."""
    stops = _walk_stops()
    seen = {id(o) for o in skip}
    stack = [root]
    total = 0
    while stack:
        o = stack.pop()
        if id(o) in seen:
            continue
        seen.add(id(o))
        if isinstance(o, stops) and o is not root:
            continue
        total += sys.getsizeof(o)
        stack.extend(gc.get_referents(o))
    return total


def _services() -> list[Any]:
    from smz_rover.service.daemon import Service

    return [o for o in gc.get_objects() if type(o) is Service]


def _the_service(before: list[Any]) -> Any:
    """The one Service instance made since ``before`` (those that existed then, held so
    that their ids stay theirs): another test or run in the same process may still hold
    one of its own."""
    old = {id(o) for o in before}
    found = [o for o in _services() if id(o) not in old]
    return found[0] if len(found) == 1 else None


def long_warmup_s(rate_hz: float, duration_s: float) -> float:
    """The service keeps the last ``maxlen`` tick intervals and latencies (bounded
    deques, for the benchmarks): they grow until full, which is a bound being reached,
    not a leak; the fit starts after that (and after a quarter of the run)."""
    from smz_rover.service.daemon import LoopStats

    maxlen = LoopStats().intervals_s.maxlen or 0
    return max(WARMUP_FRACTION * duration_s, 1.1 * maxlen / rate_hz)


def bounds_full(service: Any) -> bool:
    """The Service's bounded per-tick deques (LoopStats) have reached their maxlen."""
    stats = service.loop_stats
    return all(len(d) == d.maxlen for d in (stats.intervals_s, stats.latency_s))


def run_long(
    seed: int, minutes: float, out_dir: FsPath, *, trace: bool = False,
    margin_m: float = DEFAULT_MARGIN_M, record: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """One service lapping a loop for ``minutes`` of simulated time, sampled during the
    run: the bytes reachable from the Service instance (the verdict), RSS and heaps
    (which also hold the runner's and the simulator's per-tick logs, by design), and
    with ``trace`` tracemalloc's bytes by allocating code (about 6x slower)."""
    import tracemalloc

    duration = minutes * 60.0
    gen = generate(
        seed, LONG_INDEX, margin_m=margin_m, path_kind="loop", dynamic=False,
        rate_hz=LONG_RATE_HZ, timeout_s=duration,
    )  # fmt: skip
    samples: list[dict[str, Any]] = []
    next_t = [0.0]
    service: list[Any] = []
    existing = _services()

    def progress(t: float, _timeout: float) -> None:
        if t + 1e-9 < next_t[0]:
            return
        next_t[0] += LONG_SAMPLE_EVERY_S
        if not service:
            service.append(_the_service(existing))
        s: dict[str, Any] = {"t": t, **memory_sample()}
        if service[0] is not None:
            # Not the observer: that is the runner's, holding its rows and the simulator.
            s["service_mb"] = reachable_bytes(service[0], [service[0]._on_tick]) / 2**20
            s["bounds_full"] = bounds_full(service[0])
        if trace:
            owners: Counter[str] = Counter()
            for stat in tracemalloc.take_snapshot().statistics("filename"):
                owners[_owner(stat.traceback[0].filename)] += stat.size
            s.update({k: v / 2**20 for k, v in owners.items()})
        samples.append(s)

    if trace:
        tracemalloc.start(1)
    record_dir = out_dir / "long-records" if record else None
    row = run_one(
        seed, LONG_INDEX, out_dir, margin_m=margin_m, gen=gen, progress=progress,
        record_dir=record_dir,
    )  # fmt: skip
    if trace:
        tracemalloc.stop()
    # The fit starts once the service's bounded deques are full (a bound reached is no
    # leak), measured, not foreseen: latency_s fills only on ticks with a new pose.
    full_at = next((s["t"] for s in samples if s.get("bounds_full")), duration)
    warmup = max(long_warmup_s(LONG_RATE_HZ, duration), full_at)
    keys = ["service_mb", *MEMORY_KEYS, "py_kblocks"]
    if trace:
        keys += ["alloc_service_mb", "alloc_shared_mb", "alloc_harness_mb"]
    fit = fit_series(samples, "t", warmup, keys)
    return {
        "run": row,
        "rate_hz": LONG_RATE_HZ,
        "duration_s": duration,
        "ticks": row.get("ticks"),
        "tracemalloc": trace,
        "record": record,
        "fit": fit,
        "verdict_on": ["service_mb"],
        "flat": growth_verdict(fit, ["service_mb"], LONG_MIN_FIT_SPAN_S),
        "samples": samples,
    }


def _long_main(
    conn: Connection, seed: int, minutes: float, trace: bool, out_dir: str, record: bool
) -> None:
    conn.send(run_long(seed, minutes, FsPath(out_dir), trace=trace, record=record))


# -- the soak: processes, budget, report ------------------------------------------------


@dataclass
class _Worker:
    proc: multiprocessing.process.BaseProcess
    conn: Connection
    kind: str  # "many" | "long"
    index: int | None = None  # in flight
    deadline: float = math.inf
    budget: float = math.inf  # wall seconds the run in flight may take


@dataclass
class SoakOptions:
    minutes: float
    seed: int
    jobs: int
    out: FsPath
    margin_m: float = DEFAULT_MARGIN_M
    long_minutes: float = 10.0
    long_trace: bool = False
    long_record: bool = False  # the long run records .tlog and .mcap (rotating)
    quiet: bool = False


@dataclass
class _State:
    rows: dict[int, dict[str, Any]] = field(default_factory=dict)
    long: dict[str, Any] | None = None
    sim_s: float = 0.0
    next_index: int = 0


def run_soak(opts: SoakOptions) -> dict[str, Any]:
    opts.out.mkdir(parents=True, exist_ok=True)
    ctx = multiprocessing.get_context("spawn")  # fresh interpreters: clean memory baselines
    target = opts.minutes * 60.0
    st = _State()
    workers: list[_Worker] = []
    t0 = time.perf_counter()

    def start(kind: str) -> _Worker:
        parent, child = ctx.Pipe()
        if kind == "long":
            args: tuple[Any, ...] = (
                child,
                opts.seed,
                opts.long_minutes,
                opts.long_trace,
                str(opts.out),
                opts.long_record,
            )
            proc = ctx.Process(target=_long_main, args=args, daemon=True)
        else:
            proc = ctx.Process(
                target=_worker_main, args=(child, opts.seed, opts.margin_m, str(opts.out)),
                daemon=True,
            )  # fmt: skip
        proc.start()
        child.close()
        w = _Worker(proc, parent, kind)
        workers.append(w)
        return w

    def feed(w: _Worker) -> None:
        if st.sim_s >= target:
            return
        i = st.next_index
        st.next_index += 1
        # The timeout is known only once generated; generating here is cheap after the
        # first (r_S is cached) and bounds how long the run may take in wall time.
        timeout = generate(opts.seed, i, margin_m=opts.margin_m).scenario.timeout_s
        w.index, w.budget = i, HANG_GRACE_S + timeout
        w.deadline = time.perf_counter() + w.budget
        w.conn.send(i)

    def crashed(w: _Worker, why: str) -> None:
        assert w.index is not None
        gen = generate(opts.seed, w.index, margin_m=opts.margin_m)
        row = {
            **_describe(gen),
            "outcome": "crash",
            "error": why,
            "worker": w.proc.pid,
            "scenario_file": str(opts.out / "scenarios" / f"{gen.name}.yaml"),
        }
        FsPath(row["scenario_file"]).parent.mkdir(parents=True, exist_ok=True)
        FsPath(row["scenario_file"]).write_text(gen.yaml_text(), encoding="utf-8")
        st.rows[w.index] = row
        _report_progress(opts, st, row, target, t0)

    try:
        if opts.long_minutes > 0:
            lw = start("long")
            lw.deadline = time.perf_counter() + HANG_GRACE_S + 600.0 * opts.long_minutes
        for _ in range(max(1, opts.jobs - (1 if opts.long_minutes > 0 else 0))):
            feed(start("many"))
        while any(w.index is not None or w.kind == "long" for w in workers):
            busy = [w for w in workers if w.index is not None or w.kind == "long"]
            ready = multiprocessing.connection.wait([w.conn for w in busy], timeout=1.0)
            now = time.perf_counter()
            for w in busy:
                if w.conn in ready:
                    try:
                        msg = w.conn.recv()
                    except (EOFError, OSError):
                        msg = None
                    if msg is None:  # the process died mid-run
                        w.proc.join(5.0)
                        code = w.proc.exitcode
                        if w.kind == "long":
                            st.long = {"error": f"long-run process died (exit code {code})"}
                        else:
                            crashed(w, f"worker process died (exit code {code})")
                        _retire(w, workers)
                        if w.kind == "many":
                            feed(start("many"))
                        continue
                    if w.kind == "long":
                        st.long = msg  # its simulated time is reported on its own
                        if not opts.quiet:
                            sys.stderr.write(f"long run done: {msg['run'].get('outcome')}\n")
                        _retire(w, workers)
                        feed(start("many"))  # its CPU goes to the many runs
                        continue
                    assert w.index is not None
                    st.rows[w.index] = msg
                    st.sim_s += float(msg.get("sim_time_s") or 0.0)
                    w.index = None
                    _report_progress(opts, st, msg, target, t0)
                    feed(w)
                elif now > w.deadline:
                    if w.kind == "long":
                        st.long = {"error": "long run hung (no result within its wall budget)"}
                        _retire(w, workers, kill=True)
                        continue
                    crashed(w, f"hang: no result within {w.budget:.0f} s of wall time")
                    _retire(w, workers, kill=True)
                    feed(start("many"))
    finally:
        for w in list(workers):
            _retire(w, workers, kill=w.index is not None or w.kind == "long")
    wall = time.perf_counter() - t0
    report = build_report(opts, st, wall)
    write_report(report, [st.rows[i] for i in sorted(st.rows)], opts.out)
    return report


def _retire(w: _Worker, workers: list[_Worker], kill: bool = False) -> None:
    if w in workers:
        workers.remove(w)
    if kill:
        w.proc.kill()  # only ever a process this soak started
    else:
        with contextlib.suppress(OSError, BrokenPipeError):
            w.conn.send(None)
    w.proc.join(10.0)
    w.conn.close()


def _report_progress(
    opts: SoakOptions, st: _State, row: dict[str, Any], target: float, t0: float
) -> None:
    if opts.quiet:
        return
    clearance = row.get("min_clearance_m")
    line = (
        f"[{len(st.rows):4d}] {row.get('name')} {row.get('world', '?'):7s} "
        f"{row.get('path', '?'):8s} {row.get('outcome', '?'):9s} "
        f"clr {'-' if clearance is None else f'{clearance:.3f}'} m  "
        f"sim {st.sim_s / 60:6.1f}/{target / 60:.1f} min  wall {time.perf_counter() - t0:6.0f} s"
    )
    sys.stderr.write(line + "\n")
    sys.stderr.flush()


def _min(values: Sequence[float | None]) -> float | None:
    known = [v for v in values if v is not None and math.isfinite(v)]
    return min(known) if known else None


def build_report(opts: SoakOptions, st: _State, wall_s: float) -> dict[str, Any]:
    rows = [st.rows[i] for i in sorted(st.rows)]
    outcomes = Counter(r.get("outcome", "?") for r in rows)
    by_world: dict[str, Any] = {}
    for world in (WORLD_2RS, WORLD_DYNAMIC):
        group = [r for r in rows if r.get("world") == world]
        by_world[world] = {
            "runs": len(group),
            "outcomes": dict(Counter(r.get("outcome") for r in group)),
            "collisions": sum(r.get("outcome") == "collision" for r in group),
            "below_b_s": _below_b_s(group),
            "min_clearance_m": _min([r.get("min_clearance_m") for r in group]),
            "min_clearance_minus_footprint_m": _min(
                [
                    r["min_clearance_m"] - r["footprint_m"]
                    for r in group
                    if r.get("min_clearance_m") is not None
                ]
            ),
        }
    by_path = {
        k: dict(Counter(r.get("outcome") for r in rows if r.get("path") == k)) for k in PATH_KINDS
    }
    unexpected = [
        r["name"] for r in rows
        if r.get("outcome") not in (r.get("expected"), "crash", "collision")
    ]  # fmt: skip
    crashes = [
        {
            "index": r["index"],
            "name": r.get("name"),
            "seed": opts.seed,
            "error": r.get("error"),
            "scenario_file": r.get("scenario_file"),
            "rerun": f"smz-rover scenario run {r.get('scenario_file')} --out "
            f"{opts.out / 'rerun' / str(r.get('name'))}",
        }
        for r in rows
        if r.get("outcome") == "crash"
    ]
    collisions = [
        {
            "name": r["name"],
            "world": r.get("world"),
            "scenario_file": r.get("scenario_file"),
            "duration_s": r.get("duration_s"),
            "min_gap_m": r.get("min_gap_m"),
            "required_gap_m": r.get("required_gap_m"),
        }
        for r in rows
        if r.get("outcome") == "collision"
    ]
    memory = _many_runs_memory(rows)
    log_totals: Counter[str] = Counter()
    for r in rows:
        log_totals.update(r.get("log", {}))
    long = st.long
    if long is not None and "run" in long:
        long = {k: v for k, v in long.items()}
        long["run"] = {k: v for k, v in long["run"].items() if k != "log"}
    report: dict[str, Any] = {
        "seed": opts.seed,
        "minutes_target": opts.minutes,
        "jobs": opts.jobs,
        "margin_m": opts.margin_m,
        "growth_limit_mb_per_h": GROWTH_LIMIT_MB_PER_H,
        "runs": len(rows),
        "sim_minutes": sum(float(r.get("sim_time_s") or 0.0) for r in rows) / 60.0,
        "wall_time_s": wall_s,
        "outcomes": dict(outcomes),
        "by_world": by_world,
        "by_path": by_path,
        "unexpected_outcomes": unexpected,
        "collisions_2rs": by_world[WORLD_2RS]["collisions"],
        "collisions_dynamic": by_world[WORLD_DYNAMIC]["collisions"],
        "collisions": collisions,
        # The safety filter's certificate (core.safety): clearance >= B_S on every
        # physics step of a static world; a run below it fails the soak (issue 15).
        "below_b_s_2rs": by_world[WORLD_2RS]["below_b_s"],
        "min_clearance_m": _min([r.get("min_clearance_m") for r in rows]),
        "crashes": crashes,
        "warnings": dict(log_totals),
        "memory": memory,
        "long_run": long,
    }
    report["failures"] = failures(report)
    report["ok"] = not report["failures"]
    return report


def _below_b_s(rows: list[dict[str, Any]]) -> list[str]:
    """Runs whose clearance over the physics steps went below their B_S."""
    return [
        str(r.get("name"))
        for r in rows
        if r.get("min_clearance_m") is not None
        and r.get("b_s_m") is not None
        and r["min_clearance_m"] < r["b_s_m"]
    ]


def _many_runs_memory(rows: list[dict[str, Any]]) -> dict[str, Any]:
    per_worker: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        if "memory" in r:
            per_worker.setdefault(int(r["worker"]), []).append(r["memory"])
    keys = [*MEMORY_KEYS, "py_kblocks"]
    fits = []
    for pid, samples in per_worker.items():
        samples.sort(key=lambda s: s["sim_s"])
        # Warm-up: the first quarter of the process's driving, and at least two runs.
        warm = max(
            WARMUP_FRACTION * samples[-1]["sim_s"], samples[min(1, len(samples) - 1)]["sim_s"]
        )
        fit = fit_series(samples, "sim_s", warm, keys)
        fit["worker"] = pid
        fit["sim_h"] = samples[-1]["sim_s"] / 3600.0
        fit["flat"] = growth_verdict(fit, MEMORY_KEYS, MIN_FIT_SPAN_S)
        fit["series"] = [[round(s["sim_s"], 1), *(s.get(k) for k in keys)] for s in samples]
        fits.append(fit)
    verdicts = [f["flat"] for f in fits]
    flat = combine(verdicts)
    return {"workers": fits, "series_columns": ["sim_s", *keys], "flat": flat}


def combine(verdicts: Sequence[bool | None]) -> bool | None:
    """One growth anywhere is growth; flat needs every process measured flat."""
    if any(v is False for v in verdicts):
        return False
    return True if verdicts and all(verdicts) else None


def failures(report: dict[str, Any]) -> list[str]:
    """Why the soak fails (empty: it passed). Unknown memory verdicts (too few samples)
    do not fail it; a measured growth does."""
    out = []
    if report["collisions_2rs"]:
        out.append(f"{report['collisions_2rs']} collision(s) in 2 r_S worlds")
    below = report.get("below_b_s_2rs") or []
    if below:
        out.append(f"{len(below)} run(s) below B_S in 2 r_S worlds: {', '.join(below[:5])}")
    if report["crashes"]:
        out.append(f"{len(report['crashes'])} crash(es)")
    if report["memory"].get("flat") is False:
        out.append("memory grew across runs")
    long = report.get("long_run") or {}
    if long.get("error"):
        out.append(f"long run: {long['error']}")
    if long.get("flat") is False:
        out.append("memory grew within the long run")
    run = long.get("run") or {}
    if run.get("outcome") == "crash":
        out.append("long run crashed")
    if run.get("outcome") == "collision":
        out.append("collision in the long run (a 2 r_S world)")
    return out


def _cell(v: Any) -> Any:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.4g}" if abs(v) >= 1000 else f"{v:.4f}"
    if v is None:
        return ""
    return str(v).strip().splitlines()[-1] if isinstance(v, str) and "\n" in v else v


def write_report(report: dict[str, Any], rows: list[dict[str, Any]], out: FsPath) -> None:
    (out / "soak.json").write_text(
        json.dumps(_json_safe(report), indent=1) + "\n", encoding="utf-8"
    )
    with open(out / "runs.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(RUN_FIELDS)
        for r in rows:
            w.writerow(
                [
                    _cell(r.get(k, r.get("memory", {}).get("rss_mb") if k == "rss_mb" else None))
                    for k in RUN_FIELDS
                ]
            )


def _json_safe(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {str(k): _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    return v


def _mb(v: float | None, unit: str = "MB") -> str:
    return "n/a" if v is None else f"{v:.2f} {unit}"


def summary_text(report: dict[str, Any]) -> str:
    w2, wd = report["by_world"][WORLD_2RS], report["by_world"][WORLD_DYNAMIC]
    lines = [
        f"soak seed {report['seed']}: {report['runs']} runs, {report['sim_minutes']:.1f} min "
        f"simulated in {report['wall_time_s']:.0f} s wall ({report['jobs']} jobs)",
        "outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(report["outcomes"].items())),
        "by path:  "
        + "; ".join(
            f"{k}: " + ", ".join(f"{o} {n}" for o, n in sorted(v.items()))
            for k, v in report["by_path"].items()
            if v
        ),
        f"2 r_S worlds: {w2['runs']} runs, {w2['collisions']} collisions, "
        f"{len(w2['below_b_s'])} below B_S, min clearance "
        f"{_mb(w2['min_clearance_m'], 'm')} (footprint margin "
        f"{_mb(w2['min_clearance_minus_footprint_m'], 'm')})",
        f"dynamic worlds (no guarantee): {wd['runs']} runs, {wd['collisions']} collisions, "
        f"min clearance {_mb(wd['min_clearance_m'], 'm')}",
        f"unexpected outcomes (timeout/stopped on open paths, not failures): "
        f"{len(report['unexpected_outcomes'])}",
        f"crashes: {len(report['crashes'])}",
    ]
    for c in report["crashes"][:3]:
        lines.append(f"  {c['name']}: {str(c['error']).strip().splitlines()[-1]}")
        lines.append(f"    re-run: {c['rerun']}")
    for c in report["collisions"][:5]:
        lines.append(f"  collision {c['name']} ({c['world']}): {c['scenario_file']}")
    mem = report["memory"]
    for f in mem["workers"]:
        lines.append(
            f"memory, worker {f['worker']} ({f['samples']} runs, {f['sim_h']:.2f} h): RSS "
            f"{_mb(f.get('rss_mb_start'))} -> {_mb(f.get('rss_mb_end'))}; slopes: RSS "
            f"{_mb(f.get('rss_mb_per_h'), 'MB/h')}, C heap {_mb(f.get('heap_mb_per_h'), 'MB/h')}"
            f", Python heap {_mb(f.get('py_mb_per_h'), 'MB/h')}; flat: {_verdict(f['flat'])}"
        )
    long = report.get("long_run")
    if long and "fit" in long:
        fit = long["fit"]
        run = long["run"]
        lines.append(
            f"long run ({long['duration_s'] / 60:.1f} min at {long['rate_hz']:g} Hz, "
            f"{run.get('outcome')}, clr {_mb(run.get('min_clearance_m'), 'm')}): service "
            f"instance {_mb(fit.get('service_mb_start'))} -> {_mb(fit.get('service_mb_end'))}"
            f", slope after {fit['warmup_s']:.0f} s {_mb(fit.get('service_mb_per_h'), 'MB/h')}"
            f"; flat: {_verdict(long['flat'])}"
        )
        lines.append(
            f"  process RSS {_mb(fit.get('rss_mb_start'))} -> {_mb(fit.get('rss_mb_end'))} "
            f"(slope {_mb(fit.get('rss_mb_per_h'), 'MB/h')}: the runner's and simulator's "
            "per-tick logs, by design)"
        )
    elif long:
        lines.append(f"long run: {long.get('error')}")
    lines.append("PASS" if report["ok"] else "FAIL: " + "; ".join(report["failures"]))
    return "\n".join(lines)


def _verdict(v: bool | None) -> str:
    return "unknown (too little driving to fit)" if v is None else "yes" if v else "NO"


# -- command line ------------------------------------------------------------------------


def _positive(text: str, name: str, *, allow_zero: bool = False) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"{name} = {text!r}: not a number") from None
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        raise ConfigError(
            f"{name} = {text}: must be a finite number > 0"
            if not allow_zero
            else f"{name} = {text}: must be a finite number >= 0"
        )
    return v


def _integer(text: str, name: str, low: int | None = None) -> int:
    try:
        v = int(text)
    except ValueError:
        raise ConfigError(f"{name} = {text!r}: not an integer") from None
    if low is not None and v < low:
        raise ConfigError(f"{name} = {v}: must be >= {low}")
    return v


def soak_command(args: argparse.Namespace) -> int:
    opts = SoakOptions(
        minutes=_positive(args.minutes, "--minutes"),
        seed=_integer(args.seed, "--seed"),
        jobs=_integer(args.jobs, "--jobs", 1),
        out=FsPath(args.out),
        margin_m=_positive(args.margin, "--margin", allow_zero=True),
        long_minutes=_positive(args.long_minutes, "--long-minutes", allow_zero=True),
        long_trace=args.long_tracemalloc,
        long_record=args.record,
        quiet=args.quiet,
    )
    if 0.0 < opts.long_minutes * 60.0 < LONG_MIN_S:
        raise ConfigError(
            f"--long-minutes = {args.long_minutes}: use 0 (none) or >= {LONG_MIN_S / 60:.2f}"
        )
    ensure_out_dir(opts.out)  # a folder that cannot be written: one line, before the soak
    report = run_soak(opts)
    print(summary_text(report))
    print(f"wrote {opts.out}/soak.json, runs.csv, scenarios/")
    return 0 if report["ok"] else 1


def add_soak_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "soak", help="random seeded scenarios back to back: collisions, crashes, memory"
    )
    # Strings, checked by soak_command: a bad value is one line, not argparse's usage.
    p.add_argument("--minutes", required=True, help="simulated driving to do (minutes)")
    p.add_argument("--seed", default="0", help="generator seed (scenario i of seed S is fixed)")
    p.add_argument("--jobs", default="1", help="parallel processes (default 1)")
    p.add_argument("--out", default="out/soak", help="output folder (default out/soak)")
    p.add_argument(
        "--margin",
        default=str(DEFAULT_MARGIN_M),
        help=f"passages are >= 2 r_S + this (m, default {DEFAULT_MARGIN_M})",
    )
    p.add_argument(
        "--long-minutes",
        default="13",
        help="simulated minutes of the long single run (0: none; default 13: its bounded "
        "deques fill in about 500 s, and the verdict needs 120 s after that)",
    )
    p.add_argument(
        "--long-tracemalloc",
        action="store_true",
        help="attribute the long run's memory to the code that allocated it (6x slower)",
    )
    p.add_argument(
        "--record",
        action="store_true",
        help="the long run records its .tlog and .mcap (rotating at 4 MB) in DIR/long-records: "
        "the memory verdict then covers recording",
    )
    p.add_argument("--quiet", action="store_true", help="no line per run on stderr")
    p.set_defaults(handler=soak_command)
