"""Small things a user trips over: output folders, the B_S printed, progress lines,
moving obstacles in trajectory.png, what the demo prints."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from smz_rover.cli import main
from smz_rover.scenario.batch import progress_line
from smz_rover.scenario.plots import obstacle_track
from smz_rover.scenario.runner import TLOG_FILE
from smz_rover.world.model import parse_scenario

REPO = Path(__file__).resolve().parents[2]
BOX = REPO / "sitl" / "scenarios" / "box.yaml"


def _unwritable(tmp_path: Path) -> list[Path]:
    """Folders that cannot be made: below a file, and a file itself. (Permissions do
    not stop root, who runs CI containers; a file in the way stops everyone.)"""
    blocker = tmp_path / "file"
    blocker.write_text("")
    return [blocker / "out", blocker]


@pytest.mark.parametrize(
    "command",
    [
        ["scenario", "run", str(BOX), "--no-plot"],
        ["scenario", "batch", str(BOX), "--no-plot", "--jobs", "1"],
        ["soak", "--minutes", "1", "--long-minutes", "0"],
    ],
    ids=["run", "batch", "soak"],
)
def test_an_output_folder_that_cannot_be_written_is_one_line_before_the_run(
    command: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for out in _unwritable(tmp_path):
        t0 = time.perf_counter()
        assert main([*command, "--out", str(out)]) == 2
        err = capsys.readouterr()
        (line,) = err.err.strip().splitlines()
        assert line.startswith(f"smz-rover: error: --out {out}: ")
        assert err.out == ""  # nothing ran: no summary, no table
        assert time.perf_counter() - t0 < 5.0  # refused up front, not after a run


def test_scenario_run_prints_the_b_s_it_used(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A --config with B_S 0.37 and a scenario that does not set it: the run uses 0.37
    and says so (it used to print the scenario model's default 0.5)."""
    base = tmp_path / "base.yaml"
    base.write_text(yaml.safe_dump({"guidance": {"safety_margin_m": 0.37}}))
    out = tmp_path / "out"
    args = ["scenario", "run", str(BOX), "--config", str(base), "--out", str(out), "--no-plot"]
    assert main([*args, "--no-record"]) == 0
    printed = capsys.readouterr().out
    assert "(B_S 0.37)" in printed, printed
    assert "mavlink.tlog" not in printed and not (out / TLOG_FILE).exists()


def test_the_batch_progress_keeps_its_line_on_a_terminal_and_is_plain_in_a_log() -> None:
    """Broken on purpose: padding to a fixed 120 columns (the old code) on an 80-column
    terminal wraps, and a carriage return then rewrites only the wrapped tail."""
    res = {"name": "a-very-long-scenario-name-" * 4, "outcome": "reached"}
    for columns in (40, 80, 200):
        line = progress_line(3, 10, res, 12.5, columns)
        assert line.startswith("\r") and "\n" not in line
        assert len(line) - 1 == columns - 1  # exactly the width less the last column
    assert progress_line(10, 10, res, 20.0, 80).endswith("\n")  # the bar ends its line
    logged = progress_line(3, 10, res, 12.5, 0)
    assert "\r" not in logged and logged.endswith("\n") and logged.count("\n") == 1
    assert res["name"] in logged  # a log line is never cut


def test_moving_obstacles_are_drawn_along_their_tracks() -> None:
    sc = parse_scenario(
        {
            "name": "t",
            "path": {"waypoints": [[0, 0], [0, 10]]},
            "world": {
                "obstacles": [
                    {"circle": {"center": [-5, 5], "radius": 0.5}, "velocity": [1.0, 0.0]},
                    {
                        "circle": {"center": [5, 5], "radius": 0.5},
                        "velocity": [0.0, 1.0],
                        "appear_s": 2.0,
                        "vanish_s": 6.0,
                    },
                    {"circle": {"center": [3, 3], "radius": 0.5}},
                ]
            },
        }
    )
    moving, timed, still = sc.world.obstacles
    times = obstacle_track(moving, 12.0)
    assert times[0] == 0.0 and times[-1] == 12.0 and len(times) > 2  # to the run's end
    assert obstacle_track(timed, 12.0)[0] == 2.0
    assert obstacle_track(timed, 12.0)[-1] == 6.0  # until it vanished
    assert obstacle_track(still, 12.0) == [0.0]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_demo_prints_its_zenoh_endpoint_and_a_subscriber(tmp_path: Path) -> None:
    short = tmp_path / "short.yaml"
    short.write_text(
        yaml.safe_dump({"name": "short", "path": {"waypoints": [[0, 0], [0, 3]]}, "timeout_s": 20})
    )
    out = tmp_path / "rec"
    cmd = [sys.executable, "-m", "smz_rover", "demo", "--scenario", str(short), "--out", str(out),
           "--http-port", str(_free_port())]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False, cwd=REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    zenoh = next(ln for ln in lines if ln.startswith("zenoh: tcp/127.0.0.1:"))
    endpoint = zenoh.split()[1].rstrip(",")
    assert f"  python -m smz_rover.telemetry.echo --connect {endpoint}" in lines
    assert any(ln.startswith("dashboard: http://127.0.0.1:") for ln in lines)
    assert f"recording MAVLink to {out.resolve() / TLOG_FILE}" in lines
    assert (out / TLOG_FILE).stat().st_size > 0


