"""The bistatic SSB-sweep campaign on a dry run: verified captures whose SSB annotations sit on
the NR frame, per-SSB power that peaks on the LOS beam pair, the PA and its virtual anchors as
truth, injected faults recovered and recorded, resume after SIGKILL byte for byte."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any
from unittest.mock import MagicMock

import builders
import numpy as np
import pytest

from acquisition import session
from acquisition.bistatic import (
    BistaticExecutor,
    BsNode,
    burst_tx_scale,
    next_frame_start_s,
    ssb_spans,
)
from acquisition.config import load_config
from acquisition.lab import Lab
from acquisition.nr import Numerology
from acquisition.plan import build_plan
from acquisition.recorder import read_capture, read_reference, verify_capture
from acquisition.run_dir import Manifest, RunDirectory
from acquisition.schedule import ssb_sweep
from acquisition.ssb_waveform import ssb_burst_waveform
from instruments.base import InstrumentDisconnected, InstrumentError
from instruments.codebook import DftCodebook
from instruments.usrp import BurstError, TxStats

ROOT = Path(__file__).resolve().parents[1]
FS_HZ = 122.88e6
C_M_S = 299_792_458.0


# one definition of each, in builders.py (the conftest fixtures small_hall_config and
# data_bytes), under the names this module's tests and its importers use
small_config = builders.hall_config
data_bytes = builders.capture_data_bytes


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("bistatic")
    run, outcome = session.start(small_config(tmp), tmp / "run", dry=True, live=False)
    return run, outcome


# ----------------------------------------------------------------------------- unit level


def test_tx_burst_scaled_to_the_mean_ssb_power() -> None:
    numerology = Numerology(120, 1024)
    sweep = ssb_sweep(numerology, "paper", guard_samples=40)
    burst = ssb_burst_waveform(numerology, "paper", 1)
    full_scale_dbm = 9.5  # 20 dBm at 31.5 dB, TX gain 21 dB
    scale = burst_tx_scale(burst, sweep, tx_power_dbm=0.0, full_scale_dbm=full_scale_dbm)
    x = burst * scale
    # each SSB is 4 OFDM symbols (TS 38.211 7.4.3.1) of 1024 + 72 samples: 4384 samples
    start, count = ssb_spans(sweep)
    assert np.all(count == 4 * (1024 + 72))
    on = np.concatenate([x[s : s + n] for s, n in zip(start, count, strict=True)])
    power_dbm = full_scale_dbm + 10 * np.log10(np.mean(np.abs(on) ** 2))
    assert power_dbm == pytest.approx(0.0, abs=0.01)
    assert max(np.abs(x.real).max(), np.abs(x.imag).max()) <= 1.0
    # 15 dB TX gain: full scale 3.5 dBm, less than the SSB's ~8.6 dB crest factor above 0 dBm
    with pytest.raises(ValueError, match="would clip the BS DAC"):
        burst_tx_scale(burst, sweep, tx_power_dbm=0.0, full_scale_dbm=3.5)


def test_frame_starts_are_on_the_10ms_grid() -> None:
    assert next_frame_start_s(2.0, 0.25, 0.01) == pytest.approx(2.25, abs=1e-12)
    t0 = next_frame_start_s(2.2637, 0.25, 0.01)
    assert t0 == pytest.approx(2.52, abs=1e-12)
    assert t0 >= 2.2637 + 0.25


# ----------------------------------------------------------------------------- the dry run


def test_dry_run_records_verified_captures(clean_run) -> None:
    run, outcome = clean_run
    assert outcome.interrupted is None and not outcome.skipped and outcome.faults == 0
    plan = build_plan(load_config(run.config_path))
    reading = run.manifest.read()
    assert sorted(reading.completed_captures()) == sorted(plan.capture_ids())
    for cid in plan.capture_ids():
        assert verify_capture(run.captures, cid)
    assert [r["event"] for r in reading.of_type("run")] == ["start", "finished"]
    assert (run.tx / "ssb_burst.sigmf-meta").is_file()
    assert (run.tx / "ssb_burst-symbols.sigmf-meta").is_file()
    states = json.loads((run.truth / "instruments.json").read_text())
    assert states["bs_usrp"]["tx_gain_db"] == 0.0  # made safe: TX gain at its minimum
    assert states["bs_usrp"]["tx_rf_hz"] == pytest.approx(28e9)


def test_ssb_annotations_follow_the_frame_and_the_exhaustive_sweep(clean_run) -> None:
    run, _ = clean_run
    samples, meta = read_capture(run.captures, "a_p000_o0")
    assert samples.size == 1_228_800  # one 10 ms frame at 122.88 MS/s
    ann = meta["annotations"]
    assert len(ann) == 64
    k = np.array([a["mmsense:ssb_index"] for a in ann])
    assert np.array_equal(k, np.arange(64))
    # exhaustive sweep [II-B1]: BS beam k mod 8, UE beam k div 8
    assert [a["mmsense:bs_beam"] for a in ann] == list(k % 8)
    assert [a["mmsense:ue_beam"] for a in ann] == list(k // 8)
    # SSB 0 on symbols 2..5 of slot 0: symbol 0 has the long CP (72 + 64 samples at FFT 1024,
    # TS 38.211 5.3.1), symbol 1 the normal 72
    assert ann[0]["core:sample_start"] == (1024 + 136) + (1024 + 72)
    assert all(a["core:sample_count"] == 4 * (1024 + 72) for a in ann)
    capture = meta["captures"][0]
    assert capture["core:frequency"] == pytest.approx(28e9)
    assert capture["mmsense:lo_rx_hz"] == pytest.approx(25.2e9)  # 2.8 GHz IF + LO = 28 GHz
    assert capture["mmsense:if_hz"] == pytest.approx(2.8e9)
    # rotator readbacks: alpha + mount offset (BS GS-232B mounted at 90 deg, UE at 0)
    assert capture["mmsense:rotator_tx_deg"] == pytest.approx(135.0 + 90.0)
    assert capture["mmsense:rotator_rx_deg"] == pytest.approx(-45.0)
    t0 = capture["mmsense:hw_time_s"]
    assert t0 == capture["mmsense:frame_start_s"]
    assert abs(t0 / 0.01 - round(t0 / 0.01)) < 1e-9  # on the 10 ms frame grid


def test_per_ssb_power_peaks_at_the_los_beam_pair(clean_run) -> None:
    run, _ = clean_run
    samples, meta = read_capture(run.captures, "a_p000_o0")
    capture = meta["captures"][0]
    bs = np.array(capture["mmsense:bs_position_m"])
    ue = np.array(capture["mmsense:position_m"])
    aod_deg = math.degrees(math.atan2(ue[1] - bs[1], ue[0] - bs[0]))
    aoa_deg = math.degrees(math.atan2(bs[1] - ue[1], bs[0] - ue[0]))
    # eq. (1): a beam at dictionary angle theta points at theta + alpha
    theta_bs = (aod_deg - capture["mmsense:bs_orientation_deg"]) % 360.0
    theta_ue = (aoa_deg - capture["mmsense:ue_orientation_deg"]) % 360.0
    directions = DftCodebook().directions_deg()  # eq. (7)
    want = (int(np.argmin(abs(directions - theta_bs))), int(np.argmin(abs(directions - theta_ue))))
    energy = np.array(
        [
            np.sum(np.abs(samples[a["core:sample_start"] : a["core:sample_start"] + 4384]) ** 2)
            for a in meta["annotations"]
        ]
    )
    best = meta["annotations"][int(np.argmax(energy))]
    assert (best["mmsense:bs_beam"], best["mmsense:ue_beam"]) == want


def test_ssb_arrives_one_los_delay_after_the_common_frame_start(clean_run) -> None:
    """BS burst and UE capture were both timed at t0 on the shared PPS timebase, so the SSB on
    the LOS beam pair lags the transmitted reference by |UE - BS| / c (1.64 samples here)."""
    run, _ = clean_run
    samples, meta = read_capture(run.captures, "a_p000_o0")
    reference, _, _ = read_reference(run.tx, "ssb_burst")
    capture = meta["captures"][0]
    distance_m = np.linalg.norm(
        np.subtract(capture["mmsense:position_m"], capture["mmsense:bs_position_m"])
    )
    los_delay_samples = distance_m / C_M_S * FS_HZ
    starts = [a["core:sample_start"] for a in meta["annotations"]]
    s = max(starts, key=lambda s0: float(np.sum(np.abs(samples[s0 : s0 + 4384]) ** 2)))
    y = samples[s - 64 : s + 4384 + 64].astype(complex)
    x = reference[s - 64 : s + 4384 + 64].astype(complex)
    up = 16  # cross-correlation interpolated to 1/16 sample by zero-padding its spectrum
    spectrum = np.fft.fft(y) * np.conj(np.fft.fft(x))
    padded = np.zeros(y.size * up, dtype=complex)
    half = y.size // 2
    padded[:half], padded[-(y.size - half) :] = spectrum[:half], spectrum[half:]
    lag = int(np.argmax(np.abs(np.fft.ifft(padded))))
    lag_samples = (lag if lag < padded.size // 2 else lag - padded.size) / up
    assert lag_samples == pytest.approx(los_delay_samples, abs=0.1)


def test_truth_has_poses_and_the_virtual_anchors(clean_run) -> None:
    run, _ = clean_run
    poses = [json.loads(line) for line in (run.truth / "poses.jsonl").read_text().splitlines()]
    assert [p["position_m"] for p in poses] == [[3.267, 3.09], [4.067, 3.09]]
    features = json.loads((run.truth / "features.json").read_text())["features"]
    by_id = {f["id"]: (f["kind"], f["x"], f["y"]) for f in features}
    assert by_id["pa"] == ("pa", 5.667, 6.29)
    # the paper states the VA of wall 1 (y = 7.660 m) at (5.667, 9.030) m [V-A]
    kind, x, y = by_id["va-wall-1"]
    assert kind == "va" and x == pytest.approx(5.667) and y == pytest.approx(9.030, abs=1e-9)
    assert by_id["va-wall-2"][1:] == pytest.approx((-5.667, 6.29))  # wall 2: x = 0
    assert by_id["va-wall-3"][1:] == pytest.approx((5.667, -6.29))  # wall 3: y = 0


def test_an_orientation_change_polls_once_its_slew_is_over(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # each orientation change turns the BS 90 deg at 30 deg/s and the UE 90 deg at 20 deg/s;
    # the executor waits the longer slew on the lab clock before the first poll, so each mount
    # is asked where it is about once, on arrival; polled every 0.2 s from the start, the UE's
    # was asked 24 times a change
    asked = builders.count_rotator_queries(monkeypatch)
    per_change: list[dict[str, int]] = []
    orient = BistaticExecutor._orient

    def counted_orient(self: BistaticExecutor, step: Any) -> None:
        before = len(asked)
        orient(self, step)
        during = asked[before:]
        per_change.append({r: during.count(r) for r in ("ue_rotator", "bs_rotator")})

    monkeypatch.setattr(BistaticExecutor, "_orient", counted_orient)
    _, outcome = session.start(small_config(tmp_path), tmp_path / "run", dry=True, live=False)
    assert outcome.faults == 0
    print(f"rotator queries per orientation change {per_change}")
    assert len(per_change) >= 3
    # the first change has no readback to measure its slew from
    for counts in per_change[1:]:
        assert all(1 <= c <= 2 for c in counts.values()), per_change


def test_injected_faults_are_recovered_and_recorded(tmp_path: Path) -> None:
    faults = [
        {"instrument": "bs_rotator", "fault": "stall", "at_capture": 0},  # next move stops short
        {"instrument": "ue_usrp", "fault": "overflow", "at_capture": 1},
    ]
    recorded = builders.faulted_dry_run(small_config(tmp_path, faults=faults), tmp_path / "run", 4)
    seen = {(f["error"]["instrument"], f["error"]["type"], f["step"]) for f in recorded}
    assert ("bs_rotator", "MoveTimeout", "orient") in seen, seen
    assert ("ue_usrp", "CaptureError", "sweep_capture") in seen, seen


def test_unknown_fault_target_is_a_clear_error(tmp_path: Path) -> None:
    cfg = small_config(tmp_path, faults=[{"instrument": "bs_vst", "fault": "overflow"}])
    with pytest.raises(ValueError, match="no simulated instrument 'bs_vst'"):
        session.start(cfg, tmp_path / "run", dry=True, live=False)


# ----------------------------------------------------------------------------- resume


def _run_campaign(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(ROOT / "run_campaign.py"), *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _done(run: Path) -> int:
    manifest = run / "manifest.jsonl"
    return len(Manifest(manifest).read().completed_captures()) if manifest.exists() else 0


@pytest.mark.slow
def test_resume_after_sigkill_equals_uninterrupted_run(tmp_path: Path) -> None:
    config = small_config(tmp_path)
    expected = builders.uninterrupted_capture_bytes(config, tmp_path)
    assert len(expected) == 4

    run = tmp_path / "killed"
    rng = random.Random(3)
    proc = _run_campaign("dry-run", str(config), "--out", str(run), "--no-process")
    kills = 0
    while _done(run) < 4 and kills < 2:
        target = _done(run) + 1
        deadline = time.monotonic() + 120
        while _done(run) < target and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        if proc.poll() is not None or _done(run) >= 4:
            break
        time.sleep(rng.uniform(0.0, 0.5))  # somewhere inside the next orient or capture
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        kills += 1
        proc = _run_campaign("resume", str(run), "--no-process")
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, (out, err)
    assert kills >= 1
    builders.assert_resumed_run_equals(run, expected)


@pytest.mark.parametrize("fault", ["unpowered", "corrupt_readback"])
def test_array_faults_are_open_time_faults(tmp_path: Path, fault: str) -> None:
    """Armed at capture 0 they are in place when the array is opened, and the run stops with
    the array's typed error; asked for mid-run they are refused with the key and the reason."""
    from acquisition.campaign import CampaignAborted
    from instruments.base import InstrumentError

    cfg = small_config(tmp_path, faults=[{"instrument": "ue_array", "fault": fault}])
    with pytest.raises((CampaignAborted, InstrumentError)) as info:
        session.start(cfg, tmp_path / "run", dry=True, live=False)
    error = info.value.error if isinstance(info.value, CampaignAborted) else info.value
    assert error.instrument == "ue_array"
    late = small_config(
        tmp_path, faults=[{"instrument": "ue_array", "fault": fault, "at_capture": 2}], name="late"
    )
    with pytest.raises(ValueError, match=r"inject_faults\[0\].*open-time fault"):
        session.start(late, tmp_path / "late", dry=True, live=False)


