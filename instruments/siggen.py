"""Keysight N5183B MXG microwave signal generator (the LOs of the monostatic 28 GHz set-up).

In the monostatic system (``papers/mmwave-mobile-sensing-and-mapping.txt``, section V-D) two
N5183B generators drive the external mixers as local oscillators at 24.5 GHz (28 GHz RF minus
the 3.5 GHz IF). An LO is a source of real RF power into a mixer and then an antenna, so this
driver treats power as a hard safety limit, not as a validator:

* ``max_power_dbm`` is programmed into the instrument's own user power limit
  (``[:SOURce]:POWer:USER:MAX``, ``[:SOURce]:POWer:USER:ENABle ON``) when the driver opens,
  before RF can be enabled, and read back; it is re-checked (and re-applied if it was lost, e.g.
  after a front-panel preset) every time RF is switched on;
* ``power_dbm = x`` with ``x > max_power_dbm`` raises :class:`SafetyLimitError` before anything
  is sent; the limit is programmed rounded *down* to the 0.01 dB resolution used on the wire;
* RF is off (``OUTP:STAT OFF``, read back with ``OUTP:STAT?``) after :meth:`close`, after any
  exception inside a ``with`` block (KeyboardInterrupt included), at interpreter exit (an
  :mod:`atexit` hook closes every generator still open), on SIGTERM in a program that has no
  SIGTERM handler of its own (the driver installs one that turns RF off and then dies of
  SIGTERM as before; a program with its own handler, like the campaign runner, keeps it and
  must close its generators, as the runner does), and when the driver opens a generator: one
  left ON is switched off before anything else is set (logged as a warning).
* Not covered, because no code runs: SIGKILL, ``os._exit``, a crash of the interpreter, power
  loss of the controlling computer. The generator then stays as it was, RF possibly ON, until
  the next driver opens it (which switches it off) or someone presses RF On/Off.
* Before anything else the driver identifies the instrument (``*IDN?``): something that is not
  an MXG/EXG (another instrument, a web server at that address) is refused with a
  :class:`BadReply` naming what answered, and is sent nothing more (no ``*CLS``, no RF-off).

If RF-off cannot be confirmed -- the link is dead and a fresh connection fails too, or the
instrument still reports ON -- the transport is released anyway and :class:`RfOffNotConfirmed`
is raised (after logging an error): the caller must learn that RF may still be on. Inside a
``with`` block that is already unwinding an ``Exception``, RfOffNotConfirmed replaces it (the
original is its ``__cause__``); a ``KeyboardInterrupt``/``SystemExit`` keeps propagating with a
note attached instead, so Ctrl-C still stops the program. ``rf_state_unknown`` stays True.

Every setting is followed by draining the SCPI error queue (``SYST:ERR?`` until
``+0,"No error"``); any error raises :class:`CommandRejected` carrying every drained entry.
Frequency changes are synchronised with ``*OPC?`` (IEEE 488.2, 10.19) so the synthesiser has
settled before the next step of a campaign.

Command table (Keysight X-Series Signal Generators SCPI reference; short forms on the wire):

=====================  =============================  =======================================
property               query / setting                notes
=====================  =============================  =======================================
``frequency_hz``       ``SOUR:FREQ:CW``               9 kHz .. option ceiling, 1 mHz steps
``power_dbm``          ``SOUR:POW:LEV:IMM:AMPL``      0.01 dB steps, hard max, hardware range
``rf_enabled``         ``OUTP:STAT``                  ON re-verifies the user power limit
``modulation_enabled`` ``OUTP:MOD``
``reference_auto``     ``ROSC:SOUR:AUTO``             auto-select EXT when 10 MHz is at REF IN
``reference_source``   ``ROSC:SOUR?`` (query only)    INT or EXT: the reference in use
``reference_locked``   ``STAT:QUES:FREQ:COND?``       bit 1 "10 MHz Ref Unlocked" clear
=====================  =============================  =======================================

The N5183B cannot be forced onto the external reference: with ``ROSC:SOUR:AUTO ON`` it uses
EXT when a valid 10 MHz signal is present, with OFF it always uses INT. So ``reference_source``
is read-only and :meth:`KeysightMXG.external_reference_locked` combines it with the lock bit.
"""

