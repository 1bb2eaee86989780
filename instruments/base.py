"""What every mmsense instrument driver shares.

* Typed errors (:class:`InstrumentError` and subclasses) carrying the instrument, the command
  and what came back, so the campaign runner can decide what is safe to retry.
* :class:`Instrument`: the lifecycle every driver has, whatever its link -- open, ``close()``
  (always making the instrument safe first), ``make_safe()``, ``identify()``, ``snapshot()``
  (a QCoDeS-style record of identity and present settings, for the run manifest), context
  manager -- and the one RF-off-at-exit registry: an instrument whose class says it
  ``radiates`` is tracked while open and made safe at interpreter exit (:mod:`atexit`) and on
  SIGTERM in a program that has no SIGTERM handler of its own.
* :class:`Transport`: the byte/line link to an instrument (VISA, serial port, TCP socket),
  kept apart from the instrument's command set. Every call has a timeout.
* :class:`TextInstrument`: an instrument driven by text commands over one :class:`Transport`,
  with debug logging of every command, and :class:`Control`, a descriptor that turns one line
  of a declarative table into a validated, logged, read-back property (in the style of
  PyMeasure's ``Instrument.control`` and QCoDeS parameters)::

      class Source(TextInstrument):
          frequency_hz = Control("FREQ?", "FREQ {:.3f}", parse=float,
                                 validator=in_range(9e3, 40e9, "Hz"), doc="CW frequency")

Drivers that are not text-based (UHD, NI-RFSA/RFSG sessions, an SPI bridge) derive from
:class:`Instrument` directly and release their own link in ``_release``.
"""

from __future__ import annotations

import atexit
import logging
import math
import os
import signal
import threading
from collections.abc import Callable
from typing import Any, ClassVar, Protocol, Self, runtime_checkable

log = logging.getLogger("mmsense.instruments")


# --------------------------------------------------------------------------- errors


class InstrumentError(Exception):
    """A fault reported by, or while talking to, an instrument.

    ``instrument`` names the instrument (its config name or resource), ``command`` is what was
    sent (None when the fault is not tied to one command), ``reply`` is what came back (None for
    silence).
    """

    retryable: bool = False  # the campaign runner may retry the step that raised this

    def __init__(
        self,
        message: str,
        *,
        instrument: str = "?",
        command: str | None = None,
        reply: str | None = None,
    ):
        self.message = message
        self.instrument = instrument
        self.command = command
        self.reply = reply
        super().__init__(self._render())

    def _render(self) -> str:
        text = f"{self.instrument}: {self.message}"
        if self.command is not None:
            text += f" [command {self.command!r}]"
        if self.reply is not None:
            text += f" [reply {self.reply!r}]"
        return text

    def relabel(self, instrument: str) -> InstrumentError:
        """Name the instrument by its role (e.g. ``lo_tx``) instead of the link's address; the
        address stays in the message. Returns self, for ``raise exc.relabel(name)``."""
        if instrument != self.instrument:
            if self.instrument not in ("?", ""):
                self.message = f"{self.message} (at {self.instrument})"
            self.instrument = instrument
            self.args = (self._render(),)
        return self

    def __str__(self) -> str:
        return self._render()

    def to_record(self) -> dict[str, Any]:
        """A JSON-ready description, as recorded in a run's manifest."""
        return {
            "type": type(self).__name__,
            "instrument": self.instrument,
            "command": self.command,
            "reply": self.reply,
            "message": self.message,
        }


class InstrumentTimeout(InstrumentError):
    """No (complete) reply within the call's timeout, or a move that did not arrive in time."""

    retryable = True


class InstrumentDisconnected(InstrumentError):
    """The link to the instrument is gone (socket closed, device unplugged, peer lost)."""

    retryable = True


class CommandRejected(InstrumentError):
    """The instrument refused a command (SCPI error queue, '?>' from a rotator, RPRT < 0)."""


class BadReply(InstrumentError):
    """A reply arrived but could not be understood (garbage, wrong format)."""

    retryable = True


