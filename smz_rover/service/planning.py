"""The planner off the guidance tick (issue 18): local map, search, speed governor.

``Replanner`` owns the ``planner.grid.LocalGrid``: each ``replan`` puts the newest
scan in it, searches from the rover to the mission leg's goal (``planner.search``) and
governs the speed along the route (``core.governor``), and returns a frozen ``Snapshot``.

``PlanningWorker`` runs it at ``planner.replan_hz``. In real time the tick hands it
scans through a slot of one (the newest wins) and reads the latest snapshot, one
reference swapped by the worker; the tick takes no lock and never waits for a search.
``planner.worker: process`` (the default) re-plans in a child process (spawned, a
daemon): a thread of the service sends it the mission and the newest scan, one at a
time, and takes its snapshot back, so that scipy and numpy, which hold the GIL while
they run, never hold up the tick. A child that dies is noticed (its sentinel), the plan
dropped (the controller tracks the mission path, as with a stale plan) and the child
restarted, at most ``RESTARTS`` times, then the planner stays off. ``thread`` re-plans
in the thread itself. With a lockstep clock (simulation time) the same re-planning runs
inline, at ``replan_hz`` of simulation time, so that runs are reproducible.

The governor's speed table (a closed-loop design at each speed, seconds each) is built
once: by the worker before its first plan (the planner is off until then), inline at
``start``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import multiprocessing
import pickle
import signal
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from multiprocessing.connection import Connection
from multiprocessing.connection import wait as wait_ready
from typing import Any

import numpy as np
import numpy.typing as npt

from smz_rover.config import Config
from smz_rover.core.admissible import u_max, violation
from smz_rover.core.governor import SpeedTable, default_speeds, speed_profile, speed_table
from smz_rover.core.params import GuidanceParams
from smz_rover.core.path import Path
from smz_rover.planner.config import PlannerConfig

FloatArray = npt.NDArray[np.float64]
TABLE_SPEEDS = 6
HOLD_STUB_M = 0.05  # the route of a rover held at the mouth of an enclosed goal
VIEW_CELLS_MAX = 2500  # occupied cells a snapshot carries for views (telemetry, plots)
RESTARTS = 3  # planner processes that may die before the planner stays off
CHILD_JOIN_S = 2.0  # a stopped child's time to end before it is killed


@dataclass(frozen=True, slots=True)
class ScanInput:
    """What one re-planning needs from the tick: the rover (planar x east, y north),
    the fresh readings as the sensing's world sector rows, where the rover is along
    the mission path, and the link's lag beyond the design's (r_S grows with it)."""

    now: float
    x: float
    y: float
    sectors: FloatArray
    mission_s: float
    extra_lag_s: float = 0.0


@dataclass(frozen=True, slots=True)
class Snapshot:
    """One plan, frozen. ``path``: the route for the path-following law (None: no
    route of two points); ``final``: its goal is the mission's end; ``s_m``,
    ``speed_m_s``, ``r_s_m``: the governed speed and its r_S along the route."""

    made_at: float
    status: str
    path: Path | None
    final: bool
    s_m: FloatArray
    speed_m_s: FloatArray
    r_s_m: FloatArray
    waypoints_ne: tuple[tuple[float, float], ...]
    search_s: float  # wall time of the re-planning (map, search, profile)
    # The map for views: occupied cells' centres [north, east] (K, 2), at most
    # VIEW_CELLS_MAX of them, merged into cells of ``occupied_cell_m`` when more.
    occupied_ne: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    occupied_cell_m: float = 0.0

    def governed(self, s: float) -> tuple[float, float]:
        """(speed, r_S) at abscissa ``s`` of the route."""
        if self.s_m.size == 0:
            return 0.0, float("nan")
        return float(np.interp(s, self.s_m, self.speed_m_s)), float(
            np.interp(s, self.s_m, self.r_s_m)
        )


def governor_limits(cfg: Config) -> tuple[float, float]:
    """(cap, crawl) of the governor: the planner's max speed (or the vehicle's top speed
    R w_max), within the autopilot's WP_SPEED."""
    pc, v = cfg.planner, cfg.vehicle
    top = v.wheel_radius_m * v.wheel_speed_max_rad_s
    cap = min(pc.max_speed_m_s if pc.max_speed_m_s is not None else top, top)
    cap = min(cap, cfg.autopilot.speed_max_m_s)
    return cap, min(pc.crawl_speed_m_s, cap)


