"""``smz-rover dashboard``: subscribe to ``smz/**`` and serve the live page on localhost.

aiohttp and zenoh are imported only when the command runs, so the CLI works
without the ``dashboard`` extra installed.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Callable, Sequence
from typing import Any

from smz_rover.config import ConfigError, TelemetryConfig, foxglove_available

DEFAULT_HTTP = "127.0.0.1:8765"


def parse_host_port(text: str, flag: str = "--listen") -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ConfigError(f"{flag} {text!r}: expected HOST:PORT, e.g. {DEFAULT_HTTP}")
    return host.strip("[]"), int(port)


async def serve_dashboard(
    connect: Sequence[str],
    listen_host: str = "127.0.0.1",
    listen_port: int = 8765,
    *,
    mode: str = "peer",
    zenoh_listen: Sequence[str] = (),
    scouting: bool = False,
    zenoh_config_file: str | None = None,
    tls: dict[str, str] | None = None,
    on_ready: Callable[[str], None] | None = None,
    stop: asyncio.Event | None = None,
    foxglove: tuple[str, int] | None = None,
    on_foxglove: Callable[[int], None] | None = None,
) -> None:
    """Serve until ``stop`` is set or the task is cancelled; ``on_ready(url)`` once up.
    ``foxglove``: also bridge smz/** into a Foxglove server there (``on_foxglove(port)``)."""
    from smz_rover.telemetry.webapp import Dashboard

    zcfg = TelemetryConfig.model_validate(
        {
            "mode": mode,
            "connect": list(connect),
            "listen": list(zenoh_listen),
            "scouting": scouting,
            "config_file": zenoh_config_file,
            "tls": tls,
        }
    )
    dash = Dashboard(zcfg, listen_host, listen_port)
    bridge = None
    try:
        url = await dash.start()
        if foxglove is not None:
            from smz_rover.telemetry.foxglove_bridge import FoxgloveBridge

            bridge = FoxgloveBridge(*foxglove)
            try:
                port = bridge.start(dash.session)
            except RuntimeError as exc:  # the SDK's FoxgloveError: a taken port, mostly
                bridge = None
                raise OSError(f"foxglove {foxglove[0]}:{foxglove[1]}: {exc}") from None
            if on_foxglove is not None:
                on_foxglove(port)
        (on_ready or print)(url)
        await (stop or asyncio.Event()).wait()
    finally:
        if bridge is not None:
            bridge.close()
        await dash.close()


def host_of(address: tuple[str, int] | None) -> str:
    return address[0] if address is not None else ""


def _run(args: argparse.Namespace) -> int:
    host, port = parse_host_port(args.listen)
    fox = None
    if args.foxglove is not None:
        fox = parse_host_port(args.foxglove, "--foxglove")
        if not foxglove_available():
            raise ConfigError(
                "--foxglove: needs the foxglove-sdk package (pip install 'smz-rover[record]')"
            )
    try:
        import aiohttp  # noqa: F401
        import zenoh
    except ImportError as exc:
        print(
            f"smz-rover: error: dashboard needs the 'dashboard' extra ({exc.name} missing)",
            file=sys.stderr,
        )
        return 1

    tls = None
    if args.tls_dir or args.tls_name:
        from smz_rover.config import TlsConfig
        from smz_rover.telemetry.credentials import check_credentials

        if not (args.tls_dir and args.tls_name):
            raise ConfigError(
                "--tls-dir and --tls-name: give both (fleet-certs' directory and name)"
            )
        d = args.tls_dir.rstrip("/")
        tls = {
            "ca": f"{d}/ca.pem",
            "cert": f"{d}/{args.tls_name}.pem",
            "key": f"{d}/{args.tls_name}.key",
        }
        check_credentials(TlsConfig(**tls), args.tls_name, prefix="dashboard tls")

    def ready(url: str) -> None:
        print(f"smz-rover dashboard: {url}", flush=True)

    try:
        asyncio.run(
            serve_dashboard(
                args.connect,
                host,
                port,
                mode=args.mode,
                zenoh_listen=args.zenoh_listen,
                scouting=args.scouting,
                zenoh_config_file=args.zenoh_config,
                tls=tls,
                on_ready=ready,
                foxglove=fox,
                on_foxglove=lambda p: print(
                    f"smz-rover dashboard: foxglove ws://{host_of(fox)}:{p}"
                ),
            )
        )
    except OSError as exc:  # the HTTP port is taken, mostly
        print(f"smz-rover: error: dashboard: {exc}", file=sys.stderr)
        return 1
    except zenoh.ZError as exc:  # a bad endpoint, an unreachable router
        print(f"smz-rover: error: dashboard: zenoh: {exc}", file=sys.stderr)
        return 1
    return 0


def add_dashboard_parser(subparsers: argparse._SubParsersAction[Any]) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "dashboard",
        help="live web page of the rovers' zenoh telemetry",
        description="Subscribe to smz/** over zenoh and serve one live page on HTTP.",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    p.add_argument(
        "--listen",
        default=DEFAULT_HTTP,
        metavar="HOST:PORT",
        help=f"HTTP address of the page (default {DEFAULT_HTTP})",
    )
    p.add_argument("--mode", choices=["peer", "client"], default="peer", help="zenoh mode")
    p.add_argument(
        "--zenoh-listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on, for rovers that connect to us (repeatable)",
    )
    p.add_argument("--scouting", action="store_true", help="enable zenoh multicast scouting")
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config (replaces the above)")
    p.add_argument(
        "--foxglove",
        metavar="HOST:PORT",
        help="also serve every rover's telemetry to Foxglove (WebSocket) there (record extra)",
    )
    p.add_argument(
        "--tls-dir",
        metavar="DIR",
        help="fleet credentials (smz-rover fleet-certs --out DIR): mutual TLS on every endpoint",
    )
    p.add_argument("--tls-name", metavar="NAME", help="this dashboard's name in DIR (--dashboard)")
    p.set_defaults(handler=_run)
    return p