from __future__ import annotations

import atexit
import logging
import math
import numbers
import os
import re
import signal
import threading
from collections.abc import Iterable
from typing import Any

from instruments.base import (
    BadReply,
    CommandRejected,
    Control,
    Instrument,
    InstrumentDisconnected,
    InstrumentError,
    SafetyLimitError,
    Transport,
    parse_bool,
    strict_bool,
)
from instruments.visa_transport import VisaTransport

log = logging.getLogger("mmsense.instruments.siggen")

# --------------------------------------------------------------------------- hardware tables

#: Frequency options of the MXG/EXG family (``*OPT?``) and the CW ceiling each one buys.
#: The N5183B is sold with 520 (20 GHz), 532 (31.8 GHz) or 540 (40 GHz).
FREQUENCY_OPTION_CEILING_HZ: dict[str, float] = {
    "501": 1e9,
    "503": 3e9,
    "506": 6e9,
    "513": 13e9,
    "520": 20e9,
    "532": 31.8e9,
    "540": 40e9,
}
N5183B_MIN_FREQUENCY_HZ = 9e3
#: Settable output level. Without the step attenuator (option 1E1) the ALC range ends near
#: -20 dBm; with it the settable range reaches -130 dBm. +30 dBm is the settable top (the
#: specified, levelled maximum is lower and frequency dependent).
MAX_SETTABLE_POWER_DBM = 30.0
MIN_SETTABLE_POWER_DBM = -20.0
MIN_SETTABLE_POWER_1E1_DBM = -130.0
POWER_STEP_DB = 0.01  # resolution used on the wire ("{:.2f}")
STEP_ATTENUATOR_OPTION = "1E1"

_MODEL = re.compile(r"^N51[78][123][AB]$")  # MXG N518xA/B and EXG N517xA/B share the commands
_ERROR_ENTRY = re.compile(r'^\s*([+-]?\d+)\s*,\s*"(.*)"\s*$')
_MAX_ERROR_READS = 64  # more than any SCPI error queue holds
_SETTLING_COMMANDS = ("SOUR:FREQ:CW ",)  # settings followed by *OPC? synchronisation
_LIMIT_TOLERANCE_DB = 0.005  # half the wire resolution, for read-back comparisons


def frequency_ceiling_hz(options: Iterable[str]) -> float:
    """The CW frequency ceiling bought by the frequency option among ``options``."""
    found = [
        FREQUENCY_OPTION_CEILING_HZ[o]
        for o in _normalise(options)
        if o in FREQUENCY_OPTION_CEILING_HZ
    ]
    if not found:
        raise ValueError(
            f"no frequency option among {sorted(_normalise(options))}; expected one of "
            f"{sorted(FREQUENCY_OPTION_CEILING_HZ)}"
        )
    return max(found)


def power_range_dbm(options: Iterable[str]) -> tuple[float, float]:
    """(minimum, maximum) settable output level for the installed options, in dBm."""
    low = (
        MIN_SETTABLE_POWER_1E1_DBM
        if STEP_ATTENUATOR_OPTION in _normalise(options)
        else MIN_SETTABLE_POWER_DBM
    )
    return low, MAX_SETTABLE_POWER_DBM


def parse_options(reply: str) -> frozenset[str]:
    """Parse a ``*OPT?`` reply (``"1E1,1EA,520,UNT"``; optionally quoted) into option codes."""
    text = reply.strip().strip('"')
    return frozenset(o.strip().upper() for o in text.split(",") if o.strip())


