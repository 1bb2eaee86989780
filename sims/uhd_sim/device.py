"""One simulated USRP (X310 class, UBX-160 front end, mmWave LO module) attached to a world.

:class:`SimulatedUsrpDevice` is the *hardware*: it outlives the ``MultiUSRP`` sessions that
open it, like a radio on the bench. ``sims.uhd_sim.usrp`` is the API the driver talks to;
this module is what happens behind it.

Signal chain modelled
---------------------
*RF centre.* The USRP tunes an IF (2.8 GHz in the SLAM system, sec. III-A of the angle-SLAM
paper); the mmWave LO module shifts it by a fixed ``rf_offset_hz`` (25.2 GHz: 2.8 -> 28 GHz).
The simulated device hands the world ``rf = if + rf_offset_hz``, so a wrong tune shows up in
the received I/Q as a frequency offset, or as nothing once the offset exceeds fs/2.

*TX level.* A full-scale complex sample (|x| = 1) leaves the antenna port at
``tx_max_output_dbm + tx_gain_db - tx_gain_max_db`` dBm (the DAC's full scale through a
variable-gain chain whose maximum gain gives ``tx_max_output_dbm``), so sample power
|x|**2 maps to mW as ``|x|**2 * 10**(P_fs / 10)``.

*RX level.* The ADC full scale corresponds to an input of ``rx_full_scale_dbm - rx_gain_db``
dBm at the antenna port: every dB of RX gain lowers the input that fills the ADC by one dB.
Thermal noise (kT fs F) comes from the world with the node's noise figure.

*Converters.* Over the wire the samples are sc16: I and Q are clipped to [-1, 1] and rounded
to 1/32767 (UHD's sc16 <-> fc32 scale), on TX before the DAC and on RX after the ADC.

*Sample rate.* The DDC/DUC resample the master clock by an integer factor, so the rate
actually set is ``master_clock_rate_hz / round(master_clock_rate_hz / requested)``. The
default master clock (245.76 MHz) is a simulator choice that makes the SLAM system's
122.88 MS/s exact; an X310 runs at 184.32 or 200 MHz, where 122.88 MS/s is not an integer
decimation (the driver reads the rate back and refuses a coerced one).

Time
----
Device time is world time plus an offset. Opening the device (``MultiUSRP(args)``) sets its
time to 0, as UHD's initialisation does. PPS edges are at the world's whole seconds (the
shared White-Rabbit PPS of the lab): ``set_time_next_pps(t)`` makes the device read ``t`` at
the next edge. The world clock may be virtual (it moves only when devices advance it); a host
"waits" by advancing it: a receive that needs samples up to t moves the clock to t, a host
polling ``get_time_last_pps`` for an armed time-set is taken to wait for that edge. Sample
times are on the world's grid of the sampling rate (``World.receive`` rounds start times to
it); metadata time stamps report that grid exactly.

GPIO and beams
--------------
The front-panel bank ``FP0`` has 12 pins with UHD's attribute registers: ``DDR`` (1 =
output), ``CTRL`` (1 = driven by the ATR engine, 0 = manual), ``OUT`` (manual level),
``ATR_0X``/``ATR_RX``/``ATR_TX``/``ATR_XX``. A pin's level is ``OUT`` on a manual output,
``ATR_0X`` on an ATR output (the ATR's RX/TX states are not modelled) and low on an input.
Writes are queued in order like the radio's timed command FIFO: a write at command time t
executes at ``max(t, previous write's execution, now)`` (a write with a past command time is
*late* and executes as soon as it reaches the device; :attr:`late_gpio_commands` counts them).
The phased array's control lines hang on pins given by :class:`GpioPinMap`: with a latch pin,
the array takes the beam word present on its beam pins at the *rising edge* of the latch, as a
latched shift-register interface does; without one, the beam follows the beam pins. Each beam
change becomes ``world.set_beam(node, t, beam)`` at the world time the edge happened.

Faults (:meth:`SimulatedUsrpDevice.inject`)
-------------------------------------------
RX, each consumed by the next RX stream command:
``overflow`` (two packets dropped inside the device: ERROR_CODE_OVERFLOW, the samples
missing from the stream, the next packet's time stamp jumped), ``dropped`` (one packet lost
in transport: ERROR_CODE_OVERFLOW with ``out_of_sequence``), ``late`` (the command reaches
the device after its time: ERROR_CODE_LATE_COMMAND, no samples), ``timeout`` (a stall in
transport: the first recv of the burst returns 0 with ERROR_CODE_TIMEOUT after waiting its
timeout, and the burst's samples stay queued for later recv calls -- a driver must drain them
before the next capture), ``broken_chain``, ``alignment`` (the burst ends with that error).
TX, each consumed by the next TX burst: ``underflow`` (the DAC starves for one packet in the
middle of the burst: an ``underflow`` async event, zeros on air), ``tx_late`` (the burst
arrives after its time: a ``time_error`` event, nothing transmitted).
Clocking, per read of the ``ref_locked`` sensor: ``ref_unlocked``.
"""