def governor_table(cfg: Config, count: int = TABLE_SPEEDS) -> SpeedTable:
    """r_S(u) for this config from the crawl to the cap (``core.design`` at each speed),
    keeping the speeds at which the law is admissible, (10) and (18)."""
    cap, crawl = governor_limits(cfg)
    vehicle, gains = cfg.vehicle.core(), cfg.gains()
    speeds = [
        u
        for u in default_speeds(cap, crawl, count)
        if violation(vehicle, gains.k3, gains.k_k, gains.k2, u) is None
    ]
    top = min(cap, u_max(vehicle))
    if (
        speeds
        and speeds[-1] < top
        and violation(vehicle, gains.k3, gains.k_k, gains.k2, top) is None
    ):
        # The cap is beyond the law's u_max (10): the table ends at u_max instead of at
        # the last admissible table speed (BARN's Jackal: 1.87 m/s, not 1.10).
        speeds.append(top)
    if not speeds:
        raise ValueError(f"planner: no speed in [{crawl}, {cap}] m/s is admissible, (10)/(18)")
    return speed_table(
        vehicle,
        gains,
        cfg.limits(),
        speeds,
        cfg.guidance.y_max_source,
        cfg.sensing_response(),
    )


def view_cells(
    cells_ne: FloatArray, res_m: float, count: int = VIEW_CELLS_MAX
) -> tuple[FloatArray, float]:
    """At most ``count`` of the occupied cells for views, and their size: as they are,
    or merged into the coarser cells (a whole multiple of ``res_m``) that hold any."""
    factor = 1
    out = np.asarray(cells_ne, dtype=np.float64).reshape(-1, 2)
    while out.shape[0] > count:
        factor = max(factor + 1, math.ceil(factor * math.sqrt(out.shape[0] / count)))
        ij = np.floor(cells_ne / (factor * res_m)).astype(np.int64)
        key = np.unique((ij[:, 0] << 32) + (ij[:, 1] & 0xFFFFFFFF))
        ij = np.stack([key >> 32, (key & 0xFFFFFFFF).astype(np.int32)], axis=1)
        out = (ij + 0.5) * (factor * res_m)
    return out, factor * res_m


