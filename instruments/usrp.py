"""Driver for the bistatic SLAM system's radios: USRP-RIO 2974 (X310 class) through UHD.

In the angle-based SLAM set-up (``papers/angle-based-slam-5g-mmwave.txt``, sec. III-A) each
node is a USRP-RIO 2974 with 160 MHz of bandwidth at a 2.8 GHz IF, a mmWave LO module
converting to 28 GHz, a White-Rabbit 10 MHz/PPS reference shared by all nodes, and the
phased array's beam index driven from the USRP's front-panel GPIO in step with the SSB
resources. This driver speaks UHD's Python API (``uhd.usrp.MultiUSRP``); a dry run injects
``sims.uhd_sim`` in its place and runs the same code.

What the driver guarantees
--------------------------
* Settings are read back: a tune that lands elsewhere (outside the front end's range), a
  gain that is clipped, a sample rate that the DDC cannot make exactly from the master clock
  (UHD coerces rates silently to ``master_clock / integer``) raise :class:`CommandRejected`
  instead of producing a capture at the wrong frequency or rate.
* Clocking is checked: after selecting the clock source the ``ref_locked`` motherboard
  sensor must read locked within ``ref_lock_timeout_s``, otherwise
  :class:`ReferenceNotLocked`.
* No sample is lost silently. Every RX capture comes with a :class:`StreamStats` counting each
  metadata error UHD reports -- overflow (``ERROR_CODE_OVERFLOW``: "O" in the device, or "D",
  packets lost in transport, which UHD flags with ``out_of_sequence``), late command, timeout,
  broken chain, alignment, bad packet -- and every gap in the time stamps. Samples are placed
  in the buffer *by their time stamp*, so the samples after a gap stay at the right index and
  the gap is zero-filled and listed. A capture that misses any sample raises
  :class:`CaptureError` (a :class:`StreamError`, retryable; it carries the stats and the
  partial capture) unless the caller asks to inspect it instead.
* TX bursts are timed (``TXMetadata.has_time_spec``, ``start_of_burst``, ``end_of_burst``) and
  their asynchronous reports are read (``TXStreamer.recv_async_msg``): an underflow, a sequence
  error or a late burst (``time_error``), or a missing burst ACK, raises :class:`BurstError`.
* TX gain is a hard limit (``max_tx_gain_db``): asking for more raises
  :class:`SafetyLimitError` before anything reaches the radio; :meth:`Usrp.close` turns the
  TX gain to its minimum and stops any RX stream, however it is reached.

Timing
------
All times are *device* times in seconds (UHD's ``time_spec``). The nodes share a PPS, so
``set_time_next_pps(t)`` on every node followed by :meth:`Usrp.wait_for_pps` (or
:func:`synchronize_pps` for several radios) puts them on one timebase; from then on a TX burst
commanded at ``t`` on one node and an RX capture commanded at ``t`` on another start on the
same PPS-locked instant. Timed commands (``set_command_time``) queue GPIO writes so that the
phased array's beam words change at exact sample instants (:meth:`Usrp.schedule_gpio_words`).
"""

from __future__ import annotations

import importlib
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from instruments.base import (
    CommandRejected,
    DriverNotAvailable,
    Instrument,
    InstrumentDisconnected,
    InstrumentError,
    InstrumentTimeout,
    SafetyLimitError,
    StreamError,
)
from instruments.checks import finite, positive

__all__ = [
    "UHD_INSTALL_HINT",
    "BurstError",
    "CaptureError",
    "LateCommandError",
    "ReferenceNotLocked",
    "RxCapture",
    "StreamStats",
    "TxStats",
    "Usrp",
    "synchronize_pps",
]

log = logging.getLogger("mmsense.instruments.usrp")

UHD_INSTALL_HINT = (
    "UHD's Python API (module 'uhd') is not importable. On Debian/Ubuntu install it with "
    "'sudo apt install python3-uhd' (UHD 4.3, built against numpy < 2), then run '.ci/setup', "
    "which makes its 'uhd' package importable in the project's .venv. Without a radio, run a "
    "dry run instead ('python run_campaign.py dry-run CONFIG'), or pass "
    "uhd_module=sims.uhd_sim to Usrp()."
)

#: UHD errors surface from pybind11 as these Python exceptions.
_UHD_ERRORS = (RuntimeError, LookupError, ValueError)
#: CPU sample formats and the numpy dtype of their buffers.
_CPU_FORMATS = {"fc32": np.dtype(np.complex64), "fc64": np.dtype(np.complex128)}
#: Time stamps closer than this (in samples) to an integer are on that sample.
_TIMESTAMP_TOLERANCE_SAMPLES = 1e-3
#: recv calls made to drain a stream after a failed capture, at most.
_MAX_DRAIN_CALLS = 10_000
_DRAIN_TIMEOUT_S = 0.01
_POLL_INTERVAL_S = 0.05
_UINT32_MAX = 2**32 - 1


# --------------------------------------------------------------------------- errors


class ReferenceNotLocked(InstrumentTimeout):
    """The clock PLL did not lock to the selected reference within the bounded wait."""


class LateCommandError(StreamError):
    """A timed command would reach the radio after its time (or a burst was late)."""


class CaptureError(StreamError):
    """An RX capture is missing samples; ``stats`` says why, ``capture`` holds what arrived."""

    def __init__(self, message: str, *, stats: StreamStats, capture: RxCapture, **kw: Any):
        self.stats = stats
        self.capture = capture
        super().__init__(message, **kw)


