"""The guidance controller: what the supervisor decides on, the guidance step, and the
last guards on its setpoint (wheel limits, the autopilot's turn rate).

No I/O and no clock of its own: every method takes ``now``; the setpoint it returns
is sent by the service.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from smz_rover.config import Config
from smz_rover.core.design import DesignReport
from smz_rover.core.fleet import FleetParams, follow_gap, follow_speed, neighbour_impacts
from smz_rover.core.guidance import Command, GuidanceState, Pose, initial_state, step
from smz_rover.core.law import within_wheel_limits
from smz_rover.core.params import GuidanceParams
from smz_rover.core.path import Path
from smz_rover.core.readings import relative
from smz_rover.core.safety import FloatArray, Shadows, concat_shadows, shadows
from smz_rover.core.smz import SmzState, wound
from smz_rover.service.fleet import fleet_stamp, to_neighbours
from smz_rover.service.planning import PlanningWorker, ScanInput, Snapshot, governed_params
from smz_rover.service.reports import Counters
from smz_rover.service.sensing import PoseTracker, RangeTracker
from smz_rover.service.supervisor import Inputs

FAULT_HOLDOFF_S = 1.0  # a guidance fault stops the rover for at least this long
# A plan older than this many re-planning periods is not tracked (the mission path is).
PLAN_STALE_PERIODS = 3.0
NO_ROUTE = ("enclosed", "goal_blocked")

Neighbours = Callable[[], list[dict[str, Any]]]  # other rovers' states (telemetry)


@dataclass(frozen=True)
class Outcome:
    """One drive step: ``cmd`` None after a guidance fault (send a stop)."""

    cmd: Command | None
    u: float = 0.0
    r: float = 0.0
    points: Any = None  # the readings used, world (x, y)
    avoid_changed: bool = False  # the SMZ engaged or released at this step
    plan_event: str | None = None  # the planner's route was lost or found at this step


class GuidanceController:
    def __init__(
        self,
        cfg: Config,
        design: DesignReport,
        pose: PoseTracker,
        ranges: RangeTracker,
        counters: Counters,
        log: logging.Logger,
        lockstep: bool,
        planner: PlanningWorker | None = None,
    ) -> None:
        self.cfg = cfg
        self.design = design
        self.period = 1.0 / cfg.guidance.rate_hz
        self.pose = pose
        self.ranges = ranges
        self.counters = counters
        self.log = log
        self.lockstep = lockstep
        self.path: Path | None = None
        self.gstate: GuidanceState | None = None
        self.reached = False
        self.last_command: Command | None = None
        self.guidance_fault: str | None = None
        self.fault_until = -math.inf
        self.fleet = (
            FleetParams(cfg.vehicle.footprint_radius_m, cfg.fleet.range_m, cfg.fleet.max_age_s)
            if cfg.fleet.enabled
            else None
        )
        self.fleet_in_view = 0  # other rovers in the last step's readings
        self.fleet_channel_up = False  # the telemetry session carrying their states
        self.planner = planner
        self.plan: Snapshot | None = None  # the plan being tracked (None: the mission path)
        self.plan_status: str | None = None
        self.plan_timeout_s = (
            PLAN_STALE_PERIODS / cfg.planner.replan_hz if planner is not None else 0.0
        )
        self._offered_t = -math.inf
        self.moving_seen_t = -math.inf  # a moving object last tracked (at a new plan)

    def set_path(self, path: Path) -> None:
        self.path = path
        self.gstate = None  # re-initialised at the closest point on the next drive
        self.reached = False
        self.plan = None
        if self.planner is not None:
            self.planner.set_mission(path)

    def restart(self) -> None:
        """Start the virtual target afresh on the next drive (engaged anew, pose
        re-acquired, autopilot restarted)."""
        self.gstate = None
        self.plan = None

    def inputs(
        self,
        now: float,
        *,
        link_up: bool,
        guided: bool,
        armed: bool,
        latency_s: float,
        sensors_reach: bool,
        neighbours: Neighbours | None,
    ) -> Inputs:
        """What the supervisor decides on at ``now``; ages include the link latency."""
        return Inputs(
            link_up=link_up,
            guided=guided,
            armed=armed,
            # Ages include the measured link latency (see service/latency.py).
            pose_age_s=self.pose.age(now) + latency_s,
            pose_timeout_s=self.cfg.service.pose_timeout_s,
            stale_ranges=tuple(
                self.ranges.stale_sources(now + latency_s, self.cfg.service.range_timeout_s)
            ),
            sensors_reach=sensors_reach,
            path_ready=self.path is not None,
            reached=self.reached,
            guidance_fault=self.guidance_fault if now < self.fault_until else None,
            fleet_enabled=self.fleet is not None,
            fleet_channel_up=self.fleet_channel_up,
            fleet_silent_s=self.fleet_silent_s(now, neighbours),
            fleet_max_age_s=self.cfg.fleet.max_age_s,
        )

    def fleet_silent_s(self, now: float, neighbours: Neighbours | None) -> float | None:
        """Age of the freshest state of any other rover (fleet on and one heard), on the
        fleet's clock: what the supervisor's fleet-silence failsafe reads."""
        if self.fleet is None or neighbours is None:
            return None
        stamps = [float(st["stamp"]) for st in neighbours()]
        if not stamps:
            return None
        return max(fleet_stamp(now, self.lockstep) - max(stamps), 0.0)

    def drive(
        self,
        now: float,
        params: GuidanceParams,
        latency_s: float,
        neighbours: Neighbours | None,
    ) -> Outcome:
        """One guidance step at ``now`` with ``params`` (r_S grown for the latency) and
        the setpoint after the last guards."""
        assert self.path is not None
        range_timeout = self.cfg.service.range_timeout_s
        pose = self.pose.planar(now)
        points = self.ranges.world_points(now, range_timeout)
        rover_from = None
        follow = math.inf  # no rover to follow
        track, cruise, plan_event = self.path, None, None
        if self.planner is not None:
            self._offer(now, pose, params)
            self.planner.poll(now)
            track, params, cruise, plan_event = self._planned(now, pose, params)
        # The fleet block is inside the guidance's try, so that a fault in it (e.g. a
        # neighbour's state that overflows core.fleet) stops the rover like any
        # guidance fault, instead of escaping the tick with no setpoint sent at all.
        try:
            if self.fleet is not None and neighbours is not None:
                # Other rovers enter the readings after the sensors' impacts (core.fleet).
                others = to_neighbours(neighbours(), self.pose.origin)
                stamp = fleet_stamp(now, self.lockstep)
                rovers, self.fleet_in_view = neighbour_impacts(
                    pose.x, pose.y, others, stamp, self.fleet
                )
                if self.fleet_in_view:
                    rover_from = len(points)
                    points = np.concatenate([points, rovers])
                    # Behind a slower rover going our way: follow it, beyond the SMZ's reach.
                    cruise = params.limits.cruise_speed_m_s
                    gap = follow_gap(params.r_s_m, params.limits.safety_margin_m)
                    follow = follow_speed(
                        pose.x, pose.y, pose.psi, others, stamp, self.fleet, gap, cruise
                    )
            if self.gstate is None:
                self.gstate = initial_state(track, pose)
            bearings, distances = relative(points, pose)
            self.gstate, cmd = step(
                params,
                track,
                self.gstate,
                pose,
                bearings,
                distances,
                self.period,
                rover_from,
                cruise_m_s=cruise,
                follow_m_s=follow,
                sectors=self._shadows(now, params, pose, bearings, distances, rover_from),
                velocity=self.pose.body_velocity(),
                # The pose is this old, and the command takes up to a round trip to act.
                dead_time_s=self.pose.age(now) + max(latency_s, self.cfg.guidance.link_latency_s),
            )
        except Exception as exc:  # a fault in the guidance: stop now, retry in a second
            self.counters.guidance_faults += 1
            self.guidance_fault = type(exc).__name__
            self.fault_until = now + FAULT_HOLDOFF_S  # latched: no stop/go chatter
            self.gstate = None  # restart the guidance afresh, not from the state that failed
            self.log.exception("guidance fault")
            return Outcome(None)
        u, r, clipped = within_wheel_limits(cmd.u, cmd.r, params.vehicle)
        if clipped:
            self.counters.clipped_setpoints += 1
        if cmd.turn_capped:
            self.counters.turn_rate_capped += 1
        if cmd.reached and self.plan is not None and not self.plan.final:
            # At the end of a route short of the mission's end (the mouth of an enclosed
            # goal): stopped there, not done; the next plan takes the rover on.
            self.gstate = replace(self.gstate, reached=False)
        elif cmd.reached:
            self.reached = True  # the core already commands zero
        was_avoiding = self.last_command is not None and self.last_command.sigma_oa
        self.last_command = cmd
        return Outcome(cmd, u, r, points, cmd.sigma_oa != was_avoiding, plan_event)

    def _offer(self, now: float, pose: Pose, params: GuidanceParams) -> None:
        """Hand the planner the readings once per new scan (never waits for it)."""
        assert self.planner is not None and self.path is not None
        r = self.ranges
        stamp = max([r.lidar_t, *r.rangefinder_t.values()])
        if stamp == self._offered_t:
            return
        self._offered_t = stamp
        rows = r.world_sectors(now, self.cfg.service.range_timeout_s)
        extra = max(params.limits.lag_s - self.cfg.lag_s, 0.0)  # the latency's growth
        mission_s = self.path.closest_s(pose.x, pose.y)
        self.planner.offer(ScanInput(now, pose.x, pose.y, rows, mission_s, extra))

    def _planned(
        self, now: float, pose: Pose, params: GuidanceParams
    ) -> tuple[Path, GuidanceParams, float | None, str | None]:
        """The path to track, the parameters and speed to track it with, and an event:
        the latest plan while it is fresh (its governed speed and r_S), else the
        mission path as without a planner."""
        assert self.planner is not None and self.path is not None
        snap = self.planner.latest
        if snap is not None and (snap.path is None or now - snap.made_at > self.plan_timeout_s):
            snap = None  # stale, or no route of two points
        status = snap.status if snap is not None else None
        event = None
        if status != self.plan_status:
            if status in NO_ROUTE:
                event = f"planner: {status}, stopping at the mouth"
            elif self.plan_status in NO_ROUTE and status is not None:
                event = "planner: route found"
            self.plan_status = status
        if snap is None or snap.path is None:
            if self.plan is not None:  # back on the mission path, from where the rover is
                self.plan = None
                if self.gstate is not None:
                    s = self.path.closest_s(pose.x, pose.y)
                    self.gstate = replace(self.gstate, s=s, reached=False)
            return self.path, params, None, event
        if snap is not self.plan:
            self.plan = snap
            if self.gstate is not None:
                # planner.release_wound_smz: an SMZ held engaged by its wind gate alone
                # (psi_OA wound more than pi/2 from psi_PF: SPEC 4.4) is released at a
                # new plan: the planner chooses the way round, and a side kept from an
                # earlier route led the rover along a wall away from this one (BARN).
                # Never while a moving object is tracked or C_OA is another rover.
                s = snap.path.closest_s(pose.x, pose.y)
                smz, found, last = self.gstate.smz, self.gstate.tracks.found, self.last_command
                moving = smz.c_moving or smz.c_rover or (found is not None and found.size > 0)
                if moving:
                    self.moving_seen_t = now
                # Nor within planner.release_hold_s of one: the map holds its cells for
                # decay_s, so the plan routes round where it was (moving-crossing:
                # released 5 s after, the rover ran ahead of the pillar into it).
                recent = now - self.moving_seen_t < self.cfg.planner.release_hold_s
                held = last is not None and wound(smz.psi_oa_u, last.psi_pf)
                release = self.cfg.planner.release_wound_smz and not (moving or recent)
                if release and smz.engaged and held:
                    smz = SmzState()
                self.gstate = replace(self.gstate, s=s, reached=False, smz=smz)
        u, r_s = snap.governed(self.gstate.s if self.gstate is not None else 0.0)
        return snap.path, governed_params(params, u, r_s), u, event

    def _shadows(
        self,
        now: float,
        params: GuidanceParams,
        pose: Pose,
        bearings: FloatArray,
        distances: FloatArray,
        rover_from: int | None,
    ) -> Shadows:
        """The safety filter's shadows: each sensor's sectors from its own scan's pose;
        other rovers' points as rays from here (they move: core.safety, assumption 1)."""
        rows = self.ranges.world_sectors(now, self.cfg.service.range_timeout_s)
        margin = params.range_margin_m
        sh = shadows(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4], margin)
        if rover_from is None:
            return sh
        n = distances.shape[0] - rover_from
        rovers = shadows(
            np.full(n, pose.x),
            np.full(n, pose.y),
            bearings[rover_from:] + pose.psi,
            np.zeros(n),
            distances[rover_from:],
        )
        return concat_shadows(sh, rovers)
