"""Azimuth rotators and positioners: Yaesu GS-232B, FLIR PTU, Hamlib rotctld.

The monostatic mapping campaign (``mmwave-mobile-sensing-and-mapping``) turns its two horns
on mechanical rotators; the drivers here share one surface (ARCHITECTURE.md, "A few driver
surfaces")::

    rot = open_rotator("gs232b", "/dev/ttyUSB0", limits_deg=(0, 450))
    rot.azimuth_deg                # read from the device on every access, never cached
    rot.move_to(30.0)              # cable-wrap aware, waits until within tolerance
    rot.stop(); rot.close()        # close() stops motion first

Cable wrap. A rotator's allowed range ``[min, max]`` may span more than one turn (a GS-232B
in 450 deg "overlap" mode, a positioner with -180..+540 deg of cable). A requested azimuth
``a`` is taken modulo 360: its equivalents ``a + 360 k`` that lie inside the limits are the
candidates, and the one closest to the current position is commanded, so a move from 350 to
10 deg with limits -180..540 goes forward to 370 instead of turning 340 deg back. No
candidate inside the limits is a :class:`SafetyLimitError`, raised before anything is sent.

Arrival. With ``wait=True`` the position is polled every ``poll_interval_s`` until it is
within ``tolerance_deg`` of the commanded target. A rotator that stops short (no progress of
more than ``stall_progress_deg`` over ``stall_polls`` polls) or that has not arrived after
``timeout_s`` raises :class:`MoveTimeout` (an :class:`InstrumentTimeout`) carrying the last
azimuth read; motion is stopped before raising.
Polls and timeouts are on the rotator's ``clock`` (:mod:`instruments.clock`): the host's clock
in the lab, a dry run's virtual lab clock, on which a slew takes its modelled time at once.
"""

from __future__ import annotations

import abc
import logging
import math
import re
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import numpy as np

from instruments.base import (
    BadReply,
    CommandRejected,
    InstrumentError,
    InstrumentTimeout,
    SafetyLimitError,
    TextInstrument,
)
from instruments.checks import finite as _finite
from instruments.checks import positive as _positive
from instruments.clock import WALL_CLOCK, Clock
from instruments.serial_transport import SerialTransport

log = logging.getLogger("mmsense.instruments.rotator")

FULL_TURN_DEG = 360.0
_EPS_DEG = 1e-9


class MoveTimeout(InstrumentTimeout):
    """A move that did not reach its target: it stalled short of it or ran out of time.

    ``target_deg`` is the commanded azimuth, ``last_azimuth_deg`` the last one read,
    ``stalled`` tells a rotator that stopped moving from one that was merely too slow.
    """

    def __init__(
        self,
        message: str,
        *,
        instrument: str,
        command: str | None,
        target_deg: float,
        last_azimuth_deg: float,
        stalled: bool,
    ):
        self.target_deg = target_deg
        self.last_azimuth_deg = last_azimuth_deg
        self.stalled = stalled
        super().__init__(
            message,
            instrument=instrument,
            command=command,
            reply=f"azimuth {last_azimuth_deg:.3f} deg",
        )


class RotctldError(CommandRejected):
    """rotctld answered ``RPRT n`` with n < 0; ``code`` is n (Hamlib error -n)."""

    def __init__(self, message: str, *, code: int, **kw: Any):
        self.code = code
        super().__init__(message, **kw)


# =========================================================================== cable wrap


def equivalent_azimuths_deg(azimuth_deg: float, limits_deg: tuple[float, float]) -> np.ndarray:
    """All ``azimuth_deg + 360 k`` (integer k) inside ``[min, max]``, ascending."""
    lo, hi = limits_deg
    first = lo + (azimuth_deg - lo) % FULL_TURN_DEG
    if first - FULL_TURN_DEG >= lo - _EPS_DEG:  # float modulo landing just below a full turn
        first -= FULL_TURN_DEG
    return np.arange(first, hi + _EPS_DEG, FULL_TURN_DEG)


