"""The SCPI side of a simulated instrument: grammar, error queue, faults -- no transport.

:class:`SimulatedScpiInstrument` interprets SCPI program messages exactly as a driver sends
them to a real instrument (``sims.scpi_server`` puts it behind a raw socket or HiSLIP); a
model's simulator (:mod:`sims.siggen_sim`, :mod:`sims.smb100b_sim`) subclasses it with its
state and its command tree. The SCPI-1999 grammar rules a driver can trip over:

* headers in short or long form, any case, optional nodes omitted or given
  (``FREQ``, ``SOUR:FREQ:CW``, ``:FREQuency:CW``), a leading ``:`` for the root, ``?`` queries;
* several program message units in one line separated by ``;``, a following unit without a
  leading ``:`` being resolved at the level of the previous header (SCPI-1999 Vol. 1, 6.2.4);
* numeric parameters in NR1/NR2/NR3 form with unit suffixes and multipliers (``28 GHz``,
  ``2.45E10``, ``100 MHZ`` -- in SCPI ``MHZ`` means megahertz), ``MIN``/``MAX``/``DEF``;
  booleans ``ON|OFF|1|0``;
* the SCPI / IEEE 488.2 error queue (``SYST:ERR?``) with the standard codes and texts:
  -104 "Data type error", -109 "Missing parameter", -113 "Undefined header",
  -131 "Invalid suffix", -221 "Settings conflict", -222 "Data out of range",
  -224 "Illegal parameter value", -350 "Queue overflow"; code 0 "No error" when empty;
* the IEEE 488.2 common commands ``*IDN?``, ``*OPT?``, ``*RST``, ``*CLS``, ``*OPC``/``*OPC?``,
  ``*WAI``.

Other parts of the simulation read :attr:`SimulatedScpiInstrument.state` (a frozen snapshot,
thread-safe) or register callbacks in ``on_change``. Faults are injected with
:meth:`SimulatedScpiInstrument.inject` so every driver recovery path can be tested.
"""

from __future__ import annotations

import math
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, ClassVar

from sims.faults import check_fault

# --------------------------------------------------------------------------- SCPI errors

#: Standard SCPI error codes and texts (SCPI-1999 Vol. 2, chapter 21) used by the simulator.
SCPI_ERROR_TEXT: dict[int, str] = {
    0: "No error",
    -102: "Syntax error",
    -104: "Data type error",
    -108: "Parameter not allowed",
    -109: "Missing parameter",
    -113: "Undefined header",
    -131: "Invalid suffix",
    -200: "Execution error",
    -221: "Settings conflict",
    -222: "Data out of range",
    -224: "Illegal parameter value",
    -350: "Queue overflow",
}

#: Capacity of the error queue before -350 "Queue overflow" replaces the newest entry
#: (SCPI-1999 Vol. 2, 21.8; the capacity itself is a simulator choice).
ERROR_QUEUE_CAPACITY = 30


FAULTS = ("no_reply", "garbage", "scpi_error", "disconnect")
GARBAGE_REPLY = b"\xff\xfe\x80\x9f#\x00garbage\n"  # not ASCII, not a number; newline-terminated


class ScpiError(Exception):
    """An SCPI error raised while executing one program message unit (goes to the queue)."""

    def __init__(self, code: int, detail: str = "", *, text: str | None = None):
        self.code = code
        self.detail = detail
        self.text = text  # full text replacing the standard one (injected errors)
        super().__init__(self.entry)

    @property
    def entry(self) -> str:
        """The error-queue entry as ``SYST:ERR?`` returns it: ``-222,"Data out of range"``."""
        text = self.text
        if text is None:
            text = SCPI_ERROR_TEXT.get(self.code, "Unknown error")
        if self.detail:
            text += ";" + self.detail
        return f'{self.code:+d},"{text}"'


# --------------------------------------------------------------------------- header grammar


@dataclass(frozen=True)
class _Node:
    long: str  # upper-case long form, e.g. "FREQUENCY"
    short: str  # upper-case short form, e.g. "FREQ"
    optional: bool

    def accepts(self, token: str) -> bool:
        t = token.upper()
        return t == self.short or t == self.long


def _parse_pattern(pattern: str) -> tuple[_Node, ...]:
    """Parse SCPI notation like ``[:SOURce]:FREQuency[:CW]`` into nodes (short form = capitals)."""
    nodes = []
    for m in re.finditer(r"(\[)?:?([A-Za-z]+)\]?", pattern):
        word = m.group(2)
        short = "".join(c for c in word if c.isupper())
        nodes.append(_Node(word.upper(), short or word.upper(), bool(m.group(1))))
    return tuple(nodes)


