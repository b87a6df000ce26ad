"""The link latency: TIMESYNC round trips to the autopilot, and r_S grown for it (no I/O).

What the service receives is at most one round trip older than its arrival, so the
freshness checks add the measured latency (a stream delayed by 200 ms arrives at its
full rate and would otherwise look fresh however stale it is). The latency is the
minimum of the last few round trips: scheduling jitter cannot inflate a minimum, and
a lasting delay shows within a few seconds.

r_S = Y_max + B_S + u_d T_lag budgets ``guidance.link_latency_s`` of link latency
(SPEC 4.5); beyond the budget, r_S grows with the excess (``on_round_trip``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import replace

from smz_rover.config import Config
from smz_rover.core.design import DesignReport, latency_growth
from smz_rover.core.params import GuidanceParams

RTT_SAMPLES = 3
FORGET_S = 10.0  # a request unanswered for this long is forgotten


class LatencyMonitor:
    """TIMESYNC requests and replies, the measured latency, and the guidance parameters
    (r_S, the lag) and sensor reach that go with it.

    ``on_event(text, warning)`` is told when the latency crosses the budget either way.
    """

    def __init__(
        self,
        cfg: Config,
        design: DesignReport,
        params: GuidanceParams,
        on_event: Callable[[str, bool], None],
        log_info: Callable[..., None],
    ) -> None:
        self.cfg = cfg
        self.design = design
        self.params = params  # r_S and the lag, grown with the measured latency
        self._on_event = on_event
        self._log_info = log_info
        self.link_latency_s = 0.0
        self.rtts: deque[float] = deque(maxlen=RTT_SAMPLES)
        self._sent: dict[int, float] = {}  # our request's ts1 (ns) -> sent at
        self.over_budget = False
        self.blind_ahead = cfg.sensors.blind_ahead(design.sensor_range_needed_m)

    @property
    def sensors_reach(self) -> bool:
        """The sensors see 2 r_S of the (possibly grown) circle ahead."""
        return not self.blind_ahead

    def request(self, now: float) -> int:
        """A new TIMESYNC request's ts1 (ns), remembered until its reply."""
        ts1 = max(int(now * 1e9), 1)
        for old in [t for t, at in self._sent.items() if now - at > FORGET_S]:
            del self._sent[old]  # never answered
        self._sent[ts1] = now
        return ts1

    def on_reply(self, ts1: int, now: float) -> bool:
        """A TIMESYNC reply (tc1 != 0): True if it answered a request of ours."""
        sent = self._sent.pop(ts1, None)
        if sent is None:
            return False  # someone else's
        self.on_round_trip(max(now - sent, 0.0))
        return True

    def on_round_trip(self, rtt: float) -> None:
        self.rtts.append(rtt)
        self.link_latency_s = min(self.rtts)
        budget = self.cfg.guidance.link_latency_s
        over = self.link_latency_s > budget
        # r_S = Y_max + B_S + u_d T_lag budgets `budget` of link latency (SPEC 4.5). More
        # latency is more distance driven on old data: grow r_S by u_d x the excess, in
        # 10 ms steps (no chatter), so the clearance certificate holds for the link we
        # have; passages narrower than the new 2 r_S then stop the rover, as they should.
        r_s, lag_s = latency_growth(
            self.design.r_s_m,
            self.cfg.lag_s,
            self.cfg.guidance.cruise_speed_m_s,
            self.link_latency_s,
            budget,
        )
        if r_s != self.params.r_s_m:
            # The SMZ state carries over: C_OA, side and winding do not depend on r_S.
            # The safety filter's dead time grows by the same excess (core.safety).
            limits = replace(self.params.limits, lag_s=lag_s)
            self.params = replace(self.params, r_s_m=r_s, limits=limits)
            # The sensors must now see 2 r_S of the grown circle ahead, or the rover stops.
            self.blind_ahead = self.cfg.sensors.blind_ahead(2.0 * r_s)
            self._log_info(
                "r_S = %.3f m for a measured link latency of %.0f ms",
                r_s,
                self.link_latency_s * 1e3,
            )
        if over != self.over_budget:
            self.over_budget = over
            if over:
                ms, budget_ms = self.link_latency_s * 1e3, budget * 1e3
                # (STATUSTEXT carries 50 characters: the short form goes out.)
                text = f"link latency {ms:.0f} ms > budget {budget_ms:.0f}: r_S {r_s:.2f} m"
                self._on_event(text, True)
            else:
                self._on_event("link latency back within r_S's budget", False)
