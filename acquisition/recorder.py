"""SigMF I/Q recorder: stream an SDR to disk, and never call a capture complete that is not.

A run directory's ``captures/`` holds one SigMF recording per capture (ARCHITECTURE.md, "Run
directory"): ``<id>.sigmf-data`` (the samples, nothing else) and ``<id>.sigmf-meta`` (JSON,
SigMF 1.2 core plus the ``mmsense`` extension namespace). A capture without ``.sigmf-meta`` is
incomplete by definition, so the metadata is written last and atomically, only when every
sample arrived: ``<id>.sigmf-meta.tmp`` is written, fsynced, renamed onto ``<id>.sigmf-meta``
and the directory fsynced, after the data file itself was fsynced. The metadata carries
``core:sha512`` of the data file.

Pipeline (three threads per capture, one fixed pool of preallocated buffers)::

    source.recv_into(slot) --[full queue]--> os.write(fd, slot) --[bytes_written]--> sha512
          ^ receive thread                     writer thread          hash thread (reads the
          |                                        |                  file back, page cache)
          +-------------[free queue]---------------+

* **Receive thread** takes a free slot and has the source fill it (:meth:`SampleSource.recv_into`,
  possibly over several calls), checks every call's flags and the hardware timestamps
  (a jump in the time of the first sample is a discontinuity: samples were lost even if no
  flag said so), then queues the slot. It never blocks on the disk: if no slot is free
  (the writer fell behind, a *recorder overrun*) the source is drained into a discard buffer
  and the samples are counted as dropped, because a real-time source keeps producing.
  With ``backpressure=True`` (for sources that are not real time: simulators, replays) it
  waits for a slot instead and counts the wait in ``pool_waits``, which loses nothing.
* **Writer thread** writes each full slot with ``os.write`` on a raw fd (partial writes
  resumed), converting in place when the source format differs from the file format
  (fc32 -> ci16: ``multiply``/``clip``/``rint`` in place on the slot, then ``copyto`` into one
  preallocated int16 scratch buffer), and returns the slot to the pool. No sample buffer is
  allocated after the pool is built; buffers are reused through memoryviews.
* **Hash thread** computes ``core:sha512`` incrementally by reading the data file back behind
  the writer (from the page cache), at a lower scheduling priority. SHA-512 is sequential
  (Merkle-Damgard, FIPS 180-4) and runs at about 480 MB/s on this host's cores, while
  245.76 MS/s sc16 is 983 MB/s: hashing inside the writer (or holding slots until hashed)
  would exhaust the pool at the top rate. Decoupled, hashing never costs a sample; for long
  captures above the hash rate, finalisation waits for the hash to catch up (measured here:
  20 s at 245.76 MS/s, 19.7 GB, written in 21.4 s and finalised after 49 s).

Any loss ends the capture at once (it cannot become complete; the runner may retry it without
waiting for the rest of the window), its data file is removed, and :meth:`Recorder.record`
returns a :class:`CaptureResult` with ``complete=False``, the counts and the reason. Other files
in the directory are never touched. Errors that are not sample losses (a source raising, disk
full) remove the capture's files and are re-raised.

Sample scaling: ``ci16_le`` full scale is 32767 <-> 1.0 (UHD's sc16/fc32 convention), written in
``mmsense:full_scale`` so readers recover floats as ``int / full_scale``; ``cf32_le`` stores the
source's floats unchanged (``mmsense:full_scale`` = 1.0). Values beyond +-1.0 saturate at the
int16 limits instead of wrapping.

The transmitted reference (``tx/``) is saved once by :func:`save_reference`: the time-domain
waveform as a ``cf32_le`` recording and the frequency-domain symbols X_m (the known x_{n,m} of
eq. (1) / (34) of ``mmwave-mobile-sensing-and-mapping.txt``) as a second ``cf32_le`` recording
whose samples are the (M symbols, N subcarriers) grid in C order, with the layout in
``mmsense:grid_shape`` / ``mmsense:grid_axes``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import operator
import os
import queue
import re
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

import jsonschema
import numpy as np
import sigmf
from sigmf import SigMFFile
from sigmf import schema as sigmf_schema

from instruments.checks import finite, positive

__all__ = [
    "CI16_FULL_SCALE",
    "EXTENSION_NAME",
    "EXTENSION_VERSION",
    "Annotation",
    "CaptureCheck",
    "CaptureCorruptError",
    "CaptureCounters",
    "CaptureExistsError",
    "CaptureFields",
    "CaptureResult",
    "CounterPatternSource",
    "Recorder",
    "RecorderBusyError",
    "RecvResult",
    "ReferenceFiles",
    "SampleSource",
    "discard_incomplete",
    "list_complete_captures",
    "read_capture",
    "read_reference",
    "save_capture",
    "save_reference",
    "ssb_annotation",
    "verify_capture",
]

EXTENSION_NAME = "mmsense"
EXTENSION_VERSION = "0.1.0"
RECORDER_NAME = f"mmsense {EXTENSION_VERSION} (acquisition.recorder)"
CI16_FULL_SCALE = 32767  # int16 value of a full-scale (1.0) component
META_EXT = ".sigmf-meta"
DATA_EXT = ".sigmf-data"
TMP_SUFFIX = ".tmp"

Datatype = Literal["ci16_le", "cf32_le"]

_DATATYPES: dict[str, tuple[np.dtype, int]] = {  # on-disk component dtype, bytes per sample
    "ci16_le": (np.dtype("<i2"), 4),
    "cf32_le": (np.dtype("<f4"), 8),
}
_SOURCE_FORMATS = ("sc16", "fc32")
_EXTENSIONS = [{"name": EXTENSION_NAME, "version": EXTENSION_VERSION, "optional": False}]
_CAPTURE_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,199}")
_SENTINEL = -1  # end of stream on the full-slot queue
_DISCARD = -1  # "no slot": receive into the discard buffer
_HASH_CHUNK_BYTES = 8 << 20
_COUNTER_KEYS = ("overflows", "dropped", "late", "timeouts", "discontinuities", "recorder_overruns")
# mmsense keys the recorder writes itself; callers may not set them
_RESERVED = {
    f"{EXTENSION_NAME}:{k}"
    for k in (*_COUNTER_KEYS, "samples", "full_scale", "hw_time_s", "pool_waits")
}
# core global keys a caller may add (everything else in core is the recorder's)
_CALLER_CORE_GLOBAL = {
    sigmf.AUTHOR_KEY,
    sigmf.DESCRIPTION_KEY,
    sigmf.HW_KEY,
    sigmf.LICENSE_KEY,
    sigmf.META_DOI_KEY,
    sigmf.DATA_DOI_KEY,
}


# --------------------------------------------------------------------------- errors


class CaptureExistsError(FileExistsError):
    """A complete recording with this id is already on disk (it is never overwritten)."""


class RecorderBusyError(RuntimeError):
    """A capture is already in progress on this recorder."""


class CaptureCorruptError(ValueError):
    """A recording's data does not match its metadata (hash, size or declared layout)."""


# --------------------------------------------------------------------------- source protocol


@dataclass(frozen=True, slots=True)
class RecvResult:
    """What one :meth:`SampleSource.recv_into` call delivered.

    ``n_samples`` samples were written at the start of the buffer. ``time_s`` is the hardware
    time of the first of them (device clock, seconds; ``None`` if the source has no clock).
    Use time since the stream's epoch (e.g. the time set at the last PPS), not Unix time:
    float64 resolves 1 ns only below about 10^6 s. The counts describe faults since the
    previous call: ``overflows`` (host or device buffer overran, UHD 'O'), ``dropped``
    (samples known lost *before* this call's first sample, e.g. from a sequence gap; 0 when
    unknown), ``late`` (a timed stream command came too late) and ``timeouts`` (nothing
    arrived within the driver's timeout; ``n_samples`` is then usually 0).
    """

    n_samples: int
    time_s: float | None = None
    overflows: int = 0
    dropped: int = 0
    late: int = 0
    timeouts: int = 0

    def __post_init__(self) -> None:
        for name in ("n_samples", "overflows", "dropped", "late", "timeouts"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"RecvResult.{name} must be a non-negative int, got {value!r}")
        if self.time_s is not None and not math.isfinite(self.time_s):
            raise ValueError(f"RecvResult.time_s must be finite or None, got {self.time_s!r}")

    @property
    def faulted(self) -> bool:
        """True if the call reported any loss."""
        return bool(self.overflows or self.dropped or self.late or self.timeouts)