from __future__ import annotations

import math
import threading
import time
import zlib
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sims.faults import check_fault
from sims.uhd_sim.types import (
    RXMetadata,
    RXMetadataErrorCode,
    StreamCMD,
    StreamMode,
    TimeSpec,
    TXAsyncMetadata,
    TXMetadata,
    TXMetadataEventCode,
)
from sims.world import World

__all__ = [
    "ALL_CHANS",
    "ALL_MBOARDS",
    "FAULTS",
    "GPIO_ATTRS",
    "GpioPinMap",
    "SimulatedUsrpDevice",
]

ALL_MBOARDS = 2**64 - 1  # uhd::usrp::multi_usrp::ALL_MBOARDS
ALL_CHANS = 2**64 - 1  # uhd::usrp::multi_usrp::ALL_CHANS
SC16_FULL_SCALE = 32767.0  # UHD's sc16 <-> fc32 conversion scale
X310_SAMPLES_PER_PACKET = 1996  # sc16 samples in one 8000-byte CHDR packet over 10 GbE
FP0_PIN_COUNT = 12  # X3x0 front-panel GPIO pins Data[0..11]
GPIO_ATTRS = ("CTRL", "DDR", "OUT", "ATR_0X", "ATR_RX", "ATR_TX", "ATR_XX")
GPIO_READ_ONLY_ATTRS = ("READBACK",)
CLOCK_SOURCES = ("internal", "external")
TIME_SOURCES = ("internal", "external")
PPS_PERIOD_S = 1.0
BEAM_SWITCH_GUARD_S = 1e-12

RX_FAULTS = ("overflow", "dropped", "late", "timeout", "broken_chain", "alignment")
TX_FAULTS = ("underflow", "tx_late")
FAULTS = (*RX_FAULTS, *TX_FAULTS, "ref_unlocked")
OVERFLOW_PACKETS_LOST = 2
DROPPED_PACKETS_LOST = 1

_RX_FAULT_CODES = {
    "late": RXMetadataErrorCode.late,
    "broken_chain": RXMetadataErrorCode.broken_chain,
    "alignment": RXMetadataErrorCode.alignment,
}


def uhd_error(kind: str, message: str) -> RuntimeError:
    """An exception as UHD's pybind11 layer raises it: RuntimeError("KindError: message")."""
    return RuntimeError(f"{kind}: {message}")


