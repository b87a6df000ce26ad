"""``smz-rover scenario run|batch``: evaluate the guidance on scenario files."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import sys
from collections.abc import Callable
from pathlib import Path as FsPath

from smz_rover.config import ConfigError, load_config, read_yaml
from smz_rover.scenario import barn
from smz_rover.scenario.batch import default_jobs, run_batch, scenario_files, totals
from smz_rover.scenario.outdir import ensure_out_dir
from smz_rover.scenario.outputs import write_fleet_outputs, write_outputs
from smz_rover.scenario.runner import MCAP_FILE, TLOG_FILE, run_scenario
from smz_rover.world.model import is_fleet_data, load_fleet, load_scenario


def _progress(name: str) -> Callable[[float, float], None]:
    tty = sys.stderr.isatty()
    every = 1.0 if tty else 10.0  # a live line on a terminal, a line per 10 s in logs

    def progress(t: float, timeout: float) -> None:
        if abs(t / every - round(t / every)) < 1e-6:
            end = "" if tty else "\n"
            sys.stderr.write(f"{chr(13) if tty else ''}{name}: t = {t:6.1f} / {timeout:.0f} s{end}")
            sys.stderr.flush()

    return progress


def _delays(items: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        rid, sep, value = item.partition("=")
        try:
            seconds = float(value)
        except ValueError:
            seconds = math.nan
        if not sep or not rid or not math.isfinite(seconds) or seconds < 0.0:
            raise ConfigError(f"--delay {item!r}: expected ROVER_ID=SECONDS, e.g. rover2=0.3")
        out[rid] = seconds
    return out


def _run_fleet(args: argparse.Namespace, path: FsPath) -> int:
    from smz_rover.scenario.fleet import one_line, run_fleet_compared

    fleet = load_fleet(path)
    base = load_config(args.config) if args.config else None
    out = ensure_out_dir(FsPath(args.out))
    if args.seed is not None:
        fleet = fleet.model_copy(update={"seed": args.seed})
    result = asyncio.run(
        run_fleet_compared(
            fleet,
            fleet_enabled=None if args.fleet is None else args.fleet == "on",
            inject_delay=_delays(args.delay),
            base_config=base,
            rate_hz=args.rate,
            max_real_time_factor=args.max_rtf,
            zenoh_listen=args.zenoh_listen or None,
            progress=_progress(fleet.name),
            record_dir=None if args.no_record else out,
            secure=args.secure,
        )
    )
    sys.stderr.write("\n")
    write_fleet_outputs(result, fleet, out, plot=not args.no_plot)
    print(one_line(result))
    csvs = ", ".join(f"trajectory-{rid}.csv" for rid in result.ids)
    records = [
        name
        for rid in result.ids
        for name in (f"mavlink-{rid}.tlog", f"telemetry-{rid}.mcap")
        if not args.no_record and (out / name).exists()
    ]
    print(
        f"wrote {out}/summary.json, {csvs}, separation.csv"
        + ("" if args.no_plot else ", trajectory.png")
        + "".join(f", {name}" for name in records)
    )
    return 0


def _run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    path = FsPath(args.file)
    if is_fleet_data(read_yaml(path)):
        return _run_fleet(args, path)
    if args.fleet is not None or args.delay or args.zenoh_listen or args.max_rtf is not None:
        raise ConfigError(
            f"{path}: --fleet, --delay, --zenoh-listen and --max-rtf are for fleet files "
            "(a rovers: list)"
        )
    scenario = load_scenario(path)
    base = load_config(args.config) if args.config else None
    out = ensure_out_dir(FsPath(args.out))  # before the run, not after it
    progress = _progress(scenario.name)

    result = asyncio.run(
        run_scenario(
            scenario,
            seed=args.seed,
            rate_hz=args.rate,
            base_config=base,
            progress=progress,
            record_dir=None if args.no_record else out,
        )
    )
    sys.stderr.write("\n")
    ref = barn.reference_for(path)
    if ref is not None:
        result.barn = barn.score(result.outcome == "reached", result.duration_s, ref)
    write_outputs(result, scenario, out, plot=not args.no_plot)
    s = result.summary()
    print(
        f"{s['name']}: {s['outcome']} in {s['duration_s']:.2f} s; min clearance "
        f"{s['min_clearance_m']:.3f} m (B_S {result.safety_margin_m:g}); max wheel "
        f"ratio {s['max_wheel_ratio']:.3f}; intrusion {s['max_intrusion_m']:.3f} m "
        f"(bound {s['intrusion_bound_m']:.3f}); {s['real_time_factor']:.0f}x real time"
    )
    written = ["summary.json", "trajectory.csv"] + ([] if args.no_plot else ["trajectory.png"])
    if not args.no_record:
        written += [name for name in (TLOG_FILE, MCAP_FILE) if (out / name).exists()]
    print(f"wrote {out}/" + ", ".join(written))
    return 0


def _batch(args: argparse.Namespace) -> int:
    files = scenario_files(args.paths)
    out = ensure_out_dir(FsPath(args.out))
    results = run_batch(
        files,
        out,
        jobs=args.jobs,
        config_file=args.config,
        seed=args.seed,
        rate_hz=args.rate,
        plot=not args.no_plot,
        fleet=args.fleet,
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

    r = ssub.add_parser(
        "run",
        help="run one scenario or fleet file; writes summary.json, trajectory.csv/.png",
    )
    r.add_argument("file")
    common(r)
    r.add_argument(
        "--no-record",
        action="store_true",
        help=f"skip {TLOG_FILE} and {MCAP_FILE} (the MAVLink and Foxglove recordings)",
    )
    r.add_argument(
        "--fleet", choices=["on", "off"], help="fleet files: override every rover's fleet.enabled"
    )
    r.add_argument(
        "--delay",
        action="append",
        default=[],
        metavar="ID=SECONDS",
        help="fleet files: inject a telemetry delay for that rover (repeatable); the summary "
        "then compares with the same run without delay",
    )
    r.add_argument(
        "--max-rtf",
        type=float,
        metavar="X",
        help="fleet files: at most X simulated seconds per wall second (default: no cap)",
    )
    r.add_argument(
        "--zenoh-listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="fleet files: the zenoh router's endpoint (default a free tcp/127.0.0.1 port), "
        "e.g. for `smz-rover dashboard --mode client --connect ENDPOINT`",
    )
    r.add_argument(
        "--secure",
        action="store_true",
        help="fleet files: fresh fleet credentials; the router and every rover on mutual "
        "TLS with zenoh access control (docs/fleet.md, 'Fleet security')",
    )
    r.set_defaults(handler=_run)

    b = ssub.add_parser("batch", help="run many scenarios in parallel; writes results.csv/.md")
    b.add_argument("paths", nargs="+", metavar="FILES_OR_DIRS")
    b.add_argument("--jobs", type=int, default=default_jobs(), help="parallel processes")
    b.add_argument(
        "--fleet",
        choices=["on", "off", "both"],
        help="fleet files: override their fleet switch, or run each both ways",
    )
    common(b)
    b.set_defaults(handler=_batch)
