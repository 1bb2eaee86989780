"""The monitor's event model: what a campaign tells its watchers, and the state it adds up to.

An *event* is a JSON-able dict with a ``type`` (the manifest's convention). The campaign runner
emits them through an :class:`Observer`; the publisher (:mod:`acquisition.monitor.publisher`)
adds per-capture summaries and charts; a replay of a run directory
(:mod:`acquisition.monitor.replay`) produces the same events from ``manifest.jsonl`` and
``processed/``. :class:`MonitorState` folds events into what the page shows, the same way for
a live stream, a late subscriber's snapshot and a replay.

Event types
-----------
``start``        the campaign (name, kind, run directory), the planned poses and capture count
``step``         every step as it starts: its kind, description and fields (location,
                 direction, rotator targets, track, point, orientation pair)
``instruments``  what the executor last commanded or read back, per role (RF on/off, LO
                 frequency and power, rotator azimuths, array beam)
``capture``      a capture completed and verified (its manifest record)
``skip``         a capture skipped after its retries ran out
``fault``        an instrument fault (its manifest record: typed error, attempt, action)
``recovered``    a step that faulted succeeded on a retry
``location_done`` every capture of one location (monostatic) or trajectory point is in
``capture_summary`` received power and a decimated spectrum of one capture
``chart``        a location's range-angle charts (PNG) and its detections (map points)
``rsrp``         a sweep's RSRP matrix (PNG) and the angles extracted from it
``map``          the map points of a processed run (replaces those gathered from charts)
``safe``         the lab was made safe (RF off, motion stopped) and what could not be confirmed
``end``          the campaign finished, was interrupted or stopped (and why)
``heartbeat``    the publisher is alive (with its counts of dropped frames)

Every event the runner emits carries ``progress`` where it changes: captures done, skipped,
total, faults, the data rate and the ETA.
"""

from __future__ import annotations

import base64
import dataclasses
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

FAULT_LOG_LENGTH = 200  # the page's fault log keeps the newest this many entries
BLOB_KINDS = ("chart", "rsrp")  # events whose PNG travels base64 in ``png_b64``


class Observer(Protocol):
    """Receives the runner's events. ``emit`` must return at once (never block the campaign)."""

    def emit(self, event: dict[str, Any]) -> None: ...


class EventLog:
    """An observer that keeps every event in memory (tests, and the replay's stand-in)."""

    def __init__(self) -> None:
        self.events: list[dict[str, Any]] = []

    def emit(self, event: dict[str, Any]) -> None:
        self.events.append(event)


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if hasattr(value, "item") and not isinstance(value, str | bytes):
        return value.item()  # numpy scalars
    return value


def step_event(index: int, step: Any) -> dict[str, Any]:
    """The ``step`` event of a plan step (a frozen dataclass of :mod:`acquisition.plan`)."""
    fields = dataclasses.asdict(step) if dataclasses.is_dataclass(step) else {}
    return {
        "type": "step",
        "index": index,
        "step": getattr(step, "kind", type(step).__name__),
        "describe": step.describe(),
        "fields": _jsonable(fields),
    }


def progress_fields(progress: Any, done_this_run: int) -> dict[str, Any]:
    """The ``progress`` of an event from the runner's :class:`~acquisition.campaign.Progress`."""
    eta = progress.eta_s(done_this_run)
    return {
        "done": progress.done_captures,
        "skipped": progress.skipped_captures,
        "total": progress.total_captures,
        "faults": progress.faults,
        "bytes": progress.bytes_written,
        "rate_mb_s": round(progress.rate_mb_s(), 3),
        "elapsed_s": round(progress.elapsed_s(), 3),  # lab time (instruments.clock)
        "eta_s": None if eta is None else round(eta, 1),
        "location": progress.location,
        "current": progress.current,
    }


def planned_poses(plan: Any) -> list[list[float]]:
    """Where the cart (monostatic) or the UE (bistatic) will stand, in plan order."""
    poses = []
    for step in plan.steps:
        if step.kind in ("move_cart", "move_ue"):
            poses.append([float(v) for v in step.position_m])
    return poses


