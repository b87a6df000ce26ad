"""An ArduPilot-Rover-like autopilot around the simulated vehicle, without transport.

``Autopilot`` consumes decoded pymavlink messages (``handle``) and produces the
messages a Rover would send (``drain``), while ``step`` advances the physics by one
fixed step of simulated time. Nothing here reads a clock: a driver (``clock.py``)
calls ``step`` in real time, faster, or in lockstep with a controller, so the same
code is unit-tested by calling it directly.

What it mimics of ArduPilot Rover (master), each with the source that shows it:

- HEARTBEAT as ``GCS_MAVLINK_Rover::base_mode`` (``Rover/GCS_MAVLink_Rover.cpp``):
  CUSTOM_MODE_ENABLED always, MANUAL_INPUT_ENABLED in MANUAL, GUIDED_ENABLED in
  AUTO/RTL/GUIDED, SAFETY_ARMED when armed.
- Modes MANUAL 0, HOLD 4, AUTO 10, RTL 11, GUIDED 15 by MAV_CMD_DO_SET_MODE (acked) or
  SET_MODE (never acked: ``GCS_MAVLINK::handle_set_mode`` in ``GCS_Common.cpp`` ignores
  the result). A refused change answers FAILED (``_set_mode_common``); GUIDED, AUTO and
  RTL need a position estimate, so they are refused before the EKF origin exists.
- Arming (``handle_command_component_arm_disarm``, ``GCS_Common.cpp``) runs pre-arm
  checks and answers FAILED with a "PreArm: ..." STATUSTEXT when one fails: no EKF
  origin yet, or ``PRX1_TYPE`` 2 (MAVLink proximity) with no OBSTACLE_DISTANCE reaching
  the autopilot ("PRX1: No Data", ``AP_Proximity_MAV::update``: no data for 500 ms).
  param2 = 2989 forces the arm, as in ArduPilot.
- EKF origin: none for ``ekf_origin_delay_s`` after boot. Until then no
  LOCAL_POSITION_NED (``GCS_MAVLINK::send_local_position`` returns without a relative
  position), no GPS_GLOBAL_ORIGIN (``send_gps_global_origin``), GLOBAL_POSITION_INT
  with zero lat/lon (``send_global_position_int`` sends stale data), and GUIDED
  setpoints ignored (``handle_set_position_target_local_ned`` in
  ``Rover/GCS_MAVLink_Rover.cpp`` returns without an origin).
- GUIDED takes SET_POSITION_TARGET_LOCAL_NED (velocity + yaw rate, velocity only, yaw,
  or a position; speed clamped to WP_SPEED, ``Rover/GCS_MAVLink_Rover.cpp``) and
  SET_ATTITUDE_TARGET (thrust x WP_SPEED, body yaw rate or attitude yaw); other modes
  ignore them. No new setpoint for 3 s: stop, STATUSTEXT "target not received last
  3secs, stopping", mode stays GUIDED (``Rover/mode_guided.cpp``, hard-coded in the
  heading, turn-rate and steering/throttle sub-modes, the ones the service's setpoints
  select; a position target has none; there is no GUID_TIMEOUT parameter). Disarmed:
  wheels stop.
- The turn rate asked for is slewed by ``ATC_STR_ACC_MAX``, then clamped to
  ``ATC_STR_RAT_MAX`` and to ATC_TURN_MAX_G x g / max(|speed|, 1 m/s)
  (``AR_AttitudeControl::get_steering_out_rate``); the speed is slewed by
  ``ATC_ACCEL_MAX`` / ``ATC_DECEL_MAX`` (0 = ATC_ACCEL_MAX; 0 = no limit)
  (``libraries/APM_Control/AR_AttitudeControl.cpp``). Defaults are ArduPilot's (120
  deg/s, 120 deg/s/s, 0.6 g, 1 m/s/s, 0, WP_SPEED 2 m/s); a scenario's ``autopilot`` block (default:
  ``sitl/ardupilot/smz-rover.parm``'s values) sets them.
- Message scheduling as ``smz_rover.sim.streams`` describes (Rover's 1 Hz stream
  groups until asked, SET_MESSAGE_INTERVAL's DENIED above 0.8 x SCHED_LOOP_RATE,
  REQUEST_DATA_STREAM undoing it, x4 slower while parameters are sent).
  DISTANCE_SENSOR of the autopilot's own rangefinders goes out at that stream's
  interval (EXTRA3, 1 Hz until asked); a rangefinder on another component sends at
  its own rate.
- A PARAM_REQUEST_LIST starts a parameter download that keeps the channel's streams
  4x slower for as long as Rover's table takes (``param_table_size`` parameters, 5 per
  MSG_NEXT_PARAM at the 10 Hz PARAMS stream without flow control:
  ``GCS_MAVLINK::queued_param_send`` in ``GCS_Param.cpp``).
- The lidar bridge (OBSTACLE_DISTANCE) leaves ``frame`` 0 by default, as bridges
  written for ArduPilot do (``AP_Proximity_MAV`` never reads it).
- MAV_CMD_REQUEST_MESSAGE, the mission download protocol (item 0 is home, as ArduPilot
  serves it), a few parameters, TIMESYNC answers (tc1 = our time in ns).
- Not simulated: mission upload (denied), RC input, SET_POSITION_TARGET_GLOBAL_INT,
  routing between several autopilot ports (the bridge is either routed through this
  link, wiring (a), or talks to the service on its own link, wiring (c)).
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from smz_rover.core.angles import wrap
from smz_rover.core.design import GRAVITY_M_S2, TURN_SPEED_MIN_M_S
from smz_rover.sim.geo import FlatEarth
from smz_rover.sim.sensors import RangeSensors
from smz_rover.sim.streams import MessageScheduler
from smz_rover.sim.truth import TruthRow, write_truth_csv
from smz_rover.sim.vehicle import SkidSteer
from smz_rover.sim.world import World
from smz_rover.world.model import Scenario

if TYPE_CHECKING:
    from smz_rover.sim.faults import FaultSchedule

MAVLinkMessage = Any  # pymavlink is untyped
Outgoing = tuple[int, MAVLinkMessage]  # (source component id, message)

MANUAL, HOLD, AUTO, RTL, GUIDED = 0, 4, 10, 11, 15
MODES: dict[int, str] = {MANUAL: "MANUAL", HOLD: "HOLD", AUTO: "AUTO", RTL: "RTL", GUIDED: "GUIDED"}

PHYSICS_DT_S = 0.005
TRUTH_PERIOD_S = 0.02
LIDAR_HEARTBEAT_PERIOD_S = 1.0

M = mavlink  # short alias for the dialect's constants

_POSE_MESSAGES = frozenset(
    {
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        M.MAVLINK_MSG_ID_ATTITUDE,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    }
)
GUIDED_TIMEOUT_S = 3.0  # Rover/mode_guided.cpp: "target not received last 3secs"
EKF_ORIGIN_DELAY_S = 3.0  # default: the EKF has an origin a few seconds after boot
PARAM_TABLE_SIZE = 1000  # about Rover's parameter count
PARAM_SEND_RATE = 50.0  # params/s: 5 per MSG_NEXT_PARAM at 10 Hz, no flow control
FORCE_ARM_MAGIC = 2989.0  # MAV_CMD_COMPONENT_ARM_DISARM param2: arm without checks
PROXIMITY_TIMEOUT_S = 0.5  # AP_Proximity_MAV: PROXIMITY_MAV_TIMEOUT_MS
PRX_TYPE_MAVLINK = 2.0

# ArduPilot's own defaults for the limits the simulator models (the sim's defaults).
ARDUPILOT_DEFAULTS: dict[str, float] = {
    "ATC_STR_RAT_MAX": 120.0,  # deg/s, AR_ATTCONTROL_STEER_RATE_MAX
    "ATC_STR_ACC_MAX": 120.0,  # deg/s/s, AR_ATTCONTROL_STEER_ACCEL_MAX
    "ATC_ACCEL_MAX": 1.0,  # m/s/s, AR_ATTCONTROL_THR_ACCEL_MAX
    "ATC_DECEL_MAX": 0.0,  # m/s/s, 0 = use ATC_ACCEL_MAX
    "WP_SPEED": 2.0,  # m/s
    "ATC_TURN_MAX_G": 0.6,  # g, AR_AttitudeControl.cpp _TURN_MAX_G
    "SCHED_LOOP_RATE": 50.0,  # Hz
    "PRX1_TYPE": 0.0,
    "MAV1_OPTIONS": 0.0,
}

# SET_POSITION_TARGET_LOCAL_NED type_mask bits (1 = ignore the field)
_PT_X = M.POSITION_TARGET_TYPEMASK_X_IGNORE
_PT_Y = M.POSITION_TARGET_TYPEMASK_Y_IGNORE
_PT_VX = M.POSITION_TARGET_TYPEMASK_VX_IGNORE
_PT_VY = M.POSITION_TARGET_TYPEMASK_VY_IGNORE
_PT_YAW = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
_PT_YAW_RATE = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
_AT_YAW_RATE = M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
_AT_THROTTLE = M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
_AT_ATTITUDE = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE

_HEADING_GAIN = 2.0  # (rad/s) per rad of heading error, for heading/position targets
_BRAKE_DECEL = 1.0  # m/s^2 when arriving at a waypoint
_FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | 255  # 4.5.0 official

log = logging.getLogger(__name__)


@dataclass(slots=True)
class _Target:
    """A GUIDED target. Speeds in the planar convention (r counter-clockwise)."""

    received_t: float
    u: float = 0.0
    r: float | None = None  # fixed yaw rate, or None to steer to heading / position
    heading: float | None = None  # NED rad
    position: tuple[float, float] | None = None


class Autopilot:
    """The simulated Rover: vehicle, sensors, world, autopilot logic and truth log.

    Time is ``steps * physics_dt`` seconds of simulation since start; ``reboot()``
    restarts ``time_boot_ms`` but not simulation time. Outgoing messages collect in
    an outbox, each with the component id it is sent from (the autopilot, or the
    lidar bridge for OBSTACLE_DISTANCE and its HEARTBEAT).
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        system_id: int = 1,
        component_id: int = 1,
        seed: int | None = None,
        physics_dt: float = PHYSICS_DT_S,
        truth_period_s: float = TRUTH_PERIOD_S,
        tx_delay_s: float = 0.0,
        unix_epoch_s: float | None = None,
        ekf_origin_delay_s: float = EKF_ORIGIN_DELAY_S,
        lidar_frame: int = M.MAV_FRAME_GLOBAL,
        lidar_routed: bool = True,
        param_table_size: int = PARAM_TABLE_SIZE,
        params: dict[str, float] | None = None,
    ) -> None:
        self.scenario = scenario
        self.system_id = system_id
        self.component_id = component_id
        self.lidar_component_id = scenario.sensors.lidar.component_id
        self.rangefinder_component_id = scenario.sensors.rangefinder_component_id
        self.dt = physics_dt
        self.tx_delay_s = tx_delay_s  # extra latency of every outgoing message (sim seconds)
        self.ekf_origin_delay_s = ekf_origin_delay_s
        self.lidar_frame = lidar_frame  # what the bridge writes into OBSTACLE_DISTANCE.frame
        # Wiring (a): the bridge's messages reach the autopilot (and through it this link);
        # False: the bridge talks to the service on its own link (wiring (c)), and the
        # autopilot never sees them (``lidar_outbox``).
        self.lidar_routed = lidar_routed
        self.param_transfer_s = param_table_size / PARAM_SEND_RATE
        self.params: dict[str, float] = {
            **ARDUPILOT_DEFAULTS,
            **scenario.autopilot.parameters(),  # as loaded on the vehicle (the parm file)
            "WP_RADIUS": 1.0,
            "SYSID_THISMAV": float(system_id),
            "MOT_STR_THR_MIX": 1.0,  # documents the mixer: turn rate first
            **(params or {}),
        }
        self.world = World(scenario.world.obstacles)
        start = scenario.start
        self.vehicle = SkidSteer(
            scenario.vehicle, start.north, start.east, math.radians(start.heading_deg)
        )
        self.home = (start.north, start.east)
        self.sensors = RangeSensors(
            scenario.sensors, self.world, scenario.seed if seed is None else seed
        )
        self.geo = FlatEarth(scenario.origin.lat, scenario.origin.lon, scenario.origin.alt_m)
        # The mission as ArduPilot serves it: item 0 is home, then the path's waypoints.
        self.mission: list[tuple[float, float]] = [self.home] + [
            (float(n), float(e)) for n, e in scenario.path.waypoints
        ]
        self._unix_epoch = time.time() if unix_epoch_s is None else unix_epoch_s

        self.steps = 0
        self.boot_t = 0.0
        self.mode = MANUAL
        self.armed = False
        self.collision: tuple[float, float, float] | None = None  # (t, north, east)
        self.collision_speed = 0.0
        self.truth: list[TruthRow] = []
        self.statustexts: list[tuple[float, str]] = []
        self.lidar_enabled = scenario.sensors.lidar.enabled
        self.on_timesync_reply: Callable[[int, MAVLinkMessage], None] | None = None
        self.peer_seen = False
        self.wall_started: float | None = None  # monotonic time when a driver started time
        # Called with every STATUSTEXT we send (mode changes, arming, collision...):
        # lets a runner or a test wait for an event instead of polling.
        self.on_statustext: Callable[[Autopilot, str], None] | None = None
        # Fault injection (faults.py): the schedule is polled after every step; the
        # link is "cut" during a link_drop or a silent reboot: nothing in or out.
        self.faults: FaultSchedule | None = None
        self.link_cut = False
        # Faults: no pose messages at all (an EKF failure), silent rangefinders; the
        # stream intervals are left as they are.
        self.pose_off = False
        self.rangefinders_off = False
        self.cut_rx = 0  # messages lost to a cut link, each way
        self.cut_tx = 0

        self._outbox: deque[tuple[float, int, MAVLinkMessage]] = deque()
        self._target: _Target | None = None
        self._timed_out = False
        self._wp_index = 1  # next mission waypoint in AUTO (0 is the start)
        self._truth_every = max(1, round(truth_period_s / physics_dt))
        self.streams = MessageScheduler(self.params["SCHED_LOOP_RATE"])
        self.streams.options = int(self.params["MAV1_OPTIONS"])
        self._build = self._make_builders()
        self._param_transfer_until = -math.inf
        self._last_proximity_t = -math.inf  # OBSTACLE_DISTANCE that reached the autopilot
        self._turn_rate = 0.0  # the attitude controller's slewed turn-rate target (CCW)
        self._speed = 0.0  # the speed controller's accel-limited target
        self.lidar_outbox: deque[tuple[int, MAVLinkMessage]] = deque()  # wiring (c)
        # The autopilot's own rangefinders stream in DISTANCE_SENSOR (EXTRA3); another
        # component's send at their own rates.
        self._rf_streamed = self.rangefinder_component_id == component_id
        self._rf_due = [0.0] * self.sensors.rangefinder_count
        self._rf_interval = [1.0 / rf.rate_hz for rf in scenario.sensors.rangefinders]
        self._lidar_due = 0.0
        self._lidar_interval = 1.0 / scenario.sensors.lidar.rate_hz
        self._lidar_hb_due = 0.0
        self._next_event = 0.0
        self._window_clearance = math.inf  # lowest since take_min_clearance()
        self._footprint = scenario.vehicle.footprint_radius_m

    # ------------------------------------------------------------------ time

    @property
    def now(self) -> float:
        """Simulation time (s). Computed from the step count so it never drifts."""
        return self.steps * self.dt

    @property
    def time_boot_ms(self) -> int:
        return round((self.now - self.boot_t) * 1000.0)

    @property
    def time_boot_ns(self) -> int:
        return round((self.now - self.boot_t) * 1e9)

    # --------------------------------------------------------------- outputs

    def drain(self) -> list[Outgoing]:
        """Messages due to go out now, in order, as (source component, message)."""
        box = self._outbox
        if not box:
            return []
        if self.tx_delay_s <= 0.0:
            out = [(c, m) for _, c, m in box]
            box.clear()
            return out
        now = self.now + 1e-9
        out = []
        while box and box[0][0] <= now:
            _, c, m = box.popleft()
            out.append((c, m))
        return out

    def _send(self, msg: MAVLinkMessage, component: int | None = None) -> None:
        if self.link_cut:
            self.cut_tx += 1
            return
        self._outbox.append((self.now + self.tx_delay_s, component or self.component_id, msg))

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        self.statustexts.append((self.now, text))
        log.info("sim t=%.3f: %s", self.now, text)
        self._send(M.MAVLink_statustext_message(severity, text.encode()[:50]))
        if self.on_statustext is not None:
            self.on_statustext(self, text)

    def write_csv(self, path: str) -> None:
        """The truth log as CSV (header: ``smz_rover.sim.truth.TRUTH_FIELDS``)."""
        write_truth_csv(self.truth, path)

    # ------------------------------------------------------------- physics

    def start(self) -> None:
        """Emit what is due at t = 0 and record the first truth row. Call once."""
        if self.faults is not None:
            self.faults.poll(self)  # e.g. latency from t = 0
        self._record_truth()
        self._emit_due()

    def step(self) -> None:
        """Advance one physics step, then log truth and emit the messages now due."""
        u, r = self._attitude_control(*self._control())
        v = self.vehicle
        v.command(u, r)
        v.step(self.dt)
        self.steps += 1
        if self.faults is not None:
            self.faults.poll(self)  # before this instant's messages: a fault at t acts at t
        now = self.now
        # The clearance of every physics step: the collision check and the honest
        # minimum (``take_min_clearance``), not one sample per guidance tick.
        clearance = self.clearance()
        if clearance < self._window_clearance:
            self._window_clearance = clearance
        if not v.collided:
            self._check_collision(clearance)
        if self.steps % self._truth_every == 0:
            self._record_truth()
        if now + 1e-9 >= self._next_event:
            self._emit_due()

    def take_min_clearance(self) -> float:
        """The lowest clearance over the physics steps since the last call (or since
        the start), then start a new window: a runner's row holds its interval's minimum."""
        low, self._window_clearance = self._window_clearance, math.inf
        return low

    def clearance(self) -> float:
        """World clearance of the vehicle's reference point now (``World.clearance``)."""
        v = self.vehicle
        return self.world.clearance(v.north, v.east, self.now)

    def _check_collision(self, clearance: float) -> None:
        v = self.vehicle
        if clearance < self._footprint and not v.collided:
            self.collision_speed = abs(v.speed)  # the rover's own speed at contact
            v.collide()
            self.collision = (self.now, v.north, v.east)
            self.statustext(
                f"Collision t={self.now:.2f}s clearance {clearance:.2f}m",
                M.MAV_SEVERITY_CRITICAL,
            )

    def _record_truth(self) -> None:
        v = self.vehicle
        clearance = self.clearance()
        self._window_clearance = min(self._window_clearance, clearance)
        if not v.collided:
            self._check_collision(clearance)
        self.truth.append(
            TruthRow(
                self.now,
                v.north,
                v.east,
                math.degrees(v.heading),
                v.cmd_u,
                v.cmd_r,
                v.w_left,
                v.w_right,
                clearance,
                MODES.get(self.mode, str(self.mode)),
                self.armed,
                v.collided,
            )
        )

    # ------------------------------------------------------------- control

    def _control(self) -> tuple[float, float]:
        """Commanded (u, r_ccw) for the current mode."""
        if not self.armed:
            return 0.0, 0.0
        mode = self.mode
        if mode == GUIDED:
            return self._guided()
        if mode == AUTO:
            while self._wp_index < len(self.mission):
                cmd = self._goto(
                    self.mission[self._wp_index], self._wp_index == len(self.mission) - 1
                )
                if cmd is not None:
                    return cmd
                self._wp_index += 1
            self.statustext("Mission complete")
            self._set_mode(HOLD)
            return 0.0, 0.0
        if mode == RTL:
            cmd = self._goto(self.home, True)
            if cmd is not None:
                return cmd
            self.statustext("Reached home")
            self._set_mode(HOLD)
        return 0.0, 0.0

    def _attitude_control(self, u: float, r: float) -> tuple[float, float]:
        """What AR_AttitudeControl makes of a (speed, turn rate) target: the turn rate
        slewed by ATC_STR_ACC_MAX then clamped to ATC_STR_RAT_MAX and to ATC_TURN_MAX_G's
        lateral acceleration at the current speed, the speed slewed by
        ATC_ACCEL_MAX / ATC_DECEL_MAX (0 = ATC_ACCEL_MAX), 0 meaning no limit."""
        p = self.params
        if not self.armed:
            self._turn_rate = self._speed = 0.0
            return 0.0, 0.0
        dt = self.dt
        acc = math.radians(p["ATC_STR_ACC_MAX"])
        if acc > 0.0:
            r = min(max(r, self._turn_rate - acc * dt), self._turn_rate + acc * dt)
        self._turn_rate = r
        rate_max = math.radians(p["ATC_STR_RAT_MAX"])
        if rate_max > 0.0:
            r = min(max(r, -rate_max), rate_max)
        # ATC_TURN_MAX_G: lateral acceleration limit at the current speed (not below
        # 1 m/s, and never below 1 deg/s).
        g_max = max(
            p["ATC_TURN_MAX_G"] * GRAVITY_M_S2 / max(abs(self.vehicle.speed), TURN_SPEED_MIN_M_S),
            math.radians(1.0),
        )
        r = min(max(r, -g_max), g_max)
        accel = p["ATC_ACCEL_MAX"]
        decel = p["ATC_DECEL_MAX"] or accel
        slowing = abs(u) < abs(self._speed) or u * self._speed < 0.0
        limit = decel if slowing else accel
        if limit > 0.0:
            u = min(max(u, self._speed - limit * dt), self._speed + limit * dt)
        self._speed = u
        return u, r

    @property
    def has_origin(self) -> bool:
        """The EKF has an origin (a few seconds after boot): position, GUIDED, arming."""
        return self.now - self.boot_t >= self.ekf_origin_delay_s

    def _guided(self) -> tuple[float, float]:
        tg = self._target
        if tg is None:
            return 0.0, 0.0
        # Rover/mode_guided.cpp times out the heading, turn-rate and steering sub-modes;
        # a position target (SubMode::WP) is driven to however old it is.
        if tg.position is None and self.now - tg.received_t > GUIDED_TIMEOUT_S:
            if not self._timed_out:
                self._timed_out = True
                self.statustext("target not received last 3secs, stopping", M.MAV_SEVERITY_WARNING)
            return 0.0, 0.0
        if tg.position is not None:
            return self._goto(tg.position, True) or (0.0, 0.0)
        if tg.r is not None:
            return tg.u, tg.r
        if tg.heading is not None:
            return tg.u, self._turn_towards(tg.heading)
        return tg.u, 0.0

    def _turn_towards(self, heading_ned: float) -> float:
        """CCW yaw rate that turns the vehicle to a NED heading."""
        return -_HEADING_GAIN * wrap(heading_ned - self.vehicle.heading)

    def _goto(self, point: tuple[float, float], stop_there: bool) -> tuple[float, float] | None:
        """Drive to a point at WP_SPEED; None once within WP_RADIUS (arrived)."""
        v = self.vehicle
        dn, de = point[0] - v.north, point[1] - v.east
        dist = math.hypot(dn, de)
        if dist <= self.params["WP_RADIUS"] * (0.25 if stop_there else 1.0):
            return None
        err = wrap(math.atan2(de, dn) - v.heading)
        u = self.params["WP_SPEED"] * max(0.0, math.cos(err))
        if stop_there:
            u = min(u, math.sqrt(2.0 * _BRAKE_DECEL * dist))
        return u, -_HEADING_GAIN * err

    # --------------------------------------------------------- mode / arming

    def _set_mode(self, mode: int) -> bool:
        if mode not in MODES:
            return False
        if mode in (GUIDED, AUTO, RTL) and not self.has_origin:
            # Rover's position modes need a position estimate; ArduPilot says so.
            self.statustext(f"Flight mode change failed: {MODES[mode]} needs position")
            return False
        if mode != self.mode:
            self.mode = mode
            self._target = None
            self._timed_out = False
            if mode == AUTO:
                self._wp_index = 1
            self.statustext(f"Mode {MODES[mode]}")
        return True

    def prearm_failures(self) -> list[str]:
        """The pre-arm checks that fail now (AP_Arming), as ArduPilot reports them."""
        out = []
        if not self.has_origin:
            out.append("PreArm: EKF origin not set (no position estimate)")
        if (
            self.params.get("PRX1_TYPE") == PRX_TYPE_MAVLINK
            and self.now - self._last_proximity_t > PROXIMITY_TIMEOUT_S
        ):
            out.append("PreArm: PRX1: No Data")
        return out

    def _arm(self, arm: bool, force: bool = False) -> bool:
        if arm and not self.armed and not force:
            failures = self.prearm_failures()
            for text in failures:
                self.statustext(text, M.MAV_SEVERITY_CRITICAL)
            if failures:
                return False
        if arm != self.armed:
            self.armed = arm
            self.statustext("Arming motors" if arm else "Disarming motors")
        return True

    def reboot(self) -> None:
        """A fault hook: time_boot_ms restarts, MANUAL, disarmed, default streams, and
        no EKF origin until ``ekf_origin_delay_s`` has passed again."""
        self.boot_t = self.now
        self.mode = MANUAL
        self.armed = False
        self._target = None
        self._timed_out = False
        self._param_transfer_until = -math.inf
        self.streams.slowdown = 1
        self.streams.reset(self.now)
        self._next_event = self.now
        self.statustext("Rebooted (sim): ArduRover V4.5.0")

    def set_lidar(self, enabled: bool) -> None:
        """Start or stop the lidar bridge component (its HEARTBEAT and OBSTACLE_DISTANCE)."""
        if enabled and not self.lidar_enabled:
            self._lidar_due = self._lidar_hb_due = self.now
            self._next_event = self.now
        self.lidar_enabled = enabled

    # -------------------------------------------------------------- streams

    def set_interval(self, msg_id: int, interval_s: float | None) -> bool:
        """Set a message's interval directly (None = off), for fault injection and tests.
        False for a message the vehicle does not stream. A companion-side rangefinder's
        DISTANCE_SENSOR: one interval for all (0.0 = back to each one's own rate)."""
        if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR and self._companion_rangefinders:
            for i, rf in enumerate(self.scenario.sensors.rangefinders):
                if interval_s is None:
                    self._rf_interval[i] = self._rf_due[i] = math.inf
                else:
                    self._rf_interval[i] = interval_s or 1.0 / rf.rate_hz
                    self._rf_due[i] = self.now + self._rf_interval[i]
            self._next_event = min(self._next_event, *self._rf_due)
            return True
        ok = self.streams.set_interval_s(msg_id, interval_s, self.now)
        self._next_event = min(self._next_event, self.streams.next_event())
        return ok

    def interval_of(self, msg_id: int) -> float | None:
        """The interval (s) a message goes out at now, None if it is not sent."""
        if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR and self._companion_rangefinders:
            return self._rf_interval[0] if math.isfinite(self._rf_interval[0]) else None
        ms = self.streams.interval_ms(msg_id)
        return ms / 1000.0 if ms else None

    @property
    def _companion_rangefinders(self) -> bool:
        return bool(self._rf_interval) and not self._rf_streamed

    @property
    def param_transfer_active(self) -> bool:
        return self.now < self._param_transfer_until

    def _emit_due(self) -> None:
        now = self.now
        eps = 1e-9
        slow = 4 if self.param_transfer_active else 1
        if slow != self.streams.slowdown:
            self.streams.slowdown = slow
        v = self.vehicle
        for msg_id in self.streams.due(now):
            if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR:
                if self._rf_streamed and self._rf_due and not self.rangefinders_off:
                    for msg in self.sensors.distance_sensors(
                        list(range(len(self._rf_due))), self.time_boot_ms, v.north, v.east,
                        v.heading, now,
                    ):  # fmt: skip
                        self._send(msg)
                continue
            self._send_message(msg_id)
        nxt = self.streams.next_event()
        if not self._rf_streamed:
            due = [i for i, t in enumerate(self._rf_due) if t <= now + eps]
            if due and not self.rangefinders_off:
                for msg in self.sensors.distance_sensors(
                    due, self.time_boot_ms, v.north, v.east, v.heading, now
                ):
                    self._send(msg, self.rangefinder_component_id)
                for i in due:
                    self._rf_due[i] = max(self._rf_due[i] + self._rf_interval[i], now + eps * 2)
            if self._rf_due:
                nxt = min(nxt, *self._rf_due)
        if self.lidar_enabled:
            if self._lidar_hb_due <= now + eps:
                self._send_lidar(
                    M.MAVLink_heartbeat_message(
                        M.MAV_TYPE_GENERIC, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3
                    )
                )
                self._lidar_hb_due += LIDAR_HEARTBEAT_PERIOD_S
            if self._lidar_due <= now + eps:
                msg = self.sensors.obstacle_distance(
                    int(now * 1e6), v.north, v.east, v.heading, now, self.lidar_frame
                )
                if msg is not None:
                    self._send_lidar(msg)
                    if self.lidar_routed:
                        self._last_proximity_t = now  # the autopilot itself is fed
                self._lidar_due = max(self._lidar_due + self._lidar_interval, now + eps * 2)
            nxt = min(nxt, self._lidar_due, self._lidar_hb_due)
        if self.param_transfer_active:
            nxt = min(nxt, self._param_transfer_until)
        self._next_event = nxt

    def _send_lidar(self, msg: MAVLinkMessage) -> None:
        if self.lidar_routed:
            self._send(msg, self.lidar_component_id)
        elif self.link_cut:
            self.cut_tx += 1
        else:
            self.lidar_outbox.append((self.lidar_component_id, msg))

    def drain_lidar(self) -> list[Outgoing]:
        """What the bridge sends on its own link (wiring (c)), in order."""
        out = list(self.lidar_outbox)
        self.lidar_outbox.clear()
        return out

    def _send_message(self, msg_id: int) -> bool:
        """Build and queue one message by id; False if we cannot produce it."""
        build = self._build.get(msg_id)
        if build is None:
            return False
        if self.pose_off and msg_id in _POSE_MESSAGES:
            return True
        msg = build()
        if msg is not None:  # e.g. no origin yet: nothing to say
            self._send(msg)
        return True

    def _make_builders(self) -> dict[int, Callable[[], MAVLinkMessage | None]]:
        return {
            M.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat_message,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            M.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._origin,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._position_target,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }

    # ------------------------------------------------------------- messages

    def base_mode(self) -> int:
        bm = int(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if self.mode == MANUAL:
            bm |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.mode in (AUTO, RTL, GUIDED):
            bm |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            bm |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return bm

    def heartbeat_message(self) -> MAVLinkMessage:
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_GROUND_ROVER,
            M.MAV_AUTOPILOT_ARDUPILOTMEGA,
            self.base_mode(),
            self.mode,
            M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY,
            3,
        )

    def _sys_status(self) -> MAVLinkMessage:
        sensors = (
            M.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | M.MAV_SYS_STATUS_SENSOR_GPS
            | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | M.MAV_SYS_STATUS_AHRS
        )
        if self.sensors.rangefinder_count:
            sensors |= M.MAV_SYS_STATUS_SENSOR_LASER_POSITION
        if self.lidar_enabled:
            sensors |= M.MAV_SYS_STATUS_SENSOR_PROXIMITY
        # ArduPilot reports the fence healthy whenever it is not breached, present or not
        # (GCS tools such as MAVProxy announce a breach when that bit is missing).
        health = sensors | M.MAV_SYS_STATUS_GEOFENCE
        return M.MAVLink_sys_status_message(
            sensors, sensors, health, 100, 12600, -1, -1, 0, 0, 0, 0, 0, 0
        )

    def _system_time(self) -> MAVLinkMessage:
        return M.MAVLink_system_time_message(
            int((self._unix_epoch + self.now) * 1e6), self.time_boot_ms
        )

    def _velocity_ne(self) -> tuple[float, float]:
        v = self.vehicle
        u = v.speed
        return u * math.cos(v.heading), u * math.sin(v.heading)

    def _local_position(self) -> MAVLinkMessage | None:
        if not self.has_origin:
            return None  # send_local_position: no position relative to an origin
        v = self.vehicle
        vn, ve = self._velocity_ne()
        return M.MAVLink_local_position_ned_message(
            self.time_boot_ms, v.north, v.east, 0.0, vn, ve, 0.0
        )

    def _attitude(self) -> MAVLinkMessage:
        v = self.vehicle
        return M.MAVLink_attitude_message(
            self.time_boot_ms, 0.0, 0.0, wrap(v.heading), 0.0, 0.0, -v.yaw_rate
        )

    def _global_position(self) -> MAVLinkMessage:
        v = self.vehicle
        # Without an origin ArduPilot sends its (zero) stale location anyway.
        lat, lon = self.geo.to_global_e7(v.north, v.east) if self.has_origin else (0, 0)
        vn, ve = self._velocity_ne()
        hdg = round(math.degrees(v.heading) * 100.0) % 36000
        alt = round(self.geo.alt_m * 1000.0)
        return M.MAVLink_global_position_int_message(
            self.time_boot_ms, lat, lon, alt, 0, round(vn * 100.0), round(ve * 100.0), 0, hdg
        )

    def _origin(self) -> MAVLinkMessage | None:
        if not self.has_origin:
            return None
        lat, lon = self.geo.to_global_e7(0.0, 0.0)
        return M.MAVLink_gps_global_origin_message(
            lat, lon, round(self.geo.alt_m * 1000.0), int(self.now * 1e6)
        )

    def _home_position(self) -> MAVLinkMessage | None:
        if not self.has_origin:
            return None
        lat, lon = self.geo.to_global_e7(*self.home)
        return M.MAVLink_home_position_message(
            lat, lon, round(self.geo.alt_m * 1000.0), self.home[0], self.home[1], 0.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self.now * 1e6),
        )  # fmt: skip

    def _position_target(self) -> MAVLinkMessage:
        tg = self._target
        u = tg.u if tg else 0.0
        yaw_rate = -(tg.r or 0.0) if tg else 0.0
        return M.MAVLink_position_target_local_ned_message(
            self.time_boot_ms, M.MAV_FRAME_BODY_NED, 1511, 0, 0, 0, u, 0, 0, 0, 0, 0, 0, yaw_rate
        )

    def _autopilot_version(self) -> MAVLinkMessage:
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        )
        return M.MAVLink_autopilot_version_message(
            caps, _FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.system_id
        )

    # ------------------------------------------------------------- receive

    def _for_us(self, msg: MAVLinkMessage, component_too: bool = True) -> bool:
        ts = getattr(msg, "target_system", 0)
        if ts not in (0, self.system_id):
            return False
        return not component_too or getattr(msg, "target_component", 0) in (0, self.component_id)

    def hears(self, msg: MAVLinkMessage) -> bool:
        """False for a message lost to a cut link. A lockstep TIMESYNC reply still
        passes: it is the simulation's clock, not traffic of the modelled link."""
        return not self.link_cut or (msg.get_type() == "TIMESYNC" and int(msg.tc1) != 0)

    def handle(self, msg: MAVLinkMessage) -> None:
        """Apply one received message at the current simulation time."""
        if not self.hears(msg):
            self.cut_rx += 1
            return
        if msg.get_srcSystem() == self.system_id and msg.get_srcComponent() in (
            self.component_id,
            self.lidar_component_id,
        ):
            return  # our own echo (e.g. a broadcast medium)
        self.peer_seen = True
        handler = _HANDLERS.get(msg.get_type())
        if handler is not None:
            handler(self, msg)

    def _ack(self, msg: MAVLinkMessage, command: int, result: int) -> None:
        self._send(
            M.MAVLink_command_ack_message(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _on_command(self, msg: MAVLinkMessage) -> None:
        if not self._for_us(msg):
            return
        cmd = int(msg.command)
        p1, p2 = float(msg.param1), float(msg.param2)
        result = M.MAV_RESULT_ACCEPTED
        after: Callable[[], object] | None = None
        if cmd == M.MAV_CMD_DO_SET_MODE:
            # _set_mode_common: no custom mode -> DENIED; a refused mode -> FAILED.
            if not int(p1) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = M.MAV_RESULT_DENIED
            elif not self._set_mode(int(p2)):
                result = M.MAV_RESULT_FAILED
        elif cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p1 in (0.0, 1.0):
                if not self._arm(p1 == 1.0, force=p2 == FORCE_ARM_MAGIC):
                    result = M.MAV_RESULT_FAILED
            else:
                result = M.MAV_RESULT_UNSUPPORTED
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result, text = self._set_message_interval(int(p1), p2, float(msg.param3))
            if text is not None:
                self.statustext(text)
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p1)
            interval = self.interval_of(msg_id)
            us = -1 if interval is None else round(interval * 1e6)
            after = lambda: self._send(M.MAVLink_message_interval_message(msg_id, us))  # noqa: E731
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p1)
            if msg_id in self._build:
                after = lambda: self._send_message(msg_id)  # noqa: E731
            else:
                result = M.MAV_RESULT_UNSUPPORTED
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            after = lambda: self._send_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)  # noqa: E731
        elif cmd == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and int(p1) == 1:
            after = self.reboot
        else:
            result = M.MAV_RESULT_UNSUPPORTED
        self._ack(msg, cmd, result)
        if after is not None:
            after()

    def _set_message_interval(
        self, msg_id: int, interval_us: float, param3: float
    ) -> tuple[int, str | None]:
        if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR and self._companion_rangefinders:
            # A companion-side rangefinder is not the autopilot's to schedule; accepted
            # (0 = its own rate), as a set of sensors behind a router might be.
            if interval_us < -1.0:
                return M.MAV_RESULT_DENIED, None
            self.set_interval(msg_id, None if interval_us == -1.0 else interval_us * 1e-6)
            return M.MAV_RESULT_ACCEPTED, None
        result = self.streams.set_message_interval(msg_id, interval_us, param3, self.now)
        self._next_event = min(self._next_event, self.streams.next_event())
        return result

    def _on_request_data_stream(self, msg: MAVLinkMessage) -> None:
        if not self._for_us(msg):
            return
        if self.streams.request_data_stream(
            int(msg.req_stream_id), int(msg.req_message_rate), int(msg.start_stop), self.now
        ):
            self._next_event = min(self._next_event, self.streams.next_event())

    def _on_set_mode(self, msg: MAVLinkMessage) -> None:
        # GCS_MAVLINK::handle_set_mode (master) applies the mode and sends no ACK.
        if not self._for_us(msg, component_too=False):
            return
        if int(msg.base_mode) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._set_mode(int(msg.custom_mode))

    def _on_position_target(self, msg: MAVLinkMessage) -> None:
        if not self._for_us(msg) or self.mode != GUIDED or not self.has_origin:
            return
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        heading = self.vehicle.heading
        tg = _Target(self.now)
        body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        if not mask & (_PT_X | _PT_Y) and frame == M.MAV_FRAME_LOCAL_NED:
            tg.position = (float(msg.x), float(msg.y))
        elif not mask & _PT_VX or not mask & _PT_VY:
            vx = 0.0 if mask & _PT_VX else float(msg.vx)
            vy = 0.0 if mask & _PT_VY else float(msg.vy)
            direction: float | None = None
            if body:
                # A skid-steer cannot strafe: forward speed is vx, vy only steers.
                tg.u = vx
                if vy:
                    direction = heading + math.atan2(vy, vx)
            elif frame == M.MAV_FRAME_LOCAL_NED:
                tg.u = vx * math.cos(heading) + vy * math.sin(heading)
                if vx or vy:
                    direction = math.atan2(vy, vx)
            else:
                return  # a frame Rover does not take for velocity
            if direction is not None:
                tg.heading = direction
        elif frame not in (
            M.MAV_FRAME_LOCAL_NED,
            M.MAV_FRAME_BODY_NED,
            M.MAV_FRAME_BODY_OFFSET_NED,
        ):
            return
        if not mask & _PT_YAW_RATE:
            tg.r = -float(msg.yaw_rate)  # NED clockwise -> planar CCW
        elif not mask & _PT_YAW:
            tg.heading = float(msg.yaw) + (heading if body else 0.0)
        if tg.heading is not None and tg.position is None and tg.u < 0.0:
            tg.heading = None  # reversing along a direction: just hold the current yaw
        speed_max = self.params["WP_SPEED"]  # constrained to get_speed_default()
        tg.u = min(max(tg.u, -speed_max), speed_max)
        self._accept_target(tg)

    def _on_attitude_target(self, msg: MAVLinkMessage) -> None:
        if not self._for_us(msg) or self.mode != GUIDED:
            return
        mask = int(msg.type_mask)
        tg = _Target(self.now)
        if not mask & _AT_THROTTLE:
            tg.u = max(-1.0, min(1.0, float(msg.thrust))) * self.params["WP_SPEED"]
        if not mask & _AT_YAW_RATE:
            tg.r = -float(msg.body_yaw_rate)
        elif not mask & _AT_ATTITUDE:
            w, x, y, z = (float(q) for q in msg.q)
            tg.heading = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        self._accept_target(tg)

    def _accept_target(self, tg: _Target) -> None:
        self._timed_out = False
        self._target = tg

    def _on_timesync(self, msg: MAVLinkMessage) -> None:
        if int(msg.tc1) == 0:
            # A request: answer as ArduPilot does (tc1 = our time in ns, ts1 echoed).
            self._send(M.MAVLink_timesync_message(self.time_boot_ns, int(msg.ts1)))
        elif self.on_timesync_reply is not None:
            self.on_timesync_reply(int(msg.ts1), msg)

    # -------------------------------------------------------------- mission

    def _mission_item(self, seq: int) -> tuple[int, int, int, int, float]:
        """(frame, command, lat_e7, lon_e7, z) of mission item seq (0 = home)."""
        if seq == 0:  # home: absolute altitude, as ArduPilot sends it
            lat, lon = self.geo.to_global_e7(*self.home)
            return M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, lat, lon, self.geo.alt_m
        lat, lon = self.geo.to_global_e7(*self.mission[seq])
        return M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, lat, lon, 0.0

    def _on_mission_request_list(self, msg: MAVLinkMessage) -> None:
        if (
            not self._for_us(msg)
            or int(getattr(msg, "mission_type", 0)) != M.MAV_MISSION_TYPE_MISSION
        ):
            return
        self._send(
            M.MAVLink_mission_count_message(
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                len(self.mission),
                M.MAV_MISSION_TYPE_MISSION,
            )
        )

    def _on_mission_request(self, msg: MAVLinkMessage) -> None:
        if (
            not self._for_us(msg)
            or int(getattr(msg, "mission_type", 0)) != M.MAV_MISSION_TYPE_MISSION
        ):
            return
        seq = int(msg.seq)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if not 0 <= seq < len(self.mission):
            self._send(M.MAVLink_mission_ack_message(*src, M.MAV_MISSION_INVALID_SEQUENCE))
            return
        frame, command, lat, lon, z = self._mission_item(seq)
        current = 1 if seq == 0 else 0
        if msg.get_type() == "MISSION_REQUEST_INT":
            item = M.MAVLink_mission_item_int_message(
                *src, seq, frame, command, current, 1, 0, 0, 0, 0, lat, lon, z
            )
        else:
            # Legacy request: ArduPilot answers with the float MISSION_ITEM.
            if frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT:
                frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT
            item = M.MAVLink_mission_item_message(
                *src, seq, frame, command, current, 1, 0, 0, 0, 0, lat * 1e-7, lon * 1e-7, z
            )
        self._send(item)

    def _on_mission_ack(self, msg: MAVLinkMessage) -> None:
        pass  # the GCS closing a download; nothing to do

    def _on_mission_write(self, msg: MAVLinkMessage) -> None:
        if self._for_us(msg):
            self._send(
                M.MAVLink_mission_ack_message(
                    msg.get_srcSystem(), msg.get_srcComponent(), M.MAV_MISSION_DENIED,
                    int(getattr(msg, "mission_type", 0)),
                )
            )  # fmt: skip

    # -------------------------------------------------------------- params

    def _param_value(self, name: str) -> MAVLinkMessage:
        names = list(self.params)
        return M.MAVLink_param_value_message(
            name.encode(), self.params[name], M.MAV_PARAM_TYPE_REAL32, len(names), names.index(name)
        )

    def _on_param_request_list(self, msg: MAVLinkMessage) -> None:
        if self._for_us(msg):
            for name in self.params:
                self._send(self._param_value(name))
            # The channel is busy with Rover's whole table for this long: streams x4.
            self._param_transfer_until = self.now + self.param_transfer_s
            self._next_event = self.now

    def _on_param_request_read(self, msg: MAVLinkMessage) -> None:
        if not self._for_us(msg):
            return
        name = (
            msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        )
        name = name.rstrip("\x00")
        idx = int(msg.param_index)
        names = list(self.params)
        if idx >= 0 and idx < len(names):
            name = names[idx]
        if name in self.params:
            self._send(self._param_value(name))

    def _on_param_set(self, msg: MAVLinkMessage) -> None:
        if not self._for_us(msg):
            return
        name = (
            msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        )
        name = name.rstrip("\x00")
        settable: tuple[str, ...] = (
            "WP_SPEED",
            "WP_RADIUS",
            "ATC_STR_RAT_MAX",
            "ATC_STR_ACC_MAX",
            "ATC_ACCEL_MAX",
        )
        settable += ("ATC_DECEL_MAX", "PRX1_TYPE")
        if name in settable and math.isfinite(msg.param_value):
            self.params[name] = max(float(msg.param_value), 0.0)
        if name in self.params:
            self._send(self._param_value(name))


_HANDLERS: dict[str, Callable[[Autopilot, MAVLinkMessage], None]] = {
    "COMMAND_LONG": Autopilot._on_command,
    "COMMAND_INT": Autopilot._on_command,
    "SET_MODE": Autopilot._on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": Autopilot._on_position_target,
    "SET_ATTITUDE_TARGET": Autopilot._on_attitude_target,
    "TIMESYNC": Autopilot._on_timesync,
    "MISSION_REQUEST_LIST": Autopilot._on_mission_request_list,
    "MISSION_REQUEST_INT": Autopilot._on_mission_request,
    "MISSION_REQUEST": Autopilot._on_mission_request,
    "MISSION_ACK": Autopilot._on_mission_ack,
    "MISSION_COUNT": Autopilot._on_mission_write,
    "MISSION_CLEAR_ALL": Autopilot._on_mission_write,
    "PARAM_REQUEST_LIST": Autopilot._on_param_request_list,
    "PARAM_REQUEST_READ": Autopilot._on_param_request_read,
    "PARAM_SET": Autopilot._on_param_set,
    "REQUEST_DATA_STREAM": Autopilot._on_request_data_stream,
}
