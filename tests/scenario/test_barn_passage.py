"""BARN's widest passage (scenario.barn.widest_passage_m) on hand-built worlds."""

from __future__ import annotations

import numpy as np

from smz_rover.scenario.barn import widest_passage_m

R = 0.075
PITCH = 0.15  # BARN's lattice: touching cylinders make a wall


def _box(gap_cells: int) -> list[tuple[float, float, float]]:
    """A closed square of touching cylinders round (0, 0); its north side has a gap
    of ``gap_cells`` missing cylinders at east 0 (0: no gap)."""
    k = 12
    side = np.arange(-k, k + 1) * PITCH
    circles = []
    for t in side:
        circles += [(-k * PITCH, t, R), (t, -k * PITCH, R), (t, k * PITCH, R)]
        if gap_cells == 0 or abs(round(t / PITCH)) > gap_cells // 2:
            circles.append((k * PITCH, t, R))
    return circles


def test_the_only_way_out_sets_the_width() -> None:
    # 5 cylinders missing: the neighbours' centres are 6 pitches (0.9 m) apart, a 0.75 m gap.
    width = widest_passage_m(_box(5), (0.0, 0.0), (4.0, 0.0))
    assert 0.70 <= width <= 0.75 + 1e-9, width


def test_a_wider_gap_is_wider() -> None:
    assert (
        widest_passage_m(_box(7), (0.0, 0.0), (4.0, 0.0))
        > widest_passage_m(_box(5), (0.0, 0.0), (4.0, 0.0)) + 0.2
    )


def test_no_way_out_is_a_touching_wall() -> None:
    # Between touching cylinders the clearance is 0; the 5 cm grid samples it near 0.
    assert widest_passage_m(_box(0), (0.0, 0.0), (4.0, 0.0)) < 0.1
