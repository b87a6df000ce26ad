"""Intruders on the service's own UDP port, with real MAVLink bytes over loopback.

The service (udpin) drives the simulator (udpout, lockstep) along an empty straight
path while an intruder socket floods its port with: (a) messages from another
system id, (b) second "autopilots" (another system; the vehicle's system id with
another component), (c) a ground station (255) and a component of the vehicle's
system spoofing a wall with OBSTACLE_DISTANCE and DISTANCE_SENSOR. The service
ignores and counts all of it, never avoids the spoofed wall, never hands the
intruder its replies, and reaches the goal.
"""

from __future__ import annotations

import asyncio
import math
import socket
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from svc_harness import (
    ServiceRun,
    SimHarness,
    config_from,
    free_udp_port,
    run_async,
    service_config,
    within,
)

from smz_rover.service.supervisor import Action
from smz_rover.sim.autopilot import HOLD
from smz_rover.world.model import Scenario, load_scenario

OPEN_PATH = """\
name: open
description: A straight path with nothing on it; any avoidance is a spoofed obstacle's.
start: {north: 0.0, east: 0.0, heading_deg: 90}
path: {waypoints: [[0, 0], [0, 14]]}
world: {obstacles: []}
timeout_s: 40
"""


def open_scenario(tmp: Path) -> Scenario:
    path = tmp / "open.yaml"
    path.write_text(OPEN_PATH, encoding="utf-8")
    return load_scenario(path)


def intruder_frames() -> list[bytes]:
    """One burst of everything an intruder says, each from its own ids."""
    out: list[bytes] = []

    def pack(system: int, component: int, *msgs: Any) -> None:
        codec = mavlink.MAVLink(None, system, component)
        out.extend(bytes(msg.pack(codec)) for msg in msgs)

    hold = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # "disarmed, in HOLD": would idle us
    armed = hold | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    rover, apm = mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    wall = [60] * 72  # 0.6 m in every sector
    # (a) another vehicle: heartbeat, a pose far away, a wall.
    pack(
        2,
        1,
        mavlink.MAVLink_heartbeat_message(rover, apm, hold, HOLD, 4, 3),
        mavlink.MAVLink_local_position_ned_message(1000, 500.0, -300.0, 0, 0, 0, 0),
        mavlink.MAVLink_attitude_message(1000, 0, 0, 3.0, 0, 0, 0),
        mavlink.MAVLink_obstacle_distance_message(0, 0, wall, 5, 5, 1200, 0, 0, 12),
    )
    # (b) second autopilots: another system, and our system with another component.
    pack(3, 1, mavlink.MAVLink_heartbeat_message(rover, apm, armed, 15, 4, 3))
    pack(1, 42, mavlink.MAVLink_heartbeat_message(rover, apm, hold, HOLD, 4, 3))
    # (c) a ground station spoofing range data, and a component of our own system.
    for system, component in ((255, 190), (1, 190)):
        pack(
            system,
            component,
            mavlink.MAVLink_obstacle_distance_message(0, 0, wall, 5, 5, 1200, 0, 0, 12),
            mavlink.MAVLink_distance_sensor_message(0, 20, 700, 30, 0, 0, 0, 0),
        )
    return out


async def flood(port: int, sock: socket.socket, stop: asyncio.Event) -> int:
    """Send a burst every few ms until ``stop``; returns how many bursts went out.
    The pause only paces the traffic, it synchronises nothing."""
    frames = intruder_frames()
    bursts = 0
    while not stop.is_set():
        for frame in frames:
            sock.sendto(frame, ("127.0.0.1", port))
        bursts += 1
        await asyncio.sleep(0.003)
    return bursts


def test_intruders_are_ignored_counted_and_do_not_steer(tmp_path: Path) -> None:
    sc = open_scenario(tmp_path)
    period = 1.0 / sc.guidance.rate_hz
    port = free_udp_port()

    async def main() -> None:
        doc = service_config(sc, f"udpin:127.0.0.1:{port}")
        svc = ServiceRun(config_from(doc, tmp_path), lockstep=True)
        service = svc.start()
        sim = SimHarness(sc, endpoint=f"udpout:127.0.0.1:{port}", lockstep_period_s=period)
        intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        intruder.bind(("127.0.0.1", 0))
        intruder.setblocking(False)
        stop = asyncio.Event()
        flooding = asyncio.create_task(flood(port, intruder, stop))
        try:
            await sim.start()
            await within(sim.when(lambda ap: ap.mode == HOLD), 60.0, "the end of the path")
        finally:
            stop.set()
            bursts = await flooding
            await sim.close()
            await svc.close()
        try:
            leaked = intruder.recv(65536)
        except BlockingIOError:
            leaked = b""
        intruder.close()

        assert bursts > 20
        assert leaked == b"", "the service sent to the intruder: it hijacked the reply address"
        assert service.reached
        ap = sim.ap
        assert ap is not None and math.hypot(ap.vehicle.north, ap.vehicle.east - 14.0) < 0.5
        drove = [k for k in svc.ticks if k.cmd is not None]
        assert drove, "never drove"
        # The spoofed wall never entered the guidance: no avoidance, on the line all along.
        assert not any(k.cmd.sigma_oa for k in drove if k.cmd is not None)
        assert max(abs(k.cmd.y1) for k in drove if k.cmd is not None) < 0.05
        # The intruders' HOLD heartbeats never idled it between engaging and the end.
        first = next(i for i, k in enumerate(svc.ticks) if k.decision.action is Action.DRIVE)
        end = next(i for i, k in enumerate(svc.ticks) if k.decision.reason == "end of path")
        assert {k.decision.action for k in svc.ticks[first:end]} == {Action.DRIVE}
        ignored = service.status()["counters"]["ignored"]
        assert ignored["other_system"] >= 20 * 7  # (a), (b) other system, (c) ground station
        assert ignored["other_autopilot"] >= 20  # (b) the vehicle's system, component 42
        assert ignored["range_component"] >= 20  # (c) component 190 of the vehicle's system
        assert service.ranges.lidar_points.size == 0  # the genuine lidar sees nothing

    run_async(main, 90.0)
