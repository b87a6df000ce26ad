"""Other rovers as SMZ obstacles (core.fleet) and the rule of the road in the SMZ.

The closed-loop tests drive ideal unicycles with the pure guidance step, each
seeing the others only through their states, published at 10 Hz and consumed with
their age (as the service does over zenoh): no MAVLink, no simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.config import parse_config
from smz_rover.core.design import design
from smz_rover.core.fleet import (
    ARC_SPACING_M,
    FleetParams,
    Neighbour,
    follow_gap,
    follow_speed,
    neighbour_impacts,
    predicted_centre,
)
from smz_rover.core.guidance import GuidanceState, Pose, initial_state, step
from smz_rover.core.params import GuidanceParams
from smz_rover.core.path import Path
from smz_rover.core.readings import relative

coord = st.floats(-50.0, 50.0)
speed = st.floats(-3.0, 3.0)
footprint = st.floats(0.0, 1.0)


@st.composite
def neighbours(draw: st.DrawFn) -> Neighbour:
    return Neighbour(
        "other",
        draw(coord),
        draw(coord),
        draw(speed),
        draw(speed),
        draw(footprint),
        draw(st.floats(-1.0, 1.0)),
    )


@given(neighbours(), coord, coord, footprint)
def test_impacts_lie_on_the_grown_disc_facing_the_rover(
    n: Neighbour, x: float, y: float, own: float
) -> None:
    params = FleetParams(own, range_m=1000.0, max_age_s=10.0)
    pts, used = neighbour_impacts(x, y, [n], 0.0, params)
    assert used == 1
    cx, cy, _ = predicted_centre(n, 0.0)
    grown = own + n.footprint_m
    radii = np.hypot(pts[:, 0] - cx, pts[:, 1] - cy)
    assert np.allclose(radii, grown, atol=1e-9)
    gap = math.hypot(x - cx, y - cy) - grown
    nearest = float(np.hypot(pts[:, 0] - x, pts[:, 1] - y).min())
    if gap > 0.0:
        # The closest impact is where the disc is closest: what the SMZ keeps B_S from.
        assert abs(nearest - gap) <= 1e-9
        # ...and no point is on the far side of the disc (hidden from the rover).
        assert (
            np.hypot(pts[:, 0] - x, pts[:, 1] - y) <= math.hypot(gap + grown, grown) + 1e-9
        ).all()
    if len(pts) > 1:
        steps = np.hypot(*np.diff(pts, axis=0).T)
        assert (steps <= ARC_SPACING_M + 1e-9).all()


@given(neighbours(), st.floats(0.0, 5.0))
def test_extrapolated_over_the_age_and_never_backwards(n: Neighbour, now: float) -> None:
    cx, cy, age = predicted_centre(n, now)
    assert age == max(now - n.stamp, 0.0)
    lead = min(age, 2.0)
    assert math.isclose(cx, n.x + n.vx * lead, abs_tol=1e-9)
    assert math.isclose(cy, n.y + n.vy * lead, abs_tol=1e-9)


def test_stale_far_and_broken_states_are_ignored() -> None:
    params = FleetParams(0.3, range_m=5.0, max_age_s=1.0)
    fresh = Neighbour("a", 3.0, 0.0, 0.0, 0.0, 0.3, 10.0)
    stale = Neighbour("b", 3.0, 0.0, 0.0, 0.0, 0.3, 8.9)
    far = Neighbour("c", 6.0, 0.0, 0.0, 0.0, 0.3, 10.0)  # edge 5.4 m away, beyond 5 m
    nan = Neighbour("d", math.nan, 0.0, 0.0, 0.0, 0.3, 10.0)
    inf_speed = Neighbour("e", 2.0, 0.0, math.inf, 0.0, 0.3, 10.0)
    negative = Neighbour("f", 2.0, 0.0, 0.0, 0.0, -1.0, 10.0)
    future = Neighbour("g", 2.0, 0.0, 0.0, 0.0, 0.3, 11.1)  # a clock 1.1 s ahead
    huge = Neighbour("h", 2.0, 0.0, 0.0, 0.0, 1e6, 10.0)  # would be 6e7 points
    _, used = neighbour_impacts(
        0.0, 0.0, [fresh, stale, far, nan, inf_speed, negative, future, huge], 10.0, params
    )
    assert used == 1
    _, used = neighbour_impacts(0.0, 0.0, [stale], 10.0, params)
    assert used == 0


def test_overlapping_footprints_give_the_whole_disc() -> None:
    params = FleetParams(0.3, range_m=5.0, max_age_s=1.0)
    pts, used = neighbour_impacts(
        0.1, 0.0, [Neighbour("a", 0.0, 0.0, 0.0, 0.0, 0.3, 0.0)], 0.0, params
    )
    assert used == 1
    ang = np.arctan2(pts[:, 1], pts[:, 0])
    assert ang.max() - ang.min() > 1.9 * math.pi


# ---- closed loop: rovers avoiding each other through their states -------------------


@dataclass
class Rover:
    path: Path
    x: float
    y: float
    psi: float
    state: GuidanceState
    u_d: float = 1.0
    u: float = 0.0
    done: bool = False
    loops: float = 0.0  # total turning, rad: a rover looping behind another winds up
    published: list[tuple[float, Neighbour]] = field(default_factory=list)


@dataclass
class FleetRun:
    reached: list[bool]
    min_distance_m: float
    needed_m: float  # footprints + B_S
    turned_rad: list[float]


def run_fleet(
    legs: list[tuple[tuple[float, float], tuple[float, float]]],
    *,
    u_d: float = 1.0,
    speeds: list[float] | None = None,
    follow: bool = True,
    fleet: bool = True,
    rule_of_the_road: bool = True,
    delay_s: float = 0.0,
    rate_hz: float = 20.0,
    publish_hz: float = 10.0,
    timeout_s: float = 60.0,
) -> FleetRun:
    """Each leg ([north, east] start, goal) is one rover driving a straight path."""
    cfg = parse_config({"guidance": {"cruise_speed_m_s": u_d}})
    vehicle, gains, limits = cfg.vehicle.core(), cfg.gains(), cfg.limits()
    r_s = design(vehicle, gains, limits, "closed_loop").r_s_m
    params = GuidanceParams(vehicle, gains, limits, r_s)
    fp = vehicle.footprint_radius_m
    rovers = []
    for k, (start, goal) in enumerate(legs):
        path = Path([start, goal], 1.0, False)
        x, y = start[1], start[0]
        psi = math.atan2(goal[0] - start[0], goal[1] - start[1])
        rover = Rover(path, x, y, psi, initial_state(path, Pose(x, y, psi)))
        rover.u_d = speeds[k] if speeds is not None else u_d
        rovers.append(rover)
    fparams = FleetParams(fp, range_m=10.0, max_age_s=1.0)
    dt = 1.0 / rate_hz
    every = round(rate_hz / publish_hz)
    min_d = math.inf
    for k in range(int(timeout_s * rate_hz)):
        t = k * dt
        if k % every == 0:
            for r in rovers:  # a state is stamped now and becomes visible after the delay
                v = (r.u * math.cos(r.psi), r.u * math.sin(r.psi))
                r.published.append((t + delay_s, Neighbour("r", r.x, r.y, *v, fp, t)))
        commands = []
        for i, r in enumerate(rovers):
            others = []
            if fleet:
                for j, o in enumerate(rovers):
                    seen = [n for when, n in o.published if when <= t]
                    if j != i and seen:
                        others.append(seen[-1])
            pose = Pose(r.x, r.y, r.psi)
            pts, _ = neighbour_impacts(r.x, r.y, others, t, fparams)
            b, d = relative(pts, pose)
            rover_from = 0 if rule_of_the_road else None  # None: as if seen by a lidar
            cruise = r.u_d
            if follow:
                gap = follow_gap(params.r_s_m, limits.safety_margin_m)
                cruise = follow_speed(r.x, r.y, r.psi, others, t, fparams, gap, r.u_d)
            r.state, cmd = step(
                params, r.path, r.state, pose, b, d, dt, rover_from, cruise_m_s=cruise
            )
            r.done = r.done or cmd.reached
            commands.append((0.0, 0.0) if r.done else (cmd.u, cmd.r))
        for r, (u, w) in zip(rovers, commands, strict=True):
            r.u = u
            r.x += u * dt * math.cos(r.psi)
            r.y += u * dt * math.sin(r.psi)
            r.psi += w * dt
            r.loops += abs(w) * dt
        for i, a in enumerate(rovers):
            for b_ in rovers[i + 1 :]:
                min_d = min(min_d, math.hypot(a.x - b_.x, a.y - b_.y))
        if all(r.done for r in rovers):
            break
    needed = 2 * fp + limits.safety_margin_m
    return FleetRun([r.done for r in rovers], min_d, needed, [r.loops for r in rovers])


@settings(max_examples=25, deadline=None)
@given(
    angle=st.floats(0.0, 150.0),
    u_d=st.sampled_from([0.5, 1.0, 2.0]),
    offset=st.floats(-0.5, 0.5),
)
def test_two_rovers_meeting_at_any_angle_pass_with_b_s_between_footprints(
    angle: float, u_d: float, offset: float
) -> None:
    """Head-on (0 deg) to nearly overtaking (150 deg), paths crossing at the centre."""
    th = math.radians(angle)
    a = ((0.0, -10.0), (0.0, 10.0))
    b = (
        (10.0 * math.sin(th) + offset, 10.0 * math.cos(th)),
        (-10.0 * math.sin(th) + offset, -10.0 * math.cos(th)),
    )
    run = run_fleet([a, b], u_d=u_d)
    assert all(run.reached), run
    assert run.min_distance_m >= run.needed_m, run


def test_four_rovers_swapping_corners() -> None:
    corners = [(0.0, 0.0), (14.0, 14.0), (0.0, 14.0), (14.0, 0.0)]
    legs = [
        (corners[0], corners[1]),
        (corners[1], corners[0]),
        (corners[2], corners[3]),
        (corners[3], corners[2]),
    ]
    for u_d in (1.0, 2.0):
        run = run_fleet(legs, u_d=u_d)
        assert all(run.reached), run
        assert run.min_distance_m >= run.needed_m, run
        off = run_fleet(legs, u_d=u_d, fleet=False)
        assert off.min_distance_m < 0.6  # without the fleet they drive through each other


def test_rule_of_the_road_stops_crossing_rovers_running_side_by_side() -> None:
    """Both keep the other on their left (turn right). With the sensors' rule (13)
    instead, crossing rovers pick mirrored sides and run abreast past their goals."""
    legs = [((-10.0, 0.0), (10.0, 0.0)), ((0.0, -10.0), (0.0, 10.0))]
    assert all(run_fleet(legs).reached)
    assert not any(run_fleet(legs, rule_of_the_road=False).reached)


def test_a_delayed_state_costs_nothing_head_on() -> None:
    """Straight head-on: the states are stamped, and each rover drives straight at a
    constant speed until the other's SMZ is in reach, so extrapolating a state over
    its known age (core.fleet) puts the other rover exactly where it is; the rovers
    keep the full footprints + B_S, delayed or not.

    Observed: 1.364 m without delay, 1.404 m at 0.3 s, 1.345 m at 0.6 s (needed 1.1 m).
    Break and fail: ``predicted_centre`` ignoring the age (lead = 0): 0.949 m at 0.6 s,
    below 1.1 m (the old bound, needed - 0.3 x delay = 0.92 m, let it pass)."""
    legs = [((0.0, 0.0), (0.0, 20.0)), ((0.0, 20.0), (0.0, 0.0))]
    base = run_fleet(legs, u_d=1.0)
    assert base.min_distance_m >= base.needed_m, base
    for delay in (0.3, 0.6):
        late = run_fleet(legs, u_d=1.0, delay_s=delay)
        assert all(late.reached)
        assert late.min_distance_m >= base.needed_m, (delay, late, base)


def test_a_convoy_follows_a_slower_leader_then_goes_round_it_when_it_stops() -> None:
    """Three rovers on one line, 4 m apart; the leader at 1 m/s stops 8 m short of the
    others' goals. With following, the followers queue behind it at 2 r_S + B_S (the
    leader drives straight, undisturbed), then pass it once it is parked. Without,
    they overtake it through the SMZ while it moves, and push it off its line."""
    legs = [((0.0, 8.0), (0.0, 22.0)), ((0.0, 4.0), (0.0, 30.0)), ((0.0, 0.0), (0.0, 26.0))]
    speeds = [1.0, 2.0, 2.0]
    run = run_fleet(legs, speeds=speeds, timeout_s=90.0)
    assert all(run.reached), run
    assert run.min_distance_m >= run.needed_m, run
    assert run.turned_rad[0] < 0.05, run  # the leader never had to avoid anyone
    assert max(run.turned_rad[1:]) < 2.0 * math.pi, run  # one pass each, no loops
    overtaking = run_fleet(legs, speeds=speeds, follow=False, timeout_s=90.0)
    assert overtaking.turned_rad[0] > 1.0, overtaking
