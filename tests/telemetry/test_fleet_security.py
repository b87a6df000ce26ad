"""Fleet security over loopback: mutual TLS and zenoh access control, with real zenoh
sessions and a router from the eclipse-zenoh wheel (``mode: router``), credentials made
by ``smz-rover fleet-certs`` (docs/fleet.md, "Fleet security").

Each test that shows something is refused also shows, on the same links, that the
allowed traffic passes (and is the marker that ends the wait): a refusal is never
inferred from a silence that a slow machine could also produce.
"""

from __future__ import annotations

import json
import queue
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from smz_rover.config import FleetConfig, TelemetryConfig
from smz_rover.telemetry import keys
from smz_rover.telemetry.acl import router_settings
from smz_rover.telemetry.certs import make_fleet_certs
from smz_rover.telemetry.publisher import TelemetryPublisher
from smz_rover.telemetry.zconfig import config_from

ROVERS = ("rover1", "rover2", "rover3")
DASHBOARD = "ops"
ROUTER = "router"
FORMER = "rover9"  # a certificate of the fleet's CA whose id left the fleet
WAIT_S = 20.0  # for a link or a first delivery, on a loaded two-core machine


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fleet")
    make_fleet_certs(out, ROVERS, [DASHBOARD], router=ROUTER)
    make_fleet_certs(out, [FORMER])  # the same CA, not in access_control
    return out


@pytest.fixture(scope="module")
def other_fleet_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Another fleet's CA and a rover1 of its own: the same names, another CA."""
    out = tmp_path_factory.mktemp("other")
    make_fleet_certs(out, ["rover1"])
    return out


def telemetry(fleet: Path, member: str, **kw: Any) -> TelemetryConfig:
    return TelemetryConfig.model_validate(
        {
            "enabled": True,
            "mode": "client",
            "rate_hz": 50,
            "tls": {
                "ca": str(fleet / "ca.pem"),
                "cert": str(fleet / f"{member}.pem"),
                "key": str(fleet / f"{member}.key"),
            },
            "access_control": {
                "rovers": list(ROVERS),
                "dashboards": [DASHBOARD],
                "routers": [ROUTER],
            },
            **kw,
        }
    )


@pytest.fixture
def sessions() -> Iterator[list[Any]]:
    opened: list[Any] = []
    yield opened
    for s in reversed(opened):
        s.close()


@pytest.fixture
def router(fleet_dir: Path, endpoint: str, sessions: list[Any]) -> str:
    """The fleet's router with TLS and the generated access control; its tls endpoint."""
    settings = router_settings(
        telemetry(fleet_dir, "rover1"),
        [endpoint],
        str(fleet_dir / f"{ROUTER}.pem"),
        str(fleet_dir / f"{ROUTER}.key"),
    )
    sessions.append(zenoh.open(config_from(settings)))
    return str(settings["listen/endpoints"][0])


def raw_client(
    router: str, ca: Path, cert: Path | None, key: Path | None, sessions: list[Any]
) -> Any:
    """A bare zenoh client (no smz-rover code), with or without a client certificate."""
    tls: dict[str, Any] = {"root_ca_certificate": str(ca), "enable_mtls": cert is not None}
    if cert is not None and key is not None:
        tls |= {"connect_certificate": str(cert), "connect_private_key": str(key)}
    conf = config_from(
        {
            "mode": "client",
            "connect/endpoints": [router],
            "scouting/multicast/enabled": False,
            "transport/link/tls": tls,
        }
    )
    s = zenoh.open(conf)
    sessions.append(s)
    return s


def member(fleet: Path, name: str, router: str, sessions: list[Any]) -> Any:
    return raw_client(
        router, fleet / "ca.pem", fleet / f"{name}.pem", fleet / f"{name}.key", sessions
    )


def _state(t: float, vehicle_id: str, north: float) -> dict[str, Any]:
    return {
        "t": t,
        "north": north,
        "east": 1.0,
        "stamp": 1000.0 + t,
        "footprint_m": 0.3,
        "v_ne": [0.0, 0.0],
        "origin": None,
        "vehicle_id": vehicle_id,
    }


