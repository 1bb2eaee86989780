"""Simulated rotators behind the real protocols: Yaesu GS-232B, FLIR PTU, Hamlib rotctld.

Per the simulation principle (ARCHITECTURE.md), a dry run drives these with the unchanged drivers
of :mod:`instruments.rotator`: GS-232B and PTU simulators sit on a pseudo-terminal
(``os.openpty``; ``.port`` is a stable link to the slave device that ``serial.serial_for_url``
opens),
the rotctld simulator on a TCP port on 127.0.0.1 (``.port`` is ``socket://127.0.0.1:N``).

Mechanics (:class:`SimulatedRotor`). A positioner turns at a finite slew rate ``ω`` (deg/s;
about 6 deg/s for a G-5500 class rotator on a GS-232B, tens of deg/s for a PTU). A move
commanded at time ``t0`` from ``a0`` to ``a1`` is one motion segment::

    az(t) = a0 + sign(a1 - a0) * min(ω (t - t0), |a1 - a0|),    t >= t0

(acceleration ramps are neglected). The azimuth is computed from the clock when read, never
stepped, and every segment is kept in a history so the simulated world can evaluate the
pointing at arbitrary sample times (vectorised, :meth:`SimulatedRotor.azimuth_at`).
``on_change`` callbacks receive each new segment. Two kinds of limit exist: the controller's
soft limits (a command outside them is refused in the protocol's own way) and the mechanical
hard stops (a move is clipped there).

Faults (:meth:`RotatorSimulator.inject`), each applied to the next command(s) received:

* ``"no_reply"``: the command is dropped and nothing is sent back (serial silence);
* ``"garbage"``: the reply is undecodable bytes;
* ``"reject"``: the command is refused with the protocol's error reply (``?>``,
  ``! ...``, ``RPRT -9``) and not executed;
* ``"disconnect"``: the link is cut (pty master closed, i.e. the device vanished; the TCP
  connection closed). A pty device is back at once under the same ``.port`` (a stable
  symbolic link, like udev's ``/dev/serial/by-id`` names: an adapter unplugged and plugged in
  again), and a TCP server keeps listening, so a driver that re-opens the port goes on;
* ``"stall"``: the next move command stops ``stall_short_deg`` (3 deg) short of its target and
  stays there.

``count`` repeats a fault over that many commands (moves, for ``"stall"``); a disconnect
happens once.
"""

from __future__ import annotations

import logging
import math
import os
import re
import select
import shutil
import socket
import tempfile
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from instruments.checks import finite as _finite
from instruments.checks import nonnegative as _nonnegative
from instruments.checks import positive as _positive
from instruments.clock import WALL_CLOCK, Clock
from sims.faults import check_fault

log = logging.getLogger("mmsense.sims.rotator")

FAULTS = ("no_reply", "garbage", "reject", "disconnect", "stall")

_GARBAGE = b"\xff\xfe\x80\x9b"  # invalid in ASCII (and in UTF-8)


# =========================================================================== mechanics


@dataclass(frozen=True)
class RotatorMotion:
    """One constant-rate motion segment: from ``start_deg`` at ``t0_s`` towards ``target_deg``.

    Times are on the simulator's clock (``time.monotonic`` unless another was given; a dry
    run's virtual lab clock, :mod:`instruments.clock`).
    """

    t0_s: float
    start_deg: float
    target_deg: float
    slew_rate_deg_s: float

    @property
    def arrival_s(self) -> float:
        """When the segment reaches its target."""
        return self.t0_s + abs(self.target_deg - self.start_deg) / self.slew_rate_deg_s

    def azimuth_at(self, t_s: float | np.ndarray) -> float | np.ndarray:
        """Azimuth (deg) at time(s) ``t_s``; times before ``t0_s`` give ``start_deg``."""
        t = np.asarray(t_s, dtype=float)
        span = self.target_deg - self.start_deg
        travelled = np.clip((t - self.t0_s) * self.slew_rate_deg_s, 0.0, abs(span))
        az = self.start_deg + math.copysign(1.0, span) * travelled
        return float(az) if az.ndim == 0 else az

    def moving_at(self, t_s: float) -> bool:
        return self.t0_s <= t_s < self.arrival_s


