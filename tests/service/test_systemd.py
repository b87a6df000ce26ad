"""systemd integration: the notify protocol against a fake NOTIFY_SOCKET, and the unit file.

The service runs as a process with NOTIFY_SOCKET pointing at a datagram socket the test
bound, and WATCHDOG_USEC = 200 ms, as systemd would start it with WatchdogSec=0.2.
"""

from __future__ import annotations

import itertools
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from svc_harness import (
    REPO,
    free_udp_port,
    process,
    scenario,
    service_config,
    smz_rover_cmd,
    tail,
    wait_until_sync,
    write_config,
)

WATCHDOG_USEC = 200_000
WATCHDOG_S = WATCHDOG_USEC / 1e6


class NotifySocket:
    """A fake systemd: an AF_UNIX datagram socket, each datagram kept with its arrival time."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.05)
        self.messages: list[tuple[float, str]] = []  # (monotonic time, one field)
        self.cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._recv, name="notify", daemon=True)
        self._thread.start()

    def _recv(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            now = time.monotonic()
            with self.cond:
                for line in data.decode().split("\n"):
                    self.messages.append((now, line))
                self.cond.notify_all()

    def times(self, field: str) -> list[float]:
        with self.cond:
            return [t for t, m in self.messages if m == field]

    def wait_for(self, pred: object, timeout: float, what: str) -> None:
        assert callable(pred)
        with self.cond:
            if not self.cond.wait_for(pred, timeout):
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


def _env(sock: Path, **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("WATCHDOG_PID", None)
    env.update(NOTIFY_SOCKET=str(sock), WATCHDOG_USEC=str(WATCHDOG_USEC), **extra)
    return env


@pytest.fixture
def notify(tmp_path: Path) -> Iterator[NotifySocket]:
    # sun_path holds 108 bytes: keep the socket in a short directory of its own.
    short = Path(os.environ.get("TMPDIR", "/tmp"))
    path = short / f"smz-notify-{os.getpid()}-{time.monotonic_ns()}.sock"
    ns = NotifySocket(path)
    yield ns
    ns.close()
    path.unlink(missing_ok=True)


def test_ready_after_link_then_watchdog_at_rate(tmp_path: Path, notify: NotifySocket) -> None:
    """READY=1 only once the autopilot link is up (after the simulator starts), never
    before; WATCHDOG=1 from the guidance loop at least every WATCHDOG_USEC/2; STOPPING=1
    and exit code 0 on SIGTERM."""
    sc = scenario("box")
    port = free_udp_port()
    cfg = write_config(service_config(sc, f"udpin:127.0.0.1:{port}"), tmp_path / "service.yaml")
    svc_log, sim_log = tmp_path / "service.log", tmp_path / "sim.log"
    run_cmd = smz_rover_cmd("run", "--config", str(cfg))
    with process(run_cmd, svc_log, env=_env(notify.path)) as svc:
        # The loop runs (it pings the watchdog) while the link is still down.
        notify.wait_for(
            lambda: len(notify.times("WATCHDOG=1")) >= 5, 20.0, "watchdog pings before the link"
        )
        assert "STATUS=waiting for the autopilot link" in [m for _, m in notify.messages]
        assert notify.times("READY=1") == [], "READY=1 before any autopilot was there"
        sim_cmd = smz_rover_cmd(
            "sim", "--scenario", "sitl/scenarios/box.yaml", "--connect", f"udpout:127.0.0.1:{port}"
        )
        sim_started = time.monotonic()
        with process(sim_cmd, sim_log) as sim:
            notify.wait_for(lambda: bool(notify.times("READY=1")), 20.0, "READY=1")
            ready = notify.times("READY=1")
            assert len(ready) == 1 and ready[0] > sim_started
            # Two seconds of pings after READY.
            notify.wait_for(
                lambda: (
                    len([t for t in notify.times("WATCHDOG=1") if t > ready[0]]) >= 20
                    and time.monotonic() > ready[0] + 2.0
                ),
                10.0,
                "watchdog pings after READY",
            )
            sim.send_signal(signal.SIGTERM)
            sim.wait(timeout=10)
        pings = notify.times("WATCHDOG=1")
        gaps = [b - a for a, b in itertools.pairwise(pings)]
        logs = tail(svc_log)
        assert max(gaps) <= WATCHDOG_S / 2, f"watchdog gap {max(gaps) * 1e3:.0f} ms\n{logs}"
        svc.send_signal(signal.SIGTERM)
        assert svc.wait(timeout=5) == 0, logs
    assert "STOPPING=1" in [m for _, m in notify.messages]
    assert notify.times("READY=1") == ready  # once, even though the link went down after


def test_stuck_loop_stops_the_watchdog(tmp_path: Path, notify: NotifySocket) -> None:
    """With the guidance loop stuck (fault injection SMZ_ROVER_FAULT=hang-tick:N), no
    WATCHDOG=1 follows, so systemd's WatchdogSec would kill and restart the service."""
    sc = scenario("box")
    cfg = write_config(
        service_config(sc, f"udpin:127.0.0.1:{free_udp_port()}"), tmp_path / "service.yaml"
    )
    log = tmp_path / "service.log"
    env = _env(notify.path, SMZ_ROVER_FAULT="hang-tick:10")
    with process(smz_rover_cmd("run", "--config", str(cfg)), log, env=env) as svc:
        notify.wait_for(lambda: len(notify.times("WATCHDOG=1")) >= 3, 20.0, "watchdog pings")
        wait_until_sync(lambda: "hangs now" in log.read_text(), 10.0, "the injected hang")
        count = len(notify.times("WATCHDOG=1"))
        assert count <= 10  # one per tick at most, and tick 11 hangs
        # Silence is the point: wait five watchdog intervals for a ping that must not come.
        with notify.cond:
            came = notify.cond.wait_for(
                lambda: len([m for _, m in notify.messages if m == "WATCHDOG=1"]) > count,
                5 * WATCHDOG_S,
            )
        assert not came, "WATCHDOG=1 from a stuck loop"
        assert svc.poll() is None, f"the service exited instead of hanging\n{tail(log)}"
        svc.kill()  # SIGTERM cannot reach a stuck loop; systemd ends it the same way
        svc.wait(timeout=5)