def wait_for(what: str, done: Callable[[], bool], tick: Callable[[], None] | None = None) -> None:
    deadline = time.monotonic() + WAIT_S
    while not done():
        assert time.monotonic() < deadline, f"not within {WAIT_S} s: {what}"
        if tick is not None:
            tick()
        time.sleep(0.01)  # polling pace, not synchronisation


# ---- who may connect ------------------------------------------------------------------


def assert_router_admits_a_member(fleet: Path, router: str, sessions: list[Any]) -> None:
    """The positive control of a refusal, right after it: the same router still takes
    a member (so the refusal was not a router that was not listening)."""
    s = member(fleet, "rover1", router, sessions)
    assert len(list(s.info.routers_zid())) == 1


def test_fleet_members_connect_over_mutual_tls(
    fleet_dir: Path, router: str, sessions: list[Any]
) -> None:
    """The positive control of the refusals below: the same router, the fleet's own
    credentials, a link."""
    for name in (*ROVERS, DASHBOARD):
        s = member(fleet_dir, name, router, sessions)
        assert len(list(s.info.routers_zid())) == 1, name


def test_a_peer_without_a_certificate_cannot_connect(
    fleet_dir: Path, router: str, sessions: list[Any]
) -> None:
    """It trusts the fleet's CA (so it would accept the router) but presents nothing:
    the router requires a client certificate (enable_mtls) and the link never opens.
    Break: ``enable_mtls: False`` in acl.tls_block -> the session opens (observed)."""
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        raw_client(router, fleet_dir / "ca.pem", None, None, sessions)
    assert_router_admits_a_member(fleet_dir, router, sessions)


def test_a_peer_with_a_certificate_from_another_ca_cannot_connect(
    fleet_dir: Path, other_fleet_dir: Path, router: str, sessions: list[Any]
) -> None:
    """Another fleet's rover1, trusting our CA (it accepts our router), presenting its
    own CA's certificate with the right common name: refused by the router."""
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        raw_client(
            router,
            fleet_dir / "ca.pem",
            other_fleet_dir / "rover1.pem",
            other_fleet_dir / "rover1.key",
            sessions,
        )
    assert_router_admits_a_member(fleet_dir, router, sessions)


def test_plain_tcp_cannot_connect(fleet_dir: Path, router: str, sessions: list[Any]) -> None:
    conf = config_from(
        {
            "mode": "client",
            "connect/endpoints": [router.replace("tls/", "tcp/")],
            "scouting/multicast/enabled": False,
        }
    )
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        sessions.append(zenoh.open(conf))
    assert_router_admits_a_member(fleet_dir, router, sessions)


# ---- what members may do ------------------------------------------------------------


