"""Byte-level fuzz of the service's receive path: ``python -m smz_rover.bench fuzz``.

A real :class:`Service` with a real :class:`MavLink` codec (no socket: bytes go
straight into the link's parser, as a datagram's would) drives a toy vehicle around
a closed loop with a pillar on it, while a seeded generator mixes into the genuine
stream: garbage bytes, truncated frames, bad CRCs, wrong lengths, unknown ids and
flags, unsigned and forged frames (with signing), intruders (other systems, a second
"autopilot", a ground station spoofing ranges) and valid frames with hostile values
(NaN and infinity, out-of-range orientations, zero and UINT16_MAX distances,
increment 0, time going backwards, a position 10 km away). Rarely, the genuine
autopilot resets its EKF (the position jumps) or reboots.

Checked for every frame: nothing raises, and the codec counts exactly the drops and
delivers exactly the messages that its parser makes of the bytes (a twin parser from
the same state, ``Fuzzer._oracle``). Every bad frame is generated with the reason it
must be dropped for; fed on a clean parser, it is dropped and counted once for that
reason (link ``rx_bad``, service ``ignored``, pose/range ``dropped``), and the pose
and readings are unchanged; fed while a partial frame is buffered, it is swallowed,
and nothing but the codec's counted drops follows from it. For every setpoint
the service sends: finite, u >= 0, within the wheel limits (``within_wheel_limits``
leaves it unchanged), and zero while a position jump is being re-acquired.
"""

from __future__ import annotations

import argparse
import copy
import logging
import math
import random
import time
import traceback
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.bench.fuzz_frames import (
    GUIDED,
    HOSTILE_WEIGHTS,
    KEY,
    LIDAR_COMP,
    LIDAR_MAX_CM,
    LINK,
    NO_CHECK,
    ORIGIN,
    PERIOD_S,
    PILLAR,
    RF_MAX_CM,
    RF_MIN_CM,
    WRONG_KEY,
    HostileFrames,
    encoder,
    link_drop,
    packer,
    service_drop,
)
from smz_rover.config import Config, parse_config
from smz_rover.core.law import within_wheel_limits
from smz_rover.mavlink.link import MavLink
from smz_rover.service.clock import LockstepClock
from smz_rover.service.daemon import Service
from smz_rover.service.sensing import EARTH_RADIUS_M, JUMP_SLACK_M

__all__ = ["HOSTILE_WEIGHTS", "Fuzzer", "format_report", "link_drop", "main", "service_drop"]

CONFIG_DOC: dict[str, Any] = {
    "path": {
        "waypoints": [[0, 0], [0, 20], [20, 20], [20, 0]],
        "closed": True,
        "fillet_radius_m": 2.0,
    },
    "sensors": {
        "lidar": {"component_id": LIDAR_COMP, "frame": "body"},
        "rangefinders": [{"orientation": 0, "min_range_m": 0.2, "max_range_m": 7.0}],
    },
    "service": {"engage": "wait"},
}


def fuzz_config() -> Config:
    return parse_config(CONFIG_DOC, "fuzz")


class _ManualClock(LockstepClock):
    """The harness owns time: the autopilot's TIMESYNC and time_boot_ms (hostile
    here) move nothing, as with the monotonic clock in production."""

    def observe_timesync(self, sender_time_s: float) -> None:
        return


class CheckingLink(MavLink):
    """A MavLink whose sending side checks every setpoint instead of transmitting."""

    def __init__(self, service: Service, **kw: Any) -> None:
        mcfg = service.cfg.mavlink
        super().__init__(
            "udpin:127.0.0.1:0",
            source_system=mcfg.system_id,
            source_component=mcfg.component_id,
            on_message=service.on_message,
            **kw,
        )
        self._up = True  # never opened: sending only packs and checks
        self.service = service
        self.vehicle = service.params.vehicle
        self.setpoints = 0
        self.moving = 0
        self.last = (0.0, 0.0)  # (u, r) last sent: the toy vehicle follows it
        self.violations: list[str] = []

    def send(self, msg: Any) -> bool:
        msg.pack(self.mav)  # an encoding error (a field out of range) raises, as on a link
        self.mav.seq = (self.mav.seq + 1) % 256
        self.stats.tx_msgs += 1
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            self._check(float(msg.vx), -float(msg.yaw_rate))
        return True

    def _check(self, u: float, r: float) -> None:
        self.setpoints += 1
        bad = ""
        if not (math.isfinite(u) and math.isfinite(r)):
            bad = "non-finite"
        elif u < 0.0:
            bad = "reversing"
        elif within_wheel_limits(u, r, self.vehicle)[2]:
            bad = "beyond the wheel limits"
        elif (u or r) and self.service.pose.jump_pending:
            bad = "motion while a position jump is being re-acquired"
        if bad:
            self.violations.append(f"setpoint {self.setpoints}: u={u!r} r={r!r}: {bad}")
            u, r = 0.0, 0.0
        if u or r:
            self.moving += 1
        self.last = (u, r)


