"""The REAL service's telemetry, received by a separate process with its own zenoh session.

The simulator and the service run together in this process in lockstep (the
scenario runner's way: the service's clock is the simulator's time, carried by
TIMESYNC), and the publisher samples at ``telemetry.rate_hz`` of the state's own
service time, so nothing here depends on how loaded the machine is: every
tolerance is the physics' or the encoding's. The telemetry rate (7 Hz) does not
divide the tick rate (20 Hz), so a wrong rate cannot hide behind a coincidence.
The scenario is ``sitl/scenarios/box.yaml`` with the start moved 5 m down the
path and the path cut to 15 m (the box and the avoidance are the same).

The simulator's truth is recorded at every physics step under its ``time_boot_ms``
(the stamp every pose message carries); every tick records which pose (which
``time_boot_ms``) the service held. Each published state is then compared with
the truth at its own pose stamp, and that stamp with the state's time.

The subscriber is this file run as a script: it connects to the publisher's
``tcp/127.0.0.1`` listener (multicast scouting off), prints every sample as a
JSON line, queries ``status`` and ``path`` when the service reports the end of
the path, and exits when the liveliness token goes away. Every synchronisation
is on a message: the run starts once the publisher sees the subscriber
(matching listeners), the service stops once the subscriber has the status
reply, the subscriber stops on the token's DELETE.

Break and fail, observed (the first two are injected into whole runs by the
``north_mutant`` / ``stale_mutant`` fixtures, and ``test_the_checks_reject_*`` assert
that the checks catch them, on every run of the suite):
- every published state 5 cm north (``offer_state`` shifted; also as a throw-away
  patch of ``Service._publish_state``: under tests/telemetry it fails
  ``test_states_follow_the_simulator``, and the mutant test, now 10 cm off): "position
  0.0500 m off the truth" on every state, against 1e-3 m (the real error < 1e-6 m);
- every state built from the pose of 0.2 s before (also as a throw-away patch of
  ``_publish_state``): "position 0.4000 m off the truth" at speed;
- a pose tracker keeping a LOCAL_POSITION_NED only every 200 ms (positions honest,
  pose old; throw-away patch of ``PoseTracker.on_local_position``): "position stamp
  200 ms is 150 ms old" (the real stamps are the tick's own instant);
- the publisher's sampling period read as 1/10 s: mean gap 0.100 s against 1/7 s; the
  old sampling rule (``next = max(next + T, t + 0.75 T)``) drifts to 0.150 s, 6.67 Hz:
  both fail ``test_states_at_the_telemetry_rate``;
- OBSTACLE_DISTANCE placed with the pose 0.1 m (one tick at 2 m/s) behind (throw-away
  patch of ``Service._on_range``): "range point 0.100 m off the obstacles" and "C_OA
  0.100 m off the box", against 1 cm (the real worst is 0.005 m, the cm rounding).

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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "telemetry.md"
BOX = ROOT / "sitl" / "scenarios" / "box.yaml"
VEHICLE_ID = "r7"
TELEMETRY_HZ = 7.0  # not a divisor of the 20 Hz tick rate: gaps of 2 or 3 ticks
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
    north: float  # the simulator's truth at the tick
    east: float
    clearance: float
    position_ms: int | None  # time_boot_ms of the LOCAL_POSITION_NED the service held
    attitude_ms: int | None  # time_boot_ms of the ATTITUDE it held


@dataclass(frozen=True)
class Truth:
    north: float
    east: float
    heading_deg: float


@dataclass
class Capture:
    samples: list[dict[str, Any]] = field(default_factory=list)
    replies: dict[str, dict[str, Any]] = field(default_factory=dict)
    ticks: dict[float, Tick] = field(default_factory=dict)  # service time -> what it held
    truth: dict[int, Truth] = field(default_factory=dict)  # time_boot_ms -> sim truth
    world: Any = None
    scenario: Any = None
    cfg: Any = None
    r_s_m: float = 0.0
    path_ne: list[tuple[float, float]] = field(default_factory=list)
    reached: bool = False
    exit_code: int | None = None
    child_code: int | None = None
    stats: dict[str, int] = field(default_factory=dict)
    endpoint: str = ""
    wall_s: float = 0.0
    end_t: float = math.nan  # service time of the end-of-path decision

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
    from smz_rover.world.model import load_scenario

    return load_scenario(
        BOX,
        {
            "start": {"north": 0.0, "east": 5.0, "heading_deg": 90},
            "path": {"waypoints": [[0, 5], [0, 20]]},
            "timeout_s": 30,
        },
    )


Mutation = Callable[[dict[str, Any]], dict[str, Any]]


def north_5cm() -> Mutation:
    """The issue's defect: every state published 5 cm north of the pose."""
    return lambda state: {**state, "north": state["north"] + 0.05}


