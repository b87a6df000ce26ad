"""The zenoh settings for a fleet's security: mutual TLS and access control (pure).

``zenoh_settings`` turns a ``TelemetryConfig`` into the zenoh configuration entries
(path -> JSON value) that ``zconfig.zenoh_config`` inserts, and ``access_control_block``
builds the ``access_control`` block from the fleet's members (docs/fleet.md, "Fleet
security", says where each zenoh key is defined in zenoh's sources). No zenoh import:
unit tests check the rules themselves, the loopback tests check what zenoh does
with them.

Access control is enforced by the node that applies it, on its links: the ingress
flow is what a linked node sends in, the egress flow what is forwarded out to it.
The same block is applied by every node of the fleet: the router (a routed fleet: it
sees every member's messages), and each rover's own session (what it accepts from
the nodes it is linked to; a router named in ``routers`` is trusted with everything).
"""

from __future__ import annotations

from typing import Any

from smz_rover.config import AccessControlConfig, TelemetryConfig, TlsConfig
from smz_rover.telemetry import keys

ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)
EVERY_ROVER = f"{keys.ROOT}/*"
FLEET_STATE = f"{EVERY_ROVER}/{keys.STATE}"  # what rovers subscribe to
FLEET_STATUS = f"{EVERY_ROVER}/{keys.STATUS}"  # what rovers may query
FLEET_ALIVE = f"{EVERY_ROVER}/{keys.ALIVE}"
EVERYTHING = f"{keys.ROOT}/**"


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": key_exprs,
    }


