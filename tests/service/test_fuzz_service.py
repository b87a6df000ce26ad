"""The byte-level fuzz of the service's receive path (smz_rover/bench/fuzz.py), short.

The million-frame run is ``python -m smz_rover.bench fuzz``; here hypothesis picks
seeds, signing on or off and the density of hostile frames, and each run must end
with no exception, every bad frame counted once by its own reason (each generated
frame carries the reason it must be dropped for, and the harness compares), the
frames swallowed by a partial frame checked too, and every setpoint finite, within
the wheel limits and zero while a position jump is being re-acquired.

Break and fail (kept in the suite: ``test_the_harness_rejects_*`` inject each defect
and assert the harness reports it): the codec counting a CRC failure as
"parse_error" (the old harness, "some drop counter rose", accepted it: observed,
``ok`` on 3000 frames); the pose
tracker counting a NaN position as "malformed"; the codec not counting bad prefix
bytes (only visible in the exact accounting of the bytes after a partial frame).
"""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.bench.fuzz import HOSTILE_WEIGHTS, Fuzzer, format_report
from smz_rover.mavlink.link import MavLink
from smz_rover.service.sensing import PoseTracker


@settings(max_examples=8, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    signing=st.booleans(),
    density=st.sampled_from([0.5, 3.0, 12.0]),
)
def test_fuzzed_bytes_never_raise_and_every_bad_frame_is_counted(
    seed: int, signing: bool, density: float
) -> None:
    rep = Fuzzer(seed, signing=signing, hostile_per_tick=density).run(1500)
    assert rep.ok, format_report(rep)
    assert rep.exceptions == 0 and not rep.unaccounted and not rep.violations
    assert rep.checked > 0
    if density >= 3.0:
        assert rep.checked_behind_partial > 0
    assert rep.setpoints > 0


def test_a_longer_run_drives_and_counts_every_kind_by_reason() -> None:
    """15 000 frames: each hostile kind is fed hundreds of times, each lands in the
    counter it should, the rover drives its loop, and the genuine EKF resets and
    reboots are re-acquired (the rover stopped meanwhile: no violation)."""
    for signing in (False, True):
        rep = Fuzzer(7, signing=signing, events_every=(200, 400)).run(15_000)
        assert rep.ok, format_report(rep)
        kinds = set(HOSTILE_WEIGHTS) - (set() if signing else {"unsigned", "bad_signature"})
        assert kinds <= set(rep.by_kind), format_report(rep)
        assert rep.moving_setpoints > 0.5 * rep.setpoints and rep.distance_m > 100.0
        assert rep.resets >= 2 and rep.reacquired >= 2
        assert {"bad_prefix", "crc", "unknown_id", "bad_flags"} <= set(rep.rx_bad)
        assert {
            "non_finite",
            "implausible_jump",
            "implausible_velocity",
            "time_backwards",
            "out_of_range",
        } <= set(rep.pose_dropped)
        assert {
            "increment_zero",
            "non_finite",
            "no_data",
            "unconfigured_orientation",
            "out_of_range",
            "invalid_signal",
        } <= set(rep.range_dropped)
        assert {"ack_for_another", "range_without_pose"} <= set(rep.ignored)
        if signing:
            # Intruders hold no key: the codec drops them before the service sees them.
            assert rep.rx_bad["unsigned"] > 0 and rep.rx_bad["bad_signature"] > 0
            assert not {"other_system", "other_autopilot", "other_component"} & set(rep.ignored)
        else:
            assert {"other_system", "other_autopilot", "other_component"} <= set(rep.ignored)
        assert rep.rx_bad.get("callback_error", 0) == 0 and rep.guidance_faults == 0
        # Bad frames behind a partial frame are checked as well as those on a clean one.
        assert rep.checked > 4000 and rep.checked_behind_partial > 1000, format_report(rep)


def _broken_run(monkeypatch: pytest.MonkeyPatch, target: Any, name: str, fake: Any) -> Any:
    monkeypatch.setattr(target, name, fake)
    return Fuzzer(7).run(3000)


def test_the_harness_rejects_a_drop_counted_for_the_wrong_reason(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    classify = MavLink._classify

    def wrong(bad: Any) -> str:
        reason = classify(bad)
        return "parse_error" if reason == "crc" else reason

    rep = _broken_run(monkeypatch, MavLink, "_classify", staticmethod(wrong))
    assert not rep.ok and rep.unaccounted["bad_crc"] > 0, format_report(rep)


def test_the_harness_rejects_a_pose_drop_for_the_wrong_reason(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    drop = PoseTracker._drop

    def wrong(self: PoseTracker, reason: str) -> bool:
        return drop(self, "malformed" if reason == "non_finite" else reason)

    rep = _broken_run(monkeypatch, PoseTracker, "_drop", wrong)
    assert rep.unaccounted["position_nan"] > 0 and rep.unaccounted["attitude_nan"] > 0


def test_the_harness_rejects_bytes_the_codec_does_not_account_for(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    bad = MavLink._bad

    def forgetful(self: MavLink, reason: str, detail: object) -> None:
        if reason != "bad_prefix":
            bad(self, reason, detail)

    rep = _broken_run(monkeypatch, MavLink, "_bad", forgetful)
    assert any(k.startswith("codec:") for k in rep.unaccounted), format_report(rep)
