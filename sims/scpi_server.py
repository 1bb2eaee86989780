"""Loopback network servers that put a simulated SCPI instrument behind a real LAN protocol.

The driver under test talks to these through pyvisa-py exactly as it talks to the lab
instrument, so the real transport and driver code run unchanged in a dry run:

* :class:`ScpiServer` -- raw SCPI over a TCP socket, newline-terminated messages in both
  directions, as Keysight instruments serve on port 5025 (VISA ``::SOCKET`` resources);
* :class:`HislipServer` -- the synchronous/asynchronous channel pair of HiSLIP (IVI-6.1), enough
  of it for pyvisa-py's client: Initialize / AsyncInitialize, AsyncMaxMsgSize, Data/DataEnd
  with message ids, device clear, lock, status query (VISA ``::hislip0,PORT::INSTR``).

VXI-11 is not served: its client needs an ONC-RPC portmapper; pyvisa-py can bypass it with a
``host,port`` resource, but the RPC/XDR server is left out of the simulator.

Both bind to loopback only (a non-loopback host is refused), pick a free port when ``port=0``,
serve each connection on its own daemon thread, and shut down cleanly: :meth:`stop` closes the
listener and every connection and joins every thread. Use them as context managers.
"""

from __future__ import annotations

import ipaddress
import logging
import select
import socket
import struct
import threading
from collections.abc import Iterator
from typing import Any, Self

from sims.scpi_instrument import SimulatedScpiInstrument

log = logging.getLogger("mmsense.sims.scpi_server")

_POLL_S = 0.05  # how often blocked threads look at the stop flag
_JOIN_TIMEOUT_S = 2.0


class _LoopbackServer:
    """Accept loop, connection bookkeeping and clean shutdown shared by the servers."""

    def __init__(self, instrument: SimulatedScpiInstrument, host: str = "127.0.0.1", port: int = 0):
        if not isinstance(instrument, SimulatedScpiInstrument):
            raise TypeError(
                f"instrument must be a SimulatedScpiInstrument, got {type(instrument)!r}"
            )
        try:
            address = ipaddress.ip_address(host)
        except ValueError:
            raise ValueError(f"host must be a loopback IP address, got {host!r}") from None
        if not address.is_loopback or address.version != 4:
            raise ValueError(f"simulators bind to IPv4 loopback only (127.x.x.x), got {host!r}")
        if not isinstance(port, int) or isinstance(port, bool) or not (0 <= port <= 65535):
            raise ValueError(f"port must be an int in 0..65535 (0 = any free port), got {port!r}")
        self.instrument = instrument
        self.host = host
        self._requested_port = port
        self._listener: socket.socket | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._connections: set[socket.socket] = set()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> Self:
        """Bind, listen and start accepting (idempotent)."""
        if self._listener is not None:
            return self
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((self.host, self._requested_port))
        listener.listen(8)
        listener.settimeout(_POLL_S)
        self._stop.clear()
        self._listener = listener
        self._spawn(self._accept_loop, f"{type(self).__name__}-accept")
        return self

    def stop(self) -> None:
        """Stop accepting, close every connection, join every thread (idempotent)."""
        self._stop.set()
        listener, self._listener = self._listener, None
        if listener is not None:
            listener.close()
        with self._lock:
            connections = list(self._connections)
            threads = list(self._threads)
        for conn in connections:
            _close(conn)
        for thread in threads:
            if thread is not threading.current_thread():
                thread.join(_JOIN_TIMEOUT_S)
        with self._lock:
            self._threads = [t for t in self._threads if t.is_alive()]
            alive = list(self._threads)
        if alive:
            log.warning("%s: threads still alive after stop: %s", self, alive)

    @property
    def running(self) -> bool:
        return self._listener is not None

    @property
    def port(self) -> int:
        """The TCP port actually bound (valid after start)."""
        if self._listener is None:
            raise RuntimeError(f"{type(self).__name__} is not started")
        return int(self._listener.getsockname()[1])

    @property
    def resource(self) -> str:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    # ------------------------------------------------------------------ internals

    def _spawn(self, target: Any, name: str, *args: Any) -> None:
        thread = threading.Thread(target=target, args=args, name=name, daemon=True)
        with self._lock:
            self._threads = [t for t in self._threads if t.is_alive()]
            self._threads.append(thread)
        thread.start()

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            listener = self._listener
            if listener is None:
                return
            try:
                conn, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._connections.add(conn)
            self._spawn(self._serve_and_close, f"{type(self).__name__}-conn", conn)

    def _serve_and_close(self, conn: socket.socket) -> None:
        try:
            self._serve(conn)
        except (OSError, ValueError) as exc:  # peer reset; closed by stop() (select: fd -1)
            log.debug("%s: connection ended: %s", self, exc)
        finally:
            self._forget(conn)

    def _forget(self, conn: socket.socket) -> None:
        with self._lock:
            self._connections.discard(conn)
        _close(conn)

    def _serve(self, conn: socket.socket) -> None:
        raise NotImplementedError

    def _answer(self, text: str) -> bytes | None:
        """What one received message sends back: the reply's bytes (a text reply ends in LF),
        ``b""`` for no reply, None when the instrument hangs up."""
        text = text.strip()
        if not text:
            return b""
        reply = self.instrument.handle(text)
        if reply.disconnect:
            return None
        if reply.raw is not None:
            return reply.raw
        return b"" if reply.text is None else reply.text.encode("ascii") + b"\n"

    def _recv_some(self, conn: socket.socket) -> bytes | None:
        """Next bytes from ``conn``; None on EOF or stop."""
        while not self._stop.is_set():
            readable, _, _ = select.select([conn], [], [], _POLL_S)
            if readable:
                data = conn.recv(65536)
                return data or None
        return None

    def _recv_exact(self, conn: socket.socket, n: int) -> bytes | None:
        buf = bytearray()
        while len(buf) < n:
            readable, _, _ = select.select([conn], [], [], _POLL_S)
            if self._stop.is_set():
                return None
            if not readable:
                continue
            chunk = conn.recv(n - len(buf))
            if not chunk:
                return None
            buf += chunk
        return bytes(buf)

    def __repr__(self) -> str:
        where = f"{self.host}:{self.port}" if self.running else "stopped"
        return f"<{type(self).__name__} {where}>"


