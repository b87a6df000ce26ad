"""The hostile frames of the service fuzz (``smz_rover.bench.fuzz``): each builder
returns the bytes and the check that applies to them (the reason they must be dropped
for, or ``NO_CHECK``), built on the fuzzer's state as it is now."""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Callable
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.mavlink.protocol import UINT16_MAX
from smz_rover.service.clock import LockstepClock
from smz_rover.service.daemon import Service

PERIOD_S = 0.05  # the vehicle's pose stream, and the guidance rate (20 Hz)
GUIDED = 15
LIDAR_COMP = 158
PILLAR = (0.0, 10.0, 0.5)  # north, east, radius: on the first leg of the loop
ORIGIN = (47.3977, 8.5456)  # GPS_GLOBAL_ORIGIN, degrees
KEY = bytes(range(32))
WRONG_KEY = bytes(range(100, 132))
SIGNING_T0 = 1 << 47  # 10 us units since 2015: 2059
LIDAR_MAX_CM, RF_MIN_CM, RF_MAX_CM = 1200, 20, 700

# Which check applies to a fed frame, with the reason it must be dropped for:
# "link:<rx_bad reason>" (the codec drops it: that counter += 1 at least, nothing
# delivered) or "service:<counter>:<reason>" (delivered, then dropped by the service:
# that one counter += 1, and no other). NO_CHECK: anything may happen but an
# exception (garbage, truncation, odd but valid values).
NO_CHECK = ""
LINK = "link"
SERVICE = "service"


def link_drop(reason: str) -> str:
    return f"{LINK}:rx_bad:{reason}"


def service_drop(counter: str, reason: str) -> str:
    """counter: ignored | pose | range (Service.counters.ignored, pose.dropped,
    ranges.decode.dropped)."""
    return f"{SERVICE}:{counter}:{reason}"


def encoder(system: int, component: int, key: bytes | None) -> Any:
    enc = M.MAVLink(None, system, component)
    if key is not None:
        enc.signing.secret_key = key
        enc.signing.sign_outgoing = True
        enc.signing.link_id = 0
        # A fixed start, not the wall clock: the signature bytes (which the parser may
        # resync on after a truncated frame) and so the whole run follow from the seed.
        # Far in the future (2059), so the service's codec takes it as a new stream.
        enc.signing.timestamp = SIGNING_T0
    return enc


def pack(enc: Any, msg: Any, v1: bool = False) -> bytes:
    data = bytes(msg.pack(enc, force_mavlink1=v1))
    enc.seq = (enc.seq + 1) % 256
    return data


def packer(enc: Any, msg: Any) -> Callable[[], tuple[bytes, str]]:
    return lambda: (pack(enc, msg), NO_CHECK)


class FuzzState(Protocol):
    """What the frame builders read of the fuzzer."""

    rng: random.Random
    signing: bool
    service: Service
    yaw: float
    ap: Any  # encoders: the genuine autopilot and lidar, and the intruders
    lidar: Any
    second_ap: Any
    other_vehicle: Any
    gcs: Any
    forger: Any
    unsigned_ap: Any

    @property
    def clock(self) -> LockstepClock: ...

    @property
    def boot_ms(self) -> int: ...

    def local(self) -> tuple[float, float]: ...


