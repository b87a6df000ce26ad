"""Telemetry over zenoh, off the guidance loop's critical path.

The guidance tick only stores references (``offer_state``, ``offer_ranges``) or
appends to a bounded deque (``event``). The state is sampled at ``telemetry.rate_hz``
in *service time* (the simulator's clock in lockstep, so a fleet run faster than
real time still publishes at the rate its rovers expect); one worker thread encodes
JSON and calls zenoh (whose Python API is synchronous), so a slow or absent network
never reaches the tick.

With ``fleet.enabled`` the same session subscribes to the other rovers' states;
``neighbours()`` hands the service the latest valid one of each (docs/fleet.md).
"""

from __future__ import annotations

import collections
import functools
import json
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from smz_rover import __version__
from smz_rover.config import FleetConfig, TelemetryConfig
from smz_rover.telemetry import keys

if TYPE_CHECKING:
    from smz_rover.service.planning import Snapshot

PointsNE = Sequence[tuple[float, float]] | Sequence[Sequence[float]] | npt.NDArray[np.float64]

PATH_RESEND_S = 5.0  # late joiners get the path within this, queryable aside
HEALTH_CHECK_S = 1.0
_ERROR_LOG_EVERY = 1000
_DUE_MAX = 4096  # samples held by an injected delay (10 s at 50 Hz, with room)
_NEIGHBOUR_FIELDS = ("stamp", "north", "east", "footprint_m")
MAP_PERIOD_S = 1.0  # the planner's map at most this often (service time)
_MAP_EARLY_S = 0.05  # a map due within this counts as due (plans come on ticks)
PROFILE_POINTS_MAX = 64  # samples of the governed speed along a published route
_NEIGHBOURS_MAX = 256  # rovers remembered; a fleet is far smaller
# What fleet_stats counts (docs/telemetry.md): every one is in fleet_counters().
FLEET_COUNTERS = ("received", "bad", "not_own", "out_of_order", "forgotten")


