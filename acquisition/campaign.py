"""The campaign runner: executes a plan, owns retries, faults, safety and the manifest.

A plan (:mod:`acquisition.plan`) says what to measure and in what order; an *executor* knows
how to carry out one step on one kind of lab (:class:`MonostaticExecutor`); the
:class:`CampaignRunner` decides everything else:

* **Retries.** A step that raises an :class:`~instruments.base.InstrumentError` is retried up
  to ``faults.max_retries`` times after the executor's ``recover`` (re-open a lost link,
  re-apply the settings). Settings, moves and captures are idempotent, so every fault but a
  safety refusal is safe to retry. When retries run out, ``faults.on_exhausted`` says
  whether to stop or to skip the step (a skipped capture stays missing and ``resume`` will
  measure it later).
* **The manifest.** Every completed, verified capture and every fault is a fsynced line, in
  plan order; a capture's line only once it is durable on disk.
* **Overlap.** A capture is saved on a background thread (:mod:`acquisition.capture_writer`,
  one save in flight) while the next capture is acquired; see :class:`CampaignRunner`.
* **Safety.** SIGINT and SIGTERM raise :class:`CampaignInterrupted` in the main thread; every
  exit path (normal, fault, interrupt) makes every instrument safe (RF off, motion stopped)
  before closing it, a capture in progress is discarded (it never got its metadata) and the
  capture being saved is finished and recorded.
* **Resume.** Steps whose captures are all complete and verified on disk are skipped, so only
  what is missing is re-measured.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import math
import shutil
import signal
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Protocol

import numpy as np

from acquisition.capture_writer import CaptureWriter, PendingSave
from acquisition.config import BistaticCampaign, Campaign, FaultPolicy, MonostaticCampaign
from acquisition.lab import Lab
from acquisition.monitor import events as monitor_events
from acquisition.plan import Capture, MoveCart, MoveUe, Orient, Plan, PointHorns, Step
from acquisition.recorder import CaptureFields, discard_incomplete, save_capture, save_reference
from acquisition.run_dir import RunDirectory
from instruments.base import (
    DriverNotAvailable,
    InstrumentDisconnected,
    InstrumentError,
    SafetyLimitError,
)
from instruments.clock import WALL_CLOCK, Clock

log = logging.getLogger("mmsense.campaign")

LEVELS = {MoveCart: 0, MoveUe: 0, PointHorns: 1, Orient: 1}  # captures are level 2
NEVER_RETRY = (SafetyLimitError, DriverNotAvailable)


class CampaignInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM: stop cleanly (RF off, partial capture discarded)."""

    def __init__(self, signal_name: str):
        self.signal_name = signal_name
        super().__init__(signal_name)


class CampaignAborted(RuntimeError):
    """A fault that could not be recovered within the fault policy stopped the campaign."""

    def __init__(self, step: Step | None, error: InstrumentError):
        self.step, self.error = step, error
        where = step.describe() if step is not None else "preparing the instruments"
        super().__init__(f"campaign stopped while {where}: {error}")


class DiskFullError(RuntimeError):
    """The run directory's disk filled up (ENOSPC, EDQUOT). What is on disk stays consistent
    (a capture being written is discarded), so ``resume`` finishes the run once there is room;
    the message says how much the rest of the plan needs."""

    def __init__(
        self, where: str, error: OSError, *, free_bytes: int, needed_bytes: int, left: int
    ):
        self.free_bytes, self.needed_bytes, self.left = free_bytes, needed_bytes, left
        super().__init__(
            f"disk full while {where} ({error.strerror or error}): {_gb(free_bytes)} free, "
            f"the {left} capture(s) left need about {_gb(needed_bytes)}; make room (or move "
            "the run directory to a larger disk), then finish with 'resume'"
        )


def _gb(n: int) -> str:
    return f"{n / 1e9:.3f} GB" if n >= 1e7 else f"{n / 1e6:.3f} MB"


DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


class _SignalHold:
    """While ``depth`` > 0 the handler of :func:`stop_on_signals` notes a signal in ``held``
    instead of raising (see :func:`signals_held`)."""

    depth = 0
    held: str | None = None


_HOLD = _SignalHold()


