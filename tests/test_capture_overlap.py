"""The runner saves each capture on a background thread while the next one is simulated
(issue 15): the run directory is the one synchronous saving writes, manifest lines stay in plan
order and appear only once their capture is durable, a save that fails is the run's error
attributed to its capture, and an interrupt while a save is in flight loses nothing complete."""

from __future__ import annotations

import errno
import functools
import json
import os
import signal
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import pytest
import yaml

from acquisition import campaign, session
from acquisition.campaign import CampaignAborted, CampaignRunner, DiskFullError
from acquisition.capture_writer import CaptureWriter, PendingSave
from acquisition.config import load_config
from acquisition.monitor.events import EventLog
from acquisition.plan import build_plan
from acquisition.recorder import verify_capture
from acquisition.run_dir import Manifest

TIMING = {"time", "elapsed_s", "duration_s"}  # differ run to run (wall clock), or may


def synchronous(monkeypatch: pytest.MonkeyPatch) -> None:
    """Sessions from here on run with the synchronous reference (overlap off)."""
    monkeypatch.setattr(
        session, "CampaignRunner", functools.partial(CampaignRunner, overlap_saves=False)
    )


def failing_save(
    monkeypatch: pytest.MonkeyPatch, capture_id: str | None = None, error: Exception | None = None
) -> list[tuple[str, str]]:
    """The executor's ``save_capture`` raises ``error`` for ``capture_id`` (writing nothing,
    as the real one leaves nothing after a failure). Returns (capture id, thread name) of
    every save asked for."""
    real, calls = campaign.save_capture, []

    def save(captures_dir: Any, cid: str, *args: Any, **kw: Any) -> Any:
        calls.append((cid, threading.current_thread().name))
        if cid == capture_id and error is not None:
            raise error
        return real(captures_dir, cid, *args, **kw)

    monkeypatch.setattr(campaign, "save_capture", save)
    return calls


def planned_ids(config: Path) -> list[str]:
    return build_plan(load_config(config)).capture_ids()


def manifest_sequence(run: Path) -> list[dict[str, Any]]:
    """Every manifest record but run events, without the fields that differ run to run (and a
    fault's message, which names the simulator's temporary serial port)."""
    sequence = []
    for r in Manifest(run / "manifest.jsonl").read().records:
        if r["type"] in ("run", "instrument_snapshot"):
            continue
        r = {k: v for k, v in r.items() if k not in TIMING}
        if "error" in r:
            r["error"] = {k: v for k, v in r["error"].items() if k != "message"}
        sequence.append(r)
    return sequence


def metadata_without_datetimes(path: Path) -> dict[str, Any]:
    meta = json.loads(path.read_text())
    for segment in meta["captures"]:
        segment.pop("core:datetime")
    return meta


def on_disk(run: Path) -> set[str]:
    """Captures with any file in ``captures/``."""
    return {p.name.split(".")[0] for p in (run / "captures").iterdir() if p.is_file()}


