"""What every SCPI signal generator driver shares: RF-safe open, error queue, hard power limit.

A signal generator in mmsense is a source of real RF power (an LO into a mixer and then an
antenna), so its driver treats power as a hard safety limit, not as a validator.
:class:`ScpiSignalGenerator` holds the sequence and the checks; a model's driver
(:mod:`instruments.siggen` for the Keysight MXG, :mod:`instruments.smb100b` for the R&S
SMB100B) supplies its command strings, option tables and the commands of its own user power
limit:

* when the driver opens, it identifies the instrument (``*IDN?``) before anything else: an
  answer that is not the expected model (another instrument, a web server at that address) is
  refused with :class:`BadReply` naming what answered, and is sent nothing more. Then ``*CLS``,
  the error queue drained, RF switched off (one left ON is logged as a warning), the options
  read (``*OPT?``), ``max_power_dbm`` checked against the settable range, programmed into the
  instrument's own user power limit (rounded *down* to the 0.01 dB wire resolution) and read
  back, and the present level checked against it;
* the limit is re-verified (and re-applied if it was lost, e.g. after a front-panel preset)
  every time RF is switched on; ``power_dbm = x`` above ``max_power_dbm`` raises
  :class:`SafetyLimitError` before anything is sent;
* every setting is followed by draining the SCPI error queue (``SYST:ERR?`` until code 0);
  any error raises :class:`CommandRejected` carrying every drained entry; frequency changes are
  synchronised with ``*OPC?`` (IEEE 488.2, 10.19) so the synthesiser has settled;
* RF is off (``OUTP:STAT OFF``, read back with ``OUTP:STAT?``) after :meth:`close`, after any
  exception inside a ``with`` block, and at interpreter exit or SIGTERM (the RF-off registry of
  :mod:`instruments.base`). If RF-off cannot be confirmed -- the link is dead and a fresh
  connection fails too, or the instrument still reports ON -- the transport is released anyway,
  ``rf_state_unknown`` stays True and :class:`RfOffNotConfirmed` is raised (after logging an
  error): the caller must learn that RF may still be on. Not covered, because no code runs:
  SIGKILL, ``os._exit``, a crash of the interpreter, power loss of the controlling computer
  (the next driver that opens the generator switches RF off).
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Iterable, Mapping
from re import Pattern
from typing import Any, ClassVar

from instruments.base import (
    BadReply,
    CommandRejected,
    Control,
    InstrumentDisconnected,
    InstrumentError,
    RfOffNotConfirmed,
    SafetyLimitError,
    TextInstrument,
    Transport,
    parse_bool,
    rf_confirmed_off,
    strict_bool,
)
from instruments.checks import finite
from instruments.visa_transport import VisaTransport

log = logging.getLogger("mmsense.instruments.siggen")

POWER_STEP_DB = 0.01  # resolution used on the wire ("{:.2f}")
LIMIT_TOLERANCE_DB = 0.005  # half the wire resolution, for read-back comparisons
_ERROR_ENTRY = re.compile(r'^\s*([+-]?\d+)\s*,\s*"(.*)"\s*$')
_MAX_ERROR_READS = 64  # more than any SCPI error queue holds


def parse_error_entry(reply: str) -> tuple[int, str]:
    """Parse one ``SYST:ERR?`` reply (``-222,"Data out of range"``) into (code, text)."""
    m = _ERROR_ENTRY.match(reply)
    if m is None:
        raise ValueError(f'not an SCPI error entry (expected <code>,"<text>"): {reply!r}')
    return int(m.group(1)), m.group(2)


def parse_options(reply: str) -> frozenset[str]:
    """Parse a ``*OPT?`` reply (``"1E1,1EA,520,UNT"``; optionally quoted) into option codes."""
    text = reply.strip().strip('"')
    return frozenset(o.strip().upper() for o in text.split(",") if o.strip())


def parse_reference_source(reply: str) -> str:
    """A ``ROSC:SOUR?`` reply as ``"INT"`` or ``"EXT"`` (short or long form)."""
    r = reply.strip().upper()
    if r.startswith("INT"):
        return "INT"
    if r.startswith("EXT"):
        return "EXT"
    raise ValueError(f"expected INT or EXT, got {reply!r}")


def on_off(value: bool) -> str:
    return "ON" if value else "OFF"


def check_frequency(inst: ScpiSignalGenerator, value: Any) -> float:
    """Validator of ``frequency_hz``: a number in the unit's frequency range."""
    v = finite("frequency_hz", value, "Hz")
    low, high = inst.frequency_range_hz
    if not (low <= v <= high):
        raise ValueError(
            f"{v:g} Hz outside [{low:g}, {high:g}] Hz (options {sorted(inst._options)})"
        )
    return v


