"""The planner in the service (issue 18): the config block, the re-planning worker and the
guidance controller tracking its plans. Times are given by the test (a fake clock); the
worker's thread is synchronised on events, never on sleeps."""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import replace
from pathlib import Path as Path_
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.config import ConfigError, load_config, parse_config
from smz_rover.core.admissible import u_max
from smz_rover.core.governor import SpeedTable
from smz_rover.core.path import Path
from smz_rover.core.smz import SmzState
from smz_rover.planner.config import PlannerConfig
from smz_rover.service.controller import GuidanceController
from smz_rover.service.daemon import Service
from smz_rover.service.planning import PlanningWorker, Replanner, ScanInput, governor_table
from smz_rover.service.reports import Counters
from smz_rover.service.sensing import PoseTracker, RangeTracker

LOG = logging.getLogger("test")
# A small r_S(u) table (the real one is core.design at each speed: seconds each).
TABLE = SpeedTable((0.1, 0.5, 1.0), (0.02, 0.06, 0.1), (0.5, 0.65, 0.9))
HALF = math.radians(0.5)


def _cfg(planner: dict[str, Any] | None = None, **doc: Any) -> Any:
    return parse_config(
        {
            "sensors": {"lidar": {"enabled": False}},
            "planner": {"enabled": True, "max_speed_m_s": 1.0, **(planner or {})},
            **doc,
        }
    )


