"""The run directory and its manifest: what a campaign leaves on disk (ARCHITECTURE.md,
"Contracts").

::

    RUN_DIR/
      config.yaml      the resolved config, as run
      manifest.jsonl   one JSON line per event, appended and fsynced
      captures/        SigMF recordings
      tx/              the transmitted reference waveform(s)
      truth/           dry runs only: scenario and node poses as the simulator used them
      processed/       processing outputs

The manifest is append-only. Every line is one JSON object with a ``type``:

* ``run``: the campaign started, resumed, was interrupted or finished (``event``);
* ``capture``: a capture completed and verified (its id, sample count, sha512, attempts);
* ``fault``: an instrument fault (the typed error, the step, the attempt, what the runner did);
* ``skip``: a capture given up under ``faults.on_exhausted: skip`` (resume measures it);
* ``damaged``: a capture found corrupt, truncated or missing by ``resume``, its files set aside
  under ``captures/damaged/`` (``moved_to``) and its old capture record kept in ``record``.

Lines are written whole, flushed and fsynced, so after a crash (even SIGKILL) every line but
possibly a torn last one is intact; readers skip a torn last line and say so. The manifest holds
at most one ``capture`` record per capture: the one rewrite (:meth:`Manifest.retire_captures`,
atomic, at resume) turns the record of a damaged capture into its ``damaged`` record before the
capture is measured again.
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

MANIFEST = "manifest.jsonl"
CONFIG = "config.yaml"
SUBDIRS = ("captures", "tx", "truth", "processed")


class RunDirectoryError(ValueError):
    """A run directory is missing, not a run directory, or would be overwritten."""


def fsync_directory(path: Path) -> None:
    """Make a rename or a new file in ``path`` durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: temporary name, fsync, rename, fsync directory."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_directory(path.parent)


@dataclass
class ManifestReading:
    """The manifest as read back: its records, and whether a torn last line was skipped."""

    records: list[dict[str, Any]] = field(default_factory=list)
    torn_line: str | None = None

    def of_type(self, kind: str) -> Iterator[dict[str, Any]]:
        return (r for r in self.records if r.get("type") == kind)

    def completed_captures(self) -> dict[str, dict[str, Any]]:
        """capture_id -> its (last) capture record."""
        return {r["capture_id"]: r for r in self.of_type("capture")}

    def faults(self) -> list[dict[str, Any]]:
        return list(self.of_type("fault"))

    def damaged(self) -> list[dict[str, Any]]:
        """Captures resume found damaged and set aside (each was then measured again)."""
        return list(self.of_type("damaged"))


class Manifest:
    """Append-only, fsynced JSON-lines log of a run."""

    def __init__(self, path: Path):
        self.path = path

    def append(self, record: dict[str, Any]) -> dict[str, Any]:
        """Append one record (``time`` is added), flushed and fsynced before returning."""
        record = {"time": time.time(), **record}
        line = json.dumps(record, sort_keys=True, default=_json_default) + "\n"
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line.encode())
            os.fsync(fd)
        finally:
            os.close(fd)
        return record

    def read(self) -> ManifestReading:
        if not self.path.exists():
            return ManifestReading()
        text = self.path.read_text(encoding="utf-8", errors="replace")
        lines = text.split("\n")
        reading = ManifestReading()
        for i, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                reading.records.append(json.loads(line))
            except json.JSONDecodeError:
                if i >= len(lines) - 2:  # the last line, possibly cut by a crash
                    reading.torn_line = line
                else:
                    raise RunDirectoryError(
                        f"{self.path}: line {i + 1} is not valid JSON (the manifest is corrupt "
                        "somewhere other than its last line)"
                    ) from None
        return reading

    def retire_captures(self, damaged: dict[str, dict[str, Any]]) -> None:
        """Turn the ``capture`` record of every capture in ``damaged`` (id -> what was found:
        status, reason, moved_to) into a ``damaged`` record holding the old one, atomically; a
        damaged capture without a capture record gets its ``damaged`` record appended."""
        if not damaged:
            return
        records, seen = [], set()
        for r in self.read().records:
            cid = r.get("capture_id")
            if r.get("type") == "capture" and cid in damaged:
                seen.add(cid)
                r = {"time": time.time(), "type": "damaged", **damaged[cid], "record": r}
            records.append(r)
        for cid in damaged.keys() - seen:
            records.append({"time": time.time(), "type": "damaged", **damaged[cid]})
        text = "".join(json.dumps(r, sort_keys=True, default=_json_default) + "\n" for r in records)
        write_atomic(self.path, text.encode())

    def repair(self) -> str | None:
        """Drop a torn last line so that appends start on a fresh line. Returns what was cut."""
        reading = self.read()
        if reading.torn_line is None:
            return None
        good = "".join(json.dumps(r, sort_keys=True) + "\n" for r in reading.records)
        write_atomic(self.path, good.encode())
        return reading.torn_line


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _below(name: str) -> property:
    """The path ``<run>/<name>``, as a read-only property of a :class:`RunDirectory`."""
    return property(lambda run: run.path / name, doc=f"The run's {name} (a Path).")


class RunDirectory:
    """One campaign's directory on disk."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    captures = _below("captures")
    tx = _below("tx")
    truth = _below("truth")
    processed = _below("processed")
    config_path = _below(CONFIG)

    @property
    def manifest(self) -> Manifest:
        return Manifest(self.path / MANIFEST)

    @classmethod
    def create(cls, path: str | Path, resolved_config: dict[str, Any]) -> RunDirectory:
        """Make a new run directory holding ``resolved_config``; refuse to reuse a run."""
        run = cls(path)
        if run.path.exists() and any(run.path.iterdir()):
            if (run.path / MANIFEST).exists() or (run.path / CONFIG).exists():
                raise RunDirectoryError(
                    f"{run.path} already holds a run; use 'resume {run.path}' to finish it or "
                    "choose another --out"
                )
            raise RunDirectoryError(f"{run.path} exists and is not empty; choose another --out")
        run.path.mkdir(parents=True, exist_ok=True)
        for sub in SUBDIRS:
            (run.path / sub).mkdir(exist_ok=True)
        text = yaml.safe_dump(resolved_config, sort_keys=False)
        write_atomic(run.config_path, text.encode())
        return run

    @classmethod
    def open(cls, path: str | Path) -> RunDirectory:
        """Open an existing run directory (for resume, status, process)."""
        run = cls(path)
        if not run.path.is_dir():
            raise RunDirectoryError(f"{run.path}: no such run directory")
        if not run.config_path.is_file():
            raise RunDirectoryError(f"{run.path}: not a run directory (no {CONFIG})")
        for sub in SUBDIRS:
            (run.path / sub).mkdir(exist_ok=True)
        return run

    def log_run_event(self, event: str, **extra: Any) -> dict[str, Any]:
        return self.manifest.append(
            {
                "type": "run",
                "event": event,
                "host": socket.gethostname(),
                "pid": os.getpid(),
                **extra,
            }
        )
