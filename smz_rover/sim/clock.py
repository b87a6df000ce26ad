"""Drivers of simulated time: real time (optionally sped up) and lockstep.

Both step an ``Autopilot`` at its fixed physics step and hand every message it
produces to ``flush`` at once, in order. They differ only in when the next step may
run:

- ``run_realtime``: sim time follows the event loop's monotonic clock times
  ``speedup``. Steps that fall behind are run back to back (physics is never
  skipped or stretched), and received messages apply between batches.
- ``run_lockstep``: the simulator is the master of time. At every multiple of the
  controller's period T, after that instant's messages, it sends TIMESYNC
  (tc1 = 0, ts1 = sim time in ns) and waits for a TIMESYNC whose ts1 echoes it
  (from anyone; tc1 != 0, the standard reply). Whatever arrives before the reply
  (setpoints) applies at that instant. No reply within ``grace_s`` of wall time:
  a warning, and time moves on. The physics step is T / ceil(T / 5 ms), so every
  tick falls exactly on a step.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Awaitable, Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from smz_rover.sim.autopilot import PHYSICS_DT_S, Autopilot, Outgoing

Flush = Callable[[list[Outgoing]], None]
MAVLinkMessage = Any

log = logging.getLogger(__name__)

_MAX_BATCH = 2000  # steps run before yielding to the event loop when behind
_PEER_HEARTBEAT_S = 0.5


def lockstep_physics_dt(period_s: float, max_dt: float = PHYSICS_DT_S) -> float:
    """The largest step <= max_dt that divides the lockstep period exactly."""
    return period_s / math.ceil(period_s / max_dt - 1e-9)


def _done(ap: Autopilot, stop: asyncio.Event, duration_s: float | None) -> bool:
    return stop.is_set() or (duration_s is not None and ap.now >= duration_s - 1e-9)


async def run_realtime(
    ap: Autopilot,
    flush: Flush,
    *,
    speedup: float = 1.0,
    stop: asyncio.Event,
    duration_s: float | None = None,
) -> None:
    """Step ``ap`` against the monotonic clock, ``speedup`` times faster than real time."""
    if not speedup > 0.0:
        raise ValueError(f"speedup must be > 0, not {speedup}")
    loop = asyncio.get_running_loop()
    ap.start()
    flush(ap.drain())
    t0 = loop.time() - ap.now / speedup
    ap.wall_started = time.monotonic()
    dt = ap.dt
    while not _done(ap, stop, duration_s):
        target = (loop.time() - t0) * speedup
        n = 0
        while ap.now + dt <= target + 1e-12 and n < _MAX_BATCH:
            ap.step()
            flush(ap.drain())
            n += 1
            if _done(ap, stop, duration_s):
                return
        delay = t0 + (ap.now + dt) / speedup - loop.time()
        await asyncio.sleep(max(delay, 0.0))


async def run_lockstep(
    ap: Autopilot,
    flush: Flush,
    *,
    period_s: float,
    stop: asyncio.Event,
    duration_s: float | None = None,
    grace_s: float = 2.0,
    startup_timeout_s: float = 30.0,
    barrier: Callable[[float], Awaitable[None]] | None = None,
) -> None:
    """Run ``ap`` in lockstep with a controller ticking every ``period_s`` (see module doc).

    ``ap.dt`` must divide ``period_s`` (use ``lockstep_physics_dt``). Before the first
    tick the simulator waits up to ``startup_timeout_s`` for any message from a peer,
    re-sending its HEARTBEAT meanwhile so a listening (udpin) peer learns where it is.
    ``barrier(t)``, when given, is awaited once the controller's tick at ``t`` is done
    (its reply is in) and before the physics moves on: several simulators sharing one
    barrier share one clock (the fleet runner).
    """
    steps_per_tick = round(period_s / ap.dt)
    if steps_per_tick < 1 or abs(steps_per_tick * ap.dt - period_s) > 1e-9:
        raise ValueError(f"physics step {ap.dt} does not divide the lockstep period {period_s}")
    loop = asyncio.get_running_loop()
    ap.start()
    flush(ap.drain())
    await _wait_for_peer(ap, flush, stop, startup_timeout_s)

    pending = -1
    waiter: asyncio.Future[bool] | None = None

    def on_reply(ts1: int, _msg: MAVLinkMessage) -> None:
        if ts1 == pending and waiter is not None and not waiter.done():
            waiter.set_result(True)

    def on_timeout(fut: asyncio.Future[bool]) -> None:
        if not fut.done():
            fut.set_result(False)

    ap.on_timesync_reply = on_reply
    ap.wall_started = time.monotonic()
    misses = 0
    tail = ap.drain()
    try:
        while not stop.is_set():
            pending = round(ap.now * 1e9)
            waiter = loop.create_future()
            # A plain timer instead of wait_for: this runs thousands of times a second.
            timer = loop.call_later(grace_s, on_timeout, waiter)
            # The request rides with the messages of its instant: one write, one wake-up.
            tail.append((ap.component_id, mavlink.MAVLink_timesync_message(0, pending)))
            flush(tail)
            replied = await waiter
            timer.cancel()
            if not replied:
                misses += 1
                log.warning(
                    "lockstep: no TIMESYNC reply at t=%.3f s within %.1f s, continuing (%d missed)",
                    ap.now, grace_s, misses,
                )  # fmt: skip
            if barrier is not None:
                await barrier(ap.now)
            if _done(ap, stop, duration_s):
                return
            # Each step's messages go out at once, so the controller decodes them while
            # we compute the rest of the tick; the last step's ride with the TIMESYNC.
            for _ in range(steps_per_tick - 1):
                ap.step()
                flush(ap.drain())
            ap.step()
            tail = ap.drain()
    finally:
        ap.on_timesync_reply = None


async def _wait_for_peer(
    ap: Autopilot, flush: Flush, stop: asyncio.Event, timeout_s: float
) -> None:
    """Until the first message from a peer (or the stop), the HEARTBEAT re-sent every
    ``_PEER_HEARTBEAT_S``. The peer's message wakes it at once, so that time starts as
    soon as the peer is there, not at the next re-send; and a HEARTBEAT goes to the peer
    then, before time starts: the first was sent before the peer's address was known,
    and the next would come a simulated second later, the mission with it."""
    deadline = time.monotonic() + timeout_s
    heard = asyncio.Event()
    ap.on_peer = heard.set
    try:
        while not ap.peer_seen and not stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0.0:
                log.warning("lockstep: no peer heard within %.1f s; starting anyway", timeout_s)
                return
            waits = {asyncio.ensure_future(heard.wait()), asyncio.ensure_future(stop.wait())}
            done, pending = await asyncio.wait(
                waits, timeout=min(_PEER_HEARTBEAT_S, left), return_when=asyncio.FIRST_COMPLETED
            )
            for task in pending:
                task.cancel()
            if not done:  # the period: the re-send
                flush([(ap.component_id, ap.messages.heartbeat())])
    finally:
        ap.on_peer = None
    if ap.peer_seen:  # heard (also before the wait began): a HEARTBEAT to it now
        flush([(ap.component_id, ap.messages.heartbeat())])