@runtime_checkable
class SampleSource(Protocol):
    """A receive stream the recorder drains: an SDR driver's RX streamer or a simulator.

    ``sample_format`` is the layout the source writes into the buffers it is given:

    * ``"sc16"``: ``buffer`` is C-contiguous ``int16`` of shape ``(n, 2)``, I then Q per
      sample, full scale +-32767 (UHD cpu format ``sc16``; a UHD driver can hand UHD
      ``buffer.view(np.uint32).reshape(1, -1)``, one 32-bit item per sample);
    * ``"fc32"``: ``buffer`` is C-contiguous ``complex64`` of shape ``(n,)``, normalised so that
      ADC full scale is 1.0 (a VST driver divides by the reference level's full-scale volts).

    ``recv_into(buffer)`` writes at most ``len(buffer)`` consecutive samples at the start of
    ``buffer`` and returns a :class:`RecvResult`. It must return within a bounded time (the
    driver's timeout) and report faults through the result's counts rather than raising;
    it raises :class:`instruments.base.InstrumentError` subclasses only when the device is
    unusable (disconnected). A call that returns no samples and no fault counts as a
    timeout. Starting and stopping the device stream (stream commands, tuning, timed
    starts) is the driver's business, done before and after recording.
    """

    @property
    def sample_rate_hz(self) -> float: ...

    @property
    def sample_format(self) -> str: ...

    def recv_into(self, buffer: np.ndarray) -> RecvResult: ...


class CounterPatternSource:
    """A deterministic sc16 source: sample i is the little-endian 32-bit word ``i mod 2**32``.

    I = low 16 bits and Q = high 16 bits of i, as int16, so the data file of a capture that
    starts at sample 0 equals ``np.arange(n, dtype="<u4")`` byte for byte (wrapping after
    2^32 samples, 17.5 s at 245.76 MS/s). Hardware time of sample i is
    ``start_time_s + i / sample_rate_hz``.

    With ``real_time=True`` the source models a hardware stream: the clock starts at the first
    call, ``recv_into`` returns only when its samples would have arrived, and a caller that
    falls more than ``fifo_depth_s`` behind loses the oldest samples (an overflow, reported
    with the exact number dropped and a jump in ``time_s``). Otherwise samples are produced as
    fast as asked. Used by the tests, the benchmark, and as a hardware-free disk check.
    """

    sample_format = "sc16"

    def __init__(
        self,
        sample_rate_hz: float,
        *,
        start_time_s: float = 0.0,
        real_time: bool = False,
        fifo_depth_s: float = 0.05,
    ):
        self.sample_rate_hz = positive("sample_rate_hz", sample_rate_hz, "Hz")
        self.start_time_s = float(start_time_s)
        self.real_time = bool(real_time)
        self.fifo_depth_s = positive("fifo_depth_s", fifo_depth_s, "s")
        self.position = 0  # index of the next sample the stream will deliver
        self._ramp = np.arange(0, dtype=np.uint32)
        self._t0: float | None = None

    def recv_into(self, buffer: np.ndarray) -> RecvResult:
        """Fill ``buffer`` (int16, shape (n, 2)) with the next n samples of the pattern."""
        if buffer.dtype != np.int16 or buffer.ndim != 2 or buffer.shape[1] != 2:
            raise TypeError(
                f"CounterPatternSource fills sc16 buffers (int16, shape (n, 2)), got "
                f"{buffer.dtype} {buffer.shape}"
            )
        n = buffer.shape[0]
        if self._ramp.size < n:
            self._ramp = np.arange(n, dtype=np.uint32)
        overflows = dropped = 0
        if self.real_time:
            now = time.perf_counter()
            if self._t0 is None:
                self._t0 = now - self.position / self.sample_rate_hz
            behind_s = now - self._t0 - self.position / self.sample_rate_hz
            if behind_s > self.fifo_depth_s:  # the FIFO overran: oldest samples are gone
                dropped = int((behind_s - self.fifo_depth_s) * self.sample_rate_hz) + 1
                overflows = 1
                self.position += dropped
            ready_s = self._t0 + (self.position + n) / self.sample_rate_hz
            if ready_s > now:
                time.sleep(ready_s - now)
        words = buffer.view(np.uint32).reshape(-1)
        np.add(self._ramp[:n], np.uint32(self.position & 0xFFFFFFFF), out=words)
        time_s = self.start_time_s + self.position / self.sample_rate_hz
        self.position += n
        return RecvResult(n, time_s, overflows=overflows, dropped=dropped)


# --------------------------------------------------------------------------- metadata inputs


@dataclass(frozen=True)
class CaptureFields:
    """What was measured, written into the capture segment as ``mmsense:`` fields.

    Every field is optional; only those given are written. Indices are ints, angles degrees,
    frequencies hertz. ``location`` is the plan's location index or name, ``direction_index``
    the scan direction (monostatic), ``ssb_index`` the SSB the capture holds (bistatic),
    ``tx_beam`` / ``rx_beam`` the beam indices (horn direction or codebook index),
    ``orientation_deg`` the node heading, ``rotator_tx_deg`` / ``rotator_rx_deg`` the rotator
    readback (what the positioner reported, not what was asked), ``lo_tx_hz`` / ``lo_rx_hz``
    the LO frequencies read back from the generators. ``extra`` adds more ``mmsense:`` fields.
    """

    location: int | str | None = None
    direction_index: int | None = None
    ssb_index: int | None = None
    tx_beam: int | None = None
    rx_beam: int | None = None
    orientation_deg: float | None = None
    rotator_tx_deg: float | None = None
    rotator_rx_deg: float | None = None
    lo_tx_hz: float | None = None
    lo_rx_hz: float | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    def to_sigmf(self) -> dict[str, Any]:
        """The capture segment's ``mmsense:`` fields (validated)."""
        out: dict[str, Any] = {}
        if self.location is not None:
            if isinstance(self.location, str):
                out["mmsense:location"] = self.location
            else:
                out["mmsense:location"] = _index("location", self.location)
        for name in ("direction_index", "ssb_index", "tx_beam", "rx_beam"):
            value = getattr(self, name)
            if value is not None:
                out[f"mmsense:{name}"] = _index(name, value)
        for name in (
            "orientation_deg",
            "rotator_tx_deg",
            "rotator_rx_deg",
            "lo_tx_hz",
            "lo_rx_hz",
        ):
            value = getattr(self, name)
            if value is not None:
                out[f"mmsense:{name}"] = finite(name, value)
        extra = _namespaced(self.extra, "capture extra", allow_core=())
        clash = set(extra) & set(out)
        if clash:
            raise ValueError(f"CaptureFields.extra repeats typed fields {sorted(clash)}")
        out.update(extra)
        return out


@dataclass(frozen=True)
class Annotation:
    """One SigMF annotation: samples [sample_start, sample_start + sample_count) and fields.

    ``fields`` keys without a namespace go into ``mmsense:``; ``label`` is ``core:label``.
    """

    sample_start: int
    sample_count: int | None = None
    label: str | None = None
    fields: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _index("Annotation.sample_start", self.sample_start)
        if self.sample_count is not None:
            _index("Annotation.sample_count", self.sample_count)
        if self.label is not None and not isinstance(self.label, str):
            raise TypeError(f"Annotation.label must be a str, got {self.label!r}")

    @property
    def end(self) -> int:
        """One past the last annotated sample."""
        return self.sample_start + (self.sample_count or 0)

    def to_sigmf(self) -> dict[str, Any]:
        out = _namespaced(self.fields, "annotation", allow_core=())
        if self.label is not None:
            out[sigmf.LABEL_KEY] = self.label
        return out


def ssb_annotation(
    sample_start: int, sample_count: int, *, ssb_index: int, bs_beam: int, ue_beam: int
) -> Annotation:
    """The annotation of one SS/PBCH block of a beam sweep (TS 38.213 4.1: SSB index i_SSB).

    ``bs_beam`` / ``ue_beam`` are the codebook beams the BS and UE arrays held during it.
    """
    return Annotation(
        sample_start,
        sample_count,
        label=f"ssb{_index('ssb_index', ssb_index)}",
        fields={"ssb_index": ssb_index, "bs_beam": bs_beam, "ue_beam": ue_beam},
    )


# --------------------------------------------------------------------------- results


@dataclass(slots=True)
class CaptureCounters:
    """Per-capture counts. Any of overflows..recorder_overruns nonzero means incomplete.

    ``samples_received``: delivered by the source (including any the recorder then dropped);
    ``samples_written``: written to the data file; ``overflows``, ``late``, ``timeouts``: as
    reported by the source (a call with no samples and no reason counts as a timeout);
    ``dropped``: samples known lost (reported by the source, seen as a timestamp gap, or
    discarded because the pool was exhausted); ``discontinuities``: jumps in the hardware
    time of the first sample of a call; ``recorder_overruns``: buffers received with no free
    slot in the pool (the writer fell behind); ``pool_waits``: with ``backpressure=True``,
    times the receive thread waited for a slot (not a loss).
    """

    samples_received: int = 0
    samples_written: int = 0
    overflows: int = 0
    dropped: int = 0
    late: int = 0
    timeouts: int = 0
    discontinuities: int = 0
    recorder_overruns: int = 0
    pool_waits: int = 0

    @property
    def losses(self) -> int:
        """Sum of the loss counts (0 for a complete capture)."""
        return sum(getattr(self, k) for k in _COUNTER_KEYS)

    def copy(self) -> CaptureCounters:
        return CaptureCounters(**{k: getattr(self, k) for k in self.__slots__})

    def as_dict(self) -> dict[str, int]:
        return {k: int(getattr(self, k)) for k in self.__slots__}


