"""World.sector_min: the nearest obstacle point inside a sector, as a lidar bridge
reports it (the safety filter's assumption 3, core.safety)."""

from __future__ import annotations

import math

import numpy as np

from smz_rover.sim.world import World
from smz_rover.world.model import Obstacle


def _world(rng: np.random.Generator) -> tuple[World, np.ndarray]:
    """A random world and its boundary sampled every millimetre or so."""
    obstacles, boundary = [], []
    for _ in range(4):
        c, radius = rng.uniform(-4, 4, 2), rng.uniform(0.05, 0.6)
        obstacles.append(Obstacle(circle={"center": c.tolist(), "radius": radius}))
        ang = np.linspace(0.0, 2.0 * math.pi, 4000)
        boundary.append(c + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1))
        a, b = rng.uniform(-5, 5, 2), rng.uniform(-5, 5, 2)
        obstacles.append(Obstacle(wall=[a.tolist(), b.tolist()]))
        boundary.append(a + np.linspace(0.0, 1.0, 15000)[:, None] * (b - a))
    return World(obstacles), np.concatenate(boundary)


def test_sector_min_is_the_nearest_obstacle_point_in_the_sector() -> None:
    """Against the obstacles' boundary sampled about every millimetre: the nearest
    sample inside the wedge, within the sampling. Broken on purpose (the perpendicular
    feet left out of the candidates), a wall crossing a sector with no corner inside
    it reads too far (seen: 0.639 m for 0.613 m) and this fails."""
    rng = np.random.default_rng(11)
    centres = np.radians(np.arange(0.0, 360.0, 45.0))
    half = math.radians(22.5)
    for _ in range(30):
        world, boundary = _world(rng)
        o = rng.uniform(-1, 1, 2)
        got = world.sector_min(o[0], o[1], centres, half, 20.0)
        rel = boundary - o
        rng_m = np.hypot(rel[:, 0], rel[:, 1])
        bearing = np.arctan2(rel[:, 1], rel[:, 0])
        for k, c in enumerate(centres):
            off = (bearing - c + math.pi) % (2.0 * math.pi) - math.pi
            inside = np.abs(off) <= half
            want = float(rng_m[inside].min()) if inside.any() else math.inf
            if math.isinf(want):
                assert math.isinf(got[k])
            else:
                assert abs(got[k] - want) <= 2e-3
