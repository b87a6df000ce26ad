"""The simulator over real bytes: UDP, TCP, a pty pair, lockstep, third-party clients."""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import socket
import subprocess
import sys
import threading
import tty
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.mavlink.link import MavLink
from smz_rover.sim.autopilot import GUIDED, HOLD, Autopilot
from smz_rover.sim.peer import SimPeer
from smz_rover.sim.run import run_sim
from smz_rover.world.model import Scenario, parse_scenario

T = 10.0  # generous wall-clock timeout of every wait


def scenario(**extra: Any) -> Scenario:
    data: dict[str, Any] = {
        "name": "t",
        "start": {"north": 0.0, "east": 0.0, "heading_deg": 0.0},
        "path": {"waypoints": [[0, 0], [10, 0]]},
        "world": {
            "obstacles": [
                {"wall": [[6, -5], [6, 5]]},
                {"circle": {"center": [3, 2], "radius": 0.5}},
            ]
        },
        "sensors": {"rangefinders": [{"orientation": 0}, {"orientation": 2}]},
    }
    data.update(extra)
    return parse_scenario(data)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.asynccontextmanager
async def sim_task(
    sc: Scenario, endpoint: str, **kw: Any
) -> AsyncIterator[tuple[asyncio.Task[Autopilot], Autopilot, MavLink]]:
    """Run the simulator in a task; yields once its link is open."""
    ready: asyncio.Future[tuple[Autopilot, MavLink]] = asyncio.get_running_loop().create_future()
    stop = asyncio.Event()
    task = asyncio.create_task(
        run_sim(
            sc,
            endpoint,
            stop=stop,
            on_ready=lambda ap, link: ready.set_result((ap, link)),
            **{"ekf_origin_delay_s": 0.0, **kw},
        )
    )
    pending: set[asyncio.Future[Any]] = {task, ready}
    done, _ = await asyncio.wait(pending, timeout=T, return_when=asyncio.FIRST_COMPLETED)
    if task in done:
        task.result()  # raises what went wrong
    ap, link = await ready
    try:
        yield task, ap, link
    finally:
        stop.set()
        await asyncio.wait_for(task, T)


def wait_event(ap: Autopilot, pred: Callable[[Autopilot, str], bool]) -> asyncio.Future[str]:
    fut: asyncio.Future[str] = asyncio.get_running_loop().create_future()

    def hook(a: Autopilot, text: str) -> None:
        if not fut.done() and pred(a, text):
            fut.set_result(text)

    ap.on_statustext = hook
    return fut


async def exchange(peer: SimPeer, ap: Autopilot) -> None:
    """Mode change and arming with their ACKs, then a setpoint that moves the rover."""
    hb = await peer.wait_type("HEARTBEAT", T)
    assert (hb.type, hb.autopilot) == (10, 3)
    ack = await peer.set_mode(GUIDED)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    ack = await peer.arm()
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert (ap.mode, ap.armed) == (GUIDED, True)
    hb = await peer.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, T)
    assert hb.custom_mode == GUIDED and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    ack = await peer.set_mode(99)
    assert ack.result == M.MAV_RESULT_FAILED  # GCS_Common.cpp _set_mode_common
    # Both components are heard, each with its own component id.
    lidar = await peer.wait_type("OBSTACLE_DISTANCE", T)
    assert lidar.get_srcComponent() == 158 and lidar.get_srcSystem() == 1


def test_udp_exchange() -> None:
    async def main() -> None:
        peer = SimPeer("udpin:127.0.0.1:0")
        await peer.start()
        try:
            async with sim_task(scenario(), f"udpout:127.0.0.1:{peer.port}", speedup=5.0) as (
                _,
                ap,
                _l,
            ):
                await exchange(peer, ap)
        finally:
            await peer.close()

    asyncio.run(main())


