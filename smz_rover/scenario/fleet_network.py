"""The fleet runner's zenoh network: the router every service's telemetry is a
client of (loopback, scouting off, optionally mutual TLS with access control), each
rover's service config on it, and the ``FleetView`` that freezes what a service
hears of the others between barriers (``fleet.py``, "Delivery")."""

from __future__ import annotations

import json
import socket
from collections.abc import Callable, Sequence
from typing import Any

from smz_rover.config import Config, ConfigError, parse_config
from smz_rover.scenario.fleet_security import FleetSecurity
from smz_rover.scenario.runner import run_config
from smz_rover.telemetry.publisher import TelemetryPublisher
from smz_rover.world.model import FleetScenario, Scenario

ROUTER_OPEN_ATTEMPTS = 3


class FleetView:
    """A service's telemetry as the fleet runner hands it over: everything goes to the
    real publisher, except that ``neighbours()`` is the snapshot the runner took at the
    last barrier, once every state released until then had been delivered.

    So the states a service uses at tick k+1 are exactly those its neighbours released
    up to tick k, whatever zenoh's threads did meanwhile: a run is repeatable, and the
    age a service sees is that of a network delivering within a tick.

    Which states the publisher has released is its own ``released_stamp``.
    """

    def __init__(self, inner: TelemetryPublisher) -> None:
        self.inner = inner
        self.snapshot: list[dict[str, Any]] = []

    @property
    def released_stamp(self) -> float:
        return self.inner.released_stamp

    def start(self) -> bool:
        return self.inner.start()

    def offer_state(self, state: dict[str, Any]) -> None:
        self.inner.offer_state(state)

    def offer_ranges(self, points_ne: Any) -> None:
        self.inner.offer_ranges(points_ne)

    def offer_plan(self, snapshot: Any) -> None:
        self.inner.offer_plan(snapshot)

    def publish_path(self, polyline_ne: list[tuple[float, float]], closed: bool) -> None:
        self.inner.publish_path(polyline_ne, closed)

    def event(self, kind: str, text: str, **fields: Any) -> None:
        self.inner.event(kind, text, **fields)

    def set_status_provider(self, fn: Callable[[], dict[str, Any]]) -> None:
        self.inner.set_status_provider(fn)

    def neighbours(self) -> list[dict[str, Any]]:
        return self.snapshot

    def fleet_counters(self) -> dict[str, int]:
        return self.inner.fleet_counters()

    def close(self) -> None:
        self.inner.close()


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def open_router(
    listen: Sequence[str] | None = None,
    connect: Sequence[str] = (),
    security: FleetSecurity | None = None,
) -> tuple[Any, str]:
    """A zenoh session in router mode, scouting off; returns it and its loopback endpoint.

    With no ``listen`` a free loopback port is picked (and re-picked if another process
    takes it between the pick and the bind). With ``security``: TLS only, client
    certificates required, the fleet's access control (scenario/fleet_security.py)."""
    import zenoh

    last: Exception | None = None
    for _ in range(ROUTER_OPEN_ATTEMPTS):
        endpoints = list(listen) if listen else [f"tcp/127.0.0.1:{free_port()}"]
        conf = zenoh.Config()
        if security is not None:
            settings = security.router_settings(endpoints, connect)
            endpoints = settings["listen/endpoints"]
            for key, value in settings.items():
                conf.insert_json5(key, json.dumps(value))
        else:
            conf.insert_json5("mode", json.dumps("router"))
            conf.insert_json5("listen/endpoints", json.dumps(endpoints))
            if connect:
                conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
            conf.insert_json5("scouting/multicast/enabled", "false")
        try:
            return zenoh.open(conf), endpoints[0]
        except Exception as exc:  # zenoh.ZError: the port was taken meanwhile
            last = exc
            if listen:
                break
    raise ConfigError(f"fleet: cannot open the zenoh router: {last}")


def rover_config(
    fleet: FleetScenario,
    index: int,
    scenario: Scenario,
    router: str,
    *,
    base: Config | None = None,
    fleet_enabled: bool | None = None,
    inject_delay_s: float | None = None,
    rate_hz: float | None = None,
    security: FleetSecurity | None = None,
) -> Config:
    """Rover ``index``'s service config: the scenario runner's (engaged at once), its
    id, telemetry as a client of the runner's router (over mutual TLS, with access
    control, given ``security``), and the fleet switch."""
    cfg = run_config(scenario, rate_hz, base)
    data = cfg.model_dump()
    extras = fleet.rover_extras(index)
    data["vehicle_id"] = fleet.rovers[index].id
    data["telemetry"].update(
        enabled=True,
        mode="client",
        connect=[router],
        listen=[],
        scouting=False,
        config_file=None,
        **extras["telemetry"],
    )
    if security is not None:
        data["telemetry"].update(security.telemetry(fleet.rovers[index].id))
    if inject_delay_s is not None:
        data["telemetry"]["inject_delay_s"] = inject_delay_s
    data["fleet"].update(extras["fleet"])
    if fleet_enabled is not None:
        data["fleet"]["enabled"] = fleet_enabled
    return parse_config(data, f"fleet {fleet.name}: {fleet.rovers[index].id}")