class Replanner:
    """The map and one re-planning per call (no thread, no clock of its own)."""

    def __init__(self, cfg: Config, table: SpeedTable) -> None:
        # scipy (the `planner` extra) is imported only when the planner is on: the
        # service's own install stays without it (tests/test_light_install.py).
        from smz_rover.planner.grid import LocalGrid
        from smz_rover.planner.search import SearchParams

        pc: PlannerConfig = cfg.planner
        self.pc = pc
        self.table = table
        cap, crawl = governor_limits(cfg)
        self.cap = min(cap, table.speeds_m_s[-1])
        self.crawl = min(crawl, self.cap)
        self.decel = cfg.autopilot_response().decel_max_m_s2
        block = cfg.vehicle.footprint_radius_m + pc.clearance_margin_m
        self.params = SearchParams(
            block_m=block,
            prefer_m=pc.preferred_clearance_m,
            gain=pc.clearance_gain,
            coarsen=pc.coarsen,
            squeeze_m=pc.squeeze_clearance_m,
            unknown_cost=pc.unknown_cost,
        )
        self.inset_m = block + pc.search_resolution_m
        self.stub_m = min(HOLD_STUB_M, 0.5 * cfg.guidance.goal_tolerance_m)
        self.grid = LocalGrid(pc.window_m, pc.resolution_m, pc.decay_s)
        self.last_t: float | None = None
        self.reference = False  # the whole-window search (bench --check: the same plans)
        self.stages: dict[str, float] = {}  # the last re-planning's stages, seconds

    def reset(self) -> None:
        """Forget the map (the local frame changed)."""
        self.grid.reset()
        self.last_t = None

    def replan(self, mission: Path, scan: ScanInput) -> Snapshot:
        from smz_rover.planner.grid import sector_rows_ne
        from smz_rover.planner.search import clearance_ahead, leg_goal_s, mission_leg, plan

        t0 = time.perf_counter()
        grid = self.grid
        rover_ne = (scan.y, scan.x)
        grid.recenter(rover_ne)
        if self.last_t is not None:
            grid.decay(scan.now - self.last_t)
        self.last_t = scan.now
        grid.insert_sectors(sector_rows_ne(scan.sectors))
        t1 = time.perf_counter()
        clearance = grid.clearance()
        t2 = time.perf_counter()
        n0, e0, _, _ = grid.window_ne
        s_goal, goal = leg_goal_s(mission, scan.mission_s, grid.window_ne, self.inset_m)
        unknown = grid.unknown() if self.params.unknown_cost > 0.0 else None
        route = plan(
            clearance,
            (n0, e0),
            grid.res,
            rover_ne,
            goal,
            self.params,
            unknown,
            reference=self.reference,
        )
        leg = None
        if self.pc.mission_when_clear:
            leg = mission_leg(
                mission,
                scan.mission_s,
                s_goal,
                rover_ne,
                clearance,
                (n0, e0),
                grid.res,
                self.params.forbid_m,
                route,
                grid.unknown(),
            )
            route = leg if leg is not None else route
        t3 = time.perf_counter()
        path = route.path(self.pc.fillet_radius_m)
        if path is None and not route.reaches_goal:
            # No route and the rover at the mouth already: a stub towards the goal,
            # within the goal tolerance, so that the end-of-path brake holds it there.
            d = np.subtract(goal, rover_ne)
            unit = d / max(float(np.hypot(*d)), 1e-9)
            stub = (rover_ne[0] + self.stub_m * unit[0], rover_ne[1] + self.stub_m * unit[1])
            path = Path([rover_ne, stub], self.pc.fillet_radius_m)
        end = mission.point(mission.length)
        final = (
            not mission.closed
            and route.reaches_goal
            and math.hypot(goal[0] - end.y, goal[1] - end.x) <= 1e-6
        )
        governed = route.clearance_m
        if leg is not None:
            # The mission runs straight into passages the search would keep the
            # preferred clearance from: the speed must fit before their mouth.
            governed = clearance_ahead(
                np.asarray(route.waypoints_ne), route.s_m, governed, 2.0 * self.table.r_s_m[-1]
            )
        profile = speed_profile(
            route.s_m,
            governed,
            self.table,
            self.cap,
            self.crawl,
            self.decel,
            scan.extra_lag_s,
        )
        t4 = time.perf_counter()
        search_s = t4 - t0
        occupied_ne, occupied_cell_m = view_cells(grid.occupied_ne(), grid.res)
        t5 = time.perf_counter()
        self.stages = {
            "insert": t1 - t0,
            "clearance": t2 - t1,
            "search": t3 - t2,
            "profile": t4 - t3,
            "views": t5 - t4,
            "re-plan": t5 - t0,
        }
        return Snapshot(
            made_at=scan.now,
            status=route.status,
            path=path,
            final=final,
            s_m=profile.s_m,
            speed_m_s=profile.speed_m_s,
            r_s_m=profile.r_s_m,
            waypoints_ne=route.waypoints_ne,
            search_s=search_s,
            occupied_ne=occupied_ne,
            occupied_cell_m=occupied_cell_m,
        )