def nearest_equivalent_deg(
    azimuth_deg: float, limits_deg: tuple[float, float], current_deg: float
) -> float:
    """The equivalent of ``azimuth_deg`` (mod 360) inside the limits closest to ``current_deg``.

    Ties (exactly half a turn either way) go to the candidate nearer the middle of the range,
    which keeps most cable in reserve. Raises :class:`ValueError` if there is no candidate.
    """
    candidates = equivalent_azimuths_deg(azimuth_deg, limits_deg)
    if candidates.size == 0:
        raise ValueError(f"{azimuth_deg:g} deg has no equivalent inside {limits_deg}")
    centre = 0.5 * (limits_deg[0] + limits_deg[1])
    order = np.lexsort((np.abs(candidates - centre), np.abs(candidates - current_deg)))
    return float(candidates[order[0]])


# =========================================================================== interface


class Rotator(TextInstrument, abc.ABC):
    """What every azimuth positioner offers; subclasses implement the protocol hooks.

    ``device_range_deg`` is what the protocol can express at all (GS-232B: 0..450);
    ``limits_deg`` are the soft limits every move is checked against before it is sent.
    """

    protocol: ClassVar[str] = "?"
    # the link: command and reply terminations of the protocol
    write_termination: ClassVar[str] = "\n"
    read_termination: ClassVar[str] = "\n"
    # what ``timeout_s``, ``poll_interval_s`` and ``stall_progress_deg`` default to (None)
    default_timeout_s: ClassVar[float] = 1.0
    default_poll_interval_s: ClassVar[float] = 0.2
    default_stall_progress_deg: ClassVar[float] = 0.1
    # what the protocol can express at all; soft limits when ``limits_deg`` is None
    device_range: ClassVar[tuple[float, float]] = (-math.inf, math.inf)
    default_limits_deg: ClassVar[tuple[float, float] | None] = None

    @classmethod
    def link_options(cls, cfg: Any) -> dict[str, Any]:
        """Constructor arguments of the link, from a rotator config section (a serial line:
        its baud rate)."""
        return {"baudrate": cfg.baudrate}

    def __init__(
        self,
        port: str,
        *,
        limits_deg: Sequence[float] | None = None,
        name: str | None = None,
        timeout_s: float | None = None,
        poll_interval_s: float | None = None,
        baudrate: int = 9600,
        stall_polls: int = 3,
        stall_progress_deg: float | None = None,
        clock: Clock = WALL_CLOCK,
    ):
        """Open the link on ``port``, run the protocol's :meth:`_handshake`, set the soft
        limits (None: ``default_limits_deg``, else the device range). A ``None`` option takes
        the protocol's default (the ``default_*`` class attributes); ``baudrate`` is the
        serial line's (a TCP link has none)."""
        transport = SerialTransport(
            port,
            baudrate=baudrate,
            timeout_s=self.default_timeout_s if timeout_s is None else timeout_s,
            write_termination=self.write_termination,
            read_termination=self.read_termination,
        )
        super().__init__(transport, name=name)
        self.clock = clock  # what polling waits on (instruments.clock: a dry run's is virtual)
        self.device_range_deg: tuple[float, float] = self.device_range
        self._limits_deg: tuple[float, float] = (0.0, FULL_TURN_DEG)
        self.last_target_deg: float | None = None
        try:
            self.poll_interval_s = _positive(
                "poll_interval_s",
                self.default_poll_interval_s if poll_interval_s is None else poll_interval_s,
            )
            if isinstance(stall_polls, bool) or not isinstance(stall_polls, int) or stall_polls < 1:
                raise ValueError(f"stall_polls must be a positive integer, got {stall_polls!r}")
            self.stall_polls = stall_polls
            self.stall_progress_deg = _positive(
                "stall_progress_deg",
                self.default_stall_progress_deg
                if stall_progress_deg is None
                else stall_progress_deg,
            )
            self._handshake()
            self._set_limits(self.default_limits_deg if limits_deg is None else limits_deg)
        except Exception:
            self._open_failed()
            raise

    # -- limits
    @property
    def limits_deg(self) -> tuple[float, float]:
        """Soft limits (min, max) in the rotator's own azimuth frame."""
        return self._limits_deg

    def _set_limits(self, limits_deg: Sequence[float] | None) -> None:
        if limits_deg is None:
            lo, hi = self.device_range_deg
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError(f"{self.name}: limits_deg is required for this rotator")
            self._limits_deg = (lo, hi)
            return
        lo, hi = _limits_pair(limits_deg)
        dlo, dhi = self.device_range_deg
        slack = self._limit_slack_deg()
        if lo < dlo - slack or hi > dhi + slack:
            raise ValueError(
                f"{self.name}: limits_deg ({lo:g}, {hi:g}) exceed the range this "
                f"{self.protocol} rotator accepts, [{dlo:g}, {dhi:g}] deg"
            )
        self._limits_deg = (lo, hi)

    # -- the shared surface
    @property
    def azimuth_deg(self) -> float:
        """The azimuth the device reports now (deg)."""
        return self._read_azimuth_deg()

    def move_to(
        self,
        azimuth_deg: float,
        *,
        wait: bool = True,
        tolerance_deg: float = 0.5,
        timeout_s: float = 60.0,
    ) -> float:
        """Turn to ``azimuth_deg`` (mod 360) the cable-wrap-aware way; returns the target.

        The returned value is the commanded azimuth in the rotator's frame (e.g. 370 for a
        request of 10 from 350 with -180..540 limits), quantised to what the protocol can
        express. Raises :class:`SafetyLimitError` (nothing sent) when no equivalent azimuth
        lies inside :attr:`limits_deg`, :class:`MoveTimeout` when ``wait`` and the rotator
        stalls or does not arrive within ``timeout_s``.
        """
        request = _finite("azimuth_deg", azimuth_deg)
        tolerance = _positive("tolerance_deg", tolerance_deg)
        limit_s = _positive("timeout_s", timeout_s)
        candidates = equivalent_azimuths_deg(request, self._limits_deg)
        if candidates.size == 0:
            lo, hi = self._limits_deg
            raise SafetyLimitError(
                f"azimuth {request:g} deg (mod 360) is outside the soft limits "
                f"[{lo:g}, {hi:g}] deg",
                instrument=self.name,
            )
        if candidates.size == 1:
            target = float(candidates[0])
        else:
            target = nearest_equivalent_deg(request, self._limits_deg, self.azimuth_deg)
        target = self._quantise_deg(target)
        command = self._command_move(target)
        self.last_target_deg = target
        log.info("%s: moving to %.3f deg (requested %.3f)", self.name, target, request)
        if wait:
            self._wait_until_at(target, command, tolerance, limit_s)
        return target

    def wait_until_arrived(self, *, tolerance_deg: float = 0.5, timeout_s: float = 60.0) -> None:
        """Wait for the last :meth:`move_to` (e.g. one sent with ``wait=False``) to arrive.

        Same stall and timeout detection as ``move_to(wait=True)``; lets a caller start several
        rotators first and then wait for all of them.
        """
        if self.last_target_deg is None:
            return
        self._wait_until_at(
            self.last_target_deg,
            f"(waiting for {self.last_target_deg:g} deg)",
            _positive("tolerance_deg", tolerance_deg),
            _positive("timeout_s", timeout_s),
        )

    def stop(self) -> None:
        """Stop all motion now."""
        self._command_stop()

    def settings(self) -> dict[str, Any]:
        """Azimuth now, soft limits, and the last commanded target."""
        return {
            "azimuth_deg": self.azimuth_deg,
            "limits_deg": list(self.limits_deg),
            "last_target_deg": self.last_target_deg,
        }

    def _make_safe(self) -> None:
        try:
            self.stop()
        except InstrumentError as exc:  # the link may already be gone; close anyway
            log.warning("%s: could not stop on close: %s", self.name, exc)

    def _wait_until_at(self, target: float, command: str, tolerance: float, limit_s: float) -> None:
        clock = self.clock
        deadline = clock.monotonic() + limit_s
        recent: deque[float] = deque(maxlen=self.stall_polls + 1)
        while True:
            az = self.azimuth_deg
            if abs(az - target) <= tolerance:
                return
            recent.append(az)
            stalled = len(recent) == recent.maxlen and max(recent) - min(recent) < (
                self.stall_progress_deg
            )
            late = clock.monotonic() >= deadline
            if stalled or late:
                self._make_safe()
                why = (
                    f"stopped short at {az:.3f} deg, {abs(target - az):.3f} deg from the "
                    f"target {target:.3f} deg (no progress over {self.stall_polls} polls)"
                    if stalled
                    else f"not at {target:.3f} deg after {limit_s:g} s; last at {az:.3f} deg"
                )
                raise MoveTimeout(
                    why,
                    instrument=self.name,
                    command=command,
                    target_deg=target,
                    last_azimuth_deg=az,
                    stalled=stalled,
                )
            clock.sleep(min(self.poll_interval_s, max(0.0, deadline - clock.monotonic())))

    # -- protocol hooks
    @abc.abstractmethod
    def _read_azimuth_deg(self) -> float: ...

    @abc.abstractmethod
    def _command_move(self, target_deg: float) -> str:
        """Send the move; return the command text (for errors)."""

    @abc.abstractmethod
    def _command_stop(self) -> None: ...

    def _quantise_deg(self, target_deg: float) -> float:
        """The nearest azimuth the protocol can command (default: exact)."""
        return target_deg

    def _limit_slack_deg(self) -> float:
        """How far soft limits may poke past ``device_range_deg`` (its quantisation)."""
        return _EPS_DEG

    def _handshake(self) -> None:
        """What the protocol does at open, before the soft limits are set (default: nothing;
        a protocol that reads its range sets ``device_range_deg`` here)."""

    def _link(self, call: Callable[..., Any], *args: Any, **kw: Any) -> Any:
        """A transport call outside ``write``/``query``, its errors naming the rotator by its
        name (the role, e.g. ``bs_rotator``) as those do, not by the port: the runner re-opens
        a lost instrument by that name."""
        try:
            return call(*args, **kw)
        except InstrumentError as exc:
            raise exc.relabel(self.name) from exc.__cause__

    def _open_failed(self) -> None:
        """Release the transport when the constructor's handshake fails."""
        self._closed = True
        self.transport.close()


