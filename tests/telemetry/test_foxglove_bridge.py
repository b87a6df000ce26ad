"""`smz-rover dashboard --foxglove`: two rovers' zenoh telemetry in one Foxglove server.

Two publishers (the service's own TelemetryPublisher) put states on zenoh; the
dashboard bridges smz/** into a Foxglove WebSocket server; a client speaking the
Foxglove WebSocket protocol v1 (offering ``foxglove.websocket.v1`` and its new name
``foxglove.sdk.v1``, which the SDK's server picks) subscribes to both rovers' poses
and must get what each rover published, in its own frame.
"""

from __future__ import annotations

import asyncio
import base64
import json
import math
import struct
import threading
import time
from typing import Any

import pytest
import websockets
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.typing import Subprotocol

from smz_rover.config import TelemetryConfig
from smz_rover.telemetry.dashboard import serve_dashboard
from smz_rover.telemetry.foxglove_sink import RESEND_EVERY_S, RoverView
from smz_rover.telemetry.publisher import TelemetryPublisher, map_report, plan_report

SUBPROTOCOLS = [Subprotocol("foxglove.websocket.v1"), Subprotocol("foxglove.sdk.v1")]


def _state(vehicle: int, t: float) -> dict[str, Any]:
    """Rover k drives east along north = 3 k at 1 m/s."""
    return {"t": t, "stamp": 1000.0 + t, "north": 3.0 * vehicle, "east": t, "heading_deg": 90.0}


async def _client(port: int, topics: list[str], per_topic: int) -> dict[str, list[tuple[int, Any]]]:
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        assert json.loads(await ws.recv())["op"] == "serverInfo"
        channels: dict[str, dict[str, Any]] = {}
        while set(channels) != set(topics):
            msg = await ws.recv()
            if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                for ch in json.loads(msg)["channels"]:
                    if ch["topic"] in topics:
                        channels[ch["topic"]] = ch
        decoders, by_sub = {}, {}
        for k, (topic, ch) in enumerate(channels.items()):
            data = base64.b64decode(ch["schema"])
            schema = Schema(id=1 + k, name=ch["schemaName"], encoding="protobuf", data=data)
            decoders[k] = DecoderFactory().decoder_for("protobuf", schema)
            by_sub[k] = topic
        subs = [{"id": k, "channelId": channels[t]["id"]} for k, t in by_sub.items()]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        got: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
        while min(len(v) for v in got.values()) < per_topic:
            data = await ws.recv()
            if isinstance(data, bytes) and data[0] == 1:
                _, sub, log_time = struct.unpack_from("<BIQ", data)
                got[by_sub[sub]].append((log_time, decoders[sub](data[13:])))
    return got


def test_the_dashboard_bridges_every_rover_into_one_foxglove_server(endpoint: str) -> None:
    stop_publishing = threading.Event()

    async def main() -> dict[str, list[tuple[int, Any]]]:
        stop = asyncio.Event()
        fox_port: asyncio.Future[int] = asyncio.get_running_loop().create_future()
        dash = asyncio.create_task(
            serve_dashboard(
                [],
                "127.0.0.1",
                0,
                zenoh_listen=[endpoint],
                foxglove=("127.0.0.1", 0),
                on_foxglove=fox_port.set_result,
                on_ready=lambda _url: None,
                stop=stop,
            )
        )
        port = await asyncio.wait_for(fox_port, 20.0)
        pubs = [
            TelemetryPublisher(
                TelemetryConfig(enabled=True, connect=[endpoint], rate_hz=20.0), f"r{k}"
            )
            for k in (1, 2)
        ]
        for p in pubs:
            assert p.start()

        def publish() -> None:
            t = 0.0
            while not stop_publishing.is_set():
                t += 0.05
                for k, p in enumerate(pubs, start=1):
                    p.offer_state(_state(k, t))
                stop_publishing.wait(0.01)  # pacing of a fake rover, not synchronisation

        thread = threading.Thread(target=publish, daemon=True)
        thread.start()
        try:
            topics = ["smz/r1/telemetry/pose", "smz/r2/telemetry/pose"]
            return await asyncio.wait_for(_client(port, topics, 20), 30.0)
        finally:
            stop_publishing.set()
            thread.join(5.0)
            for p in pubs:
                p.close()
            stop.set()
            await dash

    got = asyncio.run(main())
    for k in (1, 2):
        poses = got[f"smz/r{k}/telemetry/pose"]
        assert len(poses) >= 20
        for log_time, pose in poses:
            t = log_time / 1e9 - 1000.0  # the state's stamp
            assert pose.frame_id == "map"
            assert pose.pose.position.y == 3.0 * k  # north, this rover's lane
            assert math.isclose(pose.pose.position.x, t, abs_tol=1e-6)  # east = t


