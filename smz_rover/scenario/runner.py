"""Run one scenario: the simulator and the service together, in lockstep, over UDP.

The same code as production: the service's MAVLink goes through a real loopback
socket to the simulator; only the clock differs (the service follows the
simulator's time). Both run in one asyncio loop of one process, which keeps a
run reproducible and lets the runner read the simulator's ground truth at every
guidance tick (the simulator is paused, waiting for the tick's TIMESYNC reply).
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path as FsPath
from typing import Any

from smz_rover.config import Config, foxglove_available, parse_config
from smz_rover.core.guidance import TARGET_NONE, Command
from smz_rover.mavlink.protocol import mode_name
from smz_rover.scenario.results import PlanTrace, RunResult, TickRow
from smz_rover.service.daemon import Service
from smz_rover.service.planning import Snapshot, governor_table
from smz_rover.service.supervisor import Action, Decision
from smz_rover.sim.autopilot import Autopilot
from smz_rover.sim.run import run_sim
from smz_rover.world.model import Scenario

log = logging.getLogger(__name__)

STILL_SPEED_M_S = 0.02
STILL_FOR_S = 10.0
TLOG_FILE = "mavlink.tlog"  # every MAVLink frame of the run (mavlogdump.py, MAVExplorer)
MCAP_FILE = "telemetry.mcap"  # the telemetry in Foxglove's schemas (foxglove-sdk)
PLANS_KEPT = 40  # the planner's routes a run keeps for trajectory.png, at most


Progress = Callable[[float, float], None]  # (sim time, timeout)


class PlanKeeper:
    """The planner's routes of a run: every k-th new plan (k doubles whenever more than
    ``keep`` are held, so they stay spread over the run), and the last snapshot."""

    def __init__(self, keep: int = PLANS_KEPT) -> None:
        self.keep = keep
        self.every = 1
        self.seen = 0
        self.plans: list[PlanTrace] = []
        self.last: Snapshot | None = None

    def offer(self, snap: Snapshot | None) -> None:
        if snap is None or snap is self.last:
            return
        self.last = snap
        if self.seen % self.every == 0:
            self.plans.append(plan_trace(snap))
            if len(self.plans) > self.keep:
                self.plans = self.plans[::2]
                self.every *= 2
        self.seen += 1

    def into(self, result: RunResult) -> RunResult:
        """``result`` with the kept routes, the last route and the last map."""
        if self.last is not None:
            result.plans = list(self.plans)
            result.final_plan = plan_trace(self.last)
            result.map_ne = [(float(n), float(e)) for n, e in self.last.occupied_ne]
            result.map_cell_m = self.last.occupied_cell_m
        return result


def plan_trace(snap: Snapshot) -> PlanTrace:
    return PlanTrace(
        snap.made_at, snap.status, [(float(n), float(e)) for n, e in snap.waypoints_ne]
    )


def run_config(scenario: Scenario, rate_hz: float | None, base: Config | None) -> Config:
    """The service config a scenario run uses: the scenario's blocks, engaged at once."""
    cfg = scenario.config(base)
    service = cfg.service.model_copy(
        update={"engage": "auto", "arm_at_start": True, "on_end": "hold", "state_dir": "."}
    )
    data = cfg.model_dump()
    data["service"] = service.model_dump()
    if rate_hz is not None:
        data["guidance"]["rate_hz"] = rate_hz
    return parse_config(data, f"scenario {scenario.name}")  # validated, (10)/(18) too