def test_an_array_fault_no_driver_checks_is_refused(tmp_path: Path) -> None:
    cfg = small_config(tmp_path, faults=[{"instrument": "ue_array", "fault": "pll_unlock"}])
    with pytest.raises(ValueError, match=r"inject_faults\[0\].*would go unnoticed"):
        session.start(cfg, tmp_path / "run", dry=True, live=False)


# ----------------------------------------------------------------------------- executor faults


def _fake_ue_usrp() -> MagicMock:
    """A UE radio that answers what ``prepare_radio`` and a sweep ask, with the config's IF."""
    usrp = MagicMock()
    usrp.tune_rx.return_value = usrp.tune_tx.return_value = usrp.rx_freq_hz = 2.8e9
    usrp.set_rx_rate.return_value = usrp.set_tx_rate.return_value = FS_HZ
    usrp.set_rx_gain.return_value, usrp.set_tx_gain.return_value = 25.0, 0.0
    usrp.time_now_s.return_value = 5.0
    return usrp


def _fake_executor(tmp_path: Path) -> tuple[BistaticExecutor, MagicMock, Lab]:
    """A prepared executor on a fake UE lab and a fake BS node (no simulator)."""
    campaign = load_config(small_config(tmp_path))
    lab = Lab()
    lab.add("ue_usrp", _fake_ue_usrp())
    lab.add("ue_array", MagicMock())
    bs = MagicMock(spec=BsNode)
    bs.prepare.return_value = {
        "radio": {"tx_if_hz": 2.8e9, "tx_gain_db": 21.0, "tx_rate_hz": FS_HZ},
        "tx_scale": 0.1,
    }
    bs.wait_pps.return_value = 5.0  # the UE's time too: one PPS edge
    bs.start_sweep.return_value = {"gpio_words": 129}
    run = RunDirectory.create(tmp_path / "run", campaign.model_dump(mode="json"))
    executor = BistaticExecutor(campaign, lab, run, person=None, bs=bs)
    executor.prepare()
    return executor, bs, lab


