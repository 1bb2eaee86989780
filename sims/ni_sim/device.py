"""The simulated PXIe-5840 VST behind the simulated nirfsa/nirfsg sessions, and its registry.

One :class:`SimulatedVst` stands for one VST in the monostatic set-up
(``papers/mmwave-mobile-sensing-and-mapping.txt`` V-D): the RFSG output at the IF goes
through an external mixer driven by an MXG LO up to 28 GHz and on to the TX horn; the RX
horn's signal is mixed down by the second MXG to the IF and captured by the RFSA. Sessions
find their device by resource name (:func:`register_vst`), so the driver runs unchanged.

Physics and conventions
-----------------------
* **Generator scaling.** With ``power_level_type = PEAK`` a waveform sample of magnitude 1 is
  ``power_level`` dBm of envelope power at RF OUT; with ``AVERAGE`` the waveform is scaled so
  that its mean power is ``power_level`` dBm (NI-RFSG ``power_level_type``). The result is in
  sqrt(mW) at the VST port; ``tx_gain_db`` (mixer conversion gain plus PA) takes it to the
  TX antenna port.
* **Mixers.** An ideal mixer with LO f_LO turns an IF signal x at f_IF into two sidebands,
  x at f_LO + f_IF and conj(x) at |f_LO - f_IF| (the lower sideband is spectrally inverted
  when f_LO > f_IF): Re{x e^{jω_IF t}} cos(ω_LO t) = ½Re{x e^{j(ω_LO+ω_IF)t}} +
  ½Re{x* e^{j(ω_LO-ω_IF)t}}. The ½ and the real mixer's loss are part of the chain gains.
  Only sidebands inside ``rf_band_hz`` reach the antenna (default 26.5-40 GHz, the WR-28
  waveguide band of the PE9851A-20 horns, which rejects the 21 GHz image of a 24.5 GHz LO).
  Receiving, each in-band sideband folds onto the IF the same way (conjugated for the lower
  one), with its own thermal noise. An LO whose RF is off converts nothing: no transmission
  reaches the world, and the RFSA sees only its own noise, kT·fs·F with
  ``rfsa_noise_figure_db``. Without an LO callable the VST connects straight to the antenna.
* **Analyzer scaling.** The RFSA returns I/Q in volts, with the peak-voltage convention of
  vector signal analyzers: a sample x into 50 Ω carries |x|²/(2·50 Ω) watts, so
  x = y·sqrt(2·50/1000) for y in sqrt(mW). A CW at the reference level is full scale; the
  envelope is clipped there and I and Q are quantised to ``adc_bits`` (14 on the 5840) of
  that full scale. ``WaveformInfo.gain`` is the volts per count of the int16 data format.
* **Time.** The world clock (``sims.world``) is the VST's clock. The RFSG loop starts at the
  world time of ``initiate()`` and repeats until ``abort()``; an RFSA record without a start
  trigger starts at the world time of ``initiate()`` (so at an arbitrary sample of the loop),
  and the fetch advances a virtual clock to its end. The LO state is read when generation
  starts or changes and again when each record starts, so a retuned LO or an LO switched off
  shows up from the next record on.
* **Marker events and triggers.** A waveform marker (NI-RFSG marker locations, in samples of
  the waveform) exported to a terminal (``exported_marker_event_output_terminal``, e.g.
  ``"PXI_Trig0"``) puts a rising edge on that terminal each time the running generation
  outputs that sample, on every loop (NI-RFSG: "if the waveform loops multiple times, the
  marker generates each time the waveform loops"), from ``initiate()`` until ``abort()``
  (:class:`MarkerEvents`). An RFSA record armed with a digital-edge start trigger on that
  terminal starts at the first edge at or after its ``initiate()`` (an edge at the very
  instant of arming counts: the virtual clock has no arming latency) and the fetch waits for
  it, advancing the virtual clock. The PXIe-5840's generator and analyzer run from one
  module timebase, so the edge falls exactly on a sample of both; the simulator models the
  marker and trigger paths with zero latency (the real, fixed latency is calibrated out by
  NI's default marker alignment and ``events_delay``, or measured with a loopback). Nothing
  drives a terminal without a running, exporting generation: a record waiting on it never
  starts and the fetch times out. Terminals are this VST's own (one VST per simulated
  chassis): ``"PXI_Trig0"`` and ``"/PXI1Slot2/PXI_Trig0"`` name the same line, any case.

Faults (:meth:`SimulatedVst.inject`): ``timeout`` (the next fetch raises the fetch-timeout
DriverError), ``overflow`` (the next fetch raises the acquisition-overflow DriverError),
``dropped`` (the next fetch returns only half the samples, ``actual_samples`` < requested),
``disconnect`` (the next ``count`` session calls of either session raise "device not
present"). Each fires on the next ``count`` eligible calls.
"""

