"""The service's records: the .tlog of its MAVLink, the MCAP, the live Foxglove server.

The .tlog is read back with pymavlink (``mavutil.mavlink_connection``) and compared
with what the simulator heard and the service counted; rotation is checked at the
size limit with nothing lost across the files; the live server is spoken to by a
``foxglove.websocket.v1`` client written here with the ``websockets`` package, while
the real service (`smz-rover run`) drives the simulator; its poses must be the
simulator's truth. The MCAP's messages are decoded from the schemas in the file.
"""

from __future__ import annotations

import asyncio
import base64
import json
import math
import os
import socket
import struct
import subprocess
from collections import Counter
from pathlib import Path
from typing import Any

import websockets
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from svc_harness import (
    PY,
    REPO,
    ServiceRun,
    SimHarness,
    config_from,
    free_udp_port,
    process,
    run_async,
    scenario,
    service_config,
    smz_rover_cmd,
    tail,
    wait_until,
    wait_until_sync,
    within,
    write_config,
)
from websockets.typing import Subprotocol

from smz_rover.mavlink.tlog import TlogRecorder, rotated_name
from smz_rover.sim.autopilot import HOLD
from smz_rover.world.model import parse_scenario

MAX_FRAME = 8 + 280  # a stamp and the longest MAVLink 2 frame (signed)


def _read_tlog(path: Path) -> list[Any]:
    log = mavutil.mavlink_connection(str(path))
    out = []
    while (msg := log.recv_match()) is not None:
        out.append(msg)
    log.close()
    return out


def _tlog_files(path: Path, keep: int) -> list[Path]:
    """Oldest first: flight.<keep>.tlog ... flight.1.tlog, flight.tlog."""
    older = [Path(rotated_name(str(path), n)) for n in range(keep, 0, -1)]
    return [p for p in older if p.exists()] + [path]


def test_the_tlog_has_every_frame_both_ways(tmp_path: Path) -> None:
    """Every frame the service sent is one the simulator heard, in order, and every
    frame it received (and counted) is in the log; the setpoints are the simulator's.
    Broken on purpose: without the link's send hook the sent counter is empty, and a
    recorder that stamps with time.time() in lockstep fails the pacing check."""
    sc = scenario("box")
    heard: list[Any] = []

    async def main() -> tuple[ServiceRun, SimHarness]:
        sim = SimHarness(sc, lockstep_period_s=1.0 / sc.guidance.rate_hz)
        received = sim._received

        def hear(ap: Any, msg: Any) -> None:
            if ap.hears(msg):
                heard.append(msg)
            received(ap, msg)

        sim._received = hear  # type: ignore[method-assign]
        await sim.start()
        doc = service_config(
            sc, f"udpout:127.0.0.1:{sim.port}", service={"state_dir": str(tmp_path)}
        )
        doc["record"] = {"tlog": "logs/flight.tlog"}
        svc = ServiceRun(config_from(doc, tmp_path), lockstep=True)
        svc.start()
        await within(sim.when(lambda ap: ap.mode == HOLD), 60.0, "the end of the path")
        assert await svc.close() == 0
        log = tmp_path / "logs" / "flight.tlog"
        # The final stop is in the log once the service is gone; the simulator hears it
        # when its loop reads the socket.
        await wait_until(
            lambda: len(heard) == sum(m._link == 3 for m in _read_tlog(log)),
            10.0,
            "the simulator hearing every frame the service logged as sent",
        )
        await sim.close()
        return svc, sim

    svc, sim = run_async(main, 90.0)
    frames = _read_tlog(tmp_path / "logs" / "flight.tlog")
    sent = [m for m in frames if m._link == 3]
    got = [m for m in frames if m._link == 0]
    assert {m._link for m in frames} == {0, 3}
    assert [m.get_msgbuf() for m in sent] == [m.get_msgbuf() for m in heard]
    assert {m.get_type() for m in sent} == {
        "HEARTBEAT",
        "COMMAND_LONG",
        "TIMESYNC",
        "SET_POSITION_TARGET_LOCAL_NED",
        "STATUSTEXT",
    }
    assert svc.service is not None
    assert Counter(m.get_type() for m in got) == svc.service.counters.rx  # all from the autopilot
    setpoints = [
        (m.vx, m.yaw_rate) for m in sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    ]
    assert setpoints == [(sp.u, sp.yaw_rate) for sp in sim.setpoints]
    stamps = [m._timestamp for m in frames]
    assert stamps == sorted(stamps)
    # Stamped with the simulator's time (from the wall clock at start): the log's span
    # is the run's simulated span, not the 1 s of wall time a lockstep run takes.
    assert sim.ap is not None
    span = stamps[-1] - stamps[0]
    assert abs(span - sim.ap.now) <= 0.5, (span, sim.ap.now)


