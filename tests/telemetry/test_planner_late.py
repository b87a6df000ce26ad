"""A late joiner gets the planner's latest plan and map (issue 18): the rover's
queryables on ``smz/<id>/planner/plan`` and ``.../map`` answer with the last message
put, and the dashboard asks them when it starts and when a rover appears, as it does
for the path. Without them a dashboard started after a plan sees none until the next
plan (and the map until the next map, up to a second later).

Real snapshots (``Replanner`` on a scan of a wall, conftest's ``wall_plans``); zenoh on
loopback, multicast scouting off, explicit tcp/127.0.0.1 endpoints, sessions closed."""

from __future__ import annotations

import asyncio
import json
import queue
import time
from collections.abc import Iterator
from typing import Any

import aiohttp
import pytest

from smz_rover.config import TelemetryConfig
from smz_rover.telemetry import keys
from smz_rover.telemetry.publisher import TelemetryPublisher, map_report, plan_report
from smz_rover.telemetry.webapp import Dashboard
from tests.telemetry import test_fleet_security as fleet

WAIT_S = 20.0
# The fleet's credentials and router (loopback, mutual TLS, the generated access control).
fleet_dir, router, sessions = fleet.fleet_dir, fleet.router, fleet.sessions
PLAN_KEY, MAP_KEY = keys.vehicle_key("r1", keys.PLAN), keys.vehicle_key("r1", keys.MAP)


@pytest.fixture
def planned(open_session: Any, endpoint: str, wall_plans: Any) -> Iterator[dict[str, Any]]:
    """A rover (the publisher, listening on ``endpoint``) that has put two plans and one
    map, seen put by an early subscriber; yields the last plan and map messages put."""
    first, second = wall_plans([0.0, 0.2])  # within MAP_PERIOD_S: one map, the first's
    early = open_session(connect=[endpoint])
    got: queue.Queue[tuple[str, dict[str, Any]]] = queue.Queue()
    early.declare_subscriber(
        "smz/r1/**", lambda s: got.put((str(s.key_expr), json.loads(s.payload.to_bytes())))
    )
    pub = TelemetryPublisher(TelemetryConfig(enabled=True, listen=[endpoint]), "r1")
    try:
        assert pub.start()
        # The early subscriber is known to the publisher once the path gets through.
        pub.publish_path([(0.0, 0.0), (0.0, 4.5)], False)
        _wait(got, lambda k, v: k == "smz/r1/path")
        for snap in (first, second):
            pub.offer_plan(snap)
            _wait(got, lambda k, v, t=snap.made_at: k == PLAN_KEY and v["t"] == t)
        expected = {
            PLAN_KEY: json.loads(json.dumps(plan_report(second))),
            MAP_KEY: json.loads(json.dumps(map_report(first))),
        }
        yield expected
    finally:
        pub.close()


def _wait(got: queue.Queue[tuple[str, dict[str, Any]]], pred: Any) -> dict[str, Any]:
    deadline = time.monotonic() + WAIT_S
    while True:
        k, v = got.get(timeout=max(deadline - time.monotonic(), 0.0))
        if pred(k, v):
            return v


def test_a_session_opened_after_the_plan_gets_it_by_query(
    planned: dict[str, Any], open_session: Any, endpoint: str
) -> None:
    late = open_session(connect=[endpoint])
    answers: dict[str, list[dict[str, Any]]] = {PLAN_KEY: [], MAP_KEY: []}
    deadline = time.monotonic() + WAIT_S
    # Until the rover's queryables are known to the new session (its first gets may
    # go out before the declarations came in): each get waits for its replies.
    while not all(answers.values()) and time.monotonic() < deadline:
        for key, out in answers.items():
            for reply in late.get(key, timeout=2.0) if not out else ():
                assert reply.ok is not None, reply.err
                assert str(reply.ok.key_expr) == key
                assert str(reply.ok.encoding) == "application/json"
                out.append(json.loads(reply.ok.payload.to_bytes()))
    # One answer each, the last put: the second plan, and the map put with the first.
    assert answers == {key: [message] for key, message in planned.items()}
    assert answers[PLAN_KEY][0]["t"] == 0.2 and answers[MAP_KEY][0]["t"] == 0.0