@contextlib.contextmanager
def signals_held(*, reraise: bool = True) -> Iterator[None]:
    """Hold SIGINT and SIGTERM for a block that must not be cut half-way (a capture's save
    waited for, its manifest line and bookkeeping; the next save handed over): a signal met
    inside raises :class:`CampaignInterrupted` when the block ends (with ``reraise``; without,
    on a path that is ending the run anyway, or when the block raises, it is dropped). Only
    :func:`stop_on_signals`'s handler holds; elsewhere this changes nothing."""
    _HOLD.depth += 1
    try:
        yield
    finally:
        _HOLD.depth -= 1
        name = _HOLD.held if _HOLD.depth == 0 else None
        if name is not None:
            _HOLD.held = None
    if name is not None and reraise:
        raise CampaignInterrupted(name)


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """Turn SIGINT and SIGTERM into :class:`CampaignInterrupted` for the duration (held inside
    :func:`signals_held`)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        name = signal.Signals(signum).name
        if _HOLD.depth:
            _HOLD.held = _HOLD.held or name
            return
        raise CampaignInterrupted(name)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


class Person(Protocol):
    """Whoever moves what has no motor: a person at a prompt, or the simulator."""

    def move_cart(self, step: MoveCart) -> None: ...

    def move_ue(self, step: MoveUe) -> None: ...


class PromptPerson:
    """Asks the person in the lab to move the cart or the UE, and waits for Enter."""

    def __init__(self, ask: Callable[[str], str] = input):
        self.ask = ask

    def _wait(self, text: str) -> None:
        try:
            self.ask(f"{text} -- press Enter when done ")
        except EOFError:
            raise CampaignInterrupted("EOF at prompt") from None

    def move_cart(self, step: MoveCart) -> None:
        self._wait(step.describe())

    def move_ue(self, step: MoveUe) -> None:
        self._wait(step.describe())

    def turn_arrays(self, step: Orient) -> None:
        """A bistatic node without a rotator: the person turns its array."""
        self._wait(step.describe())


class Executor(Protocol):
    """Carries out steps on one lab. ``execute`` returns, for a capture, its manifest record
    (saved already) or a :class:`~acquisition.capture_writer.PendingSave` (acquired, to be
    saved by the runner's writer while the next steps run)."""

    def prepare(self) -> None: ...

    def execute(self, step: Step) -> dict[str, Any] | PendingSave | None: ...

    def recover(self, step: Step | None, error: InstrumentError) -> None: ...


class Hooks(Protocol):
    def before_step(self, index: int, step: Step) -> None: ...


def capture_record(step: Capture | Any, sha512: str, **fields: Any) -> dict[str, Any]:
    """The manifest record of a capture an executor saved (what ``Executor.execute`` returns):
    its id, samples, sha512 and bytes on disk (ci16, 4 bytes a sample), then ``fields``."""
    n = int(step.n_samples)
    return {"capture_id": step.capture_id, "samples": n, "sha512": sha512, "bytes": n * 4, **fields}


# ----------------------------------------------------------------------------- progress


@dataclass
class Progress:
    """What the live display shows; updated by the runner, rendered by :class:`ProgressView`.

    Times are on the lab clock (:mod:`instruments.clock`): in a dry run on the virtual clock the
    rate and the ETA are those the lab would see, not the simulation's.
    """

    total_captures: int
    done_captures: int = 0
    skipped_captures: int = 0
    faults: int = 0
    bytes_written: int = 0
    clock: Clock = WALL_CLOCK
    started_s: float = math.nan  # on ``clock``; nan: now
    current: str = ""
    location: str = ""

    def __post_init__(self) -> None:
        if math.isnan(self.started_s):
            self.started_s = self.clock.monotonic()

    def elapsed_s(self) -> float:
        return self.clock.monotonic() - self.started_s

    def rate_mb_s(self) -> float:
        elapsed = self.elapsed_s()
        return self.bytes_written / elapsed / 1e6 if elapsed > 0 else 0.0

    def eta_s(self, done_this_run: int) -> float | None:
        elapsed = self.elapsed_s()
        left = self.total_captures - self.done_captures - self.skipped_captures
        if done_this_run <= 0:
            return None
        return elapsed / done_this_run * left


class ProgressView:
    """A rich live display on a terminal; a log line per location elsewhere (CI, pipes)."""

    def __init__(self, progress: Progress, *, live: bool | None = None):
        from rich.console import Console

        self.progress = progress
        self.console = Console(stderr=True, highlight=False)
        self.live = self.console.is_terminal if live is None else live
        self._done_at_start = progress.done_captures
        self._bar: Any = None
        self._task: Any = None

    def __enter__(self) -> ProgressView:
        if self.live:
            from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[rate]}"),
                TextColumn("faults {task.fields[faults]}"),
                TimeRemainingColumn(),
                console=self.console,
                transient=False,
            )
            self._bar.__enter__()
            self._task = self._bar.add_task(
                "captures",
                total=self.progress.total_captures,
                completed=self.progress.done_captures,
                rate="",
                faults=0,
            )
        return self

    def update(self) -> None:
        p = self.progress
        if self._bar is not None:
            self._bar.update(
                self._task,
                completed=p.done_captures + p.skipped_captures,
                description=f"{p.location} {p.current}".strip(),
                rate=f"{p.rate_mb_s():.1f} MB/s",
                faults=p.faults,
            )

    def note(self, text: str) -> None:
        if self._bar is not None:
            self._bar.console.print(text, markup=False, highlight=False)
        else:
            self.console.print(text, markup=False, highlight=False)

    def location_done(self) -> None:
        if self._bar is None:
            p = self.progress
            eta = p.eta_s(p.done_captures - self._done_at_start)
            eta_text = f", ETA {eta:.0f} s" if eta is not None else ""
            self.note(
                f"{p.location}: {p.done_captures}/{p.total_captures} captures, "
                f"{p.rate_mb_s():.1f} MB/s, {p.faults} fault(s){eta_text}"
            )

    def __exit__(self, *exc: Any) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)