@dataclass
class FuzzReport:
    seed: int
    signing: bool
    frames: int = 0
    ticks: int = 0
    by_kind: Counter[str] = field(default_factory=Counter)
    checked: int = 0  # bad frames fed on a clean parser: dropped for their own reason
    checked_behind_partial: int = 0  # bad frames swallowed by a partial frame, checked
    crc_collisions: int = 0  # corrupted frames that the CRC let through as valid
    unaccounted: Counter[str] = field(default_factory=Counter)  # kinds that failed it
    examples: list[str] = field(default_factory=list)
    exceptions: int = 0
    first_traceback: str = ""
    setpoints: int = 0
    moving_setpoints: int = 0
    violations: list[str] = field(default_factory=list)
    resets: int = 0  # genuine EKF resets and reboots injected
    reacquired: int = 0
    max_reacquire_ticks: int = 0
    distance_m: float = 0.0
    rx_bad: dict[str, int] = field(default_factory=dict)
    ignored: dict[str, int] = field(default_factory=dict)
    pose_dropped: dict[str, int] = field(default_factory=dict)
    range_dropped: dict[str, int] = field(default_factory=dict)
    guidance_faults: int = 0
    elapsed_s: float = 0.0

    @property
    def ok(self) -> bool:
        return not (
            self.exceptions
            or self.unaccounted
            or self.violations
            or self.guidance_faults
            or self.rx_bad.get("callback_error", 0)
            or self.rx_bad.get("parser_exception", 0)
        )


TRACE_HEAD, TRACE_TAIL = 60, 20  # positions kept in a reset's trace: first, last


@dataclass
class ResetTrace:
    """One genuine EKF reset or reboot, and the positions the service saw after it
    (``--trace-resets``): the first ``TRACE_HEAD`` and the last ``TRACE_TAIL`` before
    the next event, each with the gate's verdict and state."""

    index: int
    tick: int
    kind: str  # "ekf" or "reboot"
    step_m: float
    allowed_m: float
    counted: bool  # must be re-acquired before the next event
    reacquired_tick: int | None = None
    head: list[str] = field(default_factory=list)
    tail: deque[str] = field(default_factory=lambda: deque(maxlen=TRACE_TAIL))
    seen: int = 0

    def add(self, line: str) -> None:
        self.seen += 1
        if len(self.head) < TRACE_HEAD:
            self.head.append(line)
        else:
            self.tail.append(line)

    def summary(self) -> str:
        took = "-" if self.reacquired_tick is None else str(self.reacquired_tick - self.tick)
        return (
            f"reset {self.index} at tick {self.tick} ({self.kind}): step {self.step_m:.2f} m "
            f"(bound {self.allowed_m:.2f} m), {'counted' if self.counted else 'not counted'}, "
            f"re-acquired after {took} ticks"
        )

    def lines(self) -> list[str]:
        out = [self.summary(), *(f"    {x}" for x in self.head)]
        if self.seen > len(self.head) + len(self.tail):
            out.append(f"    ... {self.seen - len(self.head) - len(self.tail)} more ...")
        return out + [f"    {x}" for x in self.tail]


def _gate_state(gate: Any) -> str:
    def p(x: tuple[float, float, float] | None) -> str:
        return "-" if x is None else f"({x[0]:.2f},{x[1]:.2f} @{x[2]:.2f})"

    return (
        f"ref {p(gate.ref)} cand {p(gate.candidate)} n={gate.count} "
        f"challenger {p(gate.challenger)} n={gate.challenger_count}"
    )


