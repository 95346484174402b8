"""Wall-clock timing of benchmark calls (``time.perf_counter``): the median / min / max /
mean of repeated calls after a warm-up, and the first (compiling) call alone."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any


def time_call(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> dict[str, float]:
    """Median / min / max / mean wall time (s) of ``fn`` over ``repeats`` calls after
    ``warmup`` untimed calls; ``fn`` must block until its result is ready."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(max(1, int(repeats))):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return time_stats(times)


def first_call(fn: Callable[[], Any]) -> float:
    """Wall time (s) of one call of ``fn``: the first call of a jitted function compiles."""
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def time_stats(values: Sequence[float]) -> dict[str, float]:
    """Median / min / max / mean and count of measured times (the shape of every ``*_s``)."""
    return {"median": statistics.median(values), "min": min(values), "max": max(values),
            "mean": statistics.fmean(values), "repeats": len(values)}


__all__ = ["time_call", "first_call", "time_stats"]
