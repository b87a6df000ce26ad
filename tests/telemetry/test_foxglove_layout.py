"""docs/foxglove-layout.json: what the layout builder prints, on channels that exist."""

from __future__ import annotations

import json
import re
from pathlib import Path

from smz_rover.telemetry import foxglove_layout
from smz_rover.telemetry import foxglove_map as fmap

DOC = Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"


def _topics_written() -> set[str]:
    """Every topic the mapping produces for one avoiding state, its ranges, the path,
    an event and a world."""
    import numpy as np

    state = {
        "t": 1.0, "stamp": 1.0, "north": 1.0, "east": 2.0, "heading_deg": 90.0,
        "avoiding": True, "c_oa_ne": [2.0, 4.0], "r_s": 1.0, "target_ne": [1.0, 3.0],
    }  # fmt: skip
    ranges = {"t": 1.0, "points_ne": [[2.0, 4.0]]}
    out = fmap.state_messages("rover1", state, ranges)
    out += fmap.ranges_message("rover1", state, ranges)
    out += fmap.trail_message("rover1", 1.0, [(1.0, 2.0, 90.0)])
    out += fmap.path_message("rover1", {"points_ne": [[0, 0], [0, 5]], "closed": False}, 1.0)
    out += fmap.event_message("rover1", {"kind": "engage", "text": "driving"}, 1.0)
    empty = np.zeros((0, 2))
    out += fmap.world_message(1.0, empty, empty, np.array([[3.0, 3.0]]), np.array([0.5]))
    return {topic for topic, _ in out}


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