# ----------------------------------------------------------------------------- runner


def needed_steps(steps: Sequence[Step], done: set[str]) -> list[bool]:
    """Which steps a (resumed) run must execute: captures not done, and the moves before them.

    A move/point step is needed when some capture after it, before the next step of the same
    or a higher level, is still missing.
    """
    needed = [False] * len(steps)
    pending = [False, False]  # a missing capture seen since the last step of level 0 / 1
    for i in range(len(steps) - 1, -1, -1):
        step = steps[i]
        capture_id = getattr(step, "capture_id", None)
        if capture_id is not None:
            needed[i] = capture_id not in done
            if needed[i]:
                pending = [True, True]
            continue
        level = LEVELS.get(type(step), 1)
        needed[i] = pending[level]
        for lv in range(level, 2):
            pending[lv] = False
    return needed


@dataclass
class RunOutcome:
    completed: list[str]
    skipped: list[str]
    faults: int
    interrupted: str | None = None


class CampaignRunner:
    """Executes ``plan`` with ``executor``, recording into ``run_dir``.

    Every capture record carries ``elapsed_s`` (lab time since this session started, on
    ``clock``, when the capture was acquired) and ``duration_s`` (lab time since the previous
    capture of this session was acquired, or the start: the moves, settles and the capture that
    led to it).

    With ``overlap_saves`` (the default) a capture the executor returns as a
    :class:`~acquisition.capture_writer.PendingSave` is held until the next capture step
    starts, then written on a background thread (and its manifest line appended there once it
    is durable) while that capture is acquired: one save in flight, overlapping the
    simulation or acquisition, not the rotators' serial round trips before it (which a busy
    second thread would slow). The runner waits for it (*settles* it) before it records
    anything after it: after the next capture was acquired, before a fault or skip line, at a
    location's end, and on every exit path; then its ``capture`` event is told. So manifest
    lines stay in plan order, each once its capture is durable. A save that failed raises its
    error there, attributed to its own capture (``DiskFullError`` names it); a fault or an
    interrupt met meanwhile first lets the capture held or in flight be written and recorded.
    Without ``overlap_saves`` each capture is saved as soon as it is acquired (the synchronous
    reference).
    """

    def __init__(
        self,
        plan: Plan,
        executor: Executor,
        run_dir: RunDirectory,
        *,
        policy: FaultPolicy,
        hooks: Hooks | None = None,
        live: bool | None = None,
        observer: monitor_events.Observer | None = None,
        clock: Clock = WALL_CLOCK,
        overlap_saves: bool = True,
    ):
        self.plan, self.executor, self.run_dir = plan, executor, run_dir
        self.policy, self.hooks, self.live = policy, hooks, live
        self.clock = clock
        self.observer = observer  # a live monitor (acquisition.monitor); None costs nothing
        self.overlap_saves = overlap_saves
        self._done_at_start = 0
        self._writer = CaptureWriter(background=False)  # replaced by run()'s
        self._held: PendingSave | None = None  # acquired, handed to the writer at the next capture
        self._unannounced: list[tuple[str, dict[str, Any]]] = []  # recorded, not yet counted
        self._last_capture_s = 0.0
        self._completed: list[str] = []
        self._failed_capture: str | None = None  # whose save (or record) raised

    def _emit(self, make: Callable[[], dict[str, Any]], progress: Progress) -> None:
        """Tell the observer; ``make`` builds the event only when there is one."""
        if self.observer is not None:
            event = make()
            done_now = progress.done_captures - self._done_at_start
            event["progress"] = monitor_events.progress_fields(progress, done_now)
            self.observer.emit(event)

    def _instruments_event(self) -> dict[str, Any]:
        """What the executor last commanded or read back (it queries no instrument for this)."""
        return {"type": "instruments", "roles": self.executor.instrument_state()}  # type: ignore

    def _location_done(self, move: Step | None, progress: Progress) -> None:
        if move is not None:
            self._emit(lambda: monitor_events.location_done_event(move), progress)

    def _attempt(
        self,
        step: Step | None,
        index: int | None,
        action: Callable[[], Any],
        progress: Progress,
        view: ProgressView,
    ) -> tuple[bool, Any]:
        """Run ``action`` under the fault policy. Returns (succeeded, result)."""
        attempt = 0
        while True:
            try:
                result = action()
                if attempt:
                    self._emit(
                        lambda attempt=attempt: {
                            "type": "recovered",
                            "step_index": index,
                            "step": step.kind if step is not None else "prepare",
                            "capture_id": getattr(step, "capture_id", None),
                            "attempts": attempt + 1,
                        },
                        progress,
                    )
                return True, result
            except InstrumentError as exc:
                attempt += 1
                retry = attempt <= self.policy.max_retries and not isinstance(exc, NEVER_RETRY)
                decision = "retry" if retry else self.policy.on_exhausted
                progress.faults += 1
                view.note(f"fault ({decision}): {exc}")
                self._record_fault(step, index, attempt, exc, decision, progress)
                if decision == "retry":
                    self._recover(step, index, exc, attempt, progress)
                    continue
                if decision == "skip" and step is not None:
                    return False, None
                self._settle(progress)  # the capture before this step: counted, told before the end
                self._emit(
                    lambda e=exc: {"type": "end", "outcome": "aborted", "error": str(e)}, progress
                )
                raise CampaignAborted(step, exc) from exc

    def _recover(
        self,
        step: Step | None,
        index: int | None,
        exc: InstrumentError,
        attempt: int,
        progress: Progress,
    ) -> None:
        """The executor's recovery; a fault raised while recovering (the link lost again while
        re-opening) is recorded like any other (and told to the monitor), and the next attempt
        decides."""
        met: list[InstrumentError] = []
        try:
            self.executor.recover(step, exc)
        except InstrumentError as again:
            log.warning("recovery after %s failed: %s", exc, again)
            met.append(again)
        handled = getattr(self.executor, "recovery_faults", None)
        for fault in [*(handled() if callable(handled) else ()), *met]:
            self._record_fault(step, index, attempt, fault, "recover", progress)

    def _record_fault(
        self,
        step: Step | None,
        index: int | None,
        attempt: int,
        error: InstrumentError,
        action: str,
        progress: Progress,
    ) -> None:
        """One fault line in the manifest (what failed, at which attempt, what was done about
        it), told to the monitor too; after the capture being saved, in plan order (that
        capture is told to the monitor once the step has run, when the instruments the
        monitor shows are those of a capture again)."""
        self._settle(progress, announce=False)
        record = self.run_dir.manifest.append(
            {
                "type": "fault",
                "step_index": index,
                "step": step.kind if step is not None else "prepare",
                "capture_id": getattr(step, "capture_id", None),
                "attempt": attempt,
                "error": error.to_record(),
                "action": action,
            }
        )
        self._emit(lambda: dict(record), progress)

    def run(self, *, done: set[str] | None = None) -> RunOutcome:
        done = set(done or ())
        steps = self.plan.steps
        needed = needed_steps(steps, done)
        captures = self.plan.captures()
        progress = Progress(
            total_captures=len(captures),
            done_captures=sum(1 for c in captures if c.capture_id in done),
            clock=self.clock,
        )
        self._last_capture_s = 0.0
        self._completed, self._failed_capture, self._held = [], None, None
        self._unannounced = []
        completed: list[str] = self._completed
        skipped: list[str] = []
        self._done_at_start = progress.done_captures
        self._emit(lambda: monitor_events.start_event(self.plan, self.run_dir.path), progress)
        with (
            stop_on_signals(),
            ProgressView(progress, live=self.live) as view,
            CaptureWriter(background=self.overlap_saves) as self._writer,
        ):
            try:
                try:
                    self._run_steps(steps, needed, progress, view, skipped)
                except BaseException:
                    # the save in flight was acquired before whatever stopped the run: finish
                    # and record it (its own error, if it failed, is the run's error)
                    with signals_held(reraise=False):
                        self._settle(progress)
                    raise
            except CampaignInterrupted as exc:
                view.note(
                    f"interrupted by {exc.signal_name}: RF off, partial capture discarded, "
                    "the capture being saved recorded"
                )
                self._emit(lambda: {"type": "end", "outcome": "interrupted"}, progress)
                return RunOutcome(completed, skipped, progress.faults, exc.signal_name)
            except OSError as exc:
                if exc.errno not in DISK_FULL_ERRNOS:
                    raise
                left = [c for c in captures if c.capture_id not in done | set(completed)]
                current = self._failed_capture or progress.current
                raise self._disk_full(exc, current, left) from exc
        self._emit(lambda: {"type": "end", "outcome": "finished", "skipped": skipped}, progress)
        return RunOutcome(completed, skipped, progress.faults)

    def _run_steps(
        self,
        steps: Sequence[Step],
        needed: Sequence[bool],
        progress: Progress,
        view: ProgressView,
        skipped: list[str],
    ) -> None:
        move: Step | None = None
        self._attempt(None, None, self.executor.prepare, progress, view)
        for i, step in enumerate(steps):
            if not needed[i]:
                continue
            if isinstance(step, MoveCart | MoveUe):
                if progress.location:
                    self._settle(progress)  # the location's last capture is in before its end
                    view.location_done()
                    self._location_done(move, progress)
                progress.location = step.describe().split(" at ")[0]
                move = step
            if self.hooks is not None:
                self.hooks.before_step(i, step)
            progress.current = getattr(step, "capture_id", "") or step.kind
            view.update()
            self._emit(lambda s=step, n=i: monitor_events.step_event(n, s), progress)
            capture_id = getattr(step, "capture_id", None)
            if capture_id is not None and self._held is not None:
                with signals_held():  # the last capture is written while this one is acquired
                    self._writer.submit(self._held)
                    self._held = None
            ok, result = self._attempt(
                step, i, lambda s=step: self.executor.execute(s), progress, view
            )
            if ok and hasattr(self.executor, "instrument_state"):
                self._emit(self._instruments_event, progress)
            if capture_id is None:
                continue
            if ok and result is not None:
                elapsed = progress.elapsed_s()  # the lab time the capture was acquired at
                timing = {
                    "elapsed_s": round(elapsed, 6),
                    "duration_s": round(elapsed - self._last_capture_s, 6),
                }
                self._last_capture_s = elapsed
                with signals_held():  # the previous capture recorded, this one held
                    self._settle(progress)
                    self._held = PendingSave(capture_id, self._recording(result, timing))
                if not self._writer.background:
                    self._settle(progress)  # the synchronous reference: saved here
            else:
                self._settle(progress)
                skipped.append(capture_id)
                progress.skipped_captures += 1
                self.run_dir.manifest.append(
                    {"type": "skip", "capture_id": capture_id, "step_index": i}
                )
                self._emit(lambda c=capture_id: {"type": "skip", "capture_id": c}, progress)
            view.update()
        self._settle(progress)
        if progress.location:
            view.location_done()
            self._location_done(move, progress)

    def _recording(
        self, result: dict[str, Any] | PendingSave, timing: dict[str, float]
    ) -> Callable[[], dict[str, Any]]:
        """The writer's job for one capture: save it (unless the executor did), then append
        its manifest line (with ``timing``, taken when it was acquired), now that it is
        durable. Returns the record. The writer runs one job at a time and the runner appends
        nothing before it has waited for the job in flight, so lines stay in plan order."""
        manifest = self.run_dir.manifest

        def job() -> dict[str, Any]:
            saved = result.save() if isinstance(result, PendingSave) else result
            record = {**saved, **timing}
            manifest.append({"type": "capture", **record})
            return record

        return job

    def _settle(self, progress: Progress, *, announce: bool = True) -> None:
        """Write the capture held (if any) and wait for the one in flight (saved and its
        manifest line appended by the writer), then count it: the progress and its
        ``capture`` event (without ``announce``, kept for the next settle that announces).
        Signals are held meanwhile (a capture recorded is always counted). A save (or its
        line) that raised is remembered as ``_failed_capture`` and its error re-raised."""
        with signals_held():
            while True:
                if announce:
                    for cid, record in self._unannounced:
                        self._count(cid, record, progress)
                    self._unannounced = []
                if self._writer.in_flight is None:
                    if self._held is None:
                        return
                    self._writer.submit(self._held)
                    self._held = None
                pending = self._writer.in_flight
                assert pending is not None
                try:
                    _, record = self._writer.wait()  # type: ignore[misc]
                except Exception:
                    self._failed_capture = pending.capture_id
                    raise
                self._unannounced.append((pending.capture_id, record))

    def _count(self, capture_id: str, record: dict[str, Any], progress: Progress) -> None:
        """A capture recorded: in the outcome, the progress and the monitor's events."""
        self._completed.append(capture_id)
        progress.done_captures += 1
        progress.bytes_written += int(record.get("bytes", 0))
        self._emit(lambda: {"type": "capture", **record}, progress)

    def _disk_full(self, exc: OSError, current: str, left: Sequence[Any]) -> DiskFullError:
        """How much the captures ``left`` need: their samples at 4 bytes (ci16), plus metadata
        the size of that already written."""
        metas = list(self.run_dir.captures.glob("*.sigmf-meta"))
        meta_bytes = sum(p.stat().st_size for p in metas) // len(metas) if metas else 0
        needed = sum(int(c.n_samples) * 4 + meta_bytes for c in left)
        free = shutil.disk_usage(self.run_dir.path).free
        where = f"writing {current}" if current else "writing the run directory"
        return DiskFullError(where, exc, free_bytes=free, needed_bytes=needed, left=len(left))


