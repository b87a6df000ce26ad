"""What a scenario run records beside summary.json: the MAVLink .tlog and the MCAP.

Both are read back with other tools than the ones that wrote them: the MCAP with the
``mcap`` package's reader (protobuf messages decoded from the schemas in the file by
``mcap-protobuf-support``, not by the Foxglove SDK that wrote them), the .tlog with
pymavlink's ``mavutil.mavlink_connection`` and its ``mavlogdump.py``.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import shutil
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from pymavlink import mavutil

from smz_rover.cli import main
from smz_rover.scenario.runner import MCAP_FILE, TLOG_FILE
from smz_rover.world.model import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "sitl" / "scenarios"
NAME = "moving-crossing"  # a moving pillar: the world changes, the SMZ engages
VID = "rover1"
PER_STATE = {  # one message per state the service published (every tick with a pose)
    f"smz/{VID}/telemetry/state": "smz.State",
    f"smz/{VID}/telemetry/plot": "smz.Plot",
    f"smz/{VID}/telemetry/tf": "foxglove.FrameTransform",
    f"smz/{VID}/telemetry/pose": "foxglove.PoseInFrame",
    f"smz/{VID}/telemetry/smz": "foxglove.SceneUpdate",
}
OTHERS = {
    f"smz/{VID}/telemetry/trail": "foxglove.PosesInFrame",
    f"smz/{VID}/telemetry/ranges": "foxglove.PointCloud",
    f"smz/{VID}/path": "foxglove.SceneUpdate",
    f"smz/{VID}/events": "foxglove.Log",
    "sim/world/obstacles": "foxglove.SceneUpdate",
}
# LOCAL_POSITION_NED carries float32: the service's pose is the truth rounded to that.
F32_REL = 2.0**-24


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One `smz-rover scenario run` (recording is on by default)."""
    out = tmp_path_factory.mktemp("records")
    assert main(["scenario", "run", str(SCENARIOS / f"{NAME}.yaml"), "--out", str(out)]) == 0
    return out


def _rows(out: Path) -> list[dict[str, str]]:
    with (out / "trajectory.csv").open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _mcap(out: Path) -> tuple[dict[str, str], list[tuple[str, int, Any]]]:
    """(topic -> schema name, [(topic, log_time, decoded)]) in file order."""
    with (out / MCAP_FILE).open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        schemas = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        messages = []
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                decoded: Any = json.loads(message.data)
            else:
                assert channel.message_encoding == "protobuf" and schema is not None
                decoded = _protobuf(schema, message.data)
            messages.append((channel.topic, message.log_time, decoded))
    return schemas, messages


_decoders: dict[int, Any] = {}


def _protobuf(schema: Any, data: bytes) -> Any:
    decoder = _decoders.get(schema.id)
    if decoder is None:
        decoder = _decoders[schema.id] = DecoderFactory().decoder_for("protobuf", schema)
    return decoder(data)


def test_the_mcap_has_the_telemetry_in_foxglove_schemas(outputs: Path) -> None:
    schemas, messages = _mcap(outputs)
    assert schemas == {**PER_STATE, **OTHERS}
    counts = Counter(topic for topic, _, _ in messages)
    rows = _rows(outputs)
    states = [m for topic, _, m in messages if topic == f"smz/{VID}/telemetry/state"]
    # Every tick from the first pose on published one state, and nothing else did: the
    # states' service times are the trajectory's tick times from there on, one for one.
    first = next(i for i, r in enumerate(rows) if float(r["t"]) == states[0]["t"])
    assert [s["t"] for s in states] == [float(r["t"]) for r in rows[first:]]
    assert first <= 2  # the first pose comes within a tick or two of the start
    for topic in PER_STATE:
        assert counts[topic] == len(states), topic
    assert counts[f"smz/{VID}/telemetry/ranges"] > len(states) / 3  # lidar at 10 Hz of 20
    kinds = [m.name.split("/")[-1] for topic, _, m in messages if topic == f"smz/{VID}/events"]
    assert {"path", "link", "engage", "avoid_on", "avoid_off"} <= set(kinds)
    # log times are the states' stamps (the simulator's time in lockstep), in order
    times = [t for topic, t, _ in messages if topic in PER_STATE]
    assert times == sorted(times)


