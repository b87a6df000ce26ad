"""``python -m smz_rover.bench NAME [ARGS]``: run one benchmark and print its numbers."""

from __future__ import annotations

import importlib
import sys

BENCHES = {
    "guidance": "smz_rover.bench.guidance",
    "sim": "smz_rover.sim.bench",
    "telemetry": "smz_rover.bench.telemetry",
    "service": "smz_rover.bench.service",
    "fleet": "smz_rover.bench.fleet",
    "fuzz": "smz_rover.bench.fuzz",
    "planner": "smz_rover.bench.planner",
}


def main() -> int:
    if len(sys.argv) < 2 or sys.argv[1] not in BENCHES:
        print(f"usage: python -m smz_rover.bench {{{','.join(BENCHES)}}} [ARGS]", file=sys.stderr)
        return 2
    module = importlib.import_module(BENCHES[sys.argv[1]])
    result: int = module.main(sys.argv[2:])
    return result


if __name__ == "__main__":
    sys.exit(main())