def _match_nodes(nodes: tuple[_Node, ...], tokens: list[str]) -> bool:
    """True if the header tokens spell the pattern (optional nodes may be left out)."""
    if not nodes:
        return not tokens
    head, rest = nodes[0], nodes[1:]
    if tokens and head.accepts(tokens[0]) and _match_nodes(rest, tokens[1:]):
        return True
    return head.optional and _match_nodes(rest, tokens)


# --------------------------------------------------------------------------- parameter parsing

_NUMBER = re.compile(r"^([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-z]*)$")
FREQUENCY_SUFFIX = {"": 1.0, "HZ": 1.0, "KHZ": 1e3, "MHZ": 1e6, "GHZ": 1e9}
POWER_SUFFIX = {"": 1.0, "DBM": 1.0}


def parse_numeric(text: str, suffixes: dict[str, float], low: float, high: float) -> float:
    """Decode an SCPI <numeric_value> with optional suffix; MIN/MAX/DEF map to the range ends.

    Raises :class:`ScpiError` -104 (not a number), -131 (unknown suffix), -222 (outside
    [low, high]).
    """
    t = text.strip()
    keyword = t.upper()
    if keyword in ("MIN", "MINIMUM"):
        return low
    if keyword in ("MAX", "MAXIMUM"):
        return high
    m = _NUMBER.match(t)
    if m is None:
        raise ScpiError(-104)
    suffix = m.group(2).upper()
    if suffix not in suffixes:
        raise ScpiError(-131)
    value = float(m.group(1)) * suffixes[suffix]
    if not math.isfinite(value) or not (low <= value <= high):
        raise ScpiError(-222)
    return value


def parse_boolean(text: str) -> bool:
    """Decode an SCPI <Boolean>: ON|OFF, or a number rounded to an integer (non-zero = ON)."""
    t = text.strip().upper()
    if t == "ON":
        return True
    if t == "OFF":
        return False
    m = _NUMBER.match(t)
    if m is None or m.group(2):
        raise ScpiError(-224)
    return round(float(m.group(1))) != 0


def nr3(value: float) -> str:
    return f"{value:+.10E}"


def bool_reply(value: bool) -> str:
    return "1" if value else "0"


@dataclass(frozen=True)
class ExecutedCommand:
    """One program message unit the simulator executed (settings and queries, in order)."""

    command: str  # the pattern it matched, e.g. ":OUTPut[:STATe]"
    query: bool
    args: tuple[str, ...]
    accepted: bool  # False when it raised an SCPI error


@dataclass(frozen=True)
class SimReply:
    """What the transport must do after one received line."""

    text: str | None = None  # reply without terminator; None = nothing to send
    raw: bytes | None = None  # bytes to send verbatim (garbage fault), terminator included
    disconnect: bool = False  # drop the connection


Handler = Callable[[Any, list[str]], "str | None"]


@dataclass(frozen=True)
class _Command:
    name: str
    nodes: tuple[_Node, ...]
    setter: Handler | None
    getter: Handler | None


def state_query(field: str, render: Callable[[Any], str]) -> Handler:
    """A query handler that takes no parameters and answers one state field, rendered."""

    def query(self: Any, params: list[str]) -> str:
        self._none(params)
        return render(getattr(self._state, field))

    return query


def boolean_setting(field: str) -> Handler:
    """A setting handler that takes one boolean (``ON``/``OFF``/``1``/``0``) into a state field."""

    def setting(self: Any, params: list[str]) -> None:
        self._set(**{field: parse_boolean(self._one(params))})

    return setting


def command(pattern: str, setter: Handler | None, getter: Handler | None) -> _Command:
    """One entry of a command tree: SCPI notation (``[:SOURce]:FREQuency[:CW]``) and the
    handlers of its setting and its query (None: not accepted)."""
    return _Command(pattern, _parse_pattern(pattern), setter, getter)


