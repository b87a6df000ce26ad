"""Shared helpers of the service tests: configs, processes, ptys, the instrumented simulator.

Nothing here sleeps to synchronise: every wait is on a future, an event or a condition
polled every few milliseconds, each with a deadline.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import math
import os
import select
import socket
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pymavlink.dialects.v20 import ardupilotmega as mavlink

import smz_rover.sim.run as sim_run
from smz_rover.config import Config, load_config
from smz_rover.core.guidance import Command
from smz_rover.mavlink.link import MavLink
from smz_rover.service.daemon import Service
from smz_rover.service.supervisor import Decision
from smz_rover.sim.autopilot import Autopilot
from smz_rover.sim.faults import Fault, FaultSchedule
from smz_rover.world.model import Scenario, load_scenario

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "sitl" / "scenarios"
PY = sys.executable
EPS = 1e-6
POSE_IDS = (
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
)


def free_udp_port() -> int:
    """A loopback UDP port nobody uses right now (bind port 0, read it, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def scenario(name: str) -> Scenario:
    return load_scenario(SCENARIOS / f"{name}.yaml")


def service_config(
    sc: Scenario,
    endpoint: str,
    *,
    service: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A service config document with the scenario's vehicle/guidance/sensors/path blocks,
    as a user would write it for this rover (and as ``sc.config()`` builds it)."""
    cfg = sc.config()
    doc: dict[str, Any] = {
        "vehicle": cfg.vehicle.model_dump(mode="json"),
        "guidance": cfg.guidance.model_dump(mode="json"),
        "sensors": cfg.sensors.model_dump(mode="json"),
        "path": cfg.path.model_dump(mode="json"),
        "mavlink": {"endpoint": endpoint},
        "service": {"engage": "auto", "arm_at_start": True, "on_end": "hold", **(service or {})},
    }
    return doc


def write_config(doc: dict[str, Any], path: Path) -> Path:
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    load_config(path)  # the file must be valid as written, or the test itself is wrong
    return path


def config_from(doc: dict[str, Any], tmp: Path) -> Config:
    return load_config(write_config(doc, tmp / "service.yaml"))


async def wait_until(
    cond: Callable[[], bool], timeout: float, what: str, poll_s: float = 0.002
) -> None:
    """Poll ``cond`` every few ms until it holds; AssertionError after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(poll_s)


def wait_until_sync(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.002)


# -- the simulator's ground truth -----------------------------------------------------


@dataclass
class TruthSummary:
    rows: int
    min_clearance_m: float
    max_wheel_ratio: float
    collided: bool
    final_north: float
    final_east: float
    final_mode: str


def read_truth_csv(path: Path, w_max: float) -> TruthSummary:
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert rows, f"{path}: no truth rows"
    return TruthSummary(
        rows=len(rows),
        min_clearance_m=min(float(r["clearance"]) for r in rows),
        max_wheel_ratio=max(max(abs(float(r["w_left"])), abs(float(r["w_right"]))) for r in rows)
        / w_max,
        collided=any(r["collided"] == "1" for r in rows),
        final_north=float(rows[-1]["north"]),
        final_east=float(rows[-1]["east"]),
        final_mode=rows[-1]["mode"],
    )


def distance_to_goal(sc: Scenario, north: float, east: float) -> float:
    gn, ge = sc.path.waypoints[-1]
    return math.hypot(north - gn, east - ge)


def at_goal(ap: Autopilot, sc: Scenario) -> float:
    """The run ended at the goal without a collision (truth); its minimum clearance."""
    assert ap.collision is None, f"collision {ap.collision}"
    v = ap.vehicle
    assert distance_to_goal(sc, v.north, v.east) <= sc.guidance.goal_tolerance_m + 0.2
    return min(r.clearance for r in ap.truth)


# -- processes --------------------------------------------------------------------------


def smz_rover_cmd(*args: str) -> list[str]:
    return [PY, "-m", "smz_rover", *args]


@contextlib.contextmanager
def process(
    args: list[str], log: Path, env: dict[str, str] | None = None
) -> Iterator[subprocess.Popen[bytes]]:
    """A child process with its output in ``log``; killed (by pid) if still running at exit."""
    with log.open("wb") as out:
        proc = subprocess.Popen(
            args, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=REPO, start_new_session=True
        )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def tail(path: Path, lines: int = 40) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


# -- a serial line between two processes ------------------------------------------------


class PtyPair:
    """Two pseudo-terminals whose masters are bridged in a thread: a null-modem cable.

    Each process opens one slave (``/dev/pts/N``), as it would open /dev/ttyAMA0. The
    test keeps both slaves open too, so the line never hangs up while a process
    restarts, and sets them raw first, so no byte is echoed or translated before
    pyserial configures the port.
    """

    def __init__(self) -> None:
        self._fds: list[int] = []
        self.masters: list[int] = []
        self.paths: list[str] = []
        for _ in range(2):
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            self._fds += [master, slave]
            self.masters.append(master)
            self.paths.append(os.ttyname(slave))
        self.bytes = [0, 0]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._bridge, name="pty-bridge", daemon=True)
        self._thread.start()

    def _bridge(self) -> None:
        pending = [bytearray(), bytearray()]  # bytes waiting to be written to master i
        a, b = self.masters
        towards = {a: 1, b: 0}  # what master a reads is written to master b, and back
        while not self._stop.is_set():
            wr = [self.masters[i] for i in (0, 1) if pending[i]]
            try:
                readable, writable, _ = select.select([a, b], wr, [], 0.05)
            except (OSError, ValueError):
                return
            for fd in readable:
                try:
                    data = os.read(fd, 65536)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    return
                idx = towards[fd]
                pending[idx] += data
                self.bytes[idx] += len(data)
            for fd in writable:
                idx = self.masters.index(fd)
                try:
                    n = os.write(fd, pending[idx])
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    return
                del pending[idx][:n]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)


