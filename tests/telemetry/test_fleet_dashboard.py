"""The dashboard during a fleet run: its SSE stream carries every rover of the fleet.

The dashboard listens on a loopback endpoint (scouting off), the fleet runner's zenoh
router connects to it, and a Server-Sent Events client reads ``smz/**`` while the
rovers drive: what the page draws is what this stream carries.
"""

from __future__ import annotations

import asyncio
import json
import logging
from pathlib import Path
from typing import Any

import aiohttp

from smz_rover.scenario.fleet import run_fleet
from smz_rover.world.model import load_fleet

FOUR_CORNERS = Path(__file__).resolve().parents[2] / "sitl" / "fleet" / "four-corners.yaml"


async def _states_during_run(url: str, endpoint: str) -> tuple[dict[str, list[Any]], set[str]]:
    """Every rover's states as the stream delivered them while the run was going, and the
    ids whose path came too."""
    fleet = load_fleet(FOUR_CORNERS)
    ids = set(fleet.ids)
    states: dict[str, list[Any]] = {}
    paths: set[str] = set()
    async with (
        aiohttp.ClientSession() as http,
        http.get(url + "smz/**", headers={"Accept": "text/event-stream"}) as resp,
    ):
        assert resp.status == 200
        run = asyncio.create_task(run_fleet(fleet, fleet_enabled=True, zenoh_connect=[endpoint]))
        try:
            async with asyncio.timeout(60):
                async for raw in resp.content:
                    line = raw.decode().rstrip("\n")
                    if run.done():
                        break  # "during the run" only: the asserts below say what was missing
                    if not line.startswith("data: "):
                        continue
                    data = json.loads(line[6:])
                    parts = data["key"].split("/")
                    if parts[2:] == ["telemetry", "state"]:
                        states.setdefault(parts[1], []).append(data["value"])
                    elif parts[2:] == ["path"]:
                        paths.add(parts[1])
                    moved = {
                        rid
                        for rid, seen in states.items()
                        if len(seen) > 1 and seen[-1]["north"] != seen[0]["north"]
                    }
                    if moved >= ids and paths >= ids:
                        break
        finally:
            result = await run
    assert result.outcome == "reached"
    return states, paths


def test_dashboard_stream_shows_every_rover_of_a_fleet(dashboard: Any) -> None:
    log = logging.getLogger("smz_rover")
    level = log.level
    log.setLevel(logging.ERROR)  # for the run only (later tests' caplog)
    dash, endpoint = dashboard
    try:
        states, paths = asyncio.run(_states_during_run(dash.url, endpoint))
    finally:
        log.setLevel(level)
    ids = {"sw", "se", "ne", "nw"}
    assert set(states) == ids and paths == ids
    for rid, seen in states.items():
        # Live: each rover's own states, moving, in stamp order, on the fleet's clock.
        stamps = [s["stamp"] for s in seen]
        assert stamps == sorted(stamps), rid
        assert {s["footprint_m"] for s in seen} == {0.3}
    # One clock: at any moment the rovers' latest stamps are within a few ticks.
    latest = [seen[-1]["stamp"] for seen in states.values()]
    assert max(latest) - min(latest) < 1.0
