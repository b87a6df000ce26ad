"""The fleet's channel: each publisher hears the other rovers' states, not its own;
bad states are counted, not used; an injected delay holds samples in service time."""

from __future__ import annotations

import itertools
import json
import queue
import time
from typing import Any

from smz_rover.config import FleetConfig, TelemetryConfig
from smz_rover.telemetry import keys
from smz_rover.telemetry.publisher import TelemetryPublisher

FLEET = FleetConfig(enabled=True)


def _state(t: float, north: float = 0.0) -> dict[str, Any]:
    return {
        "t": t,
        "north": north,
        "east": 1.0,
        "stamp": 1000.0 + t,
        "footprint_m": 0.3,
        "v_ne": [1.0, 0.0],
        "origin": None,
    }


def test_hears_the_others_not_itself_and_counts_bad_states(
    endpoint: str, open_session: Any
) -> None:
    a = TelemetryPublisher(TelemetryConfig(listen=[endpoint], rate_hz=50), "a", fleet=FLEET)
    b = TelemetryPublisher(TelemetryConfig(connect=[endpoint], rate_hz=50), "b")
    assert a.start() and b.start()
    raw = open_session(connect=[endpoint])
    try:
        deadline, t = time.monotonic() + 10.0, 0.0
        while not any(n["vehicle_id"] == "b" for n in a.neighbours()):
            assert time.monotonic() < deadline, "a never heard b"
            t += 0.02
            a.offer_state(_state(t, north=-5.0))
            b.offer_state(_state(t, north=5.0))
            time.sleep(0.01)  # pacing the fake ticks, not synchronisation
        heard = {n["vehicle_id"]: n for n in a.neighbours()}
        assert set(heard) == {"b"}  # its own states come back on smz/*: excluded
        assert heard["b"]["north"] == 5.0 and heard["b"]["footprint_m"] == 0.3
        bad_before = a.fleet_stats["bad"]
        for payload in (
            b"not json",
            json.dumps({**_state(1.0), "north": None}).encode(),
            json.dumps({**_state(1.0), "footprint_m": -1.0}).encode(),
            json.dumps({**_state(1.0), "v_ne": [1.0]}).encode(),
            json.dumps([1, 2, 3]).encode(),
        ):
            raw.put("smz/intruder/telemetry/state", payload)
        deadline = time.monotonic() + 10.0
        while a.fleet_stats["bad"] < bad_before + 5:
            assert time.monotonic() < deadline, dict(a.fleet_stats)
            time.sleep(0.01)
        assert "intruder" not in {n["vehicle_id"] for n in a.neighbours()}
        status = a.status()["fleet"]
        assert status["heard"] == ["b"] and status["counters"]["bad"] >= 5
    finally:
        a.close()
        b.close()


def test_injected_delay_holds_each_sample_in_service_time(endpoint: str, open_session: Any) -> None:
    sub = open_session(listen=[endpoint])
    got: queue.Queue[dict[str, Any]] = queue.Queue()
    offered = [0.0]

    def on_sample(sample: Any) -> None:
        message = json.loads(sample.payload.to_bytes())
        got.put({"t": message["t"], "offered": offered[0]})

    sub.declare_subscriber(f"smz/late/{keys.STATE}", on_sample)
    delay = 0.5
    pub = TelemetryPublisher(
        TelemetryConfig(connect=[endpoint], rate_hz=10, inject_delay_s=delay), "late"
    )
    assert pub.start()
    received: list[dict[str, Any]] = []
    try:
        t, deadline = 0.0, time.monotonic() + 20.0
        while len(received) < 10:
            assert time.monotonic() < deadline, received
            t += 0.05  # 20 Hz ticks of service time
            offered[0] = t
            pub.offer_state(_state(t))
            time.sleep(0.005)  # pacing the fake ticks, not synchronisation
            while not got.empty():
                received.append(got.get())
    finally:
        pub.close()
    for r in received:
        # Released only once the service's clock passed the sample's time + delay.
        assert r["t"] + delay <= r["offered"] + 1e-9, r
    spacing = [b["t"] - a["t"] for a, b in itertools.pairwise(received)]
    # 10 Hz of service time (a sample zenoh dropped under load would leave a 0.2 gap).
    assert all(abs(s / 0.1 - round(s / 0.1)) < 1e-4 and s > 0.05 for s in spacing), spacing
    assert sum(abs(s - 0.1) < 1e-6 for s in spacing) >= len(spacing) - 1, spacing