def test_rover2_cannot_publish_as_rover1(
    fleet_dir: Path, router: str, endpoint: str, sessions: list[Any], wall_plans: Any
) -> None:
    """rover2's credentials put on smz/rover1/**: the router denies it, and rover1's
    neighbours (rover3's service subscriber, and a dashboard) never see it, while
    rover2's own states, put after the forged ones on the same link, reach them.
    In the last round rover1 itself is silent, so a forgery let through would be
    rover3's latest rover1 state when rover2's marker (put after it, same links) has
    arrived: the check cannot miss it between two genuine states. The planner's keys
    (plan, map) are rover1's own like the others: its plan reaches the dashboard, the
    forged ones do not.
    Break: drop ``access_control`` from router_settings -> rover3 hears the forged
    rover1 at north = -99 (observed)."""
    rover1 = TelemetryPublisher(
        telemetry(fleet_dir, "rover1", connect=[endpoint]),
        "rover1",
        fleet=FleetConfig(enabled=True),
    )
    rover3 = TelemetryPublisher(
        telemetry(fleet_dir, "rover3", connect=[endpoint]),
        "rover3",
        fleet=FleetConfig(enabled=True),
    )
    try:
        assert rover1.start() and rover3.start()
        dash = member(fleet_dir, DASHBOARD, router, sessions)
        seen: queue.Queue[tuple[str, dict[str, Any]]] = queue.Queue()
        dash.declare_subscriber(
            f"{keys.ROOT}/**",
            lambda s: seen.put((str(s.key_expr), json.loads(s.payload.to_bytes()))),
        )
        forger = member(fleet_dir, "rover2", router, sessions)
        t = [0.0]

        def tick(rover1_speaks: bool = True) -> None:
            t[0] += 0.02
            if rover1_speaks:
                rover1.offer_state(_state(t[0], "rover1", north=5.0))
            rover3.offer_state(_state(t[0], "rover3", north=-5.0))
            for leaf in (keys.STATE, keys.EVENTS, keys.PLAN, keys.MAP, "anything"):
                forger.put(
                    keys.vehicle_key("rover1", leaf),
                    json.dumps(_state(t[0], "rover1", north=-99.0)),
                )
            forger.put(
                keys.vehicle_key("rover2", keys.STATE),
                json.dumps(_state(t[0], "rover2", north=7.0)),
            )

        heard = lambda: {n["vehicle_id"]: n for n in rover3.neighbours()}  # noqa: E731
        wait_for(
            "rover3 hears rover1 and rover2", lambda: {"rover1", "rover2"} <= set(heard()), tick
        )
        wait_for("rover1's states reach rover3", lambda: heard()["rover1"]["t"] > 0)
        for _ in range(50):  # more forgeries, each followed by rover2's own state
            tick()
        rover1_last = t[0]
        wait_for(
            "rover1's last state reaches rover3 (none left in flight)",
            lambda: heard()["rover1"]["t"] >= rover1_last,
        )
        for _ in range(10):  # forgeries only, while rover1 is silent
            tick(rover1_speaks=False)
        marker = t[0]
        wait_for(
            "rover2's last state reaches rover3",
            lambda: heard()["rover2"]["t"] >= marker,
        )
        assert heard()["rover1"]["north"] == 5.0
        assert heard()["rover1"]["t"] == pytest.approx(rover1_last)
        assert rover3.fleet_stats["not_own"] == 0
        dash_seen: list[tuple[str, Any]] = []

        def rover1_planned() -> bool:
            while not seen.empty():
                dash_seen.append(seen.get())
            return any(k == keys.vehicle_key("rover1", keys.MAP) for k, _ in dash_seen)

        rover1.offer_plan(wall_plans([t[0]])[0])
        wait_for("rover1's own plan and map reach the dashboard", rover1_planned)
        assert any(k == keys.vehicle_key("rover1", keys.PLAN) for k, _ in dash_seen)
        assert any(k.startswith("smz/rover2/") for k, _ in dash_seen)
        forged = [k for k, m in dash_seen if isinstance(m, dict) and m.get("north") == -99.0]
        assert forged == []
    finally:
        rover1.close()
        rover3.close()


def test_a_dashboard_cannot_put_anything(
    fleet_dir: Path, router: str, endpoint: str, sessions: list[Any]
) -> None:
    """The dashboard's credentials put (and delete) on its own key, on rovers' keys and
    on a key outside smz/: nothing of it leaves the router. The listener on the
    router's other side holds the router's credentials, which the router forwards
    everything to, so only the router's ingress check can stop the puts; it
    subscribes to ``**`` (a rover2 put reaching it is the subscriber's positive
    control) and answers the dashboard's query, which the dashboard sends after its
    puts: on the same links, so a put let through would have been delivered first.
    Break: 'put' added to the dashboard's ingress rule -> the listener receives the
    smz/ puts (observed); 'delete' too -> the delete (observed)."""
    listener = member(fleet_dir, ROUTER, router, sessions)
    got: queue.Queue[tuple[str, str]] = queue.Queue()
    listener.declare_subscriber("**", lambda s: got.put((str(s.key_expr), str(s.kind))))
    status_key = keys.vehicle_key("rover1", keys.STATUS)
    listener.declare_queryable(status_key, lambda q: q.reply(status_key, "{}"))
    rover2 = member(fleet_dir, "rover2", router, sessions)
    control = keys.vehicle_key("rover2", keys.STATE)
    heard: list[tuple[str, str]] = []

    def drain() -> None:
        while not got.empty():
            heard.append(got.get())

    def rover2_puts() -> None:
        rover2.put(control, json.dumps(_state(1.0, "rover2", north=7.0)))
        drain()

    wait_for("the listener hears rover2", lambda: any(k == control for k, _ in heard), rover2_puts)
    dash = member(fleet_dir, DASHBOARD, router, sessions)
    forged = json.dumps(_state(1.0, "rover1", north=-99.0))
    targets = (
        keys.vehicle_key(DASHBOARD, keys.STATE),
        keys.vehicle_key("rover1", keys.STATE),
        keys.vehicle_key("rover2", keys.EVENTS),
        status_key,
        "elsewhere/anything",
    )
    answered: list[str] = []
    deadline = time.monotonic() + WAIT_S
    while not answered:
        assert time.monotonic() < deadline, "the dashboard's query was never answered"
        for key in targets:
            dash.put(key, forged)
            dash.delete(key)
        for reply in dash.get(status_key, timeout=2.0):
            if reply.ok is not None:
                answered.append(str(reply.ok.key_expr))
    assert answered == [status_key]
    heard.clear()
    drain()
    assert [k for k, _ in heard if k != control] == []