@dataclass(frozen=True)
class CaptureResult:
    """The outcome of one capture. Only ``complete`` captures have files on disk."""

    capture_id: str
    complete: bool
    reason: str
    samples_requested: int | None
    counts: CaptureCounters
    sha512: str | None = None
    hw_time_s: float | None = None
    data_path: Path | None = None
    meta_path: Path | None = None
    receive_s: float = 0.0  # start until the last sample was received
    write_s: float = 0.0  # start until the last byte was written and fsynced
    elapsed_s: float = 0.0  # start until the metadata was in place (or the capture discarded)

    def to_record(self) -> dict[str, Any]:
        """A JSON-ready description, for the run's manifest."""
        return {
            "capture_id": self.capture_id,
            "complete": self.complete,
            "reason": self.reason,
            "samples_requested": self.samples_requested,
            **self.counts.as_dict(),
            "sha512": self.sha512,
            "hw_time_s": self.hw_time_s,
            "receive_s": self.receive_s,
            "write_s": self.write_s,
            "elapsed_s": self.elapsed_s,
        }


# --------------------------------------------------------------------------- recorder


class _Session:
    """State of one capture shared by the three threads."""

    def __init__(self, capture_id: str, directory: Path, n_target: int | None, n_slots: int):
        self.capture_id = capture_id
        self.data_path = directory / f"{capture_id}{DATA_EXT}"
        self.meta_path = directory / f"{capture_id}{META_EXT}"
        self.n_target = n_target
        self.counters = CaptureCounters()
        self.free: queue.SimpleQueue[int] = queue.SimpleQueue()
        for i in range(n_slots):
            self.free.put(i)
        self.full: queue.SimpleQueue[int] = queue.SimpleQueue()
        self.slot_len = [0] * n_slots
        self.stop_requested = threading.Event()
        self.abort = threading.Event()
        self.cond = threading.Condition()
        self.bytes_written = 0
        self.writer_done = False
        self.error: BaseException | None = None
        self.reason = ""
        self.first_time_s: float | None = None
        self.first_wall_s: float | None = None
        self.timeline = 0  # samples since the first one, on the hardware clock
        self.sha512: str | None = None
        self.hashed_bytes = 0
        self.t_start = time.perf_counter()
        self.t_receive_done = self.t_start
        self.t_write_done = self.t_start
        self.t_hash_done = self.t_start
        self.fd = -1
        self.hash_file: Any = None
        self.threads: list[threading.Thread] = []
        self.sample_rate_hz = 0.0
        self.metadata: SigMFFile | None = None
        self.annotations: list[Annotation] = []  # all of them, to check against the length
        self.stop_annotations: list[Annotation] = []  # given to stop(), not yet in metadata
        self.datetime_utc: datetime | None = None

    def fail(self, exc: BaseException) -> None:
        if self.error is None:
            self.error = exc
        self.abort.set()
        with self.cond:
            self.cond.notify_all()

    def lose(self, reason: str) -> None:
        if not self.reason:
            self.reason = reason
        self.abort.set()
        with self.cond:
            self.cond.notify_all()


