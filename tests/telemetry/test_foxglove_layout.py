"""docs/foxglove-layout.json: what the layout builder prints, on channels that exist."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from foxglove.messages import PointCloud, PoseInFrame, PosesInFrame, SceneUpdate

from smz_rover.telemetry import foxglove_layout, keys
from smz_rover.telemetry import foxglove_map as fmap
from smz_rover.telemetry.foxglove_bridge import BRIDGED
from smz_rover.telemetry.foxglove_sink import RoverView
from smz_rover.telemetry.publisher import plan_report

DOC = Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"


def _written_by_view() -> dict[str, Any]:
    """Every topic a rover's view (the recording's and the bridge's mapping) writes, with
    its message, for one report of each kind the bridge takes: an avoiding state, its
    ranges, the path, a plan, a map and an event."""
    state = {
        "t": 1.0, "stamp": 1.0, "north": 1.0, "east": 2.0, "heading_deg": 90.0,
        "avoiding": True, "c_oa_ne": [2.0, 4.0], "r_s": 1.0, "target_ne": [1.0, 3.0],
    }  # fmt: skip
    reports = {
        keys.STATE: state,
        keys.RANGES: {"t": 1.0, "points_ne": [[2.0, 4.0]]},
        keys.PATH: {"points_ne": [[0, 0], [0, 5]], "closed": False},
        keys.PLAN: plan_report(None, 1.0) | {"status": "ok", "waypoints_ne": [[0, 0], [1, 2]]},
        keys.MAP: {"t": 1.0, "cell_m": 0.05, "cells_ne": [[1.0, 1.0]]},
        keys.EVENTS: {"kind": "engage", "text": "driving"},
    }
    assert set(reports) == set(BRIDGED)  # a leaf the bridge takes, untested here: add it
    view = RoverView("rover1")
    out = view.on_state(state) + view.on_ranges(reports[keys.RANGES], state)
    out += view.on_path(reports[keys.PATH]) + view.on_plan(reports[keys.PLAN])
    out += view.on_map(reports[keys.MAP]) + view.on_event(reports[keys.EVENTS])
    out += fmap.trail_message("rover1", 1.0, [(1.0, 2.0, 90.0)])
    return dict(out)


def _topics_written() -> set[str]:
    """Every topic the mapping produces for one avoiding state, its ranges, the path,
    a plan, a map, an event and a world."""
    import numpy as np

    empty = np.zeros((0, 2))
    world = fmap.world_message(1.0, empty, empty, np.array([[3.0, 3.0]]), np.array([0.5]))
    return set(_written_by_view()) | {topic for topic, _ in world}


def _three_dee_topics() -> set[str]:
    content = json.loads(DOC.read_text())["content"]
    panel = content["items"][0]["content"]
    assert panel["panelType"] == "ThreeDee"
    return set(panel["config"]["topics"])


def test_the_layout_file_is_the_builders() -> None:
    text = json.dumps(json.loads(foxglove_layout.layout("rover1").to_json()), indent=2)
    assert DOC.read_text() == text + "\n"


def test_the_layout_shows_only_channels_the_service_writes() -> None:
    doc = DOC.read_text()
    written = _topics_written()
    shown = set(re.findall(r'"((?:smz|sim)/[A-Za-z0-9_/\-]+)', doc))
    plotted = {t.rsplit(".", 1)[0] for t in re.findall(r'"((?:smz)/[^"]+\.[a-z_]+)"', doc)}
    assert shown - {t for t in shown if "." in t} <= written | plotted
    assert plotted <= written
    # the plotted fields are fields of the plot message
    fields = set(fmap.plot_numbers({}, None))
    for path in re.findall(r'"smz/rover1/telemetry/plot\.([a-z_]+)"', doc):
        assert path in fields
    # and the 3D panel shows the rover's pose, ranges, SMZ, path and the world
    for leaf in ("telemetry/pose", "telemetry/ranges", "telemetry/smz", "path"):
        assert f'"smz/rover1/{leaf}"' in doc
    assert f'"{fmap.WORLD_TOPIC}"' in doc


def test_every_scene_a_rover_publishes_is_in_the_3d_panel() -> None:
    """What the recording and the bridge publish for the 3D view (scenes, clouds,
    poses), the planner's route and map among them, is shown by the 3D panel."""
    scenes = {PointCloud, PoseInFrame, PosesInFrame, SceneUpdate}
    spatial = {t for t, m in _written_by_view().items() if type(m) in scenes}
    planner = {fmap.topic("rover1", keys.PLAN), fmap.topic("rover1", keys.MAP)}
    assert planner <= spatial
    assert spatial <= _three_dee_topics(), spatial - _three_dee_topics()
