"""The service's counters, and the telemetry state and status reports built from what
the parts know (pure: values in, a JSON-ready dict out)."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from smz_rover.core.guidance import Command
from smz_rover.core.law import wheel_speeds
from smz_rover.core.params import Vehicle
from smz_rover.service.sensing import Origin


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


@dataclass(frozen=True)
class Situation:
    """What the telemetry state and the status both say of the service's situation."""

    mode: str | None
    armed: bool
    link_up: bool
    action: str  # the supervisor's decision
    reason: str
    failsafe: bool
    r_s_m: float  # grown with the measured link latency


def telemetry_state(
    sit: Situation,
    *,
    t: float,
    north: float,
    east: float,
    yaw: float,
    vehicle: Vehicle,
    stamp: float,
    v_ne: tuple[float, float],
    origin: Origin | None,
    cmd: Command | None,
    sent: tuple[float, float],
) -> dict[str, Any]:
    """One telemetry state. ``sent``: the (u, r) that left, after the last guard, for
    the wheel speeds; ``cmd`` None: not driving (zeros, no target)."""
    state: dict[str, Any] = {
        "t": t,
        "north": north,
        "east": east,
        "heading_deg": math.degrees(yaw) % 360.0,
        "mode": sit.mode,
        "armed": sit.armed,
        "engaged": sit.action == "drive",
        "link": "up" if sit.link_up else "down",
        "failsafe": sit.reason if sit.failsafe else None,
        "w_max": vehicle.wheel_speed_max_rad_s,
        "r_s": sit.r_s_m,
        # What the other rovers of a fleet need to avoid this one (docs/fleet.md).
        "stamp": stamp,
        "footprint_m": vehicle.footprint_radius_m,
        "v_ne": [v_ne[0], v_ne[1]],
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
        w_left, w_right = wheel_speeds(sent[0], sent[1], vehicle)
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
    return state


def status_report(
    sit: Situation,
    c: Counters,
    *,
    version: str,
    vehicle_id: str,
    endpoint: str,
    rate_hz: float,
    y_max_m: float,
    cruise_speed_m_s: float,
    path_m: float | None,
    reached: bool,
    link_latency_s: float,
    fleet_in_view: int | None,
    fleet_counters: dict[str, int] | None,
    measured_rates_hz: dict[str, float],
    range_dropped: dict[str, int],
    pose_dropped: dict[str, int],
    link_counters: tuple[dict[str, int], int, int] | None,  # rx_bad, tx_dropped, reconnects
    stream_reasks: int,
    stream_denied: int,
) -> dict[str, Any]:
    """A summary for ground tools and telemetry's status queryable."""
    rx_bad, tx_dropped, reconnects = link_counters if link_counters else ({}, 0, 0)
    return {
        "version": version,
        "vehicle_id": vehicle_id,
        "decision": sit.action,
        "reason": sit.reason,
        "mode": sit.mode,
        "armed": sit.armed,
        "link_up": sit.link_up,
        "endpoint": endpoint,
        "rate_hz": rate_hz,
        "r_s_m": sit.r_s_m,  # grown with the measured link latency
        "y_max_m": y_max_m,
        "cruise_speed_m_s": cruise_speed_m_s,
        "path_m": path_m,
        "reached": reached,
        "link_latency_ms": round(link_latency_s * 1e3, 1),
        "fleet_in_view": fleet_in_view,
        # The fleet channel's counters (states refused as not their sender's own,
        # ...) here too, so that status.json, not only zenoh's status, carries them.
        "fleet_counters": fleet_counters,
        "measured_rates_hz": dict(measured_rates_hz),
        "counters": {
            "ticks": c.ticks,
            "late_ticks": c.late_ticks,
            "deadline_ticks": c.deadline_ticks,
            "setpoints": c.setpoints,
            "stops": c.stops,
            "clipped_setpoints": c.clipped_setpoints,
            "guidance_faults": c.guidance_faults,
            "ignored": dict(c.ignored),
            "range_dropped": dict(range_dropped),
            "pose_dropped": dict(pose_dropped),
            "rx_bad": dict(rx_bad),
            "tx_dropped": tx_dropped,
            "reconnects": reconnects,
            "stream_reasks": stream_reasks,
            "stream_denied": stream_denied,
            "turn_rate_capped": c.turn_rate_capped,
        },
    }
