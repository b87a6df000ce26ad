"""TelemetryPublisher in-process: cheap offers, bounded events, failures never raise."""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from typing import Any

import zenoh

from smz_rover.config import TelemetryConfig
from smz_rover.telemetry import keys
from smz_rover.telemetry.fake import FakeServiceDriver
from smz_rover.telemetry.publisher import TelemetryPublisher
from smz_rover.telemetry.zconfig import zenoh_config


class LogWaiter(logging.Handler):
    """Sets an event when a record containing ``needle`` is logged."""

    def __init__(self, needle: str) -> None:
        super().__init__()
        self.needle, self.seen = needle, threading.Event()

    def emit(self, record: logging.LogRecord) -> None:
        if self.needle in record.getMessage():
            self.seen.set()


def test_zenoh_config_from_telemetry_config() -> None:
    cfg = TelemetryConfig(
        mode="client", connect=["tcp/127.0.0.1:7447"], listen=["tcp/127.0.0.1:0"], scouting=False
    )
    conf = zenoh_config(cfg)
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


def test_zenoh_config_file_replaces_the_rest(tmp_path: Any) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:9"] } }')
    conf = zenoh_config(TelemetryConfig(mode="peer", config_file=str(f)))
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9"]


def test_dumps_turns_non_finite_into_null() -> None:
    assert json.loads(keys.dumps({"a": float("inf"), "b": [1.0, float("nan")]})) == {
        "a": None,
        "b": [1.0, None],
    }


def test_start_fails_cleanly_without_router(endpoint: str, caplog: Any) -> None:
    # A client with nothing to connect to: start() says False, the service goes on.
    pub = TelemetryPublisher(TelemetryConfig(mode="client", connect=[endpoint]), "r1")
    with caplog.at_level(logging.ERROR, "smz_rover.telemetry"):
        assert pub.start() is False
    assert "zenoh did not start" in caplog.text
    pub.offer_state({"t": 0.0})
    pub.offer_ranges([(1.0, 2.0)])
    pub.publish_path([(0.0, 0.0), (0.0, 1.0)], closed=False)
    pub.event("engage", "x")
    pub.close()
    pub.close()


def test_bad_config_file_fails_cleanly(tmp_path: Any) -> None:
    cfg = TelemetryConfig(config_file=str(tmp_path / "missing.json5"))
    pub = TelemetryPublisher(cfg, "r1")
    assert pub.start() is False
    pub.close()


def test_event_queue_drops_oldest_and_counts() -> None:
    pub = TelemetryPublisher(TelemetryConfig(queue_size=4), "r1")  # not started: nothing drains
    for i in range(10):
        pub.event("tick", f"event {i}", i=i)
    assert pub.stats["dropped"] == 6
    assert [e["i"] for e in pub._events] == [6, 7, 8, 9]


def test_offers_never_publish_on_the_callers_thread(endpoint: str) -> None:
    """offer_state/offer_ranges only hand over a reference: every zenoh put happens on
    the publisher's own thread, never on the guidance tick's (how fast it is, is the
    telemetry benchmark's business)."""
    import threading

    pub = TelemetryPublisher(TelemetryConfig(listen=[endpoint], rate_hz=50), "r1")
    assert pub.start()
    threads: set[int] = set()
    published = threading.Event()
    try:
        for leaf, zpub in list(pub._publishers.items()):

            class Spy:
                def __init__(self, inner: Any) -> None:
                    self.inner = inner

                def put(self, payload: Any) -> None:
                    threads.add(threading.get_ident())
                    published.set()
                    self.inner.put(payload)

                def undeclare(self) -> None:
                    self.inner.undeclare()

            pub._publishers[leaf] = Spy(zpub)
        for i in range(200):
            pub.offer_state({"t": float(i), "north": 0.0})
            pub.offer_ranges([(1.0, 2.0)])
        assert published.wait(5.0)
        assert threading.get_ident() not in threads
    finally:
        pub.close()


def test_publishes_each_kind_in_process(endpoint: str, open_session: Any) -> None:
    sub_session = open_session(listen=[endpoint])
    got: queue.Queue[tuple[str, str, str]] = queue.Queue()

    def on_sample(s: Any) -> None:
        got.put((str(s.key_expr), str(s.encoding), s.payload.to_string()))

    sub_session.declare_subscriber("smz/r1/**", on_sample)
    pub = TelemetryPublisher(TelemetryConfig(connect=[endpoint], rate_hz=50), "r1")
    assert pub.start()
    driver = FakeServiceDriver(pub)
    want = {f"smz/r1/{leaf}" for leaf in (keys.STATE, keys.RANGES, keys.PATH, keys.EVENTS)}
    seen: dict[str, dict[str, Any]] = {}
    try:
        deadline, t = time.monotonic() + 10, 0.0
        while not want <= seen.keys():
            assert time.monotonic() < deadline, f"missing {want - seen.keys()}"
            t += 0.05
            driver.tick(t)  # a new state each time; the publisher samples them
            try:
                key, enc, payload = got.get(timeout=0.05)
            except queue.Empty:
                continue
            assert enc == "application/json"
            seen[key] = json.loads(payload)
    finally:
        pub.close()
    state = seen["smz/r1/telemetry/state"]
    assert set(state) == {*keys.STATE_FIELDS, "seq", "vehicle_id"}
    assert seen["smz/r1/path"]["points_ne"] == [[0.0, 0.0], [0.0, 24.0]]
    assert pub.stats["published"] >= 4 and pub.stats["errors"] == 0


def test_logs_when_the_router_goes_away(endpoint: str, open_session: Any) -> None:
    router = zenoh.open(zenoh_config(TelemetryConfig(listen=[endpoint])))
    log = logging.getLogger("smz_rover.telemetry.test_router")
    up, lost = LogWaiter("zenoh connected"), LogWaiter("lost its router")
    log.addHandler(up)
    log.addHandler(lost)
    log.setLevel(logging.INFO)
    pub = TelemetryPublisher(TelemetryConfig(mode="client", connect=[endpoint]), "r1", logger=log)
    try:
        assert pub.start()
        assert up.seen.wait(5)
        router.close()
        assert lost.seen.wait(10), "no log line about the lost router"
        pub.offer_state({"t": 1.0})  # still harmless
    finally:
        pub.close()
        router.close()