def test_the_mcap_poses_are_the_trajectory(outputs: Path) -> None:
    _, messages = _mcap(outputs)
    rows = _rows(outputs)
    states = [m for topic, _, m in messages if topic == f"smz/{VID}/telemetry/state"]
    tfs = [(t, m) for topic, t, m in messages if topic == f"smz/{VID}/telemetry/tf"]
    poses = [m for topic, _, m in messages if topic == f"smz/{VID}/telemetry/pose"]
    first = next(i for i, r in enumerate(rows) if float(r["t"]) == states[0]["t"])
    assert len(tfs) == len(poses) == len(rows) - first > 100
    for row, (log_time, tf), pose in zip(rows[first:], tfs, poses, strict=True):
        assert log_time == round(float(row["t"]) * 1e9)  # the stamp: simulator time
        north, east = float(row["north"]), float(row["east"])
        assert tf.parent_frame_id == "map" and tf.child_frame_id == VID
        # x east, y north (ENU): the truth, rounded to float32 by LOCAL_POSITION_NED
        assert tf.translation.x == pytest.approx(east, abs=F32_REL * max(abs(east), 1.0))
        assert tf.translation.y == pytest.approx(north, abs=F32_REL * max(abs(north), 1.0))
        assert pose.pose.position.x == tf.translation.x
        assert pose.pose.position.y == tf.translation.y
        # ENU yaw = 90 deg - compass heading; ATTITUDE's yaw is float32 too
        q = tf.rotation
        yaw = math.degrees(2.0 * math.atan2(q.z, q.w))
        error = (90.0 - yaw - float(row["heading_deg"]) + 180.0) % 360.0 - 180.0
        assert abs(error) <= 1e-4


def test_the_mcap_shows_the_moving_obstacle_where_it_was(outputs: Path) -> None:
    scenario = load_scenario(SCENARIOS / f"{NAME}.yaml")
    moving = [ob for ob in scenario.world.obstacles if any(ob.velocity)]
    assert len(moving) == 1 and moving[0].circle is not None
    ob = moving[0]
    assert ob.circle is not None
    _, messages = _mcap(outputs)
    worlds = [(t, m) for topic, t, m in messages if topic == "sim/world/obstacles"]
    assert len(worlds) > 100  # a moving world is logged with every state
    # the cylinders are the world's circles, in the scenario's order
    k = [o for o in scenario.world.obstacles if o.circle is not None].index(ob)
    for log_time, update in worlds:
        t = log_time / 1e9
        cyl = update.entities[0].cylinders[k]
        north = ob.circle.center[0] + ob.velocity[0] * t
        east = ob.circle.center[1] + ob.velocity[1] * t
        assert cyl.pose.position.x == pytest.approx(east, abs=1e-9)
        assert cyl.pose.position.y == pytest.approx(north, abs=1e-9)
        assert cyl.size.x == pytest.approx(2 * ob.circle.radius)


def test_the_mcap_smz_scene_follows_the_avoidance(outputs: Path) -> None:
    _, messages = _mcap(outputs)
    states = [m for topic, _, m in messages if topic == f"smz/{VID}/telemetry/state"]
    scenes = [m for topic, _, m in messages if topic == f"smz/{VID}/telemetry/smz"]
    plots = [m for topic, _, m in messages if topic == f"smz/{VID}/telemetry/plot"]
    assert any(s["avoiding"] for s in states)
    for state, scene, plot in zip(states, scenes, plots, strict=True):
        entity = scene.entities[0]
        assert plot["avoiding"] == int(state["avoiding"])
        assert plot["u"] == state["u"] and plot["w_left"] == state["w_left"]
        if state["avoiding"]:
            # C_OA and its SMZ circle of radius r_S
            (circle,) = entity.lines
            c_n, c_e = state["c_oa_ne"]
            radii = [math.hypot(p.x - c_e, p.y - c_n) for p in circle.points]
            assert radii == pytest.approx([state["r_s"]] * len(radii), abs=1e-9)
        else:
            assert not entity.lines


def test_the_tlog_reads_back_with_pymavlink(outputs: Path) -> None:
    log = mavutil.mavlink_connection(str(outputs / TLOG_FILE))
    sent: Counter[str] = Counter()
    received: Counter[str] = Counter()
    last = -math.inf
    while (msg := log.recv_match()) is not None:
        assert msg.get_type() != "BAD_DATA"
        assert msg._timestamp >= last  # monotonic
        last = msg._timestamp
        (sent if msg._link == 3 else received)[msg.get_type()] += 1
    assert set(sent) == {
        "HEARTBEAT",
        "COMMAND_LONG",
        "TIMESYNC",
        "SET_POSITION_TARGET_LOCAL_NED",
        "STATUSTEXT",
    }
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "OBSTACLE_DISTANCE"} <= set(received)
    summary = json.loads((outputs / "summary.json").read_text())
    # every setpoint of the run, plus the final stop at shutdown
    assert sent["SET_POSITION_TARGET_LOCAL_NED"] >= summary["setpoints"]