class Recorder:
    """Streams a :class:`SampleSource` into SigMF recordings under ``captures_dir``.

    ``datatype`` is the file format (``ci16_le`` default, ``cf32_le``); the pool holds
    ``n_buffers`` buffers of ``buffer_samples`` samples in the source's format (128 x 2^18
    sc16 samples = 128 MiB, about 136 ms of slack at 245.76 MS/s), allocated and touched once.
    ``backpressure`` selects what happens when the pool is exhausted: ``False`` (real-time
    sources) drops the buffer and fails the capture, ``True`` (sources that can wait) waits.
    ``write_fn(fd, memoryview) -> int`` is the write call (``os.write``; tests inject a slow one).

    One capture at a time: :meth:`record` for a fixed number of samples, or
    :meth:`start_stream` ... :meth:`stop` for a recording of open length.
    """

    def __init__(
        self,
        source: SampleSource,
        captures_dir: str | os.PathLike[str],
        *,
        datatype: Datatype = "ci16_le",
        buffer_samples: int = 1 << 18,
        n_buffers: int = 128,
        backpressure: bool = False,
        write_fn: Callable[[int, memoryview], int] = os.write,
    ):
        if not isinstance(source, SampleSource):
            raise TypeError(
                f"source must implement SampleSource (sample_rate_hz, sample_format, "
                f"recv_into), got {type(source).__name__}"
            )
        if source.sample_format not in _SOURCE_FORMATS:
            raise ValueError(
                f"source.sample_format is {source.sample_format!r}; expected one of "
                f"{_SOURCE_FORMATS}"
            )
        if datatype not in _DATATYPES:
            raise ValueError(f"datatype is {datatype!r}; expected one of {tuple(_DATATYPES)}")
        self.source = source
        self.captures_dir = Path(captures_dir)
        if not self.captures_dir.is_dir():
            raise FileNotFoundError(f"captures directory {self.captures_dir} does not exist")
        self.datatype: str = datatype
        self.buffer_samples = _index("buffer_samples", buffer_samples, low=1)
        self.n_buffers = _index("n_buffers", n_buffers, low=2)
        self.backpressure = bool(backpressure)
        self._write_fn = write_fn
        self._source_format = source.sample_format
        self._sample_bytes = _DATATYPES[datatype][1]
        self._session: _Session | None = None
        self._build_pool()

    # -- pool and conversion
    def _build_pool(self) -> None:
        m, n = self.buffer_samples, self.n_buffers
        if self._source_format == "sc16":
            pool = np.empty((n + 1, m, 2), dtype="<i2")  # last one is the discard buffer
        else:
            pool = np.empty((n + 1, m), dtype="<c8")
        pool.fill(0)  # touch every page now, not in the hot path
        self._pool = pool
        self._slots = [pool[i] for i in range(n)]
        self._discard = pool[n]
        # flat (2 * m,) component views: int16 for sc16 slots, float32 for fc32 slots
        self._slot_components = [pool[i].reshape(-1).view(_component(pool.dtype)) for i in range(n)]
        self._slot_bytes = [memoryview(pool[i].reshape(-1).view(np.uint8)) for i in range(n)]
        native = {"sc16": "ci16_le", "fc32": "cf32_le"}[self._source_format]
        self._convert = native != self.datatype
        if self._convert:
            component = _DATATYPES[self.datatype][0]
            scratch = np.empty(2 * m, dtype=component)
            scratch.fill(0)
            self._scratch = scratch
            self._scratch_bytes = memoryview(scratch.view(np.uint8))

    def _disk_view(self, slot: int, n: int) -> memoryview:
        """The file bytes of slot's first n samples (converting into the scratch buffer)."""
        if not self._convert:
            return self._slot_bytes[slot][: n * self._sample_bytes]
        src = self._slot_components[slot][: 2 * n]
        dst = self._scratch[: 2 * n]
        if self._source_format == "fc32":  # -> ci16: scale, saturate, round, in place
            np.multiply(src, np.float32(CI16_FULL_SCALE), out=src)
            np.clip(src, -32768.0, 32767.0, out=src)
            np.rint(src, out=src)
            np.copyto(dst, src, casting="unsafe")
        else:  # sc16 -> cf32
            np.divide(src, np.float32(CI16_FULL_SCALE), out=dst)
        return self._scratch_bytes[: n * self._sample_bytes]

    @property
    def full_scale(self) -> float:
        """Integer (or float) value in the file that corresponds to 1.0."""
        return CI16_FULL_SCALE if self.datatype == "ci16_le" else 1.0

    # -- public API
    @property
    def busy(self) -> bool:
        """True while a capture (finite or stream) is open."""
        return self._session is not None

    @property
    def stream_active(self) -> bool:
        """True while samples are still being received (False after a loss or the target)."""
        s = self._session
        return s is not None and bool(s.threads) and s.threads[0].is_alive()

    def progress(self) -> CaptureCounters:
        """A snapshot of the open capture's counters (zeros when idle)."""
        s = self._session
        return s.counters.copy() if s is not None else CaptureCounters()

    def record(
        self,
        capture_id: str,
        n_samples: int,
        *,
        frequency_hz: float,
        capture: CaptureFields | None = None,
        global_fields: Mapping[str, Any] | None = None,
        annotations: Sequence[Annotation] = (),
        datetime_utc: datetime | None = None,
    ) -> CaptureResult:
        """Record exactly ``n_samples`` samples as ``<capture_id>`` and return the outcome.

        ``frequency_hz`` is the RF centre frequency (``core:frequency``), ``capture`` the
        capture segment's ``mmsense:`` fields, ``global_fields`` the recording's global
        ``mmsense:`` fields (campaign, config hash, ...; keys without namespace get
        ``mmsense:``), ``annotations`` must lie within the capture. ``datetime_utc`` is the
        UTC time of the first sample if known better than the host clock. Everything is
        validated before the first sample is taken.
        """
        n = _index("n_samples", n_samples, low=1)
        s = self._open(
            capture_id, n, frequency_hz, capture, global_fields, annotations, datetime_utc
        )
        return self._await(s)

    def start_stream(
        self,
        capture_id: str,
        *,
        frequency_hz: float,
        capture: CaptureFields | None = None,
        global_fields: Mapping[str, Any] | None = None,
        annotations: Sequence[Annotation] = (),
        datetime_utc: datetime | None = None,
    ) -> None:
        """Start recording ``<capture_id>`` until :meth:`stop` (or the first loss)."""
        self._open(
            capture_id, None, frequency_hz, capture, global_fields, annotations, datetime_utc
        )

    def stop(self, *, annotations: Sequence[Annotation] = ()) -> CaptureResult:
        """End the stream, finalise it and return the outcome.

        Annotations given here are added to those given at start; all must lie within the
        recorded samples, otherwise the recording is discarded and ValueError raised.
        """
        s = self._session
        if s is None:
            raise RecorderBusyError("stop() called with no capture in progress")
        extra = _checked_annotations(annotations, None)
        s.annotations.extend(extra)
        s.stop_annotations = extra
        s.stop_requested.set()
        return self._await(s)

    def _await(self, s: _Session) -> CaptureResult:
        """Wait until the receive thread ends (target reached, stopped, or a loss), then
        finalise; an interrupt while waiting abandons the capture."""
        try:
            s.threads[0].join()
        except BaseException:
            s.lose("interrupted")
            self._close_session(s)
            raise
        return self._finish(s)

    def close(self) -> None:
        """Abandon any open capture (its files are removed). Safe to call twice."""
        s = self._session
        if s is not None:
            s.lose("recorder closed")
            self._close_session(s)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- capture lifecycle
    def _open(
        self,
        capture_id: str,
        n_target: int | None,
        frequency_hz: float,
        capture: CaptureFields | None,
        global_fields: Mapping[str, Any] | None,
        annotations: Sequence[Annotation],
        datetime_utc: datetime | None,
    ) -> _Session:
        if self._session is not None:
            raise RecorderBusyError(
                f"capture {self._session.capture_id!r} is in progress; stop it first"
            )
        capture_id = _check_capture_id(capture_id)
        fs = positive("source.sample_rate_hz", self.source.sample_rate_hz, "Hz")
        annotations = _checked_annotations(annotations, n_target)
        _checked_datetime(datetime_utc)
        capture_meta = _capture_segment(frequency_hz, capture)
        metadata = _recording_metadata(
            datatype=self.datatype,
            sample_rate_hz=fs,
            full_scale=self.full_scale,
            global_fields=global_fields,
            capture_fields=capture_meta,
            annotations=annotations,
        )
        s = _Session(capture_id, self.captures_dir, n_target, self.n_buffers)
        if s.meta_path.exists():
            raise CaptureExistsError(
                f"{s.meta_path} exists: capture {capture_id!r} is complete and is not overwritten"
            )
        s.sample_rate_hz = fs
        s.metadata = metadata
        s.annotations = annotations
        s.datetime_utc = datetime_utc
        discard_incomplete(self.captures_dir, capture_id)  # leftovers of an interrupted try
        s.fd = os.open(s.data_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        try:
            s.hash_file = open(s.data_path, "rb", buffering=0)  # closed in _close_session
        except BaseException:
            os.close(s.fd)
            _unlink_quietly(s.data_path)
            raise
        s.threads = [
            threading.Thread(target=self._receive, args=(s,), name="mmsense-rx", daemon=True),
            threading.Thread(target=self._write, args=(s,), name="mmsense-writer", daemon=True),
            threading.Thread(target=self._hash, args=(s,), name="mmsense-sha512", daemon=True),
        ]
        self._session = s
        s.t_start = time.perf_counter()
        for t in s.threads:
            t.start()
        return s

    def _close_session(self, s: _Session) -> None:
        """Join the threads, close the fds; remove the files unless the capture is complete."""
        for t in s.threads:
            t.join()
        if s.fd >= 0:
            os.close(s.fd)
            s.fd = -1
        if s.hash_file is not None:
            s.hash_file.close()
            s.hash_file = None
        self._session = None
        if s.abort.is_set() or s.error is not None:
            discard_incomplete(self.captures_dir, s.capture_id)

    def _finish(self, s: _Session) -> CaptureResult:
        self._close_session(s)
        if s.error is not None:
            raise s.error
        c = s.counters
        reason = s.reason or _loss_reason(c)
        if not reason and c.samples_written == 0:
            reason = "no samples were recorded"
        if not reason and s.n_target is not None and c.samples_written != s.n_target:
            reason = f"{c.samples_written} of {s.n_target} samples written"
        if not reason and s.hashed_bytes != c.samples_written * self._sample_bytes:
            reason = f"hashed {s.hashed_bytes} bytes of {c.samples_written * self._sample_bytes}"
        if not reason:
            late = [a for a in s.annotations if a.end > c.samples_written]
            if late:
                discard_incomplete(self.captures_dir, s.capture_id)
                raise ValueError(
                    f"annotation [{late[0].sample_start}, {late[0].end}) lies beyond the "
                    f"{c.samples_written} recorded samples; recording discarded"
                )
        if reason:
            discard_incomplete(self.captures_dir, s.capture_id)
            return CaptureResult(
                s.capture_id,
                False,
                reason,
                s.n_target,
                c.copy(),
                hw_time_s=s.first_time_s,
                receive_s=s.t_receive_done - s.t_start,
                write_s=s.t_write_done - s.t_start,
                elapsed_s=time.perf_counter() - s.t_start,
            )
        try:
            text = self._final_metadata(s)
            _publish_metadata(s.meta_path, text)
        except BaseException:
            discard_incomplete(self.captures_dir, s.capture_id)
            raise
        return CaptureResult(
            s.capture_id,
            True,
            "",
            s.n_target,
            c.copy(),
            sha512=s.sha512,
            hw_time_s=s.first_time_s,
            data_path=s.data_path,
            meta_path=s.meta_path,
            receive_s=s.t_receive_done - s.t_start,
            write_s=s.t_write_done - s.t_start,
            elapsed_s=time.perf_counter() - s.t_start,
        )

    def _final_metadata(self, s: _Session) -> str:
        meta = s.metadata
        assert meta is not None
        c = s.counters
        meta.set_global_field(sigmf.SHA512_KEY, s.sha512)
        # when the hash was finished: seconds after the last byte was written and fsynced
        # (0 when hashing kept up with the disk; SHA-512 runs slower than 245.76 MS/s sc16)
        lag_s = max(0.0, s.t_hash_done - s.t_write_done)
        meta.set_global_field(f"{EXTENSION_NAME}:sha512_after_write_s", round(lag_s, 6))
        meta.set_global_field(f"{EXTENSION_NAME}:samples", c.samples_written)
        for key in _COUNTER_KEYS:
            meta.set_global_field(f"{EXTENSION_NAME}:{key}", getattr(c, key))
        for a in s.stop_annotations:
            meta.add_annotation(a.sample_start, a.sample_count, metadata=a.to_sigmf())
        when = s.datetime_utc
        if when is None:
            when = datetime.fromtimestamp(s.first_wall_s or time.time(), UTC)
        segment: dict[str, Any] = {sigmf.DATETIME_KEY: _sigmf_datetime(when)}
        if s.first_time_s is not None:
            segment[f"{EXTENSION_NAME}:hw_time_s"] = s.first_time_s
        meta.add_capture(0, metadata=segment)  # merges into the existing segment at 0
        # The caller's fields were validated against the SigMF schema (sigmf's validator) before
        # the first sample; what is added here is the recorder's own (hash, ints, RFC 3339 time),
        # so the ~35 ms schema check is not repeated on every capture.
        return meta.dumps() + "\n"

    # -- threads
    def _take_slot(self, s: _Session) -> int:
        try:
            return s.free.get_nowait()
        except queue.Empty:
            if not self.backpressure:
                return _DISCARD
        s.counters.pool_waits += 1
        while not s.abort.is_set():
            try:
                return s.free.get(timeout=0.05)
            except queue.Empty:
                continue
        return _DISCARD

    def _receive(self, s: _Session) -> None:
        """Receive thread: fill free slots from the source and queue them for the writer,
        until the target, a stop or the first loss."""
        m = self.buffer_samples
        remaining = s.n_target
        try:
            while not s.stop_requested.is_set() and not s.abort.is_set():
                want = m if remaining is None else min(m, remaining)
                if want <= 0:
                    break
                slot = self._take_slot(s)
                if s.abort.is_set():
                    if slot != _DISCARD:
                        s.free.put(slot)
                    break
                buf = self._discard if slot == _DISCARD else self._slots[slot]
                filled, lost = self._fill(s, buf, want, open_length=remaining is None)
                lost = self._hand_over(s, slot, filled, lost)
                if lost:
                    s.lose(lost)
                    break
                if remaining is not None:
                    remaining -= filled
        except BaseException as exc:
            s.fail(exc)
        finally:
            s.t_receive_done = time.perf_counter()
            s.full.put(_SENTINEL)

    def _fill(
        self, s: _Session, buf: np.ndarray, want: int, *, open_length: bool
    ) -> tuple[int, str]:
        """Have the source fill ``buf[:want]`` (possibly over several calls); returns the
        samples received and the loss that ended the fill ("" for none)."""
        filled, lost = 0, ""
        while filled < want:
            res = self.source.recv_into(buf[filled:want])
            n = self._checked_count(res, want - filled)
            lost = _count_losses(s.counters, res, n)
            if n:
                jump = self._check_timeline(s, res, n)  # counted even after another loss
                lost = lost or jump
                filled += n
                s.counters.samples_received += n
            if lost or (open_length and s.stop_requested.is_set()):
                break  # a stream's stop() need not wait for the buffer to fill
        return filled, lost

    def _checked_count(self, res: RecvResult, room: int) -> int:
        """The sample count of one ``recv_into`` call, refused unless it fits the buffer."""
        n = res.n_samples
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or not 0 <= n <= room:
            raise ValueError(
                f"{type(self.source).__name__}.recv_into returned n_samples={n!r}; "
                f"expected an int in [0, {room}] (the buffer length)"
            )
        return int(n)

    def _check_timeline(self, s: _Session, res: RecvResult, n: int) -> str:
        """Follow the hardware time of the first sample of each call: a jump that the counts
        do not explain is a discontinuity (samples lost even if no flag said so)."""
        c, fs, t = s.counters, s.sample_rate_hz, res.time_s
        lost = ""
        if c.samples_received == 0:
            s.first_wall_s = time.time() - n / fs
            s.first_time_s = None if t is None else float(t)
        elif t is not None and s.first_time_s is not None:
            s.timeline += res.dropped
            gap_f = (t - s.first_time_s) * fs - s.timeline
            tolerance = 0.5 + 2.0 * math.ulp(abs(t)) * fs
            if abs(gap_f) > tolerance:
                gap = round(gap_f)
                c.discontinuities += 1
                c.dropped += max(gap, 0)
                s.timeline += gap
                lost = (
                    f"hardware time jumped by {gap} samples ({gap / fs:.3e} s) at sample "
                    f"{c.samples_received}"
                )
        s.timeline += n
        return lost

    def _hand_over(self, s: _Session, slot: int, filled: int, lost: str) -> str:
        """Queue a filled slot for the writer (or return it to the pool); samples received
        into the discard buffer are a recorder overrun. Returns the loss, if any."""
        if slot == _DISCARD:
            if not lost and filled and not s.abort.is_set():
                s.counters.recorder_overruns += 1
                s.counters.dropped += filled
                lost = (
                    f"recorder overrun: no free buffer (pool of {self.n_buffers}); "
                    f"{filled} samples dropped"
                )
        elif filled and not lost:
            s.slot_len[slot] = filled
            s.full.put(slot)
        else:
            s.free.put(slot)
        return lost

    def _write(self, s: _Session) -> None:
        c = s.counters
        fd = s.fd
        write = self._write_fn
        sample_bytes = self._sample_bytes
        try:
            while True:
                slot = s.full.get()
                if slot == _SENTINEL:
                    break
                if s.abort.is_set():
                    s.free.put(slot)
                    continue
                n = s.slot_len[slot]
                view = self._disk_view(slot, n)
                while len(view):
                    k = write(fd, view)
                    if not isinstance(k, int) or k <= 0:
                        raise OSError(f"write to {s.data_path} returned {k!r}")
                    view = view[k:]
                s.free.put(slot)
                c.samples_written += n
                with s.cond:
                    s.bytes_written += n * sample_bytes
                    s.cond.notify()
            if not s.abort.is_set():
                os.fsync(fd)  # data is durable before any metadata names it
        except BaseException as exc:
            s.fail(exc)
        finally:
            s.t_write_done = time.perf_counter()
            with s.cond:
                s.writer_done = True
                s.cond.notify_all()

    def _hash(self, s: _Session) -> None:
        _lower_thread_priority()
        digest = hashlib.sha512()
        view = _take_hash_buffer()
        pos = 0
        try:
            while True:
                with s.cond:
                    while s.bytes_written == pos and not s.writer_done and not s.abort.is_set():
                        s.cond.wait()
                    available = s.bytes_written - pos
                    done = s.writer_done
                if s.abort.is_set():
                    return
                if available == 0 and done:
                    break
                k = s.hash_file.readinto(view[: min(available, len(view))])
                if not k:
                    raise OSError(
                        f"{s.data_path} is shorter than the {pos + available} bytes written"
                    )
                digest.update(view[:k])
                pos += k
            s.sha512 = digest.hexdigest()
            s.hashed_bytes = pos
            s.t_hash_done = time.perf_counter()
        except BaseException as exc:
            s.fail(exc)
        finally:
            _hash_buffers.put(view)


# --------------------------------------------------------------------------- in-memory records


def save_capture(
    captures_dir: str | os.PathLike[str],
    capture_id: str,
    samples: np.ndarray,
    *,
    sample_rate_hz: float,
    frequency_hz: float,
    hw_time_s: float | None = None,
    capture: CaptureFields | None = None,
    global_fields: Mapping[str, Any] | None = None,
    annotations: Sequence[Annotation] = (),
    datatype: Datatype = "ci16_le",
    datetime_utc: datetime | None = None,
) -> CaptureResult:
    """Write a record already in memory as a complete capture, with the recorder's layout.

    For drivers that capture finite records whole (``Usrp.capture``, ``NiVst.acquire``): the
    caller has checked that every sample arrived (those drivers raise StreamError otherwise).
    ``samples`` is complex (full scale 1.0) or sc16 int16 of shape (n, 2); conversion to the
    file ``datatype`` is the same as the streaming recorder's (x 32767, saturate, round to
    nearest). ``hw_time_s`` is the device time of the first sample. Data fsynced, then the
    metadata atomically, as :class:`Recorder` does.
    """
    capture_id = _check_capture_id(capture_id)
    fs = positive("sample_rate_hz", sample_rate_hz, "Hz")
    if datatype not in _DATATYPES:
        raise ValueError(f"datatype is {datatype!r}; expected one of {tuple(_DATATYPES)}")
    payload = _file_layout(samples, datatype)
    n = payload.size // 2
    annotations = _checked_annotations(annotations, n)
    segment = {
        **_capture_segment(frequency_hz, capture),
        sigmf.DATETIME_KEY: _sigmf_datetime(_checked_datetime(datetime_utc) or datetime.now(UTC)),
    }
    if hw_time_s is not None:
        segment[f"{EXTENSION_NAME}:hw_time_s"] = finite("hw_time_s", hw_time_s, "s")
    meta = _recording_metadata(
        datatype=datatype,
        sample_rate_hz=fs,
        full_scale=CI16_FULL_SCALE if datatype == "ci16_le" else 1.0,
        global_fields=global_fields,
        capture_fields=segment,
        annotations=annotations,
    )
    view = memoryview(payload.view(np.uint8))
    digest = hashlib.sha512(view).hexdigest()
    _complete_in_memory_metadata(meta, digest, n)
    paths, write_s, elapsed_s = _write_capture_files(Path(captures_dir), capture_id, view, meta)
    return CaptureResult(
        capture_id,
        True,
        "",
        n,
        CaptureCounters(samples_received=n, samples_written=n),
        sha512=digest,
        hw_time_s=None if hw_time_s is None else float(hw_time_s),
        data_path=paths[0],
        meta_path=paths[1],
        write_s=write_s,
        elapsed_s=elapsed_s,
    )


def _complete_in_memory_metadata(meta: SigMFFile, sha512: str, n_samples: int) -> None:
    """The recorder's own global fields of a record written whole: its hash, its length and
    zero losses."""
    meta.set_global_field(sigmf.SHA512_KEY, sha512)
    meta.set_global_field(f"{EXTENSION_NAME}:samples", n_samples)
    for key in _COUNTER_KEYS:
        meta.set_global_field(f"{EXTENSION_NAME}:{key}", 0)


def _write_capture_files(
    directory: Path, capture_id: str, data: memoryview, meta: SigMFFile
) -> tuple[tuple[Path, Path], float, float]:
    """Data fsynced, then the metadata published atomically; on any failure neither is left.
    Returns (data path, metadata path), the seconds to the data being durable, and in all."""
    data_path, meta_path, _ = _paths(directory, capture_id)
    if meta_path.exists():
        raise CaptureExistsError(f"{meta_path} exists: capture {capture_id!r} is not overwritten")
    t0 = time.perf_counter()
    discard_incomplete(directory, capture_id)
    try:
        _write_file_durably(data_path, data)
        t_written = time.perf_counter()
        _publish_metadata(meta_path, meta.dumps() + "\n")
    except BaseException:
        discard_incomplete(directory, capture_id)
        raise
    return (data_path, meta_path), t_written - t0, time.perf_counter() - t0


def _file_layout(samples: object, datatype: str) -> np.ndarray:
    """Flat little-endian components (I, Q, I, Q, ...) of ``samples`` in ``datatype``."""
    a = np.asarray(samples)
    if a.dtype == np.int16 and a.ndim == 2 and a.shape[1] == 2:  # sc16
        flat = np.ascontiguousarray(a).reshape(-1)
        if datatype == "ci16_le":
            out = flat.astype("<i2")
        else:
            out = np.divide(flat, np.float32(CI16_FULL_SCALE), dtype="<f4")
    elif np.iscomplexobj(a) and a.ndim == 1:
        flat = np.ascontiguousarray(a, dtype="<c8").view("<f4")
        if not np.all(np.isfinite(flat)):
            raise ValueError("samples hold non-finite values")
        if datatype == "cf32_le":
            out = flat.copy()
        else:
            scaled = np.multiply(flat, np.float32(CI16_FULL_SCALE))
            np.clip(scaled, -32768.0, 32767.0, out=scaled)
            np.rint(scaled, out=scaled)
            out = scaled.astype("<i2")
    else:
        raise TypeError(
            f"samples must be complex of shape (n,) or int16 of shape (n, 2), got "
            f"{a.dtype} {a.shape}"
        )
    if out.size == 0:
        raise ValueError("samples is empty")
    return out


# --------------------------------------------------------------------------- files on disk


def _paths(directory: str | os.PathLike[str], capture_id: str) -> tuple[Path, Path, Path]:
    d = Path(directory)
    capture_id = _check_capture_id(capture_id)
    meta = d / f"{capture_id}{META_EXT}"
    return d / f"{capture_id}{DATA_EXT}", meta, meta.with_name(meta.name + TMP_SUFFIX)


def discard_incomplete(directory: str | os.PathLike[str], capture_id: str) -> bool:
    """Remove ``<id>.sigmf-data`` and ``<id>.sigmf-meta.tmp`` if ``<id>`` has no metadata.

    Returns True if anything was removed. A complete capture (with ``.sigmf-meta``) is left
    alone, and so is every other capture.
    """
    data, meta, tmp = _paths(directory, capture_id)
    if meta.exists():
        return False
    removed = False
    for p in (tmp, data):
        removed |= _unlink_quietly(p)
    return removed


def list_complete_captures(directory: str | os.PathLike[str]) -> list[str]:
    """Ids of the complete captures in ``directory`` (those with ``.sigmf-meta``), sorted.

    ``.sigmf-meta.tmp`` files (metadata interrupted before its rename) do not count.
    """
    d = Path(directory)
    return sorted(p.name[: -len(META_EXT)] for p in d.glob(f"*{META_EXT}") if p.is_file())


def _publish_metadata(meta_path: Path, text: str) -> None:
    """Write ``meta_path`` atomically: temp name, fsync, rename, fsync the directory."""
    tmp = meta_path.with_name(meta_path.name + TMP_SUFFIX)
    _write_file_durably(tmp, memoryview(text.encode("utf-8")))
    os.replace(tmp, meta_path)
    _fsync_dir(meta_path.parent)


def _write_file_durably(path: Path, data: memoryview) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
    try:
        view = data.cast("B") if data.format != "B" or data.ndim != 1 else data
        while len(view):
            view = view[os.write(fd, view) :]
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _unlink_quietly(path: Path) -> bool:
    try:
        path.unlink()
    except FileNotFoundError:
        return False
    return True


#: Read buffers of the hashing loops, reused: a fresh 8 MiB buffer per file or capture is
#: an mmap, page faults and an munmap each time (about 0.5 ms a 0.5 MB capture).
_hash_buffers: queue.SimpleQueue[memoryview] = queue.SimpleQueue()


def _take_hash_buffer() -> memoryview:
    try:
        return _hash_buffers.get_nowait()
    except queue.Empty:
        return memoryview(bytearray(_HASH_CHUNK_BYTES))


def _sha512_file(path: Path) -> str:
    digest = hashlib.sha512()
    view = _take_hash_buffer()
    try:
        with open(path, "rb", buffering=0) as f:
            while k := f.readinto(view):
                digest.update(view[:k])
    finally:
        _hash_buffers.put(view)
    return digest.hexdigest()


# --------------------------------------------------------------------------- verify and read


@dataclass(frozen=True)
class CaptureCheck:
    """Outcome of :func:`verify_capture`: truthy iff the capture is complete and intact."""

    ok: bool
    reason: str = ""

    def __bool__(self) -> bool:
        return self.ok


def verify_capture(directory: str | os.PathLike[str], capture_id: str) -> CaptureCheck:
    """Check a recording: metadata present and valid, size, counters and ``core:sha512``.

    Recomputes the SHA-512 of the data file (reads it all). A ``.sigmf-meta.tmp`` without
    ``.sigmf-meta`` is an interrupted capture: reported incomplete, never used.
    """
    data, meta_path, tmp = _paths(directory, capture_id)
    if not meta_path.is_file():
        extra = " (an interrupted .sigmf-meta.tmp is ignored)" if tmp.exists() else ""
        return CaptureCheck(False, f"{meta_path.name} missing: capture incomplete{extra}")
    if not data.is_file():
        return CaptureCheck(False, f"{data.name} missing")
    try:
        meta = _load_metadata(meta_path)
        sample_bytes = _sample_bytes_of(meta)
    except (CaptureCorruptError, ValueError) as exc:
        return CaptureCheck(False, str(exc))
    g = meta["global"]
    samples = g.get(f"{EXTENSION_NAME}:samples")
    size = data.stat().st_size
    if not isinstance(samples, int) or size != samples * sample_bytes:
        return CaptureCheck(
            False,
            f"{data.name} holds {size} bytes; metadata says {samples!r} samples of "
            f"{sample_bytes} bytes",
        )
    faults = {k: g.get(f"{EXTENSION_NAME}:{k}", 0) for k in _COUNTER_KEYS}
    if any(faults.values()):
        return CaptureCheck(False, f"metadata records losses: {faults}")
    recorded = g.get(sigmf.SHA512_KEY)
    actual = _sha512_file(data)
    if recorded != actual:
        return CaptureCheck(False, f"sha512 of {data.name} does not match core:sha512")
    return CaptureCheck(True)


def read_capture(
    directory: str | os.PathLike[str],
    capture_id: str,
    *,
    check_hash: bool = False,
    validate: bool = True,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Load a complete recording: (samples as complex64 in full-scale units, metadata dict).

    ci16 samples are divided by ``mmsense:full_scale``; the metadata dict has ``global``,
    ``captures`` and ``annotations`` as in the file. ``check_hash`` also recomputes
    ``core:sha512`` (raises :class:`CaptureCorruptError` on mismatch). ``validate`` False
    skips the SigMF schema check, as :func:`read_metadata` does, only for captures already
    verified (``acquisition.integrity``). The samples are the data file's components read
    with numpy (``core:offset`` bytes skipped, one channel: what this recorder writes).
    """
    data_path, meta_path, _ = _paths(directory, capture_id)
    if not meta_path.is_file():
        raise FileNotFoundError(f"{meta_path} missing: capture {capture_id!r} is incomplete")
    meta = _load_metadata(meta_path, validate=validate)
    g = meta["global"]
    if check_hash and g.get(sigmf.SHA512_KEY) != _sha512_file(data_path):
        raise CaptureCorruptError(f"sha512 of {data_path} does not match {meta_path.name}")
    _sample_bytes_of(meta)  # a datatype this recorder writes, else CaptureCorruptError
    component, _ = _DATATYPES[g[sigmf.DATATYPE_KEY]]
    offset = g.get(sigmf.OFFSET_KEY, 0)
    if not isinstance(offset, int) or offset < 0 or g.get(sigmf.NUM_CHANNELS_KEY, 1) != 1:
        raise CaptureCorruptError(
            f"{meta_path.name}: expected one channel from a non-negative core:offset, got "
            f"core:num_channels {g.get(sigmf.NUM_CHANNELS_KEY)!r}, core:offset {offset!r}"
        )
    components = np.fromfile(data_path, dtype=component, offset=offset)
    if components.size % 2:
        raise CaptureCorruptError(f"{data_path.name} ends in half a sample")
    if g[sigmf.DATATYPE_KEY] == "ci16_le":
        full_scale = g.get(f"{EXTENSION_NAME}:full_scale")
        if not isinstance(full_scale, (int, float)) or not full_scale > 0:
            raise CaptureCorruptError(f"{meta_path.name}: bad mmsense:full_scale {full_scale!r}")
        # int16 -> float32, divided: one pass, the same correctly rounded quotients
        components = np.divide(components, np.float32(full_scale), dtype=np.float32)
    return components.view(np.complex64), meta


def read_metadata(
    directory: str | os.PathLike[str], capture_id: str, *, validate: bool = True
) -> dict[str, Any]:
    """A complete recording's metadata (and unless ``validate`` is False, validated against
    sigmf's schema), the data file not read: ``global``, ``captures`` and ``annotations`` as
    :func:`read_capture` gives them. Skip the validation (about 1 ms a file) only for captures
    just verified (``acquisition.integrity``)."""
    _, meta_path, _ = _paths(directory, capture_id)
    if not meta_path.is_file():
        raise FileNotFoundError(f"{meta_path} missing: capture {capture_id!r} is incomplete")
    return _load_metadata(meta_path, validate=validate)


def _load_metadata(meta_path: Path, *, validate: bool = True) -> dict[str, Any]:
    """A recording's metadata document, validated against sigmf's schema (no hashing).

    The JSON is read as it is and validated as a dict: ``sigmf.sigmffile.fromfile`` would
    also build a ``SigMFFile`` and map its data file, 1.4 ms a capture (read three times
    by ``process``: 25 s of the paper campaign's processing), for fields read as a dict."""
    try:
        meta = json.loads(meta_path.read_bytes())
    except (ValueError, UnicodeDecodeError) as exc:
        raise CaptureCorruptError(f"{meta_path.name}: invalid SigMF metadata: {exc}") from None
    sections = ("global", "captures", "annotations")
    if (
        not isinstance(meta, dict)
        or not all(k in meta for k in sections)
        or not isinstance(meta["global"], dict)
        or not all(isinstance(meta[k], list) for k in sections[1:])
    ):
        raise CaptureCorruptError(
            f"{meta_path.name} is not a single SigMF recording (expected an object with "
            f"{', '.join(sections)}: an object and two lists)"
        )
    if validate:
        try:
            _validate_sigmf(meta)
        except jsonschema.exceptions.ValidationError as exc:
            raise CaptureCorruptError(
                f"{meta_path.name}: invalid SigMF metadata: {exc.message}"
            ) from None
    extensions = meta["global"].get(sigmf.EXTENSIONS_KEY, [])
    names = {e.get("name") for e in extensions if isinstance(e, dict)}
    if EXTENSION_NAME not in names:
        raise CaptureCorruptError(f"{meta_path.name} does not declare the mmsense extension")
    return meta


def _sample_bytes_of(meta: Mapping[str, Any]) -> int:
    datatype = meta["global"].get(sigmf.DATATYPE_KEY)
    if datatype not in _DATATYPES:
        raise CaptureCorruptError(f"unsupported core:datatype {datatype!r}")
    return _DATATYPES[datatype][1]


# --------------------------------------------------------------------------- tx reference


@dataclass(frozen=True)
class ReferenceFiles:
    """Where :func:`save_reference` put the reference (symbols paths None if not saved)."""

    waveform_meta: Path
    waveform_data: Path
    symbols_meta: Path | None
    symbols_data: Path | None


def save_reference(
    tx_dir: str | os.PathLike[str],
    name: str,
    waveform_time: np.ndarray,
    symbols_freq: np.ndarray | None,
    sample_rate_hz: float,
    metadata: Mapping[str, Any] | None = None,
    *,
    frequency_hz: float | None = None,
) -> ReferenceFiles:
    """Save the transmitted reference under ``tx_dir`` once (idempotent for identical data).

    ``<name>``: the baseband waveform as a ``cf32_le`` recording at ``sample_rate_hz``.
    ``<name>-symbols`` (if ``symbols_freq`` is given): the frequency-domain symbols X_m,
    shape (M OFDM symbols, N subcarriers) as in ``UplinkRadarWaveform.symbols_freq``, as a
    ``cf32_le`` recording of M*N samples in C (symbol-major) order, with
    ``mmsense:grid_shape`` = [M, N] and ``mmsense:grid_axes`` = ["ofdm_symbol", "subcarrier"]
    (no sample rate: the samples are resource elements, not time samples). ``metadata``
    becomes global ``mmsense:`` fields of both. Saving different data under an existing name
    raises :class:`CaptureExistsError`.
    """
    tx = Path(tx_dir)
    tx.mkdir(parents=True, exist_ok=True)
    name = _check_capture_id(name)
    wave = _complex_array("waveform_time", waveform_time, ndim=1)
    fs = positive("sample_rate_hz", sample_rate_hz, "Hz")
    fields = dict(metadata or {})
    symbols_id = f"{name}-symbols"
    base = {"role": "tx_waveform", **fields}
    if symbols_freq is not None:
        base["symbols_recording"] = symbols_id
    wave_meta, wave_data = _save_recording(
        tx, name, wave, global_fields=base, sample_rate_hz=fs, frequency_hz=frequency_hz
    )
    if symbols_freq is None:
        return ReferenceFiles(wave_meta, wave_data, None, None)
    grid = _complex_array("symbols_freq", symbols_freq, ndim=2)
    grid_fields = {
        "role": "tx_symbols",
        "grid_shape": list(grid.shape),
        "grid_axes": ["ofdm_symbol", "subcarrier"],
        "grid_order": "C",
        "waveform_recording": name,
        **fields,
    }
    sym_meta, sym_data = _save_recording(
        tx,
        symbols_id,
        grid.reshape(-1),
        global_fields=grid_fields,
        sample_rate_hz=None,
        frequency_hz=frequency_hz,
    )
    return ReferenceFiles(wave_meta, wave_data, sym_meta, sym_data)


def read_reference(
    tx_dir: str | os.PathLike[str], name: str
) -> tuple[np.ndarray, np.ndarray | None, dict[str, Any]]:
    """Load (waveform, symbols X_m of shape (M, N) or None, waveform metadata) from ``tx/``."""
    wave, meta = read_capture(tx_dir, name, check_hash=True)
    symbols_id = meta["global"].get(f"{EXTENSION_NAME}:symbols_recording")
    if symbols_id is None:
        return wave, None, meta
    flat, sym_meta = read_capture(tx_dir, symbols_id, check_hash=True)
    shape = tuple(sym_meta["global"].get(f"{EXTENSION_NAME}:grid_shape", ()))
    if len(shape) != 2 or shape[0] * shape[1] != flat.size:
        raise CaptureCorruptError(f"{symbols_id}: grid_shape {shape} does not fit {flat.size}")
    return wave, flat.reshape(shape), meta


def _save_recording(
    directory: Path,
    rec_id: str,
    samples: np.ndarray,
    *,
    global_fields: Mapping[str, Any],
    sample_rate_hz: float | None,
    frequency_hz: float | None,
) -> tuple[Path, Path]:
    data_path, meta_path, _ = _paths(directory, rec_id)
    payload = memoryview(samples.view(np.uint8))
    digest = hashlib.sha512(payload).hexdigest()
    if meta_path.exists():
        existing = _load_metadata(meta_path)
        if existing["global"].get(sigmf.SHA512_KEY) == digest and verify_capture(directory, rec_id):
            return meta_path, data_path
        raise CaptureExistsError(f"{meta_path} exists with different data; not overwritten")
    capture = {}
    if frequency_hz is not None:
        capture[sigmf.FREQUENCY_KEY] = finite("frequency_hz", frequency_hz, "Hz")
    meta = _recording_metadata(
        datatype="cf32_le",
        sample_rate_hz=sample_rate_hz,
        full_scale=1.0,
        global_fields=global_fields,
        capture_fields=capture,
        annotations=(),
    )
    meta.set_global_field(sigmf.SHA512_KEY, digest)
    meta.set_global_field(f"{EXTENSION_NAME}:samples", int(samples.size))
    for key in _COUNTER_KEYS:
        meta.set_global_field(f"{EXTENSION_NAME}:{key}", 0)
    meta.add_capture(0, metadata={sigmf.DATETIME_KEY: _sigmf_datetime(datetime.now(UTC))})
    _validate_sigmf(meta)
    discard_incomplete(directory, rec_id)
    try:
        _write_file_durably(data_path, payload)
        _publish_metadata(meta_path, meta.dumps() + "\n")
    except BaseException:
        discard_incomplete(directory, rec_id)
        raise
    return meta_path, data_path


# --------------------------------------------------------------------------- metadata helpers


@functools.cache
def _sigmf_validator() -> Any:
    """A validator for sigmf's schema, the schema itself checked once.

    ``SigMFFile.validate`` goes through ``jsonschema.validate``, which re-checks the schema
    against its metaschema on every call: 0.4 s, more than half of a dry-run capture.
    """
    schema = sigmf_schema.get_schema()
    validator_class = jsonschema.validators.validator_for(schema)
    validator_class.check_schema(schema)
    return validator_class(schema)


def _validate_sigmf(meta: SigMFFile | Mapping[str, Any]) -> None:
    """What ``SigMFFile.validate()`` checks: sigmf's schema, the best-matching error raised
    (of a ``SigMFFile`` or of a metadata document as read from its file)."""
    doc = meta.ordered_metadata() if isinstance(meta, SigMFFile) else meta
    errors = _sigmf_validator().iter_errors(doc)
    error = jsonschema.exceptions.best_match(errors)
    if error is not None:
        raise error


def _recording_metadata(
    *,
    datatype: str,
    sample_rate_hz: float | None,
    full_scale: float,
    global_fields: Mapping[str, Any] | None,
    capture_fields: Mapping[str, Any],
    annotations: Sequence[Annotation],
) -> SigMFFile:
    """A SigMF metadata object with everything known before the first sample, validated."""
    g: dict[str, Any] = {
        sigmf.DATATYPE_KEY: datatype,
        sigmf.RECORDER_KEY: RECORDER_NAME,
        sigmf.EXTENSIONS_KEY: [dict(e) for e in _EXTENSIONS],
        f"{EXTENSION_NAME}:full_scale": full_scale,
    }
    if sample_rate_hz is not None:
        g[sigmf.SAMPLE_RATE_KEY] = sample_rate_hz
    g.update(_namespaced(global_fields or {}, "global", allow_core=_CALLER_CORE_GLOBAL))
    meta = SigMFFile(global_info=g)
    meta.add_capture(0, metadata=dict(capture_fields))
    for a in annotations:
        meta.add_annotation(a.sample_start, a.sample_count, metadata=a.to_sigmf())
    try:
        _validate_sigmf(meta)
    except jsonschema.exceptions.ValidationError as exc:
        raise ValueError(f"metadata does not validate as SigMF: {exc.message}") from None
    return meta


def _namespaced(
    fields: Mapping[str, Any], where: str, *, allow_core: Sequence[str] | set[str]
) -> dict[str, Any]:
    """Caller fields as ``mmsense:`` keys with JSON values; reserved or foreign keys refused."""
    if not isinstance(fields, Mapping):
        raise TypeError(f"{where} fields must be a mapping, got {type(fields).__name__}")
    out: dict[str, Any] = {}
    for key, value in fields.items():
        if not isinstance(key, str) or not key:
            raise TypeError(f"{where} field names must be non-empty strings, got {key!r}")
        full = key if ":" in key else f"{EXTENSION_NAME}:{key}"
        namespace = full.split(":", 1)[0]
        if namespace == "core":
            if full not in allow_core:
                raise ValueError(
                    f"{where} field {key!r}: core fields are set by the recorder "
                    f"(allowed here: {sorted(allow_core)})"
                )
        elif namespace != EXTENSION_NAME:
            raise ValueError(
                f"{where} field {key!r}: namespace {namespace!r} is not declared; use "
                f"{EXTENSION_NAME!r} (or no prefix)"
            )
        if full in _RESERVED:
            raise ValueError(f"{where} field {key!r} is written by the recorder itself")
        out[full] = _json_value(full, value)
    return out


def _json_value(key: str, value: Any) -> Any:
    """``value`` as plain JSON (numpy scalars and arrays converted); NaN and objects refused."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    try:
        json.dumps(value, allow_nan=False, default=_refuse)
    except (TypeError, ValueError) as exc:
        raise type(exc)(f"field {key!r}: value {value!r} is not plain JSON ({exc})") from None
    return value


def _refuse(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON")


def _sigmf_datetime(when: datetime) -> str:
    """RFC 3339 UTC with 'Z', as ``core:datetime`` requires."""
    return when.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _count_losses(c: CaptureCounters, res: RecvResult, n: int) -> str:
    """Add one ``recv_into`` call's loss flags to ``c``; returns the loss ("" for none). A
    call that brings no samples and no reason is a timeout."""
    if res.overflows or res.dropped or res.late or res.timeouts:
        c.overflows += res.overflows
        c.dropped += res.dropped
        c.late += res.late
        c.timeouts += res.timeouts
        return _loss_reason(c)
    if n == 0:
        c.timeouts += 1
        return "the source returned no samples and no reason (timeout)"
    return ""


def _loss_reason(c: CaptureCounters) -> str:
    parts = [f"{k}={getattr(c, k)}" for k in _COUNTER_KEYS if getattr(c, k)]
    return ("samples lost: " + ", ".join(parts)) if parts else ""


# --------------------------------------------------------------------------- validation helpers


def _check_capture_id(capture_id: object) -> str:
    if not isinstance(capture_id, str) or not _CAPTURE_ID.fullmatch(capture_id):
        raise ValueError(
            f"capture id {capture_id!r} is not a plain file name (letters, digits, '.', '_', "
            "'-', starting with a letter or digit, at most 200 characters)"
        )
    if capture_id.endswith((META_EXT, DATA_EXT, TMP_SUFFIX, ".sigmf")):
        raise ValueError(f"capture id {capture_id!r} must not carry a SigMF extension")
    return capture_id


def _checked_annotations(
    annotations: Sequence[Annotation], n_samples: int | None
) -> list[Annotation]:
    """``annotations`` as a list, each an :class:`Annotation` within ``n_samples`` (if known)."""
    out = list(annotations)
    for a in out:
        if not isinstance(a, Annotation):
            raise TypeError(f"annotations must be Annotation objects, got {a!r}")
        if n_samples is not None and a.end > n_samples:
            raise ValueError(
                f"annotation [{a.sample_start}, {a.end}) lies beyond the capture's "
                f"{n_samples} samples"
            )
    return out


def _checked_datetime(datetime_utc: datetime | None) -> datetime | None:
    """None, or a timezone-aware datetime (the UTC time of the first sample)."""
    if datetime_utc is not None and (
        not isinstance(datetime_utc, datetime) or datetime_utc.utcoffset() is None
    ):
        raise ValueError(f"datetime_utc must be a timezone-aware datetime, got {datetime_utc!r}")
    return datetime_utc


def _capture_segment(frequency_hz: float, capture: CaptureFields | None) -> dict[str, Any]:
    """The capture segment's centre frequency and the caller's ``mmsense:`` fields."""
    if capture is not None and not isinstance(capture, CaptureFields):
        raise TypeError(f"capture must be CaptureFields or None, got {capture!r}")
    return {
        sigmf.FREQUENCY_KEY: finite("frequency_hz", frequency_hz, "Hz"),
        **(capture.to_sigmf() if capture is not None else {}),
    }


def _index(name: str, value: object, *, low: int = 0) -> int:
    if isinstance(value, bool):
        raise TypeError(f"{name} must be an int, got {value!r}")
    try:
        v = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise TypeError(f"{name} must be an int, got {value!r}") from None
    if v < low:
        raise ValueError(f"{name} must be >= {low}, got {v}")
    return int(v)


def _complex_array(name: str, value: object, *, ndim: int) -> np.ndarray:
    a = np.asarray(value)
    if a.ndim != ndim or a.size == 0:
        raise ValueError(f"{name} must be a non-empty {ndim}-D array, got shape {a.shape}")
    if not (np.iscomplexobj(a) or np.issubdtype(a.dtype, np.floating)):
        raise TypeError(f"{name} must be complex (or real float), got dtype {a.dtype}")
    out = np.ascontiguousarray(a, dtype="<c8")
    if not np.all(np.isfinite(out.view("<f4"))):
        raise ValueError(f"{name} holds non-finite values")
    return out


def _component(sample_dtype: np.dtype) -> np.dtype:
    """The real component dtype of a sample dtype (int16 stays, complex64 -> float32)."""
    return np.dtype("<f4") if sample_dtype == np.dtype("<c8") else sample_dtype


def _lower_thread_priority() -> None:
    """Nice the calling thread to >= 10 (Linux, per-thread), so hashing yields to the stream."""
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, max(10, os.getpriority(os.PRIO_PROCESS, tid)))
    except (AttributeError, OSError):
        pass