def _rows(points_xy: np.ndarray, origin: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Sensing's world sector rows (x, y, planar bearing, half width, distance)."""
    rel = points_xy - np.asarray(origin)
    n = rel.shape[0]
    return np.stack(
        [
            np.full(n, origin[0]),
            np.full(n, origin[1]),
            np.arctan2(rel[:, 1], rel[:, 0]),
            np.full(n, HALF),
            np.hypot(rel[:, 0], rel[:, 1]),
        ],
        axis=1,
    )


def _wall(x: float, y0: float, y1: float) -> np.ndarray:
    y = np.arange(y0, y1 + 1e-9, 0.05)
    return np.stack([np.full(y.shape, x), y], axis=1)


def _ring(cx: float, cy: float, radius: float) -> np.ndarray:
    a = np.arange(0.0, 2.0 * math.pi, 0.01)
    return np.stack([cx + radius * np.cos(a), cy + radius * np.sin(a)], axis=1)


def _min_distance(path: Path, obstacles: np.ndarray) -> float:
    pts = np.array([(p.x, p.y) for p in (path.point(s) for s in np.arange(0, path.length, 0.02))])
    d = np.hypot(pts[:, None, 0] - obstacles[None, :, 0], pts[:, None, 1] - obstacles[None, :, 1])
    return float(d.min())


# -- the config block ---------------------------------------------------------------------


def test_the_planner_is_off_by_default_and_off_is_the_config_without_it() -> None:
    absent = parse_config({})
    off = parse_config({"planner": {"enabled": False, "window_m": 8.0}})
    assert absent.planner == PlannerConfig() and not absent.planner.enabled
    # Off, nothing of the block is used: the service has no planner, and with the same
    # other blocks the service is built from an equal config.
    assert parse_config({"planner": {"enabled": False}}) == absent
    assert Service(absent).planning is None and Service(off).planning is None
    assert Service(_cfg()).planning is not None


@pytest.mark.parametrize(
    ("planner", "message"),
    [
        ({"window_m": 1.0}, "config: planner.window_m = 1.0: must be >= 2.0"),
        ({"enabled": "yes"}, "config: planner.enabled = 'yes': must be true or false"),
        ({"replan_hz": 30.0}, "config: planner.replan_hz = 30.0: above guidance.rate_hz 20.0"),
        ({"max_speed_m_s": 9.0}, "config: planner.max_speed_m_s = 9.0: above the vehicle's"),
        ({"preferred_clearance_m": 0.3}, "config: planner.preferred_clearance_m = 0.3: must"),
    ],
)
def test_a_bad_planner_block_is_one_line_naming_the_field(
    planner: dict[str, Any], message: str
) -> None:
    with pytest.raises(ConfigError) as err:
        parse_config({"planner": {"enabled": True, **planner}})
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_cross_field_rules_are_not_checked_while_the_planner_is_off() -> None:
    assert not parse_config({"planner": {"replan_hz": 30.0}}).planner.enabled


# -- the re-planning ------------------------------------------------------------------------


def test_a_wall_seen_is_routed_around_with_clearance_and_a_governed_speed() -> None:
    cfg = _cfg()
    rp = Replanner(cfg, TABLE)
    mission = Path([(0.0, 0.0), (0.0, 4.5)], 0.2)  # [north, east]: 4.5 m east
    wall = _wall(2.0, -1.0, 1.0)
    snap = rp.replan(mission, ScanInput(0.0, 0.0, 0.0, _rows(wall), 0.0))
    assert snap.status == "ok" and snap.final and snap.path is not None
    end = snap.path.point(snap.path.length)
    assert math.hypot(end.x - 4.5, end.y) < 1e-6
    block = cfg.vehicle.footprint_radius_m + cfg.planner.clearance_margin_m
    assert _min_distance(snap.path, wall) >= block - 0.05  # a map cell
    assert np.all(snap.speed_m_s <= 1.0 + 1e-12) and np.all(snap.speed_m_s >= 0.1 - 1e-12)
    # Slower past the wall than on the open ground after it.
    u_near, _ = snap.governed(float(snap.s_m[np.argmin(np.abs(snap.s_m - 2.0))]))
    assert u_near < float(snap.speed_m_s.max())


def test_an_enclosed_goal_gives_a_route_to_the_mouth_and_a_hold_there() -> None:
    rp = Replanner(_cfg(), TABLE)
    mission = Path([(0.0, 0.0), (0.0, 4.0)], 0.2)
    ring = _ring(4.0, 0.0, 1.0)
    snap = rp.replan(mission, ScanInput(0.0, 0.0, 0.0, _rows(ring), 0.0))
    assert snap.status == "enclosed" and not snap.final and snap.path is not None
    end = snap.path.point(snap.path.length)
    block = _cfg().vehicle.footprint_radius_m + _cfg().planner.clearance_margin_m
    assert 1.0 + block <= math.hypot(end.x - 4.0, end.y) <= 1.0 + block + 0.3  # its rim
    # A rover that drives to each mouth is held at one within a few re-plannings: the
    # route is then a stub within the goal tolerance (the end-of-path brake holds it).
    stub = 0.5 * _cfg().guidance.goal_tolerance_m
    for k in range(1, 6):
        held = rp.replan(mission, ScanInput(0.2 * k, end.x, end.y, _rows(ring), 2.6))
        assert held.status == "enclosed" and held.path is not None
        if held.path.length <= stub + 1e-9:
            break
        end = held.path.point(held.path.length)
    else:
        pytest.fail(f"not held at the mouth: route of {held.path.length:.2f} m")


# -- the controller tracking plans ------------------------------------------------------------


def _feed_pose(pose: PoseTracker, t: float, north: float, east: float, yaw: float) -> None:
    ms = int(t * 1000)
    pose.on_local_position(M.MAVLink_local_position_ned_message(ms, north, east, 0, 0, 0, 0), t)
    pose.on_attitude(M.MAVLink_attitude_message(ms, 0, 0, yaw, 0, 0, 0), t)


def _scan(ranges: RangeTracker, t: float, points_xy: np.ndarray) -> None:
    ranges.lidar_sectors, ranges.lidar_points, ranges.lidar_t = _rows(points_xy), points_xy, t


def _controller(worker: PlanningWorker) -> tuple[GuidanceController, PoseTracker, RangeTracker]:
    cfg = worker.cfg
    pose, ranges = PoseTracker(1e3), RangeTracker(cfg.sensors)  # the test moves it at will
    ctl = GuidanceController(
        cfg, cfg.design_report(), pose, ranges, Counters(), LOG, worker.inline, worker
    )
    return ctl, pose, ranges


def test_the_controller_tracks_the_plan_at_its_speed_and_stops_at_an_enclosed_mouth() -> None:
    worker = PlanningWorker(_cfg(), LOG, inline=True, table_source=lambda: TABLE)
    worker.start()
    ctl, pose, ranges = _controller(worker)
    ctl.set_path(Path([(0.0, 0.0), (0.0, 4.0)], 0.2))
    params = ctl.cfg.guidance_params(ctl.design.r_s_m)
    ring = _ring(4.0, 0.0, 1.0)
    _feed_pose(pose, 1.0, 0.0, 0.0, math.pi / 2)  # facing east
    _scan(ranges, 1.0, ring)
    out = ctl.drive(1.0, params, 0.0, None)
    assert out.plan_event == "planner: enclosed, stopping at the mouth"
    assert ctl.plan is worker.latest and ctl.plan is not None and out.cmd is not None
    u_plan, r_s_plan = ctl.plan.governed(0.0)
    assert out.cmd.r_s == r_s_plan and out.cmd.u <= u_plan + 1e-12
    assert ctl.cfg.guidance.cruise_speed_m_s > 1.0  # the governor, not the config, set it
    # The rover at the route's end (as it drives to each mouth): stopped there, not done.
    t = 1.0
    for _ in range(5):
        assert ctl.plan is not None and ctl.plan.path is not None
        end = ctl.plan.path.point(ctl.plan.path.length)
        t += 0.2
        _feed_pose(pose, t, end.y, end.x, math.pi / 2)
        _scan(ranges, t, ring)
        out = ctl.drive(t, params, 0.0, None)
        assert out.plan_event is None and out.cmd is not None and not ctl.reached
        if out.cmd.reached:
            break
    assert out.cmd.u == 0.0 and out.cmd.reached and not ctl.reached
    # The ring opens: the route reaches the goal again.
    t += 0.2
    _feed_pose(pose, t, end.y, end.x, math.pi / 2)
    _scan(ranges, t, np.zeros((0, 2)))
    worker.reset()  # the map forgets the ring at once (decay would take seconds)
    out = ctl.drive(t, params, 0.0, None)
    assert out.plan_event == "planner: route found" and ctl.plan is not None
    assert ctl.plan.final and out.cmd is not None and out.cmd.u > 0.0


def test_a_new_plan_releases_an_smz_held_by_its_wind_gate_alone() -> None:
    # barn-270 with the planner: the SMZ engaged on a wall going south kept that side
    # (the wind gate counts the turns: psi_OA wound round from psi_PF) while every plan
    # led north, and the rover crept along the wall for 80 s. With
    # planner.release_wound_smz the plan chooses the way round (off by default: in
    # moving-crossing a pillar the tracker had lost was C_OA, and releasing it led to a
    # collision).
    for release in (False, True):
        out = _wound_smz_after_a_new_plan(release)
        assert out.cmd is not None
        assert out.cmd.sigma_oa is not release
        assert (out.cmd.target == "path") is release


def test_no_release_within_the_hold_after_a_moving_object() -> None:
    # moving-crossing with the release: 5 s after the tracker last counted the pillar
    # as moving the SMZ was released, the plan (round where the pillar had been, ahead
    # of its motion) led the rover into it. planner.release_hold_s keeps the SMZ.
    held = _wound_smz_after_a_new_plan(True, hold_s=5.0, moving_seen_t=-2.0)
    assert held.cmd is not None and held.cmd.sigma_oa  # 3.2 s after: kept
    late = _wound_smz_after_a_new_plan(True, hold_s=5.0, moving_seen_t=-4.0)
    assert late.cmd is not None and not late.cmd.sigma_oa  # 5.2 s after: released


def _wound_smz_after_a_new_plan(
    release: bool, hold_s: float = 0.0, moving_seen_t: float = -math.inf
) -> Any:
    worker = PlanningWorker(
        _cfg({"release_wound_smz": release, "release_hold_s": hold_s}),
        LOG,
        inline=True,
        table_source=lambda: TABLE,
    )
    worker.start()
    ctl, pose, ranges = _controller(worker)
    ctl.set_path(Path([(0.0, 0.0), (0.0, 6.0)], 0.2))  # east
    params = ctl.cfg.guidance_params(ctl.design.r_s_m)
    wall = np.stack([np.arange(-1.0, 1.0, 0.05), np.full(40, 1.2)], axis=1)  # 1.2 m north
    _feed_pose(pose, 1.0, 0.0, 0.0, math.pi / 2)  # facing east, along the mission
    _scan(ranges, 1.0, wall)
    first = ctl.drive(1.0, params, 0.0, None)
    first_plan = ctl.plan
    assert first_plan is not None and first.cmd is not None and not first.cmd.sigma_oa
    assert ctl.gstate is not None
    # Engaged on the wall, obstacle on the right, wound round to head west.
    wound = SmzState(
        has_impact=True,
        c_x=0.0,
        c_y=1.2,
        c_bearing=math.pi / 2,
        engaged=True,
        side=-1,
        phi_u=math.pi / 2,
        psi_oa_u=math.pi,
    )
    ctl.gstate = replace(ctl.gstate, smz=wound)
    ctl.moving_seen_t = moving_seen_t
    _feed_pose(pose, 1.2, 0.0, 0.0, math.pi / 2)
    _scan(ranges, 1.2, wall)
    out = ctl.drive(1.2, params, 0.0, None)
    assert ctl.plan is not first_plan
    return out


def test_a_stale_plan_gives_the_mission_path_back() -> None:
    worker = PlanningWorker(_cfg(), LOG, inline=True, table_source=lambda: TABLE)
    worker.start()
    ctl, pose, ranges = _controller(worker)
    mission = Path([(0.0, 0.0), (0.0, 4.0)], 0.2)
    ctl.set_path(mission)
    params = ctl.cfg.guidance_params(ctl.design.r_s_m)
    _feed_pose(pose, 1.0, 0.0, 0.0, math.pi / 2)
    _scan(ranges, 1.0, _wall(2.0, -1.0, 1.0))
    ctl.drive(1.0, params, 0.0, None)
    assert ctl.plan is not None
    worker.poll = lambda now: None  # type: ignore[method-assign]  # the worker falls silent
    t = 1.0 + ctl.plan_timeout_s + 0.05
    _feed_pose(pose, t, 0.0, 0.0, math.pi / 2)
    out = ctl.drive(t, params, 0.0, None)
    assert ctl.plan is None and out.cmd is not None
    assert out.cmd.r_s == params.r_s_m  # the design's r_S: today's guidance


def test_the_tick_never_waits_for_the_planner_and_stop_ends_its_thread() -> None:
    entered, release = threading.Event(), threading.Event()
    ready = threading.Event()

    def table() -> SpeedTable:
        ready.set()
        return TABLE

    worker = PlanningWorker(_cfg(), LOG, inline=False, table_source=table)
    ctl, pose, ranges = _controller(worker)
    ctl.set_path(Path([(0.0, 0.0), (0.0, 4.0)], 0.2))
    original = Replanner.replan

    def blocking(self: Replanner, mission: Path, scan: ScanInput) -> Any:
        entered.set()
        assert release.wait(60.0)
        return original(self, mission, scan)

    Replanner.replan = blocking  # type: ignore[method-assign]
    try:
        worker.start()
        assert ready.wait(30.0)
        params = ctl.cfg.guidance_params(ctl.design.r_s_m)
        _feed_pose(pose, 1.0, 0.0, 0.0, math.pi / 2)
        _scan(ranges, 1.0, _wall(2.0, -1.0, 1.0))
        ctl.drive(1.0, params, 0.0, None)  # hands the worker its first scan
        assert entered.wait(30.0)
        # The worker is inside a re-planning that does not end until released: every
        # tick still drives (the mission path, no plan yet), each offering its scan.
        commands: list[Any] = []
        ticked = threading.Event()

        def ticks() -> None:
            for k in range(1, 41):
                t = 1.0 + 0.05 * k
                _feed_pose(pose, t, 0.0, 0.02 * k, math.pi / 2)
                _scan(ranges, t, _wall(2.0, -1.0, 1.0))
                commands.append(ctl.drive(t, params, 0.0, None).cmd)
            ticked.set()

        ticker = threading.Thread(target=ticks, daemon=True)
        ticker.start()
        assert ticked.wait(30.0), f"the ticks waited for the planner ({len(commands)} of 40)"
        assert all(c is not None and c.u > 0.0 for c in commands) and ctl.plan is None
        assert worker.latest is None and worker.plans == 0
        release.set()
    finally:
        release.set()
        worker.stop()
        Replanner.replan = original  # type: ignore[method-assign]
    assert worker._thread is None and not any(
        th.name == "smz-planner" for th in threading.enumerate()
    )


def test_the_speed_table_ends_at_the_laws_top_speed_when_the_cap_is_beyond_it() -> None:
    # BARN's Jackal: the cap is 2 m/s, the saturated law admits 1.87 m/s (10); the table
    # ended at its last admissible speed (1.10 m/s) and the governor never went faster.
    cfg = load_config(Path_(__file__).resolve().parents[2] / "sitl" / "barn-planner.yaml")
    top = u_max(cfg.vehicle.core())
    assert top < 2.0
    table = governor_table(cfg, count=2)  # the crawl and the cap (inadmissible)
    assert table.speeds_m_s[-1] == pytest.approx(top)
    assert table.r_s_m[-1] > table.r_s_m[0]


def test_design_prints_the_narrowest_passage_at_crawl_speed() -> None:
    from dataclasses import replace

    from smz_rover.core.design import design
    from smz_rover.designtool import as_text, governor_json

    cfg = _cfg({"crawl_speed_m_s": 0.2})
    assert governor_json(parse_config({})) is None  # planner off: nothing of it
    g = governor_json(cfg)
    assert g is not None and g["crawl_speed_m_s"] == 0.2
    at_crawl = design(
        cfg.vehicle.core(),
        cfg.gains(),
        replace(cfg.limits(), cruise_speed_m_s=0.2),
        cfg.guidance.y_max_source,
        cfg.sensing_response(),
    )
    assert g["narrowest_passage_at_crawl_m"] == pytest.approx(2.0 * at_crawl.r_s_m)
    speeds = g["speeds_m_s"]
    assert isinstance(speeds, list) and speeds[0] == 0.2 and speeds[-1] == 1.0
    text = as_text(cfg, cfg.design_report())
    assert f"narrowest passage at 0.2 m/s: {2.0 * at_crawl.r_s_m:.3f} m (2 r_S)" in text


def test_a_scan_offered_before_a_reset_or_a_new_mission_is_not_planned() -> None:
    # A scan of the old frame (or for the old mission) waiting in the slot would start
    # the new map (or be planned against the new mission) and its plan be taken fresh.
    worker = PlanningWorker(_cfg(), LOG, inline=True, table_source=lambda: TABLE)
    worker.start()
    worker.set_mission(Path([(0.0, 0.0), (0.0, 4.0)], 0.2))
    stale: Any = object()  # planning it would fail: it is no scan
    worker.offer(stale)
    worker.reset()
    worker.poll(10.0)
    worker.offer(stale)
    worker.set_mission(Path([(0.0, 0.0), (4.0, 0.0)], 0.2))
    worker.poll(20.0)
    assert worker.plans == 0 and worker.faults == 0 and worker.latest is None
    worker.stop()