class HostileFrames:
    """The builders of every hostile kind (``HOSTILE_WEIGHTS``), on a fuzzer's state."""

    def __init__(self, fz: FuzzState) -> None:
        self.fz = fz

    def builder(self, kind: str) -> Callable[[], tuple[bytes, str]]:
        fn: Callable[[], tuple[bytes, str]] = getattr(self, kind)
        return fn

    def _wf(self) -> float:
        """A hostile float that float32 can carry."""
        return self.fz.rng.choice([math.nan, math.inf, -math.inf, -math.nan])

    def _from_ap(self, msg: Any, check: str) -> tuple[bytes, str]:
        """A valid frame from the autopilot's ids (a buggy or compromised autopilot)."""
        return pack(self.fz.ap, msg, v1=not self.fz.signing and self.fz.rng.random() < 0.1), check

    def _intruder(self, enc: Any, msg: Any, check: str) -> tuple[bytes, str]:
        # With signing required, the codec drops an intruder's unsigned frame first.
        return pack(enc, msg), link_drop("unsigned") if self.fz.signing else check

    def _range_drop(self, reason: str) -> str:
        """A range message the service decodes only with a fresh pose: without one it
        is ignored as "range_without_pose" before it is decoded (the service's range handling)."""
        s = self.fz.service
        if s.pose.age(self.fz.clock.now()) > s.cfg.service.pose_timeout_s:
            return service_drop("ignored", "range_without_pose")
        return service_drop("range", reason)

    def garbage(self) -> tuple[bytes, str]:
        data = self.fz.rng.randbytes(self.fz.rng.randint(1, 280))
        if self.fz.rng.random() < 0.3:  # a start marker up front: the parser tries harder
            data = bytes([self.fz.rng.choice([0xFD, 0xFE])]) + data
        return data, NO_CHECK

    def _good_sample(self) -> bytes:
        n, e = self.fz.local()
        msg = M.MAVLink_local_position_ned_message(self.fz.boot_ms, n, e, 0, 0, 0, 0)
        if self.fz.rng.random() < 0.5:
            msg = M.MAVLink_obstacle_distance_message(
                0, 0, [self.fz.rng.randint(0, 2000) for _ in range(72)], 5, 5, 1200, 0.0, 0.0, 12
            )
        return pack(self.fz.ap, msg)

    def truncated(self) -> tuple[bytes, str]:
        data = self._good_sample()
        return data[: self.fz.rng.randint(1, len(data) - 1)], NO_CHECK

    def bad_crc(self) -> tuple[bytes, str]:
        data = bytearray(self._good_sample())
        signed = data[0] == 0xFD and data[2] & 1
        end = len(data) - (13 if signed else 0)  # payload and CRC, not the signature
        i = self.fz.rng.randint(10, end - 1)
        data[i] ^= self.fz.rng.randint(1, 255)
        return bytes(data), link_drop("crc")

    def wrong_length(self) -> tuple[bytes, str]:
        data = bytearray(self._good_sample())
        shorter = self.fz.rng.random() < 0.5 and data[1] > 1
        lo, hi = (0, data[1] - 1) if shorter else (data[1] + 1, 255)
        data[1] = self.fz.rng.randint(lo, hi)
        # Shorter: the frame ends early, its CRC is read from the payload; the rest of
        # it is garbage, counted on its own (the oracle in ``feed`` checks that part).
        return bytes(data), link_drop("crc") if shorter else NO_CHECK

    def unknown_id(self) -> tuple[bytes, str]:
        payload = self.fz.rng.randbytes(self.fz.rng.randint(1, 40))
        msgid = self.fz.rng.choice([0xABCDE, 0xFFFFFF, 4999, 60000])
        header = struct.pack(
            "<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 1, 1, msgid & 0xFFFF, msgid >> 16
        )
        return header + payload + self.fz.rng.randbytes(2), link_drop("unknown_id")

    def bad_flags(self) -> tuple[bytes, str]:
        data = bytearray(self._good_sample())
        data[2] |= self.fz.rng.choice([0x02, 0x04, 0x80])
        return bytes(data), link_drop("bad_flags")

    def unsigned(self) -> tuple[bytes, str]:
        n, e = self.fz.local()
        msg = M.MAVLink_local_position_ned_message(self.fz.boot_ms, n + 3, e, 0, 0, 0, 0)
        return pack(self.fz.unsigned_ap, msg, v1=self.fz.rng.random() < 0.3), link_drop("unsigned")

    def bad_signature(self) -> tuple[bytes, str]:
        n, e = self.fz.local()
        msg = M.MAVLink_local_position_ned_message(self.fz.boot_ms, n + 3, e, 0, 0, 0, 0)
        return pack(self.fz.forger, msg), link_drop("bad_signature")

    def position_nan(self) -> tuple[bytes, str]:
        n, e = self.fz.local()
        fields = [n, e, 0.0, 0.0]
        fields[self.fz.rng.randint(0, 3)] = self._wf()
        msg = M.MAVLink_local_position_ned_message(
            self.fz.boot_ms, fields[0], fields[1], 0, fields[2], fields[3], 0
        )
        return self._from_ap(msg, service_drop("pose", "non_finite"))

    def position_10km(self) -> tuple[bytes, str]:
        n, e = self.fz.local()
        a = self.fz.rng.uniform(-math.pi, math.pi)
        far = M.MAVLink_local_position_ned_message(
            self.fz.boot_ms, n + 1e4 * math.cos(a), e + 1e4 * math.sin(a), 0, 0, 0, 0
        )
        gated = self.fz.service.pose.local_gate.ref is not None
        return self._from_ap(far, service_drop("pose", "implausible_jump") if gated else NO_CHECK)

    def position_fast(self) -> tuple[bytes, str]:
        n, e = self.fz.local()
        msg = M.MAVLink_local_position_ned_message(self.fz.boot_ms, n, e, 0, 1e3, -1e3, 0)
        return self._from_ap(msg, service_drop("pose", "implausible_velocity"))

    def time_backwards(self) -> tuple[bytes, str]:
        """time_boot_ms back by less than 1 s: reordering, not a reboot (a step of
        more is the daemon's reboot rule, exercised by the genuine reboots)."""
        # Frames are built before the tick's genuine ones are fed (in a random order):
        # by then the newest time seen is this tick's, and the last position's is
        # at least what it is now.
        last = self.fz.service.pose.local_ms
        n, e = self.fz.local()
        lo, hi = self.fz.boot_ms - 999, min(last or 0, self.fz.boot_ms) - 1
        # Checked only when the last position's time is of this boot (not during a
        # reboot's re-acquisition, when it still is the old boot's).
        usable = last is not None and 0 <= lo <= hi and last - 1000 <= lo
        t_ms = self.fz.rng.randint(lo, hi) if usable else 0
        msg = M.MAVLink_local_position_ned_message(t_ms, n, e, 0, 0, 0, 0)
        return self._from_ap(msg, service_drop("pose", "time_backwards") if t_ms else NO_CHECK)

    def attitude_nan(self) -> tuple[bytes, str]:
        yaw, rate = (self._wf(), 0.0) if self.fz.rng.random() < 0.5 else (self.fz.yaw, self._wf())
        msg = M.MAVLink_attitude_message(self.fz.boot_ms, 0, 0, yaw, 0, 0, rate)
        return self._from_ap(msg, service_drop("pose", "non_finite"))

    def attitude_range(self) -> tuple[bytes, str]:
        yaw = self.fz.rng.choice([100.0, -7.0, 3.4e38])
        rate = 0.0 if self.fz.rng.random() < 0.5 else self.fz.rng.choice([1e3, -60.0])
        if rate:
            yaw = self.fz.yaw
        msg = M.MAVLink_attitude_message(self.fz.boot_ms, 0, 0, yaw, 0, 0, rate)
        return self._from_ap(msg, service_drop("pose", "out_of_range"))

    def odd_but_valid(self) -> tuple[bytes, str]:
        """Values that are legal and must be taken (or ignored) without harm: a NaN
        in a field the service does not use, a reading at 0 m, UINT16_MAX, a
        DISTANCE_SENSOR beyond max ("nothing seen"), a scan of zeros."""
        ms, (n, e) = self.fz.boot_ms, self.fz.local()
        choice = self.fz.rng.randint(0, 4)
        if choice == 0:
            msg = M.MAVLink_local_position_ned_message(ms, n, e, math.nan, 0, 0, math.inf)
        elif choice == 1:
            msg = M.MAVLink_attitude_message(ms, math.nan, math.inf, self.fz.yaw, math.nan, 0, 0)
        elif choice == 2:
            msg = M.MAVLink_distance_sensor_message(ms, 0, RF_MAX_CM, 0, 0, 0, 0, 0)
        elif choice == 3:
            far = UINT16_MAX
            msg = M.MAVLink_distance_sensor_message(ms, RF_MIN_CM, RF_MAX_CM, far, 0, 0, 0, 0)
        else:
            msg = M.MAVLink_obstacle_distance_message(0, 0, [0] * 72, 5, 0, 1200, 0.0, 0.0, 12)
            return pack(self.fz.lidar, msg), NO_CHECK
        return pack(self.fz.ap, msg), NO_CHECK

    def _lidar_scan(self, increment: int, increment_f: float, offset: float) -> Any:
        return M.MAVLink_obstacle_distance_message(
            0, 0, [300] * 72, increment, 5, 1200, increment_f, offset, 12
        )

    def scan_increment_0(self) -> tuple[bytes, str]:
        return pack(self.fz.lidar, self._lidar_scan(0, 0.0, 0.0)), self._range_drop(
            "increment_zero"
        )

    def scan_nan(self) -> tuple[bytes, str]:
        if self.fz.rng.random() < 0.5:
            msg = self._lidar_scan(5, self._wf(), 0.0)
        else:
            msg = self._lidar_scan(5, 0.0, self._wf())
        return pack(self.fz.lidar, msg), self._range_drop("non_finite")

    def scan_no_data(self) -> tuple[bytes, str]:
        msg = M.MAVLink_obstacle_distance_message(0, 0, [UINT16_MAX] * 72, 5, 5, 1200, 0.0, 0.0, 12)
        return pack(self.fz.lidar, msg), self._range_drop("no_data")

    def range_orientation(self) -> tuple[bytes, str]:
        orientation = self.fz.rng.choice([1, 2, 4, 7, 8, 24, 25, 100, 255])
        msg = M.MAVLink_distance_sensor_message(self.fz.boot_ms, 20, 700, 100, 0, 0, orientation, 0)
        return self._from_ap(msg, self._range_drop("unconfigured_orientation"))

    def range_out_of_range(self) -> tuple[bytes, str]:
        cm, lo, hi = self.fz.rng.choice([(0, 20, 700), (10, 20, 700), (300, 500, 100)])
        msg = M.MAVLink_distance_sensor_message(self.fz.boot_ms, lo, hi, cm, 0, 0, 0, 0)
        return self._from_ap(msg, self._range_drop("out_of_range"))

    def range_invalid_signal(self) -> tuple[bytes, str]:
        msg = M.MAVLink_distance_sensor_message(
            self.fz.boot_ms, 20, 700, 100, 0, 0, 0, 0, signal_quality=1
        )
        return self._from_ap(msg, self._range_drop("invalid_signal"))

    def other_system(self) -> tuple[bytes, str]:
        enc = self.fz.rng.choice([self.fz.other_vehicle, self.fz.gcs])
        return self._intruder(
            enc, self._intruder_message(), service_drop("ignored", "other_system")
        )

    def _intruder_message(self) -> Any:
        ms, (n, e) = self.fz.boot_ms, self.fz.local()
        choice = self.fz.rng.randint(0, 3)
        if choice == 0:
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # "disarmed, in HOLD": would stop us
            return M.MAVLink_heartbeat_message(10, 3, base, 4, M.MAV_STATE_ACTIVE, 3)
        if choice == 1:
            return M.MAVLink_local_position_ned_message(ms, n + 50, e, 0, 0, 0, 0)
        if choice == 2:  # a spoofed wall right ahead
            return M.MAVLink_obstacle_distance_message(0, 0, [40] * 72, 5, 5, 1200, 0, 0, 12)
        return M.MAVLink_distance_sensor_message(ms, 20, 700, 30, 0, 0, 0, 0)

    def second_autopilot(self) -> tuple[bytes, str]:
        """Our system id, another component: its heartbeat claims to be an autopilot
        ("other_autopilot"); its pose is another component's ("other_component"); its
        ranges come from a component no sensor is configured for ("range_component")."""
        msg = self._intruder_message() if self.fz.rng.random() < 0.5 else None
        if msg is None or msg.get_type() == "HEARTBEAT":
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            hb = M.MAVLink_heartbeat_message(10, 3, base, 4, M.MAV_STATE_ACTIVE, 3)
            return self._intruder(
                self.fz.second_ap, msg or hb, service_drop("ignored", "other_autopilot")
            )
        if msg.get_type() == "LOCAL_POSITION_NED":
            return self._intruder(
                self.fz.second_ap, msg, service_drop("ignored", "other_component")
            )
        check = self._range_drop("")
        if check.endswith("range:"):
            check = service_drop("ignored", "range_component")
        return self._intruder(self.fz.second_ap, msg, check)

    def ack_for_another(self) -> tuple[bytes, str]:
        ack = M.MAVLink_command_ack_message(511, 0, 0, 0, 255, 190)
        return self._from_ap(ack, service_drop("ignored", "ack_for_another"))


# Relative frequencies of the hostile kinds. Link-level damage dominates, as on a
# noisy serial line; every kind gets thousands of frames in a million.
HOSTILE_WEIGHTS: dict[str, float] = {
    "garbage": 10,
    "truncated": 5,
    "bad_crc": 8,
    "wrong_length": 5,
    "unknown_id": 4,
    "bad_flags": 3,
    "unsigned": 4,
    "bad_signature": 4,
    "position_nan": 3,
    "position_10km": 3,
    "position_fast": 1,
    "time_backwards": 2,
    "attitude_nan": 2,
    "attitude_range": 1,
    "odd_but_valid": 3,
    "scan_increment_0": 2,
    "scan_nan": 2,
    "scan_no_data": 1,
    "range_orientation": 2,
    "range_out_of_range": 2,
    "range_invalid_signal": 1,
    "other_system": 4,
    "second_autopilot": 3,
    "ack_for_another": 1,
}