def test_a_fleet_certificate_not_in_access_control_gets_nothing(
    fleet_dir: Path, router: str, endpoint: str, sessions: list[Any]
) -> None:
    """A member that left the fleet (docs/fleet.md, rotation) still has a certificate
    of the fleet's CA: TLS admits it (its link opens), and the access control, which
    does not name it, denies all it sends: its states, as itself or as rover1, reach
    neither rover3's service nor a listener the router forwards everything to. It is
    also what stands between the fleet and a server certified by a public CA that
    zenoh's connecting side trusts (docs/fleet.md): such a node matches no subject.
    The positive control: rover2's state, put after each of its puts, heard by both;
    the last forged put precedes the awaited marker by ten rounds.
    Break: ``default_permission: allow`` in acl.access_control_block -> rover3 hears
    rover9 (observed)."""
    former = member(fleet_dir, FORMER, router, sessions)
    assert len(list(former.info.routers_zid())) == 1  # TLS let it in
    rover3 = TelemetryPublisher(
        telemetry(fleet_dir, "rover3", connect=[endpoint]),
        "rover3",
        fleet=FleetConfig(enabled=True),
    )
    listener = member(fleet_dir, ROUTER, router, sessions)
    got: queue.Queue[tuple[str, float]] = queue.Queue()
    listener.declare_subscriber(
        f"{keys.ROOT}/**",
        lambda s: got.put((str(s.key_expr), json.loads(s.payload.to_bytes())["t"])),
    )
    rover2 = member(fleet_dir, "rover2", router, sessions)
    control = keys.vehicle_key("rover2", keys.STATE)
    listened: list[tuple[str, float]] = []
    t = [0.0]

    def put_rover2(at: float) -> None:
        rover2.put(control, json.dumps(_state(at, "rover2", north=7.0)))

    def tick() -> None:
        t[0] += 0.02
        for rid in (FORMER, "rover1"):
            former.put(
                keys.vehicle_key(rid, keys.STATE), json.dumps(_state(t[0], rid, north=-99.0))
            )
        put_rover2(t[0])

    def listener_has(at: float) -> bool:
        while not got.empty():
            listened.append(got.get())
        return any(k == control and when >= at for k, when in listened)

    try:
        assert rover3.start()
        heard = lambda: {n["vehicle_id"]: n for n in rover3.neighbours()}  # noqa: E731
        wait_for("rover3 hears rover2", lambda: "rover2" in heard(), tick)
        for _ in range(40):
            tick()
        for _ in range(10):  # rover2 only: the forgeries are ten rounds behind
            t[0] += 0.02
            put_rover2(t[0])
        marker = t[0]
        wait_for("rover2's last state reaches rover3", lambda: heard()["rover2"]["t"] >= marker)
        wait_for("rover2's last state reaches the listener", lambda: listener_has(marker))
        assert set(heard()) == {"rover2"}, heard()
        assert {k for k, _ in listened} == {control}
    finally:
        rover3.close()


