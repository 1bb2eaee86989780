"""The monitor's events from a run directory: a replay of ``manifest.jsonl`` and ``processed/``.

:class:`RunReplay` turns what a run left on disk into the events a live campaign publishes
(:mod:`acquisition.monitor.events`), so the same page shows a finished run, an interrupted one,
or one still running on this host (:meth:`RunReplay.poll` reads only the manifest lines
appended since the last call, and ``processed/`` files that changed):

* ``run`` records become ``start`` / ``end``; ``capture``, ``skip`` and ``fault`` records
  become their events, with the progress counted from the manifest (ETA from its times);
* the cart's (UE's) poses come from the plan of the run's ``config.yaml``;
* the last capture's summary is computed from its recording
  (:func:`acquisition.monitor.summaries.capture_summary`);
* ``processed/figures/charts_location_*.png`` and ``rsrp_matrices.png`` become the chart and
  the RSRP matrix; ``detections.csv`` (monostatic) or ``features.csv`` (bistatic) the map
  points; ``truth/instruments.json`` (dry runs) the instruments' state at the end.
"""

from __future__ import annotations

import base64
import csv
import json
import re
import time
from pathlib import Path
from typing import Any

from acquisition.run_dir import RunDirectory, RunDirectoryError

END_EVENTS = {"finished": "finished", "interrupted": "interrupted", "aborted": "aborted"}
END_EVENTS["crashed"] = "crashed"
_CHART = re.compile(r"charts_location_(\d+)\.png$")