def _child(conn: Connection, cfg: Config, table: SpeedTable | None) -> None:
    """The planner process: the speed table and a ``Replanner``, then one snapshot per
    request ``(mission or None: unchanged, reset, scan)``; None or the pipe's end stops it.
    Its life is the service's: the service's signals are not its own."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        table = table if table is not None else governor_table(cfg)
        rp = Replanner(cfg, table)
    except Exception:
        conn.send(("failed", traceback.format_exc()))
        return
    conn.send(("ready", (table.r_s_m[0], table.r_s_m[-1])))
    mission: Path | None = None
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        new_mission, reset, scan = msg
        mission = new_mission if new_mission is not None else mission
        if reset:
            rp.reset()
        try:
            assert mission is not None
            reply: tuple[str, Any] = ("snap", rp.replan(mission, scan))
        except Exception:
            reply = ("fault", traceback.format_exc())
        conn.send(reply)


class PlanningWorker:
    """``Replanner`` at ``replan_hz``, off the tick (see the module's text)."""

    def __init__(
        self,
        cfg: Config,
        log: logging.Logger,
        *,
        inline: bool,
        process: bool = False,
        table_source: Callable[[], SpeedTable] | None = None,
    ) -> None:
        self.cfg = cfg
        self.log = log
        self.inline = inline
        self.process = process and not inline
        self.period = 1.0 / cfg.planner.replan_hz
        self._table_given = table_source is not None
        self._table_source = table_source or (lambda: governor_table(cfg))
        self._replanner: Replanner | None = None
        self.mission: Path | None = None
        self.latest: Snapshot | None = None  # swapped whole by the worker, read by the tick
        self._pending: ScanInput | None = None  # the slot of one: the newest scan wins
        self._reset = False
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._child: multiprocessing.process.BaseProcess | None = None
        self._child_ready = False
        self._changed = threading.Condition()
        self._next_due = -math.inf
        self.plans = 0
        self.faults = 0
        self.deaths = 0  # planner processes that died
        self.search_s: list[float] = []  # the last re-plannings' durations (bench, report)
        self.transfers: list[tuple[int, float]] = []  # process: (snapshot bytes, unpickle s)

    # -- the tick's side: never blocks -------------------------------------------------

    def set_mission(self, path: Path) -> None:
        self.mission = path
        self.latest = None  # a plan for the old mission must not be tracked
        self._pending = None  # nor a scan offered for it

    def offer(self, scan: ScanInput) -> None:
        self._pending = scan
        if not self.inline:
            self._wake.set()

    def reset(self) -> None:
        """The local frame changed: forget the map and the plan."""
        self._reset = True
        self.latest = None
        self._pending = None  # a scan of the old frame must not start the new map

    def poll(self, now: float) -> None:
        """Inline (lockstep) mode: re-plan now if a period has passed since the last."""
        if self.inline and now >= self._next_due and self._pending is not None:
            self._next_due = now + self.period - 1e-9
            self._once()

    @property
    def ready(self) -> bool:
        return self._replanner is not None or self._child_ready

    @property
    def child_pid(self) -> int | None:
        """The planner process's id while it runs (process mode)."""
        child = self._child
        return child.pid if child is not None and child.is_alive() else None

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait until ``predicate()`` holds after a plan, a fault or a death (tests,
        bench); False at the deadline."""
        with self._changed:
            return self._changed.wait_for(predicate, timeout_s)

    # -- lifecycle ---------------------------------------------------------------------

    def start(self) -> None:
        if self.inline:
            self._replanner = Replanner(self.cfg, self._table_source())
            return
        run = self._run_process if self.process else self._run
        self._thread = threading.Thread(target=run, name="smz-planner", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    # -- the worker --------------------------------------------------------------------

    def _notify(self) -> None:
        with self._changed:
            self._changed.notify_all()

    def _run(self) -> None:
        try:
            table = self._table_source()
        except Exception:
            self.log.exception("planner: the speed table failed; the planner stays off")
            return
        self._replanner = Replanner(self.cfg, table)
        self.log.info("planner ready: r_S %.2f-%.2f m", table.r_s_m[0], table.r_s_m[-1])
        while not self._stop.is_set():
            self._wake.wait()
            self._wake.clear()
            if self._stop.is_set():
                break
            started = time.monotonic()
            self._once()
            # The rate: a scan that arrives meanwhile waits in the slot (newest wins).
            self._stop.wait(max(self.period - (time.monotonic() - started), 0.0))

    def _once(self) -> None:
        scan, self._pending = self._pending, None
        rp, mission = self._replanner, self.mission
        if scan is None or rp is None or mission is None:
            return
        if self._reset:
            self._reset = False
            rp.reset()
        try:
            snap = rp.replan(mission, scan)
        except Exception:  # a planner fault: no plan (the tick follows the mission path)
            self._fault("planner fault", traceback.format_exc())
            return
        self._accept(snap, mission)

    def _fault(self, what: str, text: str) -> None:
        self.faults += 1
        self.latest = None
        self.log.error("%s:\n%s", what, text)
        self._notify()

    def _accept(self, snap: Snapshot, mission: Path) -> None:
        if self.mission is mission and not self._reset:
            self.latest = snap
        self.plans += 1
        self.search_s = [*self.search_s[-199:], snap.search_s]
        self._notify()

    def _run_process(self) -> None:
        """The service's side of the planner process: start it, serve it, and restart
        it when it dies (at most ``RESTARTS`` times)."""
        try:
            table = self._table_source() if self._table_given else None
        except Exception:
            self.log.exception("planner: the speed table failed; the planner stays off")
            return
        ctx = multiprocessing.get_context("spawn")
        while not self._stop.is_set():
            conn, theirs = ctx.Pipe()
            child = ctx.Process(
                target=_child, args=(theirs, self.cfg, table), name="smz-planner", daemon=True
            )
            try:
                child.start()
            except Exception:
                self.log.exception("planner: its process did not start; the planner stays off")
                return
            finally:
                theirs.close()
            self._child = child
            try:
                self._serve(conn, child)
            finally:
                self._child_ready = False
                self._end_child(conn, child)
            if self._stop.is_set():
                break
            self.latest = None  # no plan from a dead planner: the mission path
            self.deaths += 1
            self._notify()
            if self.deaths > RESTARTS:
                self.log.error(
                    "planner process died (exit code %s) %d times: the planner stays off",
                    child.exitcode,
                    self.deaths,
                )
                return
            self.log.error("planner process died (exit code %s): restarting", child.exitcode)

    def _serve(self, conn: Connection, child: multiprocessing.process.BaseProcess) -> None:
        """Until the stop or the child's end: the newest scan to the child, its reply
        back (one request at a time, so the child never queues stale scans)."""
        hello = self._receive(conn, child)
        if hello is None:
            return
        if hello[0] != "ready":
            self.log.error("planner: the speed table failed; the planner stays off\n%s", hello[1])
            self._stop.set()
            return
        self._child_ready = True
        self.log.info("planner process %s ready: r_S %.2f-%.2f m", child.pid, *hello[1])
        self._notify()
        sent: Path | None = None
        while not self._stop.is_set():
            woken = self._wake.wait(self.period)  # the period: a dead idle child is noticed
            if self._stop.is_set() or not child.is_alive():
                return
            if not woken:
                continue
            self._wake.clear()
            scan, self._pending = self._pending, None
            mission = self.mission
            if scan is None or mission is None:
                continue
            reset, self._reset = self._reset, False
            started = time.monotonic()
            try:
                conn.send((mission if mission is not sent else None, reset, scan))
            except OSError:
                return
            sent = mission
            reply = self._receive(conn, child)
            if reply is None:
                return
            if reply[0] == "snap":
                self._accept(reply[1], mission)
            else:
                self._fault("planner fault (process)", str(reply[1]))
            self._stop.wait(max(self.period - (time.monotonic() - started), 0.0))

    def _receive(
        self, conn: Connection, child: multiprocessing.process.BaseProcess
    ) -> tuple[str, Any] | None:
        """The child's next message; None at the stop or the child's end."""
        while not self._stop.is_set():
            ready = wait_ready([conn, child.sentinel], timeout=self.period)
            if conn in ready:
                try:
                    data = conn.recv_bytes()
                except (EOFError, OSError):
                    return None
                t0 = time.perf_counter()
                msg: tuple[str, Any] = pickle.loads(data)
                self.transfers = [*self.transfers[-199:], (len(data), time.perf_counter() - t0)]
                return msg
            if ready:  # the sentinel alone: the child ended
                return None
        return None

    def _end_child(self, conn: Connection, child: multiprocessing.process.BaseProcess) -> None:
        if child.is_alive():
            with contextlib.suppress(OSError):
                conn.send(None)
            child.join(CHILD_JOIN_S)
        if child.is_alive():  # it ignores SIGTERM (the service owns it): SIGKILL
            child.kill()
            child.join()
        conn.close()
        self.log.info("planner process %s ended (exit code %s)", child.pid, child.exitcode)


def governed_params(params: GuidanceParams, u: float, r_s: float) -> GuidanceParams:
    """The step's parameters at the governed speed ``u`` and its r_S (the SMZ engages
    and avoids with the r_S of the speed it drives at)."""
    return replace(params, r_s_m=r_s, limits=replace(params.limits, cruise_speed_m_s=u))