def _ray_to_pillar(n: float, e: float, bearing_ned: float) -> float:
    """Distance (m) from (n, e) along a bearing (clockwise from north) to the pillar."""
    pn, pe, radius = PILLAR
    dn, de = math.cos(bearing_ned), math.sin(bearing_ned)
    fn, fe = pn - n, pe - e
    along = fn * dn + fe * de
    across2 = fn * fn + fe * fe - along * along
    if along <= 0.0 or across2 > radius * radius:
        return math.inf
    return along - math.sqrt(radius * radius - across2)


def _cm(d: float, max_cm: int) -> int:
    """A range in cm as a sensor reports it: max + 1 when nothing is in reach."""
    # Inside the pillar (the toy vehicle has no collisions) a sensor reads 0.
    return round(max(d, 0.0) * 100) if d * 100 <= max_cm else max_cm + 1


class Fuzzer:
    """One seeded fuzz run. ``run(frames)`` feeds at least that many frames."""

    def __init__(
        self,
        seed: int,
        *,
        signing: bool = False,
        hostile_per_tick: float = 6.0,
        events_every: tuple[int, int] = (1500, 2500),
        trace_resets: bool = False,
    ) -> None:
        self.rng = random.Random(seed)
        self.report = FuzzReport(seed, signing)
        self.signing = signing
        self.hostile_per_tick = hostile_per_tick
        self.cfg = fuzz_config()
        # Quiet: hostile input makes the service log (rate-limited) warnings by design.
        quiet = logging.getLogger("smz_rover.bench.fuzz.service")
        quiet.disabled = True
        service = Service(self.cfg, logger=quiet)
        self.clock = _ManualClock()
        service.clock = self.clock
        key = KEY if signing else None
        self.link = CheckingLink(service, signing_key=key, require_signing=signing)
        service.ap.link = self.link
        self.service = service
        service.load_configured_path()
        self.clock.advance_to(0.0)
        service.start_chores(PERIOD_S)

        self.ap = encoder(1, 1, key)
        self.lidar = encoder(1, LIDAR_COMP, key)
        # Intruders never hold the key.
        self.second_ap = encoder(1, 42, None)
        self.other_vehicle = encoder(2, 1, None)
        self.gcs = encoder(255, 190, None)
        self.forger = encoder(1, 1, WRONG_KEY)
        self.unsigned_ap = encoder(1, 1, None)

        # The toy vehicle: truth in a world frame; the autopilot reports it in its local
        # frame, truth - offset (an EKF reset or a reboot moves the offset).
        self.k = 0
        self.north, self.east, self.yaw = 0.0, 0.0, math.pi / 2
        self.offset = (0.0, 0.0)
        self.boot_t0 = -5.0  # time_boot_ms = 5 s at the start
        self.events_every = events_every  # ticks between genuine EKF resets / reboots
        self.next_event = self.rng.randint(*events_every)
        self.reset_at: int | None = None
        self.reacquired_seen = 0
        self._feeding = ""  # the kind of the frame being fed (for the reset trace)
        self.traces: list[ResetTrace] = []
        self.trace_resets = trace_resets
        if trace_resets:
            self._trace_positions()

        self.hostile = HostileFrames(self)
        self._kinds: list[tuple[str, Callable[[], tuple[bytes, str]]]] = []
        weights: list[float] = []
        for name, weight in HOSTILE_WEIGHTS.items():
            if name in ("unsigned", "bad_signature") and not signing:
                continue
            self._kinds.append((name, self.hostile.builder(name)))
            weights.append(weight)
        self._cum = [sum(weights[: i + 1]) for i in range(len(weights))]

    # -- bookkeeping ----------------------------------------------------------------

    def _trace_positions(self) -> None:
        """Wrap the pose tracker's position handlers: each call after a genuine event
        is recorded in the current reset's trace (time, frame kind, position, verdict,
        drop reason, gate state)."""
        pose = self.service.pose
        for name, gate in (
            ("on_local_position", pose.local_gate),
            ("on_global_position", pose.global_gate),
        ):
            inner = getattr(pose, name)

            def traced(msg: Any, now: float, inner: Any = inner, gate: Any = gate) -> bool:
                before = Counter(pose.dropped)
                took = bool(inner(msg, now))
                if self.traces and self.traces[-1].reacquired_tick is None:
                    why = ",".join((pose.dropped - before).keys()) or ("taken" if took else "-")
                    src = "LPN" if gate is pose.local_gate else "GPI"
                    where = (
                        f"{float(msg.x):.2f},{float(msg.y):.2f}"
                        if src == "LPN"
                        else f"{msg.lat},{msg.lon}"
                    )
                    self.traces[-1].add(
                        f"k={self.k} t={now:.2f} {src} {self._feeding} ms={msg.time_boot_ms} "
                        f"({where}) -> {why}; {_gate_state(gate)}"
                    )
                return took

            setattr(pose, name, traced)

    def _counts(self) -> tuple[dict[str, int], ...]:
        """Every drop counter (rx_bad, ignored, pose, range), copied (cheap: compared
        as they are, merged by ``_delta`` only when they differ)."""
        s = self.service
        return (
            dict(self.link.stats.rx_bad),
            dict(s.counters.ignored),
            dict(s.pose.dropped),
            dict(s.ranges.decode.dropped),
        )

    @staticmethod
    def _delta(
        before: tuple[dict[str, int], ...], after: tuple[dict[str, int], ...]
    ) -> Counter[str]:
        """What changed between two ``_counts``, as "counter:reason" -> by how much."""
        out: Counter[str] = Counter()
        if before == after:
            return out
        names = ("rx_bad", "ignored", "pose", "range")
        for name, old, new in zip(names, before, after, strict=True):
            for reason in old.keys() | new.keys():
                change = new.get(reason, 0) - old.get(reason, 0)
                if change:
                    out[f"{name}:{reason}"] = change
        return out

    def _oracle(self, data: bytes) -> tuple[Counter[str], int] | None:
        """What the codec's parser makes of ``data`` from its present state (a partial
        frame included), on a twin: (rx_bad reasons it must count, good messages it
        must deliver). None if the twin's parser raised (the link counts that itself)."""
        mav = self.link.mav
        twin = copy.copy(mav)
        twin.buf = bytearray(mav.buf)
        twin.signing = copy.copy(mav.signing)
        twin.signing.stream_timestamps = dict(mav.signing.stream_timestamps)
        drops: Counter[str] = Counter()
        good = 0
        try:
            msg = twin.parse_char(data)
            while msg is not None:
                if isinstance(msg, M.MAVLink_bad_data):
                    drops[f"rx_bad:{MavLink._classify(msg)}"] += 1
                elif isinstance(msg, M.MAVLink_unknown):
                    drops["rx_bad:unknown_id"] += 1
                else:
                    good += 1
                msg = twin.parse_char(b"")
        except Exception:
            return None
        return drops, good

    def _snapshot(self) -> tuple[Any, ...]:
        p, r = self.service.pose, self.service.ranges
        return (
            p.north, p.east, p.yaw, p.v_north, p.v_east, p.yaw_rate,
            p.local_t, p.attitude_t, p.global_t, p.global_ne, p.global_hdg,
            r.lidar_t, tuple(sorted(r.rangefinder_t.items())),
            self.service.ap.mode, self.service.ap.armed, self.service.ap.heartbeat_t,
        )  # fmt: skip

    def feed(self, kind: str, data: bytes, check: str) -> None:
        """Feed one frame and check what became of it.

        Every frame: the codec counts exactly the drops, by reason, and delivers
        exactly the messages its parser makes of these bytes from its present state
        (``_oracle``). A bad frame (``check``) fed on a clean parser: dropped for its
        own reason (``link_drop`` / ``service_drop``), counted once, and the pose,
        readings and autopilot state unchanged. A bad frame fed while a partial frame
        is buffered is swallowed by it: the drops its bytes cause are the oracle's,
        and unless its parser delivered a message, no service counter moves and the
        state is unchanged.
        """
        rep = self.report
        rep.frames += 1
        rep.by_kind[kind] += 1
        self._feeding = kind
        clean = self.link.mav.buf_len() == 0  # no partial frame left to swallow this one
        # A genuine frame on a clean parser is one message, delivered, nothing dropped;
        # any other frame is what the twin parser makes of it.
        genuine = kind == "genuine" and clean
        predicted = (Counter(), 1) if genuine else self._oracle(data)
        before = self._counts()
        msgs = self.link.stats.rx_msgs
        snap = self._snapshot() if check else None
        try:
            self.link._feed(data)
        except Exception:  # what the test is for: must never happen
            rep.exceptions += 1
            if not rep.first_traceback:
                rep.first_traceback = traceback.format_exc()
            return
        after = self._counts()
        delta = self._delta(before, after)
        link_delta = Counter({k: n for k, n in delta.items() if k.startswith("rx_bad:")})
        service_delta = delta - link_delta
        delivered = self.link.stats.rx_msgs - msgs
        if predicted is not None and (link_delta, delivered) != predicted:
            self._unaccounted(f"codec:{kind}", data, f"{dict(link_delta)} vs {predicted}")
            return
        if not check:
            return
        unchanged = self._snapshot() == snap
        if not clean:
            rep.checked_behind_partial += 1
            if delivered == 0 and (service_delta or not unchanged):
                self._unaccounted(kind, data, f"swallowed, yet {dict(service_delta)}")
            return
        rep.checked += 1
        where, counter, reason = check.split(":", 2)
        expected = f"{counter}:{reason}"
        if where == LINK and delivered:
            # A corrupted frame whose 16-bit CRC still matches (1 in 65536): it is a
            # valid frame now, and the service's own checks apply to it.
            rep.crc_collisions += 1
            return
        if where == LINK:
            # Its own reason at least once (a frame cut short leaves garbage, counted
            # too, as the oracle said); nothing reached the service.
            good = link_delta[expected] >= 1 and not service_delta and delivered == 0
        else:
            good = delta == Counter({expected: 1}) and delivered == 1
        if not (good and unchanged):
            self._unaccounted(kind, data, f"expected {expected}, got {dict(delta)}")

    def _unaccounted(self, kind: str, data: bytes, why: str) -> None:
        self.report.unaccounted[kind] += 1
        if len(self.report.examples) < 10:
            self.report.examples.append(f"{kind}: {why}: {data.hex()}")

    # -- the genuine vehicle ----------------------------------------------------------

    @property
    def t(self) -> float:
        return self.k * PERIOD_S

    @property
    def boot_ms(self) -> int:
        return int((self.t - self.boot_t0) * 1000) & 0xFFFFFFFF

    def local(self) -> tuple[float, float]:
        return self.north - self.offset[0], self.east - self.offset[1]

    def _integrate(self) -> None:
        u, r = self.link.last
        yaw_rate = -r  # NED, clockwise
        self.yaw = (self.yaw + yaw_rate * PERIOD_S + math.pi) % (2 * math.pi) - math.pi
        self.north += u * math.cos(self.yaw) * PERIOD_S
        self.east += u * math.sin(self.yaw) * PERIOD_S
        self.report.distance_m += abs(u) * PERIOD_S

    def _genuine_event(self) -> None:
        """An EKF reset (the local frame shifts 5-50 m) or a reboot (time_boot_ms
        restarts, the local origin moves to where the vehicle is)."""
        self.next_event = self.k + self.rng.randint(*self.events_every)
        self.report.resets += 1
        before = self.local()
        kind = "ekf" if self.rng.random() < 0.5 else "reboot"
        if kind == "ekf":
            d, a = self.rng.uniform(5.0, 50.0), self.rng.uniform(-math.pi, math.pi)
            self.offset = (self.offset[0] + d * math.cos(a), self.offset[1] + d * math.sin(a))
        else:
            self.boot_t0 = self.t - 3.0
            self.offset = (self.north - self.rng.uniform(-1, 1), self.east)
        if self.reset_at is not None:
            self.report.unaccounted["reset_not_reacquired"] += 1
        # A small step (a reboot near the old origin) may pass the jump gate as it is;
        # one beyond what the vehicle does in half a second must be re-acquired before
        # the next event.
        step = math.hypot(self.local()[0] - before[0], self.local()[1] - before[1])
        allowed = JUMP_SLACK_M + self.service.pose.max_speed * 0.5
        self.reset_at = self.k if step > allowed else None
        if self.trace_resets:
            self.traces.append(
                ResetTrace(self.report.resets, self.k, kind, step, allowed, step > allowed)
            )

    def genuine(self) -> list[tuple[Any, Any]]:
        """This tick's genuine messages, with their encoders (packed when fed: signing
        timestamps must grow in the order the frames arrive)."""
        ap, ms = self.ap, self.boot_ms
        n, e = self.local()
        u, r = self.link.last
        out: list[tuple[Any, Any]] = []
        if self.k % 20 == 1:
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED
            hb = M.MAVLink_heartbeat_message(10, 3, base, GUIDED, M.MAV_STATE_ACTIVE, 3)
            out.append((ap, hb))
            lat_e7, lon_e7 = (round(x * 1e7) for x in ORIGIN)
            out.append((ap, M.MAVLink_gps_global_origin_message(lat_e7, lon_e7, 0)))
        vn, ve = u * math.cos(self.yaw), u * math.sin(self.yaw)
        out.append((ap, M.MAVLink_local_position_ned_message(ms, n, e, 0.0, vn, ve, 0.0)))
        out.append((ap, M.MAVLink_attitude_message(ms, 0.0, 0.0, self.yaw, 0.0, 0.0, -r)))
        if self.k % 4 == 0:
            lat = ORIGIN[0] + math.degrees(n / EARTH_RADIUS_M)
            lon = ORIGIN[1] + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(ORIGIN[0]))))
            hdg = round(math.degrees(self.yaw) % 360.0 * 100) % 36000
            gpi = M.MAVLink_global_position_int_message(
                ms, round(lat * 1e7), round(lon * 1e7), 0, 0, 0, 0, 0, hdg
            )
            out.append((ap, gpi))
        if self.k % 2 == 0:
            distances = []
            for i in range(72):
                d = _ray_to_pillar(self.north, self.east, self.yaw + math.radians(5 * i))
                distances.append(_cm(d, LIDAR_MAX_CM))
            od = M.MAVLink_obstacle_distance_message(
                ms * 1000, 0, distances, 5, 5, LIDAR_MAX_CM, 5.0, 0.0, 12
            )
            out.append((self.lidar, od))
            d = _ray_to_pillar(self.north, self.east, self.yaw)
            cm = _cm(d, RF_MAX_CM)
            ds = M.MAVLink_distance_sensor_message(ms, RF_MIN_CM, RF_MAX_CM, cm, 0, 0, 0, 0)
            out.append((ap, ds))
        return out

    # -- the run ----------------------------------------------------------------------

    def tick(self) -> None:
        self.k += 1
        self.report.ticks += 1
        self._integrate()
        try:
            self.clock.advance_to(self.t)  # deadline ticks, heartbeats, housekeeping
        except Exception:
            self.report.exceptions += 1
            if not self.report.first_traceback:
                self.report.first_traceback = traceback.format_exc()
        event = self.k >= self.next_event
        if event:
            self._genuine_event()
        # A reboot not yet seen by the service (its first frames were swallowed by a
        # truncated one): the next frame with this boot's time, hostile or not, is the
        # one that reveals it.
        event = event or (self.service.ap.last_boot_ms or 0) > self.boot_ms + 1000
        plan: list[tuple[str, Callable[[], tuple[bytes, str]]]] = [
            ("genuine", packer(enc, msg)) for enc, msg in self.genuine()
        ]
        count = min(int(self.rng.expovariate(1.0 / self.hostile_per_tick)), 60)
        for _ in range(count):
            plan.insert(self.rng.randint(0, len(plan)), self._pick())
        for name, build in plan:
            data, check = build()  # built in feed order, on the state as it is now
            # A hostile frame can be the first to carry a reboot's new time_boot_ms:
            # then the reboot is (rightly) detected on it, and its check does not apply.
            self.feed(name, data, NO_CHECK if event else check)
        pose = self.service.pose
        if pose.reacquired != self.reacquired_seen:
            self.reacquired_seen = pose.reacquired
            if self.traces and self.traces[-1].reacquired_tick is None:
                self.traces[-1].reacquired_tick = self.k
            if self.reset_at is not None:
                took = self.k - self.reset_at
                self.report.max_reacquire_ticks = max(self.report.max_reacquire_ticks, took)
                self.reset_at = None

    def _pick(self) -> tuple[str, Callable[[], tuple[bytes, str]]]:
        x = self.rng.random() * self._cum[-1]
        for (name, build), edge in zip(self._kinds, self._cum, strict=True):
            if x < edge:
                return name, build
        return self._kinds[-1]

    def run(self, frames: int) -> FuzzReport:
        t0 = time.perf_counter()
        while self.report.frames < frames:
            self.tick()
        return self.finish(time.perf_counter() - t0)

    def finish(self, elapsed_s: float) -> FuzzReport:
        rep, s = self.report, self.service
        rep.elapsed_s = elapsed_s
        rep.setpoints, rep.moving_setpoints = self.link.setpoints, self.link.moving
        rep.violations = list(self.link.violations)
        rep.reacquired = s.pose.reacquired
        rep.rx_bad = dict(self.link.stats.rx_bad)
        rep.ignored = dict(s.counters.ignored)
        rep.pose_dropped = dict(s.pose.dropped)
        rep.range_dropped = dict(s.ranges.decode.dropped)
        rep.guidance_faults = s.counters.guidance_faults
        return rep