def start_event(plan: Any, run_path: Any) -> dict[str, Any]:
    """The ``start`` event of a run of ``plan`` (an :class:`acquisition.plan.Plan`); a
    bistatic run's also says where the BS (the physical anchor) stands."""
    from pathlib import Path

    per_pose: dict[Any, int] = {}
    for c in plan.captures():
        key = getattr(c, "location_index", None)
        key = (c.track, c.point_index) if key is None else key
        per_pose[key] = per_pose.get(key, 0) + 1
    return {
        "type": "start",
        "name": plan.campaign.name,
        "kind": plan.campaign.kind,
        "run_dir": str(Path(run_path).resolve()),
        "poses": planned_poses(plan),
        "directions_per_location": max(per_pose.values(), default=0),
        "bs_position_m": _jsonable(getattr(plan.campaign.plan, "bs_position_m", None)),
    }


def location_done_event(move: Any) -> dict[str, Any]:
    """``location_done`` after the captures following ``move`` (a MoveCart or MoveUe step)."""
    if hasattr(move, "location_index"):
        return {"type": "location_done", "location": move.location_index}
    return {"type": "location_done", "track": move.track, "point_index": move.point_index}


class MonitorState:
    """What the page shows, folded from events. ``apply`` returns the top-level keys it changed.

    The state is a JSON-able dict (:meth:`to_json`) plus binary blobs (the latest chart and
    RSRP PNGs) kept apart so that the stream to the browser stays small.
    """

    def __init__(self) -> None:
        self.seq = 0
        self.data: dict[str, Any] = {
            "campaign": {},
            "status": "waiting",
            "progress": {},
            "step": {},
            "instruments": {},
            "faults": [],
            "fault_count": 0,
            "recoveries": 0,
            "poses_planned": [],
            "poses_done": [],
            "map_points": [],
            "last_capture": {},
            "spectrum": {},
            "chart": {},
            "rsrp": {},
            "publisher": {},
            "end": {},
        }
        self._faults: deque[dict[str, Any]] = deque(maxlen=FAULT_LOG_LENGTH)
        self.blobs: dict[str, bytes] = {}

    def to_json(self) -> dict[str, Any]:
        return {"seq": self.seq, **self.data, "faults": list(self._faults)}

    def blobs_b64(self) -> dict[str, str]:
        return {k: base64.b64encode(v).decode("ascii") for k, v in self.blobs.items()}

    @classmethod
    def from_snapshot(cls, snapshot: dict[str, Any]) -> MonitorState:
        """The state a publisher's snapshot reply describes (``state`` and ``blobs``)."""
        state = cls()
        data = dict(snapshot["state"])
        state.seq = int(data.pop("seq", 0))
        state._faults.extend(data.pop("faults", []))
        state.data.update(data)
        state.blobs = {k: base64.b64decode(v) for k, v in snapshot.get("blobs", {}).items()}
        return state

    def apply(self, event: dict[str, Any]) -> set[str]:
        """Fold one event in; the top-level keys of :meth:`to_json` that changed."""
        if "seq" in event:
            self.seq = int(event["seq"])
        changed: set[str] = {"seq"}
        if "progress" in event:
            self.data["progress"] = event["progress"]
            changed.add("progress")
        kind = event.get("type")
        handler = _HANDLERS.get(kind) if isinstance(kind, str) else None
        if handler is not None:
            changed |= handler(self, event)
        return changed

    def _merge_instruments(self, roles: dict[str, dict[str, Any]]) -> set[str]:
        merged = dict(self.data["instruments"])
        for role, values in roles.items():
            merged[role] = {**merged.get(role, {}), **values}
        self.data["instruments"] = merged
        return {"instruments"}

    def _on_start(self, event: dict[str, Any]) -> set[str]:
        d = self.data
        d["campaign"] = {
            k: event.get(k)
            for k in ("name", "kind", "run_dir", "directions_per_location", "bs_position_m")
        }
        d["poses_planned"] = event.get("poses", [])
        d["status"] = "running"
        d["end"] = {}
        return {"campaign", "poses_planned", "status", "end"}

    def _on_step(self, event: dict[str, Any]) -> set[str]:
        d = self.data
        d["step"] = {k: event.get(k) for k in ("index", "step", "describe", "fields")}
        changed = {"step"}
        fields = event.get("fields", {})
        if event.get("step") == "orient":  # bistatic: the rotator targets commanded
            targets = {
                role: {"target_deg": fields[key]}
                for role, key in (
                    ("ue_rotator", "ue_azimuth_deg"),
                    ("bs_rotator", "bs_azimuth_deg"),
                )
                if fields.get(key) is not None
            }
            changed |= self._merge_instruments(targets)
        if event.get("step") in ("move_cart", "move_ue"):
            pos = fields.get("position_m")
            if pos is not None and pos not in d["poses_done"]:
                d["poses_done"] = [*d["poses_done"], pos]
                changed.add("poses_done")
        return changed

    def _on_instruments(self, event: dict[str, Any]) -> set[str]:
        return self._merge_instruments(event.get("roles", {}))

    def _on_safe(self, event: dict[str, Any]) -> set[str]:
        """RF off wherever it was on, but for the roles whose safe state was not confirmed."""
        problems = event.get("problems", [])
        merged = {}
        for role, values in self.data["instruments"].items():
            values = dict(values)
            if "rf_on" in values and not any(p.startswith(f"{role}:") for p in problems):
                values["rf_on"] = False
            merged[role] = values
        self.data["instruments"] = merged
        if not problems:
            return {"instruments"}
        self._faults.append({"type": "safe", "problems": problems, "time": event.get("time")})
        return {"instruments", "faults"}

    def _on_fault_log(self, event: dict[str, Any]) -> set[str]:
        """``fault``, ``recovered`` and ``skip``: an entry of the fault log (and its count)."""
        self._faults.append({k: v for k, v in event.items() if k not in ("progress", "seq")})
        counter = {"fault": "fault_count", "recovered": "recoveries"}.get(event["type"])
        if counter is None:
            return {"faults"}
        self.data[counter] += 1
        return {"faults", counter}

    def _on_capture(self, event: dict[str, Any]) -> set[str]:
        self.data["last_capture"] = {
            k: v for k, v in event.items() if k not in ("progress", "seq", "type")
        }
        return {"last_capture"}

    def _on_capture_summary(self, event: dict[str, Any]) -> set[str]:
        self.data["spectrum"] = {k: v for k, v in event.items() if k not in ("seq", "type")}
        return {"spectrum"}

    def _on_blob(self, event: dict[str, Any]) -> set[str]:
        """``chart`` or ``rsrp``: the PNG kept apart, its description, its map points."""
        kind = event["type"]
        png = event.get("png_b64")
        if png:
            self.blobs[kind] = base64.b64decode(png)
        meta = {k: v for k, v in event.items() if k not in ("png_b64", "type")}
        meta["version"] = self.seq
        self.data[kind] = meta
        points = event.get("map_points")
        if not points:
            return {kind}
        self.data["map_points"] = [*self.data["map_points"], *points]
        return {kind, "map_points"}

    def _on_map(self, event: dict[str, Any]) -> set[str]:
        self.data["map_points"] = list(event.get("map_points", []))
        return {"map_points"}

    def _on_heartbeat(self, event: dict[str, Any]) -> set[str]:
        self.data["publisher"] = {k: v for k, v in event.items() if k != "type"}
        return {"publisher"}

    def _on_end(self, event: dict[str, Any]) -> set[str]:
        self.data["status"] = event.get("outcome", "finished")
        self.data["end"] = {k: v for k, v in event.items() if k not in ("type", "seq", "progress")}
        return {"status", "end"}


_HANDLERS: dict[str, Callable[[MonitorState, dict[str, Any]], set[str]]] = {
    "start": MonitorState._on_start,
    "step": MonitorState._on_step,
    "instruments": MonitorState._on_instruments,
    "safe": MonitorState._on_safe,
    "fault": MonitorState._on_fault_log,
    "recovered": MonitorState._on_fault_log,
    "skip": MonitorState._on_fault_log,
    "capture": MonitorState._on_capture,
    "capture_summary": MonitorState._on_capture_summary,
    "chart": MonitorState._on_blob,
    "rsrp": MonitorState._on_blob,
    "map": MonitorState._on_map,
    "heartbeat": MonitorState._on_heartbeat,
    "end": MonitorState._on_end,
}
