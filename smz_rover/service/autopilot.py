"""The autopilot connection: its heartbeat and boot, the streams asked of it, its ACKs,
and the commands and setpoints sent to it.

State only, and messages built on the link's encoder: no clock of its own (every
method takes ``now``), so a test drives it with any times it likes.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from smz_rover.config import Config, ConfigError
from smz_rover.mavlink.link import MavLink
from smz_rover.mavlink.protocol import (
    MAV_FRAME_BODY_NED,
    TYPE_MASK_VELOCITY_YAW_RATE,
    RoverMode,
    is_armed,
    is_autopilot_heartbeat,
    mode_name,
    mode_of,
)
from smz_rover.mavlink.signing import load_signing_key, load_signing_passphrase
from smz_rover.service.streams import StreamMonitor, ask_rate

# time_boot_ms going back by more than this means the autopilot restarted (a new
# boot, or a new simulator on the same endpoint). Small steps back are reordering.
REBOOT_STEP_BACK_MS = 1000


def pose_ask_rate(cfg: Config) -> float:
    return ask_rate(
        cfg.guidance.rate_hz, cfg.service.pose_timeout_s, cfg.autopilot.stream_rate_max_hz
    )


def signing_key(cfg: Config) -> bytes | None:
    """The link's signing key from the config's key or passphrase file (ConfigError)."""
    mcfg = cfg.mavlink
    path = mcfg.signing_key_file
    phrase = mcfg.signing_passphrase_file
    try:
        if path is not None:
            return load_signing_key(path)
        if phrase is not None:
            return load_signing_passphrase(phrase)
    except ValueError as exc:
        key = "signing_key_file" if path is not None else "signing_passphrase_file"
        raise ConfigError(f"mavlink.{key} = {path or phrase!r}: {exc}") from None
    return None


class AutopilotConnection:
    """What the service knows of the autopilot and says to it over ``link``."""

    def __init__(self, cfg: Config, log: logging.Logger, ignored: Any) -> None:
        self.cfg = cfg
        self.log = log
        self._ignored = ignored  # the service's Counter of ignored messages, by reason
        self.link: MavLink | None = None
        self.heartbeat_t = -math.inf
        self.mode: int | None = None
        self.armed = False
        self.up = False
        self.boot_t = 0.0  # service time at start: time_boot_ms of our setpoints
        self.last_boot_ms: int | None = None
        self._last_boot_seen_t = -math.inf  # service time of that message
        self.armed_once = False
        self.auto_guided_done = False

        # Streams we ask for, and whether they arrive at that rate (service/streams.py).
        self.streams = StreamMonitor(
            cfg.autopilot.stream_rate_max_hz, self.ask_interval, log.warning
        )
        pose_hz = pose_ask_rate(cfg)
        self.streams.want(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, pose_hz, timed=True)
        self.streams.want(mavlink.MAVLINK_MSG_ID_ATTITUDE, pose_hz, timed=True)
        self.streams.want(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5.0)
        rfs = cfg.sensors.rangefinders
        if rfs and cfg.sensors.rangefinder_component_id == cfg.mavlink.autopilot_component_id:
            # The autopilot streams its rangefinders in EXTRA3 (1 Hz until asked).
            self.streams.want(
                mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR,
                ask_rate(
                    max(rf.rate_hz for rf in rfs),
                    cfg.service.range_timeout_s,
                    cfg.autopilot.stream_rate_max_hz,
                ),
                timed=True,
            )

    @property
    def guided(self) -> bool:
        return self.mode == RoverMode.GUIDED

    def mode_text(self) -> str | None:
        return mode_name(self.mode) if self.mode is not None else None

    def accepts_peer(self, msg: Any) -> bool:
        """udpin: only the autopilot's own frames may set where replies go."""
        mcfg = self.cfg.mavlink
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        return src == (mcfg.autopilot_system_id, mcfg.autopilot_component_id)

    # -- what it says -----------------------------------------------------------------

    def on_heartbeat(self, msg: Any, now: float) -> bool:
        """True when this heartbeat brings the link up."""
        if not is_autopilot_heartbeat(msg):
            self._ignored["not_an_autopilot"] += 1
            return False
        mode, armed = mode_of(msg), is_armed(msg)
        if mode != self.mode or armed != self.armed:
            self.log.info("autopilot: %s, %s", mode_name(mode), "armed" if armed else "disarmed")
        self.mode, self.armed = mode, armed
        self.heartbeat_t = now
        if self.up:
            return False
        self.up = True
        return True

    def check_link(self, now: float) -> bool:
        """Declare the link lost once the autopilot's heartbeat is older than the limit;
        True when it is lost now."""
        if self.up and now - self.heartbeat_t > self.cfg.service.link_timeout_s:
            self.up = False
            return True
        return False

    def observe_boot_time(self, time_boot_ms: int, now: float) -> tuple[int, int] | None:
        """(old, new) boot time in ms when this message shows a new boot, else None.

        A new boot: time_boot_ms back by more than 1 s, or back at all after a silence
        longer than that (a reboot during a link outage, quicker than the old boot's
        uptime + 1 s: its first messages are only a little "older" than the last ones).
        """
        last, self.last_boot_ms = self.last_boot_ms, int(time_boot_ms)
        silent, self._last_boot_seen_t = now - self._last_boot_seen_t, now
        if last is not None and (
            time_boot_ms + REBOOT_STEP_BACK_MS < last
            or (time_boot_ms < last and silent * 1000.0 > REBOOT_STEP_BACK_MS)
        ):
            self.restarted()
            return last, int(time_boot_ms)
        return None

    def restarted(self) -> None:
        """A new boot: the mode and arming we knew belong to the old one, and start-up
        actions (arm_at_start, engage: auto) apply again once a heartbeat says more."""
        self.mode, self.armed = None, False
        self.armed_once = False
        self.auto_guided_done = False

    def on_command_ack(self, msg: Any, now: float) -> None:
        mcfg = self.cfg.mavlink
        # ArduPilot addresses each ACK to the sender of the command: one meant for a
        # ground station (its own SET_MESSAGE_INTERVAL, say) must not count as ours.
        target = (int(getattr(msg, "target_system", 0)), int(getattr(msg, "target_component", 0)))
        if target[0] not in (0, mcfg.system_id) or target[1] not in (0, mcfg.component_id):
            self._ignored["ack_for_another"] += 1
            return
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.streams.on_ack(int(msg.result), now)
        elif (
            msg.command == mavlink.MAV_CMD_DO_SET_MODE and msg.result != mavlink.MAV_RESULT_ACCEPTED
        ):
            self.log.warning("mode change refused: result %d", msg.result)
        elif (
            msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
            and msg.result != mavlink.MAV_RESULT_ACCEPTED
        ):
            # ArduPilot says why in "PreArm: ..." STATUSTEXTs (logged as they come).
            self._ignored["arm_refused"] += 1
            self.log.warning(
                "arming refused: result %d (see the autopilot's PreArm text)", msg.result
            )

    # -- what we say --------------------------------------------------------------------

    def send(self, msg: Any) -> None:
        if self.link is not None:
            self.link.send(msg)

    def command(self, command: int, *params: float) -> None:
        if self.link is None:
            return
        p = list(params) + [0.0] * (7 - len(params))
        mcfg = self.cfg.mavlink
        self.link.send(
            self.link.mav.command_long_encode(
                mcfg.autopilot_system_id, mcfg.autopilot_component_id, command, 0, *p
            )
        )

    def ask_interval(self, msg_id: int, interval_us: float) -> None:
        self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)

    def request_message(self, msg_id: int) -> None:
        self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id)

    def set_mode(self, mode: RoverMode) -> None:
        self.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode)
        )

    def statustext(self, severity: int, text: str) -> None:
        if self.link is not None:
            self.link.send(self.link.mav.statustext_encode(severity, text.encode()[:50]))

    def timesync(self, tc1: int, ts1: int) -> None:
        if self.link is not None:
            self.link.send(self.link.mav.timesync_encode(tc1, ts1))

    def heartbeat(self, driving: bool) -> None:
        if self.link is None:
            return
        status = mavlink.MAV_STATE_ACTIVE if driving else mavlink.MAV_STATE_STANDBY
        self.link.send(
            self.link.mav.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, status
            )
        )

    def send_setpoint(self, u: float, r: float, now: float) -> None:
        """Forward speed u (m/s) and yaw rate r (rad/s, counter-clockwise) as SPEC 5 says."""
        if self.link is None:
            return
        mcfg = self.cfg.mavlink
        boot_ms = int((now - self.boot_t) * 1000) & 0xFFFFFFFF
        msg = self.link.mav.set_position_target_local_ned_encode(
            boot_ms,
            mcfg.autopilot_system_id,
            mcfg.autopilot_component_id,
            MAV_FRAME_BODY_NED,
            TYPE_MASK_VELOCITY_YAW_RATE,
            0.0,
            0.0,
            0.0,
            u,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            -r,  # NED yaw rate is clockwise positive
        )
        self.link.send(msg)

    def start_session(self, now: float) -> None:
        """Ask a (new or restarted) autopilot for its streams and its EKF origin."""
        self.streams.request_all(now)
        self.request_message(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)

    def check_streams(self, now: float) -> None:
        """Every CHECK_PERIOD_S, not per tick: a gap must be answered within a fraction
        of the pose timeout (service/streams.py)."""
        if self.up:
            self.streams.check(now)

    def engage_at_start(self) -> None:
        """Once a second: arm_at_start and engage: auto, once per boot each."""
        # mode is None until a heartbeat (of this boot) says what the autopilot does.
        known = self.up and self.mode is not None
        if self.cfg.service.arm_at_start and known and not self.armed and not self.armed_once:
            self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            self.log.info("arm_at_start: asking to arm")
        self.armed_once = self.armed_once or self.armed
        if self.cfg.service.engage == "auto" and self.up and not self.auto_guided_done:
            if self.mode is not None and self.mode != RoverMode.GUIDED:
                self.set_mode(RoverMode.GUIDED)
                self.log.info("engage: auto: asking for GUIDED")
            self.auto_guided_done = self.mode == RoverMode.GUIDED