class SafetyLimitError(InstrumentError):
    """A request would exceed a configured hard limit (RF power, soft angle limits).

    Raised *before* anything is sent to the instrument.
    """


class StreamError(InstrumentError):
    """An SDR stream lost samples (overflow, underflow, late command, sequence error)."""

    retryable = True


class DriverNotAvailable(InstrumentError):
    """The vendor library or runtime a driver needs is not installed."""


class RfOffNotConfirmed(InstrumentError):
    """RF output could not be confirmed OFF: treat the output as live until checked by hand."""


# --------------------------------------------------------------------------- transport


@runtime_checkable
class Transport(Protocol):
    """A line-oriented link to one instrument. Implementations raise InstrumentError subclasses.

    ``write`` sends one command (the transport adds the terminator); ``read`` returns one reply
    line without terminator; ``query`` is write + read. ``timeout_s`` bounds every call.
    """

    resource: str
    timeout_s: float

    def write(self, command: str) -> None: ...

    def read(self) -> str: ...

    def query(self, command: str) -> str: ...

    def close(self) -> None: ...


# --------------------------------------------------------------------------- validators

Validator = Callable[["TextInstrument", Any], Any]


def in_range(low: float, high: float, unit: str = "") -> Validator:
    """Accept a finite number in [low, high]; returns it as float."""

    def check(inst: TextInstrument, value: Any) -> float:
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"expected a number, got {value!r}") from None
        if not math.isfinite(v) or not (low <= v <= high):
            raise ValueError(f"{value!r} outside [{low:g}, {high:g}] {unit}".rstrip())
        return v

    return check


def strict_bool(inst: TextInstrument, value: Any) -> bool:
    """Accept only a real bool (so that ``rf_enabled = "off"`` is an error, not True)."""
    if not isinstance(value, bool):
        raise ValueError(f"expected True or False, got {value!r}")
    return value


def parse_bool(reply: str) -> bool:
    """Parse SCPI-style booleans: 1/0, ON/OFF."""
    r = reply.strip().upper()
    if r in ("1", "ON", "+1"):
        return True
    if r in ("0", "OFF", "+0"):
        return False
    raise ValueError(f"not a boolean reply: {reply!r}")


# --------------------------------------------------------------------------- controls


class Control:
    """One instrument setting in a driver's declarative command table.

    Reading the attribute sends ``get_cmd`` and parses the reply with ``parse`` (so a read is
    always what the instrument holds, never a cache). Assigning validates the value with
    ``validator`` (which may consult the instrument, e.g. an option-dependent ceiling), formats
    it into ``set_cmd`` with ``format``, sends it, and calls the instrument's ``_after_set``
    hook (e.g. draining an error queue). A ``None`` command makes the control read- or
    write-only.
    """

    def __init__(
        self,
        get_cmd: str | None,
        set_cmd: str | None = None,
        *,
        parse: Callable[[str], Any] = str,
        format: Callable[[Any], Any] = lambda v: v,
        validator: Validator | None = None,
        doc: str = "",
    ):
        self.get_cmd = get_cmd
        self.set_cmd = set_cmd
        self.parse = parse
        self.format = format
        self.validator = validator
        self.name = "?"
        self.__doc__ = doc

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, inst: TextInstrument | None, owner: type | None = None) -> Any:
        if inst is None:
            return self
        if self.get_cmd is None:
            raise AttributeError(f"{type(inst).__name__}.{self.name} is write-only")
        reply = inst.query(self.get_cmd)
        try:
            return self.parse(reply)
        except (TypeError, ValueError) as exc:
            raise BadReply(
                f"cannot parse {self.name}: {exc}",
                instrument=inst.name,
                command=self.get_cmd,
                reply=reply,
            ) from None

    def __set__(self, inst: TextInstrument, value: Any) -> None:
        if self.set_cmd is None:
            raise AttributeError(f"{type(inst).__name__}.{self.name} is read-only")
        if self.validator is not None:
            try:
                value = self.validator(inst, value)
            except ValueError as exc:
                raise ValueError(f"{inst.name}: {self.name}: {exc}") from None
        command = self.set_cmd.format(self.format(value))
        inst.write(command)
        inst._after_set(command)