def test_overlapped_run_is_byte_identical_to_synchronous_saving(
    small_config, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    faults = [  # faults while the previous capture is being saved: their lines come after it
        {"instrument": "vst", "fault": "overflow", "at_capture": 2},
        {"instrument": "rotator_tx", "fault": "no_reply", "at_capture": 4},
    ]
    config = small_config(tmp_path, faults=faults)
    calls = failing_save(monkeypatch)  # fails nothing; notes the threads
    overlapped, _ = session.start(config, tmp_path / "overlapped", dry=True, live=False)
    assert {name for _, name in calls} != {threading.main_thread().name}  # in the background
    synchronous(monkeypatch)
    reference, _ = session.start(config, tmp_path / "reference", dry=True, live=False)
    a, b = overlapped.path, reference.path
    files = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    for rel in files:
        if rel.name.endswith(".sigmf-meta"):
            assert metadata_without_datetimes(a / rel) == metadata_without_datetimes(b / rel), rel
        elif rel.name != "manifest.jsonl":
            assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    sequence = manifest_sequence(a)
    assert sequence == manifest_sequence(b)
    plan = build_plan(load_config(config))
    ids = plan.capture_ids()
    assert [r["capture_id"] for r in sequence if r["type"] == "capture"] == ids
    assert {r["capture_id"] for r in sequence if r["type"] == "fault"} >= {ids[2]}
    # plan order: the step of each line (a capture's, or the fault's) never goes back
    step_of = {getattr(s, "capture_id", None): i for i, s in enumerate(plan.steps)}
    steps = [
        step_of[r["capture_id"]] if r["type"] == "capture" else r["step_index"] for r in sequence
    ]
    assert steps == sorted(steps)
    # core:datetime is when the capture was acquired: capture 1 was acquired while capture 0
    # was being saved, before capture 0's manifest line was written
    line_0 = next(r for r in Manifest(a / "manifest.jsonl").read().of_type("capture"))
    meta_1 = json.loads((a / "captures" / f"{ids[1]}.sigmf-meta").read_text())
    acquired_1 = datetime.fromisoformat(meta_1["captures"][0]["core:datetime"])
    assert line_0["capture_id"] == ids[0] and acquired_1.timestamp() < line_0["time"]


def test_a_background_save_out_of_space_is_the_same_disk_full_error(
    small_config, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = small_config(tmp_path)
    ids = planned_ids(config)
    victim = ids[3]  # the first capture of the second location
    errors = {}
    for mode in ("overlapped", "synchronous"):
        if mode == "synchronous":
            synchronous(monkeypatch)
        calls = failing_save(monkeypatch, victim, OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
        run = tmp_path / mode
        with pytest.raises(DiskFullError) as caught:
            session.start(config, run, dry=True, live=False)
        errors[mode] = caught.value
        assert f"disk full while writing {victim} " in str(caught.value)
        assert caught.value.left == len(ids) - 3
        # every capture before it recorded and intact, nothing of it or after it on disk
        reading = Manifest(run / "manifest.jsonl").read()
        recorded = [r["capture_id"] for r in reading.of_type("capture")]
        assert recorded == ids[:3]
        assert all(verify_capture(run / "captures", cid) for cid in recorded)
        assert on_disk(run) == set(ids[:3])
        assert [r["event"] for r in reading.of_type("run")] == ["start", "disk_full"]
        if mode == "overlapped":
            assert dict(calls)[victim] != threading.main_thread().name
    a, b = errors["overlapped"], errors["synchronous"]
    assert (a.left, a.needed_bytes) == (b.left, b.needed_bytes)
    monkeypatch.undo()  # room again: resume measures what is missing
    _, outcome = session.resume(tmp_path / "overlapped", live=False)
    assert outcome.completed == ids[3:]


def test_interrupt_while_a_save_is_in_flight_records_it_and_resume_measures_the_rest(
    small_config, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = small_config(tmp_path)
    ids = planned_ids(config)
    victim = ids[1]
    real, in_flight = campaign.save_capture, threading.Event()

    def save(captures_dir: Any, cid: str, *args: Any, **kw: Any) -> Any:
        if cid == victim:  # Ctrl-C while this capture is being written
            in_flight.set()
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # let the main thread meet it (with or without, all must hold)
        return real(captures_dir, cid, *args, **kw)

    monkeypatch.setattr(campaign, "save_capture", save)
    run, outcome = session.start(config, tmp_path / "run", dry=True, live=False)
    assert in_flight.is_set() and outcome.interrupted == "SIGINT"
    reading = run.manifest.read()
    recorded = [r["capture_id"] for r in reading.of_type("capture")]
    assert recorded == outcome.completed == ids[:2]  # the capture in flight finished, recorded
    assert on_disk(run.path) == set(recorded)  # and nothing else (the next one acquired only)
    assert all(verify_capture(run.captures, cid) for cid in recorded)
    assert reading.of_type("run").__next__()["event"] == "start"
    assert [r["event"] for r in reading.of_type("run")][-1] == "interrupted"
    monkeypatch.undo()
    _, resumed = session.resume(run.path, live=False)
    assert resumed.completed == ids[2:]  # nothing complete re-measured, the rest measured
    assert [r["capture_id"] for r in run.manifest.read().of_type("capture")] == ids


@pytest.mark.parametrize("overlap", [True, False], ids=["overlapped", "synchronous"])
def test_a_save_error_other_than_disk_full_propagates(
    small_config, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, overlap: bool
) -> None:
    config = small_config(tmp_path)
    ids = planned_ids(config)
    if not overlap:
        synchronous(monkeypatch)
    failing_save(monkeypatch, ids[2], OSError(errno.EIO, "I/O error on the capture disk"))
    with pytest.raises(OSError, match="I/O error on the capture disk") as caught:
        session.start(config, tmp_path / "run", dry=True, live=False)
    assert caught.value.errno == errno.EIO and not isinstance(caught.value, DiskFullError)
    reading = Manifest(tmp_path / "run" / "manifest.jsonl").read()
    assert [r["capture_id"] for r in reading.of_type("capture")] == ids[:2]
    assert [r["event"] for r in reading.of_type("run")] == ["start", "crashed"]
    assert on_disk(tmp_path / "run") == set(ids[:2])


def test_the_writer_holds_one_save_at_a_time_and_raises_its_error_at_wait() -> None:
    with CaptureWriter() as writer:
        release = threading.Event()
        writer.submit(PendingSave("a", lambda: {"capture_id": "a"} if release.wait() else {}))
        with pytest.raises(RuntimeError, match="'b' submitted while 'a' is still being saved"):
            writer.submit(PendingSave("b", dict))
        pending = writer.in_flight
        release.set()
        assert pending is not None and writer.wait() == (pending, {"capture_id": "a"})

        def broken() -> dict[str, Any]:
            raise ValueError("samples hold non-finite values")

        writer.submit(PendingSave("b", broken))
        with pytest.raises(ValueError, match="non-finite"):
            writer.wait()
        assert writer.in_flight is None and writer.wait() is None


@pytest.mark.parametrize("overlap", [True, False], ids=["overlapped", "synchronous"])
def test_an_abort_records_the_capture_before_it_and_tells_it_before_the_end(
    small_config, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, overlap: bool
) -> None:
    config = small_config(
        tmp_path, faults=[{"instrument": "vst", "fault": "overflow", "at_capture": 2}]
    )
    data = yaml.safe_load(config.read_text())
    data["faults"] = {"max_retries": 0, "on_exhausted": "stop"}
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    ids = planned_ids(config)
    if not overlap:
        synchronous(monkeypatch)
    log = EventLog()
    with pytest.raises(CampaignAborted, match=ids[2]):
        session.start(config, tmp_path / "run", dry=True, live=False, observer=log)
    reading = Manifest(tmp_path / "run" / "manifest.jsonl").read()
    lines = [(r["type"], r.get("capture_id")) for r in reading.records if r["type"] != "run"]
    assert lines[1:] == [("capture", ids[0]), ("capture", ids[1]), ("fault", ids[2])]
    assert on_disk(tmp_path / "run") == set(ids[:2])
    # the monitor hears of both captures, in order, and of the fault, all before the end (with
    # overlap a capture is told once the next step has run, so after that step's fault)
    told = [(e["type"], e.get("capture_id")) for e in log.events]
    assert [t for t in told if t[0] == "capture"] == [("capture", ids[0]), ("capture", ids[1])]
    assert told.index(("end", None)) > max(
        told.index(("capture", ids[1])), told.index(("fault", ids[2]))
    )
