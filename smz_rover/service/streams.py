"""The streams the service asks the autopilot for, and whether they arrive (no I/O).

ArduPilot does not keep a rate once asked (docs/service.md, "Streams"): a ground station
on the same channel resets every stream group with REQUEST_DATA_STREAM, undoing
SET_MESSAGE_INTERVAL (``GCS_Param.cpp`` ``handle_request_data_stream``; MAVProxy sends
one every 15 s), a parameter or mission transfer on the channel slows every stream 4x
(``GCS_Common.cpp`` ``get_reschedule_interval_ms``), and an interval faster than
0.8 x SCHED_LOOP_RATE is DENIED (``set_message_interval``). So every stream is watched:
the rate over the last window is compared with what was asked, and one arriving at
less than 80 % of it is asked for again, at most once a second (the same interval
asked again moves nothing in ArduPilot, so a 4x slowdown costs a request a second and
no phase). The first shortfall of an episode is logged; the episode ends when the
rate is back. A DENIED rate is halved and asked again (up to 4 times, not below
1 Hz), so the service settles on a rate the autopilot takes; what arrives is measured
against that. Other refusals leave the stream as it is.

A stream with a freshness timeout (pose, rangefinders) is also watched for gaps: when
nothing has come for 1.25 x the slowest period the autopilot sends it at unasked (4x
its asked period, the transfer slowdown), it is asked for again at once, once per gap.
That is what a ground station's reset during a transfer looks like (MAVProxy's
start-up: REQUEST_DATA_STREAM at 4 Hz, slowed to 1 Hz by the parameter download), and
the windowed rate above would take up to a second to answer it. The worst pose age is
then the gap (1.25 x 4 periods) plus one slowed period after the request (ArduPilot
starts a new interval's clock at the request, ``set_ap_message_interval``), so a timed
stream is asked for at no less than 4 x 2.25 / (0.8 x timeout) (``ask_rate``), in a
whole multiple of the rate wanted: 37.5 Hz for a 0.3 s pose timeout, so 40 Hz for a
20 Hz guidance, Rover's ceiling; 20 % of the timeout is left for the link and the
check's own period (``CHECK_PERIOD_S``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

SLOWDOWN = 4.0  # GCS_Common.cpp get_reschedule_interval_ms, per transfer in progress
LOW_FRACTION = 0.8  # a rate below 80 % of the asked one is asked for again
REASK_S = 1.0  # at most one request per stream per second
WINDOW_S = 0.5  # the rate is measured over this sliding window (at least 3 periods)
ACK_TIMEOUT_S = 2.0  # an unanswered request is forgotten (a lost ACK)
MAX_DENIED = 4  # halvings of a DENIED rate before the stream is left as it is
GAP_FACTOR = 1.25  # a gap this many slowed periods long is a reset: ask again at once
CHECK_PERIOD_S = 0.02  # how often the service runs ``check`` (the gap's resolution)


def ask_rate(wanted_hz: float, timeout_s: float | None, ceiling_hz: float) -> float:
    """The rate to ask for: ``wanted_hz``, raised so that a reset during a transfer
    (a gap of ``GAP_FACTOR`` slowed periods, then one slowed period after the new
    request) still beats ``timeout_s`` with 20 % to spare, capped at the ceiling."""
    rate = wanted_hz
    if timeout_s is not None and timeout_s > 0.0:
        need = min_timed_rate(timeout_s)
        if rate < need:
            # A whole multiple of what is wanted: the guidance ticks are phase-locked to
            # the pose, and a pose at 1.9x the tick rate would make them wander.
            rate = wanted_hz * math.ceil(need / wanted_hz - 1e-9)
    return min(rate, ceiling_hz)


def min_timed_rate(timeout_s: float) -> float:
    """The slowest rate at which a stream with this freshness timeout survives a
    ground station's reset during a transfer (see the module docstring)."""
    return SLOWDOWN * (1.0 + GAP_FACTOR) / (0.8 * timeout_s)


def interval_us(rate_hz: float) -> float:
    """SET_MESSAGE_INTERVAL's param2 for a rate, in whole microseconds; ArduPilot
    truncates it to whole milliseconds (``set_message_interval``), so it is rounded
    down to a whole millisecond here: the rate asked is never below the one wanted."""
    return float(math.floor(1e3 / rate_hz) * 1000)


@dataclass
class Stream:
    msg_id: int
    rate_hz: float  # what is asked for (lowered once after a DENIED)
    timed: bool = False  # has a freshness timeout: watched for gaps too
    accepted: bool = False  # the last request was ACCEPTED
    denied: int = 0  # DENIED answers so far
    given_up: bool = False  # refused twice: no more requests
    asked_t: float = -math.inf
    low: bool = False  # in a low-rate episode
    seen: bool = False  # arrived at all since the session began
    first_t: float = math.inf  # its first arrival since then
    last_t: float = -math.inf  # its latest arrival
    arrivals: deque[float] = field(default_factory=lambda: deque(maxlen=4096))

    @property
    def name(self) -> str:
        return str(mavlink.mavlink_map[self.msg_id].msgname)


