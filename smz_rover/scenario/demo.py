"""``smz-rover demo``: the built-in simulator and the service, together, in real time.

Real time on purpose: the service runs on the monotonic clock as on a rover (for
fast, reproducible runs use ``smz-rover scenario run``, which uses lockstep).

The same pieces as on a rover: the simulator speaks MAVLink over UDP loopback, the
service drives it in GUIDED, telemetry goes out on zenoh, and the dashboard (if
aiohttp and zenoh are installed) shows it at the printed URL.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import os
import signal
import socket
from importlib import resources
from pathlib import Path as FsPath
from typing import Any

from pydantic import ValidationError

from smz_rover.config import Config, ConfigError, TelemetryConfig, foxglove_available, parse_config
from smz_rover.core.guidance import Command
from smz_rover.scenario.outdir import ensure_out_dir
from smz_rover.scenario.runner import MCAP_FILE, TLOG_FILE, run_config
from smz_rover.service.daemon import Service, Telemetry
from smz_rover.service.supervisor import Action, Decision
from smz_rover.sim.autopilot import Autopilot
from smz_rover.sim.run import run_sim
from smz_rover.telemetry.fanout import TelemetryFanout
from smz_rover.world.model import Scenario, load_scenario, parse_scenario

log = logging.getLogger("smz_rover.demo")


def default_scenario() -> Scenario:
    text = resources.files("smz_rover").joinpath("data/demo.yaml").read_text(encoding="utf-8")
    import yaml

    return parse_scenario(yaml.safe_load(text), "built-in demo")


def _port_of(link: Any) -> int:
    addr = link.local_address
    assert addr is not None, "a listening simulator link has a local address"
    port: int = addr[1]
    return port


def _free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


async def run_demo(
    scenario: Scenario,
    *,
    dashboard: bool,
    http_port: int,
    linger_s: float,
    record_dir: FsPath | None = None,
    foxglove: tuple[str, int] | None = None,
) -> int:
    loop = asyncio.get_running_loop()
    sim_stop, dash_stop = asyncio.Event(), asyncio.Event()
    ready: asyncio.Future[tuple[Autopilot, int]] = loop.create_future()
    sim_task = asyncio.create_task(
        run_sim(
            scenario,
            "udpin:127.0.0.1:0",
            stop=sim_stop,
            # A scenario's world (moving obstacles) is timed from the start: the
            # autopilot has its EKF origin at once, as after a warm boot.
            ekf_origin_delay_s=0.0,
            on_ready=lambda ap, link: ready.set_result((ap, _port_of(link))),
        )
    )
    ap, port = await ready
    cfg = run_config(scenario, None, None)
    zenoh_port = _free_port()
    telemetry: Telemetry | None = None
    sinks: list[Telemetry] = []
    if record_dir is not None:
        cfg, mcap = _recording(cfg, record_dir)
        print(f"recording MAVLink to {record_dir / TLOG_FILE}", flush=True)
        if mcap is not None:
            print(f"recording Foxglove MCAP to {mcap}", flush=True)
    else:
        mcap = None
    if mcap is not None or foxglove is not None:
        if foxglove_available():
            from smz_rover.telemetry.foxglove_sink import FoxgloveSink

            fox = FoxgloveSink(cfg.vehicle_id, mcap_path=mcap, live=foxglove, max_bytes=1 << 40)
            sinks.append(fox)
        else:
            print("Foxglove off: foxglove-sdk is not installed (pip install 'smz-rover[record]')")
    dash_task: asyncio.Task[None] | None = None
    if dashboard:
        try:
            from smz_rover.telemetry.dashboard import serve_dashboard
            from smz_rover.telemetry.publisher import TelemetryPublisher
        except ImportError as exc:
            print(f"dashboard off ({exc}); install with: pip install -e '.[dashboard]'")
        else:
            tcfg = cfg.telemetry.model_copy(
                update={
                    "enabled": True,
                    "listen": [f"tcp/127.0.0.1:{zenoh_port}"],
                    "scouting": False,
                }
            )
            cfg = cfg.model_copy(update={"telemetry": tcfg})
            sinks.insert(0, TelemetryPublisher(tcfg, cfg.vehicle_id))
            endpoint = f"tcp/127.0.0.1:{zenoh_port}"

            def dash_ready(url: str) -> None:
                print(f"dashboard: {url}", flush=True)
                print(f"zenoh: {endpoint}, keys smz/{cfg.vehicle_id}/**; subscribe with:")
                print(f"  python -m smz_rover.telemetry.echo --connect {endpoint}", flush=True)

            dash_task = asyncio.create_task(
                serve_dashboard(
                    [endpoint], "127.0.0.1", http_port, on_ready=dash_ready, stop=dash_stop
                )
            )
    if len(sinks) == 1:
        telemetry = sinks[0]
    elif sinks:
        telemetry = TelemetryFanout(*sinks)
    cfg = cfg.model_copy(
        update={"mavlink": cfg.mavlink.model_copy(update={"endpoint": f"udpout:127.0.0.1:{port}"})}
    )
    last_print = [-math.inf]
    min_clear = [math.inf]
    avoid_ticks = [0]

    def on_tick(now: float, decision: Decision, cmd: Command | None) -> None:
        v = ap.vehicle
        clear = ap.world.clearance(v.north, v.east, ap.now)
        min_clear[0] = min(min_clear[0], clear)
        avoiding = bool(cmd and cmd.sigma_oa)
        avoid_ticks[0] += avoiding
        if ap.now - last_print[0] >= 2.0 or service.reached:
            last_print[0] = ap.now
            state = "avoiding" if avoiding else decision.action.value
            print(
                f"t = {ap.now:5.1f} s  north {v.north:6.2f}  east {v.east:6.2f}  "
                f"u {v.speed:4.2f} m/s  {state:8s}  clearance {clear:5.2f} m",
                flush=True,
            )
        if service.reached or ap.collision is not None or ap.now > scenario.timeout_s:
            service.request_stop()
        if decision.action is Action.IDLE and decision.reason and ap.now > scenario.timeout_s:
            service.request_stop()

    service = Service(cfg, telemetry=telemetry, on_tick=on_tick, logger=log.getChild("service"))
    svc_task = asyncio.create_task(service.run())
    for sink in sinks:
        if foxglove is not None and getattr(sink, "live", None) is not None:
            asyncio.get_running_loop().call_later(0.5, _print_live, sink)
    await asyncio.sleep(0)  # let the service install its signal handlers, then take them over
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, service.request_stop)
    code = await svc_task
    outcome = (
        "reached the end of the path"
        if service.reached
        else "collided"
        if ap.collision
        else "stopped before the end"
    )
    c = service.counters
    print(
        f"\nsummary: {scenario.name}: {outcome} at t = {ap.now:.1f} s; min clearance "
        f"{min_clear[0]:.2f} m (B_S {cfg.guidance.safety_margin_m:g} m, r_S "
        f"{service.design.r_s_m:.2f} m); avoiding {avoid_ticks[0] / max(c.ticks, 1):.0%} "
        f"of ticks; {c.setpoints} setpoints, {c.late_ticks} late ticks"
    )
    if dash_task is not None and linger_s > 0:
        print(f"dashboard stays up {linger_s:.0f} s more (Ctrl-C to quit)", flush=True)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(_ctrl_c(loop), linger_s)
    sim_stop.set()
    dash_stop.set()
    await sim_task
    if dash_task is not None:
        await dash_task
    return 0 if service.reached and code == 0 else 1


def _print_live(sink: Any) -> None:
    port = sink.live_port
    if port is not None:
        host = sink.live[0]
        print(f"foxglove: ws://{host}:{port} (Foxglove: Open connection > Foxglove WebSocket)")


def _recording(cfg: Config, record_dir: FsPath) -> tuple[Config, str | None]:
    """record.tlog in ``record_dir`` (the service writes it), and where the MCAP goes."""
    folder = str(record_dir.resolve())
    data = cfg.model_dump()
    data["service"]["state_dir"] = folder
    data["record"]["tlog"] = TLOG_FILE
    data["record"]["max_bytes"] = 1 << 40
    mcap = os.path.join(folder, MCAP_FILE) if foxglove_available() else None
    return parse_config(data, "demo"), mcap


async def _ctrl_c(loop: asyncio.AbstractEventLoop) -> None:
    event = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, event.set)
    await event.wait()


def demo_command(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    scenario = load_scenario(FsPath(args.scenario)) if args.scenario else default_scenario()
    record_dir = None if args.no_record else ensure_out_dir(FsPath(args.out))
    live = None
    if args.foxglove is not None:
        try:
            live_text = TelemetryConfig(foxglove=args.foxglove).foxglove
        except ValidationError:
            raise ConfigError(f"--foxglove {args.foxglove!r}: expected HOST:PORT") from None
        assert live_text is not None
        host, _, port = live_text.rpartition(":")
        live = (host.strip("[]"), int(port))
    print(f"smz-rover demo: {scenario.name}: {scenario.description.strip() or 'built-in scenario'}")
    print("simulator and service start now; progress every 2 s of simulated time", flush=True)
    return asyncio.run(
        run_demo(
            scenario,
            dashboard=not args.no_dashboard,
            http_port=args.http_port,
            linger_s=args.linger,
            record_dir=record_dir,
            foxglove=live,
        )
    )


def add_demo_parser(sub: Any) -> None:
    p = sub.add_parser("demo", help="the built-in simulator and the service, with the dashboard")
    p.add_argument("--scenario", help="scenario file (default: the built-in U-trap)")
    p.add_argument("--no-dashboard", action="store_true", help="no telemetry, no web page")
    p.add_argument("--http-port", type=int, default=8765, help="dashboard port on 127.0.0.1")
    p.add_argument("--linger", type=float, default=0.0, help="keep the dashboard up S seconds")
    p.add_argument(
        "--out",
        default="out/demo",
        help=f"where {TLOG_FILE} and {MCAP_FILE} go (default out/demo)",
    )
    p.add_argument("--no-record", action="store_true", help="no .tlog, no .mcap")
    p.add_argument(
        "--foxglove",
        metavar="HOST:PORT",
        help="also serve the telemetry live to Foxglove (e.g. 127.0.0.1:8766)",
    )
    p.set_defaults(handler=demo_command)
