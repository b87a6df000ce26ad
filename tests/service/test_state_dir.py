"""The state directory: `smz-rover run` writes status.json there, and nothing anywhere else.

The real service process runs against the simulator with a Python audit hook that
records every file opened for writing, created, renamed, removed or re-moded; at exit
every path must be inside ``service.state_dir`` (serial ttys under /dev excepted).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import signal
import subprocess
from pathlib import Path
from typing import Any

import yaml
from mcap.reader import make_reader
from svc_harness import (
    PY,
    REPO,
    SimHarness,
    process,
    run_async,
    scenario,
    service_config,
    tail,
    wait_until,
    write_config,
)

from smz_rover.config import Config
from smz_rover.service.statefile import STATUS_FILE, StateWriter

# Runs the CLI with an audit hook installed before anything of smz_rover is imported.
AUDITED_CLI = r"""
import atexit, json, os, sys
WRITE = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_TRUNC
EVENTS = {"os.rename", "os.remove", "os.rmdir", "os.mkdir", "os.symlink", "os.link",
          "os.truncate", "os.chmod", "os.chown", "os.utime", "shutil.rmtree",
          "shutil.copyfile", "shutil.move", "tempfile.mkstemp", "tempfile.mkdtemp"}
seen = []
def name(p):
    return os.path.abspath(os.fsdecode(p)) if isinstance(p, (str, bytes, os.PathLike)) else repr(p)
def hook(event, args):
    if event == "open":
        path, mode, flags = args
        if (isinstance(mode, str) and any(c in mode for c in "wax+")) or (
            isinstance(flags, int) and flags & WRITE
        ):
            seen.append([event, name(path)])
    elif event in EVENTS:
        seen.append([event] + [name(a) for a in args[:2] if not isinstance(a, int)])
sys.addaudithook(hook)
atexit.register(lambda: sys.stderr.write("AUDIT " + json.dumps(seen) + "\n"))
from smz_rover.cli import main
sys.exit(main(sys.argv[1:]))
"""


def audit_lines(log: Path) -> list[list[str]]:
    for line in log.read_text(errors="replace").splitlines():
        if line.startswith("AUDIT "):
            records: list[list[str]] = json.loads(line[6:])
            return records
    raise AssertionError(f"no AUDIT line in the service's output:\n{tail(log)}")


def open_for_writing(pid: int) -> list[str]:
    """The regular files process ``pid`` has open for writing (/proc/PID/fd, fdinfo's
    flags): what it writes now, whoever's code opened them."""
    out = []
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
            with open(f"/proc/{pid}/fdinfo/{fd}", encoding="ascii") as fh:
                flags = next(int(ln.split()[1], 8) for ln in fh if ln.startswith("flags:"))
        except (OSError, StopIteration):
            continue  # closed meanwhile (fdinfo's flags are octal)
        if target.startswith("/") and flags & os.O_ACCMODE != os.O_RDONLY:
            out.append(target)
    return out


_NOT_THE_SERVICES = {".git", ".venv", "__pycache__", ".pytest_cache", ".mypy_cache", ".ruff_cache"}


def tree(root: Path) -> set[tuple[str, int, int]]:
    """(path, size, mtime) of every file below ``root`` (caches of the test run and
    the repository's git and venv aside)."""
    found = set()
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if d not in _NOT_THE_SERVICES]
        for name in files:
            path = os.path.join(folder, name)
            with contextlib.suppress(OSError):
                st = os.stat(path)
                found.add((path, st.st_size, st.st_mtime_ns))
    return found


