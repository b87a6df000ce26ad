"""What the simulated Rover sends on its own, and when: the autopilot's message
streams (``smz_rover.sim.streams``: 1 Hz groups until asked, SET_MESSAGE_INTERVAL,
REQUEST_DATA_STREAM, x4 slower while parameters are sent), its rangefinders'
DISTANCE_SENSOR (the EXTRA3 stream for the autopilot's own, each one's rate for a
companion-side one) and the lidar bridge's HEARTBEAT and OBSTACLE_DISTANCE, routed
through the autopilot (wiring (a)) or on the bridge's own link (wiring (c))."""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.config import SensorsConfig
from smz_rover.sim.link import Outgoing, SimLink
from smz_rover.sim.sensors import RangeSensors
from smz_rover.sim.streams import MessageScheduler
from smz_rover.sim.vehicle import SkidSteer

MAVLinkMessage = Any  # pymavlink is untyped
LIDAR_HEARTBEAT_PERIOD_S = 1.0
_EPS = 1e-9


class Host(Protocol):
    """The autopilot the emitter sends for."""

    vehicle: SkidSteer
    sensors: RangeSensors
    link: SimLink
    rangefinders_off: bool
    lidar_enabled: bool
    lidar_routed: bool
    lidar_frame: int
    lidar_component_id: int
    rangefinder_component_id: int

    @property
    def now(self) -> float: ...

    @property
    def time_boot_ms(self) -> int: ...

    @property
    def param_transfer_active(self) -> bool: ...

    def send(self, msg: MAVLinkMessage, component: int | None = None) -> None: ...

    def send_message(self, msg_id: int) -> bool: ...