# =========================================================================== GS-232B


class GS232Rotator(Rotator):
    """Yaesu GS-232B computer-control interface (also GS-232A replies; K3NG emulations).

    Protocol (GS-232B manual; Hamlib ``rotators/gs232a/gs232b.c``): ASCII commands ending in
    CR, not echoed; a CR follows every command, preceded by data and followed by LF when the
    command returns data. ``C2`` reads ``AZ=aaa  EL=eee`` (some azimuth-only units answer
    ``AZ=aaa``, the GS-232A ``+0aaa+0eee``); ``Maaa`` turns the azimuth to aaa whole degrees,
    ``S`` stops all rotation; ``?>`` means the command was not accepted. Azimuths are whole
    degrees in 0..450 (the 450 deg range needs the controller in overlap mode, ``P45``). The
    unit has no identification command.

    Setting commands (``Maaa``, ``S``): the manual has the controller answer a CR, but some
    controllers send nothing (Hamlib's ``gs232b.c`` reads no reply after ``W`` and flushes the
    input before the next command). Both are accepted: the driver waits ``ack_window_s`` for a
    reply, takes silence as acceptance, ``?>`` as a refusal (:class:`CommandRejected`), and a
    late CR is flushed before the next query. A move that silence hid a problem with still
    fails: it does not arrive (:class:`MoveTimeout`).
    """

    protocol = "gs232b"
    write_termination = "\r"
    read_termination = "\r"
    default_stall_progress_deg = 0.5
    device_range = (0.0, 450.0)
    default_limits_deg = (0.0, FULL_TURN_DEG)

    _AZ_B = re.compile(r"AZ=\s*([-+]?\d+(?:\.\d+)?)")
    _AZ_A = re.compile(r"^\+(\d{4})")

    def __init__(self, port: str, *, ack_window_s: float = 0.2, **options: Any):
        """``options``: those of :class:`Rotator`."""
        self.ack_window_s = _positive("ack_window_s", ack_window_s)
        super().__init__(port, **options)

    def identify(self) -> str:
        return f"Yaesu GS-232B (no identification command) on {self.transport.resource}"

    def _refuse_rejected(self, command: str, reply: str) -> None:
        """GS-232B answers a command it does not accept with '?' (e.g. '?>')."""
        if reply.startswith("?"):
            raise CommandRejected(
                "GS-232B did not accept the command",
                instrument=self.name,
                command=command,
                reply=reply,
            )

    def _transaction(self, command: str) -> str:
        reply = self.query(command)
        self._refuse_rejected(command, reply)
        return reply

    def _read_azimuth_deg(self) -> float:
        reply = self._transaction("C2")
        m = self._AZ_B.search(reply) or self._AZ_A.search(reply)
        if m is None:
            raise BadReply(
                "expected 'AZ=aaa  EL=eee'", instrument=self.name, command="C2", reply=reply
            )
        return float(m.group(1))

    def _quantise_deg(self, target_deg: float) -> float:
        return float(round(target_deg))

    def _setting(self, command: str) -> None:
        """Send a setting command; a CR, or nothing within ``ack_window_s``, accepts it."""
        self._link(self.transport.flush_input)
        self.write(command)
        window = min(self.ack_window_s, self.transport.timeout_s)
        try:
            reply = self._link(self.transport.read_until, lambda line: True, timeout_s=window)[0]
        except InstrumentTimeout:
            return  # a controller that answers settings with nothing (as Hamlib expects)
        self._refuse_rejected(command, reply)
        if reply:
            raise BadReply(
                "expected an empty acknowledgement",
                instrument=self.name,
                command=command,
                reply=reply,
            )

    def _command_move(self, target_deg: float) -> str:
        command = f"M{round(target_deg):03d}"
        self._setting(command)
        return command

    def _command_stop(self) -> None:
        self._setting("S")