def format_report(rep: FuzzReport) -> str:
    def table(title: str, counts: dict[str, int] | Counter[str]) -> list[str]:
        lines = [f"{title}:"]
        for key, value in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])):
            lines.append(f"  {key:<28} {value:>9}")
        return lines

    rate = rep.frames / rep.elapsed_s if rep.elapsed_s else 0.0
    lines = [
        f"fuzz: seed {rep.seed}, signing {'required' if rep.signing else 'off'}: "
        f"{rep.frames} frames in {rep.elapsed_s:.1f} s ({rate:,.0f} frames/s), "
        f"{rep.ticks} ticks ({rep.ticks * PERIOD_S:.0f} s of vehicle time)",
        *table("frames fed, by kind", rep.by_kind),
        *table("link rx_bad (codec drops), by reason", rep.rx_bad),
        *table("service ignored, by reason", rep.ignored),
        *table("pose dropped, by reason", rep.pose_dropped),
        *table("range dropped, by reason", rep.range_dropped),
        f"bad frames whose drop was verified one by one: {rep.checked} by their reason, "
        f"{rep.checked_behind_partial} swallowed by a partial frame; "
        f"unaccounted: {sum(rep.unaccounted.values())} {dict(rep.unaccounted) or ''}; "
        f"corrupted frames passing the 16-bit CRC: {rep.crc_collisions}",
        f"setpoints checked: {rep.setpoints} ({rep.moving_setpoints} moving), "
        f"violations: {len(rep.violations)}; distance driven: {rep.distance_m:.0f} m",
        f"genuine EKF resets/reboots: {rep.resets}, pose re-acquisitions: {rep.reacquired}, "
        f"slowest re-acquisition: {rep.max_reacquire_ticks} ticks",
        f"exceptions: {rep.exceptions}, guidance faults: {rep.guidance_faults}, "
        f"callback errors: {rep.rx_bad.get('callback_error', 0)}",
        "result: " + ("OK" if rep.ok else "FAILED"),
    ]
    lines += [f"  example: {x}" for x in rep.examples[:5]]
    lines += [f"  violation: {x}" for x in rep.violations[:5]]
    if rep.first_traceback:
        lines.append(rep.first_traceback)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m smz_rover.bench fuzz")
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--signing", action="store_true", help="require signing; genuine frames are signed"
    )
    parser.add_argument(
        "--trace-resets",
        action="store_true",
        help="one line per genuine EKF reset/reboot; the positions after any that was "
        "not re-acquired",
    )
    args = parser.parse_args(argv)
    fuzzer = Fuzzer(args.seed, signing=args.signing, trace_resets=args.trace_resets)
    rep = fuzzer.run(args.frames)
    for tr in fuzzer.traces:
        print("\n".join(tr.lines()) if tr.counted and tr.reacquired_tick is None else tr.summary())
    print(format_report(rep))
    return 0 if rep.ok else 1
