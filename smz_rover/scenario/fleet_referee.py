"""The fleet runner's referee: what it tracks of each rover, the closest approach of
two rovers within a tick, each rover's outcome, and the fleet's result record (the
pairs' separations against their footprints + B_S, telemetry ages, the degradation
under an injected delay)."""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from typing import Any

from smz_rover.config import Config
from smz_rover.scenario.fleet_clock import Pacing
from smz_rover.scenario.fleet_network import FleetView
from smz_rover.scenario.results import FleetResult, TickRow
from smz_rover.scenario.runner import STILL_FOR_S, run_result
from smz_rover.service.daemon import Service
from smz_rover.sim.autopilot import Autopilot
from smz_rover.world.model import FleetScenario, Scenario


@dataclass
class RoverRun:
    """What the runner tracks of one rover while the fleet runs."""

    rover_id: str
    scenario: Scenario
    cfg: Config
    footprint_m: float
    safety_margin_m: float
    ap: Autopilot | None = None
    service: Service | None = None
    view: FleetView | None = None
    rows: list[TickRow] = field(default_factory=list)
    engagements: list[dict[str, float]] = field(default_factory=list)
    outcome: str | None = None
    still_since: float = math.inf
    ages: list[float] = field(default_factory=list)  # telemetry age at arrival (sim s)
    delay_s: float = 0.0
    sink: Any = None  # record_dir: this rover's MCAP sink (telemetry/foxglove_sink.py)
    moving_world: bool = False


def closest_approach(
    a0: tuple[float, float],
    a1: tuple[float, float],
    b0: tuple[float, float],
    b1: tuple[float, float],
) -> tuple[float, float]:
    """Minimum distance between two points moving linearly from *0 to *1 over one tick,
    and the fraction of the tick where it occurs: a head-on pair closes 0.2 m per
    20 Hz tick, too coarse for a separation measured in centimetres."""
    d0n, d0e = a0[0] - b0[0], a0[1] - b0[1]
    d1n, d1e = a1[0] - b1[0], a1[1] - b1[1]
    vn, ve = d1n - d0n, d1e - d0e
    vv = vn * vn + ve * ve
    s = 0.0 if vv <= 1e-18 else min(1.0, max(0.0, -(d0n * vn + d0e * ve) / vv))
    return math.hypot(d0n + s * vn, d0e + s * ve), s


def update_outcome(run: RoverRun, t: float, timeout: float) -> None:
    if run.outcome is not None:
        return
    assert run.ap is not None and run.service is not None
    if run.ap.collision is not None:
        run.outcome = "collision"
    elif run.service.reached:
        run.outcome = "reached"
    elif t >= timeout:
        run.outcome = "stopped" if t - run.still_since >= STILL_FOR_S else "timeout"


def age_stats(ages: list[float]) -> dict[str, float]:
    if not ages:
        return {"count": 0}
    ordered = sorted(ages)
    return {
        "count": len(ordered),
        "median": statistics.median(ordered),
        "p95": ordered[min(len(ordered) - 1, int(0.95 * len(ordered)))],
        "max": ordered[-1],
    }


def fleet_result(
    fleet: FleetScenario,
    runs: list[RoverRun],
    pairs: list[tuple[int, int]],
    pair_min: dict[tuple[int, int], tuple[float, float]],
    separation: list[tuple[float, float, float, str]],
    collision: list[dict[str, Any]],
    t_end: float,
    wall: float,
    pacing: Pacing,
    late_deliveries: int,
    endpoint: str,
    baseline: FleetResult | None,
) -> FleetResult:
    results = []
    for run in runs:
        assert run.ap is not None and run.service is not None
        # A rover whose run was cut short by a collision between two others: aborted.
        outcome = run.outcome or ("aborted" if collision else "timeout")
        run.outcome = outcome
        results.append(
            run_result(
                run.scenario,
                run.cfg,
                run.service,
                run.ap,
                run.rows,
                run.engagements,
                outcome,
                wall,
                None,
            )
        )
    table: dict[str, dict[str, float]] = {}
    worst: tuple[float, tuple[int, int]] = (math.inf, pairs[0])
    respected = True
    for p in pairs:
        d, when = pair_min[p]
        a, b = runs[p[0]], runs[p[1]]
        footprints = a.footprint_m + b.footprint_m
        # Each service keeps its own B_S from the other's grown footprint: the pair's
        # certificate is the smaller of the two.
        b_s = min(a.safety_margin_m, b.safety_margin_m)
        table[f"{a.rover_id}-{b.rover_id}"] = {
            "min_distance_m": d,
            "min_gap_m": d - footprints,
            "footprints_m": footprints,
            "required_gap_m": b_s,
            "t": when,
        }
        respected = respected and d - footprints >= b_s
        if d - footprints < worst[0]:
            worst = (d - footprints, p)
    wp = worst[1]
    w = table[f"{runs[wp[0]].rover_id}-{runs[wp[1]].rover_id}"]
    outcomes = [r.outcome for r in runs]
    if "collision" in outcomes:
        outcome = "collision"
    elif all(o == "reached" for o in outcomes):
        outcome = "reached"
    elif "timeout" in outcomes:
        outcome = "timeout"
    else:
        outcome = "stopped"
    sim_time = t_end
    result = FleetResult(
        name=fleet.name,
        outcome=outcome,
        fleet_enabled=all(r.cfg.fleet.enabled for r in runs),
        ids=[r.rover_id for r in runs],
        duration_s=max((r.duration_s for r in results), default=0.0),
        min_distance_m=w["min_distance_m"],
        min_gap_m=w["min_gap_m"],
        min_pair=[runs[wp[0]].rover_id, runs[wp[1]].rover_id],
        min_t=w["t"],
        required_gap_m=w["required_gap_m"],
        respected=respected,
        collision=collision[0] if collision else None,
        pairs=table,
        telemetry_age_s={r.rover_id: age_stats(r.ages) for r in runs},
        inject_delay_s={r.rover_id: r.delay_s for r in runs if r.delay_s > 0.0},
        sim_time_s=sim_time,
        wall_time_s=wall,
        real_time_factor=sim_time / wall if wall > 0 else math.inf,
        max_real_time_factor=pacing.max_real_time_factor,
        delivery_wait_s=pacing.delivery_wait_s,
        late_deliveries=late_deliveries,
        router=endpoint,
        rovers=results,
        separation=separation,
    )
    if baseline is not None:
        result.delay = delay_report(result, baseline)
    return result


def delay_report(result: FleetResult, baseline: FleetResult) -> dict[str, Any]:
    """How much the minimum gap lost to the injected delay (positive = closer)."""
    return {
        "injected_s": dict(result.inject_delay_s),
        "baseline_min_gap_m": baseline.min_gap_m,
        "min_gap_m": result.min_gap_m,
        "degradation_m": baseline.min_gap_m - result.min_gap_m,
        "baseline_min_distance_m": baseline.min_distance_m,
        "min_distance_m": result.min_distance_m,
        "baseline_outcome": baseline.outcome,
        "outcome": result.outcome,
    }
