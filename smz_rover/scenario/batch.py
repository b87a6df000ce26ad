"""Run many scenarios in parallel processes and tabulate them (results.csv, results.md)."""

from __future__ import annotations

import asyncio
import concurrent.futures
import csv
import logging
import math
import multiprocessing
import os
import shutil
import sys
import time
import traceback
from collections.abc import Iterable
from pathlib import Path as FsPath
from typing import Any

from smz_rover.config import ConfigError, load_config, read_yaml
from smz_rover.scenario import barn
from smz_rover.scenario.outputs import write_fleet_outputs, write_outputs
from smz_rover.scenario.runner import run_scenario
from smz_rover.world.model import is_fleet_data, load_scenario, parse_fleet

COLUMNS = (
    "scenario",
    "outcome",
    "duration_s",
    "min_clearance_m",
    "max_wheel_ratio",
    "path_length_m",
    "barn_score",
    "barn_passage_m",
    "r_s_m",
    "wall_time_s",
    "min_gap_m",  # fleets: the closest pair's distance minus their footprints
)

_log = logging.getLogger(__name__)


def scenario_files(items: Iterable[str]) -> list[FsPath]:
    """Files and directories (their *.yaml, sorted) in the order given."""
    out: list[FsPath] = []
    for item in items:
        p = FsPath(item)
        if p.is_dir():
            out.extend(sorted(q for q in p.glob("*.yaml") if q.is_file()))
        elif p.is_file():
            out.append(p)
        else:
            raise ConfigError(f"{item}: no such scenario file or directory")
    if not out:
        raise ConfigError("no scenario files given")
    return out


def run_one(
    file: str,
    out_dir: str | None,
    *,
    config_file: str | None = None,
    seed: int | None = None,
    rate_hz: float | None = None,
    plot: bool = True,
    fleet: str | None = None,
) -> dict[str, Any]:
    """Run one scenario file (in this process) and return its summary with BARN fields.

    A fleet file (a ``rovers:`` key) runs all its rovers (``fleet``: "on"/"off"
    overrides its fleet switch) and returns the fleet's summary."""
    logging.getLogger("smz_rover").setLevel(logging.WARNING)
    path = FsPath(file)
    base = load_config(config_file) if config_file else None
    data = read_yaml(path)
    if is_fleet_data(data):
        return _run_fleet_file(path, data, out_dir, base, rate_hz, plot, fleet)
    scenario = load_scenario(path)
    result = asyncio.run(run_scenario(scenario, seed=seed, rate_hz=rate_hz, base_config=base))
    ref = barn.reference_for(path)
    if ref is not None:
        result.barn = barn.score(result.outcome == "reached", result.duration_s, ref)
        circles = [
            (ob.circle.center[0], ob.circle.center[1], ob.circle.radius)
            for ob in scenario.world.obstacles
            if ob.circle is not None
        ]
        goal = scenario.path.waypoints[-1]
        start = (scenario.start.north, scenario.start.east)
        try:
            result.barn["passage_m"] = barn.widest_passage_m(circles, start, (goal[0], goal[1]))
        except ImportError:
            _log.warning("BARN's widest passage needs scipy: pip install 'smz-rover[planner]'")
            result.barn["passage_m"] = None
    if out_dir is not None:
        write_outputs(result, scenario, FsPath(out_dir), plot=plot)
    summary = result.summary()
    summary["file"] = str(path)
    return summary


def _run_fleet_file(
    path: FsPath,
    data: Any,
    out_dir: str | None,
    base: Any,
    rate_hz: float | None,
    plot: bool,
    fleet: str | None,
) -> dict[str, Any]:
    from smz_rover.scenario.fleet import batch_summary, run_fleet_compared

    spec = parse_fleet(data, str(path))
    enabled = None if fleet is None else fleet == "on"
    result = asyncio.run(
        run_fleet_compared(spec, fleet_enabled=enabled, base_config=base, rate_hz=rate_hz)
    )
    if out_dir is not None:
        write_fleet_outputs(result, spec, FsPath(out_dir), plot=plot)
    summary = batch_summary(result)
    summary["file"] = str(path)
    return summary


Task = tuple[str, str, str | None, int | None, float | None, bool, str | None]


