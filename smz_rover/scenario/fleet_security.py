"""A fleet run (or benchmark) with mutual TLS and zenoh access control on.

Fresh credentials for the run (``smz-rover fleet-certs``, into a temporary
directory), the router's zenoh settings (``telemetry.acl.router_settings``: TLS
listener, client certificates required, the generated access-control block) and
each rover's ``telemetry.tls`` / ``telemetry.access_control``, so that the services
run exactly what a secured fleet runs (docs/fleet.md, "Fleet security").
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from smz_rover.config import TelemetryConfig

ROUTER_NAME = "router"


@dataclass
class FleetSecurity:
    ids: list[str]
    directory: Path
    _tmp: tempfile.TemporaryDirectory[str] | None = field(default=None, repr=False)

    @classmethod
    def fresh(cls, ids: Sequence[str]) -> FleetSecurity:
        from smz_rover.telemetry.certs import make_fleet_certs

        tmp = tempfile.TemporaryDirectory(prefix="smz-fleet-certs-")
        out = Path(tmp.name)
        make_fleet_certs(out, list(ids), router=ROUTER_NAME)
        return cls(list(ids), out, tmp)

    def telemetry(self, member: str) -> dict[str, Any]:
        """``telemetry`` keys for ``member``'s service config."""
        d = self.directory
        return {
            "tls": {
                "ca": str(d / "ca.pem"),
                "cert": str(d / f"{member}.pem"),
                "key": str(d / f"{member}.key"),
            },
            "access_control": {"rovers": list(self.ids), "routers": [ROUTER_NAME]},
        }

    def router_settings(self, listen: Sequence[str], connect: Sequence[str]) -> dict[str, Any]:
        from smz_rover.telemetry.acl import as_tls, router_settings

        cfg = TelemetryConfig.model_validate({"mode": "client", **self.telemetry(self.ids[0])})
        settings = router_settings(
            cfg,
            list(listen),
            str(self.directory / f"{ROUTER_NAME}.pem"),
            str(self.directory / f"{ROUTER_NAME}.key"),
        )
        if connect:
            settings["connect/endpoints"] = [as_tls(e) for e in connect]
        return settings

    def close(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