def test_a_state_not_the_senders_own_is_refused_and_counted(
    fleet_dir: Path, router: str, endpoint: str, sessions: list[Any], tmp_path: Path
) -> None:
    """Beyond the router: rover2 puts on its own key (allowed) states that say they are
    rover1's, or say nothing: rover3's service refuses them, counts them (zenoh's
    status, and the service's: what status.json holds), and still takes rover2's
    genuine ones.
    Break: remove the vehicle_id check in publisher._on_neighbour -> rover3 has
    rover2 at north = -99 (observed); ``fleet_counters`` left out of Service.status
    (an empty dict) -> KeyError 'not_own' (observed)."""
    rover3 = TelemetryPublisher(
        telemetry(fleet_dir, "rover3", connect=[endpoint]),
        "rover3",
        fleet=FleetConfig(enabled=True),
    )
    try:
        assert rover3.start()
        rover2 = member(fleet_dir, "rover2", router, sessions)
        key = keys.vehicle_key("rover2", keys.STATE)
        t = [0.0]
        no_id = _state(0.0, "rover2", north=-99.0)
        del no_id["vehicle_id"]

        def tick() -> None:
            t[0] += 0.02
            rover2.put(key, json.dumps(_state(t[0], "rover1", north=-99.0)))
            rover2.put(key, json.dumps({**no_id, "t": t[0]}))
            rover2.put(key, json.dumps(_state(t[0], "rover2", north=7.0)))

        wait_for(
            "rover3 hears rover2 and counts the others",
            lambda: (
                rover3.fleet_stats["not_own"] >= 20
                and any(n["vehicle_id"] == "rover2" for n in rover3.neighbours())
            ),
            tick,
        )
        heard = {n["vehicle_id"]: n for n in rover3.neighbours()}
        assert set(heard) == {"rover2"} and heard["rover2"]["north"] == 7.0
        status = rover3.status()
        assert status["telemetry"]["tls"] is True and status["telemetry"]["access_control"]
        counters = status["fleet"]["counters"]
        assert counters["not_own"] >= 20 and counters["received"] >= 1
        # status.json (service.state_dir) carries them too: the service's own status.
        from smz_rover.config import Config
        from smz_rover.service.daemon import Service
        from smz_rover.service.statefile import StateWriter

        service = Service(
            Config.model_validate(
                {"vehicle_id": "rover3", "telemetry": {"enabled": True}, "fleet": {"enabled": True}}
            ),
            telemetry=rover3,
        )
        doc = StateWriter(str(tmp_path), service.status).document(running=True)
        written = doc["status"]["fleet_counters"]
        assert written["not_own"] >= 20 and written["received"] >= 1
        assert set(written) == {"received", "bad", "not_own", "out_of_order", "forgotten"}
    finally:
        rover3.close()


# ---- smz-rover fleet-router ---------------------------------------------------------


