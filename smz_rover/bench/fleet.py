"""``python -m smz_rover.bench fleet``: how many rovers does one machine run in real time?

Each rover is what it is on a real fleet: one simulator process (``smz-rover sim``,
free-running in real time, 72-sector lidar at 10 Hz) and one service process
(``smz-rover run``, 20 Hz, telemetry at 10 Hz and fleet avoidance on), all on one
zenoh network whose router is a session of this process (``mode: router``). The
rovers share one closed loop, evenly spaced, with pillars beside it; the fleet's
range is 100 m, so every service puts all its neighbours' discs into the readings
of every tick (the worst case: a real fleet's 10 m range sees fewer).

For N = 2, 4, ... the benchmark waits until every service drives, then measures for
``--window`` seconds, from each service's status queryable and /proc:
- ticks: guidance ticks done / ticks due at 20 Hz (the loop is pose-synchronised:
  an overloaded simulator or service shows as missing ticks);
- late: ticks that came later than one period (the service counts them);
- CPU: user + system time of all processes over the window, and the machine's idle.
N runs in real time when every rover has ticks >= 97 % and late <= 1 %.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from smz_rover.scenario.fleet_security import FleetSecurity

RATE_HZ = 20.0
LOOP_SIDE_M = 30.0
TICKS_OK = 0.97
LATE_OK = 0.01


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _loop_waypoints() -> list[list[float]]:
    h = LOOP_SIDE_M / 2.0
    return [[-h, -h], [-h, h], [h, h], [h, -h]]


def _start_on_loop(i: int, n: int) -> tuple[float, float, float]:
    """(north, east, heading_deg) at fraction i/n along the square loop, clockwise."""
    side = LOOP_SIDE_M
    d = (i / n) * 4.0 * side
    leg, along = divmod(d, side)
    corners = _loop_waypoints()
    (n0, e0), (n1, e1) = corners[int(leg)], corners[(int(leg) + 1) % 4]
    f = along / side
    heading = math.degrees(math.atan2(e1 - e0, n1 - n0)) % 360.0
    return n0 + f * (n1 - n0), e0 + f * (e1 - e0), heading


def _scenario(i: int, n: int) -> dict[str, Any]:
    north, east, heading = _start_on_loop(i, n)
    h = LOOP_SIDE_M / 2.0
    pillars = [
        {"circle": {"center": [c[0] * (h + 3.0), c[1] * (h + 3.0)], "radius": 0.5}}
        for c in ((-1, 0), (1, 0), (0, -1), (0, 1))
    ]
    return {
        "name": f"fleet-bench-{i}",
        "start": {"north": north, "east": east, "heading_deg": heading},
        "path": {"waypoints": _loop_waypoints(), "closed": True, "fillet_radius_m": 3.0},
        "world": {"obstacles": pillars},
        "timeout_s": 3600,
        "guidance": {"cruise_speed_m_s": 1.0, "rate_hz": RATE_HZ},
        "sensors": {"lidar": {"sectors": 72, "increment_deg": 5.0, "rate_hz": 10.0}},
    }


def _service_config(
    i: int,
    sim_port: int,
    zenoh_ep: str,
    fleet: bool,
    state_dir: str,
    security: FleetSecurity | None = None,
) -> dict[str, Any]:
    sc = _scenario(0, 1)  # the blocks every rover shares
    tls = security.telemetry(f"r{i}") if security is not None else {}
    return {
        "vehicle_id": f"r{i}",
        "guidance": sc["guidance"],
        "sensors": sc["sensors"],
        "path": sc["path"],
        "mavlink": {"endpoint": f"udpin:127.0.0.1:{sim_port}"},
        "service": {"engage": "auto", "arm_at_start": True, "state_dir": state_dir},
        "telemetry": {
            "enabled": True,
            "mode": "client",
            "connect": [zenoh_ep],
            "scouting": False,
            "rate_hz": 10.0,
            **tls,
        },
        "fleet": {"enabled": fleet, "range_m": 100.0, "max_age_s": 1.0},  # all in view
    }


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (and its reaped children), from /proc."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return math.nan
    ticks = sum(int(v) for v in fields[11:15])  # utime, stime, cutime, cstime
    return ticks / os.sysconf("SC_CLK_TCK")


def _idle_s() -> tuple[float, float]:
    """(idle, total) CPU seconds of the whole machine since boot."""
    values = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    hz = os.sysconf("SC_CLK_TCK")
    return (values[3] + values[4]) / hz, sum(values[:8]) / hz


@dataclass
class Step:
    rovers: int
    ticks_min: float
    late_max: float
    cpu_percent: float  # all rover processes, % of one core
    machine_busy_percent: float  # of all cores
    sim_cpu_percent: float  # mean per simulator, % of one core
    service_cpu_percent: float  # mean per service
    router_cpu_percent: float  # this process: the zenoh router (and the status polling)
    in_view_min: int
    driving: int
    real_time: bool


def _status(session: Any, vid: str) -> dict[str, Any] | None:
    for reply in session.get(f"smz/{vid}/status", timeout=5.0):
        with contextlib.suppress(Exception):
            status: dict[str, Any] = json.loads(reply.ok.payload.to_bytes())["service"]
            return status
    return None


def run_step(
    n: int,
    window_s: float,
    fleet: bool,
    session: Any,
    zenoh_ep: str,
    security: FleetSecurity | None = None,
) -> Step:
    procs: list[tuple[str, subprocess.Popen[bytes]]] = []
    with tempfile.TemporaryDirectory(prefix="smz-fleet-bench-") as tmp:
        try:
            for i in range(n):
                port = _free_port(socket.SOCK_DGRAM)
                sc_file = Path(tmp, f"sc{i}.yaml")
                sc_file.write_text(yaml.safe_dump(_scenario(i, n)))
                cfg_file = Path(tmp, f"cfg{i}.yaml")
                cfg = _service_config(i, port, zenoh_ep, fleet, tmp, security)
                cfg_file.write_text(yaml.safe_dump(cfg))
                quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "cwd": tmp}
                sim_cmd = [sys.executable, "-m", "smz_rover.cli", "sim", "--scenario", str(sc_file)]
                sim_cmd += ["--connect", f"udpout:127.0.0.1:{port}"]
                procs.append(("sim", subprocess.Popen(sim_cmd, **quiet)))  # type: ignore[call-overload]
                svc_cmd = [sys.executable, "-m", "smz_rover.cli", "run", "--config", str(cfg_file)]
                svc_cmd += ["--log-level", "warning"]
                procs.append(("service", subprocess.Popen(svc_cmd, **quiet)))  # type: ignore[call-overload]
            ids = [f"r{i}" for i in range(n)]
            deadline = time.monotonic() + 60.0 + 5.0 * n
            while True:  # every service answers and drives (or the deadline passes)
                statuses = {vid: _status(session, vid) for vid in ids}
                if all(s is not None and s["decision"] == "drive" for s in statuses.values()):
                    break
                if time.monotonic() > deadline:
                    break
                time.sleep(0.5)  # polling the status queryables, not synchronisation
            time.sleep(2.0)  # let start-up transients (imports of late starters) settle
            first = {vid: _status(session, vid) for vid in ids}
            cpu0 = [_cpu_s(p.pid) for _, p in procs]
            router0 = _cpu_s(os.getpid())
            idle0, total0 = _idle_s()
            t0 = time.monotonic()
            time.sleep(window_s)  # the measurement window itself
            last = {vid: _status(session, vid) for vid in ids}
            span = time.monotonic() - t0
            cpu1 = [_cpu_s(p.pid) for _, p in procs]
            router1 = _cpu_s(os.getpid())
            idle1, total1 = _idle_s()
        finally:
            for _, p in procs:
                p.terminate()
            for _, p in procs:
                try:
                    p.wait(10.0)
                except subprocess.TimeoutExpired:
                    p.kill()
    ticks, late, in_view, driving = [], [], [], 0
    for vid in ids:
        a, b = first.get(vid), last.get(vid)
        if a is None or b is None:
            ticks.append(0.0)
            late.append(1.0)
            in_view.append(0)
            continue
        done = b["counters"]["ticks"] - a["counters"]["ticks"]
        ticks.append(done / (RATE_HZ * span))
        late.append((b["counters"]["late_ticks"] - a["counters"]["late_ticks"]) / max(done, 1))
        in_view.append(int(b.get("fleet_in_view") or 0))
        driving += b["decision"] == "drive"
    used = [c1 - c0 for c0, c1 in zip(cpu0, cpu1, strict=True)]
    sims = [u for (kind, _), u in zip(procs, used, strict=True) if kind == "sim"]
    svcs = [u for (kind, _), u in zip(procs, used, strict=True) if kind == "service"]
    busy = 1.0 - (idle1 - idle0) / max(total1 - total0, 1e-9)
    ok = min(ticks) >= TICKS_OK and max(late) <= LATE_OK and driving == n
    return Step(
        rovers=n,
        ticks_min=min(ticks),
        late_max=max(late),
        cpu_percent=100.0 * sum(used) / span,
        machine_busy_percent=100.0 * busy,
        sim_cpu_percent=100.0 * sum(sims) / len(sims) / span,
        service_cpu_percent=100.0 * sum(svcs) / len(svcs) / span,
        router_cpu_percent=100.0 * (router1 - router0) / span,
        in_view_min=min(in_view),
        driving=driving,
        real_time=ok,
    )


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m smz_rover.bench fleet", description=__doc__)
    p.add_argument("--rovers", default="2,4,6,8,10,12", help="comma-separated fleet sizes")
    p.add_argument("--window", type=float, default=20.0, help="measurement seconds per size")
    p.add_argument("--fleet", choices=["on", "off"], default="on", help="fleet avoidance")
    p.add_argument("--stop-at-first-miss", action="store_true")
    p.add_argument(
        "--tls",
        action="store_true",
        help="mutual TLS and zenoh access control on the router and every service",
    )
    args = p.parse_args(argv)
    try:
        sizes = [int(v) for v in args.rovers.split(",")]
    except ValueError:
        print(f"--rovers {args.rovers!r}: a comma-separated list of integers", file=sys.stderr)
        return 2
    import zenoh

    port = _free_port(socket.SOCK_STREAM)
    zenoh_ep = f"tcp/127.0.0.1:{port}"
    conf = zenoh.Config()
    security = None
    if args.tls:  # the benchmark's session is the router: its own queries pass its ACL
        security = FleetSecurity.fresh([f"r{i}" for i in range(max(sizes))])
        settings = security.router_settings([zenoh_ep], [])
        zenoh_ep = settings["listen/endpoints"][0]
        for key, value in settings.items():
            conf.insert_json5(key, json.dumps(value))
    else:
        conf.insert_json5("mode", json.dumps("router"))
        conf.insert_json5("listen/endpoints", json.dumps([zenoh_ep]))
        conf.insert_json5("scouting/multicast/enabled", "false")
    session: Any = zenoh.open(conf)
    print(
        f"machine: {os.cpu_count()} CPUs; router {zenoh_ep}; fleet {args.fleet}; "
        f"TLS + access control {'on' if security is not None else 'off'}"
    )
    print(f"each rover: simulator + service, {RATE_HZ:g} Hz, 72-sector lidar at 10 Hz")
    header = (
        f"{'rovers':>6} {'ticks min':>9} {'late max':>8} {'driving':>7} {'in view':>7} "
        f"{'CPU %':>7} {'busy %':>6} {'sim %':>6} {'svc %':>6} {'router %':>8}  real time"
    )
    print(header)
    results = []
    try:
        for n in sizes:
            s = run_step(n, args.window, args.fleet == "on", session, zenoh_ep, security)
            results.append(s)
            print(
                f"{s.rovers:>6} {s.ticks_min:>9.3f} {s.late_max:>8.3%} {s.driving:>7} "
                f"{s.in_view_min:>7} {s.cpu_percent:>7.1f} {s.machine_busy_percent:>6.1f} "
                f"{s.sim_cpu_percent:>6.1f} {s.service_cpu_percent:>6.1f} "
                f"{s.router_cpu_percent:>8.1f}  "
                f"{'yes' if s.real_time else 'NO'}",
                flush=True,
            )
            if args.stop_at_first_miss and not s.real_time:
                break
    finally:
        session.close()
        if security is not None:
            security.close()
    best = max((s.rovers for s in results if s.real_time), default=0)
    print(f"largest fleet in real time: {best} rovers")
    return 0