def test_tcp_exchange() -> None:
    async def main() -> None:
        async with sim_task(scenario(), "tcpin:127.0.0.1:0", speedup=5.0) as (_, ap, link):
            addr = link.local_address
            assert addr is not None
            peer = SimPeer(f"tcp:127.0.0.1:{addr[1]}")
            await peer.start()
            try:
                await exchange(peer, ap)
            finally:
                await peer.close()

    asyncio.run(main())


def test_serial_pty_exchange() -> None:
    """Two pty pairs bridged master to master: the simulator opens one slave by name,
    the peer's MavLink the other, as two ends of a serial cable."""

    async def main() -> None:
        m1, s1 = os.openpty()
        m2, s2 = os.openpty()
        for fd in (s1, s2):
            tty.setraw(fd)
        for fd in (m1, m2):
            os.set_blocking(fd, False)
        loop = asyncio.get_running_loop()

        def pump(src: int, dst: int) -> None:
            with contextlib.suppress(BlockingIOError, OSError):
                os.write(dst, os.read(src, 65536))

        loop.add_reader(m1, pump, m1, m2)
        loop.add_reader(m2, pump, m2, m1)
        try:
            dev1, dev2 = os.ttyname(s1), os.ttyname(s2)
            async with sim_task(scenario(), f"serial:{dev1}:115200", speedup=2.0) as (_, ap, _l):
                peer = SimPeer(f"serial:{dev2}:115200")
                await peer.start()
                try:
                    await exchange(peer, ap)
                finally:
                    await peer.close()
        finally:
            loop.remove_reader(m1)
            loop.remove_reader(m2)
            for fd in (m1, s1, m2, s2):
                os.close(fd)

    asyncio.run(main())


def test_streams_at_requested_intervals_in_sim_time() -> None:
    async def main() -> None:
        peer = SimPeer("udpin:127.0.0.1:0")
        await peer.start()
        try:
            async with sim_task(scenario(), f"udpout:127.0.0.1:{peer.port}", speedup=20.0):
                await peer.wait_type("HEARTBEAT", T)
                ack = await peer.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 25_000)
                assert ack.result == M.MAV_RESULT_ACCEPTED
                await peer.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1)
                first = await peer.wait_type("LOCAL_POSITION_NED", T)
                start = len(peer.received)
                t0 = first.time_boot_ms
                await peer.wait_for(
                    lambda m: m.get_type() == "SYSTEM_TIME" and m.time_boot_ms >= t0 + 4000, T
                )
                window = [
                    m
                    for m in peer.received[start:]
                    if t0 < getattr(m, "time_boot_ms", -1) <= t0 + 3000
                ]
                kinds = [m.get_type() for m in window]
                assert kinds.count("LOCAL_POSITION_NED") == pytest.approx(120, abs=2)  # 40 Hz
                # Rover's 1 Hz POSITION and EXTRA3 groups (GCS_MAVLink_Parameters.cpp).
                assert kinds.count("GLOBAL_POSITION_INT") == pytest.approx(3, abs=1)
                assert kinds.count("ATTITUDE") == 0
                assert kinds.count("DISTANCE_SENSOR") == pytest.approx(6, abs=2)  # 2 x 1 Hz
        finally:
            await peer.close()

    asyncio.run(main())


def test_guided_timeout_over_the_link() -> None:
    async def main() -> None:
        peer = SimPeer("udpin:127.0.0.1:0")
        await peer.start()
        try:
            async with sim_task(scenario(), f"udpout:127.0.0.1:{peer.port}", speedup=20.0) as (
                _,
                ap,
                _l,
            ):
                await peer.wait_type("HEARTBEAT", T)
                await peer.set_mode(GUIDED)
                await peer.arm()
                timeout = peer.expect(
                    lambda m: m.get_type() == "STATUSTEXT" and "last 3secs" in m.text
                )
                peer.send(
                    M.MAVLink_set_position_target_local_ned_message(
                        0, 1, 1, 8, 1511, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0
                    )
                )
                await asyncio.wait_for(timeout, T)
                assert ap.vehicle.cmd_u == 0.0
                assert ap.vehicle.north == pytest.approx(0.5 * 3.0, abs=0.15)
        finally:
            await peer.close()

    asyncio.run(main())


