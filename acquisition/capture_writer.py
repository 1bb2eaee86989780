"""One capture's save at a time, on a background thread, so that the next capture's simulation
(or acquisition) runs while the last one is written.

An executor acquires a capture and returns a :class:`PendingSave`: the capture's id and a
callable that writes it (``acquisition.recorder.save_capture``: convert, hash, data fsynced,
metadata atomically) and returns its manifest record. The runner
(:class:`acquisition.campaign.CampaignRunner`) wraps it into a job that also appends the
capture's manifest line once the save returned (the capture is durable), hands the job to a
:class:`CaptureWriter` when the next capture starts to be acquired, and waits for it
(:meth:`CaptureWriter.wait`) before it records anything after that capture: manifest lines stay
in plan order and each is appended only once its capture is on disk.

At most one save is in flight: :meth:`CaptureWriter.submit` refuses a second before the first
was waited for. The samples a save writes must be its own array (not an acquisition buffer the
next capture fills). Conversion, SHA-512, file writes and fsync release the GIL, so on a
machine with a spare core the save costs the critical path little. With ``background=False``
the save runs inline in :meth:`submit` (the reference of synchronous saving); its exception, as
a background one, is raised by :meth:`wait`.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class PendingSave:
    """A capture acquired but not yet on disk: ``save()`` writes it and returns its manifest
    record (``acquisition.campaign.capture_record``)."""

    capture_id: str
    save: Callable[[], dict[str, Any]]


class CaptureWriter:
    """Runs one :class:`PendingSave` at a time, on one background thread (or inline)."""

    def __init__(self, *, background: bool = True):
        self.background = background
        self._pool = (
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="capture-save")
            if background
            else None
        )
        self._in_flight: tuple[PendingSave, Future[dict[str, Any]]] | None = None

    @property
    def in_flight(self) -> PendingSave | None:
        """The save submitted and not yet waited for."""
        return None if self._in_flight is None else self._in_flight[0]

    def submit(self, pending: PendingSave) -> None:
        """Start writing ``pending`` (inline without a background thread)."""
        if self._in_flight is not None:
            raise RuntimeError(
                f"capture {pending.capture_id!r} submitted while {self._in_flight[0].capture_id!r} "
                "is still being saved: wait() for it first"
            )
        if self._pool is not None:
            future = self._pool.submit(pending.save)
        else:
            future = Future()
            try:
                future.set_result(pending.save())
            except Exception as exc:
                future.set_exception(exc)
        self._in_flight = (pending, future)

    def wait(self) -> tuple[PendingSave, dict[str, Any]] | None:
        """The save in flight once it is done: (it, its manifest record); None if there is none.
        The save's own exception is raised here (and the save is no longer in flight)."""
        if self._in_flight is None:
            return None
        pending, future = self._in_flight
        try:
            record = future.result()
        finally:
            if future.done():
                self._in_flight = None
        return pending, record

    def close(self) -> None:
        """Wait for the thread to end (a save still in flight is finished first)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
