"""The service against the simulator where it behaves as ArduPilot Rover does (issue 12).

Each test is one point where a first field test on a real Rover would have failed: the
simulator does what Rover's source does (the file is named in each docstring), the
service must cope. Service and simulator run in one event loop, in lockstep (the
simulator is the master of time), so "within 1 s" is simulation time, exactly.

Each test was run against the service of before issue 12 (main at 54986fb) with this
simulator, and failed there; the docstring says how.
"""

from __future__ import annotations

import hashlib
import logging
import math
import re
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from svc_harness import (
    ServiceRun,
    SimHarness,
    at_goal,
    config_from,
    free_udp_port,
    gcs_param_download,
    gcs_stream_reset,
    run_async,
    scenario,
    service_config,
    within,
)

from smz_rover.config import ConfigError, parse_config
from smz_rover.core.autopilot import autopilot_terms, cap_turn_rate
from smz_rover.core.design import design
from smz_rover.core.params import Vehicle
from smz_rover.designtool import as_text, report_for, sensor_warnings
from smz_rover.mavlink.signing import load_signing_passphrase, passphrase_key
from smz_rover.service.daemon import Service
from smz_rover.service.mission import MissionDownload
from smz_rover.service.streams import ask_rate, interval_us
from smz_rover.sim.autopilot import GUIDED, HOLD, Autopilot
from smz_rover.world.model import Scenario, parse_scenario

REPO = Path(__file__).resolve().parents[2]
PARM = REPO / "sitl" / "ardupilot" / "smz-rover.parm"
EPS = 1e-6
# ArduPilot's own defaults for the limits (AR_AttitudeControl.cpp, Rover WP_SPEED).
ARDUPILOT_LIMITS = {
    "turn_rate_max_deg_s": 120.0,
    "turn_accel_max_deg_s2": 120.0,
    "accel_max_m_s2": 1.0,
    "decel_max_m_s2": 0.0,
    "speed_max_m_s": 2.0,
    "turn_max_g": 0.6,
}
FRONT_RANGEFINDER = {"orientation": 0, "max_range_m": 7.0, "fov_deg": 10.0, "rate_hz": 10.0}


def _pose_rate(sc: Scenario) -> float:
    """What the service asks the pose for in this scenario (its default timeouts)."""
    cfg = parse_config({"guidance": {"rate_hz": sc.guidance.rate_hz}})
    return ask_rate(sc.guidance.rate_hz, cfg.service.pose_timeout_s, 40.0)


def _range_interval_us() -> float:
    """DISTANCE_SENSOR as the service asks for it: the rangefinders' 10 Hz, raised for
    range_timeout_s 0.5 to survive a reset during a transfer (ask_rate): 22.5 Hz, in a
    multiple of 10: 30 Hz."""
    return interval_us(ask_rate(10.0, parse_config({}).service.range_timeout_s, 40.0))


def _driving(ap: Autopilot) -> bool:
    return ap.mode == GUIDED and ap.armed and ap.vehicle.speed > 1.0


def _with(sc: Scenario, **blocks: Any) -> Scenario:
    data = sc.model_dump(exclude_unset=True)
    for key, value in blocks.items():
        data[key] = {**data.get(key, {}), **value}
    return parse_scenario(data)


async def _start(
    sc: Scenario, tmp_path: Path, doc_extra: dict[str, Any] | None = None, **run_kwargs: Any
) -> tuple[SimHarness, ServiceRun]:
    sim = SimHarness(sc, lockstep_period_s=1.0 / sc.guidance.rate_hz, run_kwargs=run_kwargs)
    await sim.start()
    doc = service_config(sc, f"udpout:127.0.0.1:{sim.port}")
    doc["autopilot"] = sc.autopilot.model_dump(mode="json")
    for key, value in (doc_extra or {}).items():
        doc[key] = {**doc.get(key, {}), **value}
    svc = ServiceRun(config_from(doc, tmp_path), lockstep=True)
    svc.start()
    return sim, svc


async def _to_the_end(sim: SimHarness, svc: ServiceRun, timeout: float = 90.0) -> Autopilot:
    await within(sim.when(lambda ap: ap.mode == HOLD and svc.service is not None
                          and svc.service.reached), timeout, "the end of the path")  # fmt: skip
    ap = sim.ap
    assert ap is not None
    await sim.close()
    await svc.close()
    return ap