def _close(conn: socket.socket) -> None:
    try:
        conn.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    conn.close()


# --------------------------------------------------------------------------- raw socket


class ScpiServer(_LoopbackServer):
    """Raw SCPI over TCP on loopback (as an instrument's port 5025): one line in, one line out.

    ``resource`` is the VISA resource string for it, ``TCPIP::127.0.0.1::<port>::SOCKET``.
    """

    @property
    def resource(self) -> str:
        return f"TCPIP::{self.host}::{self.port}::SOCKET"

    def _serve(self, conn: socket.socket) -> None:
        buffer = bytearray()
        while True:
            data = self._recv_some(conn)
            if data is None:
                return
            buffer += data
            while b"\n" in buffer:
                line, _, rest = bytes(buffer).partition(b"\n")
                buffer = bytearray(rest)
                out = self._answer(line.decode("ascii", errors="replace"))
                if out is None:
                    return
                if out:
                    conn.sendall(out)


# --------------------------------------------------------------------------- HiSLIP

_HS_HEADER = struct.Struct("!2sBBIQ")  # prologue "HS", type, control code, parameter, length
_HS = {
    "Initialize": 0,
    "InitializeResponse": 1,
    "FatalError": 2,
    "Error": 3,
    "AsyncLock": 4,
    "AsyncLockResponse": 5,
    "Data": 6,
    "DataEnd": 7,
    "DeviceClearComplete": 8,
    "DeviceClearAcknowledge": 9,
    "AsyncRemoteLocalControl": 10,
    "AsyncRemoteLocalResponse": 11,
    "Trigger": 12,
    "AsyncMaxMsgSize": 15,
    "AsyncMaxMsgSizeResponse": 16,
    "AsyncInitialize": 17,
    "AsyncInitializeResponse": 18,
    "AsyncDeviceClear": 19,
    "AsyncStatusQuery": 21,
    "AsyncStatusResponse": 22,
    "AsyncDeviceClearAcknowledge": 23,
    "AsyncLockInfo": 24,
    "AsyncLockInfoResponse": 25,
}
_HISLIP_VERSION = 0x0100  # protocol 1.0
_HISLIP_VENDOR = b"KS"
_HISLIP_MAX_MESSAGE = 1 << 20
_ERROR_UNRECOGNISED_TYPE = 1
_FATAL_BAD_HEADER = 1
_FATAL_BAD_INIT = 3


