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

The clock is ``fleet_clock``, the network ``fleet_network``, the referee (outcomes,
separations, the result) ``fleet_referee``; the records are ``results``' and the
files ``outputs``'.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path as FsPath
from typing import Any

from smz_rover.app import make_telemetry
from smz_rover.config import Config, ConfigError, foxglove_available, parse_config
from smz_rover.core.guidance import Command
from smz_rover.mavlink.link import MavLink
from smz_rover.scenario.fleet_clock import Pacing, TickBarrier
from smz_rover.scenario.fleet_network import FleetView, open_router, rover_config
from smz_rover.scenario.fleet_referee import (
    RoverRun,
    closest_approach,
    fleet_result,
    update_outcome,
)
from smz_rover.scenario.fleet_security import FleetSecurity
from smz_rover.scenario.results import FleetResult
from smz_rover.scenario.runner import STILL_SPEED_M_S, record_tick
from smz_rover.service.daemon import Service
from smz_rover.service.supervisor import Action, Decision
from smz_rover.sim.autopilot import Autopilot
from smz_rover.sim.run import run_sim
from smz_rover.telemetry.fanout import TelemetryFanout
from smz_rover.telemetry.publisher import TelemetryPublisher
from smz_rover.world.model import FleetScenario

log = logging.getLogger(__name__)

# Wall time a barrier waits for a released state to reach every subscriber: long
# enough for zenoh on a loaded two-core machine, short enough that a state lost on the
# way costs little (it is not waited for again; ``late_deliveries`` counts it).
DEFAULT_DELIVERY_WAIT_S = 0.25
POLL_S = 0.002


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
                d, s = closest_approach(last_pos[i], pos[i], last_pos[j], pos[j])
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
            update_outcome(run, t, timeout)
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
    return fleet_result(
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


# -- outputs -----------------------------------------------------------------------------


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
