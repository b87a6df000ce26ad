"""What a run keeps of the planner for its views (issue 18, item 5): a library run with
the planner on (``sitl/planner.yaml``) holds some of its routes, the last route and the
last map, judged by their content against the simulator's truth; trajectory.png draws
them and plans.json holds them; with the planner off the run has none of it."""

from __future__ import annotations

import asyncio
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.lines import Line2D
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from smz_rover.config import load_config
from smz_rover.planner.grid import LOG_MAX, OCCUPIED_LOG
from smz_rover.scenario import plots
from smz_rover.scenario.outputs import write_outputs
from smz_rover.scenario.results import PLANNER_FIELDS, RunResult
from smz_rover.scenario.runner import MCAP_FILE, PLANS_KEPT, PlanKeeper, run_scenario
from smz_rover.sim.world import World
from smz_rover.telemetry import keys
from smz_rover.telemetry.publisher import MAP_PERIOD_S
from smz_rover.world.model import Scenario, load_scenario

REPO = Path(__file__).resolve().parents[2]
BOX = REPO / "sitl" / "scenarios" / "box.yaml"
RUN_FILES = {"summary.json", "trajectory.csv", "trajectory.png"}


def _run(scenario: Scenario, **kwargs: Any) -> RunResult:
    log = logging.getLogger("smz_rover")
    level = log.level
    log.setLevel(logging.WARNING)
    try:
        return asyncio.run(run_scenario(scenario, **kwargs))
    finally:
        log.setLevel(level)


Scene = list[tuple[int, Any]]  # (log time, the SceneUpdate's one entity)


