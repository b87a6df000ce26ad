"""The soak's generator: scenario ``index`` of ``seed`` (``generate``), a random path,
vehicle set-up and obstacle field whose passages are all at least ``2 r_S + margin``
wide, checked with the geometry kernel's exact distances (``world.geometry``)."""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import yaml

from smz_rover.world.geometry import Shape, distance, point_distance, self_gap, shape_of
from smz_rover.world.model import Obstacle, Scenario, parse_scenario

Pt = tuple[float, float]


DEFAULT_MARGIN_M = 0.25  # beyond 2 r_S: sensor noise (<= 3 cm), fillets, sampled time

WORLD_2RS = "2rs"

WORLD_DYNAMIC = "dynamic"

PATH_KINDS = ("line", "polyline", "loop")


@dataclass(frozen=True)
class Generated:
    index: int
    scenario: Scenario
    world: str  # WORLD_2RS | WORLD_DYNAMIC
    path_kind: str  # line | polyline | loop
    r_s_m: float
    required_gap_m: float  # 2 r_S + margin: what the world guarantees
    min_gap_m: float  # the narrowest separation actually generated (>= required)
    moving: int
    expected: str  # reached (open paths) | timeout (loops: they never end)

    @property
    def name(self) -> str:
        return self.scenario.name

    def yaml_text(self) -> str:
        return scenario_yaml(self.scenario)


def r_s_of(scenario: Scenario) -> float:
    cfg = scenario.config()
    return cfg.design_report().r_s_m


def scenario_yaml(scenario: Scenario) -> str:
    """The scenario as a file ``load_scenario`` reads back to the same scenario."""
    data = scenario.model_dump(mode="json", exclude_defaults=True)
    return yaml.safe_dump(data, sort_keys=False, width=100)


def _unit(bearing_deg: float) -> Pt:
    b = math.radians(bearing_deg)
    return (math.cos(b), math.sin(b))  # [north, east]: bearings clockwise from north


def _bearing(a: Pt, b: Pt) -> float:
    return math.degrees(math.atan2(b[1] - a[1], b[0] - a[0])) % 360.0


def _r(x: float) -> float:
    return round(x, 3)  # millimetres: short files; all checks use the rounded values


def _path(rng: random.Random, kind: str) -> tuple[list[Pt], float, bool]:
    """Waypoints from the origin, the fillet radius and closed."""
    h = rng.uniform(0.0, 360.0)
    if kind == "line":
        d = _unit(h)
        length = rng.uniform(20.0, 45.0)
        return [(0.0, 0.0), (_r(d[0] * length), _r(d[1] * length))], 1.0, False
    if kind == "polyline":
        pts = [(0.0, 0.0)]
        for _ in range(rng.randint(2, 4)):
            d = _unit(h)
            length = rng.uniform(8.0, 18.0)
            last = pts[-1]
            pts.append((_r(last[0] + d[0] * length), _r(last[1] + d[1] * length)))
            h += rng.choice((-1.0, 1.0)) * rng.uniform(25.0, 100.0)
        return pts, _r(rng.uniform(1.0, 3.0)), False
    n = rng.randint(4, 6)
    radius = rng.uniform(8.0, 15.0)
    turn = rng.choice((-1.0, 1.0))
    a0 = rng.uniform(0.0, 2.0 * math.pi)
    angles = [a0 + turn * 2.0 * math.pi * (i + rng.uniform(-0.2, 0.2)) / n for i in range(n)]
    raw = [(radius * math.cos(a), radius * math.sin(a)) for a in angles]
    ox, oy = raw[0]
    return [(_r(x - ox), _r(y - oy)) for x, y in raw], _r(rng.uniform(1.5, 3.5)), True


def _polyline_length(pts: Sequence[Pt], closed: bool) -> float:
    legs = list(zip(pts, [*pts[1:], pts[0]] if closed else pts[1:], strict=False))
    return sum(math.dist(a, b) for a, b in legs)


