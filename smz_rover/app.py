"""The service as a process, with its telemetry: ``smz-rover run``.

The outermost wiring: the guidance service (``smz_rover.service``) and the sinks of
``smz_rover.telemetry`` it reports to (zenoh, the fleet's subscriber, Foxglove),
which the service itself never imports.
"""

from __future__ import annotations

import argparse
import asyncio
import logging

from smz_rover.config import Config, ConfigError, load_config, record_path
from smz_rover.service.cli import setup_logging
from smz_rover.service.daemon import Service, Telemetry, fault_hang_after_ticks
from smz_rover.service.notify import Notifier


def make_telemetry(cfg: Config) -> Telemetry | None:
    """The zenoh publisher (and the fleet's subscriber) and the Foxglove sink
    (record.mcap, telemetry.foxglove), or None when all are off."""
    sinks: list[Telemetry] = []
    if cfg.telemetry.enabled:
        if cfg.telemetry.tls is not None and not cfg.telemetry.config_file:
            from smz_rover.telemetry.credentials import check_credentials

            check_credentials(cfg.telemetry.tls, cfg.vehicle_id)  # ConfigError: one line, exit 2
        try:
            from smz_rover.telemetry.publisher import TelemetryPublisher
        except ImportError as exc:  # eclipse-zenoh not installed: guidance carries on
            logging.getLogger("smz_rover.service").warning("telemetry off: %s", exc)
        else:
            sinks.append(TelemetryPublisher(cfg.telemetry, cfg.vehicle_id, fleet=cfg.fleet))
    foxglove = foxglove_sink(cfg)
    if foxglove is not None:
        sinks.append(foxglove)
    if len(sinks) <= 1:
        return sinks[0] if sinks else None
    from smz_rover.telemetry.fanout import TelemetryFanout

    return TelemetryFanout(*sinks)


def foxglove_sink(cfg: Config) -> Telemetry | None:
    """record.mcap and/or telemetry.foxglove (the config checked foxglove-sdk is there)."""
    rec, live = cfg.record, cfg.telemetry.foxglove
    mcap = record_path(cfg, rec.mcap) if rec.mcap is not None else None
    if mcap is None and live is None:
        return None
    from smz_rover.telemetry.foxglove_sink import FoxgloveSink

    address = None
    if live is not None:
        host, _, port = live.rpartition(":")
        address = (host.strip("[]"), int(port))
    sink: Telemetry = FoxgloveSink(
        cfg.vehicle_id,
        mcap_path=mcap,
        max_bytes=rec.max_bytes,
        keep=rec.keep,
        live=address,
        logger=logging.getLogger("smz_rover.service.foxglove"),
    )
    return sink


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
