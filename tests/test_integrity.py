"""Damaged captures: verdicts, status, process and resume (issue 13, item 3).

One dry run (9 captures) is damaged three ways: a flipped byte (corrupt), a cut data file
(truncated), a deleted data file with its metadata kept (missing). ``status`` names each,
``process`` leaves them out and lists them in ``metrics.json``, ``resume`` sets their files
aside (byte for byte) and measures exactly those again, the new files equal to an undamaged run's.
"""

from __future__ import annotations

import errno
import importlib.util
import json
import os
import shutil
import stat
from pathlib import Path
from typing import Any

import pytest
import yaml
from builders import ROOT

from acquisition import session
from acquisition.config import load_config
from acquisition.integrity import (
    CORRUPT,
    INTACT,
    MISSING,
    TRUNCATED,
    capture_record_from_disk,
    check_capture,
    intact_meta_paths,
    verify_run,
)
from acquisition.plan import build_plan
from acquisition.run_dir import Manifest, RunDirectory

_spec = importlib.util.spec_from_file_location("run_campaign", ROOT / "run_campaign.py")
run_campaign = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(run_campaign)


@pytest.fixture(scope="module")
def reference(small_config, tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("reference")
    config = small_config(tmp)  # 3 locations x 3 directions: a location keeps 2 after damage
    data = yaml.safe_load(config.read_text())
    data["plan"]["locations"]["count"] = 3
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    run, outcome = session.start(config, tmp / "run", dry=True, live=False)
    assert not outcome.skipped and outcome.interrupted is None
    return run.path


def damaged_copy(reference: Path, tmp_path: Path) -> tuple[Path, dict[str, str]]:
    """A copy of the reference run with three captures damaged; returns (run, id -> status)."""
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    ids = sorted(p.stem for p in (run / "captures").glob("*.sigmf-data"))
    corrupt, truncated, deleted = ids[1], ids[3], ids[8]  # one per location
    data = run / "captures" / f"{corrupt}.sigmf-data"
    raw = bytearray(data.read_bytes())
    raw[len(raw) // 2] ^= 0x01  # one flipped bit
    data.write_bytes(bytes(raw))
    cut = run / "captures" / f"{truncated}.sigmf-data"
    cut.write_bytes(cut.read_bytes()[:1000])
    (run / "captures" / f"{deleted}.sigmf-data").unlink()
    return run, {corrupt: CORRUPT, truncated: TRUNCATED, deleted: MISSING}


def test_verdicts_name_each_kind_of_damage(reference: Path, tmp_path: Path) -> None:
    run, damage = damaged_copy(reference, tmp_path)
    report = verify_run(RunDirectory(run))
    got = {c: v.status for c, v in report.verdicts.items() if not v.intact}
    assert got == damage
    assert report.counts() == {INTACT: 6, CORRUPT: 1, TRUNCATED: 1, MISSING: 1}
    assert {v.capture_id for v in report.damaged} == set(damage)
    kept = {p.name.removesuffix(".sigmf-meta") for p in intact_meta_paths(run)}
    assert kept.isdisjoint(damage) and len(kept) == 6


def test_a_metadata_rewritten_to_match_the_data_is_caught_by_the_manifest(
    reference: Path, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    cid = sorted(p.stem for p in (run / "captures").glob("*.sigmf-data"))[0]
    record = Manifest(run / "manifest.jsonl").read().completed_captures()[cid]
    assert check_capture(run / "captures", cid, record).intact
    assert not check_capture(run / "captures", cid, {**record, "sha512": "0" * 128}).intact


def test_status_says_corrupt_truncated_missing(
    reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run, damage = damaged_copy(reference, tmp_path)
    assert run_campaign.main(["status", str(run)]) == 0
    out = capsys.readouterr().out
    for cid, status in damage.items():
        assert f"{status}: {cid}" in out


def test_process_leaves_damaged_captures_out_and_lists_them(
    reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run, damage = damaged_copy(reference, tmp_path)
    code = run_campaign.main(["process", str(run), "--workers", "1"])
    captured = capsys.readouterr()
    assert code == run_campaign.EXIT_FAILED, captured
    assert "Traceback" not in captured.err
    for cid, status in damage.items():
        assert f"{cid}: {status}" in captured.err
    metrics = json.loads((run / "processed" / "metrics.json").read_text())
    assert {d["capture_id"]: d["status"] for d in metrics["damaged_captures"]} == damage


def test_process_refuses_when_no_capture_is_intact(
    reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    for data in (run / "captures").glob("*.sigmf-data"):
        data.write_bytes(data.read_bytes()[:-4])
    assert run_campaign.main(["process", str(run)]) == run_campaign.EXIT_FAILED
    err = capsys.readouterr().err
    assert "no intact capture" in err and err.count(": truncated") == 9


def test_resume_measures_exactly_the_damaged_captures_again(
    data_bytes, reference: Path, tmp_path: Path
) -> None:
    run, damage = damaged_copy(reference, tmp_path)
    before = {
        p.name: p.read_bytes() for cid in damage for p in (run / "captures").glob(f"{cid}.sigmf-*")
    }
    faults_before = len(Manifest(run / "manifest.jsonl").read().faults())
    run_dir, outcome = session.resume(run, live=False)
    assert sorted(outcome.completed) == sorted(damage) and not outcome.skipped
    assert data_bytes(run) == data_bytes(reference)  # re-measured as an undamaged run did
    # the damaged files are kept, unchanged, under captures/damaged/
    kept = {p.name: p.read_bytes() for p in (run / "captures" / "damaged").rglob("*.sigmf-*")}
    assert kept == before
    reading = run_dir.manifest.read()
    captures = list(reading.of_type("capture"))
    assert sorted(r["capture_id"] for r in captures) == sorted(data_bytes(reference))
    assert {d["capture_id"]: d["status"] for d in reading.damaged()} == damage
    for d in reading.damaged():
        assert d["record"]["type"] == "capture"  # the old record, kept as evidence
        for moved in d["moved_to"]:
            assert (run / moved).is_file()
    assert len(reading.faults()) == faults_before
    assert verify_run(run_dir).counts()[INTACT] == 9


def test_recovered_record_after_a_crash_is_complete(reference: Path, tmp_path: Path) -> None:
    """A capture whose metadata was published but whose manifest line the crash prevented:
    resume writes it a record with everything the executor's record has."""
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    manifest = run / "manifest.jsonl"
    lines = manifest.read_text().splitlines()
    victim = next(i for i, line in enumerate(lines) if '"type": "capture"' in line)
    original = json.loads(lines.pop(victim))
    manifest.write_text("\n".join(lines) + "\n")
    plan = build_plan(load_config(run / "config.yaml"))
    step = next(c for c in plan.captures() if c.capture_id == original["capture_id"])
    rebuilt = capture_record_from_disk(run / "captures", step)
    for key in ("capture_id", "sha512", "samples", "bytes", "location", "direction_index"):
        assert rebuilt[key] == original[key], key
    _, outcome = session.resume(run, live=False)
    assert outcome.completed == []
    record = Manifest(manifest).read().completed_captures()[original["capture_id"]]
    assert record["recovered"] is True
    assert {k: record[k] for k in rebuilt} == rebuilt


class FullDisk:
    """``os.write`` as on a disk with ``budget`` bytes left for files under ``root``: once the
    budget is spent every write there fails with ENOSPC (pipes, sockets and ptys are untouched,
    so the simulators keep working)."""

    def __init__(self, root: Path, budget: int):
        self.root, self.budget, self.refused = str(root), budget, 0
        self._write = os.write

    def __call__(self, fd: int, data: Any) -> int:
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            target = ""
        if target.startswith(self.root) and stat.S_ISREG(os.fstat(fd).st_mode):
            n = len(memoryview(data).cast("B"))
            if n > self.budget:
                self.refused += 1
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            self.budget -= n
        return self._write(fd, data)


def test_disk_full_is_a_clear_message_and_resume_finishes(
    data_bytes, reference: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    config = tmp_path / "small.yaml"
    shutil.copyfile(next(reference.parent.glob("*.yaml")), config)
    per_capture = next((reference / "captures").glob("*.sigmf-data")).stat().st_size
    run = tmp_path / "run"
    tx_bytes = sum(p.stat().st_size for p in (reference / "tx").iterdir())
    disk = FullDisk(run, budget=tx_bytes + int(3.5 * per_capture))  # room for 3 captures and a half
    monkeypatch.setattr(os, "write", disk)
    code = run_campaign.main(["dry-run", str(config), "--out", str(run), "--no-process"])
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert code == run_campaign.EXIT_FAILED and disk.refused >= 1
    assert "Traceback" not in err and "disk full while writing" in err, err
    report = verify_run(RunDirectory(run))
    done = report.intact
    left = 9 - len(done)
    assert 1 <= len(done) <= 3 and f"the {left} capture(s) left need about" in err, err
    needed_mb = float(err.split("need about ")[1].split(" MB")[0])
    assert needed_mb * 1e6 == pytest.approx(left * per_capture, rel=0.05)
    # what is on disk is consistent: complete captures intact, no partial file left
    assert not report.with_status(CORRUPT, TRUNCATED)
    on_disk = {p.name.split(".")[0] for p in (run / "captures").iterdir() if p.is_file()}
    assert on_disk == set(done)
    _, outcome = session.resume(run, live=False)
    assert not outcome.skipped and verify_run(RunDirectory(run)).counts()[INTACT] == 9
    assert data_bytes(run) == data_bytes(reference)


def test_process_of_a_run_whose_manifest_is_damaged_is_a_clear_error(
    reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    lines = (run / "manifest.jsonl").read_text().splitlines()
    lines[1] = lines[1][: len(lines[1]) // 2]  # cut in the middle of the file, not at its end
    (run / "manifest.jsonl").write_text("\n".join(lines) + "\n")
    assert run_campaign.main(["process", str(run)]) == run_campaign.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "line 2 is not valid JSON" in err and "Traceback" not in err
