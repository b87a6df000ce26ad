"""ArduPilot's per-channel message scheduling, as the simulated Rover applies it.

Pure bookkeeping on simulation time (no clock, no I/O): which message is due when, and
what SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM do to that. Each rule below names the
ArduPilot source that shows it (master, read for issue 12):

- Stream groups and Rover's default rates (``libraries/GCS_MAVLink/
  GCS_MAVLink_Parameters.cpp``: ``AP_MAV_DEFAULT_STREAM_RATE_*`` is 1 Hz for every group
  on Rover, and the ``STREAM_*_msgs`` lists): SYS_STATUS in EXT_STAT, GLOBAL_POSITION_INT
  and LOCAL_POSITION_NED in POSITION, ATTITUDE in EXTRA1, SYSTEM_TIME and DISTANCE_SENSOR
  in EXTRA3. GPS_GLOBAL_ORIGIN, HOME_POSITION, POSITION_TARGET_LOCAL_NED and
  AUTOPILOT_VERSION are in no group: sent only when asked for. HEARTBEAT is sent at 1 Hz.
- ``GCS_MAVLINK::set_message_interval`` (``GCS_Common.cpp``): an unknown message id is
  DENIED; interval -1 = off, any other negative = DENIED, 0 = the group's rate (off for
  a message in no group), below 1 ms = 1 ms, above 60 s = 60 s, else truncated to whole
  ms; an interval faster than ``cap_message_interval`` allows (``interval_ms * 800 <
  loop period in us``, i.e. faster than 0.8 x SCHED_LOOP_RATE) is DENIED with the
  STATUSTEXT "Requested rate for message ID N too fast. Increase SCHED_LOOP_RATE".
  ``handle_command_set_message_interval`` denies a non-zero param3.
- ``set_ap_message_interval``: asking again for the interval a message already has does
  not move it (no new phase); a new interval starts counting from now.
- ``GCS_MAVLINK::handle_request_data_stream`` (``GCS_Param.cpp``): REQUEST_DATA_STREAM
  sets a group's rate (start_stop 0 = 0 Hz) and re-applies it to every message of the
  group, undoing SET_MESSAGE_INTERVAL; MAV_DATA_STREAM_ALL does so for every group but
  PARAMS. It is ignored when the channel's MAVn_OPTIONS has bit 2 (``GCS_Common.cpp``
  ``handle_message``: ``Option::NOSTREAMOVERRIDE``; "Ignore Streamrate" in
  ``GCS_MAVLink_Parameters.cpp``).
- ``get_reschedule_interval_ms`` (``GCS_Common.cpp``): streamed messages go out 4x
  slower while parameters are being sent on the channel (and 4x again while mission
  items are being received); HEARTBEAT is a deferred message and is not slowed.
- ``update_send``: a message keeps a regular clock (``last_sent += interval``) but does
  not catch up after falling behind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink

ROVER_LOOP_RATE_HZ = 50.0  # SCHED_LOOP_RATE of Rover (the "Rover's 50 Hz loop")
ROVER_GROUP_RATE_HZ = 1.0  # AP_MAV_DEFAULT_STREAM_RATE_* for Rover
SLOWDOWN = 4  # get_reschedule_interval_ms: x4 per transfer in progress

# MAV_DATA_STREAM id -> group name (the groups the simulated vehicle has messages in).
STREAM_IDS: dict[int, str] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: "RAW_SENS",
    M.MAV_DATA_STREAM_EXTENDED_STATUS: "EXT_STAT",
    M.MAV_DATA_STREAM_RC_CHANNELS: "RC_CHAN",
    M.MAV_DATA_STREAM_RAW_CONTROLLER: "RAW_CTRL",
    M.MAV_DATA_STREAM_POSITION: "POSITION",
    M.MAV_DATA_STREAM_EXTRA1: "EXTRA1",
    M.MAV_DATA_STREAM_EXTRA2: "EXTRA2",
    M.MAV_DATA_STREAM_EXTRA3: "EXTRA3",
}
GROUP_MESSAGES: dict[str, tuple[int, ...]] = {
    "RAW_SENS": (),
    "EXT_STAT": (M.MAVLINK_MSG_ID_SYS_STATUS,),
    "RC_CHAN": (),
    "RAW_CTRL": (),
    "POSITION": (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    "EXTRA1": (M.MAVLINK_MSG_ID_ATTITUDE,),
    "EXTRA2": (),
    "EXTRA3": (M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_DISTANCE_SENSOR),
}
GROUP_OF: dict[int, str] = {m: g for g, ids in GROUP_MESSAGES.items() for m in ids}
# Messages in no group: default interval (ms, 0 = only when asked for).
UNGROUPED_MS: dict[int, int] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1000,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0,
}
NOT_SLOWED = frozenset({M.MAVLINK_MSG_ID_HEARTBEAT})  # deferred messages
KNOWN = frozenset(GROUP_OF) | frozenset(UNGROUPED_MS)
OPTION_IGNORE_STREAMRATE = 1 << 2  # MAVn_OPTIONS bit 2


@dataclass(slots=True)
class _Entry:
    interval_ms: int  # 0 = not sent
    last_sent: float  # simulation time


class MessageScheduler:
    """One MAVLink channel's message intervals (the simulated vehicle has one channel)."""

    def __init__(
        self, loop_rate_hz: float = ROVER_LOOP_RATE_HZ, group_rate_hz: float = ROVER_GROUP_RATE_HZ
    ) -> None:
        self.loop_rate_hz = loop_rate_hz
        self.default_group_rate_hz = group_rate_hz
        self.options = 0  # MAVn_OPTIONS
        self.slowdown = 1  # 4 while parameters are being sent (set by the vehicle)
        self.group_rate_hz: dict[str, float] = {}
        self._entries: dict[int, _Entry] = {}
        self.reset(0.0)

    def reset(self, now: float) -> None:
        """Boot state: every group at its default rate, every message at its default."""
        self.group_rate_hz = dict.fromkeys(GROUP_MESSAGES, self.default_group_rate_hz)
        # Everything streamed goes out once at boot, then on its own clock.
        self._entries = {m: _Entry(self.default_ms(m), -math.inf) for m in KNOWN}

    # --------------------------------------------------------------- rules

    def _group_ms(self, group: str) -> int:
        rate = self.group_rate_hz[group]
        return 0 if rate <= 0.0 else max(int(1000.0 / rate), 1)

    def default_ms(self, msg_id: int) -> int:
        group = GROUP_OF.get(msg_id)
        return self._group_ms(group) if group is not None else UNGROUPED_MS.get(msg_id, 0)

    def ceiling_ms(self, interval_ms: int) -> int:
        """cap_message_interval: at most 0.8 x the loop rate."""
        period_us = 1e6 / self.loop_rate_hz
        if interval_ms != 0 and interval_ms * 800 < period_us:
            return int(period_us / 800.0)
        return interval_ms

    def _apply(self, msg_id: int, interval_ms: int, now: float) -> None:
        entry = self._entries[msg_id]
        if entry.interval_ms == interval_ms:
            return  # already in that bucket: no new phase
        entry.interval_ms = interval_ms
        entry.last_sent = now

    def set_message_interval(
        self, msg_id: int, interval_us: float, param3: float, now: float
    ) -> tuple[int, str | None]:
        """MAV_CMD_SET_MESSAGE_INTERVAL: (MAV_RESULT, STATUSTEXT to send or None)."""
        if param3 != 0.0:
            return M.MAV_RESULT_DENIED, None
        if msg_id not in KNOWN:
            return M.MAV_RESULT_DENIED, None
        us = int(interval_us) if math.isfinite(interval_us) else -2
        if us == 0:
            interval_ms = self.default_ms(msg_id)
        elif us == -1:
            interval_ms = 0
        elif us < 0:
            return M.MAV_RESULT_DENIED, None
        elif us < 1000:
            interval_ms = 1
        elif us > 60_000_000:
            interval_ms = 60_000
        else:
            interval_ms = us // 1000
        if interval_ms != 0 and self.ceiling_ms(interval_ms) > interval_ms:
            text = f"Requested rate for message ID {msg_id} too fast. Increase SCHED_LOOP_RATE"
            return M.MAV_RESULT_DENIED, text
        self._apply(msg_id, interval_ms, now)
        return M.MAV_RESULT_ACCEPTED, None

    def set_interval_s(self, msg_id: int, interval_s: float | None, now: float) -> bool:
        """Direct control for fault injection and tests (None = off); False if unknown."""
        if msg_id not in KNOWN:
            return False
        ms = 0 if interval_s is None else max(round(interval_s * 1000.0), 1)
        self._apply(msg_id, ms, now)
        return True

    def request_data_stream(
        self, stream_id: int, rate_hz: int, start_stop: int, now: float
    ) -> bool:
        """REQUEST_DATA_STREAM; False when ignored (MAVn_OPTIONS or a bad argument)."""
        if self.options & OPTION_IGNORE_STREAMRATE:
            return False
        if start_stop == 0:
            freq = 0.0
        elif start_stop == 1:
            freq = float(rate_hz)
        else:
            return False
        if stream_id == M.MAV_DATA_STREAM_ALL:
            groups = list(GROUP_MESSAGES)
        elif stream_id in STREAM_IDS:
            groups = [STREAM_IDS[stream_id]]
        else:
            return False
        for group in groups:
            self.group_rate_hz[group] = freq
            ms = self._group_ms(group)
            for msg_id in GROUP_MESSAGES[group]:
                self._apply(msg_id, ms, now)
        return True

    # ------------------------------------------------------------ schedule

    def interval_ms(self, msg_id: int) -> int:
        entry = self._entries.get(msg_id)
        return 0 if entry is None else entry.interval_ms

    def _period(self, msg_id: int, entry: _Entry) -> float:
        factor = 1 if msg_id in NOT_SLOWED else self.slowdown
        return min(entry.interval_ms * factor, 60_000) / 1000.0

    def due(self, now: float) -> list[int]:
        """Messages to send now (their clocks advance as ArduPilot's update_send does)."""
        out = []
        eps = 1e-9
        for msg_id, entry in self._entries.items():
            if entry.interval_ms == 0:
                continue
            period = self._period(msg_id, entry)
            if now - entry.last_sent + eps >= period:
                out.append(msg_id)
                entry.last_sent += period
                if now - entry.last_sent > period:
                    entry.last_sent = now  # no catching up
        return out

    def next_event(self) -> float:
        times = [
            e.last_sent + self._period(m, e) for m, e in self._entries.items() if e.interval_ms
        ]
        return min(times, default=math.inf)
