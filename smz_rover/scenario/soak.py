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

This module is the command line; the generator is ``soak_generate``, the memory
probes ``soak_memory``, the runs and their worker pool ``soak_pool``, the report
``soak_report``. The names tests and tools use are re-exported here.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path as FsPath

from smz_rover.config import ConfigError
from smz_rover.scenario.outdir import ensure_out_dir
from smz_rover.scenario.soak_generate import (
    DEFAULT_MARGIN_M,
    PATH_KINDS,
    WORLD_2RS,
    WORLD_DYNAMIC,
    Generated,
    generate,
    r_s_of,
    scenario_yaml,
)
from smz_rover.scenario.soak_memory import (
    fit_series,
    growth_verdict,
    memory_sample,
    reachable_bytes,
    slope,
)
from smz_rover.scenario.soak_pool import LONG_MIN_S, run_long, run_one, run_soak
from smz_rover.scenario.soak_report import (
    RUN_FIELDS,
    SoakOptions,
    build_report,
    combine,
    failures,
    summary_text,
    write_report,
)

__all__ = [
    "DEFAULT_MARGIN_M",
    "PATH_KINDS",
    "RUN_FIELDS",
    "WORLD_2RS",
    "WORLD_DYNAMIC",
    "Generated",
    "SoakOptions",
    "add_soak_parser",
    "build_report",
    "combine",
    "failures",
    "fit_series",
    "generate",
    "growth_verdict",
    "memory_sample",
    "r_s_of",
    "reachable_bytes",
    "run_long",
    "run_one",
    "run_soak",
    "scenario_yaml",
    "slope",
    "soak_command",
    "summary_text",
    "write_report",
]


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
