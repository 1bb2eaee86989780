"""The timing helper the benchmarks share (prints nothing; the scripts print)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any


def best_of(fn: Callable[[], Any], repeats: int = 3) -> float:
    """The best wall time (s) of ``repeats`` calls of ``fn``: the least disturbed by a shared
    machine."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best