# ------------------------------------------------------------------- lockstep


async def lockstep_run(sc: Scenario, duration: float) -> tuple[Autopilot, SimPeer]:
    def controller(p: SimPeer, _ts: int) -> tuple[float, float]:
        # Depends on what the controller has received, so a lost or reordered
        # message between the two ends would change the trajectory.
        lpn = p.last.get("LOCAL_POSITION_NED")
        ahead = p.last.get("OBSTACLE_DISTANCE")
        if lpn is None or ahead is None:
            return 0.0, 0.0
        near = min(ahead.distances[:3] + ahead.distances[-2:])
        return (1.0, 0.8) if near < 200 else (1.0, -0.1 * lpn.y)

    peer = SimPeer("udpin:127.0.0.1:0", setpoint=controller)
    await peer.start()

    async def setup() -> None:
        await peer.wait_for(lambda _m: True, T)
        peer.heartbeat()
        await peer.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 25_000)  # 40 Hz
        await peer.set_mode(GUIDED)
        await peer.arm()

    try:
        configure = asyncio.create_task(setup())
        ap = await run_sim(
            sc,
            f"udpout:127.0.0.1:{peer.port}",
            lockstep_period_s=0.05,
            duration_s=duration,
            ekf_origin_delay_s=0.0,
        )
        await configure
    finally:
        await peer.close()
    return ap, peer


def test_lockstep_is_deterministic_and_ticks_every_period() -> None:
    sc = scenario(
        sensors={"rangefinders": [{"orientation": 0}], "noise_std_m": 0.02, "dropout_prob": 0.05}
    )
    ap1, peer1 = asyncio.run(lockstep_run(sc, 8.0))
    ap2, _ = asyncio.run(lockstep_run(sc, 8.0))
    assert peer1.ticks == round(8.0 / 0.05) + 1
    assert ap1.truth == ap2.truth
    assert ap1.vehicle.north > 2.0  # the controller really drove it
    # Every tick's pose messages reached the controller before the tick's TIMESYNC.
    kinds = [m.get_type() for m in peer1.received]
    first_tick = kinds.index("TIMESYNC")
    between = kinds[first_tick:].count("LOCAL_POSITION_NED")
    assert between == pytest.approx(8.0 / 0.025, abs=3)


def test_lockstep_without_a_controller_moves_on() -> None:
    async def main() -> Autopilot:
        mute = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mute.bind(("127.0.0.1", 0))
        try:
            return await run_sim(
                scenario(),
                f"udpout:127.0.0.1:{mute.getsockname()[1]}",
                lockstep_period_s=0.1,
                lockstep_grace_s=0.05,
                lockstep_startup_s=0.05,
                duration_s=0.3,
            )
        finally:
            mute.close()

    ap = asyncio.run(main())
    assert ap.now == pytest.approx(0.3)


# ---------------------------------------------------------- third-party clients


def test_pymavlink_mavutil_sees_a_rover_and_its_modes() -> None:
    from pymavlink import mavutil

    port = free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    seen: dict[str, Any] = {}

    def client() -> None:
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=T)
        seen["type"], seen["first"] = conn.mav_type, conn.flightmode
        assert hb is not None
        for mode in ("GUIDED", "HOLD"):
            conn.set_mode(conn.mode_mapping()[mode])
            while True:
                msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=T)
                assert msg is not None
                if conn.flightmode == mode:
                    seen[mode] = True
                    break

    async def main() -> Autopilot:
        async with sim_task(scenario(), f"udpout:127.0.0.1:{port}", speedup=10.0) as (_, ap, _l):
            await asyncio.wait_for(asyncio.to_thread(client), 3 * T)
            return ap

    try:
        ap = asyncio.run(main())
    finally:
        conn.close()
    assert seen["type"] == M.MAV_TYPE_GROUND_ROVER
    assert seen["first"] == "MANUAL"
    assert seen["GUIDED"] and seen["HOLD"] and ap.mode == HOLD


