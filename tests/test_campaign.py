"""The campaign runner on a dry run: captures complete and verified, every injected fault
recovered and recorded, RF off after Ctrl-C / SIGTERM, resume after SIGKILL byte for byte."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import builders
import pytest
import yaml
from builders import ROOT

from acquisition import session
from acquisition.campaign import needed_steps
from acquisition.config import load_config
from acquisition.plan import build_plan
from acquisition.recorder import verify_capture
from acquisition.run_dir import Manifest

# one definition, in builders.py (the conftest fixtures small_config, data_bytes); re-exported
# for the module that still imports them from here (test_monostatic_pipeline)
small_config = builders.corridor_config
data_bytes = builders.capture_data_bytes


def test_needed_steps_skip_done_captures_and_their_moves(small_config, tmp_path: Path) -> None:
    plan = build_plan(load_config(small_config(tmp_path)))
    ids = [c.capture_id for c in plan.captures()]
    steps = plan.steps
    assert all(needed_steps(steps, set()))
    need = needed_steps(steps, set(ids[:4]))  # location 0 done, 1 of location 1 done
    kinds = [
        (s.kind, getattr(s, "capture_id", None)) for s, n in zip(steps, need, strict=True) if n
    ]
    assert kinds == [
        ("move_cart", None),
        ("point_horns", None),
        ("capture", ids[4]),
        ("point_horns", None),
        ("capture", ids[5]),
    ]
    assert not any(needed_steps(steps, set(ids)))


def test_dry_run_records_verified_captures(small_config, tmp_path: Path) -> None:
    run, outcome = session.start(small_config(tmp_path), tmp_path / "run", dry=True, live=False)
    assert outcome.interrupted is None and not outcome.skipped
    reading = run.manifest.read()
    assert sorted(reading.completed_captures()) == sorted(
        c.capture_id for c in build_plan(load_config(run.config_path)).captures()
    )
    for cid, record in reading.completed_captures().items():
        assert verify_capture(run.captures, cid)
        meta = json.loads((run.captures / f"{cid}.sigmf-meta").read_text())
        assert meta["global"]["core:sha512"] == record["sha512"]
        assert meta["captures"][0]["mmsense:lo_tx_hz"] == pytest.approx(24.5e9)
    assert (run.tx / "uplink_ofdm.sigmf-meta").is_file()
    assert (run.truth / "scenario.yaml").is_file()
    poses = [json.loads(line) for line in (run.truth / "poses.jsonl").read_text().splitlines()]
    assert [p["position_m"] for p in poses] == [[40.0, 1.0], [41.0, 1.0]]
    states = json.loads((run.truth / "instruments.json").read_text())
    assert states["lo_tx"]["rf_on"] is False and states["vst"]["rf_output_on"] is False
    assert [r["event"] for r in reading.of_type("run")] == ["start", "finished"]


def test_a_move_polls_once_its_slew_is_over(
    small_config, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # each scan step turns both rotators 10 deg at their configured 6 deg/s; the executor
    # waits that slew on the lab clock before the first poll, so a mount is asked where it is
    # about once on arrival, once for the nearest equivalent of the move's target and once for
    # the capture's metadata; polled every 0.2 s through the slew it was asked 11.7 times a
    # capture
    asked = builders.count_rotator_queries(monkeypatch)
    run, outcome = session.start(small_config(tmp_path), tmp_path / "run", dry=True, live=False)
    assert outcome.faults == 0
    n_captures = len(run.manifest.read().completed_captures())
    for role in ("rotator_tx", "rotator_rx"):
        per_capture = asked.count(role) / n_captures
        assert 2.0 <= per_capture <= 4.0, (role, per_capture)


def test_every_injected_fault_is_recovered_and_recorded(small_config, tmp_path: Path) -> None:
    faults = [
        {"instrument": "lo_tx", "fault": "no_reply", "at_capture": 1},  # VISA timeout
        {"instrument": "lo_rx", "fault": "scpi_error", "at_capture": 2},  # at the next tune
        {"instrument": "rotator_tx", "fault": "stall", "at_capture": 3},  # next move stops short
        {"instrument": "rotator_rx", "fault": "no_reply", "at_capture": 3},  # serial silence
        {"instrument": "vst", "fault": "overflow", "at_capture": 4},
        {"instrument": "lo_rx", "fault": "disconnect", "at_capture": 5},
    ]
    recorded = builders.faulted_dry_run(small_config(tmp_path, faults=faults), tmp_path / "run", 6)
    seen = {(f["error"]["instrument"], f["error"]["type"]) for f in recorded}
    for expected in [
        ("lo_tx", "InstrumentTimeout"),
        ("lo_rx", "CommandRejected"),
        ("rotator_tx", "MoveTimeout"),
        ("rotator_rx", "InstrumentTimeout"),
        ("vst", "StreamError"),
        ("lo_rx", "InstrumentDisconnected"),
    ]:
        assert expected in seen, (expected, seen)


def test_unknown_fault_target_is_a_clear_error(small_config, tmp_path: Path) -> None:
    cfg = small_config(tmp_path, faults=[{"instrument": "lo_x", "fault": "no_reply"}])
    with pytest.raises(ValueError, match="no simulated instrument 'lo_x'"):
        session.start(cfg, tmp_path / "run", dry=True, live=False)


def _dry_run_process(config: Path, out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            str(ROOT / "run_campaign.py"),
            *args,
            "dry-run",
            str(config),
            "--out",
            str(out),
            "--no-process",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_captures(run: Path, n: int, proc: subprocess.Popen, timeout_s: float = 120) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"dry run ended early: {proc.communicate()}")
        manifest = run / "manifest.jsonl"
        if manifest.exists() and len(Manifest(manifest).read().completed_captures()) >= n:
            return
        time.sleep(0.02)
    raise AssertionError("timed out waiting for captures")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_during_capture_leaves_rf_off(
    small_config, tmp_path: Path, sig: signal.Signals
) -> None:
    config = small_config(tmp_path)
    run = tmp_path / "run"
    proc = _dry_run_process(config, run)
    _wait_for_captures(run, 2, proc)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert "resume" in out and "Traceback" not in err
    states = json.loads((run / "truth" / "instruments.json").read_text())
    assert states["lo_tx"]["rf_on"] is False and states["lo_rx"]["rf_on"] is False
    assert states["vst"]["rf_output_on"] is False
    reading = Manifest(run / "manifest.jsonl").read()
    assert reading.torn_line is None
    assert [r["event"] for r in reading.of_type("run")][-1] == "interrupted"
    # no partial capture: every data file is a complete, verified capture in the manifest
    done = reading.completed_captures()
    on_disk = {p.stem for p in (run / "captures").glob("*.sigmf-data")}
    assert on_disk == set(done)
    assert all(verify_capture(run / "captures", cid) for cid in done)


@pytest.mark.slow
def test_resume_after_sigkill_equals_uninterrupted_run(small_config, tmp_path: Path) -> None:
    config = small_config(tmp_path)
    expected = builders.uninterrupted_capture_bytes(config, tmp_path)
    assert len(expected) == 6

    run = tmp_path / "killed"
    rng = random.Random(7)
    proc = _dry_run_process(config, run)
    kills = 0
    while True:
        done = (
            len(Manifest(run / "manifest.jsonl").read().completed_captures())
            if (run / "manifest.jsonl").exists()
            else 0
        )
        if done >= 6 or kills >= 3:
            break
        target = min(6, done + rng.randint(1, 2))
        try:
            _wait_for_captures(run, target, proc)
        except AssertionError:
            break  # finished before we could kill it
        time.sleep(rng.uniform(0.0, 0.15))  # somewhere inside the next capture
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        kills += 1
        proc = subprocess.Popen(
            [sys.executable, str(ROOT / "run_campaign.py"), "resume", str(run), "--no-process"],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
    out, err = proc.communicate(timeout=300)
    assert proc.returncode in (0, -signal.SIGKILL), (out, err)
    if proc.returncode != 0:
        r = subprocess.run(
            [sys.executable, str(ROOT / "run_campaign.py"), "resume", str(run), "--no-process"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 0, (r.stdout, r.stderr)
    assert kills >= 1
    builders.assert_resumed_run_equals(run, expected)


def _flaky_reopen(monkeypatch: pytest.MonkeyPatch, role: str, failures: int | None) -> list[str]:
    """Make re-opening ``role`` fail with a lost link ``failures`` times (None: always)."""
    from acquisition import lab as lab_module
    from instruments.base import InstrumentDisconnected

    real, calls = lab_module.open_role, []

    def open_role(campaign, r, backends):
        if r == role and calls.count(r) >= 1 and (failures is None or calls.count(r) <= failures):
            calls.append(r)
            raise InstrumentDisconnected("link lost again while re-opening", instrument=r)
        calls.append(r)
        return real(campaign, r, backends)

    monkeypatch.setattr(session, "open_role", open_role)
    monkeypatch.setattr(lab_module, "open_role", open_role)
    return calls


def test_a_link_lost_again_while_re_opening_is_retried(
    small_config, tmp_path: Path, monkeypatch
) -> None:
    faults = [{"instrument": "rotator_tx", "fault": "disconnect", "at_capture": 1}]
    _flaky_reopen(monkeypatch, "rotator_tx", failures=1)
    run, outcome = session.start(
        small_config(tmp_path, faults=faults), tmp_path / "run", dry=True, live=False
    )
    assert not outcome.skipped and len(outcome.completed) == 6
    actions = [(f["error"]["instrument"], f["action"]) for f in run.manifest.read().faults()]
    assert ("rotator_tx", "recover") in actions and ("rotator_tx", "retry") in actions


def test_a_link_that_never_comes_back_is_skipped_under_on_exhausted_skip(
    small_config, tmp_path: Path, monkeypatch
) -> None:
    config = small_config(tmp_path, faults=[{"instrument": "rotator_tx", "fault": "disconnect"}])
    data = yaml.safe_load(config.read_text())
    data["faults"] = {"max_retries": 2, "on_exhausted": "skip"}
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    _flaky_reopen(monkeypatch, "rotator_tx", failures=None)
    run, outcome = session.start(config, tmp_path / "run", dry=True, live=False)
    assert outcome.interrupted is None and outcome.skipped  # completed, not crashed
    faults = run.manifest.read().faults()
    retried = [f for f in faults if f["action"] in ("retry", "skip")]
    assert max(f["attempt"] for f in retried) == 3  # max_retries 2: three attempts per step
    assert {f["action"] for f in faults} >= {"retry", "recover", "skip"}
