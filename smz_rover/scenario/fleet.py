"""Run a fleet file: one simulator and one real ``Service`` per rover, one zenoh network.

Everything runs in one asyncio loop, in lockstep, as ``runner.run_scenario`` does for
one rover, with two additions:

- A shared clock. Every simulator awaits one ``TickBarrier`` after each guidance
  tick (``run_lockstep``'s ``barrier`` hook): no simulator starts tick k+1 before
  every simulator has finished tick k (its service replied to the tick's TIMESYNC).
  All services' lockstep clocks, and so all telemetry stamps, are then one clock,
  and at every barrier the runner reads every simulator's truth at the same instant:
  the pairwise distances, a collision between rovers, each rover's outcome.
- A zenoh network: the runner opens a session in router mode on
  ``tcp/127.0.0.1:<free port>`` (multicast scouting off); every service's telemetry
  is a client of it. The router's own subscriber records how old each state is, in
  simulated time, when it arrives (``telemetry_age_s`` in the summary).

The simulators do not see each other: each rover's lidar sees the static world only
(the worst case, a rover below the lidar's plane), so the fleet channel is the only
way rovers know of each other. Two rovers closer than the sum of their footprints
have collided: the run stops there.

Delivery: the services receive the others' states from zenoh's threads, in wall
time, while the lockstep clock runs as fast as the CPU allows (5-10x real time
here): a delivery taking d wall seconds would be an age of d x that factor in
simulated time, and which tick first uses a state would depend on thread timing. So
each service's telemetry is wrapped in a ``FleetView``: at every barrier the runner
waits (wall time, at most ``delivery_wait_s``) until every fleet-enabled service's
subscriber has every state released so far, then freezes what ``neighbours()``
returns until the next barrier (in id order). A state released at tick k is used at
tick k+1, exactly, on any machine under any load: runs are repeatable, and ages are
those of a network delivering within one tick. ``max_real_time_factor`` optionally
caps simulated seconds per wall second (off by default; docs/fleet.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import itertools
import json
import logging
import math
import socket
import statistics
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

from smz_rover.app import make_telemetry
from smz_rover.config import Config, ConfigError, foxglove_available, parse_config
from smz_rover.core.guidance import Command
from smz_rover.mavlink.link import MavLink
from smz_rover.scenario.fleet_security import FleetSecurity
from smz_rover.scenario.model import FleetScenario, Scenario
from smz_rover.scenario.runner import (
    STILL_FOR_S,
    STILL_SPEED_M_S,
    TRAJECTORY_FIELDS,
    RunResult,
    TickRow,
    _cell,
    _finite,
    _result,
    record_tick,
    run_config,
)
from smz_rover.service.daemon import Service
from smz_rover.service.supervisor import Action, Decision
from smz_rover.sim.autopilot import Autopilot
from smz_rover.sim.run import run_sim
from smz_rover.telemetry.fanout import TelemetryFanout
from smz_rover.telemetry.publisher import TelemetryPublisher

log = logging.getLogger(__name__)

# Wall time a barrier waits for a released state to reach every subscriber: long
# enough for zenoh on a loaded two-core machine, short enough that a state lost on the
# way costs little (it is not waited for again; ``late_deliveries`` counts it).
DEFAULT_DELIVERY_WAIT_S = 0.25
POLL_S = 0.002
ROUTER_OPEN_ATTEMPTS = 3
SEPARATION_FIELDS = ("t", "min_distance_m", "min_gap_m", "pair")


class FleetAbort(Exception):
    """The barrier was broken (a simulator failed): the others stop waiting."""


class TickBarrier:
    """A cyclic barrier for ``parties`` simulators; the last to arrive at a tick runs
    ``on_tick(t)`` (awaited) before anyone is released, so it sees every simulator at
    the same instant, paused."""

    def __init__(self, parties: int, on_tick: Callable[[float], Awaitable[None]]) -> None:
        self.parties = parties
        self._on_tick = on_tick
        self._arrived = 0
        self._release: asyncio.Future[None] | None = None
        self._broken = False
        self.ticks = 0

    async def wait(self, t: float) -> None:
        if self._broken:
            return
        if self._release is None:
            self._release = asyncio.get_running_loop().create_future()
        release = self._release
        self._arrived += 1
        if self._arrived < self.parties:
            await release
            return
        try:
            await self._on_tick(t)
        except BaseException:
            self.abort()
            raise
        self._arrived = 0
        self._release = None
        self.ticks += 1
        if not release.done():
            release.set_result(None)

    def abort(self) -> None:
        """Release everyone now and forever (a simulator ended early or failed)."""
        self._broken = True
        if self._release is not None and not self._release.done():
            self._release.set_result(None)


class FleetView:
    """A service's telemetry as the fleet runner hands it over: everything goes to the
    real publisher, except that ``neighbours()`` is the snapshot the runner took at the
    last barrier, once every state released until then had been delivered.

    So the states a service uses at tick k+1 are exactly those its neighbours released
    up to tick k, whatever zenoh's threads did meanwhile: a run is repeatable, and the
    age a service sees is that of a network delivering within a tick.

    Which states the publisher has released is its own ``released_stamp``.
    """

    def __init__(self, inner: TelemetryPublisher) -> None:
        self.inner = inner
        self.snapshot: list[dict[str, Any]] = []

    @property
    def released_stamp(self) -> float:
        return self.inner.released_stamp

    def start(self) -> bool:
        return self.inner.start()

    def offer_state(self, state: dict[str, Any]) -> None:
        self.inner.offer_state(state)

    def offer_ranges(self, points_ne: Any) -> None:
        self.inner.offer_ranges(points_ne)

    def publish_path(self, polyline_ne: list[tuple[float, float]], closed: bool) -> None:
        self.inner.publish_path(polyline_ne, closed)

    def event(self, kind: str, text: str, **fields: Any) -> None:
        self.inner.event(kind, text, **fields)

    def set_status_provider(self, fn: Callable[[], dict[str, Any]]) -> None:
        self.inner.set_status_provider(fn)

    def neighbours(self) -> list[dict[str, Any]]:
        return self.snapshot

    def fleet_counters(self) -> dict[str, int]:
        return self.inner.fleet_counters()

    def close(self) -> None:
        self.inner.close()


@dataclass(frozen=True)
class Pacing:
    max_real_time_factor: float | None  # sim s per wall s at most (None: as fast as it goes)
    delivery_wait_s: float  # wall time a barrier may wait for a due state (0: never)


@dataclass
class RoverRun:
    """What the runner tracks of one rover while the fleet runs."""

    rover_id: str
    scenario: Scenario
    cfg: Config
    footprint_m: float
    safety_margin_m: float
    ap: Autopilot | None = None
    service: Service | None = None
    view: FleetView | None = None
    rows: list[TickRow] = field(default_factory=list)
    engagements: list[dict[str, float]] = field(default_factory=list)
    outcome: str | None = None
    still_since: float = math.inf
    ages: list[float] = field(default_factory=list)  # telemetry age at arrival (sim s)
    delay_s: float = 0.0
    sink: Any = None  # record_dir: this rover's MCAP sink (telemetry/foxglove_sink.py)
    moving_world: bool = False


@dataclass
class FleetResult:
    name: str
    outcome: str  # reached (all) | collision (any) | timeout | stopped
    fleet_enabled: bool
    ids: list[str]
    duration_s: float
    min_distance_m: float  # centre to centre, over every pair and every instant
    min_gap_m: float  # minus the pair's footprints: < 0 is a collision
    min_pair: list[str]
    min_t: float
    required_gap_m: float  # B_S of that pair: gap >= this is the fleet's certificate
    respected: bool  # every pair kept its footprints + B_S
    collision: dict[str, Any] | None  # between rovers: {t, pair, distance_m}
    pairs: dict[str, dict[str, float]]  # "a-b" -> min distance, gap, required gap, t
    telemetry_age_s: dict[str, dict[str, float]]  # per rover: median, p95, max, count
    inject_delay_s: dict[str, float]
    sim_time_s: float
    wall_time_s: float
    real_time_factor: float
    max_real_time_factor: float | None
    delivery_wait_s: float
    late_deliveries: int  # barriers where a rover's state was still missing after the wait
    router: str
    delay: dict[str, Any] | None = None  # degradation vs the same fleet without delay
    secure: bool = False  # mutual TLS and access control on (fleet_security.py)
    rovers: list[RunResult] = field(default_factory=list, repr=False)
    separation: list[tuple[float, float, float, str]] = field(default_factory=list, repr=False)

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            k: getattr(self, k)
            for k in self.__dataclass_fields__
            if k not in ("rovers", "separation")
        }
        out["kind"] = "fleet"
        out["rovers"] = [
            {"id": rid, **r.summary()} for rid, r in zip(self.ids, self.rovers, strict=True)
        ]
        return out


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def open_router(
    listen: Sequence[str] | None = None,
    connect: Sequence[str] = (),
    security: FleetSecurity | None = None,
) -> tuple[Any, str]:
    """A zenoh session in router mode, scouting off; returns it and its loopback endpoint.

    With no ``listen`` a free loopback port is picked (and re-picked if another process
    takes it between the pick and the bind). With ``security``: TLS only, client
    certificates required, the fleet's access control (scenario/fleet_security.py)."""
    import zenoh

    last: Exception | None = None
    for _ in range(ROUTER_OPEN_ATTEMPTS):
        endpoints = list(listen) if listen else [f"tcp/127.0.0.1:{free_port()}"]
        conf = zenoh.Config()
        if security is not None:
            settings = security.router_settings(endpoints, connect)
            endpoints = settings["listen/endpoints"]
            for key, value in settings.items():
                conf.insert_json5(key, json.dumps(value))
        else:
            conf.insert_json5("mode", json.dumps("router"))
            conf.insert_json5("listen/endpoints", json.dumps(endpoints))
            if connect:
                conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
            conf.insert_json5("scouting/multicast/enabled", "false")
        try:
            return zenoh.open(conf), endpoints[0]
        except Exception as exc:  # zenoh.ZError: the port was taken meanwhile
            last = exc
            if listen:
                break
    raise ConfigError(f"fleet: cannot open the zenoh router: {last}")


