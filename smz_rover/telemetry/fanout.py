"""Several telemetry sinks (zenoh, Foxglove) behind the service's one ``telemetry``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


class TelemetryFanout:
    """Several telemetry sinks behind the service's one: the first is the primary (its
    start() result and its neighbours count), the others are best effort."""

    def __init__(self, primary: Any, *others: Any) -> None:
        self.sinks = [primary, *others]

    def start(self) -> bool:
        results = [sink.start() for sink in self.sinks]
        return bool(results[0])

    def offer_state(self, state: dict[str, Any]) -> None:
        for sink in self.sinks:
            sink.offer_state(state)

    def offer_ranges(self, points_ne: Any) -> None:
        for sink in self.sinks:
            sink.offer_ranges(points_ne)

    def offer_plan(self, snapshot: Any) -> None:
        for sink in self.sinks:
            sink.offer_plan(snapshot)

    def publish_path(self, polyline_ne: list[tuple[float, float]], closed: bool) -> None:
        for sink in self.sinks:
            sink.publish_path(polyline_ne, closed)

    def event(self, kind: str, text: str, **fields: Any) -> None:
        for sink in self.sinks:
            sink.event(kind, text, **fields)

    def set_status_provider(self, fn: Callable[[], dict[str, Any]]) -> None:
        for sink in self.sinks:
            sink.set_status_provider(fn)

    def neighbours(self) -> list[dict[str, Any]]:
        result: list[dict[str, Any]] = self.sinks[0].neighbours()
        return result

    def fleet_counters(self) -> dict[str, int]:
        result: dict[str, int] = self.sinks[0].fleet_counters()
        return result

    def close(self) -> None:
        for sink in self.sinks:
            sink.close()
