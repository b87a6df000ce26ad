"""The records a run returns: one rover's (``RunResult``, a ``TickRow`` per guidance
tick) and a fleet's (``FleetResult``). Runners make them; ``outputs`` writes them;
``plots`` draws them. They depend on nothing else of the scenario layer."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

TRAJECTORY_FIELDS = (
    "t",
    "north",
    "east",
    "heading_deg",
    "u",
    "r",
    "w_left",
    "w_right",
    "avoiding",
    "clearance",
    "action",
    "mode",
    "target",
    "side",
    "c_oa_north",
    "c_oa_east",
    "smz_distance",
    "cross_track",
    "s",
)


@dataclass
class TickRow:
    t: float
    north: float
    east: float
    heading_deg: float
    u: float  # actual forward speed from the wheels (simulator)
    r: float  # actual yaw rate, rad/s, counter-clockwise positive
    w_left: float  # actual wheel speeds (simulator)
    w_right: float
    avoiding: bool
    clearance: float
    action: str
    mode: str
    target: str
    side: int
    c_oa_north: float | None
    c_oa_east: float | None
    smz_distance: float | None
    cross_track: float | None
    s: float | None


@dataclass
class PlanTrace:
    """One of the planner's routes (issue 18): when it was made, its status, its
    waypoints [north, east]."""

    t: float
    status: str
    waypoints_ne: list[tuple[float, float]]


@dataclass
class RunResult:
    name: str
    outcome: str  # reached | collision | timeout | stopped
    duration_s: float
    min_clearance_m: float
    max_wheel_ratio: float
    r_s_m: float
    y_max_m: float
    intrusion_bound_m: float
    max_intrusion_m: float
    path_length_m: float  # travelled
    avoid_fraction: float
    ticks: int
    late_ticks: int
    setpoints: int
    seed: int
    sim_time_s: float
    wall_time_s: float
    real_time_factor: float
    # Contacts (the simulator latches at the first: 0 or 1 each), told apart by the
    # rover's own speed then: a moving obstacle driving into a stopped rover is not
    # the rover's doing (issue 15, passive safety).
    contacts_moving: int = 0
    contacts_stopped: int = 0
    engagements: list[dict[str, float]] = field(default_factory=list)
    barn: dict[str, Any] | None = None
    safety_margin_m: float = math.nan  # B_S the service used (the scenario's or --config's)
    rows: list[TickRow] = field(default_factory=list, repr=False)
    # The planner's (planner.enabled only; empty otherwise): some of its routes (every
    # k-th, bounded), the last route, and the last map's occupied cells [north, east].
    plans: list[PlanTrace] = field(default_factory=list, repr=False)
    final_plan: PlanTrace | None = field(default=None, repr=False)
    map_ne: list[tuple[float, float]] = field(default_factory=list, repr=False)
    map_cell_m: float = field(default=0.0, repr=False)

    def summary(self) -> dict[str, Any]:
        # Without the rows and routes first: asdict copies every row, to be dropped.
        bare = replace(self, rows=[], plans=[], final_plan=None, map_ne=[])
        data = asdict(bare)
        for name in ("rows", *PLANNER_FIELDS):
            data.pop(name)
        return data

    def planner_views(self) -> dict[str, Any]:
        """What plans.json holds: the kept routes, the last one and the last map."""
        return {
            "plans": [asdict(p) for p in self.plans],
            "final_plan": asdict(self.final_plan) if self.final_plan is not None else None,
            "map_cell_m": self.map_cell_m,
            "map_ne": [list(c) for c in self.map_ne],
        }


PLANNER_FIELDS = ("plans", "final_plan", "map_ne", "map_cell_m")


SEPARATION_FIELDS = ("t", "min_distance_m", "min_gap_m", "pair")


@dataclass
class FleetResult:
    name: str
    outcome: str  # reached (all) | collision (any) | timeout | stopped
    fleet_enabled: bool
    ids: list[str]
    duration_s: float
    min_distance_m: float  # centre to centre, over every pair and every instant
    min_gap_m: float  # minus the pair's footprints: < 0 is a collision
    min_pair: list[str]
    min_t: float
    required_gap_m: float  # B_S of that pair: gap >= this is the fleet's certificate
    respected: bool  # every pair kept its footprints + B_S
    collision: dict[str, Any] | None  # between rovers: {t, pair, distance_m}
    pairs: dict[str, dict[str, float]]  # "a-b" -> min distance, gap, required gap, t
    telemetry_age_s: dict[str, dict[str, float]]  # per rover: median, p95, max, count
    inject_delay_s: dict[str, float]
    sim_time_s: float
    wall_time_s: float
    real_time_factor: float
    max_real_time_factor: float | None
    delivery_wait_s: float
    late_deliveries: int  # barriers where a rover's state was still missing after the wait
    router: str
    delay: dict[str, Any] | None = None  # degradation vs the same fleet without delay
    secure: bool = False  # mutual TLS and access control on (fleet_security.py)
    rovers: list[RunResult] = field(default_factory=list, repr=False)
    separation: list[tuple[float, float, float, str]] = field(default_factory=list, repr=False)

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            k: getattr(self, k)
            for k in self.__dataclass_fields__
            if k not in ("rovers", "separation")
        }
        out["kind"] = "fleet"
        out["rovers"] = [
            {"id": rid, **r.summary()} for rid, r in zip(self.ids, self.rovers, strict=True)
        ]
        return out