def test_the_service_writes_only_its_state_directory(tmp_path: Path) -> None:
    """The audit hook sees Python's writes; the files the process holds open for
    writing and the file trees around it (home, temporary directory, the repository)
    catch what native code writes. Broken on purpose: the service's MCAP sink given a
    path in $HOME (service/cli.py) fails the open-files check, which the audit hook
    alone passes (the SDK's writer opens its file in Rust)."""
    sc = scenario("box")
    state = tmp_path / "state"  # not created: the service makes it (systemd would)
    log = tmp_path / "service.log"
    elsewhere = tmp_path / "env"
    writing: list[str] = []

    async def main() -> None:
        sim = SimHarness(sc)
        await sim.start()
        doc = service_config(
            sc,
            f"udpout:127.0.0.1:{sim.port}",
            service={"state_dir": str(state), "state_interval_s": 1.0},
        )
        # Recording on: the .tlog (and the MCAP) inside the state directory too.
        doc["record"] = {"tlog": "logs/flight.tlog", "mcap": "logs/flight.mcap"}
        cfg = write_config(doc, tmp_path / "service.yaml")
        # No .pyc writes: under systemd the venv is read-only (ProtectSystem=strict).
        # Home and temporary directories inside tmp_path, so that the tree below shows
        # anything written there by code the audit hook does not see.
        env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
        for var in ("HOME", "TMPDIR", "XDG_CACHE_HOME", "XDG_DATA_HOME", "XDG_STATE_HOME"):
            env[var] = str(elsewhere / var.lower())
            os.makedirs(env[var])
        args = [PY, "-c", AUDITED_CLI, "run", "--config", str(cfg)]
        with process(args, log, env=env) as proc:
            try:

                def written_while_driving() -> bool:
                    try:
                        data = json.loads((state / STATUS_FILE).read_text())
                    except (OSError, ValueError):
                        return False  # not there yet (it is replaced atomically)
                    return bool(data["status"]["counters"]["setpoints"] > 0)

                await wait_until(
                    lambda: (
                        proc.poll() is not None
                        or (
                            sum(sp.motion for sp in sim.setpoints) >= 20 and written_while_driving()
                        )
                    ),
                    40.0,
                    "the service driving and a periodic status.json",
                )
                assert proc.poll() is None, tail(log)
                writing.extend(open_for_writing(proc.pid))
                proc.send_signal(signal.SIGTERM)
                code = await asyncio.to_thread(proc.wait, 10)
            finally:
                await sim.close()
        assert code == 0, tail(log)

    before = tree(tmp_path) | tree(REPO)
    run_async(main, 90.0)
    # What native code wrote (the Foxglove SDK's MCAP writer is Rust: no audit event):
    # the files the process held open for writing while driving, and every file that
    # appeared or changed under tmp_path (its home and temporary directories too) and
    # the repository it ran in, are in the state directory.
    state_prefix = str(state) + os.sep
    # stdout and stderr are the journal (here the log file the harness gave them)
    held = [p for p in writing if not (p.startswith((state_prefix, "/dev/")) or p == str(log))]
    assert held == [], held
    assert f"{state}/logs/flight.mcap" in writing, writing  # the check sees native writes
    after = tree(tmp_path) | tree(REPO)
    changed = {p for p in after - before if not p[0].startswith(state_prefix)}
    ours = {str(log), str(tmp_path / "service.yaml")}  # the test's own files
    assert {p[0] for p in changed} <= ours, sorted(changed)

    records = audit_lines(log)
    inside = str(state)
    outside = [
        r
        for r in records
        for path in r[1:]
        if not (path == inside or path.startswith(inside + os.sep) or path.startswith("/dev/"))
    ]
    assert outside == [], outside
    # The hook saw the writes (not vacuous): the directory, the temporary file, renames.
    assert ["os.mkdir", inside] in records
    assert ["os.rename", f"{inside}/.status.json.tmp", f"{inside}/{STATUS_FILE}"] in records
    # The recorder's writes went through the hook too (the MCAP is written by the
    # Foxglove SDK's native code, which Python's audit hook does not see: its path is
    # the config's, checked to be inside state_dir, and it is found there).
    assert ["open", f"{inside}/logs/flight.tlog"] in records
    assert ["os.mkdir", f"{inside}/logs"] in records
    assert sorted(p.name for p in state.iterdir()) == ["logs", STATUS_FILE]  # no temporary
    assert sorted(p.name for p in (state / "logs").iterdir()) == ["flight.mcap", "flight.tlog"]
    assert (state / "logs" / "flight.tlog").stat().st_size > 0
    with (state / "logs" / "flight.mcap").open("rb") as fh:  # finished at SIGTERM
        assert make_reader(fh).get_summary() is not None
    final = json.loads((state / STATUS_FILE).read_text())
    assert final["running"] is False and final["exit_code"] == 0
    assert final["pid"] > 0 and final["schema"] == 1
    assert final["status"]["counters"]["setpoints"] > 0
    assert final["status"]["vehicle_id"] == Config().vehicle_id


def test_status_json_is_strict_json_and_a_bad_directory_only_warns(
    tmp_path: Path, caplog: Any
) -> None:
    status = {"rate": math.nan, "nested": {"x": [math.inf, 1.0]}, "n": 3}
    writer = StateWriter(str(tmp_path / "s"), lambda: status)
    assert writer.write(writer.document(running=True))
    doc = json.loads((tmp_path / "s" / STATUS_FILE).read_text())  # strict: no NaN token
    assert doc["status"] == {"rate": None, "nested": {"x": [None, 1.0]}, "n": 3}
    # A state directory that cannot be made (its parent is a file): warned once,
    # counted, and the caller carries on.
    (tmp_path / "file").write_text("")
    broken = StateWriter(str(tmp_path / "file" / "state"), lambda: status)
    # On smz_rover's logger itself: other tests quiet it (setLevel(ERROR)) for their runs.
    with caplog.at_level(logging.WARNING, logger="smz_rover"):
        assert not broken.write(broken.document(running=True))
        assert not broken.write(broken.document(running=True))
    assert broken.failures == 2
    assert sum("cannot write" in r.getMessage() for r in caplog.records) == 1


def test_embedded_services_write_nothing(tmp_path: Path) -> None:
    """Only `smz-rover run` keeps a state directory: the scenario runner (state_dir
    ".") must not litter the working directory."""
    out = tmp_path / "out"
    proc = subprocess.run(
        [PY, "-m", "smz_rover", "scenario", "run", str(REPO / "sitl/scenarios/box.yaml"),
         "--out", str(out)],
        capture_output=True, text=True, timeout=120, check=False, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert not (tmp_path / STATUS_FILE).exists()
    assert not list(out.glob("**/" + STATUS_FILE))


def test_the_systemd_unit_agrees_with_the_default_state_dir() -> None:
    unit: dict[str, list[str]] = {}
    for line in (REPO / "systemd" / "smz-rover.service").read_text().splitlines():
        if "=" in line and not line.startswith("#"):
            key, _, value = line.partition("=")
            unit.setdefault(key.strip(), []).append(value.strip())
    default = yaml.safe_load((REPO / "config" / "default.yaml").read_text())
    state_dir = default["service"]["state_dir"]
    assert state_dir == Config().service.state_dir == "/var/lib/" + unit["StateDirectory"][0]
    assert unit["WorkingDirectory"] == [state_dir]  # a relative state_dir lands there too
    # Everything else is read-only: no extra writable paths.
    assert unit["ProtectSystem"] == ["strict"] and "ReadWritePaths" not in unit