def parse_error_entry(reply: str) -> tuple[int, str]:
    """Parse one ``SYST:ERR?`` reply (``-222,"Data out of range"``) into (code, text)."""
    m = _ERROR_ENTRY.match(reply)
    if m is None:
        raise ValueError(f'not an SCPI error entry (expected <code>,"<text>"): {reply!r}')
    return int(m.group(1)), m.group(2)


def _normalise(options: Iterable[str]) -> set[str]:
    if isinstance(options, str):
        options = parse_options(options)
    return {str(o).strip().upper() for o in options}


def _on_off(value: bool) -> str:
    return "ON" if value else "OFF"


def _finite_number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"expected a number for {what}, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"expected a finite number for {what}, got {value!r}")
    return v


def _parse_reference_source(reply: str) -> str:
    r = reply.strip().upper()
    if r.startswith("INT"):
        return "INT"
    if r.startswith("EXT"):
        return "EXT"
    raise ValueError(f"expected INT or EXT, got {reply!r}")


def _reference_locked_from_condition(reply: str) -> bool:
    """Data Questionable Frequency Condition register -> 10 MHz reference locked (bit 1 clear)."""
    return not (int(float(reply.strip())) & 0b10)


# --------------------------------------------------------------------------- validators


def _check_frequency(inst: KeysightMXG, value: Any) -> float:
    v = _finite_number(value, "frequency_hz")
    low, high = inst.frequency_range_hz
    if not (low <= v <= high):
        raise ValueError(
            f"{v:g} Hz outside [{low:g}, {high:g}] Hz (options {sorted(inst._options)})"
        )
    return v


def _check_power(inst: KeysightMXG, value: Any) -> float:
    v = _finite_number(value, "power_dbm")
    wire = round(v, 2)
    if v > inst.max_power_dbm or wire > inst._programmed_limit_dbm + 1e-9:
        raise SafetyLimitError(
            f"power {v:g} dBm exceeds the configured maximum {inst.max_power_dbm:g} dBm "
            f"(programmed as {inst._programmed_limit_dbm:.2f} dBm); nothing was sent",
            instrument=inst.name,
        )
    low, high = inst.power_range_dbm
    if not (low <= v <= high):
        raise ValueError(f"{v:g} dBm outside the settable range [{low:g}, {high:g}] dBm")
    return wire


def _check_rf(inst: KeysightMXG, value: Any) -> bool:
    on = strict_bool(inst, value)
    if on:
        inst._ensure_power_limit()
    return on


# --------------------------------------------------------------------------- RF-off registry


class RfOffNotConfirmed(InstrumentError):
    """RF output could not be confirmed OFF: treat the output as live until checked by hand."""


_OPEN_GENERATORS: set[KeysightMXG] = set()  # strong refs: an unclosed LO must stay reachable
_REGISTRY_LOCK = threading.RLock()  # re-entrant: the SIGTERM handler may take it


def turn_off_all_open_generators() -> list[str]:
    """Close every KeysightMXG not yet closed (RF off) and retry unconfirmed RF-offs.

    Registered with :mod:`atexit` (and run on SIGTERM, see :func:`_install_sigterm_handler`).
    Never raises; returns the names whose RF state could not be confirmed off (each also logged
    as an error). A driver object whose RF-off was not confirmed is not reported once another
    connection to the same instrument has confirmed RF off since (a driver re-opened after a
    lost link, or this loop's own retry): that instrument is off.
    """
    with _REGISTRY_LOCK:
        generators = list(_OPEN_GENERATORS)
    unconfirmed = []
    for gen in generators:
        with _REGISTRY_LOCK:
            if gen not in _OPEN_GENERATORS:  # covered by another connection meanwhile
                continue
        try:
            if gen.closed:
                gen._retry_rf_off()
            else:
                gen.close()
        except BaseException as exc:  # at exit nothing may escape; report and carry on
            log.error("%s: RF may still be ON at exit: %s", gen.name, exc)
            unconfirmed.append(gen.name)
    return unconfirmed


atexit.register(turn_off_all_open_generators)


