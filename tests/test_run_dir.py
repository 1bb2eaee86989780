"""Run directory and manifest: append-only, durable, and readable after a crash."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from builders import ROOT

from acquisition.run_dir import Manifest, RunDirectory, RunDirectoryError


def test_create_lays_out_the_contract(tmp_path: Path) -> None:
    run = RunDirectory.create(tmp_path / "r1", {"kind": "monostatic", "name": "x"})
    for sub in ("captures", "tx", "truth", "processed"):
        assert (run.path / sub).is_dir()
    assert yaml.safe_load(run.config_path.read_text()) == {"kind": "monostatic", "name": "x"}
    with pytest.raises(RunDirectoryError, match="resume"):
        RunDirectory.create(tmp_path / "r1", {})
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "file").write_text("x")
    with pytest.raises(RunDirectoryError, match="not empty"):
        RunDirectory.create(tmp_path / "junk", {})
    with pytest.raises(RunDirectoryError, match="not a run directory"):
        RunDirectory.open(tmp_path / "junk")


def test_manifest_round_trip_and_completed_captures(tmp_path: Path) -> None:
    m = Manifest(tmp_path / "manifest.jsonl")
    m.append({"type": "capture", "capture_id": "loc000_dir000", "samples": 10})
    m.append({"type": "fault", "capture_id": "loc000_dir001", "error": {"type": "X"}})
    m.append({"type": "capture", "capture_id": "loc000_dir001", "samples": 10})
    r = m.read()
    assert set(r.completed_captures()) == {"loc000_dir000", "loc000_dir001"}
    assert len(r.faults()) == 1 and r.torn_line is None
    assert all("time" in rec for rec in r.records)


def test_torn_last_line_after_sigkill_is_skipped_and_repaired(tmp_path: Path) -> None:
    path = tmp_path / "manifest.jsonl"
    code = (
        "import sys, os, signal\n"
        "from acquisition.run_dir import Manifest\n"
        f"m = Manifest(__import__('pathlib').Path({str(path)!r}))\n"
        "for i in range(50):\n"
        "    m.append({'type': 'capture', 'capture_id': f'c{i:03d}'})\n"
        # a writer killed in the middle of a line: write half a line, then SIGKILL ourselves
        f"fd = os.open({str(path)!r}, os.O_WRONLY | os.O_APPEND)\n"
        'os.write(fd, b\'{"type": "capt\')\n'
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, timeout=60)
    assert p.returncode == -signal.SIGKILL
    m = Manifest(path)
    reading = m.read()
    assert len(reading.completed_captures()) == 50
    assert reading.torn_line is not None
    assert m.repair() is not None
    m.append({"type": "run", "event": "resumed"})
    lines = path.read_text().splitlines()
    assert len(lines) == 51 and all(json.loads(line) for line in lines)


def test_corruption_before_the_last_line_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "manifest.jsonl"
    path.write_text('{"type": "run"}\nnot json\n{"type": "run"}\n')
    with pytest.raises(RunDirectoryError, match="line 2"):
        Manifest(path).read()


def test_append_is_fsynced_whole_lines(tmp_path: Path, monkeypatch) -> None:
    synced = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real(fd)))
    m = Manifest(tmp_path / "manifest.jsonl")
    m.append({"type": "capture", "capture_id": "a"})
    assert synced, "append must fsync"
    assert (tmp_path / "manifest.jsonl").read_text().endswith("\n")
