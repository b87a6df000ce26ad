"""A separate process publishes; this process's own zenoh session receives each kind.

Also checks that the examples in docs/telemetry.md have the shape of what is
really published.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from smz_rover import __version__
from smz_rover.telemetry import keys

DOC = Path(__file__).resolve().parents[2] / "docs" / "telemetry.md"


def _messages(capture: dict[str, Any], leaf: str) -> list[dict[str, Any]]:
    return [m for k, kind, _, m in capture["samples"] if k == f"smz/r1/{leaf}" and kind == "PUT"]


def test_each_kind_arrives_as_json(remote_capture: dict[str, Any]) -> None:
    samples = remote_capture["samples"]
    for key, kind, encoding, _ in samples:
        if key != "smz/r1/alive":
            assert (kind, encoding) == ("PUT", "application/json"), key
    alive = [kind for key, kind, _, _ in samples if key == "smz/r1/alive"]
    assert alive[0] == "PUT" and alive[-1] == "DELETE"

    states = _messages(remote_capture, keys.STATE)
    assert all(list(s) == [*keys.STATE_FIELDS, "seq", "vehicle_id"] for s in states)
    assert [s["seq"] for s in states] == sorted(s["seq"] for s in states)
    avoiding = [s for s in states if s["avoiding"]]
    assert avoiding and all(s["c_oa_ne"] is not None and s["target"] == "avoid" for s in avoiding)
    assert any(not s["avoiding"] and s["c_oa_ne"] is None for s in states)
    assert states[-1]["east"] > states[0]["east"]  # it moves

    ranges = _messages(remote_capture, keys.RANGES)
    assert all(len(p) == 2 for r in ranges for p in r["points_ne"])
    assert _messages(remote_capture, keys.PATH)[0]["points_ne"] == [[0.0, 0.0], [0.0, 24.0]]
    assert remote_capture["path_reply"]["points_ne"] == [[0.0, 0.0], [0.0, 24.0]]
    kinds = {e["kind"] for e in _messages(remote_capture, keys.EVENTS)}
    assert {"avoid_on", "avoid_off"} <= kinds

    status = remote_capture["status"]
    assert status["vehicle_id"] == "r1" and status["version"] == __version__
    assert status["telemetry"]["rate_hz"] == 20.0
    assert status["counters"]["published"] > 0 and status["counters"]["errors"] == 0
    assert status["zenoh"]["peers"] >= 1
    assert status["service"]["link_up"] is True and status["service"]["vehicle_id"] == "r1"


# ---- docs/telemetry.md ----------------------------------------------------------------

EXAMPLE = re.compile(r"<!-- example: (\S+) -->\s*```json\n(.*?)```", re.S)


def _kind(x: Any) -> str:
    if x is None:
        return "null"
    if isinstance(x, bool):
        return "bool"
    if isinstance(x, int | float):
        return "number"
    return type(x).__name__


def _same_shape(example: Any, real: Any, where: str) -> None:
    if example is None or real is None:
        return  # nullable fields: either form is fine
    assert _kind(example) == _kind(real), f"{where}: {_kind(example)} vs {_kind(real)}"
    if isinstance(example, dict):
        assert set(example) == set(real), f"{where}: {sorted(example)} vs {sorted(real)}"
        if where != "status.service":  # the service's own, free-form
            for k in example:
                _same_shape(example[k], real[k], f"{where}.{k}")
    elif isinstance(example, list) and example and real:
        _same_shape(example[0], real[0], f"{where}[0]")


def test_docs_examples_match_what_is_published(remote_capture: dict[str, Any]) -> None:
    text = DOC.read_text(encoding="utf-8")
    examples = {leaf: json.loads(body) for leaf, body in EXAMPLE.findall(text)}
    assert set(examples) == {keys.STATE, keys.RANGES, keys.PATH, keys.EVENTS, keys.STATUS}

    real: dict[str, Any] = {
        keys.STATE: next(s for s in _messages(remote_capture, keys.STATE) if s["avoiding"]),
        keys.RANGES: _messages(remote_capture, keys.RANGES)[-1],
        keys.PATH: _messages(remote_capture, keys.PATH)[0],
        keys.EVENTS: next(
            e
            for e in _messages(remote_capture, keys.EVENTS)
            if e["kind"] == examples[keys.EVENTS]["kind"]
        ),
        keys.STATUS: remote_capture["status"],
    }
    for leaf, example in examples.items():
        _same_shape(example, real[leaf], leaf.split("/")[-1])
    for field in examples[keys.STATE]:
        assert f"`{field}`" in text, f"state field {field} is not described"
