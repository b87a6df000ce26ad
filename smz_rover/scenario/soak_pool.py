"""The soak's runs: one generated scenario in a long-lived worker process
(``run_one``), the long run sampled during the run (``run_long``), and the pool that
keeps ``--jobs`` workers busy until the simulated minutes are done (``run_soak``),
restarting a worker that crashed or hung."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import math
import multiprocessing
import multiprocessing.connection
import os
import sys
import time
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path as FsPath
from typing import Any

from smz_rover.scenario.runner import run_scenario
from smz_rover.scenario.soak_generate import DEFAULT_MARGIN_M, Generated, generate
from smz_rover.scenario.soak_memory import (
    LONG_MIN_FIT_SPAN_S,
    MEMORY_KEYS,
    WARMUP_FRACTION,
    code_owner,
    fit_series,
    growth_verdict,
    memory_sample,
    reachable_bytes,
)
from smz_rover.scenario.soak_report import SoakOptions, SoakState, build_report, write_report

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
                owners[code_owner(stat.traceback[0].filename)] += stat.size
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
    keys = ["service_mb", *MEMORY_KEYS, "rss_mb", "py_free_mb", "heap_free_mb", "py_kblocks"]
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


@dataclass
class _Worker:
    proc: multiprocessing.process.BaseProcess
    conn: Connection
    kind: str  # "many" | "long"
    index: int | None = None  # in flight
    deadline: float = math.inf
    budget: float = math.inf  # wall seconds the run in flight may take


def run_soak(opts: SoakOptions) -> dict[str, Any]:
    opts.out.mkdir(parents=True, exist_ok=True)
    ctx = multiprocessing.get_context("spawn")  # fresh interpreters: clean memory baselines
    target = opts.minutes * 60.0
    st = SoakState()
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
    opts: SoakOptions, st: SoakState, row: dict[str, Any], target: float, t0: float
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
