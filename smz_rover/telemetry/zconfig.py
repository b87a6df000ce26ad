"""One place that turns a TelemetryConfig into a zenoh.Config (publisher and dashboard)."""

from __future__ import annotations

import json

import zenoh

from smz_rover.config import TelemetryConfig


def zenoh_config(cfg: TelemetryConfig) -> zenoh.Config:
    """A zenoh JSON5 file, when given, replaces the other settings entirely."""
    if cfg.config_file:
        return zenoh.Config.from_file(cfg.config_file)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    if cfg.connect:
        conf.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    if cfg.listen:
        conf.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.scouting))
    return conf
