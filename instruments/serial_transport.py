"""A line-oriented :class:`~instruments.base.Transport` over pyserial.

Rotators and positioners speak short ASCII command/reply protocols over RS-232 (Yaesu
GS-232B, FLIR PTU) or TCP (Hamlib ``rotctld``). :class:`SerialTransport` opens anything
``serial.serial_for_url`` understands, so one class covers

* a device path (``/dev/ttyUSB0``) or a pseudo-terminal slave (``/dev/pts/7``, used by the
  simulators in ``sims.rotator_sim``),
* ``socket://host:port`` (a raw TCP stream, e.g. rotctld on port 4533),
* ``loop://`` (pyserial's loop-back, handy for unit tests).

Every read has an overall deadline (``timeout_s``) however the reply trickles in, and every
failure is mapped onto the typed errors of :mod:`instruments.base`:

========================================  ===============================================
what happened                              raised
========================================  ===============================================
nothing (complete) arrived in time         :class:`InstrumentTimeout`, naming the command
port cannot be opened, closed, vanished    :class:`InstrumentDisconnected`
peer closed the socket, pty hung up        :class:`InstrumentDisconnected`
bytes that do not decode                   :class:`BadReply` (reply shown with escapes)
========================================  ===============================================
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import serial

from instruments.base import BadReply, InstrumentDisconnected, InstrumentTimeout
from instruments.checks import positive

log = logging.getLogger("mmsense.instruments.serial")

try:  # a pty or tty whose other end vanished fails tcdrain() with termios.error (not OSError)
    from termios import error as _TermiosError
except ImportError:  # not POSIX
    _TermiosError = OSError  # type: ignore[assignment,misc]

_LINK_ERRORS = (serial.SerialException, OSError, _TermiosError)

# pyserial's own read timeout: one blocking read returns after the first byte or this long.
# The overall deadline of a reply is enforced on top of it, so a long ``timeout_s`` never
# blocks inside pyserial and a short one is honoured to about this granularity.
_READ_SLICE_S = 0.02


class SerialTransport:
    """One command/reply link over a serial port, pty or pyserial URL.

    ``write_termination`` is appended to every command; a reply is everything up to
    ``read_termination``. Characters in ``strip_chars`` are removed from both ends of every
    reply line, so a protocol that terminates data with CR LF can be read up to CR and the
    stray LF left in the buffer does not pollute the next reply. With ``flush_before_query``
    (the default) stale input, e.g. a late reply to a command that timed out, is discarded
    before each query so it cannot be mistaken for the new command's reply.
    """

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 9600,
        timeout_s: float = 1.0,
        write_termination: str = "\r",
        read_termination: str = "\r",
        encoding: str = "ascii",
        strip_chars: str = "\r\n",
        flush_before_query: bool = True,
    ):
        if not isinstance(port, str) or not port.strip():
            raise TypeError(f"port must be a non-empty string (device path or URL), got {port!r}")
        if isinstance(baudrate, bool) or not isinstance(baudrate, int) or baudrate <= 0:
            raise ValueError(f"baudrate must be a positive integer, got {baudrate!r}")
        self.timeout_s = positive("timeout_s", timeout_s, "s")
        if not isinstance(read_termination, str) or not read_termination:
            raise ValueError(
                f"read_termination must be a non-empty string, got {read_termination!r}"
            )
        if not isinstance(write_termination, str):
            raise TypeError(f"write_termination must be a string, got {write_termination!r}")
        try:
            "".encode(encoding)
        except LookupError:
            raise ValueError(f"unknown encoding {encoding!r}") from None

        self.resource = port
        self.encoding = encoding
        self.write_termination = write_termination
        self.read_termination = read_termination
        self.strip_chars = strip_chars
        self.flush_before_query = flush_before_query
        self._read_term = read_termination.encode(encoding)
        self._rx = bytearray()
        self._last_command: str | None = None
        try:
            self._serial: Any = serial.serial_for_url(
                port,
                baudrate=baudrate,
                timeout=min(self.timeout_s, _READ_SLICE_S),
                write_timeout=self.timeout_s,
            )
        except ValueError as exc:  # unknown URL scheme or bad parameter: the caller's error
            raise ValueError(f"cannot open {port!r}: {exc}") from None
        except _LINK_ERRORS as exc:
            raise InstrumentDisconnected(f"cannot open port: {exc}", instrument=port) from None

    # ------------------------------------------------------------------ state

    @property
    def is_open(self) -> bool:
        return self._serial is not None and bool(self._serial.is_open)

    def close(self) -> None:
        """Release the port. Safe to call twice."""
        ser, self._serial = self._serial, None
        if ser is not None:
            try:
                ser.close()
            except _LINK_ERRORS as exc:
                log.debug("%s: error while closing: %s", self.resource, exc)

    def __enter__(self) -> SerialTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<SerialTransport {self.resource} {'open' if self.is_open else 'closed'}>"

    # ------------------------------------------------------------------ writing

    def write(self, command: str) -> None:
        """Send ``command`` followed by the write terminator."""
        if not isinstance(command, str):
            raise TypeError(f"command must be a string, got {command!r}")
        try:
            data = (command + self.write_termination).encode(self.encoding)
        except UnicodeEncodeError:
            raise ValueError(f"command {command!r} is not encodable as {self.encoding}") from None
        ser = self._port(command)
        self._last_command = command
        try:
            ser.write(data)
            ser.flush()
        except serial.SerialTimeoutException:
            raise InstrumentTimeout(
                f"write not accepted within {self.timeout_s:g} s",
                instrument=self.resource,
                command=command,
            ) from None
        except _LINK_ERRORS as exc:
            raise InstrumentDisconnected(
                f"link lost while writing: {exc}", instrument=self.resource, command=command
            ) from None

    # ------------------------------------------------------------------ reading

    def read(self) -> str:
        """One reply line (terminator and ``strip_chars`` removed) within ``timeout_s``."""
        return self._read_line(time.monotonic() + self.timeout_s)

    def read_lines(self, count: int) -> list[str]:
        """Exactly ``count`` reply lines, all within one ``timeout_s`` deadline."""
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise ValueError(f"count must be a positive integer, got {count!r}")
        deadline = time.monotonic() + self.timeout_s
        return [self._read_line(deadline) for _ in range(count)]

    def read_until(
        self,
        is_last: Callable[[str], bool],
        *,
        max_lines: int = 64,
        timeout_s: float | None = None,
    ) -> list[str]:
        """Reply lines up to and including the first for which ``is_last(line)`` is true.

        For replies whose length is known only from their content (a multi-line dump ending
        in ``done``, a PTU reply preceded by an echo line). The whole reply must arrive within
        ``timeout_s`` (default: the transport's); more than ``max_lines`` lines is a
        :class:`BadReply`.
        """
        limit_s = self.timeout_s if timeout_s is None else positive("timeout_s", timeout_s, "s")
        deadline = time.monotonic() + limit_s
        lines: list[str] = []
        while len(lines) < max_lines:
            lines.append(self._read_line(deadline, timeout_s=limit_s))
            if is_last(lines[-1]):
                return lines
        raise BadReply(
            f"no terminating line within {max_lines} lines",
            instrument=self.resource,
            command=self._last_command,
            reply="\n".join(lines),
        )

    def query(self, command: str) -> str:
        """Write ``command`` and return its one-line reply."""
        self._prepare_query()
        self.write(command)
        return self.read()

    def flush_input(self) -> str:
        """Discard everything received but not yet read; returns it (for logging)."""
        ser = self._port(None)
        stale = bytes(self._rx)
        self._rx.clear()
        try:
            waiting = ser.in_waiting
            if waiting:
                stale += ser.read(waiting)
            ser.reset_input_buffer()
        except _LINK_ERRORS as exc:
            raise InstrumentDisconnected(
                f"link lost while flushing input: {exc}", instrument=self.resource
            ) from None
        text = stale.decode(self.encoding, "backslashreplace")
        if text.strip(self.strip_chars):
            log.debug("%s: discarded stale input %r", self.resource, text)
        return text

    # ------------------------------------------------------------------ internals

    def _prepare_query(self) -> None:
        if self.flush_before_query:
            self.flush_input()

    def _port(self, command: str | None) -> Any:
        if self._serial is None or not self._serial.is_open:
            raise InstrumentDisconnected(
                "port is closed", instrument=self.resource, command=command
            )
        return self._serial

    def _read_line(self, deadline: float, *, timeout_s: float | None = None) -> str:
        ser = self._port(self._last_command)
        while True:
            end = self._rx.find(self._read_term)
            if end >= 0:
                raw = bytes(self._rx[:end])
                del self._rx[: end + len(self._read_term)]
                return self._decode(raw)
            if time.monotonic() >= deadline:
                partial = bytes(self._rx).decode(self.encoding, "backslashreplace")
                raise InstrumentTimeout(
                    f"no complete reply within {timeout_s or self.timeout_s:g} s",
                    instrument=self.resource,
                    command=self._last_command,
                    reply=partial or None,
                )
            try:
                chunk = ser.read(max(1, ser.in_waiting))
            except _LINK_ERRORS as exc:
                raise InstrumentDisconnected(
                    f"link lost while reading: {exc}",
                    instrument=self.resource,
                    command=self._last_command,
                ) from None
            self._rx += chunk

    def _decode(self, raw: bytes) -> str:
        if self.strip_chars:
            raw = raw.strip(self.strip_chars.encode(self.encoding))
        try:
            text = raw.decode(self.encoding)
        except UnicodeDecodeError:
            raise BadReply(
                f"reply is not valid {self.encoding}",
                instrument=self.resource,
                command=self._last_command,
                reply=raw.decode(self.encoding, "backslashreplace"),
            ) from None
        return text.strip(self.strip_chars) if self.strip_chars else text