def rover_config(
    fleet: FleetScenario,
    index: int,
    scenario: Scenario,
    router: str,
    *,
    base: Config | None = None,
    fleet_enabled: bool | None = None,
    inject_delay_s: float | None = None,
    rate_hz: float | None = None,
    security: FleetSecurity | None = None,
) -> Config:
    """Rover ``index``'s service config: the scenario runner's (engaged at once), its
    id, telemetry as a client of the runner's router (over mutual TLS, with access
    control, given ``security``), and the fleet switch."""
    cfg = run_config(scenario, rate_hz, base)
    data = cfg.model_dump()
    extras = fleet.rover_extras(index)
    data["vehicle_id"] = fleet.rovers[index].id
    data["telemetry"].update(
        enabled=True,
        mode="client",
        connect=[router],
        listen=[],
        scouting=False,
        config_file=None,
        **extras["telemetry"],
    )
    if security is not None:
        data["telemetry"].update(security.telemetry(fleet.rovers[index].id))
    if inject_delay_s is not None:
        data["telemetry"]["inject_delay_s"] = inject_delay_s
    data["fleet"].update(extras["fleet"])
    if fleet_enabled is not None:
        data["fleet"]["enabled"] = fleet_enabled
    return parse_config(data, f"fleet {fleet.name}: {fleet.rovers[index].id}")


