"""A kinematic closed loop: the guidance core driving an ideal unicycle in a scenario's world.

No MAVLink, no clocks: it is how the core is tested and how the design is checked
(issue 2). Range sensors are ideal rays cast at the sensor rate; as in the service,
each scan is stored as world points and re-expressed relative to the current pose at
every guidance tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from smz_rover.core.angles import heading_ned_to_psi, psi_to_heading_ned
from smz_rover.core.guidance import GuidanceState, initial_state, step
from smz_rover.core.params import GuidanceParams
from smz_rover.core.readings import relative, to_world
from smz_rover.core.records import Pose
from smz_rover.sim.world import World
from smz_rover.world.model import Scenario

RING8 = "ring8"
LIDAR72 = "lidar72"


@dataclass
class KinematicResult:
    outcome: str  # reached | collision | timeout
    duration_s: float
    min_clearance_m: float
    max_wheel_ratio: float
    max_intrusion_m: float  # max over avoiding ticks of r_S - |P - C_OA|
    r_s_m: float
    y_max_m: float
    avoid_ticks: int
    ticks: int
    trajectory: list[tuple[float, float, float, float, bool]] = field(default_factory=list)


def ray_bearings(rays: str) -> np.ndarray:
    """Body bearings (CCW, rad) of an ideal sensor ring."""
    count = 8 if rays == RING8 else 72
    return np.arange(count) * (2.0 * math.pi / count)


def run_kinematic(
    scenario: Scenario,
    *,
    rays: str = LIDAR72,
    rate_hz: float = 20.0,
    sensor_rate_hz: float = 10.0,
    sensor_range_m: float | None = None,
    params: GuidanceParams | None = None,
    substeps: int = 4,
    keep_trajectory: bool = False,
) -> KinematicResult:
    cfg = scenario.config()
    vehicle = cfg.vehicle.core()
    report = cfg.design_report()
    if params is None:
        params = GuidanceParams(vehicle, cfg.gains(), cfg.limits(), report.r_s_m)
    world = World(scenario.world.obstacles)
    path = scenario.build_path()
    max_range = sensor_range_m if sensor_range_m is not None else max(cfg.sensors.max_range_m, 0.0)

    x, y = scenario.start.east, scenario.start.north
    psi = heading_ned_to_psi(math.radians(scenario.start.heading_deg))
    state: GuidanceState = initial_state(path, Pose(x, y, psi))
    body = ray_bearings(rays)
    dt = 1.0 / rate_hz
    scan_every = max(1, round(rate_hz / sensor_rate_hz))
    points = np.zeros((0, 2))  # last scan's impacts, planar world frame

    min_clear = world.clearance(y, x, 0.0)
    max_ratio = 0.0
    max_intr = 0.0
    avoid_ticks = 0
    traj: list[tuple[float, float, float, float, bool]] = []
    w_max = vehicle.wheel_speed_max_rad_s
    outcome = "timeout"
    n_ticks = math.ceil(scenario.timeout_s * rate_hz)
    tick = 0
    for tick in range(n_ticks):
        t = tick * dt
        if tick % scan_every == 0:
            heading = psi_to_heading_ned(psi)
            d = world.raycast(y, x, heading - body, max_range, t)  # NED bearings: clockwise
            hit = np.isfinite(d)
            points = to_world(Pose(x, y, psi), body[hit], d[hit])
        pose = Pose(x, y, psi)
        bearings, distances = relative(points, pose)
        state, cmd = step(params, path, state, pose, bearings, distances, dt)
        max_ratio = max(max_ratio, abs(cmd.w_left) / w_max, abs(cmd.w_right) / w_max)
        if cmd.sigma_oa:
            avoid_ticks += 1
            max_intr = max(max_intr, params.r_s_m - cmd.smz_distance)
        if keep_trajectory:
            traj.append((t, y, x, math.degrees(psi_to_heading_ned(psi)), cmd.sigma_oa))
        if cmd.reached:
            outcome = "reached"
            break
        h = dt / substeps
        collided = False
        for sub in range(1, substeps + 1):  # exact unicycle arc under zero-order hold
            if abs(cmd.r) > 1e-9:
                x += cmd.u / cmd.r * (math.sin(psi + cmd.r * h) - math.sin(psi))
                y -= cmd.u / cmd.r * (math.cos(psi + cmd.r * h) - math.cos(psi))
            else:
                x += cmd.u * h * math.cos(psi)
                y += cmd.u * h * math.sin(psi)
            psi += cmd.r * h
            clear = world.clearance(y, x, t + sub * h)  # moving obstacles: at this substep
            min_clear = min(min_clear, clear)
            if clear < vehicle.footprint_radius_m:
                collided = True
                break
        if collided:
            outcome = "collision"
            break
    return KinematicResult(
        outcome=outcome,
        duration_s=(tick + 1) * dt,
        min_clearance_m=min_clear,
        max_wheel_ratio=max_ratio,
        max_intrusion_m=max_intr,
        r_s_m=params.r_s_m,
        y_max_m=report.y_max_m,
        avoid_ticks=avoid_ticks,
        ticks=tick + 1,
        trajectory=traj,
    )
