"""The whole step, not only the law: any pose, any readings, any SMZ state in, a
setpoint within the wheel limits out (path following, avoidance, guard, braking)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.core.design import guidance_params
from smz_rover.core.guidance import GuidanceState, Pose, step
from smz_rover.core.params import Gains, Limits, Vehicle
from smz_rover.core.path import Path
from smz_rover.core.smz import SmzState

PARAMS = guidance_params(Vehicle(), Gains(), Limits())
PATHS = [
    Path([[0, 0], [0, 30]]),
    Path([[0, 0], [0, 10], [10, 10], [10, 0]], fillet_radius_m=0.5, closed=True),
    Path([[0, 0], [5, 5], [0, 10], [5, 15]], fillet_radius_m=2.0),
]
finite = {"allow_nan": False, "allow_infinity": False}
coord = st.floats(-60.0, 60.0, **finite)
angle = st.floats(-50.0, 50.0, **finite)


@st.composite
def smz_states(draw: st.DrawFn) -> SmzState:
    if not draw(st.booleans()):
        return SmzState()
    engaged = draw(st.booleans())
    return SmzState(
        has_impact=True,
        c_x=draw(coord),
        c_y=draw(coord),
        c_bearing=draw(st.floats(-math.pi, math.pi)),
        engaged=engaged,
        side=draw(st.sampled_from([1, -1])) if engaged else 0,
        phi_u=draw(angle),
        psi_oa_u=draw(angle),
        unconfirmed_s=draw(st.floats(0.0, 2.0)),
    )


@settings(max_examples=1500, deadline=None)
@given(
    path_index=st.integers(0, len(PATHS) - 1),
    x=coord,
    y=coord,
    psi=angle,
    s=st.floats(-10.0, 80.0, **finite),
    smz=smz_states(),
    readings=st.lists(
        st.tuples(st.floats(-10.0, 10.0, **finite), st.floats(0.0, 15.0, **finite)),
        max_size=80,
    ),
    dt=st.sampled_from([0.02, 0.05, 0.1]),
)
def test_step_keeps_the_wheels_within_limits(
    path_index: int,
    x: float,
    y: float,
    psi: float,
    s: float,
    smz: SmzState,
    readings: list[tuple[float, float]],
    dt: float,
) -> None:
    path = PATHS[path_index]
    bearings = np.array([b for b, _ in readings], dtype=float)
    distances = np.array([d for _, d in readings], dtype=float)
    state, cmd = step(
        PARAMS, path, GuidanceState(s=s, smz=smz), Pose(x, y, psi), bearings, distances, dt
    )
    w_max = PARAMS.vehicle.wheel_speed_max_rad_s
    assert abs(cmd.w_left) <= w_max * (1 + 1e-9) and abs(cmd.w_right) <= w_max * (1 + 1e-9)
    assert cmd.u >= 0.0
    for value in (cmd.u, cmd.r, cmd.w_left, cmd.w_right, state.s):
        assert math.isfinite(value)
    if not cmd.certified:  # the safety filter's backup: brake along the current arc
        assert (cmd.u, cmd.r) == (0.0, 0.0)