from __future__ import annotations

import math
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from instruments.checks import finite
from sims.faults import check_fault
from sims.ni_sim import _errors

LoSource = Callable[[], tuple[float, bool]]

FAULTS = ("timeout", "overflow", "dropped", "disconnect")
BOLTZMANN_J_K = 1.380649e-23
NOISE_TEMPERATURE_K = 290.0
LOAD_OHM = 50.0
#: sqrt(mW) -> volts peak into 50 ohm: P_W = |v|^2 / (2 R)  =>  v = y sqrt(2 R / 1000).
VOLTS_PER_SQRT_MW = math.sqrt(2.0 * LOAD_OHM / 1000.0)
WR28_BAND_HZ = (26.5e9, 40.0e9)

#: PXIe-5840 ranges as modelled (from NI's specifications; the simulator enforces these).
FREQUENCY_RANGE_HZ = (9e3, 6e9)
MAX_IQ_RATE_HZ = 1.25e9
GENERATOR_POWER_RANGE_DBM = (-120.0, 20.0)
REFERENCE_LEVEL_RANGE_DBM = (-130.0, 30.0)


@dataclass(frozen=True)
class TxLoop:
    """What the RFSG is generating: one waveform period at the VST's RF OUT port."""

    samples: np.ndarray  # complex128, sqrt(mW) at RF OUT
    sample_rate_hz: float
    if_hz: float
    t0_s: float  # world time of the loop's sample 0


#: A stopped marker train is forgotten this long (world time) after its generation ended.
MARKER_RETENTION_S = 1.0
#: An edge within this fraction of a sample after the arming instant counts as "at" it.
_EDGE_TIME_TOLERANCE_SAMPLES = 1e-6


