"""Engagement and failsafes as one pure decision, taken at every tick.

- IDLE: not ours to drive (link down, not armed, or not GUIDED): send nothing.
- STOP: GUIDED and armed, but a cause forbids motion (pose or range data stale,
  with ``fleet.enabled`` the fleet channel down or silent, no path yet, sensors too
  short for 2 r_S, a guidance fault, end of path): send a zero setpoint every tick,
  so the rover stops at once and stays stopped.
- DRIVE: everything fresh: send the guidance's setpoint.

The decision has no memory, so driving resumes exactly when the cause clears.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class Action(enum.Enum):
    IDLE = "idle"
    STOP = "stop"
    DRIVE = "drive"


@dataclass(frozen=True, slots=True)
class Inputs:
    link_up: bool
    guided: bool
    armed: bool
    pose_age_s: float
    pose_timeout_s: float
    stale_ranges: tuple[str, ...]
    sensors_reach: bool  # the configured sensors see at least 2 r_S
    path_ready: bool
    reached: bool
    guidance_fault: str | None
    # Fleet (fleet.enabled only): is the telemetry session that carries the other
    # rovers' states open, and how old is the freshest state heard from any of them
    # (None: none heard yet, so there is no neighbour to lose sight of).
    fleet_enabled: bool = False
    fleet_channel_up: bool = True
    fleet_silent_s: float | None = None
    fleet_max_age_s: float = math.inf


@dataclass(frozen=True, slots=True)
class Decision:
    action: Action
    reason: str  # why not driving ("" when driving)

    @property
    def is_failsafe(self) -> bool:
        return self.action is Action.STOP and self.reason != REASON_END


REASON_END = "end of path"
REASON_FLEET_DOWN = "fleet channel down"
REASON_FLEET_SILENT = "fleet silent"


def decide(i: Inputs) -> Decision:
    if not i.link_up:
        return Decision(Action.IDLE, "autopilot link down")
    if not i.armed:
        return Decision(Action.IDLE, "disarmed")
    if not i.guided:
        return Decision(Action.IDLE, "not in GUIDED")
    if i.pose_age_s > i.pose_timeout_s:
        return Decision(Action.STOP, "pose stale")
    if i.stale_ranges:
        return Decision(Action.STOP, "range stale: " + ", ".join(i.stale_ranges))
    if i.fleet_enabled and not i.fleet_channel_up:
        return Decision(Action.STOP, REASON_FLEET_DOWN)
    if i.fleet_enabled and i.fleet_silent_s is not None and i.fleet_silent_s > i.fleet_max_age_s:
        # The neighbours known so far are no longer seen (core.fleet drops states older
        # than max_age_s): driving on would be driving blind to them.
        return Decision(Action.STOP, REASON_FLEET_SILENT)
    if not i.sensors_reach:
        return Decision(Action.STOP, "sensors do not reach 2 r_S")
    if not i.path_ready:
        return Decision(Action.STOP, "no path")
    if i.guidance_fault is not None:
        return Decision(Action.STOP, f"guidance fault: {i.guidance_fault}")
    if i.reached:
        return Decision(Action.STOP, REASON_END)
    return Decision(Action.DRIVE, "")
