"""The files of ``processed/`` and the time each stage of a pipeline took.

``write_csv`` is how every pipeline writes its CSV files (one header row, one row per record,
empty cells for missing keys); :class:`StageClock` times the named stages of a pipeline into
``metrics.json``'s ``seconds``.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> None:
    """``rows`` as CSV with the header ``columns`` (a key a row lacks is an empty cell)."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(columns))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: row.get(k, "") for k in columns})


class StageClock:
    """Wall time of named stages: ``clock.run("tracking_s", fn, *args)`` runs and times one."""

    def __init__(self, seconds: Mapping[str, float] | None = None) -> None:
        self.seconds: dict[str, float] = dict(seconds or {})

    def run(self, name: str, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        started = time.perf_counter()
        out = fn(*args, **kwargs)
        self.seconds[name] = time.perf_counter() - started
        return out