@dataclass(frozen=True)
class GpioPinMap:
    """Which FP0 pins carry the phased array's beam bits, TX/RX select and latch strobe.

    ``beam_pins[i]`` carries bit ``i`` of the beam index (LSB first). ``latch_pin`` is the
    strobe on whose rising edge the array takes the beam word; ``None`` for an array whose beam
    follows its beam pins directly. ``tx_rx_pin`` is the array's TX/RX select; it is reserved
    (kept distinct) but not modelled, since the world's array serves TX and RX alike. The
    defaults are those of the campaign config (``acquisition.config.GpioPinMap``).
    """

    beam_pins: tuple[int, ...] = (0, 1, 2)
    latch_pin: int | None = 4
    tx_rx_pin: int | None = 3

    @classmethod
    def coerce(cls, pin_map: object) -> GpioPinMap:
        """A pin map from this class or anything with ``beam_bits``, ``latch`` (and ``tx_rx``)
        attributes, such as the campaign config's ``GpioPinMap``."""
        if isinstance(pin_map, cls):
            return pin_map
        try:
            return cls(
                tuple(pin_map.beam_bits),  # type: ignore[attr-defined]
                pin_map.latch,  # type: ignore[attr-defined]
                getattr(pin_map, "tx_rx", None),
            )
        except AttributeError:
            raise TypeError(
                f"pin_map must be a GpioPinMap or have beam_bits and latch, got {pin_map!r}"
            ) from None

    def __post_init__(self) -> None:
        pins = [
            *self.beam_pins,
            *(p for p in (self.latch_pin, self.tx_rx_pin) if p is not None),
        ]
        if not self.beam_pins:
            raise ValueError("GpioPinMap needs at least one beam pin")
        for p in pins:
            if isinstance(p, bool) or not isinstance(p, int) or not 0 <= p < FP0_PIN_COUNT:
                raise ValueError(f"GPIO pin {p!r} is not one of FP0's pins 0..{FP0_PIN_COUNT - 1}")
        if len(set(pins)) != len(pins):
            raise ValueError(f"GPIO pins must be distinct, got {pins}")

    def beam(self, levels: int) -> int:
        """The beam index encoded on the beam pins by pin levels ``levels``."""
        return sum(((levels >> pin) & 1) << i for i, pin in enumerate(self.beam_pins))

    def latched(self, before: int, after: int) -> bool:
        """True when the latch pin rises between pin levels ``before`` and ``after``."""
        if self.latch_pin is None:
            return False
        bit = 1 << self.latch_pin
        return not (before & bit) and bool(after & bit)


@dataclass
class _RxBurst:
    """One RX stream command as the device executes it."""

    first_index: int  # world sample index (on the rate's grid) of the burst's first sample
    n_samples: float  # samples in the burst (inf for continuous streaming)
    end_of_burst: bool  # num_done (True) or num_more / continuous (False)
    error: RXMetadataErrorCode = RXMetadataErrorCode.none  # the burst fails as a whole
    gap_at: int = -1  # burst offset of the first sample lost to an overflow (-1: none)
    gap_len: int = 0
    gap_out_of_sequence: bool = False
    gap_reported: bool = False
    stall: bool = False  # the next recv gets nothing in time (the samples stay queued)
    delivered: int = 0  # burst offset of the next sample to hand out


@dataclass
class _TxBurst:
    next_index: int  # world sample index of the next sample to go on air
    start_index: int
    late: bool = False
    underflow: bool = False  # starve once, in the middle of the next send
    closed: bool = False


@dataclass(order=True)
class _AsyncEvent:
    world_time_s: float
    code: TXMetadataEventCode = field(compare=False)
    device_time_s: float = field(compare=False)


