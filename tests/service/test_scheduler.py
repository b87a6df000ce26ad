"""The tick scheduler on a fake clock (service/scheduler.py): ticks on the pose, a
deadline without one, late ticks, and the phase lock onto a pose stream at the tick
rate or at a whole multiple of it."""

from __future__ import annotations

import itertools
import logging

import pytest

from smz_rover.service.clock import LockstepClock
from smz_rover.service.reports import Counters
from smz_rover.service.scheduler import TickScheduler, pose_multiple

T = 0.05  # 20 Hz ticks
LOG = logging.getLogger("test")


def _scheduler(pose_hz: float, ticks: list[float]) -> tuple[TickScheduler, LockstepClock]:
    clock = LockstepClock()
    clock.advance_to(0.0)
    sched = TickScheduler(T, ticks.append, lambda: pose_hz, LOG, Counters())
    sched.start(clock, T)
    return sched, clock


def _pose(sched: TickScheduler, clock: LockstepClock, t: float) -> None:
    clock.advance_to(t)
    sched.pose_arrived(t, position=True, attitude=True)


def test_pose_multiple() -> None:
    assert pose_multiple(40.0, 20.0) == 2
    assert pose_multiple(20.0, 20.0) == 1
    assert pose_multiple(40.0, 10.0) == 4
    assert pose_multiple(30.0, 20.0) == 1  # not a whole multiple
    assert pose_multiple(10.0, 20.0) == 1  # slower than the ticks


def test_tick_runs_on_the_pose_and_at_the_deadline_without_one() -> None:
    ticks: list[float] = []
    sched, clock = _scheduler(20.0, ticks)
    _pose(sched, clock, T)  # on the schedule: the tick runs at once
    assert ticks == [pytest.approx(T)]
    sched.pose_arrived(T + 0.001, position=True)  # half a pose: nothing
    clock.advance_to(2 * T + T / 4 - 1e-6)
    assert len(ticks) == 1
    clock.advance_to(2 * T + T / 4)  # no complete pose by b + T/4: the deadline's tick
    assert ticks[-1] == pytest.approx(2 * T + T / 4)
    assert sched.counters.deadline_ticks == 1


def test_a_late_tick_is_counted_run_once_and_the_schedule_restarts() -> None:
    ticks: list[float] = []
    sched, clock = _scheduler(20.0, ticks)
    clock.advance_to(20.0)  # a discontinuity: every due timer fires once, at 20 s
    assert len(ticks) == 1 and sched.counters.late_ticks == 1
    assert sched.next_tick == pytest.approx(20.0 + T)


def test_a_stopped_scheduler_runs_no_tick() -> None:
    ticks: list[float] = []
    sched, clock = _scheduler(20.0, ticks)
    sched.stop()
    _pose(sched, clock, T)
    clock.advance_to(1.0)
    assert ticks == []


@pytest.mark.parametrize(("pose_hz", "offset"), [(20.0, 0.3 * T), (40.0, 0.3 * T), (40.0, 0.1 * T)])
def test_the_phase_lock_settles_on_one_pose(pose_hz: float, offset: float) -> None:
    """A pose stream at the tick rate, or at twice it, starting off the schedule: the
    schedule converges onto one pose (to well under a millisecond), every later tick
    runs on a pose, T apart, and no deadline tick. With twice the rate the error is
    taken modulo the pose period; modulo T (the lock before the pose was asked at a
    multiple of the tick rate) the two poses pull against each other and the schedule
    settles T/4 from both, on the windows' edges. (Broken on purpose with
    the error taken modulo T for a 40 Hz stream: the phase error stays at 11.8 ms,
    about T/4.)"""
    ticks: list[float] = []
    sched, clock = _scheduler(pose_hz, ticks)
    period = 1.0 / pose_hz
    poses = [offset + k * period for k in range(int(20.0 / period))]
    for t in poses:
        _pose(sched, clock, t)
    assert sched.next_tick is not None
    phase = (sched.next_tick - offset) % period
    assert min(phase, period - phase) < 1e-4
    late = [t for t in ticks if t > 10.0]
    assert all(b - a == pytest.approx(T, abs=1e-9) for a, b in itertools.pairwise(late))
    on_pose = [min(abs(t - p) for p in poses[-400:]) for t in late[-100:]]
    assert max(on_pose) < 1e-9
    deadlines = sched.counters.deadline_ticks
    for t in [poses[-1] + k * period for k in range(1, 41)]:
        _pose(sched, clock, t)
    assert sched.counters.deadline_ticks == deadlines


def test_between_the_ticks_a_pose_is_not_kept_for_the_next_one() -> None:
    """With the pose at twice the tick rate, the tick runs on a pose whose position and
    attitude both came in its window: a new position with the attitude of the pose
    between the ticks (25 ms old) does not run it. (Broken on purpose by keeping the
    flags of the pose between the ticks: the tick runs on the position alone.)"""
    ticks: list[float] = []
    sched, clock = _scheduler(40.0, ticks)
    _pose(sched, clock, T)
    assert len(ticks) == 1
    _pose(sched, clock, 1.5 * T)  # between the ticks' windows
    assert len(ticks) == 1
    clock.advance_to(2 * T)
    sched.pose_arrived(2 * T, position=True)
    assert len(ticks) == 1  # waits for this pose's attitude
    sched.pose_arrived(2 * T, attitude=True)
    assert ticks[-1] == pytest.approx(2 * T)


@pytest.mark.parametrize("pose_hz", [20.0, 40.0])
def test_a_left_over_attitude_does_not_complete_the_next_position(pose_hz: float) -> None:
    """The halves of a complete pose are of one instant (within half a pose period). An
    attitude left over from an earlier instant (here: it streams before the position
    does) must not pair with the next position, or every tick after runs on an attitude
    one pose period old (what test_telemetry_service caught at 40 Hz). (Broken on purpose
    by pairing any two new halves: the tick runs on the position of 2T alone.)"""
    ticks: list[float] = []
    sched, clock = _scheduler(pose_hz, ticks)
    clock.advance_to(1.3 * T)  # the tick of T ran at its deadline, without a pose
    assert ticks == [pytest.approx(1.25 * T)]
    sched.pose_arrived(1.3 * T, attitude=True)  # no position yet: left over
    clock.advance_to(2 * T)
    sched.pose_arrived(2 * T, position=True)
    assert len(ticks) == 1  # waits for this instant's attitude
    sched.pose_arrived(2 * T, attitude=True)
    assert len(ticks) == 2 and ticks[-1] == pytest.approx(2 * T)
