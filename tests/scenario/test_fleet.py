"""Fleets: the file format, the shared-clock runner and the fleet scenarios in sitl/fleet/.

Every run is the real thing: one simulator and one ``Service`` per rover in lockstep
on one clock, their telemetry on one zenoh router (loopback, scouting off). Each
(scenario, switch) runs once per session (cached); the file stays well under a minute
of wall time on two cores.
"""

from __future__ import annotations

import asyncio
import csv
import json
import logging
import math
from functools import cache
from pathlib import Path
from typing import Any

import pytest

from smz_rover.cli import main
from smz_rover.config import ConfigError
from smz_rover.scenario.fleet import TickBarrier, run_fleet
from smz_rover.scenario.results import FleetResult
from smz_rover.world.model import (
    FleetScenario,
    Scenario,
    load_any,
    load_fleet,
    parse_fleet,
)

FLEET = Path(__file__).resolve().parents[2] / "sitl" / "fleet"
SCENARIOS = Path(__file__).resolve().parents[2] / "sitl" / "scenarios"
AVOIDING = ["crossing", "head-on", "four-corners"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _fleet(name: str) -> FleetScenario:
    return load_fleet(FLEET / f"{name}.yaml")


def _go(fleet: FleetScenario, **kwargs: Any) -> FleetResult:
    log = logging.getLogger("smz_rover")
    level = log.level
    log.setLevel(logging.ERROR)  # the services' start/stop lines
    try:
        return asyncio.run(run_fleet(fleet, **kwargs))
    finally:
        log.setLevel(level)  # later tests capture smz_rover's warnings (test_state_dir)


@cache
def _run(name: str, on: bool) -> FleetResult:
    return _go(_fleet(name), fleet_enabled=on)


def _pair_need(fleet: FleetScenario, a: str, b: str) -> tuple[float, float]:
    """(sum of footprints, B_S) of two rovers, from their own configs."""
    cfgs = {r.id: fleet.rover_scenario(i).config() for i, r in enumerate(fleet.rovers)}
    footprints = cfgs[a].vehicle.footprint_radius_m + cfgs[b].vehicle.footprint_radius_m
    b_s = min(cfgs[a].guidance.safety_margin_m, cfgs[b].guidance.safety_margin_m)
    return footprints, b_s


def _min_sampled_distance(result: FleetResult) -> float:
    return min(s[1] for s in result.separation)


# -- the format ----------------------------------------------------------------------


def _two(**extra: Any) -> dict[str, Any]:
    data: dict[str, Any] = {
        "name": "two",
        "rovers": [
            {"id": "a", "start": {"north": 0, "east": 0}, "path": {"waypoints": [[0, 0], [0, 9]]}},
            {"id": "b", "start": {"north": 5, "east": 0}, "path": {"waypoints": [[5, 0], [5, 9]]}},
        ],
    }
    data.update(extra)
    return data


def test_fleet_files_load_and_single_rover_files_stay_valid() -> None:
    for f in sorted(FLEET.glob("*.yaml")):
        assert isinstance(load_any(f), FleetScenario), f
    assert isinstance(load_any(SCENARIOS / "box.yaml"), Scenario)


def test_rover_blocks_override_the_fleet_blocks_key_by_key() -> None:
    convoy = _fleet("convoy")
    leader, second = convoy.rover_scenario(0), convoy.rover_scenario(1)
    assert leader.config().guidance.cruise_speed_m_s == 1.0
    assert second.config().guidance.cruise_speed_m_s == 2.0
    assert leader.name == "convoy.leader" and leader.start.east == 8.0
    assert [sc.seed for sc in convoy.rover_scenarios()] == [0, 1, 2]  # distinct noise
    data = _two(vehicle={"footprint_radius_m": 0.4}, telemetry={"rate_hz": 20})
    data["rovers"][1]["vehicle"] = {"half_track_m": 0.3}
    data["rovers"][1]["telemetry"] = {"inject_delay_s": 0.2}
    data["rovers"][1]["fleet"] = {"enabled": False}
    two = parse_fleet(data)
    b = two.rover_scenario(1).config().vehicle
    assert (b.footprint_radius_m, b.half_track_m) == (0.4, 0.3)
    assert two.rover_extras(0) == {"telemetry": {"rate_hz": 20.0}, "fleet": {"enabled": True}}
    assert two.rover_extras(1) == {
        "telemetry": {"rate_hz": 20.0, "inject_delay_s": 0.2},
        "fleet": {"enabled": False},
    }


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda d: d["rovers"][1].update(id="a"), "rovers[1].id = 'a': appears twice"),
        (lambda d: d["rovers"].pop(), "rovers"),
        (lambda d: d["rovers"][0].pop("id"), "rovers[0].id: required key is missing"),
        (lambda d: d["rovers"][0].update(speed=3), "rovers[0].speed: unknown key"),
        (lambda d: d["rovers"][0].update(id="a b"), "rovers[0].id"),
        (lambda d: d.update(start={"north": 0}), "start: unknown key"),
        (
            lambda d: d["rovers"][1].update(guidance={"rate_hz": 10}),
            "rovers[1] (b): guidance.rate_hz = 10: every rover of a fleet needs the same rate",
        ),
        (
            lambda d: d["rovers"][1].update(start={"north": 0.5, "east": 0}),
            "rovers[1] (b): its start is 0.5 m from a's, closer than their footprints",
        ),
        (
            lambda d: d["rovers"][1]["path"].update(waypoints=[[5, 0], [0, 9.2]]),
            "its goal is 0.2 m from a's",
        ),
        (
            lambda d: d["rovers"][0]["path"].update(waypoints=[[0, 0]]),
            "rovers[0] (a): path.waypoints: need at least two waypoints",
        ),
        (
            lambda d: d["rovers"][0].update(telemetry={"mode": "peer"}),
            "rovers[0].telemetry.mode: unknown key",
        ),
        (lambda d: d.update(fleet={"range_m": -1}), "fleet.range_m = -1"),
    ],
)
def test_fleet_file_mistakes_are_one_line_errors(edit: Any, needle: str) -> None:
    data = _two()
    edit(data)
    with pytest.raises(ConfigError) as err:
        parse_fleet(data, "f.yaml")
    text = str(err.value)
    assert "\n" not in text and text.startswith("f.yaml: "), text
    assert needle in text, text