def _point_along(pts: Sequence[Pt], closed: bool, s: float) -> tuple[Pt, Pt]:
    """Point at arc length s along the waypoint polyline, and the unit tangent there."""
    legs = list(zip(pts, [*pts[1:], pts[0]] if closed else pts[1:], strict=False))
    for a, b in legs:
        length = math.dist(a, b)
        if s <= length or (a, b) == legs[-1]:
            u = ((b[0] - a[0]) / length, (b[1] - a[1]) / length)
            s = min(s, length)
            return (a[0] + u[0] * s, a[1] + u[1] * s), u
        s -= length
    raise AssertionError("unreachable: a path has at least one leg")


def _static_obstacle(rng: random.Random, p: Pt, required: float) -> dict[str, Any]:
    kind = rng.choices(("circle", "polygon", "wall"), (0.4, 0.35, 0.25))[0]
    if kind == "circle":
        return {"circle": {"center": [_r(p[0]), _r(p[1])], "radius": _r(rng.uniform(0.2, 1.2))}}
    phi = rng.uniform(0.0, 2.0 * math.pi)
    e = (math.cos(phi), math.sin(phi))
    n = (-e[1], e[0])

    def at(a: float, b: float) -> list[float]:
        return [_r(p[0] + a * e[0] + b * n[0]), _r(p[1] + a * e[1] + b * n[1])]

    if kind == "polygon":
        # Vertices in order on an ellipse: a convex polygon, so no passage inside it.
        count = rng.randint(3, 6)
        big = rng.uniform(0.4, 1.8)
        small = rng.uniform(0.3, big)
        t0 = rng.uniform(0.0, 2.0 * math.pi)
        ts = [t0 + 2.0 * math.pi * (i + rng.uniform(-0.3, 0.3)) / count for i in range(count)]
        return {"polygon": [at(big * math.cos(t), small * math.sin(t)) for t in ts]}
    shape = rng.choices(("straight", "L", "U"), (0.5, 0.3, 0.2))[0]
    if shape == "straight":
        half = rng.uniform(0.75, 3.0)
        return {"wall": [at(-half, 0.0), at(half, 0.0)]}
    if shape == "L":
        return {
            "wall": [at(rng.uniform(1.5, 4.0), 0.0), at(0.0, 0.0), at(0.0, rng.uniform(1.5, 4.0))]
        }
    # A U whose mouth is 2 r_S + margin or wider: a trap the rover can drive into and out of.
    half = rng.uniform(required, required + 1.5) / 2.0
    depth = rng.uniform(1.5, 3.5)
    return {"wall": [at(-half, depth), at(-half, 0.0), at(half, 0.0), at(half, depth)]}