# =========================================================================== FLIR PTU


class PTURotator(Rotator):
    """FLIR (Directed Perception) pan-tilt unit, pan axis, ASCII command set (PTU-D46/E46).

    Protocol (FLIR PTU command reference; replies as seen by open drivers for real units):
    commands are delimited by a space (or CR/LF); replies start with ``*`` (done) or ``!``
    (error, followed by a message) and end with CR LF. At open the driver clears partial
    input, disables echo (``ED``), selects terse feedback (``FT``, replies like ``* 1000``)
    and independent position control (``CI``), then reads the pan resolution ``PR``
    (arc-seconds per position; 185.1428 on a PTU-D46-17) and the pan limits ``PN``/``PX``.

    Positions are integers: ``positions = round(azimuth_deg * 3600 / PR)`` and
    ``azimuth_deg = positions * PR / 3600``. The pan angle is the PTU's own, with its sign
    convention. After power-up the unit runs a reset calibration and does not answer until it
    has finished; the first command is retried for up to ``startup_timeout_s``. With
    ``reset_on_open`` the driver runs the reset (``R``) itself and waits up to
    ``reset_timeout_s`` for its completion (``... *``).
    """

    protocol = "ptu"
    write_termination = " "
    read_termination = "\n"
    default_poll_interval_s = 0.1

    _NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?")

    def __init__(
        self,
        port: str,
        *,
        startup_timeout_s: float = 30.0,
        reset_on_open: bool = False,
        reset_timeout_s: float = 60.0,
        **options: Any,
    ):
        """``options``: those of :class:`Rotator`."""
        self.startup_timeout_s = _positive("startup_timeout_s", startup_timeout_s)
        self.reset_timeout_s = _positive("reset_timeout_s", reset_timeout_s)
        self.reset_on_open = bool(reset_on_open)
        self.resolution_arcsec = math.nan
        self._pan_limits = (0, 0)
        super().__init__(port, **options)

    @property
    def resolution_deg(self) -> float:
        """Degrees per pan position (``PR`` / 3600)."""
        return self.resolution_arcsec / 3600.0

    def identify(self) -> str:
        return self._exchange("V")

    def reset(self) -> None:
        """Run the PTU's reset calibration (``R``) and wait until it reports completion."""
        self._link(self.transport.flush_input)
        self.write("R")
        lines = self._link(
            self.transport.read_until,
            lambda line: line.rstrip().endswith("*"),
            timeout_s=self.reset_timeout_s,
        )
        log.info("%s: reset done (%s)", self.name, lines[-1])

    def _handshake(self) -> None:
        self.write("")  # a bare delimiter ends any partial command left in the unit
        self.clock.sleep(0.05)
        self._link(self.transport.flush_input)
        deadline = self.clock.monotonic() + self.startup_timeout_s
        while True:  # the unit is silent until its power-up reset has finished
            asked_s = self.clock.monotonic()
            try:
                self._exchange("ED")
                break
            except InstrumentTimeout:
                # the unanswered command took its timeout, on whichever clock the run keeps
                waited_s = self.clock.monotonic() - asked_s
                self.clock.sleep(max(0.0, self.transport.timeout_s - waited_s))
                if self.clock.monotonic() >= deadline:
                    raise InstrumentTimeout(
                        f"no answer within startup_timeout_s={self.startup_timeout_s:g} s "
                        "(still resetting after power-up, or wrong port/baud rate?)",
                        instrument=self.name,
                        command="ED",
                    ) from None
        if self.reset_on_open:
            self.reset()
        self._exchange("FT")
        self._exchange("CI")
        self.resolution_arcsec = self._number("PR")
        if not (math.isfinite(self.resolution_arcsec) and self.resolution_arcsec > 0):
            raise BadReply(
                "pan resolution must be positive",
                instrument=self.name,
                command="PR",
                reply=str(self.resolution_arcsec),
            )
        self._pan_limits = (round(self._number("PN")), round(self._number("PX")))
        pn, px = self._pan_limits
        self.device_range_deg = (pn * self.resolution_deg, px * self.resolution_deg)

    def _exchange(self, command: str) -> str:
        """Send one command; return the payload after ``*`` (``!`` -> CommandRejected).

        The reply line is located by its first ``*`` or ``!``, so an echo of the command
        (echo still on, or a CR echoed on its own line) is skipped.
        """
        self._link(self.transport.flush_input)
        self.write(command)
        lines = self._link(self.transport.read_until, lambda line: "*" in line or "!" in line)
        line = lines[-1]
        start = min(i for i in (line.find("*"), line.find("!")) if i >= 0)
        reply = line[start:].strip()
        log.debug("%s >> %s", self.name, reply)
        if reply.startswith("!"):
            raise CommandRejected(
                f"PTU refused the command: {reply[1:].strip()}",
                instrument=self.name,
                command=command,
                reply=reply,
            )
        return reply[1:].strip()

    def _number(self, command: str) -> float:
        payload = self._exchange(command)
        numbers = self._NUMBER.findall(payload)
        if len(numbers) != 1:
            raise BadReply(
                "expected one number", instrument=self.name, command=command, reply=payload
            )
        return float(numbers[0])

    def positions(self, azimuth_deg: float) -> int:
        """Pan positions for an azimuth: round(deg * 3600 / PR), kept inside PN..PX."""
        pn, px = self._pan_limits
        return min(max(round(azimuth_deg / self.resolution_deg), pn), px)

    def _limit_slack_deg(self) -> float:
        return self.resolution_deg

    def _read_azimuth_deg(self) -> float:
        return self._number("PP") * self.resolution_deg

    def _quantise_deg(self, target_deg: float) -> float:
        return self.positions(target_deg) * self.resolution_deg

    def _command_move(self, target_deg: float) -> str:
        command = f"PP{self.positions(target_deg)}"
        self._exchange(command)
        return command

    def _command_stop(self) -> None:
        self._exchange("H")


