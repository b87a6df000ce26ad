"""MAVLink 2 signing between the service and the simulator, over UDP loopback.

Same key on both sides: everything is signed, the rover drives. The service requiring
signing against an unsigned simulator, or one with the wrong key: nothing is
accepted, no setpoint leaves, every rejected frame is counted. The other way round:
a signing service works with a simulator that does not require signing (with the key,
it verifies our setpoints; without, it just drives). Key-file mistakes are one line
and exit code 2.
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from svc_harness import (
    PY,
    REPO,
    ServiceRun,
    SimHarness,
    config_from,
    run_async,
    scenario,
    service_config,
    wait_until,
    within,
)

import smz_rover.sim.run as sim_run
from smz_rover.cli import main as cli_main
from smz_rover.mavlink.link import MavLink
from smz_rover.sim.autopilot import GUIDED

KEY = bytes(range(32))
WRONG_KEY = bytes(range(7, 39))


def key_file(tmp: Path, key: bytes = KEY) -> Path:
    path = tmp / "mavlink.key"
    path.write_text(key.hex() + "\n", encoding="ascii")
    return path


def sim_signing(monkeypatch: pytest.MonkeyPatch, key: bytes | None, require: bool) -> list[MavLink]:
    """Make SimHarness's simulator sign with ``key``; returns the simulator's link(s)."""
    original = sim_run.run_sim
    links: list[MavLink] = []

    async def run_sim(*args: Any, **kw: Any) -> Any:
        inner: Callable[[Any, MavLink], None] | None = kw.get("on_ready")

        def on_ready(ap: Any, link: MavLink) -> None:
            links.append(link)
            if inner is not None:
                inner(ap, link)

        kw["on_ready"] = on_ready
        return await original(*args, signing_key=key, require_signing=require, **kw)

    monkeypatch.setattr(sim_run, "run_sim", run_sim)
    return links


def record_signed(sim: SimHarness) -> list[bool]:
    """Whether each setpoint the simulator received was verified as signed."""
    signed: list[bool] = []
    received = sim._received

    def hook(ap: Any, msg: Any) -> None:
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            signed.append(bool(msg.get_signed()))
        received(ap, msg)

    sim._received = hook  # type: ignore[method-assign]
    return signed


def drive_a_little(
    tmp: Path, mavlink_cfg: dict[str, Any]
) -> tuple[SimHarness, ServiceRun, list[bool]]:
    """Lockstep: the service drives the box scenario until the rover has gone 3 m."""
    sc = scenario("box")

    async def main() -> tuple[SimHarness, ServiceRun, list[bool]]:
        sim = SimHarness(sc, lockstep_period_s=1.0 / sc.guidance.rate_hz)
        signed = record_signed(sim)
        await sim.start()
        doc = service_config(sc, f"udpout:127.0.0.1:{sim.port}")
        doc["mavlink"].update(mavlink_cfg)
        svc = ServiceRun(config_from(doc, tmp), lockstep=True)
        svc.start()
        try:
            moved = sim.when(lambda ap: ap.mode == GUIDED and ap.vehicle.east > 3.0)
            await within(moved, 40.0, "the rover driving 3 m")
        finally:
            await sim.close()
            await svc.close()
        return sim, svc, signed

    result: tuple[SimHarness, ServiceRun, list[bool]] = run_async(main, 60.0)
    return result


def test_same_key_both_sides_everything_signed_and_it_drives(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sim_links = sim_signing(monkeypatch, KEY, require=True)
    mav = {"signing_key_file": str(key_file(tmp_path)), "require_signing": True}
    _, svc, signed = drive_a_little(tmp_path, mav)
    assert svc.service is not None and svc.service.link is not None
    stats = svc.service.link.stats
    assert stats.rx_msgs > 100 and not stats.rx_bad
    # The simulator requires signing: each setpoint it took was signed with the key.
    assert signed and all(signed)
    assert sim_links and not sim_links[0].stats.rx_bad


def test_signing_service_with_a_simulator_that_does_not_require_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The simulator has the key (so it can tell us signed frames) but accepts anything.
    sim_signing(monkeypatch, KEY, require=False)
    mav = {"signing_key_file": str(key_file(tmp_path))}
    _, svc, signed = drive_a_little(tmp_path, mav)
    assert signed and all(signed)
    # Without the key at all it still works: our signed frames are plain MAVLink 2 to it.
    monkeypatch.undo()
    sim_signing(monkeypatch, None, require=False)
    _, svc, signed = drive_a_little(tmp_path, mav)
    assert signed and not any(signed)  # received, not verifiable without the key
    assert svc.service is not None and svc.service.counters.setpoints > 20


@pytest.mark.parametrize(("sim_key", "reason"), [(None, "unsigned"), (WRONG_KEY, "bad_signature")])
def test_required_signing_rejects_an_unsigned_or_wrongly_signed_autopilot(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sim_key: bytes | None, reason: str
) -> None:
    """Real time (a lockstep simulator would wait for our rejected TIMESYNC replies)."""
    sim_signing(monkeypatch, sim_key, require=False)
    sc = scenario("box")

    async def main() -> None:
        sim = SimHarness(sc)
        await sim.start()
        doc = service_config(sc, f"udpout:127.0.0.1:{sim.port}")
        doc["mavlink"].update(
            {"signing_key_file": str(key_file(tmp_path)), "require_signing": True}
        )
        svc = ServiceRun(config_from(doc, tmp_path))
        service = svc.start()
        try:
            await wait_until(
                lambda: service.link is not None and service.link.stats.rx_bad[reason] >= 60,
                20.0,
                f"60 frames rejected as {reason}",
            )
            # ... and the simulator has heard the service all along (it is not deaf).
            assert sim.ap is not None and sim.ap.peer_seen
        finally:
            await sim.close()
            await svc.close()
        assert service.link is not None
        stats = service.link.stats
        assert stats.rx_msgs == 0, "a frame got through"
        assert set(stats.rx_bad) == {reason}
        assert not service.ap.up and service.counters.setpoints == 0
        assert service.counters.stops == 0
        assert sim.setpoints == [], "a setpoint reached the autopilot"
        assert all(k.decision.reason == "autopilot link down" for k in svc.ticks)
        assert service.status()["counters"]["rx_bad"][reason] == stats.rx_bad[reason]

    run_async(main, 60.0)


KEY_MISTAKES = [
    ({"signing_key_file": "{tmp}/missing.key"}, "mavlink.signing_key_file", "cannot read"),
    ({"signing_key_file": "{tmp}/short.key"}, "mavlink.signing_key_file", "got 10 bytes"),
    ({"signing_key_file": "{tmp}/nothex.key"}, "mavlink.signing_key_file", "got 65 bytes"),
    ({"require_signing": True}, "mavlink.require_signing = True", "signing_key_file"),
]


@pytest.mark.parametrize(("mav", "key", "rule"), KEY_MISTAKES)
def test_key_file_mistakes_are_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], mav: dict[str, Any], key: str, rule: str
) -> None:
    (tmp_path / "short.key").write_bytes(b"0123456789")
    (tmp_path / "nothex.key").write_text("z" * 64 + "\n")
    mav = {k: v.format(tmp=tmp_path) if isinstance(v, str) else v for k, v in mav.items()}
    cfg = tmp_path / "service.yaml"
    cfg.write_text(yaml.safe_dump({"mavlink": mav}))
    assert cli_main(["run", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"smz-rover: error: {cfg}: {key}") and rule in err, err


def test_a_missing_key_file_stops_the_real_process_with_exit_2(tmp_path: Path) -> None:
    cfg = tmp_path / "service.yaml"
    cfg.write_text(f"mavlink: {{signing_key_file: {tmp_path}/none.key}}\n")
    proc = subprocess.run(
        [PY, "-m", "smz_rover", "run", "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        cwd=REPO,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "cannot read" in proc.stderr, proc.stderr
