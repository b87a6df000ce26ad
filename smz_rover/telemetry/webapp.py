"""The dashboard server: one zenoh subscriber on ``smz/**``, one page, SSE to browsers.

The HTTP surface mirrors the zenoh REST plugin, so a zenohd started with
``--rest-http-port`` can later serve the same page: ``GET /<key expr>`` with
``Accept: text/event-stream`` streams samples as SSE events named after the sample
kind (``PUT``/``DELETE``) whose data is ``{"key", "value", "encoding", "time"}``;
without it, the same GET is a zenoh query answered as a JSON array of those.
On top of REST, this server replays the latest sample of each key to a new browser
and forwards the liveliness tokens ``smz/*/alive`` (PUT when a rover appears,
DELETE when it goes); what was put before it started (a rover's path, plan and map)
it asks the rovers' queryables for.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
from collections.abc import Callable
from importlib import resources
from typing import Any

import zenoh
from aiohttp import web

from smz_rover.config import TelemetryConfig
from smz_rover.telemetry import keys
from smz_rover.telemetry.zconfig import zenoh_config

log = logging.getLogger("smz_rover.dashboard")

SUBSCRIBE_KEY = f"{keys.ROOT}/**"
ALIVE_KEY = f"{keys.ROOT}/*/{keys.ALIVE}"
RECENT_EVENTS = 30
CLIENT_QUEUE = 512
KEEPALIVE_S = 15.0
QUERY_TIMEOUT_S = 3.0
# What a rover keeps for late joiners (its queryables answer with the last one put):
# asked for when the dashboard starts and when a rover appears.
LATEST_LEAVES = (keys.PATH, keys.PLAN, keys.MAP)


def query_latest(session: Any, rovers: str, on_reply: Callable[[zenoh.Reply], None]) -> None:
    """Ask ``rovers`` (``smz/<id>`` or ``smz/*``) for their latest of LATEST_LEAVES; the
    replies come to ``on_reply`` on zenoh's threads."""
    for leaf in LATEST_LEAVES:
        session.get(f"{rovers}/{leaf}", on_reply, timeout=QUERY_TIMEOUT_S)


def sample_json(key: str, payload: str, encoding: str, time: str) -> str:
    """The REST plugin's sample object; JSON payloads are embedded, not quoted."""
    value = payload if encoding.startswith("application/json") and payload else json.dumps(payload)
    return (
        f'{{"key":{json.dumps(key)},"value":{value},'
        f'"encoding":{json.dumps(encoding)},"time":{json.dumps(time)}}}'
    )


def sse_frame(event: str, data: str) -> str:
    # A payload with newlines needs one "data:" line each; SSE rejoins them with \n.
    lines = "".join(f"data: {line}\n" for line in data.split("\n"))
    return f"event: {event}\n{lines}\n"


def _from_sample(sample: zenoh.Sample) -> tuple[str, str, str]:
    key = str(sample.key_expr)
    kind = "DELETE" if sample.kind == zenoh.SampleKind.DELETE else "PUT"
    ts = sample.timestamp
    data = sample_json(
        key,
        sample.payload.to_string() if kind == "PUT" else "",
        str(sample.encoding),
        str(ts) if ts is not None else "None",
    )
    return key, kind, data


class Dashboard:
    """Start with ``await start()`` (returns the URL), stop with ``await close()``."""

    def __init__(
        self,
        zcfg: TelemetryConfig,
        host: str = "127.0.0.1",
        port: int = 8765,
    ) -> None:
        self.zcfg = zcfg
        self.host = host
        self.port = port
        self.url = ""
        self._loop: asyncio.AbstractEventLoop | None = None
        self._session: Any = None
        self._entities: list[Any] = []
        self._clients: set[asyncio.Queue[tuple[str, str] | None]] = set()
        self._latest: dict[str, str] = {}  # key -> last SSE frame, replayed to new pages
        self._events: collections.deque[tuple[str, str]] = collections.deque(maxlen=RECENT_EVENTS)
        self._runner: web.AppRunner | None = None

    async def start(self) -> str:
        self._loop = asyncio.get_running_loop()
        # zenoh.open blocks briefly (peer startup); keep it off the event loop.
        self._session = await asyncio.to_thread(zenoh.open, zenoh_config(self.zcfg))
        s = self._session
        self._entities.append(s.declare_subscriber(SUBSCRIBE_KEY, self._on_sample))
        self._entities.append(
            s.liveliness().declare_subscriber(ALIVE_KEY, self._on_alive, history=True)
        )
        # Paths, plans and maps published before we started: ask the rovers' queryables.
        self._query_latest(f"{keys.ROOT}/*")

        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/{key:.+}", self._rest)
        app.on_shutdown.append(self._end_streams)
        self._runner = web.AppRunner(app, shutdown_timeout=1.0, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        port = self._runner.addresses[0][1]  # the real one when port 0 was asked
        self.url = f"http://{self.host}:{port}/"
        log.info("dashboard: serving %s (zenoh session %s)", self.url, s.zid())
        return self.url

    @property
    def session(self) -> Any:
        """The zenoh session once started (the Foxglove bridge subscribes on it too)."""
        return self._session

    async def close(self) -> None:
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None
        for entity in self._entities:
            entity.undeclare()
        self._entities.clear()
        if self._session is not None:
            session, self._session = self._session, None
            await asyncio.to_thread(session.close)

    # ---- zenoh side (zenoh's threads) ---------------------------------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key, kind, data = _from_sample(sample)
        self._post(key, sse_frame(kind, data))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        key, kind, data = _from_sample(sample)
        self._post(key, sse_frame(kind, data))
        if kind == "PUT":
            self._query_latest(key.rsplit("/", 1)[0])

    def _on_reply(self, reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            self._on_sample(reply.ok)

    def _query_latest(self, rovers: str) -> None:
        if self._session is not None:
            query_latest(self._session, rovers, self._on_reply)

    def _post(self, key: str, frame: str) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
                loop.call_soon_threadsafe(self._fanout, key, frame)

    # ---- asyncio side -------------------------------------------------------------------

    def _fanout(self, key: str, frame: str) -> None:
        if key.endswith("/" + keys.EVENTS):
            self._events.append((key, frame))
        else:
            self._latest[key] = frame
        for q in self._clients:
            if q.full():  # a slow browser loses its oldest frames, never stalls us
                q.get_nowait()
            q.put_nowait((key, frame))

    async def _index(self, request: web.Request) -> web.StreamResponse:
        page = resources.files("smz_rover.telemetry").joinpath("static/index.html")
        return web.Response(text=page.read_text(encoding="utf-8"), content_type="text/html")

    async def _rest(self, request: web.Request) -> web.StreamResponse:
        try:
            key_expr = zenoh.KeyExpr(request.match_info["key"])
        except Exception as exc:
            return web.Response(status=400, text=f"bad key expression: {exc}")
        if request.headers.get("Accept", "").startswith("text/event-stream"):
            return await self._stream(request, key_expr)
        replies = await asyncio.to_thread(self._get, str(key_expr), request.query_string)
        return web.Response(text=f"[{','.join(replies)}]", content_type="application/json")

    def _get(self, key_expr: str, parameters: str) -> list[str]:
        selector = f"{key_expr}?{parameters}" if parameters else key_expr
        out = []
        for reply in self._session.get(selector, timeout=QUERY_TIMEOUT_S):
            if reply.ok is not None:
                out.append(_from_sample(reply.ok)[2])
        return out

    async def _stream(self, request: web.Request, key_expr: zenoh.KeyExpr) -> web.StreamResponse:
        resp = web.StreamResponse(
            headers={
                "Content-Type": "text/event-stream",
                "Cache-Control": "no-cache",
                "Access-Control-Allow-Origin": "*",
            }
        )
        await resp.prepare(request)
        q: asyncio.Queue[tuple[str, str] | None] = asyncio.Queue(maxsize=CLIENT_QUEUE)
        for replay in [*self._latest.items(), *self._events]:
            q.put_nowait(replay)
        self._clients.add(q)
        try:
            while True:
                try:
                    item: tuple[str, str] | None = await asyncio.wait_for(q.get(), KEEPALIVE_S)
                except TimeoutError:
                    await resp.write(b": keepalive\n\n")
                    continue
                if item is None:
                    break
                if key_expr.intersects(item[0]):
                    await resp.write(item[1].encode())
        except ConnectionResetError:
            pass  # the browser went away
        finally:
            self._clients.discard(q)
        return resp

    async def _end_streams(self, _app: web.Application) -> None:
        for q in self._clients:
            if q.full():
                q.get_nowait()
            q.put_nowait(None)
