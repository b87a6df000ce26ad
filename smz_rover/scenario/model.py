"""The scenario file format (SPEC section 6), validated with unknown keys refused.

Additions to the SPEC's minimum (all optional):
- obstacle items may carry ``velocity: [v_north, v_east]`` (m/s, constant),
  ``appear_s`` and ``vanish_s`` (simulation time) beside their geometry key;
- ``description`` (free text), ``seed`` (noise and dropouts), ``origin``
  (``{lat, lon, alt_m}`` of the local frame's origin for GLOBAL_POSITION_INT),
  ``expect`` (``{outcomes: [...]}``: the outcomes the scenario library accepts);
- ``vehicle``, ``guidance`` and ``sensors`` blocks override the service defaults
  exactly as in the service config.
"""

from __future__ import annotations

import math
from pathlib import Path as FsPath
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from smz_rover.config import (
    Config,
    ConfigError,
    Finite,
    GuidanceConfig,
    NonNegFloat,
    PathConfig,
    PosFloat,
    SensorsConfig,
    VehicleConfig,
    check_admissible,
    format_validation_error,
    parse_config,
    read_yaml,
)
from smz_rover.core.path import Path

Point = tuple[Finite, Finite]
Outcome = Literal["reached", "collision", "timeout", "stopped"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Start(_Strict):
    north: Finite = 0.0
    east: Finite = 0.0
    heading_deg: Finite = 0.0


class CircleGeom(_Strict):
    center: Point
    radius: PosFloat


class Obstacle(_Strict):
    """One obstacle: exactly one of circle / polygon / wall, plus optional motion and timing."""

    circle: CircleGeom | None = None
    polygon: Annotated[list[Point], Field(min_length=3)] | None = None
    wall: Annotated[list[Point], Field(min_length=2)] | None = None
    velocity: Point = (0.0, 0.0)
    appear_s: NonNegFloat = 0.0
    vanish_s: PosFloat = math.inf

    @model_validator(mode="after")
    def _one_kind(self) -> Obstacle:
        kinds = [k for k in ("circle", "polygon", "wall") if getattr(self, k) is not None]
        if len(kinds) != 1:
            raise ValueError(
                f"obstacle needs exactly one of circle, polygon, wall (got {kinds or 'none'})"
            )
        if self.vanish_s <= self.appear_s:
            raise ValueError(f"vanish_s = {self.vanish_s}: must be > appear_s = {self.appear_s}")
        return self

    @property
    def kind(self) -> str:
        return "circle" if self.circle else "polygon" if self.polygon else "wall"


class WorldSpec(_Strict):
    obstacles: list[Obstacle] = []


class Origin(_Strict):
    lat: Annotated[float, Field(ge=-90.0, le=90.0)] = 43.6109
    lon: Annotated[float, Field(ge=-180.0, le=180.0)] = 3.8772
    alt_m: Finite = 50.0


class Expect(_Strict):
    outcomes: list[Outcome] = ["reached"]


class Scenario(_Strict):
    name: Annotated[str, Field(min_length=1)]
    description: str = ""
    start: Start = Start()
    path: PathConfig
    world: WorldSpec = WorldSpec()
    timeout_s: PosFloat = 120.0
    seed: int = 0
    origin: Origin = Origin()
    expect: Expect = Expect()
    vehicle: VehicleConfig = VehicleConfig()
    guidance: GuidanceConfig = GuidanceConfig()
    sensors: SensorsConfig = SensorsConfig()

    def config(self, base: Config | None = None) -> Config:
        """A service config: ``base`` (or the defaults), with this scenario's path, and the
        keys this file sets in its vehicle, guidance and sensors blocks on top."""
        data = (base or Config()).model_dump()
        for block in ("vehicle", "guidance", "sensors"):
            data[block] = _merge(data[block], getattr(self, block).model_dump(exclude_unset=True))
        data["path"] = self.path.model_dump()
        return parse_config(data, f"scenario {self.name}")

    def effective(self, base: Config | None) -> Scenario:
        """This scenario with the blocks of ``config(base)``, so that the simulator
        models the same vehicle and sensors the service is configured for."""
        if base is None:
            return self
        cfg = self.config(base)
        return self.model_copy(
            update={"vehicle": cfg.vehicle, "guidance": cfg.guidance, "sensors": cfg.sensors}
        )

    def build_path(self) -> Path:
        return Path(self.path.waypoints, self.path.fillet_radius_m, self.path.closed)


def parse_scenario(
    data: Any, source: str = "scenario", overrides: dict[str, Any] | None = None
) -> Scenario:
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: top level must be a mapping")
    if overrides:
        data = _merge(data, overrides)
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{source}: {format_validation_error(exc)}") from None
    if len(sc.path.waypoints) < 2:
        raise ConfigError(f"{source}: path.waypoints: need at least two waypoints")
    try:
        sc.build_path()
        cfg = sc.config()
        check_admissible(cfg.vehicle.core(), cfg.gains())
    except (ValueError, ConfigError) as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return sc


def load_scenario(path: str | FsPath, overrides: dict[str, Any] | None = None) -> Scenario:
    return parse_scenario(read_yaml(path), str(path), overrides)


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out