def _closest_approach(
    a0: tuple[float, float],
    a1: tuple[float, float],
    b0: tuple[float, float],
    b1: tuple[float, float],
) -> tuple[float, float]:
    """Minimum distance between two points moving linearly from *0 to *1 over one tick,
    and the fraction of the tick where it occurs: a head-on pair closes 0.2 m per
    20 Hz tick, too coarse for a separation measured in centimetres."""
    d0n, d0e = a0[0] - b0[0], a0[1] - b0[1]
    d1n, d1e = a1[0] - b1[0], a1[1] - b1[1]
    vn, ve = d1n - d0n, d1e - d0e
    vv = vn * vn + ve * ve
    s = 0.0 if vv <= 1e-18 else min(1.0, max(0.0, -(d0n * vn + d0e * ve) / vv))
    return math.hypot(d0n + s * vn, d0e + s * ve), s


async def run_fleet(
    fleet: FleetScenario,
    *,
    fleet_enabled: bool | None = None,
    inject_delay: dict[str, float] | None = None,
    base_config: Config | None = None,
    rate_hz: float | None = None,
    max_real_time_factor: float | None = None,
    delivery_wait_s: float = DEFAULT_DELIVERY_WAIT_S,
    zenoh_listen: Sequence[str] | None = None,
    zenoh_connect: Sequence[str] = (),
    baseline: FleetResult | None = None,
    progress: Callable[[float, float], None] | None = None,
    record_dir: FsPath | None = None,
    secure: bool = False,
) -> FleetResult:
    """Run ``fleet`` (see the module doc). ``fleet_enabled`` overrides every rover's
    ``fleet.enabled``; ``inject_delay`` maps rover ids to ``telemetry.inject_delay_s``.
    ``zenoh_listen`` replaces the router's loopback endpoint (the first is the one the
    rovers connect to), ``zenoh_connect`` makes it connect out too (to a dashboard
    that listens). ``baseline``, the same fleet run without delays, turns the
    summary's ``delay`` block on: the degradation of the minimum gap. ``secure``:
    fresh fleet credentials, the router and every service on mutual TLS with the
    generated access control (docs/fleet.md, "Fleet security"). ``record_dir``: each rover records
    ``mavlink-<id>.tlog`` and ``telemetry-<id>.mcap`` there."""
    if max_real_time_factor is not None and not max_real_time_factor > 0.0:
        raise ConfigError(f"max real-time factor must be > 0, not {max_real_time_factor}")
    delays = dict(inject_delay or {})
    unknown = sorted(set(delays) - set(fleet.ids))
    if unknown:
        raise ConfigError(
            f"fleet {fleet.name}: no rover {unknown[0]!r} to delay (rovers: {', '.join(fleet.ids)})"
        )
    if secure and zenoh_connect:
        raise ConfigError(
            f"fleet {fleet.name}: a secure run makes its own credentials; its router "
            "cannot connect out to a dashboard"
        )
    scenarios = [sc.effective(base_config) for sc in fleet.rover_scenarios()]
    wall0 = time.perf_counter()
    security = FleetSecurity.fresh(fleet.ids) if secure else None
    try:
        router, endpoint = await asyncio.to_thread(
            open_router, zenoh_listen, zenoh_connect, security
        )
    except BaseException:
        if security is not None:
            security.close()
        raise
    runs: list[RoverRun] = []
    try:
        for i, (rover, sc) in enumerate(zip(fleet.rovers, scenarios, strict=True)):
            cfg = rover_config(
                fleet,
                i,
                sc,
                endpoint,
                base=base_config,
                fleet_enabled=fleet_enabled,
                inject_delay_s=delays.get(rover.id),
                rate_hz=rate_hz,
                security=security,
            )
            runs.append(
                RoverRun(
                    rover.id,
                    sc,
                    cfg,
                    cfg.vehicle.footprint_radius_m,
                    cfg.guidance.safety_margin_m,
                    delay_s=cfg.telemetry.inject_delay_s,
                )
            )
        rates = {r.cfg.guidance.rate_hz for r in runs}
        if len(rates) > 1:  # a base config may undo the file's agreement
            raise ConfigError(
                f"fleet {fleet.name}: every rover needs the same guidance.rate_hz (one "
                f"shared clock), not {sorted(rates)}"
            )
        pacing = Pacing(max_real_time_factor, delivery_wait_s)
        result = await _run(
            fleet, runs, router, endpoint, wall0, pacing, baseline, progress, record_dir
        )
        result.secure = secure
        return result
    finally:
        await asyncio.to_thread(router.close)
        if security is not None:
            security.close()