# -- the shared clock ------------------------------------------------------------------


def test_barrier_releases_a_tick_only_when_every_party_has_arrived() -> None:
    seen: list[tuple[float, list[float]]] = []
    clocks = [0.0, 0.0, 0.0]

    async def on_tick(t: float) -> None:
        seen.append((t, list(clocks)))

    async def party(k: int, barrier: TickBarrier) -> None:
        for tick in range(5):
            clocks[k] = tick * 0.05
            for _ in range(k):  # uneven work: party 2 yields twice per tick
                await asyncio.sleep(0)
            await barrier.wait(clocks[k])

    async def main_() -> None:
        barrier = TickBarrier(3, on_tick)
        await asyncio.gather(*(party(k, barrier) for k in range(3)))

    asyncio.run(main_())
    assert [t for t, _ in seen] == [k * 0.05 for k in range(5)]
    assert all(clocks_then == [t, t, t] for t, clocks_then in seen)


def test_barrier_abort_releases_waiters() -> None:
    async def main_() -> None:
        async def never(_t: float) -> None:
            raise AssertionError("not all parties arrived")

        barrier = TickBarrier(2, never)
        waiter = asyncio.create_task(barrier.wait(0.0))
        await asyncio.sleep(0)
        assert not waiter.done()
        barrier.abort()
        await waiter
        await barrier.wait(0.05)  # broken: never blocks again

    asyncio.run(main_())


