"""The ``smz-rover`` command line.

argparse (standard library) is enough for a handful of subcommands; every user
mistake ends in one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from smz_rover import __version__
from smz_rover.config import Config, ConfigError, load_config
from smz_rover.designtool import as_json, as_text, report_for

EXIT_USAGE = 2

Handler = Callable[[argparse.Namespace], int]


def _design(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    report = report_for(cfg)
    print(as_json(cfg, report) if args.json else as_text(cfg, report))
    return 0


def _check_config(args: argparse.Namespace) -> int:
    cfg = load_config(args.file)
    _check_fleet_security(cfg, args.file)
    report = report_for(cfg)
    print(f"{args.file}: ok")
    print(as_json(cfg, report) if args.json else as_text(cfg, report))
    return 0


def _check_fleet_security(cfg: Config, source: str) -> None:
    """The telemetry's credentials (one-line errors) and a fleet left open (warnings)."""
    if not cfg.telemetry.enabled:
        return
    from smz_rover.telemetry.credentials import check_credentials, fleet_security_warnings

    try:
        if cfg.telemetry.tls is not None and not cfg.telemetry.config_file:
            check_credentials(cfg.telemetry.tls, cfg.vehicle_id)
        warnings = fleet_security_warnings(cfg)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    for line in warnings:
        print(f"{source}: {line}", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="smz-rover",
        description="Safe Maneuvering Zone guidance for skid-steer ArduPilot rovers.",
    )
    parser.add_argument("--version", action="version", version=f"smz-rover {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("design", help="print u_max, the k3 interval, Y_max and r_S")
    p.add_argument("--config", help="service config YAML (default: built-in defaults)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(handler=_design)

    p = sub.add_parser("check-config", help="validate a config file and print its design")
    p.add_argument("file")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler=_check_config)

    _add_optional_commands(sub)
    return parser


def _add_optional_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Subcommands of the other packages, registered by their own modules."""
    from smz_rover.clicommands import register

    register(sub)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Handler = args.handler
    try:
        return handler(args)
    except ConfigError as exc:
        print(f"smz-rover: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
