"""Print the rovers' zenoh telemetry, one sample a line: ``KEY JSON``.

``python -m smz_rover.telemetry.echo --connect tcp/127.0.0.1:7447 [--key 'smz/**']``
is the subscriber the demo prints beside its dashboard URL: the quickest check that
telemetry arrives, and a pipe into ``jq`` or a file.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import threading
from collections.abc import Sequence
from typing import Any

from smz_rover.config import TelemetryConfig


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m smz_rover.telemetry.echo", description=__doc__)
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", required=True)
    p.add_argument("--key", default="smz/**", help="zenoh key expression (default smz/**)")
    p.add_argument("--count", type=int, default=0, help="exit after this many samples (0: never)")
    args = p.parse_args(argv)
    import zenoh

    from smz_rover.telemetry.zconfig import zenoh_config

    cfg = TelemetryConfig(mode="client", connect=args.connect)
    done = threading.Event()
    seen = [0]
    # zenoh may call back from several threads, and samples keep coming until the
    # subscriber is undeclared: --count N prints exactly N.
    printing = threading.Lock()

    def on_sample(sample: Any) -> None:
        try:
            text = sample.payload.to_string()
        except Exception:
            text = repr(sample.payload.to_bytes())
        with printing:
            if args.count and seen[0] >= args.count:
                return
            print(f"{sample.key_expr} {text}", flush=True)
            seen[0] += 1
            if args.count and seen[0] >= args.count:
                done.set()

    try:
        session: Any = zenoh.open(zenoh_config(cfg))
    except zenoh.ZError as exc:
        print(f"smz-rover echo: error: zenoh: {exc}", file=sys.stderr)
        return 1
    try:
        sub = session.declare_subscriber(args.key, on_sample)
        with contextlib.suppress(KeyboardInterrupt):
            done.wait()
        sub.undeclare()
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
