"""A :class:`~instruments.base.Transport` over VISA (pyvisa), for SCPI instruments on the LAN.

Three LAN resource forms are accepted (VISA spec VPP-4.3, section 4.3.1.1), all spoken by
pyvisa-py:

* raw socket ``TCPIP[board]::host::port::SOCKET`` (Keysight instruments listen on 5025). A raw
  socket has no message framing, so the read/write termination must be set explicitly; it is
  ``"\\n"`` by default and an empty read termination is refused for SOCKET resources;
* HiSLIP ``TCPIP[board]::host::hislip0[,port]::INSTR`` (IVI-6.1, default port 4880);
* VXI-11 ``TCPIP[board]::host[,port]::inst0::INSTR`` (or ``TCPIP::host::INSTR``).

Every failure comes out as a typed :class:`~instruments.base.InstrumentError` naming the
resource and the command:

* a VISA timeout -> :class:`InstrumentTimeout`;
* a lost / reset / refused connection, a peer that closed a raw socket, or a resource the VISA
  library cannot find -> :class:`InstrumentDisconnected` (the message names the resource and
  the VISA library, so a wrong ``@sim`` / ``@py`` choice is obvious);
* reply bytes that are not ASCII -> :class:`BadReply`;
* a VISA library that cannot be loaded -> :class:`DriverNotAvailable`.

pyvisa-py specifics handled here: its raw-socket open uses a non-blocking ``connect_ex`` and
reports success even when the connection was refused, and a read on a socket whose peer has
closed spins until the timeout. Both are detected by looking at the session's socket, so a
dead link is reported as disconnected rather than as a timeout. After a timeout the next write
first discards stale input, so a late reply cannot be taken as the answer to a later query.
"""

from __future__ import annotations

import logging
import os
import select
import socket
import threading
from typing import Any

import pyvisa
from pyvisa import rname
from pyvisa.constants import StatusCode

from instruments.base import (
    BadReply,
    DriverNotAvailable,
    InstrumentDisconnected,
    InstrumentError,
    InstrumentTimeout,
)
from instruments.checks import positive

log = logging.getLogger("mmsense.instruments.visa")


_DISCONNECT_CODES = frozenset(
    int(c)
    for c in (
        StatusCode.error_connection_lost,
        StatusCode.error_invalid_object,
        StatusCode.error_io,
        StatusCode.error_resource_not_found,
        StatusCode.error_closing_failed,
    )
)


def resource_kind(resource: str) -> str:
    """Classify a VISA resource string: ``socket``, ``hislip``, ``vxi11`` or ``other``.

    Raises ``ValueError`` naming the resource when pyvisa cannot parse it.
    """
    if not isinstance(resource, str) or not resource.strip():
        raise TypeError(f"resource must be a non-empty VISA resource string, got {resource!r}")
    try:
        parsed = rname.parse_resource_name(resource.strip())
    except rname.InvalidResourceName as exc:
        raise ValueError(
            f"{resource!r} is not a VISA resource string ({exc}); expected e.g. "
            "'TCPIP::host::5025::SOCKET', 'TCPIP::host::hislip0::INSTR' or "
            "'TCPIP::host::inst0::INSTR'"
        ) from None
    if isinstance(parsed, rname.TCPIPSocket):
        return "socket"
    if isinstance(parsed, rname.TCPIPInstr):
        if parsed.lan_device_name.lower().startswith("hislip"):
            return "hislip"
        return "vxi11"
    return "other"