def test_a_bridge_started_after_the_path_and_plan_were_put_shows_them(
    endpoint: str, open_session: Any, wall_plans: Any
) -> None:
    """The rover put its path and its plan before the dashboard started, and no new
    plan since (a rover holding still): the bridge asks the rover's queryables for
    them, and resends them with the states for a Foxglove client that comes later."""
    path = [(0.0, 0.0), (0.0, 4.5), (2.0, 4.5)]
    (snap,) = wall_plans([0.0])
    pub = TelemetryPublisher(TelemetryConfig(enabled=True, listen=[endpoint]), "r1")
    stop_publishing = threading.Event()
    topics = ["smz/r1/path", "smz/r1/planner/plan"]

    async def main() -> dict[str, list[tuple[int, Any]]]:
        stop = asyncio.Event()
        fox_port: asyncio.Future[int] = asyncio.get_running_loop().create_future()
        dash = asyncio.create_task(
            serve_dashboard(
                [endpoint],
                "127.0.0.1",
                0,
                foxglove=("127.0.0.1", 0),
                on_foxglove=fox_port.set_result,
                on_ready=lambda _url: None,
                stop=stop,
            )
        )
        port = await asyncio.wait_for(fox_port, 20.0)

        def publish() -> None:
            t = 0.0
            while not stop_publishing.is_set():
                t += 0.05
                pub.offer_state(_state(1, t))
                stop_publishing.wait(0.01)  # pacing of a fake rover, not synchronisation

        thread = threading.Thread(target=publish, daemon=True)
        thread.start()
        try:
            return await asyncio.wait_for(_client(port, topics, 1), 30.0)
        finally:
            stop_publishing.set()
            thread.join(5.0)
            stop.set()
            await dash

    try:
        assert pub.start()
        pub.publish_path(path, False)
        pub.offer_plan(snap)
        probe = open_session(connect=[endpoint])
        answered: set[str] = set()
        deadline = time.monotonic() + 20.0
        while answered != set(topics) and time.monotonic() < deadline:  # put, queryable up
            for key in set(topics) - answered:
                if any(r.ok is not None for r in probe.get(key, timeout=2.0)):
                    answered.add(key)
        assert answered == set(topics), "the rover never answered for its path and plan"
        got = asyncio.run(main())
    finally:
        pub.close()
    # ENU in the scene: x = east, y = north.
    (_, scene), *_ = got["smz/r1/path"]
    assert [(p.y, p.x) for p in scene.entities[0].lines[0].points] == path
    (_, scene), *_ = got["smz/r1/planner/plan"]
    route = [(p.y, p.x) for p in scene.entities[0].lines[0].points]
    assert len(route) > 1
    expected = [c for p in plan_report(snap)["waypoints_ne"] for c in p]
    assert [c for p in route for c in p] == pytest.approx(expected, abs=1e-9)


def test_a_rover_view_resends_a_plan_and_map_only_when_none_came_for_5_s(
    wall_plans: Any,
) -> None:
    """For live clients that connect later (a Foxglove server keeps no history): the
    latest plan and map again every RESEND_EVERY_S of the rover's time while no new one
    came, each on its own clock; a new file (replay) starts with both."""
    first, second = wall_plans([0.0, 0.2])
    view = RoverView("r1")
    plan_topic, map_topic = "smz/r1/planner/plan", "smz/r1/planner/map"

    def resent(t: float) -> list[str]:
        return [
            name for name, _ in view.on_state(_state(1, t)) if name.startswith("smz/r1/planner")
        ]

    view.on_state(_state(1, 0.0))
    view.on_plan(plan_report(first))
    view.on_map(map_report(first))
    ticks = [round(0.1 * k, 1) for k in range(1, 101)]  # 0.1 ... 10.0 s
    seen: dict[float, list[str]] = {}
    for t in ticks:
        if t == 7.0:  # a new plan (no map with it): the plan's clock starts again
            view.on_plan(plan_report(second))
        names = resent(t)
        if names:
            seen[t] = names
    assert RESEND_EVERY_S == 5.0
    assert seen == {5.0: [plan_topic, map_topic], 10.0: [map_topic]}
    assert [name for name, _ in view.replay()] == [plan_topic, map_topic]