def test_a_dashboard_started_after_the_plan_streams_it_and_the_map(
    planned: dict[str, Any], endpoint: str
) -> None:
    """The browser's SSE stream of a dashboard that joined after the plan and the map
    were put (and nothing is put again) carries both."""

    async def body() -> dict[str, dict[str, Any]]:
        dash = Dashboard(TelemetryConfig(connect=[endpoint]), "127.0.0.1", 0)
        seen: dict[str, dict[str, Any]] = {}
        try:
            url = await dash.start()
            headers = {"Accept": "text/event-stream"}
            async with (
                aiohttp.ClientSession() as http,
                http.get(url + "smz/r1/planner/**", headers=headers) as resp,
                asyncio.timeout(WAIT_S),
            ):
                async for raw in resp.content:
                    line = raw.decode().rstrip("\n")
                    if line.startswith("data: "):
                        sample = json.loads(line[len("data: ") :])
                        seen[sample["key"]] = sample["value"]
                    if set(seen) == set(planned):
                        break
        except TimeoutError:
            pass  # what came is checked below
        finally:
            await dash.close()
        return seen

    assert asyncio.run(body()) == planned


def test_before_any_plan_the_rover_answers_no_planner_query(
    open_session: Any, endpoint: str
) -> None:
    pub = TelemetryPublisher(TelemetryConfig(enabled=True, listen=[endpoint]), "r1")
    try:
        assert pub.start()
        pub.publish_path([(0.0, 0.0), (0.0, 4.5)], False)
        late = open_session(connect=[endpoint])
        path: list[Any] = []
        deadline = time.monotonic() + WAIT_S
        while not path and time.monotonic() < deadline:  # the rover's queryables known
            path = [r.ok for r in late.get("smz/r1/path", timeout=2.0) if r.ok is not None]
        assert path
        assert [r for r in late.get("smz/r1/planner/*", timeout=2.0)] == []
    finally:
        pub.close()


def test_through_the_fleets_router_a_dashboard_gets_the_plan_another_rover_does_not(
    fleet_dir: Any, router: str, sessions: list[Any], wall_plans: Any
) -> None:
    """Mutual TLS and the generated access control on the fleet's router (loopback): a
    dashboard's query of rover1's plan is answered; rover2's is not, while rover2's
    query of rover1's status, on the same links and after it, is (the positive control:
    the refusal is not a link that is down)."""
    (snap,) = wall_plans([0.0])
    pub = TelemetryPublisher(fleet.telemetry(fleet_dir, "rover1", connect=[router]), "rover1")
    plan_key = keys.vehicle_key("rover1", keys.PLAN)
    status_key = keys.vehicle_key("rover1", keys.STATUS)
    try:
        assert pub.start()
        pub.offer_plan(snap)
        dash = fleet.member(fleet_dir, fleet.DASHBOARD, router, sessions)
        got: list[dict[str, Any]] = []
        deadline = time.monotonic() + WAIT_S
        while not got and time.monotonic() < deadline:  # the plan put, the queryable known
            got = [json.loads(r.ok.payload.to_bytes()) for r in dash.get(plan_key, timeout=2.0)
                   if r.ok is not None]  # fmt: skip
        assert got == [json.loads(json.dumps(plan_report(snap)))]
        rover2 = fleet.member(fleet_dir, "rover2", router, sessions)
        status: list[Any] = []
        refused: list[Any] = []
        deadline = time.monotonic() + WAIT_S
        while not status and time.monotonic() < deadline:
            refused += [r for r in rover2.get(plan_key, timeout=2.0) if r.ok is not None]
            status = [r.ok for r in rover2.get(status_key, timeout=2.0) if r.ok is not None]
        assert status, "rover2's status query was never answered"
        assert refused == []
    finally:
        pub.close()