# --------------------------------------------------------------------------- RF-off registry

_RF_SOURCES: set[Instrument] = set()  # strong refs: an unclosed RF source must stay reachable
_RF_LOCK = threading.RLock()  # re-entrant: the SIGTERM handler may take it
_SIGTERM_INSTALLED = False


def make_all_rf_sources_safe() -> list[str]:
    """Close every radiating instrument not yet closed (RF off) and retry unconfirmed RF-offs.

    Registered with :mod:`atexit` (and run on SIGTERM, see :func:`_install_sigterm_handler`).
    Never raises; returns the names whose RF state could not be confirmed off (each also logged
    as an error). An instrument whose RF-off was not confirmed is not reported once another
    connection to the same resource has confirmed RF off since (:func:`rf_confirmed_off`).
    """
    with _RF_LOCK:
        sources = list(_RF_SOURCES)
    unconfirmed = []
    for inst in sources:
        with _RF_LOCK:
            if inst not in _RF_SOURCES:  # covered by another connection meanwhile
                continue
        try:
            if inst.closed:
                inst._retry_make_safe()
            else:
                inst.close()
        except BaseException as exc:  # at exit nothing may escape; report and carry on
            log.error("%s: RF may still be ON at exit: %s", inst.name, exc)
            unconfirmed.append(inst.name)
    return unconfirmed


atexit.register(make_all_rf_sources_safe)


def _track_rf_source(inst: Instrument) -> None:
    # atexit runs handlers last-registered-first, and libraries register their own when their
    # first session opens (pyvisa closes its ResourceManager): stay last, so RF goes off first
    atexit.unregister(make_all_rf_sources_safe)
    atexit.register(make_all_rf_sources_safe)
    with _RF_LOCK:
        _RF_SOURCES.add(inst)
    _install_sigterm_handler()


def _untrack_rf_source(inst: Instrument) -> None:
    with _RF_LOCK:
        _RF_SOURCES.discard(inst)


def rf_confirmed_off(by: Instrument) -> None:
    """``by`` confirmed RF off at its resource: earlier, closed driver objects of the same
    instrument whose own RF-off failed (a lost link) no longer stand for a live output."""
    with _RF_LOCK:
        for inst in list(_RF_SOURCES):
            if inst is not by and inst.closed and inst.resource == by.resource:
                inst.rf_state_unknown = False
                _RF_SOURCES.discard(inst)


def _on_sigterm(signum: int, frame: Any) -> None:
    """SIGTERM with no handler of the program's own: RF off on every open source, then die
    of SIGTERM as the default action would (same exit status)."""
    make_all_rf_sources_safe()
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


# --------------------------------------------------------------------------- instrument