def access_control_block(ac: AccessControlConfig) -> dict[str, Any]:
    """zenoh's ``access_control``: default deny, and exactly these allowances.

    - rover X sends in: puts, queryables and replies on ``smz/X/**``, and the one
      liveliness token ``smz/X/alive``; it is sent the queries on ``smz/X/**``;
    - every rover subscribes to ``smz/*/telemetry/state`` (and is sent those puts) and
      queries ``smz/*/status`` (and is sent the replies);
    - a dashboard subscribes and queries anything under ``smz/**``, watches and queries
      the liveliness tokens, and is sent the puts, replies and tokens: it puts nothing;
    - a router is trusted with everything (it enforces the same rules itself).
    """
    rules: list[dict[str, Any]] = [
        _rule("rover-reads", "ingress", ["declare_subscriber"], [FLEET_STATE]),
        _rule("rover-asks", "ingress", ["query"], [FLEET_STATUS]),
        _rule("rover-is-sent-states", "egress", ["put"], [FLEET_STATE]),
        _rule("rover-is-sent-status", "egress", ["reply"], [FLEET_STATUS]),
        # Who subscribes: a client's publisher sends nothing while it knows of no
        # subscriber (measured: tests/telemetry/test_fleet_security.py).
        _rule("rover-hears-subscribers", "egress", ["declare_subscriber"], [EVERYTHING]),
        # Whom to ask: a peer sends a query only to the peers that declared a queryable.
        _rule("rover-hears-queryables", "egress", ["declare_queryable"], [FLEET_STATUS]),
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    shared = [r["id"] for r in rules]
    for rover in ac.rovers:
        own = keys.vehicle_key(rover, "**")
        rules += [
            _rule(f"{rover}-publishes", "ingress", ["put", "declare_queryable", "reply"], [own]),
            _rule(
                f"{rover}-is-alive",
                "ingress",
                ["liveliness_token"],
                [keys.vehicle_key(rover, keys.ALIVE)],
            ),
            _rule(f"{rover}-is-asked", "egress", ["query"], [own]),
        ]
        subjects.append({"id": f"rover-{rover}", "cert_common_names": [rover]})
        policies.append(
            {
                "id": f"rover-{rover}",
                "subjects": [f"rover-{rover}"],
                "rules": [f"{rover}-publishes", f"{rover}-is-alive", f"{rover}-is-asked", *shared],
            }
        )
    if ac.dashboards:
        rules += [
            _rule("dashboard-reads", "ingress", ["declare_subscriber", "query"], [EVERYTHING]),
            _rule(
                "dashboard-watches",
                "ingress",
                ["declare_liveliness_subscriber", "liveliness_query"],
                [FLEET_ALIVE],
            ),
            _rule(
                "dashboard-is-sent", "egress", ["put", "reply", "declare_queryable"], [EVERYTHING]
            ),
            _rule("dashboard-is-sent-alive", "egress", ["liveliness_token"], [FLEET_ALIVE]),
        ]
        subjects.append({"id": "dashboards", "cert_common_names": list(ac.dashboards)})
        policies.append(
            {
                "id": "dashboards",
                "subjects": ["dashboards"],
                "rules": [
                    "dashboard-reads",
                    "dashboard-watches",
                    "dashboard-is-sent",
                    "dashboard-is-sent-alive",
                ],
            }
        )
    if ac.routers:
        rules += [
            _rule("router-in", "ingress", list(ALL_MESSAGES), ["**"]),
            _rule("router-out", "egress", list(ALL_MESSAGES), ["**"]),
        ]
        subjects.append({"id": "routers", "cert_common_names": list(ac.routers)})
        policies.append(
            {"id": "routers", "subjects": ["routers"], "rules": ["router-in", "router-out"]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def tls_block(tls: TlsConfig, cert: str | None = None, key: str | None = None) -> dict[str, Any]:
    """zenoh's ``transport/link/tls``: this member's certificate for both directions
    (it listens and connects with it), client certificates required (mTLS)."""
    cert = cert or tls.cert
    key = key or tls.key
    return {
        "root_ca_certificate": tls.ca,
        "enable_mtls": True,
        "listen_certificate": cert,
        "listen_private_key": key,
        "connect_certificate": cert,
        "connect_private_key": key,
        "verify_name_on_connect": True,
    }


def as_tls(endpoint: str) -> str:
    """``tcp/HOST:PORT`` -> ``tls/HOST:PORT`` (the config refuses other protocols)."""
    proto, _, rest = endpoint.partition("/")
    return f"tls/{rest}" if proto == "tcp" else endpoint


def zenoh_settings(cfg: TelemetryConfig) -> dict[str, Any]:
    """The zenoh configuration entries for ``cfg`` (a zenoh config file aside)."""
    tls = cfg.tls
    connect = [as_tls(e) for e in cfg.connect] if tls else list(cfg.connect)
    listen = [as_tls(e) for e in cfg.listen] if tls else list(cfg.listen)
    out: dict[str, Any] = {"mode": cfg.mode}
    if connect:
        out["connect/endpoints"] = connect
    if listen or tls is not None:
        # With TLS an empty list too: zenoh's default peer listener is plain TCP.
        out["listen/endpoints"] = listen
    out["scouting/multicast/enabled"] = cfg.scouting
    if tls is not None:
        out["transport/link/protocols"] = ["tls"]  # no other link, in or out
        out["transport/link/tls"] = tls_block(tls)
    if cfg.access_control is not None:
        out["access_control"] = access_control_block(cfg.access_control)
    return out


def router_settings(cfg: TelemetryConfig, listen: list[str], cert: str, key: str) -> dict[str, Any]:
    """A fleet router's zenoh configuration: the rovers' CA and rules, its own
    certificate, TLS only, scouting off (``smz-rover fleet-router``)."""
    if cfg.tls is None or cfg.access_control is None:
        raise ValueError("a fleet router needs telemetry.tls and telemetry.access_control")
    return {
        "mode": "router",
        "listen/endpoints": [as_tls(e) for e in listen],
        "scouting/multicast/enabled": False,
        "transport/link/protocols": ["tls"],
        "transport/link/tls": tls_block(cfg.tls, cert=cert, key=key),
        "access_control": access_control_block(cfg.access_control),
    }


def nested(settings: dict[str, Any]) -> dict[str, Any]:
    """``{"a/b": v}`` -> ``{"a": {"b": v}}``: a zenoh configuration file's shape."""
    out: dict[str, Any] = {}
    for path, value in settings.items():
        node = out
        *parents, leaf = path.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out
