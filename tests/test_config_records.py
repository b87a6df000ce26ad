"""The record block and telemetry.foxglove: paths confined to state_dir, one-line errors."""

from __future__ import annotations

import pytest

from smz_rover.config import Config, ConfigError, parse_config, record_path


def _cfg(
    record: dict[str, object], state_dir: str = "/var/lib/smz-rover", **telemetry: object
) -> Config:
    return parse_config(
        {"service": {"state_dir": state_dir}, "record": record, "telemetry": telemetry}, "c.yaml"
    )


def test_record_paths_are_inside_the_state_directory() -> None:
    cfg = _cfg({"tlog": "logs/flight.tlog", "mcap": "/var/lib/smz-rover/x/flight.mcap"})
    assert record_path(cfg, "logs/flight.tlog") == "/var/lib/smz-rover/logs/flight.tlog"
    assert (
        record_path(cfg, "/var/lib/smz-rover/x/flight.mcap") == "/var/lib/smz-rover/x/flight.mcap"
    )
    assert record_path(cfg, "/var/lib/smz-rover-other/f.tlog") is None  # a prefix is not inside
    assert record_path(cfg, "/var/lib/smz-rover") is None  # the directory itself is no file


@pytest.mark.parametrize(
    ("record", "telemetry", "expected"),
    [
        (
            {"tlog": "../x.tlog"},
            {},
            "c.yaml: record.tlog = '../x.tlog': must be inside service.state_dir",
        ),
        ({"mcap": "/tmp/x.mcap"}, {}, "c.yaml: record.mcap = '/tmp/x.mcap': must be inside"),
        (
            {"max_bytes": 1000},
            {},
            "c.yaml: record.max_bytes = 1000: Input should be greater than or equal to 65536",
        ),
        ({"keep": 0}, {}, "c.yaml: record.keep = 0: Input should be greater than or equal to 1"),
        ({"tlog": ""}, {}, "c.yaml: record.tlog = '': must be a path, not blank"),
        ({}, {"foxglove": "nohost"}, "c.yaml: telemetry.foxglove = 'nohost': expected HOST:PORT"),
        ({}, {"foxglove": "h:70000"}, "c.yaml: telemetry.foxglove = 'h:70000': expected HOST:PORT"),
    ],
)
def test_record_mistakes_are_one_line(
    record: dict[str, object], telemetry: dict[str, object], expected: str
) -> None:
    with pytest.raises(ConfigError) as err:
        _cfg(record, **telemetry)
    assert str(err.value).startswith(expected), str(err.value)
    assert "\n" not in str(err.value)


def test_a_bare_port_is_loopback() -> None:
    assert _cfg({}, foxglove="8766").telemetry.foxglove == "127.0.0.1:8766"
    assert _cfg({}, foxglove="0.0.0.0:8766").telemetry.foxglove == "0.0.0.0:8766"
    assert _cfg({}).telemetry.foxglove is None and _cfg({}).record.tlog is None  # off by default
