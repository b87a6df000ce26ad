"""A mistake in the config file ends in one clear line on stderr and exit code 2, for
``smz-rover run --config FILE`` and ``smz-rover check-config FILE``, before anything is
opened: no traceback, no log noise, and systemd's RestartPreventExitStatus=2 holds."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from svc_harness import REPO, smz_rover_cmd

# kind -> (file text or None for a missing file, text the line must contain)
MISTAKES: dict[str, tuple[str | None, str]] = {
    "yaml syntax": ("guidance: {rate_hz: 20\nservice: [\n", "line"),
    "unknown key": ("guidance:\n  rate_hzz: 20\n", "guidance.rate_hzz: unknown key"),
    "out of range": ("guidance:\n  rate_hz: 500\n", "guidance.rate_hz = 500"),
    "bad choice": ("service:\n  engage: sometimes\n", "service.engage"),
    "wrong type": ("vehicle:\n  wheel_radius_m: big\n", "vehicle.wheel_radius_m"),
    "inadmissible gains": ("guidance:\n  cruise_speed_m_s: 5.0\n", "u_max"),
    "min above max": ("sensors:\n  lidar:\n    min_range_m: 20\n", "sensors.lidar.min_range_m"),
    "not a mapping": ("- 1\n- 2\n", "top level must be a mapping"),
    "missing file": (None, "cannot read"),
    "bad endpoint": ("mavlink:\n  endpoint: udpin:localhost\n", "mavlink.endpoint"),
}
# Found by the service when it starts (the file's content is not the schema's business).
RUN_ONLY: dict[str, tuple[str | None, str]] = {
    "unreadable signing key": (
        "mavlink:\n  signing_key_file: /nonexistent/key\n",
        "mavlink.signing_key_file",
    ),
}


def _file(tmp_path: Path, kind: str, text: str | None) -> Path:
    path = tmp_path / (kind.replace(" ", "-") + ".yaml")
    if text is not None:
        path.write_text(text, encoding="utf-8")
    return path


def _cases(tmp_path: Path) -> list[tuple[str, list[str], str]]:
    cases = []
    for kind, (text, expect) in MISTAKES.items():
        path = str(_file(tmp_path, kind, text))
        cases.append((f"run, {kind}", smz_rover_cmd("run", "--config", path), expect))
        cases.append((f"check-config, {kind}", smz_rover_cmd("check-config", path), expect))
    for kind, (text, expect) in RUN_ONLY.items():
        path = str(_file(tmp_path, kind, text))
        cases.append((f"run, {kind}", smz_rover_cmd("run", "--config", path), expect))
    return cases


def test_config_errors_one_line_exit_2(tmp_path: Path) -> None:
    cases = _cases(tmp_path)
    # All at once: each is a fresh interpreter, and waiting for them in turn is slow.
    procs = [
        (
            name,
            expect,
            subprocess.Popen(
                cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            ),
        )
        for name, cmd, expect in cases
    ]
    failures = []
    for name, expect, proc in procs:
        out, err = proc.communicate(timeout=60)
        lines = [line for line in err.splitlines() if line.strip()]
        ok = (
            proc.returncode == 2
            and len(lines) == 1
            and lines[0].startswith("smz-rover: error: ")
            and expect in lines[0]
            and "Traceback" not in err
        )
        if not ok:
            failures.append(f"{name}: rc={proc.returncode} stderr={err!r} stdout={out[-200:]!r}")
    assert not failures, "\n".join(failures)


def test_a_good_config_passes_check_config(tmp_path: Path) -> None:
    path = tmp_path / "good.yaml"
    path.write_text("mavlink:\n  endpoint: serial:/dev/ttyAMA0:921600\n", encoding="utf-8")
    res = subprocess.run(
        smz_rover_cmd("check-config", str(path)), cwd=REPO, capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    assert f"{path}: ok" in res.stdout


@pytest.mark.parametrize("kind", sorted(RUN_ONLY))
def test_service_raises_config_error_before_opening_anything(tmp_path: Path, kind: str) -> None:
    """The same mistakes, in process: Service() itself refuses, with the key named."""
    from smz_rover.config import ConfigError, load_config
    from smz_rover.service.daemon import Service

    text, expect = RUN_ONLY[kind]
    cfg = load_config(_file(tmp_path, kind, text))
    with pytest.raises(ConfigError, match=expect.replace(".", r"\.")):
        Service(cfg)