async def run_scenario(
    scenario: Scenario,
    *,
    seed: int | None = None,
    rate_hz: float | None = None,
    base_config: Config | None = None,
    progress: Progress | None = None,
    record_dir: FsPath | None = None,
    record_max_bytes: int = 1 << 40,
) -> RunResult:
    """``record_dir``: write the run's MAVLink .tlog there, and its .mcap when the
    foxglove-sdk is installed (the folder must exist), rotating at ``record_max_bytes``
    (by default one file each)."""
    scenario = scenario.effective(base_config)
    cfg = run_config(scenario, rate_hz, base_config)
    sink = None
    if record_dir is not None:
        cfg, sink = _recording(cfg, record_dir, record_max_bytes)
    period = 1.0 / cfg.guidance.rate_hz
    # The design and the planner's speed table are closed-loop simulations (seconds of
    # CPU, cached per process). Computed here, before the lockstep starts, they cannot
    # hold up its first ticks: a TIMESYNC reply later than the grace moves the service's
    # start by a tick, and the run's result would depend on the machine's load.
    cfg.design_report()
    if cfg.planner.enabled:
        governor_table(cfg)
    stop = asyncio.Event()
    ready: asyncio.Future[tuple[Autopilot, int]] = asyncio.get_running_loop().create_future()

    def on_ready(ap: Autopilot, link: Any) -> None:
        addr = link.local_address
        ready.set_result((ap, addr[1]))

    wall0 = time.perf_counter()
    sim_task = asyncio.create_task(
        run_sim(
            scenario,
            "udpin:127.0.0.1:0",
            seed=seed,
            # A scenario's world (moving obstacles) is timed from the start: the
            # autopilot has its EKF origin at once, as after a warm boot.
            ekf_origin_delay_s=0.0,
            lockstep_period_s=period,
            duration_s=scenario.timeout_s + 2 * period,
            stop=stop,
            on_ready=on_ready,
        )
    )
    waiting: set[asyncio.Future[Any]] = {ready, sim_task}
    await asyncio.wait(waiting, return_when=asyncio.FIRST_COMPLETED)
    if not ready.done():
        sim_task.result()  # the simulator failed before it was ready: raise its error
    ap, port = ready.result()
    cfg = cfg.model_copy(
        update={"mavlink": cfg.mavlink.model_copy(update={"endpoint": f"udpout:127.0.0.1:{port}"})}
    )
    rows: list[TickRow] = []
    engagements: list[dict[str, float]] = []
    ended: list[str] = []
    still_since: list[float] = [math.inf]

    moving_world = any(
        ob.vanish_s < math.inf or ob.appear_s > 0 or any(ob.velocity)
        for ob in scenario.world.obstacles
    )

    plans = PlanKeeper()

    def on_tick(now: float, decision: Decision, cmd: Command | None) -> None:
        record_tick(ap, now, decision, cmd, rows, engagements)
        if service.planning is not None:
            plans.offer(service.planning.latest)
        if sink is not None:
            sink.offer_world(now, ap.world.geometry_at(now), moving_world)
        speed = ap.vehicle.speed
        if progress is not None:
            progress(now, scenario.timeout_s)
        moving = abs(speed) > STILL_SPEED_M_S or decision.action is Action.IDLE
        still_since[0] = math.inf if moving else min(still_since[0], now)
        if ended:
            return
        if ap.collision is not None:
            ended.append("collision")
        elif service.reached:
            ended.append("reached")
        elif now >= scenario.timeout_s:
            stuck = now - still_since[0] >= STILL_FOR_S
            ended.append("stopped" if stuck else "timeout")
        if ended:
            stop.set()
            service.request_stop()

    service = Service(
        cfg, lockstep=True, on_tick=on_tick, logger=log.getChild(scenario.name), telemetry=sink
    )
    svc_task = asyncio.create_task(service.run())
    try:
        await sim_task
    finally:
        service.request_stop()
        await svc_task
    wall = time.perf_counter() - wall0
    outcome = ended[0] if ended else ("collision" if ap.collision else "timeout")
    result = run_result(scenario, cfg, service, ap, rows, engagements, outcome, wall, seed)
    return plans.into(result)


def _recording(cfg: Config, record_dir: FsPath, max_bytes: int) -> tuple[Config, Any]:
    """The run's config with record.tlog in ``record_dir``, and the MCAP sink (None
    without the foxglove-sdk: then the run says so and writes the .tlog only)."""
    folder = str(record_dir.resolve())
    data = cfg.model_dump()
    data["service"]["state_dir"] = folder  # record paths live in the state directory
    data["record"]["tlog"] = TLOG_FILE
    data["record"]["max_bytes"] = max_bytes
    cfg = parse_config(data, "scenario run")
    if not foxglove_available():
        log.warning(
            "no %s: foxglove-sdk is not installed (pip install 'smz-rover[record]')", MCAP_FILE
        )
        return cfg, None
    from smz_rover.telemetry.foxglove_sink import FoxgloveSink

    sink = FoxgloveSink(
        cfg.vehicle_id,
        mcap_path=str(record_dir.resolve() / MCAP_FILE),
        max_bytes=max_bytes,
        logger=log.getChild("foxglove"),
    )
    return cfg, sink