class SimulatedScpiInstrument:
    """State, SCPI interpreter, error queue and fault injection of one simulated instrument.

    Subclasses pass their initial state (a frozen dataclass) to ``__init__``, set ``idn`` and
    ``options``, list their commands in ``TREE`` (with :func:`command`) and implement
    ``_reset`` (what ``*RST`` does).
    """

    TREE: ClassVar[tuple[_Command, ...]] = ()
    COMMON: ClassVar[dict[str, _Command]] = {}

    def __init__(self, state: Any):
        self.idn = "?"
        self.options: tuple[str, ...] = ()
        self._lock = threading.RLock()
        self._state = state
        self._errors: list[str] = []
        self._faults: dict[str, int] = {}
        self._injected_error = ScpiError(-200)
        self._log: list[str] = []
        self._executed: list[ExecutedCommand] = []
        #: Callbacks ``f(old, new)`` run after every state change (in the caller's thread).
        self.on_change: list[Callable[[Any, Any], None]] = []

    # ------------------------------------------------------------------ observation

    @property
    def state(self) -> Any:
        """A snapshot of the present state (safe to read from any thread)."""
        with self._lock:
            return self._state

    @property
    def command_log(self) -> list[str]:
        """Every line received, in order, as received (a copy)."""
        with self._lock:
            return list(self._log)

    @property
    def executed(self) -> list[ExecutedCommand]:
        """Every program message unit interpreted, in order (a copy)."""
        with self._lock:
            return list(self._executed)

    @property
    def error_queue(self) -> list[str]:
        """Pending error-queue entries, oldest first (a copy; does not drain)."""
        with self._lock:
            return list(self._errors)

    def inject(self, fault: str, count: int = 1, *, error: tuple[int, str] | None = None) -> None:
        """Arm a fault for the next ``count`` occasions.

        * ``no_reply``: the next reply is swallowed (the command still executes) -> client
          timeout;
        * ``garbage``: the next reply is replaced by bytes that are not valid ASCII;
        * ``scpi_error``: the next setting is refused and ``error`` (code, full text; default
          ``(-200, "Execution error")``) is pushed into the error queue;
        * ``disconnect``: the next line received is not executed and the connection is dropped.
        """
        check_fault(fault, count, FAULTS)
        with self._lock:
            self._faults[fault] = self._faults.get(fault, 0) + count
            if fault == "scpi_error" and error is not None:
                code, text = error
                self._injected_error = ScpiError(int(code), text=str(text))

    def pending_faults(self) -> dict[str, int]:
        """Faults armed and not yet triggered."""
        with self._lock:
            return {k: v for k, v in self._faults.items() if v > 0}

    # ------------------------------------------------------------------ the interpreter

    def handle(self, line: str) -> SimReply:
        """Interpret one received program message (a line) and say what to send back."""
        callbacks: list[tuple[Any, Any]] = []
        with self._lock:
            self._log.append(line)
            if self._take_fault("disconnect"):
                return SimReply(disconnect=True)
            before = self._state
            replies = self._execute_message(line)
            after = self._state
            if after != before:
                callbacks.append((before, after))
            reply = SimReply(text=";".join(replies)) if replies else SimReply()
            if reply.text is not None:
                if self._take_fault("no_reply"):
                    reply = SimReply()
                elif self._take_fault("garbage"):
                    reply = SimReply(raw=GARBAGE_REPLY)
        for old, new in callbacks:
            for callback in list(self.on_change):
                callback(old, new)
        return reply

    def _take_fault(self, fault: str) -> bool:
        if self._faults.get(fault, 0) > 0:
            self._faults[fault] -= 1
            return True
        return False

    def _push_error(self, entry: str) -> None:
        if len(self._errors) >= ERROR_QUEUE_CAPACITY:
            self._errors[-1] = ScpiError(-350).entry
        else:
            self._errors.append(entry)

    def _execute_message(self, line: str) -> list[str]:
        replies: list[str] = []
        path: list[str] = []  # header path of the previous unit, for ';' resolution
        for unit in line.strip().split(";"):
            unit = unit.strip()
            if not unit:
                continue
            try:
                reply, path = self._execute_unit(unit, path)
            except ScpiError as err:
                self._push_error(err.entry)
                continue
            if reply is not None:
                replies.append(reply)
        return replies

    def _execute_unit(self, unit: str, path: list[str]) -> tuple[str | None, list[str]]:
        header, params_text = [*unit.split(None, 1), ""][:2]
        params = [p.strip() for p in params_text.split(",")] if params_text.strip() else []
        query = header.endswith("?")
        if query:
            header = header[:-1]
        if header.startswith("*"):
            command = self.COMMON.get(header.upper())
            tokens: list[str] = []
            new_path = path
        else:
            tokens = [t for t in header.split(":") if t] if header else []
            if not tokens or any(not t.isalpha() for t in tokens):
                self._record(unit, query, params, accepted=False)
                raise ScpiError(-113 if tokens else -102)
            command = None
            if not header.startswith(":") and path:
                command = self._lookup(path + tokens)
                if command is not None:
                    tokens = path + tokens
            if command is None:
                command = self._lookup(tokens)
            new_path = tokens[:-1]
        handler = None if command is None else (command.getter if query else command.setter)
        if handler is None:
            self._record(unit, query, params, accepted=False)
            raise ScpiError(-113)
        if not query and self._take_fault("scpi_error"):
            self._record(command.name, query, params, accepted=False)
            raise self._injected_error
        try:
            reply = handler(self, params)
        except ScpiError:
            self._record(command.name, query, params, accepted=False)
            raise
        self._record(command.name, query, params, accepted=True)
        return (reply if query else None), new_path

    def _record(self, name: str, query: bool, params: list[str], *, accepted: bool) -> None:
        self._executed.append(ExecutedCommand(name, query, tuple(params), accepted))

    def _update(self, **changes: Any) -> None:
        with self._lock:
            before = self._state
            self._state = replace(self._state, **changes)
            after = self._state
        if after != before:
            for callback in list(self.on_change):
                callback(before, after)

    def _set(self, **changes: Any) -> None:
        # called with the lock held, from inside handle(); callbacks run when handle() returns
        self._state = replace(self._state, **changes)

    def _lookup(self, tokens: list[str]) -> _Command | None:
        for entry in self.TREE:
            if _match_nodes(entry.nodes, tokens):
                return entry
        return None

    # ------------------------------------------------------------------ command handlers

    @staticmethod
    def _one(params: list[str]) -> str:
        if not params:
            raise ScpiError(-109)
        if len(params) > 1:
            raise ScpiError(-108)
        return params[0]

    @staticmethod
    def _none(params: list[str]) -> None:
        if params:
            raise ScpiError(-108)

    def _idn(self, params: list[str]) -> str:
        self._none(params)
        return self.idn

    def _opt(self, params: list[str]) -> str:
        self._none(params)
        return ",".join(self.options)

    def _rst(self, params: list[str]) -> None:
        self._none(params)
        self._reset()

    def _reset(self) -> None:
        """What ``*RST`` does to the state (called with the lock held)."""

    def _cls(self, params: list[str]) -> None:
        self._none(params)
        self._errors.clear()

    def _opc_query(self, params: list[str]) -> str:
        self._none(params)
        return "1"  # every operation completes immediately in the simulation

    def _noop(self, params: list[str]) -> None:
        self._none(params)

    def _syst_err(self, params: list[str]) -> str:
        self._none(params)
        return self._errors.pop(0) if self._errors else ScpiError(0).entry