class StreamMonitor:
    """Requests, answers and arrival rates of the service's streams."""

    def __init__(
        self,
        ceiling_hz: float,
        send_request: Callable[[int, float], None],
        log: Callable[[str], None],
    ) -> None:
        self.ceiling_hz = ceiling_hz
        self._send = send_request  # (message id, interval us)
        self._log = log
        self.streams: dict[int, Stream] = {}
        self._pending: deque[tuple[int, float]] = deque()  # (msg id, sent at), FIFO
        self.reasks = 0  # requests sent again because the rate fell short
        self.denied = 0

    def want(self, msg_id: int, rate_hz: float, *, timed: bool = False) -> None:
        self.streams[msg_id] = Stream(msg_id, min(rate_hz, self.ceiling_hz), timed)

    def request_all(self, now: float) -> None:
        """A new session (link up, autopilot restarted): ask for everything afresh."""
        self._pending.clear()
        for s in self.streams.values():
            s.accepted, s.denied, s.given_up, s.low, s.seen = False, 0, False, False, False
            s.arrivals.clear()
            self._request(s, now)

    def _request(self, s: Stream, now: float) -> None:
        s.asked_t = now
        self._pending.append((s.msg_id, now))
        self._send(s.msg_id, interval_us(s.rate_hz))

    def arrived(self, msg_id: int, now: float) -> None:
        s = self.streams.get(msg_id)
        if s is not None:
            s.arrivals.append(now)
            s.last_t = now
            if not s.seen:
                s.seen, s.first_t = True, now

    def on_ack(self, result: int, now: float) -> None:
        """A COMMAND_ACK for SET_MESSAGE_INTERVAL, ours: answers the oldest request
        (the ACK does not say which message; ArduPilot answers in order)."""
        while self._pending and now - self._pending[0][1] > ACK_TIMEOUT_S:
            self._pending.popleft()
        if not self._pending:
            return
        msg_id, _ = self._pending.popleft()
        s = self.streams.get(msg_id)
        if s is None:
            return
        if result == mavlink.MAV_RESULT_ACCEPTED:
            s.accepted = True
            return
        s.accepted = False
        if result == mavlink.MAV_RESULT_DENIED:
            self.denied += 1
            s.denied += 1
            if s.denied <= MAX_DENIED and s.rate_hz / 2.0 >= 1.0:
                # Faster than this autopilot takes (its SCHED_LOOP_RATE is lower than
                # autopilot.loop_rate_hz says): half the rate, until it is accepted.
                s.rate_hz /= 2.0
                self._log(f"{s.name}: rate refused (DENIED); asking for {s.rate_hz:g} Hz instead")
                self._request(s, now)
                return
        s.given_up = True
        self._log(f"{s.name}: rate refused (result {result}); using what arrives")

    @staticmethod
    def _gap(s: Stream, now: float) -> bool:
        return now - s.last_t > GAP_FACTOR * SLOWDOWN / s.rate_hz

    @staticmethod
    def _window(s: Stream) -> float:
        return max(WINDOW_S, 5.0 / s.rate_hz)

    def rate(self, s: Stream, now: float) -> float:
        """Arrivals per second over the last window."""
        window = self._window(s)
        while s.arrivals and s.arrivals[0] < now - window:
            s.arrivals.popleft()
        return len(s.arrivals) / window

    def check(self, now: float) -> None:
        """Ask again for every stream below 80 % of its rate (once a second at most)."""
        for s in self.streams.values():
            if s.given_up:
                continue
            if s.timed and s.seen and s.last_t > s.asked_t and self._gap(s, now):
                # Longer without it than even a transfer explains: a reset. Ask at once
                # (once per gap; the once-a-second rule below goes on from here).
                if not s.low:
                    s.low = True
                    self._log(
                        f"{s.name}: nothing for {now - s.last_t:.3f} s, asked for "
                        f"{s.rate_hz:g} Hz: asking again (a ground station's stream "
                        "request; see docs/service.md)"
                    )
                self.reasks += 1
                self._request(s, now)
                continue
            window = self._window(s)
            if now - s.asked_t < window + 1.0 / s.rate_hz:
                continue  # the last request has not had time to show
            if not s.seen:
                # Nothing yet (e.g. no EKF origin, no LOCAL_POSITION_NED before it, or
                # a lost request): ask again, quietly, once a second.
                if now - s.asked_t >= REASK_S:
                    self._request(s, now)
                continue
            if now - s.first_t < window:
                continue  # not a whole window of it yet
            got = self.rate(s, now)
            # One message either way is the window's edge, not a shortfall.
            if len(s.arrivals) + 1 >= LOW_FRACTION * s.rate_hz * window:
                if s.low:
                    s.low = False
                    self._log(f"{s.name}: back to {got:.1f} Hz")
                continue
            if not s.low:
                s.low = True
                self._log(
                    f"{s.name} arrives at {got:.1f} Hz, asked for {s.rate_hz:g} Hz: "
                    "asking again (a ground station's stream request or a transfer on "
                    "the channel; see docs/service.md)"
                )
            if now - s.asked_t >= REASK_S:
                self.reasks += 1
                self._request(s, now)

    def measured(self, now: float) -> dict[str, float]:
        return {s.name: round(self.rate(s, now), 2) for s in self.streams.values()}