class TelemetryPublisher:
    def __init__(
        self,
        cfg: TelemetryConfig,
        vehicle_id: str,
        *,
        fleet: FleetConfig | None = None,
        logger: logging.Logger | None = None,
    ) -> None:
        self.cfg = cfg
        self.vehicle_id = vehicle_id
        self.fleet = fleet if fleet is not None and fleet.enabled else None
        self.log = logger or logging.getLogger("smz_rover.telemetry")
        self.stats: dict[str, int] = {"published": 0, "dropped": 0, "errors": 0, "queries": 0}
        self._state: dict[str, Any] | None = None
        self._ranges: PointsNE | None = None
        # Samples due for publication (service time), oldest first: (release_t, state,
        # ranges). Without an injected delay a sample is released when it is taken.
        self._due: collections.deque[tuple[float, dict[str, Any], PointsNE | None]] = (
            collections.deque(maxlen=_DUE_MAX)
        )
        self._next_sample_t = -math.inf
        # The stamp of the newest state released for publication (service time), for a
        # runner that waits until it has reached the others (scenario/fleet.py).
        self.released_stamp = -math.inf
        self._releases: collections.deque[tuple[float, float]] = collections.deque(maxlen=_DUE_MAX)
        self._neighbours: dict[str, dict[str, Any]] = {}
        self.fleet_stats: collections.Counter[str] = collections.Counter()
        self._path: dict[str, Any] | None = None
        self._path_dirty = False
        self._path_rev = 0
        self._events: collections.deque[dict[str, Any]] = collections.deque(maxlen=cfg.queue_size)
        self._event_seq = 0
        self._state_seq = 0
        self._status_provider: Callable[[], dict[str, Any]] | None = None
        # The planner's latest snapshot (the tick's reference) and the last one sent.
        self._plan: Snapshot | None = None
        self._plan_offered = False
        self._plan_sent: Snapshot | None = None
        self._map_at = -math.inf  # made_at of the last map put
        # The last plan and map messages put, which the planner's queryables answer
        # with (a late joiner's); under the lock, no reply is handed to zenoh with a
        # message older than one already put.
        self._planner_sent: dict[str, dict[str, Any]] = {}
        self._planner_lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._session: Any = None
        self._publishers: dict[str, Any] = {}
        self._declared: list[Any] = []
        self._peers = 0
        self._started_at = time.monotonic()
        self._closed = False

    def key(self, leaf: str) -> str:
        return keys.vehicle_key(self.vehicle_id, leaf)

    # ---- lifecycle -------------------------------------------------------------

    def start(self) -> bool:
        """Open zenoh and start the worker; False (logged) if zenoh is unavailable."""
        if self._closed:
            return False
        if self._thread is not None:
            return True
        try:
            import zenoh

            from smz_rover.telemetry.zconfig import zenoh_config

            # Opening is quick: a client with no router fails at once, a peer
            # keeps trying to connect in the background.
            session = zenoh.open(zenoh_config(self.cfg))
        except Exception as exc:  # zenoh raises ZError, a bad file OSError/ValueError
            self.log.error("telemetry: zenoh did not start (%s); guidance carries on", exc)
            return False
        self._session = session
        try:
            json_enc = zenoh.Encoding.APPLICATION_JSON
            for leaf in (keys.STATE, keys.RANGES, keys.PATH, keys.EVENTS):
                self._publishers[leaf] = session.declare_publisher(
                    self.key(leaf), encoding=json_enc
                )
            self._declared.append(session.liveliness().declare_token(self.key(keys.ALIVE)))
            self._declared.append(session.declare_queryable(self.key(keys.STATUS), self._on_status))
            self._declared.append(session.declare_queryable(self.key(keys.PATH), self._on_path))
            if self.fleet is not None:
                self._declared.append(
                    session.declare_subscriber(keys.FLEET_STATE_KEY, self._on_neighbour)
                )
        except Exception as exc:
            self.log.error("telemetry: zenoh declarations failed (%s); guidance carries on", exc)
            self._teardown()
            return False
        self._thread = threading.Thread(target=self._run, name="smz-telemetry", daemon=True)
        self._thread.start()
        self.log.info(
            "telemetry: zenoh %s session %s, publishing smz/%s/** at %g Hz",
            self.cfg.mode,
            session.zid(),
            self.vehicle_id,
            self.cfg.rate_hz,
        )
        return True

    def close(self) -> None:
        """Flush queued events, undeclare everything, close the session; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._teardown()

    def _teardown(self) -> None:
        for entity in [*self._declared, *self._publishers.values()]:
            try:
                entity.undeclare()
            except Exception as exc:
                self.log.debug("telemetry: undeclare failed: %s", exc)
        self._declared.clear()
        self._publishers.clear()
        if self._session is not None:
            try:
                self._session.close()
            except Exception as exc:
                self.log.debug("telemetry: session close failed: %s", exc)
            self._session = None

    # ---- called by the service (cheap, any thread) -------------------------------

    def offer_state(self, state: dict[str, Any]) -> None:
        """Every tick: a reference swap (hand over a fresh dict each time), and at
        ``rate_hz`` of the state's own ``t`` a sample queued for the worker."""
        self._state = state
        t = state.get("t")
        if not isinstance(t, int | float) or not math.isfinite(t):
            return
        period = 1.0 / self.cfg.rate_hz
        if t >= self._next_sample_t - 0.25 * period:
            # Samples keep to a grid of ``period`` in service time, so the rate is
            # rate_hz even when it does not divide the tick rate (7 Hz on 20 Hz ticks:
            # gaps of 3 and 2 ticks, not always 3); a tick's jitter must not skip a
            # sample, so a quarter period early counts. Behind the grid by more than a
            # period (the first state, a stall): start it again from this state.
            self._next_sample_t += period
            if self._next_sample_t < t:
                self._next_sample_t = t + period
            release_t = t + self.cfg.inject_delay_s
            self._due.append((release_t, state, self._ranges))
            self._releases.append((release_t, float(state.get("stamp", t))))
        while self._releases and self._releases[0][0] <= t:
            self.released_stamp = self._releases.popleft()[1]
        if self._due and self._due[0][0] <= t:
            self._wake.set()

    def offer_ranges(self, points_ne: PointsNE) -> None:
        self._ranges = points_ne

    def offer_plan(self, snapshot: Snapshot | None) -> None:
        """Every tick with the planner on: its latest snapshot (a reference); a new one
        wakes the worker, which publishes the route and, at most every MAP_PERIOD_S of
        service time, the map (one message per plan: at most the re-planning rate)."""
        if snapshot is not self._plan or not self._plan_offered:
            self._plan, self._plan_offered = snapshot, True
            self._wake.set()

    def publish_path(self, polyline_ne: Sequence[tuple[float, float]], closed: bool) -> None:
        self._path_rev += 1
        self._path = {
            "rev": self._path_rev,
            "closed": bool(closed),
            "points_ne": [[float(n), float(e)] for n, e in polyline_ne],
        }
        self._path_dirty = True
        self._wake.set()

    def event(self, kind: str, text: str, **fields: Any) -> None:
        state = self._state
        self._event_seq += 1
        message = {
            **fields,
            "seq": self._event_seq,
            "t": state.get("t") if state is not None else None,
            "wall_time": time.time(),
            "kind": kind,
            "text": text,
        }
        if len(self._events) == self._events.maxlen:
            self.stats["dropped"] += 1  # the deque drops the oldest itself
        self._events.append(message)
        self._wake.set()

    def set_status_provider(self, fn: Callable[[], dict[str, Any]]) -> None:
        self._status_provider = fn

    def neighbours(self) -> list[dict[str, Any]]:
        """The latest valid state of every other rover heard from (any thread)."""
        return list(self._neighbours.values())

    def fleet_counters(self) -> dict[str, int]:
        """The fleet channel's counters, every one (0 if it never happened); safe from
        any thread (zenoh's increment them: no iteration over the live Counter)."""
        return {name: self.fleet_stats[name] for name in FLEET_COUNTERS}

    def _on_neighbour(self, sample: Any) -> None:
        """zenoh's thread: keep another rover's state if it is one we can use."""
        key = str(sample.key_expr).split("/")
        vehicle_id = key[1] if len(key) == 4 else None
        if vehicle_id == self.vehicle_id:
            return
        try:
            message = json.loads(sample.payload.to_bytes())
        except (ValueError, UnicodeDecodeError, AttributeError):
            message = None
        if vehicle_id is None or not _neighbour_ok(message):
            self.fleet_stats["bad"] += 1
            return
        assert isinstance(message, dict)
        if message.get("vehicle_id") != vehicle_id:
            # Published under another rover's key (or by a rover that does not say who
            # it is): a ghost of that rover, whatever the router let through.
            self.fleet_stats["not_own"] += 1
            return
        self.fleet_stats["received"] += 1
        old = self._neighbours.get(vehicle_id)
        if old is not None and old["stamp"] > message["stamp"]:
            self.fleet_stats["out_of_order"] += 1  # zenoh keeps order; a restarted rover may not
        self._neighbours[vehicle_id] = message
        if len(self._neighbours) > _NEIGHBOURS_MAX:
            # Many ids (a misbehaving publisher): forget the stalest, keep memory bounded.
            stalest = min(self._neighbours, key=lambda k: self._neighbours[k]["stamp"])
            del self._neighbours[stalest]
            self.fleet_stats["forgotten"] += 1

    # ---- worker thread -------------------------------------------------------------

    def _run(self) -> None:
        now = time.monotonic()
        next_path, next_health = now + PATH_RESEND_S, now
        while True:
            self._wake.wait(max(0.0, min(next_path, next_health) - time.monotonic()))
            self._wake.clear()
            self._drain_events()
            if self._stop.is_set():
                return
            now = time.monotonic()
            if self._path_dirty or (now >= next_path and self._path is not None):
                self._path_dirty = False
                self._put(keys.PATH, self._path)
                next_path = now + PATH_RESEND_S
            self._publish_due()
            self._publish_plan()
            if now >= next_health:
                next_health = now + HEALTH_CHECK_S
                self._check_health()

    def _publish_due(self) -> None:
        """Publish the samples whose release time has come (service time)."""
        latest = self._state
        t_now = latest.get("t") if latest is not None else None
        if not isinstance(t_now, int | float):
            return
        sent_ranges: object = None
        while self._due and self._due[0][0] <= t_now:
            try:
                _, state, ranges = self._due.popleft()
            except IndexError:
                return
            self._put(keys.STATE, self._state_message(state))
            if ranges is not None and ranges is not sent_ranges:
                sent_ranges = ranges
                self._put(keys.RANGES, self._ranges_message(ranges, state))

    def _publish_plan(self) -> None:
        """The planner's newest snapshot, if not sent yet (none: an empty route)."""
        snap = self._plan
        if not self._plan_offered or (snap is self._plan_sent and keys.PLAN in self._publishers):
            return
        self._plan_sent = snap
        if keys.PLAN not in self._publishers:  # declared only once the planner plans
            try:
                for leaf in (keys.PLAN, keys.MAP):
                    self._publishers[leaf] = self._session.declare_publisher(
                        self.key(leaf), encoding=_json_encoding()
                    )
                    self._declared.append(
                        self._session.declare_queryable(
                            self.key(leaf), functools.partial(self._on_planner, leaf=leaf)
                        )
                    )
            except Exception as exc:
                self.stats["errors"] += 1
                self.log.warning("telemetry: declaring the planner's keys failed: %s", exc)
                return
        state = self._state
        self._put_latest(
            keys.PLAN, plan_report(snap, state.get("t") if state is not None else None)
        )
        if snap is not None and map_due(snap.made_at, self._map_at):
            self._map_at = snap.made_at
            self._put_latest(keys.MAP, map_report(snap))

    def _put_latest(self, leaf: str, message: dict[str, Any]) -> None:
        with self._planner_lock:
            self._planner_sent[leaf] = message
            self._put(leaf, message)

    def _drain_events(self) -> None:
        while self._events:
            try:
                message = self._events.popleft()
            except IndexError:
                return
            self._put(keys.EVENTS, message)

    def _state_message(self, state: dict[str, Any]) -> dict[str, Any]:
        self._state_seq += 1
        message = state_report(state)
        message["seq"] = self._state_seq
        message["vehicle_id"] = self.vehicle_id  # receivers check it against the key
        return message

    @staticmethod
    def _ranges_message(ranges: PointsNE, state: dict[str, Any] | None) -> dict[str, Any]:
        return ranges_report(ranges, state)

    def _put(self, leaf: str, message: Any) -> None:
        try:
            self._publishers[leaf].put(keys.dumps(message))
        except Exception as exc:
            self.stats["errors"] += 1
            if self.stats["errors"] % _ERROR_LOG_EVERY == 1:
                self.log.warning(
                    "telemetry: put %s failed (%s); %d errors so far",
                    leaf,
                    exc,
                    self.stats["errors"],
                )
        else:
            self.stats["published"] += 1

    def _check_health(self) -> None:
        """Log when the zenoh network goes away or comes back; guidance ignores it."""
        try:
            info = self._session.info
            peers = len(info.routers_zid()) + len(info.peers_zid())
        except Exception:
            return
        if peers and not self._peers:
            self.log.info("telemetry: zenoh connected (%d router(s)/peer(s))", peers)
        elif self._peers and not peers:
            self.log.warning(
                "telemetry: zenoh lost its router/peers; publishing into the void until "
                "it reconnects (guidance unaffected)"
            )
        self._peers = peers

    # ---- queryables (zenoh's threads) ------------------------------------------------

    def status(self) -> dict[str, Any]:
        cfg = self.cfg
        service: dict[str, Any] = {}
        if self._status_provider is not None:
            try:
                service = self._status_provider()
            except Exception as exc:
                service = {"error": f"status provider failed: {exc}"}
        session = self._session
        return {
            "schema": keys.SCHEMA_VERSION,
            "vehicle_id": self.vehicle_id,
            "version": __version__,
            "uptime_s": round(time.monotonic() - self._started_at, 3),
            "telemetry": {
                "rate_hz": cfg.rate_hz,
                "mode": cfg.mode,
                "connect": list(cfg.connect),
                "listen": list(cfg.listen),
                "scouting": cfg.scouting,
                "config_file": cfg.config_file,
                "queue_size": cfg.queue_size,
                "inject_delay_s": cfg.inject_delay_s,
                "tls": cfg.tls is not None,
                "access_control": cfg.access_control is not None,
            },
            "zenoh": {
                "zid": str(session.zid()) if session is not None else None,
                "peers": self._peers,
            },
            "counters": dict(self.stats),
            "fleet": None
            if self.fleet is None
            else {
                "range_m": self.fleet.range_m,
                "max_age_s": self.fleet.max_age_s,
                "heard": sorted(self._neighbours),
                "counters": dict(self.fleet_stats),
            },
            "path": self._path,
            "service": service,
        }

    def _on_status(self, query: Any) -> None:
        self._reply(query, keys.STATUS, self.status())

    def _on_path(self, query: Any) -> None:
        if self._path is not None:
            self._reply(query, keys.PATH, self._path)

    def _on_planner(self, query: Any, leaf: str) -> None:
        """The last plan or map message put, for a subscriber that came after it."""
        with self._planner_lock:
            message = self._planner_sent.get(leaf)
            if message is not None:
                self._reply(query, leaf, message)

    def _reply(self, query: Any, leaf: str, message: dict[str, Any]) -> None:
        import zenoh

        self.stats["queries"] += 1
        try:
            query.reply(
                self.key(leaf), keys.dumps(message), encoding=zenoh.Encoding.APPLICATION_JSON
            )
        except Exception as exc:
            self.stats["errors"] += 1
            self.log.warning("telemetry: reply to %s failed: %s", query, exc)


