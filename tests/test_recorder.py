"""SigMF I/Q recorder: byte-exact recordings, losses never hidden, metadata atomic.

Expected values are derived independently of the recorder: the counter-pattern source's sample
i is the little-endian word ``i mod 2**32`` (so a capture's file must equal
``np.arange(n, dtype="<u4")``), hashes come from hashlib, validity from the ``sigmf`` package's
own validator, and fault counts from what the injected fault did to the hardware timeline
(e.g. a 100-sample jump in hardware time must be reported as exactly 100 dropped samples).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
import sigmf
from builders import ROOT
from sigmf.utils import parse_iso8601_datetime

from acquisition.disk_rate import write_rate_bytes_per_s
from acquisition.recorder import (
    Annotation,
    CaptureCorruptError,
    CaptureExistsError,
    CaptureFields,
    CounterPatternSource,
    Recorder,
    RecorderBusyError,
    RecvResult,
    list_complete_captures,
    read_capture,
    read_reference,
    save_capture,
    save_reference,
    ssb_annotation,
    verify_capture,
)

FS_HZ = 122.88e6
F_RF_HZ = 28e9
BUF = 4096


def counter_bytes(start: int, n: int) -> bytes:
    """The pattern's bytes for samples [start, start + n): little-endian (i mod 2^32)."""
    return ((np.arange(n, dtype=np.uint64) + start) % (1 << 32)).astype("<u4").tobytes()