async def _run(
    fleet: FleetScenario,
    runs: list[RoverRun],
    router: Any,
    endpoint: str,
    wall0: float,
    pacing: Pacing,
    baseline: FleetResult | None,
    progress: Callable[[float, float], None] | None,
    record_dir: FsPath | None = None,
) -> FleetResult:
    max_rtf, delivery_wait_s = pacing.max_real_time_factor, pacing.delivery_wait_s
    by_id = {r.rover_id: r for r in runs}
    period = 1.0 / runs[0].cfg.guidance.rate_hz  # the same for all (parse_fleet)
    timeout = fleet.timeout_s
    stop = asyncio.Event()
    clock = {"t": 0.0}  # the shared sim time, read by zenoh's thread

    def on_state(sample: Any) -> None:
        # zenoh's thread: how old is a state, in simulated time, when the network has it?
        parts = str(sample.key_expr).split("/")
        run = by_id.get(parts[1]) if len(parts) == 4 else None
        if run is None:
            return
        try:
            stamp = json.loads(sample.payload.to_bytes())["stamp"]
        except (ValueError, KeyError, TypeError):
            return
        if isinstance(stamp, int | float):
            # The first tick that can use it is the one the simulators are heading to.
            run.ages.append(clock["t"] + period - float(stamp))
            if waiting[0] is not None:
                loop.call_soon_threadsafe(waiting[0].set)

    loop = asyncio.get_running_loop()
    waiting: list[asyncio.Event | None] = [None]
    late = [0]
    subscriber = router.declare_subscriber("smz/*/telemetry/state", on_state)

    receivers = [r for r in runs if r.cfg.fleet.enabled]
    given_up: dict[tuple[str, str], float] = {}  # (receiver, sender) -> released stamp

    def overdue() -> list[tuple[str, str, float]]:
        """(receiver, sender, stamp): a state released by the last barrier that a
        fleet-enabled service's subscriber does not have yet."""
        out = []
        for rx in receivers:
            assert rx.view is not None
            have = {str(n.get("vehicle_id")): float(n["stamp"]) for n in rx.view.inner.neighbours()}
            for tx in runs:
                assert tx.view is not None
                released = tx.view.released_stamp
                if tx is rx or released == -math.inf:
                    continue
                if given_up.get((rx.rover_id, tx.rover_id)) == released:
                    continue  # timed out on this one already: not again until the next
                if have.get(tx.rover_id, -math.inf) < released:
                    out.append((rx.rover_id, tx.rover_id, released))
        return out

    async def await_delivery() -> None:
        """Hold the shared clock (wall time, bounded) until every service's subscriber
        has every state released so far, then freeze what each service will see at
        its next tick: zenoh delivers on its own threads in wall time, and neither a
        busy machine nor thread timing may change what a rover knows when."""
        if delivery_wait_s > 0.0 and overdue():
            deadline = time.perf_counter() + delivery_wait_s
            event = asyncio.Event()
            waiting[0] = event
            try:
                while behind := overdue():
                    left = deadline - time.perf_counter()
                    if left <= 0.0:
                        late[0] += 1
                        for rx_id, tx_id, stamp in behind:
                            given_up[(rx_id, tx_id)] = stamp
                        break
                    event.clear()
                    # The router's subscriber wakes us; the clients hear it about as
                    # soon, which the short timeout re-checks.
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(event.wait(), min(left, POLL_S))
            finally:
                waiting[0] = None
        for rx in receivers:
            assert rx.view is not None
            # In id order: arrival order (zenoh threads) must not order the readings.
            rx.view.snapshot = sorted(
                rx.view.inner.neighbours(), key=lambda n: str(n.get("vehicle_id"))
            )

    n = len(runs)
    pairs = list(itertools.combinations(range(n), 2))
    last_pos: list[tuple[float, float]] = []
    pair_min: dict[tuple[int, int], tuple[float, float]] = {p: (math.inf, 0.0) for p in pairs}
    separation: list[tuple[float, float, float, str]] = []
    collision: list[dict[str, Any]] = []
    paced_from: list[float] = []
    last_t = [0.0]

    def pair_name(p: tuple[int, int]) -> str:
        return f"{runs[p[0]].rover_id}-{runs[p[1]].rover_id}"

    def gap_needed(p: tuple[int, int]) -> float:
        return runs[p[0]].footprint_m + runs[p[1]].footprint_m

    async def on_barrier(t: float) -> None:
        await await_delivery()
        clock["t"] = t
        last_t[0] = t
        pos = []
        for run in runs:
            assert run.ap is not None
            pos.append((run.ap.vehicle.north, run.ap.vehicle.east))
        best: tuple[float, float, str] = (math.inf, math.inf, "")
        for p in pairs:
            i, j = p
            if last_pos:
                d, s = _closest_approach(last_pos[i], pos[i], last_pos[j], pos[j])
                when = t - period * (1.0 - s)
            else:
                d, when = math.dist(pos[i], pos[j]), t
            if d < pair_min[p][0]:
                pair_min[p] = (d, when)
            gap = d - gap_needed(p)
            if gap < best[1]:
                best = (d, gap, pair_name(p))
            if gap < 0.0 and not collision:
                collision.append(
                    {"t": when, "pair": [runs[i].rover_id, runs[j].rover_id], "distance_m": d}
                )
        last_pos[:] = pos
        separation.append((t, best[0], best[1], best[2]))
        for run in runs:
            _update_outcome(run, t, timeout)
        if collision:
            for rid in collision[0]["pair"]:
                by_id[rid].outcome = "collision"
        if collision or all(r.outcome is not None for r in runs):
            stop.set()
        if progress is not None:
            progress(t, timeout)
        if max_rtf is not None:
            if not paced_from:
                paced_from.append(time.perf_counter() - t / max_rtf)
            ahead = paced_from[0] + t / max_rtf - time.perf_counter()
            if ahead > 0.0:
                await asyncio.sleep(ahead)

    barrier = TickBarrier(n, on_barrier)
    ready: list[asyncio.Future[int]] = []
    sims: list[asyncio.Task[Autopilot]] = []
    for run in runs:
        fut: asyncio.Future[int] = loop.create_future()
        ready.append(fut)

        def on_ready(
            ap: Autopilot, link: MavLink, run: RoverRun = run, fut: asyncio.Future[int] = fut
        ) -> None:
            run.ap = ap
            address = link.local_address
            assert address is not None  # a udpin endpoint that opened is bound
            fut.set_result(address[1])

        sims.append(
            asyncio.create_task(
                run_sim(
                    run.scenario,
                    "udpin:127.0.0.1:0",
                    lockstep_period_s=period,
                    # A scenario's world (moving obstacles) is timed from the start: the
                    # autopilot has its EKF origin at once, as after a warm boot.
                    ekf_origin_delay_s=0.0,
                    duration_s=timeout + 2 * period,
                    stop=stop,
                    on_ready=on_ready,
                    lockstep_barrier=barrier.wait,
                )
            )
        )
    services: list[asyncio.Task[int]] = []
    try:
        for run, fut, sim in zip(runs, ready, sims, strict=True):
            first: set[asyncio.Future[Any]] = {fut, sim}
            await asyncio.wait(first, return_when=asyncio.FIRST_COMPLETED)
            if not fut.done():
                sim.result()  # the simulator failed before it was ready: raise its error
            port = fut.result()
            cfg = run.cfg.model_copy(
                update={
                    "mavlink": run.cfg.mavlink.model_copy(
                        update={"endpoint": f"udpout:127.0.0.1:{port}"}
                    )
                }
            )
            telemetry = make_telemetry(cfg)
            if not isinstance(telemetry, TelemetryPublisher):
                raise ConfigError("fleet runs need zenoh (the telemetry extra)")
            run.view = FleetView(telemetry)
            service_telemetry: Any = run.view
            if record_dir is not None:
                cfg, run.sink = _rover_recording(cfg, record_dir, run.rover_id)
                run.moving_world = any(
                    ob.vanish_s < math.inf or ob.appear_s > 0 or any(ob.velocity)
                    for ob in fleet.world.obstacles
                )
                if run.sink is not None:
                    service_telemetry = TelemetryFanout(run.view, run.sink)
            run.cfg = cfg
            run.service = Service(
                cfg,
                lockstep=True,
                telemetry=service_telemetry,
                on_tick=_recorder(run),
                logger=log.getChild(f"{fleet.name}.{run.rover_id}"),
            )
            services.append(asyncio.create_task(run.service.run()))
        for finished in asyncio.as_completed(sims):
            try:
                await finished
            except BaseException:
                barrier.abort()  # the others must not wait for a simulator that is gone
                stop.set()
                raise
            barrier.abort()  # normally all end at the same tick; a straggler must not hang
    finally:
        stop.set()
        barrier.abort()
        for run in runs:
            if run.service is not None:
                run.service.request_stop()
        await asyncio.gather(*sims, return_exceptions=True)
        await asyncio.gather(*services, return_exceptions=True)
        with contextlib.suppress(Exception):
            subscriber.undeclare()
    wall = time.perf_counter() - wall0
    return _fleet_result(
        fleet,
        runs,
        pairs,
        pair_min,
        separation,
        collision,
        last_t[0],
        wall,
        pacing,
        late[0],
        endpoint,
        baseline,
    )


