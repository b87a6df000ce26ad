"""Download the autopilot's mission: MISSION_REQUEST_LIST / MISSION_COUNT /
MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK, with retries.

Only navigation waypoints with a position are kept; item 0 is ArduPilot's home
and is skipped. Positions stay in degrees; the service converts them with the
autopilot's GPS_GLOBAL_ORIGIN.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from smz_rover.service.clock import Clock, Timer

_NAV_WITH_POSITION = {
    mavlink.MAV_CMD_NAV_WAYPOINT,
    mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink.MAV_CMD_NAV_LOITER_TIME,
}
_RETRY_S = 1.0
_MAX_RETRIES = 5


class MissionDownload:
    """One download. ``on_done(points_latlon or None, text)`` is called exactly once."""

    def __init__(
        self,
        send: Callable[[Any], bool],
        mav: Any,
        clock: Clock,
        target: tuple[int, int],
        on_done: Callable[[list[tuple[float, float]] | None, str], None],
        logger: logging.Logger,
        us: tuple[int, int] | None = None,
    ) -> None:
        self._send, self._mav, self._clock = send, mav, clock
        self._target = target
        # Our own (system, component): MISSION_COUNT / MISSION_ITEM_INT addressed to
        # anyone else (a ground station's download on a shared link) are not ours.
        self._us = us if us is not None else (int(mav.srcSystem), int(mav.srcComponent))
        self.ignored = 0
        self._on_done = on_done
        self._log = logger
        self._count: int | None = None
        self._items: dict[int, tuple[int, float, float]] = {}
        self._next = 0
        self._retries = 0
        self._timer: Timer | None = None
        self.done = False

    def start(self) -> None:
        self._request()

    def on_message(self, msg: Any) -> None:
        if self.done:
            return
        kind = msg.get_type()
        if not self._ours(msg):
            self.ignored += 1
            return
        if kind == "MISSION_COUNT" and self._count is None:
            self._count = int(msg.count)
            self._retries = 0
            if self._count <= 1:
                self._finish([], "the autopilot's mission is empty")
                return
            self._next = 0
            self._request()
        elif kind == "MISSION_ITEM_INT" and self._count is not None and msg.seq == self._next:
            self._items[int(msg.seq)] = (int(msg.command), msg.x / 1e7, msg.y / 1e7)
            self._retries = 0
            self._next += 1
            if self._next >= self._count:
                self._send(
                    self._mav.mission_ack_encode(*self._target, mavlink.MAV_MISSION_ACCEPTED)
                )
                points = [
                    (lat, lon)
                    for seq, (cmd, lat, lon) in sorted(self._items.items())
                    if seq > 0 and cmd in _NAV_WITH_POSITION and (lat, lon) != (0.0, 0.0)
                ]
                self._finish(points, f"mission downloaded: {len(points)} waypoints")
            else:
                self._request()

    def _ours(self, msg: Any) -> bool:
        """Addressed to us (system and component), and the mission (type 0), not a
        ground station's fence or rally download (types 1, 2) on the same link."""
        target = (int(getattr(msg, "target_system", 0)), int(getattr(msg, "target_component", 0)))
        mission_type = int(getattr(msg, "mission_type", 0))
        return target == self._us and mission_type == mavlink.MAV_MISSION_TYPE_MISSION

    def _request(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        if self._count is None:
            self._send(self._mav.mission_request_list_encode(*self._target))
        else:
            self._send(self._mav.mission_request_int_encode(*self._target, self._next))
        self._timer = self._clock.call_at(self._clock.now() + _RETRY_S, self._timeout)

    def _timeout(self) -> None:
        if self.done:
            return
        self._retries += 1
        if self._retries > _MAX_RETRIES:
            self._finish(None, "mission download timed out")
            return
        self._log.info("mission download: retry %d", self._retries)
        self._request()

    def _finish(self, points: list[tuple[float, float]] | None, text: str) -> None:
        self.done = True
        if self._timer is not None:
            self._timer.cancel()
        self._on_done(points, text)
