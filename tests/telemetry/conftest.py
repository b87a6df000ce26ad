"""Shared telemetry fixtures: free loopback ports, zenoh sessions, fake rovers, a dashboard.

Every zenoh session here has multicast scouting off and explicit tcp/127.0.0.1
endpoints, and is closed at teardown (a callback subscriber keeps the process alive).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from playwright import sync_api

from smz_rover.config import TelemetryConfig
from smz_rover.telemetry.zconfig import zenoh_config

READY_TIMEOUT_S = 20.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def open_session() -> Iterator[Callable[..., Any]]:
    """open_session(listen=[...], connect=[...]) -> zenoh.Session, closed at teardown."""
    sessions: list[Any] = []

    def _open(**kw: Any) -> Any:
        s = zenoh.open(zenoh_config(TelemetryConfig(**kw)))
        sessions.append(s)
        return s

    yield _open
    for s in sessions:
        s.close()


class FakeRover:
    """``python -m smz_rover.telemetry.fake`` in its own process (own zenoh session)."""

    def __init__(self, vehicle_id: str, connect: str, *extra: str) -> None:
        cmd = [sys.executable, "-m", "smz_rover.telemetry.fake", "--vehicle-id", vehicle_id]
        cmd += ["--connect", connect, "--telemetry-rate-hz", "20", *extra]
        self.proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.lines: queue.Queue[str] = queue.Queue()
        assert self.proc.stdout is not None
        threading.Thread(target=self._pump, args=(self.proc.stdout,), daemon=True).start()
        try:
            line = self.lines.get(timeout=READY_TIMEOUT_S)
        except queue.Empty:
            self.stop()
            raise AssertionError(f"fake rover {vehicle_id} did not start") from None
        assert line.strip() == "ready", line

    def _pump(self, stream: Any) -> None:
        for line in stream:
            self.lines.put(line)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # lets it close zenoh (token DELETE)
        try:
            return self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(timeout=10)


@pytest.fixture
def spawn_rover() -> Iterator[Callable[..., FakeRover]]:
    rovers: list[FakeRover] = []

    def _spawn(vehicle_id: str, connect: str, *extra: str) -> FakeRover:
        rover = FakeRover(vehicle_id, connect, *extra)
        rovers.append(rover)
        return rover

    yield _spawn
    for r in rovers:
        r.stop()


class DashboardThread:
    """serve_dashboard on its own event loop in a thread, for the sync tests."""

    def __init__(self, zenoh_listen: str) -> None:
        from smz_rover.telemetry.dashboard import serve_dashboard

        self._ready: queue.Queue[str | BaseException] = queue.Queue()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None

        async def body() -> None:
            self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
            await serve_dashboard(
                [],
                "127.0.0.1",
                0,
                zenoh_listen=[zenoh_listen],
                on_ready=self._ready.put,
                stop=self._stop,
            )

        def main() -> None:
            try:
                asyncio.run(body())
            except BaseException as exc:
                self._ready.put(exc)

        self._thread = threading.Thread(target=main, name="dashboard", daemon=True)
        self._thread.start()
        got = self._ready.get(timeout=READY_TIMEOUT_S)
        if isinstance(got, BaseException):
            raise got
        self.url = got

    def close(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout=15)
        assert not self._thread.is_alive(), "dashboard did not stop"


# CI installs Debian's chromium (.ci/run); a missing browser is a failure, not a skip.
CHROMIUM = Path("/usr/bin/chromium")


@pytest.fixture
def browser_page() -> Iterator[tuple[sync_api.Page, list[str]]]:
    """A page of Debian's headless Chromium (driven by PyPI playwright, never its own
    browser) and the list its console errors, warnings and page errors are put in."""
    problems: list[str] = []
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM),
            args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"],
        )
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 720})
            page.on(
                "console",
                lambda m: (
                    problems.append(f"console {m.type}: {m.text}")
                    if m.type in ("error", "warning")
                    else None
                ),
            )
            page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
            yield page, problems
            page.close()
        finally:
            browser.close()


@pytest.fixture
def dashboard(endpoint: str) -> Iterator[tuple[DashboardThread, str]]:
    """A running dashboard listening for rovers on ``endpoint``."""
    dash = DashboardThread(endpoint)
    yield dash, endpoint
    dash.close()


CAPTURE_TIMEOUT_S = 20.0


@pytest.fixture(scope="module")
def remote_capture() -> Iterator[dict[str, Any]]:
    """What a separate zenoh session receives from a fake rover in another process.

    Returns {"samples": [(key, kind, encoding, message|None), ...], "status": {...},
    "path_reply": {...}}, once every message kind has been seen and the rover has
    stopped (so its liveliness DELETE is in).
    """
    ep = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(zenoh_config(TelemetryConfig(listen=[ep])))
    got: queue.Queue[tuple[str, str, str, Any]] = queue.Queue()

    def on_sample(s: Any) -> None:
        kind = "DELETE" if s.kind == zenoh.SampleKind.DELETE else "PUT"
        body = s.payload.to_string()
        got.put((str(s.key_expr), kind, str(s.encoding), json.loads(body) if body else None))

    entities = [
        session.declare_subscriber("smz/r1/**", on_sample),
        session.liveliness().declare_subscriber("smz/r1/alive", on_sample, history=True),
    ]
    rover: FakeRover | None = None
    samples: list[tuple[str, str, str, Any]] = []

    def wait_for(pred: Callable[[tuple[str, str, str, Any]], bool], what: str) -> None:
        deadline = time.monotonic() + CAPTURE_TIMEOUT_S
        while not any(pred(s) for s in samples):
            left = deadline - time.monotonic()
            assert left > 0, f"never received {what}"
            with contextlib.suppress(queue.Empty):
                samples.append(got.get(timeout=left))

    try:
        rover = FakeRover("r1", ep)
        wait_for(lambda s: s[0] == "smz/r1/alive" and s[1] == "PUT", "the alive token")
        wait_for(lambda s: s[0].endswith("/state") and s[3]["avoiding"], "an avoiding state")
        wait_for(lambda s: s[0].endswith("/ranges") and len(s[3]["points_ne"]) > 2, "ranges")
        wait_for(lambda s: s[0].endswith("/path"), "the path")
        wait_for(lambda s: s[0].endswith("/events") and s[3]["kind"] == "avoid_on", "avoid_on")
        wait_for(
            lambda s: s[0].endswith("/state") and not s[3]["avoiding"] and s[3]["east"] > 12,
            "avoid_off",
        )
        replies = {}
        for leaf in ("status", "path"):
            for reply in session.get(f"smz/r1/{leaf}", timeout=5):
                assert reply.ok is not None, reply.err
                assert str(reply.ok.encoding) == "application/json"
                replies[leaf] = json.loads(reply.ok.payload.to_string())
        assert rover.stop() == 0
        wait_for(lambda s: s[0] == "smz/r1/alive" and s[1] == "DELETE", "the alive DELETE")
        yield {"samples": samples, "status": replies["status"], "path_reply": replies["path"]}
    finally:
        if rover is not None:
            rover.stop()
        for e in entities:
            e.undeclare()
        session.close()


class WallPlans:
    """Real planner snapshots (``Replanner``, a small r_S table) of a rover at the origin
    with a mission 4.5 m east and a wall across it 2 m ahead, seen by 1 deg sectors;
    ``wall``: the wall's points, planar (x east, y north)."""

    TABLE = (0.1, 0.5, 1.0), (0.02, 0.06, 0.1), (0.5, 0.65, 0.9)

    def __init__(self) -> None:
        import numpy as np

        y = np.arange(-1.0, 1.0 + 1e-9, 0.05)
        self.wall = np.stack([np.full(y.shape, 2.0), y], axis=1)
        n = self.wall.shape[0]
        self.rows = np.stack(
            [
                np.zeros(n),
                np.zeros(n),
                np.arctan2(self.wall[:, 1], self.wall[:, 0]),
                np.full(n, np.radians(0.5)),
                np.hypot(self.wall[:, 0], self.wall[:, 1]),
            ],
            axis=1,
        )

    def __call__(self, times: list[float]) -> list[Any]:
        from smz_rover.config import parse_config
        from smz_rover.core.governor import SpeedTable
        from smz_rover.core.path import Path
        from smz_rover.service.planning import Replanner, ScanInput

        cfg = parse_config(
            {
                "sensors": {"lidar": {"enabled": False}},
                "planner": {"enabled": True, "max_speed_m_s": 1.0},
            }
        )
        rp = Replanner(cfg, SpeedTable(*self.TABLE))
        mission = Path([(0.0, 0.0), (0.0, 4.5)], 0.2)
        return [rp.replan(mission, ScanInput(t, 0.0, 0.0, self.rows, 0.0)) for t in times]


@pytest.fixture
def wall_plans() -> WallPlans:
    return WallPlans()
