"""Does telemetry cost the guidance loop anything? The same run with it off and on.

``python -m smz_rover.bench telemetry [--seconds S] [--rate HZ] [--telemetry-rate HZ]``

Each run: the simulator in its own process (``smz-rover sim``, real time, UDP
loopback) laps a closed 16 m x 12 m path with a box on its first side, so the
avoidance engages every lap and ranges come in all the time; the service drives
it in real time at ``--rate`` (50 Hz by default). With telemetry on, the service
publishes to a dashboard in a third process (``smz-rover dashboard``, zenoh over
``tcp/127.0.0.1``, scouting off), which subscribes to everything, so every
message is really encoded, routed and sent.

Measured over ``--seconds`` once the service drives: the tick interval jitter
|interval - T| (p50, p99, max), the tick's own execution time (``Service.tick``:
decision, guidance step, setpoint, telemetry hand-over), the pose-to-setpoint
latency (``loop_stats.latency_s``), CPU of the service process (the publisher's
thread included) and the publisher's counters.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import resource
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from smz_rover.scenario.runner import run_config
from smz_rover.service.daemon import Service, Telemetry
from smz_rover.world.model import load_scenario

SCENARIO: dict[str, Any] = {
    "name": "telemetry-bench",
    "description": "A closed loop with a box on its first side; the rover laps forever.",
    "start": {"north": 0.0, "east": 0.0, "heading_deg": 90.0},
    "path": {
        "waypoints": [[0, 0], [0, 16], [12, 16], [12, 0]],
        "closed": True,
        "fillet_radius_m": 3.0,
    },
    "world": {"obstacles": [{"polygon": [[-1.2, 6.5], [-1.2, 9.5], [1.8, 9.5], [1.8, 6.5]]}]},
    "timeout_s": 3600,
}
WARMUP_SETPOINTS = 25  # measure from the 25th setpoint on (driving, streams settled)
START_TIMEOUT_S = 30.0


@dataclass
class Result:
    telemetry: bool
    ticks: int = 0
    intervals_s: list[float] = field(default_factory=list)
    tick_s: list[float] = field(default_factory=list)
    latency_s: list[float] = field(default_factory=list)
    cpu_percent: float = 0.0
    late_ticks: int = 0
    deadline_ticks: int = 0
    setpoints: int = 0
    avoid_ticks: int = 0
    publisher: dict[str, int] = field(default_factory=dict)


def _free_port(kind: socket.SocketKind) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _spawn(args: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "smz_rover", *args],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)


def _start_dashboard(zenoh_ep: str) -> subprocess.Popen[str]:
    """A dashboard that rovers connect to; returns once it has printed its URL."""
    proc = _spawn(["dashboard", "--zenoh-listen", zenoh_ep, "--listen", "127.0.0.1:0"])
    assert proc.stdout is not None
    line = proc.stdout.readline()  # its first line is the URL, printed once it serves
    if not line:
        _stop(proc)
        raise RuntimeError("the dashboard did not start (is aiohttp installed?)")
    return proc


async def _measure(
    scenario_file: Path,
    rate_hz: float,
    seconds: float,
    telemetry_hz: float | None,
    record_dir: Path | None = None,
) -> Result:
    """``record_dir``: instead of zenoh, record .tlog and .mcap there (recording's cost)."""
    from smz_rover.core.guidance import Command
    from smz_rover.service.supervisor import Decision

    scenario = load_scenario(scenario_file)
    port = _free_port(socket.SOCK_DGRAM)
    cfg = run_config(scenario, rate_hz, None)
    cfg = cfg.model_copy(
        update={"mavlink": cfg.mavlink.model_copy(update={"endpoint": f"udpin:127.0.0.1:{port}"})}
    )
    result = Result(telemetry=telemetry_hz is not None)
    dashboard: subprocess.Popen[str] | None = None
    publisher: Any = None
    telemetry: Telemetry | None = None
    if telemetry_hz is not None:
        from smz_rover.telemetry.publisher import TelemetryPublisher

        zenoh_ep = f"tcp/127.0.0.1:{_free_port(socket.SOCK_STREAM)}"
        dashboard = _start_dashboard(zenoh_ep)
        tcfg = cfg.telemetry.model_copy(
            update={
                "enabled": True,
                "rate_hz": telemetry_hz,
                "connect": [zenoh_ep],
                "listen": ["tcp/127.0.0.1:0"],
                "scouting": False,
            }
        )
        cfg = cfg.model_copy(update={"telemetry": tcfg})
        publisher = TelemetryPublisher(tcfg, cfg.vehicle_id)
        telemetry = publisher
    elif record_dir is not None:
        from smz_rover.config import parse_config
        from smz_rover.telemetry.foxglove_sink import FoxgloveSink

        data = cfg.model_dump()
        data["service"]["state_dir"] = str(record_dir)
        data["record"]["tlog"] = "bench.tlog"
        cfg = parse_config(data, "bench")
        telemetry = FoxgloveSink(cfg.vehicle_id, mcap_path=str(record_dir / "bench.mcap"))
    sim = _spawn(["sim", "--scenario", str(scenario_file), "--connect", f"udpout:127.0.0.1:{port}"])
    loop = asyncio.get_running_loop()
    driving = asyncio.Event()
    measuring = [False]

    def on_tick(now: float, decision: Decision, cmd: Command | None) -> None:
        if measuring[0] and cmd is not None and cmd.sigma_oa:
            result.avoid_ticks += 1
        if service.counters.setpoints >= WARMUP_SETPOINTS:
            driving.set()

    service = Service(cfg, telemetry=telemetry, on_tick=on_tick)
    tick = service.tick
    tick_ns: list[int] = []
    clock = time.perf_counter_ns

    def timed_tick(now: float) -> None:
        t0 = clock()
        tick(now)
        if measuring[0]:
            tick_ns.append(clock() - t0)

    service.tick = timed_tick  # type: ignore[method-assign]  # the bench's probe
    task = asyncio.create_task(service.run())
    try:
        await asyncio.wait_for(driving.wait(), START_TIMEOUT_S)
        service.loop_stats.intervals_s.clear()
        service.loop_stats.latency_s.clear()
        c0 = service.counters
        late0, deadline0, setpoints0, ticks0 = (
            c0.late_ticks,
            c0.deadline_ticks,
            c0.setpoints,
            c0.ticks,
        )
        pub0 = dict(publisher.stats) if publisher is not None else {}
        cpu0, wall0 = resource.getrusage(resource.RUSAGE_SELF), loop.time()
        measuring[0] = True
        await asyncio.sleep(seconds)  # the measurement window itself
        measuring[0] = False
        cpu1, wall = resource.getrusage(resource.RUSAGE_SELF), loop.time() - wall0
    finally:
        service.request_stop()
        await task
        _stop(sim)
        if dashboard is not None:
            _stop(dashboard)
    c = service.counters
    result.ticks = c.ticks - ticks0
    result.late_ticks = c.late_ticks - late0
    result.deadline_ticks = c.deadline_ticks - deadline0
    result.setpoints = c.setpoints - setpoints0
    result.intervals_s = list(service.loop_stats.intervals_s)
    result.latency_s = list(service.loop_stats.latency_s)
    result.tick_s = [ns / 1e9 for ns in tick_ns]
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    result.cpu_percent = 100.0 * cpu / wall
    if publisher is not None:
        result.publisher = {k: v - pub0.get(k, 0) for k, v in publisher.stats.items()}
    return result


def _pct(values: list[float], q: float, scale: float = 1e3) -> float:
    return float(np.percentile(np.asarray(values), q)) * scale if values else float("nan")


ROWS: list[tuple[str, Callable[[Result, float], str]]] = [
    ("ticks measured", lambda r, t: f"{r.ticks}"),
    ("tick interval p50 (ms)", lambda r, t: f"{_pct(r.intervals_s, 50):.3f}"),
    ("jitter |dt-T| p50 (ms)", lambda r, t: f"{_pct([abs(x - t) for x in r.intervals_s], 50):.3f}"),
    ("jitter |dt-T| p99 (ms)", lambda r, t: f"{_pct([abs(x - t) for x in r.intervals_s], 99):.3f}"),
    (
        "jitter |dt-T| max (ms)",
        lambda r, t: f"{_pct([abs(x - t) for x in r.intervals_s], 100):.3f}",
    ),
    ("tick exec p50 (us)", lambda r, t: f"{_pct(r.tick_s, 50, 1e6):.1f}"),
    ("tick exec p99 (us)", lambda r, t: f"{_pct(r.tick_s, 99, 1e6):.1f}"),
    ("tick exec max (us)", lambda r, t: f"{_pct(r.tick_s, 100, 1e6):.1f}"),
    ("pose->setpoint p50 (ms)", lambda r, t: f"{_pct(r.latency_s, 50):.3f}"),
    ("pose->setpoint p99 (ms)", lambda r, t: f"{_pct(r.latency_s, 99):.3f}"),
    ("  (ticks on a pose)", lambda r, t: f"{len(r.latency_s)}"),
    ("late ticks", lambda r, t: f"{r.late_ticks}"),
    ("deadline ticks", lambda r, t: f"{r.deadline_ticks}"),
    ("ticks avoiding", lambda r, t: f"{r.avoid_ticks}"),
    ("CPU, service process (%)", lambda r, t: f"{r.cpu_percent:.1f}"),
    ("telemetry published", lambda r, t: f"{r.publisher['published']}" if r.telemetry else "-"),
    ("telemetry dropped", lambda r, t: f"{r.publisher['dropped']}" if r.telemetry else "-"),
    ("telemetry errors", lambda r, t: f"{r.publisher['errors']}" if r.telemetry else "-"),
]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m smz_rover.bench telemetry")
    parser.add_argument("--seconds", type=float, default=20.0, help="measured per run")
    parser.add_argument("--rate", type=float, default=50.0, help="guidance rate, Hz")
    parser.add_argument("--telemetry-rate", type=float, default=10.0, help="telemetry.rate_hz")
    parser.add_argument(
        "--record",
        action="store_true",
        help="'on' records the .tlog and the .mcap (every tick) instead of zenoh telemetry",
    )
    args = parser.parse_args(argv)
    period = 1.0 / args.rate
    what = (
        "recording .tlog + .mcap"
        if args.record
        else f"telemetry ({args.telemetry_rate:g} Hz to a dashboard process)"
    )
    print(
        f"guidance tick at {args.rate:g} Hz, off vs {what}, "
        f"{args.seconds:g} s each; simulator in its own process; "
        f"{platform.python_implementation()} {platform.python_version()}, "
        f"{os.cpu_count()} CPUs, {platform.machine()}",
        flush=True,
    )
    with tempfile.TemporaryDirectory(prefix="smz-bench-") as tmp:
        scenario_file = Path(tmp) / "telemetry-bench.yaml"
        scenario_file.write_text(yaml.safe_dump(SCENARIO), encoding="utf-8")
        results = []
        for enabled in (False, True):
            print(f"running with {what} {'on' if enabled else 'off'} ...", flush=True)
            hz = args.telemetry_rate if enabled and not args.record else None
            record = Path(tmp) if enabled and args.record else None
            results.append(
                asyncio.run(_measure(scenario_file, args.rate, args.seconds, hz, record))
            )
    off, on = results
    width = max(len(name) for name, _ in ROWS)
    print(f"\n{'':{width}}  {'off':>10}  {'on':>10}")
    for name, cell in ROWS:
        print(f"{name:{width}}  {cell(off, period):>10}  {cell(on, period):>10}")
    expected = args.seconds * args.telemetry_rate
    if args.record:
        print("\n(on: every frame to a .tlog and every tick's state to an .mcap, off the tick)")
        return 0 if off.ticks and on.ticks else 1
    print(
        f"\n(on: ~{expected:.0f} states + ~{expected:.0f} ranges expected in {args.seconds:g} s, "
        "plus events and the path every 5 s)"
    )
    return 0 if off.ticks and on.ticks else 1
