"""Angle helpers (SPEC section 1): wrapping and the NED <-> planar boundary."""

from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def wrap(angle: float) -> float:
    """Map an angle to (-pi, pi]."""
    a = math.fmod(angle + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


def unwrap_towards(angle: float, reference: float) -> float:
    """The branch of ``angle`` (mod 2 pi) nearest to ``reference``, for unbounded angles."""
    return reference + wrap(angle - reference)


def heading_ned_to_psi(heading_rad: float) -> float:
    """Clockwise-from-north heading (NED) to counter-clockwise-from-east psi (planar frame)."""
    return wrap(math.pi / 2.0 - heading_rad)


def psi_to_heading_ned(psi: float) -> float:
    """Planar psi back to a clockwise-from-north heading in [0, 2 pi)."""
    return (math.pi / 2.0 - psi) % TWO_PI
