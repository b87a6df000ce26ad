"""Synthetic telemetry: a rover driving past an obstacle, lap after lap.

Feeds a TelemetryPublisher exactly as the service does, so the tests, the browser
test and a demo dashboard run without MAVLink or the guidance. Also a tiny CLI:
``python -m smz_rover.telemetry.fake --vehicle-id r1 --connect tcp/127.0.0.1:7447``.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from smz_rover import __version__
from smz_rover.config import TelemetryConfig
from smz_rover.telemetry.publisher import TelemetryPublisher

WHEEL_RADIUS_M = 0.1
HALF_TRACK_M = 0.25
BUMP_HALF_WIDTH_M = 4.0  # avoiding while within this of the obstacle (along the path)
BUMP_HEIGHT_M = 2.0
OBSTACLE_RADIUS_M = 0.5
SENSOR_RANGE_M = 8.0


class FakeServiceDriver:
    """Straight open path due east; the rover swerves north around one obstacle."""

    def __init__(
        self,
        publisher: TelemetryPublisher,
        *,
        north_offset: float = 0.0,
        speed: float = 2.0,
        length: float = 24.0,
        obstacle_east: float = 8.0,
        w_max: float = 10.0 * math.pi,
    ) -> None:
        self.pub = publisher
        self.north0 = north_offset
        self.speed = speed
        self.length = length
        self.obstacle_ne = (north_offset, obstacle_east)
        self.w_max = w_max
        self.path_ne = [(north_offset, 0.0), (north_offset, length)]
        self.ticks = 0
        self.rate_hz = 20.0  # as run() is told
        self._prev: tuple[float, float] | None = None  # (t, heading rad)
        self._avoiding = False
        self._lap = -1.0
        publisher.set_status_provider(self.status)

    def status(self) -> dict[str, Any]:
        """The shape of ``Service.status()`` (docs/telemetry.md), with made-up values."""
        return {
            "version": __version__,
            "vehicle_id": self.pub.vehicle_id,
            "decision": "drive",
            "reason": "",
            "mode": "GUIDED",
            "armed": True,
            "link_up": True,
            "endpoint": "fake",
            "rate_hz": self.rate_hz,
            "r_s_m": 1.6,
            "y_max_m": BUMP_HEIGHT_M,
            "cruise_speed_m_s": self.speed,
            "path_m": self.length,
            "reached": False,
            "link_latency_ms": 0.0,
            "fleet_in_view": None,
            "fleet_counters": None,
            "measured_rates_hz": {},
            "counters": {
                "ticks": self.ticks,
                "late_ticks": 0,
                "deadline_ticks": 0,
                "setpoints": self.ticks,
                "stops": 0,
                "clipped_setpoints": 0,
                "guidance_faults": 0,
                "ignored": {},
                "range_dropped": {},
                "pose_dropped": {},
                "rx_bad": {},
                "tx_dropped": 0,
                "reconnects": 0,
            },
        }

    def _lateral(self, d: float) -> tuple[float, float]:
        """Offset north of the path and its slope d(north)/d(east) at d = east - obstacle."""
        if abs(d) >= BUMP_HALF_WIDTH_M:
            return 0.0, 0.0
        k = math.pi / BUMP_HALF_WIDTH_M
        return 0.5 * BUMP_HEIGHT_M * (1 + math.cos(k * d)), -0.5 * BUMP_HEIGHT_M * k * math.sin(
            k * d
        )

    def tick(self, t: float) -> dict[str, Any]:
        """One guidance tick at service time t: offer state and ranges, emit events."""
        self.ticks += 1
        lap, along = divmod(self.speed * t, self.length)
        if lap != self._lap:
            if self._lap >= 0:
                self.pub.event("end", "stop: end of path", lap=int(self._lap))
            self._lap = lap
            self.pub.publish_path(self.path_ne, closed=False)
            self.pub.event("engage", "driving")
            self._prev = None
        d = along - self.obstacle_ne[1]
        lat, slope = self._lateral(d)
        north, east = self.north0 + lat, along
        heading = math.atan2(1.0, slope)  # compass: clockwise from north
        r = 0.0
        if self._prev is not None and t > self._prev[0]:
            r = (heading - self._prev[1]) / (t - self._prev[0])
        self._prev = (t, heading)
        avoiding = abs(d) < BUMP_HALF_WIDTH_M
        c_oa = list(self.obstacle_ne) if avoiding else None
        if avoiding != self._avoiding:
            self._avoiding = avoiding
            if avoiding:
                self.pub.event("avoid_on", "SMZ engaged", c_oa_ne=c_oa, side=1)
            else:
                self.pub.event("avoid_off", "SMZ released; back on the path")
        u = self.speed
        state: dict[str, Any] = {
            "t": t,
            "north": north,
            "east": east,
            "heading_deg": math.degrees(heading),
            "u": u,
            "r": r,
            "w_left": (u + r * HALF_TRACK_M) / WHEEL_RADIUS_M,
            "w_right": (u - r * HALF_TRACK_M) / WHEEL_RADIUS_M,
            "w_max": self.w_max,
            "mode": "GUIDED",
            "armed": True,
            "engaged": True,
            "avoiding": avoiding,
            "target": "avoid" if avoiding else "path",
            "target_ne": [north + 1.0 * slope, east + 1.0] if avoiding else [self.north0, east + 1],
            "c_oa_ne": c_oa,
            "side": 1 if avoiding else 0,
            "r_s": 1.6,
            "s": along,
            "cross_track_m": lat,
            "link": "up",
            "failsafe": None,
        }
        self.pub.offer_state(state)
        self.pub.offer_ranges(self._ranges(north, east))
        return state

    def _ranges(self, north: float, east: float) -> list[tuple[float, float]]:
        on, oe = self.obstacle_ne
        dist = math.hypot(on - north, oe - east)
        if dist > SENSOR_RANGE_M:
            return []
        facing = math.atan2(north - on, east - oe)  # the side of the obstacle we see
        return [
            (
                on + OBSTACLE_RADIUS_M * math.sin(facing + a),
                oe + OBSTACLE_RADIUS_M * math.cos(facing + a),
            )
            for a in (math.radians(x) for x in range(-80, 81, 10))
        ]

    def run(self, rate_hz: float, stop: threading.Event) -> None:
        """Tick at rate_hz until stop is set (stop.wait paces the loop)."""
        self.rate_hz = rate_hz
        t0 = time.monotonic()
        while not stop.is_set():
            self.tick(time.monotonic() - t0)
            stop.wait(1.0 / rate_hz)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="publish synthetic smz-rover telemetry")
    ap.add_argument("--vehicle-id", default="rover1")
    ap.add_argument("--mode", choices=["peer", "client"], default="peer")
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--scouting", action="store_true")
    ap.add_argument("--rate-hz", type=float, default=20.0, help="guidance tick rate")
    ap.add_argument("--telemetry-rate-hz", type=float, default=10.0)
    ap.add_argument("--north-offset", type=float, default=0.0)
    ap.add_argument("--speed", type=float, default=2.0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    cfg = TelemetryConfig(
        enabled=True,
        rate_hz=args.telemetry_rate_hz,
        mode=args.mode,
        connect=args.connect,
        listen=args.listen,
        scouting=args.scouting,
    )
    pub = TelemetryPublisher(cfg, args.vehicle_id)
    if not pub.start():
        return 1
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    driver = FakeServiceDriver(pub, north_offset=args.north_offset, speed=args.speed)
    print("ready", flush=True)  # tests wait for this line
    try:
        driver.run(args.rate_hz, stop)
    except KeyboardInterrupt:
        pass
    finally:
        pub.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
