"""A minimal MAVLink peer of the simulator, for tests and the benchmark.

It plays the guidance service's part at its simplest: listens (or connects) with a
MavLink, remembers what it receives, sends commands and waits for their ACKs, and,
in lockstep, answers each TIMESYNC request after sending the setpoint its
``setpoint`` callback returns.
"""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from smz_rover.mavlink.link import MavLink
from smz_rover.sim.run import LinkSender

MAVLinkMessage = Any
Setpoint = Callable[["SimPeer", int], tuple[float, float] | None]  # (u m/s, yaw_rate cw rad/s)


class SimPeer:
    def __init__(
        self,
        endpoint: str,
        *,
        system_id: int = 1,
        component_id: int = 191,
        target_system: int = 1,
        target_component: int = 1,
        setpoint: Setpoint | None = None,
        keep: bool = True,
    ) -> None:
        self.link = MavLink(
            endpoint,
            source_system=system_id,
            source_component=component_id,
            on_message=self._on_message,
        )
        self.target = (target_system, target_component)
        self._component = component_id
        self._batch = LinkSender(self.link)
        self.setpoint = setpoint
        self.keep = keep  # keep every message (tests) or only counts and the latest (bench)
        self.counts: Counter[str] = Counter()
        self.last: dict[str, MAVLinkMessage] = {}
        self.received: list[MAVLinkMessage] = []
        self.ticks = 0
        self._waiters: list[
            tuple[Callable[[MAVLinkMessage], bool], asyncio.Future[MAVLinkMessage]]
        ] = []

    @property
    def mav(self) -> Any:
        return self.link.mav

    async def start(self) -> None:
        await self.link.start()

    async def close(self) -> None:
        await self.link.close()

    @property
    def port(self) -> int:
        addr = self.link.local_address
        assert addr is not None
        return addr[1]

    def send(self, msg: MAVLinkMessage) -> bool:
        return self.link.send(msg)

    def heartbeat(self) -> None:
        self.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
            )
        )

    def _on_message(self, msg: MAVLinkMessage) -> None:
        kind = msg.get_type()
        self.counts[kind] += 1
        self.last[kind] = msg
        if self.keep:
            self.received.append(msg)
        if kind == "TIMESYNC" and msg.tc1 == 0 and self.setpoint is not None:
            self.ticks += 1
            sp = self.setpoint(self, int(msg.ts1))
            out = []
            if sp is not None:
                out.append(
                    mavlink.MAVLink_set_position_target_local_ned_message(
                        0, *self.target, mavlink.MAV_FRAME_BODY_NED, 1511,
                        0, 0, 0, sp[0], 0, 0, 0, 0, 0, 0, sp[1],
                    )
                )  # fmt: skip
            out.append(mavlink.MAVLink_timesync_message(time.monotonic_ns(), int(msg.ts1)))
            # Setpoint first, then the reply, in one write (the order is what counts).
            self._batch([(self._component, m) for m in out])
        if self._waiters:
            for pred, fut in list(self._waiters):
                if not fut.done() and pred(msg):
                    fut.set_result(msg)
            self._waiters = [(p, f) for p, f in self._waiters if not f.done()]

    def expect(self, pred: Callable[[MAVLinkMessage], bool]) -> asyncio.Future[MAVLinkMessage]:
        """A future for the next message matching ``pred``, registered at once (so a
        reply to something sent right after cannot be missed)."""
        fut: asyncio.Future[MAVLinkMessage] = asyncio.get_running_loop().create_future()
        self._waiters.append((pred, fut))
        return fut

    async def wait_for(
        self, pred: Callable[[MAVLinkMessage], bool], timeout: float = 5.0
    ) -> MAVLinkMessage:
        """The next received message matching ``pred`` (TimeoutError after ``timeout`` s)."""
        return await asyncio.wait_for(self.expect(pred), timeout)

    async def wait_type(self, kind: str, timeout: float = 5.0) -> MAVLinkMessage:
        return await self.wait_for(lambda m: m.get_type() == kind, timeout)

    async def command(self, command: int, *params: float, timeout: float = 5.0) -> MAVLinkMessage:
        """Send COMMAND_LONG and return its COMMAND_ACK."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        ack = self.expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
        self.send(mavlink.MAVLink_command_long_message(*self.target, command, 0, *p))
        return await asyncio.wait_for(ack, timeout)

    async def set_mode(self, mode: int) -> MAVLinkMessage:
        return await self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, mode)

    async def arm(self, arm: bool = True) -> MAVLinkMessage:
        return await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1 if arm else 0)