def state_report(state: dict[str, Any]) -> dict[str, Any]:
    """The state message of docs/telemetry.md (without ``seq``) from the service's dict;
    the Foxglove recorder (telemetry/foxglove_sink.py) builds on the same report."""
    return {k: state.get(k) for k in keys.STATE_FIELDS}


def ranges_report(ranges: PointsNE, state: dict[str, Any] | None) -> dict[str, Any]:
    """The ranges message of docs/telemetry.md: finite world points, to the millimetre."""
    pts = np.asarray(ranges, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    return {
        "t": state.get("t") if state is not None else None,
        "points_ne": np.round(pts, 3).tolist(),  # mm is plenty and halves the JSON
    }


def plan_report(snap: Snapshot | None, t: float | None = None) -> dict[str, Any]:
    """The plan message of docs/telemetry.md: the route, its status and its governed
    speed (at most PROFILE_POINTS_MAX samples); no snapshot: an empty route at ``t``."""
    if snap is None:
        return {"t": t, "status": "none", "final": False, "waypoints_ne": [], "s_m": [],
                "speed_m_s": [], "search_ms": None}  # fmt: skip
    n = snap.s_m.size
    pick = np.unique(np.linspace(0, n - 1, min(n, PROFILE_POINTS_MAX)).round().astype(int))
    return {
        "t": snap.made_at,
        "status": snap.status,
        "final": snap.final,
        "waypoints_ne": np.round(np.asarray(snap.waypoints_ne).reshape(-1, 2), 3).tolist(),
        "s_m": np.round(snap.s_m[pick], 2).tolist() if n else [],
        "speed_m_s": np.round(snap.speed_m_s[pick], 3).tolist() if n else [],
        "search_ms": round(snap.search_s * 1e3, 2),
    }


def map_due(made_at: float, last_map_at: float) -> bool:
    """A plan made at ``made_at`` carries the map: MAP_PERIOD_S after the last one (a
    plan comes on a tick: one due within _MAP_EARLY_S counts)."""
    return made_at >= last_map_at + MAP_PERIOD_S - _MAP_EARLY_S


def map_report(snap: Snapshot) -> dict[str, Any]:
    """The map message of docs/telemetry.md: the occupied cells' centres and size."""
    return {
        "t": snap.made_at,
        "cell_m": snap.occupied_cell_m,
        "cells_ne": np.round(snap.occupied_ne, 3).tolist(),
    }


def _json_encoding() -> Any:
    import zenoh

    return zenoh.Encoding.APPLICATION_JSON


def _neighbour_ok(message: object) -> bool:
    """A state another rover may be avoided by: finite numbers where they matter."""
    if not isinstance(message, dict):
        return False
    try:
        return _neighbour_fields_ok(message)
    except OverflowError:  # review fix: a JSON integer too big for a float (10**400)
        return False


def _neighbour_fields_ok(message: dict[str, Any]) -> bool:
    for name in _NEIGHBOUR_FIELDS:
        v = message.get(name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            return False
    if message["footprint_m"] < 0.0:
        return False
    for name in ("v_ne", "origin"):
        v = message.get(name)
        if v is None:
            continue
        if not (isinstance(v, list) and len(v) == 2):
            return False
        if not all(isinstance(c, int | float) and math.isfinite(c) for c in v):
            return False
    return True