S = SimulatedScpiInstrument
SimulatedScpiInstrument.COMMON = {
    "*IDN": _Command("*IDN", (), None, S._idn),
    "*OPT": _Command("*OPT", (), None, S._opt),
    "*RST": _Command("*RST", (), S._rst, None),
    "*CLS": _Command("*CLS", (), S._cls, None),
    "*OPC": _Command("*OPC", (), S._noop, S._opc_query),
    "*WAI": _Command("*WAI", (), S._noop, None),
}
del S


class SimulatedSignalSource(SimulatedScpiInstrument):
    """A simulated CW signal generator: what the MXG and SMB100B models share.

    Its state has ``frequency_hz``, ``power_dbm``, ``rf_on`` and ``user_max_dbm`` (the user
    power limit); a subclass sets ``MIN_FREQUENCY_HZ``, ``max_frequency_hz`` and the settable
    level range ``min_power_dbm``/``max_power_dbm``, implements ``_set_power`` (how its limit
    acts on a level) and lists :meth:`source_commands` in its ``TREE``.
    """

    MIN_FREQUENCY_HZ: ClassVar[float] = 0.0
    max_frequency_hz: float
    min_power_dbm: float
    max_power_dbm: float

    @classmethod
    def source_commands(cls) -> tuple[_Command, ...]:
        """The commands both families spell alike: error queue, CW frequency, level, RF."""
        return (
            command(":SYSTem:ERRor[:NEXT]", None, cls._syst_err),
            command("[:SOURce]:FREQuency[:CW]", cls._set_frequency, cls._get_frequency),
            command("[:SOURce]:FREQuency:FIXed", cls._set_frequency, cls._get_frequency),
            command(
                "[:SOURce]:POWer[:LEVel][:IMMediate][:AMPLitude]", cls._set_power, cls._get_power
            ),
            command(":OUTPut[:STATe]", cls._set_output, cls._get_output),
        )

    def _level(self, params: list[str]) -> float:
        """One level parameter (dBm) in the settable range (-222 outside it)."""
        return parse_numeric(
            self._one(params), POWER_SUFFIX, self.min_power_dbm, self.max_power_dbm
        )

    def _set_frequency(self, params: list[str]) -> None:
        value = parse_numeric(
            self._one(params), FREQUENCY_SUFFIX, self.MIN_FREQUENCY_HZ, self.max_frequency_hz
        )
        self._set(frequency_hz=value)

    _get_frequency = state_query("frequency_hz", nr3)

    def _set_power(self, params: list[str]) -> None:
        raise NotImplementedError

    _get_power = state_query("power_dbm", nr3)
    _get_user_max = state_query("user_max_dbm", nr3)
    _set_output = boolean_setting("rf_on")
    _get_output = state_query("rf_on", bool_reply)
