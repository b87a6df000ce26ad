"""The scenario runner (simulator + service in lockstep over UDP), its outputs, the
batch command and the scenario library in sitl/scenarios/.

Each library file runs once per test session (cached) and the paper reproduction
reuses its library run, so the whole file stays well under a minute on two cores.
"""

from __future__ import annotations

import asyncio
import csv
import dataclasses
import itertools
import json
import logging
import math
from functools import cache
from pathlib import Path
from typing import Any

import pytest

from smz_rover.cli import main
from smz_rover.scenario.outputs import write_outputs
from smz_rover.scenario.results import PLANNER_FIELDS, RunResult
from smz_rover.scenario.runner import run_scenario
from smz_rover.world.model import Scenario, load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "sitl" / "scenarios"
LIBRARY = sorted(SCENARIOS.glob("*.yaml"))
SPEC_COLUMNS = ("t", "north", "east", "heading_deg", "u", "r", "w_left", "w_right", "avoiding")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _run(scenario: Scenario, **kwargs: Any) -> RunResult:
    log = logging.getLogger("smz_rover")
    level = log.level
    log.setLevel(logging.WARNING)  # for the run only (later tests' caplog)
    try:
        return asyncio.run(run_scenario(scenario, **kwargs))
    finally:
        log.setLevel(level)


@cache
def _library_run(name: str) -> RunResult:
    """One in-process run of a library file with its own seed and the default rate."""
    return _run(load_scenario(SCENARIOS / f"{name}.yaml"))


def _b_s(scenario: Scenario) -> float:
    return scenario.config().guidance.safety_margin_m


def _goal(scenario: Scenario) -> tuple[float, float]:
    north, east = scenario.path.waypoints[-1]
    return float(north), float(east)


# -- one run's outputs ---------------------------------------------------------------


@pytest.fixture(scope="module")
def box_outputs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Scenario, RunResult, Path]:
    scenario = load_scenario(SCENARIOS / "box.yaml")
    result = _run(scenario)
    out = tmp_path_factory.mktemp("box")
    write_outputs(result, scenario, out, plot=True)
    return scenario, result, out