class BurstError(StreamError):
    """A TX burst was reported late, underflowed, lost packets, or was never acknowledged."""

    def __init__(self, message: str, *, stats: TxStats, **kw: Any):
        self.stats = stats
        super().__init__(message, **kw)


# --------------------------------------------------------------------------- reports


@dataclass
class StreamStats:
    """What happened to the samples of one RX capture.

    ``requested`` samples were commanded, ``received`` arrived. The counters are the RX
    metadata errors UHD reported during the capture, one per report: ``overflows`` (device
    overflow, "O"), ``sequence_errors`` (packets lost in transport, "D":
    ``ERROR_CODE_OVERFLOW`` with ``out_of_sequence``), ``late_commands``
    (``ERROR_CODE_LATE_COMMAND``: the stream command's time had passed when it arrived),
    ``timeouts``, ``broken_chains``, ``alignment_errors``, ``bad_packets``. ``gaps`` lists each
    run of missing samples as (first missing index, count), found from the time stamps.
    """

    requested: int
    received: int = 0
    overflows: int = 0
    sequence_errors: int = 0
    late_commands: int = 0
    timeouts: int = 0
    broken_chains: int = 0
    alignment_errors: int = 0
    bad_packets: int = 0
    gaps: list[tuple[int, int]] = field(default_factory=list)
    first_sample_time_s: float | None = None

    @property
    def missing(self) -> int:
        """Samples commanded that did not arrive."""
        return self.requested - self.received

    @property
    def error_count(self) -> int:
        return (
            self.overflows
            + self.sequence_errors
            + self.late_commands
            + self.timeouts
            + self.broken_chains
            + self.alignment_errors
            + self.bad_packets
        )

    @property
    def ok(self) -> bool:
        """Every sample arrived and UHD reported no error."""
        return self.missing == 0 and self.error_count == 0 and not self.gaps

    def summary(self) -> str:
        counts = {
            "overflow": self.overflows,
            "out_of_sequence": self.sequence_errors,
            "late_command": self.late_commands,
            "timeout": self.timeouts,
            "broken_chain": self.broken_chains,
            "alignment": self.alignment_errors,
            "bad_packet": self.bad_packets,
        }
        errors = ", ".join(f"{k}={v}" for k, v in counts.items() if v) or "no errors"
        return f"{self.received}/{self.requested} samples, {errors}, gaps={self.gaps}"


@dataclass
class RxCapture:
    """Samples of one RX capture (full scale, complex) and how they were taken.

    ``samples[i]`` was sampled at device time ``start_time_s + i / sample_rate_hz``.
    """

    samples: np.ndarray
    start_time_s: float
    sample_rate_hz: float
    stats: StreamStats


@dataclass
class TxStats:
    """What the radio reported about one TX burst of ``sent`` samples."""

    sent: int
    acked: bool = False
    underflows: int = 0
    sequence_errors: int = 0
    time_errors: int = 0
    end_time_s: float | None = None

    @property
    def ok(self) -> bool:
        return self.acked and not (self.underflows or self.sequence_errors or self.time_errors)

    def summary(self) -> str:
        return (
            f"{self.sent} samples, ack={'yes' if self.acked else 'no'}, "
            f"underflow={self.underflows}, seq_error={self.sequence_errors}, "
            f"time_error={self.time_errors}"
        )


# --------------------------------------------------------------------------- helpers


def _import_uhd(instrument: str) -> ModuleType:
    """Import UHD's Python module, or raise DriverNotAvailable saying how to get it."""
    try:
        uhd = importlib.import_module("uhd")
    except ImportError as exc:
        raise DriverNotAvailable(
            UHD_INSTALL_HINT, instrument=instrument, command="import uhd", reply=str(exc)
        ) from None
    if not (hasattr(uhd, "usrp") and hasattr(uhd, "types")):
        raise DriverNotAvailable(
            "module 'uhd' imported but has no 'usrp'/'types' (a broken build, e.g. python3-uhd "
            "under numpy >= 2). " + UHD_INSTALL_HINT,
            instrument=instrument,
            command="import uhd",
        )
    return uhd


