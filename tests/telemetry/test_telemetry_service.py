"""The REAL service's telemetry, received by a separate process with its own zenoh session.

The simulator and the service run together in this process in real time (the
service on the monotonic clock, as on a rover), so the publisher's wall-clock
sampling at ``telemetry.rate_hz`` sees the guidance ticks at their real pace: in
lockstep the simulated time would run ~30x faster than the sampling and the
states would be 30 ticks apart. The scenario is ``sitl/scenarios/box.yaml`` with
the start moved 5 m down the path and the path cut to 15 m (the box and the
avoidance are the same, the run takes ~8 s instead of ~18 s).

The subscriber is this file run as a script: it connects to the publisher's
``tcp/127.0.0.1`` listener (multicast scouting off), prints every sample as a
JSON line, queries ``status`` and ``path`` when the service reports the end of
the path, and exits when the liveliness token goes away. Every synchronisation
is on a message: the run starts once the publisher sees the subscriber
(matching listeners), the service stops once the subscriber has the status
reply, the subscriber stops on the token's DELETE.

Run as ``python test_telemetry_service.py subscribe ENDPOINT VEHICLE_ID``.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import math
import os
import queue
import re
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "telemetry.md"
BOX = ROOT / "sitl" / "scenarios" / "box.yaml"
VEHICLE_ID = "r7"
TELEMETRY_HZ = 20.0
STEP_S = 30.0  # the longest any one stage may take
CHILD_IDLE_S = 60.0  # the subscriber gives up after this long without a sample


# ---- the subscriber process ------------------------------------------------------------


def subscriber_main(endpoint: str, vehicle_id: str) -> int:
    import zenoh

    from smz_rover.config import TelemetryConfig
    from smz_rover.telemetry.zconfig import zenoh_config

    # Loopback only: connect to the publisher, listen on an ephemeral loopback port.
    cfg = TelemetryConfig(connect=[endpoint], listen=["tcp/127.0.0.1:0"], scouting=False)
    session = zenoh.open(zenoh_config(cfg))
    got: queue.Queue[tuple[str, str, str, str, float]] = queue.Queue()

    def on_sample(s: Any) -> None:
        kind = "DELETE" if s.kind == zenoh.SampleKind.DELETE else "PUT"
        got.put((str(s.key_expr), kind, str(s.encoding), s.payload.to_string(), time.time()))

    prefix = f"smz/{vehicle_id}"
    entities = [
        session.declare_subscriber(f"{prefix}/**", on_sample),
        session.liveliness().declare_subscriber(f"{prefix}/alive", on_sample, history=True),
    ]

    def emit(obj: dict[str, Any]) -> None:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()

    def query(leaf: str) -> None:
        for reply in session.get(f"{prefix}/{leaf}", timeout=5.0):
            if reply.ok is None:
                emit({"reply": leaf, "error": reply.err.payload.to_string()})
            else:
                value = json.loads(reply.ok.payload.to_string())
                emit({"reply": leaf, "encoding": str(reply.ok.encoding), "value": value})

    code = 3
    try:
        emit({"subscribed": True})
        while True:
            try:
                key, kind, encoding, body, rx = got.get(timeout=CHILD_IDLE_S)
            except queue.Empty:
                break
            value = json.loads(body) if body else None
            emit({"key": key, "kind": kind, "encoding": encoding, "value": value, "rx": rx})
            if key == f"{prefix}/alive" and kind == "DELETE":
                code = 0
                break
            if key == f"{prefix}/events" and value["kind"] == "end":
                query("status")
                query("path")
                emit({"queried": True})
    finally:
        for e in entities:
            e.undeclare()
        session.close()
    return code


# ---- the run -----------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Tick:
    sim_t: float
    north: float
    east: float
    heading_deg: float
    clearance: float
    pose_age_s: float  # how old the service's pose was at the tick


@dataclass
class Capture:
    samples: list[dict[str, Any]] = field(default_factory=list)
    replies: dict[str, dict[str, Any]] = field(default_factory=dict)
    ticks: dict[float, Tick] = field(default_factory=dict)  # service time -> sim truth
    world: Any = None
    cfg: Any = None
    r_s_m: float = 0.0
    path_ne: list[tuple[float, float]] = field(default_factory=list)
    reached: bool = False
    exit_code: int | None = None
    child_code: int | None = None
    stats: dict[str, int] = field(default_factory=dict)
    endpoint: str = ""
    wall_s: float = 0.0

    def messages(self, leaf: str) -> list[dict[str, Any]]:
        key = f"smz/{VEHICLE_ID}/{leaf}"
        return [s["value"] for s in self.samples if s["key"] == key and s["kind"] == "PUT"]


class Child:
    def __init__(self, endpoint: str) -> None:
        cmd = [sys.executable, __file__, "subscribe", endpoint, VEHICLE_ID]
        self.proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.lines: queue.Queue[dict[str, Any] | None] = queue.Queue()
        assert self.proc.stdout is not None
        threading.Thread(target=self._pump, args=(self.proc.stdout,), daemon=True).start()

    def _pump(self, stream: Any) -> None:
        for line in stream:
            self.lines.put(json.loads(line))
        self.lines.put(None)  # end of output

    def next(self, timeout: float = STEP_S) -> dict[str, Any] | None:
        try:
            return self.lines.get(timeout=timeout)
        except queue.Empty:
            raise AssertionError("the subscriber process went quiet") from None

    def stop(self) -> int:
        try:
            return self.proc.wait(timeout=STEP_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)
            raise AssertionError("the subscriber process did not exit") from None


def _wait_matched(pub: Any) -> None:
    """Until each of the publisher's publishers has a matching subscriber (the child's)."""
    from smz_rover.telemetry import keys

    listeners, events = [], []
    try:
        for leaf in (keys.STATE, keys.RANGES, keys.PATH, keys.EVENTS):
            publisher = pub._publishers[leaf]
            matched = threading.Event()
            listeners.append(
                publisher.declare_matching_listener(
                    lambda status, m=matched: m.set() if status.matching else None
                )
            )
            if publisher.matching_status.matching:
                matched.set()
            events.append((leaf, matched))
        for leaf, matched in events:
            assert matched.wait(STEP_S), f"no subscriber ever matched {leaf}"
    finally:
        for listener in listeners:
            listener.undeclare()


def _scenario() -> Any:
    from smz_rover.scenario.model import load_scenario

    return load_scenario(
        BOX,
        {
            "start": {"north": 0.0, "east": 5.0, "heading_deg": 90},
            "path": {"waypoints": [[0, 5], [0, 20]]},
            "timeout_s": 30,
        },
    )


async def _drive(cap: Capture, pub: Any, child: Child) -> None:
    from smz_rover.scenario.runner import run_config
    from smz_rover.service.daemon import Service
    from smz_rover.sim.run import run_sim

    scenario = _scenario()
    loop = asyncio.get_running_loop()
    sim_stop = asyncio.Event()
    ready: asyncio.Future[tuple[Any, int]] = loop.create_future()
    sim_task = asyncio.create_task(
        run_sim(
            scenario,
            "udpin:127.0.0.1:0",
            stop=sim_stop,
            on_ready=lambda ap, link: ready.set_result((ap, link.local_address[1])),
        )
    )
    ap, port = await ready
    cfg = run_config(scenario, None, None)
    cfg = cfg.model_copy(
        update={
            "vehicle_id": VEHICLE_ID,
            "telemetry": pub.cfg,
            "mavlink": cfg.mavlink.model_copy(update={"endpoint": f"udpout:127.0.0.1:{port}"}),
        }
    )
    cap.world, cap.cfg = ap.world, cfg

    def on_tick(now: float, decision: Any, cmd: Any) -> None:
        v = ap.vehicle
        heading = math.degrees(v.heading) % 360.0
        clearance = ap.world.clearance(v.north, v.east)
        age = service.pose.age(now)
        cap.ticks[now] = Tick(ap.now, v.north, v.east, heading, clearance, age)
        if ap.now > scenario.timeout_s or ap.collision is not None:
            service.request_stop()  # a failed run must not hang: the tests then say why

    service = Service(cfg, telemetry=pub, on_tick=on_tick)
    cap.r_s_m = service.design.r_s_m
    svc_task = asyncio.create_task(service.run())

    async def watch() -> None:
        # Stop the service once the subscriber has queried status and path at the end.
        while True:
            line = await asyncio.to_thread(child.next)
            assert line is not None, "the subscriber exited early"
            if "reply" in line:
                cap.replies[line["reply"]] = line
            elif "key" in line:
                cap.samples.append(line)
            if line.get("queried"):
                service.request_stop()
                return

    watch_task = asyncio.create_task(watch())
    try:
        cap.exit_code = await svc_task
    finally:
        service.request_stop()
        watch_task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await watch_task
        sim_stop.set()
        await sim_task
    cap.reached = service.reached
    assert service.path is not None
    cap.path_ne = service.path.polyline_ne()


def run_capture() -> Capture:
    from smz_rover.config import TelemetryConfig
    from smz_rover.telemetry.publisher import TelemetryPublisher

    cap = Capture(endpoint=f"tcp/127.0.0.1:{free_port()}")
    tcfg = TelemetryConfig(
        enabled=True, rate_hz=TELEMETRY_HZ, listen=[cap.endpoint], scouting=False
    )
    # Started here so that the subscriber can join before the service's first event;
    # the service's own start() is then a no-op.
    pub = TelemetryPublisher(tcfg, VEHICLE_ID)
    assert pub.start()
    child: Child | None = None
    t0 = time.monotonic()
    try:
        child = Child(cap.endpoint)
        assert child.next() == {"subscribed": True}
        _wait_matched(pub)
        asyncio.run(_drive(cap, pub, child))
        cap.stats = dict(pub.stats)
        # The service closed the publisher: the token's DELETE ends the subscriber.
        while (line := child.next()) is not None:
            if "key" in line:
                cap.samples.append(line)
        cap.child_code = child.stop()
    finally:
        pub.close()
        if child is not None and child.proc.poll() is None:
            child.proc.kill()
            child.proc.wait(timeout=10)
    cap.wall_s = time.monotonic() - t0
    return cap


@pytest.fixture(scope="module")
def capture() -> Capture:
    return run_capture()


# ---- what the subscriber got ----------------------------------------------------------------


def test_run_completes_and_every_kind_arrives(capture: Capture) -> None:
    assert capture.reached and capture.exit_code == 0
    assert capture.child_code == 0, "the subscriber never saw the alive DELETE"
    keys_seen = {s["key"] for s in capture.samples}
    want = {f"smz/{VEHICLE_ID}/{leaf}" for leaf in ("telemetry/state", "telemetry/ranges")}
    want |= {f"smz/{VEHICLE_ID}/{leaf}" for leaf in ("path", "events", "alive")}
    assert want <= keys_seen, want - keys_seen
    for s in capture.samples:
        if not s["key"].endswith("/alive"):
            assert (s["kind"], s["encoding"]) == ("PUT", "application/json"), s["key"]
    alive = [s["kind"] for s in capture.samples if s["key"].endswith("/alive")]
    assert alive == ["PUT", "DELETE"]
    assert capture.stats["errors"] == 0 and capture.stats["dropped"] == 0


def test_states_follow_the_simulator(capture: Capture) -> None:
    states = capture.messages("telemetry/state")
    assert [s["seq"] for s in states] == list(range(states[0]["seq"], states[-1]["seq"] + 1))
    speed = capture.cfg.guidance.cruise_speed_m_s
    period = 1.0 / capture.cfg.guidance.rate_hz
    w_max = capture.cfg.vehicle.wheel_speed_max_rad_s
    driving = [s for s in states if s["engaged"]]
    assert len(driving) > 0.5 * TELEMETRY_HZ * 5  # the drive lasts more than 5 s
    for s in states:
        tick = capture.ticks.get(s["t"])
        assert tick is not None, f"state t = {s['t']} is no tick of the service"
        # The pose the tick used is the last LOCAL_POSITION_NED: normally at most a tick
        # old; on a loaded machine the shared loop can stall and a deadline tick use an
        # older one (the service allows pose_timeout_s): never more than that age's worth.
        old = max(period, tick.pose_age_s)
        err = math.hypot(s["north"] - tick.north, s["east"] - tick.east)
        assert err <= speed * old + 0.01, (s["t"], err, tick.pose_age_s)
        # Heading likewise: at most that age's turn old. The state's r is the new
        # command; the vehicle turned at the previous ones, never faster than the law's
        # bound k3 + k_k/2 (eq 10).
        gains = capture.cfg.guidance
        yaw_rate_bound = max(abs(s["r"]), gains.k3 + gains.k_k / 2.0)
        dh = (s["heading_deg"] - tick.heading_deg + 180.0) % 360.0 - 180.0
        assert abs(dh) <= math.degrees(yaw_rate_bound * old) + 1.0, (s["t"], dh, s["r"])
        assert abs(s["w_left"]) <= w_max + 1e-9 and abs(s["w_right"]) <= w_max + 1e-9
        assert s["w_max"] == w_max and s["r_s"] == pytest.approx(capture.r_s_m)
        if s["failsafe"] is not None:
            # Only a stale input, and only when the shared loop really stalled that long.
            assert s["failsafe"].startswith(("pose stale", "range stale")), s["failsafe"]
            assert _stall_s(capture) >= 0.2, (s["failsafe"], _stall_s(capture))
    # Sampled at rate_hz on the wall clock: consecutive states ~1/rate_hz apart.
    gaps = sorted(b["t"] - a["t"] for a, b in itertools.pairwise(driving))
    assert gaps[len(gaps) // 2] == pytest.approx(1.0 / TELEMETRY_HZ, abs=period)
    # It drives in GUIDED down the path, with the avoidance engaged near the box only.
    assert all(s["mode"] == "GUIDED" and s["armed"] and s["link"] == "up" for s in driving)
    assert driving[-1]["east"] > driving[0]["east"] + 10.0
    avoiding = [s for s in driving if s["avoiding"]]
    assert avoiding, "the avoidance never engaged"
    box_w, box_e = 10.5, 13.5  # box.yaml: east 10.5 .. 13.5, north -1.2 .. 1.8
    for s in avoiding:
        assert capture.ticks[s["t"]].clearance < 2 * capture.r_s_m + speed
        assert box_w - 2 * capture.r_s_m - speed < s["east"] < box_e + 2 * capture.r_s_m
        assert s["target"] == "avoid" and s["side"] in (1, -1)
        n, e = s["c_oa_ne"]
        on_box = 0.05 + speed * _stall_s(capture)  # C_OA is on the box
        assert capture.world.clearance(n, e) <= on_box, (s["c_oa_ne"], on_box)
    for s in driving:
        if s["east"] < box_w - 2 * capture.r_s_m - speed:
            assert not s["avoiding"] and s["side"] == 0
    assert driving[-1]["target"] == "none"  # the end of the path


def _stall_s(capture: Capture) -> float:
    """The longest the shared loop stalled beyond one tick (real time, loaded machine):
    a scan or pose waiting in a socket that long is placed with a pose dead-reckoned
    over the stall, so geometric tolerances grow by the cruise speed times it."""
    times = sorted(capture.ticks)
    period = 1.0 / capture.cfg.guidance.rate_hz
    worst = max((b - a for a, b in itertools.pairwise(times)), default=period)
    return max(worst - period, 0.0)


def test_ranges_lie_on_the_obstacles(capture: Capture) -> None:
    ranges = capture.messages("telemetry/ranges")
    points = [p for r in ranges for p in r["points_ne"]]
    assert len(points) > 100
    for r in ranges:
        assert r["t"] in capture.ticks
    # No sensor noise in box.yaml: off the geometry by OBSTACLE_DISTANCE's cm steps,
    # plus what dead-reckoning the pose to the scan's arrival leaves (real time here),
    # plus where the sector's nearest point is: anywhere across the sector at that
    # range rho (the simulator reports each sector's minimum, as a bridge does), so up
    # to the chord 2 rho sin(h/2) from the sector's centre where the point is drawn.
    stall = _stall_s(capture)
    speed = capture.cfg.guidance.cruise_speed_m_s
    lidar = capture.cfg.sensors.lidar
    half = math.radians(lidar.increment_deg) / 2.0
    rover = {st["t"]: (st["north"], st["east"]) for st in capture.messages("telemetry/state")}
    worst = 0.0
    for r in ranges:
        if r["t"] not in rover:
            continue
        rn, re = rover[r["t"]]
        for n, e in r["points_ne"]:
            rho = math.hypot(n - rn, e - re) + speed / lidar.rate_hz  # from the scan's pose
            off = capture.world.clearance(n, e) - 2.0 * rho * math.sin(half / 2.0)
            worst = max(worst, off)
    assert worst <= 0.06 + speed * stall, (worst, stall)
    assert any(len(r["points_ne"]) > 5 for r in ranges)


def test_path_and_events(capture: Capture) -> None:
    path_ne = [[n, e] for n, e in capture.path_ne]
    paths = capture.messages("path")
    rev = paths[0]["rev"]
    assert all(p == {"rev": rev, "closed": False, "points_ne": path_ne} for p in paths)
    reply = capture.replies["path"]
    assert reply["encoding"] == "application/json" and reply["value"] == paths[0]

    events = capture.messages("events")
    assert [e["seq"] for e in events] == list(range(1, len(events) + 1))  # none lost
    kinds = [e["kind"] for e in events]
    assert kinds[0] == "path"  # set before the first tick, queued until sent
    assert "engage" in kinds and kinds.index("engage") < kinds.index("end")
    end = events[kinds.index("end")]
    assert "end of path" in end["text"] and end["t"] in capture.ticks
    engage = events[kinds.index("engage")]
    assert engage["t"] in capture.ticks
    assert all(abs(e["wall_time"] - time.time()) < 300 for e in events)


def test_status_reply(capture: Capture) -> None:
    reply = capture.replies["status"]
    assert reply["encoding"] == "application/json"
    status = reply["value"]
    assert status["vehicle_id"] == VEHICLE_ID and status["schema"] == 1
    assert status["telemetry"]["listen"] == [capture.endpoint]
    assert status["telemetry"]["rate_hz"] == TELEMETRY_HZ
    assert status["zenoh"]["peers"] >= 1
    assert status["counters"]["published"] > 0 and status["counters"]["errors"] == 0
    assert status["path"]["points_ne"] == [[n, e] for n, e in capture.path_ne]
    service = status["service"]
    assert service["vehicle_id"] == VEHICLE_ID and service["link_up"] is True
    assert service["reached"] is True and service["decision"] == "stop"
    assert service["counters"]["ticks"] >= len(capture.ticks) - 5
    assert service["counters"]["guidance_faults"] == 0


# ---- docs/telemetry.md against the real messages ---------------------------------------------

EXAMPLE = re.compile(r"<!-- example: (\S+) -->\s*```json\n(.*?)```", re.S)
# Maps whose keys are data (message names, reasons), not schema.
FREE_FORM = {
    "status.service.measured_rates_hz",
    "status.service.counters.ignored",
    "status.service.counters.range_dropped",
    "status.service.counters.pose_dropped",
    "status.service.counters.rx_bad",
}


def _kind(x: Any) -> str:
    if x is None:
        return "null"
    if isinstance(x, bool):
        return "bool"
    if isinstance(x, int | float):
        return "number"
    return {str: "string", list: "array", dict: "object"}[type(x)]


def _same_shape(example: Any, reals: list[Any], where: str) -> None:
    """The example's JSON type is one the real messages have at ``where``, and the
    real ones have no other (bar null, for nullable fields); objects have the same keys."""
    assert reals, f"{where}: no real value"
    kinds = {_kind(r) for r in reals}
    if example is not None:
        assert _kind(example) in kinds, f"{where}: example {_kind(example)}, real {kinds}"
        assert kinds <= {_kind(example), "null"}, f"{where}: example {_kind(example)}, {kinds}"
    present = [r for r in reals if r is not None]
    if isinstance(example, dict) and where not in FREE_FORM:
        for r in present:
            assert set(r) == set(example), f"{where}: {sorted(example)} vs {sorted(r)}"
        for k in example:
            _same_shape(example[k], [r[k] for r in present], f"{where}.{k}")
    elif isinstance(example, list) and example:
        items = [x for r in present for x in r]
        if items:
            _same_shape(example[0], items, f"{where}[]")


def test_docs_examples_match_the_real_service(capture: Capture) -> None:
    text = DOC.read_text(encoding="utf-8")
    examples = {leaf: json.loads(body) for leaf, body in EXAMPLE.findall(text)}
    assert set(examples) == {"telemetry/state", "telemetry/ranges", "path", "events", "status"}
    events = capture.messages("events")
    real: dict[str, list[Any]] = {
        "telemetry/state": capture.messages("telemetry/state"),
        "telemetry/ranges": capture.messages("telemetry/ranges"),
        "path": capture.messages("path"),
        "events": [e for e in events if e["kind"] == examples["events"]["kind"]],
        "status": [capture.replies["status"]["value"]],
    }
    for leaf, example in examples.items():
        _same_shape(example, real[leaf], leaf.split("/")[-1])
    # The state example is one while avoiding: every field, with a value, is covered.
    avoiding = [s for s in real["telemetry/state"] if s["avoiding"]]
    _same_shape(examples["telemetry/state"], avoiding, "state(avoiding)")
    for name in examples["telemetry/state"]:
        assert f"`{name}`" in text, f"state field {name} is not described"
    # Every event kind the service sent is documented, and every event has the
    # always-present fields.
    for e in events:
        assert f"`{e['kind']}`" in text, f"event kind {e['kind']} is not documented"
        assert {"seq", "t", "wall_time", "kind", "text"} <= set(e)


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "subscribe":
        sys.exit(subscriber_main(sys.argv[2], sys.argv[3]))
    sys.exit(f"usage: {sys.argv[0]} subscribe ENDPOINT VEHICLE_ID")