# ----------------------------------------------------------------- 1: parameter file


def test_parameter_file_is_what_rover_reads() -> None:
    """sitl/ardupilot/smz-rover.parm: no GUID_TIMEOUT (Rover/mode_guided.cpp hard-codes
    3 s; there is no such parameter), RNGFND1_ORIENT set (AP_RangeFinder_MAVLink drops
    readings of another orientation), and the ATC / WP_SPEED values are the defaults of
    the service's autopilot block, so that design and vehicle agree. (Before: the file
    set GUID_TIMEOUT 1 and no RNGFND1_ORIENT.)"""
    values: dict[str, float] = {}
    for line in PARM.read_text(encoding="utf-8").splitlines():
        words = line.split("#", 1)[0].split()
        if words:
            values[words[0]] = float(words[1])
    assert "GUID_TIMEOUT" not in values
    assert values["RNGFND1_ORIENT"] == 0.0  # forward, as the service's rangefinder config
    assert "PRX1_TYPE" not in values  # only when the autopilot itself is fed (comment)
    ap = parse_config({}).autopilot.parameters()
    names = ("ATC_STR_RAT_MAX", "ATC_STR_ACC_MAX", "ATC_ACCEL_MAX", "ATC_DECEL_MAX")
    for name in (*names, "ATC_TURN_MAX_G"):
        assert values[name] == ap[name], name
    assert values["WP_SPEED"] == ap["WP_SPEED"]


# -------------------------------------------------------------- 2: DISTANCE_SENSOR


def test_rangefinders_of_the_autopilot_are_asked_for(tmp_path: Path) -> None:
    """The autopilot streams DISTANCE_SENSOR in EXTRA3 at 1 Hz until asked
    (GCS_MAVLink_Parameters.cpp); with range_timeout_s 0.5 every rangefinder would be
    stale. The service asks for message 132 at the rangefinders' rate, gets it, and
    drives a rangefinder-only rover to the goal without a range-stale stop. (Before: no
    request, DISTANCE_SENSOR at 1 Hz, "range stale" on every tick: never drove.)"""
    sc = _with(
        scenario("box"),
        sensors={
            "lidar": {"enabled": False},
            "rangefinders": [
                {"orientation": k, "max_range_m": 7.0, "fov_deg": 30.0} for k in range(8)
            ],
        },
    )

    async def main() -> None:
        sim, svc = await _start(sc, tmp_path)
        ap = await _to_the_end(sim, svc)
        asked = [us for _t, msg_id, us in sim.intervals if msg_id == 132]
        assert asked and asked[0] == pytest.approx(_range_interval_us()), sim.intervals
        assert ap.interval_of(132) == pytest.approx(_range_interval_us() * 1e-6)
        first_drive = next(k.t for k in svc.ticks if k.decision.action.value == "drive")
        stale = [k for k in svc.ticks if k.t > first_drive and "range" in k.decision.reason]
        assert stale == [], stale[:3]
        at_goal(ap, sc)

    run_async(main, 120.0)


# ------------------------------------------------ 3 and 4: where range data come from


def test_lidar_bridge_on_its_own_endpoint_over_udp(tmp_path: Path) -> None:
    """Wiring (c): the bridge talks to the service directly, on a second endpoint used
    for range messages only (sensors.lidar.endpoint); nothing of it crosses the
    autopilot's link (MAVLink_routing.cpp would not forward it back down the port it
    came in on). The rover reaches the goal of box with clearance >= B_S (truth).
    (Before: sensors.lidar.endpoint was an unknown key.)"""
    sc = scenario("box")
    port = free_udp_port()

    async def main() -> None:
        sim, svc = await _start(
            sc,
            tmp_path,
            {"sensors": {"lidar": {"endpoint": f"udpin:127.0.0.1:{port}"}}},
            lidar_endpoint=f"udpout:127.0.0.1:{port}",
        )
        ap = await _to_the_end(sim, svc)
        assert "OBSTACLE_DISTANCE" not in sim.sent  # not on the autopilot's link
        service = svc.service
        assert service is not None and service.counters.rx["OBSTACLE_DISTANCE"] > 100
        assert at_goal(ap, sc) >= sc.guidance.safety_margin_m

    run_async(main, 120.0)