class Emitter:
    """The schedule of everything the vehicle sends unasked; ``emit_due`` at each
    instant from ``next_event`` on."""

    def __init__(
        self,
        host: Host,
        sensors: SensorsConfig,
        component_id: int,
        loop_rate_hz: float,
        options: int,
    ) -> None:
        self.host = host
        self.streams = MessageScheduler(loop_rate_hz)
        self.streams.options = options
        self.next_event = 0.0
        self.param_transfer_until = -math.inf
        self.last_proximity_t = -math.inf  # OBSTACLE_DISTANCE that reached the autopilot
        self.lidar_outbox: deque[Outgoing] = deque()  # wiring (c)
        # The autopilot's own rangefinders stream in DISTANCE_SENSOR (EXTRA3); another
        # component's send at their own rates.
        self._rf_streamed = host.rangefinder_component_id == component_id
        self._rf_rates = [rf.rate_hz for rf in sensors.rangefinders]
        self._rf_due = [0.0] * host.sensors.rangefinder_count
        self._rf_interval = [1.0 / r for r in self._rf_rates]
        self._lidar_due = 0.0
        self._lidar_interval = 1.0 / sensors.lidar.rate_hz
        self._lidar_hb_due = 0.0

    def wake(self, t: float) -> None:
        """Something is due at ``t`` at the latest."""
        self.next_event = min(self.next_event, t)

    def reset(self, now: float) -> None:
        """A reboot: default streams, no parameter download, everything due now."""
        self.param_transfer_until = -math.inf
        self.streams.slowdown = 1
        self.streams.reset(now)
        self.next_event = now

    def start_param_download(self, now: float, length_s: float) -> None:
        self.param_transfer_until = now + length_s
        self.next_event = now

    def lidar_on(self, now: float) -> None:
        self._lidar_due = self._lidar_hb_due = now
        self.next_event = now

    @property
    def companion_rangefinders(self) -> bool:
        return bool(self._rf_interval) and not self._rf_streamed

    def set_interval(self, msg_id: int, interval_s: float | None, now: float) -> bool:
        """Set a message's interval directly (None = off). False for a message the
        vehicle does not stream. A companion-side rangefinder's DISTANCE_SENSOR: one
        interval for all (0.0 = back to each one's own rate)."""
        if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR and self.companion_rangefinders:
            for i, rate in enumerate(self._rf_rates):
                if interval_s is None:
                    self._rf_interval[i] = self._rf_due[i] = math.inf
                else:
                    self._rf_interval[i] = interval_s or 1.0 / rate
                    self._rf_due[i] = now + self._rf_interval[i]
            self.next_event = min(self.next_event, *self._rf_due)
            return True
        ok = self.streams.set_interval_s(msg_id, interval_s, now)
        self.wake(self.streams.next_event())
        return ok

    def interval_of(self, msg_id: int) -> float | None:
        """The interval (s) a message goes out at now, None if it is not sent."""
        if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR and self.companion_rangefinders:
            return self._rf_interval[0] if math.isfinite(self._rf_interval[0]) else None
        ms = self.streams.interval_ms(msg_id)
        return ms / 1000.0 if ms else None

    def set_message_interval(
        self, msg_id: int, interval_us: float, param3: float, now: float
    ) -> tuple[int, str | None]:
        """MAV_CMD_SET_MESSAGE_INTERVAL: (result, STATUSTEXT to send or None)."""
        if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR and self.companion_rangefinders:
            # A companion-side rangefinder is not the autopilot's to schedule; accepted
            # (0 = its own rate), as a set of sensors behind a router might be.
            if interval_us < -1.0:
                return M.MAV_RESULT_DENIED, None
            self.set_interval(msg_id, None if interval_us == -1.0 else interval_us * 1e-6, now)
            return M.MAV_RESULT_ACCEPTED, None
        result = self.streams.set_message_interval(msg_id, interval_us, param3, now)
        self.wake(self.streams.next_event())
        return result

    def request_data_stream(self, msg: MAVLinkMessage, now: float) -> None:
        if self.streams.request_data_stream(
            int(msg.req_stream_id), int(msg.req_message_rate), int(msg.start_stop), now
        ):
            self.wake(self.streams.next_event())

    def emit_due(self) -> None:
        h = self.host
        now = h.now
        slow = 4 if h.param_transfer_active else 1
        if slow != self.streams.slowdown:
            self.streams.slowdown = slow
        v = h.vehicle
        for msg_id in self.streams.due(now):
            if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR:
                if self._rf_streamed and self._rf_due and not h.rangefinders_off:
                    for msg in h.sensors.distance_sensors(
                        list(range(len(self._rf_due))), h.time_boot_ms, v.north, v.east,
                        v.heading, now,
                    ):  # fmt: skip
                        h.send(msg)
                continue
            h.send_message(msg_id)
        nxt = self.streams.next_event()
        if not self._rf_streamed:
            due = [i for i, t in enumerate(self._rf_due) if t <= now + _EPS]
            if due and not h.rangefinders_off:
                for msg in h.sensors.distance_sensors(
                    due, h.time_boot_ms, v.north, v.east, v.heading, now
                ):
                    h.send(msg, h.rangefinder_component_id)
                for i in due:
                    self._rf_due[i] = max(self._rf_due[i] + self._rf_interval[i], now + _EPS * 2)
            if self._rf_due:
                nxt = min(nxt, *self._rf_due)
        if h.lidar_enabled:
            if self._lidar_hb_due <= now + _EPS:
                self._send_lidar(
                    M.MAVLink_heartbeat_message(
                        M.MAV_TYPE_GENERIC, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3
                    )
                )
                self._lidar_hb_due += LIDAR_HEARTBEAT_PERIOD_S
            if self._lidar_due <= now + _EPS:
                scan = h.sensors.obstacle_scan(
                    int(now * 1e6), v.north, v.east, v.heading, now, h.lidar_frame
                )
                for msg in scan:
                    self._send_lidar(msg)
                if scan and h.lidar_routed:
                    self.last_proximity_t = now  # the autopilot itself is fed
                self._lidar_due = max(self._lidar_due + self._lidar_interval, now + _EPS * 2)
            nxt = min(nxt, self._lidar_due, self._lidar_hb_due)
        if h.param_transfer_active:
            nxt = min(nxt, self.param_transfer_until)
        self.next_event = nxt

    def _send_lidar(self, msg: MAVLinkMessage) -> None:
        h = self.host
        if h.lidar_routed:
            h.send(msg, h.lidar_component_id)
        elif not h.link.lose():
            self.lidar_outbox.append((h.lidar_component_id, msg))

    def drain_lidar(self) -> list[Outgoing]:
        """What the bridge sends on its own link (wiring (c)), in order."""
        out = list(self.lidar_outbox)
        self.lidar_outbox.clear()
        return out
