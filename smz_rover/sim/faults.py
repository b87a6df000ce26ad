"""Fault injection for the simulator: a schedule of faults, each switched on and off
on simulation time.

A fault is written ``KIND[=VALUE]@WHEN[:DURATION]`` (``smz-rover sim --fault``, or
``parse_fault`` in Python):

- ``WHEN`` is simulation seconds since the simulator started (``12.5``), or
  ``moving+T``: T seconds after the vehicle first drives (GUIDED, armed, faster than
  0.5 m/s), which is what a test of "a fault while the rover moves" needs whatever
  the service's start-up time is;
- ``DURATION`` (seconds) ends the fault; without it the fault lasts to the end
  (``reboot`` is instantaneous: its duration is the boot time, see below).

Kinds (what an engineer testing in SITL breaks with ArduPilot's SIM_* parameters or
MAVProxy's ``link`` commands, here in one place):

- ``reboot``: the autopilot reboots: ``time_boot_ms`` restarts from 0 at WHEN,
  MANUAL, disarmed, default streams. With a DURATION it is silent (sends and hears
  nothing) for that long first, as a real board while it boots.
- ``lidar_off``: the lidar bridge component stops (no HEARTBEAT, no
  OBSTACLE_DISTANCE) and comes back after DURATION.
- ``rangefinders_off``: no DISTANCE_SENSOR; they resume at the rate they had.
- ``pose_off``: LOCAL_POSITION_NED, ATTITUDE and GLOBAL_POSITION_INT stop (an EKF
  failure); they resume at the rates they had.
- ``link_drop``: the link is cut both ways: nothing is sent and everything received
  is lost (a radio out of range, a cut cable).
- ``latency=MS``: everything the vehicle sends leaves MS milliseconds (simulation
  time) late, in order.

In lockstep the simulator's TIMESYNC requests and their replies are the simulation's
clock, not traffic of the modelled link: they pass a ``link_drop``, so the
controller's clock keeps running while the link is down, as a real one would.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from smz_rover.sim.link import SimLink
from smz_rover.sim.vehicle import SkidSteer

log = logging.getLogger(__name__)

KINDS = ("reboot", "lidar_off", "rangefinders_off", "pose_off", "link_drop", "latency")
MOVING_SPEED_M_S = 0.5
_POSE_IDS = (
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
)
_SYNTAX = re.compile(
    r"^(?P<kind>[a-z_]+)(?:=(?P<value>[^@]+))?@(?P<when>(?:moving\+)?[^:]+)(?::(?P<dur>.+))?$"
)


class FaultTarget(Protocol):
    """What the faults act on: the modelled link (cut, delay), the vehicle's sensors,
    its reboot, and the state that says when it first drove (the autopilot)."""

    link: SimLink
    vehicle: SkidSteer
    armed: bool
    mode: int
    pose_off: bool
    rangefinders_off: bool

    @property
    def now(self) -> float: ...

    def reboot(self) -> None: ...

    def set_lidar(self, enabled: bool) -> None: ...


class FaultError(ValueError):
    """A fault specification that does not parse; the message is one line."""


@dataclass(frozen=True, slots=True)
class Fault:
    kind: str
    at_s: float  # simulation time, or seconds after "moving" when after_moving
    duration_s: float | None = None  # None: to the end (reboot: no silent boot time)
    value: float | None = None  # latency: milliseconds
    after_moving: bool = False

    def __str__(self) -> str:
        value = "" if self.value is None else f"={self.value:g}"
        when = f"moving+{self.at_s:g}" if self.after_moving else f"{self.at_s:g}"
        dur = "" if self.duration_s is None else f":{self.duration_s:g}"
        return f"{self.kind}{value}@{when}{dur}"


def _number(text: str, what: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise FaultError(f"fault {spec!r}: {what} {text!r} is not a number") from None
    if not (math.isfinite(value) and value >= 0.0):
        raise FaultError(f"fault {spec!r}: {what} must be a finite number >= 0, not {text}")
    return value


def parse_fault(spec: str) -> Fault:
    """``KIND[=VALUE]@WHEN[:DURATION]`` -> Fault (FaultError, one line, if malformed)."""
    m = _SYNTAX.match(spec.strip())
    if m is None:
        raise FaultError(f"fault {spec!r}: expected KIND[=VALUE]@WHEN[:DURATION]")
    kind = m["kind"]
    if kind not in KINDS:
        raise FaultError(f"fault {spec!r}: unknown kind {kind!r} (one of {', '.join(KINDS)})")
    when = m["when"]
    after_moving = when.startswith("moving+")
    at_s = _number(when.removeprefix("moving+"), "time", spec)
    duration = None if m["dur"] is None else _number(m["dur"], "duration", spec)
    if duration is not None and duration <= 0.0 and kind != "reboot":
        raise FaultError(f"fault {spec!r}: duration must be > 0")
    value = None if m["value"] is None else _number(m["value"], "value", spec)
    if kind == "latency" and value is None:
        raise FaultError(f"fault {spec!r}: latency needs a value in ms (latency=200@...)")
    if kind != "latency" and value is not None:
        raise FaultError(f"fault {spec!r}: {kind} takes no value")
    return Fault(kind, at_s, duration, value, after_moving)


@dataclass(slots=True)
class _Active:
    fault: Fault
    ends_at: float
    saved: dict[int, float | None] = field(default_factory=dict)  # stream intervals


class FaultSchedule:
    """Switches faults on and off as simulation time passes (``poll`` after each step).

    ``log`` records ``(t, "start"|"end", str(fault))``: what a test compares its
    observations with, on the simulator's own clock.
    """

    def __init__(self, faults: Iterable[Fault]) -> None:
        self.pending: list[Fault] = list(faults)
        self.active: list[_Active] = []
        self.log: list[tuple[float, str, str]] = []
        self.moving_t: float | None = None  # when the vehicle first drove

    def add(self, fault: Fault) -> None:
        self.pending.append(fault)

    def started(self, kind: str) -> float | None:
        """Simulation time at which the first fault of ``kind`` started (None: not yet)."""
        return next((t for t, what, f in self.log if what == "start" and _kind(f) == kind), None)

    def ended(self, kind: str) -> float | None:
        return next((t for t, what, f in self.log if what == "end" and _kind(f) == kind), None)

    def poll(self, ap: FaultTarget) -> None:
        now = ap.now
        if (
            self.moving_t is None
            and ap.armed
            and ap.mode == mavlink.ROVER_MODE_GUIDED
            and ap.vehicle.speed > MOVING_SPEED_M_S
        ):
            self.moving_t = now
        if self.active:
            for act in [a for a in self.active if now + 1e-9 >= a.ends_at]:
                self.active.remove(act)
                self._end(ap, act)
        if not self.pending:
            return
        for fault in list(self.pending):
            if fault.after_moving:
                if self.moving_t is None:
                    continue
                start = self.moving_t + fault.at_s
            else:
                start = fault.at_s
            if now + 1e-9 >= start:
                self.pending.remove(fault)
                self._start(ap, fault)

    def _start(self, ap: FaultTarget, fault: Fault) -> None:
        now = ap.now
        self.log.append((now, "start", str(fault)))
        log.info("sim t=%.3f: fault %s starts", now, fault)
        act = _Active(fault, math.inf if fault.duration_s is None else now + fault.duration_s)
        kind = fault.kind
        if kind == "reboot":
            ap.reboot()
            if not fault.duration_s:
                self.log.append((now, "end", str(fault)))
                return
            ap.link.cut = True  # booting: nothing in or out until the end
        elif kind == "lidar_off":
            ap.set_lidar(False)
        elif kind == "rangefinders_off":
            # The sensors fall silent; the streams stay as asked (a service asking for
            # them again cannot bring them back).
            ap.rangefinders_off = True
        elif kind == "pose_off":
            ap.pose_off = True  # the EKF gives no pose: nothing to stream
        elif kind == "link_drop":
            ap.link.cut = True
        elif kind == "latency":
            assert fault.value is not None
            ap.link.tx_delay_s = fault.value / 1000.0
        self.active.append(act)

    def _end(self, ap: FaultTarget, act: _Active) -> None:
        now = ap.now
        fault = act.fault
        self.log.append((now, "end", str(fault)))
        log.info("sim t=%.3f: fault %s ends", now, fault)
        kind = fault.kind
        if kind in ("reboot", "link_drop"):
            ap.link.cut = any(a.fault.kind in ("reboot", "link_drop") for a in self.active)
        elif kind == "lidar_off":
            ap.set_lidar(True)
        elif kind == "rangefinders_off":
            ap.rangefinders_off = False
        elif kind == "pose_off":
            ap.pose_off = False
        elif kind == "latency":
            ap.link.tx_delay_s = 0.0


def _kind(spec: str) -> str:
    return spec.split("=", 1)[0].split("@", 1)[0]