def _rover_recording(cfg: Config, record_dir: FsPath, rover_id: str) -> tuple[Config, Any]:
    """Rover ``rover_id``'s config with its .tlog in ``record_dir``, and its MCAP sink
    (None without the foxglove-sdk)."""
    folder = record_dir.resolve()
    data = cfg.model_dump()
    data["service"]["state_dir"] = str(folder)
    data["record"].update(tlog=f"mavlink-{rover_id}.tlog", max_bytes=1 << 40)
    cfg = parse_config(data, f"fleet rover {rover_id}")
    if not foxglove_available():
        return cfg, None
    from smz_rover.telemetry.foxglove_sink import FoxgloveSink

    mcap = str(folder / f"telemetry-{rover_id}.mcap")
    return cfg, FoxgloveSink(rover_id, mcap_path=mcap, max_bytes=1 << 40)


def _recorder(run: RoverRun) -> Callable[[float, Decision, Command | None], None]:
    def on_tick(now: float, decision: Decision, cmd: Command | None) -> None:
        ap = run.ap
        if ap is None or run.outcome is not None:
            return  # after its outcome a rover only parks (or drifts): not its run any more
        record_tick(ap, now, decision, cmd, run.rows, run.engagements)
        if run.sink is not None:
            run.sink.offer_world(now, ap.world.geometry_at(now), run.moving_world)
        moving = abs(ap.vehicle.speed) > STILL_SPEED_M_S or decision.action is Action.IDLE
        run.still_since = math.inf if moving else min(run.still_since, now)

    return on_tick