class Instrument:
    """Lifecycle base of every driver: a named instrument at one resource, whatever its link.

    Subclasses override ``identify``, ``_make_safe`` (RF off, motion stopped), ``_release``
    (give the link back) and ``settings`` (the present settings, for :meth:`snapshot`).
    ``close()`` always calls ``_make_safe()`` first, whatever state the instrument is in.
    A class with ``radiates = True`` is kept in the RF-off registry from construction until it
    is closed with its RF state confirmed (``rf_state_unknown`` False).
    """

    radiates: ClassVar[bool] = False

    def __init__(self, *, name: str, resource: str):
        self.name = name
        self.resource = resource
        self._closed = False
        self.rf_state_unknown = False  # True when a make-safe could not confirm RF off
        if self.radiates:
            _track_rf_source(self)

    def _check_open(self, command: str) -> None:
        if self._closed:
            raise InstrumentDisconnected(
                "instrument is closed", instrument=self.name, command=command
            )

    # -- hooks
    def _make_safe(self) -> None:
        """Put the instrument in a safe state (RF off, motion stopped). Default: nothing."""

    def _release(self) -> None:
        """Give the link back (sessions, transport). Default: nothing."""

    def _retry_make_safe(self) -> None:
        """For a closed instrument whose RF-off was not confirmed: reconnect and make it safe
        (the RF-off registry calls this at exit). Default: no way to reconnect."""
        if not self.rf_state_unknown:
            _untrack_rf_source(self)
            return
        raise RfOffNotConfirmed(
            "RF output may still be ON and the driver cannot reconnect", instrument=self.name
        )

    def _abandon(self) -> None:
        """Construction failed before the instrument could be reached: mark it closed and
        forget it (nothing can be made safe, nothing was turned on)."""
        self._closed = True
        _untrack_rf_source(self)

    # -- identity and settings
    def identify(self) -> str:
        """The instrument's identity string (``*IDN?`` for SCPI instruments)."""
        raise NotImplementedError

    def settings(self) -> dict[str, Any]:
        """The instrument's present settings, JSON-ready (read from it where it can say)."""
        return {}

    def snapshot(self) -> dict[str, Any]:
        """A QCoDeS-style snapshot for the run manifest: driver, name, resource, identity and
        present settings; a failure to read them is recorded, not raised."""
        cls = type(self)
        snap: dict[str, Any] = {
            "driver": f"{cls.__module__}.{cls.__qualname__}",
            "name": self.name,
            "resource": self.resource,
        }
        for key, read in (("identity", self.identify), ("settings", self.settings)):
            try:
                snap[key] = read()
            except InstrumentError as exc:
                snap[key] = None
                snap.setdefault("errors", []).append(exc.to_record())
        return snap

    # -- lifecycle
    def make_safe(self) -> None:
        """Put the instrument in its safe state now (RF off, motion stopped), staying open."""
        self._check_open("(make safe)")
        self._make_safe()

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Make the instrument safe and release its link. Safe to call twice. Raises what
        ``_make_safe`` raised (e.g. :class:`RfOffNotConfirmed`) after releasing the link."""
        if self._closed:
            return
        try:
            self._make_safe()
        finally:
            self._closed = True
            try:
                self._release()
            except InstrumentError as exc:  # the link may already be gone
                log.warning("%s: error while closing: %s", self.name, exc)
            finally:
                if not self.rf_state_unknown:
                    _untrack_rf_source(self)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        """Close; a failure to make it safe replaces an ``Exception`` being raised in the block
        (which becomes its context), while a ``KeyboardInterrupt``/``SystemExit`` keeps
        propagating with the failure attached as a note, so Ctrl-C still stops the program."""
        try:
            self.close()
        except InstrumentError as close_exc:
            if exc is None or isinstance(exc, Exception):
                raise
            exc.add_note(f"{self.name}: while making it safe: {close_exc}")

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name}>"


class TextInstrument(Instrument):
    """An instrument driven by text commands over one :class:`Transport`.

    Subclasses define their command table with :class:`Control` attributes and override
    ``identify``, ``_after_set`` and ``_make_safe`` where the instrument needs it;
    :meth:`settings` reads every readable :class:`Control` of the table.
    """

    def __init__(self, transport: Transport, *, name: str | None = None):
        self.transport = transport
        super().__init__(name=name or transport.resource, resource=transport.resource)

    # -- command layer, logged
    def write(self, command: str) -> None:
        self._check_open(command)
        log.debug("%s << %s", self.name, command)
        try:
            self.transport.write(command)
        except InstrumentError as exc:
            raise exc.relabel(self.name) from exc.__cause__

    def query(self, command: str) -> str:
        self._check_open(command)
        log.debug("%s << %s", self.name, command)
        try:
            reply = self.transport.query(command)
        except InstrumentError as exc:
            raise exc.relabel(self.name) from exc.__cause__
        log.debug("%s >> %s", self.name, reply)
        return reply

    def _after_set(self, command: str) -> None:
        """Hook run after every Control assignment (default: nothing)."""

    def _release(self) -> None:
        self.transport.close()

    def settings(self) -> dict[str, Any]:
        """Every readable :class:`Control` of the command table, as the instrument holds it."""
        names = {
            name
            for klass in type(self).__mro__
            for name, attr in vars(klass).items()
            if isinstance(attr, Control) and attr.get_cmd is not None
        }
        return {name: getattr(self, name) for name in sorted(names)}