def _member_config(fleet: Path, tmp_path: Path, endpoint: str) -> Path:
    import yaml

    doc = {
        "vehicle_id": "rover1",
        "telemetry": telemetry(fleet, "rover1", connect=[endpoint]).model_dump(),
        "fleet": {"enabled": True},
    }
    path = tmp_path / "rover1.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_fleet_router_prints_a_config_zenoh_accepts(
    fleet_dir: Path, tmp_path: Path, endpoint: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from smz_rover.cli import main

    config = _member_config(fleet_dir, tmp_path, endpoint)
    router_cert, router_key = str(fleet_dir / "router.pem"), str(fleet_dir / "router.key")
    argv = ["fleet-router", "--config", str(config), "--listen", endpoint,
            "--cert", router_cert, "--key", router_key]  # fmt: skip
    capsys.readouterr()
    assert main([*argv, "--print-config"]) == 0
    text = capsys.readouterr().out
    conf = zenoh.Config.from_json5(text)
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    # The router's own credentials are checked like a rover's: rover1's are refused.
    bad = [
        *argv[:-4],
        "--cert",
        str(fleet_dir / "rover1.pem"),
        "--key",
        str(fleet_dir / "rover1.key"),
    ]
    assert main([*bad, "--print-config"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "common name 'rover1' is not 'router'" in err


def test_fleet_router_runs_the_fleet_and_stops_on_sigterm(
    fleet_dir: Path, tmp_path: Path, endpoint: str
) -> None:
    """The router as its own process (what a fleet runs without zenohd): two services'
    publishers hear each other through it; SIGTERM ends it with exit code 0."""
    import signal
    import subprocess
    import sys

    config = _member_config(fleet_dir, tmp_path, endpoint)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "smz_rover",
            "fleet-router",
            "--config",
            str(config),
            "--listen",
            endpoint,
            "--cert",
            str(fleet_dir / "router.pem"),
            "--key",
            str(fleet_dir / "router.key"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    rovers: list[TelemetryPublisher] = []
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # printed once the router listens
        assert line.startswith("fleet-router: router listening on tls/127.0.0.1:"), line
        for name in ("rover1", "rover2"):
            rovers.append(
                TelemetryPublisher(
                    telemetry(fleet_dir, name, connect=[endpoint]),
                    name,
                    fleet=FleetConfig(enabled=True),
                )
            )
        assert all(r.start() for r in rovers)
        t = [0.0]

        def tick() -> None:
            t[0] += 0.02
            for i, r in enumerate(rovers):
                r.offer_state(_state(t[0], r.vehicle_id, north=float(i)))

        wait_for(
            "each rover hears the other through the router process",
            lambda: all(len(r.neighbours()) == 1 for r in rovers),
            tick,
        )
    finally:
        for r in rovers:
            r.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=WAIT_S) == 0


def test_the_dashboard_shows_the_fleet_over_mutual_tls(
    fleet_dir: Path, router: str, endpoint: str
) -> None:
    """``smz-rover dashboard --tls-dir DIR --tls-name ops`` (serve_dashboard with
    ``tls``): the page's stream carries a rover's states through the secured router.
    Break: 'put' taken out of the dashboard's egress rule -> the stream stays empty
    (observed: timeout)."""
    import asyncio

    import aiohttp

    from smz_rover.telemetry.dashboard import serve_dashboard
    from tests.telemetry.conftest import free_port

    rover1 = TelemetryPublisher(
        telemetry(fleet_dir, "rover1", connect=[endpoint]),
        "rover1",
        fleet=FleetConfig(enabled=True),
    )
    tls = {
        k: str(fleet_dir / f)
        for k, f in (("ca", "ca.pem"), ("cert", "ops.pem"), ("key", "ops.key"))
    }

    async def scenario() -> list[dict[str, Any]]:
        ready: asyncio.Future[str] = asyncio.get_running_loop().create_future()
        stop = asyncio.Event()
        serve = asyncio.create_task(
            serve_dashboard(
                [endpoint],
                "127.0.0.1",
                free_port(),
                mode="client",
                tls=tls,
                on_ready=ready.set_result,
                stop=stop,
            )
        )
        got: list[dict[str, Any]] = []
        try:
            url = await asyncio.wait_for(ready, WAIT_S)
            async with (
                aiohttp.ClientSession() as http,
                http.get(url + "smz/**", headers={"Accept": "text/event-stream"}) as resp,
            ):
                assert resp.status == 200
                t = 0.0
                async with asyncio.timeout(WAIT_S):
                    while not got:
                        t += 0.02
                        rover1.offer_state(_state(t, "rover1", north=3.0))
                        try:
                            raw = await asyncio.wait_for(resp.content.readline(), 0.05)
                        except TimeoutError:
                            continue
                        line = raw.decode().rstrip("\n")
                        if line.startswith("data: "):
                            data = json.loads(line[6:])
                            if data["key"] == "smz/rover1/telemetry/state":
                                got.append(data["value"])
        finally:
            stop.set()
            await serve
        return got

    try:
        assert rover1.start()
        states = asyncio.run(scenario())
    finally:
        rover1.close()
    assert states[0]["north"] == 3.0 and states[0]["vehicle_id"] == "rover1"


def test_in_peer_mode_each_rover_enforces_the_rules_itself(
    fleet_dir: Path, endpoint: str, sessions: list[Any]
) -> None:
    """No router: rover1's service listens (TLS) with the access control in its own
    session; rover2, linked to it directly, puts as rover3 (denied by rover1's session:
    rover1 never hears a rover3) and as itself (heard).
    Break: ``access_control`` left out of rover1's zenoh settings -> rover1 hears the
    forged rover3 (observed)."""
    from smz_rover.telemetry.acl import zenoh_settings

    rover1 = TelemetryPublisher(
        telemetry(fleet_dir, "rover1", mode="peer", listen=[endpoint]),
        "rover1",
        fleet=FleetConfig(enabled=True),
    )
    try:
        assert rover1.start()
        peer_cfg = telemetry(fleet_dir, "rover2", mode="peer", connect=[endpoint])
        settings = zenoh_settings(peer_cfg.model_copy(update={"access_control": None}))
        rover2 = zenoh.open(config_from(settings))  # a bare peer with rover2's credentials
        sessions.append(rover2)
        t = [0.0]

        def tick() -> None:
            t[0] += 0.02
            rover2.put(
                keys.vehicle_key("rover3", keys.STATE),
                json.dumps(_state(t[0], "rover3", north=-99.0)),
            )
            rover2.put(
                keys.vehicle_key("rover2", keys.STATE),
                json.dumps(_state(t[0], "rover2", north=7.0)),
            )

        heard = lambda: {n["vehicle_id"]: n for n in rover1.neighbours()}  # noqa: E731
        wait_for("rover1 hears rover2", lambda: "rover2" in heard(), tick)
        for _ in range(50):
            tick()
        marker = t[0]
        wait_for("rover2's last state reaches rover1", lambda: heard()["rover2"]["t"] >= marker)
        assert set(heard()) == {"rover2"}
        assert rover1.fleet_stats["received"] >= 1 and rover1.fleet_stats["not_own"] == 0
    finally:
        rover1.close()


def test_a_rover_declares_only_its_own_liveliness_token(
    fleet_dir: Path, router: str, sessions: list[Any]
) -> None:
    """rover2's credentials declare ``smz/rover2/alive`` and ``smz/rover1/alive``: a
    dashboard's liveliness query finds rover2's and never rover1's.
    Break: the ``<id>-is-alive`` rules on ``smz/*/alive`` -> the dashboard finds both
    (observed)."""
    rover2 = member(fleet_dir, "rover2", router, sessions)
    tokens = [
        rover2.liveliness().declare_token(keys.vehicle_key(rid, keys.ALIVE))
        for rid in ("rover1", "rover2")
    ]
    dash = member(fleet_dir, DASHBOARD, router, sessions)
    found: set[str] = set()
    try:

        def ask() -> None:
            for reply in dash.liveliness().get(f"{keys.ROOT}/*/{keys.ALIVE}", timeout=2.0):
                if reply.ok is not None:
                    found.add(str(reply.ok.key_expr))

        wait_for("the dashboard finds rover2's token", lambda: "smz/rover2/alive" in found, ask)
        ask()  # again: rover1's was declared first on the same link, so it was judged
        assert found == {"smz/rover2/alive"}
    finally:
        for token in tokens:
            token.undeclare()


def test_a_listening_rover_admits_only_the_fleet(
    fleet_dir: Path, other_fleet_dir: Path, endpoint: str, sessions: list[Any]
) -> None:
    """A rover's own TLS listener (peer mode) requires the fleet's certificates as the
    router does: no certificate, or another CA's, cannot link; rover2's can."""
    rover1 = TelemetryPublisher(
        telemetry(fleet_dir, "rover1", mode="peer", listen=[endpoint]), "rover1"
    )
    try:
        assert rover1.start()
        listener = endpoint.replace("tcp/", "tls/")
        ca = fleet_dir / "ca.pem"
        for cert, key in (
            (None, None),
            (other_fleet_dir / "rover1.pem", other_fleet_dir / "rover1.key"),
        ):
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                raw_client(listener, ca, cert, key, sessions)
        ok = member(fleet_dir, "rover2", listener, sessions)
        assert len(list(ok.info.peers_zid()) + list(ok.info.routers_zid())) == 1
    finally:
        rover1.close()


def test_zenoh_tls_has_no_switch_for_the_public_roots() -> None:
    """docs/fleet.md states a condition because zenoh's connecting side adds the public
    Web PKI roots to ``root_ca_certificate`` with no key to turn that off (zenoh's
    io/zenoh-links/zenoh-link-tls/src/utils.rs, ``TlsClientConfig::new``). These are
    all the TLS keys of the installed wheel; a zenoh upgrade that adds one (such a
    switch, or a CRL) fails here, so that the doc and acl.tls_block are revisited.
    Unknown keys are refused, so the list is the whole story."""
    tls = json.loads(zenoh.Config().get_json("transport/link/tls"))
    assert set(tls) == {
        "root_ca_certificate",
        "listen_private_key",
        "listen_certificate",
        "enable_mtls",
        "connect_private_key",
        "connect_certificate",
        "verify_name_on_connect",
        "close_link_on_expiration",
        "so_sndbuf",
        "so_rcvbuf",
    }
    with pytest.raises(zenoh.ZError, match="unknown key"):
        zenoh.Config().insert_json5("transport/link/tls/use_webpki_roots", "false")
