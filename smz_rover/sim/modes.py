"""Rover's mode numbers (``Rover/mode.h``), the ones the simulator models."""

from __future__ import annotations

MANUAL, HOLD, AUTO, RTL, GUIDED = 0, 4, 10, 11, 15
MODES: dict[int, str] = {MANUAL: "MANUAL", HOLD: "HOLD", AUTO: "AUTO", RTL: "RTL", GUIDED: "GUIDED"}
