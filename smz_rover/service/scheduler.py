"""The tick scheduler: a pose-synchronised fixed-rate schedule with a phase lock.

The loop keeps a fixed schedule of tick instants b_k = b_0 + k T. Tick k runs at
the first complete pose (LOCAL_POSITION_NED + ATTITUDE of one instant: within half
a pose period of each other) that arrives in [b_k - T/4, b_k + T/4], or at
b_k + T/4 without one (then the failsafes decide). A slow phase lock (gain 0.1)
keeps the schedule just behind the autopilot's pose stream, so the setpoint leaves
a fraction of a millisecond after the pose it uses, without drift and without
bunching: a late tick is counted, run once, and the schedule moves on.

The pose may be asked for at a whole multiple m of the tick rate (so that it stays
fresh through a ground station's stream reset during a transfer: service/streams.py).
The phase error is then taken modulo the pose period T/m: every pose says the same
thing about the phase, and the schedule locks onto one pose in m, the others falling
between the ticks' windows (T/4 from the nearest edge, as with m = 1).
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from smz_rover.service.clock import Clock, Timer
from smz_rover.service.reports import Counters

PHASE_GAIN = 0.1


@dataclass
class LoopStats:
    """Timing of the loop, for benchmarks: tick intervals and pose-to-setpoint latency."""

    intervals_s: deque[float] = field(default_factory=lambda: deque(maxlen=20000))
    latency_s: deque[float] = field(default_factory=lambda: deque(maxlen=20000))


def pose_multiple(pose_rate_hz: float, tick_rate_hz: float) -> int:
    """m when the pose comes at a whole multiple m of the tick rate, else 1."""
    ratio = pose_rate_hz / tick_rate_hz
    m = round(ratio)
    return m if m >= 1 and abs(ratio - m) < 1e-6 else 1


class TickScheduler:
    """When ticks run. ``on_tick(now)`` runs each one; ``pose_rate_hz()`` is the rate
    the pose is asked for (what ``pose_multiple`` reads); late ticks are counted in
    ``counters`` and logged (rate-limited)."""

    def __init__(
        self,
        period_s: float,
        on_tick: Callable[[float], None],
        pose_rate_hz: Callable[[], float],
        log: logging.Logger,
        counters: Counters,
    ) -> None:
        self.period = period_s
        self._on_tick = on_tick
        self._pose_rate_hz = pose_rate_hz
        self.log = log
        self.clock: Clock | None = None
        self.stats = LoopStats()
        self.counters = counters  # late_ticks and deadline_ticks are counted there
        self.next_tick: float | None = None
        self._deadline: Timer | None = None
        self._last_tick_t: float | None = None
        self._new_position = False
        self._new_attitude = False
        self._position_t = self._attitude_t = -math.inf
        self._complete_perf: float | None = None
        self._complete_t: float | None = None
        self.stopping = False  # set at shutdown: no tick may run after the final stop

    def start(self, clock: Clock, t: float) -> None:
        """The first tick instant is ``t``, on ``clock``."""
        self.clock = clock
        self.next_tick = t
        self._arm_deadline()

    def stop(self) -> None:
        self.stopping = True
        if self._deadline is not None:
            self._deadline.cancel()

    def _arm_deadline(self) -> None:
        if self._deadline is not None:
            self._deadline.cancel()
        assert self.next_tick is not None and self.clock is not None
        self._deadline = self.clock.call_at(self.next_tick + self.period / 4, self._on_deadline)

    def pose_arrived(self, now: float, *, position: bool = False, attitude: bool = False) -> None:
        """A new position and/or attitude at ``now``: a complete pose may run the tick.

        The two halves of a complete pose are of one instant: within half a pose period
        of each other. A half older than that is the previous pose's, left over (an
        attitude that came after the tick its position ran), and is dropped: paired with
        the next position it would run every tick on an attitude a pose period old.
        """
        if position:
            self._new_position, self._position_t = True, now
        if attitude:
            self._new_attitude, self._attitude_t = True, now
        if self._new_position and self._new_attitude:
            gap = self._position_t - self._attitude_t
            if abs(gap) > self.pose_period() / 2:
                if gap > 0:
                    self._new_attitude = False
                else:
                    self._new_position = False
        if self._new_position and self._new_attitude:
            self._complete_t = now
            self._complete_perf = time.perf_counter()
            self._lock_phase(now)
            if self._between_windows(now) and self.pose_period() < self.period:
                # One of the m - 1 poses between the ticks: it moved the phase lock, but
                # the tick takes the next complete pose, both halves of it anew (not a
                # new position with this attitude, a pose period old).
                self._new_position = self._new_attitude = False
                self._complete_t = self._complete_perf = None
        self.maybe_tick()

    def _between_windows(self, now: float) -> bool:
        return self.next_tick is not None and now < self.next_tick - self.period / 4

    def pose_period(self) -> float:
        """The period the phase error is taken modulo: the pose's, T / m."""
        return self.period / pose_multiple(self._pose_rate_hz(), 1.0 / self.period)

    def _lock_phase(self, pose_t: float) -> None:
        """Move the schedule a little towards the pose stream, from any phase.

        The error is taken against the nearest pose-period instant of the schedule, so
        a schedule that starts half a period off still converges (5 % of a period per
        pose at most), and the transport's jitter is filtered by the small gain.
        """
        if self.next_tick is None:
            return
        unit = self.pose_period()
        error = pose_t - self.next_tick
        error -= unit * round(error / unit)
        step = max(-self.period / 20, min(self.period / 20, PHASE_GAIN * error))
        if step:
            self.next_tick += step
            self._arm_deadline()

    def _on_deadline(self) -> None:
        if self.stopping:
            return
        self.counters.deadline_ticks += 1
        self._run_tick(deadline=True)

    def maybe_tick(self) -> None:
        """Run the tick if a complete pose is in and its window is open."""
        if self.stopping or self.next_tick is None or self._complete_t is None:
            return
        assert self.clock is not None
        now = self.clock.now()
        if now >= self.next_tick - self.period / 4:
            self._run_tick(deadline=False)

    def _run_tick(self, *, deadline: bool) -> None:
        assert self.next_tick is not None and self.clock is not None
        now = self.clock.now()
        nominal = self.next_tick
        late = now > nominal + self.period
        if late:
            self.counters.late_ticks += 1
            n = self.counters.late_ticks
            if n in (1, 10, 100) or n % 1000 == 0:
                self.log.warning("late tick (%.1f ms); %d so far", (now - nominal) * 1e3, n)
            nominal = now  # never bunch: restart the schedule from now
        if self._last_tick_t is not None:
            self.stats.intervals_s.append(now - self._last_tick_t)
        self._last_tick_t = now
        self.next_tick = nominal + self.period
        self._arm_deadline()
        pose_perf = self._complete_perf if not deadline else None
        self._new_position = self._new_attitude = False
        self._complete_t = None
        self._complete_perf = None
        self._on_tick(now)
        if pose_perf is not None:
            self.stats.latency_s.append(time.perf_counter() - pose_perf)
