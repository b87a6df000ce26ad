"""GUAC: from random poses up to 50 m away the robot converges to the path, then tracks it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from smz_rover.core.angles import wrap
from smz_rover.core.design import guidance_params
from smz_rover.core.guidance import Pose, initial_state, step
from smz_rover.core.params import Gains, Limits, Vehicle
from smz_rover.core.path import Path

NO_READINGS = np.zeros(0)
RATE_HZ = 20.0

PATHS = {
    # A long straight line (due east), a circle of radius 10 m, and a closed waypoint
    # path with sharp corners (small fillets: curvature 2 1/m).
    "line": Path([[0, -200], [0, 2000]]),
    "circle": Path(
        [[10 * math.sin(a), 10 * math.cos(a)] for a in np.linspace(0, 2 * math.pi, 73)[:-1]],
        fillet_radius_m=5.0,
        closed=True,
    ),
    "corners": Path(
        [[0, 0], [0, 20], [15, 20], [5, 10], [15, 0]], fillet_radius_m=0.5, closed=True
    ),
}


def _run(path: Path, pose: Pose, seconds: float) -> tuple[list[float], list[float]]:
    params = guidance_params(Vehicle(), Gains(), Limits())
    state = initial_state(path, pose)
    x, y, psi = pose.x, pose.y, pose.psi
    dt = 1.0 / RATE_HZ
    y1s, errs = [], []
    for _ in range(int(seconds * RATE_HZ)):
        state, cmd = step(params, path, state, Pose(x, y, psi), NO_READINGS, NO_READINGS, dt)
        y1s.append(cmd.y1)
        errs.append(abs(wrap(cmd.theta - cmd.delta)))
        x += cmd.u * dt * math.cos(psi)
        y += cmd.u * dt * math.sin(psi)
        psi += cmd.r * dt
    return y1s, errs


@pytest.mark.parametrize("name", sorted(PATHS))
def test_converges_from_random_poses(name: str) -> None:
    path = PATHS[name]
    rng = np.random.default_rng(1234 + len(name))
    n = 70  # x 3 paths = 210 initial poses
    settle_s, track_s = 60.0, 20.0
    worst_track = 0.0
    for _ in range(n):
        # A random point up to 50 m from a random path point, any heading.
        p = path.point(rng.uniform(0, min(path.length, 300.0)))
        r, a = 50.0 * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
        pose = Pose(p.x + r * math.cos(a), p.y + r * math.sin(a), rng.uniform(-math.pi, math.pi))
        y1s, errs = _run(path, pose, settle_s + track_s)
        settled = int(settle_s * RATE_HZ)
        track = max(abs(v) for v in y1s[settled:])
        # Converged, then tracking: tight on smooth paths, bounded at the sharp corners.
        assert track < (0.3 if name == "corners" else 0.05), f"{name} from {pose}: |y1| {track}"
        assert float(np.mean(errs[settled:])) < 0.05
        worst_track = max(worst_track, track)
    print(f"{name}: worst |y1| while tracking {worst_track:.4f} m")


def test_beside_the_end_is_reached_not_a_stall() -> None:
    """Level with the last waypoint but off to its side (after avoiding something at
    the goal, say): the end-of-path brake must not hold the rover still for ever."""
    path = Path([[0, 0], [0, 10]])
    params = guidance_params(Vehicle(), Gains(), Limits())
    x, y, psi = 9.8, 0.6, 0.0
    state = initial_state(path, Pose(x, y, psi))
    dt = 1.0 / RATE_HZ
    for _ in range(400):
        state, cmd = step(params, path, state, Pose(x, y, psi), NO_READINGS, NO_READINGS, dt)
        if cmd.reached:
            break
        x += cmd.u * dt * math.cos(psi)
        y += cmd.u * dt * math.sin(psi)
        psi += cmd.r * dt
    assert cmd.reached and cmd.u == 0.0 and cmd.r == 0.0
    assert math.hypot(x - 10.0, y) < 1.0