def test_outputs_exist_and_parse(box_outputs: tuple[Scenario, RunResult, Path]) -> None:
    _, _, out = box_outputs
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    for key in ("outcome", "duration_s", "min_clearance_m", "max_wheel_ratio", "r_s_m", "y_max_m"):
        assert key in summary, key
    assert summary["outcome"] in ("reached", "collision", "timeout", "stopped")
    with open(out / "trajectory.csv", newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        assert reader.fieldnames is not None
        assert set(SPEC_COLUMNS) <= set(reader.fieldnames), reader.fieldnames
        rows = list(reader)
    assert len(rows) > 100
    for row in rows:
        for col in SPEC_COLUMNS:
            value = float(row[col])
            assert math.isfinite(value), (col, row)
        assert row["avoiding"] in ("0", "1")
    png = (out / "trajectory.png").read_bytes()
    assert png.startswith(PNG_MAGIC) and len(png) > 1000


def test_summary_is_asdict_without_rows_and_routes(
    box_outputs: tuple[Scenario, RunResult, Path],
) -> None:
    """The summary skips copying the rows (and routes) it drops: the same dict as
    ``asdict`` of the whole result with them popped. Broken on purpose (the summary
    built from a result with its engagements emptied too), this fails."""
    _, result, _ = box_outputs
    assert result.rows and result.engagements
    want = dataclasses.asdict(result)
    for name in ("rows", *PLANNER_FIELDS):
        want.pop(name)
    assert result.summary() == want


def test_outputs_agree_with_each_other(box_outputs: tuple[Scenario, RunResult, Path]) -> None:
    scenario, result, out = box_outputs
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    with open(out / "trajectory.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    times = [float(r["t"]) for r in rows]
    assert len(rows) == len(result.rows)
    assert all(b > a for a, b in itertools.pairwise(times)), "t must increase"
    # The summary's numbers are the trajectory's, exactly (full-precision cells).
    assert summary["min_clearance_m"] == min(float(r["clearance"]) for r in rows)
    assert summary["duration_s"] == times[-1]
    wheel = max(max(abs(float(r["w_left"])), abs(float(r["w_right"]))) for r in rows)
    w_max = scenario.config().vehicle.wheel_speed_max_rad_s
    assert summary["max_wheel_ratio"] == pytest.approx(wheel / w_max, rel=1e-12)
    avoiding = sum(r["avoiding"] == "1" for r in rows)
    assert summary["avoid_fraction"] == pytest.approx(avoiding / len(rows), rel=1e-12)
    assert avoiding > 0  # the box was met
    # The outcome matches where the run ended.
    assert summary["outcome"] == result.outcome == "reached"
    last = rows[-1]
    gn, ge = _goal(scenario)
    tolerance = scenario.config().guidance.goal_tolerance_m
    assert math.hypot(float(last["north"]) - gn, float(last["east"]) - ge) <= tolerance + 0.05
    assert summary["duration_s"] < scenario.timeout_s
    assert summary["min_clearance_m"] >= _b_s(scenario)
    assert summary["max_wheel_ratio"] <= 1.0


def test_collision_is_reported_as_collision(tmp_path: Path) -> None:
    """A pillar crossing the path at 8 m/s, four times the rover's speed, cannot be
    kept away from (within the tracker's 5 m for 0.6 s, it is not tracked as moving in
    time: core.tracking): the run is a collision, and says so. (At 4 m/s the tracker
    sees it and the rover lets it pass: reached, 0.39 m; at 2 m/s, reached.)

    (A lidar looking backwards only, or none, makes the service refuse to drive: it
    needs 2 r_S of sight ahead. That is a stop, not a collision; checked below too.)"""
    path = SCENARIOS / "moving-crossing.yaml"
    crossing = load_scenario(path)
    fast = [ob.model_dump(exclude_unset=True) for ob in crossing.world.obstacles]
    for ob in fast:
        if any(ob.get("velocity", (0.0, 0.0))):
            # Eight times as fast from eight times as far: the same meeting point and time.
            ob["velocity"] = [8.0 * v for v in ob["velocity"]]
            n, e = ob["circle"]["center"]
            ob["circle"]["center"] = [8.0 * n, e]
    blind = load_scenario(path, overrides={"world": {"obstacles": fast}})
    result = _run(blind)
    footprint = blind.config().vehicle.footprint_radius_m
    assert result.outcome == "collision", result
    assert result.contacts_moving + result.contacts_stopped == 1
    assert result.min_clearance_m < footprint
    assert result.duration_s < blind.timeout_s
    write_outputs(result, blind, tmp_path, plot=False)
    summary = json.loads((tmp_path / "summary.json").read_text(encoding="utf-8"))
    assert summary["outcome"] == "collision"
    print(f"contacts moving {summary['contacts_moving']}, stopped {summary['contacts_stopped']}")

    backwards = load_scenario(
        SCENARIOS / "box.yaml",
        overrides={
            "sensors": {"lidar": {"sectors": 1, "angle_offset_deg": 180.0}},
            "timeout_s": 15.0,
        },
    )
    result = _run(backwards)
    assert result.outcome == "stopped", result
    assert result.path_length_m < 0.01

    no_lidar = load_scenario(
        SCENARIOS / "box.yaml",
        overrides={"sensors": {"lidar": {"enabled": False}}, "timeout_s": 15.0},
    )
    result = _run(no_lidar)
    assert result.outcome == "stopped", result
    assert result.path_length_m < 0.01  # it never moved


def test_same_seed_same_run() -> None:
    """Lockstep makes a run reproducible; with sensor noise and dropouts on, the seed
    is what decides them: the same seed gives the same trajectory, another one not."""
    noisy = {"sensors": {"noise_std_m": 0.03, "dropout_prob": 0.05}}
    scenario = load_scenario(SCENARIOS / "box.yaml", overrides=noisy)
    a, b, c = (_run(scenario, seed=seed) for seed in (7, 7, 8))
    assert a.outcome == b.outcome
    assert len(a.rows) == len(b.rows)
    diff = max(
        max(abs(x.north - y.north), abs(x.east - y.east), abs(x.heading_deg - y.heading_deg))
        for x, y in zip(a.rows, b.rows, strict=True)
    )
    assert diff < 1e-6, diff
    assert a.min_clearance_m == pytest.approx(b.min_clearance_m, abs=1e-6)
    assert (len(a.rows), a.rows[-1].east) != (len(c.rows), c.rows[-1].east)


# -- the paper and the library -------------------------------------------------------


def test_paper_fig5_meets_the_paper() -> None:
    """Clearance >= B_S = 0.5 m throughout and the intrusion into the SMZ within the
    certified bound Y_max + u_d T_lag."""
    result = _library_run("paper-fig5")
    print(
        f"paper-fig5: {result.outcome} in {result.duration_s:.2f} s, min clearance "
        f"{result.min_clearance_m:.3f} m; max intrusion {result.max_intrusion_m:.3f} m vs "
        f"Y_max {result.y_max_m:.3f} m (bound Y_max + u_d T_lag = "
        f"{result.intrusion_bound_m:.3f} m, r_S {result.r_s_m:.3f} m)"
    )
    assert result.outcome == "reached"
    assert result.min_clearance_m >= 0.5
    assert result.avoid_fraction > 0
    assert 0.0 < result.max_intrusion_m <= result.intrusion_bound_m


@pytest.mark.parametrize("file", LIBRARY, ids=[f.stem for f in LIBRARY])
def test_library_scenario_ends_as_expected(file: Path) -> None:
    scenario = load_scenario(file)
    assert scenario.description.strip(), "every library scenario says what it shows"
    result = _library_run(file.stem)
    expected = scenario.expect.outcomes
    assert result.outcome in expected, (result.outcome, expected, result.summary())
    static = all(not any(ob.velocity) for ob in scenario.world.obstacles)
    if static:  # the safety filter's certificate, on every physics step (issue 15)
        assert result.min_clearance_m >= _b_s(scenario), result.summary()
    if result.outcome == "reached":
        assert result.min_clearance_m >= _b_s(scenario), result.summary()
        assert result.duration_s < scenario.timeout_s
    if "collision" not in expected:
        assert result.min_clearance_m > scenario.config().vehicle.footprint_radius_m
    assert result.max_wheel_ratio <= 1.0 + 1e-9


def test_library_covers_issue_5() -> None:
    names = {f.stem for f in LIBRARY}
    assert {
        "moving-crossing",
        "clutter",
        "long-mission",
        "corridor-wide",
        "corridor-narrow",
    } <= names


# -- the batch command ----------------------------------------------------------------


def _batch(argv: list[str], capsys: pytest.CaptureFixture[str]) -> int:
    code = main(["scenario", "batch", *argv])
    capsys.readouterr()
    return code


def _read_results(out: Path) -> list[list[str]]:
    with open(out / "results.csv", newline="", encoding="utf-8") as fh:
        return list(csv.reader(fh))


BATCH_FILES = ["box", "vanishing", "corridor-wide"]


def test_batch_writes_tables(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = [str(SCENARIOS / f"{n}.yaml") for n in BATCH_FILES]
    code = _batch([*files, "--out", str(tmp_path), "--jobs", "2", "--no-plot"], capsys)
    assert code == 0
    table = _read_results(tmp_path)
    header, body, total = table[0], table[1:-1], table[-1]
    assert header[:2] == ["scenario", "outcome"]
    assert [r[0] for r in body] == BATCH_FILES
    assert all(r[1] == "reached" for r in body)
    assert total[0] == "TOTAL" and "success 1.000" in total[1]
    md = (tmp_path / "results.md").read_text(encoding="utf-8")
    rows = [line for line in md.splitlines() if line.startswith("| ") and "---" not in line]
    assert len(rows) == 1 + len(BATCH_FILES)  # header + one per run
    assert "**Totals** (3 runs): success 1.000" in md
    for name in BATCH_FILES:
        assert (tmp_path / name / "summary.json").is_file()
        assert (tmp_path / name / "trajectory.csv").is_file()


def test_batch_with_an_invalid_file_exits_non_zero(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "typo.yaml"  # valid YAML, invalid scenario (unknown key)
    bad.write_text(
        "name: typo\npath: {waypoints: [[0, 0], [0, 10]]}\nobstacles: []\n", encoding="utf-8"
    )
    out = tmp_path / "out"
    code = _batch([str(SCENARIOS / "box.yaml"), str(bad), "--out", str(out), "--no-plot"], capsys)
    assert code != 0
    body = _read_results(out)[1:-1]
    assert [(r[0], r[1]) for r in body] == [("box", "reached"), ("typo", "error")]
    md = (out / "results.md").read_text(encoding="utf-8")
    assert "crashed 1" in md and "`typo` error" in md and "obstacles" in md


def test_batch_refuses_a_missing_path(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["scenario", "batch", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "o")])
    assert code != 0
    assert "no such scenario" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
