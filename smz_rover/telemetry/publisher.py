"""Telemetry over zenoh, off the guidance loop's critical path.

The guidance tick only stores references (``offer_state``, ``offer_ranges``) or
appends to a bounded deque (``event``). One worker thread samples the latest state
and readings at ``telemetry.rate_hz``, encodes JSON and calls zenoh (whose Python
API is synchronous), so a slow or absent network never reaches the tick.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from smz_rover import __version__
from smz_rover.config import TelemetryConfig
from smz_rover.telemetry import keys

PointsNE = Sequence[tuple[float, float]] | Sequence[Sequence[float]] | npt.NDArray[np.float64]

PATH_RESEND_S = 5.0  # late joiners get the path within this, queryable aside
HEALTH_CHECK_S = 1.0
_ERROR_LOG_EVERY = 1000


class TelemetryPublisher:
    def __init__(
        self, cfg: TelemetryConfig, vehicle_id: str, *, logger: logging.Logger | None = None
    ) -> None:
        self.cfg = cfg
        self.vehicle_id = vehicle_id
        self.log = logger or logging.getLogger("smz_rover.telemetry")
        self.stats: dict[str, int] = {"published": 0, "dropped": 0, "errors": 0, "queries": 0}
        self._state: dict[str, Any] | None = None
        self._ranges: PointsNE | None = None
        self._path: dict[str, Any] | None = None
        self._path_dirty = False
        self._path_rev = 0
        self._events: collections.deque[dict[str, Any]] = collections.deque(maxlen=cfg.queue_size)
        self._event_seq = 0
        self._state_seq = 0
        self._status_provider: Callable[[], dict[str, Any]] | None = None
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
        # A reference swap: the service must hand over a fresh dict each tick.
        self._state = state

    def offer_ranges(self, points_ne: PointsNE) -> None:
        self._ranges = points_ne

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

    # ---- worker thread -------------------------------------------------------------

    def _run(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        now = time.monotonic()
        next_sample, next_path, next_health = now, now + PATH_RESEND_S, now
        sent_state: object = None
        sent_ranges: object = None
        while True:
            self._wake.wait(max(0.0, min(next_sample, next_path, next_health) - time.monotonic()))
            self._wake.clear()
            self._drain_events()
            if self._stop.is_set():
                return
            now = time.monotonic()
            if self._path_dirty or (now >= next_path and self._path is not None):
                self._path_dirty = False
                self._put(keys.PATH, self._path)
                next_path = now + PATH_RESEND_S
            if now >= next_sample:
                # Skip missed periods rather than bursting to catch up.
                next_sample = max(next_sample + period, now)
                state, ranges = self._state, self._ranges
                if state is not None and state is not sent_state:
                    sent_state = state
                    self._put(keys.STATE, self._state_message(state))
                if ranges is not None and ranges is not sent_ranges:
                    sent_ranges = ranges
                    self._put(keys.RANGES, self._ranges_message(ranges, state))
            if now >= next_health:
                next_health = now + HEALTH_CHECK_S
                self._check_health()

    def _drain_events(self) -> None:
        while self._events:
            try:
                message = self._events.popleft()
            except IndexError:
                return
            self._put(keys.EVENTS, message)

    def _state_message(self, state: dict[str, Any]) -> dict[str, Any]:
        self._state_seq += 1
        message = {k: state.get(k) for k in keys.STATE_FIELDS}
        message["seq"] = self._state_seq
        return message

    @staticmethod
    def _ranges_message(ranges: PointsNE, state: dict[str, Any] | None) -> dict[str, Any]:
        pts = np.asarray(ranges, dtype=np.float64).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        return {
            "t": state.get("t") if state is not None else None,
            "points_ne": np.round(pts, 3).tolist(),  # mm is plenty and halves the JSON
        }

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
            },
            "zenoh": {
                "zid": str(session.zid()) if session is not None else None,
                "peers": self._peers,
            },
            "counters": dict(self.stats),
            "path": self._path,
            "service": service,
        }

    def _on_status(self, query: Any) -> None:
        self._reply(query, keys.STATUS, self.status())

    def _on_path(self, query: Any) -> None:
        if self._path is not None:
            self._reply(query, keys.PATH, self._path)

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
