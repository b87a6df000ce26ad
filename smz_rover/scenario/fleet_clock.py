"""The fleet runner's shared clock: every simulator awaits one ``TickBarrier`` after
each guidance tick, so no simulator starts tick k+1 before every one has finished
tick k, and the last to arrive sees them all at the same instant (``fleet.py``)."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from dataclasses import dataclass


class FleetAbort(Exception):
    """The barrier was broken (a simulator failed): the others stop waiting."""


class TickBarrier:
    """A cyclic barrier for ``parties`` simulators; the last to arrive at a tick runs
    ``on_tick(t)`` (awaited) before anyone is released, so it sees every simulator at
    the same instant, paused."""

    def __init__(self, parties: int, on_tick: Callable[[float], Awaitable[None]]) -> None:
        self.parties = parties
        self._on_tick = on_tick
        self._arrived = 0
        self._release: asyncio.Future[None] | None = None
        self._broken = False
        self.ticks = 0

    async def wait(self, t: float) -> None:
        if self._broken:
            return
        if self._release is None:
            self._release = asyncio.get_running_loop().create_future()
        release = self._release
        self._arrived += 1
        if self._arrived < self.parties:
            await release
            return
        try:
            await self._on_tick(t)
        except BaseException:
            self.abort()
            raise
        self._arrived = 0
        self._release = None
        self.ticks += 1
        if not release.done():
            release.set_result(None)

    def abort(self) -> None:
        """Release everyone now and forever (a simulator ended early or failed)."""
        self._broken = True
        if self._release is not None and not self._release.done():
            self._release.set_result(None)


@dataclass(frozen=True)
class Pacing:
    max_real_time_factor: float | None  # sim s per wall s at most (None: as fast as it goes)
    delivery_wait_s: float  # wall time a barrier may wait for a due state (0: never)