def _update_outcome(run: RoverRun, t: float, timeout: float) -> None:
    if run.outcome is not None:
        return
    assert run.ap is not None and run.service is not None
    if run.ap.collision is not None:
        run.outcome = "collision"
    elif run.service.reached:
        run.outcome = "reached"
    elif t >= timeout:
        run.outcome = "stopped" if t - run.still_since >= STILL_FOR_S else "timeout"


def _age_stats(ages: list[float]) -> dict[str, float]:
    if not ages:
        return {"count": 0}
    ordered = sorted(ages)
    return {
        "count": len(ordered),
        "median": statistics.median(ordered),
        "p95": ordered[min(len(ordered) - 1, int(0.95 * len(ordered)))],
        "max": ordered[-1],
    }


def _fleet_result(
    fleet: FleetScenario,
    runs: list[RoverRun],
    pairs: list[tuple[int, int]],
    pair_min: dict[tuple[int, int], tuple[float, float]],
    separation: list[tuple[float, float, float, str]],
    collision: list[dict[str, Any]],
    t_end: float,
    wall: float,
    pacing: Pacing,
    late_deliveries: int,
    endpoint: str,
    baseline: FleetResult | None,
) -> FleetResult:
    results = []
    for run in runs:
        assert run.ap is not None and run.service is not None
        # A rover whose run was cut short by a collision between two others: aborted.
        outcome = run.outcome or ("aborted" if collision else "timeout")
        run.outcome = outcome
        results.append(
            _result(
                run.scenario,
                run.cfg,
                run.service,
                run.ap,
                run.rows,
                run.engagements,
                outcome,
                wall,
                None,
            )
        )
    table: dict[str, dict[str, float]] = {}
    worst: tuple[float, tuple[int, int]] = (math.inf, pairs[0])
    respected = True
    for p in pairs:
        d, when = pair_min[p]
        a, b = runs[p[0]], runs[p[1]]
        footprints = a.footprint_m + b.footprint_m
        # Each service keeps its own B_S from the other's grown footprint: the pair's
        # certificate is the smaller of the two.
        b_s = min(a.safety_margin_m, b.safety_margin_m)
        table[f"{a.rover_id}-{b.rover_id}"] = {
            "min_distance_m": d,
            "min_gap_m": d - footprints,
            "footprints_m": footprints,
            "required_gap_m": b_s,
            "t": when,
        }
        respected = respected and d - footprints >= b_s
        if d - footprints < worst[0]:
            worst = (d - footprints, p)
    wp = worst[1]
    w = table[f"{runs[wp[0]].rover_id}-{runs[wp[1]].rover_id}"]
    outcomes = [r.outcome for r in runs]
    if "collision" in outcomes:
        outcome = "collision"
    elif all(o == "reached" for o in outcomes):
        outcome = "reached"
    elif "timeout" in outcomes:
        outcome = "timeout"
    else:
        outcome = "stopped"
    sim_time = t_end
    result = FleetResult(
        name=fleet.name,
        outcome=outcome,
        fleet_enabled=all(r.cfg.fleet.enabled for r in runs),
        ids=[r.rover_id for r in runs],
        duration_s=max((r.duration_s for r in results), default=0.0),
        min_distance_m=w["min_distance_m"],
        min_gap_m=w["min_gap_m"],
        min_pair=[runs[wp[0]].rover_id, runs[wp[1]].rover_id],
        min_t=w["t"],
        required_gap_m=w["required_gap_m"],
        respected=respected,
        collision=collision[0] if collision else None,
        pairs=table,
        telemetry_age_s={r.rover_id: _age_stats(r.ages) for r in runs},
        inject_delay_s={r.rover_id: r.delay_s for r in runs if r.delay_s > 0.0},
        sim_time_s=sim_time,
        wall_time_s=wall,
        real_time_factor=sim_time / wall if wall > 0 else math.inf,
        max_real_time_factor=pacing.max_real_time_factor,
        delivery_wait_s=pacing.delivery_wait_s,
        late_deliveries=late_deliveries,
        router=endpoint,
        rovers=results,
        separation=separation,
    )
    if baseline is not None:
        result.delay = delay_report(result, baseline)
    return result