class HislipServer(_LoopbackServer):
    """HiSLIP 1.0 (IVI-6.1) on loopback, synchronised mode, one SCPI message per DataEnd.

    ``resource`` is ``TCPIP::127.0.0.1::hislip0,<port>::INSTR`` (pyvisa-py's port syntax).
    """

    def __init__(self, instrument: SimulatedScpiInstrument, host: str = "127.0.0.1", port: int = 0):
        super().__init__(instrument, host, port)
        self._next_session = 1
        self._sessions: dict[int, list[socket.socket]] = {}

    @property
    def resource(self) -> str:
        return f"TCPIP::{self.host}::hislip0,{self.port}::INSTR"

    # -- framing
    def _read_message(self, conn: socket.socket) -> tuple[int, int, int, bytes] | None:
        header = self._recv_exact(conn, _HS_HEADER.size)
        if header is None:
            return None
        prologue, msg_type, control, parameter, length = _HS_HEADER.unpack(header)
        if prologue != b"HS":
            self._send(conn, "FatalError", _FATAL_BAD_HEADER, 0, b"Poorly formed message header")
            return None
        payload = self._recv_exact(conn, length) if length else b""
        if payload is None:
            return None
        return msg_type, control, parameter, payload

    def _messages(self, conn: socket.socket) -> Iterator[tuple[int, int, int, bytes]]:
        """Every message received on ``conn`` until it closes or sends a malformed one."""
        while (message := self._read_message(conn)) is not None:
            yield message

    @staticmethod
    def _send(
        conn: socket.socket, kind: str, control: int, parameter: int, payload: bytes = b""
    ) -> None:
        conn.sendall(_HS_HEADER.pack(b"HS", _HS[kind], control, parameter, len(payload)) + payload)

    # -- connection roles
    def _serve(self, conn: socket.socket) -> None:
        first = self._read_message(conn)
        if first is None:
            return
        msg_type, _, parameter, _ = first
        if msg_type == _HS["Initialize"]:
            with self._lock:
                session = self._next_session
                self._next_session += 1
                self._sessions[session] = [conn]
            self._send(conn, "InitializeResponse", 0, (_HISLIP_VERSION << 16) | session)
            try:
                self._serve_sync(conn, session)
            finally:
                self._drop_session(session)
        elif msg_type == _HS["AsyncInitialize"]:
            session = parameter & 0xFFFF
            with self._lock:
                known = session in self._sessions
                if known:
                    self._sessions[session].append(conn)
            if not known:
                self._send(
                    conn, "FatalError", _FATAL_BAD_INIT, 0, b"Invalid Initialization sequence"
                )
                return
            vendor = int.from_bytes(_HISLIP_VENDOR.ljust(4, b"\0"), "big")
            self._send(conn, "AsyncInitializeResponse", 0, vendor)
            self._serve_async(conn)
        else:
            self._send(conn, "FatalError", _FATAL_BAD_INIT, 0, b"Invalid Initialization sequence")

    def _drop_session(self, session: int) -> None:
        with self._lock:
            sockets = self._sessions.pop(session, [])
        for sock in sockets:
            _close(sock)

    def _serve_sync(self, conn: socket.socket, session: int) -> None:
        pending = bytearray()
        for msg_type, control, parameter, payload in self._messages(conn):
            if msg_type == _HS["Data"]:
                pending += payload
            elif msg_type == _HS["DataEnd"]:
                pending += payload
                out = self._answer(bytes(pending).decode("ascii", errors="replace"))
                pending.clear()
                if out is None:
                    return
                if out:
                    self._send(conn, "DataEnd", 0, parameter, out)
            elif msg_type == _HS["DeviceClearComplete"]:
                pending.clear()
                self._send(conn, "DeviceClearAcknowledge", control, 0)
            elif msg_type == _HS["Trigger"]:
                continue
            else:
                self._send(conn, "Error", _ERROR_UNRECOGNISED_TYPE, 0, b"Unrecognized Message Type")

    def _serve_async(self, conn: socket.socket) -> None:
        for msg_type, _, _, _ in self._messages(conn):
            if msg_type == _HS["AsyncMaxMsgSize"]:
                payload = struct.pack("!Q", _HISLIP_MAX_MESSAGE)
                self._send(conn, "AsyncMaxMsgSizeResponse", 0, 0, payload)
            elif msg_type == _HS["AsyncDeviceClear"]:
                self._send(conn, "AsyncDeviceClearAcknowledge", 0, 0)
            elif msg_type == _HS["AsyncLock"]:
                self._send(conn, "AsyncLockResponse", 1, 0)  # 1 = success
            elif msg_type == _HS["AsyncLockInfo"]:
                self._send(conn, "AsyncLockInfoResponse", 0, 0)
            elif msg_type == _HS["AsyncStatusQuery"]:
                self._send(conn, "AsyncStatusResponse", 0, 0)
            elif msg_type == _HS["AsyncRemoteLocalControl"]:
                self._send(conn, "AsyncRemoteLocalResponse", 0, 0)
            else:
                self._send(conn, "Error", _ERROR_UNRECOGNISED_TYPE, 0, b"Unrecognized Message Type")