def _worker(args: Task) -> dict[str, Any]:
    file, out_dir, config_file, seed, rate_hz, plot, fleet = args
    try:
        return run_one(
            file,
            out_dir,
            config_file=config_file,
            seed=seed,
            rate_hz=rate_hz,
            plot=plot,
            fleet=fleet,
        )
    except ConfigError as exc:
        return {"name": FsPath(file).stem, "file": file, "outcome": "error", "error": str(exc)}
    except Exception:
        return {
            "name": FsPath(file).stem,
            "file": file,
            "outcome": "crash",
            "error": traceback.format_exc(limit=5),
        }


def run_batch(
    files: list[FsPath],
    out: FsPath,
    *,
    jobs: int,
    config_file: str | None = None,
    seed: int | None = None,
    rate_hz: float | None = None,
    plot: bool = True,
    fleet: str | None = None,
) -> list[dict[str, Any]]:
    """``fleet``: "on"/"off" overrides every fleet file's switch; "both" runs each
    fleet file twice (named ``<file>-on`` and ``<file>-off``)."""
    out.mkdir(parents=True, exist_ok=True)
    tasks: list[Task] = []
    names: list[str] = []
    for f, name in zip(files, _unique_names(files), strict=True):
        if fleet == "both" and _is_fleet_file(f):
            switches: list[tuple[str | None, str]] = [("on", "-on"), ("off", "-off")]
        else:
            switches = [(None if fleet == "both" else fleet, "")]
        for switch, suffix in switches:
            names.append(name + suffix)
            tasks.append((str(f), str(out / names[-1]), config_file, seed, rate_hz, plot, switch))
    results: list[dict[str, Any]] = [{} for _ in tasks]
    t0 = time.perf_counter()
    done = 0
    # Fresh interpreters, not forks: a process that has used zenoh (a test, a caller
    # that ran a fleet) forks children whose zenoh runtime threads are gone, and the
    # first fleet run in such a child hangs.
    spawn = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=spawn) as pool:
        futures = {pool.submit(_worker, t): i for i, t in enumerate(tasks)}
        for fut in concurrent.futures.as_completed(futures):
            i = futures[fut]
            results[i] = fut.result()
            results[i]["name"] = names[i]
            done += 1
            _progress(done, len(tasks), results[i], time.perf_counter() - t0)
    write_tables(results, out)
    return results


def _is_fleet_file(path: FsPath) -> bool:
    try:
        return is_fleet_data(read_yaml(path))
    except ConfigError:
        return False  # the worker reports it


def _unique_names(files: list[FsPath]) -> list[str]:
    seen: dict[str, int] = {}
    names = []
    for f in files:
        n = seen.get(f.stem, 0)
        seen[f.stem] = n + 1
        names.append(f.stem if n == 0 else f"{f.stem}-{n}")
    return names


def _progress(done: int, total: int, res: dict[str, Any], elapsed: float) -> None:
    tty = sys.stderr.isatty()
    columns = shutil.get_terminal_size().columns if tty else 0
    sys.stderr.write(progress_line(done, total, res, elapsed, columns))
    sys.stderr.flush()


def progress_line(done: int, total: int, res: dict[str, Any], elapsed: float, columns: int) -> str:
    """The batch's progress: on a terminal (``columns`` > 0) one line rewritten in place,
    cut to the terminal's width so that it never wraps (a wrapped line cannot be
    rewritten with a carriage return); in a log (0) a plain line per finished run."""
    width = 30
    filled = int(width * done / total)
    text = (
        f"[{'#' * filled}{'.' * (width - filled)}] {done}/{total} "
        f"{elapsed:6.1f} s  last: {res.get('name', '?')} {res.get('outcome', '?')}"
    )
    if columns <= 0:
        return text + "\n"
    room = max(columns - 1, 1)  # the last column would wrap on some terminals
    return "\r" + text[:room].ljust(room) + ("\n" if done == total else "")