def delay_report(result: FleetResult, baseline: FleetResult) -> dict[str, Any]:
    """How much the minimum gap lost to the injected delay (positive = closer)."""
    return {
        "injected_s": dict(result.inject_delay_s),
        "baseline_min_gap_m": baseline.min_gap_m,
        "min_gap_m": result.min_gap_m,
        "degradation_m": baseline.min_gap_m - result.min_gap_m,
        "baseline_min_distance_m": baseline.min_distance_m,
        "min_distance_m": result.min_distance_m,
        "baseline_outcome": baseline.outcome,
        "outcome": result.outcome,
    }


# -- outputs -----------------------------------------------------------------------------


def write_fleet_outputs(
    result: FleetResult, fleet: FleetScenario, out_dir: FsPath, plot: bool = True
) -> None:
    """summary.json (the fleet's and each rover's), trajectory-<id>.csv per rover,
    separation.csv (the closest pair at every tick) and trajectory.png (all rovers)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(
        json.dumps(_finite(result.summary()), indent=2) + "\n", encoding="utf-8"
    )
    for rid, run in zip(result.ids, result.rovers, strict=True):
        with open(out_dir / f"trajectory-{rid}.csv", "w", newline="", encoding="utf-8") as fh:
            out = csv.writer(fh)
            out.writerow(TRAJECTORY_FIELDS)
            for row in run.rows:
                out.writerow([_cell(getattr(row, name)) for name in TRAJECTORY_FIELDS])
    with open(out_dir / "separation.csv", "w", newline="", encoding="utf-8") as fh:
        out = csv.writer(fh)
        out.writerow(SEPARATION_FIELDS)
        for sep in result.separation:
            out.writerow([_cell(v) for v in sep])
    if plot:
        from smz_rover.scenario.plots import plot_fleet

        plot_fleet(fleet, result, out_dir / "trajectory.png")


def one_line(result: FleetResult) -> str:
    """The fleet's result for people, one line (CLI and logs)."""
    per = ", ".join(
        f"{rid} {r.outcome} {r.duration_s:.1f} s"
        for rid, r in zip(result.ids, result.rovers, strict=True)
    )
    text = (
        f"{result.name} (fleet {'on' if result.fleet_enabled else 'off'}): {result.outcome}; "
        f"{per}; min distance {result.min_distance_m:.3f} m "
        f"({'-'.join(result.min_pair)} at t = {result.min_t:.2f} s), gap beyond footprints "
        f"{result.min_gap_m:.3f} m vs B_S {result.required_gap_m:g}: "
        f"{'respected' if result.respected else 'NOT respected'}; "
        f"{result.real_time_factor:.1f}x real time"
    )
    if result.delay is not None:
        d = result.delay
        text += (
            f"; delay {d['injected_s']}: min gap {d['min_gap_m']:.3f} m vs "
            f"{d['baseline_min_gap_m']:.3f} m without, degraded by {d['degradation_m']:.3f} m"
        )
    return text