# =========================================================================== rotctld

HAMLIB_ERRORS = {
    1: "invalid parameter",
    2: "invalid configuration",
    3: "memory shortage",
    4: "function not implemented",
    5: "communication timed out",
    6: "I/O error",
    7: "internal Hamlib error",
    8: "protocol error",
    9: "command rejected by the rotator",
    10: "command performed, but argument truncated",
    11: "function not available",
    12: "target VFO unaccessible",
    13: "communication bus error",
    14: "communication bus collision",
    15: "NULL handle or invalid pointer parameter",
    16: "invalid VFO",
    17: "argument out of domain of function",
    18: "function deprecated",
    19: "security error",
    20: "device not powered on",
}
"""Hamlib ``rig_errcode_e`` (rig.h): rotctld reports ``RPRT -n`` for error n."""


class RotctldRotator(Rotator):
    """A rotator served by Hamlib's ``rotctld`` (default port 4533), e.g. ``socket://host:4533``.

    Default response protocol, one command per line (Hamlib ``rotctld(1)``, and what its
    own client ``netrotctl`` parses): ``P az el`` answers ``RPRT 0``; ``p`` answers two
    lines, azimuth then elevation; ``S`` stops; ``_`` returns one information line;
    ``\\dump_state`` returns the protocol version, the model, ``key=value`` lines with
    ``min_az``/``max_az`` and ``done``. ``RPRT n`` with n < 0 is Hamlib error -n
    (:data:`HAMLIB_ERRORS`, e.g. -1 invalid parameter, -9 command rejected, -11 not available)
    and raises :class:`CommandRejected`. rotctld takes ``P`` with an elevation; the driver
    sends ``elevation_deg`` (0 by default) with every azimuth move.
    """

    protocol = "rotctld"
    default_timeout_s = 2.0

    @classmethod
    def link_options(cls, cfg: Any) -> dict[str, Any]:
        return {}  # a TCP link to the daemon: no baud rate

    def __init__(self, port: str, *, elevation_deg: float = 0.0, **options: Any):
        """``options``: those of :class:`Rotator` (its ``baudrate`` unused: a TCP link)."""
        self.elevation_deg = _finite("elevation_deg", elevation_deg)
        super().__init__(port, **options)

    def _handshake(self) -> None:
        state = self.dump_state()
        try:
            self.device_range_deg = (float(state["min_az"]), float(state["max_az"]))
        except KeyError as exc:
            raise BadReply(
                f"\\dump_state lacks {exc}", instrument=self.name, command="\\dump_state"
            ) from None

    def identify(self) -> str:
        info = self._checked(self.query("_"), "_")
        return f"Hamlib rotctld at {self.transport.resource}: {info}"

    def dump_state(self) -> dict[str, str]:
        """The daemon's ``\\dump_state`` block as ``{key: value}`` (protocol version 1)."""
        self._link(self.transport.flush_input)
        self.write("\\dump_state")
        first = self._checked(self._link(self.transport.read), "\\dump_state")
        if first.strip() != "1":
            raise BadReply(
                "only dump_state protocol version 1 is understood",
                instrument=self.name,
                command="\\dump_state",
                reply=first,
            )
        lines = self._link(self.transport.read_until, lambda line: line.strip() == "done")
        return dict(line.split("=", 1) for line in lines[1:-1] if "=" in line)

    def _checked(self, line: str, command: str) -> str:
        """Raise CommandRejected for ``RPRT n`` with n < 0; return the line otherwise."""
        if line.startswith("RPRT"):
            try:
                code = int(line.split()[1])
            except (IndexError, ValueError):
                raise BadReply(
                    "malformed RPRT line", instrument=self.name, command=command, reply=line
                ) from None
            if code < 0:
                meaning = HAMLIB_ERRORS.get(-code, "unknown Hamlib error")
                raise RotctldError(
                    f"rotctld error {code} ({meaning})",
                    code=code,
                    instrument=self.name,
                    command=command,
                    reply=line,
                )
        return line

    def _expect_ok(self, command: str) -> None:
        reply = self._checked(self.query(command), command)
        if reply.strip() != "RPRT 0":
            raise BadReply("expected 'RPRT 0'", instrument=self.name, command=command, reply=reply)

    def _read_azimuth_deg(self) -> float:
        self._link(self.transport.flush_input)
        self.write("p")
        first = self._checked(self._link(self.transport.read), "p")
        second = self._link(self.transport.read)
        try:
            return float(first)
        except ValueError:
            raise BadReply(
                "expected the azimuth in degrees",
                instrument=self.name,
                command="p",
                reply=f"{first}\n{second}",
            ) from None

    def _command_move(self, target_deg: float) -> str:
        command = f"P {target_deg:.6f} {self.elevation_deg:.6f}"
        self._expect_ok(command)
        return command

    def _command_stop(self) -> None:
        self._expect_ok("S")


# =========================================================================== factory


def open_rotator(driver: str, port: str, **kw: Any) -> Rotator:
    """Open a rotator by its driver name in the registry (:mod:`instruments.catalog`:
    ``"gs232b"``, ``"ptu"``, ``"rotctld"``, ...)."""
    from instruments.catalog import driver as registry_entry

    cls = registry_entry(driver, "rotator").load()
    try:
        return cls(port, **kw)
    except InstrumentError as exc:  # the port could not be opened: name the role, not the port
        raise exc.relabel(kw.get("name") or port) from exc.__cause__


# =========================================================================== helpers


def _limits_pair(value: Any) -> tuple[float, float]:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise TypeError(f"limits_deg must be a (min, max) pair of degrees, got {value!r}") from None
    lo, hi = _finite("limits_deg min", lo), _finite("limits_deg max", hi)
    if not lo < hi:
        raise ValueError(f"limits_deg must have min < max, got ({lo:g}, {hi:g})")
    return lo, hi
