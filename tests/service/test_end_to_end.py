"""End to end, as separate processes: ``smz-rover run`` drives ``smz-rover sim`` through
scenario files with obstacles, over UDP and over a serial line (a bridged pty pair).

Both processes run in lockstep (the simulator is the master of time), so a 60 s
scenario takes a couple of seconds. What counts is measured by the simulator and read
from its truth CSV: clearance >= B_S, max |w| / w_max <= 1 from the actual (lagged)
wheel speeds, no collision, and the rover at the goal, in HOLD (service.on_end).
"""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import pytest
from svc_harness import (
    PtyPair,
    distance_to_goal,
    free_udp_port,
    process,
    read_truth_csv,
    scenario,
    service_config,
    smz_rover_cmd,
    tail,
    write_config,
)

SCENARIOS = ["box", "u-trap", "corridor-pillar"]
WALL_TIMEOUT_S = 120.0  # per run, generous for a slow CI machine


def _run(name: str, tmp_path: Path, service_ep: str, sim_ep: str) -> None:
    sc = scenario(name)
    rate = sc.guidance.rate_hz
    cfg_path = write_config(service_config(sc, service_ep), tmp_path / "service.yaml")
    truth = tmp_path / "truth.csv"
    svc_log, sim_log = tmp_path / "service.log", tmp_path / "sim.log"
    run_cmd = smz_rover_cmd("run", "--config", str(cfg_path), "--lockstep")
    sim_cmd = smz_rover_cmd(
        "sim",
        "--scenario",
        str(Path("sitl/scenarios") / f"{name}.yaml"),
        "--connect",
        sim_ep,
        "--lockstep",
        f"{rate:g}",
        "--duration",
        f"{sc.timeout_s:g}",
        "--truth-csv",
        str(truth),
    )
    with process(run_cmd, svc_log) as svc, process(sim_cmd, sim_log) as sim:
        try:
            sim_rc = sim.wait(timeout=WALL_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"simulator still running after {WALL_TIMEOUT_S} s\n{tail(sim_log)}")
        assert svc.poll() is None, f"the service died\n{tail(svc_log)}"
        svc.send_signal(signal.SIGTERM)
        svc_rc = svc.wait(timeout=10)
    logs = f"--- service\n{tail(svc_log)}\n--- sim\n{tail(sim_log)}"
    assert sim_rc == 0, logs
    assert svc_rc == 0, logs
    got = read_truth_csv(truth, sc.vehicle.wheel_speed_max_rad_s)
    b_s = sc.guidance.safety_margin_m
    assert not got.collided, logs
    assert got.min_clearance_m >= b_s, f"clearance {got.min_clearance_m:.3f} m < B_S = {b_s} m"
    assert got.max_wheel_ratio <= 1.0, f"wheel ratio {got.max_wheel_ratio:.4f} > 1"
    to_goal = distance_to_goal(sc, got.final_north, got.final_east)
    assert to_goal <= sc.guidance.goal_tolerance_m + 0.2, f"{to_goal:.2f} m from the goal\n{logs}"
    assert got.final_mode == "HOLD", logs  # service.on_end: hold, asked by the service
    assert "driving" in svc_log.read_text(), logs


@pytest.mark.parametrize("name", SCENARIOS)
def test_udp(name: str, tmp_path: Path) -> None:
    port = free_udp_port()
    _run(name, tmp_path, f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{port}")


@pytest.mark.parametrize("name", SCENARIOS)
def test_serial(name: str, tmp_path: Path) -> None:
    pair = PtyPair()
    try:
        service_dev, sim_dev = pair.paths
        _run(name, tmp_path, f"serial:{service_dev}:921600", f"serial:{sim_dev}:921600")
        # The bytes really went through the line, both ways.
        assert min(pair.bytes) > 10_000, pair.bytes
    finally:
        pair.close()