class VisaTransport:
    """One VISA session to one instrument, line oriented, every call bounded by ``timeout_s``.

    Thread-safe: a lock serialises write/read pairs, so an ``atexit`` or signal-driven RF-off
    cannot interleave with a query in progress on another thread.
    """

    def __init__(
        self,
        resource: str,
        *,
        visa_library: str = "@py",
        timeout_s: float = 2.0,
        read_termination: str = "\n",
        write_termination: str = "\n",
        open_timeout_s: float | None = None,
    ):
        self.kind = resource_kind(resource)
        self.resource = resource.strip()
        if not isinstance(visa_library, str) or not visa_library:
            raise TypeError(f"visa_library must be a string like '@py', got {visa_library!r}")
        self.visa_library = visa_library
        self.timeout_s = positive("timeout_s", timeout_s, "s")
        self.open_timeout_s = (
            self.timeout_s
            if open_timeout_s is None
            else positive("open_timeout_s", open_timeout_s, "s")
        )
        if not isinstance(read_termination, str) or not isinstance(write_termination, str):
            raise TypeError("read_termination and write_termination must be strings")
        if self.kind == "socket" and not read_termination:
            raise ValueError(
                f"{self.resource}: a SOCKET resource has no message framing; give an explicit "
                "read_termination (the MXG uses '\\n')"
            )
        self.read_termination = read_termination
        self.write_termination = write_termination
        self._lock = threading.RLock()
        self._res: Any = None
        self._stale_input = False
        self._last_command: str | None = None
        self._open()

    # ------------------------------------------------------------------ lifecycle

    def _open(self) -> None:
        try:
            rm = pyvisa.ResourceManager(self.visa_library)
        except Exception as exc:  # pyvisa raises ValueError/OSError/LibraryError variously
            lines = [ln.strip(" '\"") for ln in str(exc).strip().splitlines() if ln.strip()]
            reason = lines[-1] if lines else type(exc).__name__
            raise DriverNotAvailable(
                f"cannot load VISA library {self.visa_library!r}: {reason}",
                instrument=self.resource,
            ) from exc
        try:
            res = rm.open_resource(
                self.resource,
                open_timeout=max(1, round(self.open_timeout_s * 1000)),
                read_termination=self.read_termination or None,
                write_termination=self.write_termination,
                timeout=max(1, round(self.timeout_s * 1000)),
            )
        except pyvisa.errors.VisaIOError as exc:
            if exc.error_code == StatusCode.error_timeout:
                raise InstrumentTimeout(
                    f"opening the resource with VISA library {self.visa_library!r} timed out "
                    f"after {self.open_timeout_s:g} s",
                    instrument=self.resource,
                ) from exc
            raise InstrumentDisconnected(
                f"VISA library {self.visa_library!r} cannot open resource {self.resource!r}: "
                f"{exc.description} ({exc.abbreviation})",
                instrument=self.resource,
            ) from exc
        except Exception as exc:  # pyvisa-py raises bare Exception/OSError on connect failures
            raise InstrumentDisconnected(
                f"VISA library {self.visa_library!r} cannot open resource {self.resource!r}: "
                f"{type(exc).__name__}: {exc}",
                instrument=self.resource,
            ) from exc
        self._res = res
        sock = self._socket()
        if sock is not None:
            err = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            try:
                sock.getpeername()
            except OSError:
                err = err or -1
            if err:
                self._release()
                reason = _errno_text(err)
                raise InstrumentDisconnected(
                    f"VISA library {self.visa_library!r} cannot connect to {self.resource!r}: "
                    f"{reason}",
                    instrument=self.resource,
                )
            # one SCPI line per packet: without this, Nagle + delayed ACK add ~40 ms per
            # write that follows a write (a setting, then its SYST:ERR? check)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def close(self) -> None:
        """Release the VISA session (safe to call twice)."""
        with self._lock:
            self._release()

    def reopen(self) -> None:
        """Close the session (whatever its state) and open a fresh one to the same resource."""
        with self._lock:
            self._release()
            self._stale_input = False
            self._open()

    def _release(self) -> None:
        res, self._res = self._res, None
        if res is None:
            return
        try:
            res.close()
        except Exception as exc:  # the link may already be gone; nothing left to release
            log.debug("%s: error while closing VISA session: %s", self.resource, exc)

    @property
    def is_open(self) -> bool:
        return self._res is not None

    # ------------------------------------------------------------------ I/O

    def write(self, command: str) -> None:
        """Send one command; the write termination is appended by VISA."""
        with self._lock:
            res = self._require_open(command)
            if self._stale_input:
                self.discard_input()
            self._last_command = command
            try:
                res.write(command)
            except Exception as exc:
                raise self._map_error(exc, command) from exc

    def read(self) -> str:
        """Read one reply line (termination stripped). Non-ASCII bytes raise BadReply."""
        with self._lock:
            command = self._last_command
            res = self._require_open(command)
            if self._peer_closed_with_nothing_pending():
                self._stale_input = True
                raise InstrumentDisconnected(
                    "the instrument closed the connection",
                    instrument=self.resource,
                    command=command,
                )
            try:
                raw = bytes(res.read_raw())
            except Exception as exc:
                raise self._map_error(exc, command) from exc
            if self.read_termination and raw.endswith(self.read_termination.encode()):
                raw = raw[: -len(self.read_termination)]
            try:
                return raw.decode("ascii").rstrip("\r\n")
            except UnicodeDecodeError:
                raise BadReply(
                    "reply is not ASCII text",
                    instrument=self.resource,
                    command=command,
                    reply=repr(raw),
                ) from None

    def query(self, command: str) -> str:
        """Write ``command`` and read its reply, atomically with respect to other threads."""
        with self._lock:
            self.write(command)
            return self.read()

    def discard_input(self) -> None:
        """Drop any reply bytes already received but not read (raw sockets via pyvisa-py).

        HiSLIP needs nothing (replies carry the message id of their query); pyvisa-sim has no
        stale input. Never blocks.
        """
        with self._lock:
            self._stale_input = False
            session = self._session()
            sock = self._socket()
            if session is None or sock is None:
                return
            pending = getattr(session, "_pending_buffer", None)
            if isinstance(pending, bytearray):
                pending.clear()
            while True:
                readable, _, _ = select.select([sock], [], [], 0)
                if not readable:
                    return
                try:
                    chunk = sock.recv(4096)
                except OSError:
                    return
                if not chunk:  # peer closed; the next I/O reports it
                    return

    # ------------------------------------------------------------------ helpers

    def _require_open(self, command: str | None) -> Any:
        if self._res is None:
            raise InstrumentDisconnected(
                "VISA session is closed", instrument=self.resource, command=command
            )
        return self._res

    def _session(self) -> Any:
        try:
            return self._res.visalib.sessions[self._res.session]
        except Exception:  # not pyvisa-py, or no session table
            return None

    def _socket(self) -> socket.socket | None:
        session = self._session()
        sock = getattr(session, "interface", None)
        return sock if isinstance(sock, socket.socket) else None

    def _peer_closed(self) -> bool:
        """True when the raw socket's peer has closed or reset the connection."""
        sock = self._socket()
        if sock is None:
            return False
        try:
            readable, _, _ = select.select([sock], [], [], 0)
            if not readable:
                return False
            return sock.recv(1, socket.MSG_PEEK) == b""
        except OSError:
            return True

    def _peer_closed_with_nothing_pending(self) -> bool:
        pending = getattr(self._session(), "_pending_buffer", None)
        return not pending and self._peer_closed()

    def _map_error(self, exc: Exception, command: str | None) -> InstrumentError:
        error, message = self._classify(exc)
        return error(message, instrument=self.resource, command=command)

    def _classify(self, exc: Exception) -> tuple[type[InstrumentError], str]:
        """The typed error and message for an exception out of pyvisa (or its sockets)."""
        if isinstance(exc, pyvisa.errors.VisaIOError):
            if exc.error_code == StatusCode.error_timeout:
                self._stale_input = True
                if self._peer_closed():
                    return InstrumentDisconnected, "the instrument closed the connection"
                return InstrumentTimeout, f"no reply within {self.timeout_s:g} s"
            if exc.error_code in _DISCONNECT_CODES:
                return (
                    InstrumentDisconnected,
                    f"VISA I/O failed: {exc.description} ({exc.abbreviation})",
                )
            return InstrumentError, f"VISA error {exc.abbreviation}: {exc.description}"
        if isinstance(exc, pyvisa.errors.InvalidSession):
            return InstrumentDisconnected, "VISA session is no longer valid"
        if isinstance(exc, socket.timeout):
            self._stale_input = True
            return InstrumentTimeout, f"no reply within {self.timeout_s:g} s"
        if isinstance(exc, (OSError, RuntimeError, EOFError)):
            # pyvisa-py lets socket errors (EPIPE, ECONNRESET) and HiSLIP's
            # "Connection was dropped by server" RuntimeError through unwrapped.
            return InstrumentDisconnected, f"connection lost: {type(exc).__name__}: {exc}"
        return InstrumentError, f"VISA call failed: {type(exc).__name__}: {exc}"

    def __repr__(self) -> str:
        state = "open" if self._res is not None else "closed"
        return f"<VisaTransport {self.resource} via {self.visa_library} ({state})>"


def _errno_text(err: int) -> str:
    if err < 0:
        return "not connected"
    return f"{os.strerror(err)} (errno {err})"