UNIT = REPO / "systemd" / "smz-rover.service"


def test_unit_file_has_the_essentials() -> None:
    text = UNIT.read_text()
    for line in (
        "Type=notify",
        "WatchdogSec=2s",
        "Restart=on-failure",
        "User=smz-rover",
        "SupplementaryGroups=dialout",
        "StateDirectory=smz-rover",
        "NoNewPrivileges=yes",
        "ProtectSystem=strict",
        "PrivateDevices=no",
        "RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6",
        "CapabilityBoundingSet=",
        "ExecStart=/opt/smz-rover/venv/bin/smz-rover run --config /etc/smz-rover/config.yaml",
        "ExecStartPre=/opt/smz-rover/venv/bin/smz-rover check-config /etc/smz-rover/config.yaml",
    ):
        assert line in text.splitlines(), f"missing: {line}"


def test_unit_file_verifies(tmp_path: Path) -> None:
    """systemd-analyze verify: syntax, known directives. The ExecStart binary does not
    exist here, so it is pointed at one that does (the unit's text is otherwise as shipped)."""
    unit = tmp_path / "smz-rover.service"
    unit.write_text(UNIT.read_text().replace("/opt/smz-rover/venv/bin/smz-rover", "/bin/true"))
    res = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    # Outside a booted systemd (containers) verify may complain about the environment,
    # not the unit; every line that names our unit file must be absent.
    ours = [line for line in (res.stdout + res.stderr).splitlines() if unit.name in line]
    assert ours == [], "\n".join(ours)


def test_sitl_service_config_is_valid() -> None:
    """The SITL config shipped in sitl/ardupilot/ loads and listens where MAVProxy sends."""
    from smz_rover.config import load_config

    cfg = load_config(REPO / "sitl" / "ardupilot" / "service-sitl.yaml")
    assert cfg.mavlink.endpoint == "udpin:127.0.0.1:14550"
    assert cfg.service.engage == "wait" and not cfg.service.arm_at_start
    names = {
        line.split()[0]
        for line in (REPO / "sitl" / "ardupilot" / "smz-rover.parm").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    }
    # PRX1_TYPE is only a comment: set it only when the autopilot itself is fed
    # OBSTACLE_DISTANCE (else arming fails with "PRX1: No Data"; docs/service.md).
    assert {"FRAME_CLASS", "SERVO1_FUNCTION", "SERVO3_FUNCTION", "RNGFND1_ORIENT"} <= names
    assert "PRX1_TYPE" not in names and "GUID_TIMEOUT" not in names