# ----------------------------------------------------------------------------- monostatic


def longest_slew_s(moves: Iterable[tuple[float | None, float | None, float]]) -> float:
    """The longest of the slews (from_deg, to_deg, slew_deg_s) at their configured rates: how
    long before no mount can still be turning; a move with an unknown end counts 0."""
    return max(
        (abs(float(to) - float(frm)) / rate for frm, to, rate in moves if None not in (frm, to)),
        default=0.0,
    )


class MonostaticExecutor:
    """Steps of the monostatic mapping campaign on a VST + two MXG LOs + two horn rotators.

    ``prepare``: LOs tuned with their power limits set, RF on; the uplink OFDM radar waveform
    written to the VST's generator, looped, and saved once under ``tx/``; the analyzer set up
    for one record of M symbols. ``PointHorns`` turns both rotators together; ``Capture``
    fetches one record and writes it as a SigMF recording with what was measured.
    """

    def __init__(
        self,
        campaign: MonostaticCampaign,
        lab: Lab,
        run_dir: RunDirectory,
        person: Person,
        *,
        reopen: Callable[[str], Any] | None = None,
    ):
        self.c, self.lab, self.run_dir, self.person = campaign, lab, run_dir, person
        self.reopen = reopen
        self.waveform = campaign.waveform.build()
        self._buffer = np.zeros(self.waveform.n_samples, dtype=np.complex64)
        self._heading_deg = 0.0
        self._prepared = False  # False after a re-open until prepare() has completed again
        self._recovery_faults: list[InstrumentError] = []
        self._observed: dict[str, dict[str, Any]] = {}  # what was commanded or read back

    def instrument_state(self) -> dict[str, dict[str, Any]]:
        """Per role, the settings last commanded and the readbacks last taken (no query)."""
        return {role: dict(values) for role, values in self._observed.items()}

    @property
    def full_scale_v(self) -> float:
        """Analyzer I/Q (volts into 50 ohm) of a CW at the reference level: ci16 full scale."""
        p_w = 10 ** ((self.c.instruments.vst.rx_reference_level_dbm - 30) / 10)
        return float(np.sqrt(2 * 50.0 * p_w))

    def tune(self) -> None:
        """LOs to their frequency and power, RF on (the user power limit is already set)."""
        inst, lab = self.c.instruments, self.lab
        for role in ("lo_tx", "lo_rx"):
            cfg, lo = getattr(inst, role), getattr(lab, role)
            lo.use_external_reference(cfg.reference == "external")
            lo.frequency_hz = cfg.frequency_hz
            lo.power_dbm = cfg.power_dbm
            lo.rf_enabled = True
            self._observed[role] = {
                "rf_on": True,
                "frequency_hz": cfg.frequency_hz,
                "power_dbm": cfg.power_dbm,
            }

    def prepare(self) -> None:
        self._prepared = False
        inst, lab = self.c.instruments, self.lab
        self.tune()
        vst = lab.vst
        vst.configure_generation(
            inst.vst.if_hz,
            inst.vst.tx_power_dbm,
            self.waveform.sample_rate_hz,
            self.waveform.time_samples(),
        )
        vst.start_generation()
        self._observed["vst"] = {
            "rf_on": True,
            "if_hz": inst.vst.if_hz,
            "tx_power_dbm": inst.vst.tx_power_dbm,
        }
        vst.configure_acquisition(
            inst.vst.if_hz,
            inst.vst.rx_reference_level_dbm,
            self.waveform.sample_rate_hz,
            self.waveform.n_samples,
        )
        save_reference(
            self.run_dir.tx,
            "uplink_ofdm",
            self.waveform.time_samples(),
            self.waveform.symbols_freq,
            self.waveform.sample_rate_hz,
            {
                "mmsense:scs_khz": self.c.waveform.scs_khz,
                "mmsense:fft_size": self.c.waveform.fft_size,
                "mmsense:n_symbols": self.c.waveform.n_symbols,
                "mmsense:modulation": self.c.waveform.modulation,
                "mmsense:seed": self.c.waveform.seed,
            },
            frequency_hz=self.c.carrier_hz,
        )
        self._prepared = True

    def recover(self, step: Step | None, error: InstrumentError) -> None:
        """Re-open a lost instrument (and set the LOs and the VST up again after one of them
        was lost); drop a partial capture. A recovery that fails (the link drops again while
        re-opening) raises: the runner records that fault too, and its next attempt meets the
        lost link again and counts against ``faults.max_retries``, so ``on_exhausted``
        decides, as for any other fault."""
        if isinstance(step, Capture):
            discard_incomplete(self.run_dir.captures, step.capture_id)
        self._recover(error)

    def _recover(self, error: InstrumentError) -> None:
        if isinstance(error, InstrumentDisconnected) and self.reopen is not None:
            role = error.instrument
            if role in self.lab.instruments:
                log.warning("re-opening %s after: %s", role, error)
                try:
                    self.lab.instruments[role].close()
                except InstrumentError as exc:  # the lost link: expected, but on record
                    self._recovery_faults.append(exc)
                self.lab.add(role, self.reopen(role))
                if role in ("lo_tx", "lo_rx", "vst"):
                    self._prepared = False
        if not self._prepared:  # a re-open, or an earlier recovery that failed half-way
            self.prepare()

    def recovery_faults(self) -> list[InstrumentError]:
        """Faults met and handled while recovering (closing the lost instrument), since the
        last call: the runner records them in the manifest."""
        faults, self._recovery_faults = self._recovery_faults, []
        return faults

    def execute(self, step: Step) -> PendingSave | None:
        if isinstance(step, MoveCart):
            self.person.move_cart(step)
            self._heading_deg = step.heading_deg
            self.tune()  # re-assert the LOs at every location (cheap, and catches drift)
            return None
        if isinstance(step, PointHorns):
            tol = self.c.instruments.rotator_tx.tolerance_deg
            tx, rx = self.lab.rotator_tx, self.lab.rotator_rx
            tx.move_to(step.tx_azimuth_deg, wait=False)  # both turn at once
            rx.move_to(step.rx_azimuth_deg, wait=False)
            # no rotator can be there before its slew at the configured rate: wait that long
            # before the first poll instead of asking a moving mount where it is
            self.lab.clock.sleep(self._slew_s())
            for rot, cfg in (
                (tx, self.c.instruments.rotator_tx),
                (rx, self.c.instruments.rotator_rx),
            ):
                rot.wait_until_arrived(tolerance_deg=tol, timeout_s=cfg.timeout_s)
            settle = max(
                self.c.instruments.rotator_tx.settle_s, self.c.instruments.rotator_rx.settle_s
            )
            self.lab.clock.sleep(settle)  # let the mounts stop swinging (on the lab's clock)
            self._observed["rotator_tx"] = {"target_deg": step.tx_azimuth_deg}
            self._observed["rotator_rx"] = {"target_deg": step.rx_azimuth_deg}
            return None
        if isinstance(step, Capture):
            return self._capture(step)
        raise TypeError(f"the monostatic executor cannot run a {step.kind} step")

    def _slew_s(self) -> float:
        """The longer of the two rotators' slews to their last commanded targets, from the
        azimuths last read back (:func:`longest_slew_s`)."""
        return longest_slew_s(
            (
                self._observed.get(role, {}).get("azimuth_deg"),
                getattr(self.lab, role).last_target_deg,
                getattr(self.c.instruments, role).slew_deg_s,
            )
            for role in ("rotator_tx", "rotator_rx")
        )

    def _capture(self, step: Capture) -> PendingSave:
        """Acquire one record; return its save (the runner's writer runs it, possibly while
        the next steps run). The save writes its own scaled copy of the record, so the
        acquisition buffer is free for the next capture at once."""
        lab, inst = self.lab, self.c.instruments
        acquired_utc = datetime.now(UTC)  # core:datetime: the acquisition, not the save
        info = lab.vst.acquire(self._buffer)
        fields = CaptureFields(
            location=step.location_index,
            direction_index=step.direction_index,
            orientation_deg=self._heading_deg,
            rotator_tx_deg=lab.rotator_tx.azimuth_deg,
            rotator_rx_deg=lab.rotator_rx.azimuth_deg,
            lo_tx_hz=lab.lo_tx.frequency_hz,
            lo_rx_hz=lab.lo_rx.frequency_hz,
            extra={
                "mmsense:direction_deg": step.direction_deg,
                "mmsense:azimuth_deg": step.azimuth_deg,
                "mmsense:position_m": list(step.position_m),
                "mmsense:if_hz": inst.vst.if_hz,
                "mmsense:full_scale_v": self.full_scale_v,
                "mmsense:reference_level_dbm": inst.vst.rx_reference_level_dbm,
            },
        )
        self._observed.setdefault("rotator_tx", {})["azimuth_deg"] = fields.rotator_tx_deg
        self._observed.setdefault("rotator_rx", {})["azimuth_deg"] = fields.rotator_rx_deg
        # to full scale 1.0 as one real product of I and Q by the float32 reciprocal (the same
        # values numpy's complex-by-real division gives, 10x faster)
        scale = np.float32(1.0) / np.float32(self.full_scale_v)
        samples = (self._buffer.view(np.float32) * scale).view(np.complex64)  # a new array
        captures_dir, hw_time_s = self.run_dir.captures, info.t0_s
        global_fields = {"mmsense:campaign": self.c.name, "mmsense:kind": self.c.kind}

        def save() -> dict[str, Any]:
            result = save_capture(
                captures_dir,
                step.capture_id,
                samples,
                sample_rate_hz=self.waveform.sample_rate_hz,
                frequency_hz=self.c.carrier_hz,
                hw_time_s=hw_time_s,
                capture=fields,
                global_fields=global_fields,
                datetime_utc=acquired_utc,
            )
            return capture_record(
                step,
                result.sha512,
                location=step.location_index,
                direction_index=step.direction_index,
            )

        return PendingSave(step.capture_id, save)


def executor_for(
    campaign: Campaign, lab: Lab, run_dir: RunDirectory, person: Person, **kw: Any
) -> Executor:
    """The executor of ``campaign``'s kind. Keyword arguments go to its constructor
    (``reopen``; bistatic also ``bs``, the BS half, e.g. a node agent's)."""
    if isinstance(campaign, MonostaticCampaign):
        return MonostaticExecutor(campaign, lab, run_dir, person, **kw)
    if isinstance(campaign, BistaticCampaign):
        from acquisition.bistatic import BistaticExecutor

        return BistaticExecutor(campaign, lab, run_dir, person, **kw)
    raise TypeError(f"not a campaign: {type(campaign).__name__}")
