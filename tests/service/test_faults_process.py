"""Issue 8: the service process is SIGKILLed while the rover moves and restarted as
systemd's policy would (``systemd/smz-rover.service``: Restart=on-failure after
RestartSec). Real time: the service is a process, and the vehicle's 3 s GUIDED timeout has
to run on a clock while nobody sends setpoints.
"""

from __future__ import annotations

import asyncio
import configparser
import os
import signal
from pathlib import Path

from svc_harness import (
    EPS,
    REPO,
    SimHarness,
    at_goal,
    free_udp_port,
    run_async,
    service_config,
    smz_rover_cmd,
    tail,
    within,
    write_config,
)

from smz_rover.sim.autopilot import GUIDED, GUIDED_TIMEOUT_S, HOLD, Autopilot
from smz_rover.world.model import parse_scenario

PILLAR = {
    "name": "short-pillar",
    "start": {"north": 0.0, "east": 0.0, "heading_deg": 90},
    "path": {"waypoints": [[0, 0], [0, 14]]},
    "world": {"obstacles": [{"circle": {"center": [0.3, 10.0], "radius": 0.5}}]},
    "timeout_s": 40,
}
MOTOR_SETTLE_S = 0.4


def _unit_restart_policy() -> tuple[str, float]:
    """Restart= and RestartSec= (seconds) of the shipped unit file."""
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str  # type: ignore[assignment,method-assign]  # keys are case-sensitive
    unit.read(REPO / "systemd" / "smz-rover.service", encoding="utf-8")
    restart_sec = unit["Service"]["RestartSec"].strip()
    assert restart_sec.endswith("s") and restart_sec[:-1].replace(".", "", 1).isdigit()
    return unit["Service"]["Restart"].strip(), float(restart_sec[:-1])


def _driving(ap: Autopilot) -> bool:
    return ap.mode == GUIDED and ap.armed and ap.vehicle.speed > 1.0


def test_sigkill_while_moving_then_restart_takes_over(tmp_path: Path) -> None:
    """kill -9 of a driving service: the vehicle's own GUIDED timeout (3 s, fixed in
    Rover/mode_guided.cpp) stops it (truth: wheels at rest within 3 s + the motor lag
    of the last setpoint). A new process, started once that timeout has passed (systemd's
    RestartSec=1s would restart it sooner: then the new process takes over and the rover
    coasts on its last setpoint until it does), sends no motion setpoint before it has
    the link, pose and scans of after its start, and drives to the goal."""
    restart, restart_sec = _unit_restart_policy()
    assert restart == "on-failure"  # SIGKILL is an unclean exit: on-failure restarts
    sc = parse_scenario(PILLAR)
    port = free_udp_port()
    cfg_path = write_config(
        service_config(sc, f"udpin:127.0.0.1:{port}"), tmp_path / "service.yaml"
    )
    logs = [tmp_path / "service-1.log", tmp_path / "service-2.log"]

    async def spawn(log: Path) -> asyncio.subprocess.Process:
        with log.open("wb") as out:
            return await asyncio.create_subprocess_exec(
                *smz_rover_cmd("run", "--config", str(cfg_path)), stdout=out, stderr=out
            )

    async def main() -> None:
        sim = SimHarness(sc, endpoint=f"udpout:127.0.0.1:{port}")
        procs = [await spawn(logs[0])]
        try:
            await sim.start()
            ap = sim.ap
            assert ap is not None
            t_kill = await within(
                sim.when(_driving, lambda ap: os.kill(procs[0].pid, signal.SIGKILL)),
                30.0,
                "the rover driving",
            )
            rc = await within(procs[0].wait(), 5.0, "the killed process to exit")
            assert rc == -signal.SIGKILL, tail(logs[0])
            t_exit = ap.now
            # systemd: Restart=on-failure, RestartSec after the exit (simulation time
            # is real time here).
            delay = max(restart_sec, GUIDED_TIMEOUT_S + 1.0)
            await within(sim.at(t_exit + delay, lambda ap: None), 10.0, "RestartSec")
            t_restart = ap.now
            procs.append(await spawn(logs[1]))
            await within(sim.when(lambda ap: ap.mode == HOLD and ap.armed), 60.0, "the goal")
            await sim.close()
        finally:
            for p in procs:
                if p.returncode is None:
                    p.terminate()
                    await p.wait()

        # Old process: its last setpoint reached the vehicle before the kill.
        old = [sp for sp in sim.setpoints if sp.t < t_restart]
        assert old and old[-1].t <= t_kill + 0.1, "setpoints after the kill"
        last_rx = old[-1].t
        # The vehicle's own failsafe, in the truth: the 3 s GUIDED timeout, then wheels at rest.
        timeout_texts = [t for t, text in ap.statustexts if "last 3secs, stopping" in text]
        t_timeout = next(t for t in timeout_texts if t > last_rx)
        assert abs(t_timeout - (last_rx + GUIDED_TIMEOUT_S)) <= 0.01
        w_max = sc.vehicle.wheel_speed_max_rad_s
        still = next(
            r.t
            for r in ap.truth
            if r.t > t_timeout and max(abs(r.w_left), abs(r.w_right)) < 0.02 * w_max
        )
        assert still - t_timeout <= MOTOR_SETTLE_S
        new = [sp for sp in sim.setpoints if sp.t >= t_restart]
        assert new, tail(logs[1])
        stopped = [r for r in ap.truth if still <= r.t <= new[0].t]
        assert max(max(abs(r.w_left), abs(r.w_right)) for r in stopped) < 0.02 * w_max

        # New process: nothing in motion before it had a heartbeat, pose and scan sent
        # after it started, and the vehicle in GUIDED + armed.
        first_motion = next(sp for sp in new if sp.motion)
        fresh = max(
            sim.first_sent_after(k, t_restart)
            for k in ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "OBSTACLE_DISTANCE")
        )
        assert first_motion.t >= fresh - EPS
        assert all(not sp.motion for sp in new if sp.t < first_motion.t)
        assert first_motion.mode == GUIDED and first_motion.armed
        up = [t for t, text in sim.texts if t >= t_restart and "link up" in text]
        assert up and up[0] <= first_motion.t
        # ... and reaches the goal, clear of the pillar.
        clearance = at_goal(ap, sc)
        assert clearance >= sc.guidance.safety_margin_m
        print(
            f"\nFAULT sigkill: t_kill={t_kill:.3f}, last setpoint {last_rx:.3f}, "
            f"GUIDED timeout stop {t_timeout:.3f} (+{t_timeout - last_rx:.3f} s), wheels at rest "
            f"{still:.3f} (+{still - t_timeout:.3f} s), exit {t_exit:.3f}, restart "
            f"{t_restart:.3f} (RestartSec={restart_sec:g}), first setpoint {new[0].t:.3f}, "
            f"first motion {first_motion.t:.3f} ({first_motion.t - fresh:.3f} s after fresh "
            f"data), min clearance {clearance:.3f} m"
        )

    run_async(main, 90.0)
