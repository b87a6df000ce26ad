"""``smz-rover run``: the service as a process (journald-friendly logs on stderr)."""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys

from smz_rover.config import Config, ConfigError, load_config
from smz_rover.service.daemon import Service, Telemetry, fault_hang_after_ticks
from smz_rover.service.notify import Notifier


def setup_logging(level: str) -> None:
    # journald stamps each line itself; a terminal gets the time from us.
    fmt = "%(levelname)s %(name)s: %(message)s"
    if sys.stderr.isatty():
        fmt = "%(asctime)s " + fmt
    logging.basicConfig(level=level.upper(), format=fmt, stream=sys.stderr)


def make_telemetry(cfg: Config) -> Telemetry | None:
    """The zenoh publisher (and the fleet's subscriber), or None when it is off."""
    if not cfg.telemetry.enabled:
        return None
    if cfg.telemetry.tls is not None and not cfg.telemetry.config_file:
        from smz_rover.telemetry.credentials import check_credentials

        check_credentials(cfg.telemetry.tls, cfg.vehicle_id)  # ConfigError: one line, exit 2
    try:
        from smz_rover.telemetry.publisher import TelemetryPublisher
    except ImportError as exc:  # eclipse-zenoh not installed: guidance carries on
        logging.getLogger("smz_rover.service").warning("telemetry off: %s", exc)
        return None
    publisher: Telemetry = TelemetryPublisher(cfg.telemetry, cfg.vehicle_id, fleet=cfg.fleet)
    return publisher


def run_command(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    setup_logging(args.log_level)
    try:
        # Service() checks what the schema cannot (the endpoint, the signing key file)
        # before anything is opened; name the file, as load_config does.
        service = Service(
            cfg,
            lockstep=args.lockstep,
            notifier=Notifier(),
            hang_after_ticks=fault_hang_after_ticks(),
            write_state=True,  # the rover's process keeps status.json in service.state_dir
        )
        service.telemetry = make_telemetry(cfg)
    except ConfigError as exc:
        raise ConfigError(f"{args.config}: {exc}") from None
    return asyncio.run(service.run())


def add_run_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("run", help="run the guidance service against an autopilot")
    p.add_argument("--config", required=True, help="service config YAML")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="follow the simulator's clock (scenario runner only; never on a rover)",
    )
    p.set_defaults(handler=run_command)
