"""Time one guidance step with 80 range readings (72 lidar sectors + 8 rangefinders)."""

from __future__ import annotations

import argparse
import math
import platform
import time

import numpy as np

from smz_rover.core.design import guidance_params
from smz_rover.core.guidance import initial_state, step
from smz_rover.core.params import Gains, Limits, Vehicle
from smz_rover.core.path import Path
from smz_rover.core.records import Pose


def run(iterations: int = 50_000) -> dict[str, float]:
    params = guidance_params(Vehicle(), Gains(), Limits())
    path = Path([[0, 0], [0, 20], [10, 30], [10, 60]], fillet_radius_m=3.0)
    rng = np.random.default_rng(7)
    bearings = np.concatenate(
        [np.radians(np.arange(72) * 5.0), -np.radians(np.arange(8) * 45.0)]
    ).astype(np.float64)
    # A mix: half the ticks see an obstacle inside 2 r_S (avoidance engaged), half do not.
    far = rng.uniform(3.0, 12.0, 80)
    near = far.copy()
    near[3] = 1.2
    pose = Pose(0.3, 0.4, 0.05)
    state = initial_state(path, pose)
    samples = np.empty(iterations)
    clock = time.perf_counter_ns
    for i in range(iterations):
        d = near if (i // 100) % 2 else far
        t0 = clock()
        new_state, _ = step(params, path, state, pose, bearings, d, 0.05)
        samples[i] = clock() - t0
        # Restart every 100 ticks so that the scene stays stationary.
        state = initial_state(path, pose) if i % 100 == 99 else new_state
    us = samples / 1000.0
    # The safety filter searching (core.safety): a wall 1 m ahead at 1.5 m/s, so the
    # request is refused and the speed grid evaluated every tick.
    wall = far.copy()
    wall[[0, 1, 71]] = (1.0, 1.1, 1.1)
    ahead = Pose(0.3, 0.4, 1.5)
    busy = np.empty(max(iterations // 10, 1))
    state = initial_state(path, ahead)
    for i in range(busy.shape[0]):
        t0 = clock()
        new_state, _ = step(params, path, state, ahead, bearings, wall, 0.05, velocity=(1.5, 0.0))
        busy[i] = clock() - t0
        state = initial_state(path, ahead) if i % 100 == 99 else new_state
    return {
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "mean_us": float(np.mean(us)),
        "iterations": float(iterations),
        "filter_search_median_us": float(np.median(busy)) / 1000.0,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m smz_rover.bench guidance")
    parser.add_argument("--iterations", type=int, default=50_000)
    args = parser.parse_args(argv)
    res = run(args.iterations)
    print(
        f"guidance step, 80 readings, {platform.python_implementation()} "
        f"{platform.python_version()} on {platform.machine()}"
    )
    print(
        f"median {res['median_us']:.1f} us   p99 {res['p99_us']:.1f} us   "
        f"mean {res['mean_us']:.1f} us   ({int(res['iterations'])} steps)"
    )
    print(
        f"with the safety filter searching (wall 1 m ahead): median "
        f"{res['filter_search_median_us']:.1f} us"
    )
    goal = 60.0  # issue 15: with the safety filter
    verdict = "meets" if res["median_us"] <= goal else "MISSES"
    print(f"goal: median <= {goal:.0f} us -> {verdict}")
    return 0 if math.isfinite(res["median_us"]) else 1
