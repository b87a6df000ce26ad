"""The telemetry key space and the fields of each message (see docs/telemetry.md)."""

from __future__ import annotations

import json
import math
from typing import Any

ROOT = "smz"
SCHEMA_VERSION = 1

STATE = "telemetry/state"
RANGES = "telemetry/ranges"
PATH = "path"
EVENTS = "events"
ALIVE = "alive"
STATUS = "status"
PLAN = "planner/plan"  # the planner's current route (planner.enabled only)
MAP = "planner/map"  # the planner's occupied cells (planner.enabled only)
FLEET_STATE_KEY = f"{ROOT}/*/{STATE}"  # every rover's state (a fleet's own id excluded)

# The state message carries exactly these fields, in this order, whatever else the
# service's dict holds: the schema stays what docs/telemetry.md says.
STATE_FIELDS = (
    "t",
    "north",
    "east",
    "heading_deg",
    "u",
    "r",
    "w_left",
    "w_right",
    "w_max",
    "mode",
    "armed",
    "engaged",
    "avoiding",
    "target",
    "target_ne",
    "c_oa_ne",
    "side",
    "r_s",
    "s",
    "cross_track_m",
    "link",
    "failsafe",
    "stamp",
    "footprint_m",
    "v_ne",
    "origin",
)


def vehicle_key(vehicle_id: str, leaf: str) -> str:
    return f"{ROOT}/{vehicle_id}/{leaf}"


def dumps(obj: Any) -> str:
    """Compact strict JSON; non-finite floats become null (browsers reject NaN)."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False)
    except ValueError:
        return json.dumps(_finite(obj), separators=(",", ":"), allow_nan=False)


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj
