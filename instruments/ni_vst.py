"""NI PXIe-5840 vector signal transceiver: the radio of the monostatic mapping system.

In ``papers/mmwave-mobile-sensing-and-mapping.txt`` (V-B, V-D) one VST both transmits and
receives at a 3.5 GHz IF: its generator (NI-RFSG) loops the NR uplink OFDM radar waveform
(M = 28 symbols, 3168 subcarriers, 120 kHz SCS) and its analyzer (NI-RFSA) captures the
echoes, both converted to and from 28 GHz by external mixers and MXG LOs. This driver speaks
NI's Python packages, ``nirfsg`` and ``nirfsa`` (nimi-python), imported lazily; passing the
simulated modules of :mod:`sims.ni_sim` instead runs the same code in a dry run.

Generator (RFSG)
    ``configure_generation`` sets ``generation_mode = ARB_WAVEFORM``, repeats the waveform
    continuously (``arb_waveform_repeat_count_is_finite = False``), sets the I/Q rate and
    ``configure_rf(frequency, power_level)``, writes the waveform once
    (``write_arb_waveform(name, data, more_data_pending=False)``) and selects it.
    **Power convention: PEAK.** ``power_level_type = PEAK``, and the driver scales the
    waveform so that its largest sample has magnitude 1 (NI-RFSG: with PEAK, magnitude 1 is
    ``power_level``). So ``power_dbm`` is the peak envelope power (PEP) at RF OUT, the mean
    power is PEP minus the waveform's PAPR (reported), and ``max_power_dbm`` bounds the
    instantaneous output power whatever the waveform. PEAK is also the only type NI-RFSG
    accepts in script mode on the 5840, so the convention stays valid if scripts are added.
Record alignment (generator marker -> analyzer start trigger)
    The radar processing demodulates each record with the known symbols X_m: the per-RE model
    y_{n,m} of the paper's eq. (1) and the coherent integration over the M symbols of eq. (34)
    hold only when each FFT window lies on its symbol, so the record must start at waveform
    sample 0 (the first CP sample of symbol 0); a record started at an arbitrary instant of the
    looped waveform is a cyclic shift of it, and demodulates to noise. The driver therefore
    places NI-RFSG marker 0 at sample 0 of the waveform
    (``rfsg.waveforms[name].markers[0].set_waveform_marker_event_locations([0.0])``, channel
    ``"waveform::name/marker0"``) and exports the marker event to ``trigger_terminal``
    (``rfsg.markers[0].exported_marker_event_output_terminal``, default ``"PXI_Trig0"``);
    NI-RFSG emits a marker event every time the looped waveform passes that sample. While the
    generator runs, ``acquire`` arms the analyzer with a digital-edge start trigger on the same
    terminal (``rfsa.configure_digital_edge_start_trigger(terminal,
    StartTriggerDigitalEdgeEdge.RISING)``), so every record starts exactly at a loop boundary.
    This is the pattern of NI's RFmx Python examples for VSTs (e.g. IDPD: RFSG marker0 at sample
    0 exported to PXI_Trig0, analyzer digital-edge trigger on PXI_Trig0; the nimi-python system
    tests use the same ``markers[0]`` / ``waveforms[name].markers[0]`` calls). On the PXIe-5840
    generator and analyzer share the module's sample-clock timebase, so the edge falls on the
    same sample of both and the alignment is sample-exact; what remains is a fixed
    marker/trigger latency (NI-RFSG delays markers to align with the output data by default;
    residuals are tuned with ``events_delay``), constant from record to record and calibrated
    with a loopback, not a random shift. Two alternatives NI documents: the marker's own
    fully-qualified terminal (``rfsg.markers[0].marker_event_terminal_name``, on the 5840
    ``/<Module>/ao/0/Marker0Event``) as the RFSA trigger source, which routes inside the module
    without a backplane line (not offered here: it is not verified that NI-RFSA on the 5840
    accepts that terminal as a start-trigger source, and ``trigger_terminal`` is also the
    marker's export destination); and sharing the Start Trigger, which aligns only the first
    loop and so does not serve repeated records of a running loop. Whatever the route, the
    chosen PXI line must not be driven by another instrument in the chassis.
    ``trigger_terminal=None`` disables all of this (records start at initiate, as before).
Analyzer (RFSA)
    ``configure_acquisition`` sets ``acquisition_type = IQ``, the carrier
    (``iq_carrier_frequency``), the reference level (the largest expected input power,
    dBm), the I/Q rate and one finite record of ``n_samples``. ``acquire`` initiates, fetches
    with ``fetch_iq_single_record_into`` into the caller's preallocated complex64 buffer (the
    real ``read_iq_single_record_into`` accepts complex128 only), and aborts. Samples are in
    volts: |x|²/(2·50 Ω) is the power in watts (:func:`iq_power_dbm`). The record's timing
    and scaling come from NI-RFSA's ``WaveformInfo`` (note: its absolute timestamp is always 0
    on the PXIe-5840, per NI's documentation; the host time of the fetch is recorded too).

RF safety: a ``power_dbm`` above ``max_power_dbm`` raises :class:`SafetyLimitError` before
any call reaches the instrument, and the level the instrument reports back is checked again.
RF output is disabled (``output_enabled = False``, then ``abort()``) when the driver opens,
on :meth:`NiVst.stop_generation`, on :meth:`NiVst.close`, when a ``with`` block exits by any
exception (KeyboardInterrupt included), and at interpreter exit or SIGTERM (the RF-off
registry of :mod:`instruments.base`).

Errors: the packages' ``DriverError`` status codes are mapped to typed errors: fetch
timeouts to :class:`InstrumentTimeout`, acquisition overflow to :class:`StreamError` (as is
a record with fewer samples than requested), a lost device to
:class:`InstrumentDisconnected`, anything else to :class:`CommandRejected`. Without NI's
runtime the packages raise ``DriverNotInstalledError`` when a session opens; the driver
raises :class:`DriverNotAvailable` instead.
"""

from __future__ import annotations

import importlib
import logging
import math
import numbers
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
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
    RfOffNotConfirmed,
    SafetyLimitError,
    StreamError,
    make_all_rf_sources_safe,
)
from instruments.checks import finite, positive

log = logging.getLogger("mmsense.instruments.ni_vst")

__all__ = [
    "DEFAULT_TRIGGER_TERMINAL",
    "MARKER_NUMBER",
    "NI_DISCONNECT_CODES",
    "NI_OVERFLOW_CODES",
    "NI_TIMEOUT_CODES",
    "RUNTIME_MISSING_MESSAGE",
    "AcquisitionInfo",
    "AcquisitionSettings",
    "GenerationSettings",
    "NiVst",
    "iq_power_dbm",
    "make_all_open_vsts_safe",
]

RUNTIME_MISSING_MESSAGE = (
    "NI-RFSA/NI-RFSG runtime not installed: install NI's driver packages, or use a dry run"
)

#: DriverError codes meaning "no (complete) data within the timeout": the DAQmx-family
#: "samples not yet acquired" and IVI "maximum time exceeded" (0xBFFA2003).
NI_TIMEOUT_CODES = frozenset({-200284, -1074126845})
#: Acquisition overflow: samples overwritten before they were read (DAQmx family).
NI_OVERFLOW_CODES = frozenset({-200279, -200361})
#: The device is gone: "device not present or not active".
NI_DISCONNECT_CODES = frozenset({-88705})

LOAD_OHM = 50.0
#: Scale of the written waveform's peak: just under 1 so float32 rounding never exceeds the
#: PEAK full scale (a 1e-6 relative margin, 1e-5 dB).
_WAVEFORM_PEAK = 1.0 - 2.0**-20
#: Tolerance on the generator's reported power level against the configured limit.
_POWER_READBACK_TOLERANCE_DB = 0.005
DEFAULT_WAVEFORM_NAME = "mmsense"
#: Where the generator's loop-start marker goes and the analyzer's start trigger comes from.
DEFAULT_TRIGGER_TERMINAL = "PXI_Trig0"
#: The NI-RFSG marker event (0-3 on the PXIe-5840) that marks waveform sample 0.
MARKER_NUMBER = 0
#: Marker location of the loop start: waveform sample 0.
_LOOP_START_LOCATIONS = (0.0,)


def iq_power_dbm(samples: np.ndarray) -> float:
    """Mean power in dBm of analyzer I/Q in volts: P = mean|x|² / (2 · 50 Ω)."""
    x = np.asarray(samples)
    mean_w = float(np.mean(np.abs(x) ** 2)) / (2.0 * LOAD_OHM)
    return 10.0 * math.log10(mean_w) + 30.0 if mean_w > 0 else -math.inf


@dataclass(frozen=True)
class GenerationSettings:
    """The generator's configuration, as read back from the instrument."""

    if_hz: float
    peak_power_dbm: float  # PEP at RF OUT (power_level with PowerLevelType.PEAK)
    papr_db: float  # of the written waveform
    iq_rate_hz: float
    n_samples: int
    waveform_name: str
    marker_terminal: str = ""  # where the loop-start marker is exported ("" = not exported)

    @property
    def period_s(self) -> float:
        """Duration of one loop of the waveform: n_samples / I/Q rate."""
        return self.n_samples / self.iq_rate_hz

    @property
    def average_power_dbm(self) -> float:
        """Mean output power: PEP minus the waveform's peak-to-average power ratio."""
        return self.peak_power_dbm - self.papr_db


@dataclass(frozen=True)
class AcquisitionSettings:
    """The analyzer's configuration, as read back from the instrument."""

    if_hz: float
    reference_level_dbm: float
    iq_rate_hz: float
    n_samples: int


@dataclass(frozen=True)
class AcquisitionInfo:
    """One captured record: NI-RFSA's WaveformInfo plus what the driver knows about it."""

    t0_s: float  # WaveformInfo.absolute_initial_x (always 0 on the PXIe-5840)
    relative_t0_s: float  # WaveformInfo.relative_initial_x (to the reference trigger)
    dt_s: float  # WaveformInfo.x_increment = 1 / I/Q rate
    n_samples: int  # WaveformInfo.actual_samples
    gain_v_per_count: float  # WaveformInfo.gain (int16 scaling)
    offset_v: float  # WaveformInfo.offset
    if_hz: float
    reference_level_dbm: float
    host_time_s: float  # time.time() when the fetch returned
    peak_power_dbm: float  # largest |x|²/(2·50 Ω) in the record, in dBm
    #: the terminal whose edge started the record ("" = free-running from initiate); with the
    #: generator's loop-start marker there, sample 0 is the waveform's sample 0
    start_trigger: str = ""

    @property
    def iq_rate_hz(self) -> float:
        return 1.0 / self.dt_s


# --------------------------------------------------------------------------- helpers


def _import_package(name: str) -> ModuleType:
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        raise DriverNotAvailable(
            f"the Python package {name!r} is not installed (pip install {name}; it also needs "
            "NI's runtime), or use a dry run",
            instrument=name,
        ) from exc


class _VstSessions:
    """The link of a VST: its RFSA and RFSG sessions (not a text-command transport)."""

    def __init__(self, resource: str):
        self.resource = resource
        self.rfsa: Any = None
        self.rfsg: Any = None

    def close(self) -> None:
        failures = []
        for label in ("rfsa", "rfsg"):
            session = getattr(self, label)
            setattr(self, label, None)
            if session is None:
                continue
            try:
                session.close()
            except Exception as exc:  # the session may already be gone
                failures.append(f"{label}: {exc}")
        if failures:
            raise InstrumentDisconnected(
                "error closing sessions: " + "; ".join(failures), instrument=self.resource
            )


#: Close every open RF source (RF off); the RF-off registry of :mod:`instruments.base`, under
#: the name this module has always given it.
make_all_open_vsts_safe = make_all_rf_sources_safe


# --------------------------------------------------------------------------- the driver


class NiVst(Instrument):
    """An NI PXIe-5840 VST: one RFSG session (TX) and one RFSA session (RX) on ``resource``.

    ``max_power_dbm`` (mandatory) is the hard limit on the generator's peak envelope power.
    ``nirfsa_module`` / ``nirfsg_module`` replace the real packages (``sims.ni_sim.nirfsa`` /
    ``nirfsg`` in a dry run); ``options`` is passed to both sessions (e.g. NI's
    ``"Simulate=1, DriverSetup=Model:5840"``); ``timeout_s`` bounds every fetch (on top of the
    record's own duration and, when triggered, one waveform period). ``trigger_terminal``
    carries the generator's loop-start marker to the analyzer's start trigger (module
    docstring, "Record alignment"); None turns the alignment off.
    """

    radiates = True

    def __init__(
        self,
        resource: str,
        *,
        name: str | None = None,
        max_power_dbm: float,
        nirfsa_module: ModuleType | Any = None,
        nirfsg_module: ModuleType | Any = None,
        timeout_s: float = 10.0,
        options: str | dict[str, Any] = "",
        trigger_terminal: str | None = DEFAULT_TRIGGER_TERMINAL,
    ):
        if not isinstance(resource, str) or not resource:
            raise ValueError(f"resource must be a non-empty NI resource name, got {resource!r}")
        if trigger_terminal is not None and not isinstance(trigger_terminal, str):
            raise TypeError(
                f"trigger_terminal must be an NI terminal name such as 'PXI_Trig0', or None, "
                f"got {trigger_terminal!r}"
            )
        if trigger_terminal is not None and (
            not trigger_terminal or any(c.isspace() for c in trigger_terminal)
        ):
            raise ValueError(
                f"trigger_terminal must be an NI terminal name such as 'PXI_Trig0' (no spaces), "
                f"or None, got {trigger_terminal!r}"
            )
        limit = finite("max_power_dbm", max_power_dbm, "dBm")
        timeout = positive("timeout_s", timeout_s, "s")
        rfsa_module = nirfsa_module if nirfsa_module is not None else _import_package("nirfsa")
        rfsg_module = nirfsg_module if nirfsg_module is not None else _import_package("nirfsg")
        self._sessions = _VstSessions(resource)
        super().__init__(name=name or resource, resource=resource)
        self._rfsa_module = rfsa_module
        self._rfsg_module = rfsg_module
        self._ni_errors = (rfsa_module.errors.Error, rfsg_module.errors.Error)
        self._max_power_dbm = limit
        self.timeout_s = timeout
        self._trigger_terminal = trigger_terminal
        self._generation: GenerationSettings | None = None
        self._acquisition: AcquisitionSettings | None = None
        self._generating = False
        self._handle: Any = None  # what rfsg.initiate() returned
        try:
            self._sessions.rfsg = self._open_session(rfsg_module, "NI-RFSG", options)
            with self._call("rfsg.output_enabled = False; rfsg.abort()"):
                self._sessions.rfsg.output_enabled = False  # the NI default is True
                self._sessions.rfsg.abort()
            self._sessions.rfsa = self._open_session(rfsa_module, "NI-RFSA", options)
        except BaseException:
            try:
                self.close()
            except InstrumentError as exc:
                log.error("%s: cleanup after a failed open: %s", self.name, exc)
            raise

    # ------------------------------------------------------------------ plumbing

    def _open_session(self, module: Any, runtime: str, options: Any) -> Any:
        command = f"{module.__name__}.Session({self._sessions.resource!r})"
        log.debug("%s << %s", self.name, command)
        errors = module.errors
        try:
            return module.Session(self._sessions.resource, options=options)
        except (errors.DriverNotInstalledError, errors.UnsupportedConfigurationError) as exc:
            raise DriverNotAvailable(
                RUNTIME_MISSING_MESSAGE, instrument=self.name, command=command, reply=str(exc)
            ) from exc
        except errors.Error as exc:
            raise self._translate(exc, command) from exc

    def _translate(self, exc: Exception, command: str) -> InstrumentError:
        """The typed mmsense error for an NI package error."""
        code = getattr(exc, "code", None)
        reply = str(exc)
        kw = {"instrument": self.name, "command": command, "reply": reply}
        if code in NI_TIMEOUT_CODES:
            return InstrumentTimeout(f"no complete record within {self.timeout_s:g} s", **kw)
        if code in NI_OVERFLOW_CODES:
            return StreamError("acquisition overflow: samples were lost", **kw)
        if code in NI_DISCONNECT_CODES:
            return InstrumentDisconnected("the VST is not present (link lost)", **kw)
        for module in (self._rfsa_module, self._rfsg_module):
            if isinstance(exc, module.errors.DriverNotInstalledError):
                return DriverNotAvailable(RUNTIME_MISSING_MESSAGE, **kw)
        return CommandRejected(f"NI driver error {code}", **kw)

    @contextmanager
    def _call(self, command: str) -> Iterator[None]:
        """Log ``command`` and turn NI package errors raised inside into typed errors."""
        self._check_open(command)
        log.debug("%s << %s", self.name, command)
        try:
            yield
        except self._ni_errors as exc:
            raise self._translate(exc, command) from exc

    @property
    def _rfsa(self) -> Any:
        return self._sessions.rfsa

    @property
    def _rfsg(self) -> Any:
        return self._sessions.rfsg

    # ------------------------------------------------------------------ identity / state

    def identify(self) -> str:
        """Model and serial number as NI-RFSA reports them, e.g. 'NI PXIe-5840 (SN 1234)'."""
        with self._call("rfsa.instrument_model; rfsa.serial_number"):
            model, serial = self._rfsa.instrument_model, self._rfsa.serial_number
        log.debug("%s >> %s %s", self.name, model, serial)
        return f"{model} (SN {serial})"

    @property
    def trigger_terminal(self) -> str | None:
        """Terminal of the loop-start marker and the analyzer's start trigger (None: off)."""
        return self._trigger_terminal

    @property
    def max_power_dbm(self) -> float:
        """The hard limit on the generator's peak envelope power, in dBm."""
        return self._max_power_dbm

    @property
    def generating(self) -> bool:
        """True between start_generation() and stop_generation()."""
        return self._generating

    @property
    def generation(self) -> GenerationSettings | None:
        """The last generator configuration (read back), or None."""
        return self._generation

    @property
    def acquisition(self) -> AcquisitionSettings | None:
        """The last analyzer configuration (read back), or None."""
        return self._acquisition

    # ------------------------------------------------------------------ generator (TX)

    def configure_generation(
        self,
        if_hz: float,
        power_dbm: float,
        iq_rate_hz: float,
        waveform: np.ndarray,
        *,
        waveform_name: str = DEFAULT_WAVEFORM_NAME,
    ) -> GenerationSettings:
        """Load ``waveform`` for continuous looped generation at ``if_hz``, PEP ``power_dbm``.

        The waveform (complex baseband at ``iq_rate_hz``, any scale) is normalised to peak
        magnitude 1, so ``power_dbm`` is the peak envelope power at RF OUT (module docstring).
        Stops a running generation first (RF off). Raises SafetyLimitError, before anything is
        sent, if ``power_dbm`` exceeds ``max_power_dbm``.
        """
        f_if = positive("if_hz", if_hz, "Hz")
        pep = finite("power_dbm", power_dbm, "dBm")
        rate = positive("iq_rate_hz", iq_rate_hz, "S/s")
        if pep > self._max_power_dbm:
            raise SafetyLimitError(
                f"power_dbm {pep:g} dBm (peak envelope) exceeds max_power_dbm "
                f"{self._max_power_dbm:g} dBm",
                instrument=self.name,
                command=f"rfsg.configure_rf({f_if:g}, {pep:g})",
            )
        data, papr_db = self._normalised_waveform(waveform)
        if not isinstance(waveform_name, str) or not waveform_name.isalnum():
            raise ValueError(f"waveform_name must be alphanumeric (NI-RFSG), got {waveform_name!r}")
        self._check_open("configure_generation")
        if self._generating:
            self.stop_generation()
        rfsg, enums = self._rfsg, self._rfsg_module
        with self._call("rfsg: ARB_WAVEFORM, PEAK, continuous repeat, iq_rate, configure_rf"):
            rfsg.generation_mode = enums.GenerationMode.ARB_WAVEFORM
            rfsg.power_level_type = enums.PowerLevelType.PEAK
            rfsg.arb_waveform_repeat_count_is_finite = False
            rfsg.iq_rate = rate
            rfsg.configure_rf(f_if, pep)
        with self._call(f"rfsg.write_arb_waveform({waveform_name!r}, <{data.size} x c64>)"):
            if rfsg.check_if_waveform_exists(waveform_name):
                rfsg.clear_arb_waveform(waveform_name)
            rfsg.write_arb_waveform(waveform_name, data, False)
            rfsg.select_arb_waveform(waveform_name)
        self._configure_loop_marker(waveform_name)
        with self._call("rfsg.commit()"):
            rfsg.commit()
        marker = f"rfsg.markers[{MARKER_NUMBER}].exported_marker_event_output_terminal"
        with self._call(f"rfsg.frequency; rfsg.power_level; rfsg.iq_rate; {marker}"):
            settings = GenerationSettings(
                if_hz=float(rfsg.frequency),
                peak_power_dbm=float(rfsg.power_level),
                papr_db=papr_db,
                iq_rate_hz=float(rfsg.iq_rate),
                n_samples=int(data.size),
                waveform_name=waveform_name,
                marker_terminal=str(
                    rfsg.markers[MARKER_NUMBER].exported_marker_event_output_terminal
                ),
            )
        log.debug("%s >> %s", self.name, settings)
        self._check_reported_power(settings.peak_power_dbm, "rfsg.power_level")
        if not math.isclose(settings.iq_rate_hz, rate, rel_tol=1e-9):
            log.warning(
                "%s: I/Q rate coerced from %g to %g S/s", self.name, rate, settings.iq_rate_hz
            )
        self._generation = settings
        return settings

    def _configure_loop_marker(self, waveform_name: str) -> None:
        """Marker MARKER_NUMBER at waveform sample 0, exported to the trigger terminal (or
        not exported at all when alignment is off). Configuration state only (NI-RFSG)."""
        rfsg, terminal = self._rfsg, self._trigger_terminal
        export = f"rfsg.markers[{MARKER_NUMBER}].exported_marker_event_output_terminal"
        if terminal is None:
            with self._call(f"{export} = ''"):
                rfsg.markers[MARKER_NUMBER].exported_marker_event_output_terminal = ""
            return
        locations = list(_LOOP_START_LOCATIONS)
        command = (
            f"rfsg.waveforms[{waveform_name!r}].markers[{MARKER_NUMBER}]"
            f".set_waveform_marker_event_locations({locations}); {export} = {terminal!r}"
        )
        with self._call(command):
            waveform_marker = rfsg.waveforms[waveform_name].markers[MARKER_NUMBER]
            waveform_marker.set_waveform_marker_event_locations(locations)
            rfsg.markers[MARKER_NUMBER].exported_marker_event_output_terminal = terminal

    @staticmethod
    def _normalised_waveform(waveform: Any) -> tuple[np.ndarray, float]:
        """complex64 samples with peak magnitude just under 1, and the PAPR in dB."""
        if not isinstance(waveform, np.ndarray):
            raise TypeError(f"waveform must be a numpy array, got {type(waveform).__name__}")
        if waveform.ndim != 1 or waveform.size == 0:
            raise ValueError(f"waveform must be a non-empty 1-D array, got shape {waveform.shape}")
        if not (
            np.issubdtype(waveform.dtype, np.complexfloating)
            or np.issubdtype(waveform.dtype, np.floating)
        ):
            raise TypeError(f"waveform must be complex or real floats, got dtype {waveform.dtype}")
        x = waveform.astype(np.complex128)
        if not np.all(np.isfinite(x)):
            raise ValueError("waveform contains NaN or infinite samples")
        power = np.abs(x) ** 2
        peak_power = float(power.max())
        if peak_power == 0.0:
            raise ValueError("waveform is all zeros: nothing to transmit")
        papr_db = 10.0 * math.log10(peak_power / float(power.mean()))
        data = (x * (_WAVEFORM_PEAK / math.sqrt(peak_power))).astype(np.complex64)
        return data, papr_db

    def _check_reported_power(self, reported_dbm: float, command: str) -> None:
        if reported_dbm <= self._max_power_dbm + _POWER_READBACK_TOLERANCE_DB:
            return
        try:
            self.stop_generation()
        except InstrumentError as exc:
            log.error("%s: RF off after a power read-back above the limit: %s", self.name, exc)
        raise SafetyLimitError(
            f"the generator reports {reported_dbm:g} dBm, above max_power_dbm "
            f"{self._max_power_dbm:g} dBm; RF output disabled",
            instrument=self.name,
            command=command,
            reply=f"{reported_dbm:g}",
        )

    def start_generation(self) -> None:
        """Enable RF output and start looping the configured waveform."""
        if self._generation is None:
            raise InstrumentError(
                "configure_generation() must come before start_generation()",
                instrument=self.name,
                command="rfsg.initiate()",
            )
        if self._generating:
            return
        with self._call("rfsg.power_level"):
            reported = float(self._rfsg.power_level)
        self._check_reported_power(reported, "rfsg.power_level")
        try:
            with self._call("rfsg.output_enabled = True; rfsg.initiate()"):
                self._rfsg.output_enabled = True
                self._handle = self._rfsg.initiate()
            self._generating = True
        except BaseException:
            self._force_output_off()
            raise

    def stop_generation(self) -> None:
        """RF output off (``output_enabled = False``), then abort the generation."""
        self._check_open("stop_generation")
        failure: InstrumentError | None = None
        for command, action in (
            ("rfsg.output_enabled = False", lambda: setattr(self._rfsg, "output_enabled", False)),
            ("rfsg.abort()", lambda: self._rfsg.abort()),
        ):
            try:
                with self._call(command):
                    action()
            except InstrumentError as exc:
                failure = failure or exc
        self._handle = None
        if failure is not None:
            raise failure
        self._generating = False

    def _force_output_off(self) -> None:
        """Best effort RF off after a failed start (errors logged, not raised)."""
        try:
            self.stop_generation()
        except InstrumentError as exc:
            log.error("%s: RF off after a failed start: %s", self.name, exc)

    # ------------------------------------------------------------------ analyzer (RX)

    def configure_acquisition(
        self, if_hz: float, reference_level_dbm: float, iq_rate_hz: float, n_samples: int
    ) -> AcquisitionSettings:
        """One finite I/Q record of ``n_samples`` at ``if_hz``; full scale near the reference
        level (the largest expected input power, dBm)."""
        f_if = positive("if_hz", if_hz, "Hz")
        ref = finite("reference_level_dbm", reference_level_dbm, "dBm")
        rate = positive("iq_rate_hz", iq_rate_hz, "S/s")
        if isinstance(n_samples, bool) or not isinstance(n_samples, numbers.Integral):
            raise TypeError(f"n_samples must be an integer, got {n_samples!r}")
        if n_samples < 1:
            raise ValueError(f"n_samples must be at least 1, got {n_samples}")
        rfsa, enums = self._rfsa, self._rfsa_module
        with self._call("rfsa: IQ, iq_carrier_frequency, reference_level, iq_rate, samples"):
            rfsa.acquisition_type = enums.AcquisitionType.IQ
            rfsa.iq_carrier_frequency = f_if
            rfsa.reference_level = ref
            rfsa.iq_rate = rate
            rfsa.number_of_samples_is_finite = True
            rfsa.number_of_samples = int(n_samples)
            rfsa.number_of_records_is_finite = True
            rfsa.number_of_records = 1
            settings = AcquisitionSettings(
                if_hz=float(rfsa.iq_carrier_frequency),
                reference_level_dbm=float(rfsa.reference_level),
                iq_rate_hz=float(rfsa.iq_rate),
                n_samples=int(rfsa.number_of_samples),
            )
        log.debug("%s >> %s", self.name, settings)
        self._acquisition = settings
        return settings

    def acquire(self, out: np.ndarray, *, triggered: bool | None = None) -> AcquisitionInfo:
        """Capture one record into ``out`` (complex64, 1-D, length n_samples, writeable).

        ``triggered`` (default: while the generator runs and ``trigger_terminal`` is set)
        starts the record on the generator's loop-start marker, so ``out[0]`` is received at
        the instant waveform sample 0 leaves the generator (module docstring, "Record
        alignment"); False records from the moment of initiate, at an arbitrary point of the
        loop; True insists on the trigger even with the generator stopped (the record then
        waits for a marker that only a running generation drives).

        Raises InstrumentTimeout when the record does not arrive within ``timeout_s`` (plus
        its own duration and, when triggered, one waveform period: the longest wait for the
        next loop start) and StreamError when samples were lost.
        """
        settings = self._acquisition
        if settings is None:
            raise InstrumentError(
                "configure_acquisition() must come before acquire()",
                instrument=self.name,
                command="rfsa.initiate()",
            )
        self._check_buffer(out, settings.n_samples)
        terminal = self._trigger_source(triggered)
        n = settings.n_samples
        timeout = self.timeout_s + n / settings.iq_rate_hz
        if terminal and self._generation is not None:
            timeout += self._generation.period_s
        rfsa, enums = self._rfsa, self._rfsa_module
        if terminal:
            arm = f"rfsa.configure_digital_edge_start_trigger({terminal!r}, RISING)"
            with self._call(arm):
                rfsa.configure_digital_edge_start_trigger(
                    terminal, enums.StartTriggerDigitalEdgeEdge.RISING
                )
        else:
            arm = "rfsa.disable_start_trigger()"
            with self._call(arm):
                rfsa.disable_start_trigger()
        command = f"{arm}; rfsa.initiate(); rfsa.fetch_iq_single_record_into(<{n} x c64>)"
        try:
            with self._call(command), rfsa.initiate():
                info = rfsa.fetch_iq_single_record_into(
                    out, record_number=0, number_of_samples=n, timeout=timeout
                )
        except InstrumentTimeout as exc:
            if not terminal:
                raise
            running = "running" if self._generating else "stopped"
            raise InstrumentTimeout(
                f"{exc.message}; the record waits for a start-trigger edge on {terminal!r}, "
                f"which only a running generation exporting its loop-start marker there "
                f"drives (the generator is {running})",
                instrument=exc.instrument,
                command=exc.command,
                reply=exc.reply,
            ) from exc
        host_time_s = time.time()
        if int(info.actual_samples) != n:
            raise StreamError(
                f"only {info.actual_samples} of {n} samples arrived",
                instrument=self.name,
                command=command,
                reply=repr(info),
            )
        # the largest |x|² is the square of the largest |x| (float32 squaring is monotonic),
        # which spares squaring the whole record
        peak_v = np.abs(out).max()
        peak_w = float(peak_v * peak_v) / (2.0 * LOAD_OHM)
        result = AcquisitionInfo(
            t0_s=float(info.absolute_initial_x),
            relative_t0_s=float(info.relative_initial_x),
            dt_s=float(info.x_increment),
            n_samples=int(info.actual_samples),
            gain_v_per_count=float(info.gain),
            offset_v=float(info.offset),
            if_hz=settings.if_hz,
            reference_level_dbm=settings.reference_level_dbm,
            host_time_s=host_time_s,
            peak_power_dbm=10.0 * math.log10(peak_w) + 30.0 if peak_w > 0 else -math.inf,
            start_trigger=terminal,
        )
        log.debug("%s >> %s", self.name, result)
        return result

    def _trigger_source(self, triggered: bool | None) -> str:
        """The start-trigger terminal for the next record ("" = free-running)."""
        if triggered is not None and not isinstance(triggered, bool):
            raise TypeError(f"triggered must be True, False or None, got {triggered!r}")
        if triggered is None:
            triggered = self._trigger_terminal is not None and self._generating
        if not triggered:
            return ""
        if self._trigger_terminal is None:
            raise ValueError(
                "triggered=True needs a trigger_terminal: this NiVst was opened with "
                "trigger_terminal=None (no loop-start marker is exported)"
            )
        return self._trigger_terminal

    @staticmethod
    def _check_buffer(out: Any, n: int) -> None:
        if not isinstance(out, np.ndarray):
            raise TypeError(f"out must be a numpy array, got {type(out).__name__}")
        if out.dtype != np.complex64:
            raise TypeError(f"out must have dtype complex64, got {out.dtype}")
        if out.ndim != 1 or out.shape[0] != n:
            raise ValueError(f"out must be 1-D with {n} samples (n_samples), got {out.shape}")
        if not (out.flags.c_contiguous and out.flags.writeable):
            raise ValueError("out must be a C-contiguous, writeable array")

    # ------------------------------------------------------------------ lifecycle

    def _make_safe(self) -> None:
        """RF output off and generation aborted (retried once), analyzer aborted."""
        if self._sessions.rfsg is not None:
            failure: InstrumentError | None = None
            for _ in range(2):
                try:
                    self.stop_generation()
                    failure = None
                    break
                except InstrumentError as exc:
                    failure = exc
            if failure is not None:
                raise RfOffNotConfirmed(
                    f"RF output may still be ON: output_enabled = False not confirmed ({failure})",
                    instrument=self.name,
                    command="rfsg.output_enabled = False",
                ) from failure
        if self._sessions.rfsa is not None:
            try:
                with self._call("rfsa.abort()"):
                    self._rfsa.abort()
            except InstrumentError as exc:
                log.warning("%s: rfsa.abort() while closing: %s", self.name, exc)

    def settings(self) -> dict[str, Any]:
        """Whether the generator runs, and the generation and acquisition as last configured
        (read back from the instrument when they were set)."""
        return {
            "max_power_dbm": self._max_power_dbm,
            "trigger_terminal": self._trigger_terminal,
            "generating": self._generating,
            "generation": None if self._generation is None else asdict(self._generation),
            "acquisition": None if self._acquisition is None else asdict(self._acquisition),
        }

    def _release(self) -> None:
        self._sessions.close()
