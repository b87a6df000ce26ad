"""The service in real time against the simulator in another process.

Prints, for each guidance rate: pose-to-setpoint latency (arrival of the pose a tick
uses to the setpoint leaving the socket) median and p99, loop jitter p99
(|tick interval - T|), and the service's CPU use in % of one core (with the planner's
process, ``planner.worker: process``, counted in).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import pickle
import platform
import resource
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from smz_rover.scenario.runner import run_config
from smz_rover.service.daemon import Service
from smz_rover.world.model import load_scenario

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "sitl" / "scenarios" / "long-mission.yaml"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _process_cpu_s(pid: int | None) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc; 0 without)."""
    if pid is None:
        return 0.0
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _pickle_ms(snapshot: object) -> float:
    """The time to pickle a snapshot (the planner process's cost of sending it), median
    of 20; NaN without one."""
    if snapshot is None:
        return float("nan")
    times = []
    for _ in range(20):
        t0 = time.perf_counter()
        pickle.dumps(snapshot)  # as Connection.send does
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e3


WARMUP_S = 90.0  # the simulator's extra time: driving, and the planner's speed table built


async def _measure(
    rate_hz: float,
    seconds: float,
    scenario_file: Path,
    record: Path | None = None,
    planner: dict[str, object] | None = None,
) -> dict[str, float]:
    scenario = load_scenario(scenario_file)
    port = _free_udp_port()
    cfg = run_config(scenario, rate_hz, None)
    if planner is not None:
        from smz_rover.config import parse_config

        data = cfg.model_dump()
        data["planner"] = planner
        cfg = parse_config(data, "bench --planner")
    cfg = cfg.model_copy(
        update={"mavlink": cfg.mavlink.model_copy(update={"endpoint": f"udpin:127.0.0.1:{port}"})}
    )
    telemetry = None
    if record is not None:
        # What a rover with record.tlog and record.mcap does: the service records its
        # MAVLink, a Foxglove sink beside it writes the MCAP (both off the tick).
        from smz_rover.config import parse_config
        from smz_rover.telemetry.foxglove_sink import FoxgloveSink

        record.mkdir(parents=True, exist_ok=True)
        data = cfg.model_dump()
        data["service"]["state_dir"] = str(record.resolve())
        data["record"].update(tlog=f"bench-{rate_hz:g}.tlog", mcap=f"bench-{rate_hz:g}.mcap")
        cfg = parse_config(data, "bench")
        mcap = str(record.resolve() / f"bench-{rate_hz:g}.mcap")
        telemetry = FoxgloveSink(cfg.vehicle_id, mcap_path=mcap, max_bytes=cfg.record.max_bytes)
    sim = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "smz_rover",
            "sim",
            "--scenario",
            str(scenario_file),
            "--connect",
            f"udpout:127.0.0.1:{port}",
            "--duration",
            str(seconds + WARMUP_S),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    service = Service(cfg, telemetry=telemetry)
    task = asyncio.create_task(service.run())
    try:
        # Warm up until driving (and planning), then measure a window of `seconds`.
        deadline = time.monotonic() + WARMUP_S - 5.0
        while time.monotonic() < deadline and (
            service.counters.setpoints < 5
            or (service.planning is not None and service.planning.plans < 1)
        ):
            await asyncio.sleep(0.05)
        service.loop_stats.intervals_s.clear()
        service.loop_stats.latency_s.clear()
        plans0 = service.planning.plans if service.planning is not None else 0
        child = service.planning.child_pid if service.planning is not None else None
        cpu0 = resource.getrusage(resource.RUSAGE_SELF)
        child0 = _process_cpu_s(child)
        wall0 = time.monotonic()
        await asyncio.sleep(seconds)
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        child1 = _process_cpu_s(child)
        wall = time.monotonic() - wall0
        if service.planning is not None and service.planning.child_pid != child:
            raise RuntimeError("bench: the planner's process changed while measuring")
        transfers = np.array(service.planning.transfers if service.planning else [])
        pickle_ms = _pickle_ms(service.planning.latest if service.planning else None)
        plans = (service.planning.plans if service.planning is not None else 0) - plans0
        replan_ms = np.array(service.planning.search_s if service.planning else []) * 1e3
    finally:
        service.request_stop()
        await task
        sim.terminate()
        sim.wait(timeout=5)
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime) + child1 - child0
    lat = np.array(service.loop_stats.latency_s) * 1e3
    intervals = np.array(service.loop_stats.intervals_s)
    jitter = np.abs(intervals - 1.0 / rate_hz) * 1e3
    return {
        "rate_hz": rate_hz,
        "ticks": float(intervals.size + 1),
        "latency_median_ms": float(np.median(lat)) if lat.size else float("nan"),
        "latency_p99_ms": float(np.percentile(lat, 99)) if lat.size else float("nan"),
        "jitter_p99_ms": float(np.percentile(jitter, 99)) if jitter.size else float("nan"),
        "jitter_max_ms": float(jitter.max()) if jitter.size else float("nan"),
        "cpu_percent": 100.0 * cpu / wall,
        "child_cpu_percent": 100.0 * (child1 - child0) / wall,
        "snapshot_kb": float(np.median(transfers[:, 0])) / 1e3 if transfers.size else 0.0,
        "pickle_ms": pickle_ms,
        "unpickle_p99_ms": float(np.percentile(transfers[:, 1], 99)) * 1e3
        if transfers.size
        else 0.0,
        "late_ticks": float(service.counters.late_ticks),
        "deadline_ticks": float(service.counters.deadline_ticks),
        "plans_hz": plans / wall,
        "replan_median_ms": float(np.median(replan_ms)) if replan_ms.size else float("nan"),
        "replan_p99_ms": float(np.percentile(replan_ms, 99)) if replan_ms.size else float("nan"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m smz_rover.bench service")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--rates", type=float, nargs="+", default=[20.0, 50.0])
    parser.add_argument("--scenario", type=Path, default=SCENARIO)
    parser.add_argument(
        "--record",
        type=Path,
        metavar="DIR",
        help="record .tlog and .mcap into DIR while measuring (recording's cost on the tick)",
    )
    parser.add_argument(
        "--planner",
        type=Path,
        metavar="CONFIG",
        help="turn the planner on with CONFIG's planner block (e.g. sitl/barn-planner.yaml)",
    )
    parser.add_argument(
        "--worker",
        choices=("process", "thread"),
        help="with --planner: planner.worker (default: CONFIG's, else process)",
    )
    args = parser.parse_args(argv)
    planner = None
    if args.planner is not None:
        from smz_rover.config import ConfigError, read_config_file

        try:
            planner = read_config_file(args.planner).get("planner")
        except ConfigError as exc:
            parser.error(str(exc))
        if not isinstance(planner, dict):
            parser.error(f"{args.planner}: planner = {planner!r}: needs a planner block")
        if args.worker is not None:
            planner["worker"] = args.worker
    print(
        f"service vs simulator (separate process, UDP loopback), {args.seconds:.0f} s per rate, "
        f"recording {'.tlog + .mcap to ' + str(args.record) if args.record else 'off'}, "
        f"{platform.python_implementation()} {platform.python_version()}, "
        f"{os.cpu_count()} CPUs, {platform.machine()}, "
        f"planner {'on (' + str(args.planner) + ')' if planner is not None else 'off'}"
        f"{', worker ' + str(planner.get('worker', 'process')) if planner is not None else ''}"
    )
    print(
        f"{'rate':>6} {'ticks':>6} {'lat p50':>8} {'lat p99':>8} {'jit p99':>8} "
        f"{'jit max':>8} {'CPU %':>6} {'late':>5} {'deadl.':>6}"
    )
    for rate in args.rates:
        r = asyncio.run(_measure(rate, args.seconds, args.scenario, args.record, planner))
        print(
            f"{r['rate_hz']:>4.0f}Hz {r['ticks']:>6.0f} {r['latency_median_ms']:>6.3f}ms "
            f"{r['latency_p99_ms']:>6.3f}ms {r['jitter_p99_ms']:>6.3f}ms "
            f"{r['jitter_max_ms']:>6.2f}ms "
            f"{r['cpu_percent']:>6.2f} {r['late_ticks']:>5.0f} {r['deadline_ticks']:>6.0f}"
        )
        if planner is not None:
            print(
                f"       planner: {r['plans_hz']:.2f} re-plans/s, re-plan (search_s) median "
                f"{r['replan_median_ms']:.1f} ms p99 {r['replan_p99_ms']:.1f} ms; its process "
                f"{r['child_cpu_percent']:.2f} % CPU (in CPU %), snapshot {r['snapshot_kb']:.1f} "
                f"kB, pickled in {r['pickle_ms']:.2f} ms, unpickled in "
                f"{r['unpickle_p99_ms']:.2f} ms p99"
            )
    print("goals: latency p99 <= 2 ms, jitter p99 <= 2 ms, CPU <= 5 % of one core at 20 Hz")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0