def test_a_bs_tx_fault_in_a_capture_the_ue_lost_is_recorded_too(tmp_path: Path) -> None:
    executor, bs, lab = _fake_executor(tmp_path)
    lab.ue_usrp.capture.side_effect = InstrumentError(
        "capture incomplete", instrument="ue_usrp", command="capture"
    )
    underflow = BurstError(
        "TX burst failed", stats=TxStats(sent=10, acked=True, underflows=1), instrument="bs_usrp"
    )

    def finish_sweep(*, raise_on_error: bool = True) -> dict:
        if raise_on_error:
            raise underflow
        return {"acked": True, "underflows": 1}

    bs.finish_sweep.side_effect = finish_sweep
    step = build_plan(executor.c).captures()[0]
    with pytest.raises(InstrumentError, match="capture incomplete"):
        executor.execute(step)
    assert executor.recovery_faults() == [underflow]  # for the runner's manifest
    assert executor.recovery_faults() == []


def test_a_failed_recovery_fails_the_step_and_the_next_one_finishes_it(tmp_path: Path) -> None:
    executor, bs, lab = _fake_executor(tmp_path)
    step = build_plan(executor.c).captures()[0]
    opened: list[MagicMock] = []

    def reopen(role: str) -> MagicMock:
        usrp = _fake_ue_usrp()  # lost again while being set up, the first time only
        usrp.set_clock_source.side_effect = [
            InstrumentDisconnected("lost again", instrument=role, command="set_clock_source"),
            None,
        ]
        opened.append(usrp)
        return usrp

    executor.reopen = reopen
    lost = InstrumentDisconnected("link lost", instrument="ue_usrp", command="capture")
    with pytest.raises(InstrumentDisconnected, match="lost again"):
        executor.recover(step, lost)
    assert lab.ue_usrp is opened[0] and not opened[0].set_time_next_pps.called
    # the next attempt meets another fault: its recovery sets the radio up and syncs it
    executor.recover(step, InstrumentError("late", instrument="ue_usrp", command="capture"))
    assert len(opened) == 1 and opened[0].set_rx_gain.called
    assert opened[0].set_time_next_pps.called and bs.arm_pps.call_count == 2

    bs.recover.side_effect = InstrumentDisconnected("agent gone", instrument="bs_agent")
    with pytest.raises(InstrumentDisconnected, match="agent gone"):
        executor.recover(step, InstrumentDisconnected("lost", instrument="bs_agent"))
