"""``smz-rover scenario run|batch``: evaluate the guidance on scenario files."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from pathlib import Path as FsPath

from smz_rover.config import load_config
from smz_rover.scenario import barn
from smz_rover.scenario.batch import default_jobs, run_batch, scenario_files, totals
from smz_rover.scenario.model import load_scenario
from smz_rover.scenario.runner import run_scenario, write_outputs


def _run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    path = FsPath(args.file)
    scenario = load_scenario(path)
    base = load_config(args.config) if args.config else None

    tty = sys.stderr.isatty()
    every = 1.0 if tty else 10.0  # a live line on a terminal, a line per 10 s in logs

    def progress(t: float, timeout: float) -> None:
        if abs(t / every - round(t / every)) < 1e-6:
            end = "" if tty else "\n"
            sys.stderr.write(
                f"{chr(13) if tty else ''}{scenario.name}: t = {t:6.1f} / {timeout:.0f} s{end}"
            )
            sys.stderr.flush()

    result = asyncio.run(
        run_scenario(
            scenario, seed=args.seed, rate_hz=args.rate, base_config=base, progress=progress
        )
    )
    sys.stderr.write("\n")
    ref = barn.reference_for(path)
    if ref is not None:
        result.barn = barn.score(result.outcome == "reached", result.duration_s, ref)
    out = FsPath(args.out)
    write_outputs(result, scenario, out, plot=not args.no_plot)
    s = result.summary()
    print(
        f"{s['name']}: {s['outcome']} in {s['duration_s']:.2f} s; min clearance "
        f"{s['min_clearance_m']:.3f} m (B_S {scenario.guidance.safety_margin_m:g}); max wheel "
        f"ratio {s['max_wheel_ratio']:.3f}; intrusion {s['max_intrusion_m']:.3f} m "
        f"(bound {s['intrusion_bound_m']:.3f}); {s['real_time_factor']:.0f}x real time"
    )
    print(
        f"wrote {out}/summary.json, trajectory.csv" + ("" if args.no_plot else ", trajectory.png")
    )
    return 0


def _batch(args: argparse.Namespace) -> int:
    files = scenario_files(args.paths)
    results = run_batch(
        files,
        FsPath(args.out),
        jobs=args.jobs,
        config_file=args.config,
        seed=args.seed,
        rate_hz=args.rate,
        plot=not args.no_plot,
    )
    tot = totals(results)
    print(json.dumps(tot, indent=2))
    print(f"wrote {args.out}/results.csv and results.md")
    return 1 if tot["crashed"] else 0


def add_scenario_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("scenario", help="run scenario files: simulator + service in lockstep")
    ssub = p.add_subparsers(dest="scenario_command", required=True, metavar="COMMAND")

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("--out", required=True, help="output folder")
        q.add_argument("--config", help="service config to start from (scenario blocks win)")
        q.add_argument("--seed", type=int, help="override the scenario's seed")
        q.add_argument("--rate", type=float, help="guidance rate in Hz (default: the config's)")
        q.add_argument("--no-plot", action="store_true", help="skip trajectory.png")

    r = ssub.add_parser("run", help="run one scenario; writes summary.json, trajectory.csv/.png")
    r.add_argument("file")
    common(r)
    r.set_defaults(handler=_run)

    b = ssub.add_parser("batch", help="run many scenarios in parallel; writes results.csv/.md")
    b.add_argument("paths", nargs="+", metavar="FILES_OR_DIRS")
    b.add_argument("--jobs", type=int, default=default_jobs(), help="parallel processes")
    common(b)
    b.set_defaults(handler=_batch)