def pose_200ms_old() -> Mutation:
    """Every state built from the pose the service held 0.2 s (4 ticks) earlier."""
    history: dict[float, dict[str, Any]] = {}

    def mutate(state: dict[str, Any]) -> dict[str, Any]:
        history[state["t"]] = state
        old = min(history, key=lambda t: abs(t - (state["t"] - 0.2)))
        pose = {k: history[old][k] for k in ("north", "east", "heading_deg")}
        return {**state, **pose}

    return mutate


async def _drive(cap: Capture, pub: Any, child: Child, mutation: Mutation | None) -> None:
    from smz_rover.scenario.runner import run_config
    from smz_rover.service.daemon import Service
    from smz_rover.service.supervisor import REASON_END
    from smz_rover.sim.run import run_sim

    scenario = cap.scenario = _scenario()
    loop = asyncio.get_running_loop()
    sim_stop = asyncio.Event()
    ready: asyncio.Future[tuple[Any, int]] = loop.create_future()
    cfg = run_config(scenario, None, None)
    period = 1.0 / cfg.guidance.rate_hz

    def record_truth(ap: Any) -> None:
        v = ap.vehicle
        truth = Truth(v.north, v.east, math.degrees(v.heading) % 360.0)
        cap.truth[ap.time_boot_ms] = truth

    def on_ready(ap: Any, link: Any) -> None:
        # The truth of every physics step, under the time_boot_ms its messages carry.
        assert ap.boot_t == 0.0  # no reboot fault here: time_boot_ms is simulation time
        step = ap.step

        def recording_step() -> None:
            step()
            record_truth(ap)

        ap.step = recording_step
        record_truth(ap)
        ready.set_result((ap, link.local_address[1]))

    queried = asyncio.Event()  # the subscriber has its status and path replies
    end_t: list[float] = []  # service time of the end-of-path decision

    async def barrier(_t: float) -> None:
        # Simulated time stands still at the end of the path until the subscriber has
        # its status and path replies (in lockstep it would otherwise race on).
        # At the end-of-path decision (its event is out), until the subscriber has
        # queried status and path: the status must show that decision, not the HOLD
        # that follows.
        if end_t:
            await queried.wait()

    sim_task = asyncio.create_task(
        run_sim(
            scenario,
            "udpin:127.0.0.1:0",
            lockstep_period_s=period,
            stop=sim_stop,
            on_ready=on_ready,
            lockstep_barrier=barrier,
        )
    )
    ap, port = await ready
    cfg = cfg.model_copy(
        update={
            "vehicle_id": VEHICLE_ID,
            "telemetry": pub.cfg,
            "mavlink": cfg.mavlink.model_copy(update={"endpoint": f"udpout:127.0.0.1:{port}"}),
        }
    )
    cap.world, cap.cfg = ap.world, cfg
    if mutation is not None:
        offer = pub.offer_state
        pub.offer_state = lambda state: offer(mutation(state))

    def on_tick(now: float, decision: Any, cmd: Any) -> None:
        v = ap.vehicle
        clearance = ap.world.clearance(v.north, v.east)
        pose = service.pose
        cap.ticks[now] = Tick(v.north, v.east, clearance, pose._local_ms, pose._attitude_ms)
        if decision.reason == REASON_END and not end_t:
            end_t.append(now)
            cap.end_t = now
        if ap.now > scenario.timeout_s or ap.collision is not None:
            service.request_stop()  # a failed run must not hang: the tests then say why

    service = Service(cfg, lockstep=True, telemetry=pub, on_tick=on_tick)
    cap.r_s_m = service.design.r_s_m
    svc_task = asyncio.create_task(service.run())

    async def watch() -> None:
        # Stop the service once the subscriber has queried status and path at the end,
        # and has a state from after the end.
        done = {"queried": False, "stopped state": False}
        try:
            while not all(done.values()):
                line = await asyncio.to_thread(child.next)
                assert line is not None, "the subscriber exited early"
                if "reply" in line:
                    cap.replies[line["reply"]] = line
                elif "key" in line:
                    cap.samples.append(line)
                    value = line["value"]
                    if line["key"].endswith("/state") and end_t and value["t"] > end_t[0]:
                        done["stopped state"] = True
                if line.get("queried"):
                    done["queried"] = True
                    queried.set()
            service.request_stop()
        finally:
            queried.set()  # never leave the simulator waiting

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


