"""The planner's views over zenoh (issue 18, item 5): the occupied cells a snapshot
carries (bounded), the plan and map messages the publisher puts (one plan message per
new plan, the map at most every MAP_PERIOD_S of service time), and the access rules
that cover the new keys as the rover's others.

The snapshots are real: ``Replanner`` on a scan of a wall (conftest's ``wall_plans``).
Zenoh: multicast scouting off, tcp/127.0.0.1."""

from __future__ import annotations

import json
import queue
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from smz_rover.config import AccessControlConfig, TelemetryConfig
from smz_rover.service.planning import VIEW_CELLS_MAX, view_cells
from smz_rover.telemetry import keys
from smz_rover.telemetry.acl import access_control_block
from smz_rover.telemetry.publisher import MAP_PERIOD_S, TelemetryPublisher, map_report

WAIT_S = 20.0
DOC = Path(__file__).resolve().parents[2] / "docs" / "telemetry.md"
EXAMPLE = re.compile(r"<!-- planner example: (\S+) -->\s*```json\n(.*?)```", re.S)

# -- the cells a snapshot carries ----------------------------------------------------------


def test_a_snapshot_carries_the_occupied_cells_of_what_was_seen(wall_plans: Any) -> None:
    (snap,) = wall_plans([0.0])
    wall = wall_plans.wall
    cells = snap.occupied_ne
    assert snap.occupied_cell_m == pytest.approx(0.05) and cells.shape[0] >= 30
    # Each cell holds a wall point ([north, east] = planar [y, x]), and each wall point
    # is in a cell: centres within half a cell of the points (Chebyshev).
    pts = wall[:, ::-1]
    gap = np.abs(cells[:, None, :] - pts[None, :, :]).max(axis=2)
    assert gap.min(axis=1).max() <= 0.5 * snap.occupied_cell_m + 1e-9
    assert gap.min(axis=0).max() <= 0.5 * snap.occupied_cell_m + 1e-9


@pytest.mark.parametrize("count", [10_000, 300])
def test_many_cells_are_merged_into_coarser_ones_within_the_bound(count: int) -> None:
    rng = np.random.default_rng(7)
    res = 0.05
    ij = np.unique(rng.integers(-400, 400, size=(count, 2)), axis=0)
    fine = (ij + 0.5) * res
    out, cell = view_cells(fine, res, 500)
    assert out.shape[0] <= 500
    if fine.shape[0] <= 500:
        assert cell == res and np.array_equal(out, fine)
        return
    factor = round(cell / res)
    assert factor >= 2 and cell == pytest.approx(factor * res)
    # Every fine cell inside a coarse one, and every coarse one holds a fine one.
    gap = np.abs(fine[:, None, :] - out[None, :, :]).max(axis=2)
    assert gap.min(axis=1).max() <= 0.5 * (cell - res) + 1e-9
    assert gap.min(axis=0).max() <= 0.5 * (cell - res) + 1e-9


def test_the_default_bound_keeps_a_full_window_cheap() -> None:
    res = 0.05
    i, j = np.meshgrid(np.arange(600), np.arange(600), indexing="ij")  # 30 m, all occupied
    fine = (np.stack([i.ravel(), j.ravel()], axis=1) + 0.5) * res
    out, _ = view_cells(fine, res)
    assert 0 < out.shape[0] <= VIEW_CELLS_MAX


# -- the messages over zenoh ---------------------------------------------------------------


def test_one_plan_message_per_new_plan_and_the_map_at_most_once_a_second(
    open_session: Any, endpoint: str, wall_plans: Any
) -> None:
    times = [round(0.2 * k, 3) for k in range(11)]  # re-planning at 5 Hz for 2 s
    snaps = wall_plans(times)
    sub = open_session(connect=[endpoint])
    got: queue.Queue[tuple[str, dict[str, Any]]] = queue.Queue()
    sub.declare_subscriber(
        "smz/r1/**", lambda s: got.put((str(s.key_expr), json.loads(s.payload.to_bytes())))
    )
    pub = TelemetryPublisher(TelemetryConfig(enabled=True, rate_hz=20.0, listen=[endpoint]), "r1")
    seen: list[tuple[str, dict[str, Any]]] = []

    def wait_for(key: str, t: float | None) -> None:
        while True:
            k, v = got.get(timeout=WAIT_S)
            seen.append((k, v))
            if k == key and v["t"] == t:
                return

    try:
        assert pub.start()
        # The subscriber is known to the publisher once the path gets through (put at
        # once, again every PATH_RESEND_S until then).
        pub.publish_path([(0.0, 0.0), (0.0, 4.5)], False)
        _wait_key(got, seen, "smz/r1/path")
        for snap in snaps:
            pub.offer_plan(snap)
            wait_for("smz/r1/planner/plan", snap.made_at)
            pub.offer_plan(snap)  # the same plan on the next tick: nothing new
        pub.offer_plan(snaps[-1])
        pub.offer_state({"t": 2.05})
        pub.offer_plan(None)  # the planner forgot its plan (a frame change)
        wait_for("smz/r1/planner/plan", 2.05)
        if not _has(seen, "smz/r1/planner/map", times[-1]):
            wait_for("smz/r1/planner/map", times[-1])
    finally:
        pub.close()
    plans = [v for k, v in seen if k == "smz/r1/planner/plan"]
    assert [p["t"] for p in plans] == [*times, 2.05]
    assert plans[-1]["status"] == "none" and plans[-1]["waypoints_ne"] == []
    for p, snap in zip(plans, snaps, strict=False):
        assert p["status"] == snap.status == "ok"
        np.testing.assert_allclose(p["waypoints_ne"], snap.waypoints_ne, atol=5e-4)
        assert p["speed_m_s"] and max(p["speed_m_s"]) <= 1.0 + 1e-9
    maps = [v for k, v in seen if k == "smz/r1/planner/map"]
    assert [m["t"] for m in maps] == [0.0, 1.0, 2.0]
    assert MAP_PERIOD_S == 1.0
    for m, snap in zip(maps, [snaps[0], snaps[5], snaps[10]], strict=True):
        assert m == json.loads(json.dumps(map_report(snap)))
        assert len(m["cells_ne"]) == snap.occupied_ne.shape[0] > 0


