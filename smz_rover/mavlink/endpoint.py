"""MAVLink endpoint strings, in the forms pymavlink/MAVProxy users already know."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

EndpointKind = Literal["udpin", "udpout", "tcpin", "tcp", "serial"]

DEFAULT_BAUD = 115200

ACCEPTED_FORMS = (
    "udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcp:HOST:PORT, "
    "serial:DEVICE[:BAUD] or /dev/DEVICE[:BAUD]"
)

# "udp:" is pymavlink's spelling of a listening UDP socket; accept it so a copied
# MAVProxy command line works, but always report the explicit kind.
_NET_KINDS: dict[str, EndpointKind] = {
    "udpin": "udpin",
    "udp": "udpin",
    "udpout": "udpout",
    "tcpin": "tcpin",
    "tcp": "tcp",
}
_LISTENING: frozenset[str] = frozenset({"udpin", "tcpin"})


@dataclass(frozen=True)
class Endpoint:
    """Where a MavLink connects. Network kinds use host/port, serial uses device/baud."""

    kind: EndpointKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def listening(self) -> bool:
        """True for the kinds that wait for a peer (udpin, tcpin)."""
        return self.kind in _LISTENING

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.kind}:{host}:{self.port}"


def _fail(text: str, why: str) -> ValueError:
    return ValueError(f"bad MAVLink endpoint {text!r} ({why}); accepted forms: {ACCEPTED_FORMS}")


def _parse_serial(text: str, rest: str) -> Endpoint:
    device, sep, baud_text = rest.rpartition(":")
    if not sep or not baud_text.isdigit():
        # No numeric suffix: the whole rest is the device (paths may contain ':').
        device, baud_text = rest, ""
    if not device or device != device.strip():
        raise _fail(text, "missing or blank device")
    baud = int(baud_text) if baud_text else DEFAULT_BAUD
    if baud <= 0:
        raise _fail(text, "baud must be a positive integer")
    return Endpoint(kind="serial", device=device, baud=baud)


def _parse_net(text: str, kind: EndpointKind, rest: str) -> Endpoint:
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        raise _fail(text, "expected HOST:PORT")
    if host.startswith("[") and host.endswith("]"):  # IPv6 literal, e.g. [::1]:14550
        host = host[1:-1]
    if any(c.isspace() for c in host) or "[" in host or "]" in host:
        raise _fail(text, "bad host")
    if not host:
        if kind not in _LISTENING:
            raise _fail(text, "missing host")
        host = "0.0.0.0"
    if not port_text.isdigit():
        raise _fail(text, "port must be an integer")
    port = int(port_text)
    # Port 0 asks the OS for a free port; only meaningful when we are the one listening.
    low = 0 if kind in _LISTENING else 1
    if not low <= port <= 65535:
        raise _fail(text, f"port must be {low}..65535")
    return Endpoint(kind=kind, host=host, port=port)


def parse_endpoint(text: str) -> Endpoint:
    """Parse ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcpin:HOST:PORT``,
    ``tcp:HOST:PORT``, ``serial:DEVICE[:BAUD]`` or a bare ``/dev/...[:BAUD]``.

    Raises ValueError (one line, naming the value and the accepted forms) on anything else.
    """
    if not isinstance(text, str):
        raise _fail(repr(text), "not a string")
    stripped = text.strip()
    if stripped.startswith("/"):
        return _parse_serial(text, stripped)
    prefix, sep, rest = stripped.partition(":")
    prefix = prefix.lower()
    if sep and prefix == "serial":
        return _parse_serial(text, rest)
    if sep and prefix in _NET_KINDS:
        return _parse_net(text, _NET_KINDS[prefix], rest)
    raise _fail(text, "unknown kind")