def _uint32(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{what} must be an integer, got {value!r}")
    v = int(value)
    if not 0 <= v <= _UINT32_MAX:
        raise ValueError(f"{what} must be a 32-bit unsigned value (0..0xFFFFFFFF), got {v:#x}")
    return v


# --------------------------------------------------------------------------- the driver


def _channel_reading(getter: str, doc: str) -> property:
    """A read-only float property: what ``getter(channel)`` of the radio answers now."""

    def read(self: Usrp) -> float:
        return float(self._call(getter, self.channel))

    return property(read, doc=doc)


class Usrp(Instrument):
    """One USRP (single channel) through UHD's ``multi_usrp`` API.

    ``args`` are UHD device args (``"addr=192.168.40.2"``, ``"serial=31D0A12"``, ``"type=x300"``).
    ``uhd_module`` replaces ``import uhd`` (``sims.uhd_sim`` for a dry run). ``timeout_s`` is
    the margin added to every streaming wait beyond the time the samples need to arrive;
    ``ref_lock_timeout_s`` bounds the wait for the reference lock. ``max_tx_gain_db`` is the
    hard TX limit (default: the front end's maximum).
    """

    radiates = True  # a TX stream radiates until the gain is down: in the RF-off registry

    def __init__(
        self,
        args: str,
        *,
        name: str | None = None,
        uhd_module: ModuleType | None = None,
        clock_source: str = "external",
        time_source: str = "external",
        timeout_s: float = 0.5,
        ref_lock_timeout_s: float = 2.0,
        channel: int = 0,
        gpio_bank: str = "FP0",
        cpu_format: str = "fc32",
        otw_format: str = "sc16",
        max_tx_gain_db: float | None = None,
        tune_tolerance_hz: float = 1.0,
        rate_rel_tolerance: float = 1e-9,
    ) -> None:
        if not isinstance(args, str):
            raise TypeError(f"device args must be a string like 'addr=192.168.40.2', got {args!r}")
        if cpu_format not in _CPU_FORMATS:
            raise ValueError(
                f"cpu_format must be one of {sorted(_CPU_FORMATS)}, got {cpu_format!r}"
            )
        self.timeout_s = positive("timeout_s", timeout_s)
        self.ref_lock_timeout_s = finite("ref_lock_timeout_s", ref_lock_timeout_s)
        self.tune_tolerance_hz = positive("tune_tolerance_hz", tune_tolerance_hz)
        self.rate_rel_tolerance = positive("rate_rel_tolerance", rate_rel_tolerance)
        self.channel = int(channel)
        self.gpio_bank = str(gpio_bank)
        self.cpu_format, self.otw_format = cpu_format, str(otw_format)
        self._dtype = _CPU_FORMATS[cpu_format]
        label = name or f"usrp[{args}]"
        self._uhd = uhd_module if uhd_module is not None else _import_uhd(label)
        super().__init__(name=label, resource=args)
        try:
            self._usrp: Any = self._uhd.usrp.MultiUSRP(args)
        except _UHD_ERRORS as exc:
            self._abandon()
            raise InstrumentDisconnected(
                "no USRP answers to these device args",
                instrument=self.name,
                command=f"MultiUSRP({args!r})",
                reply=str(exc),
            ) from None
        self._rx_streamer: Any = None
        self._tx_streamer: Any = None
        self._last_burst: TxStats | None = None
        self._tx_gain_limits_db: tuple[float, float] | None = None
        try:
            gain_range = self._call("get_tx_gain_range", self.channel)
            self._tx_gain_limits_db = (gain_range.start(), gain_range.stop())
            self.max_tx_gain_db = (
                self._tx_gain_limits_db[1]
                if max_tx_gain_db is None
                else finite("max_tx_gain_db", max_tx_gain_db)
            )
            self.set_clock_source(clock_source)
            self.set_time_source(time_source)
            self.check_ref_locked()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ the UHD call layer

    def _call(self, method: str, *args: Any) -> Any:
        """Call ``MultiUSRP.<method>(*args)``, logged, with UHD errors turned into typed ones."""
        command = f"{method}({', '.join(_fmt(a) for a in args)})"
        self._check_open(command)
        log.debug("%s << %s", self.name, command)
        try:
            reply = getattr(self._usrp, method)(*args)
        except _UHD_ERRORS as exc:
            raise CommandRejected(
                "UHD refused the call", instrument=self.name, command=command, reply=str(exc)
            ) from None
        if reply is not None:
            log.debug("%s >> %s", self.name, _fmt(reply))
        return reply

    def identify(self) -> str:
        """Motherboard, serial and daughterboard, from ``get_usrp_rx_info``."""
        info = self._call("get_usrp_rx_info", self.channel)
        return (
            f"{info.get('mboard_id', '?')} serial {info.get('mboard_serial', '?')} "
            f"({info.get('rx_id', '?')})"
        )

    # ------------------------------------------------------------------ clocking

    def set_clock_source(self, source: str) -> None:
        """Select the 10 MHz reference (``"internal"``, ``"external"``, ...)."""
        self._check_source(source, "get_clock_sources", "clock source")
        self._call("set_clock_source", source, 0)

    def set_time_source(self, source: str) -> None:
        """Select the PPS input (``"internal"``, ``"external"``, ...)."""
        self._check_source(source, "get_time_sources", "time source")
        self._call("set_time_source", source, 0)

    def _check_source(self, source: str, lister: str, what: str) -> None:
        known = list(self._call(lister, 0))
        if source not in known:
            raise ValueError(f"{self.name}: {what} {source!r} is not one of {known}")

    def check_ref_locked(self, timeout_s: float | None = None) -> None:
        """Wait (bounded) for the ``ref_locked`` sensor; raise ReferenceNotLocked if it won't."""
        if "ref_locked" not in list(self._call("get_mboard_sensor_names", 0)):
            log.warning("%s: no ref_locked sensor; reference lock not checked", self.name)
            return
        wait_s = self.ref_lock_timeout_s if timeout_s is None else finite("timeout_s", timeout_s)
        deadline = time.monotonic() + wait_s
        while True:
            sensor = self._call("get_mboard_sensor", "ref_locked", 0)
            if sensor.to_bool():
                return
            if time.monotonic() >= deadline:
                source = self._call("get_clock_source", 0)
                raise ReferenceNotLocked(
                    f"reference not locked after {wait_s:g} s (clock source {source!r}): "
                    "is the 10 MHz reference connected?",
                    instrument=self.name,
                    command='get_mboard_sensor("ref_locked")',
                    reply=str(sensor.value),
                )
            time.sleep(_POLL_INTERVAL_S)

    # ------------------------------------------------------------------ time

    def time_now_s(self) -> float:
        """The device's time now, in seconds."""
        return self._call("get_time_now", 0).get_real_secs()

    def set_time_now(self, t_s: float) -> None:
        """Set the device time to ``t_s`` immediately (no PPS alignment)."""
        self._call("set_time_now", self._uhd.types.TimeSpec(finite("t_s", t_s)), 0)

    def set_time_next_pps(self, t_s: float) -> None:
        """Make the device time read ``t_s`` at the next PPS edge; then :meth:`wait_for_pps`."""
        self._call("set_time_next_pps", self._uhd.types.TimeSpec(finite("t_s", t_s)), 0)

    def wait_for_pps(self, t_s: float, timeout_s: float = 2.5) -> None:
        """Wait until the PPS edge armed with ``set_time_next_pps(t_s)`` has passed.

        Polls ``get_time_last_pps``; raises InstrumentTimeout when no edge latched ``t_s``
        (or ``t_s`` plus whole seconds, if an edge went by between polls) in ``timeout_s``:
        no PPS at the time-source input.
        """
        t_s = finite("t_s", t_s)
        start = time.monotonic()
        while True:
            last = self._call("get_time_last_pps", 0).get_real_secs()
            elapsed = time.monotonic() - start
            k = round(last - t_s)
            if abs(last - t_s - k) < 1e-6 and 0 <= k <= elapsed + 1.0:
                return
            if elapsed >= timeout_s:
                raise InstrumentTimeout(
                    f"no PPS edge set the time to {t_s:g} s within {timeout_s:g} s: "
                    "is the PPS connected to the time-source input?",
                    instrument=self.name,
                    command="get_time_last_pps()",
                    reply=f"{last:.9f}",
                )
            time.sleep(_POLL_INTERVAL_S)

    # ------------------------------------------------------------------ tuning, gain, rate

    def tune_rx(self, freq_hz: float, *, lo_offset_hz: float | None = None) -> float:
        """Tune the RX chain (the IF) to ``freq_hz``; returns the frequency read back."""
        return self._tune("rx", freq_hz, lo_offset_hz)

    def tune_tx(self, freq_hz: float, *, lo_offset_hz: float | None = None) -> float:
        """Tune the TX chain (the IF) to ``freq_hz``; returns the frequency read back."""
        return self._tune("tx", freq_hz, lo_offset_hz)

    def _apply(self, direction: str, quantity: str, value: Any) -> float:
        """``set_<direction>_<quantity>(value, channel)``, then what the radio reports it took."""
        self._call(f"set_{direction}_{quantity}", value, self.channel)
        return float(self._call(f"get_{direction}_{quantity}", self.channel))

    def _tune(self, direction: str, freq_hz: float, lo_offset_hz: float | None) -> float:
        f = positive(f"{direction.upper()} frequency", freq_hz, "Hz")
        types = self._uhd.types
        if lo_offset_hz is None:
            request = types.TuneRequest(f)
        else:
            request = types.TuneRequest(f, finite("lo_offset_hz", lo_offset_hz))
        actual = self._apply(direction, "freq", request)
        if abs(actual - f) > self.tune_tolerance_hz:
            rng = self._call(f"get_{direction}_freq_range", self.channel)
            raise CommandRejected(
                f"{direction.upper()} tuned to {actual:.6f} Hz instead of {f:.6f} Hz "
                f"(front-end range {rng.start():g}..{rng.stop():g} Hz)",
                instrument=self.name,
                command=f"set_{direction}_freq({f:.6f})",
                reply=f"get_{direction}_freq -> {actual:.6f}",
            )
        return actual

    rx_freq_hz = _channel_reading("get_rx_freq", "The RX IF frequency the radio reports (Hz).")
    tx_freq_hz = _channel_reading("get_tx_freq", "The TX IF frequency the radio reports (Hz).")

    def set_rx_gain(self, gain_db: float) -> float:
        """Set the RX gain; returns the gain read back."""
        return self._set_gain("rx", gain_db)

    def set_tx_gain(self, gain_db: float) -> float:
        """Set the TX gain (at most ``max_tx_gain_db``); returns the gain read back."""
        g = finite("TX gain (dB)", gain_db)
        if g > self.max_tx_gain_db:
            raise SafetyLimitError(
                f"TX gain {g:g} dB exceeds the configured maximum {self.max_tx_gain_db:g} dB",
                instrument=self.name,
                command=f"set_tx_gain({g:g})",
            )
        return self._set_gain("tx", g)

    def _set_gain(self, direction: str, gain_db: float) -> float:
        g = finite(f"{direction.upper()} gain (dB)", gain_db)
        rng = self._call(f"get_{direction}_gain_range", self.channel)
        lo, hi, step = rng.start(), rng.stop(), rng.step()
        if not lo <= g <= hi:
            raise ValueError(
                f"{self.name}: {direction.upper()} gain {g:g} dB outside {lo:g}..{hi:g} dB"
            )
        actual = self._apply(direction, "gain", g)
        if abs(actual - g) > step / 2 + 1e-9:
            raise CommandRejected(
                f"{direction.upper()} gain reads back {actual:g} dB, asked {g:g} dB",
                instrument=self.name,
                command=f"set_{direction}_gain({g:g})",
                reply=f"{actual:g}",
            )
        return actual

    rx_gain_db = _channel_reading("get_rx_gain", "The RX gain the radio reports (dB).")
    tx_gain_db = _channel_reading("get_tx_gain", "The TX gain the radio reports (dB).")

    def set_rx_rate(self, rate_hz: float) -> float:
        """Set the RX sample rate; returns it read back (a coerced rate raises)."""
        return self._set_rate("rx", rate_hz)

    def set_tx_rate(self, rate_hz: float) -> float:
        """Set the TX sample rate; returns it read back (a coerced rate raises)."""
        return self._set_rate("tx", rate_hz)

    def _set_rate(self, direction: str, rate_hz: float) -> float:
        r = positive(f"{direction.upper()} sample rate", rate_hz, "Hz")
        actual = self._apply(direction, "rate", r)
        if abs(actual - r) > self.rate_rel_tolerance * r:
            mcr = self._call("get_master_clock_rate", 0)
            raise CommandRejected(
                f"{direction.upper()} rate coerced to {actual:.3f} S/s from {r:.3f} S/s "
                f"(master clock {mcr:g} Hz allows only master_clock / integer)",
                instrument=self.name,
                command=f"set_{direction}_rate({r:.3f})",
                reply=f"{actual:.3f}",
            )
        return actual

    rx_rate_hz = _channel_reading("get_rx_rate", "The RX sample rate the radio reports (S/s).")
    tx_rate_hz = _channel_reading("get_tx_rate", "The TX sample rate the radio reports (S/s).")

    # ------------------------------------------------------------------ streamers

    def _stream_args(self) -> Any:
        args = self._uhd.usrp.StreamArgs(self.cpu_format, self.otw_format)
        args.channels = [self.channel]
        return args

    def _rx(self) -> Any:
        if self._rx_streamer is None:
            self._rx_streamer = self._call("get_rx_stream", self._stream_args())
        return self._rx_streamer

    def _tx(self) -> Any:
        if self._tx_streamer is None:
            self._tx_streamer = self._call("get_tx_stream", self._stream_args())
        return self._tx_streamer

    # ------------------------------------------------------------------ RX

    def capture(
        self,
        n_samples: int,
        *,
        start_time_s: float | None = None,
        out: np.ndarray | None = None,
        raise_on_error: bool = True,
    ) -> RxCapture:
        """Receive a burst of ``n_samples`` starting at device time ``start_time_s`` (or now).

        One ``num_done`` stream command (``StreamCMD(StreamMode.num_done)``, ``num_samps``,
        ``stream_now=False`` with ``time_spec`` for a timed capture), then ``recv`` straight
        into ``out`` (a preallocated 1-D buffer of the CPU format's dtype, or a new one) until
        the end of the burst. Raises :class:`CaptureError` if any sample is missing or UHD
        reported any error, unless ``raise_on_error`` is False (then check ``stats.ok``).
        """
        if isinstance(n_samples, bool) or not isinstance(n_samples, int | np.integer):
            raise TypeError(f"n_samples must be an integer, got {n_samples!r}")
        n = int(n_samples)
        if n < 1:
            raise ValueError(f"n_samples must be >= 1, got {n}")
        buffer = self._capture_buffer(out, n)
        types = self._uhd.types
        fs = self.rx_rate_hz
        streamer = self._rx()

        cmd = types.StreamCMD(types.StreamMode.num_done)
        cmd.num_samps = n
        if start_time_s is None:
            cmd.stream_now = True
            t_ref = None  # the first packet's time stamp defines sample 0
            wait_s = 0.0
        else:
            t0 = finite("start_time_s", start_time_s)
            cmd.stream_now = False
            cmd.time_spec = t_ref = types.TimeSpec(t0)
            wait_s = max(0.0, t0 - self.time_now_s())
        log.debug("%s << issue_stream_cmd(num_done, %d, %s)", self.name, n, start_time_s)
        self._stream_call(streamer.issue_stream_cmd, cmd, command="issue_stream_cmd")

        stats = StreamStats(requested=n)
        ended_cleanly = self._receive_burst(streamer, buffer, t_ref, fs, wait_s, stats)
        if stats.first_sample_time_s is None and start_time_s is not None:
            stats.first_sample_time_s = float(start_time_s)
        if not ended_cleanly:
            self._drain_rx(streamer)
        start = stats.first_sample_time_s
        capture = RxCapture(buffer, math.nan if start is None else start, fs, stats)
        if not stats.ok:
            log.warning("%s: capture incomplete: %s", self.name, stats.summary())
            if raise_on_error:
                raise CaptureError(
                    f"capture incomplete: {stats.summary()}",
                    stats=stats,
                    capture=capture,
                    instrument=self.name,
                    command=f"capture({n}, start_time_s={start_time_s})",
                )
        return capture

    def _receive_burst(
        self,
        streamer: Any,
        buffer: np.ndarray,
        t_ref: Any,
        fs: float,
        wait_s: float,
        stats: StreamStats,
    ) -> bool:
        """recv the commanded burst into ``buffer``, by time stamp; count every error.

        ``t_ref`` is the time of sample 0 (None: the first packet's time stamp), ``wait_s``
        how long until the burst starts. Returns True when the burst ended as commanded
        (nothing is left queued in the streamer), False when it was cut short.
        """
        n = buffer.size
        metadata = self._uhd.types.RXMetadata()  # filled by each recv: time stamp, flags, error
        err = self._uhd.types.RXMetadataErrorCode
        write_index = 0  # where the next sample belongs in `buffer`, by its time stamp
        # the first recv waits for the start time; later ones only for their own samples
        timeout_s = wait_s + self.timeout_s
        ended_cleanly = False
        while write_index < n:
            view = buffer[write_index:]
            got = self._stream_call(
                streamer.recv, view, metadata, timeout_s + view.size / fs, command="recv"
            )
            timeout_s = self.timeout_s
            code = metadata.error_code
            if code == err.none:
                if got == 0:
                    stats.timeouts += 1  # nothing and no error: treat as a stall
                    break
                if metadata.has_time_spec:
                    if t_ref is None:
                        t_ref = metadata.time_spec
                        stats.first_sample_time_s = t_ref.get_real_secs()
                    index = self._sample_index(metadata.time_spec, t_ref, fs)
                else:
                    index = write_index
                write_index = self._place(buffer, write_index, index, got, stats)
                if metadata.end_of_burst:
                    ended_cleanly = write_index >= n
                    break
            elif code == err.overflow:
                # samples were lost; the next packet's time stamp tells how many
                if metadata.out_of_sequence:
                    stats.sequence_errors += 1
                else:
                    stats.overflows += 1
                log.warning("%s: RX %s", self.name, metadata.strerror())
            else:
                self._count_fatal(code, stats)
                log.warning("%s: RX %s", self.name, metadata.strerror())
                break
        else:
            ended_cleanly = True  # every sample placed: the device has nothing more to send
        if write_index < n:
            buffer[write_index:] = 0
            stats.gaps.append((write_index, n - write_index))
        return ended_cleanly

    def _capture_buffer(self, out: np.ndarray | None, n: int) -> np.ndarray:
        if out is None:
            return np.empty(n, dtype=self._dtype)
        if not isinstance(out, np.ndarray):
            raise TypeError(f"out must be a numpy array, got {type(out).__name__}")
        if out.shape != (n,) or out.dtype != self._dtype:
            raise ValueError(
                f"out must have shape ({n},) and dtype {self._dtype} for {self.cpu_format}, "
                f"got shape {out.shape} and dtype {out.dtype}"
            )
        if not (out.flags.c_contiguous and out.flags.writeable):
            raise ValueError("out must be a C-contiguous, writable array")
        return out

    @staticmethod
    def _sample_index(stamp: Any, t_ref: Any, fs: float) -> int:
        """Index of the sample stamped ``stamp`` in a capture whose sample 0 is at ``t_ref``."""
        offset = (stamp - t_ref).get_real_secs() * fs
        index = round(offset)
        if abs(offset - index) > _TIMESTAMP_TOLERANCE_SAMPLES:
            log.debug("time stamp %.6f samples off the grid", offset - index)
        return index

    @staticmethod
    def _place(
        buffer: np.ndarray, write_index: int, index: int, got: int, stats: StreamStats
    ) -> int:
        """Put the ``got`` samples just received at ``buffer[write_index:]`` at their ``index``.

        Returns the next write index. A jump forward is a gap (zero-filled and listed); a jump
        back would overwrite samples already placed and is counted as a bad packet.
        """
        if index < write_index:
            stats.bad_packets += 1
            index = write_index
        keep = max(0, min(got, buffer.size - index))
        if index > write_index:
            # move the fresh samples forward to where their time stamp says they belong
            buffer[index : index + keep] = buffer[write_index : write_index + keep].copy()
            buffer[write_index:index] = 0
            stats.gaps.append((write_index, index - write_index))
        stats.received += keep
        return index + keep

    def _count_fatal(self, code: Any, stats: StreamStats) -> None:
        err = self._uhd.types.RXMetadataErrorCode
        if code == err.timeout:
            stats.timeouts += 1
        elif code == err.late:
            stats.late_commands += 1
        elif code == err.broken_chain:
            stats.broken_chains += 1
        elif code == err.alignment:
            stats.alignment_errors += 1
        else:
            stats.bad_packets += 1

    def _drain_rx(self, streamer: Any) -> None:
        """Stop streaming and discard what is still queued, so the next capture starts clean."""
        types = self._uhd.types
        try:
            streamer.issue_stream_cmd(types.StreamCMD(types.StreamMode.stop_cont))
            scratch = np.empty(streamer.get_max_num_samps(), dtype=self._dtype)
            metadata = types.RXMetadata()
            for _ in range(_MAX_DRAIN_CALLS):
                got = streamer.recv(scratch, metadata, _DRAIN_TIMEOUT_S)
                if got == 0 and metadata.error_code == types.RXMetadataErrorCode.timeout:
                    return
            log.warning("%s: RX stream still running after draining", self.name)
        except _UHD_ERRORS as exc:
            log.warning("%s: error while draining the RX stream: %s", self.name, exc)

    def _stream_call(self, fn: Callable[..., Any], *args: Any, command: str) -> Any:
        self._check_open(command)
        try:
            return fn(*args)
        except _UHD_ERRORS as exc:
            raise StreamError(
                "UHD streaming call failed", instrument=self.name, command=command, reply=str(exc)
            ) from None

    # ------------------------------------------------------------------ TX

    def send_burst(self, samples: np.ndarray, *, start_time_s: float | None = None) -> int:
        """Queue one burst (full-scale complex samples) to go on air at ``start_time_s``.

        One ``send`` with ``start_of_burst``, ``end_of_burst`` and, for a timed burst,
        ``has_time_spec``/``time_spec``. Read the radio's verdict with :meth:`burst_events`
        (after starting any capture that must overlap the burst).
        """
        x = self._tx_samples(samples)
        types = self._uhd.types
        fs = self.tx_rate_hz
        streamer = self._tx()
        metadata = types.TXMetadata()
        metadata.start_of_burst = True
        metadata.end_of_burst = True
        now = self.time_now_s()
        if start_time_s is not None:
            t0 = finite("start_time_s", start_time_s)
            if t0 <= now:
                raise LateCommandError(
                    f"burst start {t0:.9f} s is not after the device time now {now:.9f} s",
                    instrument=self.name,
                    command=f"send_burst(start_time_s={t0})",
                )
            metadata.has_time_spec = True
            metadata.time_spec = types.TimeSpec(t0)
        else:
            t0 = now
        # send blocks while the radio's buffer is full: allow until the burst has gone out
        timeout_s = (t0 - now) + x.size / fs + self.timeout_s
        sent = self._stream_call(streamer.send, x, metadata, timeout_s, command="send")
        stats = TxStats(sent=int(sent), end_time_s=t0 + x.size / fs)
        self._last_burst = stats
        if sent != x.size:
            raise BurstError(
                f"radio took {sent} of {x.size} samples within {timeout_s:.3f} s",
                stats=stats,
                instrument=self.name,
                command="send",
            )
        return int(sent)

    def burst_events(self, *, raise_on_error: bool = True) -> TxStats:
        """Read the TX async messages of the last burst until its ACK (or a fatal event)."""
        stats = self._last_burst
        if stats is None:
            raise RuntimeError(f"{self.name}: burst_events() before any send_burst()")
        types = self._uhd.types
        streamer = self._tx()
        event = types.TXAsyncMetadata()
        codes = types.TXMetadataEventCode
        remaining_s = max(0.0, (stats.end_time_s or 0.0) - self.time_now_s())
        timeout_s = remaining_s + self.timeout_s
        while not stats.acked:
            got = self._stream_call(
                streamer.recv_async_msg, event, timeout_s, command="recv_async_msg"
            )
            if not got:
                break
            timeout_s = self.timeout_s
            code = event.event_code
            if code == codes.burst_ack:
                stats.acked = True
            elif code in (codes.underflow, codes.underflow_in_packet):
                stats.underflows += 1
            elif code in (codes.seq_error, codes.seq_error_in_packet):
                stats.sequence_errors += 1
            elif code == codes.time_error:
                stats.time_errors += 1
                break  # a late burst is dropped by the radio: no ACK will follow
        if not stats.ok:
            log.warning("%s: TX burst: %s", self.name, stats.summary())
            if raise_on_error:
                late = " (late: the radio dropped it)" if stats.time_errors else ""
                raise BurstError(
                    f"TX burst failed{late}: {stats.summary()}",
                    stats=stats,
                    instrument=self.name,
                    command="send",
                )
        return stats

    def transmit_burst(
        self, samples: np.ndarray, *, start_time_s: float | None = None, raise_on_error: bool = True
    ) -> TxStats:
        """:meth:`send_burst` then :meth:`burst_events` (waits for the burst to go out)."""
        self.send_burst(samples, start_time_s=start_time_s)
        return self.burst_events(raise_on_error=raise_on_error)

    def _tx_samples(self, samples: np.ndarray) -> np.ndarray:
        x = np.asarray(samples)
        if x.ndim != 1 or x.size == 0:
            raise ValueError(f"TX samples must be a non-empty 1-D array, got shape {x.shape}")
        if not np.iscomplexobj(x) and not np.issubdtype(x.dtype, np.floating):
            raise TypeError(f"TX samples must be complex (or real) floats, got dtype {x.dtype}")
        x = np.ascontiguousarray(x, dtype=self._dtype)
        if not np.all(np.isfinite(x)):
            raise ValueError("TX samples contain NaN or infinity")
        peak = float(max(np.max(np.abs(x.real)), np.max(np.abs(x.imag))))
        if peak > 1.0:
            raise ValueError(
                f"TX samples exceed full scale (|I|, |Q| <= 1): peak {peak:.4f}; the DAC would clip"
            )
        return x

    # ------------------------------------------------------------------ GPIO

    def configure_gpio_outputs(self, mask: int) -> None:
        """Make the ``mask`` pins of the GPIO bank manual (CTRL = 0) outputs (DDR = 1), low.

        The output level is set low *before* the pins become outputs, so enabling them cannot
        glitch a strobe line (e.g. latch a stale beam word into the array).
        """
        mask = _uint32(mask, "mask")
        bank = self.gpio_bank
        self._call("set_gpio_attr", bank, "OUT", 0, mask, 0)
        self._call("set_gpio_attr", bank, "CTRL", 0, mask, 0)
        self._call("set_gpio_attr", bank, "DDR", mask, mask, 0)

    def write_gpio(self, word: int, mask: int) -> None:
        """Set the ``mask`` pins' output levels to those of ``word``, now."""
        self._call(
            "set_gpio_attr", self.gpio_bank, "OUT", _uint32(word, "word"), _uint32(mask, "mask"), 0
        )

    def schedule_gpio_words(
        self, words: Sequence[tuple[float, int]], mask: int, *, min_lead_s: float = 1e-3
    ) -> int:
        """Queue timed writes: from device time ``t_k`` on, the ``mask`` pins show ``word_k``.

        Each write is ``set_command_time(t_k)``, ``set_gpio_attr(bank, "OUT", word_k, mask)``;
        the command time is cleared afterwards whatever happens. Times must increase strictly
        and the first must be at least ``min_lead_s`` after the device time now (a timed
        command that arrives late executes immediately, i.e. at the wrong instant). Words must
        not set bits outside ``mask``. Returns the number of words queued.
        """
        mask = _uint32(mask, "mask")
        if mask == 0:
            raise ValueError("mask selects no GPIO pin")
        checked: list[tuple[float, int]] = []
        for k, item in enumerate(words):
            try:
                t_s, word = item
            except (TypeError, ValueError):
                raise TypeError(f"words[{k}] must be a (time_s, word) pair, got {item!r}") from None
            t = finite(f"words[{k}] time", t_s)
            w = _uint32(word, f"words[{k}] word")
            if w & ~mask:
                raise ValueError(
                    f"words[{k}] = {w:#x} sets bits outside the mask {mask:#x}: {w & ~mask:#x}"
                )
            if checked and t <= checked[-1][0]:
                raise ValueError(
                    f"words[{k}] time {t:.9f} s is not after words[{k - 1}] "
                    f"({checked[-1][0]:.9f} s); times must increase"
                )
            checked.append((t, w))
        if not checked:
            raise ValueError("no GPIO words to schedule")
        bank = self.gpio_bank
        ddr = self._call("get_gpio_attr", bank, "DDR", 0)
        ctrl = self._call("get_gpio_attr", bank, "CTRL", 0)
        if (ddr & mask) != mask or (ctrl & mask):
            raise CommandRejected(
                f"GPIO pins {mask:#x} of {bank} are not manual outputs (DDR={ddr:#x}, "
                f"CTRL={ctrl:#x}); call configure_gpio_outputs(mask) first",
                instrument=self.name,
                command="schedule_gpio_words",
            )
        now = self.time_now_s()
        if checked[0][0] < now + min_lead_s:
            raise LateCommandError(
                f"first GPIO word at {checked[0][0]:.9f} s is less than {min_lead_s:g} s after "
                f"the device time now ({now:.9f} s)",
                instrument=self.name,
                command="schedule_gpio_words",
            )
        time_spec = self._uhd.types.TimeSpec
        try:
            for t, w in checked:
                self._call("set_command_time", time_spec(t), 0)
                self._call("set_gpio_attr", bank, "OUT", w, mask, 0)
        finally:
            if not self._closed:
                self._call("clear_command_time", 0)
        return len(checked)

    def gpio_attr(self, attr: str) -> int:
        """Read a GPIO attribute register of the bank (``"OUT"``, ``"DDR"``, ``"READBACK"``...)."""
        return int(self._call("get_gpio_attr", self.gpio_bank, attr, 0))

    # ------------------------------------------------------------------ lifecycle

    def _make_safe(self) -> None:
        """Stop RX streaming, clear timed commands, turn the TX gain to its minimum."""
        types = self._uhd.types
        usrp = self._usrp
        steps: list[tuple[str, Callable[[], Any]]] = [
            ("clear_command_time", lambda: usrp.clear_command_time(0)),
        ]
        if self._tx_gain_limits_db is not None:
            min_gain_db = self._tx_gain_limits_db[0]
            steps.append(("set_tx_gain(min)", lambda: usrp.set_tx_gain(min_gain_db, self.channel)))
        if self._rx_streamer is not None:
            stop = types.StreamCMD(types.StreamMode.stop_cont)
            steps.insert(0, ("stop RX stream", lambda: self._rx_streamer.issue_stream_cmd(stop)))
        for what, step in steps:
            try:
                step()
            except _UHD_ERRORS as exc:
                log.warning("%s: %s failed while closing: %s", self.name, what, exc)
        self._rx_streamer = self._tx_streamer = None

    def _release(self) -> None:
        self._usrp = None  # UHD releases the device when the last reference goes

    def settings(self) -> dict[str, Any]:
        """Tuning, gains, rates and references as UHD reports them now."""
        ch = self.channel
        calls = {
            "tx_freq_hz": ("get_tx_freq", ch),
            "rx_freq_hz": ("get_rx_freq", ch),
            "tx_gain_db": ("get_tx_gain", ch),
            "rx_gain_db": ("get_rx_gain", ch),
            "tx_rate_hz": ("get_tx_rate", ch),
            "rx_rate_hz": ("get_rx_rate", ch),
            "clock_source": ("get_clock_source", 0),
            "time_source": ("get_time_source", 0),
        }
        out: dict[str, Any] = {name: self._call(*call) for name, call in calls.items()}
        out["max_tx_gain_db"] = self.max_tx_gain_db
        return out


def synchronize_pps(usrps: Sequence[Usrp], t_s: float = 0.0, *, timeout_s: float = 2.5) -> None:
    """Put several radios sharing one PPS on one timebase: device time ``t_s`` at one edge.

    Arms ``set_time_next_pps(t_s)`` on every radio (in quick succession), waits until each has
    passed its armed edge, then checks that all latched the *same* edge: their last-PPS times
    must agree, otherwise an edge fell between two arms and InstrumentError asks for a retry.
    """
    if not usrps:
        raise ValueError("synchronize_pps needs at least one Usrp")
    for u in usrps:
        u.set_time_next_pps(t_s)
    for u in usrps:
        u.wait_for_pps(t_s, timeout_s)
    lasts = [u._call("get_time_last_pps", 0).get_real_secs() for u in usrps]
    if max(lasts) - min(lasts) > 1e-6:
        raise InstrumentError(
            f"radios latched different PPS edges (last PPS at {lasts}); arm them again",
            instrument=", ".join(u.name for u in usrps),
            command=f"set_time_next_pps({t_s})",
        )


def _fmt(value: Any) -> str:
    """Short text of a UHD call argument or reply, for the debug log."""
    if hasattr(value, "get_real_secs"):
        return f"TimeSpec({value.get_real_secs():.9f})"
    if hasattr(value, "target_freq"):
        return f"TuneRequest({value.target_freq:.6f})"
    if isinstance(value, float):
        return f"{value:.9g}"
    return repr(value) if isinstance(value, str | int) else type(value).__name__