def generate(
    seed: int,
    index: int,
    *,
    margin_m: float = DEFAULT_MARGIN_M,
    path_kind: str | None = None,
    dynamic: bool | None = None,
    rate_hz: float | None = None,
    timeout_s: float | None = None,
) -> Generated:
    """Scenario ``index`` of ``seed``: random path, vehicle set-up and obstacle field,
    with every obstacle at least ``2 r_S + margin_m`` from every other one and from the
    start and the goal (so every passage between them is that wide)."""
    rng = random.Random(f"smz-soak/{seed}/{index}")  # str seeds hash the same everywhere
    kind = path_kind or rng.choices(PATH_KINDS, (0.3, 0.4, 0.3))[0]
    is_dynamic = rng.random() < 0.2 if dynamic is None else dynamic
    rate = rate_hz or rng.choice((20.0, 50.0))
    cruise = rng.choice((1.0, 1.5, 2.0))
    sectors, increment = rng.choice(((72, 5.0), (36, 10.0), (24, 15.0)))
    lidar_rate = rng.choice((10.0, 20.0))
    # Three forward rangefinders (0, 45, 315 deg) beside the lidar, at its rate.
    rangefinders = (
        [{"orientation": o, "rate_hz": lidar_rate, "fov_deg": 10.0} for o in (0, 1, 7)]
        if rng.random() < 0.3
        else []
    )
    noise = _r(rng.uniform(0.0, 0.03))
    dropout = rng.choice((0.0, 0.0, 0.02, 0.05, 0.1))
    waypoints, fillet, closed = _path(rng, kind)
    h0 = _bearing(waypoints[0], waypoints[1]) + rng.uniform(-20.0, 20.0)
    base: dict[str, Any] = {
        "name": f"soak-{seed}-{index:04d}",
        "start": {"north": 0.0, "east": 0.0, "heading_deg": _r(h0)},
        "path": {
            "waypoints": [list(p) for p in waypoints],
            "fillet_radius_m": fillet,
            "closed": closed,
        },
        "seed": rng.randrange(2**31),
        "guidance": {"rate_hz": rate, "cruise_speed_m_s": cruise},
        "sensors": {
            "lidar": {"sectors": sectors, "increment_deg": increment, "rate_hz": lidar_rate},
            "rangefinders": rangefinders,
            "noise_std_m": noise,
            "dropout_prob": dropout,
        },
    }
    if rate > 40.0:
        # Rover's 50 Hz loop streams at most 40 Hz (config.check_autopilot): the vehicle
        # of a 50 Hz guidance runs SCHED_LOOP_RATE 100.
        base["autopilot"] = {"loop_rate_hz": 100.0}
    length = _polyline_length(waypoints, closed)
    if timeout_s is None:
        # Open paths: twice the time of the path at cruise speed, for detours; loops
        # (never "reached") one and a half laps.
        timeout_s = (1.5 * length if closed else 2.0 * length) / cruise + 20.0
    base["timeout_s"] = _r(timeout_s)
    r_s = r_s_of(parse_scenario(base, "soak generator"))
    required = 2.0 * r_s + margin_m
    ends: list[Pt] = [waypoints[0]] if closed else [waypoints[0], waypoints[-1]]

    accepted: list[tuple[dict[str, Any], Shape]] = []
    min_gap = math.inf

    def try_add(item: dict[str, Any]) -> bool:
        nonlocal min_gap
        shape = shape_of(Obstacle.model_validate(item))
        gaps = [point_distance(p, shape) for p in ends]
        gaps += [distance(shape, other) for _, other in accepted]
        gaps.append(self_gap(shape))
        if min(gaps) < required:
            return False
        accepted.append((item, shape))
        min_gap = min(min_gap, *gaps)
        return True

    wanted = int(length / rng.uniform(3.5, 8.0))
    attempts = 0
    placed = 0
    while placed < wanted and attempts < 40 * max(wanted, 1):
        attempts += 1
        p, u = _point_along(waypoints, closed, rng.uniform(0.0, length))
        off = max(-3.0, min(3.0, rng.gauss(0.0, 1.2)))
        item = _static_obstacle(rng, (p[0] - u[1] * off, p[1] + u[0] * off), required)
        if rng.random() < 0.1:
            item["vanish_s"] = _r(rng.uniform(5.0, timeout_s))  # only ever widens a passage
        placed += try_add(item)
    moving = 0
    if is_dynamic:
        for _ in range(40):
            if moving >= rng.randint(1, 2):
                break
            # A pillar crossing the path where the rover will be about then.
            s = rng.uniform(min(8.0, length / 2.0), length)
            p, u = _point_along(waypoints, closed, s)
            speed = rng.uniform(0.2, 0.5)
            side = rng.choice((-1.0, 1.0))
            reach = min(speed * s / cruise, 12.0)
            centre = (p[0] - u[1] * side * reach, p[1] + u[0] * side * reach)
            item = {
                "circle": {
                    "center": [_r(centre[0]), _r(centre[1])],
                    "radius": _r(rng.uniform(0.3, 0.6)),
                },
                "velocity": [_r(u[1] * side * speed), _r(-u[0] * side * speed)],
            }
            moving += try_add(item)
    base["world"] = {"obstacles": [item for item, _ in accepted]}
    world = WORLD_DYNAMIC if moving else WORLD_2RS
    base["description"] = (
        f"soak seed {seed} index {index}: {kind} path, {world} world, {len(accepted)} "
        f"obstacles ({moving} moving); obstacles >= 2 r_S + {margin_m:g} m = {required:.3f} m "
        f"apart and from the start and goal (r_S = {r_s:.3f} m)"
    )
    base["expect"] = {"outcomes": ["timeout"] if closed else ["reached"]}
    scenario = parse_scenario(base, f"soak generator ({base['name']})")
    return Generated(
        index=index,
        scenario=scenario,
        world=world,
        path_kind=kind,
        r_s_m=r_s,
        required_gap_m=required,
        min_gap_m=min_gap,
        moving=moving,
        expected="timeout" if closed else "reached",
    )
