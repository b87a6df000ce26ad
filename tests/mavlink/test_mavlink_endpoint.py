"""Endpoint strings: the pymavlink forms, their defaults, and one-line errors."""

from __future__ import annotations

import pytest

from smz_rover.mavlink.endpoint import DEFAULT_BAUD, Endpoint, parse_endpoint


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("udpin:0.0.0.0:14550", Endpoint("udpin", host="0.0.0.0", port=14550)),
        ("udp:127.0.0.1:14550", Endpoint("udpin", host="127.0.0.1", port=14550)),
        ("udpin::14550", Endpoint("udpin", host="0.0.0.0", port=14550)),
        ("udpin:127.0.0.1:0", Endpoint("udpin", host="127.0.0.1", port=0)),
        ("udpout:192.168.1.10:14550", Endpoint("udpout", host="192.168.1.10", port=14550)),
        ("tcpin:0.0.0.0:5760", Endpoint("tcpin", host="0.0.0.0", port=5760)),
        ("tcp:localhost:5760", Endpoint("tcp", host="localhost", port=5760)),
        ("tcp:[::1]:5760", Endpoint("tcp", host="::1", port=5760)),
        ("  TCP:host:1 ", Endpoint("tcp", host="host", port=1)),
        ("serial:/dev/ttyACM0:57600", Endpoint("serial", device="/dev/ttyACM0", baud=57600)),
        ("serial:/dev/ttyACM0", Endpoint("serial", device="/dev/ttyACM0", baud=DEFAULT_BAUD)),
        ("serial:COM3:921600", Endpoint("serial", device="COM3", baud=921600)),
        ("/dev/ttyUSB0:921600", Endpoint("serial", device="/dev/ttyUSB0", baud=921600)),
        ("/dev/ttyUSB0", Endpoint("serial", device="/dev/ttyUSB0", baud=115200)),
        (
            "/dev/serial/by-id/usb-ArduPilot_fmuv3:00-if00",
            Endpoint("serial", device="/dev/serial/by-id/usb-ArduPilot_fmuv3:00-if00", baud=115200),
        ),
    ],
)
def test_accepted_forms(text: str, expected: Endpoint) -> None:
    assert parse_endpoint(text) == expected


@pytest.mark.parametrize(
    "text",
    [
        "",
        "   ",
        "udpin",
        "udpin:14550",
        "udpout::14550",
        "tcp:host:",
        "tcp:host:http",
        "tcp:host:0",
        "tcp:host:65536",
        "tcpin:host:-1",
        "tcp:bad host:5760",
        "ftp:host:21",
        "serial:",
        "serial:/dev/ttyS0:0",
        "ttyUSB0",
    ],
)
def test_rejected_forms_name_value_and_forms(text: str) -> None:
    with pytest.raises(ValueError) as info:
        parse_endpoint(text)
    message = str(info.value)
    assert repr(text) in message
    assert "udpin:HOST:PORT" in message and "serial:DEVICE" in message
    assert "\n" not in message


def test_str_round_trips() -> None:
    for text in ("udpin:0.0.0.0:14550", "tcp:[::1]:5760", "serial:/dev/ttyACM0:57600"):
        endpoint = parse_endpoint(text)
        assert str(endpoint) == text
        assert parse_endpoint(str(endpoint)) == endpoint


def test_listening() -> None:
    assert parse_endpoint("udpin:0.0.0.0:1").listening
    assert parse_endpoint("tcpin:0.0.0.0:1").listening
    assert not parse_endpoint("udpout:h:1").listening
    assert not parse_endpoint("/dev/ttyS0").listening