def sigmf_validate_strict(meta_path: Path) -> sigmf.SigMFFile:
    """Load with checksum verification and validate, undeclared-namespace warnings as errors."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        recording = sigmf.sigmffile.fromfile(meta_path, skip_checksum=False)
        recording.validate()
    return recording


def files_of(directory: Path, capture_id: str) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.startswith(capture_id + "."))


def snapshot(path: Path) -> tuple[bytes, int]:
    return path.read_bytes(), path.stat().st_mtime_ns


class ArraySource:
    """fc32 source playing back a given complex64 array; hardware time i / fs."""

    sample_format = "fc32"

    def __init__(self, samples: np.ndarray, sample_rate_hz: float):
        self.samples = np.asarray(samples, dtype=np.complex64)
        self.sample_rate_hz = sample_rate_hz
        self.position = 0

    def recv_into(self, buffer: np.ndarray) -> RecvResult:
        n = min(len(buffer), len(self.samples) - self.position)
        buffer[:n] = self.samples[self.position : self.position + n]
        result = RecvResult(n, self.position / self.sample_rate_hz, timeouts=0 if n else 1)
        self.position += n
        return result


class FaultySource:
    """A counter-pattern source whose ``at_call``-th recv_into suffers ``fault``."""

    sample_format = "sc16"

    def __init__(self, fault: str, at_call: int = 3):
        self.inner = CounterPatternSource(FS_HZ, start_time_s=5.0)
        self.sample_rate_hz = FS_HZ
        self.fault = fault
        self.at_call = at_call
        self.calls = 0

    def recv_into(self, buffer: np.ndarray) -> RecvResult:
        self.calls += 1
        if self.calls != self.at_call:
            return self.inner.recv_into(buffer)
        if self.fault == "silent_gap":  # 100 samples vanish, no flag: only the clock tells
            self.inner.position += 100
            return self.inner.recv_into(buffer)
        if self.fault == "reported_drop":  # overflow that says how much was lost
            self.inner.position += 50
            return dataclasses.replace(self.inner.recv_into(buffer), overflows=1, dropped=50)
        if self.fault == "overflow":
            return dataclasses.replace(self.inner.recv_into(buffer), overflows=1)
        if self.fault == "late":
            return RecvResult(0, None, late=1)
        if self.fault == "timeout":
            return RecvResult(0, None, timeouts=1)
        if self.fault == "silent_zero":
            return RecvResult(0)
        if self.fault == "too_many":
            return RecvResult(len(buffer) + 1, 0.0)
        raise AssertionError(self.fault)


@pytest.fixture
def captures(tmp_path: Path) -> Path:
    d = tmp_path / "captures"
    d.mkdir()
    return d


def record_good(captures: Path, capture_id: str = "good", n: int = 3 * BUF + 123):
    rec = Recorder(CounterPatternSource(FS_HZ), captures, buffer_samples=BUF, n_buffers=8)
    return rec.record(capture_id, n, frequency_hz=F_RF_HZ)


# --------------------------------------------------------------------------- complete captures


def test_finite_capture_is_byte_exact_valid_sigmf_with_hash_and_extension(captures: Path) -> None:
    n = 3 * BUF + 123  # three full buffers and a partial one
    t_before = datetime.now(UTC)
    source = CounterPatternSource(FS_HZ, start_time_s=12.5)
    rec = Recorder(source, captures, buffer_samples=BUF, n_buffers=8)
    annotations = [
        ssb_annotation(k * 1000, 548, ssb_index=k, bs_beam=k % 8, ue_beam=k // 8) for k in range(8)
    ]
    result = rec.record(
        "loc000_dir007",
        n,
        frequency_hz=F_RF_HZ,
        capture=CaptureFields(
            location=0,
            direction_index=7,
            tx_beam=3,
            rx_beam=4,
            rotator_tx_deg=-12.25,
            lo_tx_hz=24.5e9,
        ),
        global_fields={
            "campaign": "corridor",
            "config_sha256": "ab" * 32,
            "n_locations": np.int64(3),
        },
        annotations=annotations,
    )
    assert result.complete and result.reason == ""
    data = captures / "loc000_dir007.sigmf-data"
    meta_path = captures / "loc000_dir007.sigmf-meta"
    raw = data.read_bytes()
    assert raw == counter_bytes(0, n)
    assert result.sha512 == hashlib.sha512(raw).hexdigest()

    recording = sigmf_validate_strict(meta_path)  # also recomputes and compares core:sha512
    g = recording.get_global_info()
    assert g["core:sha512"] == hashlib.sha512(raw).hexdigest()
    assert {"name": "mmsense", "version": "0.1.0", "optional": False} in g["core:extensions"]
    assert g["core:datatype"] == "ci16_le"
    assert g["core:sample_rate"] == FS_HZ
    assert g["mmsense:full_scale"] == 32767
    assert g["mmsense:samples"] == n == len(raw) // 4
    for key in ("overflows", "dropped", "late", "timeouts"):
        assert g[f"mmsense:{key}"] == 0
        assert getattr(result.counts, key) == 0
    assert result.counts.samples_received == result.counts.samples_written == n
    assert g["mmsense:campaign"] == "corridor" and g["mmsense:n_locations"] == 3
    assert g["core:recorder"].startswith("mmsense")

    (segment,) = recording.get_captures()
    assert segment["core:sample_start"] == 0
    assert segment["core:frequency"] == F_RF_HZ
    assert segment["mmsense:hw_time_s"] == pytest.approx(12.5, abs=1e-12)
    assert segment["mmsense:direction_index"] == 7 and segment["mmsense:location"] == 0
    assert segment["mmsense:rotator_tx_deg"] == -12.25 and segment["mmsense:lo_tx_hz"] == 24.5e9
    started = parse_iso8601_datetime(segment["core:datetime"])
    assert abs((started - t_before).total_seconds()) < 5.0

    got = recording.get_annotations()
    assert [a["mmsense:ssb_index"] for a in got] == list(range(8))
    assert [a["core:sample_start"] for a in got] == [k * 1000 for k in range(8)]
    assert all(a["core:sample_count"] == 548 for a in got)
    assert [(a["mmsense:bs_beam"], a["mmsense:ue_beam"]) for a in got][5] == (5, 0)

    assert verify_capture(captures, "loc000_dir007")
    assert list_complete_captures(captures) == ["loc000_dir007"]
    assert files_of(captures, "loc000_dir007") == [
        "loc000_dir007.sigmf-data",
        "loc000_dir007.sigmf-meta",
    ]


def test_recorder_is_reusable_and_the_stream_continues_across_captures(captures: Path) -> None:
    source = CounterPatternSource(FS_HZ)
    rec = Recorder(source, captures, buffer_samples=BUF, n_buffers=4)
    a = rec.record("a", 5000, frequency_hz=F_RF_HZ)
    b = rec.record("b", 7000, frequency_hz=F_RF_HZ)
    assert a.complete and b.complete
    assert (captures / "b.sigmf-data").read_bytes() == counter_bytes(5000, 7000)
    assert b.hw_time_s == pytest.approx(5000 / FS_HZ, abs=1e-12)


def test_fc32_source_to_ci16_scales_rounds_and_saturates(captures: Path) -> None:
    k = np.arange(-32767, 32768, 7, dtype=np.float64)  # exact full-scale multiples
    x = np.concatenate(
        [
            (k + 1j * k[::-1]) / 32767,
            [1.5 - 2.0j, 0.4 / 32767 + 0.6j / 32767, -1.0 + 1.0j],
        ]
    ).astype(np.complex64)
    playback = ArraySource(x, 1e6)  # not real time: it may wait for the writer
    rec = Recorder(playback, captures, buffer_samples=1000, n_buffers=4, backpressure=True)
    result = rec.record("conv", len(x), frequency_hz=F_RF_HZ)
    assert result.complete
    iq = np.frombuffer((captures / "conv.sigmf-data").read_bytes(), "<i2").reshape(-1, 2)
    m = len(k)
    assert np.array_equal(iq[:m, 0], k.astype(np.int16))
    assert np.array_equal(iq[:m, 1], k[::-1].astype(np.int16))
    assert iq[m].tolist() == [32767, -32768]  # beyond full scale saturates, never wraps
    assert iq[m + 1].tolist() == [0, 1]  # round to nearest
    assert iq[m + 2].tolist() == [-32767, 32767]

    y, meta = read_capture(captures, "conv", check_hash=True)
    assert y.dtype == np.complex64 and meta["global"]["mmsense:full_scale"] == 32767
    # the same samples and metadata as sigmf's own reader gives (read_capture reads the JSON
    # and the components itself, for speed)
    reference = sigmf.sigmffile.fromfile(captures / "conv.sigmf-meta", autoscale=False)
    components = reference.read_samples().view(np.float32)  # sigmf's ints, as float32
    assert np.array_equal(y.view(np.float32), components / np.float32(32767))
    assert meta == json.loads((captures / "conv.sigmf-meta").read_text())
    inside = np.s_[:m]
    # quantisation error of a 16-bit converter at full scale 32767: at most half an LSB
    assert np.max(np.abs(y[inside].real - x[inside].real)) <= 0.5 / 32767 + 1e-7
    assert np.max(np.abs(y[inside].imag - x[inside].imag)) <= 0.5 / 32767 + 1e-7


def test_in_memory_record_matches_the_streaming_recording(captures: Path) -> None:
    rng = np.random.default_rng(3)
    x = (1.2 * rng.uniform(-1, 1, 7000) + 1.2j * rng.uniform(-1, 1, 7000)).astype(np.complex64)
    rec = Recorder(ArraySource(x, 1e6), captures, buffer_samples=1024, backpressure=True)
    streamed = rec.record("streamed", len(x), frequency_hz=F_RF_HZ)
    saved = save_capture(
        captures,
        "saved",
        x.astype(np.complex128),
        sample_rate_hz=1e6,
        frequency_hz=F_RF_HZ,
        hw_time_s=0.0,
        capture=CaptureFields(ssb_index=5),
        annotations=[ssb_annotation(100, 548, ssb_index=5, bs_beam=1, ue_beam=2)],
    )
    assert streamed.complete and saved.complete and saved.sha512 == streamed.sha512
    assert (captures / "saved.sigmf-data").read_bytes() == (
        captures / "streamed.sigmf-data"
    ).read_bytes()
    recording = sigmf_validate_strict(captures / "saved.sigmf-meta")
    assert recording.get_captures()[0]["mmsense:hw_time_s"] == 0.0
    assert recording.get_global_field("mmsense:samples") == len(x)
    assert verify_capture(captures, "saved")
    with pytest.raises(CaptureExistsError):
        save_capture(captures, "saved", x, sample_rate_hz=1e6, frequency_hz=F_RF_HZ)
    with pytest.raises(TypeError, match="samples"):
        save_capture(captures, "r", x.real, sample_rate_hz=1e6, frequency_hz=F_RF_HZ)
    assert files_of(captures, "r") == []


def test_cf32_recordings_keep_float_samples_exactly(captures: Path) -> None:
    rng = np.random.default_rng(7)
    x = (rng.standard_normal(10_001) + 1j * rng.standard_normal(10_001)).astype(np.complex64)
    rec = Recorder(ArraySource(x, 1e6), captures, datatype="cf32_le", buffer_samples=4096)
    assert rec.record("f", len(x), frequency_hz=F_RF_HZ).complete
    assert (captures / "f.sigmf-data").read_bytes() == x.astype("<c8").tobytes()
    sigmf_validate_strict(captures / "f.sigmf-meta")
    y, meta = read_capture(captures, "f")
    assert meta["global"]["core:datatype"] == "cf32_le" and np.array_equal(y, x)

    # sc16 source into a cf32 file: each component is int16 / 32767, correctly rounded
    rec = Recorder(CounterPatternSource(FS_HZ), captures, datatype="cf32_le", buffer_samples=BUF)
    assert rec.record("g", 9000, frequency_hz=F_RF_HZ).complete
    words = np.arange(9000, dtype=np.uint32)
    i16 = words.view(np.int16).reshape(-1, 2)
    want = (i16.astype(np.float32) / np.float32(32767)).reshape(-1)
    got = np.frombuffer((captures / "g.sigmf-data").read_bytes(), "<f4")
    assert np.array_equal(got, want)


def test_continuous_stream_until_stop(captures: Path) -> None:
    source = CounterPatternSource(10e6, start_time_s=1.0, real_time=True)
    # 1024 x 4096 samples = 0.42 s of buffering at 10 MS/s: a loaded machine's pause in the
    # writer must not overrun a test of stream-until-stop (16 buffers were 6.6 ms)
    rec = Recorder(source, captures, buffer_samples=BUF, n_buffers=1024)
    rec.start_stream("long", frequency_hz=F_RF_HZ, annotations=[Annotation(0, 10, label="start")])
    assert rec.busy and rec.stream_active
    with pytest.raises(RecorderBusyError):
        rec.record("other", 10, frequency_hz=F_RF_HZ)
    time.sleep(0.15)
    result = rec.stop(annotations=[Annotation(1000, 500, fields={"event": "door"})])
    assert result.complete, result.reason
    n = result.counts.samples_written
    assert n > 0.05 * 10e6 and n == result.counts.samples_received
    assert (captures / "long.sigmf-data").read_bytes() == counter_bytes(0, n)
    recording = sigmf_validate_strict(captures / "long.sigmf-meta")
    assert recording.get_global_field("mmsense:samples") == n
    assert [a.get("core:label", a.get("mmsense:event")) for a in recording.get_annotations()] == [
        "start",
        "door",
    ]
    assert not rec.busy


def test_annotation_beyond_a_stopped_stream_discards_it(captures: Path) -> None:
    # a source that waits for the recorder: no loss on a loaded host ends the stream first
    source = CounterPatternSource(1e6)
    rec = Recorder(source, captures, buffer_samples=1000, backpressure=True)
    rec.start_stream("s", frequency_hz=F_RF_HZ)
    time.sleep(0.02)
    with pytest.raises(ValueError, match="beyond"):
        rec.stop(annotations=[Annotation(0, 10**9)])
    assert files_of(captures, "s") == []


# --------------------------------------------------------------------------- losses


@pytest.mark.parametrize(
    ("fault", "expected"),
    [
        ("silent_gap", {"dropped": 100, "discontinuities": 1}),
        ("reported_drop", {"overflows": 1, "dropped": 50}),
        ("overflow", {"overflows": 1}),
        ("late", {"late": 1}),
        ("timeout", {"timeouts": 1}),
        ("silent_zero", {"timeouts": 1}),
    ],
)
def test_a_loss_makes_the_capture_incomplete_and_leaves_others_alone(
    captures: Path, fault: str, expected: dict[str, int]
) -> None:
    assert record_good(captures).complete
    before = {p: snapshot(captures / p) for p in ("good.sigmf-data", "good.sigmf-meta")}

    rec = Recorder(FaultySource(fault), captures, buffer_samples=BUF, n_buffers=8)
    result = rec.record("bad", 6 * BUF, frequency_hz=F_RF_HZ)
    assert not result.complete and result.reason
    counts = result.counts.as_dict()
    for key in ("overflows", "dropped", "late", "timeouts", "discontinuities"):
        assert counts[key] == expected.get(key, 0), (key, counts)
    assert counts["samples_written"] < 6 * BUF
    assert files_of(captures, "bad") == []  # no metadata, and no garbage data either
    assert not verify_capture(captures, "bad")

    assert {p: snapshot(captures / p) for p in before} == before
    assert verify_capture(captures, "good")
    assert list_complete_captures(captures) == ["good"]


def test_source_breaking_the_protocol_raises_and_cleans_up(captures: Path) -> None:
    rec = Recorder(FaultySource("too_many", at_call=2), captures, buffer_samples=BUF)
    with pytest.raises(ValueError, match="n_samples"):
        rec.record("bad", 4 * BUF, frequency_hz=F_RF_HZ)
    assert files_of(captures, "bad") == [] and not rec.busy


def test_pool_exhaustion_is_counted_as_dropped_never_silent(captures: Path) -> None:
    def slow_write(fd: int, view: memoryview) -> int:
        time.sleep(0.004)  # a disk 30x slower than the unpaced source
        return os.write(fd, view)

    n = 64 * BUF
    source = CounterPatternSource(FS_HZ)
    rec = Recorder(source, captures, buffer_samples=BUF, n_buffers=4, write_fn=slow_write)
    result = rec.record("slow", n, frequency_hz=F_RF_HZ)
    assert not result.complete and "overrun" in result.reason
    assert result.counts.recorder_overruns == 1
    assert result.counts.dropped == BUF  # the whole buffer received with nowhere to go
    assert files_of(captures, "slow") == []

    # a source that can wait (simulator): backpressure loses nothing, the waits are counted
    source = CounterPatternSource(FS_HZ)
    rec = Recorder(
        source, captures, buffer_samples=BUF, n_buffers=4, write_fn=slow_write, backpressure=True
    )
    result = rec.record("slow", 16 * BUF, frequency_hz=F_RF_HZ)
    assert result.complete and result.counts.pool_waits > 0 and result.counts.dropped == 0
    assert (captures / "slow.sigmf-data").read_bytes() == counter_bytes(0, 16 * BUF)


def test_real_time_source_overflows_when_the_host_stops_draining() -> None:
    """The simulated FIFO: a caller 0.1 s late at 1 MS/s with a 20 ms FIFO loses > 80e3 samples."""
    source = CounterPatternSource(1e6, real_time=True, fifo_depth_s=0.02)
    buf = np.zeros((1000, 2), np.int16)
    first = source.recv_into(buf)
    time.sleep(0.1)
    late = source.recv_into(buf)
    assert first.overflows == 0 and late.overflows == 1
    assert 80_000 <= late.dropped <= 150_000
    # the time stamp jumps by exactly the samples dropped (plus the 1000 delivered before)
    assert late.time_s - first.time_s == pytest.approx((1000 + late.dropped) / 1e6, abs=1e-12)


# --------------------------------------------------------------------------- atomic metadata


def test_failure_between_tmp_and_rename_leaves_no_metadata(
    captures: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert record_good(captures).complete
    before = snapshot(captures / "good.sigmf-meta")

    def broken_rename(src: object, dst: object) -> None:
        raise OSError(5, "Input/output error (injected)")

    monkeypatch.setattr(os, "replace", broken_rename)
    rec = Recorder(CounterPatternSource(FS_HZ), captures, buffer_samples=BUF)
    with pytest.raises(OSError, match="injected"):
        rec.record("x", 5000, frequency_hz=F_RF_HZ)
    monkeypatch.undo()
    assert files_of(captures, "x") == []
    assert snapshot(captures / "good.sigmf-meta") == before and verify_capture(captures, "good")


def test_kill_during_metadata_write_leaves_only_an_ignored_tmp(captures: Path) -> None:
    code = (
        "import os, signal\n"
        "import acquisition.recorder as r\n"
        "os.replace = lambda *a: os.kill(os.getpid(), signal.SIGKILL)\n"
        "rec = r.Recorder(r.CounterPatternSource(1e6), "
        f"{str(captures)!r}, buffer_samples=1024, n_buffers=4)\n"
        "rec.record('k1', 3000, frequency_hz=28e9)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, timeout=60, capture_output=True)
    assert p.returncode == -signal.SIGKILL, p.stderr.decode()
    assert files_of(captures, "k1") == ["k1.sigmf-data", "k1.sigmf-meta.tmp"]
    # the data was fsynced and the tmp is whole: the kill came exactly between tmp and rename
    tmp_meta = json.loads((captures / "k1.sigmf-meta.tmp").read_text())
    raw = (captures / "k1.sigmf-data").read_bytes()
    assert raw == counter_bytes(0, 3000)
    assert tmp_meta["global"]["core:sha512"] == hashlib.sha512(raw).hexdigest()

    check = verify_capture(captures, "k1")
    assert not check and "incomplete" in check.reason
    assert list_complete_captures(captures) == []
    with pytest.raises(FileNotFoundError, match="incomplete"):
        read_capture(captures, "k1")

    # resume: recording k1 again replaces the leftovers
    assert record_good(captures, "k1", 3000).complete
    assert files_of(captures, "k1") == ["k1.sigmf-data", "k1.sigmf-meta"]
    assert verify_capture(captures, "k1")


# --------------------------------------------------------------------------- verify, bad input


def test_verify_catches_corruption_and_truncation(captures: Path) -> None:
    assert record_good(captures, "c").complete
    data = captures / "c.sigmf-data"
    raw = bytearray(data.read_bytes())
    raw[1001] ^= 0x01
    data.write_bytes(raw)
    check = verify_capture(captures, "c")
    assert not check and "sha512" in check.reason
    data.write_bytes(raw[:-4])
    check = verify_capture(captures, "c")
    assert not check and "bytes" in check.reason


def test_metadata_of_the_wrong_shape_is_corrupt_not_a_traceback(captures: Path) -> None:
    assert record_good(captures, "c").complete
    meta_path = captures / "c.sigmf-meta"
    good = json.loads(meta_path.read_text())
    for broken in ({**good, "global": []}, {**good, "captures": {}}, [good], "{"):
        meta_path.write_text(broken if isinstance(broken, str) else json.dumps(broken))
        check = verify_capture(captures, "c")
        assert not check and "c.sigmf-meta" in check.reason
        with pytest.raises(CaptureCorruptError, match=r"c\.sigmf-meta"):
            read_capture(captures, "c", validate=False)


def test_complete_capture_is_never_overwritten(captures: Path) -> None:
    assert record_good(captures, "c").complete
    before = snapshot(captures / "c.sigmf-data")
    with pytest.raises(CaptureExistsError):
        record_good(captures, "c")
    assert snapshot(captures / "c.sigmf-data") == before


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"capture_id": "../evil"}, ValueError, "capture id"),
        ({"capture_id": "x.sigmf-meta"}, ValueError, "extension"),
        ({"n_samples": 0}, ValueError, "n_samples"),
        ({"n_samples": True}, TypeError, "n_samples"),
        ({"n_samples": 2.5}, TypeError, "n_samples"),
        ({"frequency_hz": float("nan")}, ValueError, "frequency_hz"),
        ({"annotations": [Annotation(90, 20)]}, ValueError, "beyond"),
        ({"global_fields": {"foo:bar": 1}}, ValueError, "namespace"),
        ({"global_fields": {"samples": 1}}, ValueError, "recorder"),
        ({"global_fields": {"core:sha512": "0"}}, ValueError, "core"),
        ({"global_fields": {"gain_db": float("nan")}}, ValueError, "gain_db"),
        ({"global_fields": {"obj": object()}}, TypeError, "obj"),
        ({"capture": CaptureFields(direction_index=-1)}, ValueError, "direction_index"),
        ({"capture": CaptureFields(tx_beam=1.5)}, TypeError, "tx_beam"),
        ({"datetime_utc": datetime(2024, 1, 1)}, ValueError, "timezone"),
    ],
)
def test_bad_input_is_refused_before_recording(
    captures: Path, kwargs: dict, error: type, match: str
) -> None:
    args = {"capture_id": "c", "n_samples": 100, "frequency_hz": F_RF_HZ, **kwargs}
    rec = Recorder(CounterPatternSource(FS_HZ), captures, buffer_samples=BUF)
    with pytest.raises(error, match=match):
        rec.record(args.pop("capture_id"), args.pop("n_samples"), **args)
    assert list(captures.iterdir()) == [] and not rec.busy


def test_bad_recorder_configuration() -> None:
    with pytest.raises(TypeError, match="SampleSource"):
        Recorder(object(), "/tmp")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="datatype"):
        Recorder(CounterPatternSource(1e6), "/tmp", datatype="ci8")  # type: ignore[arg-type]
    with pytest.raises(FileNotFoundError):
        Recorder(CounterPatternSource(1e6), "/nonexistent/captures")
    with pytest.raises(ValueError, match="n_samples"):
        RecvResult(-1)


# --------------------------------------------------------------------------- tx reference


def test_reference_saved_once_and_read_back_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    m_symbols, n_subcarriers = 4, 12
    symbols = (
        rng.choice([-1, 1], (m_symbols, n_subcarriers))
        + 1j * rng.choice([-1, 1], (m_symbols, n_subcarriers))
    ) / np.sqrt(2)
    wave = rng.standard_normal(5000) + 1j * rng.standard_normal(5000)  # complex128 in
    tx = tmp_path / "tx"
    files = save_reference(tx, "uplink", wave, symbols, 491.52e6, {"waveform": "nr-ul", "seed": 0})
    for meta_path in (files.waveform_meta, files.symbols_meta):
        sigmf_validate_strict(meta_path)
    w, x, meta = read_reference(tx, "uplink")
    assert np.array_equal(w, wave.astype(np.complex64))
    assert x.shape == (m_symbols, n_subcarriers) and np.array_equal(x, symbols.astype(np.complex64))
    assert meta["global"]["core:sample_rate"] == 491.52e6
    assert meta["global"]["mmsense:seed"] == 0
    sym_meta = json.loads(files.symbols_meta.read_text())["global"]
    assert sym_meta["mmsense:grid_shape"] == [m_symbols, n_subcarriers]
    assert sym_meta["mmsense:grid_axes"] == ["ofdm_symbol", "subcarrier"]
    assert "core:sample_rate" not in sym_meta

    before = snapshot(files.waveform_data)
    assert (
        save_reference(tx, "uplink", wave, symbols, 491.52e6, {"waveform": "nr-ul", "seed": 0})
        == files
    )
    assert snapshot(files.waveform_data) == before
    with pytest.raises(CaptureExistsError):
        save_reference(tx, "uplink", wave * 2, symbols, 491.52e6)

    only = save_reference(tx, "ssb", wave[:100], None, 122.88e6)
    assert only.symbols_meta is None and read_reference(tx, "ssb")[1] is None
    with pytest.raises(ValueError, match="waveform_time"):
        save_reference(tx, "bad", np.zeros((2, 2), complex), None, 1e6)
    with pytest.raises(ValueError, match="non-finite"):
        save_reference(tx, "bad", np.array([np.nan + 0j]), None, 1e6)


# --------------------------------------------------------------------------- sustained rate


# Standard sample rates (MS/s of the X310 / VST masters), highest first. The absolute
# 245.76 MS/s figure lives in bench/recorder.py: a test asserts only what this disk sustains.
STANDARD_RATES_HZ = (245.76e6, 122.88e6, 61.44e6, 30.72e6)
DISK_MARGIN = 1.5  # the recorder must keep up at <= 1/1.5 of the disk's plain write rate
RATE_TEST_S = 20.0


@pytest.mark.slow
def test_sustained_rate_the_disk_allows_real_time_no_drop_byte_exact(tmp_path: Path) -> None:
    """20 s of sc16 at the highest standard rate this disk sustains with margin, no drop.

    The plain write rate of the same directory is measured first (``acquisition.disk_rate``,
    2 GiB, fsync included); the test then records at the highest of 245.76/122.88/61.44/30.72
    MS/s whose byte rate is at most 1/1.5 of it, or skips naming the measured rate. The source
    is rate-limited to the hardware rate with a 50 ms FIFO (falling further behind is an
    overflow), since an unpaced source would only measure how fast Python can fill buffers.
    The file is then streamed back, compared with the pattern chunk by chunk and hashed.
    """
    probe_bytes = 1 << 31
    if shutil.disk_usage(tmp_path).free < 2 * probe_bytes:
        pytest.skip(f"needs {2 * probe_bytes / 1e9:.1f} GB free in {tmp_path} to measure the disk")
    disk_bps = write_rate_bytes_per_s(tmp_path, probe_bytes)
    fitting = [r for r in STANDARD_RATES_HZ if r * 4 * DISK_MARGIN <= disk_bps]
    if not fitting:
        pytest.skip(
            f"{tmp_path} writes {disk_bps / 1e6:.0f} MB/s (plain loop, fsync); even "
            f"{STANDARD_RATES_HZ[-1] / 1e6:.2f} MS/s sc16 needs "
            f"{STANDARD_RATES_HZ[-1] * 4 * DISK_MARGIN / 1e6:.0f} MB/s with a {DISK_MARGIN}x margin"
        )
    fs = fitting[0]
    n = int(RATE_TEST_S * fs)
    need = n * 4 + (2 << 30)
    free = shutil.disk_usage(tmp_path).free
    if free < need:
        pytest.skip(f"needs {need / 1e9:.1f} GB free in {tmp_path}, has {free / 1e9:.1f} GB")
    print(f"\ndisk {disk_bps / 1e6:.0f} MB/s: recording at {fs / 1e6:.2f} MS/s")
    source = CounterPatternSource(fs, real_time=True)
    rec = Recorder(source, tmp_path, buffer_samples=1 << 18, n_buffers=256)
    data = tmp_path / "rate.sigmf-data"
    try:
        result = rec.record("rate", n, frequency_hz=F_RF_HZ)
        assert result.complete, result.reason
        assert result.counts.losses == 0 and result.counts.samples_written == n
        assert data.stat().st_size == n * 4

        digest = hashlib.sha512()
        chunk_words = 1 << 24
        chunk = bytearray(chunk_words * 4)
        view = memoryview(chunk)
        ramp = np.arange(chunk_words, dtype=np.uint32)
        expected = np.empty(chunk_words, dtype=np.uint32)
        offset = 0
        with open(data, "rb", buffering=0) as f:
            while k := f.readinto(view):
                words = k // 4
                np.add(ramp[:words], np.uint32(offset % (1 << 32)), out=expected[:words])
                got = np.frombuffer(chunk, dtype="<u4", count=words)
                assert np.array_equal(got, expected[:words]), f"mismatch in samples {offset}+"
                digest.update(view[:k])
                offset += words
        assert offset == n
        assert digest.hexdigest() == result.sha512
        meta = json.loads((tmp_path / "rate.sigmf-meta").read_text())
        assert meta["global"]["core:sha512"] == result.sha512
        print(
            f"{fs / 1e6:.2f} MS/s x {RATE_TEST_S:g} s: write {result.write_s:.1f} s, "
            f"finalised after "
            f"{result.elapsed_s:.1f} s (sha512 catch-up)"
        )
    finally:
        for p in tmp_path.glob("rate.*"):
            p.unlink()
