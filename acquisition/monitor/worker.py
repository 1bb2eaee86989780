"""``python -m acquisition.monitor.worker``: the publisher's summary process.

Reads one JSON job a line on stdin (``{"fn": NAME, "args": [...]}``, NAME a function of
:mod:`acquisition.monitor.summaries`), answers one JSON line per job on stdout
(``{"event": ...}`` or ``{"error": "..."}``), at a lower CPU priority than the campaign. A
separate interpreter (not a fork, not multiprocessing's re-import of the caller's main
module), so it shares nothing with the campaign but the run directory it reads.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from typing import Any

from acquisition.monitor import summaries

FUNCTIONS = {
    "capture_summary": summaries.capture_summary,
    "location_chart": summaries.location_chart,
    "sweep_rsrp": summaries.sweep_rsrp,
}


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    """One job's answer; an error is reported, never raised."""
    fn = FUNCTIONS.get(job.get("fn", ""))
    if fn is None:
        return {"error": f"unknown summary {job.get('fn')!r}; known: {sorted(FUNCTIONS)}"}
    try:
        return {"event": fn(*job.get("args", []))}
    except Exception as exc:  # a summary must never take the worker down
        return {"error": f"{job['fn']}: {type(exc).__name__}: {exc}"}


def main() -> int:
    with contextlib.suppress(OSError, AttributeError):
        os.nice(10)  # yield the CPU to the campaign
    out = os.fdopen(os.dup(sys.stdout.fileno()), "w", encoding="utf-8")
    sys.stdout = sys.stderr  # anything printed by a library stays off the protocol
    for line in sys.stdin:
        if line.strip():
            out.write(json.dumps(run_job(json.loads(line))) + "\n")
            out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
