"""The soak's report: ``soak.json`` and ``runs.csv`` from the rows of every run and
the long run's samples, the verdicts (collisions, runs below B_S, memory growth) and
the text summary. Also the options and state of a soak, which the report describes."""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

from smz_rover.scenario.soak_generate import DEFAULT_MARGIN_M, PATH_KINDS, WORLD_2RS, WORLD_DYNAMIC
from smz_rover.scenario.soak_memory import (
    GROWTH_LIMIT_MB_PER_H,
    MEMORY_KEYS,
    MIN_FIT_SPAN_S,
    WARMUP_FRACTION,
    fit_series,
    growth_verdict,
)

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
class SoakState:
    rows: dict[int, dict[str, Any]] = field(default_factory=dict)
    long: dict[str, Any] | None = None
    sim_s: float = 0.0
    next_index: int = 0


def _min(values: Sequence[float | None]) -> float | None:
    known = [v for v in values if v is not None and math.isfinite(v)]
    return min(known) if known else None


def build_report(opts: SoakOptions, st: SoakState, wall_s: float) -> dict[str, Any]:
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
    keys = [*MEMORY_KEYS, "rss_mb", "py_free_mb", "heap_free_mb", "py_kblocks"]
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
            f"{_mb(f.get('rss_mb_per_h'), 'MB/h')} (less the allocators' free space "
            f"{_mb(f.get('rss_kept_mb_per_h'), 'MB/h')}), C heap "
            f"{_mb(f.get('heap_mb_per_h'), 'MB/h')}"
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
