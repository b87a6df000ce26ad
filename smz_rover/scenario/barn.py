"""BARN's score (Perille et al. 2020) for runs of its worlds.

score = success x T_opt / clip(t, 2 T_opt, 8 T_opt), T_opt = reference_path_m / 2 m/s,
with the reference path lengths from the benchmark's ``index.json``.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from pathlib import Path as FsPath
from typing import Any

BARN_SPEED_M_S = 2.0


@lru_cache(maxsize=8)
def _index(index_path: str) -> dict[str, float]:
    data = json.loads(FsPath(index_path).read_text(encoding="utf-8"))
    return {FsPath(e["file"]).stem: float(e["reference_path_m"]) for e in data}


def reference_for(scenario_file: FsPath) -> float | None:
    """The world's reference path length when the file sits beside a BARN index.json."""
    index = scenario_file.parent / "index.json"
    if not index.is_file():
        return None
    return _index(str(index.resolve())).get(scenario_file.stem)


def score(success: bool, duration_s: float, reference_path_m: float) -> dict[str, Any]:
    t_opt = reference_path_m / BARN_SPEED_M_S
    clipped = min(max(duration_s, 2.0 * t_opt), 8.0 * t_opt)
    value = (t_opt / clipped) if success else 0.0
    return {
        "reference_path_m": reference_path_m,
        "t_opt_s": t_opt,
        "score": value if math.isfinite(value) else 0.0,
    }
