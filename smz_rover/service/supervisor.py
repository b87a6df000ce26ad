"""Engagement and failsafes as one pure decision, taken at every tick.

- IDLE: not ours to drive (link down, not armed, or not GUIDED): send nothing.
- STOP: GUIDED and armed, but a cause forbids motion (pose or range data stale,
  no path yet, sensors too short for 2 r_S, a guidance fault, end of path):
  send a zero setpoint every tick, so the rover stops at once and stays stopped.
- DRIVE: everything fresh: send the guidance's setpoint.

The decision has no memory, so driving resumes exactly when the cause clears.
"""

from __future__ import annotations

import enum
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


@dataclass(frozen=True, slots=True)
class Decision:
    action: Action
    reason: str  # why not driving ("" when driving)

    @property
    def is_failsafe(self) -> bool:
        return self.action is Action.STOP and self.reason != REASON_END


REASON_END = "end of path"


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
    if not i.sensors_reach:
        return Decision(Action.STOP, "sensors do not reach 2 r_S")
    if not i.path_ready:
        return Decision(Action.STOP, "no path")
    if i.guidance_fault is not None:
        return Decision(Action.STOP, f"guidance fault: {i.guidance_fault}")
    if i.reached:
        return Decision(Action.STOP, REASON_END)
    return Decision(Action.DRIVE, "")