def _rf_confirmed_off_at(resource: str, by: KeysightMXG) -> None:
    """``by`` confirmed RF off at ``resource``: earlier, closed driver objects of the same
    instrument whose own RF-off failed (a lost link) no longer stand for a live output."""
    with _REGISTRY_LOCK:
        for gen in list(_OPEN_GENERATORS):
            if gen is not by and gen.closed and gen.transport.resource == resource:
                gen.rf_state_unknown = False
                _OPEN_GENERATORS.discard(gen)


_SIGTERM_INSTALLED = False


def _on_sigterm(signum: int, frame: Any) -> None:
    """SIGTERM with no handler of the program's own: RF off on every open generator, then die
    of SIGTERM as the default action would (same exit status)."""
    turn_off_all_open_generators()
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.kill(os.getpid(), signal.SIGTERM)


def _install_sigterm_handler() -> None:
    """Turn RF off on SIGTERM in a program that left SIGTERM at its default (which kills the
    process without running :mod:`atexit`). A program with its own SIGTERM handler (the
    campaign runner's turns it into an exception that closes every instrument) keeps it."""
    global _SIGTERM_INSTALLED
    if _SIGTERM_INSTALLED or threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _on_sigterm)
        _SIGTERM_INSTALLED = True


# --------------------------------------------------------------------------- the driver