def injected_delays(fleet: FleetScenario, overrides: dict[str, float] | None) -> dict[str, float]:
    """Every rover's ``telemetry.inject_delay_s``: the file's, then ``overrides``."""
    out = {
        rid: float(fleet.rover_extras(i)["telemetry"].get("inject_delay_s", 0.0))
        for i, rid in enumerate(fleet.ids)
    }
    out.update(overrides or {})
    return out


async def run_fleet_compared(
    fleet: FleetScenario, *, inject_delay: dict[str, float] | None = None, **kwargs: Any
) -> FleetResult:
    """``run_fleet``; when a delay is injected, first the same run without any, so the
    summary's ``delay`` block says what the delay cost."""
    delays = injected_delays(fleet, inject_delay)
    baseline = None
    record_dir = kwargs.pop("record_dir", None)  # the run itself records, not its baseline
    if any(d > 0.0 for d in delays.values()):
        baseline = await run_fleet(fleet, inject_delay=dict.fromkeys(delays, 0.0), **kwargs)
    return await run_fleet(
        fleet, inject_delay=delays, baseline=baseline, record_dir=record_dir, **kwargs
    )


def batch_summary(result: FleetResult) -> dict[str, Any]:
    """The summary with the columns of a batch table filled in for the whole fleet."""
    summary = result.summary()
    rovers = result.rovers
    summary.update(
        min_clearance_m=min(r.min_clearance_m for r in rovers),
        max_wheel_ratio=max(r.max_wheel_ratio for r in rovers),
        path_length_m=sum(r.path_length_m for r in rovers),
        r_s_m=max(r.r_s_m for r in rovers),
    )
    return summary
