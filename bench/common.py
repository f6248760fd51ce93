"""Timing helpers for the benchmarks (best of several repeats; wall-clock, one process)."""

from __future__ import annotations

import time
from collections.abc import Callable


def best_time(fn: Callable[[], object], repeat: int = 5, number: int = 1) -> float:
    """Best wall time of ``number`` calls of fn over ``repeat`` repeats, per call [s]."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def line(name: str, value: str, note: str = "") -> str:
    return f"{name:<58} {value:>16}  {note}"