class SerialCable:
    """The simulator's serial port wired to a device path the service opens, that can be
    unplugged and plugged again, as a USB adapter that disappears and comes back.

    Two ptys, their masters bridged in a thread. The service's side is reached through
    ``path``, a symlink to its pty slave (like /dev/serial/by-id/...). ``unplug`` closes
    that pty (the service's open port hangs up: EOF/EIO) and removes the path; ``plug``
    creates a new pty at the same path. While unplugged, what the simulator sends is
    lost. The bridge thread owns every fd it reads, so an unplug never races a read: it
    is a request the thread carries out, woken through a pipe.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sim_master, self._sim_slave = os.openpty()
        tty.setraw(self._sim_slave)
        os.set_blocking(self.sim_master, False)
        self.sim_device = os.ttyname(self._sim_slave)
        self._svc: tuple[int, int] | None = None  # (master, slave) while plugged
        self._wake_r, self._wake_w = os.pipe()
        self._requests: list[tuple[str, threading.Event]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.unplugged_at: list[float] = []  # time.monotonic() of each unplug / plug
        self.plugged_at: list[float] = []
        self._do_plug()
        self._thread = threading.Thread(target=self._bridge, name="serial-cable", daemon=True)
        self._thread.start()

    def _do_plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        tmp = self.path.with_suffix(".new")
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.path)  # atomic, like udev re-creating the by-id link
        self._svc = (master, slave)
        self.plugged_at.append(time.monotonic())

    def _do_unplug(self) -> None:
        assert self._svc is not None
        master, slave = self._svc
        self._svc = None
        self.path.unlink()
        os.close(master)
        os.close(slave)
        self.unplugged_at.append(time.monotonic())

    def _request(self, what: str) -> None:
        done = threading.Event()
        with self._lock:
            self._requests.append((what, done))
        os.write(self._wake_w, b"x")
        assert done.wait(5.0), f"serial cable: {what} not done"

    def unplug(self) -> None:
        self._request("unplug")

    def plug(self) -> None:
        self._request("plug")

    def _bridge(self) -> None:
        to_svc, to_sim = bytearray(), bytearray()
        while not self._stop.is_set():
            svc = self._svc[0] if self._svc is not None else None
            rd = [self.sim_master, self._wake_r] + ([svc] if svc is not None else [])
            wr = ([svc] if svc is not None and to_svc else []) + (
                [self.sim_master] if to_sim else []
            )
            readable, writable, _ = select.select(rd, wr, [], 0.05)
            if self._wake_r in readable:
                os.read(self._wake_r, 64)
                with self._lock:
                    requests, self._requests = self._requests, []
                for what, done in requests:
                    if what == "unplug" and self._svc is not None:
                        self._do_unplug()
                        to_svc.clear()
                    elif what == "plug" and self._svc is None:
                        self._do_plug()
                    done.set()
                continue  # the fds may have changed
            for fd in readable:
                try:
                    data = os.read(fd, 65536)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    data = b""  # a slave side with nobody on it: nothing to pass on
                if fd == self.sim_master:
                    if self._svc is not None:
                        to_svc += data  # unplugged: lost, as on a dead cable
                else:
                    to_sim += data
            for fd in writable:
                buf = to_sim if fd == self.sim_master else to_svc
                try:
                    n = os.write(fd, buf)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    n = len(buf)
                del buf[:n]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        fds = [self.sim_master, self._sim_slave, self._wake_r, self._wake_w]
        if self._svc is not None:
            fds += list(self._svc)
        for fd in fds:
            with contextlib.suppress(OSError):
                os.close(fd)


# -- the instrumented in-process simulator ----------------------------------------------


@dataclass(frozen=True)
class Setpoint:
    """A SET_POSITION_TARGET_LOCAL_NED as the simulator received it."""

    t: float  # simulation time of arrival
    u: float  # vx, body frame
    yaw_rate: float  # NED, clockwise
    mode: int
    armed: bool

    @property
    def motion(self) -> bool:
        return abs(self.u) > EPS or abs(self.yaw_rate) > EPS


class _Instrumented(Autopilot):
    """The simulator's Autopilot with hooks for a test; ``harness`` is set per subclass."""

    harness: SimHarness

    def handle(self, msg: Any) -> None:
        self.harness._received(self, msg)
        super().handle(msg)

    def step(self) -> None:
        super().step()
        self.harness._stepped(self)

    def drain(self) -> list[tuple[int, Any]]:
        out = super().drain()
        return self.harness._outgoing(self, out)


