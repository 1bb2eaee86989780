"""The lab clock: what drivers, executors and simulators wait on (``monotonic`` and ``sleep``).

Everything that waits for something physical (a rotator slewing, a mount settling, a PTU's
power-up reset, the cart being moved) reads time from a :class:`Clock` it was given, never from
:mod:`time` directly, so a dry run can choose how that time passes:

* :data:`WALL_CLOCK` (the default everywhere, and what a lab run uses): ``time.monotonic`` and
  ``time.sleep``;
* :class:`VirtualClock`: ``sleep(s)`` moves the clock forward by ``s`` at once. A dry run shares
  one with its simulators, so a rotator's modelled slew "takes" its time instantly while the
  unchanged driver still polls the simulated rotator over its protocol, reads the position the
  slew model gives at that (virtual) moment, and decides arrival, stall and timeout exactly as in
  the lab. The clock then reads the lab time the campaign would have taken at that point: what
  the runner's ETA and the manifest's per-capture durations report.

A virtual clock lives in one process unless it is given a ``path``: then its time is kept in
that file (8 bytes, a little-endian float64, read and written under ``fcntl.flock``), so the
controller and a node agent on the same host (a bistatic dry run with ``bs_agent``) advance and
read one lab clock. :func:`clock_from_spec` re-creates a clock from :meth:`spec` in the other
process.

What the virtual clock counts: every wait that is modelled (slews, settles, relocations, PTU
resets). It does not count the time the host spends computing (the simulated channel, the disk
writes), which in the lab is the instruments' transfer time, milliseconds per capture.
"""

from __future__ import annotations

import fcntl
import math
import mmap
import os
import struct
import threading
import time
from pathlib import Path
from typing import Any, BinaryIO, Protocol

_FORMAT = "<d"
_SIZE = struct.calcsize(_FORMAT)


class Clock(Protocol):
    """What a driver or an executor needs from time."""

    def monotonic(self) -> float:
        """Seconds on a clock that never goes backwards."""
        ...

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` (>= 0) pass."""
        ...

    def wait(self, event: threading.Event, seconds: float) -> bool:
        """Let up to ``seconds`` pass unless ``event`` is set first; returns whether it is set."""
        ...

    def spec(self) -> dict[str, Any]:
        """What :func:`clock_from_spec` needs to re-create this clock in another process."""
        ...


def _duration(seconds: Any) -> float:
    if isinstance(seconds, bool) or not isinstance(seconds, int | float):
        raise TypeError(f"sleep length must be a number of seconds, got {seconds!r}")
    s = float(seconds)
    if math.isnan(s) or s < 0:
        raise ValueError(f"sleep length must be zero or positive seconds, got {seconds!r}")
    return s


class WallClock:
    """The host's monotonic clock; sleeping blocks for real."""

    kind = "wall"

    def monotonic(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        time.sleep(_duration(seconds))

    def wait(self, event: threading.Event, seconds: float) -> bool:
        return event.wait(_duration(seconds))

    def spec(self) -> dict[str, Any]:
        return {"kind": self.kind}

    def __repr__(self) -> str:
        return "WallClock()"


WALL_CLOCK = WallClock()


class VirtualClock:
    """Lab time that passes only when someone sleeps on it, and then at once; thread-safe.

    ``path``: keep the time in that file so that other processes on the host can share the
    clock (:meth:`spec`); the file is created holding ``start_s`` if it does not exist, and
    an existing one is joined as it is.
    """

    kind = "virtual"

    def __init__(self, start_s: float = 0.0, *, path: str | Path | None = None):
        start = _duration(start_s)
        self._lock = threading.Lock()
        self.path = None if path is None else Path(path)
        self._file: BinaryIO | None = None
        self._mem: bytearray | mmap.mmap = bytearray(struct.pack(_FORMAT, start))
        if self.path is None:
            return
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        file = os.fdopen(fd, "r+b")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            if os.fstat(fd).st_size < _SIZE:
                os.pwrite(fd, struct.pack(_FORMAT, start), 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
            self._mem = mmap.mmap(fd, _SIZE)
        except BaseException:
            file.close()
            raise
        self._file = file

    def _locked(self) -> _Locked:
        return _Locked(self._lock, None if self._file is None else self._file.fileno())

    def monotonic(self) -> float:
        with self._locked():
            return struct.unpack_from(_FORMAT, self._mem)[0]

    def sleep(self, seconds: float) -> None:
        s = _duration(seconds)
        with self._locked():
            now = struct.unpack_from(_FORMAT, self._mem)[0]
            struct.pack_into(_FORMAT, self._mem, 0, now + s)

    def wait(self, event: threading.Event, seconds: float) -> bool:
        if not event.is_set():
            self.sleep(seconds)
        return event.is_set()

    def spec(self) -> dict[str, Any]:
        if self.path is None:
            raise RuntimeError(
                "this virtual clock lives in one process; give it a path to share it"
            )
        return {"kind": self.kind, "path": str(self.path)}

    def close(self) -> None:
        """Stop sharing: release the file; the clock goes on in this process from where it is."""
        with self._lock:
            if self._file is None:
                return
            shared = self._mem
            self._mem = bytearray(shared[:_SIZE])
            assert isinstance(shared, mmap.mmap)
            shared.close()
            self._file.close()
            self._file = None

    def __repr__(self) -> str:
        where = f", path={str(self.path)!r}" if self.path is not None else ""
        return f"VirtualClock({self.monotonic():.6f}{where})"


class _Locked:
    """The thread lock, and the file lock when the clock is shared between processes."""

    def __init__(self, lock: threading.Lock, fd: int | None):
        self._lock, self._fd = lock, fd

    def __enter__(self) -> None:
        self._lock.acquire()
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_EX)

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
        self._lock.release()


def clock_from_spec(spec: Any, where: str = "clock") -> WallClock | VirtualClock:
    """The clock a :meth:`Clock.spec` describes (``{"kind": "wall"}`` or ``{"kind":
    "virtual", "path": ...}``); a bad spec is a ValueError naming ``where``."""
    kind = spec.get("kind") if isinstance(spec, dict) else None
    if kind == "wall":
        return WALL_CLOCK
    if kind == "virtual" and isinstance(spec.get("path"), str) and spec["path"]:
        return VirtualClock(path=spec["path"])
    raise ValueError(
        f"{where}: expected {{'kind': 'wall'}} or {{'kind': 'virtual', 'path': FILE}}, got {spec!r}"
    )