def test_the_lidar_bridges_frames_are_link_1_in_the_tlog(tmp_path: Path) -> None:
    """With a second MAVLink link (sensors.lidar.endpoint, the bridge talking to the
    service directly), MAVProxy's convention numbers the links: what the autopilot's
    link received is link 0, the second link's link 1, all that was sent 3
    (mavproxy_link.py: ``(usec & ~3) | master.linknum``, ``| 3 # linknum 3``). Every
    OBSTACLE_DISTANCE the service counted is in the log, on link 1 only.
    Broken on purpose: the second link recording through the first link's hook (the
    merged code) marks the bridge's frames 0 and fails this."""
    sc = scenario("box")
    port = free_udp_port()

    async def main() -> ServiceRun:
        sim = SimHarness(
            sc,
            lockstep_period_s=1.0 / sc.guidance.rate_hz,
            run_kwargs={"lidar_endpoint": f"udpout:127.0.0.1:{port}"},
        )
        await sim.start()
        doc = service_config(
            sc, f"udpout:127.0.0.1:{sim.port}", service={"state_dir": str(tmp_path)}
        )
        doc["autopilot"] = sc.autopilot.model_dump(mode="json")
        lidar = {"endpoint": f"udpin:127.0.0.1:{port}"}
        doc["sensors"] = {**doc.get("sensors", {}), "lidar": lidar}
        doc["record"] = {"tlog": "flight.tlog"}
        svc = ServiceRun(config_from(doc, tmp_path), lockstep=True)
        svc.start()
        await within(sim.when(lambda ap: ap.mode == HOLD), 90.0, "the end of the path")
        await sim.close()
        assert await svc.close() == 0
        return svc

    svc = run_async(main, 120.0)
    assert svc.service is not None
    frames = _read_tlog(tmp_path / "flight.tlog")
    links: dict[int, Counter[str]] = {}
    for m in frames:
        links.setdefault(m._link, Counter())[m.get_type()] += 1
    assert set(links) == {0, 1, 3}
    assert "OBSTACLE_DISTANCE" not in links[0]  # not on the autopilot's link
    assert links[1]["OBSTACLE_DISTANCE"] == svc.service.counters.rx["OBSTACLE_DISTANCE"] > 100
    assert links[0]["LOCAL_POSITION_NED"] > 100  # the autopilot's stream stays link 0