class SimulatedRotor:
    """The mechanics of one azimuth positioner; thread-safe.

    ``hard_limits_deg`` are the mechanical end stops: a target beyond them is clipped there.
    ``targets_deg`` records every commanded target (after clipping), in order.
    """

    def __init__(
        self,
        *,
        slew_rate_deg_s: float,
        initial_azimuth_deg: float = 0.0,
        hard_limits_deg: tuple[float, float] = (-math.inf, math.inf),
        clock: Callable[[], float] = time.monotonic,
        history_len: int = 4096,
    ):
        lo, hi = _limits_pair("hard_limits_deg", hard_limits_deg, allow_infinite=True)
        az0 = _finite("initial_azimuth_deg", initial_azimuth_deg)
        if not lo <= az0 <= hi:
            raise ValueError(
                f"initial_azimuth_deg {az0:g} is outside hard_limits_deg [{lo:g}, {hi:g}]"
            )
        self._lock = threading.Lock()
        self._clock = clock
        self._rate = _positive("slew_rate_deg_s", slew_rate_deg_s)
        self.hard_limits_deg = (lo, hi)
        self._history: deque[RotatorMotion] = deque(maxlen=history_len)
        self._history.append(RotatorMotion(clock(), az0, az0, self._rate))
        self._callbacks: list[Callable[[RotatorMotion], None]] = []
        self.targets_deg: list[float] = []

    # -- reading
    @property
    def state(self) -> RotatorMotion:
        """The current motion segment."""
        with self._lock:
            return self._history[-1]

    @property
    def azimuth_deg(self) -> float:
        with self._lock:
            seg = self._history[-1]
            return float(seg.azimuth_at(self._clock()))

    @property
    def moving(self) -> bool:
        with self._lock:
            return self._history[-1].moving_at(self._clock())

    @property
    def slew_rate_deg_s(self) -> float:
        return self._rate

    @slew_rate_deg_s.setter
    def slew_rate_deg_s(self, value: float) -> None:
        """A new rate applies from the next move (as a PTU's ``PS`` does)."""
        self._rate = _positive("slew_rate_deg_s", value)

    def azimuth_at(self, t_s: float | np.ndarray) -> float | np.ndarray:
        """Azimuth at past or present time(s), from the kept segment history (vectorised)."""
        with self._lock:
            segs = list(self._history)
        t = np.asarray(t_s, dtype=float)
        t0 = np.array([s.t0_s for s in segs])
        start = np.array([s.start_deg for s in segs])
        target = np.array([s.target_deg for s in segs])
        rate = np.array([s.slew_rate_deg_s for s in segs])
        idx = np.clip(np.searchsorted(t0, t, side="right") - 1, 0, len(segs) - 1)
        span = target[idx] - start[idx]
        travelled = np.clip((t - t0[idx]) * rate[idx], 0.0, np.abs(span))
        az = start[idx] + np.sign(span) * travelled
        return float(az) if az.ndim == 0 else az

    def on_change(
        self, callback: Callable[[RotatorMotion], None]
    ) -> Callable[[RotatorMotion], None]:
        """Call ``callback(segment)`` whenever a new motion segment starts (move, stop, reset)."""
        if not callable(callback):
            raise TypeError(f"callback must be callable, got {callback!r}")
        self._callbacks.append(callback)
        return callback

    # -- commanding
    def move_to(self, target_deg: float, *, short_by_deg: float = 0.0) -> float:
        """Start turning towards ``target_deg``; returns the azimuth it will actually reach.

        ``short_by_deg`` > 0 makes the move stop that far short of the target (a stall).
        """
        target = _finite("target_deg", target_deg)
        lo, hi = self.hard_limits_deg
        target = min(max(target, lo), hi)
        now = self._clock()
        with self._lock:
            here = float(self._history[-1].azimuth_at(now))
            if short_by_deg > 0.0:
                span = target - here
                target = here + math.copysign(max(abs(span) - short_by_deg, 0.0), span)
            seg = RotatorMotion(now, here, target, self._rate)
            self._history.append(seg)
            self.targets_deg.append(target)
        self._notify(seg)
        return target

    def stop(self) -> float:
        """Stop where it is now; returns that azimuth."""
        return self.set_azimuth(None)

    def set_azimuth(self, azimuth_deg: float | None) -> float:
        """Place the rotor at ``azimuth_deg`` at rest (``None``: where it is now)."""
        now = self._clock()
        with self._lock:
            here = float(self._history[-1].azimuth_at(now))
            az = here if azimuth_deg is None else _finite("azimuth_deg", azimuth_deg)
            seg = RotatorMotion(now, az, az, self._rate)
            self._history.append(seg)
        self._notify(seg)
        return az

    def _notify(self, seg: RotatorMotion) -> None:
        for cb in list(self._callbacks):
            try:
                cb(seg)
            except Exception:  # a broken observer must not take the simulated link down
                log.exception("rotator on_change callback %r failed", cb)


# =========================================================================== faults


