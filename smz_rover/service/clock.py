"""Clocks for the service: the monotonic clock in production, the simulator's in lockstep.

Everything in the service that waits (the guidance schedule, heartbeats, timeouts)
goes through ``Clock.call_at``. In production that is ``loop.call_at`` on the
monotonic clock; in lockstep it is a timer queue that fires when the simulator's
time advances (via its TIMESYNC requests), so a run is reproducible and as fast
as the machine allows, and nothing else in the service changes.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import logging
import math
from collections.abc import Callable
from typing import Protocol

# Lockstep steps are one guidance period; anything beyond this is a discontinuity.
MAX_STEP_S = 10.0


class Timer(Protocol):
    def cancel(self) -> None: ...


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on this clock (origin arbitrary)."""
        ...

    def call_at(self, when: float, callback: Callable[[], None]) -> Timer:
        """Run ``callback`` once the clock reaches ``when``."""
        ...

    def observe_timesync(self, sender_time_s: float) -> None:
        """A TIMESYNC request from the autopilot carried its time."""
        ...


class MonotonicClock:
    """The event loop's monotonic clock."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop

    def now(self) -> float:
        return self._loop.time()

    def call_at(self, when: float, callback: Callable[[], None]) -> Timer:
        return self._loop.call_at(when, callback)

    def observe_timesync(self, sender_time_s: float) -> None:
        """Production ignores the autopilot's time: the monotonic clock rules."""


class _LockstepTimer:
    __slots__ = ("cancelled",)

    def __init__(self) -> None:
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True


class LockstepClock:
    """Time is whatever the simulator last said; timers fire as it advances."""

    def __init__(self) -> None:
        self._now = 0.0
        self._started = False
        self._queue: list[tuple[float, int, _LockstepTimer, Callable[[], None]]] = []
        self._seq = itertools.count()

    def now(self) -> float:
        return self._now

    def call_at(self, when: float, callback: Callable[[], None]) -> Timer:
        timer = _LockstepTimer()
        heapq.heappush(self._queue, (when, next(self._seq), timer, callback))
        return timer

    def observe_timesync(self, sender_time_s: float) -> None:
        self.advance_to(sender_time_s)

    def advance_to(self, t: float) -> None:
        """Move time forward to ``t``, firing due timers in time order.

        A step longer than ``MAX_STEP_S`` is a discontinuity, not a stretch of time to
        replay (a hostile or broken time source): the clock jumps, and each due timer
        fires once, at the new time, instead of once per period it skipped.
        """
        if self._started and t < self._now:
            return  # the simulator never goes back; a stale duplicate is ignored
        if not math.isfinite(t):
            return
        jump = self._started and t - self._now > MAX_STEP_S
        self._started = True
        if jump:
            self._now = t
            due = []
            while self._queue and self._queue[0][0] <= t:
                due.append(heapq.heappop(self._queue))
            for _, _, timer, callback in due:
                if not timer.cancelled:
                    callback()
            return
        while self._queue and self._queue[0][0] <= t:
            when, _, timer, callback = heapq.heappop(self._queue)
            if timer.cancelled:
                continue
            self._now = max(self._now, when)
            callback()
        self._now = t


def every(clock: Clock, period: float, fn: Callable[[], None], log: logging.Logger) -> None:
    """Run ``fn`` every ``period`` s on ``clock``; a failure is logged, never raised."""

    def fire() -> None:
        try:
            fn()
        except Exception:  # a periodic chore must never kill the service
            log.exception("periodic task %s failed", fn.__name__)
        clock.call_at(clock.now() + period, fire)

    clock.call_at(clock.now() + period, fire)