class KeysightMXG(Instrument):
    """Keysight N5183B MXG over VISA (raw socket, HiSLIP or VXI-11), RF-safe by construction.

    ``resource`` is a VISA resource string (``TCPIP::host::5025::SOCKET``,
    ``TCPIP::host::hislip0::INSTR``, ``TCPIP::host::inst0::INSTR``); ``visa_library`` the pyvisa
    backend (``"@py"``, or ``"path/n5183b.yaml@sim"`` for the static pyvisa-sim model).
    ``max_power_dbm`` is mandatory: there is no default RF limit. ``transport`` replaces the
    VISA transport (tests, other links); it must implement :class:`~instruments.base.Transport`.
    """

    frequency_hz = Control(
        "SOUR:FREQ:CW?",
        "SOUR:FREQ:CW {:.3f}",
        parse=float,
        validator=_check_frequency,
        doc="CW output frequency in Hz (9 kHz .. the frequency option's ceiling).",
    )
    power_dbm = Control(
        "SOUR:POW:LEV:IMM:AMPL?",
        "SOUR:POW:LEV:IMM:AMPL {:.2f}",
        parse=float,
        validator=_check_power,
        doc="Output level in dBm; above max_power_dbm raises SafetyLimitError before sending.",
    )
    rf_enabled = Control(
        "OUTP:STAT?",
        "OUTP:STAT {}",
        parse=parse_bool,
        format=_on_off,
        validator=_check_rf,
        doc="RF output on/off; switching on first re-verifies the user power limit.",
    )
    modulation_enabled = Control(
        "OUTP:MOD?",
        "OUTP:MOD {}",
        parse=parse_bool,
        format=_on_off,
        validator=strict_bool,
        doc="Modulation master switch (off for a clean CW LO).",
    )
    reference_auto = Control(
        "ROSC:SOUR:AUTO?",
        "ROSC:SOUR:AUTO {}",
        parse=parse_bool,
        format=_on_off,
        validator=strict_bool,
        doc="Automatic selection of a 10 MHz external reference present at REF IN.",
    )
    reference_source = Control(
        "ROSC:SOUR?",
        None,
        parse=_parse_reference_source,
        doc="The frequency reference in use: 'INT' or 'EXT' (read-only on the N5183B).",
    )
    reference_locked = Control(
        "STAT:QUES:FREQ:COND?",
        None,
        parse=_reference_locked_from_condition,
        doc="True when the 10 MHz reference loop is locked (questionable-frequency bit 1 clear).",
    )

    def __init__(
        self,
        resource: str,
        *,
        visa_library: str = "@py",
        max_power_dbm: float,
        name: str | None = None,
        timeout_s: float = 2.0,
        transport: Transport | None = None,
    ):
        try:
            limit = _finite_number(max_power_dbm, "max_power_dbm")
        except ValueError as exc:
            raise ValueError(f"KeysightMXG({resource!r}): {exc}") from None
        if transport is None:
            transport = VisaTransport(resource, visa_library=visa_library, timeout_s=timeout_s)
        elif not isinstance(transport, Transport):
            raise TypeError(
                f"transport must implement instruments.base.Transport, got {type(transport)!r}"
            )
        super().__init__(transport, name=name or resource)
        # atexit runs handlers last-registered-first; pyvisa registers a ResourceManager-closing
        # handler when the first session opens. Re-register ours so RF goes off before that.
        atexit.unregister(turn_off_all_open_generators)
        atexit.register(turn_off_all_open_generators)
        self._max_power_dbm = limit
        # programmed limit rounded down to the wire resolution, never above the configured one
        self._programmed_limit_dbm = math.floor(limit / POWER_STEP_DB + 1e-6) * POWER_STEP_DB
        self._options: frozenset[str] = frozenset()
        self._idn = ""
        self._foreign = False  # something answered *IDN? that is not an MXG: never touched
        self.rf_state_unknown = False
        with _REGISTRY_LOCK:
            _OPEN_GENERATORS.add(self)
        _install_sigterm_handler()
        try:
            self._open_sequence()
        except BaseException as exc:
            try:
                self.close()
            except RfOffNotConfirmed as rf_exc:
                exc.add_note(f"and while giving up: {rf_exc}")
            raise

    # ------------------------------------------------------------------ open

    def _open_sequence(self) -> None:
        # identify first: anything else sent to what may not be an MXG (a web server, another
        # instrument) would only bury the real problem under its consequences
        try:
            idn = self.identify()
        except BadReply as exc:  # an answer, but not text: not a SCPI instrument
            self._foreign = True
            raise BadReply(
                "not a Keysight MXG/EXG signal generator: *IDN? was answered with something "
                "that is not text",
                instrument=self.name,
                command="*IDN?",
                reply=exc.reply,
            ) from None
        fields = [f.strip() for f in idn.split(",")]
        if len(fields) < 2 or not _MODEL.match(fields[1].upper()):
            self._foreign = True
            raise BadReply(
                "not a Keysight MXG/EXG signal generator (expected a model like N5183B); "
                "is the resource string the LO's?",
                instrument=self.name,
                command="*IDN?",
                reply=idn[:200],
            )
        self._idn = idn
        self.write("*CLS")
        self.errors()
        # a generator left ON (a program killed with SIGKILL, a front-panel user) goes off now
        was_on = self.query("OUTP:STAT?").strip().upper() in ("1", "ON")
        self._rf_off_confirmed()
        if was_on:
            log.warning("%s: RF was ON when the driver opened it: switched off", self.name)
        options = self.options()
        try:
            frequency_ceiling_hz(options)
        except ValueError as exc:
            raise BadReply(str(exc), instrument=self.name, command="*OPT?") from None
        self._options = frozenset(options)
        low, high = self.power_range_dbm
        if not (low <= self._max_power_dbm <= high):
            raise ValueError(
                f"{self.name}: max_power_dbm={self._max_power_dbm:g} outside the instrument's "
                f"settable range [{low:g}, {high:g}] dBm"
            )
        self._apply_power_limit()
        self._check_present_power()

    def _apply_power_limit(self) -> None:
        command = f"SOUR:POW:USER:MAX {self._programmed_limit_dbm:.2f}"
        self.write(command)
        self._raise_on_errors(command)
        self.write("SOUR:POW:USER:ENAB ON")
        self._raise_on_errors("SOUR:POW:USER:ENAB ON")
        self._verify_power_limit()

    def _verify_power_limit(self) -> None:
        reply = self.query("SOUR:POW:USER:MAX?")
        try:
            programmed = float(reply)
        except ValueError:
            raise BadReply(
                "cannot parse the user power limit",
                instrument=self.name,
                command="SOUR:POW:USER:MAX?",
                reply=reply,
            ) from None
        enabled_reply = self.query("SOUR:POW:USER:ENAB?")
        try:
            enabled = parse_bool(enabled_reply)
        except ValueError:
            raise BadReply(
                "cannot parse the user power limit state",
                instrument=self.name,
                command="SOUR:POW:USER:ENAB?",
                reply=enabled_reply,
            ) from None
        if not enabled or abs(programmed - self._programmed_limit_dbm) > _LIMIT_TOLERANCE_DB:
            raise SafetyLimitError(
                f"the instrument's user power limit is not in place (limit {programmed:g} dBm, "
                f"enabled={enabled}; expected {self._programmed_limit_dbm:.2f} dBm, enabled)",
                instrument=self.name,
                command="SOUR:POW:USER:MAX?",
                reply=f"{reply}; {enabled_reply}",
            )

    def _check_present_power(self) -> None:
        power = self.power_dbm
        if power > self._programmed_limit_dbm + _LIMIT_TOLERANCE_DB:
            self._make_safe()
            raise SafetyLimitError(
                f"the instrument holds {power:g} dBm, above max_power_dbm "
                f"{self._max_power_dbm:g}, despite its user limit; RF switched off",
                instrument=self.name,
            )

    def _ensure_power_limit(self) -> None:
        """Before RF goes on: the user limit must be in place and the level under it."""
        try:
            self._verify_power_limit()
        except SafetyLimitError as exc:
            log.warning("%s: re-applying the user power limit: %s", self.name, exc.message)
            self._apply_power_limit()
        self._check_present_power()

    # ------------------------------------------------------------------ queries

    def identify(self) -> str:
        """The ``*IDN?`` string: manufacturer, model, serial number, firmware revision."""
        return self.query("*IDN?").strip()

    def options(self) -> set[str]:
        """The installed options (``*OPT?``), e.g. ``{"1E1", "1EA", "520", "UNT"}``."""
        return set(parse_options(self.query("*OPT?")))

    @property
    def max_power_dbm(self) -> float:
        """The configured hard RF limit (dBm)."""
        return self._max_power_dbm

    @property
    def frequency_range_hz(self) -> tuple[float, float]:
        """(9 kHz, option ceiling) for this unit."""
        return N5183B_MIN_FREQUENCY_HZ, frequency_ceiling_hz(self._options)

    @property
    def power_range_dbm(self) -> tuple[float, float]:
        """The settable level range for this unit's options (before the user limit)."""
        return power_range_dbm(self._options)

    def external_reference_locked(self) -> bool:
        """True when the generator runs on the external 10 MHz reference and is locked to it."""
        return self.reference_source == "EXT" and self.reference_locked

    def errors(self) -> list[tuple[int, str]]:
        """Drain the SCPI error queue: every (code, text) until ``+0,"No error"``."""
        drained: list[tuple[int, str]] = []
        for _ in range(_MAX_ERROR_READS):
            reply = self.query("SYST:ERR?")
            try:
                code, text = parse_error_entry(reply)
            except ValueError:
                raise BadReply(
                    "cannot parse the error queue entry",
                    instrument=self.name,
                    command="SYST:ERR?",
                    reply=reply,
                ) from None
            if code == 0:
                return drained
            drained.append((code, text))
        raise BadReply(
            f"error queue still not empty after {_MAX_ERROR_READS} reads",
            instrument=self.name,
            command="SYST:ERR?",
        )

    # ------------------------------------------------------------------ hooks

    def wait_complete(self) -> None:
        """Block until pending operations finish: ``*OPC?`` answers 1 (IEEE 488.2, 10.19)."""
        reply = self.query("*OPC?")
        if reply.strip() not in ("1", "+1"):
            raise BadReply(
                "expected 1 from *OPC?", instrument=self.name, command="*OPC?", reply=reply
            )

    def _after_set(self, command: str) -> None:
        if command.startswith(_SETTLING_COMMANDS):
            self.wait_complete()
        self._raise_on_errors(command)

    def _raise_on_errors(self, command: str) -> None:
        drained = self.errors()
        if drained:
            text = "; ".join(f'{code:+d},"{msg}"' for code, msg in drained)
            exc = CommandRejected(
                f"instrument reported {len(drained)} error(s)",
                instrument=self.name,
                command=command,
                reply=text,
            )
            exc.errors = drained  # type: ignore[attr-defined]
            raise exc

    def _rf_off_confirmed(self) -> None:
        discard = getattr(self.transport, "discard_input", None)
        if callable(discard):
            discard()
        # straight to the transport: this also runs for a closed driver (atexit retry)
        log.debug("%s << OUTP:STAT OFF", self.name)
        self.transport.write("OUTP:STAT OFF")
        reply = self.transport.query("OUTP:STAT?")
        log.debug("%s >> %s (OUTP:STAT?)", self.name, reply)
        try:
            on = parse_bool(reply)
        except ValueError:
            raise BadReply(
                "cannot parse the RF state",
                instrument=self.name,
                command="OUTP:STAT?",
                reply=reply,
            ) from None
        if on:
            raise InstrumentError(
                "RF still reported ON after OUTP:STAT OFF",
                instrument=self.name,
                command="OUTP:STAT?",
                reply=reply,
            )
        _rf_confirmed_off_at(self.transport.resource, self)

    def _make_safe(self) -> None:
        """RF off and confirmed; over a fresh connection if the link is dead. Else raise.
        Nothing for an instrument that identified as something else: it was never touched."""
        if self._foreign:
            return
        failure: InstrumentError | None = None
        for _ in range(2):
            try:
                self._rf_off_confirmed()
                self.rf_state_unknown = False
                return
            except InstrumentError as exc:
                failure = exc
                if isinstance(exc, InstrumentDisconnected):
                    break
        reopen = getattr(self.transport, "reopen", None)
        if callable(reopen):
            try:
                reopen()
                self._rf_off_confirmed()
                self.rf_state_unknown = False
                log.warning("%s: RF turned off over a fresh connection (%s)", self.name, failure)
                return
            except InstrumentError as exc:
                failure = exc
        self.rf_state_unknown = True
        log.error("%s: could not confirm RF OFF: %s", self.name, failure)
        raise RfOffNotConfirmed(
            f"RF output may still be ON: OUTP:STAT OFF not confirmed ({failure})",
            instrument=self.name,
            command="OUTP:STAT OFF",
        ) from failure

    def _retry_rf_off(self) -> None:
        """For a closed generator whose RF-off was not confirmed: reconnect, RF off, release."""
        if not self.rf_state_unknown:
            return
        reopen = getattr(self.transport, "reopen", None)
        if not callable(reopen):
            raise RfOffNotConfirmed(
                "RF output may still be ON and the transport cannot reconnect",
                instrument=self.name,
                command="OUTP:STAT OFF",
            )
        try:
            reopen()
            self._rf_off_confirmed()
            self.rf_state_unknown = False
            with _REGISTRY_LOCK:
                _OPEN_GENERATORS.discard(self)
        finally:
            try:
                self.transport.close()
            except InstrumentError as exc:
                log.warning("%s: error while closing: %s", self.name, exc)

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        """RF off (confirmed), then release the transport. Raises RfOffNotConfirmed if unsure."""
        try:
            super().close()
        finally:
            if not self.rf_state_unknown:
                with _REGISTRY_LOCK:
                    _OPEN_GENERATORS.discard(self)

    def __enter__(self) -> KeysightMXG:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        try:
            self.close()
        except RfOffNotConfirmed as rf_exc:
            if exc is None or isinstance(exc, Exception):
                raise
            # KeyboardInterrupt / SystemExit: keep stopping the program, but say so.
            exc.add_note(str(rf_exc))