@dataclass
class SimHarness:
    """One simulator instance (``run_sim``) in this event loop, watched from inside.

    Records every setpoint and COMMAND_LONG it receives, the last time each message
    type left it, and runs actions / resolves futures on simulation time, right after
    the physics step that reaches it (so "at t = 3 s" means exactly that in lockstep).
    """

    sc: Scenario
    endpoint: str = "udpin:127.0.0.1:0"
    lockstep_period_s: float | None = None
    speedup: float = 1.0
    ap: Autopilot | None = None
    port: int | None = None
    setpoints: list[Setpoint] = field(default_factory=list)
    commands: list[tuple[float, int, int]] = field(default_factory=list)  # (t, src comp, cmd)
    last_sent: dict[str, float] = field(default_factory=dict)
    sent: dict[str, list[float]] = field(default_factory=dict)  # type -> send times
    hold_heartbeat_t: float | None = None  # first HEARTBEAT sent that says HOLD
    muted: bool = False  # drop everything the vehicle sends (a dead downlink)
    faults: list[Fault] = field(default_factory=list)  # run_sim's fault schedule
    run_kwargs: dict[str, Any] = field(default_factory=dict)  # more run_sim arguments
    # What the vehicle heard (a message lost to a cut link is not here), with the
    # simulation time of arrival: STATUSTEXTs of the service (its decisions), and
    # SET_MESSAGE_INTERVAL requests as (t, message id, interval us).
    texts: list[tuple[float, str]] = field(default_factory=list)
    intervals: list[tuple[float, int, float]] = field(default_factory=list)
    stop: asyncio.Event = field(default_factory=asyncio.Event)
    task: asyncio.Task[Autopilot] | None = None
    _watch: list[tuple[Callable[[Autopilot], bool], Callable[[Autopilot], None]]] = field(
        default_factory=list
    )

    async def start(self) -> Autopilot:
        loop = asyncio.get_running_loop()
        ready: asyncio.Future[tuple[Autopilot, MavLink]] = loop.create_future()

        def on_ready(ap: Autopilot, link: MavLink) -> None:
            ready.set_result((ap, link))

        cls = type("InstrumentedAutopilot", (_Instrumented,), {"harness": self})
        # run_sim builds its Autopilot by this module-level name.
        original = getattr(sim_run, "Autopilot")  # noqa: B009
        setattr(sim_run, "Autopilot", cls)  # noqa: B010
        try:
            self.task = asyncio.create_task(
                sim_run.run_sim(
                    self.sc,
                    self.endpoint,
                    speedup=self.speedup,
                    lockstep_period_s=self.lockstep_period_s,
                    lockstep_startup_s=10.0,
                    faults=self.faults,
                    stop=self.stop,
                    on_ready=on_ready,
                    **self.run_kwargs,
                )
            )
            ap, link = await asyncio.wait_for(ready, 10.0)
        finally:
            setattr(sim_run, "Autopilot", original)  # noqa: B010
        self.ap = ap
        addr = link.local_address
        self.port = addr[1] if addr else None
        return ap

    async def close(self) -> None:
        self.stop.set()
        if self.task is not None:
            await asyncio.wait_for(self.task, 10.0)

    # hooks, called by the instrumented Autopilot

    def _received(self, ap: Autopilot, msg: Any) -> None:
        if not ap.hears(msg):
            return  # lost to a cut link (fault injection): the vehicle never got it
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoints.append(
                Setpoint(ap.now, float(msg.vx), float(msg.yaw_rate), ap.mode, ap.armed)
            )
        elif kind == "COMMAND_LONG":
            self.commands.append((ap.now, msg.get_srcComponent(), int(msg.command)))
            if int(msg.command) == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.intervals.append((ap.now, int(msg.param1), float(msg.param2)))
        elif kind == "STATUSTEXT":
            self.texts.append((ap.now, str(msg.text).rstrip("\0")))

    def _stepped(self, ap: Autopilot) -> None:
        if not self._watch:
            return
        keep = []
        for cond, action in self._watch:
            if cond(ap):
                action(ap)
            else:
                keep.append((cond, action))
        self._watch = keep

    def _outgoing(self, ap: Autopilot, out: list[tuple[int, Any]]) -> list[tuple[int, Any]]:
        if self.muted:
            return []
        for component, msg in out:
            kind = msg.get_type()
            if kind == "HEARTBEAT" and component != ap.component_id:
                kind = f"HEARTBEAT/{component}"  # the lidar bridge's: not the autopilot's
            self.last_sent[kind] = ap.now
            self.sent.setdefault(kind, []).append(ap.now)
            if (
                kind == "HEARTBEAT"
                and component == ap.component_id
                and msg.custom_mode == mavlink.ROVER_MODE_HOLD
                and self.hold_heartbeat_t is None
            ):
                self.hold_heartbeat_t = ap.now
        return out

    # what tests use

    def last_sent_before(self, kind: str, t: float) -> float:
        """When ``kind`` last left the vehicle before ``t`` (from the drain log)."""
        times = [x for x in self.sent.get(kind, []) if x < t - 1e-9]
        assert times, f"{kind} never sent before t={t}"
        return times[-1]

    def when(
        self, cond: Callable[[Autopilot], bool], action: Callable[[Autopilot], None] | None = None
    ) -> asyncio.Future[float]:
        """A future of the simulation time at which ``cond`` first holds after a step;
        ``action`` runs right then, before the simulator goes on."""
        fut: asyncio.Future[float] = asyncio.get_running_loop().create_future()

        def fire(ap: Autopilot) -> None:
            if action is not None:
                action(ap)
            if not fut.done():
                fut.set_result(ap.now)

        self._watch.append((cond, fire))
        return fut

    def at(self, t: float, action: Callable[[Autopilot], None]) -> asyncio.Future[float]:
        return self.when(lambda ap: ap.now >= t - 1e-9, action)

    @property
    def schedule(self) -> FaultSchedule:
        assert self.ap is not None and self.ap.faults is not None, "no faults scheduled"
        return self.ap.faults

    def sent_between(self, kind: str, t0: float, t1: float) -> list[float]:
        """When ``kind`` left the vehicle in [t0, t1] (simulation time, drain log)."""
        return [x for x in self.sent.get(kind, []) if t0 - 1e-9 <= x <= t1 + 1e-9]

    def first_sent_after(self, kind: str, t: float) -> float:
        times = [x for x in self.sent.get(kind, []) if x >= t - 1e-9]
        assert times, f"{kind} never sent after t={t}"
        return times[0]


