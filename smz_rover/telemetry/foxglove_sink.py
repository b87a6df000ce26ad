"""MCAP recording and a live Foxglove WebSocket server of the service's telemetry.

``FoxgloveSink`` is a telemetry sink for the service (the ``Telemetry`` protocol of
service/daemon.py), like the zenoh publisher and beside it: every tick hands it a
reference to the state dict, which goes into a bounded queue. A worker thread builds
the telemetry reports (the publisher's own builders), maps them to Foxglove messages
(telemetry/foxglove_map.py) and logs them with the Foxglove SDK to an MCAP file
(``record.mcap``, rotated by size) and/or its WebSocket server (``telemetry.foxglove``).
Nothing of it runs on the tick: a full queue drops the newest sample and counts it.

``RoverView`` turns one rover's reports into messages and keeps what needs a history
(the trail, the latest ranges for the clearance, the path for late joiners); the
dashboard's zenoh bridge (telemetry/foxglove_bridge.py) uses it too.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import foxglove
from foxglove import channels as fox_channels
from foxglove.mcap import MCAPWriteOptions

from smz_rover.mavlink.tlog import rotate
from smz_rover.telemetry import foxglove_map as fmap
from smz_rover.telemetry import keys
from smz_rover.telemetry.publisher import (
    PointsNE,
    map_due,
    map_report,
    plan_report,
    ranges_report,
    state_report,
)

if TYPE_CHECKING:
    from smz_rover.service.planning import Snapshot

QUEUE_SIZE = 4096  # samples waiting for the worker (minutes of a stalled disk at 20 Hz)
TRAIL_POSES = 500
TRAIL_SPACING_M = 0.2
TRAIL_EVERY_S = 1.0
RESEND_EVERY_S = 5.0  # the path, plan, map and a static world again, for late live subscribers
_WAKE_EVERY_S = 0.05

WorldGeometry = tuple[Any, Any, Any, Any]  # sim.world.World.geometry_at: seg a, seg b, c, r

_STATE_SCHEMA = {
    "type": "object",
    "properties": {name: {} for name in (*keys.STATE_FIELDS, "seq")},
}
_PLOT_SCHEMA = {
    "type": "object",
    "properties": {
        name: {"type": ["number", "null"]}
        for name in fmap.plot_numbers({}, None)  # the same names, from the same function
    },
}
JSON_SCHEMAS = {
    "telemetry/state": ("smz.State", _STATE_SCHEMA),
    "telemetry/plot": ("smz.Plot", _PLOT_SCHEMA),
}


class FoxgloveOut:
    """Channels on one Foxglove context, created on first use per topic."""

    def __init__(self) -> None:
        self.context = foxglove.Context()
        self._channels: dict[str, Any] = {}

    def log(self, topics: fmap.Topics, log_time_ns: int) -> None:
        for name, message in topics:
            channel = self._channels.get(name)
            if channel is None:
                channel = self._channels[name] = self._channel(name, message)
            channel.log(message, log_time=log_time_ns)

    def _channel(self, name: str, message: Any) -> Any:
        if isinstance(message, dict):
            leaf = name.split("/", 2)[-1]
            schema_name, schema = JSON_SCHEMAS.get(leaf, ("smz.Json", {"type": "object"}))
            return foxglove.Channel(
                name,
                schema=foxglove.Schema(
                    name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode()
                ),
                message_encoding="json",
                context=self.context,
            )
        cls = getattr(fox_channels, f"{type(message).__name__}Channel")
        return cls(name, context=self.context)


class RoverView:
    """One rover's reports -> Foxglove messages, with the history some of them need."""

    def __init__(self, vehicle_id: str) -> None:
        self.vehicle_id = vehicle_id
        self.trail: collections.deque[tuple[float, float, float]] = collections.deque(
            maxlen=TRAIL_POSES
        )
        self.ranges: dict[str, Any] | None = None
        self.path: dict[str, Any] | None = None
        self.plan: dict[str, Any] | None = None
        self.planner_map: dict[str, Any] | None = None
        self.stamp = -math.inf  # of the latest state
        self._trail_at = -math.inf
        self._path_at = self._plan_at = self._map_at = -math.inf  # when each was logged

    def on_state(self, state: dict[str, Any]) -> fmap.Topics:
        out = fmap.state_messages(self.vehicle_id, state, self.ranges)
        stamp = fmap.state_stamp(state)
        self.stamp = max(self.stamp, stamp)
        if fmap.has_pose(state):
            pose = (float(state["north"]), float(state["east"]), float(state["heading_deg"]))
            last = self.trail[-1] if self.trail else None
            if last is None or math.dist(last[:2], pose[:2]) >= TRAIL_SPACING_M:
                self.trail.append(pose)
        if stamp - self._trail_at >= TRAIL_EVERY_S and self.trail:
            self._trail_at = stamp
            out += fmap.trail_message(self.vehicle_id, stamp, list(self.trail))
        if self.path is not None and stamp - self._path_at >= RESEND_EVERY_S:
            out += self._path_now()
        out += self._planner_now(RESEND_EVERY_S)
        return out

    def on_ranges(self, ranges: dict[str, Any], state: dict[str, Any]) -> fmap.Topics:
        self.ranges = ranges
        return fmap.ranges_message(self.vehicle_id, state, ranges)

    def on_path(self, path: dict[str, Any]) -> fmap.Topics:
        self.path = path
        return self._path_now()

    def _path_now(self) -> fmap.Topics:
        assert self.path is not None
        stamp = self.stamp if math.isfinite(self.stamp) else 0.0
        self._path_at = stamp
        return fmap.path_message(self.vehicle_id, self.path, stamp)

    def _planner_now(self, older_than_s: float) -> fmap.Topics:
        """The latest plan and map again, each when last logged ``older_than_s`` ago or
        more (while the rover plans they come every second anyway)."""
        out: fmap.Topics = []
        stamp = self.stamp if math.isfinite(self.stamp) else 0.0
        if self.plan is not None and stamp - self._plan_at >= older_than_s:
            self._plan_at = stamp
            out += fmap.plan_message(self.vehicle_id, self.plan, stamp)
        if self.planner_map is not None and stamp - self._map_at >= older_than_s:
            self._map_at = stamp
            out += fmap.map_message(self.vehicle_id, self.planner_map, stamp)
        return out

    def on_plan(self, plan: dict[str, Any]) -> fmap.Topics:
        self.plan = plan
        self._plan_at = stamp = self.log_stamp()
        return fmap.plan_message(self.vehicle_id, plan, stamp)

    def on_map(self, planner_map: dict[str, Any]) -> fmap.Topics:
        self.planner_map = planner_map
        self._map_at = stamp = self.log_stamp()
        return fmap.map_message(self.vehicle_id, planner_map, stamp)

    def on_event(self, event: dict[str, Any]) -> fmap.Topics:
        return fmap.event_message(self.vehicle_id, event, self.log_stamp(event))

    def log_stamp(self, event: dict[str, Any] | None = None) -> float:
        """The rover's time now: its latest state's stamp (an event's wall time before)."""
        if math.isfinite(self.stamp):
            return self.stamp
        wall = (event or {}).get("wall_time")
        return float(wall) if isinstance(wall, int | float) else 0.0

    def replay(self) -> fmap.Topics:
        """What a new file must start with: the path, the latest plan and map (the trail
        comes within 1 s)."""
        out = self._path_now() if self.path is not None else []
        return out + self._planner_now(0.0)


