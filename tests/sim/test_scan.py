"""sim.scan.SectorLayout: the lidar's sector minima through the near discs only, bit
for bit the kernel's (``geometry.sector_min``) over every obstacle."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from smz_rover.sim.scan import SectorLayout
from smz_rover.sim.world import World
from smz_rover.world import geometry
from smz_rover.world.model import Obstacle, load_scenario

BARN = Path(__file__).resolve().parents[1] / "scenario" / "barn" / "barn-234.yaml"


def _layout(sectors: int, increment_deg: float, offset_deg: float = 0.0) -> SectorLayout:
    yaw = np.radians(offset_deg + increment_deg * np.arange(sectors))
    inc = math.radians(increment_deg)
    return SectorLayout(yaw, inc, inc / 2.0)


def _same(layout: SectorLayout, world: World, poses: np.ndarray, max_range: float) -> None:
    geo = world.geometry_at(0.0)
    for north, east, heading in poses:
        want = geometry.sector_min(north, east, heading + layout.yaw, layout.half, max_range, *geo)
        got = layout.sector_min(north, east, heading, max_range, geo)
        assert np.array_equal(got, want), (north, east, heading)


@pytest.mark.parametrize(("sectors", "increment"), [(72, 5.0), (360, 1.0), (54, 5.0)])
def test_barn_scans_are_the_kernels_bit_for_bit(sectors: int, increment: float) -> None:
    """A BARN world (326 cylinders) from poses all over it, headings of any turn (and a
    54-sector scan that covers 270 deg): every sector equal, not close. Broken on
    purpose, each fails: the index windows of ``_indices`` one short at the top (a
    sector whose edge ray crosses a disc is missed), the discs' angular spread halved,
    the ray projections computed from the near discs alone (BLAS rounds by the
    matrix's shape: last bits differ) or the range cut moved inside the range."""
    world = World(load_scenario(BARN).world.obstacles)
    layout = _layout(sectors, increment, offset_deg=-135.0 if sectors == 54 else 0.0)
    assert layout.fast
    rng = np.random.default_rng(7)
    n = 12000 // sectors  # the kernel's 360-sector scan takes 25 ms
    poses = np.stack(
        [rng.uniform(-1.0, 16.0, n), rng.uniform(-5.0, 1.0, n), rng.uniform(-9, 9, n)], axis=1
    )
    _same(layout, world, poses, 6.0)


def test_segments_discs_inside_and_empty() -> None:
    """Walls and polygons go through the kernel with the discs' part beside them; a
    pose inside a disc reads 0 everywhere; an empty world and a world out of range
    read nothing."""
    rng = np.random.default_rng(3)
    layout = _layout(72, 5.0)
    for _ in range(20):
        obstacles = [
            Obstacle(circle={"center": rng.uniform(-4, 4, 2).tolist(), "radius": 0.3})
            for _ in range(6)
        ]
        obstacles.append(Obstacle(wall=[rng.uniform(-5, 5, 2).tolist() for _ in range(3)]))
        obstacles.append(Obstacle(polygon=[[2.0, 2.0], [3.0, 2.0], [2.5, 3.0]]))
        world = World(obstacles)
        poses = np.stack(
            [rng.uniform(-4, 4, 10), rng.uniform(-4, 4, 10), rng.uniform(-4, 4, 10)], 1
        )
        _same(layout, world, poses, 4.0)
    inside = World([Obstacle(circle={"center": [1.0, 1.0], "radius": 0.5})])
    got = layout.sector_min(1.1, 1.0, 0.3, 6.0, inside.geometry_at(0.0))
    assert np.array_equal(got, np.zeros(72))
    far = World([Obstacle(circle={"center": [30.0, 0.0], "radius": 0.5})])
    assert np.isinf(layout.sector_min(0.0, 0.0, 0.0, 6.0, far.geometry_at(0.0))).all()
    assert np.isinf(layout.sector_min(0.0, 0.0, 0.0, 6.0, World([]).geometry_at(0.0))).all()


def test_layouts_the_fast_path_cannot_take_go_through_the_kernel() -> None:
    """7 deg sectors do not tile the ring, 5 deg sectors 8 deg wide overlap, sectors
    listed out of order do not step by the increment: the kernel."""
    world = World([Obstacle(circle={"center": [2.0, 0.5], "radius": 0.3})])
    swapped = np.radians(5.0 * np.arange(72))
    swapped[[1, 40]] = swapped[[40, 1]]
    for layout in (
        _layout(40, 7.0),
        SectorLayout(np.radians(5.0 * np.arange(72)), math.radians(5.0), math.radians(4.0)),
        SectorLayout(swapped, math.radians(5.0), math.radians(2.5)),
    ):
        assert not layout.fast
        _same(layout, world, np.array([[0.0, 0.0, 0.2], [1.0, 1.0, -2.0]]), 6.0)