def run_capture(mutation: Mutation | None = None) -> Capture:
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
        asyncio.run(_drive(cap, pub, child, mutation))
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


POSITION_TOL_M = 1e-3  # LOCAL_POSITION_NED is float32: ~2e-6 m at 20 m from the origin
HEADING_TOL_DEG = 1e-2  # ATTITUDE.yaw is float32: ~1e-5 deg
RANGE_TOL_M = 0.01  # OBSTACLE_DISTANCE's whole centimetres (see test_ranges_lie_...)
C_OA_TOL_M = 0.01  # C_OA is an impact point: a range point, on the box
STAMP_TOL_MS = 0.5  # time_boot_ms is whole milliseconds


def pose_violations(capture: Capture, states: list[dict[str, Any]]) -> list[str]:
    """Each state against the simulator's truth at its own pose stamp, and that stamp
    against the state's time: what is wrong, one line per defect (empty: all good)."""
    bad: list[str] = []
    for s in states:
        tick = capture.ticks.get(s["t"])
        if tick is None:
            bad.append(f"t={s['t']}: no tick of the service")
            continue
        if tick.position_ms is None or tick.attitude_ms is None:
            bad.append(f"t={s['t']}: a state before any pose")
            continue
        now_ms = s["t"] * 1e3  # lockstep: service time is simulation time
        for what, stamp in (("position", tick.position_ms), ("attitude", tick.attitude_ms)):
            # Lockstep: the pose streams at the tick rate, so each tick holds the pose
            # of its own instant (a pose one tick old is a defect here).
            if abs(now_ms - stamp) > STAMP_TOL_MS:
                bad.append(f"t={s['t']}: {what} stamp {stamp} ms is {now_ms - stamp:.0f} ms old")
        at_pos, at_att = capture.truth.get(tick.position_ms), capture.truth.get(tick.attitude_ms)
        if at_pos is None or at_att is None:
            bad.append(f"t={s['t']}: no truth at the pose stamps")
            continue
        err = math.hypot(s["north"] - at_pos.north, s["east"] - at_pos.east)
        if err > POSITION_TOL_M:
            bad.append(f"t={s['t']}: position {err:.4f} m off the truth")
        dh = (s["heading_deg"] - at_att.heading_deg + 180.0) % 360.0 - 180.0
        if abs(dh) > HEADING_TOL_DEG:
            bad.append(f"t={s['t']}: heading {dh:.4f} deg off the truth")
    return bad