async def within(fut: Awaitable[Any], timeout: float, what: str) -> Any:
    try:
        return await asyncio.wait_for(fut, timeout)
    except TimeoutError:
        raise AssertionError(f"timed out after {timeout} s waiting for {what}") from None


_GCS = mavlink.MAVLink(None, srcSystem=255, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)


def operator_command(ap: Autopilot, command: int, *params: float) -> None:
    """What a ground station's COMMAND_LONG does to the vehicle: the packed message is
    decoded again (real header, source 255/190) and handed to the Autopilot."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    msg = _GCS.command_long_encode(ap.system_id, ap.component_id, command, 0, *p)
    decoded = mavlink.MAVLink(None).parse_char(msg.pack(_GCS))
    assert decoded is not None
    ap.handle(decoded)


def gcs_message(ap: Autopilot, msg: Any) -> None:
    """A ground station's message on the vehicle's channel (source 255/190), packed and
    decoded again, handed to the Autopilot."""
    decoded = mavlink.MAVLink(None).parse_char(msg.pack(_GCS))
    assert decoded is not None
    ap.handle(decoded)


def gcs_stream_reset(ap: Autopilot, rate_hz: int = 4) -> None:
    """What MAVProxy sends every 15 s (mavproxy.py set_stream_rates, streamrate 4):
    REQUEST_DATA_STREAM for every stream group."""
    gcs_message(
        ap,
        _GCS.request_data_stream_encode(
            ap.system_id, ap.component_id, mavlink.MAV_DATA_STREAM_ALL, rate_hz, 1
        ),
    )


def gcs_param_download(ap: Autopilot) -> None:
    """A ground station starting up fetches every parameter (PARAM_REQUEST_LIST)."""
    gcs_message(ap, _GCS.param_request_list_encode(ap.system_id, ap.component_id))


def operator_mode(ap: Autopilot, mode: int) -> None:
    operator_command(
        ap, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode
    )


def operator_arm(ap: Autopilot, arm: bool = True) -> None:
    operator_command(ap, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)


# -- the in-process service ---------------------------------------------------------------


@dataclass
class Tick:
    t: float
    decision: Decision
    cmd: Command | None
    heartbeat_t: float = math.nan  # service time of the autopilot's last HEARTBEAT then


@dataclass
class ServiceRun:
    """A Service in this event loop, with every tick's decision recorded."""

    cfg: Config
    lockstep: bool = False
    telemetry: Any = None  # a Telemetry for the Service (daemon.Telemetry), if any
    ticks: list[Tick] = field(default_factory=list)
    # Every setpoint the service handed to its link, (service time, u, r, delivered?):
    # what it *sent*, whether or not the link could carry it.
    sent: list[tuple[float, float, float, bool]] = field(default_factory=list)
    service: Service | None = None
    task: asyncio.Task[int] | None = None

    def start(self) -> Service:
        service = self.service = Service(
            self.cfg,
            lockstep=self.lockstep,
            telemetry=self.telemetry,
            on_tick=lambda t, d, c: self.ticks.append(Tick(t, d, c, service.ap.heartbeat_t)),
        )
        send = service._send_setpoint

        def recording_send(u: float, r: float) -> None:
            link = service.link
            before = link.stats.tx_dropped if link is not None else 0
            send(u, r)
            ok = link is not None and link.stats.tx_dropped == before
            self.sent.append((service.clock.now(), u, r, ok))

        service._send_setpoint = recording_send  # type: ignore[method-assign]
        self.task = asyncio.create_task(self.service.run())
        return self.service

    async def close(self) -> int:
        assert self.service is not None and self.task is not None
        self.service.request_stop()
        return await asyncio.wait_for(self.task, 10.0)

    def first_tick(self, after: float, pred: Callable[[Tick], bool]) -> Tick | None:
        return next((k for k in self.ticks if k.t >= after - 1e-9 and pred(k)), None)


def run_async(main: Callable[[], Awaitable[Any]], timeout: float = 60.0) -> Any:
    """asyncio.run with an overall deadline, failing on any error the loop swallowed
    (an exception in a datagram callback would otherwise only be logged)."""

    async def wrapper() -> Any:
        errors: list[dict[str, Any]] = []
        asyncio.get_running_loop().set_exception_handler(lambda _loop, ctx: errors.append(ctx))
        result = await asyncio.wait_for(main(), timeout)
        assert not errors, f"errors inside the event loop: {errors}"
        return result

    return asyncio.run(wrapper())
