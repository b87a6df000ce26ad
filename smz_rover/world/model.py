"""The scenario file format (SPEC section 6), validated with unknown keys refused.

Additions to the SPEC's minimum (all optional):
- obstacle items may carry ``velocity: [v_north, v_east]`` (m/s, constant),
  ``appear_s`` and ``vanish_s`` (simulation time) beside their geometry key;
- ``description`` (free text), ``seed`` (noise and dropouts), ``origin``
  (``{lat, lon, alt_m}`` of the local frame's origin for GLOBAL_POSITION_INT),
  ``expect`` (``{outcomes: [...]}``: the outcomes the scenario library accepts);
- ``vehicle``, ``guidance`` and ``sensors`` blocks override the service defaults
  exactly as in the service config.

A fleet file (docs/fleet.md) has a ``rovers:`` list instead of ``start`` and
``path``: ``load_any`` tells the two apart by that key, ``load_fleet`` reads one.
"""

from __future__ import annotations

import math
from pathlib import Path as FsPath
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from smz_rover.config import (
    AutopilotConfig,
    Config,
    ConfigError,
    Finite,
    FleetConfig,
    GuidanceConfig,
    NonNegFloat,
    PathConfig,
    PosFloat,
    SensorsConfig,
    VehicleConfig,
    check_admissible,
    deep_merge,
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
    # The autopilot's limits as its parameters set them (default: the parm file's); the
    # simulator applies them, and the service is configured with the same.
    autopilot: AutopilotConfig = AutopilotConfig()

    def config(self, base: Config | None = None) -> Config:
        """A service config: ``base`` (or the defaults), with this scenario's path, and the
        keys this file sets in its vehicle, guidance, sensors and autopilot blocks on top."""
        data = (base or Config()).model_dump()
        for block in ("vehicle", "guidance", "sensors", "autopilot"):
            data[block] = deep_merge(
                data[block], getattr(self, block).model_dump(exclude_unset=True)
            )
        data["path"] = self.path.model_dump()
        return parse_config(data, f"scenario {self.name}")

    def effective(self, base: Config | None) -> Scenario:
        """This scenario with the blocks of ``config(base)``, so that the simulator
        models the same vehicle and sensors the service is configured for."""
        if base is None:
            return self
        cfg = self.config(base)
        return self.model_copy(
            update={
                "vehicle": cfg.vehicle,
                "guidance": cfg.guidance,
                "sensors": cfg.sensors,
                "autopilot": cfg.autopilot,
            }
        )

    def build_path(self) -> Path:
        return Path(self.path.waypoints, self.path.fillet_radius_m, self.path.closed)


_M = TypeVar("_M", bound=BaseModel)


def _validated(model: type[_M], data: Any, source: str, overrides: dict[str, Any] | None) -> _M:
    """A mapping (with ``overrides`` merged in) as ``model``; mistakes as one line."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: top level must be a mapping")
    if overrides:
        data = deep_merge(data, overrides)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{source}: {format_validation_error(exc)}") from None


def parse_scenario(
    data: Any, source: str = "scenario", overrides: dict[str, Any] | None = None
) -> Scenario:
    sc = _validated(Scenario, data, source, overrides)
    if len(sc.path.waypoints) < 2:
        raise ConfigError(f"{source}: path.waypoints: need at least two waypoints")
    try:
        sc.build_path()
        cfg = sc.config()
        check_admissible(cfg.vehicle.core(), cfg.gains(), cfg.limits())
    except (ValueError, ConfigError) as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return sc


def load_scenario(path: str | FsPath, overrides: dict[str, Any] | None = None) -> Scenario:
    return parse_scenario(read_yaml(path), str(path), overrides)


# -- fleets (docs/fleet.md) ------------------------------------------------------------

RoverId = Annotated[str, Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")]  # as Config.vehicle_id


class RoverTelemetry(_Strict):
    """What a fleet file may set of a rover's telemetry; the runner sets the network."""

    rate_hz: Annotated[float, Field(gt=0.0, le=50.0)] = 10.0
    inject_delay_s: Annotated[float, Field(ge=0.0, le=10.0, allow_inf_nan=False)] = 0.0


class RoverSpec(_Strict):
    """One rover of a fleet: its id, start and path, and what differs from the others."""

    id: RoverId
    start: Start
    path: PathConfig
    seed: int | None = None  # default: the fleet's seed + the rover's index
    vehicle: VehicleConfig = VehicleConfig()
    guidance: GuidanceConfig = GuidanceConfig()
    sensors: SensorsConfig = SensorsConfig()
    telemetry: RoverTelemetry = RoverTelemetry()
    fleet: FleetConfig = FleetConfig()


class FleetScenario(_Strict):
    """Several rovers in one world; every rover's local frame is the world frame."""

    name: Annotated[str, Field(min_length=1)]
    description: str = ""
    world: WorldSpec = WorldSpec()
    timeout_s: PosFloat = 120.0
    seed: int = 0
    origin: Origin = Origin()
    # Blocks shared by every rover; a rover's own blocks win key by key.
    vehicle: VehicleConfig = VehicleConfig()
    guidance: GuidanceConfig = GuidanceConfig()
    sensors: SensorsConfig = SensorsConfig()
    telemetry: RoverTelemetry = RoverTelemetry()
    fleet: FleetConfig = FleetConfig(enabled=True)
    rovers: Annotated[list[RoverSpec], Field(min_length=2)]

    @property
    def ids(self) -> list[str]:
        return [r.id for r in self.rovers]

    def block(self, index: int, name: str) -> dict[str, Any]:
        """The fleet's ``name`` block with rover ``index``'s keys on top (keys set only)."""
        common = getattr(self, name).model_dump(exclude_unset=True)
        if name == "fleet" and "enabled" not in common:
            common["enabled"] = True  # the fleet file's default
        own = getattr(self.rovers[index], name).model_dump(exclude_unset=True)
        return deep_merge(common, own)

    def rover_scenario(self, index: int) -> Scenario:
        """Rover ``index`` as a single-rover scenario: what its simulator runs."""
        return _rover_scenario(self, index, self.name)

    def rover_scenarios(self) -> list[Scenario]:
        return [self.rover_scenario(i) for i in range(len(self.rovers))]

    def rover_extras(self, index: int) -> dict[str, Any]:
        """The ``telemetry`` and ``fleet`` keys of rover ``index``'s service config."""
        return {"telemetry": self.block(index, "telemetry"), "fleet": self.block(index, "fleet")}


def _rover_scenario(fleet: FleetScenario, index: int, source: str) -> Scenario:
    rover = fleet.rovers[index]
    data: dict[str, Any] = {
        "name": f"{fleet.name}.{rover.id}",
        "description": fleet.description,
        "start": rover.start.model_dump(),
        "path": rover.path.model_dump(exclude_unset=True),
        "world": fleet.world.model_dump(exclude_unset=True),
        "timeout_s": fleet.timeout_s,
        "seed": fleet.seed + index if rover.seed is None else rover.seed,
        "origin": fleet.origin.model_dump(),
        "vehicle": fleet.block(index, "vehicle"),
        "guidance": fleet.block(index, "guidance"),
        "sensors": fleet.block(index, "sensors"),
    }
    return parse_scenario(data, f"{source}: rovers[{index}] ({rover.id})")


def parse_fleet(
    data: Any, source: str = "fleet", overrides: dict[str, Any] | None = None
) -> FleetScenario:
    fleet = _validated(FleetScenario, data, source, overrides)
    seen: set[str] = set()
    for i, rover in enumerate(fleet.rovers):
        if rover.id in seen:
            raise ConfigError(f"{source}: rovers[{i}].id = {rover.id!r}: appears twice")
        seen.add(rover.id)
    scenarios = [_rover_scenario(fleet, i, source) for i in range(len(fleet.rovers))]
    configs = [sc.config() for sc in scenarios]
    for i, (rover, cfg) in enumerate(zip(fleet.rovers, configs, strict=True)):
        # One shared clock ticks every simulator at the guidance period (the barrier).
        rate, rate0 = cfg.guidance.rate_hz, configs[0].guidance.rate_hz
        if rate != rate0:
            raise ConfigError(
                f"{source}: rovers[{i}] ({rover.id}): guidance.rate_hz = {rate:g}: every rover "
                f"of a fleet needs the same rate ({fleet.rovers[0].id} has {rate0:g})"
            )
    for where, points in (("start", _starts(fleet)), ("goal", _goals(fleet))):
        for i in range(len(points)):
            for j in range(i):
                gap = math.dist(points[i], points[j])
                need = configs[i].vehicle.footprint_radius_m + configs[j].vehicle.footprint_radius_m
                if gap < need:
                    raise ConfigError(
                        f"{source}: rovers[{i}] ({fleet.rovers[i].id}): its {where} is "
                        f"{gap:.3g} m from {fleet.rovers[j].id}'s, closer than their footprints "
                        f"({need:.3g} m)"
                    )
    return fleet


def _starts(fleet: FleetScenario) -> list[tuple[float, float]]:
    return [(r.start.north, r.start.east) for r in fleet.rovers]


def _goals(fleet: FleetScenario) -> list[tuple[float, float]]:
    out = []
    for r in fleet.rovers:
        # A closed path has no goal; its first waypoint is where it keeps coming back to.
        north, east = r.path.waypoints[0 if r.path.closed else -1]
        out.append((float(north), float(east)))
    return out


def is_fleet_data(data: Any) -> bool:
    return isinstance(data, dict) and "rovers" in data


def load_fleet(path: str | FsPath, overrides: dict[str, Any] | None = None) -> FleetScenario:
    return parse_fleet(read_yaml(path), str(path), overrides)


def load_any(path: str | FsPath) -> Scenario | FleetScenario:
    """A single-rover scenario (SPEC 6) or a fleet file (a ``rovers:`` key)."""
    data = read_yaml(path)
    if is_fleet_data(data):
        return parse_fleet(data, str(path))
    return parse_scenario(data, str(path))
