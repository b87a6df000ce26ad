"""The simulator's clearance is measured on every physics step (issue 15, item 4)."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as M

from smz_rover.sim.autopilot import GUIDED, Autopilot
from smz_rover.sim.world import World
from tests.sim.test_autopilot import command, scenario, setpoint


def test_the_window_minimum_is_the_lowest_physics_step() -> None:
    """Driving north at 1.5 m/s past a pillar: each 0.1 s window's minimum is the
    lowest of its 20 physics steps, which the tick sample (the clearance at the window's
    end, what the runner recorded before) misses by centimetres. Broken on purpose
    (``take_min_clearance`` returning the current clearance), the per-window check fails.
    """
    pillar = {"circle": {"center": [5.13, 0.8], "radius": 0.2}}
    ap = Autopilot(
        scenario(world={"obstacles": [pillar]}, vehicle={"footprint_radius_m": 0.1}),
        ekf_origin_delay_s=0.0,  # GUIDED needs the EKF origin (as in tests/sim/test_autopilot)
    )
    world = World(ap.scenario.world.obstacles)
    ap.start()
    assert command(ap, M.MAV_CMD_DO_SET_MODE, 1, GUIDED).result == M.MAV_RESULT_ACCEPTED
    assert command(ap, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    ap.take_min_clearance()
    steps_per_tick = 20
    gap = 0.0
    for tick in range(60):
        ap.handle(setpoint(1.5, 0.0))
        lowest = math.inf
        for _ in range(steps_per_tick):
            ap.step()
            v = ap.vehicle
            lowest = min(lowest, world.clearance(v.north, v.east, ap.now))
        sampled = world.clearance(ap.vehicle.north, ap.vehicle.east, ap.now)
        window = ap.take_min_clearance()
        assert window == lowest, tick
        gap = max(gap, sampled - window)
    assert gap > 0.01  # the tick sample would have reported a higher minimum
