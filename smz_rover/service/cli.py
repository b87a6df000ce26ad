"""``smz-rover run``'s arguments and logging (journald-friendly logs on stderr); the
command itself, with its telemetry, is wired in ``smz_rover.app``."""

from __future__ import annotations

import argparse
import logging
import sys


def setup_logging(level: str) -> None:
    # journald stamps each line itself; a terminal gets the time from us.
    fmt = "%(levelname)s %(name)s: %(message)s"
    if sys.stderr.isatty():
        fmt = "%(asctime)s " + fmt
    logging.basicConfig(level=level.upper(), format=fmt, stream=sys.stderr)


def add_run_parser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    p = sub.add_parser("run", help="run the guidance service against an autopilot")
    p.add_argument("--config", required=True, help="service config YAML")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="follow the simulator's clock (scenario runner only; never on a rover)",
    )
    return p
