"""The simulator's ground truth: what really happened, independent of any message."""

from __future__ import annotations

import csv
from dataclasses import astuple, dataclass, fields
from pathlib import Path


@dataclass(slots=True, frozen=True)
class TruthRow:
    """One sample of the simulated rover.

    ``u`` and ``r`` are the commanded forward speed (m/s) and yaw rate (rad/s,
    counter-clockwise positive, SPEC section 2) after the wheel mixer; ``w_left`` and
    ``w_right`` the actual (lagged) wheel speeds in rad/s; ``clearance`` the distance
    from the reference point to the nearest obstacle geometry (``World.clearance``).
    """

    t: float
    north: float
    east: float
    heading_deg: float
    u: float
    r: float
    w_left: float
    w_right: float
    clearance: float
    mode: str
    armed: bool
    collided: bool


TRUTH_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(TruthRow))


def write_truth_csv(rows: list[TruthRow], path: str | Path) -> None:
    """Write rows with a header row (``TRUTH_FIELDS``); booleans as 0/1."""
    with open(path, "w", newline="", encoding="utf-8") as fh:
        out = csv.writer(fh)
        out.writerow(TRUTH_FIELDS)
        for row in rows:
            out.writerow(
                [
                    (int(v) if isinstance(v, bool) else f"{v:.6g}" if isinstance(v, float) else v)
                    for v in astuple(row)
                ]
            )
