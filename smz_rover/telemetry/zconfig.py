"""One place that turns a TelemetryConfig into a zenoh.Config (publisher and dashboard)."""

from __future__ import annotations

import json
from typing import Any

import zenoh

from smz_rover.config import TelemetryConfig
from smz_rover.telemetry.acl import zenoh_settings


def zenoh_config(cfg: TelemetryConfig) -> zenoh.Config:
    """A zenoh JSON5 file, when given, replaces the other settings entirely."""
    if cfg.config_file:
        return zenoh.Config.from_file(cfg.config_file)
    return config_from(zenoh_settings(cfg))


def config_from(settings: dict[str, Any]) -> zenoh.Config:
    conf = zenoh.Config()
    for path, value in settings.items():
        conf.insert_json5(path, json.dumps(value))
    return conf
