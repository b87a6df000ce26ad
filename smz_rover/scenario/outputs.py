"""What a run leaves in its output directory: ``summary.json``, the trajectories as
CSV (``trajectory.csv``, or ``trajectory-<id>.csv`` and ``separation.csv`` for a
fleet) and, with matplotlib, ``trajectory.png``. Written from the result records
alone (``results``)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path as FsPath
from typing import Any

from smz_rover.scenario.results import (
    SEPARATION_FIELDS,
    TRAJECTORY_FIELDS,
    FleetResult,
    RunResult,
)
from smz_rover.world.model import FleetScenario, Scenario


def write_outputs(
    result: RunResult, scenario: Scenario, out_dir: FsPath, plot: bool = True
) -> None:
    """summary.json, trajectory.csv, with the planner plans.json (its routes and last
    map) and (with matplotlib) trajectory.png."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(
        json.dumps(_finite(result.summary()), indent=2) + "\n", encoding="utf-8"
    )
    with open(out_dir / "trajectory.csv", "w", newline="", encoding="utf-8") as fh:
        out = csv.writer(fh)
        out.writerow(TRAJECTORY_FIELDS)
        for row in result.rows:
            out.writerow([_cell(getattr(row, name)) for name in TRAJECTORY_FIELDS])
    if result.final_plan is not None:
        (out_dir / "plans.json").write_text(
            json.dumps(_finite(result.planner_views())) + "\n", encoding="utf-8"
        )
    if plot:
        from smz_rover.scenario.plots import plot_run

        plot_run(scenario, result, out_dir / "trajectory.png")


def _cell(value: object) -> object:
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return repr(value)  # full precision: the summary's minimum must match the column
    return value


def _finite(value: Any) -> Any:
    """JSON has no infinity: non-finite numbers become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


def write_fleet_outputs(
    result: FleetResult, fleet: FleetScenario, out_dir: FsPath, plot: bool = True
) -> None:
    """summary.json (the fleet's and each rover's), trajectory-<id>.csv per rover,
    separation.csv (the closest pair at every tick) and trajectory.png (all rovers)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(
        json.dumps(_finite(result.summary()), indent=2) + "\n", encoding="utf-8"
    )
    for rid, run in zip(result.ids, result.rovers, strict=True):
        with open(out_dir / f"trajectory-{rid}.csv", "w", newline="", encoding="utf-8") as fh:
            out = csv.writer(fh)
            out.writerow(TRAJECTORY_FIELDS)
            for row in run.rows:
                out.writerow([_cell(getattr(row, name)) for name in TRAJECTORY_FIELDS])
    with open(out_dir / "separation.csv", "w", newline="", encoding="utf-8") as fh:
        out = csv.writer(fh)
        out.writerow(SEPARATION_FIELDS)
        for sep in result.separation:
            out.writerow([_cell(v) for v in sep])
    if plot:
        from smz_rover.scenario.plots import plot_fleet

        plot_fleet(fleet, result, out_dir / "trajectory.png")
