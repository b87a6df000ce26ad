"""The contract numbers of SPEC section 5, pinned against pymavlink's dialect."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from smz_rover.mavlink import protocol as p


def test_rover_mode_numbers() -> None:
    expected = {
        "MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "FOLLOW": 6,
        "SIMPLE": 7, "DOCK": 8, "CIRCLE": 9, "AUTO": 10, "RTL": 11, "SMART_RTL": 12,
        "GUIDED": 15, "INITIALISING": 16,
    }  # fmt: skip
    assert expected == p.MODE_NUMBERS
    assert {v: k for k, v in expected.items()} == p.MODE_NAMES
    assert int(p.RoverMode.GUIDED) == 15


def test_mode_name_and_number() -> None:
    assert p.mode_name(15) == "GUIDED"
    assert p.mode_name(99) == "MODE_99"
    assert p.mode_number("guided") == 15
    assert p.mode_number("Initializing") == 16
    with pytest.raises(ValueError, match="GUIDED"):
        p.mode_number("warp")


def test_contract_constants() -> None:
    assert p.TYPE_MASK_VELOCITY_YAW_RATE == 1511
    assert (p.MAV_FRAME_LOCAL_NED, p.MAV_FRAME_BODY_NED) == (1, 8)
    assert (p.MAV_FRAME_BODY_OFFSET_NED, p.MAV_FRAME_BODY_FRD, p.MAV_FRAME_GLOBAL) == (9, 12, 0)
    assert (p.COMP_ID_AUTOPILOT, p.COMP_ID_ONBOARD_COMPUTER, p.COMP_ID_LIDAR_DEFAULT) == (
        1,
        191,
        158,
    )
    assert (p.MAV_TYPE_GROUND_ROVER, p.MAV_TYPE_ONBOARD_CONTROLLER) == (10, 18)
    assert (p.MAV_AUTOPILOT_ARDUPILOTMEGA, p.MAV_AUTOPILOT_INVALID) == (3, 8)
    assert (p.MAV_CMD_DO_SET_MODE, p.MAV_CMD_COMPONENT_ARM_DISARM) == (176, 400)
    assert p.MAV_CMD_SET_MESSAGE_INTERVAL == 511


def test_heartbeat_helpers() -> None:
    armed_guided = SimpleNamespace(base_mode=128 | 1, custom_mode=15, type=10, autopilot=3)
    disarmed_hold = SimpleNamespace(base_mode=1, custom_mode=4, type=10, autopilot=3)
    gcs = SimpleNamespace(base_mode=0, custom_mode=0, type=6, autopilot=8)
    companion = SimpleNamespace(base_mode=0, custom_mode=0, type=18, autopilot=8)
    assert p.is_armed(armed_guided) and not p.is_armed(disarmed_hold)
    assert p.mode_of(armed_guided) == p.RoverMode.GUIDED
    assert p.mode_of(disarmed_hold) == p.RoverMode.HOLD
    assert p.is_autopilot_heartbeat(armed_guided)
    assert not p.is_autopilot_heartbeat(gcs)
    assert not p.is_autopilot_heartbeat(companion)