def totals(results: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(results)
    outcomes = [r.get("outcome") for r in results]
    scores = [r["barn"]["score"] for r in results if r.get("barn")]
    # An empty world (the fleet scenarios) has no clearance: inf, which JSON cannot say.
    clearances = [
        r["min_clearance_m"]
        for r in results
        if isinstance(r.get("min_clearance_m"), int | float) and math.isfinite(r["min_clearance_m"])
    ]
    return {
        "runs": n,
        "success_rate": outcomes.count("reached") / n if n else 0.0,
        "collision_rate": outcomes.count("collision") / n if n else 0.0,
        "timeout_rate": (outcomes.count("timeout") + outcomes.count("stopped")) / n if n else 0.0,
        "stopped": outcomes.count("stopped"),
        "crashed": outcomes.count("crash") + outcomes.count("error"),
        "mean_barn_score": sum(scores) / len(scores) if scores else None,
        "min_clearance_m": min(clearances) if clearances else None,
        **_by_passage(results),
    }


def _by_passage(results: list[dict[str, Any]]) -> dict[str, Any]:
    """BARN: success where the widest passage is >= 2 r_S (the SMZ's own condition)
    and where it is narrower."""
    rows = [r for r in results if r.get("barn") and r["barn"].get("passage_m") is not None]
    if not rows:
        return {}
    wide = [r for r in rows if r["barn"]["passage_m"] >= 2.0 * r["r_s_m"]]
    narrow = [r for r in rows if r["barn"]["passage_m"] < 2.0 * r["r_s_m"]]

    def rate(group: list[dict[str, Any]]) -> float | None:
        return sum(r["outcome"] == "reached" for r in group) / len(group) if group else None

    return {
        "barn_worlds_passage_ge_2rs": len(wide),
        "barn_success_passage_ge_2rs": rate(wide),
        "barn_worlds_passage_lt_2rs": len(narrow),
        "barn_success_passage_lt_2rs": rate(narrow),
    }


def _row(r: dict[str, Any]) -> list[str]:
    def num(key: str, fmt: str = "{:.3f}") -> str:
        v = r.get(key)
        return fmt.format(v) if isinstance(v, int | float) and math.isfinite(v) else ""

    score = r["barn"]["score"] if r.get("barn") else None
    passage = r["barn"].get("passage_m") if r.get("barn") else None
    return [
        r.get("name", ""),
        r.get("outcome", ""),
        num("duration_s", "{:.2f}"),
        num("min_clearance_m"),
        num("max_wheel_ratio"),
        num("path_length_m", "{:.2f}"),
        "" if score is None else f"{score:.4f}",
        "" if passage is None else f"{passage:.2f}",
        num("r_s_m"),
        num("wall_time_s", "{:.2f}"),
        num("min_gap_m"),
    ]


def write_tables(results: list[dict[str, Any]], out: FsPath) -> None:
    tot = totals(results)
    # The fleets' column only when there is a fleet run: single-rover tables as before.
    width = len(COLUMNS) if any(r.get("min_gap_m") is not None for r in results) else -1
    columns = COLUMNS[:width]
    with open(out / "results.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in results:
            w.writerow(_row(r)[:width])
        w.writerow(
            [
                "TOTAL",
                f"success {tot['success_rate']:.3f} collision {tot['collision_rate']:.3f} "
                f"timeout {tot['timeout_rate']:.3f}",
                "",
                "" if tot["min_clearance_m"] is None else f"{tot['min_clearance_m']:.3f}",
                "",
                "",
                "" if tot["mean_barn_score"] is None else f"{tot['mean_barn_score']:.4f}",
                "",
                "",
                "",
                "",
            ][:width]
        )
    lines = [
        "| " + " | ".join(columns) + " |",
        "|" + "---|" * len(columns),
    ]
    lines += ["| " + " | ".join(_row(r)[:width]) + " |" for r in results]
    score = (
        "" if tot["mean_barn_score"] is None else f" mean BARN score {tot['mean_barn_score']:.4f},"
    )
    lines += [
        "",
        f"**Totals** ({tot['runs']} runs): success {tot['success_rate']:.3f}, "
        f"collision {tot['collision_rate']:.3f}, timeout {tot['timeout_rate']:.3f} "
        f"({tot['stopped']} stopped),{score} crashed {tot['crashed']}.",
    ]
    if "barn_worlds_passage_ge_2rs" in tot:

        def pct(v: float | None) -> str:
            return "n/a" if v is None else f"{v:.3f}"

        lines += [
            "",
            f"BARN worlds whose widest passage is >= 2 r_S: {tot['barn_worlds_passage_ge_2rs']}, "
            f"success {pct(tot['barn_success_passage_ge_2rs'])}; narrower: "
            f"{tot['barn_worlds_passage_lt_2rs']}, success "
            f"{pct(tot['barn_success_passage_lt_2rs'])}.",
        ]
    errors = [r for r in results if r.get("outcome") in ("crash", "error")]
    for r in errors:
        lines += [
            "",
            f"`{r['name']}` {r['outcome']}:",
            "",
            "```",
            str(r.get("error", "")).strip(),
            "```",
        ]
    (out / "results.md").write_text("\n".join(lines) + "\n", encoding="utf-8")


def default_jobs() -> int:
    return max(1, os.cpu_count() or 1)