def test_mavproxy_sets_guided_and_arms(tmp_path: Path) -> None:
    """MAVProxy as an operator uses it. Its --cmd runs before the first HEARTBEAT (too
    early for mode names), so commands go to its console once it reports the vehicle."""
    port = free_udp_port()

    async def main() -> tuple[Autopilot, bytes]:
        async with sim_task(scenario(), f"udpout:127.0.0.1:{port}") as (_, ap, _l):
            done = wait_event(ap, lambda a, _t: a.mode == GUIDED and a.armed)
            proc = await asyncio.create_subprocess_exec(
                sys.executable,
                shutil.which("mavproxy.py") or "mavproxy.py",
                f"--master=udpin:127.0.0.1:{port}",
                "--no-state",
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                cwd=tmp_path,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},  # lines as they happen
            )
            assert proc.stdin is not None and proc.stdout is not None
            seen = b""
            try:
                while b"online system 1" not in seen:
                    line = await asyncio.wait_for(proc.stdout.readline(), 4 * T)
                    assert line, seen.decode(errors="replace")
                    seen += line
                proc.stdin.write(b"mode GUIDED\narm throttle\n")
                await proc.stdin.drain()
                await asyncio.wait_for(done, 4 * T)
            finally:
                # MAVProxy takes its time to unload its modules on "exit"; we are done with it.
                proc.kill()
                out, _ = await asyncio.wait_for(proc.communicate(), T)
            return ap, seen + out

    ap, out = asyncio.run(main())
    assert ap.mode == GUIDED and ap.armed
    assert b"fence breach" not in out


# ------------------------------------------------------------------------ CLI


def run_cli(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "smz_rover.sim", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_cli_errors_are_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\npath: {waypoints: [[0, 0]]}\n")
    for args in (
        ["--scenario", str(tmp_path / "missing.yaml")],
        ["--scenario", str(bad)],
        ["--scenario", str(SCENARIO), "--connect", "carrier-pigeon:1"],
        ["--scenario", str(SCENARIO), "--connect", "serial:/dev/nonexistent-tty:57600"],
    ):
        res = run_cli(*args)
        assert res.returncode == 2, (args, res.stderr)
        lines = res.stderr.strip().splitlines()
        assert len([ln for ln in lines if "error" in ln]) == 1, res.stderr
        assert "Traceback" not in res.stderr


SCENARIO = Path(__file__).resolve().parents[2] / "sitl" / "scenarios" / "box.yaml"


def test_cli_runs_for_a_duration_and_writes_truth(tmp_path: Path) -> None:
    csv = tmp_path / "truth.csv"
    port = free_udp_port()
    res = run_cli(
        "--scenario", str(SCENARIO), "--connect", f"udpout:127.0.0.1:{port}",
        "--speedup", "20", "--duration", "2", "--truth-csv", str(csv),
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    rows = csv.read_text().splitlines()
    assert rows[0].startswith("t,north,east,heading_deg,u,r,w_left,w_right,clearance")
    assert len(rows) == 1 + 101  # every 20 ms from 0 to 2 s


def test_cli_sigterm_exits_cleanly() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "smz_rover.sim", "--scenario", str(SCENARIO), "--connect",
         f"udpout:127.0.0.1:{free_udp_port()}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    # Wait for its start-up log line rather than for a time.
    assert proc.stderr is not None
    started = threading.Event()

    def watch() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            if "open" in line:
                started.set()
                return

    threading.Thread(target=watch, daemon=True).start()
    assert started.wait(T)
    proc.terminate()
    assert proc.wait(T) == 0