def test_every_rover_ticks_on_one_clock() -> None:
    result = _run("crossing", True)
    times = [[row.t for row in r.rows] for r in result.rovers]
    common = min(len(t) for t in times)
    assert common > 100
    assert all(t[:common] == times[0][:common] for t in times)
    # The separation log has one row per shared tick (from t = 0, before the services'
    # first tick), on the same clock.
    ticks = [s[0] for s in result.separation]
    assert ticks[0] == 0.0
    first = next(k for k, t in enumerate(ticks) if abs(t - times[0][0]) < 1e-6)
    # (the simulator counts steps, the service reads TIMESYNC nanoseconds: 1e-9 apart)
    assert ticks[first:][:common] == pytest.approx(times[0][:common], abs=1e-6)


def test_a_fleet_run_is_repeatable() -> None:
    """Zenoh delivers on its own threads, but what each service knows at each tick is
    frozen at the barrier (FleetView): the same run gives the same trajectories."""
    first = _run("head-on", True)
    again = _go(_fleet("head-on"), fleet_enabled=True)
    assert again.min_distance_m == first.min_distance_m
    for a, b in zip(first.rovers, again.rovers, strict=True):
        assert [(r.t, r.north, r.east) for r in a.rows] == [(r.t, r.north, r.east) for r in b.rows]


# -- the scenarios ---------------------------------------------------------------------


@pytest.mark.parametrize("name", AVOIDING)
def test_fleet_on_everyone_reaches_its_goal_with_footprints_plus_b_s(name: str) -> None:
    fleet = _fleet(name)
    result = _run(name, True)
    assert result.fleet_enabled
    assert [r.outcome for r in result.rovers] == ["reached"] * len(fleet.rovers)
    assert result.outcome == "reached" and result.collision is None
    for k, (rover, run) in enumerate(zip(fleet.rovers, result.rovers, strict=True)):
        goal = fleet.rover_scenario(k).path.waypoints[-1]
        tol = fleet.rover_scenario(k).config().guidance.goal_tolerance_m
        end = run.rows[-1]
        assert math.dist((end.north, end.east), goal) <= tol + 0.05, rover.id
    assert len(result.pairs) == len(fleet.rovers) * (len(fleet.rovers) - 1) // 2
    for pair, stats in result.pairs.items():
        a, b = pair.split("-")
        footprints, b_s = _pair_need(fleet, a, b)
        assert stats["min_distance_m"] >= footprints + b_s, (pair, stats)
    assert result.respected
    # Every state reached every subscriber within the tick it was released in.
    assert result.late_deliveries == 0
    # The interpolated minimum is never above what the ticks themselves show.
    assert result.min_distance_m <= _min_sampled_distance(result) + 1e-9
    # The services really saw each other: the SMZ engaged in every rover (an empty world).
    assert all(r.avoid_fraction > 0.0 for r in result.rovers)


@pytest.mark.parametrize("name", AVOIDING)
def test_fleet_off_the_rovers_collide(name: str) -> None:
    result = _run(name, False)
    assert not result.fleet_enabled
    assert result.outcome == "collision"
    assert result.collision is not None
    a, b = result.collision["pair"]
    footprints, _ = _pair_need(_fleet(name), a, b)
    assert result.collision["distance_m"] < footprints
    assert {result.rovers[result.ids.index(r)].outcome for r in (a, b)} == {"collision"}
    # The run stops at the collision, not at the timeout.
    assert result.sim_time_s <= result.collision["t"] + 0.1
    assert not result.respected and result.min_gap_m < 0.0


def test_a_delayed_rover_degrades_the_separation_gracefully(tmp_path: Path) -> None:
    """One rover's telemetry held back (telemetry.inject_delay_s) in the four-corner swap.

    The others extrapolate its reported position over the message's age with its
    reported velocity, so the delay only costs what that extrapolation misses (the
    turns and speed changes during the delay): every pair must still keep its
    footprints + B_S, the fleet's certificate, at 0.3 and 0.6 s of delay. (The gap
    degrades, but stays above B_S; the degradation is printed.)

    Observed: min gap 0.662 m at 0.3 s, 0.549 m at 0.6 s, 0.659 m without; B_S 0.5 m.
    Break and fail: ``core.fleet.predicted_centre`` ignoring the age (lead = 0) -> min
    gap 0.435 m at 0.3 s, below B_S (the old bound, degradation <= u_d x delay = 0.6
    m, let its 0.224 m pass).
    """
    fleet = _fleet("four-corners")
    base = _run("four-corners", True)
    u_d = fleet.rover_scenario(0).config().guidance.cruise_speed_m_s
    lines = []
    for delay in (0.3, 0.6):
        result = _go(fleet, fleet_enabled=True, inject_delay={"ne": delay}, baseline=base)
        assert result.inject_delay_s == {"ne": delay}
        assert [r.outcome for r in result.rovers] == ["reached"] * 4
        assert result.collision is None and result.min_gap_m > 0.0
        # The delay really was there: the network saw ne's states that much older.
        age = result.telemetry_age_s["ne"]
        assert delay <= age["median"] <= delay + 0.1, age
        d = result.delay
        assert d is not None
        assert d["baseline_min_gap_m"] == base.min_gap_m
        assert d["degradation_m"] == pytest.approx(base.min_gap_m - result.min_gap_m)
        assert d["degradation_m"] <= u_d * delay, d
        # The certificate: every pair kept footprints + B_S despite the delay.
        assert result.min_gap_m >= result.required_gap_m, (delay, result.min_gap_m)
        assert result.respected
        lines.append(
            f"delay {delay} s: min gap {result.min_gap_m:.3f} m "
            f"(without {base.min_gap_m:.3f} m, degraded {d['degradation_m']:.3f} m)"
        )
        if delay == 0.6:
            from smz_rover.scenario.outputs import write_fleet_outputs

            write_fleet_outputs(result, fleet, tmp_path, plot=False)
            summary = json.loads((tmp_path / "summary.json").read_text(encoding="utf-8"))
            assert summary["delay"]["injected_s"] == {"ne": 0.6}
            assert summary["delay"]["degradation_m"] == pytest.approx(d["degradation_m"])
    print("\n".join(lines))


# -- the command line and the outputs ---------------------------------------------------


def test_scenario_run_writes_the_fleet_outputs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "head-on"
    code = main(
        ["scenario", "run", str(FLEET / "head-on.yaml"), "--out", str(out), "--fleet", "off"]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "head-on (fleet off): collision" in printed
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["kind"] == "fleet" and summary["outcome"] == "collision"
    assert [r["id"] for r in summary["rovers"]] == ["west", "east"]
    assert summary["collision"]["pair"] == ["west", "east"]
    for rover in summary["rovers"]:
        for key in ("outcome", "duration_s", "min_clearance_m", "max_wheel_ratio", "r_s_m"):
            assert key in rover, key
        with open(out / f"trajectory-{rover['id']}.csv", newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) > 50
        assert float(rows[-1]["t"]) == pytest.approx(rover["duration_s"])
    with open(out / "separation.csv", newline="", encoding="utf-8") as fh:
        sep = list(csv.DictReader(fh))
    assert min(float(r["min_distance_m"]) for r in sep) >= summary["min_distance_m"] - 1e-9
    assert (out / "trajectory.png").read_bytes()[:8] == PNG_MAGIC


def test_scenario_run_refuses_fleet_flags_for_a_single_rover_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        ["scenario", "run", str(SCENARIOS / "box.yaml"), "--out", str(tmp_path), "--fleet", "on"]
    )
    assert code == 2
    assert "are for fleet files" in capsys.readouterr().err


def test_batch_accepts_fleet_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(
        [
            "scenario",
            "batch",
            str(FLEET / "head-on.yaml"),
            "--fleet",
            "off",
            "--out",
            str(tmp_path),
            "--jobs",
            "1",
            "--no-plot",
        ]
    )
    capsys.readouterr()
    assert code == 0
    with open(tmp_path / "results.csv", newline="", encoding="utf-8") as fh:
        table = list(csv.DictReader(fh))
    row = table[0]
    assert (row["scenario"], row["outcome"]) == ("head-on", "collision")
    assert float(row["min_gap_m"]) < 0.0
    assert (tmp_path / "head-on" / "trajectory-east.csv").is_file()