def _scenes(mcap: Path, topics: set[str]) -> dict[str, Scene]:
    """The SceneUpdates of ``topics`` in a recording, decoded from its own schemas."""
    out: dict[str, Scene] = {t: [] for t in topics}
    with mcap.open("rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages(topics=list(topics)):
            update = DecoderFactory().decoder_for("protobuf", schema)(message.data)
            out[channel.topic].append((message.log_time, update.entities[0]))
    return out


@pytest.fixture(scope="module")
def box_on(tmp_path_factory: pytest.TempPathFactory) -> tuple[Scenario, RunResult, Path, Path]:
    """box with the planner, recorded (the service's telemetry: the MCAP sink)."""
    scenario = load_scenario(BOX)
    cfg = load_config(REPO / "sitl" / "planner.yaml")
    rec = tmp_path_factory.mktemp("box-rec")
    result = _run(scenario, base_config=cfg, record_dir=rec)
    out = tmp_path_factory.mktemp("box-planner")
    write_outputs(result, scenario, out, plot=True)
    return scenario, result, out, rec / MCAP_FILE


def test_a_planner_run_keeps_routes_spread_over_it_and_the_last_one(
    box_on: tuple[Scenario, RunResult, Path, Path],
) -> None:
    _, result, _, mcap = box_on
    assert result.outcome == "reached"
    plans, final = result.plans, result.final_plan
    assert final is not None
    # Every plan the service made reached its telemetry (the recording: one route each).
    vid = load_config(REPO / "sitl" / "planner.yaml").vehicle_id
    recorded = _scenes(mcap, {f"smz/{vid}/{keys.PLAN}"})[f"smz/{vid}/{keys.PLAN}"]
    routes = [np.array([(p.y, p.x) for p in e.lines[0].points]) for _, e in recorded]
    assert len(routes) > PLANS_KEPT  # enough that keeping them all would break the bound
    assert 1 < len(plans) <= PLANS_KEPT

    def found(route: list[tuple[float, float]]) -> list[int]:
        """Where the recording has this route (sent to the millimetre)."""
        r = np.asarray(route)
        return [k for k, x in enumerate(routes) if x.shape == r.shape and _mm(x, r)]

    where = [found(p.waypoints_ne) for p in plans]
    assert all(where), "a kept route the service never sent"
    assert [w[0] for w in where] == sorted(w[0] for w in where)  # in order
    assert len(routes) - 1 in found(final.waypoints_ne)  # the last route sent
    # Spread over the run, not the first PLANS_KEPT ones.
    times = [p.t for p in plans]
    assert times == sorted(times) and where[0][0] == 0
    assert times[-1] > final.t - 0.25 * result.duration_s
    # The last route starts where the rover was when it was made and ends at the goal
    # (reached): within a search cell's half diagonal plus a tick's travel.
    pc = load_config(REPO / "sitl" / "planner.yaml").planner
    row = min(result.rows, key=lambda r: abs(r.t - final.t))
    start_tol = pc.search_resolution_m / math.sqrt(2.0) + row.u * 0.05 + 1e-3
    n0, e0 = final.waypoints_ne[0]
    assert math.hypot(n0 - row.north, e0 - row.east) <= start_tol
    goal = BOX_GOAL
    n1, e1 = final.waypoints_ne[-1]
    assert math.hypot(n1 - goal[0], e1 - goal[1]) <= 1e-6


def _mm(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.abs(a - b).max() <= 5e-4 + 1e-9)


BOX_GOAL = tuple(float(v) for v in load_scenario(BOX).path.waypoints[-1])


def test_the_last_map_lies_on_the_worlds_obstacles(
    box_on: tuple[Scenario, RunResult, Path, Path],
) -> None:
    scenario, result, _, _ = box_on
    cfg = load_config(REPO / "sitl" / "planner.yaml")
    world = World(scenario.world.obstacles)
    cells = np.asarray(result.map_ne)
    assert cells.shape[0] > 10 and result.map_cell_m == pytest.approx(cfg.planner.resolution_m)
    assert result.final_plan is not None
    clearance = np.array([world.clearance(n, e) for n, e in cells])
    # A cell holds a sector's reading: the sector's nearest point, placed on its centre
    # line at its distance d, so within d x the half width of the true point (the arc),
    # plus half a cell diagonal and OBSTACLE_DISTANCE's centimetre. d is at most the
    # cell's distance from the rover while the map remembers (a hit fades below the
    # occupied level in decay_s ln(LOG_MAX / OCCUPIED_LOG)).
    half_width = math.radians(scenario.config().sensors.lidar.increment_deg) / 2.0
    memory_s = cfg.planner.decay_s * math.log(LOG_MAX / OCCUPIED_LOG)
    seen_from = np.array(
        [(r.north, r.east) for r in result.rows if r.t >= result.final_plan.t - memory_s]
    )
    d = np.hypot(*(cells[:, None, :] - seen_from[None, :, :]).transpose(2, 0, 1)).max(axis=1)
    cell = result.map_cell_m / math.sqrt(2.0) + 0.01
    assert np.all(clearance <= d * half_width + cell), clearance.max()
    # And most of them on the face itself (a face seen square on: no arc error).
    assert np.mean(clearance <= cell) >= 0.8


def test_the_recording_has_the_map_once_a_second_to_scale(
    box_on: tuple[Scenario, RunResult, Path, Path],
) -> None:
    _, result, _, mcap = box_on
    vid = load_config(REPO / "sitl" / "planner.yaml").vehicle_id
    maps = _scenes(mcap, {f"smz/{vid}/{keys.MAP}"})[f"smz/{vid}/{keys.MAP}"]
    assert result.final_plan is not None and result.plans
    span = result.final_plan.t - result.plans[0].t
    assert math.floor(span / MAP_PERIOD_S) <= len(maps) <= math.floor(span / MAP_PERIOD_S) + 1
    gaps = np.diff([t for t, _ in maps]) / 1e9  # log times: the states' stamps, seconds
    assert gaps.min() >= MAP_PERIOD_S - 0.05 - 1e-6  # a plan comes on a 20 Hz tick
    for _, entity in maps:
        assert entity.cubes and {(c.size.x, c.size.y) for c in entity.cubes} == {
            (result.map_cell_m, result.map_cell_m)
        }


def test_plans_json_holds_the_routes_and_the_map(
    box_on: tuple[Scenario, RunResult, Path, Path],
) -> None:
    _, result, out, _ = box_on
    assert {p.name for p in out.iterdir()} == RUN_FILES | {"plans.json"}
    views = json.loads((out / "plans.json").read_text(encoding="utf-8"))
    assert [p["t"] for p in views["plans"]] == [p.t for p in result.plans]
    assert views["final_plan"]["waypoints_ne"] == [list(w) for w in result.final_plan.waypoints_ne]
    assert views["map_ne"] == [list(c) for c in result.map_ne]
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert not set(PLANNER_FIELDS) & set(summary)  # summary.json as without the planner


def _planner_artists(fig: Any) -> tuple[list[Any], list[Any], list[Any]]:
    ax = fig.axes[0]
    cells = [c for c in ax.collections if isinstance(c, PolyCollection)]
    routes = [
        c
        for c in ax.collections
        if isinstance(c, LineCollection) and c.get_label() != "" and _is_plan(c.get_colors())
    ]
    lines = [ln for ln in ax.lines if isinstance(ln, Line2D) and ln.get_label().startswith("last")]
    return cells, routes, lines


def _is_plan(colors: Any) -> bool:
    from matplotlib.colors import to_rgb

    return len(colors) == 1 and np.allclose(colors[0][:3], to_rgb(plots.PLAN))


def test_the_picture_draws_the_map_the_routes_and_the_last_route(
    box_on: tuple[Scenario, RunResult, Path, Path],
) -> None:
    import matplotlib.pyplot as plt

    scenario, result, _, _ = box_on
    fig = plots.run_figure(scenario, result)
    try:
        cells, routes, last = _planner_artists(fig)
        assert len(cells) == 1 and len(cells[0].get_paths()) == len(result.map_ne)
        # Each cell to scale, where the map says.
        verts = np.array([p.vertices[:4] for p in cells[0].get_paths()])
        centres = verts.mean(axis=1)[:, ::-1]  # (east, north) -> (north, east)
        np.testing.assert_allclose(centres, np.asarray(result.map_ne), atol=1e-9)
        np.testing.assert_allclose(np.ptp(verts[:, :, 0], axis=1), result.map_cell_m)
        assert len(routes) == 1 and len(routes[0].get_segments()) == len(
            [p for p in result.plans if len(p.waypoints_ne) > 1]
        )
        assert result.final_plan is not None
        assert len(last) == 1
        xy = np.column_stack(last[0].get_data())
        np.testing.assert_allclose(xy[:, ::-1], np.asarray(result.final_plan.waypoints_ne))
        assert last[0].get_linewidth() > routes[0].get_linewidths()[0]  # highlighted
    finally:
        plt.close(fig)
    # Without the planner's records the same run draws none of it.
    bare = RunResult(**{k: getattr(result, k) for k in result.__dataclass_fields__})
    bare.plans, bare.final_plan, bare.map_ne, bare.map_cell_m = [], None, [], 0.0
    fig = plots.run_figure(scenario, bare)
    try:
        assert _planner_artists(fig) == ([], [], [])
    finally:
        plt.close(fig)


def test_without_the_planner_a_run_keeps_nothing_of_it(tmp_path: Path) -> None:
    scenario = load_scenario(BOX)
    result = _run(scenario)
    assert result.plans == [] and result.final_plan is None and result.map_ne == []
    write_outputs(result, scenario, tmp_path, plot=True)
    assert {p.name for p in tmp_path.iterdir()} == RUN_FILES


class _Snap:
    def __init__(self, t: float) -> None:
        self.made_at, self.status, self.waypoints_ne = t, "ok", ((0.0, t), (1.0, t))


def test_the_keeper_keeps_every_kth_plan_within_its_bound() -> None:
    keeper = PlanKeeper(keep=8)
    snaps = [_Snap(float(t)) for t in range(100)]
    for s in snaps:
        keeper.offer(s)  # type: ignore[arg-type]
        keeper.offer(s)  # type: ignore[arg-type]  # the same plan twice counts once
    kept = [p.t for p in keeper.plans]
    assert 4 <= len(kept) <= 8
    step = keeper.every
    assert kept == [float(t) for t in range(0, 100, step)][: len(kept)]
    assert kept[-1] >= 100 - 2 * step  # spread to the end
    assert keeper.last is snaps[-1]