class RunReplay:
    """Events of one run directory, read incrementally (see the module docstring)."""

    def __init__(self, run_path: str | Path):
        from acquisition.config import parse_config
        from acquisition.plan import build_plan
        from instruments.validation import read_yaml

        self.run = RunDirectory.open(run_path)
        self.campaign = parse_config(read_yaml(self.run.config_path), str(self.run.config_path))
        plan = build_plan(self.campaign)
        self._captures = {c.capture_id: c for c in plan.captures()}
        self._moves: dict[Any, Any] = {}
        for step in plan.steps:
            if step.kind == "move_cart":
                self._moves[step.location_index] = step
            elif step.kind == "move_ue":
                self._moves[(step.track, step.point_index)] = step
        self._plan = plan
        self._offset = 0
        self._done: set[str] = set()
        self._skipped: set[str] = set()
        self._faults = 0
        self._bytes = 0
        self._started: float | None = None
        self._first_done_time: float | None = None
        self._last_pose: Any = None
        self._last_capture: str | None = None
        self._seen_files: dict[Path, float] = {}
        self._retrying: dict[Any, dict[str, Any]] = {}  # (step, capture) -> its last fault

    # ------------------------------------------------------------------ manifest
    def _new_records(self) -> list[dict[str, Any]]:
        path = self.run.manifest.path
        if not path.is_file():
            return []
        with open(path, "rb") as f:
            f.seek(self._offset)
            chunk = f.read()
        end = chunk.rfind(b"\n") + 1  # complete lines only: a line being written waits
        records = []
        for line in chunk[:end].splitlines():
            if line.strip():
                try:
                    records.append(json.loads(line))
                except json.JSONDecodeError:
                    raise RunDirectoryError(
                        f"{path}: a line after byte {self._offset} is not valid JSON"
                    ) from None
        self._offset += end
        return records

    def _progress(self, now_s: float | None) -> dict[str, Any]:
        total = len(self._captures)
        done, skipped = len(self._done), len(self._skipped)
        elapsed = (now_s - self._started) if (now_s and self._started) else None
        eta = None
        if elapsed is not None and done:
            eta = round(elapsed / done * (total - done - skipped), 1)
        return {
            "done": done,
            "skipped": skipped,
            "total": total,
            "faults": self._faults,
            "bytes": self._bytes,
            "rate_mb_s": round(self._bytes / elapsed / 1e6, 3) if elapsed else 0.0,
            "elapsed_s": None if elapsed is None else round(elapsed, 3),
            "eta_s": eta,
            "location": "",
            "current": self._last_capture or "",
        }

    def _pose_key(self, capture: Any) -> Any:
        if hasattr(capture, "location_index"):
            return capture.location_index
        return (capture.track, capture.point_index)

    def _events_of(self, record: dict[str, Any]) -> list[dict[str, Any]]:
        kind, t = record.get("type"), record.get("time")
        out: list[dict[str, Any]] = []
        if kind == "run":
            event = record.get("event")
            if event in ("start", "resume"):
                if self._started is None:
                    self._started = t
                from acquisition.monitor.events import start_event

                start = start_event(self._plan, self.run.path)
                out.append({**start, "time": t, "progress": self._progress(t)})
            elif event in END_EVENTS:
                out.append(
                    {
                        "type": "end",
                        "time": t,
                        "outcome": END_EVENTS[event],
                        **{k: v for k, v in record.items() if k not in ("type", "event", "time")},
                        "progress": self._progress(t),
                    }
                )
        elif kind == "capture":
            cid = record.get("capture_id")
            capture = self._captures.get(cid)
            if capture is not None:
                key = self._pose_key(capture)
                if key != self._last_pose and key in self._moves:
                    self._last_pose = key
                    from acquisition.monitor.events import step_event

                    out.append({**step_event(-1, self._moves[key]), "time": t})
            if cid not in self._done:
                self._done.add(cid)
                self._skipped.discard(cid)
                self._bytes += int(record.get("bytes", 0))
            self._last_capture = cid
            out.extend(self._recovered(t, capture_id=cid))
            out.append({**record, "progress": self._progress(t)})
        elif kind == "skip":
            self._skipped.add(record.get("capture_id"))
            out.append({**record, "progress": self._progress(t)})
        elif kind == "fault":
            self._faults += 1
            out.extend(
                self._recovered(t, after=(record.get("step_index"), record.get("capture_id")))
            )
            if record.get("action") == "retry":
                self._retrying[(record.get("step_index"), record.get("capture_id"))] = record
            out.append({**record, "progress": self._progress(t)})
        return out

    def _recovered(
        self, t: float | None, *, capture_id: str | None = None, after: Any = None
    ) -> list[dict[str, Any]]:
        """Retried steps now known to have succeeded: the live stream's ``recovered``.

        A capture's record names its capture (the manifest's capture records carry no step
        index); a retried move or setting succeeded once any later record appears, other than
        a new fault of that same step (``after``)."""
        found = []
        for k in list(self._retrying):
            done = (k[1] is not None and k[1] == capture_id) or (k[1] is None and k != after)
            if done:
                fault = self._retrying.pop(k)
                found.append(
                    {
                        "type": "recovered",
                        "time": t,
                        "step_index": fault.get("step_index"),
                        "step": fault.get("step"),
                        "capture_id": fault.get("capture_id"),
                        "attempts": int(fault.get("attempt", 1)) + 1,
                    }
                )
        return found

    # ------------------------------------------------------------------ processed/
    def _changed(self, path: Path) -> bool:
        try:
            mtime = path.stat().st_mtime
        except OSError:
            return False
        if self._seen_files.get(path) == mtime:
            return False
        self._seen_files[path] = mtime
        return True

    def _processed_events(self) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        figures = self.run.processed / "figures"
        charts = sorted(
            (int(m.group(1)), p)
            for p in figures.glob("charts_location_*.png")
            if (m := _CHART.search(p.name))
        )
        points = _csv_points(self.run.processed / "detections.csv") or _csv_points(
            self.run.processed / "features.csv"
        )
        if charts and self._changed(charts[-1][1]):
            location, path = charts[-1]
            out.append(
                {
                    "type": "chart",
                    "location": location,
                    "source": str(path.relative_to(self.run.path)),
                    "png_b64": base64.b64encode(path.read_bytes()).decode("ascii"),
                }
            )
        rsrp = figures / "rsrp_matrices.png"
        if rsrp.is_file() and self._changed(rsrp):
            out.append(
                {
                    "type": "rsrp",
                    "source": str(rsrp.relative_to(self.run.path)),
                    "angles": _csv_rows(self.run.processed / "angles.csv")[-16:],
                    "png_b64": base64.b64encode(rsrp.read_bytes()).decode("ascii"),
                }
            )
        for name in ("detections.csv", "features.csv"):
            path = self.run.processed / name
            if path.is_file() and self._changed(path) and points:
                out.append({"type": "map", "source": f"processed/{name}", "map_points": points})
                break
        instruments = self.run.truth / "instruments.json"
        if instruments.is_file() and self._changed(instruments):
            roles = json.loads(instruments.read_text())
            for values in roles.values():
                if "rf_output_on" in values:
                    values["rf_on"] = values["rf_output_on"]
            out.append({"type": "instruments", "roles": roles, "source": "truth/instruments.json"})
        return out

    # ------------------------------------------------------------------ public
    def poll(self) -> list[dict[str, Any]]:
        """The events of what was appended or processed since the last call."""
        events: list[dict[str, Any]] = []
        last_capture = self._last_capture
        for record in self._new_records():
            events.extend(self._events_of(record))
        if self._last_capture and self._last_capture != last_capture:
            from acquisition.monitor.summaries import capture_summary

            try:
                events.append(capture_summary(str(self.run.captures), self._last_capture))
            except (OSError, ValueError) as exc:
                events.append(
                    {"type": "note", "text": f"no summary of {self._last_capture}: {exc}"}
                )
        events.extend(self._processed_events())
        for e in events:
            e.setdefault("time", time.time())
        return events


def _csv_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _csv_points(path: Path) -> list[list[float]]:
    points = []
    for row in _csv_rows(path):
        try:
            points.append([round(float(row["x"]), 3), round(float(row["y"]), 3)])
        except (KeyError, ValueError):
            continue
    return points
