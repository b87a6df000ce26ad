"""The ``planner:`` config block: parsing and validation, one-line errors.

    planner:
      enabled: false          # off: today's pure SMZ, bit for bit
      window_m: 12.0          # side of the square local map around the rover
      resolution_m: 0.05      # map cell
      search_resolution_m: 0.1  # search cell: a whole multiple of resolution_m
      decay_s: 5.0            # a cell not seen again fades to unknown over this
      replan_hz: 5.0          # re-planning rate (worker thread, never the tick)
      max_speed_m_s: null     # the governor's cap; null: the vehicle's u_max
      crawl_speed_m_s: 0.1    # the governor's floor (and the narrowest passage's speed)
      clearance_margin_m: 0.05  # forbidden band: footprint radius + this
      squeeze_clearance_m: null  # forbidden below this instead; the band costs its most
      unknown_cost: 0.0       # added to an unknown cell's cost per length (still free)
      preferred_clearance_m: 0.8  # no clearance penalty beyond this
      clearance_gain: 4.0     # penalty weight against length
      fillet_radius_m: 0.2    # the planned path's fillets (core.path.Path)
      release_wound_smz: false  # a new plan releases an SMZ its wind gate alone holds
      release_hold_s: 0.0     # ... nor this long after a moving object was tracked
      mission_when_clear: false  # the mission leg is the route while nothing seen blocks it
      worker: process         # real time: re-plan in a child process, or a thread

Cross-field rules that need the rest of the config (crawl below the cap, the cap
within the vehicle's u_max, replan_hz below the guidance rate) are in ``check``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any


class PlannerConfigError(ValueError):
    """One line: ``planner.FIELD = VALUE: what is wrong``."""


@dataclass(frozen=True, slots=True)
class PlannerConfig:
    enabled: bool = False
    window_m: float = 12.0
    resolution_m: float = 0.05
    search_resolution_m: float = 0.1
    decay_s: float = 5.0
    replan_hz: float = 5.0
    max_speed_m_s: float | None = None
    crawl_speed_m_s: float = 0.1
    clearance_margin_m: float = 0.05
    squeeze_clearance_m: float | None = None
    unknown_cost: float = 0.0
    preferred_clearance_m: float = 0.8
    clearance_gain: float = 4.0
    fillet_radius_m: float = 0.2
    release_wound_smz: bool = False
    release_hold_s: float = 0.0
    mission_when_clear: bool = False
    worker: str = "process"

    @property
    def coarsen(self) -> int:
        """Search cells per map cell side."""
        return round(self.search_resolution_m / self.resolution_m)

    @property
    def cells(self) -> int:
        return math.ceil(self.window_m / self.resolution_m)


# (lowest, highest, lowest included) for each number; None: no bound on that side.
_RANGES: dict[str, tuple[float | None, float | None, bool]] = {
    "window_m": (2.0, 100.0, True),
    "resolution_m": (0.01, 1.0, True),
    "search_resolution_m": (0.01, 2.0, True),
    "decay_s": (0.0, None, False),
    "replan_hz": (0.0, 50.0, False),
    "max_speed_m_s": (0.0, None, False),
    "crawl_speed_m_s": (0.0, None, False),
    "clearance_margin_m": (0.0, None, True),
    "squeeze_clearance_m": (0.0, None, True),
    "unknown_cost": (0.0, 100.0, True),
    "preferred_clearance_m": (0.0, None, False),
    "clearance_gain": (0.0, None, True),
    "fillet_radius_m": (0.0, None, False),
    "release_hold_s": (0.0, None, True),
}
WORKERS = ("process", "thread")  # where real-time re-planning runs (service.planning)
MAX_CELLS = 1000  # per side: a 1000 x 1000 map is 4 MB and a second per search


def _fail(name: str, value: Any, why: str) -> PlannerConfigError:
    return PlannerConfigError(f"planner.{name} = {value!r}: {why}")


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail(name, value, "must be a number")
    v = float(value)
    if not math.isfinite(v):
        raise _fail(name, value, "must be finite")
    lo, hi, closed = _RANGES[name]
    if lo is not None and (v < lo or (v == lo and not closed)):
        raise _fail(name, value, f"must be {'>=' if closed else '>'} {lo}")
    if hi is not None and v > hi:
        raise _fail(name, value, f"must be <= {hi}")
    return v


def parse_planner(data: Any) -> PlannerConfig:
    """The ``planner`` mapping (None or absent: the defaults, planner off)."""
    if data is None:
        return PlannerConfig()
    if not isinstance(data, Mapping):
        raise PlannerConfigError(f"planner = {data!r}: must be a mapping")
    known = {f.name for f in fields(PlannerConfig)}
    for key in data:
        if key not in known:
            raise _fail(str(key), data[key], f"unknown field (known: {', '.join(sorted(known))})")
    values: dict[str, Any] = {}
    for key, value in data.items():
        if key in ("enabled", "release_wound_smz", "mission_when_clear"):
            if not isinstance(value, bool):
                raise _fail(key, value, "must be true or false")
            values[key] = value
        elif key == "worker":
            if value not in WORKERS:
                raise _fail(key, value, f"must be one of {', '.join(WORKERS)}")
            values[key] = value
        elif key in ("max_speed_m_s", "squeeze_clearance_m") and value is None:
            values[key] = None
        else:
            values[key] = _number(str(key), value)
    cfg = PlannerConfig(**values)
    ratio = cfg.search_resolution_m / cfg.resolution_m
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise _fail(
            "search_resolution_m",
            cfg.search_resolution_m,
            f"must be a whole multiple of resolution_m ({cfg.resolution_m})",
        )
    if cfg.cells > MAX_CELLS:
        raise _fail(
            "window_m", cfg.window_m, f"over {MAX_CELLS} cells of {cfg.resolution_m} m a side"
        )
    if cfg.window_m < 10.0 * cfg.search_resolution_m:
        raise _fail("window_m", cfg.window_m, "must span at least 10 search cells")
    if cfg.max_speed_m_s is not None and cfg.crawl_speed_m_s > cfg.max_speed_m_s:
        raise _fail("crawl_speed_m_s", cfg.crawl_speed_m_s, "must not exceed max_speed_m_s")
    return cfg


def check(cfg: PlannerConfig, u_max_m_s: float, guidance_hz: float, block_m: float) -> list[str]:
    """What the rest of the config makes wrong, as one-line messages (empty: fine).
    ``block_m``: footprint radius + clearance_margin_m, the forbidden band."""
    out = []
    cap = cfg.max_speed_m_s if cfg.max_speed_m_s is not None else u_max_m_s
    if cap > u_max_m_s:
        out.append(f"planner.max_speed_m_s = {cap}: above the vehicle's u_max {u_max_m_s:.3f}")
    if cfg.crawl_speed_m_s > min(cap, u_max_m_s):
        out.append(
            f"planner.crawl_speed_m_s = {cfg.crawl_speed_m_s}: above the speed cap "
            f"{min(cap, u_max_m_s):.3f}"
        )
    if cfg.replan_hz > guidance_hz:
        out.append(f"planner.replan_hz = {cfg.replan_hz}: above guidance.rate_hz {guidance_hz}")
    if cfg.squeeze_clearance_m is not None and cfg.squeeze_clearance_m > block_m:
        out.append(
            f"planner.squeeze_clearance_m = {cfg.squeeze_clearance_m}: above the "
            f"footprint radius + clearance_margin_m ({block_m:.3f})"
        )
    if cfg.preferred_clearance_m <= block_m:
        out.append(
            f"planner.preferred_clearance_m = {cfg.preferred_clearance_m}: must exceed the "
            f"footprint radius + clearance_margin_m ({block_m:.3f})"
        )
    return out
