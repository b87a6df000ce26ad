"""``smz-rover fleet-router``: the fleet's zenoh router, with mutual TLS and the fleet's
access control, as a session of the eclipse-zenoh wheel in ``mode: router`` (no
zenohd needed), or its configuration file for zenohd (``--print-config``).

The rules come from a member's service config (``telemetry.tls.ca`` and
``telemetry.access_control``, the same on every rover of the fleet); the router has
its own certificate (``fleet-certs --router NAME``), checked like a rover's.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import Any

from smz_rover.config import ConfigError, TlsConfig, load_config
from smz_rover.telemetry.acl import nested, router_settings
from smz_rover.telemetry.credentials import check_credentials

DEFAULT_LISTEN = "tls/0.0.0.0:7447"


def settings_for(args: argparse.Namespace) -> dict[str, Any]:
    cfg = load_config(args.config)
    t = cfg.telemetry
    if t.tls is None or t.access_control is None:
        raise ConfigError(
            f"{args.config}: telemetry.tls and telemetry.access_control: both needed "
            "(the router takes the fleet's CA and members from them)"
        )
    if args.name not in t.access_control.routers:
        raise ConfigError(
            f"--name {args.name!r}: not among {args.config}'s "
            f"telemetry.access_control.routers {t.access_control.routers}"
        )
    # The CA is the fleet's (the rovers' config); the certificate and key the router's.
    check_credentials(
        TlsConfig(ca=t.tls.ca, cert=args.cert, key=args.key), args.name, prefix="fleet-router"
    )
    return router_settings(t, list(args.listen or [DEFAULT_LISTEN]), args.cert, args.key)


def fleet_router_command(args: argparse.Namespace) -> int:
    settings = settings_for(args)
    if args.print_config:
        print(json.dumps(nested(settings), indent=2))
        return 0
    import zenoh

    from smz_rover.telemetry.zconfig import config_from

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session: Any = zenoh.open(config_from(settings))
    except Exception as exc:  # zenoh.ZError: a port taken, an address not ours
        raise ConfigError(f"fleet-router: zenoh did not open: {exc}") from None
    print(f"fleet-router: {args.name} listening on {', '.join(settings['listen/endpoints'])}")
    sys.stdout.flush()
    try:
        stop.wait()
    finally:
        session.close()
    return 0


def add_fleet_router_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "fleet-router",
        help="run the fleet's zenoh router (mutual TLS + access control), or print its config",
    )
    p.add_argument("--config", required=True, help="a fleet member's service config YAML")
    p.add_argument("--name", default="router", help="the router's certificate common name")
    p.add_argument("--cert", required=True, help="the router's certificate (fleet-certs --router)")
    p.add_argument("--key", required=True, help="the router's private key")
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to listen on, repeatable (default {DEFAULT_LISTEN}; tcp/ becomes tls/)",
    )
    p.add_argument(
        "--print-config",
        action="store_true",
        help="print the router's zenoh configuration (JSON, for zenohd -c) and exit",
    )
    p.set_defaults(handler=fleet_router_command)
