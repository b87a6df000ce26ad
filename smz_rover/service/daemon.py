"""The guidance service: one MAVLink link, a pose-synchronised fixed-rate loop, failsafes.

Imperative shell around the pure core. Everything runs on the asyncio event loop
and every wait goes through the clock (monotonic in production, the simulator's
in lockstep), so the same code runs a rover and a reproducible scenario.

The loop keeps a fixed schedule of tick instants b_k = b_0 + k T. Tick k runs at
the first complete pose (LOCAL_POSITION_NED + ATTITUDE) that arrives in
[b_k - T/4, b_k + T/4], or at b_k + T/4 without one (then the failsafes decide).
A slow phase lock (gain 0.1) keeps the schedule just behind the autopilot's pose
stream, so the setpoint leaves a fraction of a millisecond after the pose it
uses, without drift and without bunching: a late tick is counted, run once, and
the schedule moves on.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import signal
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, Protocol

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from smz_rover import __version__
from smz_rover.config import Config, ConfigError, check_admissible, record_path
from smz_rover.core.angles import psi_to_heading_ned
from smz_rover.core.design import DesignReport, latency_growth
from smz_rover.core.fleet import FleetParams, follow_gap, follow_speed, neighbour_impacts
from smz_rover.core.guidance import (
    Command,
    GuidanceState,
    Pose,
    initial_state,
    step,
)
from smz_rover.core.law import wheel_speeds, within_wheel_limits
from smz_rover.core.path import Path
from smz_rover.core.readings import relative
from smz_rover.core.safety import FloatArray, Shadows, concat_shadows, shadows
from smz_rover.mavlink.endpoint import Endpoint, parse_endpoint
from smz_rover.mavlink.link import MavLink
from smz_rover.mavlink.protocol import (
    MAV_FRAME_BODY_NED,
    TYPE_MASK_VELOCITY_YAW_RATE,
    RoverMode,
    is_armed,
    is_autopilot_heartbeat,
    mode_name,
    mode_of,
)
from smz_rover.mavlink.signing import load_signing_key, load_signing_passphrase
from smz_rover.mavlink.tlog import TlogRecorder
from smz_rover.service.clock import Clock, LockstepClock, MonotonicClock, Timer
from smz_rover.service.fleet import fleet_stamp, to_neighbours
from smz_rover.service.mission import MissionDownload
from smz_rover.service.notify import Notifier
from smz_rover.service.sensing import PoseTracker, RangeTracker
from smz_rover.service.statefile import StateWriter
from smz_rover.service.streams import StreamMonitor, ask_rate
from smz_rover.service.supervisor import REASON_END, Action, Decision, Inputs, decide

SEV_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
SEV_WARNING = mavlink.MAV_SEVERITY_WARNING
SEV_NOTICE = mavlink.MAV_SEVERITY_NOTICE
SEV_INFO = mavlink.MAV_SEVERITY_INFO

_PHASE_GAIN = 0.1
_FAULT_HOLDOFF_S = 1.0  # a guidance fault stops the rover for at least this long
# Link latency: TIMESYNC round trips to the autopilot, the minimum of the last few
# (scheduling jitter cannot inflate a minimum; a lasting delay shows within a few s).
_RTT_SAMPLES = 3
# time_boot_ms going back by more than this means the autopilot restarted (a new
# boot, or a new simulator on the same endpoint). Small steps back are reordering.
_REBOOT_STEP_BACK_MS = 1000


class Telemetry(Protocol):
    """What the service needs of a telemetry publisher (smz_rover.telemetry)."""

    def start(self) -> bool: ...
    def offer_state(self, state: dict[str, Any]) -> None: ...
    def offer_ranges(self, points_ne: Any) -> None: ...
    def publish_path(self, polyline_ne: list[tuple[float, float]], closed: bool) -> None: ...
    def event(self, kind: str, text: str, **fields: Any) -> None: ...
    def set_status_provider(self, fn: Callable[[], dict[str, Any]]) -> None: ...
    def neighbours(self) -> list[dict[str, Any]]: ...  # other rovers' states (fleet)
    def fleet_counters(self) -> dict[str, int]: ...  # received, not_own, ... (fleet)
    def close(self) -> None: ...


@dataclass
class Counters:
    ticks: int = 0
    late_ticks: int = 0
    deadline_ticks: int = 0
    setpoints: int = 0
    stops: int = 0
    clipped_setpoints: int = 0
    guidance_faults: int = 0
    turn_rate_capped: int = 0  # setpoints slowed to keep the yaw rate the autopilot executes
    ignored: Counter[str] = field(default_factory=Counter)  # reason -> count
    rx: Counter[str] = field(default_factory=Counter)  # message type -> count


@dataclass
class LoopStats:
    """Timing of the loop, for benchmarks: tick intervals and pose-to-setpoint latency."""

    intervals_s: deque[float] = field(default_factory=lambda: deque(maxlen=20000))
    latency_s: deque[float] = field(default_factory=lambda: deque(maxlen=20000))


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
        self.params = cfg.guidance_params(self.design.r_s_m)
        self.period = 1.0 / cfg.guidance.rate_hz
        self.counters = Counters()
        self.loop_stats = LoopStats()
        # The jump gate's speed bound: twice the top speed R w_max (docs/service.md).
        top_speed = vehicle.wheel_radius_m * vehicle.wheel_speed_max_rad_s
        self.pose = PoseTracker(2.0 * top_speed, on_reacquired=self._pose_reacquired)
        self.ranges = RangeTracker(cfg.sensors)
        self.fleet = (
            FleetParams(cfg.vehicle.footprint_radius_m, cfg.fleet.range_m, cfg.fleet.max_age_s)
            if cfg.fleet.enabled
            else None
        )
        self.fleet_in_view = 0  # other rovers in the last step's readings
        self._fleet_channel_up = False  # the telemetry session carrying their states
        self.blind_ahead = cfg.sensors.blind_ahead(self.design.sensor_range_needed_m)
        self.sensors_reach = not self.blind_ahead
        self.clock: Clock = LockstepClock()
        self.link: MavLink | None = None
        # Config mistakes found here are one-line ConfigErrors (exit code 2), raised
        # before anything is opened, like the ones load_config finds.
        try:
            self.endpoint: Endpoint = parse_endpoint(cfg.mavlink.endpoint)
        except ValueError as exc:
            raise ConfigError(f"mavlink.endpoint: {exc}") from None
        self._key = self._signing_key()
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

        self.tlog = self._tlog_recorder()

        # Autopilot state.
        self.ap_heartbeat_t = -math.inf
        self.ap_mode: int | None = None
        self.ap_armed = False
        self.link_up = False
        self._ready_sent = False
        self._boot_t = 0.0

        # Path and guidance state.
        self.path: Path | None = None
        self.gstate: GuidanceState | None = None
        self.reached = False
        self.last_command: Command | None = None
        self._guidance_fault: str | None = None
        self._fault_until = -math.inf
        self._decision = Decision(Action.IDLE, "starting")
        self._hold_requested_for: str | None = None
        self._auto_guided_done = False
        self._armed_once = False
        self._last_boot_ms: int | None = None
        self._last_boot_seen_t = -math.inf  # service time of that message
        self._stopping = False  # set by _shutdown: no tick may send after the final stop
        # Measured link latency (s): what we receive is at most one round trip older
        # than its arrival, so the freshness checks add it (a stream delayed by 200 ms
        # arrives at its full rate and would otherwise look fresh however stale it is).
        self.link_latency_s = 0.0
        self._rtts: deque[float] = deque(maxlen=_RTT_SAMPLES)
        self._timesync_sent: dict[int, float] = {}  # our request's ts1 (ns) -> sent at
        self._latency_over_budget = False
        self._mission: MissionDownload | None = None
        self._pending_global_path: list[tuple[float, float]] | None = None

        # Loop schedule.
        self._next_tick: float | None = None
        self._deadline: Timer | None = None
        self._last_tick_t: float | None = None
        self._pose_new_position = False
        self._pose_new_attitude = False
        self._pose_complete_perf: float | None = None
        self._pose_complete_t: float | None = None
        self._last_watchdog_t = -math.inf

        # Streams we ask for, and whether they arrive at that rate (service/streams.py).
        self.stream_monitor = StreamMonitor(
            cfg.autopilot.stream_rate_max_hz, self._ask_interval, self.log.warning
        )
        self.stream_monitor.want(
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, self._pose_ask_rate(cfg)
        )
        self.stream_monitor.want(mavlink.MAVLINK_MSG_ID_ATTITUDE, self._pose_ask_rate(cfg))
        self.stream_monitor.want(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5.0)
        rfs = cfg.sensors.rangefinders
        if rfs and cfg.sensors.rangefinder_component_id == cfg.mavlink.autopilot_component_id:
            # The autopilot streams its rangefinders in EXTRA3 (1 Hz until asked).
            self.stream_monitor.want(
                mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR,
                ask_rate(
                    max(rf.rate_hz for rf in rfs),
                    cfg.service.range_timeout_s,
                    cfg.autopilot.stream_rate_max_hz,
                ),
            )
        self.streams = self.stream_monitor.streams

        self._stop_event: asyncio.Event | None = None
        self._exit_code = 0

    # -- lifecycle -------------------------------------------------------------------

    @staticmethod
    def _pose_ask_rate(cfg: Config) -> float:
        return ask_rate(
            cfg.guidance.rate_hz, cfg.service.pose_timeout_s, cfg.autopilot.stream_rate_max_hz
        )

    @property
    def measured_rates(self) -> dict[str, float]:
        return self.stream_monitor.measured(self.clock.now())

    async def run(self) -> int:
        """Run until SIGTERM/SIGINT or ``request_stop``; returns the exit code."""
        loop = asyncio.get_running_loop()
        self._stop_event = asyncio.Event()
        if not self.lockstep:
            self.clock = MonotonicClock(loop)
        self._boot_t = self.clock.now()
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
        self._load_configured_path()
        self.link = MavLink(
            self.endpoint,
            source_system=self.cfg.mavlink.system_id,
            source_component=self.cfg.mavlink.component_id,
            on_message=self._on_message,
            signing_key=self._key,
            require_signing=self.cfg.mavlink.require_signing,
            on_state=self._on_transport_state,
            logger=self.log.getChild("link"),
            accept_peer=self._from_autopilot,
        )
        if self.tlog is not None and await asyncio.to_thread(self.tlog.start):
            self.link.on_frame = self.tlog.record  # the link's only view of the recorder
        if self.telemetry is not None:
            self.telemetry.set_status_provider(self.status)
            # zenoh.open can take a while: not on the loop. The path set before is
            # already held by the publisher.
            started = await asyncio.to_thread(self.telemetry.start)
            self._fleet_channel_up = started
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
        if not self.sensors_reach:
            self.log.error(
                "no sensor sees 2 r_S = %.2f m towards %s deg (clockwise from the nose): "
                "will not drive",
                self.design.sensor_range_needed_m,
                ", ".join(f"{d:g}" for d in self.blind_ahead),
            )
        self.notifier.notify("STATUS=waiting for the autopilot link")
        await self.link.start()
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
            if self.link.on_frame is not None and self.tlog is not None:
                self.range_link.on_frame = self.tlog.record_second  # in the .tlog as link 1
            await self.range_link.start()
        self._heartbeat()  # udpout/tcp: let the autopilot (or a lockstep simulator) hear us
        self._every(1.0, self._heartbeat)
        self._every(1.0, self._housekeeping)
        if self._state is not None:
            self._state.save_soon()
            self._every(self.cfg.service.state_interval_s, self._state.save_soon)
        self._schedule_from(self.clock.now() + self.period)
        await self._stop_event.wait()
        await self._shutdown()
        return self._exit_code

    def request_stop(self) -> None:
        if self._stop_event is not None and not self._stop_event.is_set():
            self.log.info("stop requested: sending a stop setpoint, then exiting")
            self._stop_event.set()

    async def _shutdown(self) -> None:
        # From here on no tick runs: link.close() awaits, and a pose arriving or a
        # deadline firing meanwhile would otherwise send a motion setpoint after the
        # stop, leaving the rover driving until the autopilot's 3 s GUIDED timeout.
        self._stopping = True
        if self._deadline is not None:
            self._deadline.cancel()
        self.notifier.notify("STOPPING=1", "STATUS=stopping")
        if self.link is not None:
            if self.link.connected and self._decision.action is not Action.IDLE:
                self._send_setpoint(0.0, 0.0)
                self._statustext(SEV_NOTICE, "smz-rover: stopping, rover stopped")
            await self.link.close()
        if self.range_link is not None:
            await self.range_link.close()
        if self.tlog is not None:
            await asyncio.to_thread(self.tlog.close)  # after the final stop: it is in the log
        if self.telemetry is not None:
            await asyncio.to_thread(self.telemetry.close)  # joins its worker thread
        if self._state is not None:
            await self._state.save_final(self._exit_code)
        self.notifier.close()

    def _signing_key(self) -> bytes | None:
        mcfg = self.cfg.mavlink
        path = mcfg.signing_key_file
        phrase = mcfg.signing_passphrase_file
        try:
            if path is not None:
                return load_signing_key(path)
            if phrase is not None:
                return load_signing_passphrase(phrase)
        except ValueError as exc:
            key = "signing_key_file" if path is not None else "signing_passphrase_file"
            raise ConfigError(f"mavlink.{key} = {path or phrase!r}: {exc}") from None
        return None

    def _tlog_recorder(self) -> TlogRecorder | None:
        """record.tlog: every MAVLink frame, stamped in Unix time (in lockstep the
        simulator's time from the wall clock at start, so a replay has its pace)."""
        rec = self.cfg.record
        path = record_path(self.cfg, rec.tlog) if rec.tlog is not None else None
        if path is None:
            return None
        clock_us = None
        if self.lockstep:
            epoch = time.time()
            clock_us = lambda: int((epoch + self.clock.now()) * 1e6)  # noqa: E731
        log = self.log.getChild("tlog")
        return TlogRecorder(
            path, max_bytes=rec.max_bytes, keep=rec.keep, clock_us=clock_us, logger=log
        )

    def _every(self, period: float, fn: Callable[[], None]) -> None:
        def fire() -> None:
            try:
                fn()
            except Exception:  # a periodic chore must never kill the service
                self.log.exception("periodic task %s failed", fn.__name__)
            self.clock.call_at(self.clock.now() + period, fire)

        self.clock.call_at(self.clock.now() + period, fire)

    # -- path ------------------------------------------------------------------------

    def _load_configured_path(self) -> None:
        pc = self.cfg.path
        if pc.source == "local" and pc.waypoints:
            self.set_path(Path(pc.waypoints, pc.fillet_radius_m, pc.closed), "config")
        elif pc.source == "global" and pc.waypoints:
            self._pending_global_path = [(float(a), float(b)) for a, b in pc.waypoints]

    def set_path(self, path: Path, source: str) -> None:
        self.path = path
        self.gstate = None  # re-initialised at the closest point on the next drive
        self.reached = False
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

    def _start_mission_download(self) -> None:
        if self.link is None:
            return
        target = (self.cfg.mavlink.autopilot_system_id, self.cfg.mavlink.autopilot_component_id)

        def done(points: list[tuple[float, float]] | None, text: str) -> None:
            self._mission = None
            self.log.info("%s", text)
            if points:
                self._latlon_path(points, "the autopilot's mission")

        us = (self.cfg.mavlink.system_id, self.cfg.mavlink.component_id)
        self._mission = MissionDownload(
            self.link.send, self.link.mav, self.clock, target, done, self.log, us
        )
        self._mission.start()

    # -- messages --------------------------------------------------------------------

    def _on_transport_state(self, up: bool) -> None:
        self.log.info("transport %s", "up" if up else "down")

    def _on_message(self, msg: Any) -> None:
        kind = msg.get_type()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        mcfg = self.cfg.mavlink
        if src_sys != mcfg.autopilot_system_id:
            self.counters.ignored["other_system"] += 1
            return
        now = self.clock.now()
        self.counters.rx[kind] += 1
        if kind in ("OBSTACLE_DISTANCE", "DISTANCE_SENSOR"):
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
            handler(self, msg, now)

    def _on_range_link_message(self, msg: Any) -> None:
        """The range-only link: OBSTACLE_DISTANCE / DISTANCE_SENSOR from the configured
        sensor components of the vehicle's system; anything else is counted and
        dropped (a setpoint path or a pose cannot come in this way)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            return
        if kind not in ("OBSTACLE_DISTANCE", "DISTANCE_SENSOR"):
            self.counters.ignored["range_link_other"] += 1
            return
        if msg.get_srcSystem() != self.cfg.mavlink.autopilot_system_id:
            self.counters.ignored["other_system"] += 1
            return
        self.counters.rx[kind] += 1
        self._on_range(msg, kind, msg.get_srcComponent(), self.clock.now())

    def _from_autopilot(self, msg: Any) -> bool:
        """udpin: only the autopilot's own frames may set where replies go."""
        mcfg = self.cfg.mavlink
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        return src == (mcfg.autopilot_system_id, mcfg.autopilot_component_id)

    def _pose_reacquired(self) -> None:
        """A position jump was confirmed (EKF reset, reboot): the readings were placed
        in the old frame, and the virtual target belongs to the old place."""
        self.ranges.clear()
        self.gstate = None
        self._event("pose", "position jump confirmed: pose re-acquired", SEV_WARNING)

    def _on_heartbeat(self, msg: Any, now: float) -> None:
        if not is_autopilot_heartbeat(msg):
            self.counters.ignored["not_an_autopilot"] += 1
            return
        mode, armed = mode_of(msg), is_armed(msg)
        if mode != self.ap_mode or armed != self.ap_armed:
            self.log.info("autopilot: %s, %s", mode_name(mode), "armed" if armed else "disarmed")
        self.ap_mode, self.ap_armed = mode, armed
        self.ap_heartbeat_t = now
        if not self.link_up:
            self._link_came_up()

    def _on_local_position(self, msg: Any, now: float) -> None:
        self._observe_boot_time(msg.time_boot_ms)
        now = self.clock.now()
        if self.pose.on_local_position(msg, now):
            self._pose_new_position = True
            self.stream_monitor.arrived(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, now)
            self._pose_arrived(now)

    def _on_attitude(self, msg: Any, now: float) -> None:
        self._observe_boot_time(msg.time_boot_ms)
        now = self.clock.now()
        if self.pose.on_attitude(msg, now):
            self._pose_new_attitude = True
            self.stream_monitor.arrived(mavlink.MAVLINK_MSG_ID_ATTITUDE, now)
            self._pose_arrived(now)

    def _on_global_position(self, msg: Any, now: float) -> None:
        self.stream_monitor.arrived(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, now)
        if (
            self.pose.on_global_position(msg, now)
            and now - self.pose.local_t > self.cfg.service.pose_timeout_s
        ):
            self._pose_new_position = True  # local position absent: global drives the loop
            self._pose_arrived(now)

    def _on_origin(self, msg: Any, now: float) -> None:
        first = self.pose.origin is None
        self.pose.on_origin(msg)
        if first and self.pose.origin is not None:
            self.log.info("origin %.7f, %.7f", self.pose.origin.lat_deg, self.pose.origin.lon_deg)
            if self._pending_global_path is not None:
                self._latlon_path(self._pending_global_path, "config (lat/lon)")

    def _on_command_ack(self, msg: Any, now: float) -> None:
        mcfg = self.cfg.mavlink
        # ArduPilot addresses each ACK to the sender of the command: one meant for a
        # ground station (its own SET_MESSAGE_INTERVAL, say) must not count as ours.
        target = (int(getattr(msg, "target_system", 0)), int(getattr(msg, "target_component", 0)))
        if target[0] not in (0, mcfg.system_id) or target[1] not in (0, mcfg.component_id):
            self.counters.ignored["ack_for_another"] += 1
            return
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.stream_monitor.on_ack(int(msg.result), now)
        elif (
            msg.command == mavlink.MAV_CMD_DO_SET_MODE and msg.result != mavlink.MAV_RESULT_ACCEPTED
        ):
            self.log.warning("mode change refused: result %d", msg.result)
        elif (
            msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
            and msg.result != mavlink.MAV_RESULT_ACCEPTED
        ):
            # ArduPilot says why in "PreArm: ..." STATUSTEXTs (logged as they come).
            self.counters.ignored["arm_refused"] += 1
            self.log.warning(
                "arming refused: result %d (see the autopilot's PreArm text)", msg.result
            )

    def _on_timesync(self, msg: Any, now: float) -> None:
        if msg.tc1 != 0:
            sent = self._timesync_sent.pop(int(msg.ts1), None)
            if sent is not None:  # a reply to our own request (else someone else's)
                self._on_round_trip(max(now - sent, 0.0))
            return
        self.clock.observe_timesync(msg.ts1 / 1e9)
        self._maybe_tick()
        if self.link is not None:
            # tc1 = 0 would read as a request: at t = 0 exactly, say 1 ns.
            now_ns = max(int(self.clock.now() * 1e9), 1)
            self.link.send(self.link.mav.timesync_encode(now_ns, msg.ts1))

    def _on_round_trip(self, rtt: float) -> None:
        self._rtts.append(rtt)
        self.link_latency_s = min(self._rtts)
        budget = self.cfg.guidance.link_latency_s
        over = self.link_latency_s > budget
        # r_S = Y_max + B_S + u_d T_lag budgets `budget` of link latency (SPEC 4.5). More
        # latency is more distance driven on old data: grow r_S by u_d x the excess, in
        # 10 ms steps (no chatter), so the clearance certificate holds for the link we
        # have; passages narrower than the new 2 r_S then stop the rover, as they should.
        r_s, lag_s = latency_growth(
            self.design.r_s_m,
            self.cfg.lag_s,
            self.cfg.guidance.cruise_speed_m_s,
            self.link_latency_s,
            budget,
        )
        if r_s != self.params.r_s_m:
            # The SMZ state carries over: C_OA, side and winding do not depend on r_S.
            # The safety filter's dead time grows by the same excess (core.safety).
            limits = replace(self.params.limits, lag_s=lag_s)
            self.params = replace(self.params, r_s_m=r_s, limits=limits)
            # The sensors must now see 2 r_S of the grown circle ahead, or the rover stops.
            self.blind_ahead = self.cfg.sensors.blind_ahead(2.0 * r_s)
            self.sensors_reach = not self.blind_ahead
            self.log.info(
                "r_S = %.3f m for a measured link latency of %.0f ms",
                r_s,
                self.link_latency_s * 1e3,
            )
        if over != self._latency_over_budget:
            self._latency_over_budget = over
            if over:
                ms, budget_ms = self.link_latency_s * 1e3, budget * 1e3
                # (STATUSTEXT carries 50 characters: the short form goes out.)
                text = f"link latency {ms:.0f} ms > budget {budget_ms:.0f}: r_S {r_s:.2f} m"
                self._event("link", text, SEV_WARNING)
            else:
                self._event("link", "link latency back within r_S's budget", SEV_INFO)

    def _request_timesync(self, now: float) -> None:
        if self.link is None:
            return
        ts1 = max(int(now * 1e9), 1)
        for old in [t for t, at in self._timesync_sent.items() if now - at > 10.0]:
            del self._timesync_sent[old]  # never answered
        self._timesync_sent[ts1] = now
        self.link.send(self.link.mav.timesync_encode(0, ts1))

    def _on_mission(self, msg: Any, now: float) -> None:
        if self._mission is not None:
            self._mission.on_message(msg)

    def _on_statustext(self, msg: Any, now: float) -> None:
        self.log.info("autopilot says: %s", str(msg.text).rstrip("\0"))

    _handlers: ClassVar[dict[str, Callable[[Service, Any, float], None]]] = {
        "HEARTBEAT": _on_heartbeat,
        "LOCAL_POSITION_NED": _on_local_position,
        "ATTITUDE": _on_attitude,
        "GLOBAL_POSITION_INT": _on_global_position,
        "GPS_GLOBAL_ORIGIN": _on_origin,
        "COMMAND_ACK": _on_command_ack,
        "TIMESYNC": _on_timesync,
        "MISSION_COUNT": _on_mission,
        "MISSION_ITEM_INT": _on_mission,
        "STATUSTEXT": _on_statustext,
    }

    def _observe_boot_time(self, time_boot_ms: int) -> None:
        now = self.clock.now()
        last, self._last_boot_ms = self._last_boot_ms, int(time_boot_ms)
        silent, self._last_boot_seen_t = now - self._last_boot_seen_t, now
        # A new boot: time_boot_ms back by more than 1 s, or back at all after a silence
        # longer than that (a reboot during a link outage, quicker than the old boot's
        # uptime + 1 s: its first messages are only a little "older" than the last ones).
        if last is not None and (
            time_boot_ms + _REBOOT_STEP_BACK_MS < last
            or (time_boot_ms < last and silent * 1000.0 > _REBOOT_STEP_BACK_MS)
        ):
            self._autopilot_restarted(last, int(time_boot_ms))
        if self.lockstep:
            self.clock.observe_timesync(time_boot_ms / 1000.0)

    def _autopilot_restarted(self, last_ms: int, now_ms: int) -> None:
        """A new boot of the autopilot: what we set up on the old one is gone.

        A reboot can be quicker than link_timeout_s, so the link may never look
        down: without this the streams would stay at the autopilot's defaults.
        Start-up actions (arm_at_start, engage: auto) apply again, as to a fresh
        start, but only once a heartbeat of the new boot tells us its state: the
        mode and arming we knew belong to the old boot.
        """
        self._event(
            "link",
            f"autopilot restarted (boot time {last_ms / 1e3:.1f} s -> {now_ms / 1e3:.1f} s)",
            SEV_WARNING,
        )
        self.ap_mode, self.ap_armed = None, False
        self.pose.new_boot()
        self._armed_once = False
        self._auto_guided_done = False
        self._hold_requested_for = None
        self.reached = False
        self.gstate = None
        # Idle from here on sends nothing, and the autopilot would keep the last
        # setpoint for its 3 s GUIDED timeout: one stop first. Harmless after a real reboot
        # (MANUAL, disarmed); what keeps a spoofed or corrupted boot time from letting
        # the rover coast on.
        self._send_setpoint(0.0, 0.0)
        self.counters.stops += 1
        if self.link_up:
            self._start_session()

    def _on_range(self, msg: Any, kind: str, src_comp: int, now: float) -> None:
        sensors = self.cfg.sensors
        if kind == "DISTANCE_SENSOR" and src_comp == self.cfg.mavlink.autopilot_component_id:
            self.stream_monitor.arrived(mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR, now)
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

    def _link_came_up(self) -> None:
        self.link_up = True
        self._heartbeat()  # announce ourselves at once (a lockstep simulator waits for it)
        self._event("link", "autopilot link up", SEV_INFO)
        if not self._ready_sent:
            self.notifier.notify("READY=1", "STATUS=autopilot link up")
            self._ready_sent = True
        self._start_session()

    def _start_session(self) -> None:
        """Ask a (new or restarted) autopilot for what the service needs."""
        self.stream_monitor.request_all(self.clock.now())
        self._request_message(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        self._request_timesync(self.clock.now())  # the latency before the first drive
        if self.cfg.path.source == "mission" and self.path is None and self._mission is None:
            self._start_mission_download()

    # -- commands to the autopilot ----------------------------------------------------

    def _command(self, command: int, *params: float) -> None:
        if self.link is None:
            return
        p = list(params) + [0.0] * (7 - len(params))
        mcfg = self.cfg.mavlink
        self.link.send(
            self.link.mav.command_long_encode(
                mcfg.autopilot_system_id, mcfg.autopilot_component_id, command, 0, *p
            )
        )

    def _ask_interval(self, msg_id: int, interval_us: float) -> None:
        self._command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)

    def _request_message(self, msg_id: int) -> None:
        self._command(mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id)

    def _set_mode(self, mode: RoverMode) -> None:
        self._command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode)
        )

    def _statustext(self, severity: int, text: str) -> None:
        if self.link is not None:
            self.link.send(self.link.mav.statustext_encode(severity, text.encode()[:50]))

    def _send_setpoint(self, u: float, r: float) -> None:
        """Forward speed u (m/s) and yaw rate r (rad/s, counter-clockwise) as SPEC 5 says."""
        if self.link is None:
            return
        mcfg = self.cfg.mavlink
        boot_ms = int((self.clock.now() - self._boot_t) * 1000) & 0xFFFFFFFF
        msg = self.link.mav.set_position_target_local_ned_encode(
            boot_ms,
            mcfg.autopilot_system_id,
            mcfg.autopilot_component_id,
            MAV_FRAME_BODY_NED,
            TYPE_MASK_VELOCITY_YAW_RATE,
            0.0,
            0.0,
            0.0,
            u,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            -r,  # NED yaw rate is clockwise positive
        )
        self.link.send(msg)

    def _event(self, kind: str, text: str, severity: int) -> None:
        level = logging.WARNING if severity <= SEV_WARNING else logging.INFO
        self.log.log(level, "%s", text)
        self._statustext(severity, f"smz: {text}")
        if self.telemetry is not None:
            self.telemetry.event(kind, text)

    # -- periodic chores ---------------------------------------------------------------

    def _heartbeat(self) -> None:
        if self.link is None:
            return
        status = (
            mavlink.MAV_STATE_ACTIVE
            if self._decision.action is Action.DRIVE
            else mavlink.MAV_STATE_STANDBY
        )
        self.link.send(
            self.link.mav.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, status
            )
        )

    def _check_link(self, now: float) -> None:
        """Declare the link lost once the autopilot's heartbeat is older than the limit
        (checked every tick, so the stop follows within one tick)."""
        if self.link_up and now - self.ap_heartbeat_t > self.cfg.service.link_timeout_s:
            self.link_up = False
            self._event("link", "autopilot link lost", SEV_CRITICAL)
            self.notifier.notify("STATUS=autopilot link lost")

    def _housekeeping(self) -> None:
        now = self.clock.now()
        self._check_link(now)
        if self.link_up:
            self._request_timesync(now)
            if self.pose.origin is None:
                self._request_message(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        # ap_mode is None until a heartbeat (of this boot) says what the autopilot does.
        known = self.link_up and self.ap_mode is not None
        if self.cfg.service.arm_at_start and known and not self.ap_armed and not self._armed_once:
            self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            self.log.info("arm_at_start: asking to arm")
        self._armed_once = self._armed_once or self.ap_armed
        if self.cfg.service.engage == "auto" and self.link_up and not self._auto_guided_done:
            if self.ap_mode is not None and self.ap_mode != RoverMode.GUIDED:
                self._set_mode(RoverMode.GUIDED)
                self.log.info("engage: auto: asking for GUIDED")
            self._auto_guided_done = self.ap_mode == RoverMode.GUIDED
        self.notifier.notify(f"STATUS={self._status_line()}")

    def _status_line(self) -> str:
        d = self._decision
        mode = mode_name(self.ap_mode) if self.ap_mode is not None else "?"
        what = {Action.DRIVE: "driving", Action.STOP: "stopped", Action.IDLE: "idle"}[d.action]
        return f"{what}{': ' + d.reason if d.reason else ''} ({mode})"

    # -- the loop ------------------------------------------------------------------------

    def _schedule_from(self, t: float) -> None:
        self._next_tick = t
        self._arm_deadline()

    def _arm_deadline(self) -> None:
        if self._deadline is not None:
            self._deadline.cancel()
        assert self._next_tick is not None
        self._deadline = self.clock.call_at(self._next_tick + self.period / 4, self._on_deadline)

    def _pose_arrived(self, now: float) -> None:
        if self._pose_new_position and self._pose_new_attitude:
            self._pose_complete_t = now
            self._pose_complete_perf = time.perf_counter()
            self._lock_phase(now)
        self._maybe_tick()

    def _lock_phase(self, pose_t: float) -> None:
        """Move the schedule a little towards the pose stream, from any phase.

        The error is taken against the nearest tick instant, so a schedule that
        starts half a period off still converges (5 % of a period per pose at most),
        and the transport's jitter is filtered by the small gain.
        """
        if self._next_tick is None:
            return
        error = pose_t - self._next_tick
        error -= self.period * round(error / self.period)
        step = max(-self.period / 20, min(self.period / 20, _PHASE_GAIN * error))
        if step:
            self._next_tick += step
            self._arm_deadline()

    def _on_deadline(self) -> None:
        if self._stopping:
            return
        self.counters.deadline_ticks += 1
        self._run_tick(deadline=True)

    def _maybe_tick(self) -> None:
        if self._stopping or self._next_tick is None or self._pose_complete_t is None:
            return
        now = self.clock.now()
        if now >= self._next_tick - self.period / 4:
            self._run_tick(deadline=False)

    def _run_tick(self, *, deadline: bool) -> None:
        assert self._next_tick is not None
        now = self.clock.now()
        nominal = self._next_tick
        late = now > nominal + self.period
        if late:
            self.counters.late_ticks += 1
            if self.counters.late_ticks in (1, 10, 100) or self.counters.late_ticks % 1000 == 0:
                self.log.warning(
                    "late tick (%.1f ms); %d so far",
                    (now - nominal) * 1e3,
                    self.counters.late_ticks,
                )
            nominal = now  # never bunch: restart the schedule from now
        if self._last_tick_t is not None:
            self.loop_stats.intervals_s.append(now - self._last_tick_t)
        self._last_tick_t = now
        self._next_tick = nominal + self.period
        self._arm_deadline()
        pose_perf = self._pose_complete_perf if not deadline else None
        self._pose_new_position = self._pose_new_attitude = False
        self._pose_complete_t = None
        self._pose_complete_perf = None
        self._tick(now)
        if pose_perf is not None:
            self.loop_stats.latency_s.append(time.perf_counter() - pose_perf)

    def _tick(self, now: float) -> None:
        self.counters.ticks += 1
        if self._hang_after is not None and self.counters.ticks > self._hang_after:
            self.log.error("fault injection: the guidance loop hangs now")
            while True:
                time.sleep(3600)
        timeout = self.cfg.service.range_timeout_s
        self._check_link(now)
        if self.link_up:
            self.stream_monitor.check(now)
        inputs = Inputs(
            link_up=self.link_up,
            guided=self.ap_mode == RoverMode.GUIDED,
            armed=self.ap_armed,
            # Ages include the measured link latency (see link_latency_s).
            pose_age_s=self.pose.age(now) + self.link_latency_s,
            pose_timeout_s=self.cfg.service.pose_timeout_s,
            stale_ranges=tuple(self.ranges.stale_sources(now + self.link_latency_s, timeout)),
            sensors_reach=self.sensors_reach,
            path_ready=self.path is not None,
            reached=self.reached,
            guidance_fault=self._guidance_fault if now < self._fault_until else None,
            fleet_enabled=self.fleet is not None,
            fleet_channel_up=self._fleet_channel_up,
            fleet_silent_s=self._fleet_silent_s(now),
            fleet_max_age_s=self.cfg.fleet.max_age_s,
        )
        decision = decide(inputs)
        if decision != self._decision:
            # The new decision first: the status queryable (another thread) may be
            # asked about it as soon as the transition's event is out.
            old, self._decision = self._decision, decision
            self._transition(old, decision)
        cmd = None
        if decision.action is Action.DRIVE:
            cmd = self._drive(now, timeout)
        elif decision.action is Action.STOP:
            self._send_setpoint(0.0, 0.0)
            self.counters.stops += 1
            self._publish_state(now, None)
        else:
            self._publish_state(now, None)
        self._watchdog(now)
        if self._on_tick is not None:
            self._on_tick(now, decision, cmd)

    def _fleet_silent_s(self, now: float) -> float | None:
        """Age of the freshest state of any other rover (fleet on and one heard), on the
        fleet's clock: what the supervisor's fleet-silence failsafe reads."""
        if self.fleet is None or self.telemetry is None:
            return None
        stamps = [float(st["stamp"]) for st in self.telemetry.neighbours()]
        if not stamps:
            return None
        return max(fleet_stamp(now, self.lockstep) - max(stamps), 0.0)

    def _drive(self, now: float, range_timeout: float) -> Command | None:
        assert self.path is not None
        pose = self.pose.planar(now)
        points = self.ranges.world_points(now, range_timeout)
        rover_from = None
        follow = math.inf  # no rover to follow
        params = self.params
        # Review fix: the fleet block is inside the guidance's try, so that a fault in it
        # (e.g. a neighbour's state that overflows core.fleet) stops the rover like any
        # guidance fault, instead of escaping the tick with no setpoint sent at all.
        try:
            if self.fleet is not None and self.telemetry is not None:
                # Other rovers enter the readings after the sensors' impacts (core.fleet).
                others = to_neighbours(self.telemetry.neighbours(), self.pose.origin)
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
                self.gstate = initial_state(self.path, pose)
            bearings, distances = relative(points, pose)
            self.gstate, cmd = step(
                params,
                self.path,
                self.gstate,
                pose,
                bearings,
                distances,
                self.period,
                rover_from,
                follow_m_s=follow,
                sectors=self._shadows(now, range_timeout, pose, bearings, distances, rover_from),
                velocity=self.pose.body_velocity(),
                # The pose is this old, and the command takes up to a round trip to act.
                dead_time_s=self.pose.age(now)
                + max(self.link_latency_s, self.cfg.guidance.link_latency_s),
            )
        except Exception as exc:  # a fault in the guidance: stop now, retry in a second
            self.counters.guidance_faults += 1
            self._guidance_fault = type(exc).__name__
            self._fault_until = now + _FAULT_HOLDOFF_S  # latched: no stop/go chatter
            self.gstate = None  # restart the guidance afresh, not from the state that failed
            self.log.exception("guidance fault")
            self._send_setpoint(0.0, 0.0)
            self.counters.stops += 1
            return None
        u, r, clipped = within_wheel_limits(cmd.u, cmd.r, self.params.vehicle)
        if clipped:
            self.counters.clipped_setpoints += 1
        if cmd.turn_capped:
            self.counters.turn_rate_capped += 1
        if cmd.reached:
            self.reached = True  # the core already commands zero
        self._send_setpoint(u, r)
        self.counters.setpoints += 1
        was_avoiding = self.last_command is not None and self.last_command.sigma_oa
        self.last_command = cmd
        if cmd.sigma_oa != was_avoiding and self.telemetry is not None:
            if cmd.sigma_oa and cmd.c_oa is not None:
                c_oa_ne = [cmd.c_oa[1], cmd.c_oa[0]]
                self.telemetry.event("avoid_on", "SMZ engaged", c_oa_ne=c_oa_ne, side=cmd.side)
            else:
                self.telemetry.event("avoid_off", "SMZ released; back on the path")
        self._publish_state(now, cmd, points, sent=(u, r))
        return cmd

    def _shadows(
        self,
        now: float,
        range_timeout: float,
        pose: Pose,
        bearings: FloatArray,
        distances: FloatArray,
        rover_from: int | None,
    ) -> Shadows:
        """The safety filter's shadows: each sensor's sectors from its own scan's pose;
        other rovers' points as rays from here (they move: core.safety, assumption 1)."""
        rows = self.ranges.world_sectors(now, range_timeout)
        margin = self.params.range_margin_m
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

    def _transition(self, old: Decision, new: Decision) -> None:
        if new.action is Action.DRIVE:
            if old.action is Action.IDLE:
                # Engaged fresh (operator's GUIDED, or arming): start the target afresh.
                self.gstate = None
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
                self._set_mode(RoverMode.HOLD)
                self._hold_requested_for = new.reason
            return
        # IDLE: not ours to drive any more; say why once.
        if old.action is not Action.IDLE:
            self._event("disengage", f"idle: {new.reason}", SEV_NOTICE)
            if not self.link_up:
                # Heartbeats lost, but the uplink may still work: one stop is worth a
                # try rather than waiting for the autopilot's 3 s GUIDED timeout.
                self._send_setpoint(0.0, 0.0)

    def _watchdog(self, now: float) -> None:
        wd = self.notifier.watchdog_s
        if wd is None:
            return
        wall = time.monotonic()
        # Aim at a ping every wd/4, and never more than wd/4 + T/2 apart: with a plain
        # ">= wd/4" and wd/4 close to the tick period T, a tick that comes a little
        # early skips a whole period (2T apart), and one jittery tick more crosses
        # systemd's own "ping at least every WATCHDOG_USEC/2" advice.
        if wall - self._last_watchdog_t >= max(wd / 4 - self.period / 2, 0.0):
            self.notifier.notify("WATCHDOG=1")
            self._last_watchdog_t = wall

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
        origin = self.pose.origin
        state: dict[str, Any] = {
            "t": now,
            "north": north,
            "east": east,
            "heading_deg": math.degrees(yaw) % 360.0,
            "mode": mode_name(self.ap_mode) if self.ap_mode is not None else None,
            "armed": self.ap_armed,
            "engaged": self._decision.action is Action.DRIVE,
            "link": "up" if self.link_up else "down",
            "failsafe": self._decision.reason if self._decision.is_failsafe else None,
            "w_max": self.params.vehicle.wheel_speed_max_rad_s,
            "r_s": self.params.r_s_m,
            # What the other rovers of a fleet need to avoid this one (docs/fleet.md).
            "stamp": fleet_stamp(now, self.lockstep),
            "footprint_m": self.params.vehicle.footprint_radius_m,
            "v_ne": [self.pose.v_north, self.pose.v_east],
            "origin": [origin.lat_deg, origin.lon_deg] if origin is not None else None,
        }
        if cmd is None:
            state.update(
                u=0.0,
                r=0.0,
                w_left=0.0,
                w_right=0.0,
                avoiding=False,
                target="none",
                target_ne=None,
                c_oa_ne=None,
                side=0,
                s=None,
                cross_track_m=None,
            )
        else:
            w_left, w_right = wheel_speeds(sent[0], sent[1], self.params.vehicle)
            state.update(
                u=sent[0],
                r=-sent[1],
                w_left=w_left,
                w_right=w_right,
                avoiding=cmd.sigma_oa,
                target=cmd.target,
                target_ne=[cmd.target_y, cmd.target_x],
                c_oa_ne=[cmd.c_oa[1], cmd.c_oa[0]] if cmd.c_oa is not None else None,
                side=cmd.side,
                s=cmd.s,
                cross_track_m=cmd.y1,
            )
        self.telemetry.offer_state(state)
        if points is not None:
            self.telemetry.offer_ranges(np.asarray(points)[:, ::-1])  # planar (x, y) -> (n, e)

    def status(self) -> dict[str, Any]:
        """A summary for ground tools and telemetry's status queryable."""
        c = self.counters
        link = self.link
        return {
            "version": __version__,
            "vehicle_id": self.cfg.vehicle_id,
            "decision": self._decision.action.value,
            "reason": self._decision.reason,
            "mode": mode_name(self.ap_mode) if self.ap_mode is not None else None,
            "armed": self.ap_armed,
            "link_up": self.link_up,
            "endpoint": self.cfg.mavlink.endpoint,
            "rate_hz": self.cfg.guidance.rate_hz,
            "r_s_m": self.params.r_s_m,  # grown with the measured link latency
            "y_max_m": self.design.y_max_m,
            "cruise_speed_m_s": self.cfg.guidance.cruise_speed_m_s,
            "path_m": self.path.length if self.path is not None else None,
            "reached": self.reached,
            "link_latency_ms": round(self.link_latency_s * 1e3, 1),
            "fleet_in_view": self.fleet_in_view if self.fleet is not None else None,
            # The fleet channel's counters (states refused as not their sender's own,
            # ...) here too, so that status.json, not only zenoh's status, carries them.
            "fleet_counters": self.telemetry.fleet_counters()
            if self.fleet is not None and self.telemetry is not None
            else None,
            "measured_rates_hz": dict(self.measured_rates),
            "counters": {
                "ticks": c.ticks,
                "late_ticks": c.late_ticks,
                "deadline_ticks": c.deadline_ticks,
                "setpoints": c.setpoints,
                "stops": c.stops,
                "clipped_setpoints": c.clipped_setpoints,
                "guidance_faults": c.guidance_faults,
                "ignored": dict(c.ignored),
                "range_dropped": dict(self.ranges.decode.dropped),
                "pose_dropped": dict(self.pose.dropped),
                "rx_bad": dict(link.stats.rx_bad) if link else {},
                "tx_dropped": link.stats.tx_dropped if link else 0,
                "reconnects": link.stats.reconnects if link else 0,
                "stream_reasks": self.stream_monitor.reasks,
                "stream_denied": self.stream_monitor.denied,
                "turn_rate_capped": c.turn_rate_capped,
            },
        }


def fault_hang_after_ticks(environ: dict[str, str] | None = None) -> int | None:
    """Fault injection for the systemd watchdog test: SMZ_ROVER_FAULT=hang-tick:N."""
    value = (environ if environ is not None else dict(os.environ)).get("SMZ_ROVER_FAULT", "")
    if value.startswith("hang-tick:") and value[10:].isdigit():
        return int(value[10:])
    return None
