"""Timing helpers of the benchmark scripts (run as `python benchmarks/<name>.py`, which puts this
folder on sys.path)."""

from __future__ import annotations

import time
from typing import Callable


def timed(fn: Callable[[], object]) -> float:
    """Seconds of one call of fn."""
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def median_time(fn: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    """Median seconds of `repeats` calls of fn, after `warmup` untimed ones."""
    for _ in range(warmup):
        fn()
    times = sorted(timed(fn) for _ in range(repeats))
    return times[len(times) // 2]
