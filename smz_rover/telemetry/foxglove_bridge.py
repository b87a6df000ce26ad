"""A fleet in one Foxglove: the zenoh key space ``smz/**`` into one WebSocket server.

``smz-rover dashboard --foxglove HOST:PORT`` runs this beside the web page: it
subscribes to every rover's state, ranges, path, plan, map and events and republishes
them with the same mapping as a rover's own recording (telemetry/foxglove_sink.RoverView),
each rover in its own frame and topics. What a rover put before the bridge started (its
path, plan and map) it asks the rovers' queryables for, on start and whenever a rover
appears, as the web page does. Needs foxglove-sdk (and the dashboard's zenoh session).
"""

from __future__ import annotations

import json
import logging
import threading
from typing import Any

import foxglove
import zenoh

from smz_rover.telemetry import foxglove_map as fmap
from smz_rover.telemetry import keys
from smz_rover.telemetry.foxglove_sink import FoxgloveOut, RoverView
from smz_rover.telemetry.webapp import ALIVE_KEY, query_latest

_MAX_ROVERS = 256  # as the publisher's neighbour table: a fleet is far smaller
BRIDGED = (keys.STATE, keys.RANGES, keys.PATH, keys.EVENTS, keys.PLAN, keys.MAP)


class FoxgloveBridge:
    def __init__(self, host: str, port: int, logger: logging.Logger | None = None) -> None:
        self.host, self.port = host, port
        self.log = logger or logging.getLogger("smz_rover.foxglove_bridge")
        self.stats: dict[str, int] = {"received": 0, "bad": 0, "logged": 0}
        self._out = FoxgloveOut()
        self._views: dict[str, RoverView] = {}
        self._states: dict[str, dict[str, Any]] = {}
        self._lock = threading.Lock()  # zenoh may call back from several threads
        self._subscriber: Any = None
        self._alive: Any = None
        self._server: Any = None
        self._closed = False  # replies to queries still in flight are dropped after it

    def start(self, session: Any) -> int:
        """Start the server, then subscribe on ``session`` (an open zenoh session, the
        dashboard's: it stays the caller's); returns the server's port."""
        self._server = foxglove.start_server(
            name="smz-rover fleet", host=self.host, port=self.port, context=self._out.context
        )
        self.port = int(self._server.port)
        try:
            self._subscriber = session.declare_subscriber(f"{keys.ROOT}/**", self._on_sample)
            self._alive = session.liveliness().declare_subscriber(
                ALIVE_KEY, lambda sample: self._on_alive(session, sample), history=True
            )
            query_latest(session, f"{keys.ROOT}/*", self._on_reply)
        except BaseException:
            self.close()
            raise
        self.log.info("foxglove bridge: smz/** at ws://%s:%d", self.host, self.port)
        return self.port

    def close(self) -> None:
        with self._lock:
            self._closed = True
        for entity in (self._subscriber, self._alive):
            if entity is not None:
                entity.undeclare()
        self._subscriber = self._alive = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    def _on_alive(self, session: Any, sample: Any) -> None:
        if self._closed:
            return
        if sample.kind == zenoh.SampleKind.PUT:  # a rover appeared: its path, plan, map
            query_latest(session, str(sample.key_expr).rsplit("/", 1)[0], self._on_reply)

    def _on_reply(self, reply: Any) -> None:
        if reply.ok is not None:
            self._on_sample(reply.ok)

    def _on_sample(self, sample: Any) -> None:
        parts = str(sample.key_expr).split("/", 2)
        if len(parts) != 3 or parts[2] not in BRIDGED:
            return  # status replies, liveliness: not channels
        vehicle_id, leaf = parts[1], parts[2]
        try:
            report = json.loads(sample.payload.to_bytes())
        except (ValueError, UnicodeDecodeError):
            report = None
        if not isinstance(report, dict):
            self.stats["bad"] += 1
            return
        with self._lock:
            self.stats["received"] += 1
            self._handle(vehicle_id, leaf, report)

    def _handle(self, vehicle_id: str, leaf: str, report: dict[str, Any]) -> None:
        if self._closed:
            return
        view = self._views.get(vehicle_id)
        if view is None:
            if len(self._views) >= _MAX_ROVERS:
                self.stats["bad"] += 1
                return
            view = self._views[vehicle_id] = RoverView(vehicle_id)
        try:
            if leaf == keys.STATE:
                self._states[vehicle_id] = report
                topics = view.on_state(report)
            elif leaf == keys.RANGES:
                state = self._states.get(vehicle_id)
                if state is None:
                    return  # placed by the state's stamp: wait for one
                topics = view.on_ranges(report, state)
            elif leaf == keys.PATH:
                topics = view.on_path(report)
            elif leaf == keys.PLAN:
                topics = view.on_plan(report)
            elif leaf == keys.MAP:
                topics = view.on_map(report)
            else:
                topics = view.on_event(report)
            self._out.log(topics, fmap.stamp_ns(view.log_stamp(report)))
        except (TypeError, ValueError, KeyError, OverflowError):
            self.stats["bad"] += 1  # a malformed report from some publisher: dropped
            return
        self.stats["logged"] += len(topics)