def test_mavlogdump_opens_the_tlog(outputs: Path) -> None:
    tool = shutil.which("mavlogdump.py") or str(Path(sys.executable).parent / "mavlogdump.py")
    args = [sys.executable, tool, "--types", "SET_POSITION_TARGET_LOCAL_NED"]
    proc = subprocess.run(
        [*args, str(outputs / TLOG_FILE)], capture_output=True, text=True, timeout=120, check=False
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [ln for ln in proc.stdout.splitlines() if "SET_POSITION_TARGET_LOCAL_NED" in ln]
    summary = json.loads((outputs / "summary.json").read_text())
    assert len(lines) >= summary["setpoints"]


def test_recording_keeps_the_service_memory_flat(tmp_path: Path) -> None:
    """The soak's rule (scenario/soak.py: under 1 MB/h of simulated driving after the
    warm-up, bytes reachable from the Service instance) over a 13-minute loop at the
    40 Hz Rover streams, with the .tlog and the .mcap on, rotating at 4 MB. Broken on
    purpose: a sink that keeps every state it was offered (a list in offer_state)
    fails it. 13 minutes: the fit starts when the service's bounded deques are full,
    about 500 s in (latency_s fills at the rate of new poses, about 40 a second), and
    needs 120 s after that."""
    from smz_rover.scenario import soak

    long = soak.run_long(0, 13.0, tmp_path, record=True)
    assert long["run"]["outcome"] in ("timeout", "stopped"), long["run"]  # a loop never ends
    assert long["flat"] is True, long["fit"]
    records = tmp_path / "long-records"
    names = {p.name for p in records.iterdir()}
    assert {TLOG_FILE, MCAP_FILE, "mavlink.1.tlog", "telemetry.1.mcap"} <= names


def test_mavexplorer_loads_the_tlog(outputs: Path) -> None:
    """MAVExplorer's own loader (`loadfile` in MAVProxy/tools/MAVExplorer.py: a
    progress callback makes pymavlink read a .tlog with its memory-mapped reader, a
    second parser) sees every frame and the flight: MANUAL, then GUIDED (engage: auto)
    until the end (the runner stops as the rover reaches the goal)."""
    path = str(outputs / TLOG_FILE)
    mlog = mavutil.mavlink_connection(
        path, notimestamps=False, zero_time_base=False, progress_callback=lambda _pct: None
    )
    plain = mavutil.mavlink_connection(path)
    count = 0
    while plain.recv_match() is not None:
        count += 1
    assert mlog._count == count
    modes = [mode for mode, _t0, _t1 in mlog.flightmode_list()]
    assert modes[-2:] == ["MANUAL", "GUIDED"]


def test_a_fleet_run_records_every_rover(tmp_path: Path) -> None:
    """Each rover of a fleet file: its own .tlog (its setpoints) and .mcap (its own
    topics, one state per tick of its trajectory-<id>.csv from its first pose)."""
    fleet = SCENARIOS.parent / "fleet" / "head-on.yaml"
    assert main(["scenario", "run", str(fleet), "--out", str(tmp_path), "--no-plot"]) == 0
    for rid in ("west", "east"):
        with (tmp_path / f"telemetry-{rid}.mcap").open("rb") as fh:
            reader = make_reader(fh)
            topics = Counter(ch.topic for _, ch, _ in reader.iter_messages())
        assert {t.split("/")[1] for t in topics if t.startswith("smz/")} == {rid}
        with (tmp_path / f"trajectory-{rid}.csv").open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        states = topics[f"smz/{rid}/telemetry/state"]
        assert len(rows) - 2 <= states <= len(rows)
        frames = _tlog_types(tmp_path / f"mavlink-{rid}.tlog")
        driving = sum(r["action"] in ("drive", "stop") for r in rows)  # a setpoint each
        assert driving > 100 and frames["SET_POSITION_TARGET_LOCAL_NED"] >= driving


def _tlog_types(path: Path) -> Counter[str]:
    log = mavutil.mavlink_connection(str(path))
    out: Counter[str] = Counter()
    while (msg := log.recv_match()) is not None:
        out[msg.get_type()] += 1
    return out


def test_the_mcap_plots_every_number_the_issue_names(outputs: Path) -> None:
    """smz.Plot, one per state: u, r, both wheel speeds and their limit, r_S, the
    cross-track error, and the failsafe/engaged/link flags as 0/1, each the state's;
    the clearance is the nearest range point of the readings logged just before it
    (file order: a state's ranges come first) minus the footprint, recomputed here
    from the PointCloud's float32 bytes. Broken on purpose: a clearance that forgets
    the footprint fails this (and the next test); a failsafe flag always 0 fails only
    the next one, this run never being in failsafe once it has a pose."""
    _, messages = _mcap(outputs)
    footprint = None
    cloud: Any = None
    pairs = []
    pending: dict[str, Any] = {}
    for topic, _, m in messages:
        if topic == f"smz/{VID}/telemetry/ranges":
            cloud = m
        elif topic == f"smz/{VID}/telemetry/state":
            pending = {"state": m, "cloud": cloud}
        elif topic == f"smz/{VID}/telemetry/plot":
            pairs.append((pending["state"], m, pending["cloud"]))
    assert len(pairs) > 100
    measured = 0
    for state, plot, cloud in pairs:
        assert plot["t"] == state["t"]
        for key in ("u", "r", "w_left", "w_right", "w_max", "r_s", "cross_track_m"):
            assert plot[key] == state[key], key
        assert plot["failsafe"] == int(state["failsafe"] is not None)
        assert plot["engaged"] == int(state["engaged"])
        assert plot["link_up"] == int(state["link"] == "up")
        footprint = state["footprint_m"]
        if cloud is None or not cloud.data:
            continue
        xyz = struct.iter_unpack("<3f", cloud.data)
        nearest = min(math.hypot(x - state["east"], y - state["north"]) for x, y, _ in xyz)
        # float32 of points within ~50 m of the origin: a few micrometres
        assert plot["clearance_m"] == pytest.approx(nearest - footprint, abs=1e-5)
        measured += 1
    assert measured > len(pairs) / 2
    assert footprint is not None and footprint > 0  # the subtraction is not vacuous


def test_the_mcap_failsafe_flag_is_set_while_the_state_says_failsafe() -> None:
    """A state in failsafe is plotted 1, a driving one 0 (the run above may never be in
    failsafe after its first pose, so the mapping is checked on its own too)."""
    from smz_rover.telemetry.foxglove_map import plot_numbers

    base = {"t": 1.0, "north": 0.0, "east": 0.0, "heading_deg": 0.0, "footprint_m": 0.2}
    assert plot_numbers({**base, "failsafe": "range data stale"}, None)["failsafe"] == 1
    assert plot_numbers({**base, "failsafe": None}, None)["failsafe"] == 0
    ranges = {"points_ne": [[3.0, 4.0], [10.0, 0.0]]}
    assert plot_numbers(base, ranges)["clearance_m"] == pytest.approx(5.0 - 0.2)


def test_the_mcap_trail_and_path_are_the_runs(outputs: Path) -> None:
    """The PosesInFrame trail: the rover's own poses (those of its states, in order,
    at least 0.2 m apart, the last 500), each trail ending at the pose of its time. The
    path's SceneUpdate: the scenario's path as the service samples it (fillets in)."""
    _, messages = _mcap(outputs)
    poses: list[tuple[float, float]] = []
    trails = 0
    for topic, _, m in messages:
        if topic == f"smz/{VID}/telemetry/pose":
            poses.append((m.pose.position.x, m.pose.position.y))
        elif topic == f"smz/{VID}/telemetry/trail":
            trail = [(p.position.x, p.position.y) for p in m.poses]
            assert 0 < len(trail) <= 500
            it = iter(poses)
            assert all(p in it for p in trail)  # a subsequence of the poses so far
            gaps = [math.dist(a, b) for a, b in itertools.pairwise(trail)]
            assert all(g >= 0.2 - 1e-6 for g in gaps)
            assert math.dist(trail[-1], poses[-1]) < 0.2 + 1e-6  # up to date
            trails += 1
    assert trails >= 10  # one a second over the run
    scenario = load_scenario(SCENARIOS / f"{NAME}.yaml")
    expected = scenario.build_path().polyline_ne()
    paths = [m for topic, _, m in messages if topic == f"smz/{VID}/path"]
    assert paths
    for update in paths:
        (line,) = update.entities[0].lines
        got = [c for p in line.points for c in (p.y, p.x)]
        assert got == pytest.approx([c for point in expected for c in point], abs=1e-9)