@dataclass
class MarkerEvents:
    """The marker edges one generation drives onto one trigger terminal.

    Loop k of the waveform (``period_samples`` long at ``sample_rate_hz``) starts at world
    sample index ``first_index + k · period_samples``; each marker location ``o`` gives a
    rising edge at ``first_index + o + k · period_samples``, for every k >= 0 while the
    generation runs (no edge at or after ``stop_index``, set by ``abort()``).
    """

    terminal: str  # normalised (normalise_terminal)
    first_index: int
    offsets: tuple[int, ...]
    period_samples: int
    sample_rate_hz: float
    stop_index: int | None = None

    def next_edge_index(self, index: int) -> int | None:
        """The first edge at sample index >= ``index``, or None if there is none."""
        best = None
        for offset in self.offsets:
            base = self.first_index + offset
            k = max(0, -((base - index) // self.period_samples))  # ceil((index - base) / P)
            edge = base + k * self.period_samples
            if self.stop_index is not None and edge >= self.stop_index:
                continue
            best = edge if best is None else min(best, edge)
        return best


def dbm_to_sqrt_mw(power_dbm: float) -> float:
    """Amplitude in sqrt(mW) of a signal of ``power_dbm``."""
    return 10.0 ** (power_dbm / 20.0)


class SimulatedVst:
    """One simulated VST: its world wiring, LOs, chain gains, faults and open sessions."""

    def __init__(
        self,
        resource: str,
        *,
        world: Any,
        tx_node: str,
        rx_node: str,
        tx_lo: LoSource | None = None,
        rx_lo: LoSource | None = None,
        tx_gain_db: float = 0.0,
        rx_gain_db: float = 0.0,
        rf_band_hz: tuple[float, float] | None = WR28_BAND_HZ,
        rfsa_noise_figure_db: float = 15.0,
        adc_bits: int = 14,
        model: str = "NI PXIe-5840",
        serial_number: str = "SIM05840",
    ):
        for node in (tx_node, rx_node):
            world.node(node)  # raises KeyError naming the known nodes
        for label, lo in (("tx_lo", tx_lo), ("rx_lo", rx_lo)):
            if lo is not None and not callable(lo):
                raise TypeError(f"{label} must be a callable returning (frequency_hz, rf_on)")
        tx_gain_db = finite("tx_gain_db", tx_gain_db, "dB")
        rx_gain_db = finite("rx_gain_db", rx_gain_db, "dB")
        rfsa_noise_figure_db = finite("rfsa_noise_figure_db", rfsa_noise_figure_db, "dB")
        if rf_band_hz is not None and not (0 < rf_band_hz[0] < rf_band_hz[1]):
            raise ValueError(
                f"rf_band_hz must be (low_hz, high_hz) with 0 < low < high, got {rf_band_hz!r}"
            )
        if not (isinstance(adc_bits, int) and 2 <= adc_bits <= 24):
            raise ValueError(f"adc_bits must be an integer in 2..24, got {adc_bits!r}")
        self.resource = resource
        self.world = world
        self.tx_node = tx_node
        self.rx_node = rx_node
        self.tx_lo = tx_lo
        self.rx_lo = rx_lo
        self.tx_gain_db = tx_gain_db
        self.rx_gain_db = rx_gain_db
        self.rf_band_hz = rf_band_hz
        self.rfsa_noise_figure_db = rfsa_noise_figure_db
        self.adc_bits = adc_bits
        self.model = model
        self.serial_number = serial_number
        self._lock = threading.RLock()
        self._faults: dict[str, int] = {}
        self._sessions: dict[str, Any] = {}
        self._loop: TxLoop | None = None
        self._emission_key: tuple | None = None  # (loop id, LO state) now in the world
        self.transmissions: list[Any] = []  # every world Transmission this VST started
        self.marker_events: list[MarkerEvents] = []  # edge trains of recent generations

    # ------------------------------------------------------------------ sessions
    def attach(self, kind: str, session: Any, error_factory: Callable[[int, str], Exception]):
        """Reserve the device's ``kind`` ("rfsa"/"rfsg") for a new session."""
        with self._lock:
            if kind in self._sessions:
                raise error_factory(
                    _errors.INVALID_STATE,
                    f"The device {self.resource!r} is reserved by another {kind.upper()} "
                    "session; close it first.",
                )
            self._sessions[kind] = session

    def detach(self, kind: str, session: Any) -> None:
        with self._lock:
            if self._sessions.get(kind) is session:
                del self._sessions[kind]

    def session(self, kind: str) -> Any:
        """The open ``"rfsa"`` or ``"rfsg"`` session (for tests to read its state), or None."""
        with self._lock:
            return self._sessions.get(kind)

    # ------------------------------------------------------------------ faults
    def inject(self, fault: str, count: int = 1) -> None:
        """Make the next ``count`` eligible calls fail with ``fault`` (see module docstring)."""
        check_fault(fault, count, FAULTS)
        with self._lock:
            self._faults[fault] = self._faults.get(fault, 0) + count

    @property
    def pending_faults(self) -> dict[str, int]:
        with self._lock:
            return {k: v for k, v in self._faults.items() if v > 0}

    def take_fault(self, *names: str) -> str | None:
        """Consume one pending fault among ``names`` (in that order of priority)."""
        with self._lock:
            for name in names:
                if self._faults.get(name, 0) > 0:
                    self._faults[name] -= 1
                    return name
        return None

    # ------------------------------------------------------------------ LOs and mixers
    @staticmethod
    def _lo_state(lo: LoSource | None) -> tuple[float, bool] | None:
        if lo is None:
            return None
        state = lo()
        try:
            frequency_hz, rf_on = state
            frequency_hz = float(frequency_hz)
        except (TypeError, ValueError):
            raise TypeError(
                f"an LO callable must return (frequency_hz, rf_on), got {state!r}"
            ) from None
        return frequency_hz, bool(rf_on)

    def _sidebands(self, if_hz: float, lo_state: tuple[float, bool] | None) -> list[tuple]:
        """(rf_hz, inverted) of every mixer product inside the RF band."""
        if lo_state is None:
            products = [(if_hz, False)]
        else:
            f_lo, rf_on = lo_state
            if not rf_on:
                return []
            products = [(f_lo + if_hz, False)]
            if f_lo != if_hz:
                products.append((abs(f_lo - if_hz), f_lo > if_hz))
        if self.rf_band_hz is None:
            return products
        low, high = self.rf_band_hz
        return [(f, inv) for f, inv in products if low <= f <= high]

    # ------------------------------------------------------------------ generation
    @property
    def rf_output_on(self) -> bool:
        """True while the RFSG drives RF OUT (generation initiated and output enabled)."""
        with self._lock:
            return self._loop is not None

    @property
    def radiating(self) -> bool:
        """True while a transmission of this VST is on in the world (RF OUT live, LO on)."""
        with self._lock:
            return self._emission_key is not None and self._emission_key[1] is not None

    def set_tx_loop(self, loop: TxLoop | None, t_s: float) -> None:
        """The RFSG's output from world time ``t_s`` on (None: RF OUT off)."""
        with self._lock:
            self._loop = loop
            self._emit(t_s)

    def refresh(self, t_s: float) -> None:
        """Re-read the TX LO and re-issue the transmission if it changed (at ``t_s``)."""
        with self._lock:
            self._emit(t_s)

    def _emit(self, t_s: float) -> None:
        loop = self._loop
        bands = None
        if loop is not None:
            bands = tuple(self._sidebands(loop.if_hz, self._lo_state(self.tx_lo))) or None
        key = None if loop is None else (id(loop), bands)
        if key == self._emission_key:
            return
        if self._emission_key is not None and self._emission_key[1] is not None:
            self.world.stop_transmissions(self.tx_node, t_s)
        self._emission_key = key
        if loop is None or bands is None:
            return
        fs = loop.sample_rate_hz
        n = len(loop.samples)
        phase = (round(t_s * fs) - round(loop.t0_s * fs)) % n  # keep the loop's sample phase
        samples = np.roll(loop.samples, -phase) * dbm_to_sqrt_mw(self.tx_gain_db)
        for rf_hz, inverted in bands:
            self.transmissions.append(
                self.world.transmit(
                    self.tx_node,
                    t_s,
                    np.conj(samples) if inverted else samples,
                    fs,
                    rf_hz,
                    periodic=True,
                )
            )

    # ------------------------------------------------------------------ markers, triggers
    def normalise_terminal(self, terminal: str) -> str:
        """A terminal name in one canonical form: this VST's "/<resource>/" prefix removed,
        lower case ("/PXI1Slot2/PXI_Trig0" and "pxi_trig0" are the same line)."""
        name = terminal.strip()
        prefix = f"/{self.resource}/"
        if name.lower().startswith(prefix.lower()):
            name = name[len(prefix) :]
        return name.lower()

    def start_marker_events(
        self,
        offsets_by_terminal: Mapping[str, Iterable[int]],
        t0_s: float,
        period_samples: int,
        sample_rate_hz: float,
    ) -> None:
        """A generation started at world time ``t0_s``: drive its markers' edges (one train per
        terminal, edges at those sample offsets of every loop) until :meth:`stop_marker_events`."""
        first_index = round(t0_s * sample_rate_hz)
        with self._lock:
            horizon_s = t0_s - MARKER_RETENTION_S
            self.marker_events = [
                m
                for m in self.marker_events
                if m.stop_index is None or m.stop_index / m.sample_rate_hz >= horizon_s
            ]
            for terminal, offsets in offsets_by_terminal.items():
                self.marker_events.append(
                    MarkerEvents(
                        self.normalise_terminal(terminal),
                        first_index,
                        tuple(sorted(set(int(o) for o in offsets))),
                        int(period_samples),
                        float(sample_rate_hz),
                    )
                )

    def stop_marker_events(self, t_s: float) -> None:
        """The generation stopped at world time ``t_s``: no more marker edges from it."""
        with self._lock:
            for m in self.marker_events:
                if m.stop_index is None:
                    m.stop_index = round(t_s * m.sample_rate_hz)

    def next_marker_edge_s(self, terminal: str, t_s: float) -> float | None:
        """World time of the first marker edge on ``terminal`` at or after ``t_s``; None when
        nothing drives that terminal then (no exporting generation running)."""
        key = self.normalise_terminal(terminal)
        best: float | None = None
        with self._lock:
            for m in self.marker_events:
                if m.terminal != key:
                    continue
                index = math.ceil(t_s * m.sample_rate_hz - _EDGE_TIME_TOLERANCE_SAMPLES)
                edge = m.next_edge_index(index)
                if edge is not None:
                    edge_s = edge / m.sample_rate_hz
                    best = edge_s if best is None else min(best, edge_s)
        return best

    # ------------------------------------------------------------------ acquisition
    def full_scale_volts(self, reference_level_dbm: float) -> float:
        """Peak envelope amplitude (V) of a CW at the reference level: the ADC full scale."""
        return VOLTS_PER_SQRT_MW * dbm_to_sqrt_mw(reference_level_dbm)

    def int16_gain_volts(self, reference_level_dbm: float) -> float:
        """Volts per count of the int16 I/Q format (full scale = 32767 counts)."""
        return self.full_scale_volts(reference_level_dbm) / 32767.0

    def capture_volts(
        self, t0_s: float, n: int, fs: float, if_hz: float, reference_level_dbm: float
    ) -> np.ndarray:
        """The RFSA's I/Q record (complex64, volts) of ``n`` samples from world time t0_s.

        In complex64 from the antenna port on (``World.receive(dtype="complex64")``): the ADC
        keeps ``adc_bits`` (14) of float32's 24, so float32 rounding (a relative 6e-8, under
        a thousandth of an LSB at full scale) moves a quantised value only when it lies that
        close to a rounding boundary.
        """
        with self._lock:
            self._emit(t0_s)
            rx_state = self._lo_state(self.rx_lo)
        bands = self._sidebands(if_hz, rx_state)
        n0 = round(t0_s * fs)
        y: np.ndarray | None = None  # the first band's record is used as the sum, in place
        for k, (rf_hz, inverted) in enumerate(bands):
            part = self.world.receive(
                self.rx_node, t0_s, n, fs, rf_hz, noise=(k == 0), dtype="complex64"
            )
            if k > 0:  # the image band's own, independent thermal noise
                part += self._noise(self.world.noise_power_mw(self.rx_node, fs), n0, n, k)
            if inverted:
                np.conjugate(part, out=part)
            if y is None:
                y = part
            else:
                y += part
        volts_per_unit = VOLTS_PER_SQRT_MW
        if y is None:  # no conversion: only the analyzer's own noise
            f = 10.0 ** (self.rfsa_noise_figure_db / 10.0)
            noise = self._noise(BOLTZMANN_J_K * NOISE_TEMPERATURE_K * fs * f * 1e3, n0, n, 99)
            y = noise.astype(np.complex64)
        else:
            volts_per_unit *= dbm_to_sqrt_mw(self.rx_gain_db)
        return self._digitize(y, reference_level_dbm, volts_per_unit)

    def _noise(self, power_mw: float, n0: int, n: int, stream: int) -> np.ndarray:
        key = [
            self.world.seed,
            zlib.crc32(self.resource.encode()),
            n0 & 0xFFFFFFFF,
            (n0 >> 32) & 0xFFFF,
            n,
            stream,
        ]
        rng = np.random.default_rng(key)
        sigma = math.sqrt(power_mw / 2.0)
        return sigma * (rng.standard_normal(n) + 1j * rng.standard_normal(n))

    def _digitize(
        self, record: np.ndarray, reference_level_dbm: float, volts_per_unit: float = 1.0
    ) -> np.ndarray:
        """The record (complex, in units of ``volts_per_unit`` volts) in volts, its envelope
        clipped at full scale and I and Q quantised to ``adc_bits``, in place on ``record``
        (which it returns): scaled to LSBs in one pass, rounded, scaled back to volts."""
        full_scale = self.full_scale_volts(reference_level_dbm)
        lsb = full_scale / 2.0 ** (self.adc_bits - 1)
        components = record.view(record.real.dtype)  # I and Q interleaved
        components *= volts_per_unit / lsb
        full_scale_lsb = 2.0 ** (self.adc_bits - 1)
        # no envelope reaches full scale while every component is within full_scale/sqrt(2):
        # two reductions then spare the magnitudes (a hypot per sample) of an unclipped record
        bound = full_scale_lsb / math.sqrt(2.0)
        if components.size and max(components.max(), -components.min()) > bound:
            magnitude = np.abs(record)
            over = magnitude > full_scale_lsb
            if np.any(over):
                record[over] *= full_scale_lsb / magnitude[over]
        np.round(components, out=components)
        components *= lsb
        return record

    def wait_for_record(self, t_end_s: float, timeout_s: float) -> bool:
        """Let world time reach ``t_end_s`` (a record's end): advance a virtual clock, or
        sleep on a wall clock. False if that takes longer than ``timeout_s``; a record that
        never starts (``t_end_s`` infinite: an undriven start trigger) is False at once on a
        virtual clock, and after ``timeout_s`` (if finite) on a wall clock."""
        now = self.world.now_s()
        if not math.isfinite(t_end_s) or t_end_s - now > timeout_s:
            if getattr(self.world, "clock", "virtual") == "wall" and math.isfinite(timeout_s):
                time.sleep(timeout_s)
            return False
        if getattr(self.world, "clock", "virtual") == "wall":
            time.sleep(max(0.0, t_end_s - now))
        else:
            self.world.advance_to(t_end_s)
        return True


# ---------------------------------------------------------------------- registry

_REGISTRY: dict[str, SimulatedVst] = {}
_REGISTRY_LOCK = threading.Lock()


def register_vst(
    resource: str,
    *,
    faults: Mapping[str, int] | None = None,
    replace: bool = False,
    **params: Any,
) -> SimulatedVst:
    """Make ``nirfsa.Session(resource)`` / ``nirfsg.Session(resource)`` of the simulated
    packages open a VST wired into ``world``.

    ``params`` are the :class:`SimulatedVst` keyword arguments: ``world``, ``tx_node`` and
    ``rx_node`` (required), ``tx_lo`` / ``rx_lo`` returning the (frequency_hz, rf_on) of the
    TX / RX mixer LOs (e.g. :func:`sims.ni_sim.lo_from_mxg`), ``tx_gain_db``, ``rx_gain_db``,
    ``rf_band_hz``, ``rfsa_noise_figure_db``, ``adc_bits``, ...; ``faults`` maps fault names to
    counts to inject at once.
    """
    if not isinstance(resource, str) or not resource:
        raise ValueError(f"resource must be a non-empty string, got {resource!r}")
    vst = SimulatedVst(resource, **params)
    for fault, count in (faults or {}).items():
        vst.inject(fault, count)
    with _REGISTRY_LOCK:
        if resource in _REGISTRY and not replace:
            raise ValueError(
                f"a simulated VST is already registered as {resource!r}; "
                "unregister_vst() it first or pass replace=True"
            )
        _REGISTRY[resource] = vst
    return vst


def unregister_vst(resource: str) -> None:
    """Forget the simulated VST ``resource`` (no-op if unknown)."""
    with _REGISTRY_LOCK:
        _REGISTRY.pop(resource, None)


def attached_vst(resource_name: str, driver_error: type[Exception]) -> SimulatedVst:
    """The simulated VST a session opens, or the real driver's "invalid device" error."""
    from sims.ni_sim import _errors

    device = find_vst(resource_name)
    if device is None:
        raise driver_error(
            _errors.INVALID_DEVICE_IDENTIFIER,
            f"Device identifier is invalid: {resource_name!r}. Simulated VSTs: "
            f"{registered_resources()} (register one with sims.ni_sim.register_vst).",
        )
    return device


def find_vst(resource: str) -> SimulatedVst | None:
    """The simulated VST registered as ``resource``, or None."""
    with _REGISTRY_LOCK:
        return _REGISTRY.get(resource)


def registered_resources() -> list[str]:
    with _REGISTRY_LOCK:
        return sorted(_REGISTRY)
