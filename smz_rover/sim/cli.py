"""``smz-rover sim``: run the simulated rover behind a MAVLink endpoint.

The top-level CLI calls ``add_sim_parser(subparsers)``; the parser's ``func``
default is ``sim_command``. ``sim_main(argv)`` is the same as a stand-alone
program (``python -m smz_rover.sim``).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import signal
import sys
from collections.abc import Sequence
from typing import Any

from smz_rover.config import ConfigError
from smz_rover.mavlink.signing import load_signing_key
from smz_rover.sim.autopilot import EKF_ORIGIN_DELAY_S
from smz_rover.sim.faults import KINDS, Fault, FaultError, parse_fault
from smz_rover.sim.run import DEFAULT_ENDPOINT, run_sim
from smz_rover.world.model import load_scenario

PROG = "smz-rover sim"


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, not {text}")
    return value


def _non_negative(text: str) -> float:
    value = _positive(text) if text.strip() not in ("0", "0.0") else 0.0
    return value


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not sep or not name or not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=NUMBER")
    return name.strip().upper(), number


def _fault(text: str) -> Fault:
    try:
        return parse_fault(text)
    except FaultError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, metavar="FILE", help="scenario YAML file")
    p.add_argument(
        "--connect",
        default=DEFAULT_ENDPOINT,
        metavar="ENDPOINT",
        help=f"udpin:H:P, udpout:H:P, tcpin:H:P, tcp:H:P or serial:DEV:BAUD "
        f"(default {DEFAULT_ENDPOINT}, where the service listens by default)",
    )
    p.add_argument(
        "--speedup",
        type=_positive,
        default=1.0,
        metavar="X",
        help="run physics and every message rate X times faster than real time",
    )
    p.add_argument("--seed", type=int, help="sensor noise/dropout seed (default: the scenario's)")
    p.add_argument(
        "--lockstep",
        type=_positive,
        metavar="HZ",
        help="lockstep with a controller ticking at HZ (TIMESYNC handshake)",
    )
    p.add_argument(
        "--lockstep-grace",
        type=_positive,
        default=2.0,
        metavar="S",
        help="wall-clock seconds to wait for each TIMESYNC reply (default 2)",
    )
    p.add_argument(
        "--duration", type=_positive, metavar="S", help="stop after S seconds of simulated time"
    )
    p.add_argument("--truth-csv", metavar="FILE", help="write the ground-truth log here at exit")
    p.add_argument(
        "--system-id",
        type=int,
        default=1,
        choices=range(1, 256),
        metavar="ID",
        help="MAVLink system id of the simulated vehicle (default 1)",
    )
    p.add_argument(
        "--latency",
        type=_non_negative,
        default=0.0,
        metavar="S",
        help="extra delay of every message the vehicle sends (simulated seconds)",
    )
    p.add_argument(
        "--fault",
        type=_fault,
        action="append",
        default=[],
        metavar="KIND[=V]@WHEN[:DUR]",
        help=f"inject a fault (repeatable): KIND one of {', '.join(KINDS)}; WHEN sim seconds "
        "or moving+S (S s after the rover first drives); DUR seconds (default: to the end). "
        "E.g. link_drop@moving+2:5, lidar_off@20:1.5, reboot@30, latency=200@0",
    )
    p.add_argument(
        "--signing-key-file",
        metavar="FILE",
        help="MAVLink 2 signing key (32 bytes or 64 hex digits): sign what the vehicle sends",
    )
    p.add_argument(
        "--require-signing",
        action="store_true",
        help="drop received frames not signed with that key (needs --signing-key-file)",
    )
    p.add_argument(
        "--ekf-origin-delay",
        type=_non_negative,
        default=EKF_ORIGIN_DELAY_S,
        metavar="S",
        help="seconds after boot before the EKF has an origin (no LOCAL_POSITION_NED, "
        f"GUIDED or arming before; default {EKF_ORIGIN_DELAY_S:g})",
    )
    p.add_argument(
        "--lidar-connect",
        metavar="ENDPOINT",
        help="the lidar bridge sends on its own link there (the service's "
        "sensors.lidar.endpoint) instead of through the autopilot's",
    )
    p.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set an autopilot parameter (e.g. ATC_STR_RAT_MAX=120, SCHED_LOOP_RATE=50, "
        "PRX1_TYPE=2, MAV1_OPTIONS=4); repeatable",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")  # fmt: skip


def add_sim_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``sim`` sub-command to an argparse sub-parsers object."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "sim",
        help="simulated ArduPilot rover with range sensors, over MAVLink",
        description="A MAVLink-speaking unicycle rover with a lidar bridge and rangefinders.",
    )
    _add_arguments(p)
    p.set_defaults(func=sim_command)
    return p


def sim_command(args: argparse.Namespace) -> int:
    """Run the simulator for parsed arguments; returns the exit code (2 = user error)."""
    if not logging.getLogger().handlers:
        logging.basicConfig(
            level=logging.DEBUG if args.verbose else logging.INFO,
            format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        )
    try:
        scenario = load_scenario(args.scenario)
    except ConfigError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    try:
        ap = asyncio.run(_main(scenario, args))
    except ConfigError as exc:  # SimError: bad or unopenable endpoint
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. the truth CSV cannot be written
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    end = f"collision at t={ap.collision[0]:.2f} s" if ap.collision else "no collision"
    logging.getLogger(__name__).info("simulated %.2f s, %s", ap.now, end)
    return 0


async def _main(scenario: Any, args: argparse.Namespace) -> Any:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    return await run_sim(
        scenario,
        args.connect,
        speedup=args.speedup,
        seed=args.seed,
        lockstep_period_s=None if args.lockstep is None else 1.0 / args.lockstep,
        lockstep_grace_s=args.lockstep_grace,
        duration_s=args.duration,
        system_id=args.system_id,
        tx_delay_s=args.latency,
        truth_csv=args.truth_csv,
        faults=args.fault,
        stop=stop,
        signing_key=_signing_key(args),
        require_signing=args.require_signing,
        ekf_origin_delay_s=args.ekf_origin_delay,
        lidar_endpoint=args.lidar_connect,
        params=dict(args.param) or None,
    )


def _signing_key(args: argparse.Namespace) -> bytes | None:
    """The key file's 32 bytes; a bad file is a one-line error (exit 2)."""
    if args.signing_key_file is None:
        if args.require_signing:
            raise ConfigError("--require-signing needs --signing-key-file")
        return None
    try:
        return load_signing_key(args.signing_key_file)
    except ValueError as exc:
        raise ConfigError(f"--signing-key-file {args.signing_key_file}: {exc}") from None


def sim_main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry point: parse ``argv`` (default sys.argv[1:]) and run."""
    parser = argparse.ArgumentParser(
        prog=PROG, description="Simulated ArduPilot rover over MAVLink."
    )
    _add_arguments(parser)
    return sim_command(parser.parse_args(argv))