def test_bridge_frame_zero_is_body_relative(tmp_path: Path) -> None:
    """AP_Proximity_MAV never reads OBSTACLE_DISTANCE.frame: a bridge written for
    ArduPilot leaves it 0 and sends body-relative sectors. The default
    sensors.lidar.frame (body) reads it so; box, heading east, reaches the goal with
    clearance >= B_S. (Before: "auto" read frame 0 as north-aligned, the box appeared
    90 deg off to the side and the rover drove into it: collision.)"""
    sc = scenario("box")

    async def main() -> None:
        sim, svc = await _start(sc, tmp_path)
        ap = await _to_the_end(sim, svc)
        assert ap.lidar_frame == 0
        assert at_goal(ap, sc) >= sc.guidance.safety_margin_m

    run_async(main, 120.0)


def test_arming_refused_prearm_is_logged(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """PRX1_TYPE 2 with the bridge not feeding the autopilot (wiring (c)): arming is
    refused with FAILED and "PreArm: PRX1: No Data" (AP_Arming / AP_Proximity_MAV). The
    service logs both and never drives. (Before: the refusal went unnoticed, only the
    text was logged, and no counter.)"""
    sc = scenario("box")
    port = free_udp_port()

    async def main() -> None:
        sim, svc = await _start(
            sc,
            tmp_path,
            {"sensors": {"lidar": {"endpoint": f"udpin:127.0.0.1:{port}"}}},
            lidar_endpoint=f"udpout:127.0.0.1:{port}",
            params={"PRX1_TYPE": 2.0},
        )
        await within(sim.at(8.0, lambda ap: None), 30.0, "8 s")
        ap = sim.ap
        assert ap is not None and not ap.armed
        await sim.close()
        await svc.close()
        service = svc.service
        assert service is not None and service.counters.ignored["arm_refused"] >= 1
        assert not [k for k in svc.ticks if k.decision.action.value == "drive"]

    with caplog.at_level(logging.INFO, logger="smz_rover.service"):
        run_async(main, 60.0)
    text = caplog.text
    assert "arming refused" in text and "PRX1: No Data" in text


# ------------------------------------------------------- 5: the autopilot's limits


@given(
    u=st.floats(0.0, 5.0),
    r=st.floats(-20.0, 20.0),
    cap=st.floats(0.1, 15.0),
)
def test_turn_rate_cap_keeps_the_curvature(u: float, r: float, cap: float) -> None:
    """cap_turn_rate: |r| <= cap afterwards, the curvature r/u unchanged, never faster.
    (Broken on purpose by clipping r alone: the curvature assertion fails.)"""
    u2, r2, capped = cap_turn_rate(u, r, cap)
    assert abs(r2) <= cap + 1e-12
    assert 0.0 <= u2 <= u + 1e-12
    assert capped == (abs(r) > cap)
    if capped and u > 1e-9:
        assert r2 * u == pytest.approx(r * u2, rel=1e-9, abs=1e-12)


def test_design_with_ardupilot_defaults_grows_r_s() -> None:
    """ATC_STR_RAT_MAX 120 deg/s and ATC_STR_ACC_MAX 120 deg/s/s (ArduPilot's defaults,
    AR_AttitudeControl.cpp): the law's yaw rate is executed up to 120 deg/s, and a
    reversal costs the heading of a 1 s delay, u_d x 1 s in r_S. With the parameter
    file's values (720 deg/s = (R/L) w_max, no slew) nothing is added."""
    parm = parse_config({})
    defaults = parse_config({"autopilot": ARDUPILOT_LIMITS})
    r_parm = design(parm.vehicle.core(), parm.gains(), parm.limits()).r_s_m
    rep = design(defaults.vehicle.core(), defaults.gains(), defaults.limits())
    terms = autopilot_terms(Vehicle(), defaults.limits().autopilot)
    assert terms.turn_rate_cap_rad_s == pytest.approx(math.radians(120.0))
    assert rep.turn_response_s == pytest.approx(1.0)
    assert rep.turn_response_margin_m == pytest.approx(2.0)
    growth = rep.r_s_m - r_parm
    assert 2.0 <= growth <= 2.05  # the lag term, plus Y_max at the larger circle
    print(f"\nr_S: parameter file {r_parm:.3f} m, ArduPilot defaults {rep.r_s_m:.3f} m "
          f"(+{growth:.3f} m)")  # fmt: skip


# ------------------------------------------------------- 6: stream-rate resets


def test_ground_station_stream_reset_is_undone_within_a_second(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """MAVProxy's REQUEST_DATA_STREAM(ALL, 4 Hz) re-applies every group's rate and undoes
    SET_MESSAGE_INTERVAL (GCS_Param.cpp handle_request_data_stream): the pose drops to
    4 Hz. The service asks again within 1 s, logs it once per stream and episode, counts
    it in the status, and still reaches the goal. (Before: the rate was only logged
    every 5 s, never asked again: "pose stale" stops to the end of the run.)"""
    sc = scenario("box")

    async def main() -> None:
        sim, svc = await _start(sc, tmp_path)
        t_drive = await within(sim.when(_driving), 30.0, "the rover driving")
        t_reset = await within(sim.at(t_drive + 1.0, gcs_stream_reset), 30.0, "the reset")
        ap = await _to_the_end(sim, svc)
        again = [t for t, msg_id, _us in sim.intervals if msg_id == 32 and t > t_reset - EPS]
        assert again and again[0] - t_reset <= 1.0, sim.intervals
        # The service's rate again: 40 Hz for the 0.3 s pose timeout (ask_rate), 25 ms.
        assert ap.interval_of(32) == pytest.approx(interval_us(_pose_rate(sc)) * 1e-6)
        service = svc.service
        assert service is not None
        assert service.status()["counters"]["stream_reasks"] >= 2  # pose and attitude
        at_goal(ap, sc)
        stale = [k.t for k in svc.ticks if k.t >= t_reset and k.decision.reason == "pose stale"]
        print(f"\nreset at {t_reset:.3f} s: asked again after {again[0] - t_reset:.3f} s, "
              f"{len(stale)} pose-stale ticks")  # fmt: skip

    with caplog.at_level(logging.WARNING, logger="smz_rover.service"):
        run_async(main, 120.0)
    low = [
        r.getMessage()
        for r in caplog.records
        if r.getMessage().startswith("LOCAL_POSITION_NED") and "asking again" in r.getMessage()
    ]
    assert len(low) == 1, low


# ---------------------------------------------- 7: DENIED and the x4 slowdown


def test_denied_rate_falls_back_to_one_the_autopilot_takes(tmp_path: Path) -> None:
    """An autopilot on a 20 Hz loop (SCHED_LOOP_RATE 20) DENIES anything above 16 Hz
    (set_message_interval: faster than 0.8 x the loop rate, with a STATUSTEXT); the
    service halves its 40 Hz until it is accepted (10 Hz), and the pose arrives at
    that.
    (Before: "refused" was logged and the pose stayed at Rover's 1 Hz default.)"""
    sc = scenario("box")

    async def main() -> None:
        sim, svc = await _start(sc, tmp_path, params={"SCHED_LOOP_RATE": 20.0})
        await within(sim.at(6.0, lambda ap: None), 30.0, "6 s")
        ap = sim.ap
        assert ap is not None
        service = svc.service
        assert service is not None
        rates = service.measured_rates
        await sim.close()
        await svc.close()
        assert any("too fast. Increase SCHED_LOOP_RATE" in t for _, t in ap.statustexts)
        assert service.ap.streams.denied >= 2
        accepted = _pose_rate(sc) / 4.0  # two halvings
        assert ap.interval_of(32) == pytest.approx(interval_us(accepted) * 1e-6)
        assert rates["LOCAL_POSITION_NED"] >= 0.8 * accepted, rates

    run_async(main, 60.0)


def test_parameter_download_does_not_trip_the_pose_failsafe(tmp_path: Path) -> None:
    """A ground station starting up on the service's channel downloads every parameter;
    streams go 4x slower meanwhile (GCS_Common.cpp get_reschedule_interval_ms; Rover's
    ~1000 parameters take ~20 s). With the guidance at 10 Hz the service asks for the
    pose at 4 x 2.25 / (0.8 pose_timeout) = 37.5 Hz, a multiple of 10: 40 Hz
    (service/streams.py ask_rate), so
    that a 4x slower pose is still fresh: no "pose stale" tick during the download,
    and the goal is reached. (Before: pose asked at 10 Hz, 2.5 Hz during the download,
    older than pose_timeout 0.3 s: stops.)"""
    sc = _with(scenario("box"), guidance={"rate_hz": 10.0})

    async def main() -> None:
        sim, svc = await _start(sc, tmp_path)
        t_drive = await within(sim.when(_driving), 30.0, "the rover driving")
        t_gcs = await within(sim.at(t_drive + 0.5, gcs_param_download), 30.0, "the GCS")
        ap = await _to_the_end(sim, svc)
        assert ap.param_transfer_s >= 15.0
        stale = [k for k in svc.ticks if k.t >= t_gcs and k.decision.reason == "pose stale"]
        assert stale == [], stale[:3]
        at_goal(ap, sc)

    run_async(main, 120.0)


def test_mavproxy_start_up_on_the_service_channel(tmp_path: Path) -> None:
    """MAVProxy starting on the service's channel does both at once: a parameter
    download (4x slower streams) and REQUEST_DATA_STREAM(ALL, 4 Hz) (mavproxy.py
    set_stream_rates): the pose would come at 1 Hz until the service asks again. The
    service answers the gap at once (1.25 slowed periods without a pose) and asks at
    40 Hz, so the pose stays within pose_timeout_s: no "pose stale" tick. The reset
    is repeated at 8 phases across one slowed pose period (13 ms apart modulo 100 ms)
    while the download runs, so the worst phase is among them.
    (Before: 3 pose-stale ticks on the first reset. Broken on purpose: with the gap
    rule off (GAP_FACTOR 1e9) 5 stale ticks; with the pose asked at 20 Hz, 21 stale
    ticks.)"""
    sc = scenario("box")

    async def main() -> tuple[int, float]:
        sim, svc = await _start(sc, tmp_path)
        t_drive = await within(sim.when(_driving), 30.0, "the rover driving")

        def start_up(ap: Autopilot) -> None:
            gcs_param_download(ap)
            gcs_stream_reset(ap)

        t_gcs = await within(sim.at(t_drive + 0.5, start_up), 30.0, "MAVProxy")
        for k in range(1, 8):
            sim.at(t_gcs + 1.013 * k, gcs_stream_reset)
        ap = await _to_the_end(sim, svc)
        assert ap.param_transfer_s > 8 * 1.013  # every reset fell within the download
        at_goal(ap, sc)
        stale = [k for k in svc.ticks if k.t >= t_gcs and k.decision.reason == "pose stale"]
        ages = [k.t - t_gcs for k in stale]
        return len(stale), max(ages, default=0.0)

    stale, _ = run_async(main, 120.0)
    print(f"\nMAVProxy start-up, 8 resets during the download: {stale} pose-stale ticks")
    assert stale == 0


# --------------------------------------------------------------- 8: mission download


class _Clock:
    def now(self) -> float:
        return 0.0

    def call_at(self, t: float, fn: Any) -> Any:
        class _T:
            def cancel(self) -> None:
                pass

        return _T()


def test_mission_download_takes_only_what_is_addressed_to_it() -> None:
    """A ground station's fence download (mission_type 1) or a MISSION_COUNT for another
    component on a shared link is not the mission (MAVLink mission protocol; ArduPilot
    answers each requester, GCS_Common.cpp handle_mission_request_list). (Before: the
    first MISSION_COUNT seen was taken: a fence's count became the mission's.)"""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    sent: list[Any] = []
    done: list[Any] = []
    dl = MissionDownload(
        lambda m: sent.append(m) or True,
        mav,
        _Clock(),  # type: ignore[arg-type]
        (1, 1),
        lambda pts, text: done.append((pts, text)),
        logging.getLogger("t"),
        (1, 191),
    )
    dl.start()
    fence = mavlink.MAVLink_mission_count_message(1, 191, 5, mavlink.MAV_MISSION_TYPE_FENCE)
    gcs = mavlink.MAVLink_mission_count_message(255, 190, 9, mavlink.MAV_MISSION_TYPE_MISSION)
    ours = mavlink.MAVLink_mission_count_message(1, 191, 2, mavlink.MAV_MISSION_TYPE_MISSION)
    dl.on_message(fence)
    dl.on_message(gcs)
    assert dl.ignored == 2 and not done
    dl.on_message(ours)
    for seq in (0, 1):
        other = mavlink.MAVLink_mission_item_int_message(
            255, 190, seq, 0, 16, 0, 1, 0, 0, 0, 0, 1, 1, 0.0, 0
        )
        dl.on_message(other)  # the GCS's copy: ignored
        dl.on_message(
            mavlink.MAVLink_mission_item_int_message(
                1, 191, seq, 0, 16, 0, 1, 0, 0, 0, 0, 471234567 + seq, 85000000, 0.0, 0
            )
        )
    assert done and done[0][0] == [(47.1234568, 8.5)]


# --------------------------------------------------------------------- 9: signing


def test_signing_passphrase_is_mavproxys_key(tmp_path: Path) -> None:
    """MAVProxy's `signing setup PASSPHRASE` loads SHA-256 of its first argument
    (mavproxy_signing.py passphrase_to_key of args[0]); the service derives the same
    key from a one-word passphrase file, and refuses, in one line, a passphrase with
    whitespace (MAVProxy would have keyed only its first word) or one not in ASCII.
    (Before: "correct horse battery staple" was hashed whole: a key MAVProxy never
    sets, and signed links that never come up.)"""
    path = tmp_path / "phrase"
    path.write_text("correct-horse-battery-staple\n", encoding="utf-8")
    expect = hashlib.sha256(b"correct-horse-battery-staple").digest()
    assert load_signing_passphrase(path) == expect == passphrase_key("correct-horse-battery-staple")
    for text, why in (("correct horse\n", "whitespace"), ("grüezi\n", "not ASCII")):
        path.write_text(text, encoding="utf-8")
        with pytest.raises(ValueError, match=why) as info:
            load_signing_passphrase(path)
        assert "\n" not in str(info.value)
    cfg = {"mavlink": {"signing_passphrase_file": str(path)}}
    with pytest.raises(ConfigError, match=re.escape("mavlink.signing_passphrase_file")) as err:
        Service(parse_config(cfg))
    assert "\n" not in str(err.value)


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("doc", "expected"),
    [
        ({"autopilot": {"turn_rate_max": 120}}, "autopilot.turn_rate_max: unknown key"),
        ({"autopilot": {"loop_rate_hz": 5}}, "autopilot.loop_rate_hz = 5"),
        (
            {"mavlink": {"signing_key_file": "k", "signing_passphrase_file": "p"}},
            "mavlink.signing_passphrase_file = 'p': give either it or mavlink.signing_key_file",
        ),
        (
            {"sensors": {"lidar": {"endpoint": "udpin:127.0.0.1:14550"}}},
            "sensors.lidar.endpoint = 'udpin:127.0.0.1:14550': must differ from mavlink.endpoint",
        ),
        (
            {"guidance": {"cruise_speed_m_s": 2.5}, "autopilot": {"speed_max_m_s": 2.0}},
            "guidance.cruise_speed_m_s = 2.5: the autopilot clamps GUIDED speeds",
        ),
        (
            {"autopilot": {"turn_max_g": 0.6}},
            "autopilot.turn_max_g = 0.6: ATC_TURN_MAX_G would cut turn rates the law "
            "commands (turn rate <= g x ATC_TURN_MAX_G / max(speed, 1 m/s)); set it to at "
            "least 1.29",
        ),
        (
            {"guidance": {"rate_hz": 50}},
            "guidance.rate_hz = 50: above what the autopilot streams, 0.8 x "
            "autopilot.loop_rate_hz (SCHED_LOOP_RATE) = 40 Hz",
        ),
    ],
)
def test_bad_autopilot_input_is_one_line(doc: dict[str, Any], expected: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(doc, "rover.yaml")
    text = str(info.value)
    assert "\n" not in text and text.startswith("rover.yaml: ")
    assert expected in text, text


def test_rate_ceiling_follows_the_autopilot_loop() -> None:
    """The config's guidance-rate ceiling is 0.8 x autopilot.loop_rate_hz (what
    set_message_interval accepts, GCS_Common.cpp): 40 Hz is taken on Rover's 50 Hz
    loop, 40.5 Hz is not, 50 Hz is with SCHED_LOOP_RATE 100; and a pose timeout too
    short for a reset during a transfer at that ceiling is a design warning.
    (Before: 50 Hz on a 50 Hz loop was a warning, the guidance ticking faster than the
    pose it is phase-locked to.)"""
    assert parse_config({"guidance": {"rate_hz": 40}}).guidance.rate_hz == 40
    with pytest.raises(ConfigError, match=re.escape("guidance.rate_hz = 40.5")):
        parse_config({"guidance": {"rate_hz": 40.5}})
    cfg = parse_config({"guidance": {"rate_hz": 50}, "autopilot": {"loop_rate_hz": 100}})
    assert cfg.autopilot.stream_rate_max_hz == 80
    assert sensor_warnings(cfg, report_for(cfg)) == []
    short = parse_config({"service": {"pose_timeout_s": 0.2}})
    warned = sensor_warnings(short, report_for(short))
    assert any(w.startswith("service.pose_timeout_s = 0.2 s") for w in warned), warned
    # The boundary: 9 / (0.8 x 0.28125) = 40 Hz, just what Rover's loop streams.
    edge = parse_config({"service": {"pose_timeout_s": 0.28125}})
    assert sensor_warnings(edge, report_for(edge)) == []


def test_design_prints_the_turn_g_limit() -> None:
    """`smz-rover design` prints what ATC_TURN_MAX_G must allow (core.design
    turn_accel_needed, the same function the config check uses): 1.29 g for the paper
    vehicle with the parameter file's 720 deg/s, 0.43 g with ArduPilot's 120 deg/s."""
    cfg = parse_config({})
    assert "ATC_TURN_MAX_G >= 1.29 g (autopilot.turn_max_g 1.3)" in as_text(cfg, report_for(cfg))
    ap = parse_config({"autopilot": ARDUPILOT_LIMITS})
    assert "ATC_TURN_MAX_G >= 0.43 g (autopilot.turn_max_g 0.6)" in as_text(ap, report_for(ap))


# ------------------------------------------------------------------ end to end


@pytest.mark.parametrize("limits", ["parm", "ardupilot"])
@pytest.mark.parametrize("name", ["box", "u-trap", "long-wall"])
def test_end_to_end_as_on_a_real_rover(name: str, limits: str, tmp_path: Path) -> None:
    """box, u-trap and long-wall with the autopilot's limits of the parameter file and
    with ArduPilot's defaults (r_S then +2 m), a ground station resetting the streams
    every 15 s (MAVProxy), a forward rangefinder of the autopilot streamed only in
    EXTRA3 until asked, the lidar bridge leaving frame 0: the goal, clearance >= B_S
    from the simulator's truth, no collision."""
    blocks: dict[str, Any] = {"sensors": {"rangefinders": [FRONT_RANGEFINDER]}}
    if limits == "ardupilot":
        blocks["autopilot"] = ARDUPILOT_LIMITS
    sc = _with(scenario(name), **blocks)

    async def main() -> float:
        sim, svc = await _start(sc, tmp_path)
        resets = [15.0 * k for k in range(1, int(sc.timeout_s // 15) + 1)]
        for t in resets:
            sim.at(t, gcs_stream_reset)
        ap = await _to_the_end(sim, svc, timeout=sc.timeout_s + 60.0)
        # The rangefinder asked at its rate, and again within a second of each reset
        # (one at the very end may not have been answered yet).
        asked = [(t, us) for t, msg_id, us in sim.intervals if msg_id == 132]
        assert asked and {us for _t, us in asked} == {_range_interval_us()}, asked
        for t_reset in (t for t in resets if t + 1.0 <= ap.now):
            assert any(t_reset - EPS <= t <= t_reset + 1.0 for t, _us in asked), t_reset
        return at_goal(ap, sc)

    clearance = run_async(main, 300.0)
    assert clearance >= sc.guidance.safety_margin_m
    print(f"\n{name} ({limits}): clearance {clearance:.3f} m")
