"""The guidance service: one MAVLink link, a pose-synchronised fixed-rate loop, failsafes.

Imperative shell around the pure core. Everything runs on the asyncio event loop
and every wait goes through the clock (monotonic in production, the simulator's
in lockstep), so the same code runs a rover and a reproducible scenario.

``Service`` wires its parts together, each with its own module and tests:
- ``autopilot.AutopilotConnection``: heartbeat, boot detection, streams, ACKs, commands;
- ``latency.LatencyMonitor``: TIMESYNC round trips and r_S grown for the latency;
- ``scheduler.TickScheduler``: when ticks run (pose-synchronised, phase-locked);
- ``controller.GuidanceController``: the supervisor's inputs, the step, the last guards;
- ``reports``: the telemetry state and the status, built from what the parts know.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import signal
import time
from collections.abc import Callable
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from smz_rover import __version__
from smz_rover.config import Config, ConfigError, check_admissible, record_path
from smz_rover.core.angles import psi_to_heading_ned
from smz_rover.core.design import DesignReport
from smz_rover.core.guidance import Command
from smz_rover.core.path import Path
from smz_rover.mavlink.endpoint import Endpoint, parse_endpoint
from smz_rover.mavlink.link import MavLink
from smz_rover.mavlink.protocol import RoverMode, is_autopilot_heartbeat
from smz_rover.mavlink.tlog import TlogRecorder
from smz_rover.service.autopilot import AutopilotConnection, signing_key
from smz_rover.service.clock import Clock, LockstepClock, MonotonicClock, every
from smz_rover.service.controller import GuidanceController
from smz_rover.service.fleet import fleet_stamp
from smz_rover.service.latency import LatencyMonitor
from smz_rover.service.mission import MissionDownload
from smz_rover.service.notify import Notifier
from smz_rover.service.planning import PlanningWorker, Snapshot
from smz_rover.service.reports import Counters, Situation, status_report, telemetry_state
from smz_rover.service.scheduler import LoopStats, TickScheduler
from smz_rover.service.sensing import PoseTracker, RangeTracker
from smz_rover.service.statefile import StateWriter
from smz_rover.service.streams import CHECK_PERIOD_S
from smz_rover.service.supervisor import REASON_END, Action, Decision, decide

__all__ = ["Counters", "LoopStats", "Service", "Telemetry", "fault_hang_after_ticks"]

SEV_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
SEV_WARNING = mavlink.MAV_SEVERITY_WARNING
SEV_NOTICE = mavlink.MAV_SEVERITY_NOTICE
SEV_INFO = mavlink.MAV_SEVERITY_INFO
RANGE_KINDS = ("OBSTACLE_DISTANCE", "DISTANCE_SENSOR")


class Telemetry(Protocol):
    """What the service needs of a telemetry publisher (the telemetry package)."""

    def start(self) -> bool: ...
    def offer_state(self, state: dict[str, Any]) -> None: ...
    def offer_ranges(self, points_ne: Any) -> None: ...
    def offer_plan(self, snapshot: Snapshot | None) -> None: ...  # the planner's latest
    def publish_path(self, polyline_ne: list[tuple[float, float]], closed: bool) -> None: ...
    def event(self, kind: str, text: str, **fields: Any) -> None: ...
    def set_status_provider(self, fn: Callable[[], dict[str, Any]]) -> None: ...
    def neighbours(self) -> list[dict[str, Any]]: ...  # other rovers' states (fleet)
    def fleet_counters(self) -> dict[str, int]: ...  # received, not_own, ... (fleet)
    def close(self) -> None: ...


def tlog_recorder(
    cfg: Config, lockstep: bool, now: Callable[[], float], log: logging.Logger
) -> TlogRecorder | None:
    """record.tlog: every MAVLink frame, stamped in Unix time (in lockstep the
    simulator's time from the wall clock at start, so a replay has its pace)."""
    rec = cfg.record
    path = record_path(cfg, rec.tlog) if rec.tlog is not None else None
    if path is None:
        return None
    clock_us = None
    if lockstep:
        epoch = time.time()
        clock_us = lambda: int((epoch + now()) * 1e6)  # noqa: E731
    return TlogRecorder(
        path, max_bytes=rec.max_bytes, keep=rec.keep, clock_us=clock_us, logger=log.getChild("tlog")
    )


def situation(d: Decision, ap: AutopilotConnection, latency: LatencyMonitor) -> Situation:
    return Situation(
        mode=ap.mode_text(),
        armed=ap.armed,
        link_up=ap.up,
        action=d.action.value,
        reason=d.reason,
        failsafe=d.is_failsafe,
        r_s_m=latency.params.r_s_m,
    )


class Service:
    def __init__(
        self,
        cfg: Config,
        *,
        lockstep: bool = False,
        logger: logging.Logger | None = None,
        notifier: Notifier | None = None,
        telemetry: Telemetry | None = None,
        hang_after_ticks: int | None = None,
        on_tick: Callable[[float, Decision, Command | None], None] | None = None,
        write_state: bool = False,
    ) -> None:
        self.cfg = cfg
        self.log = logger or logging.getLogger("smz_rover.service")
        self.lockstep = lockstep
        self.notifier = notifier or Notifier({})
        self.telemetry = telemetry
        self._hang_after = hang_after_ticks
        self._on_tick = on_tick  # an observer (the scenario runner records each tick)
        vehicle, gains = cfg.vehicle.core(), cfg.gains()
        check_admissible(vehicle, gains, cfg.limits())  # (10) and (18), whoever built the config
        self.design: DesignReport = cfg.design_report()
        self.period = 1.0 / cfg.guidance.rate_hz
        self.counters = Counters()
        # The jump gate's speed bound: twice the top speed R w_max (docs/service.md).
        top_speed = vehicle.wheel_radius_m * vehicle.wheel_speed_max_rad_s
        self.pose = PoseTracker(2.0 * top_speed, on_reacquired=self._pose_reacquired)
        self.ranges = RangeTracker(cfg.sensors)
        self.clock: Clock = LockstepClock()
        # Config mistakes found here are one-line ConfigErrors (exit code 2), raised
        # before anything is opened, like the ones load_config finds.
        try:
            self.endpoint: Endpoint = parse_endpoint(cfg.mavlink.endpoint)
        except ValueError as exc:
            raise ConfigError(f"mavlink.endpoint: {exc}") from None
        self._key = signing_key(cfg)
        ep = cfg.sensors.lidar.endpoint
        try:
            self.range_endpoint: Endpoint | None = parse_endpoint(ep) if ep else None
        except ValueError as exc:
            raise ConfigError(f"sensors.lidar.endpoint: {exc}") from None
        self.range_link: MavLink | None = None
        # Only `smz-rover run` writes its state directory; embedded services (the
        # scenario runner, the demo, tests) write nothing.
        self._state = (
            StateWriter(cfg.service.state_dir, self.status, self.log) if write_state else None
        )
        self.tlog = tlog_recorder(cfg, lockstep, lambda: self.clock.now(), self.log)

        # The parts.
        self.ap = AutopilotConnection(cfg, self.log, self.counters.ignored)
        self.latency = LatencyMonitor(
            cfg,
            self.design,
            cfg.guidance_params(self.design.r_s_m),
            lambda text, warn: self._event("link", text, SEV_WARNING if warn else SEV_INFO),
            self.log.info,
        )
        # The planner (issue 18), off the tick: in its process or thread, or inline in lockstep.
        self.planning = (
            PlanningWorker(
                cfg,
                self.log.getChild("planner"),
                inline=lockstep,
                process=cfg.planner.worker == "process",
            )
            if cfg.planner.enabled
            else None
        )
        self.guidance = GuidanceController(
            cfg,
            self.design,
            self.pose,
            self.ranges,
            self.counters,
            self.log,
            lockstep,
            self.planning,
        )
        pose_stream = self.ap.streams.streams[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
        self.scheduler = TickScheduler(
            self.period,
            lambda now: self.tick(now),  # looked up at each tick: a bench may wrap it
            lambda: pose_stream.rate_hz,
            self.log,
            self.counters,
        )
        self.loop_stats: LoopStats = self.scheduler.stats
        self.fleet = self.guidance.fleet
        self._decision = Decision(Action.IDLE, "starting")
        self._hold_requested_for: str | None = None
        self._ready_sent = False
        self._mission: MissionDownload | None = None
        self._pending_global_path: list[tuple[float, float]] | None = None
        self._stop_event: asyncio.Event | None = None
        self._exit_code = 0
        self._on_mission_message: Callable[[Any, float], None] = lambda msg, _now: (
            self._mission.on_message(msg) if self._mission is not None else None
        )
        self._handlers: dict[str, Callable[[Any, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "LOCAL_POSITION_NED": self._on_pose,
            "ATTITUDE": self._on_pose,
            "GLOBAL_POSITION_INT": self._on_pose,
            "GPS_GLOBAL_ORIGIN": self._on_origin,
            "COMMAND_ACK": self.ap.on_command_ack,
            "TIMESYNC": self._on_timesync,
            "MISSION_COUNT": self._on_mission_message,
            "MISSION_ITEM_INT": self._on_mission_message,
            "STATUSTEXT": lambda msg, _now: self.log.info(
                "autopilot says: %s", str(msg.text).rstrip("\0")
            ),
        }

    # -- what the parts know, for the outer layers ---------------------------------------

    @property
    def link(self) -> MavLink | None:
        return self.ap.link

    @property
    def measured_rates(self) -> dict[str, float]:
        return self.ap.streams.measured(self.clock.now())

    @property
    def params(self) -> Any:
        """The guidance parameters in use: r_S and the lag grown for the latency."""
        return self.latency.params

    @property
    def path(self) -> Path | None:
        return self.guidance.path

    @property
    def reached(self) -> bool:
        return self.guidance.reached

    # -- lifecycle -------------------------------------------------------------------

    async def run(self) -> int:
        """Run until SIGTERM/SIGINT or ``request_stop``; returns the exit code."""
        loop = asyncio.get_running_loop()
        self._stop_event = asyncio.Event()
        if not self.lockstep:
            self.clock = MonotonicClock(loop)
        self.ap.boot_t = self.clock.now()
        handled: list[signal.Signals] = []
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                loop.add_signal_handler(sig, self.request_stop)
                handled.append(sig)
            except (NotImplementedError, RuntimeError):
                pass  # not the main thread (tests): request_stop() is used instead
        try:
            return await self._run()
        finally:
            # Whoever owns the loop (a test, the scenario runner) gets its signals back.
            for sig in handled:
                loop.remove_signal_handler(sig)

    async def _run(self) -> int:
        assert self._stop_event is not None
        self.load_configured_path()
        if self.planning is not None:
            # Inline (lockstep) this builds the speed table now; the thread builds it
            # before its first plan, the rover tracking the mission path meanwhile.
            await asyncio.to_thread(self.planning.start)
        link = self.ap.link = MavLink(
            self.endpoint,
            source_system=self.cfg.mavlink.system_id,
            source_component=self.cfg.mavlink.component_id,
            on_message=self.on_message,
            signing_key=self._key,
            require_signing=self.cfg.mavlink.require_signing,
            on_state=self.on_transport_state,
            logger=self.log.getChild("link"),
            accept_peer=self.ap.accepts_peer,
        )
        if self.tlog is not None and await asyncio.to_thread(self.tlog.start):
            link.on_frame = self.tlog.record  # the link's only view of the recorder
        if self.telemetry is not None:
            self.telemetry.set_status_provider(self.status)
            # zenoh.open can take a while: not on the loop. The path set before is
            # already held by the publisher.
            started = await asyncio.to_thread(self.telemetry.start)
            self.guidance.fleet_channel_up = started
            if self.fleet is not None and not started:
                self.log.error(
                    "fleet: telemetry did not start; will not drive (fleet channel down)"
                )
        elif self.fleet is not None:
            self.log.error(
                "fleet: no telemetry (zenoh missing?); will not drive (fleet channel down)"
            )
        self.log.info(
            "smz-rover %s: %s, r_S = %.3f m, %.0f Hz, link %s",
            __version__,
            self.cfg.vehicle_id,
            self.design.r_s_m,
            self.cfg.guidance.rate_hz,
            self.cfg.mavlink.endpoint,
        )
        if not self.latency.sensors_reach:
            self.log.error(
                "no sensor sees 2 r_S = %.2f m towards %s deg (clockwise from the nose): "
                "will not drive",
                self.design.sensor_range_needed_m,
                ", ".join(f"{d:g}" for d in self.latency.blind_ahead),
            )
        self.notifier.notify("STATUS=waiting for the autopilot link")
        await link.start()
        if self.range_endpoint is not None:
            # Wiring (c): the lidar bridge talks to us directly; range messages only.
            self.range_link = MavLink(
                self.range_endpoint,
                source_system=self.cfg.mavlink.system_id,
                source_component=self.cfg.mavlink.component_id,
                on_message=self._on_range_link_message,
                signing_key=self._key,
                require_signing=self.cfg.mavlink.require_signing,
                logger=self.log.getChild("range_link"),
            )
            if link.on_frame is not None and self.tlog is not None:
                self.range_link.on_frame = self.tlog.record_second  # in the .tlog as link 1
            await self.range_link.start()
        self.heartbeat()  # udpout/tcp: let the autopilot (or a lockstep simulator) hear us
        self.start_chores(self.clock.now() + self.period)
        await self._stop_event.wait()
        await self._shutdown()
        return self._exit_code

    def start_chores(self, first_tick: float) -> None:
        """The periodic chores (heartbeat, housekeeping, the state file) and the tick
        schedule from ``first_tick``, on ``self.clock``; the link in ``self.ap.link``."""
        every(self.clock, 1.0, self.heartbeat, self.log)
        every(self.clock, 1.0, self.housekeeping, self.log)
        every(self.clock, CHECK_PERIOD_S, lambda: self.ap.check_streams(self.clock.now()), self.log)
        if self._state is not None:
            self._state.save_soon()
            every(self.clock, self.cfg.service.state_interval_s, self._state.save_soon, self.log)
        self.scheduler.start(self.clock, first_tick)

    def request_stop(self) -> None:
        if self._stop_event is not None and not self._stop_event.is_set():
            self.log.info("stop requested: sending a stop setpoint, then exiting")
            self._stop_event.set()

    async def _shutdown(self) -> None:
        # From here on no tick runs: link.close() awaits, and a pose arriving or a
        # deadline firing meanwhile would otherwise send a motion setpoint after the
        # stop, leaving the rover driving until the autopilot's 3 s GUIDED timeout.
        self.scheduler.stop()
        self.notifier.notify("STOPPING=1", "STATUS=stopping")
        link = self.ap.link
        if link is not None and link.connected and self._decision.action is not Action.IDLE:
            self._send_setpoint(0.0, 0.0)
            self.ap.statustext(SEV_NOTICE, "smz-rover: stopping, rover stopped")
        # After the stop: ending the planner's process can take seconds (it may be
        # building its speed table), and the rover must not drive on meanwhile.
        if self.planning is not None:
            await asyncio.to_thread(self.planning.stop)
        if link is not None:
            await link.close()
        if self.range_link is not None:
            await self.range_link.close()
        if self.tlog is not None:
            await asyncio.to_thread(self.tlog.close)  # after the final stop: it is in the log
        if self.telemetry is not None:
            await asyncio.to_thread(self.telemetry.close)  # joins its worker thread
        if self._state is not None:
            await self._state.save_final(self._exit_code)
        self.notifier.close()

    # -- path ------------------------------------------------------------------------

    def load_configured_path(self) -> None:
        pc = self.cfg.path
        if pc.source == "local" and pc.waypoints:
            self.set_path(Path(pc.waypoints, pc.fillet_radius_m, pc.closed), "config")
        elif pc.source == "global" and pc.waypoints:
            self._pending_global_path = [(float(a), float(b)) for a, b in pc.waypoints]

    def set_path(self, path: Path, source: str) -> None:
        self.guidance.set_path(path)
        self._hold_requested_for = None
        self._event("path", f"path from {source}: {path.length:.1f} m", SEV_INFO)
        if self.telemetry is not None:
            self.telemetry.publish_path(path.polyline_ne(), path.closed)

    def _latlon_path(self, points: list[tuple[float, float]], source: str) -> None:
        origin = self.pose.origin
        if origin is None:
            self._pending_global_path = points
            return
        ne = [origin.to_north_east(lat, lon) for lat, lon in points]
        try:
            self.set_path(Path(ne, self.cfg.path.fillet_radius_m, self.cfg.path.closed), source)
        except ValueError as exc:
            self._event("path", f"path from {source} refused: {exc}", SEV_WARNING)
        self._pending_global_path = None

    # -- messages --------------------------------------------------------------------

    def on_transport_state(self, up: bool) -> None:
        self.log.info("transport %s", "up" if up else "down")

    def on_message(self, msg: Any) -> None:
        """Every message the autopilot's link delivers."""
        kind = msg.get_type()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        mcfg = self.cfg.mavlink
        if src_sys != mcfg.autopilot_system_id:
            self.counters.ignored["other_system"] += 1
            return
        now = self.clock.now()
        self.counters.rx[kind] += 1
        if kind in RANGE_KINDS:
            self._on_range(msg, kind, src_comp, now)
            return
        if src_comp != mcfg.autopilot_component_id:
            if kind != "HEARTBEAT":
                self.counters.ignored["other_component"] += 1
            elif is_autopilot_heartbeat(msg):
                # A second "autopilot" in our system: never ours to follow.
                self.counters.ignored["other_autopilot"] += 1
            return
        handler = self._handlers.get(kind)
        if handler is not None:
            handler(msg, now)

    def _on_range_link_message(self, msg: Any) -> None:
        """The range-only link: OBSTACLE_DISTANCE / DISTANCE_SENSOR from the configured
        sensor components of the vehicle's system; anything else is counted and
        dropped (a setpoint path or a pose cannot come in this way)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            return
        if kind not in RANGE_KINDS:
            self.counters.ignored["range_link_other"] += 1
            return
        if msg.get_srcSystem() != self.cfg.mavlink.autopilot_system_id:
            self.counters.ignored["other_system"] += 1
            return
        self.counters.rx[kind] += 1
        self._on_range(msg, kind, msg.get_srcComponent(), self.clock.now())

    def _pose_reacquired(self) -> None:
        """A position jump was confirmed (EKF reset, reboot): the readings were placed
        in the old frame, and the virtual target belongs to the old place."""
        self.ranges.clear()
        self.guidance.restart()
        if self.planning is not None:
            self.planning.reset()
        self._event("pose", "position jump confirmed: pose re-acquired", SEV_WARNING)

    def _on_heartbeat(self, msg: Any, now: float) -> None:
        if not self.ap.on_heartbeat(msg, now):
            return
        # The link came up.
        self.heartbeat()  # announce ourselves at once (a lockstep simulator waits for it)
        self._event("link", "autopilot link up", SEV_INFO)
        if not self._ready_sent:
            self.notifier.notify("READY=1", "STATUS=autopilot link up")
            self._ready_sent = True
        self._start_session()

    def _on_pose(self, msg: Any, now: float) -> None:
        """LOCAL_POSITION_NED or ATTITUDE: half of a pose each; GLOBAL_POSITION_INT
        stands in for the first when it is absent."""
        if msg.get_type() == "GLOBAL_POSITION_INT":
            self.ap.streams.arrived(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, now)
            if (
                self.pose.on_global_position(msg, now)
                and now - self.pose.local_t > self.cfg.service.pose_timeout_s
            ):
                # local position absent: global drives the loop
                self.scheduler.pose_arrived(now, position=True)
            return
        self.observe_boot_time(msg.time_boot_ms)
        now = self.clock.now()
        if msg.get_type() == "ATTITUDE":
            if self.pose.on_attitude(msg, now):
                self.ap.streams.arrived(mavlink.MAVLINK_MSG_ID_ATTITUDE, now)
                self.scheduler.pose_arrived(now, attitude=True)
        elif self.pose.on_local_position(msg, now):
            self.ap.streams.arrived(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, now)
            self.scheduler.pose_arrived(now, position=True)

    def _on_origin(self, msg: Any, now: float) -> None:
        first = self.pose.origin is None
        self.pose.on_origin(msg)
        if first and self.pose.origin is not None:
            self.log.info("origin %.7f, %.7f", self.pose.origin.lat_deg, self.pose.origin.lon_deg)
            if self._pending_global_path is not None:
                self._latlon_path(self._pending_global_path, "config (lat/lon)")

    def _on_timesync(self, msg: Any, now: float) -> None:
        if msg.tc1 != 0:
            self.latency.on_reply(int(msg.ts1), now)  # ours, or someone else's (ignored)
            return
        self.clock.observe_timesync(msg.ts1 / 1e9)
        self.scheduler.maybe_tick()
        # tc1 = 0 would read as a request: at t = 0 exactly, say 1 ns.
        self.ap.timesync(max(int(self.clock.now() * 1e9), 1), msg.ts1)

    def observe_boot_time(self, time_boot_ms: int) -> None:
        """An autopilot message's time_boot_ms. A new boot of the autopilot: what we set
        up on the old one is gone.

        A reboot can be quicker than link_timeout_s, so the link may never look
        down: without this the streams would stay at the autopilot's defaults.
        Start-up actions (arm_at_start, engage: auto) apply again, as to a fresh
        start, but only once a heartbeat of the new boot tells us its state: the
        mode and arming we knew belong to the old boot (AutopilotConnection.restarted).
        """
        now = self.clock.now()
        restart = self.ap.observe_boot_time(time_boot_ms, now)
        if restart is not None:
            last_ms, now_ms = restart
            self._event(
                "link",
                f"autopilot restarted (boot time {last_ms / 1e3:.1f} s -> {now_ms / 1e3:.1f} s)",
                SEV_WARNING,
            )
            self.pose.new_boot()
            self._hold_requested_for = None
            self.guidance.reached = False
            self.guidance.restart()
            # Idle from here on sends nothing, and the autopilot would keep the last
            # setpoint for its 3 s GUIDED timeout: one stop first. Harmless after a real
            # reboot (MANUAL, disarmed); what keeps a spoofed or corrupted boot time from
            # letting the rover coast on.
            self._send_setpoint(0.0, 0.0)
            self.counters.stops += 1
            if self.ap.up:
                self._start_session()
        if self.lockstep:
            self.clock.observe_timesync(time_boot_ms / 1000.0)

    def _on_range(self, msg: Any, kind: str, src_comp: int, now: float) -> None:
        sensors = self.cfg.sensors
        if kind == "DISTANCE_SENSOR" and src_comp == self.cfg.mavlink.autopilot_component_id:
            self.ap.streams.arrived(mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR, now)
        if self.pose.age(now) > self.cfg.service.pose_timeout_s:
            # Without a fresh pose a scan cannot be placed in the world: a point put at
            # the wrong place would outlive the outage as a phantom (or hide an obstacle).
            self.counters.ignored["range_without_pose"] += 1
            return
        pose = self.pose.planar_at(now)
        if kind == "OBSTACLE_DISTANCE":
            if not sensors.lidar.enabled or src_comp != sensors.lidar.component_id:
                self.counters.ignored["range_component"] += 1
                return
            # North-aligned scans are placed with the same (dead-reckoned) heading.
            self.ranges.on_obstacle_distance(msg, pose, psi_to_heading_ned(pose.psi), now)
        else:
            if src_comp != sensors.rangefinder_component_id:
                self.counters.ignored["range_component"] += 1
                return
            self.ranges.on_distance_sensor(msg, pose, now)

    def _start_session(self) -> None:
        """Ask a (new or restarted) autopilot for what the service needs."""
        self.ap.start_session(self.clock.now())
        self.ap.timesync(
            0, self.latency.request(self.clock.now())
        )  # the latency before the first drive
        link = self.ap.link
        if self.cfg.path.source == "mission" and self.path is None and self._mission is None:
            if link is None:
                return
            target = (self.cfg.mavlink.autopilot_system_id, self.cfg.mavlink.autopilot_component_id)

            def done(points: list[tuple[float, float]] | None, text: str) -> None:
                self._mission = None
                self.log.info("%s", text)
                if points:
                    self._latlon_path(points, "the autopilot's mission")

            us = (self.cfg.mavlink.system_id, self.cfg.mavlink.component_id)
            self._mission = MissionDownload(
                link.send, link.mav, self.clock, target, done, self.log, us
            )
            self._mission.start()

    # -- what we say -------------------------------------------------------------------

    def _send_setpoint(self, u: float, r: float) -> None:
        self.ap.send_setpoint(u, r, self.clock.now())

    def _event(self, kind: str, text: str, severity: int) -> None:
        level = logging.WARNING if severity <= SEV_WARNING else logging.INFO
        self.log.log(level, "%s", text)
        self.ap.statustext(severity, f"smz: {text}")
        if self.telemetry is not None:
            self.telemetry.event(kind, text)

    def heartbeat(self) -> None:
        self.ap.heartbeat(self._decision.action is Action.DRIVE)

    def _check_link(self, now: float) -> None:
        """Declare the link lost once the autopilot's heartbeat is older than the limit
        (checked every tick, so the stop follows within one tick)."""
        if self.ap.check_link(now):
            self._event("link", "autopilot link lost", SEV_CRITICAL)
            self.notifier.notify("STATUS=autopilot link lost")

    def housekeeping(self) -> None:
        now = self.clock.now()
        self._check_link(now)
        if self.ap.up:
            self.ap.timesync(0, self.latency.request(now))
            if self.pose.origin is None:
                self.ap.request_message(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        self.ap.engage_at_start()
        d = self._decision
        what = {Action.DRIVE: "driving", Action.STOP: "stopped", Action.IDLE: "idle"}[d.action]
        mode = self.ap.mode_text() or "?"
        self.notifier.notify(f"STATUS={what}{': ' + d.reason if d.reason else ''} ({mode})")

    # -- the tick ------------------------------------------------------------------------

    def tick(self, now: float) -> None:
        """One guidance tick (the scheduler calls it): decide, then drive or stop."""
        self.counters.ticks += 1
        if self._hang_after is not None and self.counters.ticks > self._hang_after:
            self.log.error("fault injection: the guidance loop hangs now")
            while True:
                time.sleep(3600)
        self._check_link(now)
        inputs = self.guidance.inputs(
            now,
            link_up=self.ap.up,
            guided=self.ap.guided,
            armed=self.ap.armed,
            latency_s=self.latency.link_latency_s,
            sensors_reach=self.latency.sensors_reach,
            neighbours=self.telemetry.neighbours if self.telemetry is not None else None,
        )
        decision = decide(inputs)
        if decision != self._decision:
            # The new decision first: the status queryable (another thread) may be
            # asked about it as soon as the transition's event is out.
            old, self._decision = self._decision, decision
            self._transition(old, decision)
        cmd = None
        if decision.action is Action.DRIVE:
            cmd = self._drive(now)
        elif decision.action is Action.STOP:
            self._send_setpoint(0.0, 0.0)
            self.counters.stops += 1
            self._publish_state(now, None)
        else:
            self._publish_state(now, None)
        self.notifier.watchdog(self.period)
        if self._on_tick is not None:
            self._on_tick(now, decision, cmd)

    def _drive(self, now: float) -> Command | None:
        neighbours = self.telemetry.neighbours if self.telemetry is not None else None
        out = self.guidance.drive(now, self.latency.params, self.latency.link_latency_s, neighbours)
        cmd = out.cmd
        if cmd is None:  # a guidance fault: stop now (the controller retries in a second)
            self._send_setpoint(0.0, 0.0)
            self.counters.stops += 1
            return None
        self._send_setpoint(out.u, out.r)
        self.counters.setpoints += 1
        if out.plan_event is not None:
            no_route = not out.plan_event.endswith("route found")
            self._event("planner", out.plan_event, SEV_WARNING if no_route else SEV_INFO)
        if out.avoid_changed and self.telemetry is not None:
            if cmd.sigma_oa and cmd.c_oa is not None:
                c_oa_ne = [cmd.c_oa[1], cmd.c_oa[0]]
                self.telemetry.event("avoid_on", "SMZ engaged", c_oa_ne=c_oa_ne, side=cmd.side)
            else:
                self.telemetry.event("avoid_off", "SMZ released; back on the path")
        self._publish_state(now, cmd, out.points, sent=(out.u, out.r))
        return cmd

    def _transition(self, old: Decision, new: Decision) -> None:
        if new.action is Action.DRIVE:
            if old.action is Action.IDLE:
                # Engaged fresh (operator's GUIDED, or arming): start the target afresh.
                self.guidance.restart()
            self._event("engage", "driving", SEV_INFO)
            self._hold_requested_for = None
            return
        if new.action is Action.STOP:
            severity = SEV_INFO if new.reason == REASON_END else SEV_WARNING
            self._event("failsafe" if new.is_failsafe else "end", f"stop: {new.reason}", severity)
            hold = (new.reason == REASON_END and self.cfg.service.on_end == "hold") or (
                new.is_failsafe and self.cfg.service.failsafe_hold
            )
            if hold and self._hold_requested_for != new.reason:
                self.ap.set_mode(RoverMode.HOLD)
                self._hold_requested_for = new.reason
            return
        # IDLE: not ours to drive any more; say why once.
        if old.action is not Action.IDLE:
            self._event("disengage", f"idle: {new.reason}", SEV_NOTICE)
            if not self.ap.up:
                # Heartbeats lost, but the uplink may still work: one stop is worth a
                # try rather than waiting for the autopilot's 3 s GUIDED timeout.
                self._send_setpoint(0.0, 0.0)

    # -- telemetry and status ----------------------------------------------------------

    def _publish_state(
        self,
        now: float,
        cmd: Command | None,
        points: Any = None,
        sent: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        """``sent``: the (u, r) that left, after the last guard, for the wheel speeds."""
        if self.telemetry is None or not math.isfinite(self.pose.age(now)):
            return  # nothing to say before the first pose: (0, 0) would be a lie
        (north, east), yaw, _ = self.pose.position_and_heading(now)
        state = telemetry_state(
            situation(self._decision, self.ap, self.latency),
            t=now,
            north=north,
            east=east,
            yaw=yaw,
            vehicle=self.latency.params.vehicle,
            stamp=fleet_stamp(now, self.lockstep),
            v_ne=(self.pose.v_north, self.pose.v_east),
            origin=self.pose.origin,
            cmd=cmd,
            sent=sent,
        )
        self.telemetry.offer_state(state)
        if self.planning is not None:
            self.telemetry.offer_plan(self.planning.latest)
        if points is not None:
            self.telemetry.offer_ranges(points[:, ::-1])  # planar (x, y) -> (n, e)

    def status(self) -> dict[str, Any]:
        """A summary for ground tools and telemetry's status queryable."""
        link = self.ap.link
        fleet_on = self.fleet is not None
        return status_report(
            situation(self._decision, self.ap, self.latency),
            self.counters,
            version=__version__,
            vehicle_id=self.cfg.vehicle_id,
            endpoint=self.cfg.mavlink.endpoint,
            rate_hz=self.cfg.guidance.rate_hz,
            y_max_m=self.design.y_max_m,
            cruise_speed_m_s=self.cfg.guidance.cruise_speed_m_s,
            path_m=self.path.length if self.path is not None else None,
            reached=self.reached,
            link_latency_s=self.latency.link_latency_s,
            fleet_in_view=self.guidance.fleet_in_view if fleet_on else None,
            fleet_counters=self.telemetry.fleet_counters()
            if fleet_on and self.telemetry is not None
            else None,
            measured_rates_hz=self.measured_rates,
            range_dropped=dict(self.ranges.decode.dropped),
            pose_dropped=dict(self.pose.dropped),
            link_counters=(dict(link.stats.rx_bad), link.stats.tx_dropped, link.stats.reconnects)
            if link
            else None,
            stream_reasks=self.ap.streams.reasks,
            stream_denied=self.ap.streams.denied,
        )


def fault_hang_after_ticks(environ: dict[str, str] | None = None) -> int | None:
    """Fault injection for the systemd watchdog test: SMZ_ROVER_FAULT=hang-tick:N."""
    value = (environ if environ is not None else dict(os.environ)).get("SMZ_ROVER_FAULT", "")
    if value.startswith("hang-tick:") and value[10:].isdigit():
        return int(value[10:])
    return None