def record_tick(
    ap: Autopilot,
    now: float,
    decision: Decision,
    cmd: Command | None,
    rows: list[TickRow],
    engagements: list[dict[str, float]],
) -> None:
    """Append the tick's row (the simulator's truth beside the service's command) and,
    when the SMZ engages, its impact point (also used by the fleet runner)."""
    v = ap.vehicle
    # The lowest clearance over the physics steps since the previous row (issue 15:
    # one sample per tick missed the dips between ticks, 10 cm apart at 2 m/s).
    clearance = ap.take_min_clearance()
    avoiding = bool(cmd is not None and cmd.sigma_oa)
    newly = avoiding and (not rows or not rows[-1].avoiding)
    if newly and cmd is not None and cmd.c_oa is not None:
        engagements.append({"t": now, "north": cmd.c_oa[1], "east": cmd.c_oa[0]})
    rows.append(
        TickRow(
            t=now,
            north=v.north,
            east=v.east,
            heading_deg=math.degrees(v.heading) % 360.0,
            u=v.speed,
            r=v.yaw_rate,
            w_left=v.w_left,
            w_right=v.w_right,
            avoiding=avoiding,
            clearance=clearance,
            action=decision.action.value,
            mode=mode_name(ap.mode),
            target=cmd.target if cmd is not None else TARGET_NONE,
            side=cmd.side if cmd is not None else 0,
            c_oa_north=cmd.c_oa[1] if cmd is not None and cmd.c_oa else None,
            c_oa_east=cmd.c_oa[0] if cmd is not None and cmd.c_oa else None,
            smz_distance=cmd.smz_distance if cmd is not None and cmd.sigma_oa else None,
            cross_track=cmd.y1 if cmd is not None else None,
            s=cmd.s if cmd is not None else None,
        )
    )


def run_result(
    scenario: Scenario,
    cfg: Config,
    service: Service,
    ap: Autopilot,
    rows: list[TickRow],
    engagements: list[dict[str, float]],
    outcome: str,
    wall: float,
    seed: int | None,
) -> RunResult:
    design = service.design
    w_max = cfg.vehicle.wheel_speed_max_rad_s
    travelled = 0.0
    for a, b in itertools.pairwise(rows):
        travelled += math.hypot(b.north - a.north, b.east - a.east)
    intrusions = [design.r_s_m - r.smz_distance for r in rows if r.smz_distance is not None]
    sim_time = ap.now
    return RunResult(
        name=scenario.name,
        outcome=outcome,
        duration_s=rows[-1].t if rows else 0.0,
        min_clearance_m=min((r.clearance for r in rows), default=math.inf),
        max_wheel_ratio=max(
            (max(abs(r.w_left), abs(r.w_right)) / w_max for r in rows), default=0.0
        ),
        r_s_m=design.r_s_m,
        y_max_m=design.y_max_m,
        intrusion_bound_m=design.intrusion_bound_m,
        max_intrusion_m=max(intrusions, default=0.0),
        path_length_m=travelled,
        avoid_fraction=sum(r.avoiding for r in rows) / max(len(rows), 1),
        ticks=service.counters.ticks,
        late_ticks=service.counters.late_ticks,
        setpoints=service.counters.setpoints,
        seed=scenario.seed if seed is None else seed,
        sim_time_s=sim_time,
        wall_time_s=wall,
        real_time_factor=sim_time / wall if wall > 0 else math.inf,
        contacts_moving=int(ap.collision is not None and ap.collision_speed > STILL_SPEED_M_S),
        contacts_stopped=int(ap.collision is not None and ap.collision_speed <= STILL_SPEED_M_S),
        engagements=engagements,
        safety_margin_m=cfg.guidance.safety_margin_m,
        rows=rows,
    )
