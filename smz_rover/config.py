"""Service and scenario configuration: YAML in, validated models out.

Validation uses pydantic (typed fields, ranges, unknown keys refused); every error
is reported as one line naming the key, the value and the rule. The guidance's own
admissibility conditions (10) and (18) (core.admissible) are checked here too.
"""

from __future__ import annotations

import importlib.util
import math
import os
from dataclasses import asdict, replace
from pathlib import Path as FsPath
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PlainSerializer,
    PlainValidator,
    ValidationError,
    model_validator,
)

from smz_rover.core.admissible import violation
from smz_rover.core.autopilot import AutopilotLimits, autopilot_terms
from smz_rover.core.design import (
    GRAVITY_M_S2,
    DesignReport,
    SensingResponse,
    design,
    lag,
    turn_accel_needed,
)
from smz_rover.core.params import Gains, GuidanceParams, Limits, Vehicle
from smz_rover.core.safety import AutopilotResponse
from smz_rover.planner.config import PlannerConfig, check, parse_planner


class ConfigError(ValueError):
    """A user mistake in a config or scenario file; ``str()`` is one line."""


PosFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Port = Annotated[int, Field(ge=1, le=65535)]
SysId = Annotated[int, Field(ge=1, le=255)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _valid_endpoint(text: str) -> str:
    from smz_rover.mavlink.endpoint import parse_endpoint

    parse_endpoint(text)  # ValueError: one line naming the value and the accepted forms
    return text


class VehicleConfig(_Strict):
    wheel_radius_m: PosFloat = 0.1
    half_track_m: PosFloat = 0.25
    wheel_speed_max_rad_s: PosFloat = 10.0 * math.pi
    footprint_radius_m: NonNegFloat = 0.3
    motor_time_constant_s: NonNegFloat = 0.05  # used by the simulator's motor lag

    def core(self) -> Vehicle:
        return Vehicle(
            self.wheel_radius_m,
            self.half_track_m,
            self.wheel_speed_max_rad_s,
            self.footprint_radius_m,
        )


class GuidanceConfig(_Strict):
    rate_hz: Annotated[float, Field(ge=1.0, le=50.0)] = 20.0
    cruise_speed_m_s: PosFloat = 2.0
    k3: PosFloat = 3.5
    k_k: PosFloat = 1.0
    k_delta: PosFloat = 1.0
    theta_a_deg: Annotated[float, Field(gt=0.0, le=90.0)] = 90.0
    k2: PosFloat = 1.0
    safety_margin_m: PosFloat = 0.5
    link_latency_s: NonNegFloat = 0.01
    lag_s: NonNegFloat | None = None
    hysteresis_deg: Annotated[float, Field(ge=0.0, le=30.0)] = 3.0
    brake_decel_m_s2: PosFloat = 1.0
    goal_tolerance_m: PosFloat = 0.3
    y_max_source: Literal["closed_loop", "paper"] = "closed_loop"
    # r_S budgets the sensors' sector width and the wheels' lag (issue 15); false keeps
    # the paper's r_S = Y_max + B_S + u_d T_lag (the clearance still rests on the
    # safety filter, but the SMZ's intrusion bound then ignores those two terms).
    r_s_sensing_terms: bool = True
    impact_expiry_s: PosFloat = 1.0


class LidarConfig(_Strict):
    enabled: bool = True
    component_id: SysId = 158
    # Over 72 (OBSTACLE_DISTANCE's array), a scan comes as several messages of 72 sectors,
    # each with its own angle_offset (merged by the service, sent so by the simulator).
    sectors: Annotated[int, Field(ge=1, le=720)] = 72
    increment_deg: Annotated[float, Field(gt=0.0, le=360.0)] = 5.0
    angle_offset_deg: Finite = 0.0
    min_range_m: NonNegFloat = 0.05
    max_range_m: PosFloat = 12.0
    rate_hz: Annotated[float, Field(gt=0.0, le=100.0)] = 10.0
    # A second MAVLink endpoint, for range messages only, where the bridge talks to the
    # service directly (wiring (c) of docs/service.md); null = through the autopilot link.
    endpoint: Annotated[str, AfterValidator(_valid_endpoint)] | None = None
    # How to read OBSTACLE_DISTANCE: body-relative (as ArduPilot's AP_Proximity_MAV does,
    # whatever the frame field says; bridges written for ArduPilot leave it 0), always
    # north-aligned, or as the frame field says ("auto": 12 body, anything else north).
    frame: Literal["auto", "body", "north"] = "body"


class RangefinderConfig(_Strict):
    orientation: Annotated[int, Field(ge=0, le=7)]
    min_range_m: NonNegFloat = 0.2
    max_range_m: PosFloat = 7.0
    fov_deg: Annotated[float, Field(ge=0.0, le=90.0)] = 0.0
    rate_hz: Annotated[float, Field(gt=0.0, le=100.0)] = 10.0


class SensorsConfig(_Strict):
    lidar: LidarConfig = LidarConfig()
    rangefinders: list[RangefinderConfig] = []
    rangefinder_component_id: SysId = 1  # DISTANCE_SENSOR comes from the autopilot
    # The simulator adds this range noise; the safety filter takes 3 sigma off readings.
    noise_std_m: NonNegFloat = 0.0
    dropout_prob: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0  # simulator only

    @property
    def period_s(self) -> float:
        """The slowest sensor period, the sensing part of T_lag."""
        rates = [r.rate_hz for r in self.rangefinders]
        if self.lidar.enabled:
            rates.append(self.lidar.rate_hz)
        return 1.0 / min(rates) if rates else 0.0

    @property
    def max_range_m(self) -> float:
        ranges = [r.max_range_m for r in self.rangefinders]
        if self.lidar.enabled:
            ranges.append(self.lidar.max_range_m)
        return max(ranges) if ranges else 0.0

    def blind_ahead(self, range_needed_m: float) -> list[float]:
        """Directions ahead (clockwise degrees: 0, 45, 315) that no sensor reaching
        ``range_needed_m`` looks at. The SMZ needs 2 r_S of sight where it is going;
        a long sensor pointing backwards does not count."""
        looks: list[tuple[float, float]] = []  # (centre, half width), clockwise degrees
        lidar = self.lidar
        if lidar.enabled and lidar.max_range_m >= range_needed_m:
            looks += [
                (lidar.angle_offset_deg + i * lidar.increment_deg, lidar.increment_deg / 2)
                for i in range(lidar.sectors)
            ]
        looks += [
            (45.0 * rf.orientation, max(rf.fov_deg / 2, 2.5))
            for rf in self.rangefinders
            if rf.max_range_m >= range_needed_m
        ]

        def seen(direction: float) -> bool:
            return any(
                abs((direction - centre + 180.0) % 360.0 - 180.0) <= half + 1e-9
                for centre, half in looks
            )

        return [d for d in (0.0, 45.0, 315.0) if not seen(d)]

    @model_validator(mode="after")
    def _ranges(self) -> SensorsConfig:
        lidar = self.lidar
        if lidar.sectors > 72 and lidar.sectors * lidar.increment_deg > 360.0 + 1e-9:
            raise ValueError(
                f"sensors.lidar.sectors = {lidar.sectors}: over 72 sectors (several "
                f"messages a scan) the scan must span at most 360 deg, not "
                f"{lidar.sectors} x {lidar.increment_deg:g} deg"
            )
        if self.lidar.min_range_m >= self.lidar.max_range_m:
            raise ValueError(
                f"sensors.lidar.min_range_m = {self.lidar.min_range_m}: "
                f"must be < max_range_m = {self.lidar.max_range_m}"
            )
        for i, rf in enumerate(self.rangefinders):
            if rf.min_range_m >= rf.max_range_m:
                raise ValueError(
                    f"sensors.rangefinders[{i}].min_range_m = {rf.min_range_m}: "
                    f"must be < max_range_m = {rf.max_range_m}"
                )
        return self


class PathConfig(_Strict):
    waypoints: list[tuple[Finite, Finite]] = Field(default_factory=list)
    fillet_radius_m: PosFloat = 1.0
    closed: bool = False
    # "local": [north, east] metres; "global": [lat, lon] degrees, converted with the
    # autopilot's GPS_GLOBAL_ORIGIN; "mission": download the autopilot's mission.
    source: Literal["local", "global", "mission"] = "local"


def _valid_path(text: str) -> str:
    # The file system's own limits, checked here so that they are a one-line config
    # error and not an exception when the service first opens the path.
    if not text.strip():
        raise ValueError("must be a path, not blank")
    if "\0" in text:
        raise ValueError("must not contain a NUL character")
    return text


FsPathText = Annotated[str, AfterValidator(_valid_path)]


def _valid_host_port(text: str) -> str:
    """HOST:PORT, or a bare PORT (":PORT") bound to loopback."""
    if text.lstrip(":").isdigit():
        text = "127.0.0.1:" + text.lstrip(":")
    host, sep, port = text.rpartition(":")
    if not sep or not host.strip("[]") or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError("expected HOST:PORT, e.g. 127.0.0.1:8765 (port 0: any free port)")
    return text


class MavlinkConfig(_Strict):
    endpoint: Annotated[str, AfterValidator(_valid_endpoint)] = "udpin:127.0.0.1:14550"
    system_id: SysId = 1  # our own system id (a companion shares the vehicle's)
    component_id: SysId = 191
    autopilot_system_id: SysId = 1
    autopilot_component_id: SysId = 1
    # MAVLink 2 signing (mavlink/signing.py): 32 raw bytes or 64 hex digits. With a key
    # everything we send is signed; require_signing also drops every incoming frame
    # that is not signed with it.
    signing_key_file: FsPathText | None = None
    # Or a passphrase (a text file), turned into the key as MAVProxy's `signing setup`
    # does: SHA-256 of the text.
    signing_passphrase_file: FsPathText | None = None
    require_signing: bool = False

    @model_validator(mode="after")
    def _signing(self) -> MavlinkConfig:
        if self.signing_key_file is not None and self.signing_passphrase_file is not None:
            raise ValueError(
                f"mavlink.signing_passphrase_file = {self.signing_passphrase_file!r}: give "
                "either it or mavlink.signing_key_file, not both"
            )
        if (
            self.require_signing
            and self.signing_key_file is None
            and self.signing_passphrase_file is None
        ):
            raise ValueError(
                "mavlink.require_signing = True: needs mavlink.signing_key_file (the key) "
                "or mavlink.signing_passphrase_file"
            )
        return self


class AutopilotConfig(_Strict):
    """The autopilot's own limits, as its parameters set them (defaults: the values
    ``sitl/ardupilot/smz-rover.parm`` loads; ArduPilot's own are in brackets). The design
    uses them (``core.design.autopilot_terms``): a turn rate above ATC_STR_RAT_MAX is
    not executed, and ATC_STR_ACC_MAX makes reaching a turn rate take time."""

    turn_rate_max_deg_s: NonNegFloat = 720.0  # ATC_STR_RAT_MAX [120], 0 = no limit
    turn_accel_max_deg_s2: NonNegFloat = 0.0  # ATC_STR_ACC_MAX [120], 0 = no limit
    accel_max_m_s2: NonNegFloat = 0.0  # ATC_ACCEL_MAX [1], 0 = no limit
    decel_max_m_s2: NonNegFloat = 0.0  # ATC_DECEL_MAX [0 = ATC_ACCEL_MAX]
    speed_max_m_s: PosFloat = 2.0  # WP_SPEED [2]: GUIDED speeds are clamped to it
    # ATC_TURN_MAX_G [0.6]: turn rate <= this x g / max(|speed|, 1 m/s)
    turn_max_g: Annotated[float, Field(ge=0.1, le=10.0)] = 1.3
    loop_rate_hz: Annotated[float, Field(ge=10.0, le=400.0)] = 50.0  # SCHED_LOOP_RATE [50]

    @property
    def stream_rate_max_hz(self) -> float:
        """The fastest rate SET_MESSAGE_INTERVAL accepts: 0.8 x SCHED_LOOP_RATE."""
        return 0.8 * self.loop_rate_hz

    def limits(self) -> AutopilotLimits:
        return AutopilotLimits(
            math.radians(self.turn_rate_max_deg_s),
            math.radians(self.turn_accel_max_deg_s2),
        )

    def parameters(self) -> dict[str, float]:
        """The same limits as ArduPilot parameter names and units."""
        return {
            "ATC_STR_RAT_MAX": self.turn_rate_max_deg_s,
            "ATC_STR_ACC_MAX": self.turn_accel_max_deg_s2,
            "ATC_ACCEL_MAX": self.accel_max_m_s2,
            "ATC_DECEL_MAX": self.decel_max_m_s2,
            "WP_SPEED": self.speed_max_m_s,
            "ATC_TURN_MAX_G": self.turn_max_g,
            "SCHED_LOOP_RATE": self.loop_rate_hz,
        }


class ServiceConfig(_Strict):
    engage: Literal["wait", "auto"] = "wait"  # wait for the operator's GUIDED, or set it
    on_end: Literal["hold", "wait"] = "hold"
    failsafe_hold: bool = False
    # Arm the vehicle at start-up. For simulation and the scenario runner: on a real
    # rover arming is the operator's decision.
    arm_at_start: bool = False
    pose_timeout_s: PosFloat = 0.3
    range_timeout_s: PosFloat = 0.5
    link_timeout_s: PosFloat = 2.0
    # `smz-rover run` writes status.json here and nowhere else (docs/service.md).
    state_dir: FsPathText = "/var/lib/smz-rover"
    state_interval_s: Annotated[float, Field(ge=1.0, le=3600.0)] = 30.0


MemberId = Annotated[str, Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")]


class TlsConfig(_Strict):
    """Mutual TLS for every zenoh link (docs/fleet.md, "Fleet security")."""

    ca: FsPathText  # the fleet CA's certificate (PEM)
    cert: FsPathText  # this member's certificate, common name = vehicle_id
    key: FsPathText  # its private key: no permission for other users


class AccessControlConfig(_Strict):
    """The fleet's members, by certificate common name: zenoh access control from them
    (smz_rover/telemetry/acl.py)."""

    rovers: list[MemberId] = Field(min_length=1)
    dashboards: list[MemberId] = []
    routers: list[MemberId] = []

    @model_validator(mode="after")
    def _distinct(self) -> AccessControlConfig:
        seen: set[str] = set()
        for name in [*self.rovers, *self.dashboards, *self.routers]:
            if name in seen:
                raise ValueError(f"telemetry.access_control: {name!r} is listed twice")
            seen.add(name)
        return self


class TelemetryConfig(_Strict):
    enabled: bool = False
    rate_hz: Annotated[float, Field(gt=0.0, le=50.0)] = 10.0
    mode: Literal["peer", "client"] = "peer"
    connect: list[str] = []
    listen: list[str] = []
    scouting: bool = False
    config_file: str | None = None
    queue_size: Annotated[int, Field(ge=1, le=10000)] = 64
    # Fault injection (fleet tests): hold each state sample this long, in service
    # time, before publishing it. Never set on a rover.
    inject_delay_s: Annotated[float, Field(ge=0.0, le=10.0, allow_inf_nan=False)] = 0.0
    tls: TlsConfig | None = None
    access_control: AccessControlConfig | None = None
    # A Foxglove WebSocket server (foxglove-sdk) with the same channels as the MCAP
    # recording, live: "HOST:PORT", off by default (docs/records.md).
    foxglove: Annotated[str, AfterValidator(_valid_host_port)] | None = None

    @model_validator(mode="after")
    def _security(self) -> TelemetryConfig:
        if self.access_control is not None and self.tls is None:
            raise ValueError(
                "telemetry.access_control: needs telemetry.tls (its subjects are "
                "certificate common names)"
            )
        ac = self.access_control
        if ac is not None and self.mode == "client" and not ac.routers:
            raise ValueError(
                "telemetry.access_control.routers = []: a client's router must be named "
                "(its certificate's common name), or this session denies all it sends"
            )
        if self.tls is not None:
            for which in ("connect", "listen"):
                for ep in getattr(self, which):
                    if ep.split("/", 1)[0] not in ("tcp", "tls"):
                        raise ValueError(
                            f"telemetry.{which} = {ep!r}: with telemetry.tls every endpoint "
                            "is TLS (write tcp/HOST:PORT or tls/HOST:PORT)"
                        )
        return self


class RecordConfig(_Strict):
    """Logs of a run (docs/records.md): relative paths are inside service.state_dir."""

    tlog: FsPathText | None = None  # every MAVLink frame sent and received
    mcap: FsPathText | None = None  # the telemetry in Foxglove's schemas (foxglove-sdk)
    max_bytes: Annotated[int, Field(ge=64 * 1024, le=1 << 40)] = 64 * 1024 * 1024
    keep: Annotated[int, Field(ge=1, le=1000)] = 10  # rotated files kept per log


class FleetConfig(_Strict):
    """Other rovers' telemetry states as SMZ obstacles (docs/fleet.md)."""

    enabled: bool = False
    range_m: PosFloat = 10.0  # other rovers farther than this (edge to edge) are ignored
    max_age_s: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 1.0


def _planner(data: Any) -> PlannerConfig:
    # PlannerConfigError is a ValueError naming planner.FIELD and its value: pydantic
    # reports it as the one line it is (format_validation_error).
    return data if isinstance(data, PlannerConfig) else parse_planner(data)


def _planner_dump(value: Any) -> dict[str, Any]:
    return dict(value) if isinstance(value, dict) else asdict(value)


PlannerBlock = Annotated[
    PlannerConfig, PlainValidator(_planner), PlainSerializer(_planner_dump, return_type=dict)
]


class Config(_Strict):
    vehicle_id: Annotated[str, Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")] = "rover1"
    vehicle: VehicleConfig = VehicleConfig()
    guidance: GuidanceConfig = GuidanceConfig()
    sensors: SensorsConfig = SensorsConfig()
    path: PathConfig = PathConfig()
    mavlink: MavlinkConfig = MavlinkConfig()
    service: ServiceConfig = ServiceConfig()
    telemetry: TelemetryConfig = TelemetryConfig()
    fleet: FleetConfig = FleetConfig()
    record: RecordConfig = RecordConfig()
    autopilot: AutopilotConfig = AutopilotConfig()
    planner: PlannerBlock = PlannerConfig()

    @model_validator(mode="after")
    def _range_endpoint(self) -> Config:
        ep = self.sensors.lidar.endpoint
        if ep is not None and ep.strip() == self.mavlink.endpoint.strip():
            raise ValueError(
                f"sensors.lidar.endpoint = {ep!r}: must differ from mavlink.endpoint (it is "
                "a second link, for the range messages only)"
            )
        return self

    @model_validator(mode="after")
    def _fleet_needs_telemetry(self) -> Config:
        if self.fleet.enabled and not self.telemetry.enabled:
            raise ValueError(
                "fleet.enabled = True: needs telemetry.enabled = true "
                "(the other rovers' states come over the telemetry's zenoh session)"
            )
        ac = self.telemetry.access_control
        if ac is not None and self.vehicle_id not in ac.rovers:
            raise ValueError(
                f"vehicle_id = {self.vehicle_id!r}: not among "
                f"telemetry.access_control.rovers {ac.rovers}"
            )
        return self

    @model_validator(mode="after")
    def _records_inside_state_dir(self) -> Config:
        for name in ("tlog", "mcap"):
            text = getattr(self.record, name)
            if text is not None and record_path(self, text) is None:
                raise ValueError(
                    f"record.{name} = {text!r}: must be inside service.state_dir = "
                    f"{self.service.state_dir!r} (the only place the systemd unit lets "
                    "the service write)"
                )
        needs_sdk = [
            f"{key} = {value!r}"
            for key, value in (
                ("record.mcap", self.record.mcap),
                ("telemetry.foxglove", self.telemetry.foxglove),
            )
            if value is not None
        ]
        if needs_sdk and not foxglove_available():
            raise ValueError(
                f"{needs_sdk[0]}: needs the foxglove-sdk package, which is not installed "
                "(pip install 'smz-rover[record]')"
            )
        return self

    @property
    def lag_s(self) -> float:
        """T_lag = sensor period + control period + link latency (SPEC 4.5)."""
        g = self.guidance
        if g.lag_s is not None:
            return g.lag_s
        return lag(self.sensors.period_s, 1.0 / g.rate_hz, g.link_latency_s)

    def gains(self) -> Gains:
        g = self.guidance
        return Gains(
            k3=g.k3,
            k_k=g.k_k,
            k_delta=g.k_delta,
            theta_a=math.radians(g.theta_a_deg),
            k2=g.k2,
            hysteresis_rad=math.radians(g.hysteresis_deg),
            impact_expiry_s=g.impact_expiry_s,
        )

    def limits(self) -> Limits:
        g = self.guidance
        return Limits(
            cruise_speed_m_s=g.cruise_speed_m_s,
            safety_margin_m=g.safety_margin_m,
            lag_s=self.lag_s,
            brake_decel_m_s2=g.brake_decel_m_s2,
            goal_tolerance_m=g.goal_tolerance_m,
            autopilot=self.autopilot.limits(),
        )

    def autopilot_response(self) -> AutopilotResponse:
        """The autopilot response the safety filter predicts through (core.safety): the
        braking limit ATC_DECEL_MAX (0: ATC_ACCEL_MAX) of the ``autopilot`` block, and
        the vehicle's motor time constant. With no limit set (0) the filter keeps
        ArduPilot's default 1 m/s/s: the autopilot then brakes at least that hard."""
        ap = self.autopilot
        decel = ap.decel_max_m_s2 or ap.accel_max_m_s2
        return AutopilotResponse(
            decel_max_m_s2=decel if decel > 0.0 else AutopilotResponse().decel_max_m_s2,
            motor_time_constant_s=self.vehicle.motor_time_constant_s,
        )

    def sensing_response(self) -> SensingResponse:
        """The design inputs of the sensors and the autopilot's response (core.design)."""
        halves = [math.radians(rf.fov_deg) / 2.0 for rf in self.sensors.rangefinders]
        if self.sensors.lidar.enabled:
            halves.append(math.radians(self.sensors.lidar.increment_deg) / 2.0)
        return SensingResponse(
            sector_half_width_rad=max(halves, default=0.0),
            motor_time_constant_s=self.vehicle.motor_time_constant_s,
            decel_m_s2=self.autopilot_response().decel_max_m_s2,
            period_s=1.0 / self.guidance.rate_hz,
            in_r_s=self.guidance.r_s_sensing_terms,
        )

    def design_report(self) -> DesignReport:
        """r_S and the terms behind it for this config (``smz-rover design``)."""
        return design(
            self.vehicle.core(),
            self.gains(),
            self.limits(),
            self.guidance.y_max_source,
            self.sensing_response(),
        )

    def design_report_with_terms(self) -> DesignReport:
        """The report with the sector and response terms in r_S, whatever the config."""
        sensing = replace(self.sensing_response(), in_r_s=True)
        return design(
            self.vehicle.core(), self.gains(), self.limits(), self.guidance.y_max_source, sensing
        )

    def guidance_params(self, r_s_m: float) -> GuidanceParams:
        return GuidanceParams(
            self.vehicle.core(),
            self.gains(),
            self.limits(),
            r_s_m,
            self.autopilot_response(),
            # Off every reading: 3 sigma of noise, and a centimetre, the resolution of
            # OBSTACLE_DISTANCE and DISTANCE_SENSOR (a reading may be rounded up by it).
            3.0 * self.sensors.noise_std_m + RANGE_RESOLUTION_M,
        )


RANGE_RESOLUTION_M = 0.01  # MAVLink range messages carry whole centimetres


def record_path(cfg: Config, text: str) -> str | None:
    """A record path made absolute (relative ones are in service.state_dir), or None
    when it points outside the state directory."""
    state_dir = os.path.abspath(cfg.service.state_dir)
    path = os.path.normpath(os.path.join(state_dir, text))
    return path if path.startswith(state_dir.rstrip(os.sep) + os.sep) else None


def foxglove_available() -> bool:
    """foxglove-sdk (the ``record`` extra) importable: MCAP and the live server need it."""
    try:
        import foxglove  # noqa: F401
    except ImportError:
        return False
    return True


def check_admissible(vehicle: Vehicle, gains: Gains, limits: Limits) -> None:
    """Conditions (10) and (18) (core.admissible) as a one-line ConfigError."""
    bad = violation(vehicle, gains.k3, gains.k_k, gains.k2, limits.cruise_speed_m_s)
    if bad is not None:
        raise ConfigError(f"{bad.owner}.{bad.parameter} = {bad.value:g}: {bad.rule}")


def format_validation_error(err: ValidationError) -> str:
    """First error of a pydantic ValidationError as 'key = value: rule'."""
    e = err.errors()[0]
    # A key is user text: one with a newline (or other control characters) is shown
    # quoted, so the error stays one line.
    loc = ".".join(
        f"[{p}]" if isinstance(p, int) else (str(p) if str(p).isprintable() else repr(p))
        for p in e["loc"]
    )
    loc = loc.replace(".[", "[")
    msg = e["msg"].removeprefix("Value error, ").replace("\n", "\\n")
    if e["type"] == "missing":
        return f"{loc}: required key is missing"
    if e["type"] == "extra_forbidden":
        return f"{loc}: unknown key"
    value = e.get("input")
    if loc and not msg.startswith(loc):
        return f"{loc} = {_short(value)}: {msg}"
    return msg


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# libyaml's safe loader where PyYAML has it (a BARN world parses in 10 ms, not 330).
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def read_yaml(path: str | FsPath) -> Any:
    """Parse a YAML file; unreadable or malformed files become one-line ConfigErrors."""
    try:
        text = FsPath(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text") from None
    try:
        return yaml.load(text, Loader=_SAFE_LOADER)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ConfigError(f"{path}:{where}: {problem}") from None
    except RecursionError:
        raise ConfigError(f"{path}: YAML nested too deeply") from None


def parse_config(data: Any, source: str = "config") -> Config:
    """Validate a parsed document as a service config (None = all defaults)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: top level must be a mapping, got {type(data).__name__}")
    try:
        cfg = Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{source}: {format_validation_error(exc)}") from None
    try:
        check_admissible(cfg.vehicle.core(), cfg.gains(), cfg.limits())
        check_autopilot(cfg)
        check_planner(cfg)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return cfg


def check_autopilot(cfg: Config) -> None:
    """What the autopilot would not execute, as one-line ConfigErrors (after (10)/(18))."""
    ap = cfg.autopilot
    if cfg.guidance.cruise_speed_m_s > ap.speed_max_m_s:
        raise ConfigError(
            f"guidance.cruise_speed_m_s = {cfg.guidance.cruise_speed_m_s:g}: the autopilot "
            f"clamps GUIDED speeds to autopilot.speed_max_m_s (WP_SPEED) = {ap.speed_max_m_s:g}"
        )
    vehicle = cfg.vehicle.core()
    cap = autopilot_terms(vehicle, ap.limits()).turn_rate_cap_rad_s
    needed_g = turn_accel_needed(vehicle, cap, ap.speed_max_m_s) / GRAVITY_M_S2
    if ap.turn_max_g < needed_g:
        raise ConfigError(
            f"autopilot.turn_max_g = {ap.turn_max_g:g}: ATC_TURN_MAX_G would cut turn rates "
            f"the law commands (turn rate <= g x ATC_TURN_MAX_G / max(speed, 1 m/s)); "
            f"set it to at least {math.ceil(needed_g * 100) / 100:g} on the vehicle and here"
        )
    if cfg.guidance.rate_hz > ap.stream_rate_max_hz:
        # The ticks are phase-locked to the pose and T_lag counts one tick period of
        # pose age: a pose slower than the ticks would break the lag the design uses.
        raise ConfigError(
            f"guidance.rate_hz = {cfg.guidance.rate_hz:g}: above what the autopilot streams, "
            f"0.8 x autopilot.loop_rate_hz (SCHED_LOOP_RATE) = {ap.stream_rate_max_hz:g} Hz; "
            f"lower it, or raise SCHED_LOOP_RATE and autopilot.loop_rate_hz to at least "
            f"{cfg.guidance.rate_hz / 0.8:g}"
        )


def check_planner(cfg: Config) -> None:
    """The planner block against the rest of the config (only when it is on: off,
    nothing of it is used)."""
    pc = cfg.planner
    if not pc.enabled:
        return
    if importlib.util.find_spec("scipy") is None:
        raise ConfigError(
            "planner.enabled = true: the planner needs scipy (pip install 'smz-rover[planner]')"
        )
    v = cfg.vehicle
    block = v.footprint_radius_m + pc.clearance_margin_m
    errors = check(pc, v.wheel_radius_m * v.wheel_speed_max_rad_s, cfg.guidance.rate_hz, block)
    if errors:
        raise ConfigError(errors[0])


EXTENDS = "extends"  # a config file's top-level key naming the file it builds on


def deep_merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``extra`` on top: mappings merged key by key, anything else (a
    list, a number, null) replaced."""
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def read_config_file(path: str | FsPath) -> dict[str, Any]:
    """A config file's document with its ``extends`` chain resolved: the named file
    (relative to the one naming it; it may extend another), this file's blocks deep-merged
    on top. A missing file, a cycle or a document that is not a mapping is a one-line
    ConfigError naming ``extends`` and its value."""
    return _read_extending(FsPath(path), ())


def _read_extending(path: FsPath, chain: tuple[FsPath, ...]) -> dict[str, Any]:
    data = read_yaml(path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    if EXTENDS not in data:
        return data
    data = dict(data)
    name = data.pop(EXTENDS)
    where = f"{path}: {EXTENDS} = {_short(name)}"
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(f"{where}: expected a file name (relative to this file)")
    base = path.parent / name
    seen = (*chain, path.resolve())
    if base.resolve() in seen:
        cycle = " -> ".join(str(p) for p in (*seen, base.resolve()))
        raise ConfigError(f"{where}: a cycle of extends ({cycle})")
    if not base.is_file():
        raise ConfigError(f"{where}: no such file ({base})")
    try:
        base_data = _read_extending(base, seen)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return deep_merge(base_data, data)


def load_config(path: str | FsPath | None = None) -> Config:
    """Load a service config file, its ``extends`` chain resolved (or the defaults with
    ``None``)."""
    if path is None:
        return parse_config({}, "defaults")
    return parse_config(read_config_file(path), str(path))