class _FaultQueue:
    """Pending injected faults: per-command ones in injection order, stalls per move."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._per_command: deque[str] = deque()
        self._stalls = 0

    def inject(self, fault: str, count: int = 1) -> None:
        check_fault(fault, count, FAULTS)
        with self._lock:
            if fault == "stall":
                self._stalls += count
            else:
                self._per_command.extend([fault] * (1 if fault == "disconnect" else count))

    def take_command_fault(self) -> str | None:
        with self._lock:
            return self._per_command.popleft() if self._per_command else None

    def take_stall(self) -> bool:
        with self._lock:
            if self._stalls:
                self._stalls -= 1
                return True
            return False

    def clear(self) -> None:
        with self._lock:
            self._per_command.clear()
            self._stalls = 0


# =========================================================================== links

_HANG_UP = object()  # an output item that tells the link to cut the connection

Feed = Callable[[bytes], Iterator[Any]]  # bytes in -> replies (bytes) or _HANG_UP out


class _ServingLink:
    """A link served by one daemon thread (``_run``), woken out of ``select`` by a pipe."""

    port: str

    def __init__(self, make_feed: Callable[[], Feed], kind: str):
        self._make_feed = make_feed
        self._wake_r, self._wake_w = os.pipe()
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, name=f"{kind}-sim {self.port}", daemon=True
        )

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """End the thread, then :meth:`_release` what the link holds."""
        self._stop.set()
        os.write(self._wake_w, b"x")
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self._release()
        for fd in (self._wake_r, self._wake_w):
            os.close(fd)

    def _run(self) -> None:
        raise NotImplementedError

    def _release(self) -> None:
        raise NotImplementedError


#: The pty link's folder for ``port`` is ``<tmp>/mmsense-rotator-<owner pid>-<random>``.
PORT_DIR_PREFIX = "mmsense-rotator-"


def remove_stale_port_dirs(tmp_dir: str | None = None) -> list[str]:
    """Remove the port folders of simulators whose process is gone; returns what was removed.

    A simulator removes its folder when it stops; one whose process was killed (SIGKILL, as
    the resume tests do on purpose) cannot, so every new pty link sweeps the folders whose
    owner pid no longer runs. Folders of live processes, and names without an owner pid
    (from older versions), are left alone.
    """
    base = tmp_dir or tempfile.gettempdir()
    removed = []
    try:
        names = os.listdir(base)
    except OSError:
        return removed
    for name in names:
        owner, _, rest = name.removeprefix(PORT_DIR_PREFIX).partition("-")
        if not name.startswith(PORT_DIR_PREFIX) or not owner.isdigit() or not rest:
            continue
        try:
            os.kill(int(owner), 0)
        except ProcessLookupError:  # no such process: the folder is stale
            shutil.rmtree(os.path.join(base, name), ignore_errors=True)
            removed.append(name)
        except (PermissionError, OverflowError, ValueError):  # alive (another user's) or no pid
            continue
    return removed


class _PtyLink(_ServingLink):
    """A pseudo-terminal: the simulator owns the master, the driver opens the slave.

    ``port`` is a stable name for the device, a symbolic link to the current slave (as udev's
    ``/dev/serial/by-id/...`` names a USB-serial adapter whatever ``ttyUSBn`` it got). The
    simulator also keeps the slave open, so the master does not see EIO while no driver has
    the port open. A hang-up is the adapter unplugged and plugged in again: the master is
    closed (the driver's reads and writes fail with EIO), a new pty is made and ``port``
    points to it, so a driver that re-opens ``port`` reaches the controller again.
    """

    def __init__(self, make_feed: Callable[[], Feed]):
        remove_stale_port_dirs()
        self._dir = tempfile.mkdtemp(prefix=f"{PORT_DIR_PREFIX}{os.getpid()}-")
        self.port = os.path.join(self._dir, "ttySIM")
        self._master = self._slave = -1
        super().__init__(make_feed, "pty")
        self._plug_in()

    def _plug_in(self) -> None:
        """A fresh pty behind ``port`` (atomically re-pointed), with a fresh framing session."""
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no CR/LF translation, byte at a time
        self.tty = os.ttyname(self._slave)
        self._feed = self._make_feed()
        tmp = self.port + ".new"
        os.symlink(self.tty, tmp)
        os.replace(tmp, self.port)

    def _release(self) -> None:
        self._hang_up()
        shutil.rmtree(self._dir, ignore_errors=True)

    @property
    def connected(self) -> bool:
        return self._master >= 0

    def _hang_up(self) -> None:
        for name in ("_master", "_slave"):
            fd = getattr(self, name)
            if fd >= 0:
                os.close(fd)
                setattr(self, name, -1)

    def _run(self) -> None:
        while not self._stop.is_set() and self._master >= 0:
            ready, _, _ = select.select([self._master, self._wake_r], [], [], 0.5)
            if self._wake_r in ready or self._master not in ready:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                self._stop.wait(0.05)
                continue
            for out in self._feed(data):
                if out is _HANG_UP:
                    self._hang_up()
                    if not self._stop.is_set():
                        self._plug_in()
                    break
                try:
                    os.write(self._master, out)
                except OSError:
                    pass


class _TcpLink(_ServingLink):
    """A TCP server on 127.0.0.1 (an ephemeral port); each connection has its own framing."""

    def __init__(self, make_feed: Callable[[], Feed], host: str = "127.0.0.1", port: int = 0):
        self._server = socket.create_server((host, port))
        self._server.setblocking(False)
        self.address = self._server.getsockname()[:2]
        self.port = f"socket://{self.address[0]}:{self.address[1]}"
        self._conns: dict[socket.socket, Feed] = {}
        super().__init__(make_feed, "tcp")

    def _release(self) -> None:
        for conn in list(self._conns):
            self._drop(conn)
        self._server.close()

    @property
    def connected(self) -> bool:
        return bool(self._conns)

    def _drop(self, conn: socket.socket) -> None:
        self._conns.pop(conn, None)
        try:
            conn.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        conn.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            watched = [self._server, self._wake_r, *self._conns]
            ready, _, _ = select.select(watched, [], [], 0.5)
            for sock in ready:
                if sock is self._wake_r:
                    continue
                if sock is self._server:
                    try:
                        conn, _ = self._server.accept()
                    except OSError:
                        continue
                    conn.setblocking(True)
                    self._conns[conn] = self._make_feed()
                    continue
                self._serve(sock)

    def _serve(self, conn: socket.socket) -> None:
        try:
            data = conn.recv(4096)
        except OSError:
            data = b""
        if not data:
            self._drop(conn)
            return
        for out in self._conns[conn](data):
            if out is _HANG_UP:
                self._drop(conn)
                return
            try:
                conn.sendall(out)
            except OSError:
                self._drop(conn)
                return


# =========================================================================== simulator base


class RotatorSimulator:
    """Protocol-neutral part of a simulated rotator: mechanics, faults, framing, lifecycle.

    Subclasses set ``protocol``, ``link`` (``"pty"`` or ``"tcp"``), the command delimiter
    pattern, and implement :meth:`handle` (one command in, reply bytes out, ``None`` for no
    reply) and :meth:`rejection` (the protocol's refusal reply).
    """

    protocol: ClassVar[str] = "?"
    link_kind: ClassVar[str] = "pty"
    delimiters: ClassVar[bytes] = rb"\r"  # regex of command delimiters
    ignored: ClassVar[bytes] = b"\n"  # bytes dropped from commands
    # what ``slew_rate_deg_s`` and ``soft_limits_deg`` default to (None)
    default_slew_rate_deg_s: ClassVar[float] = 20.0
    default_soft_limits_deg: ClassVar[tuple[float, float]] = (-180.0, 450.0)

    @classmethod
    def for_config(cls, cfg: Any, *, clock: Clock = WALL_CLOCK) -> RotatorSimulator:
        """The simulator of a rotator config section (the driver registry's dry-run hook): at
        rest the antenna faces the node's 0 deg direction."""
        return cls(**cls._config_kwargs(cfg), clock=clock)

    @classmethod
    def _config_kwargs(cls, cfg: Any) -> dict[str, Any]:
        return {
            "slew_rate_deg_s": cfg.slew_deg_s,
            "initial_azimuth_deg": cfg.azimuth_for(0.0),
            "soft_limits_deg": cfg.limits_deg,
        }

    def __init__(
        self,
        *,
        slew_rate_deg_s: float | None = None,
        initial_azimuth_deg: float = 0.0,
        soft_limits_deg: tuple[float, float] | None = None,
        hard_limits_deg: tuple[float, float] | None = None,
        stall_short_deg: float = 3.0,
        clock: Clock = WALL_CLOCK,
    ):
        """``None`` takes the protocol's default (``default_*``); hard limits default to the
        soft ones."""
        if slew_rate_deg_s is None:
            slew_rate_deg_s = self.default_slew_rate_deg_s
        if soft_limits_deg is None:
            soft_limits_deg = self.default_soft_limits_deg
        self.soft_limits_deg = _limits_pair("soft_limits_deg", soft_limits_deg)
        hard = self.soft_limits_deg if hard_limits_deg is None else hard_limits_deg
        self.rotor = SimulatedRotor(
            slew_rate_deg_s=slew_rate_deg_s,
            initial_azimuth_deg=initial_azimuth_deg,
            hard_limits_deg=_limits_pair("hard_limits_deg", hard, allow_infinite=True),
            clock=clock.monotonic,
        )
        self.stall_short_deg = _positive("stall_short_deg", stall_short_deg)
        self.clock = clock  # shared with the drivers in a dry run (instruments.clock)
        self._clock = clock.monotonic
        self._faults = _FaultQueue()
        self._received: list[str] = []
        self._received_lock = threading.Lock()
        self._stop = threading.Event()
        self._link: _PtyLink | _TcpLink | None = None
        self._delim_re = re.compile(self.delimiters)

    # -- lifecycle
    def start(self) -> RotatorSimulator:
        """Open the pty / TCP port and start serving. Returns self."""
        if self._link is not None:
            raise RuntimeError(f"{type(self).__name__} is already started")
        self._stop.clear()
        self._link = (
            _PtyLink(self._new_session) if self.link_kind == "pty" else _TcpLink(self._new_session)
        )
        self._link.start()
        return self

    def stop(self) -> None:
        """Stop serving and close every file descriptor. Safe to call twice."""
        self._stop.set()
        link, self._link = self._link, None
        if link is not None:
            link.stop()

    def __enter__(self) -> RotatorSimulator:
        return self if self._link is not None else self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def port(self) -> str:
        """What a driver opens: a stable link to the pty slave, or ``socket://127.0.0.1:N``."""
        if self._link is None:
            raise RuntimeError(f"{type(self).__name__} is not started")
        return self._link.port

    @property
    def connected(self) -> bool:
        """False once a ``disconnect`` fault has cut a pty link (or no TCP client is on)."""
        return self._link is not None and self._link.connected

    # -- the world's view
    @property
    def azimuth_deg(self) -> float:
        return self.rotor.azimuth_deg

    @property
    def state(self) -> RotatorMotion:
        return self.rotor.state

    def on_change(
        self, callback: Callable[[RotatorMotion], None]
    ) -> Callable[[RotatorMotion], None]:
        return self.rotor.on_change(callback)

    @property
    def received(self) -> list[str]:
        """Every command received, in order (a copy)."""
        with self._received_lock:
            return list(self._received)

    # -- faults
    def inject(self, fault: str, count: int = 1) -> None:
        """Make the next ``count`` commands (moves, for ``"stall"``) misbehave; see module doc."""
        self._faults.inject(fault, count)

    def clear_faults(self) -> None:
        self._faults.clear()

    # -- protocol hooks
    def handle(self, command: str) -> bytes | None:
        raise NotImplementedError

    def rejection(self, command: str) -> bytes:
        raise NotImplementedError

    def within_soft_limits(self, azimuth_deg: float) -> bool:
        lo, hi = self.soft_limits_deg
        return lo - 1e-9 <= azimuth_deg <= hi + 1e-9

    def move_rotor(self, target_deg: float) -> float:
        """Start a move, applying a pending ``stall`` fault. Returns the azimuth it will reach."""
        short = self.stall_short_deg if self._faults.take_stall() else 0.0
        return self.rotor.move_to(target_deg, short_by_deg=short)

    def wait(self, seconds: float) -> bool:
        """Let ``seconds`` pass on the simulator's clock unless it is stopping (then return
        True, early on the wall clock)."""
        return self.clock.wait(self._stop, max(0.0, seconds))

    # -- framing and fault dispatch
    def _new_session(self) -> Feed:
        buffer = bytearray()

        def feed(data: bytes) -> Iterator[Any]:
            buffer.extend(data)
            while True:
                m = self._delim_re.search(buffer)
                if m is None:
                    return
                raw = bytes(buffer[: m.start()])
                del buffer[: m.end()]
                command = raw.replace(self.ignored, b"").decode("latin-1")
                if not self._accepts(command):
                    continue
                out = self._dispatch(command)
                if out is not None:
                    yield out
                    if out is _HANG_UP:
                        return

        return feed

    def _accepts(self, command: str) -> bool:
        """Whether a framed token is a command (subclasses may drop empty tokens)."""
        return True

    def _dispatch(self, command: str) -> Any:
        with self._received_lock:
            self._received.append(command)
        fault = self._faults.take_command_fault()
        if fault == "disconnect":
            return _HANG_UP
        if fault == "no_reply":
            return None
        if fault == "garbage":
            return self.garbage()
        if fault == "reject":
            return self.rejection(command)
        return self.handle(command)

    def garbage(self) -> bytes:
        """Undecodable bytes, terminated so the driver sees a complete (bad) line."""
        return _GARBAGE + b"\r\n"


# =========================================================================== GS-232B


class GS232Simulator(RotatorSimulator):
    """A Yaesu GS-232B computer-control interface with an azimuth rotator on it.

    Behaviour follows the GS-232B manual as quoted in Hamlib issue #122: commands are not
    echoed; a CR is returned after every command, followed by LF when the command returned
    data; an unrecognised (or refused) command returns ``?>``. Positions are whole degrees,
    zero padded (``AZ=045``); ``C`` answers ``AZ=aaa``, ``C2`` answers ``AZ=aaa  EL=eee``.
    ``Maaa`` moves azimuth, ``Waaa eee`` azimuth and elevation (the elevation is held, not
    slewed), ``S`` stops everything, ``A`` azimuth, ``R``/``L`` turn right/left to the end of the
    range, ``P36``/``P45`` select the 360 or 450 deg range (450 by default: overlap mode),
    ``X1``..``X4`` select the rotation speed (X1 slowest, X4 fastest, the full
    ``slew_rate_deg_s``: level n turns at n/4 of it), ``U``/``D`` turn the elevation up/down to
    the end of its 0..180 deg range (held, like ``W``'s) and ``E`` stops it. Hamlib's
    ``gs232b.c`` sends ``X1``..``X4`` and ``U``/``D``/``L``/``R`` for ``rotctl``'s ``M`` (move)
    and ends ``W`` with a second CR: the empty command is ignored, as it reads no reply.

    ``setting_reply=False`` models controllers that send nothing after a setting command
    (moves, stops, speed, range): Hamlib reads no reply after ``W`` and flushes the input before
    the next command, so those work with it; queries (``C``, ``C2``, ``B``) still answer.
    """

    protocol = "gs232b"
    link_kind = "pty"
    delimiters = rb"\r"
    ignored = b"\n"
    default_slew_rate_deg_s = 6.0

    _MOVE = re.compile(r"^M(\d{3})$")
    _MOVE_AZEL = re.compile(r"^W(\d{3}) (\d{3})$")

    @classmethod
    def _config_kwargs(cls, cfg: Any) -> dict[str, Any]:
        kw = super()._config_kwargs(cfg)
        del kw["soft_limits_deg"]  # the controller's own 0..450 range: no soft limits to set
        return kw

    def __init__(
        self,
        *,
        range_450: bool = True,
        hard_limits_deg: tuple[float, float] | None = None,
        setting_reply: bool = True,
        **options: Any,
    ):
        """``options``: those of :class:`RotatorSimulator` but ``soft_limits_deg`` (the range
        ``range_450`` selects)."""
        super().__init__(
            soft_limits_deg=(0.0, 450.0 if range_450 else 360.0),
            hard_limits_deg=hard_limits_deg if hard_limits_deg is not None else (0.0, 450.0),
            **options,
        )
        self.elevation_deg = 0.0
        self.speed_level = 4
        self._full_rate_deg_s = self.rotor.slew_rate_deg_s
        self.setting_reply = bool(setting_reply)

    def _accepts(self, command: str) -> bool:
        return bool(command.strip())  # a bare CR (Hamlib's doubled EOM) is no command

    def _done(self) -> bytes | None:
        """The reply to a setting command that was accepted."""
        return b"\r" if self.setting_reply else None

    def rejection(self, command: str) -> bytes:
        return b"?>\r\n"

    def handle(self, command: str) -> bytes | None:
        cmd = command.strip().upper()
        az = round(self.rotor.azimuth_deg)
        el = round(self.elevation_deg)
        if cmd == "C":
            return f"AZ={az:03d}\r\n".encode()
        if cmd == "C2":
            return f"AZ={az:03d}  EL={el:03d}\r\n".encode()
        if cmd == "B":
            return f"EL={el:03d}\r\n".encode()
        if cmd in ("S", "A"):
            self.rotor.stop()
            return self._done()
        if cmd == "E":
            return self._done()
        if cmd in ("P36", "P45"):
            self.soft_limits_deg = (0.0, 360.0 if cmd == "P36" else 450.0)
            return self._done()
        if cmd in ("R", "L"):
            self.move_rotor(self.soft_limits_deg[1] if cmd == "R" else self.soft_limits_deg[0])
            return self._done()
        if cmd in ("X1", "X2", "X3", "X4"):
            self.speed_level = int(cmd[1])
            self.rotor.slew_rate_deg_s = self._full_rate_deg_s * self.speed_level / 4
            return self._done()
        if cmd in ("U", "D"):
            self.elevation_deg = 180.0 if cmd == "U" else 0.0
            return self._done()
        m = self._MOVE.match(cmd) or self._MOVE_AZEL.match(cmd)
        if m is None:
            return self.rejection(command)
        target = float(m.group(1))
        if not self.within_soft_limits(target):
            return self.rejection(command)
        if m.re is self._MOVE_AZEL:
            self.elevation_deg = float(m.group(2))
        self.move_rotor(target)
        return self._done()


# =========================================================================== FLIR PTU


class PTUSimulator(RotatorSimulator):
    """A FLIR (Directed Perception) PTU-D46/E46 pan axis, ASCII command set.

    Commands are delimited by a space, CR or LF. Replies start with ``*`` (success) or ``!``
    (error) and end with CR LF; with echo on (the factory default, ``EE``) the command is
    echoed before the reply, ``ED`` turns it off. Feedback is verbose by default
    (``* Current Pan position is 1000``); ``FT`` selects terse (``* 1000``). Positions are
    integer steps of ``resolution_arcsec`` (``PR``; 185.1428 arc-seconds for a PTU-D46-17).
    Supported: ``PP``/``PP<n>``, ``PR``, ``PN``/``PX`` (limits), ``PS``/``PS<n>`` (speed in
    positions/s, sets the slew rate), ``H``/``HP`` halt, ``A`` await completion, ``R`` reset
    (calibrates to home = 0 after ``reset_duration_s``, replies ``!T!T!P!P*``), ``V`` version,
    ``EE``/``ED``, ``FT``/``FV``, ``CI``/``CV``. For ``startup_s`` after :meth:`start` the unit
    is still running its power-up reset and ignores every command.
    """

    protocol = "ptu"
    link_kind = "pty"
    delimiters = rb"[ \r\n]"
    ignored = b""
    version = "Pan-Tilt Controller v3.2.0 (mmsense simulator of a PTU-D46-17)"
    default_slew_rate_deg_s = 50.0
    default_soft_limits_deg = (-159.0, 159.0)

    _SET = re.compile(r"^(PP|PS)(-?\d+)$")

    def __init__(
        self,
        *,
        resolution_arcsec: float = 185.1428,
        startup_s: float = 0.0,
        reset_duration_s: float = 0.0,
        **options: Any,
    ):
        """``options``: those of :class:`RotatorSimulator`."""
        super().__init__(**options)
        self.resolution_arcsec = _positive("resolution_arcsec", resolution_arcsec)
        self.startup_s = _nonnegative("startup_s", startup_s)
        self.reset_duration_s = _nonnegative("reset_duration_s", reset_duration_s)
        self.echo = True
        self.verbose = True
        self.position_mode = True
        self._ready_at = math.inf

    def start(self) -> PTUSimulator:
        self._ready_at = self._clock() + self.startup_s
        super().start()
        return self

    # -- unit conversion (positions <-> degrees)
    def positions(self, azimuth_deg: float) -> int:
        return round(azimuth_deg * 3600.0 / self.resolution_arcsec)

    def degrees(self, positions: int) -> float:
        return positions * self.resolution_arcsec / 3600.0

    @property
    def position_limits(self) -> tuple[int, int]:
        """(PN, PX): the soft limits in whole positions, rounded inwards."""
        lo, hi = self.soft_limits_deg
        r = self.resolution_arcsec / 3600.0
        return math.ceil(lo / r - 1e-9), math.floor(hi / r + 1e-9)

    # -- protocol
    def _accepts(self, command: str) -> bool:
        return bool(command) and self._clock() >= self._ready_at

    def rejection(self, command: str) -> bytes:
        return self._reply(command, "! Illegal command argument")

    def _reply(self, command: str, body: str) -> bytes:
        return (f"{command} {body}\r\n" if self.echo else f"{body}\r\n").encode("ascii")

    def _value(self, command: str, value: object, phrase: str) -> bytes:
        text = f"* {phrase.format(value)}" if self.verbose else f"* {value}"
        return self._reply(command, text)

    def handle(self, command: str) -> bytes | None:
        cmd = command.upper()
        echo_before = self.echo
        ok = "*"
        if cmd == "PP":
            return self._value(
                command, self.positions(self.rotor.azimuth_deg), "Current Pan position is {}"
            )
        if cmd == "PR":
            return self._value(
                command, f"{self.resolution_arcsec:.4f}", "{} seconds arc per position"
            )
        if cmd == "PN":
            return self._value(command, self.position_limits[0], "Minimum Pan position is {}")
        if cmd == "PX":
            return self._value(command, self.position_limits[1], "Maximum Pan position is {}")
        if cmd == "PS":
            speed = round(self.rotor.slew_rate_deg_s * 3600.0 / self.resolution_arcsec)
            return self._value(command, speed, "Target Pan speed is {} positions/sec")
        if cmd in ("H", "HP"):
            self.rotor.stop()
            return self._reply(command, ok)
        if cmd == "A":
            self.wait(self.rotor.state.arrival_s - self._clock())
            return self._reply(command, ok)
        if cmd == "R":
            self.wait(self.reset_duration_s)
            self.rotor.set_azimuth(0.0)
            return self._reply(command, "!T!T!P!P*")
        if cmd == "V":
            return self._value(command, self.version, "{}")
        if cmd in ("EE", "ED"):
            self.echo = cmd == "EE"
            return (f"{command} {ok}\r\n" if echo_before else f"{ok}\r\n").encode("ascii")
        if cmd in ("FT", "FV"):
            self.verbose = cmd == "FV"
            return self._reply(command, ok)
        if cmd in ("CI", "CV"):
            self.position_mode = cmd == "CI"
            return self._reply(command, ok)
        m = self._SET.match(cmd)
        if m is None:
            return self._reply(command, "! Illegal command")
        value = int(m.group(2))
        if m.group(1) == "PS":
            if value <= 0:
                return self._reply(command, "! Illegal speed")
            self.rotor.slew_rate_deg_s = self.degrees(value)
            return self._reply(command, ok)
        pn, px = self.position_limits
        if value > px:
            return self._reply(command, f"! Maximum allowable Pan position is {px}")
        if value < pn:
            return self._reply(command, f"! Minimum allowable Pan position is {pn}")
        if not self.position_mode:
            return self._reply(command, "! Position commands need position control mode (CI)")
        self.move_rotor(self.degrees(value))
        return self._reply(command, ok)


# =========================================================================== rotctld


class RotctldSimulator(RotatorSimulator):
    """Hamlib's ``rotctld`` network daemon (default, non-extended response protocol).

    One command per line. ``P az el`` / ``\\set_pos`` answers ``RPRT 0`` (``RPRT -1``,
    Hamlib's -RIG_EINVAL, outside ``min_az..max_az`` or ``min_el..max_el``); ``p`` /
    ``\\get_pos`` answers two lines, azimuth and elevation in ``%f`` format; ``S`` / ``\\stop``
    and ``K`` / ``\\park`` answer ``RPRT 0``; ``_`` / ``\\get_info`` one info line;
    ``\\dump_state`` the protocol-1 block netrotctl reads (version, model, ``key=value`` lines,
    ``done``); ``q`` closes the connection. A refused command answers ``RPRT -9``
    (-RIG_ERJCTED, "command rejected by the rig"); an unknown one ``RPRT -4`` here.
    """

    protocol = "rotctld"
    link_kind = "tcp"
    delimiters = rb"\n"
    ignored = b"\r"
    info = "mmsense simulated rotator (Hamlib rotctld protocol)"

    def __init__(self, *, elevation_limits_deg: tuple[float, float] = (0.0, 90.0), **options: Any):
        """``options``: those of :class:`RotatorSimulator`."""
        super().__init__(**options)
        self.elevation_limits_deg = _limits_pair("elevation_limits_deg", elevation_limits_deg)
        self.elevation_deg = self.elevation_limits_deg[0]

    def _accepts(self, command: str) -> bool:
        return bool(command.strip())

    def rejection(self, command: str) -> bytes:
        return b"RPRT -9\n"

    def garbage(self) -> bytes:
        return _GARBAGE + b"\n"

    def handle(self, command: str) -> Any:
        parts = command.split()
        name, args = parts[0], parts[1:]
        if name in ("p", r"\get_pos"):
            return f"{self.rotor.azimuth_deg:f}\n{self.elevation_deg:f}\n".encode()
        if name in ("P", r"\set_pos"):
            try:
                az, el = (float(a) for a in args)
            except ValueError:
                return b"RPRT -1\n"
            lo, hi = self.elevation_limits_deg
            if not (self.within_soft_limits(az) and lo <= el <= hi):
                return b"RPRT -1\n"
            self.elevation_deg = el
            self.move_rotor(az)
            return b"RPRT 0\n"
        if name in ("S", r"\stop"):
            self.rotor.stop()
            return b"RPRT 0\n"
        if name in ("K", r"\park"):
            self.move_rotor(min(max(0.0, self.soft_limits_deg[0]), self.soft_limits_deg[1]))
            return b"RPRT 0\n"
        if name in ("_", r"\get_info"):
            return f"{self.info}\n".encode()
        if name == r"\dump_state":
            (amin, amax), (emin, emax) = self.soft_limits_deg, self.elevation_limits_deg
            return (
                f"1\n1\nmin_az={amin:f}\nmax_az={amax:f}\nmin_el={emin:f}\nmax_el={emax:f}\n"
                "south_zero=0\nrot_type=AzEl\ndone\n"
            ).encode()
        if name in ("q", "Q", r"\quit"):
            return _HANG_UP
        return b"RPRT -4\n"


# =========================================================================== helpers


def _limits_pair(name: str, value: Any, *, allow_infinite: bool = False) -> tuple[float, float]:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a (min, max) pair of degrees, got {value!r}") from None
    for v in (lo, hi):
        if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
            raise TypeError(f"{name} must be a (min, max) pair of numbers, got {value!r}")
        if math.isnan(v) or (math.isinf(v) and not allow_infinite):
            raise ValueError(f"{name} must be finite, got {value!r}")
    if not lo < hi:
        raise ValueError(f"{name} must have min < max, got {value!r}")
    return float(lo), float(hi)