def test_states_follow_the_simulator(capture: Capture) -> None:
    """Every state is the truth at its pose stamp (1e-3 m, 1e-2 deg), and that stamp is
    the tick's own instant (the module docstring lists the breaks this fails on)."""
    states = capture.messages("telemetry/state")
    assert [s["seq"] for s in states] == list(range(states[0]["seq"], states[-1]["seq"] + 1))
    w_max = capture.cfg.vehicle.wheel_speed_max_rad_s
    driving = [s for s in states if s["engaged"]]
    assert len(driving) > TELEMETRY_HZ * 5  # the drive lasts more than 5 s
    bad = pose_violations(capture, states)
    assert not bad, bad[:5]
    for s in states:
        assert abs(s["w_left"]) <= w_max + 1e-9 and abs(s["w_right"]) <= w_max + 1e-9
        assert s["w_max"] == w_max and s["r_s"] == pytest.approx(capture.r_s_m)
        # Lockstep: no input ever goes stale, so no state may report a failsafe.
        assert s["failsafe"] is None, (s["t"], s["failsafe"])
    # It drives in GUIDED down the path, with the avoidance engaged near the box only.
    assert all(s["mode"] == "GUIDED" and s["armed"] and s["link"] == "up" for s in driving)
    assert driving[-1]["east"] > driving[0]["east"] + 10.0
    # The end of the path: the states after the drive have no target and no failsafe
    # (the last driving tick, whose target is already "none", is sampled only when it
    # falls on the 7 Hz grid).
    after = states[states.index(driving[-1]) + 1 :]
    assert after and all(not s["engaged"] and s["target"] == "none" for s in after)
    assert driving[-1]["target"] in ("path", "none") and capture.reached