def test_rotation_at_the_size_limit_loses_nothing(tmp_path: Path) -> None:
    """A whole run rotating every 64 KiB: each file stays under the limit (plus one
    frame), opens on its own, and the files in order are the run, frame for frame.
    The MCAP rotates too, each file a complete MCAP that starts with the path."""
    sc = scenario("box")
    limit = 64 * 1024

    async def main() -> tuple[ServiceRun, SimHarness]:
        sim = SimHarness(sc, lockstep_period_s=1.0 / sc.guidance.rate_hz)
        await sim.start()
        doc = service_config(
            sc, f"udpout:127.0.0.1:{sim.port}", service={"state_dir": str(tmp_path)}
        )
        doc["record"] = {"tlog": "flight.tlog", "max_bytes": limit, "keep": 50}
        cfg = config_from(doc, tmp_path)
        from smz_rover.telemetry.foxglove_sink import FoxgloveSink

        sink = FoxgloveSink("rover1", mcap_path=str(tmp_path / "flight.mcap"), max_bytes=limit)
        svc = ServiceRun(cfg, lockstep=True)
        service = svc.start()
        service.telemetry = sink
        await within(sim.when(lambda ap: ap.mode == HOLD), 60.0, "the end of the path")
        await svc.close()
        await sim.close()
        return svc, sim

    svc, sim = run_async(main, 90.0)
    files = _tlog_files(tmp_path / "flight.tlog", 50)
    assert len(files) >= 2, "the run's log never reached the limit"
    frames = []
    for f in files:
        assert f.stat().st_size <= limit + MAX_FRAME, f
        frames += _read_tlog(f)
    sent = [m for m in frames if m._link == 3 and m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert [(m.vx, m.yaw_rate) for m in sent] == [(sp.u, sp.yaw_rate) for sp in sim.setpoints]
    stamps = [m._timestamp for m in frames]
    assert stamps == sorted(stamps)
    # MCAP: complete files, the states of the run across them, each with the path
    mcaps = _tlog_files(tmp_path / "flight.mcap", 50)
    assert len(mcaps) >= 2
    states = []
    for f in mcaps:
        with f.open("rb") as fh:
            reader = make_reader(fh)
            assert reader.get_summary() is not None, f  # finished: it has its summary
            topics = [(ch.topic, json.loads(m.data) if ch.message_encoding == "json" else None)
                      for _, ch, m in reader.iter_messages()]  # fmt: skip
        assert "smz/rover1/path" in {t for t, _ in topics}, f
        states += [m for t, m in topics if t == "smz/rover1/telemetry/state"]
    ts = [s["t"] for s in states]
    assert ts == sorted(ts) and len(ts) == len(set(ts))
    assert svc.service is not None
    # every tick from the first pose on (the simulated EKF has none for its first
    # seconds), across the files, none lost at a rotation
    assert ts == [k.t for k in svc.ticks if k.t >= ts[0]]
    first_drive = next(k.t for k in svc.ticks if k.decision.action.value == "drive")
    assert ts[0] <= first_drive  # the oldest file is the run's start (none deleted)


def test_recorder_rotation_keeps_the_newest(tmp_path: Path) -> None:
    """``keep`` bounds the disk: the oldest files go, the newest stay, none grows past
    the limit; a queue that overflows drops and counts instead of blocking."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    frame = bytes(mav.heartbeat_encode(18, 8, 0, 0, 3).pack(mav))
    clock = [1_700_000_000_000_000]

    def now_us() -> int:
        clock[0] += 1000
        return clock[0]

    path = tmp_path / "r.tlog"
    rec = TlogRecorder(str(path), max_bytes=64 * 1024, keep=2, clock_us=now_us)
    assert rec.start()
    recorded = 0
    while recorded * (8 + len(frame)) < 10 * 64 * 1024:
        for _ in range(4000):  # below the queue's bound (8192): nothing may drop
            rec.record(frame, True)
        recorded += 4000
        wait_until_sync(lambda n=recorded: rec.stats.frames == n, 10.0, "the writer draining")
    rec.close()
    assert rec.stats.dropped == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["r.1.tlog", "r.2.tlog", "r.tlog"]
    newest = _read_tlog(path)
    older = _read_tlog(tmp_path / "r.1.tlog")
    assert older[-1]._timestamp <= newest[0]._timestamp
    for p in tmp_path.iterdir():
        assert p.stat().st_size <= 64 * 1024 + MAX_FRAME
    assert rec.stats.rotations >= 9


def test_a_full_queue_drops_and_counts(tmp_path: Path) -> None:
    rec = TlogRecorder(str(tmp_path / "q.tlog"), max_bytes=1 << 20, keep=1, queue_frames=10)
    for _ in range(25):  # not started: nobody drains
        rec.record(b"\xfd" + bytes(20), False)
    assert rec.stats.dropped == 15


def _cli(
    args: list[str], env: dict[str, str] | None = None, pre: str = ""
) -> subprocess.CompletedProcess[str]:
    code = f"import sys\n{pre}\nfrom smz_rover.cli import main\nsys.exit(main(sys.argv[1:]))"
    return subprocess.run(
        [PY, "-c", code, *args], capture_output=True, text=True, timeout=60, check=False,
        cwd=REPO, env=env,
    )  # fmt: skip


_HIDE_FOXGLOVE = """
import sys


class _WithoutFoxglove:
    # The path finder that finds installed packages, blind to one of them: for
    # importlib (import, find_spec) foxglove is then simply not installed.
    def __init__(self, finder):
        self._finder = finder

    def find_spec(self, name, path=None, target=None):
        if name == "foxglove" or name.startswith("foxglove."):
            return None
        return self._finder.find_spec(name, path, target)

    def __getattr__(self, attr):
        return getattr(self._finder, attr)


sys.meta_path[:] = [
    _WithoutFoxglove(f) if getattr(f, "__name__", "") == "PathFinder" else f
    for f in sys.meta_path
]
"""


def _without_foxglove(folder: Path) -> dict[str, str]:
    """An environment in which ``import foxglove`` fails as if it were not installed."""
    folder.mkdir()
    (folder / "sitecustomize.py").write_text(_HIDE_FOXGLOVE)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(folder), str(REPO)])
    return env


def test_record_mcap_without_the_foxglove_sdk_is_one_config_error(tmp_path: Path) -> None:
    """Broken on purpose: a foxglove_available() that does not try the import lets
    `run` reach the sink and die in a traceback (ModuleNotFoundError) instead."""
    sc = scenario("box")
    doc = service_config(sc, "udpin:127.0.0.1:14550", service={"state_dir": str(tmp_path)})
    doc["record"] = {"mcap": "flight.mcap"}
    cfg = write_config(doc, tmp_path / "service.yaml")
    # As if foxglove-sdk were not installed: a sitecustomize on PYTHONPATH puts a finder
    # first on sys.meta_path that says there is no such module, as for a package never
    # installed (ModuleNotFoundError), for this interpreter and any it starts.
    hidden = _without_foxglove(tmp_path / "no-foxglove")
    probe = "import importlib.util as u; print(u.find_spec('foxglove')); import foxglove"
    proc = subprocess.run(
        [PY, "-c", probe], capture_output=True, text=True, timeout=60, check=False, env=hidden
    )
    assert proc.stdout.strip() == "None" and "ModuleNotFoundError" in proc.stderr, proc.stderr
    for command in (["run", "--config", str(cfg)], ["check-config", str(cfg)]):
        proc = _cli(command, env=hidden)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1, proc.stderr
        assert "record.mcap = 'flight.mcap'" in lines[0] and "foxglove-sdk" in lines[0]
    doc["record"] = {}
    doc["telemetry"] = {"foxglove": "127.0.0.1:8766"}
    proc = _cli(["run", "--config", str(write_config(doc, tmp_path / "live.yaml"))], env=hidden)
    assert proc.returncode == 2 and "telemetry.foxglove" in proc.stderr, proc.stderr
    # With the SDK the same file is fine (the error was the SDK, not the file).
    assert _cli(["check-config", str(cfg)]).returncode == 0
    # Without the SDK, the service and a .tlog need nothing of it.
    doc["telemetry"] = {}
    doc["record"] = {"tlog": "flight.tlog"}
    tlog_only = write_config(doc, tmp_path / "tlog.yaml")
    proc = _cli(["check-config", str(tlog_only)], env=hidden)
    assert proc.returncode == 0, proc.stderr
    imports = "import smz_rover.app, smz_rover.service.cli, smz_rover.service.daemon"
    code = f"{imports}\nprint('ok')"
    proc = subprocess.run(
        [PY, "-c", code], capture_output=True, text=True, timeout=60, check=False, env=hidden
    )
    assert proc.stdout.strip() == "ok", proc.stderr


def test_a_record_path_outside_the_state_directory_is_refused(tmp_path: Path) -> None:
    sc = scenario("box")
    doc = service_config(sc, "udpin:127.0.0.1:14550", service={"state_dir": str(tmp_path / "s")})
    for path in ("/tmp/flight.tlog", "../flight.tlog"):
        doc["record"] = {"tlog": path}
        cfg = tmp_path / "bad.yaml"
        cfg.write_text(json.dumps(doc))
        proc = _cli(["check-config", str(cfg)])
        assert proc.returncode == 2, proc.stderr
        (line,) = proc.stderr.strip().splitlines()
        assert f"record.tlog = {path!r}: must be inside service.state_dir" in line


# -- the live Foxglove server --------------------------------------------------------------

# The Foxglove SDK's server negotiates "foxglove.sdk.v1": the foxglove.websocket.v1
# protocol under its new name (ros-foxglove-bridge issue #382: "we updated the protocol
# version from foxglove.websocket.v1 to foxglove.sdk.v1"), and it refuses a client that
# offers only the old name. This client offers both and speaks v1 as its spec says
# (foxglove/ws-protocol docs/spec.md).
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
LOOP = {
    "name": "loop",
    "path": {"waypoints": [[0, 0], [0, 12], [12, 12], [12, 0]], "closed": True},
    "timeout_s": 3600,
}


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _foxglove_client(
    port: int, topic: str, count: int
) -> tuple[dict[str, Any], list[tuple[int, Any]], dict[str, str]]:
    """serverInfo, then the advertisement of ``topic``, subscribe, ``count`` messages
    decoded with the advertised protobuf schema: (serverInfo, [(log time ns, msg)],
    {every topic advertised meanwhile: its schema name})."""
    uri = f"ws://127.0.0.1:{port}"
    for _ in range(500):  # the service process may not be listening yet
        try:
            ws = await websockets.connect(uri, subprotocols=[Subprotocol(p) for p in SUBPROTOCOLS])
            break
        except OSError:
            await asyncio.sleep(0.02)
    else:
        raise AssertionError(f"no Foxglove server at {uri}")
    async with ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        info = json.loads(await ws.recv())
        assert info["op"] == "serverInfo"
        channel = None
        advertised: dict[str, str] = {}
        while channel is None:
            msg = json.loads(await ws.recv())
            if msg["op"] == "advertise":
                advertised |= {c["topic"]: c["schemaName"] for c in msg["channels"]}
                channel = next((c for c in msg["channels"] if c["topic"] == topic), None)
        assert channel["encoding"] == "protobuf" and channel["schemaName"] == "foxglove.PoseInFrame"
        schema = Schema(
            id=1,
            name=channel["schemaName"],
            encoding="protobuf",
            data=base64.b64decode(channel["schema"]),
        )
        decode = DecoderFactory().decoder_for("protobuf", schema)
        assert decode is not None
        await ws.send(
            json.dumps(
                {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel["id"]}]}
            )
        )
        got: list[tuple[int, Any]] = []
        while len(got) < count:
            data = await ws.recv()
            if isinstance(data, str):
                msg = json.loads(data)  # more advertisements, status
                if msg["op"] == "advertise":
                    advertised |= {c["topic"]: c["schemaName"] for c in msg["channels"]}
                continue
            opcode, sub_id, log_time = struct.unpack_from("<BIQ", data)
            assert opcode == 1 and sub_id == 7
            got.append((log_time, decode(data[13:])))
    return info, got, advertised


def test_the_live_server_speaks_foxglove_and_follows_the_truth(tmp_path: Path) -> None:
    sc = parse_scenario(LOOP)
    port = _free_tcp_port()
    log = tmp_path / "service.log"

    async def main() -> tuple[dict[str, Any], list[tuple[int, Any]], dict[str, str], Any]:
        sim = SimHarness(sc, lockstep_period_s=1.0 / sc.guidance.rate_hz)
        await sim.start()
        doc = service_config(
            sc, f"udpout:127.0.0.1:{sim.port}", service={"state_dir": str(tmp_path)}
        )
        doc["telemetry"] = {"foxglove": f"127.0.0.1:{port}"}
        cfg = write_config(doc, tmp_path / "service.yaml")
        with process(smz_rover_cmd("run", "--config", str(cfg), "--lockstep"), log) as proc:
            try:
                info, got, advertised = await asyncio.wait_for(
                    _foxglove_client(port, "smz/rover1/telemetry/pose", 200), 60.0
                )
                assert proc.poll() is None, tail(log)
            finally:
                proc.terminate()
                await asyncio.to_thread(proc.wait, 10)
                await sim.close()
        return info, got, advertised, sim.ap

    info, got, advertised, ap = run_async(main, 120.0)
    assert info["name"] == "smz-rover rover1"
    # The same channels as the MCAP's (tests/scenario/test_records.py), the simulated
    # world aside: a rover has none.
    assert advertised == {
        "smz/rover1/telemetry/state": "smz.State",
        "smz/rover1/telemetry/plot": "smz.Plot",
        "smz/rover1/telemetry/tf": "foxglove.FrameTransform",
        "smz/rover1/telemetry/pose": "foxglove.PoseInFrame",
        "smz/rover1/telemetry/smz": "foxglove.SceneUpdate",
        "smz/rover1/telemetry/trail": "foxglove.PosesInFrame",
        "smz/rover1/telemetry/ranges": "foxglove.PointCloud",
        "smz/rover1/path": "foxglove.SceneUpdate",
        "smz/rover1/events": "foxglove.Log",
    }
    top_speed = sc.vehicle.wheel_radius_m * sc.vehicle.wheel_speed_max_rad_s
    truth = ap.truth
    moving = 0
    for log_time, pose in got:
        t = log_time / 1e9  # the state's stamp: the simulator's time in lockstep
        row = min(truth, key=lambda r: abs(r.t - t))
        # The truth is sampled every 20 ms: the rover moves at most top speed x the gap.
        bound = top_speed * abs(row.t - t) + 1e-4
        assert (
            math.hypot(pose.pose.position.x - row.east, pose.pose.position.y - row.north) <= bound
        )
        moving += row.u > 0.5
    assert moving >= len(got) // 2  # driving its loop, not parked
    assert got[-1][0] > got[0][0]