class SimulatedUsrpDevice:
    """A simulated X310-class USRP on one world node (see the module docstring)."""

    def __init__(
        self,
        key: str,
        *,
        world: World,
        node: str,
        rf_offset_hz: float = 25.2e9,
        pin_map: GpioPinMap | Any = None,
        faults: Mapping[str, int] | None = None,
        serial: str | None = None,
        master_clock_rate_hz: float = 245.76e6,
        tx_max_output_dbm: float = 10.0,
        rx_full_scale_dbm: float = -5.0,
        gain_range_db: tuple[float, float, float] = (0.0, 31.5, 0.5),
        if_range_hz: tuple[float, float] = (10e6, 6e9),
        external_reference: bool = True,
        samples_per_packet: int = X310_SAMPLES_PER_PACKET,
    ) -> None:
        world.node(node)  # raises KeyError naming the known nodes
        for name, value in (
            ("rf_offset_hz", rf_offset_hz),
            ("master_clock_rate_hz", master_clock_rate_hz),
            ("tx_max_output_dbm", tx_max_output_dbm),
            ("rx_full_scale_dbm", rx_full_scale_dbm),
        ):
            if not math.isfinite(float(value)):
                raise ValueError(f"{name} must be finite, got {value!r}")
        if master_clock_rate_hz <= 0:
            raise ValueError(f"master_clock_rate_hz must be positive, got {master_clock_rate_hz}")
        if samples_per_packet < 1:
            raise ValueError(f"samples_per_packet must be >= 1, got {samples_per_packet}")
        self.key = key
        self.world = world
        self.node = node
        self.rf_offset_hz = float(rf_offset_hz)
        self.pin_map = None if pin_map is None else GpioPinMap.coerce(pin_map)
        self.serial = serial or f"SIM{zlib.crc32(key.encode()) & 0xFFFFFF:06X}"
        self.master_clock_rate_hz = float(master_clock_rate_hz)
        self.tx_max_output_dbm = float(tx_max_output_dbm)
        self.rx_full_scale_dbm = float(rx_full_scale_dbm)
        self.gain_range_db = tuple(float(g) for g in gain_range_db)
        self.if_range_hz = tuple(float(f) for f in if_range_hz)
        self.external_reference = bool(external_reference)
        self.samples_per_packet = int(samples_per_packet)
        self._lock = threading.RLock()
        self._faults: dict[str, int] = {}
        for fault, count in (faults or {}).items():
            self.inject(fault, count)
        self.late_gpio_commands = 0
        self.gpio_log: list[tuple[float, str, int, int]] = []  # (device time, attr, value, mask)
        self.power_on()

    # ------------------------------------------------------------------ lifecycle and faults

    def power_on(self) -> None:
        """Initialise as UHD does when a session opens the device: time 0, defaults, GPIO off."""
        with self._lock:
            self.offset_s = -self.world.now_s()  # device time = world time + offset
            self._pps_pending: tuple[float, float] | None = None  # (edge world s, new offset)
            self.clock_source = "internal"
            self.time_source = "internal"
            self.rx_if_hz = self.if_range_hz[0]
            self.tx_if_hz = self.if_range_hz[0]
            self.rx_gain_db = self.gain_range_db[0]
            self.tx_gain_db = self.gain_range_db[0]
            self.rx_rate_hz = self._coerce_rate(1e6)
            self.tx_rate_hz = self._coerce_rate(1e6)
            self.rx_antenna = "RX2"
            self.tx_antenna = "TX/RX"
            self.gpio: dict[str, int] = dict.fromkeys(GPIO_ATTRS, 0)
            self.command_time: TimeSpec | None = None
            self._gpio_busy_until_s = -math.inf  # device time the last queued write executes
            self._rx_bursts: deque[_RxBurst] = deque()
            self._tx_burst: _TxBurst | None = None
            self._async: list[_AsyncEvent] = []

    def inject(self, fault: str, count: int = 1) -> None:
        """Arm ``fault`` (one of :data:`FAULTS`) for its next ``count`` occasions."""
        check_fault(fault, count, FAULTS, "USRP")
        with self._lock:
            self._faults[fault] = self._faults.get(fault, 0) + count

    def pending_faults(self) -> dict[str, int]:
        """Faults armed and not yet triggered."""
        with self._lock:
            return {k: v for k, v in self._faults.items() if v > 0}

    def _take_fault(self, fault: str) -> bool:
        if self._faults.get(fault, 0) > 0:
            self._faults[fault] -= 1
            return True
        return False

    # ------------------------------------------------------------------ derived quantities

    @property
    def rx_rf_hz(self) -> float:
        """RF centre the receive chain is tuned to: IF plus the LO module's offset."""
        return self.rx_if_hz + self.rf_offset_hz

    @property
    def tx_rf_hz(self) -> float:
        return self.tx_if_hz + self.rf_offset_hz

    def tx_full_scale_dbm(self) -> float:
        """Output power of a full-scale (|x| = 1) sample at the present TX gain, in dBm."""
        return self.tx_max_output_dbm + self.tx_gain_db - self.gain_range_db[1]

    def rx_full_scale_input_dbm(self) -> float:
        """Antenna-port input power that fills the ADC (|y| = 1) at the present RX gain."""
        return self.rx_full_scale_dbm - self.rx_gain_db

    def _coerce_rate(self, rate_hz: float) -> float:
        decimation = max(1, round(self.master_clock_rate_hz / float(rate_hz)))
        return self.master_clock_rate_hz / decimation

    def coerce_rate(self, rate_hz: float) -> float:
        """The rate the DDC/DUC can make from the master clock closest to ``rate_hz``."""
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise uhd_error("ValueError", f"sample rate must be positive, got {rate_hz!r}")
        return self._coerce_rate(rate_hz)

    def clip_if(self, freq_hz: float) -> float:
        lo, hi = self.if_range_hz
        return min(max(float(freq_hz), lo), hi)

    def clip_gain(self, gain_db: float) -> float:
        lo, hi, step = self.gain_range_db
        g = min(max(float(gain_db), lo), hi)
        return lo + round((g - lo) / step) * step if step > 0 else g

    # ------------------------------------------------------------------ time

    def _apply_pps(self, world_now_s: float) -> None:
        if self._pps_pending is not None and world_now_s >= self._pps_pending[0]:
            self.offset_s = self._pps_pending[1]
            self._pps_pending = None

    def now_device_s(self) -> float:
        with self._lock:
            w = self.world.now_s()
            self._apply_pps(w)
            return w + self.offset_s

    def world_time_s(self, device_time_s: float) -> float:
        """World time at which this device's clock reads ``device_time_s`` (present timebase)."""
        return device_time_s - self.offset_s

    def set_time_now(self, device_time_s: float) -> None:
        with self._lock:
            self._pps_pending = None
            self.offset_s = device_time_s - self.world.now_s()

    def set_time_next_pps(self, device_time_s: float) -> None:
        with self._lock:
            w = self.world.now_s()
            self._apply_pps(w)
            edge = (math.floor(w / PPS_PERIOD_S) + 1) * PPS_PERIOD_S
            self._pps_pending = (edge, device_time_s - edge)

    def time_last_pps_s(self) -> float:
        """Device time latched at the last PPS edge (waits for an armed edge, see module doc)."""
        with self._lock:
            if self._pps_pending is not None:
                edge = self._pps_pending[0]
                self.wait_for_world(edge, timeout_s=2 * PPS_PERIOD_S)
            w = self.world.now_s()
            self._apply_pps(w)
            last_edge = math.floor(w / PPS_PERIOD_S) * PPS_PERIOD_S
            return last_edge + self.offset_s

    def wait_for_world(self, target_world_s: float, timeout_s: float) -> float:
        """Let the host wait until world time ``target_world_s``, for at most ``timeout_s``.

        A virtual clock is advanced (the waiting *is* the passing of time); a wall clock is
        slept on. Returns the world time reached.
        """
        now = self.world.now_s()
        goal = min(target_world_s, now + max(float(timeout_s), 0.0))
        if getattr(self.world, "clock", "virtual") == "virtual":
            self.world.advance_to(goal)
        elif goal > now:
            time.sleep(goal - now)
        return self.world.now_s()

    def ref_locked(self) -> bool:
        """The ``ref_locked`` sensor: the clock PLL locked to the selected reference."""
        with self._lock:
            if self._take_fault("ref_unlocked"):
                return False
            return self.clock_source == "internal" or self.external_reference

    # ------------------------------------------------------------------ GPIO

    def pin_levels(self) -> int:
        """Levels of the FP0 pins from the attribute registers (see the module docstring)."""
        r = self.gpio
        driven = (r["OUT"] & ~r["CTRL"]) | (r["ATR_0X"] & r["CTRL"])
        return driven & r["DDR"] & ((1 << FP0_PIN_COUNT) - 1)

    def write_gpio(self, attr: str, value: int, mask: int) -> None:
        """Queue one GPIO register write, timed by the command time if one is set."""
        with self._lock:
            now = self.now_device_s()
            when = now if self.command_time is None else self.command_time.get_real_secs()
            if when < now:
                self.late_gpio_commands += 1
            # the command FIFO executes in order, never before its time nor before "now"
            when = max(when, now, self._gpio_busy_until_s)
            when = round(when * self.master_clock_rate_hz) / self.master_clock_rate_hz
            self._gpio_busy_until_s = when
            before = self.pin_levels()
            self.gpio[attr] = (self.gpio[attr] & ~mask) | (value & mask)
            after = self.pin_levels()
            self.gpio_log.append((when, attr, value, mask))
            self._drive_array(when, before, after)

    def _drive_array(self, device_time_s: float, before: int, after: int) -> None:
        pm = self.pin_map
        if pm is None or before == after:
            return
        if pm.latch_pin is not None:
            if not pm.latched(before, after):
                return
        elif pm.beam(before) == pm.beam(after):
            return
        # Handed over BEAM_SWITCH_GUARD_S early so that floating-point rounding of world time
        # (about 1e-16 s * fs ~ 1e-8 samples at t ~ 1 s) never moves a switch commanded exactly
        # at a sample instant onto the next sample; 1 ps is far below the array's 300 ns
        # switching time and below any sample period.
        t_world = self.world_time_s(device_time_s) - BEAM_SWITCH_GUARD_S
        self.world.set_beam(self.node, t_world, pm.beam(after))

    # ------------------------------------------------------------------ RX

    def issue_rx_command(self, cmd: StreamCMD) -> None:
        mode = cmd._mode
        with self._lock:
            now = self.now_device_s()
            if mode == StreamMode.stop_cont:
                # continuous bursts end at the next packet; finite ones run to completion
                self._rx_bursts = deque(b for b in self._rx_bursts if math.isfinite(b.n_samples))
                return
            start = now if cmd.stream_now else cmd.time_spec.get_real_secs()
            fs = self.rx_rate_hz
            first = round(self.world_time_s(start) * fs)
            if mode == StreamMode.start_cont:
                n: float = math.inf
            else:
                n = int(cmd.num_samps)
                if n < 1:
                    raise uhd_error("ValueError", f"stream command for {n} samples")
            burst = _RxBurst(first, n, end_of_burst=mode == StreamMode.num_done)
            if not cmd.stream_now and start < now:
                burst.error = RXMetadataErrorCode.late
            for fault, code in _RX_FAULT_CODES.items():
                if burst.error == RXMetadataErrorCode.none and self._take_fault(fault):
                    burst.error = code
            burst.stall = self._take_fault("timeout")
            for fault, packets, oos in (
                ("overflow", OVERFLOW_PACKETS_LOST, False),
                ("dropped", DROPPED_PACKETS_LOST, True),
            ):
                if burst.gap_at < 0 and self._take_fault(fault):
                    spp = self.samples_per_packet
                    span = n if math.isfinite(n) else 8 * spp
                    burst.gap_at = spp * max(1, int(span // spp) // 2) if span > spp else 0
                    burst.gap_len = int(min(packets * spp, span - burst.gap_at))
                    burst.gap_out_of_sequence = oos
            self._rx_bursts.append(burst)

    def _rx_device_time(self, world_index: int) -> TimeSpec:
        """Device time stamp of world sample ``world_index`` on the RX rate's grid."""
        fs = self.rx_rate_hz
        whole, rem = divmod(world_index, round(fs)) if float(fs).is_integer() else (0, world_index)
        return TimeSpec(int(whole), rem / fs) + self.offset_s

    def _to_full_scale(self, y_sqrt_mw: np.ndarray) -> np.ndarray:
        scale = 1.0 / math.sqrt(10 ** (self.rx_full_scale_input_dbm() / 10))
        return _sc16_in_place(y_sqrt_mw * scale)

    def recv(self, buffer: np.ndarray, md: RXMetadata, timeout_s: float) -> int:
        """Fill ``buffer`` (one channel) from the current burst; see ``RXStreamer.recv``."""
        with self._lock:
            md.reset()
            if not self._rx_bursts:
                self.wait_for_world(math.inf, timeout_s)
                md._error_code = RXMetadataErrorCode.timeout
                return 0
            burst = self._rx_bursts[0]
            fs = self.rx_rate_hz
            if burst.error != RXMetadataErrorCode.none:
                self._rx_bursts.popleft()
                md._error_code = burst.error
                return 0
            if burst.stall:  # a transport stall: this call times out, the burst stays queued
                burst.stall = False
                self.wait_for_world(math.inf, timeout_s)
                md._error_code = RXMetadataErrorCode.timeout
                return 0
            if burst.gap_at >= 0 and not burst.gap_reported and burst.delivered >= burst.gap_at:
                burst.gap_reported = True
                burst.delivered = burst.gap_at + burst.gap_len
                md._error_code = RXMetadataErrorCode.overflow
                md._out_of_sequence = burst.gap_out_of_sequence
                md._has_time_spec = True
                md._time_spec = self._rx_device_time(burst.first_index + burst.gap_at)
                if burst.delivered >= burst.n_samples:
                    self._rx_bursts.popleft()
                return 0
            stop = burst.n_samples
            if burst.gap_at >= 0 and not burst.gap_reported:
                stop = burst.gap_at
            want = int(min(buffer.shape[-1], stop - burst.delivered))
            start_index = burst.first_index + burst.delivered
            # the samples exist once the last of them has been sampled
            reached = self.wait_for_world((start_index + want) / fs, timeout_s)
            available = math.floor(reached * fs + 1e-6) - start_index
            if available < want:  # deliver whole packets that are in, or time out
                spp = self.samples_per_packet
                want = max(0, (available // spp) * spp)
                if want == 0:
                    md._error_code = RXMetadataErrorCode.timeout
                    return 0
            y = self.world.receive(self.node, start_index / fs, want, fs, self.rx_rf_hz)
            buffer.reshape(-1)[:want] = self._to_full_scale(y)
            md._has_time_spec = True
            md._time_spec = self._rx_device_time(start_index)
            md._start_of_burst = burst.delivered == 0
            burst.delivered += want
            if burst.delivered >= burst.n_samples:
                md._end_of_burst = burst.end_of_burst
                self._rx_bursts.popleft()
            return want

    # ------------------------------------------------------------------ TX

    def send(self, samples: np.ndarray, md: TXMetadata) -> int:
        """Put ``samples`` (full scale) on air; see ``TXStreamer.send``."""
        with self._lock:
            now = self.now_device_s()
            fs = self.tx_rate_hz
            burst = self._tx_burst
            if burst is None or burst.closed or md.start_of_burst or md.has_time_spec:
                start = md.time_spec.get_real_secs() if md.has_time_spec else now
                index = round(self.world_time_s(start) * fs)
                burst = _TxBurst(next_index=index, start_index=index)
                if (md.has_time_spec and start < now) or self._take_fault("tx_late"):
                    burst.late = True
                    self._post_async(TXMetadataEventCode.time_error, index / fs)
                burst.underflow = self._take_fault("underflow")
                self._tx_burst = burst
            x = _sc16(samples.reshape(-1))
            if x.size and not burst.late:
                amplitude = math.sqrt(10 ** (self.tx_full_scale_dbm() / 10))
                pieces = [(burst.next_index, x)]
                if burst.underflow and x.size > 1:
                    half = x.size // 2
                    starve = self.samples_per_packet
                    pieces = [
                        (burst.next_index, x[:half]),
                        (burst.next_index + half + starve, x[half:]),
                    ]
                    self._post_async(TXMetadataEventCode.underflow, (burst.next_index + half) / fs)
                    burst.next_index += starve
                    burst.underflow = False
                for index, chunk in pieces:
                    if chunk.size:
                        self.world.transmit(
                            self.node, index / fs, chunk * amplitude, fs, self.tx_rf_hz
                        )
            burst.next_index += x.size
            if md.end_of_burst:
                burst.closed = True
                if not burst.late:
                    self._post_async(TXMetadataEventCode.burst_ack, burst.next_index / fs)
            return int(samples.shape[-1])

    def _post_async(self, code: TXMetadataEventCode, world_time_s: float) -> None:
        device_time = world_time_s + self.offset_s
        self._async.append(_AsyncEvent(world_time_s, code, device_time))
        self._async.sort()

    def recv_async(self, md: TXAsyncMetadata, timeout_s: float) -> bool:
        """Next TX event due within ``timeout_s``; see ``TXStreamer.recv_async_msg``."""
        with self._lock:
            burst = self._tx_burst
            if burst is not None and not burst.closed and burst.next_index > burst.start_index:
                # a burst left open runs dry when its samples end (the host is blocked here and
                # cannot send more): the DAC underflows then, if that is within the timeout
                end_s = burst.next_index / self.tx_rate_hz
                if end_s <= self.world.now_s() + timeout_s:
                    burst.closed = True
                    self._post_async(TXMetadataEventCode.underflow, end_s)
            if not self._async:
                self.wait_for_world(math.inf, timeout_s)
                return False
            event = self._async[0]
            reached = self.wait_for_world(event.world_time_s, timeout_s)
            if reached < event.world_time_s:
                return False
            self._async.pop(0)
            md._event_code = event.code
            md._has_time_spec = True
            md._time_spec = TimeSpec(event.device_time_s)
            md._channel = 0
            return True

    # ------------------------------------------------------------------ state for tests

    def state(self) -> dict[str, Any]:
        """A snapshot of the settings as the hardware holds them."""
        with self._lock:
            return {
                "clock_source": self.clock_source,
                "time_source": self.time_source,
                "rx_if_hz": self.rx_if_hz,
                "tx_if_hz": self.tx_if_hz,
                "rx_rf_hz": self.rx_rf_hz,
                "tx_rf_hz": self.tx_rf_hz,
                "rx_gain_db": self.rx_gain_db,
                "tx_gain_db": self.tx_gain_db,
                "rx_rate_hz": self.rx_rate_hz,
                "tx_rate_hz": self.tx_rate_hz,
                "gpio": dict(self.gpio),
                "late_gpio_commands": self.late_gpio_commands,
            }


def _sc16(x: np.ndarray) -> np.ndarray:
    """Clip I and Q to full scale and round them to the sc16 grid (complex128 out; complex64
    for single-precision input)."""
    x = np.asarray(x)
    single = x.dtype in (np.float32, np.complex64)
    return _sc16_in_place(np.array(x, dtype=np.complex64 if single else np.complex128))


def _sc16_in_place(y: np.ndarray) -> np.ndarray:
    """:func:`_sc16` of a complex array, overwriting it: one pass per step over its I and Q
    instead of a temporary each (the same values: the final scaling multiplies by 1 / full
    scale, as the complex division by it did)."""
    v = y.view(y.real.dtype)
    v *= SC16_FULL_SCALE
    np.rint(v, out=v)
    np.clip(v, -SC16_FULL_SCALE, SC16_FULL_SCALE, out=v)
    v *= v.dtype.type(1.0) / v.dtype.type(SC16_FULL_SCALE)
    return y


def parse_device_args(args: str) -> dict[str, str]:
    """``"type=x300,addr=192.168.40.2"`` -> ``{"type": "x300", "addr": "192.168.40.2"}``."""
    out: dict[str, str] = {}
    for part in str(args).split(","):
        part = part.strip()
        if not part:
            continue
        key, sep, value = part.partition("=")
        out[key.strip()] = value.strip() if sep else ""
    return out


def matches(key: str, args: str) -> bool:
    """Does a device registered under ``key`` answer to device args ``args``?

    ``key`` is either device args (``"addr=192.168.40.2"``: every pair must appear in
    ``args``) or a bare name/serial (matches ``args`` itself or its ``serial``, ``addr`` or
    ``name`` value).
    """
    given = parse_device_args(args)
    if "=" in key:
        wanted = parse_device_args(key)
        return all(given.get(k) == v for k, v in wanted.items())
    return key == args.strip() or key in (given.get("serial"), given.get("addr"), given.get("name"))


def describe(devices: Sequence[SimulatedUsrpDevice]) -> str:
    return ", ".join(repr(d.key) for d in devices) or "(none registered)"
