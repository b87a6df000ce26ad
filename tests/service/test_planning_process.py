"""The planner in its own process (issue 18, ``planner.worker: process``): it returns the
plan the inline re-planning makes, its death is noticed (the plan dropped, the child
restarted, or the planner off after ``RESTARTS``), stop and SIGTERM end it. Waits are on
the worker's results with deadlines, never sleeps."""

from __future__ import annotations

import contextlib
import math
import os
import signal
from collections.abc import Iterator
from pathlib import Path as Path_

import numpy as np
import pytest
from svc_harness import (
    free_udp_port,
    process,
    scenario,
    service_config,
    smz_rover_cmd,
    tail,
    wait_until_sync,
    write_config,
)
from test_planning import LOG, TABLE, _cfg, _controller, _feed_pose, _rows, _scan, _wall

from smz_rover.config import ConfigError, parse_config
from smz_rover.core.path import Path
from smz_rover.service import planning
from smz_rover.service.daemon import Service
from smz_rover.service.planning import PlanningWorker, Replanner, ScanInput

DEADLINE_S = 60.0  # a spawned child imports numpy and scipy: seconds on a loaded machine
MISSION = Path([(0.0, 0.0), (0.0, 4.0)], 0.2)  # north, east: 4 m east


def _scan_input(t: float) -> ScanInput:
    return ScanInput(t, 0.0, 0.0, _rows(_wall(2.0, -1.0, 1.0)), 0.0)


@pytest.fixture
def worker() -> Iterator[PlanningWorker]:
    w = PlanningWorker(_cfg(), LOG, inline=False, process=True, table_source=lambda: TABLE)
    w.set_mission(MISSION)
    w.start()
    yield w
    w.stop()


def _planned(w: PlanningWorker, t: float) -> None:
    """Offer a scan made at ``t`` and wait for its plan."""
    w.offer(_scan_input(t))
    done = w.wait_for(lambda: w.latest is not None and w.latest.made_at == t, DEADLINE_S)
    assert done, f"no plan for the scan at {t} from the process"


def test_the_planner_process_returns_the_inline_plan_for_a_scan(worker: PlanningWorker) -> None:
    _planned(worker, 1.0)
    pid = worker.child_pid
    assert pid is not None and pid != os.getpid() and worker.process
    snap = worker.latest
    assert snap is not None and snap.path is not None and snap.made_at == 1.0
    inline = Replanner(worker.cfg, TABLE).replan(MISSION, _scan_input(1.0))
    assert snap.status == inline.status and snap.waypoints_ne == inline.waypoints_ne
    np.testing.assert_array_equal(snap.speed_m_s, inline.speed_m_s)
    np.testing.assert_array_equal(snap.occupied_ne, inline.occupied_ne)
    assert len(worker.transfers) >= 2  # the hello and the snapshot, their size measured


def test_a_dead_planner_process_drops_the_plan_and_is_restarted(worker: PlanningWorker) -> None:
    ctl, pose, ranges = _controller(worker)
    ctl.set_path(MISSION)
    params = ctl.cfg.guidance_params(ctl.design.r_s_m)
    _planned(worker, 1.0)
    _feed_pose(pose, 1.0, 0.0, 0.0, math.pi / 2)
    _scan(ranges, 1.0, _wall(2.0, -1.0, 1.0))
    ctl.drive(1.0, params, 0.0, None)
    assert ctl.plan is not None  # tracking the plan
    first = worker.child_pid
    assert first is not None
    os.kill(first, signal.SIGKILL)
    assert worker.wait_for(lambda: worker.deaths >= 1, DEADLINE_S), "the death went unnoticed"
    assert worker.latest is None
    # The tick after the death tracks the mission path with the design's r_S, as after
    # a stale plan.
    _feed_pose(pose, 1.05, 0.0, 0.0, math.pi / 2)
    out = ctl.drive(1.05, params, 0.0, None)
    assert ctl.plan is None and out.cmd is not None and out.cmd.r_s == params.r_s_m
    # A new child plans again.
    assert worker.wait_for(lambda: worker.ready, DEADLINE_S), "no restart"
    assert worker.child_pid not in (None, first)
    _planned(worker, 2.0)


def test_a_planner_process_that_keeps_dying_leaves_the_planner_off(
    worker: PlanningWorker, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(planning, "RESTARTS", 0)
    _planned(worker, 1.0)
    pid = worker.child_pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    thread = worker._thread
    assert thread is not None
    thread.join(DEADLINE_S)
    assert not thread.is_alive() and worker.deaths == 1
    assert worker.latest is None and not worker.ready and worker.child_pid is None


def test_stop_ends_and_joins_the_planner_process(worker: PlanningWorker) -> None:
    _planned(worker, 1.0)
    child = worker._child
    assert child is not None and child.is_alive()
    worker.stop()
    assert child.exitcode == 0  # ended by the stop request, and joined (reaped)
    with pytest.raises(ProcessLookupError):
        os.kill(child.pid or 0, 0)
    assert worker._thread is None


def _children(pid: int) -> list[int]:
    """The children of every thread of process ``pid`` (the planner's thread starts it)."""
    out = []
    for path in Path_(f"/proc/{pid}/task").glob("*/children"):
        with contextlib.suppress(OSError):  # the thread ended meanwhile
            out += [int(p) for p in path.read_text().split()]
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path_(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def test_sigterm_stops_the_service_and_its_planner_process(tmp_path: Path_) -> None:
    doc = service_config(scenario("box"), f"udpin:127.0.0.1:{free_udp_port()}")
    doc["planner"] = {"enabled": True}
    cfg = write_config(doc, tmp_path / "service.yaml")
    log = tmp_path / "service.log"
    with process(smz_rover_cmd("run", "--config", str(cfg)), log) as svc:
        found: list[int] = []

        def planner_child() -> bool:
            found[:] = [c for c in _children(svc.pid) if "spawn_main" in _cmdline(c)]
            return bool(found)

        wait_until_sync(planner_child, DEADLINE_S, "the planner's process")
        ready = f"planner process {found[0]} ready"
        wait_until_sync(lambda: ready in log.read_text(), DEADLINE_S, ready)
        svc.send_signal(signal.SIGTERM)
        assert svc.wait(timeout=DEADLINE_S) == 0, tail(log)
    # Stopped by the service's stop (exit code 0), not ended with the service.
    assert f"planner process {found[0]} ended (exit code 0)" in log.read_text(), tail(log)
    assert not Path_(f"/proc/{found[0]}").exists(), tail(log)


def test_the_worker_field_picks_process_or_thread_and_lockstep_stays_inline() -> None:
    assert _cfg().planner.worker == "process"
    real = Service(_cfg()).planning
    assert real is not None and real.process and not real.inline
    thread = Service(_cfg({"worker": "thread"})).planning
    assert thread is not None and not thread.process
    lockstep = PlanningWorker(_cfg(), LOG, inline=True, process=True)
    assert lockstep.inline and not lockstep.process


def test_a_bad_worker_is_one_line_naming_the_field() -> None:
    with pytest.raises(ConfigError) as err:
        parse_config({"planner": {"enabled": True, "worker": "fiber"}})
    text = str(err.value)
    assert text.startswith("config: planner.worker = 'fiber': must be one of process, thread")
    assert "\n" not in text
