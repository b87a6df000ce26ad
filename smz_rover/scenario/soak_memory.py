"""The soak's memory probes: a sample of the process (RSS, the C heap in use, the
Python heap in use), the bytes reachable from one object (the long run's service),
and the fitted growth with its verdict."""

from __future__ import annotations

import asyncio
import ctypes
import gc
import logging
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

# The verdict on memory: growth below this many MB per hour of simulated driving is
# flat. A leak of one small object per guidance tick (a float in a list: 32 bytes)
# is 2.3 MB/h at 20 Hz and 5.8 MB/h at 50 Hz, so it fails; a few kilobytes kept per
# service start (a logger, a cache entry) passes, as it should: a rover starts its
# service once per mission, and 1 MB/h is 0.1 % of a 1 GB Raspberry Pi in 8 hours.
GROWTH_LIMIT_MB_PER_H = 1.0

WARMUP_FRACTION = 0.25  # of each process's samples (caches, pools, first imports)

# Fewer simulated seconds than this after the warm-up give no verdict: RSS moves in
# steps of the allocator's arenas (about 1 MB), which a short fit turns into a slope.
MIN_FIT_SPAN_S = 900.0

LONG_MIN_FIT_SPAN_S = 120.0  # the long run's verdict is on counted bytes: no steps

# The verdict's; rss_mb, the free spaces and py_kblocks are reported only. RSS itself is
# not judged: pymalloc frees a 1 MiB arena only when its last block dies, so a few objects
# made mid-run that last (e.g. bounded cache entries) keep arenas of that run's freed
# objects resident, and RSS moves in 1 MiB steps that are no memory in use; malloc keeps
# the free chunks of its arena below its top the same way (malloc_trim(0) gives back
# < 1 MB of them). RSS less the free space both allocators hold still sees a leak of
# Python objects, of C memory, or of anything else mapped (thread stacks, buffers).
MEMORY_KEYS = ("rss_kept_mb", "heap_mb", "py_mb")


class _MallInfo2(ctypes.Structure):
    _fields_ = [
        (name, ctypes.c_size_t)
        for name in (
            "arena", "ordblks", "smblks", "hblks", "hblkhd",
            "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost",
        )
    ]  # fmt: skip


def _mallinfo() -> Callable[[], tuple[int, int]] | None:
    try:
        libc = ctypes.CDLL("libc.so.6")
        fn = libc.mallinfo2
    except (OSError, AttributeError):
        return None  # not glibc >= 2.33: the C heap is not reported
    fn.restype = _MallInfo2

    def in_use_and_free() -> tuple[int, int]:
        info = fn()
        return int(info.uordblks + info.hblkhd), int(info.fordblks)

    return in_use_and_free


_HEAP = _mallinfo()

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def _rss_bytes() -> int | None:
    try:
        with open("/proc/self/statm", encoding="ascii") as fh:
            return int(fh.read().split()[1]) * _PAGE
    except OSError:
        return None


def _pymalloc_bytes() -> tuple[int, int] | None:
    """Bytes in Python's small-object allocator's blocks in use (objects <= 512 B live
    there, in mmap'ed arenas that malloc's statistics do not see) and in its arenas.
    CPython only prints them, to the C-level stderr, read back through a temporary file."""
    debug = getattr(sys, "_debugmallocstats", None)
    if debug is None:
        return None
    import tempfile

    with tempfile.TemporaryFile() as fh:
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            os.dup2(fh.fileno(), 2)
            debug()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        fh.seek(0)
        text = fh.read().decode("ascii", "replace")
    used = arenas = None
    for line in text.splitlines():
        value = line.rsplit("=", 1)[-1].replace(",", "").strip()
        if line.startswith("# bytes in allocated blocks"):
            used = int(value)
        elif "bytes/arena" in line:  # "24 arenas * 1048576 bytes/arena = 25,165,824"
            arenas = int(value)
    return None if used is None or arenas is None else (used, arenas)