def _wait_key(got: queue.Queue[tuple[str, dict[str, Any]]], seen: list[Any], key: str) -> None:
    while True:
        k, v = got.get(timeout=WAIT_S)
        seen.append((k, v))
        if k == key:
            return


def _has(seen: list[tuple[str, dict[str, Any]]], key: str, t: float) -> bool:
    return any(k == key and v["t"] == t for k, v in seen)


class _Recorder:
    def __init__(self, leaf: str, out: list[tuple[str, dict[str, Any]]]) -> None:
        self.leaf, self.out = leaf, out

    def put(self, payload: str) -> None:
        self.out.append((self.leaf, json.loads(payload)))


def test_the_worker_sends_a_plan_once_however_often_it_is_offered(wall_plans: Any) -> None:
    """The worker's step on its own (no thread, no zenoh): what it puts, pass by pass."""
    a, b = wall_plans([0.0, 0.2])
    pub = TelemetryPublisher(TelemetryConfig(enabled=True), "r1")
    puts: list[tuple[str, dict[str, Any]]] = []
    pub._publishers = {leaf: _Recorder(leaf, puts) for leaf in (keys.PLAN, keys.MAP)}
    pub._publish_plan()  # nothing offered yet: nothing
    for snap in (a, a, b, b):
        pub.offer_plan(snap)
        pub._publish_plan()
        pub._publish_plan()  # woken again (an event, a state) with the same plan
    assert [(leaf, m["t"]) for leaf, m in puts] == [
        (keys.PLAN, 0.0),
        (keys.MAP, 0.0),
        (keys.PLAN, 0.2),  # no map: within MAP_PERIOD_S of the last
    ]


def test_without_plans_the_publisher_declares_no_planner_key(
    open_session: Any, endpoint: str
) -> None:
    pub = TelemetryPublisher(TelemetryConfig(enabled=True, listen=[endpoint]), "r1")
    try:
        assert pub.start()
        pub.offer_state({"t": 0.0})
        assert keys.PLAN not in pub._publishers and keys.MAP not in pub._publishers
    finally:
        pub.close()


# -- the access rules ----------------------------------------------------------------------


def test_the_planner_keys_are_a_rovers_own_as_its_other_keys() -> None:
    """telemetry.access_control covers the planner's keys as the rover's other keys, its
    queryables for late joiners too: rover r1 puts, declares them and replies on its own
    keys only, a dashboard queries them and is sent the replies, another rover may
    neither ask nor hear of them."""
    block = access_control_block(AccessControlConfig(rovers=["r1", "r2"], dashboards=["dash"]))
    rules = {r["id"]: r for r in block["rules"]}

    def allows(rule: str, key: str, message: str) -> bool:
        r = rules[rule]
        return message in r["messages"] and any(
            zenoh.KeyExpr(e).includes(zenoh.KeyExpr(key)) for e in r["key_exprs"]
        )

    for leaf in (keys.PLAN, keys.MAP):
        own, other = keys.vehicle_key("r1", leaf), keys.vehicle_key("r2", leaf)
        assert allows("r1-publishes", own, "put") and not allows("r1-publishes", other, "put")
        assert allows("dashboard-is-sent", own, "put")
        # The other rovers are sent states only: a map is none of their business.
        assert not allows("rover-is-sent-states", own, "put")
    rover_rules = next(p["rules"] for p in block["policies"] if p["id"] == "rover-r2")
    for leaf in (keys.PLAN, keys.MAP):
        own, other = keys.vehicle_key("r1", leaf), keys.vehicle_key("r2", leaf)
        for message in ("declare_queryable", "reply"):
            assert allows("r1-publishes", own, message)
            assert not allows("r1-publishes", other, message)
        assert allows("r1-is-asked", own, "query")
        assert allows("dashboard-reads", own, "query")
        assert allows("dashboard-is-sent", own, "reply")
        assert allows("dashboard-is-sent", own, "declare_queryable")
        # Rover r2's policy: no query, no reply, no queryable of r1's planner keys.
        for message, flow in (
            ("query", "ingress"),
            ("reply", "egress"),
            ("declare_queryable", "egress"),
        ):
            assert not any(
                rules[r]["flows"] == [flow] and allows(r, own, message) for r in rover_rules
            ), (message, flow)


# -- the docs ------------------------------------------------------------------------------


def _shape(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _shape(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_shape(x[0])] if x else []
    return "number" if isinstance(x, int | float) and not isinstance(x, bool) else type(x)


def test_the_docs_examples_are_the_messages_put(wall_plans: Any) -> None:
    from smz_rover.telemetry.publisher import plan_report

    examples = {leaf: json.loads(body) for leaf, body in EXAMPLE.findall(DOC.read_text())}
    assert set(examples) == {keys.PLAN, keys.MAP}
    (snap,) = wall_plans([1.0])
    real = {keys.PLAN: plan_report(snap), keys.MAP: map_report(snap)}
    for leaf, example in examples.items():
        assert _shape(example) == _shape(json.loads(keys.dumps(real[leaf]))), leaf
        for name in example:
            assert f"`{name}`" in DOC.read_text(), f"{leaf} field {name} is not described"
    assert f"`{keys.vehicle_key('<id>', keys.PLAN)}`" in DOC.read_text()