def test_states_at_the_telemetry_rate(capture: Capture) -> None:
    """Sampled at 7 Hz of service time on 20 Hz ticks: gaps of 3 ticks (0.15 s) and,
    to keep the rate, 2 ticks (0.10 s); the median within one tick of 1/7 s, and the
    mean gap 1/7 s to within 2 ticks over the whole span (the first and last samples
    are each within a tick of their grid points). Break: the period read as 1/10 s ->
    mean 0.100 s; the old drifting rule -> every gap 0.150 s (6.67 Hz)."""
    states = [s for s in capture.messages("telemetry/state") if s["engaged"]]
    period = 1.0 / capture.cfg.guidance.rate_hz
    gaps = sorted(b["t"] - a["t"] for a, b in itertools.pairwise(states))
    assert abs(gaps[len(gaps) // 2] - 1.0 / TELEMETRY_HZ) < period, gaps[len(gaps) // 2]
    span = states[-1]["t"] - states[0]["t"]
    assert abs(span / len(gaps) - 1.0 / TELEMETRY_HZ) <= period / len(gaps) * 2, span
    ticks = 1.0 / TELEMETRY_HZ / period  # 2.86 ticks a sample
    for gap in gaps:  # each gap a whole number of ticks: the two around 1/7 s
        assert gap == pytest.approx(round(gap / period) * period, abs=1e-6), gap
        assert round(gap / period) in (math.floor(ticks), math.ceil(ticks)), gap


def c_oa_violations(capture: Capture, states: list[dict[str, Any]]) -> list[str]:
    """C_OA farther off the geometry than the centimetre steps plus the chord of the
    sector it came from (see range_violations): only a reading within 2 r_S becomes
    C_OA (core.guidance), so at most 2 (2 r_S) sin(h/2)."""
    half = math.radians(capture.cfg.sensors.lidar.increment_deg) / 2.0
    bad = []
    for s in states:
        if s["avoiding"]:
            n, e = s["c_oa_ne"]
            gap = capture.world.clearance(n, e)
            if gap > C_OA_TOL_M + 4.0 * s["r_s"] * math.sin(half / 2.0):
                bad.append(f"t={s['t']}: C_OA {gap:.3f} m off the box")
    return bad


def test_avoidance_engages_near_the_box_only(capture: Capture) -> None:
    """The SMZ engages only with the box within the sensors' reach, and its C_OA lies on
    the box (1 cm, fixed). Break: scans placed 0.1 m behind -> "C_OA 0.100 m off"."""
    states = capture.messages("telemetry/state")
    driving = [s for s in states if s["engaged"]]
    speed = capture.cfg.guidance.cruise_speed_m_s
    period = 1.0 / capture.cfg.guidance.rate_hz
    avoiding = [s for s in driving if s["avoiding"]]
    assert avoiding, "the avoidance never engaged"
    box = capture.scenario.world.obstacles[0]
    box_w = min(e for _, e in box.polygon)
    box_e = max(e for _, e in box.polygon)
    # Engaged only with the box within 2 r_S, seen at most one tick's travel late.
    reach = 2 * capture.r_s_m + speed * period
    for s in avoiding:
        assert capture.ticks[s["t"]].clearance < reach, (s["t"], reach)
        assert box_w - reach < s["east"] < box_e + 2 * capture.r_s_m
        assert s["target"] == "avoid" and s["side"] in (1, -1)
    bad = c_oa_violations(capture, avoiding)
    assert not bad, bad[:5]
    for s in driving:
        if s["east"] < box_w - reach:
            assert not s["avoiding"] and s["side"] == 0


def range_violations(capture: Capture, ranges: list[dict[str, Any]]) -> list[str]:
    """Points farther off the geometry than the centimetre steps plus the sector's chord:
    the simulator reports each sector's nearest point at range rho, which may lie
    anywhere across the sector, and the point is drawn at the sector's centre, up to
    2 rho sin(h/2) from it (h the sector's half width)."""
    half = math.radians(capture.cfg.sensors.lidar.increment_deg) / 2.0
    rover = {st["t"]: (st["north"], st["east"]) for st in capture.messages("telemetry/state")}
    bad = []
    for r in ranges:
        rn, re = rover[r["t"]]
        for n, e in r["points_ne"]:
            chord = 2.0 * math.hypot(n - rn, e - re) * math.sin(half / 2.0)
            gap = capture.world.clearance(n, e)
            if gap > RANGE_TOL_M + chord:
                bad.append(f"t={r['t']}: range point {gap:.3f} m off the obstacles")
    return bad


def test_ranges_lie_on_the_obstacles(capture: Capture) -> None:
    """No sensor noise in box.yaml, and in lockstep the scan and the pose are of the
    same instant: each point is off the geometry only by OBSTACLE_DISTANCE's whole
    centimetres (1 cm, fixed; measured worst 0.005 m). Break: scans placed 0.1 m
    behind -> "range point 0.100 m off the obstacles"."""
    ranges = capture.messages("telemetry/ranges")
    points = [p for r in ranges for p in r["points_ne"]]
    assert len(points) > 100
    for r in ranges:
        assert r["t"] in capture.ticks
    bad = range_violations(capture, ranges)
    assert not bad, bad[:5]
    assert any(len(r["points_ne"]) > 5 for r in ranges)


@pytest.fixture(scope="module")
def north_mutant() -> Capture:
    return run_capture(north_5cm())


@pytest.fixture(scope="module")
def stale_mutant() -> Capture:
    return run_capture(pose_200ms_old())


def test_the_checks_reject_states_5cm_north(north_mutant: Capture) -> None:
    """The issue's mutation, injected into a whole run: every state 5 cm north of the
    pose it was built from. The pose check must flag every state, by 5 cm."""
    states = north_mutant.messages("telemetry/state")
    bad = pose_violations(north_mutant, states)
    assert len(bad) == len(states), (len(bad), len(states))
    assert all("position 0.050" in b for b in bad), bad[:5]


def test_the_checks_reject_states_from_a_pose_200ms_old(stale_mutant: Capture) -> None:
    """Each state built from the pose the service held 0.2 s before: the pose check must
    flag every state driven at speed (0.2 s x 2 m/s = 0.4 m)."""
    driving = [s for s in stale_mutant.messages("telemetry/state") if s["engaged"]]
    speed = stale_mutant.cfg.guidance.cruise_speed_m_s
    moving = driving[2:-5]  # the first ticks start from rest, the last stop at the goal
    bad = pose_violations(stale_mutant, moving)
    assert len(bad) >= len(moving), (len(bad), len(moving))
    worst = max(float(b.split("position ")[1].split()[0]) for b in bad if "position" in b)
    assert worst > 0.9 * speed * 0.2, worst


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
    # Asked while simulated time stood still at the end-of-path decision: exactly the
    # ticks up to it.
    assert service["counters"]["ticks"] == len([t for t in capture.ticks if t <= capture.end_t])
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
