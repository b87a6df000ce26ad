"""The dashboard server: CLI, SSE stream and queries in the zenoh REST plugin's format."""

from __future__ import annotations

import argparse
import asyncio
import json
from typing import Any

import aiohttp
import pytest

from smz_rover.config import ConfigError
from smz_rover.telemetry.dashboard import add_dashboard_parser, parse_host_port


def test_cli_parser() -> None:
    parser = argparse.ArgumentParser(prog="smz-rover")
    add_dashboard_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        ["dashboard", "--connect", "tcp/127.0.0.1:7447", "--listen", "127.0.0.1:9000"]
    )
    assert args.connect == ["tcp/127.0.0.1:7447"] and args.listen == "127.0.0.1:9000"
    assert callable(args.handler)
    assert parse_host_port("[::1]:80") == ("::1", 80)
    for bad in ("8080", "host:", "host:http", "h:70000"):
        with pytest.raises(ConfigError):
            parse_host_port(bad)


async def _read_sse(url: str, want: set[str]) -> dict[str, tuple[str, dict[str, Any]]]:
    """(event name, data) of the first frame of each key in ``want``."""
    seen: dict[str, tuple[str, dict[str, Any]]] = {}
    async with (
        aiohttp.ClientSession() as http,
        http.get(url + "smz/**", headers={"Accept": "text/event-stream"}) as resp,
    ):
        assert resp.headers["Content-Type"].startswith("text/event-stream")
        event = ""
        async with asyncio.timeout(20):
            async for raw in resp.content:
                line = raw.decode().rstrip("\n")
                if line.startswith("event: "):
                    event = line[7:]
                elif line.startswith("data: "):
                    data = json.loads(line[6:])
                    seen.setdefault(data["key"], (event, data))
                    if want <= seen.keys():
                        return seen
    raise AssertionError("stream ended")


async def _get_json(url: str) -> Any:
    async with aiohttp.ClientSession() as http, http.get(url) as resp:
        assert resp.status == 200
        return await resp.json()


async def _get_text(url: str) -> str:
    async with aiohttp.ClientSession() as http, http.get(url) as resp:
        assert resp.status == 200
        return str(await resp.text())


def test_stream_and_queries(dashboard: Any, spawn_rover: Any) -> None:
    dash, endpoint = dashboard
    spawn_rover("r1", endpoint)
    want = {f"smz/r1/{leaf}" for leaf in ("telemetry/state", "path", "alive")}
    seen = asyncio.run(_read_sse(dash.url, want))
    for key in want:
        event, data = seen[key]
        assert event == "PUT"
        assert set(data) == {"key", "value", "encoding", "time"}
    assert seen["smz/r1/telemetry/state"][1]["encoding"] == "application/json"
    assert seen["smz/r1/path"][1]["value"]["points_ne"] == [[0.0, 0.0], [0.0, 24.0]]

    replies = asyncio.run(_get_json(dash.url + "smz/*/status"))
    assert [r["key"] for r in replies] == ["smz/r1/status"]
    assert replies[0]["value"]["vehicle_id"] == "r1"

    page = asyncio.run(_get_text(dash.url))
    assert "EventSource" in page
