"""The simulated Rover's mission and parameter servers.

Mission: the download protocol, item 0 is home as ArduPilot serves it; uploads are
denied. Parameters: a few, readable and some settable; a PARAM_REQUEST_LIST starts a
download that keeps the channel's streams 4x slower for as long as Rover's table
takes (``GCS_MAVLINK::queued_param_send`` in ``GCS_Param.cpp``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.sim.geo import FlatEarth

MAVLinkMessage = Any  # pymavlink is untyped
Send = Callable[[MAVLinkMessage], None]
ForUs = Callable[[MAVLinkMessage], bool]

SETTABLE = (
    "WP_SPEED",
    "WP_RADIUS",
    "ATC_STR_RAT_MAX",
    "ATC_STR_ACC_MAX",
    "ATC_ACCEL_MAX",
    "ATC_DECEL_MAX",
    "PRX1_TYPE",
)


def _for_mission(msg: MAVLinkMessage) -> bool:
    return bool(int(getattr(msg, "mission_type", 0)) == M.MAV_MISSION_TYPE_MISSION)


class MissionServer:
    """Serves ``mission`` (item 0 = home, then the path's waypoints, [north, east])."""

    def __init__(
        self, mission: list[tuple[float, float]], geo: FlatEarth, send: Send, for_us: ForUs
    ) -> None:
        self.mission = mission
        self.geo = geo
        self._send = send
        self._for_us = for_us

    def item(self, seq: int) -> tuple[int, int, int, int, float]:
        """(frame, command, lat_e7, lon_e7, z) of mission item seq (0 = home)."""
        lat, lon = self.geo.to_global_e7(*self.mission[seq])
        if seq == 0:  # home: absolute altitude, as ArduPilot sends it
            return M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, lat, lon, self.geo.alt_m
        return M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, lat, lon, 0.0

    def on_request_list(self, msg: MAVLinkMessage) -> None:
        if not self._for_us(msg) or not _for_mission(msg):
            return
        self._send(
            M.MAVLink_mission_count_message(
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                len(self.mission),
                M.MAV_MISSION_TYPE_MISSION,
            )
        )

    def on_request(self, msg: MAVLinkMessage) -> None:
        if not self._for_us(msg) or not _for_mission(msg):
            return
        seq = int(msg.seq)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if not 0 <= seq < len(self.mission):
            self._send(M.MAVLink_mission_ack_message(*src, M.MAV_MISSION_INVALID_SEQUENCE))
            return
        frame, command, lat, lon, z = self.item(seq)
        current = 1 if seq == 0 else 0
        if msg.get_type() == "MISSION_REQUEST_INT":
            item = M.MAVLink_mission_item_int_message(
                *src, seq, frame, command, current, 1, 0, 0, 0, 0, lat, lon, z
            )
        else:
            # Legacy request: ArduPilot answers with the float MISSION_ITEM.
            if frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT:
                frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT
            item = M.MAVLink_mission_item_message(
                *src, seq, frame, command, current, 1, 0, 0, 0, 0, lat * 1e-7, lon * 1e-7, z
            )
        self._send(item)

    def on_ack(self, msg: MAVLinkMessage) -> None:
        pass  # the GCS closing a download; nothing to do

    def on_write(self, msg: MAVLinkMessage) -> None:
        if self._for_us(msg):
            self._send(
                M.MAVLink_mission_ack_message(
                    msg.get_srcSystem(), msg.get_srcComponent(), M.MAV_MISSION_DENIED,
                    int(getattr(msg, "mission_type", 0)),
                )
            )  # fmt: skip


def _param_id(msg: MAVLinkMessage) -> str:
    raw = msg.param_id
    name = raw if isinstance(raw, str) else raw.decode(errors="replace")
    return str(name).rstrip("\x00")


class ParamServer:
    """The parameters (``params``, shared with the autopilot that reads them)."""

    def __init__(
        self,
        params: dict[str, float],
        transfer_s: float,
        send: Send,
        for_us: ForUs,
        on_download: Callable[[float], None],
    ) -> None:
        self.params = params
        self.transfer_s = transfer_s  # how long Rover takes to send its whole table
        self._send = send
        self._for_us = for_us
        self._on_download = on_download  # called with the download's length (s)

    def value(self, name: str) -> MAVLinkMessage:
        names = list(self.params)
        return M.MAVLink_param_value_message(
            name.encode(), self.params[name], M.MAV_PARAM_TYPE_REAL32, len(names), names.index(name)
        )

    def on_request_list(self, msg: MAVLinkMessage) -> None:
        if self._for_us(msg):
            for name in self.params:
                self._send(self.value(name))
            # The channel is busy with Rover's whole table for this long: streams x4.
            self._on_download(self.transfer_s)

    def on_request_read(self, msg: MAVLinkMessage) -> None:
        if not self._for_us(msg):
            return
        name = _param_id(msg)
        idx = int(msg.param_index)
        names = list(self.params)
        if idx >= 0 and idx < len(names):
            name = names[idx]
        if name in self.params:
            self._send(self.value(name))

    def on_set(self, msg: MAVLinkMessage) -> None:
        if not self._for_us(msg):
            return
        name = _param_id(msg)
        if name in SETTABLE and math.isfinite(msg.param_value):
            self.params[name] = max(float(msg.param_value), 0.0)
        if name in self.params:
            self._send(self.value(name))