def check_power(inst: ScpiSignalGenerator, value: Any) -> float:
    """Validator of ``power_dbm``: above the hard limit is a SafetyLimitError, nothing sent."""
    v = finite("power_dbm", value, "dBm")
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


def check_rf(inst: ScpiSignalGenerator, value: Any) -> bool:
    """Validator of ``rf_enabled``: switching on first re-verifies the user power limit."""
    on = strict_bool(inst, value)
    if on:
        inst._ensure_power_limit()
    return on


class ScpiSignalGenerator(TextInstrument):
    """An RF-safe SCPI signal generator over VISA; a model's driver fills in the class table.

    ``resource`` is a VISA resource string; ``visa_library`` the pyvisa backend (``"@py"``, or
    ``"path/model.yaml@sim"``). ``max_power_dbm`` is mandatory: there is no default RF limit.
    ``transport`` replaces the VISA transport (tests, other links); it must implement
    :class:`~instruments.base.Transport`. The ``frequency_hz``, ``power_dbm`` and
    ``rf_enabled`` controls are shared; subclasses set the class attributes below, add their
    own controls (reference, modulation) and implement the hooks ``power_range_dbm``,
    ``_program_power_limit``, ``_read_power_limit`` and ``use_external_reference``.
    """

    radiates = True
    FAMILY: ClassVar[str] = "?"  # e.g. "Keysight MXG/EXG signal generator"
    MODEL: ClassVar[Pattern[str]] = re.compile(r"^$")  # the *IDN? model field it accepts
    MODEL_EXAMPLE: ClassVar[str] = "?"  # a model name, for the error message
    RF_STATE: ClassVar[str] = "OUTP:STAT"
    # settings followed by *OPC?: a CW frequency change, after which the synthesiser settles
    SETTLING_COMMANDS: ClassVar[tuple[str, ...]] = ("SOUR:FREQ:CW ",)
    LIMIT_QUERY: ClassVar[str] = "?"  # the query that reads the user power limit back
    FREQUENCY_OPTIONS: ClassVar[Mapping[str, float]] = {}  # *OPT? code -> CW ceiling (Hz)
    MIN_FREQUENCY_HZ: ClassVar[float] = 0.0

    # the SCPI-1999 SOURce/OUTPut forms both families accept (short forms on the wire)
    frequency_hz = Control(
        "SOUR:FREQ:CW?",
        "SOUR:FREQ:CW {:.3f}",
        parse=float,
        validator=check_frequency,
        doc="CW output frequency in Hz (the unit's lowest .. the frequency option's ceiling).",
    )
    power_dbm = Control(
        "SOUR:POW:LEV:IMM:AMPL?",
        "SOUR:POW:LEV:IMM:AMPL {:.2f}",
        parse=float,
        validator=check_power,
        doc="Output level in dBm; above max_power_dbm raises SafetyLimitError before sending.",
    )
    rf_enabled = Control(
        "OUTP:STAT?",
        "OUTP:STAT {}",
        parse=parse_bool,
        format=on_off,
        validator=check_rf,
        doc="RF output on/off; switching on first re-verifies the user power limit.",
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
            limit = finite("max_power_dbm", max_power_dbm, "dBm")
        except ValueError as exc:
            raise ValueError(f"{type(self).__name__}({resource!r}): {exc}") from None
        if transport is None:
            transport = VisaTransport(resource, visa_library=visa_library, timeout_s=timeout_s)
        elif not isinstance(transport, Transport):
            raise TypeError(
                f"transport must implement instruments.base.Transport, got {type(transport)!r}"
            )
        self._max_power_dbm = limit
        # programmed limit rounded down to the wire resolution, never above the configured one
        self._programmed_limit_dbm = math.floor(limit / POWER_STEP_DB + 1e-6) * POWER_STEP_DB
        self._options: frozenset[str] = frozenset()
        self._idn = ""
        self._foreign = False  # something answered *IDN? that is not this model: never touched
        super().__init__(transport, name=name or resource)
        try:
            self._open_sequence()
        except BaseException as exc:
            try:
                self.close()
            except RfOffNotConfirmed as rf_exc:
                exc.add_note(f"and while giving up: {rf_exc}")
            raise

    # ------------------------------------------------------------------ model hooks

    def _check_options(self, options: set[str]) -> None:
        """Raise ValueError when ``options`` hold no frequency option of the model."""
        option_ceiling_hz(options, self.FREQUENCY_OPTIONS)

    @property
    def frequency_range_hz(self) -> tuple[float, float]:
        """(lowest, option ceiling) CW frequency of this unit."""
        return self.MIN_FREQUENCY_HZ, option_ceiling_hz(self._options, self.FREQUENCY_OPTIONS)

    @property
    def power_range_dbm(self) -> tuple[float, float]:
        """The settable level range for this unit's options (before the user limit)."""
        raise NotImplementedError

    def _program_power_limit(self, limit_dbm: float) -> None:
        """Send the commands that set and enable the instrument's user power limit."""
        raise NotImplementedError

    def _read_power_limit(self) -> tuple[float, bool, str]:
        """(limit in dBm, whether it is in force, the raw replies) read from the instrument."""
        raise NotImplementedError

    def use_external_reference(self, external: bool) -> None:
        """Run on the external 10 MHz reference (True) or on the internal one (False)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ open

    def _open_sequence(self) -> None:
        self._identify_model()
        self.write("*CLS")
        self.errors()
        # a generator left ON (a program killed with SIGKILL, a front-panel user) goes off now
        was_on = self.query(f"{self.RF_STATE}?").strip().upper() in ("1", "ON")
        self._rf_off_confirmed()
        if was_on:
            log.warning("%s: RF was ON when the driver opened it: switched off", self.name)
        options = self.options()
        try:
            self._check_options(options)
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

    def _identify_model(self) -> None:
        # identify first: anything else sent to what may not be this model (a web server,
        # another instrument) would only bury the real problem under its consequences
        try:
            idn = self.identify()
        except BadReply as exc:  # an answer, but not text: not a SCPI instrument
            self._foreign = True
            raise BadReply(
                f"not a {self.FAMILY}: *IDN? was answered with something that is not text",
                instrument=self.name,
                command="*IDN?",
                reply=exc.reply,
            ) from None
        fields = [f.strip() for f in idn.split(",")]
        if len(fields) < 2 or not self.MODEL.match(fields[1].upper()):
            self._foreign = True
            raise BadReply(
                f"not a {self.FAMILY} (expected a model like {self.MODEL_EXAMPLE}); "
                "is the resource string the LO's?",
                instrument=self.name,
                command="*IDN?",
                reply=idn[:200],
            )
        self._idn = idn

    def _apply_power_limit(self) -> None:
        self._program_power_limit(self._programmed_limit_dbm)
        self._verify_power_limit()

    def _set_checked(self, command: str) -> None:
        """Send one setting and raise on any error it left in the queue."""
        self.write(command)
        self._raise_on_errors(command)

    def _verify_power_limit(self) -> None:
        programmed, enabled, replies = self._read_power_limit()
        if not enabled or abs(programmed - self._programmed_limit_dbm) > LIMIT_TOLERANCE_DB:
            raise SafetyLimitError(
                f"the instrument's user power limit is not in place (limit {programmed:g} dBm, "
                f"enabled={enabled}; expected {self._programmed_limit_dbm:.2f} dBm, enabled)",
                instrument=self.name,
                command=self.LIMIT_QUERY,
                reply=replies,
            )

    def _query_parsed(self, command: str, parse: Any, what: str) -> Any:
        reply = self.query(command)
        try:
            return parse(reply), reply
        except ValueError:
            raise BadReply(
                f"cannot parse {what}", instrument=self.name, command=command, reply=reply
            ) from None

    def _check_present_power(self) -> None:
        power = self.power_dbm
        if power > self._programmed_limit_dbm + LIMIT_TOLERANCE_DB:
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
        """The installed options (``*OPT?``)."""
        return set(parse_options(self.query("*OPT?")))

    @property
    def max_power_dbm(self) -> float:
        """The configured hard RF limit (dBm)."""
        return self._max_power_dbm

    def errors(self) -> list[tuple[int, str]]:
        """Drain the SCPI error queue: every (code, text) until code 0 ("No error")."""
        drained: list[tuple[int, str]] = []
        for _ in range(_MAX_ERROR_READS):
            code, text = self._query_parsed(
                "SYST:ERR?", parse_error_entry, "the error queue entry"
            )[0]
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
        if command.startswith(self.SETTLING_COMMANDS):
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

    # ------------------------------------------------------------------ RF off

    def _rf_off_confirmed(self) -> None:
        discard = getattr(self.transport, "discard_input", None)
        if callable(discard):
            discard()
        # straight to the transport: this also runs for a closed driver (atexit retry)
        log.debug("%s << %s OFF", self.name, self.RF_STATE)
        self.transport.write(f"{self.RF_STATE} OFF")
        reply = self.transport.query(f"{self.RF_STATE}?")
        log.debug("%s >> %s (%s?)", self.name, reply, self.RF_STATE)
        try:
            on = parse_bool(reply)
        except ValueError:
            raise BadReply(
                "cannot parse the RF state",
                instrument=self.name,
                command=f"{self.RF_STATE}?",
                reply=reply,
            ) from None
        if on:
            raise InstrumentError(
                f"RF still reported ON after {self.RF_STATE} OFF",
                instrument=self.name,
                command=f"{self.RF_STATE}?",
                reply=reply,
            )
        rf_confirmed_off(self)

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
            f"RF output may still be ON: {self.RF_STATE} OFF not confirmed ({failure})",
            instrument=self.name,
            command=f"{self.RF_STATE} OFF",
        ) from failure

    def _retry_make_safe(self) -> None:
        """For a closed generator whose RF-off was not confirmed: reconnect, RF off, release."""
        reopen = getattr(self.transport, "reopen", None)
        if not self.rf_state_unknown or not callable(reopen):
            super()._retry_make_safe()
            return
        try:
            reopen()
            self._rf_off_confirmed()
            self.rf_state_unknown = False
            super()._retry_make_safe()
        finally:
            try:
                self.transport.close()
            except InstrumentError as exc:
                log.warning("%s: error while closing: %s", self.name, exc)


def option_ceiling_hz(options: Iterable[str] | str, table: Mapping[str, float]) -> float:
    """The CW frequency ceiling bought by the frequency option (a key of ``table``) among
    ``options``; ValueError names the options expected."""
    found = [table[o] for o in normalise_options(options) if o in table]
    if not found:
        raise ValueError(
            f"no frequency option among {sorted(normalise_options(options))}; expected one of "
            f"{sorted(table)}"
        )
    return max(found)


def normalise_options(options: Iterable[str] | str) -> set[str]:
    """Option codes as a set of upper-case strings (a ``*OPT?`` reply is parsed first)."""
    if isinstance(options, str):
        options = parse_options(options)
    return {str(o).strip().upper() for o in options}