def memory_sample() -> dict[str, float | None]:
    """This process now, after a full collection: RSS, the C heap in use (malloc), the
    Python object heap in use (pymalloc), the free space both allocators hold (malloc's
    in its arenas, pymalloc's in its arenas), RSS less that, all in MB, and Python
    blocks alive (thousands)."""
    gc.collect()
    rss = _rss_bytes()
    heap = _HEAP() if _HEAP is not None else None
    py = _pymalloc_bytes()
    py_free = None if py is None else (py[1] - py[0]) / 2**20
    c_free = None if heap is None else heap[1] / 2**20
    rss_mb = None if rss is None else rss / 2**20
    kept = None
    if rss_mb is not None and py_free is not None and c_free is not None:
        kept = rss_mb - py_free - c_free
    return {
        "rss_mb": rss_mb,
        "rss_kept_mb": kept,
        "heap_mb": None if heap is None else heap[0] / 2**20,
        "heap_free_mb": c_free,
        "py_mb": None if py is None else py[0] / 2**20,
        "py_free_mb": py_free,
        "py_kblocks": sys.getallocatedblocks() / 1000.0,
    }


def slope(xs: Sequence[float], ys: Sequence[float]) -> float | None:
    """Least-squares slope, or None with fewer than three points or no spread."""
    if len(xs) < 3:
        return None
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    sxx = sum((x - mx) ** 2 for x in xs)
    if sxx <= 0.0:
        return None
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx


def fit_series(
    samples: list[dict[str, Any]], x_key: str, warmup: float, keys: Sequence[str]
) -> dict[str, Any]:
    """Start/end and slope per hour of x (seconds) of each key, after x >= warmup."""
    out: dict[str, Any] = {"samples": len(samples), "warmup_s": warmup}
    kept = [s for s in samples if s[x_key] >= warmup]
    out["fitted"] = len(kept)
    out["fitted_span_s"] = kept[-1][x_key] - kept[0][x_key] if kept else 0.0
    for key in keys:
        vals = [s for s in kept if s.get(key) is not None]
        if samples and samples[0].get(key) is not None:
            out[f"{key}_start"] = samples[0][key]
            out[f"{key}_end"] = samples[-1][key]
        k = slope([s[x_key] / 3600.0 for s in vals], [s[key] for s in vals])
        out[f"{key}_per_h"] = k
    return out


def growth_verdict(fit: dict[str, Any], keys: Sequence[str], min_span_s: float) -> bool | None:
    """Flat (True), grew (False), or unknown (None: too little driving after warm-up)."""
    if fit.get("fitted", 0) < 3 or fit.get("fitted_span_s", 0.0) < min_span_s:
        return None
    slopes = [fit.get(f"{k}_per_h") for k in keys]
    known = [s for s in slopes if s is not None]
    if not known:
        return None
    return all(s < GROWTH_LIMIT_MB_PER_H for s in known)


_SERVICE_CODE = ("smz_rover/service/", "smz_rover/core/")
_HARNESS_CODE = ("smz_rover/scenario/", "smz_rover/sim/", "smz_rover/world/")


def code_owner(filename: str) -> str:
    """tracemalloc attribution by the file that allocated a block (not who keeps it: the
    runner's tick rows keep floats the service made, and the simulator's truth log keeps
    pymavlink's)."""
    name = filename.replace(os.sep, "/")
    if any(p in name for p in _SERVICE_CODE):
        return "alloc_service_mb"
    if any(p in name for p in _HARNESS_CODE):
        return "alloc_harness_mb"
    return "alloc_shared_mb"  # smz_rover/mavlink, pymavlink, asyncio, numpy: both sides


def _walk_stops() -> tuple[type, ...]:
    import types

    # Not part of one service instance's state: code, modules and classes, and the
    # shared machinery a service points at (the event loop and its tasks, loggers).
    return (
        type, types.ModuleType, types.FunctionType, types.BuiltinFunctionType,
        types.CodeType, types.FrameType, types.MethodType, logging.Logger,
        asyncio.AbstractEventLoop, asyncio.Future, asyncio.Handle,
    )  # fmt: skip


def reachable_bytes(root: object, skip: Sequence[object] = ()) -> int:
    """``sys.getsizeof`` summed over every object reachable from ``root`` (a Service),
    not entering code, classes, modules, loggers, the event loop and its tasks, nor
    ``skip``: what a per-tick deque, dict or buffer of the instance would make grow."""
    stops = _walk_stops()
    seen = {id(o) for o in skip}
    stack = [root]
    total = 0
    while stack:
        o = stack.pop()
        if id(o) in seen:
            continue
        seen.add(id(o))
        if isinstance(o, stops) and o is not root:
            continue
        total += sys.getsizeof(o)
        stack.extend(gc.get_referents(o))
    return total