def test_trajectory_png_draws_a_moving_obstacle_where_it_was() -> None:
    """The patches drawn (not only the instants chosen): a moving circle at its centre
    plus velocity x t for each instant, from its start to the end of the run, the
    last one solid; a static one once, where it stands. Broken on purpose: drawing
    every snapshot at the start position (the old code) fails this."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from smz_rover.scenario.plots import _draw_obstacles

    sc = parse_scenario(
        {
            "name": "t",
            "path": {"waypoints": [[0, 0], [0, 10]]},
            "world": {
                "obstacles": [
                    {"circle": {"center": [-5, 5], "radius": 0.5}, "velocity": [1.0, 0.5]},
                    {"circle": {"center": [3, 3], "radius": 0.4}},
                ]
            },
        }
    )
    fig, ax = plt.subplots()
    try:
        _draw_obstacles(ax, sc.world.obstacles, 12.0)
        circles = [p for p in ax.patches if isinstance(p, Circle)]
    finally:
        plt.close(fig)
    moving = [c for c in circles if c.get_radius() == 0.5]
    still = [c for c in circles if c.get_radius() == 0.4]
    times = obstacle_track(sc.world.obstacles[0], 12.0)
    # (x, y) = (east, north): the start (5, -5) moved by (0.5, 1.0) m/s
    drawn = [v for c in moving for v in c.center]
    assert drawn == pytest.approx([v for t in times for v in (5 + 0.5 * t, -5 + 1.0 * t)])
    assert moving[-1].center == pytest.approx((11.0, 7.0))  # at the end of the run
    assert moving[-1].get_alpha() == 1.0 and moving[0].get_alpha() < 1.0
    assert [tuple(c.center) for c in still] == [(3, 3)]


def test_the_subscriber_command_the_demo_prints_receives_its_telemetry(tmp_path: Path) -> None:
    """Run the command the demo prints, as printed, while the demo drives: it prints
    the rover's telemetry (``KEY JSON`` lines under smz/rover1/). Broken on purpose: an
    endpoint printed with another port than the session listens on gets nothing."""
    import json
    import os
    import shlex

    long = tmp_path / "long.yaml"
    long.write_text(
        yaml.safe_dump({"name": "long", "path": {"waypoints": [[0, 0], [0, 60]]}, "timeout_s": 90})
    )
    cmd = [sys.executable, "-m", "smz_rover", "demo", "--scenario", str(long), "--no-record",
           "--http-port", str(_free_port())]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    demo = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=REPO, env=env, start_new_session=True)  # fmt: skip
    try:
        assert demo.stdout is not None
        command = None
        printed = []
        for line in demo.stdout:
            printed.append(line)
            if line.startswith("  python -m smz_rover.telemetry.echo "):
                command = shlex.split(line)
                break
        assert command is not None, "".join(printed)
        command[0] = sys.executable  # the printed "python" is this interpreter
        echo = subprocess.run([*command, "--count", "5"], capture_output=True, text=True,
                              timeout=30, check=False, cwd=REPO)  # fmt: skip
        assert echo.returncode == 0, echo.stderr
        samples = [ln.split(" ", 1) for ln in echo.stdout.splitlines()]
        assert len(samples) == 5
        assert all(key.startswith("smz/rover1/") for key, _ in samples), samples
        for _, text in samples:
            json.loads(text)
    finally:
        if demo.poll() is None:
            demo.terminate()
        demo.wait(timeout=30)


class _Stream:
    """A stand-in for stderr: a terminal or not."""

    def __init__(self, tty: bool) -> None:
        self.tty, self.text = tty, ""

    def isatty(self) -> bool:
        return self.tty

    def write(self, text: str) -> int:
        self.text += text
        return len(text)

    def flush(self) -> None:
        pass


def test_the_batch_progress_goes_by_what_stderr_is(monkeypatch: pytest.MonkeyPatch) -> None:
    """What run_batch's progress writes: on a 50-column terminal, rewrites of one line
    (carriage returns, 49 columns each, one newline at the end); into a log, one plain
    line per finished run. Broken on purpose: ignoring isatty() (always the bar) fails
    the log half."""
    import os
    import shutil

    from smz_rover.scenario import batch

    monkeypatch.setattr(shutil, "get_terminal_size", lambda *a, **k: os.terminal_size((50, 24)))
    res = {"name": "box-" * 20, "outcome": "reached"}
    for tty in (True, False):
        stream = _Stream(tty)
        monkeypatch.setattr(sys, "stderr", stream)
        for done in (1, 2, 3):
            batch._progress(done, 3, res, 1.0 * done)
        if tty:
            assert stream.text.count("\r") == 3 and stream.text.endswith("\n")
            assert stream.text.count("\n") == 1
            assert all(len(part.rstrip("\n")) == 49 for part in stream.text.split("\r")[1:])
        else:
            assert "\r" not in stream.text
            lines = stream.text.splitlines()
            assert len(lines) == 3 and all(res["name"] in ln for ln in lines)