class FoxgloveSink:
    """The service's telemetry in Foxglove's schemas: MCAP and/or a live server."""

    def __init__(
        self,
        vehicle_id: str,
        *,
        mcap_path: str | None = None,
        max_bytes: int = 64 * 1024 * 1024,
        keep: int = 10,
        live: tuple[str, int] | None = None,
        logger: logging.Logger | None = None,
        queue_size: int = QUEUE_SIZE,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.mcap_path = mcap_path
        self.max_bytes = max_bytes
        self.keep = keep
        self.live = live
        self.log = logger or logging.getLogger("smz_rover.foxglove")
        self.stats: collections.Counter[str] = collections.Counter()
        self.live_port: int | None = None
        self._out = FoxgloveOut()
        self._view = RoverView(vehicle_id)
        self._queue: collections.deque[tuple[str, Any, Any]] = collections.deque()
        self._limit = queue_size
        self._ranges: PointsNE | None = None
        self._event_seq = 0
        self._last_state: dict[str, Any] | None = None
        self._world: tuple[bool, WorldGeometry] | None = None  # (moving, geometry)
        self._world_at = -math.inf
        self._plan: Snapshot | None = None
        self._map_at = -math.inf  # made_at of the last map logged
        self._writer: Any = None
        self._server: Any = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False

    # -- the service's side (cheap, the event loop's thread) ----------------------------

    def _put(self, kind: str, a: Any, b: Any = None) -> None:
        if len(self._queue) >= self._limit:
            self.stats["dropped"] += 1
            return
        self._queue.append((kind, a, b))

    def offer_state(self, state: dict[str, Any]) -> None:
        self._last_state = state
        self._put("state", state, self._ranges)

    def offer_ranges(self, points_ne: PointsNE) -> None:
        self._ranges = points_ne

    def offer_plan(self, snapshot: Snapshot | None) -> None:
        """The planner's latest snapshot (every tick, a reference): a new one is queued."""
        if snapshot is not self._plan:
            self._plan = snapshot
            self._put("plan", snapshot)

    def publish_path(self, polyline_ne: Sequence[tuple[float, float]], closed: bool) -> None:
        path = {"closed": bool(closed), "points_ne": [[float(n), float(e)] for n, e in polyline_ne]}
        self._put("path", path)
        self._wake.set()

    def event(self, kind: str, text: str, **fields: Any) -> None:
        self._event_seq += 1
        state = self._last_state
        message = {
            **fields,
            "seq": self._event_seq,
            "t": state.get("t") if state is not None else None,
            "wall_time": time.time(),
            "kind": kind,
            "text": text,
        }
        self._put("event", message)
        self._wake.set()

    def offer_world(self, t: float, geometry: WorldGeometry, moving: bool) -> None:
        """The simulator's world at service time ``t`` (scenario runs): a static world is
        logged once (and again every 5 s), a moving one with every state."""
        if self._world is None or moving:
            self._world = (moving, geometry)
            self._put("world", t, geometry)

    def set_status_provider(self, fn: Callable[[], dict[str, Any]]) -> None:
        pass  # no status queryable here: that is zenoh's

    def neighbours(self) -> list[dict[str, Any]]:
        return []  # the fleet's states come over zenoh only

    def fleet_counters(self) -> dict[str, int]:
        return {}

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> bool:
        """Open the MCAP file and/or the server; False (logged) if neither opened."""
        if self._closed:
            return False
        if self._thread is not None:
            return True
        ok = False
        if self.mcap_path is not None:
            ok = self._open_mcap(rotate_old=True) or ok
        if self.live is not None:
            host, port = self.live
            try:
                self._server = foxglove.start_server(
                    name=f"smz-rover {self.vehicle_id}",
                    host=host,
                    port=port,
                    context=self._out.context,
                )
            except Exception as exc:  # the SDK raises RuntimeError for a taken port
                self.log.error("foxglove: live server on %s:%d did not start (%s)", host, port, exc)
            else:
                self.live_port = int(self._server.port)
                self.log.info("foxglove: live at ws://%s:%d", host, self.live_port)
                ok = True
        if ok:
            self._thread = threading.Thread(target=self._run, name="smz-foxglove", daemon=True)
            self._thread.start()
        return ok

    def close(self) -> None:
        """Log what is queued, finish the MCAP file, stop the server; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        self._close_mcap()
        if self._server is not None:
            self._server.stop()
            self._server = None

    def _open_mcap(self, *, rotate_old: bool) -> bool:
        assert self.mcap_path is not None
        try:
            os.makedirs(os.path.dirname(self.mcap_path) or ".", exist_ok=True)
            if rotate_old and os.path.exists(self.mcap_path):
                rotate(self.mcap_path, self.keep)  # never overwrite the last run's file
            # Chunks well under the rotation size, so that rotating is by size.
            chunk = max(16 * 1024, min(1024 * 1024, self.max_bytes // 8))
            self._writer = foxglove.open_mcap(
                self.mcap_path,
                context=self._out.context,
                writer_options=MCAPWriteOptions(chunk_size=chunk),
            )
        except Exception as exc:  # OSError, or the SDK's own error for a bad path
            self.stats["errors"] += 1
            self.log.error("mcap: cannot open %s (%s); not recording", self.mcap_path, exc)
            self._writer = None
            return False
        self.log.info("mcap: recording to %s", self.mcap_path)
        return True

    def _close_mcap(self) -> None:
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.close()
            except Exception as exc:
                self.log.warning("mcap: closing %s failed (%s)", self.mcap_path, exc)

    # -- the worker thread ----------------------------------------------------------------------

    def _run(self) -> None:
        while True:
            self._wake.wait(_WAKE_EVERY_S)
            self._wake.clear()
            stopping = self._stop.is_set()
            try:
                self._drain()
                self._maybe_rotate()
            except Exception:  # a bug here must not end the service; counted, logged once
                self.stats["errors"] += 1
                if self.stats["errors"] == 1:
                    self.log.exception("foxglove: logging failed")
            if stopping:
                return

    def _drain(self) -> None:
        view = self._view
        sent_ranges: object = None
        while self._queue:
            try:
                kind, a, b = self._queue.popleft()
            except IndexError:
                return
            if kind == "state":
                state = state_report(a)
                topics: fmap.Topics = []
                if b is not None and b is not sent_ranges:
                    sent_ranges = b
                    topics += view.on_ranges(ranges_report(b, a), state)
                topics += view.on_state(state)
                world = self._world
                if (
                    world is not None
                    and not world[0]
                    and view.stamp - self._world_at >= RESEND_EVERY_S
                ):
                    topics += self._world_now(view.stamp, world[1])
                self._out.log(topics, fmap.stamp_ns(view.stamp))
            elif kind == "path":
                self._out.log(view.on_path(a), fmap.stamp_ns(view.log_stamp()))
            elif kind == "event":
                self._out.log(view.on_event(a), fmap.stamp_ns(view.log_stamp(a)))
            elif kind == "plan":
                self._out.log(self._plan_topics(a), fmap.stamp_ns(view.log_stamp()))
            else:  # world
                stamp = view.stamp if math.isfinite(view.stamp) else float(a)
                self._out.log(self._world_now(stamp, b), fmap.stamp_ns(stamp))
            self.stats["messages"] += 1

    def _plan_topics(self, snap: Snapshot | None) -> fmap.Topics:
        """The route, and the map when due (as the zenoh publisher puts them)."""
        view = self._view
        topics = view.on_plan(plan_report(snap, view.stamp))
        if snap is not None and map_due(snap.made_at, self._map_at):
            self._map_at = snap.made_at
            topics += view.on_map(map_report(snap))
        return topics

    def _world_now(self, stamp: float, geometry: WorldGeometry) -> fmap.Topics:
        self._world_at = stamp
        return fmap.world_message(stamp, *geometry)

    def _maybe_rotate(self) -> None:
        if self._writer is None or self.mcap_path is None:
            return
        try:
            size = os.path.getsize(self.mcap_path)
        except OSError:
            return
        if size < self.max_bytes:
            return
        self._close_mcap()
        rotate(self.mcap_path, self.keep)
        self.stats["rotations"] += 1
        if self._open_mcap(rotate_old=False):
            # Each file stands alone: it starts with the path and the world again.
            stamp = self._view.log_stamp()
            topics = self._view.replay()
            if self._world is not None:
                topics += self._world_now(stamp, self._world[1])
            self._out.log(topics, fmap.stamp_ns(stamp))
