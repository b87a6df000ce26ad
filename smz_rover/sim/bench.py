"""Benchmark: one simulated rover in lockstep with a minimal controller over UDP.

``python -m smz_rover.sim.bench [--duration S] [--profile]`` prints the real-time
factor (simulated seconds per wall second). The load is the one the service puts
on the simulator: 72-sector OBSTACLE_DISTANCE at 10 Hz, 8 DISTANCE_SENSORs at
10 Hz, LOCAL_POSITION_NED/ATTITUDE/GLOBAL_POSITION_INT at 50 Hz (requested by the
controller with SET_MESSAGE_INTERVAL), and a 20 Hz lockstep with one
SET_POSITION_TARGET_LOCAL_NED per tick. The controller runs in another process,
so its decoding competes for a CPU as the real service would.
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import multiprocessing
import pstats
import time
from multiprocessing.connection import Connection
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from smz_rover.sim.peer import SimPeer
from smz_rover.sim.run import run_sim
from smz_rover.world.model import Scenario, parse_scenario

TICK_HZ = 20.0
POSE_INTERVAL_US = 20_000


def bench_scenario() -> Scenario:
    """A walled 30 m x 30 m yard with a few pillars; the rover drives circles in it."""
    pillars = [
        {"circle": {"center": [n, e], "radius": 0.5}}
        for n, e in ((6, 6), (-6, 6), (6, -6), (-6, -6))
    ]
    return parse_scenario(
        {
            "name": "bench",
            "start": {"north": 0.0, "east": 0.0, "heading_deg": 0.0},
            "path": {"waypoints": [[0, 0], [10, 0]]},
            "world": {
                "obstacles": [
                    {"wall": [[-15, -15], [-15, 15], [15, 15], [15, -15], [-15, -15]]},
                    *pillars,
                ]
            },
            "sensors": {
                "lidar": {"sectors": 72, "increment_deg": 5.0, "rate_hz": 10.0},
                "rangefinders": [
                    {"orientation": k, "rate_hz": 10.0, "fov_deg": 10.0} for k in range(8)
                ],
            },
        },
        "bench",
    )


def _controller(conn: Connection) -> None:
    asyncio.run(_controller_main(conn))


async def _controller_main(conn: Connection) -> None:
    # Drive a circle of radius ~3.3 m: forward 1 m/s, yaw rate 0.3 rad/s clockwise.
    peer = SimPeer("udpin:127.0.0.1:0", keep=False, setpoint=lambda _p, _ts: (1.0, 0.3))
    await peer.start()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    loop.add_reader(conn.fileno(), stop.set)
    conn.send(peer.port)
    await peer.wait_for(lambda _m: True, timeout=30.0)
    cpu0 = time.process_time()
    peer.heartbeat()
    for msg_id in (
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mavlink.MAVLINK_MSG_ID_ATTITUDE,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    ):
        await peer.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, POSE_INTERVAL_US)
    await peer.set_mode(15)
    await peer.arm()
    await stop.wait()
    loop.remove_reader(conn.fileno())
    conn.recv()
    counts: dict[str, float] = dict(peer.counts)
    counts["_cpu_s"] = time.process_time() - cpu0
    conn.send(counts)
    await peer.close()


async def _bench(duration_s: float) -> dict[str, Any]:
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_controller, args=(child,), daemon=True)
    proc.start()
    try:
        port = await asyncio.get_running_loop().run_in_executor(None, parent.recv)
        cpu0 = time.process_time()
        ap = await run_sim(
            bench_scenario(),
            f"udpout:127.0.0.1:{port}",
            lockstep_period_s=1.0 / TICK_HZ,
            duration_s=duration_s,
        )
        cpu = time.process_time() - cpu0
        # Measured from the first lockstep tick: process start-up and the controller's
        # set-up commands are not the simulator's speed.
        wall = time.monotonic() - (ap.wall_started or time.monotonic())
        parent.send("stop")
        counts = await asyncio.get_running_loop().run_in_executor(None, parent.recv)
    finally:
        proc.join(5.0)
        if proc.is_alive():
            proc.terminate()
    return {
        "sim_s": ap.now,
        "wall_s": wall,
        "cpu_s": cpu,
        "counts": counts,
        "mode": ap.mode,
        "armed": ap.armed,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m smz_rover.sim.bench")
    parser.add_argument("--duration", type=float, default=120.0, help="simulated seconds")
    parser.add_argument("--profile", action="store_true", help="cProfile the simulator process")
    args = parser.parse_args(argv)
    prof = cProfile.Profile() if args.profile else None
    if prof is not None:
        prof.enable()
    res = asyncio.run(_bench(args.duration))
    if prof is not None:
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(25)
    counts = res["counts"]
    sim_s, wall_s = res["sim_s"], res["wall_s"]
    print(f"simulated {sim_s:.1f} s in {wall_s:.2f} s wall: real-time factor {sim_s / wall_s:.1f}x")
    ctrl_cpu = counts.pop("_cpu_s", 0.0)
    print(f"cpu: simulator {res['cpu_s']:.2f} s, controller {ctrl_cpu:.2f} s")
    print(f"vehicle mode {res['mode']} armed {res['armed']}")
    for kind, n in sorted(counts.items()):
        print(f"  controller received {kind:22s} {int(n):7d}  ({n / sim_s:6.1f} per simulated s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
